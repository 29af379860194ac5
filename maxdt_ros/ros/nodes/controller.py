"""Controller node: a linear policy on a free-running robot.

Topics (relative names resolve in the node's namespace)::

    state_topic    sensor_msgs/JointState | sensor_msgs/Imu | maxdt_interfaces/StateBatch   in  best effort
                   (matches reliable and best-effort publishers), depth 5
    command_topic  std_msgs/Float64MultiArray  out  reliable, depth 10 (the ros2_control forward-command
                                                    convention: k values, the actions)
    policy_topic   maxdt_interfaces/PolicyParameters in  latched (optional)
    ~/status       std_msgs/String (JSON)       out  latched: state, counters, latency, last error
    /diagnostics   diagnostic_msgs/DiagnosticArray out  the same as one status (OK running; WARN paused,
                                                    stale or after a refusal; ERROR without a policy)

The state message becomes the task's state vector with :class:`maxdt_ros.bags.foreign.StateMap`
(the same code that reads a robot's bag, so the recorded and the live state are the same numbers):
JointState joints by name (``joints`` / ``state_map``; their order in the message does not matter),
Imu attitude and rates, or env 0 of a StateBatch. The command is the policy's mean
``θᵀΦ(s)`` saturated to the action limits, published on each state message (``rate`` 0) or at
``rate`` Hz from the latest state.

Refusals: a state with a NaN or inf is refused (counted, logged, no command from it; if no valid
state follows, the watchdog takes over); a policy of the wrong shape for the task is refused (from
``policy_file``: exit 2 naming the file; from ``policy_topic``: logged, counted, the running policy
is kept); a JointState without a joint of the map stops the node (exit 1) naming the joint and the
joints the message has, since no state can come from that robot.

Watchdog: no valid state for ``watchdog_timeout`` (0: 1.5 measured state periods, at least 1.2 times
the 99th percentile of the recent ones), counted from the last valid state's publication (its DDS
source timestamp, where plausible for this host) → the node stops
commanding (``stale_action`` zero: one zero command first), says so once, and resumes with the next
valid state. No state at all within ``state_timeout`` of start-up → exit 1 naming the topic.

Start, pause, stop: the run-time parameter ``control`` (``run``, ``pause``: one zero command, then
none; ``stop``: one zero command and exit 0).

The state path runs in a wait-set loop in the main thread (lowest latency, and the watchdog's
deadline is the wait's timeout); parameters, the policy topic and diagnostics are spun by an
executor in a second thread.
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
from ...core.policy import LinearGaussianPolicy
from ...core.policy_file import load_policy
from ...core.systems import make_system, system_names
from .. import qos
from ..params import ParameterError, check_parameters, declare_and_read, help_text
from ..waitset import ManualCallbackGroup, Waiter
from . import BackgroundSpin, run_node, status_publisher
from .controller_params import CONTROL_VALUES, EXTRA_HELP, NODE_NAME, PARAMETERS, SUMMARY

#: the state subscription: best effort matches every publisher; a short queue (only the newest counts)
STATE_QOS = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)

_MSG_TYPES = {"joint_state": ("sensor_msgs.msg", "JointState"), "imu": ("sensor_msgs.msg", "Imu"),
              "state_batch": ("maxdt_interfaces.msg", "StateBatch")}


def _msg_class(kind: str):
    import importlib

    module, name = _MSG_TYPES[kind]
    return getattr(importlib.import_module(module), name)


def check_policy(policy: LinearGaussianPolicy, system) -> str | None:
    """Why ``policy`` cannot run on ``system`` (features, action count), or None."""
    m, k = system.state_dim, system.action_dim
    if not policy.state_dim_ok(m):
        return (f"the policy has {policy.n_features} features ({policy.features}), the task {system.name} has "
                f"{m} states ({', '.join(system.state_names)}): {m + (1 if policy.features == 'state_bias' else 0)} "
                f"features needed")
    if policy.action_dim != k:
        return f"the policy gives {policy.action_dim} actions, the task {system.name} takes {k}"
    return None


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        specs = [s for s in PARAMETERS if s.name != "control"]
        p = declare_and_read(self, specs)
        self.p = p
        self._declare_control()
        check_parameters(self)  # every name declared: a misspelt one is refused first (issue 19)
        self.policy, doc = self._initial_policy(p)
        self.system = self._task(p, doc)
        self.limit = self._action_limit(p, doc)
        if self.policy is not None:
            problem = check_policy(self.policy, self.system)
            if problem:
                raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: {problem}")
        if self.policy is None and not p["policy_topic"]:
            raise ParameterError("no policy: set policy_file or policy_topic")
        try:
            self.state_map = StateMap.for_task(p["state_type"], self.system.state_names, joints=p["joints"],
                                               state_map=p["state_map"], topic=p["state_topic"])
        except StateMapError as exc:
            which = "state_map" if p["state_map"] else "joints"
            raise ParameterError(f"parameter '{which}' = {p[which]!r}: {exc}") from None
        self.k = self.system.action_dim
        self.counters = {"states": 0, "commands": 0, "refused_states": 0, "refused_policies": 0, "stale": 0,
                         "resumed": 0, "skipped_states": 0, "policies": 1 if self.policy is not None else 0}
        self._lock = threading.Lock()
        self._latency = collections.deque(maxlen=2000)  # seconds, take -> publish
        self._periods = collections.deque(maxlen=200)  # wall seconds between valid states
        self._auto_timeout, self._auto_age = None, 0
        self._last_state = None
        self._last_state_time = None
        self._stale = False
        self._last_error = ""
        self._last_warn = -math.inf
        self._paused_zero_sent = False
        self._started = time.monotonic()
        self._create_entities()
        self._spin = None
        when = "on each state" if not p["rate"] else f"{p['rate']:g} Hz"
        self.get_logger().info(
            f"{self.system.name}: {self.state_map.describe()} from {self._state_sub.topic_name}; commands on "
            f"{self._cmd_pub.topic_name} ({when}), limits "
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
            return load_policy(p["policy_file"])
        except ValueError as exc:
            raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: {exc}") from None

    def _task(self, p, doc):
        name = p["system"] or doc.get("system") or ""
        if not name:
            raise ParameterError("parameter 'system': unset, and the policy file names no system")
        if name not in system_names():
            raise ParameterError(f"parameter 'system' = {name!r}: unknown system; known: {', '.join(system_names())}")
        system = make_system(name)
        names = doc.get("state_names") or []
        if names and list(names) != list(system.state_names):
            raise ParameterError(f"parameter 'policy_file' = {p['policy_file']!r}: its state names {names} are not "
                                 f"{name}'s {list(system.state_names)}")
        return system

    def _action_limit(self, p, doc) -> np.ndarray:
        lim = p["action_limit"] if p["action_limit"] is not None else (doc.get("action_limit")
                                                                      or self.system.action_limit.tolist())
        lim = np.asarray(lim, dtype=np.float64).ravel()
        k = self.system.action_dim
        if lim.size == 1:
            lim = np.full(k, float(lim[0]))
        if lim.size != k or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
            raise ParameterError(f"parameter 'action_limit' = {lim.tolist()}: expected {k} finite values > 0")
        return lim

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

    def _on_policy(self, msg) -> None:
        from ..convert import msg_to_policy

        try:
            policy = msg_to_policy(msg)
            problem = check_policy(policy, self.system)
        except ValueError as exc:
            problem = str(exc)
        if problem:
            self.counters["refused_policies"] += 1
            self._error(f"policy on {self.p['policy_topic']} refused: {problem}")
            return
        with self._lock:
            self.policy = policy
        self.counters["policies"] += 1
        self.get_logger().info(f"new policy from {self.p['policy_topic']} (role {msg.role!r}, iteration "
                               f"{msg.iteration})")
        self._publish_status()

    # ----------------------------------------------------------------- status

    def _error(self, text: str) -> None:
        self._last_error = text
        self._last_warn = time.monotonic()
        self.get_logger().error(text, throttle_duration_sec=1.0)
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
                "control": self.control, **self.counters,
                "watchdog_timeout": self._watchdog_timeout(),
                "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
                "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
                "last_error": self._last_error}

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
        """``watchdog_timeout``, or (0) 1.5 median state periods, but at least 1.2 times the 99th
        percentile of the last 200 periods: a steady robot is declared stale within 2 of its
        periods, one whose states arrive irregularly (a loaded machine) not at every late state."""
        if self.p["watchdog_timeout"] > 0:
            return float(self.p["watchdog_timeout"])
        if len(self._periods) < 3:
            return 0.5  # until the state period is measured
        if self._auto_timeout is None or self._auto_age >= 20:
            per = np.asarray(self._periods)
            self._auto_timeout = max(1.5 * float(np.median(per)), 1.2 * float(np.percentile(per, 99)))
            self._auto_age = 0
        return self._auto_timeout

    def _publish(self, action: np.ndarray) -> None:
        self._cmd.data = [float(x) for x in action]
        self._cmd_pub.publish(self._cmd)
        self.counters["commands"] += 1

    def _command(self, state: np.ndarray, t_taken: float) -> None:
        with self._lock:
            policy = self.policy
        if policy is None:
            return
        a = np.clip(policy.mean(state[None, :])[0], -self.limit, self.limit)
        self._publish(a)
        self._latency.append(time.perf_counter() - t_taken)

    def _take_states(self, msg_type) -> tuple[np.ndarray | None, float, float]:
        """The newest valid state of what the subscription holds, its take time (perf_counter) and
        when it was published (monotonic; see :meth:`_published_at`)."""
        h = self._state_sub.handle
        newest, t_taken, t_pub = None, 0.0, 0.0
        while True:
            taken = h.take_message(msg_type, False)
            if taken is None:
                break
            t_taken = time.perf_counter()
            msg = taken[0]
            self.counters["states"] += 1
            try:
                s = self.state_map(msg)
            except StateMapError as exc:
                which = "state_map" if self.p["state_map"] else "joints"
                raise ParameterError(f"parameter '{which}' = {self.p[which]!r} does not fit this robot: {exc}") from None
            if not np.all(np.isfinite(s)):
                self.counters["refused_states"] += 1
                bad = int(np.argwhere(~np.isfinite(s))[0][0])
                self._error(f"state refused: non-finite {self.system.state_names[bad]} = {float(s[bad])!r} on "
                            f"{self._state_sub.topic_name} (refused so far: {self.counters['refused_states']})")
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

    def _on_valid_state(self, s: np.ndarray, now: float) -> None:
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
                self._publish(np.zeros(self.k))
            self._last_warn = now
            self.get_logger().warning(
                f"no valid state on {self._state_sub.topic_name} for {now - self._last_state_time:.3f} s "
                f"(watchdog {self._watchdog_timeout():.3f} s): stopped commanding "
                f"({'one zero command sent' if self.p['stale_action'] == 'zero' else 'holding'}); "
                f"resuming when states return")
            self._publish_status()

    def _control_step(self) -> bool:
        """Act on ``control``; False when the node is to stop."""
        with self._lock:
            control, zero_sent = self.control, self._paused_zero_sent
            self._paused_zero_sent = True
        if control == "run" or zero_sent:
            return control != "stop"
        self._publish(np.zeros(self.k))  # pause or stop: one zero command
        self._publish_status()
        return control != "stop"

    def _loop(self) -> int:
        msg_type = _msg_class(self.p["state_type"])
        waiter = Waiter(self.context, subscriptions=[self._state_sub])
        rate = self.p["rate"]
        period = 1.0 / rate if rate > 0 else None
        next_tick = time.monotonic()
        ok = self.context.ok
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
                s, t_taken, t_pub = self._take_states(msg_type)
                now = time.monotonic()
                running = self._control_step()
                if not running:
                    from rclpy.duration import Duration

                    self._cmd_pub.wait_for_all_acked(Duration(seconds=1.0))  # the zero command is delivered
                    self.get_logger().info("control = stop: one zero command sent, exiting")
                    return 0
                if s is not None:
                    self._on_valid_state(s, t_pub)
                    if period is None and self.control == "run":
                        self._command(s, t_taken)
                elif self._last_state_time is None:
                    self._check_first_state(now)
                if period is not None and now >= next_tick:
                    next_tick = max(next_tick + period, now - period)
                    if self.control == "run" and not self._stale and self._last_state is not None:
                        self._command(self._last_state, time.perf_counter())
                self._check_watchdog(now)
        except ExternalShutdownException:
            raise
        except Exception:
            if not ok():
                raise ExternalShutdownException() from None
            raise
        finally:
            waiter.destroy()

    def _check_first_state(self, now: float) -> None:
        waited = now - self._started
        timeout = self.p["state_timeout"]
        if timeout > 0 and waited > timeout:
            pubs = self.count_publishers(self._state_sub.topic_name)
            raise TimeoutError(f"no state on {self._state_sub.topic_name} ({self.p['state_type']}) within "
                               f"{timeout:g} s of start-up ({pubs} publisher{'s' if pubs != 1 else ''} on it): is the "
                               f"robot running, and is state_topic right?")
        if waited > 5.0 and now - self._last_warn > 5.0:
            self._last_warn = now
            self.get_logger().warning(f"still waiting for a state on {self._state_sub.topic_name} "
                                      f"({self.count_publishers(self._state_sub.topic_name)} publishers)")

    # ----------------------------------------------------------------- run

    def run(self) -> int:
        self._publish_status()
        self._spin = BackgroundSpin(self)
        return self._loop()

    def close(self) -> None:
        if self._spin is not None:
            self._spin.stop()
            self._spin = None


def main(args=None) -> int:
    # deferred signals, as the simulator's (an orderly stop: the executor thread joined first)
    return run_node(ControllerNode, args, prog="controller", deferred_signals=True,
                    help_text=lambda: help_text("controller", SUMMARY, PARAMETERS, EXTRA_HELP))


if __name__ == "__main__":
    import sys

    sys.exit(main())
