"""Simulator node: one of the core systems, a batch of n environments, lock-step or free-run.

Topics and services (relative to the node's namespace)::

    state         maxdt_interfaces/StateBatch     out  reliable, depth 10 (every step, whole batch)
    command       maxdt_interfaces/CommandBatch   in   lock-step mode: one dt per valid command
                  std_msgs/Float64MultiArray      in   free-run mode: n*k or k values, held
    reset         maxdt_interfaces/srv/Reset      srv  start states in, first StateBatch out
    joint_states  sensor_msgs/JointState          out  env 0 (sensor-data QoS, at most joint_states_rate Hz)
    imu           sensor_msgs/Imu                 out  instead of joint_states for the quadrotor
    description   std_msgs/String (JSON)          out  latched: system, names, parameters, dt, ..., instance
    ~/status      std_msgs/String (JSON)          out  latched: counters (rejected_commands, ...), last error
                                                       (``<ns>/simulator/status``: private, see STATUS_TOPIC)
    /diagnostics  diagnostic_msgs/DiagnosticArray out  the same as one DiagnosticStatus (the ROS tools'
                                                       topic: rqt_robot_monitor, Foxglove); both at
                                                       ``diagnostics_rate`` Hz and at once on a change
                                                       (reset, rejection)

The quadrotor is attitude-only (roll, pitch, yaw and their rates; no position): ``imu`` carries
the orientation as a quaternion and ``angular_velocity`` as *body* rates (p, q, r), converted
from the state's Euler-angle rates with the ZYX kinematics, as sensor_msgs/Imu defines it. In
free-run the angles of the state (every system's ``angle_indices``) are wrapped to [-pi, pi)
after each tick; the dynamics are 2 pi-periodic in them, so this changes nothing but the numbers
published. Lock-step states are never wrapped (they are the core's, bit for bit).

Lock-step protocol: a reset with ``episode_id`` e starts episode e at step 0 (the response carries
the step-0 StateBatch, which is also published on ``state``). A CommandBatch is applied only if its
``episode_id`` is e, its ``step`` is the current step, ``n``/``k`` match the batch and the action
dimension, it holds n*k finite values; then the batch advances one ``dt`` with the core's
``System.step`` and the new StateBatch (step + 1) is published. A repeat of the last applied
command (same episode, step and actions) re-publishes the last state without integrating (so a
client may retransmit after a lost first message). Anything else is rejected: an error is logged,
``rejected_commands`` in ``~/status`` goes up, and the node keeps running.

Another sensor convention: ``observe`` (a YAML/JSON mapping, :mod:`maxdt_ros.core.systems.observe`,
e.g. ``-p observe:='{yaw_turn: 90}'``) makes ``state``, ``command`` and ``reset`` speak the observed
coordinates (order, units, signs, a quadrotor's frame turned about yaw), exactly as the in-process
task built with the same option; ``description`` carries the composed convention. ``joint_states`` and
``imu`` stay in the model's frame and SI units (what sensor_msgs defines), and a free-run simulator
wraps an angle observed in degrees to [-180, 180).

A lab bench: ``actuation_delay`` (whole steps), ``actuator_lag`` (s), ``sensor_noise``,
``disturbance``, ``process_noise`` (per-coordinate stds) and ``noise_seed`` step the batch through
:mod:`maxdt_ros.core.systems.conditions`, the in-process environments' implementation: ``state``
(and ``joint_states`` / ``imu``) carry the noisy observation, a reset clears the delay buffer and
the noise of each environment is drawn from its start state, so the graph equals the in-process
run bit for bit; ``description`` carries the conditions (a learner built for others refuses).

Parameters: ``params.<name>`` (the physical parameters) change at run time (``ros2 param set``):
the new value is validated by building the system with it (a bad one is refused with the reason)
and applied at the next reset (lock-step) or tick (free-run), when ``description`` is published
again (a learner driving it then stops with SimulatorMismatch, naming both values). Every other
parameter is read-only (its description says so): restart the node to change it.

The lock-step path (command, reset) runs in a wait-set loop in the main thread (see
:mod:`maxdt_ros.ros.waitset`); everything else (parameter services, ...) is spun by an executor
in a second thread.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import threading
import time
import uuid

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

from maxdt_interfaces.msg import CommandBatch, StateBatch
from maxdt_interfaces.srv import Reset

from ...core.systems import SYSTEMS, make_system, system_names
from ...core.systems.conditions import CONDITION_KEYS, ConditionsError
from ...core.systems.observe import ObservationError, observe_from_text
from .. import qos
from ..convert import ConversionError, request_to_states, states_to_msg
from ..params import ParameterError, check_parameters, declare_and_read, help_text, timer_period
from ..waitset import ManualCallbackGroup, Waiter
from . import BackgroundSpin, run_node, status_publisher
from .simulator_params import EXTRA_HELP, NODE_NAME, PARAMETERS, RUNTIME_NOTE, SUMMARY, SYSTEM_DEFAULTS


def _system_kwargs(p: dict) -> dict:
    kw = {}
    if p["dt"]:
        kw["dt"] = p["dt"]
    if p["substeps"]:
        kw["substeps"] = p["substeps"]
    if p["action_limit"] is not None:
        kw["action_limit"] = p["action_limit"]
    if p["start_spread"] is not None:
        kw["start_spread"] = p["start_spread"]
    observe = observe_from_text(p.get("observe", ""))
    if observe is not None:
        kw["observe"] = observe
    for key in CONDITION_KEYS:  # bench conditions: unset lists and zeros change nothing
        v = p.get(key)
        if v is not None and v != []:
            kw[key] = v[0] if isinstance(v, list) and len(v) == 1 else v
    return kw


def describe(system, mode: str = "lockstep", batch_size: int = 1) -> dict:
    """The ``description`` JSON: what a client needs to check it simulates the same task."""
    return {
        "system": system.name,
        "state_names": list(system.state_names),
        "action_names": list(system.action_names),
        "parameters": dict(system.params),
        "dt": system.dt,
        "substeps": system.substeps,
        "action_limit": system.action_limit.tolist(),
        "observe": None if system.observation is None else system.observation.describe(type(system)),
        "conditions": None if system.conditions is None else system.conditions.describe(),
        "mode": mode,
        "batch_size": batch_size,
    }


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """x, y, z, w of the ZYX (yaw-pitch-roll) rotation."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def body_rates(roll: float, pitch: float, roll_rate: float, pitch_rate: float,
               yaw_rate: float) -> tuple[float, float, float]:
    """Body angular velocity (p, q, r) from ZYX Euler angles and their rates.

    sensor_msgs/Imu.angular_velocity is the body rate, not the Euler-angle rates the quadrotor's
    state holds; they differ away from level attitude. ``omega_body = W(roll, pitch) @ (roll_rate,
    pitch_rate, yaw_rate)`` with the ZYX kinematic matrix (yaw does not enter)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (roll_rate - sp * yaw_rate,
            cr * pitch_rate + sr * cp * yaw_rate,
            -sr * pitch_rate + cr * cp * yaw_rate)


def wrap_angles(x, period=2.0 * math.pi):
    """Angles to [-period/2, period/2) (elementwise; ``period`` per column or one number)."""
    half = 0.5 * np.asarray(period, dtype=np.float64)
    return (np.asarray(x) + half) % (2.0 * half) - half


class SimulatorNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p, overrides = self._read_parameters()
        self.p = p
        self._overrides = overrides
        self._pending = None  # (overrides, system) of an accepted `param set`, applied at the next reset
        self.mode = p["mode"]
        sys_ = self.system
        if self.mode == "freerun":  # refused before anything is created (rclpy would raise a TypeError)
            self._tick_period = timer_period("realtime_factor", p["realtime_factor"], sys_.dt / p["realtime_factor"],
                                             f"dt {sys_.dt:g} s / realtime_factor")
        self._m, self._k = sys_.state_dim, sys_.action_dim
        self._names = list(sys_.state_names)
        self._angles = list(getattr(sys_, "angle_indices", ()))
        self._periods = np.asarray(getattr(sys_, "angle_periods", ()) or [2.0 * math.pi] * len(self._angles))
        rng = np.random.default_rng(p["seed"])
        self._states = sys_.sample_start(rng, p["batch_size"])
        self._start_conditions()
        self._episode = 0
        self._step = 0
        self._has_episode = self.mode == "freerun"
        self._last_cmd = None
        self._last_state_msg = None
        self._last_actions = np.zeros((p["batch_size"], self._k))
        self.counters = {"steps": 0, "resets": 0, "rejected_commands": 0, "rejected_resets": 0,
                         "retransmits": 0}
        self._last_error = ""
        self._lock = threading.Lock()

        self._create_entities()
        self._sensor_period = (1.0 / p["joint_states_rate"]) if p["joint_states_rate"] > 0 else math.inf
        self._sensor_next = 0.0
        self._out = StateBatch()
        self._out.header.frame_id = p["frame_id"]
        # a new instance id per process: a client sees that the simulator was restarted (and its
        # episode lost) as soon as the new instance's latched description reaches it
        self.instance = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self._desc_pub.publish(String(data=json.dumps({**describe(sys_, self.mode, p["batch_size"]),
                                                       "instance": self.instance})))
        self._publish_diagnostics()
        # steady diagnostics (a reset or a rejection also publishes at once): never stale
        self._diag_timer = self.create_timer(1.0 / p["diagnostics_rate"], self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._spin = None  # the executor thread of run()
        self._freerun_executor = None  # run()'s executor in free-run mode
        self.get_logger().info(
            f"{sys_.name} ({', '.join(self._names)}), dt {sys_.dt:g} s, {self.mode}, batch {p['batch_size']}"
            + (f", observe {p['observe']}" if sys_.observation is not None else "")
            + (f", params {overrides}" if overrides else ""))

    def _read_parameters(self) -> tuple[dict, dict]:
        """Declare and read every parameter (the system-dependent defaults with the system's
        values), build the system; (parameters, physical parameter overrides)."""
        p = declare_and_read(self, PARAMETERS[:1])
        if p["system"] not in system_names():
            raise ParameterError(f"parameter 'system' = {p['system']!r}: unknown system; known: "
                                 f"{', '.join(system_names())}")
        cls = SYSTEMS[p["system"]]
        # the system-dependent defaults are declared with the system's values (not unset), so a
        # `ros2 param dump` holds numbers that load back with --params-file
        specs = [dataclasses.replace(spec, default=[float(x) for x in getattr(cls, SYSTEM_DEFAULTS[spec.name])])
                 if spec.name in SYSTEM_DEFAULTS else spec for spec in PARAMETERS[1:]]
        p.update(declare_and_read(self, specs))
        overrides = self._physical_parameters(p["system"])
        check_parameters(self)  # every name declared: refuse unknown ones before anything is said
        try:
            self.system = make_system(p["system"], params=overrides, **_system_kwargs(p))
        except ObservationError as exc:
            raise ParameterError(f"parameter 'observe' = {p['observe']!r}: {exc}") from None
        except ConditionsError as exc:
            key = next((k for k in CONDITION_KEYS if f": {k}:" in str(exc)), "?")
            raise ParameterError(f"parameter '{key}' = {p.get(key)!r}: {exc}") from None
        except ValueError as exc:
            m = re.search(r"parameter '(\w+)'", str(exc))
            if m:
                raise ParameterError(f"parameter 'params.{m.group(1)}': {exc}") from None
            raise ParameterError(f"invalid system parameters: {exc}") from None
        return p, overrides

    def _create_entities(self) -> None:
        """Publishers, the reset service and the command subscription (lock-step: on a manual
        callback group, served by the wait-set loop; free-run: the executor) and the tick timer."""
        p, sys_ = self.p, self.system
        hot = ManualCallbackGroup() if self.mode == "lockstep" else None
        self._state_pub = self.create_publisher(StateBatch, "state", qos.STATE)
        self._desc_pub = self.create_publisher(String, "description", qos.LATCHED)
        self._diag_pub = status_publisher(self)  # ~/status: never /diagnostics (the array's)
        self._diag_array_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_lock = threading.Lock()
        self._last_reject_time = -math.inf
        self._sensor_pub, self._sensor_msg = self._make_sensor_publisher()
        self._reset_srv = self.create_service(Reset, "reset", self._on_reset, qos_profile=qos.SERVICE,
                                              callback_group=hot)  # 256 requests kept (a burst is answered)
        if self.mode == "lockstep":
            self._cmd_sub = self.create_subscription(CommandBatch, "command", self._on_command, qos.COMMAND,
                                                     callback_group=hot)
            self._timer = None
        else:
            self._cmd_sub = self.create_subscription(Float64MultiArray, "command", self._on_freerun_command,
                                                     qos.FREERUN_COMMAND)
            self._timer = self.create_timer(self._tick_period, self._tick)

    # ----------------------------------------------------------------- parameters

    def _physical_parameters(self, system: str) -> dict:
        """``params.<name>`` for each physical parameter of ``system``; unknown names are errors."""
        from rcl_interfaces.msg import ParameterDescriptor

        defaults = SYSTEMS[system].parameter_defaults
        given = {}
        overrides = getattr(self, "_parameter_overrides", {}) or {}
        unknown = sorted(k[len("params."):] for k in overrides
                         if k.startswith("params.") and k[len("params."):] not in defaults)
        if unknown:
            raise ParameterError(f"parameter 'params.{unknown[0]}': {system} has no parameter {unknown[0]!r}; "
                                 f"known: {', '.join(defaults)}")
        for name, default in defaults.items():
            desc = ParameterDescriptor(description=f"{system} physical parameter {name} (default {default:g}); "
                                                   f"{RUNTIME_NOTE}",
                                       read_only=False, dynamic_typing=True)
            value = self.declare_parameter(f"params.{name}", float(default), desc).value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"parameter 'params.{name}': expected a number, got {value!r}")
            if float(value) != float(default):
                given[name] = float(value)
        return given

    def _on_set_parameters(self, params):
        """``ros2 param set`` of ``params.<name>``: validated by building the system with the
        new values (a bad value is refused with the reason); applied at the next reset
        (lock-step) or tick (free-run), when the description is published again."""
        from rcl_interfaces.msg import SetParametersResult

        physical = [prm for prm in params if prm.name.startswith("params.")]
        if not physical:
            return SetParametersResult(successful=True)
        with self._lock:
            pending = dict(self._overrides if self._pending is None else self._pending[0])
        for prm in physical:
            value = prm.value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return SetParametersResult(successful=False,
                                           reason=f"parameter '{prm.name}': expected a number, got {value!r}")
            pending[prm.name[len("params."):]] = float(value)
        try:
            system = make_system(self.system.name, params=pending, **_system_kwargs(self.p))
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=f"parameter '{physical[0].name}': {exc}")
        with self._lock:
            self._pending = (pending, system)
        when = "at the next reset" if self.mode == "lockstep" else "at the next tick"
        self.get_logger().info(f"{', '.join(f'{prm.name} = {prm.value!r}' for prm in physical)}: applied {when}")
        return SetParametersResult(successful=True)

    def _apply_pending(self) -> None:
        """Switch to the system of the last accepted parameter change (under ``self._lock``)."""
        if self._pending is None:
            return
        self._overrides, self.system = self._pending
        self._pending = None
        self._desc_pub.publish(String(data=json.dumps({**describe(self.system, self.mode, self.p["batch_size"]),
                                                       "instance": self.instance})))
        self.get_logger().info(f"physical parameters now {self.system.params}")

    # ----------------------------------------------------------------- outputs

    def _make_sensor_publisher(self):
        if self.system.name == "quadrotor":
            from sensor_msgs.msg import Imu

            msg = Imu()
            msg.linear_acceleration_covariance[0] = -1.0  # not provided
            msg.header.frame_id = self.p["frame_id"]
            return self.create_publisher(Imu, "imu", qos.SENSOR), msg
        from sensor_msgs.msg import JointState

        msg = JointState()
        msg.header.frame_id = self.p["frame_id"]
        names = list(type(self.system).state_names)  # the model's (sensor_msgs: SI, the model's frame)
        self._joint_pos = [i for i, n in enumerate(names) if not n.endswith("_dot")]
        self._joint_vel = [names.index(names[i] + "_dot") if names[i] + "_dot" in names else -1
                           for i in self._joint_pos]
        msg.name = [names[i] for i in self._joint_pos]
        return self.create_publisher(JointState, "joint_states", qos.SENSOR), msg

    def _publish_sensor(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self._sensor_next:
            return
        self._sensor_next = now + self._sensor_period
        s = self._obs[0]  # what the sensors report (bench noise included)
        obs = self.system.observation
        if obs is not None:
            s = obs.state_to_physical(s)
        msg = self._sensor_msg
        msg.header.stamp = self.get_clock().now().to_msg()
        if self.system.name == "quadrotor":
            x, y, z, w = _quaternion(float(s[0]), float(s[1]), float(s[2]))
            msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = x, y, z, w
            msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = body_rates(
                float(s[0]), float(s[1]), float(s[3]), float(s[4]), float(s[5]))
        else:
            msg.position = [float(s[i]) for i in self._joint_pos]
            msg.velocity = [float(s[j]) if j >= 0 else 0.0 for j in self._joint_vel]
            a = self._last_actions[0] if len(self._last_actions) else np.zeros(self._k)
            if obs is not None:
                a = obs.action_to_physical(a)
            msg.effort = [float(a[0]) if i == 0 else 0.0 for i in range(len(self._joint_pos))]
        self._sensor_pub.publish(msg)

    def _publish_state(self) -> None:
        out = states_to_msg(self._obs, episode_id=self._episode, step=self._step, state_names=self._names,
                            stamp=self.get_clock().now().to_msg(), frame_id=self.p["frame_id"], msg=self._out)
        self._state_pub.publish(out)
        self._last_state_msg = out

    def diagnostics(self) -> dict:
        return {
            "node": self.get_fully_qualified_name(),
            "system": self.system.name,
            "mode": self.mode,
            "episode_id": int(self._episode),
            "step": int(self._step),
            "n": int(self._states.shape[0]),
            **self.counters,
            "last_error": self._last_error,
        }

    def _publish_diagnostics(self) -> None:
        """The ``~/status`` JSON and one DiagnosticStatus on ``/diagnostics`` (level WARN
        for 5 s after a rejection, else OK; every counter as a KeyValue)."""
        with self._diag_lock:
            d = self.diagnostics()
            self._diag_pub.publish(String(data=json.dumps(d)))
            st = DiagnosticStatus()
            st.name = f"maxdt_ros simulator: {d['node']}"
            st.hardware_id = self.system.name
            recent = time.monotonic() - self._last_reject_time < 5.0
            st.level = DiagnosticStatus.WARN if recent else DiagnosticStatus.OK
            st.message = (self._last_error if recent else
                          f"{d['mode']}, episode {d['episode_id']} step {d['step']}, n {d['n']}")
            st.values = [KeyValue(key=k, value=str(v)) for k, v in d.items() if k != "node"]
            arr = DiagnosticArray()
            arr.header.stamp = self.get_clock().now().to_msg()
            arr.status = [st]
            self._diag_array_pub.publish(arr)

    def _reject(self, what: str, reason: str) -> None:
        self._last_reject_time = time.monotonic()
        self.counters["rejected_commands" if what == "command" else "rejected_resets"] += 1
        self._last_error = f"{what} rejected: {reason}"
        self.get_logger().error(f"{self._last_error} (rejected so far: {self.counters['rejected_commands']} "
                                f"commands, {self.counters['rejected_resets']} resets)")
        self._publish_diagnostics()

    # ----------------------------------------------------------------- bench conditions

    def _start_conditions(self) -> None:
        """New episodes at ``self._states``: the bench conditions' buffers cleared, the rows' noise
        drawn (core.systems.conditions, the in-process environments' implementation); ``_obs``
        is what is published."""
        c = self.system.conditions
        self._run = None if c is None else c.runner(self._m, self._k, self.system.horizon)
        self._obs = self._states if self._run is None else self._run.reset(self._states)

    def _observe(self) -> None:
        self._obs = self._states if self._run is None else self._run.observe(self._states)

    # ----------------------------------------------------------------- reset

    def _check_first_step(self, states: np.ndarray) -> None:
        """Refuse start states from which one step (no action, full action) is not finite: the
        batch would publish NaN from the first command on (lock-step) or stop ticking (free-run)."""
        with np.errstate(all="ignore"):
            full = np.where(np.isfinite(self.system.action_limit), self.system.action_limit, 0.0)  # (an inf limit)
            for a in (np.zeros((states.shape[0], self._k)), np.broadcast_to(full, (states.shape[0], self._k))):
                nxt = self.system.step_unchecked(states, a)
                if not np.isfinite(nxt).all():
                    env = int(np.argwhere(~np.isfinite(nxt).all(axis=1))[0][0])
                    raise ValueError(f"initial state of env {env} ({states[env].tolist()}): one step from it is "
                                     f"not finite")

    def _on_reset(self, request, response):
        with self._lock:
            self._apply_pending()
            try:
                states = request_to_states(request, self._m)  # sizes, finite, |x| <= MAX_ABS_STATE
                states = self.system.check_states(states)
                self._check_first_step(states)
            except (ConversionError, ValueError) as exc:
                self._reject("reset", str(exc))
                response.success = False
                response.message = f"{self.get_fully_qualified_name()}: {exc}"
                return response
            self._states = states
            self._start_conditions()
            self._episode = int(request.episode_id)
            self._step = 0
            self._has_episode = True
            self._last_cmd = None
            self._last_actions = np.zeros((states.shape[0], self._k))
            self.counters["resets"] += 1
            self._publish_state()
            self._publish_diagnostics()  # on change: the new episode and n at once
            response.success = True
            response.message = ""
            response.state = self._last_state_msg
            return response

    # ----------------------------------------------------------------- lock-step

    def _on_command(self, msg) -> None:
        if not self._has_episode:
            return self._reject("command", "no episode yet: call the reset service first")
        n = self._states.shape[0]
        if msg.episode_id != self._episode or msg.step != self._step:
            last = self._last_cmd
            if (last is not None and msg.episode_id == last.episode_id and msg.step == last.step
                    and msg.actions == last.actions):
                self.counters["retransmits"] += 1
                self._state_pub.publish(self._last_state_msg)
                return None
            if msg.episode_id != self._episode:
                return self._reject("command", f"episode_id {msg.episode_id}, current episode {self._episode}")
            kind = "stale" if msg.step < self._step else "future"
            return self._reject("command", f"{kind} step {msg.step}, current step {self._step} "
                                           f"(episode {self._episode})")
        if msg.n != n:
            return self._reject("command", f"batch n = {msg.n}, the simulator has {n} environments")
        if msg.k != self._k:
            return self._reject("command", f"k = {msg.k} actions per environment, {self.system.name} takes "
                                           f"{self._k}")
        if len(msg.actions) != n * self._k:
            return self._reject("command", f"{len(msg.actions)} action values, expected n*k = {n * self._k}")
        a = np.frombuffer(msg.actions, dtype=np.float64).reshape(n, self._k)
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            return self._reject("command", f"non-finite action {float(a[tuple(bad)])!r} at env {bad[0]}, "
                                           f"action {bad[1]}")
        try:
            run = self._run
            states = self.system.step(self._states, a if run is None else run.command(a))
            if run is not None:
                states = run.after_step(states)
        except ValueError as exc:
            return self._reject("command", str(exc))
        self._states = states
        self._observe()
        self._step += 1
        self._last_cmd = msg
        self._last_actions = a
        self.counters["steps"] += 1
        self._publish_state()
        if self._sensor_period != math.inf:
            self._publish_sensor()
        return None

    def _hot_loop(self) -> None:
        waiter = Waiter(self.context, subscriptions=[self._cmd_sub], services=[self._reset_srv])
        cmd_h, srv_h = self._cmd_sub.handle, self._reset_srv.handle
        Req = self._reset_srv.srv_type.Request
        try:
            ok = self.context.ok
            while True:
                waiter.wait_once(0.25)
                if not ok():
                    raise ExternalShutdownException()
                while True:
                    taken = cmd_h.take_message(CommandBatch, False)
                    if taken is None:
                        break
                    self._on_command(taken[0])
                while True:
                    req_hdr = srv_h.service_take_request(Req)
                    if req_hdr is None or req_hdr[0] is None:
                        break
                    request, header = req_hdr
                    response = self._on_reset(request, Reset.Response())
                    self._reset_srv.send_response(response, header)
        except ExternalShutdownException:
            raise
        except Exception:
            # a context shut down under a wait or a take (rcl then raises RCLError):
            # that is the shutdown, not a failure of the node
            if not ok():
                raise ExternalShutdownException() from None
            raise
        finally:
            waiter.destroy()

    # ----------------------------------------------------------------- free-run

    def _on_freerun_command(self, msg) -> None:
        n = self._states.shape[0]
        values = np.asarray(msg.data, dtype=np.float64)
        if values.size == self._k:
            a = np.broadcast_to(values, (n, self._k)).copy()
        elif values.size == n * self._k:
            a = values.reshape(n, self._k)
        else:
            return self._reject("command", f"{values.size} values, expected k = {self._k} (all environments) "
                                           f"or n*k = {n * self._k}")
        if not np.isfinite(a).all():
            return self._reject("command", "non-finite value in Float64MultiArray command")
        self._last_actions = a
        return None

    def _tick(self) -> None:
        with self._lock:
            self._apply_pending()
            if self._last_actions.shape[0] != self._states.shape[0]:
                self._last_actions = np.zeros((self._states.shape[0], self._k))
            try:
                run = self._run
                with np.errstate(all="ignore"):
                    nxt = self.system.step(self._states, self._last_actions if run is None
                                           else run.command(self._last_actions))
                    if run is not None:
                        nxt = run.after_step(nxt)
                if not np.isfinite(nxt).all():
                    raise ValueError("the state diverged (not finite); holding the last finite state until a reset")
                self._states = nxt
            except ValueError as exc:
                # keep ticking (and publishing the held state): the topic's rate never drops to 0
                self._last_error = f"step failed: {exc}"
                self.get_logger().error(self._last_error, throttle_duration_sec=1.0)
            if self._angles:
                self._states[:, self._angles] = wrap_angles(self._states[:, self._angles], self._periods)
            self._observe()
            self._step += 1
            self.counters["steps"] += 1
            self._publish_state()
            self._publish_sensor(force=True)

    # ----------------------------------------------------------------- run

    def run(self) -> int:
        if self.mode == "freerun":
            from rclpy.executors import SingleThreadedExecutor

            # (a bounded wait: the deferred SIGINT/SIGTERM handler runs when a wait returns)
            self._freerun_executor = ex = SingleThreadedExecutor(context=self.context)
            ex.add_node(self)
            while True:
                ex.spin_once(timeout_sec=0.25)
        self._spin = BackgroundSpin(self)
        self._hot_loop()
        return 0

    def close(self) -> None:
        if self._spin is not None:
            self._spin.stop()
            self._spin = None
        ex, self._freerun_executor = self._freerun_executor, None
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)


def main(args=None) -> int:
    # deferred signals: SIGINT/SIGTERM end the loop in the main thread while the context lives, so
    # the executor thread is joined before anything it uses is destroyed (rclpy's own handlers shut
    # the context down at once under it: simulators exited -11 after "interrupted: exiting")
    return run_node(SimulatorNode, args, prog="simulator", deferred_signals=True,
                    help_text=lambda: help_text("simulator", SUMMARY, PARAMETERS, EXTRA_HELP))


if __name__ == "__main__":
    import sys

    sys.exit(main())
