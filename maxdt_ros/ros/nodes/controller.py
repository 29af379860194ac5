"""Controller node: a linear policy on a free-running robot.

Topics (relative names resolve in the node's namespace)::

    state_topic    sensor_msgs/JointState | sensor_msgs/Imu | maxdt_interfaces/StateBatch   in  best effort
                   (matches reliable and best-effort publishers), depth 5
    command_topic  std_msgs/Float64MultiArray  out  reliable, depth 10 (the ros2_control forward-command
                                                    convention: the actions, or command_size values)
    policy_topic   maxdt_interfaces/PolicyParameters in  latched (optional)
    ~/status       std_msgs/String (JSON)       out  latched: state, counters, latency, last error
    /diagnostics   diagnostic_msgs/DiagnosticArray out  the same as one status (OK running; WARN paused,
                                                    stale or after a refusal; ERROR without a policy)

The state message becomes the task's state vector with :class:`maxdt_ros.bags.foreign.StateMap`
(the same code that reads a robot's bag, so the recorded and the live state are the same numbers):
JointState joints by name (``joints`` / ``state_map``; their order in the message does not matter),
Imu attitude and rates, or env 0 of a StateBatch. The command is the policy's mean
``θᵀΦ(s)`` saturated to the action limits (σ is not used: a deterministic policy, σ = 0, runs),
placed at ``command_indices`` of a ``command_size``-value command whose other values are
``safe_command``'s (:class:`CommandShape`), published on each state message (``rate`` 0) or at
``rate`` Hz from the latest state. Every command published is finite and within the limits.

Refusals (counted in ``refused_states`` / ``refused_policies``, said as a WARN, never commanded; the
node stays up): a state with a NaN or inf; a JointState that lacks a mapped joint or has fewer
positions or velocities than names (robots often have several publishers with different joints on
``/joint_states``); an Imu without orientation (``orientation_covariance[0] = -1``, the sensor_msgs
convention, or a quaternion far from unit length) where the map uses the attitude; a state whose
command is not finite (θᵀΦ(s) overflows). A policy on ``policy_topic`` of another ``system``, of the
wrong shape, with a non-finite θ or a negative σ, or older than the running one (a lower iteration of
the same role; by header stamp where both are stamped); from ``policy_file``: exit 2 naming the file
and the field. If no valid state follows, the watchdog takes over; if no valid state arrives within
``state_timeout`` of start-up, exit 2 when every state lacked a mapped joint (naming it and the
joints the messages have), else exit 1 naming the topic.

Watchdog: no valid state for ``watchdog_timeout`` (0: automatic, :meth:`ControllerNode._watchdog_timeout`),
counted from the last valid state's publication (its DDS source timestamp, where plausible for this
host) → the node stops commanding (``stale_action`` zero: one safe command first), says so once,
and resumes with the next valid state.

Start, pause, stop: the run-time parameter ``control`` (``run``, ``pause``: one safe command, then
none; ``stop``: one safe command and exit 0). Before any other exit too (SIGINT, SIGTERM, an error):
one safe command (zeros unless ``safe_command`` is set), sent from the run loop's ``finally`` (and
from :meth:`ControllerNode.close` if the loop never ran), so that a robot under the forward-command
convention does not keep pushing the last command.

The state path runs in a wait-set loop in the main thread (lowest latency, and the watchdog's
deadline is the wait's timeout), in plain floats (:meth:`StateMap.values`); parameters, the policy
topic and diagnostics are spun by an executor in a second thread. On a busy computer:
``realtime_priority`` (SCHED_FIFO for every thread), ``cpu_affinity`` and ``lock_memory``
(:mod:`maxdt_ros.ros.realtime`; a refusal by the OS is said once and the node runs on).
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String

from ...bags.foreign import StateMap, StateMapError
from ...core.policy import FEATURE_MAPS, GainShape, feature_map
from ...core.policy_file import read_policy_document
from ...core.systems import make_system, system_names
from .. import qos
from ..params import ParameterError, check_parameters, declare_and_read, help_text
from ..waitset import ManualCallbackGroup, Waiter
from . import BackgroundSpin, critical, run_node, signal_received, status_publisher
from .controller_params import CONTROL_VALUES, EXTRA_HELP, NODE_NAME, PARAMETERS, SUMMARY

#: the state subscription: best effort matches every publisher; a short queue (only the newest counts)
STATE_QOS = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)

_MSG_TYPES = {"joint_state": ("sensor_msgs.msg", "JointState"), "imu": ("sensor_msgs.msg", "Imu"),
              "state_batch": ("maxdt_interfaces.msg", "StateBatch")}

#: Imu fields computed from the orientation quaternion (the rates of roll, pitch, yaw need it too)
_IMU_ATTITUDE = frozenset({"roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate"})

#: the automatic watchdog (``watchdog_timeout`` 0): see ControllerNode._watchdog_timeout
AUTO_FLOOR_S = 0.2
AUTO_CEILING_S = 1.0
AUTO_MEDIAN_FACTOR = 5.0
AUTO_QUANTILE = 99.9
AUTO_QUANTILE_FACTOR = 3.0
AUTO_WINDOW = 3000
AUTO_MIN_PERIODS = 20
AUTO_UNMEASURED_S = 0.5


def _msg_class(kind: str):
    import importlib

    module, name = _MSG_TYPES[kind]
    return getattr(importlib.import_module(module), name)


def auto_watchdog_timeout(periods) -> float:
    """The automatic watchdog timeout (s) from measured state periods (s): the largest of
    :data:`AUTO_FLOOR_S`, :data:`AUTO_MEDIAN_FACTOR` times their median and
    :data:`AUTO_QUANTILE_FACTOR` times their :data:`AUTO_QUANTILE` percentile, at most
    :data:`AUTO_CEILING_S`; :data:`AUTO_UNMEASURED_S` for fewer than :data:`AUTO_MIN_PERIODS`."""
    per = np.asarray(periods, dtype=np.float64)
    if per.size < AUTO_MIN_PERIODS:
        return AUTO_UNMEASURED_S
    t = max(AUTO_FLOOR_S, AUTO_MEDIAN_FACTOR * float(np.median(per)),
            AUTO_QUANTILE_FACTOR * float(np.percentile(per, AUTO_QUANTILE)))
    return min(t, AUTO_CEILING_S)


class MeanPolicy(GainShape):
    """The mean ``θᵀΦ(s)`` of a linear policy: all the controller uses (σ, the exploration noise,
    is not; so a deterministic policy runs). ``theta`` (n_features, k), finite; ``features`` a name
    of :data:`~maxdt_ros.core.policy.FEATURE_MAPS`."""

    def __init__(self, theta, features: str = "state_bias", *, role: str = "", iteration: int = 0,
                 stamp_ns: int = 0) -> None:
        theta = np.array(theta, dtype=np.float64)
        if theta.ndim != 2 or theta.size == 0:
            raise ValueError(f"theta: expected a non-empty (n_features, k) array, got shape {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta: must be finite")
        self.phi, self._n_features = feature_map(features)
        self.theta, self.features = theta, features
        self.role, self.iteration, self.stamp_ns = role, int(iteration), int(stamp_ns)
        # the hot path in plain floats (a few multiply-adds: numpy's per-call overhead is most of it)
        self._rows = theta.T.tolist()
        self._bias = features == "state_bias"

    def mean(self, s) -> list:
        """The action (k values) of one state (m values); inf or NaN where θᵀΦ(s) overflows (no
        warning, no exception). One action (k = 1): ``Σ_i θ_i s_i`` (+ the bias) in plain floats,
        in order (numpy's per-call overhead is most of a few multiply-adds; the same doubles as
        :meth:`LinearGaussianPolicy.mean <maxdt_ros.core.policy.LinearGaussianPolicy.mean>` in
        20,000 random cases of 1-6 states and 1-4 actions); several: numpy's ``Φ(s) @ θ``, as that method."""
        if len(self._rows) == 1:
            row = self._rows[0]
            acc = 0.0
            for w, v in zip(row, s.tolist() if isinstance(s, np.ndarray) else s):
                acc += w * v
            return [acc + row[-1] if self._bias else acc]
        with np.errstate(over="ignore", invalid="ignore"):
            return (self.phi(np.asarray(s, dtype=np.float64)[None, :]) @ self.theta)[0].tolist()


