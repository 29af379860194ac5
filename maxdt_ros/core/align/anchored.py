"""Anchored alignment: a few user-given correspondences pin χ_S, a dynamics prior fills the rest.

``params["pairs"]`` is a list of entries, each one of:

- ``[source_coordinate, target_coordinate]`` or ``[source_coordinate, target_coordinate, scale]``:
  the target coordinate is ``scale`` (default 1) times the source coordinate, e.g.
  ``[theta, x, 1.0]`` — names (the systems' ``state_names``) or indices; ``scale`` may be
  ``"spread"`` (the ratio of the two coordinates' start spreads), as in the scenarios' ``oracle:``.
  It fixes the whole row of χ for that target coordinate; several entries naming one target
  coordinate add up.
- ``[[source_state...], [target_state...]]``: two corresponding states, χ (x − g_S) = y − g_T
  (g: the systems' goals; the mapping's offsets are the goals, so goal maps to goal).

In a YAML scenario::

    transfer:
      aligner: {name: anchored, pairs: [[x, theta, spread], [x_dot, theta_dot, spread]]}

χ minimises ``q(χ) + w ‖A vec χ − b‖²`` (constrained least squares by a penalty; A, b the
anchors): ``prior: dynamics`` (default) takes q from the ``dynamics`` aligner's criterion (its
options under ``dynamics:``), so the rows no anchor fixes are the ones that make the anchored motion
dynamically consistent in the target; ``prior: none`` takes q = a tiny ‖χ‖², so unanchored rows are
0 (a hand-coded inter-task mapping, Taylor, Stone & Liu 2007). This is the linear, constrained
counterpart of semi-supervised manifold alignment (Ham, Lee & Saul 2005): the correspondences fix
part of the map, the unlabelled data fix the rest.
"""

from __future__ import annotations

import numpy as np

from . import AlignContext, Traces, _checks, register, with_defaults
from ._linear import mapping_from_chi, start_std

DEFAULTS = {"pairs": None, "prior": "dynamics", "dynamics": None, "weight": 1e6}


def _coordinate(c, system, dim: int, side: str) -> int:
    if isinstance(c, str):
        names = list(getattr(system, "state_names", ()) or ())
        if c not in names:
            raise ValueError(f"aligner anchored: the {side} has no state {c!r}"
                             + (f"; states: {names}" if names else " (no system in the context to name states)"))
        return names.index(c)
    if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or not 0 <= int(c) < dim:
        raise ValueError(f"aligner anchored: {side} coordinate {c!r} is not a name or an index in [0, {dim})")
    return int(c)


