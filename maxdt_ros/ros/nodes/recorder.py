"""Recorder node: topics of a run into a rosbag2 bag (MCAP or sqlite3), written with `rosbags`.

Subscribes with ``raw=True`` and stores the CDR bytes exactly as they came off the wire (with
these rclpy wheels ``serialize_message`` pads junk bytes, which strict readers reject: PLATFORM.md),
stamped with the time they arrived (the middleware's receive time). The bag is rosbag2 metadata
version 9 with the message definitions of every type stored in it (MCAP schemas ``ros2msg``;
sqlite3 ``message_definitions``), so any rosbag2 reader decodes it without this package.

Topics: ``topics`` lists them (relative names resolve in the node's namespace); ``types`` gives
their types in the same order, or, when omitted, each type is taken from the graph as soon as a
publisher shows up (``get_topic_names_and_types``), failing after ``discovery_timeout``. Without
``topics`` every topic whose type is a ``maxdt_interfaces`` message is recorded as it appears
(the run's trajectories, states, commands, mapping, policy and progress). The subscription QoS
follows the publishers present when subscribing (transient-local if they all are, so latched and
trajectory histories are recorded too; best-effort if any is), else reliable + volatile (or
transient-local for the topics in ``transient_local_topics``); such a volatile subscription is made
again transient-local once the topic's publishers show up, all transient-local, if nothing has
come yet (their kept history is then recorded too). A recorder started after the
publishers gets, of each latched topic, only what the publisher still keeps (ROS semantics): the
last message of a depth-1 topic (``chi_s``), the last 100 of ``policy``, ``trajectories``,
``rollouts`` and ``progress``; start it first (``maxdt run --record`` does) to record everything
(a subscription matches 0.35 s or 2.3 s after its publisher appears: the learners' topics keep 100
for such a late reader).

Flush and crash policy (see :class:`maxdt_ros.bags.BagWriter`): the bag is a rosbag2 split bag,
one storage file per flush; a flush happens every ``flush_period`` seconds and every
``flush_every`` messages (when there is something new), and closes the current file and
atomically rewrites ``metadata.yaml``. After SIGKILL the bag opens in any rosbag2 reader and holds
every message up to the last flush. SIGINT or SIGTERM (once or twice): the node stops taking new
work, drains the messages already delivered to it, closes the bag and writes the counts per
topic to the log and to ``<output>/recording.json``. With ``drain_wait_publishers`` > 0 it first
waits (up to that long) for the publishers of the recorded topics to leave the graph, recording
what they publish while they stop: the orchestrator sets 3 s, so that when it is killed and all
its nodes get SIGTERM at once (PR_SET_PDEATHSIG), a learner's last batch still reaches the bag.

Cost: each callback also takes whatever else its subscription already holds (up to
``TAKE_BATCH``), and the loop runs ``SingleThreadedExecutor``, as every other node: measured
here, about 200 us of recorder CPU per paced 2 KB message before issue 19's read-back check.
(rclpy's experimental EventsExecutor, about half that CPU, is not used: with the raw callbacks and
message info this node needs it raised ``SystemError`` and recorded nothing, and a recorder with it
once hung at start-up.) Issue 19's read-back
check: every message is decoded with the bag's own definitions (and a TrajectoryBatch /
PolicyParameters checked as ``read_traces`` / ``read_policy`` do) before it is written, about 30 us more for a 2 KB StateBatch and 0.4 ms for a
64 KB TrajectoryBatch (measured here); what does not read back is counted as ``unreadable``, not
written. Memory: DDS keeps each subscription's ``qos_depth`` slots at the largest message they
held, so a recorder's memory is bounded by ``qos_depth`` x the largest message of each topic.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import sys
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ...bags import BagError, BagWriter, make_qos, make_typestore, normalize_type
from ..params import ParameterError, check_parameters, declare_and_read, help_text
from . import StopFlag, run_node
from .recorder_params import EXTRA_HELP, NODE_NAME, PARAMETERS, SUMMARY


#: topics of these packages' types are recorded when ``topics`` is not given
DEFAULT_PACKAGES = ("maxdt_interfaces",)
#: how often unresolved topics are looked up in the graph (s); a timer of the executor, not a sleep
GRAPH_POLL_S = 0.25
#: the spin loop's tick: how soon a signal is noticed (the handler runs between spins)
TICK_S = 0.1
#: messages taken from one subscription per callback before the executor gets control back
TAKE_BATCH = 256
#: after a stop signal, keep taking delivered messages until none came for this long (s) ...
DRAIN_QUIET_S = 0.1
#: ... or for at most this long (s)
DRAIN_MAX_S = 3.0


def _qos_to_bag(qos):
    """An rclpy QoSProfile as the rosbags Qos that rosbag2 stores as a topic's offered profile."""
    def ns(d):
        try:
            return int(d.nanoseconds)
        except AttributeError:
            return 0

    def name(policy) -> str:  # the rosbags enums have the rmw names (UNKNOWN and SYSTEM_DEFAULT too)
        return getattr(policy, "name", str(policy)).lower()

    return make_qos(reliability=name(qos.reliability), durability=name(qos.durability), history=name(qos.history),
                    depth=int(qos.depth or 0), deadline_ns=ns(qos.deadline), lifespan_ns=ns(qos.lifespan),
                    liveliness=name(qos.liveliness), lease_ns=ns(qos.liveliness_lease_duration))


