"""The batched environment interface over a simulator node (lock-step).

``RosEnv(node_or_context, namespace, system)`` gives ``reset(initial_states)`` and
``step(actions)`` with the same semantics (and the same ValueErrors for bad shapes or non-finite
values) as :class:`maxdt_ros.core.env.InProcessEnv`, so every core algorithm runs over the graph
unchanged. ``reset`` calls ``<ns>/reset``; ``step`` publishes a CommandBatch on ``<ns>/command``
and waits for the StateBatch of (episode, step + 1) on ``<ns>/state``.

Speed: the subscription and client live in a :class:`~maxdt_ros.ros.waitset.ManualCallbackGroup`
and are served by a wait-set loop, not an executor (PLATFORM.md: ~2,900 vs ~2,000 round trips/s);
the node may still be spun elsewhere. Every wait has a timeout; a silent simulator raises
:class:`SimulatorTimeout` naming it. Episode ids carry a random per-client prefix, so several
clients of one simulator never take each other's states (they must not interleave episodes).

Before the first use, :meth:`RosEnv.wait_ready` (called by the first reset) waits for the
simulator's topics and service in the graph and checks its latched ``description`` against the
local system (name, state names, parameters, dt, substeps, action limits), so a graph run cannot
silently simulate another task than the in-process one.

Failures: a simulator that does not answer within ``timeout`` raises :class:`SimulatorTimeout`;
one that was restarted (a new ``instance`` in its latched description, noticed at each
retransmit) raises :class:`SimulatorRestarted` at once. Both are the core's
:class:`~maxdt_ros.core.env.EnvUnavailable`: :meth:`RosEnv.recover` waits for the simulator to be
back (up to ``max_retries`` times per rollout) and the core's ``rollout`` repeats the rollout
from its start with the generator restored, so the numbers do not change. ``send``/``receive``
and ``reset_send``/``reset_receive`` split a step and a reset in two, so that
:class:`~maxdt_ros.core.env.SplitEnv` drives K simulators concurrently.
"""

from __future__ import annotations

import os
import time
import uuid

import numpy as np

from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import String

from maxdt_interfaces.msg import CommandBatch, StateBatch
from maxdt_interfaces.srv import Reset

from ..core.env import EnvUnavailable
from ..core.systems import System
from . import qos
from .convert import ConversionError, actions_to_msg, msg_to_states, parse_description, reset_request
from .waitset import ManualCallbackGroup, Waiter

__all__ = ["RosEnv", "SimulatorTimeout", "SimulatorRestarted", "SimulatorError", "SimulatorMismatch"]


#: seconds between the WARNs of a client waiting for its simulator to appear
WAIT_WARNING_S = 10.0


class SimulatorTimeout(EnvUnavailable):
    """The simulator did not answer (or appear in the graph) in time."""


class SimulatorRestarted(EnvUnavailable):
    """The simulator was restarted (a new instance published its description): the episode is lost."""


class SimulatorError(RuntimeError):
    """The simulator answered with a refusal."""


class SimulatorMismatch(ValueError):
    """The simulator simulates another task than the one this client was given."""


def _normalise_ns(namespace: str) -> str:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return ns


def compare_description(system: System, desc: dict) -> list[str]:
    """Differences between a simulator's ``description`` and the local system (empty: same task),
    each naming both values: ``parameter mass: the simulator has 1.0, this task 2.0``."""
    diffs = []

    def both(what, theirs, mine) -> str:
        return f"{what}: the simulator has {theirs!r}, this task {mine!r}"

    if desc.get("system") != system.name:
        diffs.append(both("system", desc.get("system"), system.name))
        return diffs
    if list(desc.get("state_names", [])) != list(system.state_names):
        diffs.append(both("state_names", desc.get("state_names"), list(system.state_names)))
    for key, mine in (("dt", system.dt), ("substeps", system.substeps)):
        if key in desc and float(desc[key]) != float(mine):
            diffs.append(both(key, desc[key], mine))
    theirs = desc.get("parameters", {})
    for name, value in system.params.items():
        if name in theirs and float(theirs[name]) != float(value):
            diffs.append(both(f"parameter {name}", float(theirs[name]), float(value)))
    if "action_limit" in desc and not np.array_equal(np.asarray(desc["action_limit"], dtype=float),
                                                     system.action_limit):
        diffs.append(both("action_limit", desc["action_limit"], system.action_limit.tolist()))
    mine = None if getattr(system, "observation", None) is None else system.observation.describe(type(system))
    if desc.get("observe") != mine:  # the sensor convention (core.systems.observe), composed
        diffs.append(both("observe", desc.get("observe"), mine))
    c = getattr(system, "conditions", None)
    mine = None if c is None else c.describe()
    if desc.get("conditions") != mine:  # the bench conditions (core.systems.conditions)
        diffs.append(both("conditions", desc.get("conditions"), mine))
    return diffs


