"""Handing the source policy to the target directly: the mapped policy, the action map, the fit.

Algorithm 1 hands π*_S to the target only through reflected *states* (line 8 tracks them from a
random θ). These functions hand the policy itself over, as the inter-task mapping literature does
(Taylor, Stone & Liu 2007: χ_S and χ_A; Zhang et al. 2021 and Zhu et al. 2024: the source policy
run through a learned state and action correspondence):

``mapped_policy``
    a_T = C · π*_S(χ_S⁺ s_T): the source policy through the inverse state map and the action map
    C (k_T × k_S), with the mapping's offsets, or a target gain given outright (the gain a fitted
    target model needs to follow the reflection, when an aligner has no C).
``action_map``
    C for a mapping: the aligner's own (``metadata["action_map"]``: C = G_T⁺ χ G_S from the models
    it fitted), or, for a hand-made reference mapping, C = B_T⁺ χ B_S from the two tasks'
    linearisations at their goals (continuous-time input matrices B/dt): the action that gives
    the target the acceleration the mapped source action gives the source.
``fit_policy``
    θ by ridge least squares on (state, action) pairs: line 8's alternative to tracking PG when
    the reflected states come with the actions that follow them.
"""

from __future__ import annotations

import numpy as np

from .mapping import InterStateMapping
from .policy import LinearGaussianPolicy

__all__ = ["action_map", "reflection_gain", "mapped_policy", "fit_policy", "model_actions", "linear_gain", "task_scales"]


def linear_gain(policy: LinearGaussianPolicy, state_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, b) with π(s) = K s + b for a linear policy over ``state`` or ``state_bias`` features."""
    if policy.features not in ("state", "state_bias") or not policy.state_dim_ok(state_dim):
        raise ValueError(f"cannot read a linear gain from features {policy.features!r} with theta "
                         f"{policy.theta.shape} for {state_dim} states")
    K = policy.theta[:state_dim].T
    b = policy.theta[state_dim] if policy.features == "state_bias" else np.zeros(policy.action_dim)
    return K, b


def task_scales(system, state_dim: int | None = None, action_dim: int | None = None):
    """(state scale, action scale) of a task in the units it reports in: its start spread and its
    action limit (ones where the task has none). The pseudo-inverses of the hand-over are taken in
    these (:func:`~maxdt_ros.core.align._linear.scaled_pinv`), so that they do not depend on the units."""
    spread = getattr(system, "start_spread", None)
    limit = getattr(system, "action_limit", None)
    m = state_dim if state_dim is not None else (len(spread) if spread is not None else None)
    k = action_dim if action_dim is not None else (len(limit) if limit is not None else None)

    def _ok(v, n):
        if v is None or n is None:
            return None if n is None else np.ones(n)
        v = np.abs(np.asarray(v, dtype=np.float64)).reshape(-1)
        return v if v.shape == (n,) and np.all(v > 0) and np.all(np.isfinite(v)) else np.ones(n)

    return _ok(spread, m), _ok(limit, k)


def _continuous_input(system) -> np.ndarray:
    from .lqr import equilibrium_input, linearize

    _, B = linearize(system, u=equilibrium_input(system))
    return B / float(system.dt)


def action_map(mapping: InterStateMapping, source_system=None, target_system=None) -> np.ndarray | None:
    """C (k_T × k_S) for ``mapping``, or None where there is none.

    The aligner's ``metadata["action_map"]`` if it reports one; for a reference mapping
    (``metadata["kind"] == "reference"``, the oracle) C = B_T⁺ χ_S B_S from the linearisations
    at the goals (needs both systems). A null mapping (χ_S = 0) has C = 0.
    """
    meta = mapping.metadata
    if meta.get("action_map") is not None:
        C = np.asarray(meta["action_map"], dtype=np.float64)
    elif meta.get("kind") == "reference" and source_system is not None and target_system is not None:
        from .align._linear import scaled_pinv

        Bt = _continuous_input(target_system)
        st, at = task_scales(target_system, *Bt.shape)
        C = scaled_pinv(Bt, st, at) @ mapping.chi_s @ _continuous_input(source_system)
    else:
        return None
    if C.ndim != 2 or not np.all(np.isfinite(C)):
        raise ValueError(f"action map: expected a finite (k_T, k_S) matrix, got shape {C.shape}")
    return C


def reflection_gain(mapping: InterStateMapping) -> np.ndarray | None:
    """The target gain (k_T × m_T) an aligner reports for following its reflection, or None."""
    g = mapping.metadata.get("reflection_gain")
    if g is None:
        return None
    g = np.asarray(g, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != mapping.target_dim or not np.all(np.isfinite(g)):
        raise ValueError(f"reflection gain: expected a finite (k_T, {mapping.target_dim}) matrix, got {g.shape}")
    return g


def mapped_policy(source_policy: LinearGaussianPolicy, mapping: InterStateMapping, action_map=None, sigma=None,
                  *, gain=None) -> LinearGaussianPolicy:
    """The target policy a_T = C · π*_S(χ_S⁺ s_T), as a linear policy over ``state_bias`` features.

    With x = o_S + χ_S⁺ (y − o_T) (the mapping's offsets) and π*_S(x) = K x + b:
    a_T = C K χ_S⁺ y + C (K (o_S − χ_S⁺ o_T) + b). ``gain`` (k_T × m_T), if given instead of
    ``action_map``, is a target gain about the target offset: a_T = gain (y − o_T).
    ``sigma``: the target's exploration noise (default: the source policy's, if the action
    dims agree).
    """
    m_s, m_t = mapping.source_dim, mapping.target_dim
    if gain is not None:
        Kt = np.asarray(gain, dtype=np.float64)
        if Kt.shape[1] != m_t:
            raise ValueError(f"gain: expected {m_t} columns, got shape {Kt.shape}")
        bias = -Kt @ mapping.target_offset
    else:
        K, b = linear_gain(source_policy, m_s)
        C = np.eye(K.shape[0]) if action_map is None else np.asarray(action_map, dtype=np.float64)
        if C.ndim != 2 or C.shape[1] != K.shape[0]:
            raise ValueError(f"action map: expected shape (k_T, {K.shape[0]}), got {C.shape}")
        P = mapping.chi_s_pinv
        Kt = C @ K @ P
        bias = C @ (K @ (mapping.source_offset - P @ mapping.target_offset) + b)
    k_t = Kt.shape[0]
    if sigma is None:
        if k_t != source_policy.action_dim:
            raise ValueError("sigma: needed when the action dims differ")
        sigma = source_policy.sigma
    return LinearGaussianPolicy(np.vstack([Kt.T, bias[None, :]]), sigma, "state_bias")


def model_actions(states: np.ndarray, model, dt: float, system=None) -> np.ndarray:
    """The actions a linear target model ``ds/dt = F s + G a + b`` needs to follow ``states``
    (n, H+1, m): a_t = G⁺ ((s_{t+1} − s_t)/dt − F s_t − b), shape (n, H, k).

    G⁺ is the least squares in ``system``'s scales (:func:`task_scales`; raw units without one)."""
    from .align._linear import scaled_pinv

    s = np.asarray(states, dtype=np.float64)
    ds = (s[:, 1:] - s[:, :-1]) / float(dt)
    rhs = ds - s[:, :-1] @ np.asarray(model.F).T - np.asarray(model.b)
    G = np.asarray(model.G)
    rs, cs = task_scales(system, *G.shape) if system is not None else (None, None)
    return rhs @ scaled_pinv(G, rs, cs).T


