"""Discrete-time LQR at the goal: the exact optimum for the (linear) mass-spring-damper and the
reference policy everywhere else.

The law is ``a = u_eq - K (s - g)``: the system is linearised at (goal g, equilibrium input
u_eq), where u_eq is the constant input that holds the goal (``step(g, u_eq) = g``). For every
shipped task the goal is the origin and an equilibrium with zero input, so u_eq = 0 exactly and
the law is the plain ``-K (s - g)``; a goal that needs a holding force (a mass-spring-damper at
x = 1 needs F = K x) gets it as feed-forward, so the closed loop settles at the goal, not short
of it. A goal that no constant input within the action limits holds is refused (ValueError)
rather than linearised at a point that is not an equilibrium.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .policy import LinearGaussianPolicy, feature_map
from .systems import System

__all__ = ["linearize", "equilibrium_input", "LQRSolution", "lqr", "model_lqr", "lqr_policy"]


def equilibrium_input(system: System, tol: float = 1e-9, iterations: int = 20) -> np.ndarray:
    """The constant input ``u`` (shape (k,)) with ``step(goal, u) = goal``.

    Zero if the goal already is an equilibrium with zero input (every shipped task: returned as
    exact zeros, so nothing changes for them); otherwise Gauss-Newton on the discrete step map.
    Raises ValueError if no input within the action limits holds the goal (residual > ``tol``
    relative to the state's scale), naming the residual."""
    k = system.action_dim
    g = system.goal[None, :]
    u = np.zeros((1, k))
    r = system.step_unchecked(g, u)[0] - g[0]
    scale = max(1.0, float(np.max(np.abs(g))))
    if np.all(r == 0.0):
        return np.zeros(k)
    for _ in range(iterations):
        if np.max(np.abs(r)) <= tol * scale:
            break
        _, B = linearize(system, u=u[0])
        du, *_ = np.linalg.lstsq(B, -r, rcond=None)
        u = u + du[None, :]
        r = system.step_unchecked(g, u)[0] - g[0]
    if np.max(np.abs(r)) > tol * scale * 1e3 or np.any(np.abs(u[0]) > system.action_limit):
        raise ValueError(f"{system.name}: the goal {system.goal.tolist()} is not an equilibrium that a constant "
                         f"input within the action limits {system.action_limit.tolist()} holds (best input "
                         f"{u[0].tolist()}, state drift per step {r.tolist()})")
    return u[0]


def linearize(system: System, eps: float = 1e-6, u=None) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``A = ∂step/∂s`` and ``B = ∂step/∂a`` of the RK4 step map at (goal, u) (u
    default 0; :func:`lqr` passes the equilibrium input).

    Central differences of the discrete map itself, so the model matches what is simulated
    (dt, substeps and all); exact to rounding for a linear system.
    """
    m, k = system.state_dim, system.action_dim
    g = system.goal[None, :]
    z = np.zeros((1, k)) if u is None else np.asarray(u, dtype=np.float64).reshape(1, k)
    A = np.empty((m, m))
    B = np.empty((m, k))
    for j in range(m):
        d = np.zeros((1, m))
        d[0, j] = eps
        A[:, j] = (system.step_unchecked(g + d, z) - system.step_unchecked(g - d, z))[0] / (2 * eps)
    for j in range(k):
        d = np.zeros((1, k))
        d[0, j] = eps
        B[:, j] = (system.step_unchecked(g, z + d) - system.step_unchecked(g, z - d))[0] / (2 * eps)
    return A, B


@dataclass
class LQRSolution:
    """``a = u_eq - K (s - g)``; ``P`` solves the discrete algebraic Riccati equation."""

    K: np.ndarray
    P: np.ndarray
    A: np.ndarray
    B: np.ndarray
    u_eq: np.ndarray | None = None


def lqr(system: System) -> LQRSolution:
    """Infinite-horizon discrete LQR for the task's Q, R, linearised at (goal, equilibrium input)."""
    u_eq = equilibrium_input(system)
    A, B = linearize(system, u=u_eq)
    return _solve(A, B, u_eq, system, "at the goal")


def _solve(A: np.ndarray, B: np.ndarray, u_eq: np.ndarray, system: System, what: str) -> LQRSolution:
    try:
        P = scipy.linalg.solve_discrete_are(A, B, system.Q, system.R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"{system.name}: no stabilising LQR solution {what} ({exc})") from exc
    K = np.linalg.solve(system.R + B.T @ P @ B, B.T @ P @ A)
    return LQRSolution(K=K, P=P, A=A, B=B, u_eq=u_eq)


def model_lqr(F: np.ndarray, G: np.ndarray, b: np.ndarray, system: System) -> LQRSolution:
    """Discrete LQR for the task's Q, R on a fitted model ``ds/dt ≈ F s + G a + b``.

    The model is stepped as it is fitted (:func:`~maxdt_ros.core.align._linear.fit_dynamics`
    regresses ``(s′ − s)/dt``): ``A = I + dt F``, ``B = dt G``; the equilibrium input is the least
    squares ``a`` with ``F g + G a + b = 0`` at the task's goal ``g``. ValueError when the model
    is not stabilisable (no Riccati solution): the model-based baseline then has no policy.
    """
    F, G, b = (np.asarray(x, dtype=np.float64) for x in (F, G, b))
    m = system.state_dim
    if F.shape != (m, m) or G.shape != (m, system.action_dim) or b.shape != (m,):
        raise ValueError(f"{system.name}: a model with F {F.shape}, G {G.shape}, b {b.shape} does not fit "
                         f"{m} states and {system.action_dim} actions")
    A, B = np.eye(m) + system.dt * F, system.dt * G
    u_eq = -np.linalg.lstsq(G, F @ system.goal + b, rcond=None)[0]
    return _solve(A, B, u_eq, system, "for the fitted model")


def lqr_policy(system: System, sigma, features: str = "state_bias", solution: LQRSolution | None = None
               ) -> LinearGaussianPolicy:
    """The LQR controller as a linear-Gaussian policy θ* over ``features``: the task's own
    (:func:`lqr`), or ``solution``'s (e.g. :func:`model_lqr`'s)."""
    sol = lqr(system) if solution is None else solution
    K = sol.K
    if features == "state_bias":
        theta = np.vstack([-K.T, (K @ system.goal + sol.u_eq)[None, :]])
    elif features == "state":
        if np.any(system.goal != 0) or np.any(sol.u_eq != 0):
            raise ValueError("features 'state' cannot express an LQR law around a non-zero goal; use 'state_bias'")
        theta = -K.T
    else:
        feature_map(features)
        raise ValueError(f"lqr_policy supports features 'state' and 'state_bias', got {features!r}")
    return LinearGaussianPolicy(theta, sigma, features)
