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

__all__ = ["Traces", "AlignContext", "ALIGNERS", "register", "align", "aligner_names", "with_defaults", "check_dt", "DEFAULT_ALIGNER"]


@dataclass
class Traces:
    """n trajectories: ``states`` (n, H+1, m) and, if known, ``actions`` (n, H, k).

    ``dt``: the step they are sampled at, if known (a robot's bag resampled onto ``--target-dt``);
    :func:`align` refuses traces whose ``dt`` is not their task's (the fits divide by the task's dt).

    ``lengths`` (n,): traces of any length (short episodes, the ends of cut segments): trace i has
    ``lengths[i]`` steps (``lengths[i] + 1`` states); what lies beyond is padding (NaN), which every
    aligner and fit leaves out (:meth:`ragged` builds them; None: every trace has H steps).
    """

    states: np.ndarray
    actions: np.ndarray | None = None
    dt: float | None = None
    lengths: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.dt is not None:
            self.dt = float(self.dt)
            if not (np.isfinite(self.dt) and self.dt > 0):
                raise ValueError(f"traces: dt must be a positive number of seconds, got {self.dt!r}")
        self.states = np.asarray(self.states, dtype=np.float64)
        if self.states.ndim != 3:
            raise ValueError(f"traces: expected states of shape (n, H+1, m), got {self.states.shape}")
        if self.actions is not None:
            self.actions = np.asarray(self.actions, dtype=np.float64)
            n, h1 = self.states.shape[:2]
            if self.actions.ndim != 3 or self.actions.shape[:2] != (n, h1 - 1):
                raise ValueError(f"traces: actions of shape {self.actions.shape} do not fit states {self.states.shape}")
        if self.lengths is not None:
            n, h1 = self.states.shape[:2]
            L = np.asarray(self.lengths)
            if L.shape != (n,) or not np.all((L >= 1) & (L <= h1 - 1)) or not np.all(L == np.round(L)):
                raise ValueError(f"traces: lengths must be {n} whole numbers of steps in 1..{h1 - 1}, got "
                                 f"{np.asarray(self.lengths).tolist()}")
            self.lengths = L.astype(np.intp)
            if np.all(self.lengths == h1 - 1):
                self.lengths = None  # every trace whole: the plain case
            else:
                self.states = self.states.copy()
                self.states[~self.state_mask()] = np.nan
                if self.actions is not None:
                    self.actions = self.actions.copy()
                    self.actions[~self.step_mask()] = np.nan

    @classmethod
    def ragged(cls, states, actions=None, dt: float | None = None) -> "Traces":
        """Traces of any lengths from lists: ``states[i]`` (H_i+1, m), ``actions[i]`` (H_i, k), H_i ≥ 1;
        padded to the longest with NaN (``lengths`` says where each ends)."""
        states = [np.asarray(x, dtype=np.float64) for x in states]
        if not states or any(x.ndim != 2 or x.shape[0] < 2 or x.shape[1] != states[0].shape[1] for x in states):
            raise ValueError("traces: expected a non-empty list of (H_i+1, m) state arrays with H_i >= 1 and one m")
        h1 = max(x.shape[0] for x in states)
        S = np.full((len(states), h1, states[0].shape[1]), np.nan)
        for i, x in enumerate(states):
            S[i, :x.shape[0]] = x
        A = None
        if actions is not None:
            actions = [np.asarray(a, dtype=np.float64) for a in actions]
            if len(actions) != len(states) or any(a.ndim != 2 or a.shape[0] != x.shape[0] - 1
                                                  for a, x in zip(actions, states)):
                raise ValueError("traces: actions[i] must be (H_i, k) for states[i] (H_i+1, m)")
            A = np.full((len(states), h1 - 1, actions[0].shape[1]), np.nan)
            for i, a in enumerate(actions):
                A[i, :a.shape[0]] = a
        return cls(S, A, dt=dt, lengths=np.array([x.shape[0] - 1 for x in states]))

    def step_mask(self) -> np.ndarray:
        """(n, H): True where step t -> t+1 of trace i is data (all True without ``lengths``)."""
        n, h1 = self.states.shape[:2]
        if self.lengths is None:
            return np.ones((n, h1 - 1), dtype=bool)
        return np.arange(h1 - 1)[None, :] < self.lengths[:, None]

    def state_mask(self) -> np.ndarray:
        """(n, H+1): True where state t of trace i is data."""
        n, h1 = self.states.shape[:2]
        if self.lengths is None:
            return np.ones((n, h1), dtype=bool)
        return np.arange(h1)[None, :] <= self.lengths[:, None]

    def state_points(self, stride: int = 1) -> np.ndarray:
        """Every ``stride``-th state of every trace as rows (N, m), the padding left out."""
        m = self.states.shape[2]
        x = self.states[:, ::stride]
        if self.lengths is None:
            return x.reshape(-1, m)
        return x[self.state_mask()[:, ::stride]]

    def step_pairs(self):
        """(s_t, a_t or None, s_{t+1}) of every step, as rows, the padding left out."""
        m = self.states.shape[2]
        s0, s1 = self.states[:, :-1], self.states[:, 1:]
        a = self.actions
        if self.lengths is None:
            return (s0.reshape(-1, m), None if a is None else a.reshape(-1, a.shape[2]), s1.reshape(-1, m))
        mask = self.step_mask()
        return s0[mask], None if a is None else a[mask], s1[mask]


@dataclass
class AlignContext:
    """What an aligner may know besides the traces (all optional)."""

    source_system: Any = None
    target_system: Any = None
    source_policy: Any = None
    extra: dict = field(default_factory=dict)


#: the one aligner used wherever nothing names one: the scenarios' transfer.aligner,
#: ``TransferConfig.aligner``, ``maxdt align`` and the alignment node's ``aligner`` parameter. It fits
#: each domain's dynamics from (s, a, s′); the paper's ``uma`` stays available by name
#: (``aligner: uma``, ``--aligner uma``, ``-p aligner:=uma``) and as the row ``paper``
DEFAULT_ALIGNER = "dynamics"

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


def check_dt(traces: Traces, system, side: str) -> None:
    """ValueError when ``traces`` are sampled at another step than ``system.dt``.

    The fits divide each step's change by the task's dt: traces resampled onto 0.04 s aligned with a
    task of 0.02 s give a model exactly 2x too fast (and, on the test cart-pole robot, an action map
    1.7x off), silently. One dt from the data to the fit to the policy: build the task with the
    traces' dt (``maxdt align --target-dt`` does), or resample onto the task's."""
    dt_sys = getattr(system, "dt", None)
    if traces.dt is None or not dt_sys:
        return
    if abs(traces.dt - float(dt_sys)) > 1e-9 * max(traces.dt, float(dt_sys)):
        r = traces.dt / float(dt_sys)
        how = f"{r:.3g}x too fast" if r > 1 else f"{1 / r:.3g}x too slow"
        raise ValueError(f"{side} traces are sampled every {traces.dt:g} s, the {side} task "
                         f"{getattr(system, 'name', '')}'s dt is {float(dt_sys):g} s: its fitted model would run "
                         f"{how}; give the task dt = {traces.dt:g} s or resample the traces onto {float(dt_sys):g} s")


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
    for tr, sys_, side in ((source, ss, "source"), (target, ts, "target")):
        check_dt(tr, sys_, side)
    warnings = _checks.check_states(name, source.state_points(), ss, "source")
    warnings += _checks.check_states(name, target.state_points(), ts, "target")
    warnings += _checks.check_goal_region(source.states, ss, "source")
    warnings += _checks.check_goal_region(target.states, ts, "target")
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
