"""What an aligner needs from the traces, checked by name: excitation, distinct points, conditioning, goals.

A check either raises ``ValueError`` naming what is missing (the aligner cannot produce a mapping
from these traces) or returns warnings, short sentences that :func:`maxdt_ros.core.align.align`
carries in ``mapping.metadata["warnings"]`` (a list of strings; the alignment node logs them).
Coordinates are named by the systems' ``state_names`` / ``action_names`` (indices without a system).

Thresholds are relative to the task's own scales (start spread, action limit), so they do not
depend on units: a coordinate whose trace standard deviation is 0 (below 1e-9 of its scale) was
never excited; one below 1e-3 of it barely was.
"""

from __future__ import annotations

import numpy as np

__all__ = ["goal", "state_label", "action_label", "check_states", "check_actions", "check_distinct",
           "check_fit", "check_goal_map", "check_goal_region", "NEVER", "WEAK", "ILL_CONDITIONED", "FAR"]

#: a coordinate whose standard deviation is at most this fraction of its scale never moved
NEVER = 1e-9
#: ... and at most this fraction: it barely moved (a warning)
WEAK = 1e-3
#: a least-squares design whose (column-scaled) condition number exceeds this is ill-conditioned
ILL_CONDITIONED = 1e6
#: a position coordinate whose median distance from the goal exceeds this many start half-widths sits far
#: from it (a hinge measured from hanging: 31 for the cart-pole's θ at π; the test robots' excitation: under 3)
FAR = 10.0


def goal(system, dim: int) -> np.ndarray:
    """The system's goal state (zeros without a system or a goal)."""
    g = getattr(system, "goal", None)
    if g is None:
        return np.zeros(dim)
    g = np.asarray(g, dtype=np.float64)
    return g if g.shape == (dim,) else np.zeros(dim)


def _label(system, attr: str, i: int, kind: str, side: str) -> str:
    names = list(getattr(system, attr, ()) or ())
    return f"{side} {kind} {names[i]!r}" if i < len(names) else f"{side} {kind} {i}"


def state_label(system, i: int, side: str) -> str:
    return _label(system, "state_names", i, "state", side)


def action_label(system, i: int, side: str) -> str:
    return _label(system, "action_names", i, "action", side)


def _scale(values: np.ndarray, reference) -> np.ndarray:
    """Per-coordinate scale: the task's ``reference`` where positive, else the values' magnitude (≥ 1)."""
    mag = np.maximum(np.abs(values).max(axis=0) if values.size else np.zeros(values.shape[1]), 1.0)
    if reference is None:
        return mag
    ref = np.asarray(reference, dtype=np.float64)
    if ref.shape != mag.shape:
        return mag
    return np.where(ref > 0, ref, mag)


def check_states(aligner: str, states: np.ndarray, system, side: str) -> list[str]:
    """Each state coordinate of one domain's traces must move; a constant one is named (warning).

    Raises when no coordinate moves (there is nothing to align).
    """
    x = np.asarray(states, dtype=np.float64).reshape(-1, states.shape[-1])
    sd = x.std(axis=0)
    scale = _scale(x, getattr(system, "start_spread", None))
    never = [i for i in range(x.shape[1]) if sd[i] <= NEVER * scale[i]]
    if len(never) == x.shape[1]:
        raise ValueError(f"aligner {aligner}: no {side} state coordinate moves in the traces (every standard "
                         f"deviation 0 over {x.shape[0]} states): nothing to align")
    out = []
    for i in never:
        out.append(f"{state_label(system, i, side)} never excited (std {sd[i]:.3g} over {x.shape[0]} states): "
                   f"the mapping cannot place it")
    for i in range(x.shape[1]):
        if i not in never and sd[i] <= WEAK * scale[i]:
            out.append(f"{state_label(system, i, side)} barely excited (std {sd[i]:.3g}, scale {scale[i]:.3g})")
    return out


def check_actions(aligner: str, actions, system, side: str, why: str, partial: str) -> list[str]:
    """Each action coordinate should be excited (after saturation, as the simulator applies it).

    Raises naming them when none is (``why``: what the aligner cannot do then); one that is not, while
    others are, is a warning (``partial``: what it costs), e.g. a rotor a random θ holds at its limit.
    """
    if actions is None:
        raise ValueError(f"aligner {aligner}: needs the {side} traces' actions ({why}); got states only")
    a = np.asarray(actions, dtype=np.float64).reshape(-1, actions.shape[-1])
    limit = getattr(system, "action_limit", None)
    if limit is not None:
        a = np.clip(a, -np.asarray(limit), np.asarray(limit))
    sd = a.std(axis=0)
    scale = _scale(a, limit)
    never = [i for i in range(a.shape[1]) if sd[i] <= NEVER * scale[i]]

    def held(i: int) -> str:
        v = float(a[0, i]) if a.size else 0.0
        at = " (saturated at its limit)" if limit is not None and abs(abs(v) - float(np.asarray(limit)[i])) <= 1e-12 \
            else ""
        return f"std {sd[i]:.3g}, held at {v:.3g}{at} over {a.shape[0]} steps"

    if never and len(never) == a.shape[1]:
        names = ", ".join(action_label(system, i, side) for i in never)
        raise ValueError(f"aligner {aligner}: {names} never excited ({held(never[0])}): {why}; sample the {side} "
                         f"traces with a policy that moves the actuators (exploration noise σ > 0, a random θ)")
    out = [f"{action_label(system, i, side)} never excited ({held(i)}): {partial}" for i in never]
    out += [f"{action_label(system, i, side)} barely excited (std {sd[i]:.3g}, action limit {scale[i]:.3g})"
            for i in range(a.shape[1]) if i not in never and sd[i] <= WEAK * scale[i]]
    return out


