"""Delay-aware identification for the model-based baseline ``model_arx``: a linear ARX model with
lagged states and inputs fitted to target traces, its order and input lag chosen on held-out steps,
its state-space realisation, and LQR on it projected to the policy class (static feedback on s_t).

The model, on deviations e_t = s_t − g and the applied (saturated) inputs u_t::

    (e_{t+1} − e_t) / dt = Σ_{i<p} F_i e_{t−i} + Σ_{j<r} G_j u_{t−d−j} + b

(p state lags, input dead time d, r input taps). The base order (p, d, r) = (1, 0, 1) is the
Euler model :func:`~maxdt_ros.core.align._linear.fit_dynamics` fits (same regressors, column
scaling, ridge and region of steps), so where it is chosen the row is ``model_lqr`` exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize

from .lqr import LQRSolution

__all__ = ["ARXModel", "ARXEnv", "ORDERS", "fit_arx", "fit_arx_order", "realise", "arx_lqr", "static_gain_cost"]

_FLOOR = 1e-9
#: the candidate orders (state lags p, input dead time d, input taps r): input lags 0..4 steps
ORDERS = tuple((p, d, r) for p in (1, 2) for r in (1, 2) for d in range(5) if d + r - 1 <= 4)
#: a bigger order is chosen only where its held-out error (a fraction of the variance) is below the
#: simplest one's by more than this fraction of it and by more than CV_FLOOR: models that each
#: explain 99 % of the held-out variance are equal (nonlinearity, not a delay, separates them)
CV_TOLERANCE = 0.05
CV_FLOOR = 0.01


@dataclass
class ARXModel:
    """A fitted ARX model (see the module docstring): ``F`` (p, m, m), ``G`` (r, m, k), ``b`` (m,),
    ``delay`` d, ``dt``; ``cv_error`` per candidate order (normalised held-out one-step error)."""

    F: np.ndarray
    G: np.ndarray
    b: np.ndarray
    delay: int
    dt: float
    samples: int
    rms: np.ndarray
    cv_error: dict = field(default_factory=dict)

    @property
    def order(self) -> tuple[int, int, int]:
        return (self.F.shape[0], self.delay, self.G.shape[0])

    @property
    def A(self) -> np.ndarray:
        """The discrete one-step map on e_t (I + dt F_0), the delay-free part of the model."""
        return np.eye(self.F.shape[1]) + self.dt * self.F[0]


def _design(states, actions, goal, limit, order, lmax, dt):
    """Rows t = lmax .. H−1 of every trace: regressors [e_t, u_{t−d}.., e_{t−1}.., 1] and targets."""
    p, d, r = order
    e = np.asarray(states, dtype=np.float64) - goal
    u = np.asarray(actions, dtype=np.float64)
    if limit is not None:
        u = np.clip(u, -np.asarray(limit), np.asarray(limit))
    n, h1, m = e.shape
    t = np.arange(lmax, h1 - 1)
    cols = [e[:, t]]
    cols += [u[:, t - d - j] for j in range(r)]
    cols += [e[:, t - i] for i in range(1, p)]
    X = np.concatenate(cols, axis=2)
    trace = np.repeat(np.arange(n)[:, None], t.size, axis=1)
    return X.reshape(-1, X.shape[2]), (e[:, t + 1] - e[:, t]).reshape(-1, m) / dt, trace.ravel(), e[:, t].reshape(-1, m)


def _region(x, spread, region, need):
    if region is None:
        return np.ones(x.shape[0], dtype=bool)
    z = np.max(np.abs(x) / spread, axis=1)
    sel = z <= float(region)
    if sel.sum() < min(need, z.size):
        sel = np.zeros(z.size, dtype=bool)
        sel[np.argsort(z, kind="stable")[:min(need, z.size)]] = True
    return sel


def _solve(X, y, ridge):
    X = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)
    scale = np.maximum(np.sqrt((X * X).mean(axis=0)), _FLOOR)
    Xs = X / scale
    A = Xs.T @ Xs + ridge * Xs.shape[0] * np.eye(Xs.shape[1])
    try:
        W = np.linalg.solve(A, Xs.T @ y)
    except np.linalg.LinAlgError:  # collinear lags without a ridge: the minimum-norm solution
        W = np.linalg.lstsq(Xs, y, rcond=None)[0]
    return W / scale[:, None], X


def _system_terms(system, states, actions):
    """dt, goal, action limit and the region's half-widths, as fit_dynamics takes them."""
    from .align import Traces
    from .align._linear import start_std

    m = states.shape[2]
    goal = np.asarray(getattr(system, "goal", None) if getattr(system, "goal", None) is not None else np.zeros(m),
                      dtype=np.float64)
    half = start_std(Traces(states, actions), system) * np.sqrt(3.0)
    return float(getattr(system, "dt", None) or 1.0), goal, getattr(system, "action_limit", None), half


