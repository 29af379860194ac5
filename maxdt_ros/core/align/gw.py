"""Gromov-Wasserstein alignment: point correspondences from the two domains' distance structures
(POT's ``ot.gromov.gromov_wasserstein``), then χ_S by least squares on the coupling.

GW needs no shared coordinates: it couples source and target points so that pairwise distances
agree. A coupling T (n_S × n_T) gives the weighted least-squares map
``χ = argmin Σ_ij T_ij ‖y_j − χ x_i‖² = (Σ_ij T_ij y_j x_iᵀ)(Σ_i p_i x_i x_iᵀ)⁻¹``.
Known limit (measured, see the issue): GW is ambiguous up to isometries of the point clouds, and
densely sampled near-1-D trajectories have the same local geometry everywhere.

The least-squares map is fitted to the points relative to each system's goal, and the mapping's
offsets are the goals: goal maps to goal (the distances, and so the coupling, do not depend on it).
"""

from __future__ import annotations

import numpy as np

from . import AlignContext, Traces, _checks, register, with_defaults
from ._linear import mapping_from_chi, start_std

DEFAULTS = {"n_points": 200, "features": "state", "standardize": True, "loss": "square_loss",
            "epsilon": 0.0, "ridge": 1e-8, "seed": 0, "max_iter": 1000}


def _points(tr: Traces, features: str, dt: float, n: int, rng: np.random.Generator):
    """States (and their features for the distances), sub-sampled to ``n`` points without replacement."""
    if features == "state":
        x = tr.state_points()  # every trace, of any length
        f = x
    elif features == "state_delta":  # (s, (s′ − s)/dt): the local motion as well as the place
        x, _, x1 = tr.step_pairs()
        f = np.concatenate([x, (x1 - x) / dt], axis=1)
    else:
        raise ValueError(f"aligner gw: features must be 'state' or 'state_delta', got {features!r}")
    if x.shape[0] > n:
        idx = np.sort(rng.choice(x.shape[0], size=n, replace=False))
        x, f = x[idx], f[idx]
    return x, f


def _distances(f: np.ndarray, standardize: bool) -> np.ndarray:
    if standardize:
        f = (f - f.mean(axis=0)) / np.maximum(f.std(axis=0), 1e-12)
    sq = (f * f).sum(axis=1)
    D = np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * f @ f.T, 0.0))
    return D / max(float(D.max()), 1e-300)


@register("gw")
def align_gw(source: Traces, target: Traces, params: dict, context: AlignContext):
    try:
        import ot
    except ImportError:
        raise ValueError("aligner gw needs POT (pip install pot; `make venv` installs it)") from None
    p = with_defaults("gw", DEFAULTS, params)
    rng = np.random.default_rng(int(p["seed"]))
    ss, ts = context.source_system, context.target_system
    xs, fs = _points(source, p["features"], float(getattr(ss, "dt", 1.0) or 1.0), int(p["n_points"]), rng)
    xt, ft = _points(target, p["features"], float(getattr(ts, "dt", 1.0) or 1.0), int(p["n_points"]), rng)
    warnings = []
    for x, side in ((xs, "source"), (xt, "target")):
        warnings += _checks.check_distinct("gw", x, side, 2, "points", want=2 * (x.shape[1] + 1))
    g_s, g_t = _checks.goal(ss, xs.shape[1]), _checks.goal(ts, xt.shape[1])
    C1, C2 = _distances(fs, p["standardize"]), _distances(ft, p["standardize"])
    a = np.full(xs.shape[0], 1.0 / xs.shape[0])
    b = np.full(xt.shape[0], 1.0 / xt.shape[0])
    if float(p["epsilon"]) > 0:
        T = ot.gromov.entropic_gromov_wasserstein(C1, C2, a, b, loss_fun=p["loss"], epsilon=float(p["epsilon"]),
                                                  max_iter=int(p["max_iter"]))
    else:
        # a fixed start (the independent coupling) keeps the result deterministic
        T = ot.gromov.gromov_wasserstein(C1, C2, a, b, loss_fun=p["loss"], G0=np.outer(a, b),
                                         max_iter=int(p["max_iter"]))
    T = np.asarray(T, dtype=np.float64)
    xs, xt = xs - g_s, xt - g_t  # χ (x − g_S) ≈ y − g_T
    Sxx = (xs * T.sum(axis=1)[:, None]).T @ xs
    Syx = xt.T @ T.T @ xs
    scale = max(float(np.trace(Sxx)) / xs.shape[1], 1e-300)
    chi = np.linalg.solve(Sxx + float(p["ridge"]) * scale * np.eye(xs.shape[1]), Syx.T).T
    gw_cost = float(np.sum(ot.gromov.gwloss(*ot.gromov.init_matrix(C1, C2, a, b, p["loss"])[:3], T)))
    meta = {"source_domain": getattr(ss, "name", "source"), "target_domain": getattr(ts, "name", "target"),
            "n_source": int(xs.shape[0]), "n_target": int(xt.shape[0]), "feature_map": p["features"],
            "gw_cost": gw_cost, "procrustes": float("nan"), "warnings": warnings}
    if not np.all(np.isfinite(chi)) or not np.any(chi):
        raise ValueError("aligner gw: the coupling gave no usable least-squares map")
    return mapping_from_chi(chi, meta, source_offset=g_s, target_offset=g_t,
                            source_scale=start_std(source, ss), target_scale=start_std(target, ts))
