"""Traces from a foreign robot's bag: its state topic and its command topic as they were recorded.

A robot that is not one of this package's simulators publishes ``sensor_msgs/JointState`` (or
``sensor_msgs/Imu``, or the package's ``StateBatch``) at its own rate and takes
``std_msgs/Float64MultiArray`` commands (the ros2_control forward-command convention). A bag of
it (the package's recorder, ``ros2 bag record``) holds both topics at whatever rates they had.
:func:`robot_traces` turns that into what an aligner takes: ``(n, H+1, m)`` states and
``(n, H, k)`` actions on the task's time step.

**State.** :class:`StateMap` says how a message becomes the task's state vector: for JointState,
a joint name per position coordinate of the task (``joints=['cart', 'pole']`` for the cart-pole's
x and theta; the velocity coordinates ``x_dot`` / ``theta_dot`` come from the same joints'
``velocity``), or one ``joint.position`` / ``joint.velocity`` per state coordinate
(``state_map``); joints are looked up by name, so their order in the message does not matter.
For Imu: roll, pitch, yaw from the orientation quaternion (ZYX) and their rates from the body
rates (the inverse of the simulator's conversion). The controller node uses the same class on
live messages, so a recorded and a live state are the same numbers.

**Time.** The robot's time is its messages' ``header.stamp`` (its own clock, which may run faster
than the wall: a simulator's sim time), the receive time where a stamp is zero. Commands carry
no stamp: the action of the step from state i to state i+1 is the last command the bag received
before state i+1 (what the robot held while it integrated that step).

**Command delay.** A robot may apply a command one or more of its periods after it arrives (its
control loop runs before it reads its command topic; a busy executor): then the command held
over step i -> i+1 is the one received before state i+1-d. ``command_delay`` gives d in state
periods (negative: the bag received the commands d periods late, e.g. a recorder that took the
robot's state first); unset, d in -``max_delay``..``max_delay`` is estimated as the one whose linear model
``ds/dt ≈ F s + G a + b`` fits the uncut steps near the goal best. (Checked against the test
attitude robot's own physics on a bag recorded at load 14: d = 0 reproduced 1,432 of 1,649 steps
exactly, d = 1 192, d = 2 25; the estimate was 0.)

**Command changes.** Whether a command that arrived within a fraction of a period of a state
acted on the step before or after it is a race the bag cannot settle (measured on the test's
attitude robot at load 14: 11 % of all steps, about half the steps at a change, had the command
of the neighbouring step). With ``resolve_switches`` (default) each change is placed on the step,
of the bag's and its two neighbours, where a linear model fitted on the certain steps (away from
any change) predicts the robot clearly best (under half the bag's placement's residual; near the
goal only, where the model holds).

**Efforts.** A robot whose JointState reports the applied effort (``effort_joints``: the joints
whose effort is the action, e.g. ``['cart']``) gives exact actions: the effort in state i+1 is the
action of step i -> i+1, and no command timing is needed (measured on the test cart-pole robot at
load 16: 12 % of its steps had a command the command topic's timing could not place within two
steps: the recorder received it late).

**Resampling.** Each segment (see below) is put on a grid of the task's ``dt`` from its first
state: states linearly interpolated (angles unwrapped first), actions the time average of the
held command over each grid step (exact for a piecewise-constant command, whatever the rates).

**Cuts.** A trace never spans a *gap* (no state for more than ``gap_factor`` times the median
state period), a *reset* (the robot's clock going back, or a position jump that its velocities
do not explain: more than ``reset_tolerance`` start half-widths of the task between two
messages), a stretch before the first command, a *frozen* stretch (the same state twice: a robot
that is not running), or the ends of the *excitation segment*
(``start_time`` / ``end_time``, seconds of robot time from the first state). Each segment is cut
into non-overlapping traces of ``horizon`` steps; what is left over at a segment's end is dropped.

Errors are :class:`BagError` naming the bag and the topic, joint or field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from .errors import BagError
from .reader import _reader, iter_messages

__all__ = ["StateMap", "StateMapError", "RobotTraces", "robot_traces", "read_robot_series", "JOINT_STATE_TYPE",
           "IMU_TYPE", "STATE_BATCH_TYPE", "COMMAND_TYPE", "STATE_TYPES", "transfer_from_robot", "euler_rates"]

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
IMU_TYPE = "sensor_msgs/msg/Imu"
STATE_BATCH_TYPE = "maxdt_interfaces/msg/StateBatch"
COMMAND_TYPE = "std_msgs/msg/Float64MultiArray"
#: the short kind of each state message type
STATE_TYPES = {JOINT_STATE_TYPE: "joint_state", IMU_TYPE: "imu", STATE_BATCH_TYPE: "state_batch"}

#: what an Imu gives, by name: Euler angles (ZYX), their rates, and the body rates p, q, r
IMU_FIELDS = ("roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate", "p", "q", "r")


class StateMapError(ValueError):
    """A state message that does not give the task's state: names the joint or field."""


def _velocity_partner(names: Sequence[str], i: int) -> int | None:
    """The index of the coordinate that is the rate of ``names[i]`` (``x`` -> ``x_dot``), else None."""
    for suffix in ("_dot", "_rate"):
        if names[i] + suffix in names:
            return list(names).index(names[i] + suffix)
    return None


def _position_coordinates(names: Sequence[str]) -> list[int]:
    rates = {j for i in range(len(names)) for j in [_velocity_partner(names, i)] if j is not None}
    return [i for i in range(len(names)) if i not in rates]


