"""The paper's aligner: unsupervised manifold alignment of the trace states (Eq. 4-7)."""

from __future__ import annotations

from . import AlignContext, Traces, register, with_defaults
from ..uma import align as uma_align

#: the keys of ``params`` and their defaults (those of the transfer configs)
DEFAULTS = {"k": 4, "mu": 1.0, "d": None, "graph": "heat", "top_q": None, "scale": 1.0,
            "constraint": "joint", "center": False, "stride": 1}


@register("uma")
def align_uma(source: Traces, target: Traces, params: dict, context: AlignContext):
    p = with_defaults("uma", DEFAULTS, params)
    stride = int(p.pop("stride"))
    Xs = source.states[:, ::stride].reshape(-1, source.states.shape[2])
    Xt = target.states[:, ::stride].reshape(-1, target.states.shape[2])
    ss, ts = context.source_system, context.target_system
    return uma_align(Xs, Xt, source_domain=getattr(ss, "name", "source"),
                     target_domain=getattr(ts, "name", "target"), feature_map="state", **p)