def anchor_equations(pairs, m_s: int, m_t: int, source_system=None, target_system=None):
    """(A, b, normalised pairs): the anchors as linear equations A vec χ = b (vec column-major).

    A state pair (x, y) is taken relative to the systems' goals: χ (x − g_S) = y − g_T.
    """
    g_s, g_t = _checks.goal(source_system, m_s), _checks.goal(target_system, m_t)
    if not isinstance(pairs, (list, tuple)) or not pairs:
        raise ValueError("aligner anchored: 'pairs' must be a non-empty list of correspondences")
    rows: dict[int, np.ndarray] = {}
    states = []
    out = []
    for entry in pairs:
        if not isinstance(entry, (list, tuple)) or len(entry) not in (2, 3):
            raise ValueError(f"aligner anchored: a pair is [source, target] or [source, target, scale], got {entry!r}")
        if isinstance(entry[0], (list, tuple, np.ndarray)):
            if len(entry) != 2:
                raise ValueError(f"aligner anchored: a state pair is [source_state, target_state], got {entry!r}")
            x = np.asarray(entry[0], dtype=np.float64)
            y = np.asarray(entry[1], dtype=np.float64)
            if x.shape != (m_s,) or y.shape != (m_t,) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                raise ValueError(f"aligner anchored: a state pair needs {m_s} and {m_t} finite values, got {entry!r}")
            states.append((x, y))
            out.append([x.tolist(), y.tolist()])
            continue
        i = _coordinate(entry[0], source_system, m_s, "source")
        j = _coordinate(entry[1], target_system, m_t, "target")
        c = entry[2] if len(entry) == 3 else 1.0
        if c == "spread":
            if source_system is None or target_system is None:
                raise ValueError("aligner anchored: scale 'spread' needs both systems in the context")
            c = float(target_system.start_spread[j] / source_system.start_spread[i])
        try:
            c = float(c)
        except (TypeError, ValueError):
            raise ValueError(f"aligner anchored: scale must be a number or 'spread', got {entry[2]!r}") from None
        if not np.isfinite(c):
            raise ValueError(f"aligner anchored: scale must be finite, got {c!r}")
        rows.setdefault(j, np.zeros(m_s))[i] += c
        out.append([i, j, c])
    A, b = [], []
    for j, row in sorted(rows.items()):
        for col in range(m_s):  # χ[j, col] = row[col]
            e = np.zeros(m_t * m_s)
            e[j + col * m_t] = 1.0
            A.append(e)
            b.append(row[col])
    for x, y in states:  # χ (x − g_S) = y − g_T, i.e. ((x − g_S)ᵀ ⊗ I) vec χ = y − g_T
        A.extend(np.kron((x - g_s)[None, :], np.eye(m_t)))
        b.extend(y - g_t)
    return np.asarray(A), np.asarray(b), out


@register("anchored")
def align_anchored(source: Traces, target: Traces, params: dict, context: AlignContext):
    p = with_defaults("anchored", DEFAULTS, params)
    ss, ts = context.source_system, context.target_system
    m_s, m_t = source.states.shape[2], target.states.shape[2]
    A, b, pairs = anchor_equations(p["pairs"], m_s, m_t, ss, ts)
    n = m_s * m_t
    meta = {"prior": p["prior"], "pairs": pairs}
    if p["prior"] == "dynamics":
        from .dynamics import dynamics_objective

        obj = dynamics_objective(source, target, dict(p["dynamics"] or {}), context)
        T = np.kron(np.diag(obj["ds"]), np.diag(1.0 / obj["dt"]))  # vec χ̃ = T vec χ
        H = T.T @ obj["H"] @ T
        meta.update({"mode": obj["mode"], "select": obj["select"], "warnings": list(obj["warnings"])})
    elif p["prior"] == "none":
        H = np.eye(n)
    else:
        raise ValueError(f"aligner anchored: prior must be 'dynamics' or 'none', got {p['prior']!r}")
    # penalty form of the constrained least squares, both terms normalised to unit scale
    Hn = H / max(float(np.trace(H)) / n, 1e-300)
    an = max(float(np.trace(A.T @ A)) / n, 1e-300)
    w = float(p["weight"]) / an
    lhs = 0.5 * (Hn + Hn.T) + w * (A.T @ A)
    if p["prior"] == "none":
        lhs = 1e-9 * Hn + w * (A.T @ A)
    v = np.linalg.lstsq(lhs, w * (A.T @ b), rcond=None)[0]
    chi = v.reshape(m_t, m_s, order="F")
    if not np.any(chi):
        raise ValueError("aligner anchored: the anchors give χ = 0 (every pair has scale 0?)")
    meta["anchor_residual"] = float(np.linalg.norm(A @ v - b) / max(np.linalg.norm(b), 1e-300))
    meta.update({"source_domain": getattr(ss, "name", "source"), "target_domain": getattr(ts, "name", "target"),
                 "n_source": int(source.state_points().shape[0]),
                 "n_target": int(target.state_points().shape[0]),
                 "feature_map": "state", "procrustes": float("nan")})
    return mapping_from_chi(chi, meta, source_offset=_checks.goal(ss, m_s), target_offset=_checks.goal(ts, m_t),
                            source_scale=start_std(source, ss), target_scale=start_std(target, ts))
