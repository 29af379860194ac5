"""Message <-> ndarray, in one place.

Every ``float64[]`` field of the generated messages is an ``array.array('d')``. The fast paths
(measured on this machine, 4096 doubles): ``array.array('d').frombytes(memoryview(x).cast('B'))``
≈ 1.2 µs to fill a field from a C-contiguous float64 array (assigning the ndarray itself makes the
setter iterate element by element: ~200 µs), and ``np.frombuffer(field, float64)`` ≈ 1 µs to read
one back (a copy is taken so the array outlives the message). Every decoder checks the sizes the
message claims against the data it carries and raises :class:`ConversionError` naming the field.

**Every check of what a node takes in lives here** (issue 19): sizes against the data (each size
at most :data:`MAX_DIM`, so that an empty array claiming ``n = 0, horizon = 2^32 - 1`` is refused,
not reshaped), iterations that fit an int64 (:data:`MAX_ITERATION`, as bags store them), values
finite and within :data:`MAX_ABS_TRACE` (traces: past ~1e154 the aligners' squared distances
overflow) or :data:`MAX_ABS_STATE` (reset states: no task starts near it; a simulator also refuses
a start whose first step is not finite), the JSON of a simulator ``description``
(:func:`parse_description`) and learning progress (:func:`progress_to_dict` with ``expect``).
``test/test_fuzz.py`` throws malformed messages of every kind at every node's inputs.

Conventions are those of the .msg files in ``msg_defs/msg``: row-major arrays, ``n`` environments
or trajectories, ``m`` state dims, ``k`` action dims, ``H`` steps.
"""

from __future__ import annotations

import array
import json
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from maxdt_interfaces.msg import (CommandBatch, InterStateMapping as MappingMsg, LearningProgress,
                                  PolicyParameters, StateBatch, TrajectoryBatch)
from maxdt_interfaces.srv import Reset

from ..core.mapping import InterStateMapping
from .nodes.simulator_params import MAX_BATCH  # the simulator's batch_size parameter has the same bound
from ..core.pg import Rollouts
from ..core.policy import LinearGaussianPolicy

__all__ = [
    "ConversionError",
    "f64",
    "from_f64",
    "states_to_msg",
    "msg_to_states",
    "actions_to_msg",
    "msg_to_actions",
    "reset_request",
    "request_to_states",
    "TrajectoryData",
    "trajectories_to_msg",
    "msg_to_trajectories",
    "mapping_to_msg",
    "msg_to_mapping",
    "policy_to_msg",
    "msg_to_policy",
    "progress_to_msg",
    "progress_to_dict",
    "parse_description",
    "check_batch_size",
    "check_trace_states",
    "MAX_DIM",
    "MAX_ITERATION",
    "MAX_ABS_TRACE",
    "MAX_ABS_STATE",
    "MAX_BATCH",
    "MAX_TEXT",
    "PROGRESS_PHASES",
]

#: no size field of a message (n, horizon, m, k, ...) may exceed this (2^24): larger claims are
#: refused before any array is shaped (an empty array "of" 2^32 x 2^32 states is not reshaped)
MAX_DIM = 1 << 24
#: iterations are uint64 on the wire; bags and numpy store them as int64
MAX_ITERATION = (1 << 63) - 1
#: the largest |value| of a trace state accepted for alignment (squared distances stay finite)
MAX_ABS_TRACE = 1e100
#: the largest |value| of a reset state a simulator accepts
MAX_ABS_STATE = 1e6
#: the longest string field taken from a message (role, phase, system, ...)
MAX_TEXT = 256
#: the phases a learner's LearningProgress may carry
PROGRESS_PHASES = ("source", "transfer_init", "target", "baseline", "done")


class ConversionError(ValueError):
    """A message does not hold what its size fields claim (or an array has the wrong shape)."""


# --------------------------------------------------------------------------- float64[] fields


def f64(x) -> array.array:
    """A ``float64[]`` field value from anything array-like (one copy for float64 input)."""
    a = np.ascontiguousarray(x, dtype=np.float64)
    out = array.array("d")
    if a.size:
        out.frombytes(memoryview(a.reshape(-1)).cast("B"))
    return out


