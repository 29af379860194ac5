"""BagWriter: a real rosbag2 bag (metadata v9, MCAP or sqlite3) from wire bytes, crash-safe up to the
last flush (a split bag, one storage file per flush); plus the QoS entries and trajectory helpers."""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import BagError
from .typestore import TRAJECTORY_TYPE, make_typestore, normalize_type


STORAGES = ("mcap", "sqlite3")


_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}


_INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE, as rosbag2 writes an infinite QoS duration


def _qos_time(ns) -> tuple[int, int]:
    """(sec, nsec) of a QoS duration in ns: 0 = unspecified (the default), >= 2**63-1 = infinite."""
    ns = int(ns)
    if ns <= 0:
        return 0, 0
    if ns >= 2**63 - 1:
        return _INFINITE
    return ns // 10**9, ns % 10**9


def make_qos(*, reliability: str = "reliable", durability: str = "volatile", history: str = "keep_last",
             depth: int = 10, deadline_ns: int = 0, lifespan_ns: int = 0, liveliness: str = "automatic",
             lease_ns: int = 0):
    """A rosbags ``Qos`` (what rosbag2 stores as a topic's offered QoS profile)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    return Qos(
        history=QosHistory[history.upper()],
        depth=int(depth),
        reliability=QosReliability[reliability.upper()],
        durability=QosDurability[durability.upper()],
        deadline=QosTime(*_qos_time(deadline_ns)),
        lifespan=QosTime(*_qos_time(lifespan_ns)),
        liveliness=QosLiveliness[liveliness.upper()],
        liveliness_lease_duration=QosTime(*_qos_time(lease_ns)),
        avoid_ros_namespace_conventions=False,
    )


@dataclass
class _Topic:
    name: str
    msgtype: str
    msgdef: str
    rihs01: str
    qos: list = field(default_factory=list)
    count: int = 0  # written
    flushed: int = 0  # in closed files (what metadata.yaml lists)
    bytes: int = 0


@dataclass
class _Segment:
    path: str
    start: int
    duration: int
    count: int


class BagWriter:
    """A rosbag2 bag, written from serialized (CDR wire) bytes, crash-safe up to the last flush.

    Parameters
    ----------
    path : folder of the bag; must not exist yet (rosbag2 never overwrites a bag).
    storage : ``"mcap"`` (default) or ``"sqlite3"``.
    flush_every : flush after this many messages (0: only on :meth:`flush` / :meth:`close`).
    typestore : rosbags typestore that knows every type written (default :func:`make_typestore`).
    custom_data : str -> str, stored in ``metadata.yaml`` (``custom_data``).

    Every flush that has new messages adds one storage file ``<name>_<i>.mcap`` (``.db3``) to
    the bag; :meth:`close` flushes and writes the final metadata. See the module docstring.
    """

    def __init__(self, path, *, storage: str = "mcap", flush_every: int = 0, typestore=None,
                 custom_data: dict | None = None):
        from rosbags.rosbag2 import StoragePlugin

        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
        if int(flush_every) < 0:
            raise ValueError(f"flush_every must be >= 0, got {flush_every!r}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path}: exists already; a bag is never overwritten (choose a new output)")
        self.storage = storage
        self._plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.flush_every = int(flush_every)
        self.typestore = typestore
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.topics: dict[str, _Topic] = {}
        self.segments: list[_Segment] = []
        self._writer = None  # the open segment (a rosbags Writer)
        self._conns: dict[str, object] = {}
        self._seg_count = 0
        self._seg_topics: dict[str, int] = {}
        self._seg_start = 2**63 - 1
        self._seg_end = 0
        self.closed = False
        self.path.mkdir(parents=True, exist_ok=True)
        self._write_metadata()  # an empty, valid bag from the start

    # ----------------------------------------------------------- topics

    def add_topic(self, topic: str, msgtype: str, qos: Sequence = ()) -> None:
        """Declare a topic (a fully qualified name) and its type; ``qos``: offered rosbags ``Qos``."""
        msgtype = normalize_type(msgtype)
        if topic in self.topics:
            if self.topics[topic].msgtype != msgtype:
                raise BagError(f"{self.path}: topic {topic} already recorded as {self.topics[topic].msgtype}, "
                               f"not {msgtype}")
            return
        if self.typestore is None or msgtype not in self.typestore.fielddefs:
            self.typestore = make_typestore(sorted({t.msgtype for t in self.topics.values()} | {msgtype}))
        msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
        t = _Topic(topic, msgtype, msgdef, self.typestore.hash_rihs01(msgtype), list(qos))
        self.topics[topic] = t
        if self._writer is not None:
            self._connect(t)
        self._write_metadata()

    def _connect(self, t: _Topic) -> None:
        self._conns[t.name] = self._writer.add_connection(
            t.name, t.msgtype, msgdef=t.msgdef, rihs01=t.rihs01, offered_qos_profiles=t.qos)

    # ----------------------------------------------------------- writing

    def _segment_name(self) -> str:
        return f"{self.path.name}_{len(self.segments)}"

    def _open_segment(self) -> None:
        from rosbags.rosbag2 import Writer

        # rosbags writes <bag>/<bag>_<i>/<bag>_<i>.mcap; flush() moves the closed file up into the bag
        self._writer = Writer(self.path / self._segment_name(), version=9, storage_plugin=self._plugin)
        self._writer.open()
        self._conns = {}
        for t in self.topics.values():
            self._connect(t)
        self._seg_count, self._seg_start, self._seg_end = 0, 2**63 - 1, 0
        self._seg_topics = dict.fromkeys(self.topics, 0)

    def write(self, topic: str, data, timestamp_ns: int) -> None:
        """Append one serialized message (bytes as received, CDR with its encapsulation header)."""
        if self.closed:
            raise BagError(f"{self.path}: the bag is closed")
        t = self.topics.get(topic)
        if t is None:
            raise BagError(f"{self.path}: topic {topic} was not added")
        if self._writer is None:
            self._open_segment()
        ts = int(timestamp_ns)
        self._writer.write(self._conns[topic], ts, data)
        t.count += 1
        t.bytes += len(data)
        self._seg_topics[topic] = self._seg_topics.get(topic, 0) + 1
        self._seg_count += 1
        self._seg_start = min(self._seg_start, ts)
        self._seg_end = max(self._seg_end, ts)
        if self.flush_every and self._seg_count >= self.flush_every:
            self.flush()

    def flush(self) -> bool:
        """Close the current storage file into the bag and rewrite ``metadata.yaml``.

        Returns True when something was flushed (False: no message since the last flush)."""
        if self._writer is None or self._seg_count == 0:
            return False
        writer, self._writer = self._writer, None
        writer.close()
        seg_dir = Path(writer.path)
        name = seg_dir.name + _SUFFIX[self.storage]
        os.replace(seg_dir / name, self.path / name)
        shutil.rmtree(seg_dir, ignore_errors=True)
        self.segments.append(_Segment(name, self._seg_start, max(0, self._seg_end - self._seg_start),
                                      self._seg_count))
        for name, n in self._seg_topics.items():
            self.topics[name].flushed += n
        self._seg_count, self._seg_topics = 0, {}
        self._write_metadata()
        return True

    def close(self) -> dict:
        """Flush, write the final metadata and return :meth:`summary`. Idempotent."""
        if not self.closed:
            self.flush()
            if self._writer is not None:  # an open segment without messages
                writer, self._writer = self._writer, None
                writer.abort()
                shutil.rmtree(writer.path, ignore_errors=True)
            self.closed = True
            self._write_metadata()
        return self.summary()

    @property
    def message_count(self) -> int:
        """Messages written so far (flushed or not)."""
        return sum(t.count for t in self.topics.values())

    @property
    def flushed_count(self) -> int:
        return sum(s.count for s in self.segments)

    def summary(self) -> dict:
        size = sum((self.path / s.path).stat().st_size for s in self.segments if (self.path / s.path).exists())
        return {
            "bag": str(self.path),
            "storage": self.storage,
            "messages": self.message_count,
            "flushed_messages": self.flushed_count,
            "files": [s.path for s in self.segments],
            "bytes": size,
            "topics": {t.name: {"type": t.msgtype, "count": t.count, "payload_bytes": t.bytes}
                       for t in self.topics.values()},
        }

    def _write_metadata(self) -> None:
        from rosbags.rosbag2.metadata import dump_qos_v9
        from ruamel.yaml import YAML

        start = min((s.start for s in self.segments), default=0)
        end = max((s.start + s.duration for s in self.segments), default=0)
        info = {
            "version": 9,
            "storage_identifier": self.storage,
            "relative_file_paths": [s.path for s in self.segments],
            "duration": {"nanoseconds": max(0, end - start)},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(s.count for s in self.segments),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": dump_qos_v9(t.qos),
                        "type_description_hash": t.rihs01,
                    },
                    "message_count": t.flushed,  # metadata.yaml describes the closed files only
                }
                for t in self.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {"path": s.path, "starting_time": {"nanoseconds_since_epoch": s.start},
                 "duration": {"nanoseconds": s.duration}, "message_count": s.count}
                for s in self.segments
            ],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": os.environ.get("ROS_DISTRO") or "rosbags",
        }
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        tmp = self.path / ".metadata.yaml.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            yaml.dump({"rosbag2_bagfile_information": info}, fh)
        os.replace(tmp, self.path / "metadata.yaml")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def serialize_trajectories(typestore, states, actions, rewards, *, lengths=None, domain: str = "", system: str = "",
                           role: str = "", state_names: Sequence[str] = (), iteration: int = 0,
                           stamp_ns: int = 0) -> bytes:
    """A TrajectoryBatch as CDR bytes (what a learner node publishes), without rclpy."""
    s = np.ascontiguousarray(states, dtype=np.float64)
    a = np.ascontiguousarray(actions, dtype=np.float64)
    r = np.ascontiguousarray(rewards, dtype=np.float64)
    if s.ndim != 3 or a.ndim != 3 or r.shape != a.shape[:2] or a.shape[:2] != (s.shape[0], s.shape[1] - 1):
        raise ValueError(f"trajectories: states {s.shape}, actions {a.shape}, rewards {r.shape} disagree "
                         f"(expected (n, H+1, m), (n, H, k), (n, H))")
    n, h1, m = s.shape
    lens = np.full(n, h1 - 1) if lengths is None else np.asarray(lengths)
    T = typestore.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9),
                                                                           nanosec=int(stamp_ns % 10**9)), frame_id="")
    msg = T[TRAJECTORY_TYPE](header=header, domain=str(domain), system=str(system), role=str(role), n=n,
                             horizon=h1 - 1, m=m, k=a.shape[2], state_names=list(state_names),
                             lengths=lens.astype(np.uint32), states=s.ravel(), actions=a.ravel(),
                             rewards=r.ravel(), iteration=int(iteration))
    return bytes(typestore.serialize_cdr(msg, TRAJECTORY_TYPE))


def write_traces(path, batches: Sequence[dict], *, topic: str = "/trajectories", storage: str = "mcap") -> dict:
    """Write a bag of TrajectoryBatch messages (one per dict of :func:`serialize_trajectories`
    keyword arguments, ``states``/``actions``/``rewards`` included) without ROS: e.g. source
    optimal traces computed in-process, for offline alignment. Returns the writer's summary."""
    store = make_typestore()
    with BagWriter(path, storage=storage, typestore=store) as w:
        w.add_topic(topic, TRAJECTORY_TYPE, [make_qos(durability="transient_local", depth=100)])
        t0 = time.time_ns()
        for i, b in enumerate(batches):
            w.write(topic, serialize_trajectories(store, **b), t0 + i)
    return w.summary()