def fit_arx_order(states, actions, system, order, *, ridge: float = 1e-8, region: float | None = 2.0,
                  lmax: int | None = None) -> ARXModel:
    """Least squares of one order (p, d, r) over the steps whose every lag lies in its trace
    (t ≥ ``lmax``, default the order's own largest lag) and whose s_t lies within ``region`` start
    half-widths of the goal (as :func:`~maxdt_ros.core.align._linear.fit_dynamics`)."""
    p, d, r = order
    s = np.asarray(states, dtype=np.float64)
    n, h1, m = s.shape
    dt, goal, limit, half = _system_terms(system, s, actions)
    lmax = max(p - 1, d + r - 1) if lmax is None else lmax
    if h1 - 1 <= lmax:
        raise ValueError(f"fit_arx: traces of {h1 - 1} steps are too short for order {order}")
    X, y, _, x = _design(s, actions, goal, limit, order, lmax, dt)
    k = np.asarray(actions).shape[2]
    sel = _region(x, half, region, 4 * (X.shape[1] + 1))
    W, Xb = _solve(X[sel], y[sel], ridge)
    rms = np.sqrt(((y[sel] - Xb @ W) ** 2).mean(axis=0))
    F = np.stack([W[:m].T] + [W[m + r * k + (i - 1) * m: m + r * k + i * m].T for i in range(1, p)])
    G = np.stack([W[m + j * k: m + (j + 1) * k].T for j in range(r)])
    return ARXModel(F=F, G=G, b=W[-1].copy(), delay=d, dt=dt, samples=int(sel.sum()), rms=rms)


