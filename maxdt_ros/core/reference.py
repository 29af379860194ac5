"""J* under bench conditions: the best linear policy found with full knowledge of the true task.

Without conditions the task's LQR is the optimum of the linear class (J* as before). With an
actuation delay, a lag or noise (:mod:`maxdt_ros.core.systems.conditions`) the policy still sees
only the current (noisy) observed state, so the reference is a static output feedback found in
two steps, both with full knowledge:

1. The LQR of the true delay- and lag-augmented linearisation (state ``[s, u_lag, c_{t-1}, ...,
   c_{t-k}]``, the task's Q on s and R on the command), projected on the observed state: the
   gain that best reproduces the augmented law in the least-squares sense over the closed loop's
   accumulated state covariance from the start box (``K_s = K_z Σ_zs Σ_ss⁻¹``). The nominal LQR
   and the augmented gain's state block are candidates too; the best on the true task starts 2.
2. A deterministic local optimiser (scipy L-BFGS-B, finite differences) of the evaluation J itself:
   the true task, the fixed evaluation starts and their fixed noise (the noise is keyed on the start
   states, so J is a deterministic function of θ).

This is a local optimum of a non-convex problem: J* is an upper bound on the best cost of the class
(what a method that matches it cannot beat by much), found once per task and cached by the suite.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize

from .env import InProcessEnv
from .lqr import equilibrium_input, linearize, lqr_policy, LQRSolution
from .pg import evaluate
from .policy import LinearGaussianPolicy
from .systems import System

__all__ = ["augmented_lqr", "projected_gain", "reference_policy"]


def augmented_lqr(system: System) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K_z, A_z, B_z): the LQR gain of the delay/lag-augmented linearisation, c_t = -K_z z_t."""
    c = system.conditions
    m, k = system.state_dim, system.action_dim
    A, B = linearize(system, u=equilibrium_input(system))
    d = 0 if c is None else c.actuation_delay
    lag = c is not None and c.actuator_lag > 0
    alpha = c.alpha if lag else 1.0
    nl = k if lag else 0
    n = m + nl + d * k
    Az, Bz = np.zeros((n, n)), np.zeros((n, k))
    # d_t: the oldest buffer entry (delay) or the command itself; u_t = (1-α) u_lag + α d_t
    Ud, Uc = np.zeros((k, n)), np.zeros((k, k))  # u_t = Ud z + Uc c_t
    if d:
        Ud[:, m + nl + (d - 1) * k:] = alpha * np.eye(k)
    else:
        Uc[:] = alpha * np.eye(k)
    if lag:
        Ud[:, m:m + k] += (1.0 - alpha) * np.eye(k)
    Az[:m, :m] = A
    Az[:m] += B @ Ud
    Bz[:m] = B @ Uc
    if lag:
        Az[m:m + k] = Ud
        Bz[m:m + k] = Uc
    if d:
        Bz[m + nl:m + nl + k] = np.eye(k)
        for j in range(1, d):
            Az[m + nl + j * k:m + nl + (j + 1) * k, m + nl + (j - 1) * k:m + nl + j * k] = np.eye(k)
    Qz = np.zeros((n, n))
    Qz[:m, :m] = system.Q
    P = scipy.linalg.solve_discrete_are(Az, Bz, Qz, system.R)
    K = np.linalg.solve(system.R + Bz.T @ P @ Bz, Bz.T @ P @ Az)
    return K, Az, Bz


def projected_gain(system: System) -> tuple[np.ndarray, np.ndarray]:
    """(K_s projected, K_z's state block): static feedbacks on the state from the augmented LQR."""
    K, Az, Bz = augmented_lqr(system)
    m, n = system.state_dim, Az.shape[0]
    Acl = Az - Bz @ K
    Z0 = np.zeros((n, n))
    Z0[:m, :m] = np.diag(system.start_spread ** 2 / 3.0 + 1e-9)
    S = scipy.linalg.solve_discrete_lyapunov(Acl, Z0)
    Ks = K @ S[:, :m] @ np.linalg.inv(S[:m, :m])
    return Ks, K[:, :m]


def _policy(system: System, K: np.ndarray, sigma) -> LinearGaussianPolicy:
    u_eq = equilibrium_input(system)
    sol = LQRSolution(K=K, P=np.zeros((system.state_dim,) * 2), A=np.zeros(0), B=np.zeros(0), u_eq=u_eq)
    return lqr_policy(system, sigma, solution=sol)


def reference_policy(system: System, eval_starts: np.ndarray, sigma, *, maxiter: int = 200,
                     maxfun: int = 1500, log=None) -> tuple[LinearGaussianPolicy, dict]:
    """The reference (J*) policy of ``system`` under its conditions, and how it was found."""
    env = InProcessEnv(system)
    nominal = lqr_policy(system, sigma)
    if system.conditions is None:
        return nominal, {"method": "lqr", "j": evaluate(env, nominal, eval_starts)}
    cands = {"lqr": nominal}
    try:
        ks, kblock = projected_gain(system)
        cands["augmented_projected"] = _policy(system, ks, sigma)
        cands["augmented_state_block"] = _policy(system, kblock, sigma)
    except (np.linalg.LinAlgError, ValueError):
        pass
    with np.errstate(over="ignore", invalid="ignore"):
        js = {name: evaluate(env, p, eval_starts) for name, p in cands.items()}
    start = max(js, key=lambda n: js[n] if np.isfinite(js[n]) else -np.inf)
    theta0 = cands[start].theta
    # optimise in units of the start gain (conditioning): x = 1 is θ0 itself, signs included
    scale = np.where(np.abs(theta0) > 1e-3, theta0, 1e-3)

    best = [-js[start], np.ones(theta0.size)]  # the best point evaluated (an abnormal stop may end elsewhere)

    def f(x):
        with np.errstate(over="ignore", invalid="ignore"):
            j = evaluate(env, nominal.with_theta(x.reshape(theta0.shape) * scale), eval_starts)
        v = -j if np.isfinite(j) else 1e30
        if v < best[0]:
            best[:] = [v, np.array(x)]
        return v

    res = scipy.optimize.minimize(f, np.ones(theta0.size), method="L-BFGS-B",
                                  options={"maxiter": int(maxiter), "maxfun": int(maxfun), "eps": 1e-6})
    pol = nominal.with_theta(best[1].reshape(theta0.shape) * scale)
    j = evaluate(env, pol, eval_starts)
    info = {"method": "augmented_lqr+lbfgs", "start": start, "candidates": {n: float(v) for n, v in js.items()},
            "j": float(j), "iterations": int(res.nit), "evaluations": int(res.nfev), "message": str(res.message)}
    if log:
        log(f"  J* under {system.conditions.describe()}: {start} {js[start]:.4g} -> {j:.4g} "
            f"({res.nit} iterations, {res.nfev} evaluations)")
    return pol, info