class RosEnv:
    """Batched lock-step environment over the simulator node in ``namespace``.

    Parameters
    ----------
    node_or_context : rclpy Node or Context
        With a node, the env's publisher, subscription and client are created on it (in a manual
        callback group, so spinning the node elsewhere does not steal states). With a context
        (or None: the default context), the env creates and owns a small node.
    namespace : str
        The simulator's namespace, e.g. ``/target_sim``.
    system : System
        The task the simulator must be simulating (names, dims, reward, start distribution).
    timeout : float
        Seconds to wait for a state or a reset response before :class:`SimulatorTimeout`.
    connect_timeout : float
        Seconds to wait for the simulator to appear in the graph.
    retransmit : float
        Re-send an unanswered command (or nothing for resets) after this many seconds; a
        simulator re-publishes the state for a repeat of the last command, so a first message
        lost while discovery completes costs one retransmit, not the run.
    check_description : bool
        Compare the simulator's latched description with ``system`` (default True).
    max_retries : int
        Rollouts a lost simulator may cost in a row (per rollout) before :meth:`recover` gives up.
    recover_timeout : float
        Seconds :meth:`recover` waits for a restarted simulator to be ready (default:
        ``connect_timeout``); for a new instance to appear at all it waits at most
        ``max(2 * timeout, 10)`` of them, then tries the current one again (it may only have been slow).
    """

    def __init__(self, node_or_context, namespace: str, system: System, *, timeout: float = 10.0,
                 connect_timeout: float = 30.0, retransmit: float = 0.5, check_description: bool = True,
                 max_retries: int = 3, recover_timeout: float | None = None) -> None:
        if not isinstance(system, System):
            raise TypeError(f"system must be a core System, got {type(system).__name__}")
        self.system = system
        self.namespace = _normalise_ns(namespace)
        self.timeout = float(timeout)
        self.connect_timeout = float(connect_timeout)
        self.retransmit = float(retransmit)
        self.check_description = check_description
        self.max_retries = int(max_retries)
        self.recover_timeout = self.connect_timeout if recover_timeout is None else float(recover_timeout)
        if isinstance(node_or_context, Node):
            self._node, self._own_node = node_or_context, False
        else:
            import rclpy

            ctx = node_or_context
            name = "ros_env_" + (self.namespace.strip("/").replace("/", "_") or "root") + "_" + uuid.uuid4().hex[:6]
            self._node = rclpy.create_node(name, context=ctx, start_parameter_services=False)
            self._own_node = True
        node = self._node
        group = ManualCallbackGroup()
        ns = self.namespace
        self._pub = node.create_publisher(CommandBatch, f"{ns}/command", qos.COMMAND)
        self._sub = node.create_subscription(StateBatch, f"{ns}/state", _noop, qos.STATE, callback_group=group)
        # depth 10, not the latched depth 1: a late joiner gets the simulator's own latched
        # description even when another publisher's latched message on the topic arrives after it
        # (that one is dropped by _take_description, the simulator's is not lost behind it)
        self._desc_sub = node.create_subscription(String, f"{ns}/description", _noop, qos.DESCRIPTION_CLIENT,
                                                  callback_group=group)
        self._client = node.create_client(Reset, f"{ns}/reset", callback_group=group)
        self._waiter = Waiter(node.context, subscriptions=[self._sub], clients=[self._client])
        self._desc_waiter = Waiter(node.context, subscriptions=[self._desc_sub])
        # episode ids: a random 32-bit client prefix, then a counter (not from any seeded stream)
        self._episode_base = (int.from_bytes(os.urandom(4), "little") | 1) << 32
        self._episodes = 0
        self._episode = None
        self._step = 0
        self._n = 0
        self._states: np.ndarray | None = None
        self._finite = False
        self._m, self._k = system.state_dim, system.action_dim
        self._cmd = CommandBatch()
        self._ready = False
        self.description: dict | None = None
        self._new_description: dict | None = None
        self.stats = {"resets": 0, "steps": 0, "retransmits": 0, "discarded": 0, "recoveries": 0}
        self.recoveries: list[dict] = []  # one entry per lost episode: when, why, how long the recovery took

    # ------------------------------------------------------------------ graph

    @property
    def simulator(self) -> str:
        return self.namespace or "/"

    def _where(self) -> str:
        return f"simulator '{self.simulator}' (topics {self.namespace}/state, {self.namespace}/command, service " \
               f"{self.namespace}/reset)"

    def wait_ready(self, timeout: float | None = None) -> dict | None:
        """Wait until the simulator's reset service, command subscription, state publisher and
        (if checked) description are in the graph; return the description."""
        timeout = self.connect_timeout if timeout is None else float(timeout)
        t0 = time.monotonic()
        deadline, next_warning = t0 + timeout, t0 + WAIT_WARNING_S
        while True:
            missing = []
            if not self._client.service_is_ready():
                missing.append("reset service")
            if self._pub.get_subscription_count() < 1:
                missing.append("command subscriber")
            if self._sub.get_publisher_count() < 1:
                missing.append("state publisher")
            if self.check_description and self.description is None:
                if self._new_description is not None:
                    self.description, self._new_description = self._new_description, None
                else:
                    self.description = self._take_description()
                    if self.description is None:
                        missing.append("description")
            if not missing:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimulatorTimeout(f"{self._where()} not found in the graph within {timeout:g} s: missing "
                                       f"{', '.join(missing)} (is the node running, in this ROS_DOMAIN_ID and "
                                       f"namespace?)")
            if time.monotonic() >= next_warning:  # a waiting node says what it waits for (WARN, every 10 s)
                next_warning += WAIT_WARNING_S
                self._node.get_logger().warning(
                    f"waiting for {self._where()}: missing {', '.join(missing)} after {time.monotonic() - t0:.0f} s "
                    f"(gives up after {timeout:g} s; is the node running, in this ROS_DOMAIN_ID and namespace?)")
            # graph changes wake no wait set here; poll the graph, but wake at once for the description
            self._desc_waiter.wait(min(0.02, left))
        if self.check_description and self.description is not None:
            diffs = compare_description(self.system, self.description)
            if diffs:
                raise SimulatorMismatch(f"{self._where()} simulates another task than {self.system!r}: "
                                        + "; ".join(diffs))
        self._ready = True
        return self.description

    # ------------------------------------------------------------------ env interface

    @property
    def states(self) -> np.ndarray:
        if self._states is None:
            raise RuntimeError("step() before reset(): call reset(initial_states) first")
        return self._states

    def reset(self, initial_states) -> np.ndarray:
        self.reset_send(initial_states)
        return self.reset_receive()

    def reset_send(self, initial_states) -> None:
        """Send the reset request (the first half of :meth:`reset`)."""
        s = self.system.check_states(initial_states)
        if not self._ready:
            self.wait_ready()
        self._check_restart()
        self._episodes += 1
        self._pending = (self._episode_base + self._episodes, s.shape[0])
        self._seq = self._client.handle.send_request(reset_request(s, self._pending[0]))

    def reset_receive(self) -> np.ndarray:
        """Wait for the answer to the last :meth:`reset_send` (the second half of :meth:`reset`)."""
        episode, n = self._pending
        seq = self._seq
        deadline = time.monotonic() + self.timeout
        while True:
            header, response = self._client.handle.take_response(Reset.Response)
            if response is not None:
                if header.request_id.sequence_number != seq:
                    continue  # an answer to an earlier, abandoned request
                break
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimulatorTimeout(f"{self._where()} did not answer a reset of {n} environments within "
                                       f"{self.timeout:g} s")
            self._waiter.wait(min(left, self.retransmit))
            self._drain_states()
            self._check_restart()
        if not response.success:
            raise SimulatorError(f"{self._where()} refused the reset: {response.message}")
        states = msg_to_states(response.state, self.system.state_dim, self.system.state_names)
        if states.shape[0] != n or response.state.episode_id != episode or response.state.step != 0:
            raise SimulatorError(f"{self._where()} answered the reset with episode {response.state.episode_id} step "
                                 f"{response.state.step} and {states.shape[0]} environments; expected episode "
                                 f"{episode} step 0 and {n}")
        self._episode, self._step, self._n = episode, 0, n
        self._states = states
        self._finite = bool(np.isfinite(states).all())
        self.stats["resets"] += 1
        return states.copy()

    # ------------------------------------------------------------------ failures

    def _take_description(self) -> dict | None:
        """The next valid description on the topic, or None: a message that is not a simulator's
        description (not a JSON object with system and instance: :func:`~maxdt_ros.ros.convert.
        parse_description`) is dropped with a warning and counted (``foreign_descriptions``)."""
        while True:
            taken = self._desc_sub.handle.take_message(String, False)
            if taken is None:
                return None
            try:
                desc = parse_description(taken[0].data)
                if not isinstance(desc.get("instance"), str):
                    raise ConversionError("description: no 'instance'")
                return desc
            except ConversionError as exc:
                self.stats["foreign_descriptions"] = self.stats.get("foreign_descriptions", 0) + 1
                if self._node is not None:
                    self._node.get_logger().warning(f"ignored a message on {self._desc_sub.topic_name} that is not a "
                                                    f"simulator description: {exc}", throttle_duration_sec=5.0)

    def _check_restart(self) -> None:
        """Raise SimulatorRestarted if a new simulator instance published its description."""
        if not self.check_description or self.description is None:
            return
        while True:
            desc = self._take_description()
            if desc is None:
                return
            if desc.get("instance") != self.description.get("instance"):
                self._new_description = desc
                self._ready = False
                self.description = None
                raise SimulatorRestarted(f"{self._where()} was restarted (new instance {desc.get('instance')}): "
                                         f"the episode in flight is lost")
            # the same instance, republished: its physical parameters were changed (ros2 param set)
            diffs = compare_description(self.system, desc)
            if diffs:
                raise SimulatorMismatch(f"{self._where()} changed its parameters at run time and now simulates "
                                        f"another task than {self.system.name!r}: " + "; ".join(diffs))

    def recover(self, exc: Exception, attempt: int) -> bool:
        """After :class:`SimulatorTimeout` or :class:`SimulatorRestarted`: wait until the simulator
        serves again (a restarted instance, or the same one if none appears within
        ``recover_timeout``) and return True, or False once ``max_retries`` rollouts in a row were lost."""
        t0 = time.monotonic()
        log = self._node.get_logger() if self._node is not None else None
        if attempt > self.max_retries:
            if log:
                log.error(f"{self._where()}: giving up after {self.max_retries} repeated rollouts: {exc}")
            return False
        if log:
            log.warning(f"simulator lost during a rollout ({type(exc).__name__}: {exc}); discarding the partial "
                        f"rollout, waiting for {self.simulator} to be back (attempt {attempt}/{self.max_retries})")
        self.stats["recoveries"] += 1
        self._episode = None
        self._states = None
        if self.check_description and self._new_description is None:
            # wait for a new instance's description (the orchestrator restarts a dead simulator within
            # seconds); a simulator that was only slow is tried again after a while
            wait = min(self.recover_timeout, max(2.0 * self.timeout, 10.0))
            deadline = time.monotonic() + wait
            while self._new_description is None:
                try:
                    self._check_restart()
                except SimulatorRestarted:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    if log:
                        log.warning(f"no new instance of {self.simulator} within {wait:g} s: trying the current "
                                    f"one again")
                    break
                self._desc_waiter.wait(min(left, 0.25))
        if self._new_description is not None:
            self._ready = False
            self.description = None
        if not self._ready:
            self.wait_ready(self.recover_timeout)
        self._drain_states()
        took = time.monotonic() - t0
        self.recoveries.append({"attempt": attempt, "error": f"{type(exc).__name__}: {exc}",
                                "recovery_s": round(took, 3), "wall": time.time()})
        if log:
            log.warning(f"{self.simulator} is back after {took:.2f} s ({(self.description or {}).get('instance', '?')}); "
                        f"repeating the rollout from its start")
        return True

    def _drain_states(self) -> None:
        """Drop states that arrived while waiting for a reset (earlier episodes, step 0 echoes)."""
        while self._sub.handle.take_message(StateBatch, False) is not None:
            self.stats["discarded"] += 1

    def send(self, actions) -> None:
        """Publish the command for the current step (the first half of :meth:`step`)."""
        # The core's checks, in its order (states, then actions), with the same errors; the fast
        # path skips re-validating what is already known to be a finite (n, k) float64 array.
        if not self._finite:
            self.system.check_states(self.states)
        a = actions
        if not (type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (self._n, self._k)
                and np.isfinite(a).all()):
            a = self.system.check_actions(actions, self._n)
        actions_to_msg(a, episode_id=self._episode, step=self._step, msg=self._cmd)
        self._pub.publish(self._cmd)
        self._sent_at = time.monotonic()

    def receive(self) -> np.ndarray:
        """Wait for the state that answers the last :meth:`send` (the second half of :meth:`step`)."""
        want = self._step + 1
        episode = self._episode
        take = self._sub.handle.take_message
        start = self._sent_at
        deadline = start + self.timeout
        next_retransmit = start + self.retransmit
        while True:
            taken = take(StateBatch, False)
            if taken is not None:
                msg = taken[0]
                if msg.episode_id == episode and msg.step == want:
                    break
                self.stats["discarded"] += 1
                continue
            now = time.monotonic()
            if now >= deadline:
                raise SimulatorTimeout(f"{self._where()} did not answer command step {self._step} of episode "
                                       f"{episode} within {self.timeout:g} s (the simulator logs and counts rejected "
                                       f"commands in its ~/status topic)")
            if now >= next_retransmit:
                self._check_restart()
                self._pub.publish(self._cmd)
                self.stats["retransmits"] += 1
                next_retransmit = now + self.retransmit
            self._waiter.wait_once(min(deadline, next_retransmit) - now)
            if not self._node.context.ok():
                raise ExternalShutdownException()
        if msg.n != self._n:
            raise SimulatorError(f"{self._where()} returned {msg.n} environments, expected {self._n}")
        states = msg_to_states(msg, self._m)
        self._step = want
        self._states = states
        self._finite = bool(np.isfinite(states).all())
        self.stats["steps"] += 1
        return states.copy()

    def step(self, actions) -> np.ndarray:
        self.send(actions)
        return self.receive()

    def close(self) -> None:
        """Destroy the env's entities (and its node, if it made one)."""
        node = self._node
        if node is None:
            return
        self._node = None
        for w in (self._waiter, self._desc_waiter):
            w.destroy()
        try:
            if self._own_node:
                node.destroy_node()
            else:
                node.destroy_subscription(self._sub)
                node.destroy_subscription(self._desc_sub)
                node.destroy_publisher(self._pub)
                node.destroy_client(self._client)
        except Exception:  # noqa: BLE001 - the context may already be shut down
            pass

    def __enter__(self) -> "RosEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RosEnv({self.simulator!r}, {self.system!r})"


def _noop(_msg) -> None:
    """Callback of the manual-group entities (never called: the env takes messages itself)."""