def fit_arx(traces, system, *, orders=ORDERS, ridge: float = 1e-8, region: float | None = 2.0,
            folds: int = 5, tolerance: float = CV_TOLERANCE, floor: float = CV_FLOOR) -> ARXModel:
    """The ARX model of the order that predicts held-out steps best, refitted on all steps.

    Orders whose lags exceed half a trace are not tried. Held-out steps: with two or more traces, whole traces (``min(folds, n)`` folds, trace i in fold
    i mod folds); with one trace, three contiguous blocks of its steps. Every order is scored on the
    same steps (t ≥ the largest lag of any order) by the one-step error of (e_{t+1} − e_t)/dt,
    each coordinate normalised by its variance; the simplest order (fewest parameters, then the
    shortest dead time) within ``max(tolerance · best, floor)`` of the best is chosen, so exact or
    nearly linear data do not buy lags they do not need. A wrong dead time leaves the white
    excitation's share of the variance unexplained (0.7 of it on the cart-pole), far above both.
    """
    s = np.asarray(traces.states, dtype=np.float64)
    acts = getattr(traces, "actions", None)
    if acts is None:
        raise ValueError("fit_arx needs the traces' actions")
    n, h1, m = s.shape
    dt, goal, limit, half = _system_terms(system, s, acts)
    lag = lambda o: max(o[0] - 1, o[1] + o[2] - 1)  # noqa: E731
    orders = [o for o in orders if lag(o) <= (h1 - 1) // 2] or [(1, 0, 1)]  # short traces: short lags
    lmax = max(max(p - 1, d + r - 1) for p, d, r in orders)
    errors = {}
    for order in orders:
        X, y, trace, x = _design(s, acts, goal, limit, order, lmax, dt)
        sel = _region(x, half, region, 4 * (X.shape[1] + 1))
        X, y, trace = X[sel], y[sel], trace[sel]
        fold = trace % min(folds, n) if n >= 2 else (np.arange(y.shape[0]) * 3) // max(y.shape[0], 1)
        var = np.maximum(y.var(axis=0), _FLOOR)
        sq = 0.0
        for f in np.unique(fold):
            train, test = fold != f, fold == f
            if train.sum() <= X.shape[1]:
                sq = np.inf
                break
            W, _ = _solve(X[train], y[train], ridge)
            pred = np.concatenate([X[test], np.ones((test.sum(), 1))], axis=1) @ W
            sq += float((((y[test] - pred) ** 2) / var).sum())
        errors[order] = sq / max(y.shape[0], 1)
    best = min(errors.values())
    k = np.asarray(acts).shape[2]
    size = lambda o: (o[0] * m + o[2] * k, o[1])  # noqa: E731 - parameters, then dead time
    chosen = min((o for o in orders if errors[o] <= best + max(tolerance * best, floor)), key=size)
    model = fit_arx_order(s, acts, system, chosen, ridge=ridge, region=region)
    model.cv_error = {f"{p},{d},{r}": e for (p, d, r), e in errors.items()}
    return model


def realise(model: ARXModel) -> tuple[np.ndarray, np.ndarray]:
    """The state-space realisation z_{t+1} = Ã z_t + B̃ u_t of the model on the augmented state
    z_t = [e_t, e_{t−1}, .., e_{t−p+1}, u_{t−1}, .., u_{t−D}] (D = d + r − 1 past inputs)."""
    p, d, r = model.order
    m, k = model.F.shape[1], model.G.shape[2]
    D = d + r - 1
    nz = p * m + D * k
    A = np.zeros((nz, nz))
    B = np.zeros((nz, k))
    A[:m, :m] = np.eye(m) + model.dt * model.F[0]
    for i in range(1, p):
        A[:m, i * m:(i + 1) * m] = model.dt * model.F[i]
    for j in range(r):
        lag = d + j  # u_{t−lag}
        if lag == 0:
            B[:m] += model.dt * model.G[j]
        else:
            c = p * m + (lag - 1) * k
            A[:m, c:c + k] += model.dt * model.G[j]
    for i in range(1, p):  # e_{t−i+1} moves to slot i
        A[i * m:(i + 1) * m, (i - 1) * m:i * m] = np.eye(m)
    if D:
        B[p * m:p * m + k] = np.eye(k)  # u_t becomes u_{t−1}
        for j in range(1, D):
            c = p * m + j * k
            A[c:c + k, c - k:c] = np.eye(k)
    return A, B


def _initial_cov(system, p: int, nz: int, m: int) -> np.ndarray:
    """E[z_0 z_0ᵀ]: e_0 uniform in the start box, held there before the start (every state lag
    equals e_0), no input applied before the start."""
    spread = np.asarray(getattr(system, "start_spread", np.ones(m)), dtype=np.float64)
    S = np.zeros((nz, nz))
    S[:p * m, :p * m] = np.kron(np.ones((p, p)), np.diag(spread ** 2 / 3.0))
    return S


def static_gain_cost(K, A, B, Q, R, S0, m: int) -> tuple[float, np.ndarray]:
    """J(K) = tr(P_K S0) of the static law u_t = −K e_t on the augmented model (Q on e_t, R on u_t,
    infinite horizon) and its gradient 2[(R + B̃ᵀPB̃) K C − B̃ᵀPÃ] Σ_K Cᵀ (Levine & Athans 1970);
    (inf, 0) where the closed loop is not stable."""
    nz = A.shape[0]
    C = np.zeros((m, nz))
    C[:, :m] = np.eye(m)
    Acl = A - B @ K @ C
    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0 - 1e-9:
        return float("inf"), np.zeros_like(K)
    Qc = C.T @ (Q + K.T @ R @ K) @ C
    P = scipy.linalg.solve_discrete_lyapunov(Acl.T, Qc)
    Sig = scipy.linalg.solve_discrete_lyapunov(Acl, S0)
    grad = 2.0 * ((R + B.T @ P @ B) @ K @ C - B.T @ P @ A) @ Sig @ C.T
    return float(np.trace(P @ S0)), grad


def arx_lqr(model: ARXModel, system) -> LQRSolution:
    """LQR for the task's Q, R on the realised ARX model, as a static gain on s_t.

    Without lags (order (1, 0, 1)) the realisation is the state itself and the gain is the plain
    discrete LQR (what :func:`~maxdt_ros.core.lqr.model_lqr` gives on the same fit). With lags the
    augmented LQR needs past states and inputs that the policy class (a = θᵀ[s_t; 1]) does not see,
    so the gain is the projection that keeps its purpose: the static gain K on e_t that minimises
    the same infinite-horizon cost on the identified augmented model from the start box
    (:func:`static_gain_cost`, quasi-Newton from the best stabilising of: the augmented LQR's block
    on e_t, LQR on the model with the delay removed, and those two scaled by 1/2 to 1/20; a delay
    tolerates only gentler gains). ValueError where none of them stabilises the model. The
    equilibrium input solves Σ_j G_j u = −b (least squares), as model_lqr's.
    """
    m = model.F.shape[1]
    A, B = realise(model)
    Q, R = np.asarray(system.Q, dtype=np.float64), np.asarray(system.R, dtype=np.float64)
    u_eq = -np.linalg.lstsq(model.G.sum(axis=0), model.b, rcond=None)[0]
    nz = A.shape[0]
    Qz = np.zeros((nz, nz))
    Qz[:m, :m] = Q
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Qz, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"{getattr(system, 'name', 'system')}: no stabilising LQR solution for the ARX model "
                         f"of order {model.order} ({exc})") from exc
    K_aug = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    if nz == m:
        return LQRSolution(K=K_aug, P=P, A=A, B=B, u_eq=u_eq)
    starts = [K_aug[:, :m]]
    A0 = np.eye(m) + model.dt * model.F.sum(axis=0)  # delay removed: every lag at time t
    B0 = model.dt * model.G.sum(axis=0)
    try:
        P0 = scipy.linalg.solve_discrete_are(A0, B0, Q, R)
        starts.append(np.linalg.solve(R + B0.T @ P0 @ B0, B0.T @ P0 @ A0))
    except (np.linalg.LinAlgError, ValueError):
        pass
    starts += [a * K for a in (0.5, 0.25, 0.1, 0.05) for K in starts[:2]]
    S0 = _initial_cov(system, model.order[0], nz, m)
    S0 = S0 + 1e-9 * np.trace(S0) / nz * np.eye(nz)  # every direction weighs a little: a unique optimum
    costs = [static_gain_cost(K, A, B, Q, R, S0, m)[0] for K in starts]
    i = int(np.argmin(costs))
    if not np.isfinite(costs[i]):
        raise ValueError(f"{getattr(system, 'name', 'system')}: no static gain on s_t stabilises the ARX model of "
                         f"order {model.order} (delay {model.delay})")
    shape = starts[i].shape
    scale = costs[i]

    def fun(x):
        j, g = static_gain_cost(x.reshape(shape), A, B, Q, R, S0, m)
        return (j / scale, g.ravel() / scale) if np.isfinite(j) else (1e30, np.zeros(x.size))

    res = scipy.optimize.minimize(fun, starts[i].ravel(), jac=True, method="BFGS",
                                  options={"maxiter": 500, "gtol": 1e-10})
    K = res.x.reshape(shape) if res.fun <= 1.0 else starts[i]
    C = np.eye(m, nz)  # e_t out of z_t
    P_static = scipy.linalg.solve_discrete_lyapunov((A - B @ K @ C).T, C.T @ (Q + K.T @ R @ K) @ C)
    return LQRSolution(K=K, P=P_static, A=A, B=B, u_eq=u_eq)


