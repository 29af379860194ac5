"""Pluggable alignment (Phase I of Algorithm 1): one interface, one module per aligner.

``align(name, source, target, params, context) -> InterStateMapping``. ``source`` and ``target``
are :class:`Traces` (states with the actions that produced them, when known). ``context`` holds
what some aligners may use besides the traces: the two systems (names, dt, dims) and π*_S.
Every aligner records ``aligner`` and its parameters in the mapping's metadata, so a mapping
received over a topic or read from a bag says how it was made.

Trust: every mapping maps goal to goal (``source_offset`` / ``target_offset`` are the systems'
``goal``: y − g_T = χ_S (x − g_S); zero without systems). Before aligning, :func:`align` checks
that each state coordinate moves in the traces (:mod:`._checks`); each aligner checks what else it
needs (actions, distinct points, a well-conditioned fit). What makes a mapping impossible is a
``ValueError`` naming it; what makes it doubtful is a sentence in ``metadata["warnings"]`` (a list,
empty when nothing was found), which the alignment node logs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..mapping import InterStateMapping

__all__ = ["Traces", "AlignContext", "ALIGNERS", "register", "align", "aligner_names", "with_defaults"]


@dataclass
class Traces:
    """n trajectories: ``states`` (n, H+1, m) and, if known, ``actions`` (n, H, k)."""

    states: np.ndarray
    actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=np.float64)
        if self.states.ndim != 3:
            raise ValueError(f"traces: expected states of shape (n, H+1, m), got {self.states.shape}")
        if self.actions is not None:
            self.actions = np.asarray(self.actions, dtype=np.float64)
            n, h1 = self.states.shape[:2]
            if self.actions.ndim != 3 or self.actions.shape[:2] != (n, h1 - 1):
                raise ValueError(f"traces: actions of shape {self.actions.shape} do not fit states {self.states.shape}")


@dataclass
class AlignContext:
    """What an aligner may know besides the traces (all optional)."""

    source_system: Any = None
    target_system: Any = None
    source_policy: Any = None
    extra: dict = field(default_factory=dict)


AlignerFn = Callable[[Traces, Traces, dict, AlignContext], InterStateMapping]
ALIGNERS: dict[str, AlignerFn] = {}


def with_defaults(name: str, defaults: dict, params: dict) -> dict:
    """``params`` over the aligner's ``defaults``; an unknown key is an error naming the known ones."""
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ValueError(f"aligner {name}: unknown parameters {unknown}; known: {sorted(defaults)}")
    return {**defaults, **params}


def register(name: str):
    """Decorator: add an aligner under ``name``."""

    def deco(fn: AlignerFn) -> AlignerFn:
        ALIGNERS[name] = fn
        return fn

    return deco


def _load_builtin() -> None:
    from . import uma  # noqa: F401  (registers "uma")
    try:  # the other aligners are optional modules of this package
        from . import dynamics  # noqa: F401
    except ImportError:
        pass
    try:
        from . import gw  # noqa: F401
    except ImportError:
        pass
    try:
        from . import anchored  # noqa: F401
    except ImportError:
        pass


def aligner_names() -> list[str]:
    _load_builtin()
    return sorted(ALIGNERS)


def align(name: str, source: Traces, target: Traces, params: dict | None = None,
          context: AlignContext | None = None) -> InterStateMapping:
    """Learn χ_S with the aligner ``name`` (see :func:`aligner_names`)."""
    _load_builtin()
    if name not in ALIGNERS:
        raise ValueError(f"unknown aligner {name!r}; known: {', '.join(sorted(ALIGNERS))}")
    from . import _checks

    params = dict(params or {})
    context = context or AlignContext()
    ss, ts = context.source_system, context.target_system
    warnings = _checks.check_states(name, source.states, ss, "source")
    warnings += _checks.check_states(name, target.states, ts, "target")
    mapping = ALIGNERS[name](source, target, params, context)
    meta = dict(mapping.metadata)
    meta.setdefault("aligner", name)
    meta.setdefault("aligner_params", params)
    warnings += [w for w in meta.get("warnings", []) if w not in warnings]
    warnings += _checks.check_goal_map(mapping, _checks.goal(ss, source.states.shape[2]),
                                       _checks.goal(ts, target.states.shape[2]))
    meta["warnings"] = warnings
    return InterStateMapping(mapping.chi_s, mapping.chi_s_pinv, mapping.alpha_s, mapping.alpha_t,
                             source_offset=mapping.source_offset, target_offset=mapping.target_offset,
                             metadata=meta)
