"""Shared linear algebra of the model-based aligners: fitted linear dynamics, quadratic forms over
vec χ, the scale rule and the sign convention.

vec is column-major (``vec(X)[i + j*m_T] = X[i, j]``), so ``vec(A X B) = (Bᵀ ⊗ A) vec(X)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import Traces
from ..mapping import InterStateMapping

__all__ = ["LinearModel", "fit_dynamics", "vec", "unvec", "flip_sign", "fix_scale", "mapping_from_chi",
           "frob_distance", "start_std", "state_std", "scaled_pinv", "PINV_RCOND"]

#: χ_S⁺ ignores directions that χ_S maps with less than this fraction of its largest gain, measured in
#: the tasks' own scales (:func:`scaled_pinv`: start spreads), never in the units a robot reports in
PINV_RCOND = 1e-2

_FLOOR = 1e-9


@dataclass
class LinearModel:
    """``ds/dt ≈ F s + G a + b``, fitted by least squares; ``rms`` is the residual's RMS per state.

    ``cond``: condition number of the column-scaled design [s, a, 1]; ``weakest``: the index of the
    regressor (states, then actions, then the bias) that dominates its least-determined direction.
    """

    F: np.ndarray
    G: np.ndarray | None
    b: np.ndarray
    rms: np.ndarray
    samples: int
    cond: float | None = None
    weakest: int | None = None


def vec(X: np.ndarray) -> np.ndarray:
    return np.asarray(X).reshape(-1, order="F")


def unvec(v: np.ndarray, rows: int, cols: int) -> np.ndarray:
    return np.asarray(v).reshape(rows, cols, order="F")


def _step(system) -> float:
    dt = getattr(system, "dt", None)
    return float(dt) if dt else 1.0


def fit_dynamics(traces: Traces, system=None, *, use_actions: bool = True, bias: bool = True,
                 ridge: float = 1e-8, region: float | None = None) -> LinearModel:
    """Least squares ``(s′ − s)/dt ≈ F s + G a (+ b)`` over every step of ``traces``.

    ``dt`` is ``system.dt`` (the control step the traces were sampled at; 1 without a system).
    Actions are saturated to ``system.action_limit`` first, as the simulator applies them.
    ``use_actions=False`` fits the closed-loop map ``F`` of the policy that produced the traces.
    A small ridge (relative to the regressors' scale) keeps a rank-deficient design solvable.

    ``region``: fit only the steps whose state lies within ``region`` start half-widths of the goal
    in every coordinate (:func:`start_std`; at least 4 samples per regressor, the closest ones):
    random-policy traces of an unstable target leave the region where it is near-linear, and a
    global fit over a falling pole or a tumbling quadrotor is not the model at the goal.

    The regression is on s − goal (better conditioned for a goal off the origin); ``b`` is returned
    for the raw state, ``ds/dt ≈ F s + G a + b``.
    """
    if not isinstance(traces, Traces):
        traces = Traces(traces.states, getattr(traces, "actions", None))
    m = traces.states.shape[2]
    x, a_all, x1 = traces.step_pairs()  # every step, of traces of any length
    y = (x1 - x) / _step(system)
    sel = None
    goal = np.asarray(getattr(system, "goal", None) if getattr(system, "goal", None) is not None else np.zeros(m),
                      dtype=np.float64)
    if region is not None:
        half = start_std(traces, system) * np.sqrt(3.0)
        z = np.max(np.abs(x - goal) / half, axis=1)
        need = 4 * (m + (traces.actions.shape[2] if use_actions and traces.actions is not None else 0) + 1)
        sel = z <= float(region)
        if sel.sum() < min(need, z.size):
            sel = np.zeros(z.size, dtype=bool)
            sel[np.argsort(z, kind="stable")[:min(need, z.size)]] = True
        x, y = x[sel], y[sel]
    cols = [x - goal]
    k = 0
    if use_actions:
        if traces.actions is None:
            raise ValueError("the dynamics fit needs the traces' actions (Traces.actions is None)")
        a = a_all
        if sel is not None:
            a = a[sel]
        limit = getattr(system, "action_limit", None)
        if limit is not None:
            a = np.clip(a, -np.asarray(limit), np.asarray(limit))
        cols.append(a)
        k = a.shape[1]
    if bias:
        cols.append(np.ones((x.shape[0], 1)))
    X = np.concatenate(cols, axis=1)
    scale = np.maximum(np.sqrt((X * X).mean(axis=0)), _FLOOR)  # column scaling: a well-posed ridge
    Xs = X / scale
    A = Xs.T @ Xs + ridge * Xs.shape[0] * np.eye(Xs.shape[1])
    W = np.linalg.solve(A, Xs.T @ y) / scale[:, None]
    F = W[:m].T
    G = W[m:m + k].T if use_actions else None
    if bias:
        b = W[m + k] - F @ goal
    else:  # the model through the goal: ds/dt = F (s − g) + G a
        b = -(F @ goal) if np.any(goal) else np.zeros(m)
    rms = np.sqrt(((y - X @ W) ** 2).mean(axis=0))
    _, sv, Vt = np.linalg.svd(Xs / np.sqrt(Xs.shape[0]), full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return LinearModel(F=F, G=G, b=b, rms=rms, samples=int(x.shape[0]), cond=cond,
                       weakest=int(np.argmax(np.abs(Vt[-1]))))


def state_std(traces: Traces) -> np.ndarray:
    """Per-coordinate standard deviation of every trace state (floored)."""
    s = traces.state_points() if isinstance(traces, Traces) else traces.states.reshape(-1, traces.states.shape[2])
    sd = s.std(axis=0)
    return np.maximum(sd, max(float(sd.max()), 1.0) * 1e-6)


def start_std(traces: Traces, system=None) -> np.ndarray:
    """Spread of the start states: the task's (uniform on goal ± start_spread) if known, else the traces'."""
    spread = getattr(system, "start_spread", None)
    if spread is not None and np.all(np.asarray(spread) > 0):
        return np.asarray(spread, dtype=np.float64) / np.sqrt(3.0)
    s0 = traces.states[:, 0]
    sd = s0.std(axis=0) if s0.shape[0] > 1 else np.abs(s0[0])
    return np.maximum(sd, max(float(np.max(sd)), 1.0) * 1e-6)


def scaled_pinv(M: np.ndarray, row_scale=None, col_scale=None, rcond: float | None = None) -> np.ndarray:
    """M⁺ computed in scaled coordinates: ``D_c pinv(D_r⁻¹ M D_c, rcond) D_r⁻¹``.

    M maps column-space vectors (typical size ``col_scale``) to row-space vectors (``row_scale``).
    A plain pseudo-inverse weighs its least squares and cuts its small singular values in raw
    units, so a coordinate reported in mm instead of m (a 1000× larger entry) decides what is cut;
    in scaled coordinates the cut and the least squares are relative to each coordinate's own size
    and the result is equivariant under a change of units, order or sign of either side
    (M → P_r M P_c⁻¹ gives M⁺ → P_c M⁺ P_r⁻¹ for signed, scaled permutations P whose scales the
    given scales follow). ``None``: scale 1. ``rcond`` None: the exact pseudo-inverse (numpy's default).
    """
    M = np.asarray(M, dtype=np.float64)
    r = np.ones(M.shape[0]) if row_scale is None else np.asarray(row_scale, dtype=np.float64)
    c = np.ones(M.shape[1]) if col_scale is None else np.asarray(col_scale, dtype=np.float64)
    if r.shape != (M.shape[0],) or c.shape != (M.shape[1],) or not (np.all(r > 0) and np.all(c > 0)):
        raise ValueError(f"scaled_pinv: expected positive scales of lengths {M.shape}, got {r.shape} and {c.shape}")
    Ms = M / r[:, None] * c[None, :]
    P = np.linalg.pinv(Ms) if rcond is None else np.linalg.pinv(Ms, rcond=rcond)
    return P * c[:, None] / r[None, :]


def flip_sign(chi: np.ndarray) -> np.ndarray:
    """Deterministic sign (scikit-learn's ``svd_flip`` rule): the largest-magnitude entry is positive.

    χ and −χ reflect the same trajectories (χ e^{Ft} χ⁺ is invariant to a non-zero scalar), so
    the sign only has to be reproducible.
    """
    flat = chi.reshape(-1, order="F")
    i = int(np.argmax(np.abs(flat)))
    return -chi if flat[i] < 0 else chi


def fix_scale(chi: np.ndarray, source_spread: np.ndarray, target_spread: np.ndarray) -> tuple[np.ndarray, float]:
    """Scale χ so that χ⁺ maps the target start distribution into the source's start spread.

    The reflection of a linear source is invariant to χ's scale, but π*_S acts on a nonlinear
    source in the region it was trained on: with the returned χ no source coordinate of χ⁺ y₀
    spreads more than the source's own start states (the largest ratio of standard deviations is 1).
    Returns (scaled χ, factor).
    """
    pinv = scaled_pinv(chi, target_spread, source_spread, PINV_RCOND)  # the χ_S⁺ the mapping will have
    cov = (pinv * target_spread**2) @ pinv.T  # cov of χ⁺ y₀, y₀ with independent coordinates
    ratio = np.sqrt(np.maximum(np.diag(cov), 0.0)) / source_spread
    r = float(ratio.max())
    if not np.isfinite(r) or r <= 0:
        return chi, 1.0
    return chi * r, r  # χ⁺ scales by 1/r


def mapping_from_chi(chi: np.ndarray, metadata: dict, source_offset=None, target_offset=None, *,
                     source_scale=None, target_scale=None) -> InterStateMapping:
    """An InterStateMapping with χ_S = ``chi``, χ_S⁺ = pinv χ_S, and a latent factorisation.

    ``source_offset`` / ``target_offset`` (the goals): y − g_T = χ (x − g_S), so goal maps to goal.

    χ_S⁺ is the pseudo-inverse cut at :data:`PINV_RCOND` in the tasks' own scales
    (``source_scale`` / ``target_scale``, the aligners pass :func:`start_std`; see
    :func:`scaled_pinv`): a direction χ_S maps with under 1 % of its largest gain, start box to
    start box, is no correspondence, and inverting it would send target start states hundreds of
    times out of the source's range (measured: entries of 500-800 in χ_S⁺ from entries of 0.002 in
    χ_S, and a reflection far outside the source's start box). In raw units the cut depended on
    the units a robot reports in: a cart-pole reporting the cart in mm had its angle coordinates cut
    and its mapped policy ignored the pole angle (cp_to_cp quick, dev seed 1000: success 0, 1.0 in SI).
    The latent factorisation is unchanged (the raw SVD).

    α_s, α_t come from the thin SVD χ = U Σ Vᵀ (d = rank): α_s = V, α_t = pinv(Σ Uᵀ)ᵀ … chosen so
    that pinv(α_tᵀ) α_sᵀ = χ and embed_source(x) = Vᵀx, embed_target(y) = Σ⁻¹Uᵀy agree on
    y = χ x: both give the latent coordinates of the shared subspace.
    """
    chi = np.asarray(chi, dtype=np.float64)
    m_t, m_s = chi.shape
    U, s, Vt = np.linalg.svd(chi, full_matrices=False)
    tol = max(chi.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0)
    d = max(int((s > tol).sum()), 1)
    U, s, Vt = U[:, :d], np.maximum(s[:d], tol if tol > 0 else 1.0), Vt[:d]
    alpha_s = Vt.T  # (m_S, d)
    alpha_t = U / s  # (m_T, d): pinv(alpha_tᵀ) = U diag(s), so pinv(alpha_tᵀ) alpha_sᵀ = χ
    meta = {"source_dim": m_s, "target_dim": m_t, "d": d, **metadata}
    pinv = scaled_pinv(chi, target_scale, source_scale, PINV_RCOND)
    return InterStateMapping(chi, pinv, alpha_s, alpha_t, metadata=meta,
                             source_offset=source_offset, target_offset=target_offset)


def frob_distance(chi: np.ndarray, reference: np.ndarray) -> float:
    """Relative Frobenius distance after the best scalar multiple: min_c ‖cχ − R‖_F / ‖R‖_F."""
    a, r = np.asarray(chi).ravel(), np.asarray(reference).ravel()
    na, nr = float(a @ a), float(r @ r)
    if nr == 0:
        return float("nan")
    if na == 0:
        return 1.0
    cos2 = min(float(a @ r) ** 2 / (na * nr), 1.0)
    return float(np.sqrt(max(1.0 - cos2, 0.0)))