def from_f64(values, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A float64 ndarray of ``shape`` from a ``float64[]`` field; the size must match exactly."""
    for d in shape:
        if not 0 <= d <= MAX_DIM:
            raise ConversionError(f"{what}: shape {shape}: each size must be in [0, {MAX_DIM}]")
    want = math.prod(shape)
    if isinstance(values, array.array) and values.typecode == "d":
        arr = np.frombuffer(values, dtype=np.float64) if len(values) else np.empty(0)
    else:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if arr.size != want:
        raise ConversionError(f"{what}: expected {want} values for shape {shape}, got {arr.size}")
    return arr.reshape(shape).copy()


def _finite_within(x: np.ndarray, bound: float, what: str) -> None:
    """Every value of ``x`` finite and of magnitude at most ``bound`` (else a ConversionError naming one)."""
    ok = np.isfinite(x) & (np.abs(x) <= bound)
    if not ok.all():
        bad = tuple(int(i) for i in np.argwhere(~ok)[0])
        raise ConversionError(f"{what}: value {float(x[bad])!r} at index {bad} is not finite or exceeds "
                              f"{bound:g} in magnitude")


def check_trace_states(states: np.ndarray, what: str = "traces") -> np.ndarray:
    """Trace states an aligner can take: finite and at most :data:`MAX_ABS_TRACE` in magnitude."""
    _finite_within(np.asarray(states), MAX_ABS_TRACE, what)
    return states


def _text(value: str, what: str) -> str:
    if len(value) > MAX_TEXT:
        raise ConversionError(f"{what}: {len(value)} characters, at most {MAX_TEXT}")
    return value


def check_batch_size(n: int, what: str = "batch") -> int:
    """``n`` environments: 1 <= n <= MAX_BATCH."""
    if not 1 <= n <= MAX_BATCH:
        raise ConversionError(f"{what}: n = {n}: must be in [1, {MAX_BATCH}]")
    return n


def _stamp(msg, stamp) -> None:
    if stamp is not None:
        msg.header.stamp = stamp


def _dims(x: np.ndarray, ndim: int, what: str) -> np.ndarray:
    if x.ndim != ndim:
        raise ConversionError(f"{what}: expected a {ndim}-D array, got shape {x.shape}")
    return x


# --------------------------------------------------------------------------- states and commands


def states_to_msg(states, *, episode_id: int = 0, step: int = 0, state_names: Sequence[str] = (),
                  stamp=None, frame_id: str = "", msg: StateBatch | None = None) -> StateBatch:
    """A StateBatch of ``states`` (n, m). Pass ``msg`` to refill one message (no allocation)."""
    s = _dims(np.asarray(states, dtype=np.float64), 2, "states")
    n, m = s.shape
    if state_names and len(state_names) != m:
        raise ConversionError(f"state_names: {len(state_names)} names for {m} state dims")
    out = StateBatch() if msg is None else msg
    _stamp(out, stamp)
    out.header.frame_id = frame_id
    out.episode_id = int(episode_id)
    out.step = int(step)
    out.n = n
    out.m = m
    if msg is None or list(out.state_names) != list(state_names):
        out.state_names = list(state_names)
    out.states = f64(s)
    return out


def msg_to_states(msg: StateBatch, m: int | None = None, state_names: Sequence[str] | None = None) -> np.ndarray:
    """The (n, m) states of a StateBatch; ``m``/``state_names`` (optional) must match the message."""
    if m is not None and msg.m != m:
        raise ConversionError(f"StateBatch.m = {msg.m}, expected {m}")
    if state_names is not None and msg.state_names and list(msg.state_names) != list(state_names):
        raise ConversionError(f"StateBatch.state_names = {list(msg.state_names)}, expected {list(state_names)}")
    if msg.state_names and len(msg.state_names) != msg.m:
        raise ConversionError(f"StateBatch: {len(msg.state_names)} state_names for m = {msg.m}")
    return from_f64(msg.states, (msg.n, msg.m), "StateBatch.states")


def actions_to_msg(actions, *, episode_id: int, step: int, stamp=None,
                   msg: CommandBatch | None = None) -> CommandBatch:
    """A lock-step CommandBatch answering the StateBatch (episode_id, step)."""
    a = _dims(np.asarray(actions, dtype=np.float64), 2, "actions")
    out = CommandBatch() if msg is None else msg
    _stamp(out, stamp)
    out.episode_id = int(episode_id)
    out.step = int(step)
    out.n, out.k = a.shape
    out.actions = f64(a)
    return out


def msg_to_actions(msg: CommandBatch, k: int | None = None, n: int | None = None) -> np.ndarray:
    """The (n, k) actions of a CommandBatch, checked against the expected ``k`` and ``n``."""
    if k is not None and msg.k != k:
        raise ConversionError(f"CommandBatch.k = {msg.k}, expected {k} actions per environment")
    if n is not None and msg.n != n:
        raise ConversionError(f"CommandBatch.n = {msg.n}, expected a batch of {n}")
    return from_f64(msg.actions, (msg.n, msg.k), "CommandBatch.actions")


def reset_request(initial_states, episode_id: int) -> Reset.Request:
    s = _dims(np.asarray(initial_states, dtype=np.float64), 2, "initial_states")
    req = Reset.Request()
    req.episode_id = int(episode_id)
    req.n, req.m = s.shape
    req.initial_states = f64(s)
    return req


def request_to_states(req: Reset.Request, m: int | None = None) -> np.ndarray:
    """The (n, m) start states of a Reset request: sizes checked, every value finite and at most
    :data:`MAX_ABS_STATE` in magnitude."""
    if m is not None and req.m != m:
        raise ConversionError(f"Reset.m = {req.m}, expected {m} state dims")
    if req.n < 1:
        raise ConversionError(f"Reset.n = {req.n}: at least one environment is needed")
    check_batch_size(req.n, "Reset")
    states = from_f64(req.initial_states, (req.n, req.m), "Reset.initial_states")
    _finite_within(states, MAX_ABS_STATE, "Reset.initial_states")
    return states


# --------------------------------------------------------------------------- trajectories


@dataclass
class TrajectoryData:
    """The content of a TrajectoryBatch as arrays (see the .msg for the meaning of each field)."""

    states: np.ndarray  # (n, H+1, m)
    actions: np.ndarray  # (n, H, k)
    rewards: np.ndarray  # (n, H)
    lengths: np.ndarray  # (n,) valid lengths <= H
    domain: str = ""
    system: str = ""
    role: str = ""
    iteration: int = 0
    state_names: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return self.states.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    def rollouts(self) -> Rollouts:
        return Rollouts(self.states, self.actions, self.rewards)


def trajectories_to_msg(ro: Rollouts | TrajectoryData, *, domain: str = "", system: str = "", role: str = "",
                        state_names: Sequence[str] = (), iteration: int = 0, lengths=None,
                        stamp=None) -> TrajectoryBatch:
    """A TrajectoryBatch of rollouts (states (n, H+1, m), actions (n, H, k), rewards (n, H))."""
    if isinstance(ro, TrajectoryData):
        domain, system, role = domain or ro.domain, system or ro.system, role or ro.role
        state_names, iteration = state_names or ro.state_names, iteration or ro.iteration
        lengths = ro.lengths if lengths is None else lengths
    s = _dims(np.asarray(ro.states, dtype=np.float64), 3, "states")
    a = _dims(np.asarray(ro.actions, dtype=np.float64), 3, "actions")
    r = _dims(np.asarray(ro.rewards, dtype=np.float64), 2, "rewards")
    n, h1, m = s.shape
    h = h1 - 1
    if a.shape[:2] != (n, h) or r.shape != (n, h):
        raise ConversionError(f"trajectories: states {s.shape}, actions {a.shape}, rewards {r.shape} disagree "
                              f"(expected actions ({n}, {h}, k) and rewards ({n}, {h}))")
    if state_names and len(state_names) != m:
        raise ConversionError(f"state_names: {len(state_names)} names for {m} state dims")
    lens = np.full(n, h, dtype=np.int64) if lengths is None else np.asarray(lengths, dtype=np.int64).reshape(-1)
    if lens.shape != (n,) or np.any(lens < 0) or np.any(lens > h):
        raise ConversionError(f"lengths: expected {n} values in [0, {h}], got {lens.tolist()}")
    msg = TrajectoryBatch()
    _stamp(msg, stamp)
    msg.domain, msg.system, msg.role = str(domain), str(system), str(role)
    msg.n, msg.horizon, msg.m, msg.k = n, h, m, a.shape[2]
    msg.state_names = list(state_names)
    msg.lengths = array.array("I", lens.astype(np.uint32).tobytes())
    msg.states = f64(s)
    msg.actions = f64(a)
    msg.rewards = f64(r)
    msg.iteration = int(iteration)
    return msg


def msg_to_trajectories(msg: TrajectoryBatch, *, traces: bool = False) -> TrajectoryData:
    """The arrays of a TrajectoryBatch, every size checked against the data. ``traces``: also what
    an alignment needs (n >= 1 and m >= 1, full-length traces, finite states within
    :data:`MAX_ABS_TRACE`)."""
    n, h, m, k = msg.n, msg.horizon, msg.m, msg.k
    for name, v in (("n", n), ("horizon + 1", h + 1), ("m", m), ("k", k)):
        if v > MAX_DIM:
            raise ConversionError(f"TrajectoryBatch.{name} = {v}: more than {MAX_DIM}")
    if msg.iteration > MAX_ITERATION:
        raise ConversionError(f"TrajectoryBatch.iteration = {msg.iteration}: must be <= {MAX_ITERATION} (int64)")
    if traces and (n < 1 or m < 1):
        raise ConversionError(f"TrajectoryBatch: empty batch (n = {n}, m = {m})")
    for name in ("domain", "system", "role"):
        _text(getattr(msg, name), f"TrajectoryBatch.{name}")
    if msg.state_names and len(msg.state_names) != m:
        raise ConversionError(f"TrajectoryBatch: {len(msg.state_names)} state_names for m = {m}")
    lengths = np.asarray(msg.lengths, dtype=np.int64)
    if lengths.size == 0:
        lengths = np.full(n, h, dtype=np.int64)
    if lengths.shape != (n,) or np.any(lengths > h):
        raise ConversionError(f"TrajectoryBatch.lengths: expected {n} values <= {h}, got "
                              f"{lengths[:8].tolist()}{' ...' if lengths.size > 8 else ''} ({lengths.size} values)")
    if traces and np.any(lengths != h):
        raise ConversionError("padded traces (lengths < horizon) are not supported by the alignment")
    data = TrajectoryData(
        states=from_f64(msg.states, (n, h + 1, m), "TrajectoryBatch.states"),
        actions=from_f64(msg.actions, (n, h, k), "TrajectoryBatch.actions"),
        rewards=from_f64(msg.rewards, (n, h), "TrajectoryBatch.rewards"),
        lengths=lengths,
        domain=msg.domain,
        system=msg.system,
        role=msg.role,
        iteration=int(msg.iteration),
        state_names=list(msg.state_names),
    )
    if traces:
        check_trace_states(data.states, "TrajectoryBatch.states")
    return data


# --------------------------------------------------------------------------- mapping


def _meta(meta: dict, key: str, default):
    v = meta.get(key, default)
    return default if v is None else v


def mapping_to_msg(mapping: InterStateMapping, stamp=None) -> MappingMsg:
    """The InterStateMapping message of a core mapping (arrays exactly, metadata where a field exists)."""
    meta = mapping.metadata
    msg = MappingMsg()
    _stamp(msg, stamp)
    msg.source_domain = str(_meta(meta, "source_domain", ""))
    msg.target_domain = str(_meta(meta, "target_domain", ""))
    msg.source_dim = mapping.source_dim
    msg.target_dim = mapping.target_dim
    msg.d = mapping.latent_dim
    msg.k = int(_meta(meta, "k", 0))
    msg.mu = float(_meta(meta, "mu", float("nan")))
    msg.chi_s = f64(mapping.chi_s)
    msg.chi_s_pinv = f64(mapping.chi_s_pinv)
    msg.alpha_s = f64(mapping.alpha_s)
    msg.alpha_t = f64(mapping.alpha_t)
    msg.source_offset = f64(mapping.source_offset)
    msg.target_offset = f64(mapping.target_offset)
    msg.procrustes = float(_meta(meta, "procrustes", float("nan")))
    msg.feature_map = str(_meta(meta, "feature_map", ""))
    msg.n_source_points = int(_meta(meta, "n_source", 0))
    msg.n_target_points = int(_meta(meta, "n_target", 0))
    msg.aligner = str(_meta(meta, "aligner", ""))
    msg.metadata_json = json.dumps(meta, allow_nan=True, sort_keys=True)
    return msg


def msg_to_mapping(msg: MappingMsg) -> InterStateMapping:
    """The core mapping of an InterStateMapping message (dims checked; empty offsets are zero)."""
    ms, mt, d = msg.source_dim, msg.target_dim, msg.d
    if ms < 1 or mt < 1 or d < 1:
        raise ConversionError(f"InterStateMapping: source_dim {ms}, target_dim {mt} and d {d} must be >= 1")
    so = from_f64(msg.source_offset, (ms,), "InterStateMapping.source_offset") if len(msg.source_offset) else None
    to = from_f64(msg.target_offset, (mt,), "InterStateMapping.target_offset") if len(msg.target_offset) else None
    if msg.metadata_json:  # the whole metadata, as written by mapping_to_msg
        try:
            meta = json.loads(msg.metadata_json)
        except ValueError as exc:
            raise ConversionError(f"InterStateMapping.metadata_json: not JSON ({exc})") from None
        if not isinstance(meta, dict):
            raise ConversionError("InterStateMapping.metadata_json: not a JSON object")
    else:
        meta = _fields_metadata(msg, ms, mt, d)
    return InterStateMapping(
        from_f64(msg.chi_s, (mt, ms), "InterStateMapping.chi_s"),
        from_f64(msg.chi_s_pinv, (ms, mt), "InterStateMapping.chi_s_pinv"),
        from_f64(msg.alpha_s, (ms, d), "InterStateMapping.alpha_s"),
        from_f64(msg.alpha_t, (mt, d), "InterStateMapping.alpha_t"),
        source_offset=so,
        target_offset=to,
        metadata=meta,
    )


def _fields_metadata(msg: MappingMsg, ms: int, mt: int, d: int) -> dict:
    """The metadata of a message without metadata_json (an older publisher): its typed fields."""
    meta = {
        "source_domain": msg.source_domain,
        "target_domain": msg.target_domain,
        "source_dim": ms,
        "target_dim": mt,
        "d": d,
        "k": int(msg.k),
        "mu": float(msg.mu),
        "procrustes": float(msg.procrustes),
        "feature_map": msg.feature_map,
        "n_source": int(msg.n_source_points),
        "n_target": int(msg.n_target_points),
    }
    if msg.aligner:
        meta["aligner"] = msg.aligner
    return meta


# --------------------------------------------------------------------------- policy, progress


def policy_to_msg(policy: LinearGaussianPolicy, *, system: str = "", role: str = "", iteration: int = 0,
                  stamp=None) -> PolicyParameters:
    msg = PolicyParameters()
    _stamp(msg, stamp)
    msg.system, msg.role, msg.iteration = str(system), str(role), int(iteration)
    msg.n_features, msg.k = policy.theta.shape
    msg.theta = f64(policy.theta)
    msg.sigma = f64(policy.sigma)
    msg.feature_map = policy.features
    return msg


def msg_to_policy(msg: PolicyParameters) -> LinearGaussianPolicy:
    theta = from_f64(msg.theta, (msg.n_features, msg.k), "PolicyParameters.theta")
    sigma = from_f64(msg.sigma, (msg.k,), "PolicyParameters.sigma")
    return LinearGaussianPolicy(theta, sigma, msg.feature_map or "state_bias")


def progress_to_msg(*, role: str, phase: str, iteration: int, total_iterations: int, mean_return: float,
                    std_return: float, eval_return: float = float("nan"), wall_time: float = 0.0,
                    stamp=None) -> LearningProgress:
    msg = LearningProgress()
    _stamp(msg, stamp)
    msg.role, msg.phase = str(role), str(phase)
    msg.iteration, msg.total_iterations = int(iteration), int(total_iterations)
    msg.mean_return, msg.std_return = float(mean_return), float(std_return)
    msg.eval_return, msg.wall_time = float(eval_return), float(wall_time)
    return msg


def progress_to_dict(msg: LearningProgress, expect: dict | None = None) -> dict:
    """A LearningProgress as a dict. ``expect``: refuse (ConversionError) what the learner of that
    role cannot have sent: ``{"role": r, "totals": {phase: total_iterations}}``; the phase must be
    one of :data:`PROGRESS_PHASES`, its total the expected one (where ``totals`` names the phase),
    1 <= iteration <= total and a finite wall time (returns may be NaN or inf: a diverging rollout's)."""
    if expect is not None:
        role, totals = expect["role"], expect.get("totals") or {}
        if msg.role != role:
            raise ConversionError(f"LearningProgress.role = {msg.role[:MAX_TEXT]!r}, expected {role!r}")
        if msg.phase not in PROGRESS_PHASES:
            raise ConversionError(f"LearningProgress.phase = {msg.phase[:MAX_TEXT]!r}: expected one of "
                                  f"{', '.join(PROGRESS_PHASES)}")
        if totals and msg.phase not in totals:
            raise ConversionError(f"LearningProgress.phase = {msg.phase!r}: a {role} learner reports "
                                  f"{', '.join(totals)}")
        want = totals.get(msg.phase)
        if want is not None and msg.total_iterations != want:
            raise ConversionError(f"LearningProgress: {msg.phase} total_iterations = {msg.total_iterations}, "
                                  f"expected {want}")
        if not (1 <= msg.iteration or msg.total_iterations == 0) or msg.iteration > msg.total_iterations \
                or msg.total_iterations > MAX_DIM:
            raise ConversionError(f"LearningProgress: iteration {msg.iteration} of {msg.total_iterations}")
        if not (math.isfinite(msg.wall_time) and msg.wall_time >= 0):
            raise ConversionError(f"LearningProgress.wall_time = {msg.wall_time!r}")
    return {
        "role": msg.role,
        "phase": msg.phase,
        "iteration": int(msg.iteration),
        "total_iterations": int(msg.total_iterations),
        "mean_return": float(msg.mean_return),
        "std_return": float(msg.std_return),
        "eval_return": float(msg.eval_return),
        "wall_time": float(msg.wall_time),
    }


# --------------------------------------------------------------------------- description


def parse_description(text: str) -> dict:
    """A simulator's ``description`` (std_msgs/String JSON) as a dict, or ConversionError: it must be
    a JSON object naming the ``system`` (a string) with ``state_names`` a list of strings if given
    (what :func:`maxdt_ros.ros.ros_env.compare_description` reads)."""
    if len(text) > 1 << 20:
        raise ConversionError(f"description: {len(text)} characters, more than a simulator writes")
    try:
        desc = json.loads(text)
    except ValueError as exc:
        raise ConversionError(f"description: not JSON ({exc})") from None
    if not isinstance(desc, dict):
        raise ConversionError(f"description: a JSON {type(desc).__name__}, expected an object")
    if not isinstance(desc.get("system"), str):
        raise ConversionError("description: no 'system' name")
    names = desc.get("state_names", [])
    if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
        raise ConversionError("description: 'state_names' is not a list of strings")
    params = desc.get("parameters", {})
    if not isinstance(params, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               for v in params.values()):
        raise ConversionError("description: 'parameters' is not a mapping of numbers")
    for key in ("dt", "substeps"):
        if key in desc and (isinstance(desc[key], bool) or not isinstance(desc[key], (int, float))):
            raise ConversionError(f"description: {key!r} is not a number")
    if "action_limit" in desc:
        lim = desc["action_limit"]
        if not isinstance(lim, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                for v in lim):
            raise ConversionError("description: 'action_limit' is not a list of numbers")
    if "instance" in desc and not isinstance(desc["instance"], str):
        raise ConversionError("description: 'instance' is not a string")
    return desc