def fit_policy(states: np.ndarray, actions: np.ndarray, sigma, features: str = "state_bias",
               ridge: float = 1e-6) -> LinearGaussianPolicy:
    """θ = argmin Σ ‖θᵀΦ(s_t) − a_t‖² + λ‖θ‖² over the pairs (states[:, t], actions[:, t]).

    ``states`` (n, H+1, m) or (n, H, m), ``actions`` (n, H, k). The ridge λ is relative to the
    features' mean square (per column), so it is scale-free; the bias column is not shrunk.
    Exact for actions that are a linear function of the states (e.g. an LQR's), up to λ.
    """
    s = np.asarray(states, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    if s.ndim != 3 or a.ndim != 3 or s.shape[0] != a.shape[0] or s.shape[1] < a.shape[1]:
        raise ValueError(f"fit: states (n, H+1, m) and actions (n, H, k) expected, got {s.shape} and {a.shape}")
    x = s[:, : a.shape[1]].reshape(-1, s.shape[2])
    y = a.reshape(-1, a.shape[2])
    ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(y), axis=1)
    if ok.sum() < 2:
        raise ValueError("fit: fewer than two finite (state, action) pairs")
    x, y = x[ok], y[ok]
    tmp = LinearGaussianPolicy.zeros(x.shape[1], y.shape[1], sigma, features)
    X = tmp.phi(x)
    scale = np.maximum(np.sqrt((X * X).mean(axis=0)), 1e-12)
    Xs = X / scale
    reg = np.full(X.shape[1], float(ridge) * Xs.shape[0])
    if features == "state_bias":
        reg[-1] = 0.0
    theta = np.linalg.solve(Xs.T @ Xs + np.diag(reg), Xs.T @ y) / scale[:, None]
    return LinearGaussianPolicy(theta, sigma, features)