def euler_rates(roll: float, pitch: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """ZYX Euler-angle rates from body rates (the inverse of the simulator's ``body_rates``)."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    if abs(cp) < 1e-9:
        cp = math.copysign(1e-9, cp)
    tp = math.sin(pitch) / cp
    return (p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp)


def _euler(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw of a unit quaternion."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _split_entries(entries) -> list[str]:
    """``['cart:x,pole:theta:offset=pi']`` or ``['cart:x', 'pole:theta']`` -> one string per entry."""
    out = []
    for e in entries or ():
        out += [p.strip() for p in str(e).split(",") if p.strip()]
    return out


def _suffix(entry: str, parts: Sequence[str]) -> tuple[float, float, float]:
    """``offset=V``, ``sign=±1``, ``scale=V`` of one entry: (offset, sign, scale); StateMapError naming it."""
    from ..core.systems.observe import parse_number

    out = {"offset": 0.0, "sign": 1.0, "scale": 1.0}
    for part in parts:
        key, eq, val = part.partition("=")
        if not eq or key not in out:
            raise StateMapError(f"entry {entry!r}: {part!r} is not offset=<value>, sign=<+1|-1> or scale=<value>")
        try:
            v = parse_number(val, f"entry {entry!r}: {key}")
        except ValueError as exc:
            raise StateMapError(str(exc)) from None
        if key == "sign" and v not in (1.0, -1.0):
            raise StateMapError(f"entry {entry!r}: sign must be 1 or -1, got {val!r}")
        if key == "scale" and v == 0.0:
            raise StateMapError(f"entry {entry!r}: scale must be non-zero, got {val!r}")
        out[key] = v
    return out["offset"], out["sign"], out["scale"]


class StateMap:
    """How one state message becomes the task's state vector (m values, in the task's order).

    ``kind``: ``joint_state``, ``imu`` or ``state_batch``. ``sources``: one entry per state
    coordinate: ``(joint, "position" | "velocity")`` for JointState, an :data:`IMU_FIELDS` name
    for Imu; unused for StateBatch. Build one with :meth:`for_task`.

    Each coordinate is ``gain × (raw − offset)`` (``gains`` / ``offsets``, default 1 and 0: a
    joint's ``sign`` times its ``scale``; a rate takes its joint's gain, no offset), then every
    angle coordinate of ``wrap`` (index -> (centre, period)) is wrapped into centre ± period/2:
    a hinge that reads 0 hanging and ±π upright, counted the other way, becomes the task's θ
    about its goal (``pole:offset=pi:sign=-1``), with no jump at the goal.
    """

    def __init__(self, kind: str, state_names: Sequence[str], sources: Sequence, topic: str = "", *,
                 gains=None, offsets=None, wrap: dict | None = None) -> None:
        if kind not in STATE_TYPES.values():
            raise ValueError(f"state message kind must be one of {', '.join(STATE_TYPES.values())}, got {kind!r}")
        self.kind = kind
        self.state_names = list(state_names)
        self.m = len(self.state_names)
        self.sources = list(sources)
        self.topic = topic
        self.gains = np.ones(self.m) if gains is None else np.asarray(gains, dtype=np.float64)
        self.offsets = np.zeros(self.m) if offsets is None else np.asarray(offsets, dtype=np.float64)
        self.wrap = dict(wrap or {})
        self._affine = bool(np.any(self.gains != 1.0) or np.any(self.offsets != 0.0))
        self._gains_l, self._offsets_l = self.gains.tolist(), self.offsets.tolist()
        self._names_key = None  # the JointState name list the index below was built for
        self._index: list[tuple[int, str]] = []

    @classmethod
    def for_task(cls, kind: str, state_names: Sequence[str], *, joints: Sequence[str] | None = None,
                 state_map: Sequence[str] | None = None, topic: str = "", system=None) -> "StateMap":
        """The map for a task with ``state_names`` (e.g. a system's).

        JointState: ``state_map`` (one ``joint.position`` / ``joint.velocity`` per state
        coordinate) or ``joints`` (one joint per position coordinate, in the task's order; the rate
        coordinates take the same joint's velocity). Imu: ``state_map`` (an :data:`IMU_FIELDS`
        name per coordinate) or, for a 6-state task, roll, pitch, yaw and their rates.

        Entries may be given comma-separated (``['cart,pole']``) and carry the task's coordinate
        and a transform: ``joint[:coordinate][:offset=V][:sign=±1][:scale=V]`` (``joints``; the
        coordinate names one of the task's position coordinates, so the order is free; V a number
        or pi, -pi, pi/2, ...): the coordinate is ``sign × scale × (reading − offset)``, its rate
        ``sign × scale × velocity``. ``state_map`` entries take the same suffixes
        (``pole.position:offset=pi:sign=-1``), ``offset`` the reading at the task's zero.

        ``system`` (the task): its goal and angle coordinates; each angle is then wrapped about the
        goal (goal ± half its period) after the transform, on both sides (bags and the controller).
        """
        names = list(state_names)
        wrap = {}
        if system is not None:
            goal = np.asarray(getattr(system, "goal", np.zeros(len(names))), dtype=np.float64)
            periods = list(getattr(system, "angle_periods", ()) or ())
            for j, i in enumerate(getattr(system, "angle_indices", ()) or ()):
                wrap[int(i)] = (float(goal[i]), float(periods[j]) if j < len(periods) else 2 * math.pi)
        gains, offsets = np.ones(len(names)), np.zeros(len(names))
        if kind == "state_batch":
            return cls(kind, names, [], topic)
        if kind == "imu":
            entries = _split_entries(state_map)
            fields = []
            for i, e in enumerate(entries):
                head, *parts = e.split(":")
                offsets[i], sign, scale = _suffix(e, parts) if i < len(names) else (0.0, 1.0, 1.0)
                if i < len(names):
                    gains[i] = sign * scale
                fields.append(head)
            if not fields:
                fields = ["roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate"] if len(names) == 6 else None
            if fields is None:
                raise StateMapError(f"an Imu gives roll, pitch, yaw and rates; the task's {len(names)} states "
                                    f"({', '.join(names)}) need a state_map naming one of {', '.join(IMU_FIELDS)} each")
            if len(fields) != len(names):
                raise StateMapError(f"state_map has {len(fields)} entries, the task has {len(names)} states "
                                    f"({', '.join(names)})")
            bad = [f for f in fields if f not in IMU_FIELDS]
            if bad:
                raise StateMapError(f"state_map entry {bad[0]!r}: an Imu gives {', '.join(IMU_FIELDS)}")
            return cls(kind, names, fields, topic, gains=gains, offsets=offsets, wrap=wrap)
        if state_map:
            entries = _split_entries(state_map)
            if len(entries) != len(names):
                raise StateMapError(f"state_map has {len(entries)} entries, the task has {len(names)} states "
                                    f"({', '.join(names)})")
            sources = []
            for i, e in enumerate(entries):
                head, *parts = e.split(":")
                joint, _, field = head.rpartition(".")
                if not joint or field not in ("position", "velocity"):
                    raise StateMapError(f"state_map entry {e!r}: expected '<joint>.position' or '<joint>.velocity'")
                offsets[i], sign, scale = _suffix(e, parts)
                gains[i] = sign * scale
                sources.append((joint, field))
            return cls(kind, names, sources, topic, gains=gains, offsets=offsets, wrap=wrap)
        entries = _split_entries(joints)
        pos = _position_coordinates(names)
        if not entries:
            raise StateMapError(f"a JointState needs joints (one joint name per position coordinate: "
                                f"{', '.join(names[i] for i in pos)}) or a state_map")
        if len(entries) != len(pos):
            raise StateMapError(f"joints has {len(entries)} names, the task has {len(pos)} position coordinates "
                                f"({', '.join(names[i] for i in pos)})")
        parsed = []
        for e in entries:
            joint, *parts = e.split(":")
            coord = None
            if parts and "=" not in parts[0]:
                coord, parts = parts[0], parts[1:]
                if coord not in [names[i] for i in pos]:
                    raise StateMapError(f"joints entry {e!r}: {coord!r} is not a position coordinate of the task "
                                        f"({', '.join(names[i] for i in pos)})")
            if not joint:
                raise StateMapError(f"joints entry {e!r}: no joint name")
            parsed.append((joint, coord, _suffix(e, parts)))
        named = [c for _, c, _ in parsed if c is not None]
        if named and len(named) != len(parsed):
            raise StateMapError(f"joints {entries}: name the task's coordinate for every joint or for none")
        if len(set(named)) != len(named):
            raise StateMapError(f"joints {entries}: a coordinate is named twice")
        order = [names.index(c) for c in named] if named else pos
        sources: list = [None] * len(names)
        for (joint, _, (off, sign, scale)), i in zip(parsed, order):
            sources[i] = (str(joint), "position")
            gains[i], offsets[i] = sign * scale, off
            j = _velocity_partner(names, i)
            if j is not None:
                sources[j] = (str(joint), "velocity")
                gains[j] = sign * scale
        return cls(kind, names, sources, topic, gains=gains, offsets=offsets, wrap=wrap)

    def transform(self, raw: np.ndarray) -> np.ndarray:
        """The task's state from the raw readings (m,) or (n, m): gain × (raw − offset), angles wrapped."""
        out = (raw - self.offsets) * self.gains if self._affine else np.array(raw, dtype=np.float64)
        for i, (c, period) in self.wrap.items():
            out[..., i] = wrap_about(out[..., i], c, period)
        return out

    def _term(self, i: int, raw: str) -> str:
        g, o = float(self.gains[i]), float(self.offsets[i])
        t = f"({raw} - {o:.6g})" if o else raw
        if g == -1.0:
            t = f"-{t}"
        elif g != 1.0:
            t = f"{g:.6g}*{t}"
        return t + (" (wrapped about the goal)" if i in self.wrap and (o or g != 1.0) else "")

    def describe(self) -> str:
        if self.kind == "state_batch":
            return "StateBatch (env 0)"
        if self.kind == "imu":
            return ", ".join(f"{n} <- {self._term(i, 'imu.' + s)}" for i, (n, s) in
                             enumerate(zip(self.state_names, self.sources)))
        return ", ".join(f"{n} <- {self._term(i, f'{j}.{f}')}" for i, (n, (j, f)) in
                         enumerate(zip(self.state_names, self.sources)))

    def _where(self) -> str:
        return f" on {self.topic}" if self.topic else ""

    def __call__(self, msg) -> np.ndarray:
        """The state vector (m,) of one message; :class:`StateMapError` naming what is missing."""
        return self.transform(self.raw(msg))

    def values(self, msg) -> list:
        """The state of one message as a list of floats, the same doubles as ``self(msg)``: a
        controller's hot path, where numpy's per-call overhead is most of the work (JointState in
        plain floats; the other kinds through :meth:`__call__`)."""
        if self.kind != "joint_state":
            return self(msg).tolist()
        names = tuple(msg.name)
        if names != self._names_key:
            self._joint_state(msg)  # builds the index, or names what is missing
        pos, vel = msg.position, msg.velocity
        out = []
        for c, (i, field) in enumerate(self._index):
            arr = pos if field == "position" else vel
            if i >= len(arr):
                return self(msg).tolist()  # raises, naming the field
            out.append(float(arr[i]))
        if self._affine:
            out = [(v - o) * g for v, o, g in zip(out, self._offsets_l, self._gains_l)]
        for i, (c, period) in self.wrap.items():
            out[i] = _wrap_float(out[i], c, period)
        return out

    def raw(self, msg) -> np.ndarray:
        """The readings (m,) of one message, before the offsets, gains and wrapping."""
        if self.kind == "joint_state":
            return self._joint_state(msg)
        if self.kind == "imu":
            return self._imu(msg)
        return self._state_batch(msg)

    def _joint_state(self, msg) -> np.ndarray:
        names = tuple(msg.name)
        if names != self._names_key:
            index = {n: i for i, n in enumerate(names)}
            idx = []
            for coord, (joint, field) in zip(self.state_names, self.sources):
                if joint not in index:
                    raise StateMapError(f"JointState{self._where()} has no joint {joint!r} (state coordinate "
                                        f"{coord}); its joints: {', '.join(names) or 'none'}")
                idx.append((index[joint], field))
            self._names_key, self._index = names, idx
        pos, vel = msg.position, msg.velocity
        out = np.empty(self.m)
        for c, (i, field) in enumerate(self._index):
            arr = pos if field == "position" else vel
            if i >= len(arr):
                raise StateMapError(f"JointState{self._where()}: {field} has {len(arr)} values for "
                                    f"{len(self._names_key)} joints; joint {self._names_key[i]!r} (state coordinate "
                                    f"{self.state_names[c]}) has no {field}")
            out[c] = arr[i]
        return out

    def _imu(self, msg) -> np.ndarray:
        o, w = msg.orientation, msg.angular_velocity
        roll, pitch, yaw = _euler(o.x, o.y, o.z, o.w)
        p, q, r = w.x, w.y, w.z
        rr, pr, yr = euler_rates(roll, pitch, p, q, r)
        vals = {"roll": roll, "pitch": pitch, "yaw": yaw, "roll_rate": rr, "pitch_rate": pr, "yaw_rate": yr,
                "p": p, "q": q, "r": r}
        return np.array([vals[f] for f in self.sources], dtype=np.float64)

    def _state_batch(self, msg) -> np.ndarray:
        n, m = int(msg.n), int(msg.m)
        if m != self.m:
            raise StateMapError(f"StateBatch{self._where()} has m = {m} states, the task has {self.m} "
                                f"({', '.join(self.state_names)})")
        if n < 1 or len(msg.states) < m:
            raise StateMapError(f"StateBatch{self._where()} holds no state (n = {n})")
        names = list(msg.state_names)
        if names and names != self.state_names:
            raise StateMapError(f"StateBatch{self._where()}: state_names {names} are not the task's {self.state_names}")
        return np.asarray(msg.states[:m], dtype=np.float64)


def stamp_seconds(msg) -> float | None:
    """``header.stamp`` in seconds, None when the message has no header or a zero stamp."""
    h = getattr(msg, "header", None)
    if h is None:
        return None
    t = float(h.stamp.sec) + 1e-9 * float(h.stamp.nanosec)
    return t if t > 0 else None


class RobotSeries(NamedTuple):
    """The raw state and command series of a bag (robot time in seconds, first state at 0)."""

    t: np.ndarray  # (N,) robot time of each state
    states: np.ndarray  # (N, m)
    actions: np.ndarray  # (N-1, k) the command held over each step i -> i+1 (NaN: none yet)
    commands: int  # command messages read
    path: str


def _topics(p: Path) -> dict[str, str]:
    reader = _reader(p)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _efforts(msg, joints: Sequence[str], where: str) -> np.ndarray:
    names = list(msg.name)
    out = []
    for j in joints:
        if j not in names:
            raise StateMapError(f"JointState{where} has no joint {j!r} (effort_joints); its joints: "
                                f"{', '.join(names) or 'none'}")
        i = names.index(j)
        if i >= len(msg.effort):
            raise StateMapError(f"JointState{where}: effort has {len(msg.effort)} values for {len(names)} joints; "
                                f"joint {j!r} has no effort")
        out.append(msg.effort[i])
    return np.asarray(out, dtype=np.float64)


def read_robot_series(bag, state_topic: str, command_topic: str, state_map_args: dict, state_names: Sequence[str],
                      k: int, effort_joints: Sequence[str] | None = None) -> RobotSeries:
    """The states (with their robot times) and the commands of a bag, the command of each step
    attached (see the module docstring); BagError naming the topic, joint or field.

    ``effort_joints`` (JointState only): the action of step i -> i+1 is the ``effort`` of these
    joints in state i+1 (what the robot reports it applied over that step, e.g. a
    joint_state_broadcaster's effort), exact whatever the topics' timing; the command topic is
    then not needed."""
    p = Path(bag)
    topics = _topics(p)
    listing = ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"
    if state_topic not in topics:
        raise BagError(f"{p}: no state topic {state_topic} in the bag (topics: {listing})")
    if effort_joints:
        if topics[state_topic] != JOINT_STATE_TYPE:
            raise BagError(f"{p}: effort_joints needs a {JOINT_STATE_TYPE} state topic; {state_topic} is "
                           f"{topics[state_topic]}")
        if len(effort_joints) != k:
            raise BagError(f"effort_joints names {len(effort_joints)} joints, the task takes k = {k} actions")
        return _series_from_efforts(p, state_topic, state_map_args, state_names, list(effort_joints))
    if command_topic not in topics:
        raise BagError(f"{p}: no command topic {command_topic} in the bag (topics: {listing}); the aligner needs "
                       f"the actions: record the robot's command topic too")
    kind = STATE_TYPES.get(topics[state_topic])
    if kind is None:
        raise BagError(f"{p}: state topic {state_topic} is {topics[state_topic]}, expected one of "
                       f"{', '.join(STATE_TYPES)}")
    if topics[command_topic] != COMMAND_TYPE:
        raise BagError(f"{p}: command topic {command_topic} is {topics[command_topic]}, expected {COMMAND_TYPE}")
    try:
        smap = StateMap.for_task(kind, state_names, topic=state_topic, **state_map_args)
    except StateMapError as exc:
        raise BagError(f"{p}: {exc}") from None
    t_state, bag_state, states = [], [], []
    bag_cmd, cmds = [], []
    for topic, _, ts, msg in iter_messages(p, [state_topic, command_topic]):
        if topic == command_topic:
            data = np.asarray(msg.data, dtype=np.float64)
            if data.size != k:
                raise BagError(f"{p}: command {len(cmds)} on {command_topic} has {data.size} values in data, the "
                               f"task takes k = {k} actions")
            bag_cmd.append(ts)
            cmds.append(data)
            continue
        try:
            s = smap(msg)
        except StateMapError as exc:
            raise BagError(f"{p}: state message {len(states)}: {exc}") from None
        stamp = stamp_seconds(msg)
        t_state.append(stamp if stamp is not None else ts * 1e-9)
        bag_state.append(ts)
        states.append(s)
    if not states:
        raise BagError(f"{p}: the state topic {state_topic} holds no messages")
    if not cmds:
        raise BagError(f"{p}: the command topic {command_topic} holds no messages")
    t = np.asarray(t_state, dtype=np.float64)
    S = np.asarray(states, dtype=np.float64)
    # the action of step i -> i+1: the last command received before state i+1
    bag_state_ns, bag_cmd_ns = np.asarray(bag_state), np.asarray(bag_cmd)
    order = np.argsort(bag_cmd_ns, kind="stable")  # (a bag's own order need not be its time order)
    bag_cmd_ns, C = bag_cmd_ns[order], np.asarray(cmds)[order]
    j = np.searchsorted(bag_cmd_ns, bag_state_ns[1:], side="left") - 1
    A = np.where((j >= 0)[:, None], C[np.maximum(j, 0)], np.nan)
    return RobotSeries(t=t - t[0], states=S, actions=A, commands=len(cmds), path=str(p))


def _series_from_efforts(p: Path, state_topic: str, state_map_args: dict, state_names, joints) -> RobotSeries:
    try:
        smap = StateMap.for_task("joint_state", state_names, topic=state_topic, **state_map_args)
    except StateMapError as exc:
        raise BagError(f"{p}: {exc}") from None
    t_state, states, efforts = [], [], []
    for _, _, ts, msg in iter_messages(p, [state_topic]):
        try:
            states.append(smap(msg))
            efforts.append(_efforts(msg, joints, f" on {state_topic}"))
        except StateMapError as exc:
            raise BagError(f"{p}: state message {len(states)}: {exc}") from None
        stamp = stamp_seconds(msg)
        t_state.append(stamp if stamp is not None else ts * 1e-9)
    if not states:
        raise BagError(f"{p}: the state topic {state_topic} holds no messages")
    t = np.asarray(t_state, dtype=np.float64)
    return RobotSeries(t=t - t[0], states=np.asarray(states), actions=np.asarray(efforts)[1:], commands=0,
                       path=str(p))


class RobotTraces(NamedTuple):
    """Traces cut from a robot's bag, on the task's time step. Unpacks as ``states, actions, *rest``."""

    states: np.ndarray  # (n, H+1, m)
    actions: np.ndarray  # (n, H, k)
    dt: float
    duration: float  # robot seconds of state in the bag (first to last state)
    used: float  # robot seconds inside the traces
    segments: int  # uncut stretches found
    cuts: dict  # reason -> count
    state_rate: float  # median state messages per robot second
    commands: int
    path: str
    state_map: str
    command_delay: int  # state periods between a command in the bag and the step it acted on (estimated unless given)
    delay_residuals: dict  # delay -> fit residual (when estimated)
    switches: tuple  # (command changes seen, changes moved by one step to where the dynamics put them)
    warnings: tuple = ()  # what makes these traces doubtful (a flat or edge command-delay estimate), one sentence each
    lengths: np.ndarray | None = None  # steps of each trace when some are short (NaN padding beyond); None: all H

    @property
    def n(self) -> int:
        return int(self.states.shape[0])

    @property
    def steps(self) -> int:
        """Steps of robot data in the traces (short ones included)."""
        return int(self.lengths.sum()) if self.lengths is not None else int(self.actions.shape[0] * self.actions.shape[1])

    def traces(self):
        """The core :class:`~maxdt_ros.core.align.Traces` (with their dt and lengths)."""
        from ..core.align import Traces

        return Traces(self.states, self.actions, dt=self.dt, lengths=self.lengths)


def _segments(series: RobotSeries, names: Sequence[str], angles: dict, spread: np.ndarray,
              gap_factor: float, reset_tolerance: float, start_time: float, end_time: float | None):
    """Index ranges [a, b] (inclusive) of uncut stretches, and the count of each cut reason."""
    t, S, A = series.t, series.states, series.actions
    n = len(t)
    cuts = {"gap": 0, "reset": 0, "no_command": 0, "non_finite": 0, "frozen": 0}
    if n < 2:
        return [], cuts, float("nan")
    dts = np.diff(t)
    period = float(np.median(dts[dts > 0])) if np.any(dts > 0) else float("nan")
    bad = np.zeros(n - 1, dtype=bool)  # step i -> i+1 may not be inside a trace
    gap = ~(dts <= gap_factor * period)
    back = dts <= 0
    jump = np.zeros(n - 1, dtype=bool)
    for i in _position_coordinates(names):
        v = _velocity_partner(names, i)
        d = np.diff(S[:, i])
        if i in angles:
            turn = angles[i][1]
            d = np.mod(d + 0.5 * turn, turn) - 0.5 * turn
        pred = 0.5 * (S[:-1, v] + S[1:, v]) * dts if v is not None else 0.0
        tol = reset_tolerance * max(float(spread[i]), 1e-9)
        if v is None:
            tol = max(tol, 0.0) * 4.0  # no rate to predict the step: only big jumps count
        jump |= np.abs(d - pred) > tol
    nocmd = np.isnan(A).any(axis=1)
    finite = np.isfinite(S).all(axis=1)
    nonfin = ~(finite[:-1] & finite[1:]) | ~np.isfinite(np.nan_to_num(A, nan=0.0)).all(axis=1)
    window = (t[:-1] < start_time) | ((t[1:] > end_time) if end_time is not None else False)
    frozen = np.all(S[1:] == S[:-1], axis=1)  # a robot that is not running publishes the same state
    for name, mask in (("gap", gap & ~back), ("reset", back | (jump & ~gap)), ("no_command", nocmd),
                       ("non_finite", nonfin), ("frozen", frozen)):
        # count stretches, not steps
        cuts[name] = int(np.sum(mask & ~np.concatenate([[False], mask[:-1]])))
        bad |= mask
    bad |= window
    segs, a = [], None
    for i in range(n - 1):
        if not bad[i]:
            if a is None:
                a = i
        elif a is not None:
            segs.append((a, i))
            a = None
    if a is not None:
        segs.append((a, n - 1))
    return segs, cuts, period


def _angle_wrap(system, m: int) -> dict[int, tuple[float, float]]:
    """index -> (goal, period) of the task's angle coordinates."""
    goal = np.asarray(getattr(system, "goal", np.zeros(m)), dtype=np.float64)
    periods = list(getattr(system, "angle_periods", ()) or ())
    return {int(i): (float(goal[i]), float(periods[j]) if j < len(periods) else 2 * math.pi)
            for j, i in enumerate(getattr(system, "angle_indices", ()) or ())}


def _resample(t: np.ndarray, S: np.ndarray, A: np.ndarray, dt: float, wrap: dict):
    """States on the grid t[0] + j dt (linear, angles unwrapped, then wrapped about the goal: no jump at
    the goal) and the mean held action per grid step."""
    S = S.copy()
    for i, (_, period) in wrap.items():
        S[:, i] = np.unwrap(S[:, i], period=period)
    steps = int(math.floor((t[-1] - t[0]) / dt + 1e-9))
    if steps < 1:
        return None, None
    grid = t[0] + dt * np.arange(steps + 1)
    states = np.stack([np.interp(grid, t, S[:, c]) for c in range(S.shape[1])], axis=1)
    # ∫ a dt of the piecewise-constant command (A[i] held over [t_i, t_{i+1}])
    cum = np.concatenate([np.zeros((1, A.shape[1])), np.cumsum(A * np.diff(t)[:, None], axis=0)])
    integral = np.stack([np.interp(grid, t, cum[:, c]) for c in range(A.shape[1])], axis=1)
    actions = np.diff(integral, axis=0) / dt
    for i, (c, period) in wrap.items():
        states[:, i] = wrap_about(states[:, i], c, period)
    return states, actions


def _wrap_float(x: float, centre: float, period: float) -> float:
    """:func:`wrap_about` of one float, the same double (Python's float ``%`` and ``np.mod`` both
    take the divisor's sign from C's fmod)."""
    half = 0.5 * period
    d = x - centre
    return centre + (d + half) % period - half if (d < -half or d >= half) else x


def wrap_about(x, centre: float, period: float) -> np.ndarray:
    """Angles ``x`` into centre ± period/2; a value already there is returned bit for bit (the
    modulo's rounding would move it: a controller's command of 2.5 became 2.5000000000000018)."""
    x = np.asarray(x, dtype=np.float64)
    half = 0.5 * period
    d = x - centre
    return np.where((d < -half) | (d >= half), centre + np.mod(d + half, period) - half, x)


def _delay_residual(series: RobotSeries, segs, system, delay: int) -> tuple[float, int]:
    """How well ``ds/dt ≈ F s + G a + b`` fits the steps near the goal (within 3 start half-widths)
    when the robot applies each command ``delay`` state periods late: the residual's RMS per
    coordinate over the coordinate's spread, summed; and the samples used."""
    t, S, A = series.t, series.states, series.actions
    half = np.maximum(np.asarray(system.start_spread, float), 1e-9)
    goal = np.asarray(getattr(system, "goal", np.zeros(S.shape[1])), float)
    rows = []
    for a, b in segs:
        for i in range(max(a, a + delay), min(b, b + delay) if delay < 0 else b):
            rows.append(i)
    if not rows:
        return float("inf"), 0
    i = np.asarray(rows)
    near = np.max(np.abs(S[i] - goal) / half, axis=1) <= 3.0
    i = i[near]
    act = A[i - delay]
    ok = np.isfinite(act).all(axis=1)
    i, act = i[ok], act[ok]
    m, k = S.shape[1], A.shape[1]
    if i.size < 4 * (m + k + 1):
        return float("inf"), int(i.size)
    y = (S[i + 1] - S[i]) / (t[i + 1] - t[i])[:, None]
    X = np.hstack([S[i], act, np.ones((i.size, 1))])
    W, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ W
    return float(np.sum(np.sqrt((r ** 2).mean(axis=0)) / np.maximum(y.std(axis=0), 1e-12))), int(i.size)


def _resolve_switches(series: RobotSeries, segs, system) -> tuple[RobotSeries, int, int]:
    """Each command change placed on the step where the robot's own dynamics say it happened.

    The bag's order of a command and a state received within a fraction of a period is a race
    (the robot may have integrated one more step with the old command, or the recorder may have
    taken the state first), so a change the bag puts at step c may have acted at c - 1 or c + 1.
    A linear model ``ds/dt ≈ F s + G a + b`` fitted on the steps away from any change (their
    command is certain) decides, per change, which of the three placements predicts the three
    steps around it best. Returns (series, changes seen, changes moved); without enough certain
    steps near the goal the series is returned as it is."""
    t, S, A = series.t, series.states, series.actions
    m, k = S.shape[1], A.shape[1]
    limit = getattr(system, "action_limit", None)
    Ac = A if limit is None else np.clip(A, -np.asarray(limit, float), np.asarray(limit, float))  # as applied
    inside = np.zeros(len(A), dtype=bool)
    for a, b in segs:
        inside[a:b] = True
    fin = np.isfinite(A).all(axis=1)
    same_prev = np.zeros(len(A), dtype=bool)
    same_prev[1:] = fin[1:] & fin[:-1] & np.all(A[1:] == A[:-1], axis=1)
    same_next = np.zeros(len(A), dtype=bool)
    same_next[:-1] = same_prev[1:]
    certain = inside & same_prev & same_next
    half = np.maximum(np.asarray(system.start_spread, float), 1e-9)
    goal = np.asarray(getattr(system, "goal", np.zeros(m)), float)
    near = np.max(np.abs(S[:-1] - goal) / half, axis=1) <= 3.0
    i = np.flatnonzero(certain & near)
    if i.size < 10 * (m + k + 1):
        i = np.flatnonzero(certain)
    if i.size < 4 * (m + k + 1):
        return series, 0, 0
    dts = np.diff(t)
    y = (S[i + 1] - S[i]) / dts[i][:, None]
    X = np.hstack([S[i], Ac[i], np.ones((i.size, 1))])
    W, *_ = np.linalg.lstsq(X, y, rcond=None)
    scale = np.maximum(np.sqrt(((y - X @ W) ** 2).mean(axis=0)), 1e-12)

    def residual(j: int, a: np.ndarray) -> float:
        r = ((S[j + 1] - S[j]) / dts[j] - np.concatenate([S[j], a, [1.0]]) @ W) / scale
        return float(r @ r)

    A = A.copy()
    changes = np.flatnonzero(inside[1:] & inside[:-1] & fin[1:] & fin[:-1] & ~same_prev[1:]) + 1
    moved = 0
    for c in changes:
        # the old command must hold over c-2, c-1 and the new one over c, c+1 (a change every >= 3 steps)
        if c < 2 or c + 2 > len(A) or not (inside[c - 2] and inside[c + 1]) or \
                not (np.all(A[c - 2] == A[c - 1]) and np.all(A[c + 1] == A[c])) or not near[c - 1:c + 2].all():
            continue  # (only near the goal, where the linear model holds)
        old, new = A[c - 1].copy(), A[c].copy()
        old_c, new_c = Ac[c - 1], Ac[c]
        costs = {}
        for shift in (-1, 0, 1):
            start = c + shift
            costs[shift] = sum(residual(j, new_c if j >= start else old_c) for j in (c - 1, c, c + 1))
        best = min(costs, key=costs.get)
        if costs[best] > 0.5 * costs[0]:
            continue  # not clearly better than where the bag put it
        if best == -1:
            A[c - 1] = new
            moved += 1
        elif best == 1:
            A[c] = old
            moved += 1
    return series._replace(actions=A), int(changes.size), moved


def _delayed(series: RobotSeries, delay: int) -> RobotSeries:
    """The series with the action of step i the command received ``delay`` state periods earlier
    (negative: later, i.e. the bag recorded the commands late)."""
    if delay == 0:
        return series
    A = np.full_like(series.actions, np.nan)
    if delay > 0:
        A[delay:] = series.actions[:-delay]
    else:
        A[:delay] = series.actions[-delay:]
    return series._replace(actions=A)


#: a command-delay estimate whose runner-up fits within this fraction of the best is flat (not determined)
FLAT_DELAY = 0.1


def _delay_warnings(residuals: dict, best: int, max_delay: int, command_topic: str) -> list[str]:
    """Warnings for a command-delay estimate the bag does not determine: at the edge of its range (the
    true delay may lie beyond it), or flat (another delay fits within :data:`FLAT_DELAY` of the best)."""
    out = []
    hint = ("give --command-delay (command_delay) if the robot's delay is known, or take the actions from its "
            "effort (--effort-joints)")
    if not residuals:
        return [f"no command delay could be estimated from {command_topic} (too few steps near the goal); "
                f"0 assumed: {hint}"]
    if max_delay > 0 and abs(best) == max_delay:
        out.append(f"the command delay estimate is {best:+d} state periods, the edge of its range "
                   f"-{max_delay}..{max_delay}: the fit may want a delay beyond it; {hint}")
    others = sorted(r for d, r in residuals.items() if d != best)
    if others and residuals[best] > 0 and (others[0] - residuals[best]) <= FLAT_DELAY * residuals[best]:
        runner = min((d for d in residuals if d != best), key=residuals.get)
        out.append(f"the command delay estimate is flat: delay {best:+d} fits with residual {residuals[best]:.3g}, "
                   f"delay {runner:+d} with {residuals[runner]:.3g} (within {FLAT_DELAY:.0%}); the bag does not "
                   f"determine it: {hint}")
    return out


def robot_traces(bag, state_topic: str, command_topic: str, system, *, joints: Sequence[str] | None = None,
                 state_map: Sequence[str] | None = None, horizon: int = 25, dt: float | None = None,
                 start_time: float = 0.0, end_time: float | None = None, gap_factor: float = 3.0,
                 reset_tolerance: float = 0.5, min_traces: int = 2, max_traces: int | None = None,
                 command_delay: int | None = None, max_delay: int = 3, resolve_switches: bool = True,
                 effort_joints: Sequence[str] | None = None, min_steps: int = 1) -> RobotTraces:
    """Traces of the robot in ``bag`` on the task's time step (``system.dt`` unless ``dt``), ``horizon``
    steps each, cut at gaps, resets and the excitation segment (see the module docstring).

    ``system``: the target task (a :class:`~maxdt_ros.core.systems.System`): its state names, dt,
    start spread (the reset tolerance's unit) and action dimension. A bag that gives fewer than
    ``min_traces`` traces (or fewer samples than a linear model of the task needs) is a BagError
    saying how much robot time it held and how much is needed.

    All the data is used: each uncut segment gives whole traces of ``horizon`` steps and, from what
    is left at its end (or from a segment shorter than ``horizon``: a short episode), one short
    trace of at least ``min_steps`` steps (``RobotTraces.lengths``; the arrays padded with NaN).
    """
    names, k = list(system.state_names), int(system.action_dim)
    angles = _angle_wrap(system, len(names))
    dt = float(dt or system.dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be > 0, got {dt!r}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon!r}")
    series = read_robot_series(bag, state_topic, command_topic, {"joints": joints, "state_map": state_map,
                                                                 "system": system}, names, k, effort_joints)
    if effort_joints:  # the robot's own account of each step: no timing to estimate
        command_delay, resolve_switches = 0, False
    segs, cuts, period = _segments(series, names, angles, np.asarray(system.start_spread, float), gap_factor,
                                   reset_tolerance, start_time, end_time)
    delays = {}
    warnings: list[str] = []
    if command_delay is None:  # estimated: the delay whose linear model fits best near the goal
        delays = {d: _delay_residual(series, segs, system, d)[0] for d in range(-int(max_delay), int(max_delay) + 1)}
        finite = {d: r for d, r in delays.items() if math.isfinite(r)}
        command_delay = min(finite, key=finite.get) if finite else 0
        warnings += _delay_warnings(finite, int(command_delay), int(max_delay), command_topic)
    if command_delay:
        series = _delayed(series, int(command_delay))
        segs, cuts, period = _segments(series, names, angles, np.asarray(system.start_spread, float), gap_factor,
                                       reset_tolerance, start_time, end_time)  # the shifted ends have no command
    switches = (0, 0)
    if resolve_switches:
        series, *switches = _resolve_switches(series, segs, system)
    out_s, out_a, used = [], [], 0.0
    for a, b in segs:
        sl = slice(a, b + 1)
        st, ac = _resample(series.t[sl], series.states[sl], series.actions[a:b], dt, angles)
        if st is None:
            continue
        whole = len(ac) // horizon * horizon
        for j in range(0, whole, horizon):
            out_s.append(st[j:j + horizon + 1])
            out_a.append(ac[j:j + horizon])
            used += horizon * dt
        if len(ac) - whole >= max(int(min_steps), 1):  # the rest of the segment: a short trace
            out_s.append(st[whole:])
            out_a.append(ac[whole:])
            used += (len(ac) - whole) * dt
    duration = float(series.t[-1]) if len(series.t) else 0.0
    smap = StateMap.for_task(STATE_TYPES[_topics(Path(bag))[state_topic]], names, joints=joints,
                             state_map=state_map, system=system).describe()
    n = len(out_s)
    if max_traces is not None:
        out_s, out_a, n = out_s[:max_traces], out_a[:max_traces], min(n, max_traces)
    need_samples = 4 * (len(names) + k + 1)
    if n < max(min_traces, 1) or sum(len(x) for x in out_a) < need_samples:
        need = max(min_traces, -(-need_samples // horizon))
        cmds = f"efforts of {', '.join(effort_joints)}" if effort_joints else f"{series.commands} commands on {command_topic}"
        raise BagError(f"{series.path}: too short to align: {duration:.2f} s of robot time on {state_topic} "
                       f"({len(series.t)} states, {cmds}) gave {n} traces of up to "
                       f"{horizon} steps of {dt:g} s ({sum(len(x) for x in out_a)} steps in all) in {len(segs)} uncut "
                       f"segments (cuts: "
                       f"{', '.join(f'{c} {r}' for r, c in cuts.items() if c) or 'none'}); at least {need} traces "
                       f"({need * horizon * dt:.2f} s of uncut, commanded robot time) are needed")
    rate = 1.0 / period if period and period > 0 else float("nan")
    lengths = None
    if any(len(x) != horizon for x in out_a):
        from ..core.align import Traces

        tr = Traces.ragged(out_s, out_a, dt=dt)
        out_s, out_a, lengths = tr.states, tr.actions, tr.lengths
        if out_s.shape[1] != horizon + 1:  # only short traces: pad to the horizon all the same
            pad = horizon + 1 - out_s.shape[1]
            out_s = np.concatenate([out_s, np.full((out_s.shape[0], pad, out_s.shape[2]), np.nan)], axis=1)
            out_a = np.concatenate([out_a, np.full((out_a.shape[0], pad, out_a.shape[2]), np.nan)], axis=1)
    return RobotTraces(states=np.asarray(out_s), actions=np.asarray(out_a), dt=dt, duration=duration, used=used,
                       segments=len(segs), cuts=cuts, state_rate=rate, commands=series.commands, path=series.path,
                       state_map=smap, command_delay=int(command_delay),
                       delay_residuals={int(d): (r if math.isfinite(r) else None) for d, r in delays.items()},
                       switches=tuple(int(x) for x in switches), warnings=tuple(warnings), lengths=lengths)


def transfer_from_robot(source, source_system, source_policy, target: RobotTraces, target_system, cfg=None):
    """Lines 1-2 on a robot's traces, then the transferred policy a_T = C · π*_S(χ_S⁺ s_T):
    ``(mapping, policy)``. ``source``: core ``Traces`` (states and actions) of π*_S on the source
    task; C is the aligner's ``action_map`` where it reports one (``dynamics`` within a domain); across
    domains (``dynamics``' feasible mode) the policy is its ``reflection_gain`` about the goal; else C = I."""
    from ..core.handover import mapped_policy
    from ..core.transfer import TransferConfig, learn_mapping

    cfg = cfg or TransferConfig()
    try:
        mapping = learn_mapping(source, target.traces(), cfg, source_system, target_system,
                                source_policy=source_policy)
    except ValueError as exc:
        raise BagError(f"aligning {target.path} ({target.n} traces): {exc}") from None
    C = mapping.metadata.get("action_map")
    # as the core's mapped start (transfer.start_policy): C, else the gain with which the fitted target
    # model follows the reflection (dynamics across domains: a target of other dimensions)
    gain = mapping.metadata.get("reflection_gain") if C is None else None
    if C is None and gain is None and source_system.action_dim != target_system.action_dim:
        raise BagError(f"the aligner {mapping.metadata.get('aligner')!r} gives no action map, and the source "
                       f"has {source_system.action_dim} actions, the robot {target_system.action_dim}: use "
                       f"aligner dynamics")
    policy = mapped_policy(source_policy, mapping, C, cfg.sigma, gain=gain)
    mapping.metadata.update({"target_bag": target.path, "target_traces": target.n, "target_dt": target.dt,
                             "target_robot_seconds": target.duration, "target_used_seconds": target.used,
                             "target_cuts": dict(target.cuts), "target_state_map": target.state_map})
    return mapping, policy