class ARXEnv:
    """A fitted ARX model as a batched environment of the target task (:class:`~maxdt_ros.core.env.BatchedEnv`):
    what the model predicts a policy does, from the same start states and with the task's reward,
    at no target episode. Past states before the start are the start (as :func:`_initial_cov`
    assumes) and no input was applied before it; actions are saturated to the task's limit."""

    def __init__(self, model: ARXModel, system) -> None:
        self.system = system
        self.model = model
        m = model.F.shape[1]
        goal = getattr(system, "goal", None)
        self._goal = np.zeros(m) if goal is None else np.asarray(goal, dtype=np.float64)
        limit = getattr(system, "action_limit", None)
        self._limit = None if limit is None else np.asarray(limit, dtype=np.float64)
        self._e: list[np.ndarray] = []
        self._u: list[np.ndarray] = []

    def reset(self, initial_states) -> np.ndarray:
        s = self.system.check_states(initial_states)
        p, d, r = self.model.order
        e = s - self._goal
        self._e = [e] * p  # e_t, e_{t-1}, ...
        k = self.model.G.shape[2]
        self._u = [np.zeros((s.shape[0], k))] * (d + r - 1)  # u_{t-1}, u_{t-2}, ...
        return s.copy()

    def step(self, actions) -> np.ndarray:
        if not self._e:
            raise RuntimeError("step() before reset(): call reset(initial_states) first")
        mdl = self.model
        p, d, r = mdl.order
        u = np.asarray(actions, dtype=np.float64)
        if self._limit is not None:
            u = np.clip(u, -self._limit, self._limit)
        us = [u] + self._u  # u_t, u_{t-1}, ...
        de = sum(self._e[i] @ mdl.F[i].T for i in range(p)) + sum(us[d + j] @ mdl.G[j].T for j in range(r)) + mdl.b
        e = self._e[0] + mdl.dt * de
        self._e = [e] + self._e[:-1] if p > 1 else [e]
        if self._u:
            self._u = [u] + self._u[:-1]
        return self._goal + e