class RecorderNode(Node):
    """See the module docstring. ``run()`` blocks until ``stop`` is set; ``close()`` finishes the bag."""

    def __init__(self, stop: StopFlag | None = None):
        super().__init__(NODE_NAME)
        self.stop = stop or StopFlag()
        p = declare_and_read(self, PARAMETERS)
        check_parameters(self)  # unknown names and use_sim_time: refused before anything is created
        self.drain_wait = p["drain_wait_publishers"]
        topics = [t for t in (p["topics"] or []) if t.strip()]
        types = [normalize_type(t) for t in (p["types"] or []) if t.strip()]
        if types and len(types) != len(topics):
            raise ParameterError(f"parameter 'types': {len(types)} types for {len(topics)} topics; give one "
                                 f"type per topic, in the same order, or none")
        self.wanted = {}  # fully qualified topic -> type or None
        for i, t in enumerate(topics):
            try:
                name = self.resolve_topic_name(t)
            except Exception as exc:  # noqa: BLE001 - rclpy raises several kinds for bad names
                raise ParameterError(f"parameter 'topics': {t!r} is not a valid topic name: {exc}") from None
            self.wanted[name] = types[i] if types else None
        self.record_all = not topics
        import re

        self.exclude = [re.compile(x) for x in (p["exclude"] or []) if x.strip()]
        self.transient = {self.resolve_topic_name(t) for t in (p["transient_local_topics"] or []) if t.strip()}
        out = p["output"] or time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S", time.gmtime())
        self.output = os.path.abspath(out)
        if os.path.exists(self.output) and (not os.path.isdir(self.output) or os.listdir(self.output)):
            raise ParameterError(f"parameter 'output' = {out!r}: exists already (a bag is never overwritten)")
        self.summary_file = p["summary_file"] or os.path.join(self.output, "recording.json")
        self.depth = p["qos_depth"]
        self.discovery_timeout = p["discovery_timeout"]
        self.failure: str | None = None
        self.started = time.monotonic()
        self.subscriptions_ = {}
        self._blind: set[str] = set()  # subscribed volatile before any publisher was known (see _see_publishers)
        self._classes = {}
        self.received = 0
        try:
            typestore = make_typestore(sorted({t for t in self.wanted.values() if t}))
        except BagError as exc:
            raise ParameterError(f"parameter 'types': {exc}") from None
        try:  # (another recorder may have created the same default name in the same second)
            self.writer = BagWriter(self.output, storage=p["storage"], flush_every=p["flush_every"],
                                    typestore=typestore, custom_data={"recorder": "maxdt_ros recorder",
                                                                      "node": self.get_fully_qualified_name()})
        except BagError as exc:
            raise ParameterError(f"parameter 'output' = {out!r}: {exc}") from None
        self._flushes = 0
        self.skipped: dict[str, int] = {}
        self._last_stamp: dict[str, int] = {}  # topic -> the bag time of its last message (ns)
        self.unreadable: dict[str, int] = {}  # messages not written: the bag's reader could not read them
        self._digests: set | None = None
        if p["skip_copies"]:
            from ...bags import TRAJECTORY_TYPE, trajectory_digests

            self._traj_type, self._traj_store = TRAJECTORY_TYPE, make_typestore([TRAJECTORY_TYPE])
            self._digests = set()
            for prev in [b for b in (p["previous_bags"] or []) if b.strip()]:
                try:
                    found = trajectory_digests([prev])
                except BagError as exc:  # an unreadable old bag must not stop this recording
                    self.get_logger().warning(f"previous bag not used for skip_copies: {exc}")
                    continue
                self._digests |= found
                self.get_logger().info(f"skip_copies: {len(found)} trajectory batches of {prev} count as "
                                       f"recorded")
        try:
            for name, msgtype in self.wanted.items():
                if msgtype:
                    self._subscribe(name, msgtype)
        except BagError as exc:
            self.writer.close()
            self._remove_empty_bag()
            raise ParameterError(f"parameter 'types': {exc}") from None
        if self.record_all or any(t is None for t in self.wanted.values()) or self._blind:
            self._poll = self.create_timer(GRAPH_POLL_S, self._discover)
        if p["flush_period"] > 0:
            self._flush_timer = self.create_timer(p["flush_period"], self.flush)
        what = ", ".join(f"{k} ({v or 'type from the graph'})" for k, v in self.wanted.items()) or \
            f"every {'/'.join(DEFAULT_PACKAGES)} topic"
        self.get_logger().info(f"recording {what} into {self.output} ({p['storage']}; flush every "
                               f"{p['flush_period']:g} s / {p['flush_every']} messages)")

    # ------------------------------------------------------------------ subscriptions

    def _msg_class(self, msgtype: str):
        if msgtype not in self._classes:
            pkg, _, name = msgtype.split("/")
            try:
                self._classes[msgtype] = getattr(importlib.import_module(f"{pkg}.msg"), name)
            except (ImportError, AttributeError) as exc:
                raise BagError(f"message type {msgtype} is not importable here ({exc}); is its package "
                               f"built and on the path?") from None
        return self._classes[msgtype]

    def _subscription_qos(self, topic: str):
        pubs = self.get_publishers_info_by_topic(topic)
        qos = QoSProfile(depth=self.depth, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if topic in self.transient
                         else DurabilityPolicy.VOLATILE)
        if pubs:
            if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in pubs):
                qos.reliability = ReliabilityPolicy.BEST_EFFORT
            if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in pubs):
                qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
            elif topic in self.transient:
                self.get_logger().warning(f"{topic}: a publisher is volatile: subscribing volatile, not "
                                          f"transient-local")
                qos.durability = DurabilityPolicy.VOLATILE
        return qos, [_qos_to_bag(i.qos_profile) for i in pubs]

    def _offered(self, topic: str) -> list:
        try:
            return [_qos_to_bag(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)]
        except Exception:  # noqa: BLE001 - the context may be shut down at close
            return []

    def _add_to_bag(self, topic: str) -> None:
        # A topic enters the bag with its first message, so that the offered QoS stored for it
        # is the publishers' (rosbags matches a storage file's connections to metadata.yaml by
        # topic, type and QoS: the profile must not change once a file holds the topic).
        self.writer.add_topic(topic, self.wanted[topic], self._offered(topic))

    def _subscribe(self, topic: str, msgtype: str) -> None:
        cls = self._msg_class(msgtype)
        qos, offered = self._subscription_qos(topic)
        if not offered and topic not in self.transient:
            self._blind.add(topic)
        self.subscriptions_[topic] = self.create_subscription(
            cls, topic, functools.partial(self._on_message, topic), qos, raw=True)  # (data, info)
        self.wanted[topic] = msgtype
        self.get_logger().info(f"subscribed to {topic} ({msgtype}, {qos.reliability.name.lower()}, "
                               f"{qos.durability.name.lower()}, depth {qos.depth})")

    def _remove_empty_bag(self) -> None:
        if self.writer.message_count == 0:
            for name in ("metadata.yaml",):
                try:
                    os.unlink(os.path.join(self.output, name))
                except OSError:
                    pass
            try:
                os.rmdir(self.output)
            except OSError:
                pass

    def _discover(self) -> None:
        try:
            self._discover_()
        except BagError as exc:
            self._fail(str(exc))

    def _see_publishers(self) -> None:
        """A topic subscribed volatile before any publisher was known (``topics`` with ``types``):
        once its publishers show up, all transient-local, and nothing has come yet, subscribe again
        transient-local, so what they published before the match (their kept history: a latched
        policy, trajectories) is recorded too."""
        for topic in sorted(self._blind):
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            self._blind.discard(topic)
            if topic in self.writer.topics or not all(
                    i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in pubs):
                continue
            self.destroy_subscription(self.subscriptions_.pop(topic))
            self._subscribe(topic, self.wanted[topic])

    def _records_all_of(self, topic: str, types) -> bool:
        """Without ``topics``: ``topic`` is a candidate (a type of ours in the graph, not excluded)."""
        return (self.record_all and topic not in self.wanted and not any(r.fullmatch(topic) for r in self.exclude)
                and any(t.split("/")[0] in DEFAULT_PACKAGES for t in types))

    def _discover_(self) -> None:
        self._see_publishers()
        graph = dict(self.get_topic_names_and_types())
        for topic, types in graph.items():
            if topic in self.subscriptions_:
                continue
            wanted = topic in self.wanted and self.wanted[topic] is None
            if not wanted and not self._records_all_of(topic, types):
                continue
            # the types its publishers publish (a subscriber's type is not what is recorded: in the
            # root namespace /command has lock-step subscribers and a controller's publisher)
            published = sorted({i.topic_type for i in self.get_publishers_info_by_topic(topic)})
            if wanted:
                if not published:
                    continue
                if len(published) != 1:
                    self._fail(f"topic {topic} is published with several types ({', '.join(published)}); give "
                               f"'types'")
                    return
                self._subscribe(topic, normalize_type(published[0]))
            else:
                mine = [t for t in published if t.split("/")[0] in DEFAULT_PACKAGES]
                if mine:
                    self._subscribe(topic, normalize_type(mine[0]))
        missing = [t for t, v in self.wanted.items() if v is None]
        if not missing and not self.record_all and not self._blind:
            self._poll.cancel()
        elif missing and self.discovery_timeout > 0 and time.monotonic() - self.started > self.discovery_timeout:
            self._fail(f"no publisher of {', '.join(missing)} appeared within discovery_timeout = "
                       f"{self.discovery_timeout:g} s, so their types are unknown (give 'types' to subscribe "
                       f"before the publishers start)")

    def _fail(self, why: str) -> None:
        self.failure = why
        self.get_logger().error(why)
        self.stop.set()

    # ------------------------------------------------------------------ writing

    def _stamp(self, topic: str, info) -> int:
        """When the message arrived: the middleware's ``received_timestamp`` (system clock, ns),
        not when this node got to it (a busy recorder takes a burst late, and a robot's state and
        the command answering it would land in the bag in the wrong order); the node's clock now
        where the middleware gives none, or one in the future. Never earlier than the topic's
        previous message (a reliable reader delivers in order, but a resent sample can have
        arrived after the ones it precedes): a reader sorting by time keeps the topic's order."""
        now = self.get_clock().now().nanoseconds
        t = int(info.get("received_timestamp", 0) or 0) if info else 0
        t = t if 0 < t <= now else now
        t = max(t, self._last_stamp.get(topic, 0))
        self._last_stamp[topic] = t
        return t

    def _on_message(self, topic: str, data: bytes, info) -> None:  # (info required: rclpy then passes it)
        self._record(topic, data, self._stamp(topic, info))
        # Fast path: take what else this subscription already holds (up to TAKE_BATCH) without
        # a round through the executor, which rebuilds its wait set per callback (measured:
        # about 2x the messages/s on bursts). Same call the executor makes; skipped if absent.
        sub = self.subscriptions_.get(topic)
        take = getattr(getattr(sub, "handle", None), "take_message", None)
        if take is None:
            return
        for _ in range(TAKE_BATCH):
            with sub.handle:
                got = take(sub.msg_type, True)
            if got is None:
                break
            self._record(topic, got[0], self._stamp(topic, got[1]))

    def _is_copy(self, topic: str, data: bytes) -> bool:
        """skip_copies: True for a TrajectoryBatch already recorded (remembered otherwise)."""
        from ...bags import batch_digest

        try:
            d = batch_digest(topic, self._traj_store.deserialize_cdr(bytes(data), self._traj_type))
        except Exception:  # noqa: BLE001 - not decodable here: record it as it is
            return False
        if d in self._digests:
            self.skipped[topic] = self.skipped.get(topic, 0) + 1
            self.get_logger().info(f"{topic}: skipped an exact copy of a recorded batch "
                                   f"({sum(self.skipped.values())} so far)")
            return True
        self._digests.add(d)
        return False

    def _readable(self, topic: str, data: bytes) -> bool:
        """True if the bag's own reader reads ``data`` back: it decodes as the topic's type with the
        definitions stored in the bag, and a TrajectoryBatch / PolicyParameters passes the checks of
        ``read_traces`` / ``read_policy``. Anything else (a foreign publisher's corrupt bytes, a batch
        whose sizes disagree with its data) is not written, but counted per topic (``unreadable``
        in the summary) and logged: one such message would make the whole bag unreadable."""
        from ...bags import check_readable

        msgtype = self.wanted.get(topic)
        try:
            msg = self.writer.typestore.deserialize_cdr(bytes(data), msgtype)
            check_readable(msgtype, msg, where="recorder", topic=topic)
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds for bad bytes
            self.unreadable[topic] = self.unreadable.get(topic, 0) + 1
            self.get_logger().error(f"{topic}: not recorded, a message its reader could not read back "
                                    f"({type(exc).__name__}: {str(exc)[:200]}); {sum(self.unreadable.values())} "
                                    f"so far", throttle_duration_sec=5.0)
            return False
        return True

    def _record(self, topic: str, data: bytes, stamp_ns: int) -> None:
        self.received += 1
        if self._digests is not None and self.wanted.get(topic) == self._traj_type and self._is_copy(topic, data):
            return
        if topic not in self.writer.topics:
            self._add_to_bag(topic)
        if not self._readable(topic, data):
            return
        flushed_before = len(self.writer.segments)
        self.writer.write(topic, data, stamp_ns)
        if len(self.writer.segments) != flushed_before:
            self._log_flush()

    def flush(self) -> None:
        if self.writer.flush():
            self._log_flush()

    def _log_flush(self) -> None:
        self._flushes += 1
        self.get_logger().info(f"flushed: {self.writer.flushed_count} messages readable in "
                               f"{len(self.writer.segments)} files")

    # ------------------------------------------------------------------ lifecycle

    def run(self) -> int:
        from rclpy.executors import SingleThreadedExecutor

        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)
        while not self.stop.is_set():
            self.executor_.spin_once(timeout_sec=TICK_S)
        return 1 if self.failure else 0

    def drain(self) -> int:
        """Take the messages already delivered (after a stop signal); returns how many."""
        ex = getattr(self, "executor_", None)
        if ex is None:
            return 0
        before, t0 = self.received, time.monotonic()
        if self.drain_wait > 0:
            def publishers() -> int:
                return sum(self.count_publishers(t) for t in self.subscriptions_)

            if publishers():
                self.get_logger().info(f"stopping: waiting up to {self.drain_wait:g} s for the {publishers()} "
                                       f"publishers of the recorded topics to leave")
            while publishers() and time.monotonic() - t0 < self.drain_wait:
                ex.spin_once(timeout_sec=TICK_S)  # records what they publish; the graph is re-read each tick
            t0 = time.monotonic()
        while time.monotonic() - t0 < DRAIN_MAX_S:
            n = self.received
            # every subscription emptied, then one wait: a spin runs one callback, and one that
            # was a timer or a graph event would end the drain with messages still queued on
            # other topics (seen at load 25: two of three topics lost after their publishers' acks)
            self._take_all()
            ex.spin_once(timeout_sec=DRAIN_QUIET_S)
            self._take_all()
            if self.received == n:
                break
        return self.received - before

    def _take_all(self) -> None:
        """Take and record what every subscription holds (the messages delivered to it so far)."""
        for topic, sub in list(self.subscriptions_.items()):
            take = getattr(getattr(sub, "handle", None), "take_message", None)
            if take is None:
                continue
            while True:
                with sub.handle:
                    got = take(sub.msg_type, True)
                if got is None:
                    break
                self._record(topic, got[0], self._stamp(topic, got[1]))

    def close(self) -> dict | None:
        if getattr(self, "writer", None) is None or self.writer.closed:
            return None
        drained = 0
        try:
            drained = self.drain()
        except Exception as exc:  # noqa: BLE001 - the context may be gone: close the bag anyway
            self.get_logger().warning(f"could not drain pending messages: {exc}")
        for topic in self.subscriptions_:  # subscribed, silent: listed with 0 messages
            if topic not in self.writer.topics:
                self._add_to_bag(topic)
        summary = self.writer.close()
        summary.update(clean_exit=self.failure is None, failure=self.failure, drained_on_stop=drained,
                       skipped_copies=dict(self.skipped),
                       unreadable=dict(self.unreadable),
                       wall_time_s=round(time.monotonic() - self.started, 3))
        try:
            with open(self.summary_file, "w", encoding="utf-8") as fh:
                json.dump(summary, fh, indent=2)
        except OSError as exc:
            self.get_logger().error(f"could not write {self.summary_file}: {exc}")
        counts = ", ".join(f"{t}: {v['count']}" for t, v in summary["topics"].items()) or "no topics"
        self.get_logger().info(f"closed {self.output}: {summary['messages']} messages in "
                               f"{len(summary['files'])} files, {summary['bytes']} bytes ({counts})")
        return summary


def main(args=None) -> int:
    """``ros2 run maxdt_ros recorder [--ros-args ...]``: record until SIGINT/SIGTERM.

    The shared runner (:func:`maxdt_ros.ros.nodes.run_node`): unknown parameter names and
    ``use_sim_time`` are refused (exit 2), as for every node. rclpy's own signal handlers would shut
    the context down at once, losing what is still queued: SIGINT/SIGTERM only set ``stop`` (a
    lock-free :class:`~maxdt_ros.ros.nodes.StopFlag`), so the node drains and closes the bag first
    (in ``close()``)."""
    stop = StopFlag()  # set by the signal handlers without a lock (see StopFlag)
    return run_node(lambda: RecorderNode(stop), args, prog=NODE_NAME, stop_event=stop,
                    help_text=lambda: help_text(NODE_NAME, SUMMARY, PARAMETERS, EXTRA_HELP))


if __name__ == "__main__":
    sys.exit(main())