def check_distinct(aligner: str, points: np.ndarray, side: str, need: int, what: str, want: int | None = None
                   ) -> list[str]:
    """At least ``need`` distinct rows of ``points`` (raises otherwise); fewer than ``want``: a warning."""
    p = np.asarray(points, dtype=np.float64)
    n = int(np.unique(p, axis=0).shape[0]) if p.size else 0
    if n < need:
        raise ValueError(f"aligner {aligner}: only {n} distinct {side} {what} in the traces, needs at least {need}")
    if want is not None and n < want:
        return [f"only {n} distinct {side} {what} (fewer than {want}): the fit is barely determined"]
    return []


def check_fit(aligner: str, model, labels: list[str], side: str) -> list[str]:
    """A warning when the dynamics fit's design is ill-conditioned, naming its least-determined regressor."""
    cond = getattr(model, "cond", None)
    if cond is None or not cond > ILL_CONDITIONED:  # inf (a zero column) is ill-conditioned too
        return []
    i = int(getattr(model, "weakest", -1))
    who = labels[i] if 0 <= i < len(labels) else "a regressor"
    return [f"{side} dynamics fit ill-conditioned (condition number {cond:.3g}): {who} is nearly a combination "
            f"of the other regressors, its coefficients are a guess"]


def check_goal_map(mapping, source_goal: np.ndarray, target_goal: np.ndarray) -> list[str]:
    """A warning when the mapping does not take the source goal to the target goal (and back)."""
    out = []
    scale = max(float(np.abs(target_goal).max(initial=0.0)), 1.0)
    err = float(np.abs(mapping.to_target(source_goal) - target_goal).max())
    if err > 1e-9 * scale:
        out.append(f"the mapping takes the source goal to {np.round(mapping.to_target(source_goal), 6).tolist()}, "
                   f"not the target goal {target_goal.tolist()} (off by {err:.3g})")
    return out


def _rates(names) -> set[int]:
    names = list(names)
    return {names.index(n + suf) for n in names for suf in ("_dot", "_rate") if n + suf in names}


def check_goal_region(states: np.ndarray, system, side: str) -> list[str]:
    """Warnings, by coordinate, for recorded states in another convention than the task's: a position
    coordinate whose median distance from the goal is over :data:`FAR` start half-widths (a joint whose
    zero is not the task's: a hinge measured from hanging), and an angle that jumps by about a period
    (2π) between consecutive states (wrapped inside the traces: about ±π from where it should be)."""
    x = np.asarray(states, dtype=np.float64)
    if system is None or x.ndim != 3 or x.shape[2] != len(getattr(system, "state_names", ()) or ()):
        return []
    m = x.shape[2]
    g = goal(system, m)
    half = np.asarray(getattr(system, "start_spread", np.zeros(m)), dtype=np.float64)
    out = []
    flat = x.reshape(-1, m)
    flat = flat[np.all(np.isfinite(flat), axis=1)]  # traces of any length: the NaN padding left out
    if not flat.size:
        return []
    angles = list(getattr(system, "angle_indices", ()) or ())
    periods = list(getattr(system, "angle_periods", ()) or ())
    rates = _rates(system.state_names)
    for i in range(m):
        if i in rates or not half.shape == (m,) or half[i] <= 0:
            continue
        med = float(np.median(np.abs(flat[:, i] - g[i])))
        if med > FAR * half[i]:
            out.append(f"{state_label(system, i, side)} sits far from the task's goal: median |{system.state_names[i]}"
                       f" - {g[i]:.6g}| = {med:.3g} ({med / half[i]:.3g} start half-widths of {half[i]:.3g}); is the "
                       f"recorded zero the task's (an offset: --joints <joint>:offset=<its reading at the goal>)?")
    for j, i in enumerate(angles):
        period = float(periods[j]) if j < len(periods) else 2 * np.pi
        d = np.abs(np.diff(x[:, :, i], axis=1))
        jumps = int(np.sum(d > 0.5 * period))
        if jumps:
            out.append(f"{state_label(system, i, side)} jumps by about {period:.3g} (a full turn) in {jumps} of "
                       f"{d.size} steps: the angle is wrapped inside the traces, about ±{0.5 * period:.3g} from the "
                       f"task's goal {g[i]:.6g}; is the recorded zero or sign the task's (--joints "
                       f"<joint>:offset=...:sign=-1)?")
    return out
