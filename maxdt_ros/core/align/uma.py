"""The paper's aligner: unsupervised manifold alignment of the trace states (Eq. 4-7).

The states are taken relative to each system's goal, and the mapping's offsets are the goals, so
goal maps to goal (with ``center=True`` UMA centres them once more on their means: the mapping then
maps mean to mean, and a warning says where the source goal lands).
"""

from __future__ import annotations

from . import AlignContext, Traces, _checks, register, with_defaults
from ..mapping import InterStateMapping
from ..uma import align as uma_align

#: the keys of ``params`` and their defaults (those of the transfer configs)
DEFAULTS = {"k": 4, "mu": 1.0, "d": None, "graph": "heat", "top_q": None, "scale": 1.0,
            "constraint": "joint", "center": False, "stride": 1}


@register("uma")
def align_uma(source: Traces, target: Traces, params: dict, context: AlignContext):
    p = with_defaults("uma", DEFAULTS, params)
    stride = int(p.pop("stride"))
    ss, ts = context.source_system, context.target_system
    g_s = _checks.goal(ss, source.states.shape[2])
    g_t = _checks.goal(ts, target.states.shape[2])
    Xs = source.state_points(stride) - g_s  # every trace, of any length
    Xt = target.state_points(stride) - g_t
    warnings: list[str] = []
    if isinstance(p["k"], int) and not isinstance(p["k"], bool):
        for X, side in ((Xs, "source"), (Xt, "target")):
            warnings += _checks.check_distinct("uma", X, side, p["k"] + 1, f"states (for k = {p['k']} neighbours)",
                                               want=4 * (p["k"] + 1))
    m = uma_align(Xs, Xt, source_domain=getattr(ss, "name", "source"),
                  target_domain=getattr(ts, "name", "target"), feature_map="state", **p)
    if p["center"] and (g_s.any() or g_t.any() or m.source_offset.any() or m.target_offset.any()):
        warnings.append("center=True: the mapping maps the source traces' mean to the target traces' mean, "
                        "not goal to goal")
    return InterStateMapping(m.chi_s, m.chi_s_pinv, m.alpha_s, m.alpha_t, source_offset=m.source_offset + g_s,
                             target_offset=m.target_offset + g_t, metadata={**m.metadata, "warnings": warnings})