def check_policy(policy, system) -> str | None:
    """Why ``policy`` cannot run on ``system`` (features, action count), or None."""
    m, k = system.state_dim, system.action_dim
    if not policy.state_dim_ok(m):
        return (f"the policy has {policy.n_features} features ({policy.features}), the task {system.name} has "
                f"{m} states ({', '.join(system.state_names)}): {m + (1 if policy.features == 'state_bias' else 0)} "
                f"features needed")
    if policy.action_dim != k:
        return f"the policy gives {policy.action_dim} actions, the task {system.name} takes {k}"
    return None


class CommandShape:
    """How the policy's action becomes the command: saturated to ``limit``, placed at ``indices``
    of a ``size``-value command whose other values are ``safe``'s; and the safe command itself.

    Parameters
    ----------
    limit : ndarray (k,)
        The action limits (finite, > 0).
    size : int
        Values in a command (0: k).
    indices : sequence of int or None
        The command index of each action (None: 0, ..., k - 1); distinct, in [0, size).
    safe : sequence of float or None
        The ``size`` values sent on pause, stop, stale states and exit (None: zeros); finite, each
        action's value within its limit.

    Raises ParameterError naming the parameter (``command_size``, ``command_indices``,
    ``safe_command``) for inconsistent values.
    """

    def __init__(self, limit: np.ndarray, size: int = 0, indices=None, safe=None) -> None:
        self.limit = np.asarray(limit, dtype=np.float64)
        k = self.k = self.limit.size
        self.size = int(size) or k
        if self.size < k:
            raise ParameterError(f"parameter 'command_size' = {size!r}: the task has {k} action"
                                 f"{'s' if k != 1 else ''}; expected 0 (that many) or at least {k}")
        if indices is None or len(indices) == 0:
            if indices is not None and self.size != k:
                raise ParameterError(f"parameter 'command_indices' = []: expected {k} indices in [0, {self.size})")
            idx = list(range(k))
        else:
            vals = list(indices)
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v == int(v)
                       for v in vals):
                raise ParameterError(f"parameter 'command_indices' = {vals!r}: expected integers")
            idx = [int(v) for v in vals]
            if len(idx) != k:
                raise ParameterError(f"parameter 'command_indices' = {idx}: expected {k} (one per action of the "
                                     f"task), got {len(idx)}")
            bad = [i for i in idx if not 0 <= i < self.size]
            if bad:
                raise ParameterError(f"parameter 'command_indices' = {idx}: index {bad[0]} is outside the command "
                                     f"(command_size {self.size}: 0 to {self.size - 1})")
            if len(set(idx)) != k:
                raise ParameterError(f"parameter 'command_indices' = {idx}: the indices must be distinct")
        self.indices = idx
        if safe is None:
            base = [0.0] * self.size
        else:
            base = [float(v) for v in safe]
            if len(base) != self.size:
                raise ParameterError(f"parameter 'safe_command' = {base}: expected {self.size} values "
                                     f"(command_size), got {len(base)}")
            if not all(math.isfinite(v) for v in base):
                raise ParameterError(f"parameter 'safe_command' = {base}: expected finite values")
            for a, i in enumerate(idx):
                if abs(base[i]) > self.limit[a]:
                    raise ParameterError(f"parameter 'safe_command' = {base}: value {base[i]!r} at index {i} "
                                         f"(action {a}) is outside its limit ±{self.limit[a]:g}")
        self.safe = base
        self._plain = idx == list(range(k)) and self.size == k
        self._limits = [float(x) for x in self.limit]

    def command(self, action) -> list | None:
        """The command values of ``action`` (k values), saturated; None if one is not finite (not
        commanded)."""
        a = []
        for v, lim in zip(action, self._limits):
            if not math.isfinite(v):
                return None
            a.append(lim if v > lim else (-lim if v < -lim else v))
        if self._plain:
            return a
        out = list(self.safe)
        for i, v in zip(self.indices, a):
            out[i] = v
        return out

    def is_zero_safe(self) -> bool:
        return all(v == 0.0 for v in self.safe)


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        specs = [s for s in PARAMETERS if s.name != "control"]
        p = declare_and_read(self, specs)
        self.p = p
        self._declare_control()
        check_parameters(self)  # every name declared: a misspelt one is refused first (issue 19)
        if not p["policy_file"] and not p["policy_topic"]:
            raise ParameterError("no policy: set policy_file (a policy file, e.g. from `maxdt align --policy-out`) "
                                 "or policy_topic (a PolicyParameters topic, e.g. /target/policy, with system)")
        self.policy, doc = self._initial_policy(p)
        self.system = self._task(p, doc)
        self.limit = self._action_limit(p, doc)
        if self.policy is not None:
            problem = check_policy(self.policy, self.system)
            if problem:
                raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: {problem}")
        try:
            self.state_map = StateMap.for_task(p["state_type"], self.system.state_names, joints=p["joints"],
                                               state_map=p["state_map"], topic=p["state_topic"],
                                               system=self.system)  # angles wrapped about the goal, as in bags
        except StateMapError as exc:
            which = "state_map" if p["state_map"] else "joints"
            raise ParameterError(f"parameter '{which}' = {p[which]!r}: {exc}") from None
        self.k = self.system.action_dim
        self.shape = CommandShape(self.limit, p["command_size"], p["command_indices"], p["safe_command"])
        self._safe_name = "zero" if self.shape.is_zero_safe() else "safe"
        self._imu_attitude = p["state_type"] == "imu" and bool(_IMU_ATTITUDE & set(self.state_map.sources))
        self.counters = {"states": 0, "commands": 0, "refused_states": 0, "refused_policies": 0, "stale": 0,
                         "resumed": 0, "skipped_states": 0, "policies": 1 if self.policy is not None else 0}
        self._refusals = collections.Counter()  # refused states by reason
        self._lock = threading.Lock()
        self._latency = collections.deque(maxlen=2000)  # seconds, take -> publish
        self._periods = collections.deque(maxlen=AUTO_WINDOW)  # seconds between valid states' publications
        self._auto_timeout, self._auto_age = None, 0
        self._last_state = None
        self._last_command = None  # (policy, command values) of _last_state
        self._last_state_time = None
        self._stale = False
        self._last_error = ""
        self._last_warn = -math.inf
        self._warned = set()
        self._last_refusal_warn = -math.inf
        self._last_map_error = ""
        self._valid_states = 0
        self._paused_zero_sent = False
        self._final_sent = False
        self._started = time.monotonic()
        self.realtime = {"priority": 0, "cpus": None, "memory_locked": False, "refused": []}
        self._create_entities()
        self._spin = None
        when = "on each state" if not p["rate"] else f"{p['rate']:g} Hz"
        layout = "" if self.shape._plain else (f" as values {self.shape.indices} of {self.shape.size} "
                                               f"(the rest {[v for i, v in enumerate(self.shape.safe) if i not in self.shape.indices]})")
        self.get_logger().info(
            f"{self.system.name}: {self.state_map.describe()} from {self._state_sub.topic_name}; commands on "
            f"{self._cmd_pub.topic_name} ({when}){layout}, limits "
            f"{self.limit.tolist()}; policy from {p['policy_file'] or p['policy_topic']}; control {self.control}")

    # ----------------------------------------------------------------- set-up

    def _declare_control(self) -> None:
        from rcl_interfaces.msg import ParameterDescriptor

        spec = next(s for s in PARAMETERS if s.name == "control")
        desc = ParameterDescriptor(description=spec.description, read_only=False, dynamic_typing=True,
                                   additional_constraints=f"one of {', '.join(CONTROL_VALUES)}")
        value = self.declare_parameter("control", spec.default, desc).value
        if value not in CONTROL_VALUES:
            raise ParameterError(f"parameter 'control' = {value!r}: must be one of {', '.join(CONTROL_VALUES)}")
        self.control = value
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_set_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for prm in params:
            if prm.name == "control":
                if prm.value not in CONTROL_VALUES:
                    return SetParametersResult(successful=False, reason=f"parameter 'control' = {prm.value!r}: "
                                                                        f"must be one of {', '.join(CONTROL_VALUES)}")
        for prm in params:
            if prm.name == "control" and prm.value != self.control:
                self.get_logger().info(f"control: {self.control} -> {prm.value}")
                with self._lock:
                    self.control = prm.value
                    self._paused_zero_sent = False
        return SetParametersResult(successful=True)

    def _initial_policy(self, p):
        if not p["policy_file"]:
            return None, {}
        try:
            doc = read_policy_document(p["policy_file"])  # sigma finite and >= 0: unused here
            return MeanPolicy(doc["theta"], doc["features"], role="file"), doc
        except ValueError as exc:
            raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: {exc}") from None

    def _task(self, p, doc):
        name = p["system"] or doc.get("system") or ""
        if not name:
            if p["policy_file"]:
                raise ParameterError(f"parameter 'system': unset, and the policy file {p['policy_file']!r} names no "
                                     f"system; set system (one of {', '.join(system_names())})")
            raise ParameterError(f"parameter 'system': unset; with policy_topic alone the controller needs the "
                                 f"task: set system (one of {', '.join(system_names())})")
        if name not in system_names():
            raise ParameterError(f"parameter 'system' = {name!r}: unknown system; known: {', '.join(system_names())}")
        system = make_system(name)
        names = doc.get("state_names") or []
        if names and list(names) != list(system.state_names):
            raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: its state names {names} are not "
                                 f"{name}'s {list(system.state_names)}")
        return system

    def _action_limit(self, p, doc) -> np.ndarray:
        k = self.system.action_dim
        if p["action_limit"] is not None:
            lim = np.asarray(p["action_limit"], dtype=np.float64).ravel()
            if lim.size == 1:
                lim = np.full(k, float(lim[0]))
            if lim.size != k or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
                raise ParameterError(f"parameter 'action_limit' = {p['action_limit']!r}: expected one finite value "
                                     f"> 0 or {k} (one per action of {self.system.name})")
            return lim
        if doc.get("action_limit") is not None:
            lim = np.asarray(doc["action_limit"], dtype=np.float64).ravel()
            if lim.size != k:
                raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: field 'action_limit' has "
                                     f"{lim.size} values, the task {self.system.name} has {k} actions")
            return lim
        return np.asarray(self.system.action_limit, dtype=np.float64).ravel().copy()

    def _create_entities(self) -> None:
        p = self.p
        hot = ManualCallbackGroup()
        self._state_sub = self.create_subscription(_msg_class(p["state_type"]), p["state_topic"], lambda m: None,
                                                   STATE_QOS, callback_group=hot)
        self._cmd_pub = self.create_publisher(Float64MultiArray, p["command_topic"], qos.FREERUN_COMMAND)
        self._status_pub = status_publisher(self)  # ~/status (STATUS_TOPIC): never /diagnostics
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_lock = threading.Lock()
        self._cmd = Float64MultiArray()
        if p["policy_topic"]:
            from maxdt_interfaces.msg import PolicyParameters

            self._policy_sub = self.create_subscription(PolicyParameters, p["policy_topic"], self._on_policy,
                                                        qos.LATCHED)
        self._diag_timer = self.create_timer(1.0 / p["diagnostics_rate"], self._publish_status)

    # ----------------------------------------------------------------- policy topic

    def _policy_from_msg(self, msg) -> tuple[MeanPolicy | None, str | None]:
        """The policy of a PolicyParameters message, or (None, why it is refused)."""
        from ..convert import from_f64

        system = str(msg.system)
        if system != self.system.name:
            return None, (f"it is for system {system[:60]!r}, the controller runs {self.system.name}" if system else
                          f"it names no system (the controller runs {self.system.name})")
        features = str(msg.feature_map) or "state_bias"
        if features not in FEATURE_MAPS:
            return None, f"unknown feature map {features[:60]!r} (known: {', '.join(FEATURE_MAPS)})"
        theta = from_f64(msg.theta, (int(msg.n_features), int(msg.k)), "PolicyParameters.theta")
        sigma = from_f64(msg.sigma, (int(msg.k),), "PolicyParameters.sigma")
        if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            return None, f"sigma must be finite and >= 0, got {sigma.tolist()[:8]}"
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        policy = MeanPolicy(theta, features, role=str(msg.role), iteration=int(msg.iteration), stamp_ns=stamp)
        problem = check_policy(policy, self.system)
        if problem:
            return None, problem
        with self._lock:
            running = self.policy
        if running is not None and running.role != "file":
            if running.stamp_ns and policy.stamp_ns:
                if policy.stamp_ns < running.stamp_ns:
                    return None, "it is older (header stamp) than the running policy"
            elif policy.role == running.role and policy.iteration < running.iteration:
                return None, (f"iteration {policy.iteration} is older than the running policy's "
                              f"{running.iteration} (role {running.role!r})")
        return policy, None

    def _on_policy(self, msg) -> None:
        try:
            try:
                policy, problem = self._policy_from_msg(msg)
            except ValueError as exc:  # ConversionError, a bad theta
                policy, problem = None, str(exc)
            if problem:
                self.counters["refused_policies"] += 1
                self._error(f"policy on {self.p['policy_topic']} refused: {problem} (refused so far: "
                            f"{self.counters['refused_policies']})")
                return
            with self._lock:
                self.policy = policy
            self.counters["policies"] += 1
            self.get_logger().info(f"new policy from {self.p['policy_topic']} (role {policy.role[:60]!r}, iteration "
                                   f"{policy.iteration})")
            self._publish_status()
        except Exception as exc:  # noqa: BLE001 - never end the executor thread on one message
            self.counters["refused_policies"] += 1
            self._error(f"policy on {self.p['policy_topic']} refused: {type(exc).__name__}: {exc}")

    # ----------------------------------------------------------------- status

    def _error(self, text: str) -> None:
        self._last_error = text
        self._last_warn = time.monotonic()
        self.get_logger().error(text, throttle_duration_sec=1.0)
        self._publish_status()

    def _refuse_state(self, kind: str, text: str) -> None:
        """Count a refused state (by ``kind``); a WARN the first time of each distinct text (up to
        32 of them), otherwise at most one every 5 s."""
        self.counters["refused_states"] += 1
        self._refusals[kind] += 1
        now = time.monotonic()
        self._last_error, self._last_warn = text, now
        first = text not in self._warned and len(self._warned) < 32
        if first or now - self._last_refusal_warn > 5.0:
            self._warned.add(text)
            self._last_refusal_warn = now
            self.get_logger().warning(f"{text} (refused so far: {self.counters['refused_states']}: "
                                      f"{dict(self._refusals)})")
            self._publish_status()

    def status(self) -> dict:
        lat = np.asarray(self._latency) * 1e3
        with self._lock:
            policy = self.policy
        if self.control != "run":
            state = self.control + "d" if self.control == "pause" else "stopping"
        elif policy is None:
            state = "no_policy"
        elif self._last_state_time is None:
            state = "waiting_for_state"
        else:
            state = "stale" if self._stale else "running"
        return {"node": self.get_fully_qualified_name(), "system": self.system.name, "state": state,
                "control": self.control, **self.counters, "refused_by_reason": dict(self._refusals),
                "policy_role": None if policy is None else policy.role,
                "policy_iteration": None if policy is None else policy.iteration,
                "watchdog_timeout": self._watchdog_timeout(),
                "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
                "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
                "realtime": self.realtime, "last_error": self._last_error}

    def _publish_status(self) -> None:
        with self._diag_lock:
            d = self.status()
            self._status_pub.publish(String(data=json.dumps(d)))
            st = DiagnosticStatus()
            st.name = f"maxdt_ros controller: {d['node']}"
            st.hardware_id = self.system.name
            recent = time.monotonic() - self._last_warn < 5.0
            if d["state"] == "no_policy":
                st.level = DiagnosticStatus.ERROR
            elif recent or d["state"] in ("stale", "paused", "waiting_for_state"):
                st.level = DiagnosticStatus.WARN
            else:
                st.level = DiagnosticStatus.OK
            st.message = self._last_error if recent and self._last_error else d["state"]
            st.values = [KeyValue(key=k, value=str(v)) for k, v in d.items() if k != "node"]
            arr = DiagnosticArray()
            arr.header.stamp = self.get_clock().now().to_msg()
            arr.status = [st]
            self._diag_pub.publish(arr)

    # ----------------------------------------------------------------- commanding

    def _watchdog_timeout(self) -> float:
        """``watchdog_timeout``, or (0) automatic from the last :data:`AUTO_WINDOW` state periods
        (publication to publication): the largest of :data:`AUTO_FLOOR_S`, :data:`AUTO_MEDIAN_FACTOR`
        times their median and :data:`AUTO_QUANTILE_FACTOR` times their :data:`AUTO_QUANTILE`
        percentile, at most :data:`AUTO_CEILING_S`; :data:`AUTO_UNMEASURED_S` until
        :data:`AUTO_MIN_PERIODS` are measured. Recomputed every 20 periods. A steady robot's
        irregular moments on a loaded machine (a publisher descheduled for several periods) are
        within it; a robot that stops is declared stale within the floor or 5 periods."""
        if self.p["watchdog_timeout"] > 0:
            return float(self.p["watchdog_timeout"])
        if len(self._periods) < AUTO_MIN_PERIODS:
            return AUTO_UNMEASURED_S
        if self._auto_timeout is None or self._auto_age >= 20:
            self._auto_timeout = auto_watchdog_timeout(self._periods)
            self._auto_age = 0
        return self._auto_timeout

    def _publish(self, values: list) -> None:
        self._cmd.data = values
        self._cmd_pub.publish(self._cmd)
        self.counters["commands"] += 1

    def _command_of(self, policy, state: list) -> list | None:
        """The command of ``state`` under ``policy``, or None (refused: not finite)."""
        return self.shape.command(policy.mean(state))

    def _refuse_command(self, state: list) -> None:
        self._refuse_state("command_not_finite",
                           f"state refused: the policy's command from it is not finite (θᵀΦ(s) overflows; state "
                           f"{np.array2string(np.asarray(state), precision=3, max_line_width=200)}) on {self._state_sub.topic_name}")

    def _imu_problem(self, msg) -> str | None:
        cov = msg.orientation_covariance
        if len(cov) and cov[0] == -1.0:
            return "Imu reports no orientation (orientation_covariance[0] = -1)"
        o = msg.orientation
        norm = math.sqrt(o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w)
        if math.isfinite(norm) and abs(norm - 1.0) > 0.1:
            return f"Imu orientation is not a unit quaternion (norm {norm:.3g}{': no orientation' if norm == 0 else ''})"
        return None

    def _take_states(self, msg_type) -> tuple[list | None, float, float]:
        """The newest valid state of what the subscription holds (m floats), its take time
        (perf_counter) and when it was published (monotonic; see :meth:`_published_at`)."""
        h = self._state_sub.handle
        newest, t_taken, t_pub = None, 0.0, 0.0
        topic = self._state_sub.topic_name
        while True:
            taken = h.take_message(msg_type, False)
            if taken is None:
                break
            t_taken = time.perf_counter()
            msg = taken[0]
            self.counters["states"] += 1
            if self._imu_attitude:
                problem = self._imu_problem(msg)
                if problem:
                    self._refuse_state("imu_no_orientation", f"state refused: {problem} on {topic}: the attitude "
                                                             f"would be wrong")
                    continue
            try:
                s = self.state_map.values(msg)  # plain floats: the same doubles as state_map(msg)
            except StateMapError as exc:
                self._last_map_error = str(exc)
                self._refuse_state("state_map", f"state refused: {exc}")
                continue
            if not all(map(math.isfinite, s)):
                bad = next(i for i, v in enumerate(s) if not math.isfinite(v))
                self._refuse_state("non_finite", f"state refused: non-finite {self.system.state_names[bad]} = "
                                                 f"{s[bad]!r} on {topic}")
                continue
            if newest is not None:
                self.counters["skipped_states"] += 1
            newest, t_pub = s, self._published_at(taken[1])
        return newest, t_taken, t_pub

    @staticmethod
    def _published_at(info) -> float:
        """The monotonic time a state was published: its DDS source timestamp (the publisher's
        system clock) where that is plausible for this host (0-1 s old), else now. The watchdog
        counts from it, so the state's own delivery delay does not lengthen the watchdog."""
        now = time.monotonic()
        try:
            age = (time.time_ns() - int(info["source_timestamp"])) * 1e-9
        except (KeyError, TypeError, ValueError):
            return now
        return now - age if 0.0 <= age < 1.0 else now

    def _on_valid_state(self, s: list, now: float) -> None:
        self._valid_states += 1
        if self._last_state_time is not None and not self._stale:
            self._periods.append(now - self._last_state_time)
            self._auto_age += 1
        self._last_state, self._last_state_time = s, now
        if self._stale:
            self._stale = False
            self.counters["resumed"] += 1
            self.get_logger().info(f"states on {self._state_sub.topic_name} are back: commanding again")
            self._publish_status()

    def _check_watchdog(self, now: float) -> None:
        if self._stale or self._last_state_time is None or self.control != "run":
            return
        if now - self._last_state_time > self._watchdog_timeout():
            self._stale = True
            self.counters["stale"] += 1
            if self.p["stale_action"] == "zero":
                self._publish(list(self.shape.safe))
            self._last_warn = now
            self.get_logger().warning(
                f"no valid state on {self._state_sub.topic_name} for {now - self._last_state_time:.3f} s "
                f"(watchdog {self._watchdog_timeout():.3f} s): stopped commanding "
                f"({f'one {self._safe_name} command sent' if self.p['stale_action'] == 'zero' else 'holding'}); "
                f"resuming when states return")
            self._publish_status()

    def _control_step(self) -> bool:
        """Act on ``control``; False when the node is to stop."""
        with self._lock:
            control, zero_sent = self.control, self._paused_zero_sent
            self._paused_zero_sent = True
        if control == "run" or zero_sent:
            return control != "stop"
        self._publish(list(self.shape.safe))  # pause or stop: one safe command
        self._publish_status()
        return control != "stop"

    def _on_state(self, s: list, t_taken: float, t_pub: float, period) -> None:
        """A valid state: its command (on each state) or the one to send at the next tick."""
        with self._lock:
            policy = self.policy
        if policy is not None:
            cmd = self._command_of(policy, s)
            if cmd is None:
                self._refuse_command(s)
                return
            self._last_command = (policy, cmd)
        else:
            self._last_command = None
        self._on_valid_state(s, t_pub)
        if period is None and policy is not None and self.control == "run":
            self._publish(self._last_command[1])
            self._latency.append(time.perf_counter() - t_taken)

    def _tick(self) -> None:
        """``rate`` > 0: the command of the latest state under the running policy."""
        if self.control != "run" or self._stale or self._last_state is None:
            return
        with self._lock:
            policy = self.policy
        if policy is None:
            return
        t0 = time.perf_counter()
        last = self._last_command
        if last is not None and last[0] is policy:
            cmd = last[1]
        else:
            cmd = self._command_of(policy, self._last_state)
            if cmd is None:
                self._refuse_command(self._last_state)
                return
            self._last_command = (policy, cmd)
        self._publish(cmd)
        self._latency.append(time.perf_counter() - t0)

    def _loop(self) -> int:
        msg_type = _msg_class(self.p["state_type"])
        waiter = Waiter(self.context, subscriptions=[self._state_sub])
        rate = self.p["rate"]
        period = 1.0 / rate if rate > 0 else None
        next_tick = time.monotonic()
        ok = self.context.ok
        why = "exiting"
        try:
            while True:
                now = time.monotonic()
                timeout = 0.25
                if self._last_state_time is not None and not self._stale:
                    timeout = min(timeout, max(self._last_state_time + self._watchdog_timeout() - now, 0.0) + 1e-4)
                if period is not None:
                    timeout = min(timeout, max(next_tick - now, 0.0))
                waiter.wait_once(timeout)
                if not ok():
                    raise ExternalShutdownException()
                if signal_received() is not None:  # a signal whose exception something swallowed
                    raise KeyboardInterrupt(signal_received())
                s, t_taken, t_pub = self._take_states(msg_type)
                now = time.monotonic()
                running = self._control_step()
                if not running:
                    self._final_sent = True  # _control_step sent it
                    self._wait_delivered()
                    self.get_logger().info(f"control = stop: one {self._safe_name} command sent, exiting")
                    return 0
                if s is not None:
                    self._on_state(s, t_taken, t_pub, period)
                elif self._valid_states == 0:
                    self._check_first_state(now)
                if period is not None and now >= next_tick:
                    next_tick = max(next_tick + period, now - period)
                    self._tick()
                self._check_watchdog(now)
        except KeyboardInterrupt as exc:
            why = f"interrupted ({exc})" if str(exc) else "interrupted"
            raise
        except ExternalShutdownException:
            why = "ROS shut down"
            raise
        except Exception as exc:
            if not ok():
                why = "ROS shut down"
                raise ExternalShutdownException() from None
            why = f"interrupted ({signal_received()})" if signal_received() else type(exc).__name__
            raise
        finally:
            try:
                self.send_final_command(why)
            finally:
                waiter.destroy()

    def _wait_delivered(self) -> None:
        from rclpy.duration import Duration

        try:
            self._cmd_pub.wait_for_all_acked(Duration(seconds=1.0))  # the command is delivered
        except Exception:  # noqa: BLE001 - the context may be going
            pass

    def send_final_command(self, why: str = "exiting") -> bool:
        """One safe command (zeros unless ``safe_command``) before the node exits, once, with
        SIGINT/SIGTERM held back until it is delivered (or 1 s); False if it could not be sent."""
        if self._final_sent:
            return True
        self._final_sent = True
        try:
            with critical():
                if not self.context.ok():
                    return False
                self._publish(list(self.shape.safe))
                self._wait_delivered()
                self.get_logger().info(f"{why}: one {self._safe_name} command sent on {self._cmd_pub.topic_name}")
                return True
        except KeyboardInterrupt:
            raise
        except Exception:  # noqa: BLE001 - the context is gone: nothing can be sent
            return False

    def _check_first_state(self, now: float) -> None:
        waited = now - self._started
        timeout = self.p["state_timeout"]
        topic = self._state_sub.topic_name
        refused = self.counters["refused_states"]
        if timeout > 0 and waited > timeout:
            if refused and self._refusals["state_map"] == refused:
                which = "state_map" if self.p["state_map"] else "joints"
                raise ParameterError(f"parameter '{which}' = {self.p[which]!r} does not fit this robot: no valid "
                                     f"state within {timeout:g} s, {refused} refused: {self._last_map_error}")
            if refused:
                raise TimeoutError(f"no valid state on {topic} ({self.p['state_type']}) within {timeout:g} s of "
                                   f"start-up: {refused} received, all refused ({dict(self._refusals)}; the last: "
                                   f"{self._last_error})")
            pubs = self.count_publishers(topic)
            raise TimeoutError(f"no state on {topic} ({self.p['state_type']}) within "
                               f"{timeout:g} s of start-up ({pubs} publisher{'s' if pubs != 1 else ''} on it): is the "
                               f"robot running, and is state_topic right?")
        if waited > 5.0 and now - self._last_warn > 5.0:
            self._last_warn = now
            self.get_logger().warning(f"still waiting for a {'valid ' if refused else ''}state on {topic} "
                                      f"({self.count_publishers(topic)} publishers, {refused} refused)")

    # ----------------------------------------------------------------- run

    def _realtime(self) -> None:
        """``realtime_priority``, ``cpu_affinity``, ``lock_memory`` (:mod:`maxdt_ros.ros.realtime`), and
        the collector frozen: applied once every thread exists, each refusal said once."""
        from .. import realtime

        p = self.p
        cpus = [int(c) for c in p["cpu_affinity"]] if p["cpu_affinity"] else None
        try:
            self.realtime = realtime.apply(p["realtime_priority"], cpus, p["lock_memory"])
        except ValueError as exc:
            raise ParameterError(f"parameter 'cpu_affinity' = {p['cpu_affinity']!r}: {exc}") from None
        for why in self.realtime["refused"]:
            self.get_logger().warning(f"{why}; running on without it")
        if self.realtime["priority"] or self.realtime["cpus"] or self.realtime["memory_locked"]:
            self.get_logger().info(f"real-time: SCHED_FIFO {self.realtime['priority'] or 'off'}, cores "
                                   f"{self.realtime['cpus'] or 'any'}, memory "
                                   f"{'locked' if self.realtime['memory_locked'] else 'not locked'}")

    def run(self) -> int:
        self._publish_status()
        self._spin = BackgroundSpin(self)
        self._realtime()
        return self._loop()

    def close(self) -> None:
        if self._spin is not None:
            self._spin.stop()
            self._spin = None
        self.send_final_command("closing")  # (the loop's finally has sent it, unless the loop never ran)


def main(args=None) -> int:
    # deferred signals, as the simulator's (an orderly stop: the executor thread joined first)
    return run_node(ControllerNode, args, prog="controller", deferred_signals=True,
                    help_text=lambda: help_text("controller", SUMMARY, PARAMETERS, EXTRA_HELP))


if __name__ == "__main__":
    import sys

    sys.exit(main())
