"""rosbag2 bags of maxdt runs, with `rosbags` (pure Python; no rclpy, no ROS install needed).

Three things live here:

* :func:`make_typestore`: a rosbags typestore that knows the ``maxdt_interfaces`` messages, built
  from their ``.msg`` text: the installed ``share/maxdt_interfaces/msg/*.msg`` (every prefix on
  ``AMENT_PREFIX_PATH``, then this Python's prefix), falling back to the repository's
  ``msg_defs/msg``. Standard types come from rosbags' store of the ROS 2 distro
  (``ROS_DISTRO``; Kilted by default) or, failing that, from an installed ``.msg`` file.
* :class:`BagWriter`: writes a real rosbag2 bag (metadata version 9, MCAP or sqlite3) from wire
  bytes, with the message definitions stored in the bag, **crash-safe up to the last flush**:
  the bag is written as a rosbag2 *split* bag, one storage file per flush. Each ``flush()``
  closes the current file (a complete MCAP file with its summary and footer, or a committed
  sqlite3 database), moves it into the bag folder and atomically replaces ``metadata.yaml``
  (write a temporary file, then rename) so that it lists exactly the closed files. A process
  killed at any moment leaves a bag that every rosbag2 reader opens, holding every message up
  to the last flush; the unflushed file is left in its own sub-folder ``<bag>_<i>/`` (not listed
  in the metadata; ``mcap recover`` may salvage it). rosbags' own writer keeps each MCAP chunk
  (up to 1 MiB) in memory and writes the summary and footer only on close, so a single
  rosbags MCAP file killed mid-run has no footer and rosbags cannot open it: hence the split.
* Reading: :func:`bag_info`, :func:`iter_messages`, :func:`read_traces` (TrajectoryBatch
  messages into ``(n, H+1, m)`` trace arrays, from one bag or a run folder's ``bag`` and
  ``bag.resume<N>`` bags as one, exact copies of a batch read once), each failing with a :class:`BagError` that names
  the file and the problem (missing, not a bag, corrupt, no trajectories, inconsistent content).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple, Sequence

import numpy as np

__all__ = [
    "BagError",
    "BagWriter",
    "Traces",
    "INTERFACE_PACKAGE",
    "TRAJECTORY_TYPE",
    "STORAGES",
    "normalize_type",
    "interface_msg_dirs",
    "make_typestore",
    "bag_info",
    "iter_messages",
    "read_traces",
    "bag_paths",
    "run_bags",
    "batch_digest",
    "trajectory_digests",
    "trajectory_topics",
    "serialize_trajectories",
    "write_traces",
    "read_policy",
    "make_qos",
]

INTERFACE_PACKAGE = "maxdt_interfaces"
TRAJECTORY_TYPE = "maxdt_interfaces/msg/TrajectoryBatch"
STORAGES = ("mcap", "sqlite3")
_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
_REPO_MSG_DIR = Path(__file__).resolve().parents[1] / "msg_defs" / "msg"
_INFINITE = (9223372036, 854775807)  # RMW_DURATION_INFINITE, as rosbag2 writes an infinite QoS duration


class BagError(ValueError):
    """A bag is missing, unreadable, or does not hold what was asked for. The text names the file."""


# --------------------------------------------------------------------------- types


def normalize_type(name: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` -> ``pkg/msg/Name``."""
    parts = [p for p in str(name).strip().split("/") if p]
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(p.replace("_", "a").isalnum() for p in parts):
        raise ValueError(f"not a message type name: {name!r} (expected package/msg/Name)")
    return "/".join(parts)


def _prefixes() -> list[Path]:
    out: list[Path] = []
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def interface_msg_dirs(package: str = INTERFACE_PACKAGE) -> list[Path]:
    """Folders holding ``package``'s ``.msg`` files: installed ones first, then (for our own
    interfaces) the repository's ``msg_defs/msg``."""
    dirs = [p / "share" / package / "msg" for p in _prefixes()]
    if package == INTERFACE_PACKAGE:
        dirs.append(_REPO_MSG_DIR)
    return [d for d in dirs if d.is_dir()]


def _msg_file(msgtype: str) -> Path | None:
    pkg, _, name = msgtype.split("/")
    for d in interface_msg_dirs(pkg):
        f = d / f"{name}.msg"
        if f.is_file():
            return f
    return None


def _distro_store():
    from rosbags.typesys import Stores, get_typestore

    distro = os.environ.get("ROS_DISTRO", "kilted").strip().lower()
    store = getattr(Stores, f"ROS2_{distro.upper()}", None) or Stores.ROS2_KILTED
    return get_typestore(store)


def _nested(fields) -> Iterator[str]:
    """Type names a parsed rosbags field list refers to."""
    from rosbags.typesys.base import Nodetype

    def walk(desc):
        kind, rest = desc
        if kind == Nodetype.NAME:
            yield rest
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            yield from walk(rest[0])

    for _, desc in fields:
        yield from walk(desc)


def make_typestore(msgtypes: Sequence[str] = ()):
    """A rosbags typestore with every ``maxdt_interfaces`` message and ``msgtypes`` registered.

    Raises :class:`BagError` when a type's definition cannot be found.
    """
    from rosbags.typesys import get_types_from_msg

    store = _distro_store()
    pending: list[str] = []
    dirs = interface_msg_dirs(INTERFACE_PACKAGE)
    if dirs:
        pending += sorted(f"{INTERFACE_PACKAGE}/msg/{f.stem}" for f in dirs[0].glob("*.msg"))
    pending += [normalize_type(t) for t in msgtypes]
    types: dict = {}
    seen: set[str] = set()
    while pending:
        t = pending.pop()
        if t in seen:
            continue
        seen.add(t)
        if t in store.fielddefs and not t.startswith(INTERFACE_PACKAGE + "/"):
            continue
        f = _msg_file(t)
        if f is None:
            where = ", ".join(str(p) for p in _prefixes())
            raise BagError(f"no definition of message type {t}: not in rosbags' store and no "
                           f"share/{t.split('/')[0]}/msg/{t.split('/')[2]}.msg under {where}")
        parsed = get_types_from_msg(f.read_text(encoding="utf-8"), t)
        types.update(parsed)
        for _, (_, fields) in parsed.items():
            pending += [n for n in _nested(fields) if n not in seen]
    if types:
        store.register(types)
    return store


# --------------------------------------------------------------------------- writing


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


# --------------------------------------------------------------------------- reading


def _bag_dir(path) -> Path:
    """``path`` as a bag folder, or a BagError saying why it is not one."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag (the path does not exist)")
    if p.is_file():
        if p.suffix in (".mcap", ".db3") and (p.parent / "metadata.yaml").is_file():
            raise BagError(f"{p}: is one storage file of the bag {p.parent}; pass the bag folder")
        raise BagError(f"{p}: is a file, not a rosbag2 bag (a folder with metadata.yaml)")
    if not (p / "metadata.yaml").is_file():
        partial = sorted(x.name for x in p.glob("*/*") if x.suffix in (".mcap", ".db3"))
        hint = (f"; it holds unfinished storage files ({', '.join(partial)}): the recorder was killed "
                f"before its first flush") if partial else ""
        if not hint and (p / "bag").is_dir():
            hint = f"; it looks like a run folder: its bag is {p / 'bag'}"
        raise BagError(f"{p}: not a rosbag2 bag: no metadata.yaml{hint}")
    return p


def _reader(path):
    """An opened rosbags AnyReader on the bag ``path``; BagError when it cannot be opened."""
    from rosbags.highlevel import AnyReader

    p = _bag_dir(path)
    try:
        default = make_typestore()
    except Exception:  # noqa: BLE001 - the bag's own definitions are used first anyway
        default = None
    reader = AnyReader([p], default_typestore=default)
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on garbage
        text = " ".join(str(exc).split()) or type(exc).__name__
        text = text if len(text) <= 400 else text[:400] + " ..."
        raise BagError(f"{p}: corrupt or unreadable bag: {_bad_file(p) or ''}{text}") from None
    return reader


def _bad_file(p: Path) -> str:
    """``'<file>: '`` for the first listed storage file that does not open on its own, else ''."""
    try:
        meta = _metadata(p)
        from rosbags.rosbag2.storage_mcap import McapReader
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

        plugin = {"mcap": McapReader, "sqlite3": Sqlite3Reader}[meta["storage_identifier"]]
        for name in meta.get("relative_file_paths", []):
            f = p / Path(name).name
            if not f.exists():
                return ""
            storage = plugin(f)
            try:
                storage.open()
            except Exception:  # noqa: BLE001
                return f"{f.name}: "
            storage.close()
    except Exception:  # noqa: BLE001 - only a better message is at stake
        pass
    return ""


def _metadata(p: Path) -> dict:
    from ruamel.yaml import YAML

    try:
        return YAML(typ="safe").load((p / "metadata.yaml").read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    except Exception as exc:  # noqa: BLE001
        text = " ".join(str(exc).split())
        raise BagError(f"{p}: corrupt metadata.yaml: {text[:300] or type(exc).__name__}") from None


def iter_messages(path, topics: Sequence[str] | None = None) -> Iterator[tuple[str, str, int, object]]:
    """Yield ``(topic, msgtype, timestamp_ns, message)`` in time order, decoded with the bag's own
    message definitions. ``topics``: only these (default: all)."""
    p = Path(path)
    reader = _reader(p)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        index = 0
        it = reader.messages(connections=conns) if conns else iter(())
        while True:
            try:
                conn, ts, raw = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001
                raise BagError(f"{p}: corrupt bag: reading message {index}: {exc}") from None
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # noqa: BLE001
                raise BagError(f"{p}: message {index} on {conn.topic} does not decode as {conn.msgtype}: "
                               f"{exc or type(exc).__name__}") from None
            index += 1
            yield conn.topic, conn.msgtype, ts, msg
    finally:
        reader.close()


def trajectory_topics(path) -> list[str]:
    """The topics of ``path`` that carry TrajectoryBatch messages."""
    reader = _reader(path)
    try:
        return sorted({c.topic for c in reader.connections if c.msgtype == TRAJECTORY_TYPE})
    finally:
        reader.close()


def run_bags(run_dir) -> list[Path]:
    """The bag folders of a run folder (``maxdt run --record``): ``bag``, then ``bag.resume1``,
    ``bag.resume2``, ... (one per resume), in that order; not checked to be bags."""
    def order(b: Path):
        n = b.name[len("bag.resume"):]
        return 0 if b.name == "bag" else int(n) if b.name.startswith("bag.resume") and n.isdigit() else None

    return sorted((b for b in Path(run_dir).glob("bag*") if b.is_dir() and order(b) is not None), key=order)


def bag_paths(path) -> list[Path]:
    """The bags at ``path``: the bag itself, or, for a run folder, its :func:`run_bags`."""
    p = Path(path)
    if p.is_dir() and not (p / "metadata.yaml").is_file() and (p / "bag").is_dir():
        return [_bag_dir(b) for b in run_bags(p)]
    return [_bag_dir(p)]


def batch_digest(topic: str, msg) -> bytes:
    """What makes two TrajectoryBatch messages copies of each other: topic, role, iteration, shape
    and every array (not the header: a re-published batch has a new stamp). ``msg`` is a decoded
    message (rosbags or rclpy)."""
    import hashlib

    h = hashlib.sha1(f"{topic}|{msg.role}|{int(msg.iteration)}|{int(msg.n)},{int(msg.horizon)},{int(msg.m)},"
                     f"{int(msg.k)}".encode())
    for name, dtype in (("lengths", np.uint32), ("states", np.float64), ("actions", np.float64),
                        ("rewards", np.float64)):
        h.update(np.ascontiguousarray(np.asarray(getattr(msg, name)), dtype=dtype).tobytes())
    return h.digest()


def trajectory_digests(paths) -> set[bytes]:
    """:func:`batch_digest` of every TrajectoryBatch message in the bags ``paths``."""
    out: set[bytes] = set()
    for bp in paths:
        topics = trajectory_topics(bp)
        if topics:
            out |= {batch_digest(tp, msg) for tp, _, _, msg in iter_messages(bp, topics)}
    return out


class Traces(NamedTuple):
    """Trajectories read from a bag. Unpacks as ``states, system, *rest``."""

    states: np.ndarray  # (n, H+1, m) float64, bit-exact as published
    system: str
    domain: str
    role: str
    state_names: list
    lengths: np.ndarray  # (n,) valid lengths; entries past a length are padding
    actions: np.ndarray  # (n, H, k)
    rewards: np.ndarray  # (n, H)
    iterations: np.ndarray  # (n,) the learner iteration of each trace's batch
    topics: list
    messages: int  # TrajectoryBatch messages used
    path: str
    bags: list  # the bags read, in order (several for a run folder with resumes)
    duplicates: int  # batches skipped as exact copies of one read before (a resumed learner's re-publication)

    @property
    def n(self) -> int:
        return int(self.states.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.states.shape[1] - 1)

    @property
    def m(self) -> int:
        return int(self.states.shape[2])


def _batch_arrays(p: Path, topic: str, index: int, msg) -> dict:
    n, h, m, k = int(msg.n), int(msg.horizon), int(msg.m), int(msg.k)
    where = f"{p}: TrajectoryBatch {index} on {topic}"

    def arr(name, shape, dtype=np.float64):
        a = np.asarray(getattr(msg, name), dtype=dtype)
        if a.size != int(np.prod(shape)):
            raise BagError(f"{where}: {name} has {a.size} values, expected {'x'.join(map(str, shape))} = "
                           f"{int(np.prod(shape))} (n={n}, horizon={h}, m={m}, k={k})")
        return a.reshape(shape)

    if n < 1 or m < 1:
        raise BagError(f"{where}: empty batch (n={n}, m={m})")
    names = list(msg.state_names)
    if names and len(names) != m:
        raise BagError(f"{where}: {len(names)} state_names for m = {m}")
    lengths = np.asarray(msg.lengths, dtype=np.int64)
    if lengths.size == 0:
        lengths = np.full(n, h, dtype=np.int64)
    if lengths.shape != (n,) or np.any(lengths > h):
        raise BagError(f"{where}: lengths must be {n} values <= {h}, got {lengths.tolist()}")
    states = arr("states", (n, h + 1, m))
    if not np.all(np.isfinite(states)):
        raise BagError(f"{where}: states contain NaN or inf")
    return dict(states=states, actions=arr("actions", (n, h, k)), rewards=arr("rewards", (n, h)),
                lengths=lengths, names=names, system=str(msg.system), domain=str(msg.domain),
                role=str(msg.role), iteration=int(msg.iteration), shape=(h, m, k), topic=topic)


def read_traces(bag_path, role: str | None = None, *, domain: str | None = None, system: str | None = None,
                topic: str | None = None, max_traces: int | None = None) -> Traces:
    """The TrajectoryBatch traces of a bag, concatenated in time order, as ``(n, H+1, m)`` arrays.

    ``bag_path``: a bag, or a run folder whose ``bag`` and ``bag.resume<N>`` bags are read as one,
    in that order (see :func:`bag_paths`). A batch that is an exact copy of one read before (same
    topic, role, iteration and arrays: what a resumed learner re-publishes) is skipped and counted
    in ``duplicates``, so every rollout is read once. ``role`` / ``domain`` / ``system`` /
    ``topic`` select batches by their fields (default: all); ``max_traces`` keeps the first N
    traces. The selection must hold one system and one shape (horizon, m, k), else a
    :class:`BagError` lists what the bag holds.
    """
    p = Path(bag_path)
    paths = bag_paths(p)
    traj: set = set()
    present = []
    for bp in paths:
        reader = _reader(bp)
        try:
            traj |= {c.topic for c in reader.connections if c.msgtype == TRAJECTORY_TYPE}
            present += [f"{c.topic} ({c.msgtype})" for c in reader.connections]
        finally:
            reader.close()
    traj = sorted(traj)
    if not traj:
        raise BagError(f"{p}: no {TRAJECTORY_TYPE} topic in the bag (topics: {', '.join(sorted(set(present))) or 'none'})")
    if topic is not None:
        if topic not in traj:
            raise BagError(f"{p}: topic {topic} holds no {TRAJECTORY_TYPE} (trajectory topics: {', '.join(traj)})")
        traj = [topic]
    if max_traces is not None and int(max_traces) < 1:
        raise ValueError(f"max_traces must be >= 1, got {max_traces!r}")

    batches, seen, total, digests, duplicates = [], {}, 0, set(), 0
    for bp in paths:
        for i, (tp, _, _, msg) in enumerate(iter_messages(bp, traj)):
            b = _batch_arrays(bp, tp, i, msg)
            b["digest"] = batch_digest(tp, msg)
            key = (b["system"], b["domain"], b["role"])
            if ((role is not None and b["role"] != role) or (domain is not None and b["domain"] != domain)
                    or (system is not None and b["system"] != system)):
                seen[key] = seen.get(key, 0) + b["states"].shape[0]
                continue
            d = b["digest"]
            if d in digests:
                duplicates += 1
                continue
            digests.add(d)
            seen[key] = seen.get(key, 0) + b["states"].shape[0]
            batches.append(b)
            total += b["states"].shape[0]
            if max_traces is not None and total >= max_traces:
                break
        if max_traces is not None and total >= max_traces:
            break

    def listing() -> str:
        return "; ".join(f"system={s!r} domain={d!r} role={r!r}: {n} traces" for (s, d, r), n in sorted(seen.items()))

    if not batches:
        if not seen:
            raise BagError(f"{p}: the trajectory topics ({', '.join(traj)}) hold no messages")
        want = ", ".join(f"{k}={v!r}" for k, v in (("role", role), ("domain", domain), ("system", system)) if v is not None)
        raise BagError(f"{p}: no trajectories with {want} (the bag holds: {listing()})")
    systems = sorted({b["system"] for b in batches})
    shapes = sorted({b["shape"] for b in batches})
    if len(systems) > 1:
        raise BagError(f"{p}: the selected trajectories come from several systems ({', '.join(map(repr, systems))}); "
                       f"select one by role, domain or system (the bag holds: {listing()})")
    if len(shapes) > 1:
        desc = ", ".join(f"horizon={h} m={m} k={k}" for h, m, k in shapes)
        raise BagError(f"{p}: the selected trajectories have different shapes ({desc}); select one by role, "
                       f"domain or system (the bag holds: {listing()})")
    cat = lambda key: np.concatenate([b[key] for b in batches], axis=0)  # noqa: E731
    states, actions, rewards, lengths = cat("states"), cat("actions"), cat("rewards"), cat("lengths")
    iterations = np.concatenate([np.full(b["states"].shape[0], b["iteration"], dtype=np.int64) for b in batches])
    if max_traces is not None:
        states, actions, rewards, lengths, iterations = (a[: int(max_traces)] for a in
                                                         (states, actions, rewards, lengths, iterations))
    names = next((b["names"] for b in batches if b["names"]), [])

    def joined(key) -> str:
        vals = sorted({b[key] for b in batches})
        return vals[0] if len(vals) == 1 else ",".join(vals)

    return Traces(states=states, system=systems[0], domain=joined("domain"), role=joined("role"),
                  state_names=names, lengths=lengths, actions=actions, rewards=rewards, iterations=iterations,
                  topics=sorted({b["topic"] for b in batches}), messages=len(batches), path=str(p),
                  bags=[str(bp) for bp in paths], duplicates=duplicates)


POLICY_TYPE = "maxdt_interfaces/msg/PolicyParameters"


def read_policy(bag_path, role: str | None = None, *, topic: str | None = None):
    """The last PolicyParameters message of a bag (``role`` / ``topic`` select) as a core
    :class:`~maxdt_ros.core.policy.LinearGaussianPolicy`, with ``(system, role, iteration)``:
    e.g. the source optimal policy π*_S recorded by a source learner, for a transfer without a
    live source learner."""
    from .core.policy import LinearGaussianPolicy

    p = Path(bag_path)
    reader = _reader(p)
    try:
        topics = sorted({c.topic for c in reader.connections if c.msgtype == POLICY_TYPE})
    finally:
        reader.close()
    if topic is not None:
        topics = [t for t in topics if t == topic]
    if not topics:
        raise BagError(f"{p}: no {POLICY_TYPE} topic{' ' + topic if topic else ''} in the bag")
    last, roles = None, set()
    for tp, _, _, msg in iter_messages(p, topics):
        roles.add(str(msg.role))
        if role is None or msg.role == role:
            last = (tp, msg)
    if last is None:
        raise BagError(f"{p}: no policy with role={role!r} (roles in the bag: {', '.join(sorted(roles)) or 'none'})")
    tp, msg = last
    theta = np.asarray(msg.theta, dtype=np.float64)
    if theta.size != int(msg.n_features) * int(msg.k) or len(msg.sigma) != int(msg.k):
        raise BagError(f"{p}: PolicyParameters on {tp}: theta has {theta.size} values for n_features={msg.n_features}, "
                       f"k={msg.k} (sigma {len(msg.sigma)})")
    try:
        policy = LinearGaussianPolicy(theta.reshape(int(msg.n_features), int(msg.k)),
                                      np.asarray(msg.sigma, dtype=np.float64), str(msg.feature_map) or "state_bias")
    except ValueError as exc:
        raise BagError(f"{p}: PolicyParameters on {tp}: {exc}") from None
    return policy, str(msg.system), str(msg.role), int(msg.iteration)


def bag_info(path, *, trajectories: bool = True) -> dict:
    """What a bag holds: storage, files, sizes, time span, topics with types and counts, and (with
    ``trajectories``) the systems, domains, roles and shapes of its TrajectoryBatch messages."""
    p = _bag_dir(path)
    meta = _metadata(p)
    reader = _reader(p)
    try:
        topics = [{"topic": c.topic, "type": c.msgtype, "count": c.msgcount,
                   "durability": ",".join(sorted({q.durability.name.lower() for q in c.ext.offered_qos_profiles}))
                   if getattr(c.ext, "offered_qos_profiles", None) else ""}
                  for c in sorted(reader.connections, key=lambda c: c.topic)]
        start, end, count = reader.start_time, reader.end_time, reader.message_count
    finally:
        reader.close()
    files = [str(x) for x in meta.get("relative_file_paths", [])]
    info = {
        "bag": str(p),
        "storage": meta.get("storage_identifier"),
        "version": meta.get("version"),
        "files": files,
        "bytes": sum((p / f).stat().st_size for f in files if (p / f).exists()),
        "messages": int(count),
        "start_ns": int(start) if count else None,
        "duration_s": (int(end) - int(start)) / 1e9 if count else 0.0,
        "topics": topics,
    }
    unfinished = sorted(str(x.relative_to(p)) for x in p.glob("*/*") if x.suffix in (".mcap", ".db3"))
    if unfinished:
        info["unfinished_files"] = unfinished  # the recorder was killed while writing these
    unlisted = sorted(x.name for x in p.iterdir() if x.suffix in (".mcap", ".db3") and x.name not in files)
    if unlisted:
        info["unlisted_files"] = unlisted  # complete, but killed before metadata.yaml listed them
    rec = p / "recording.json"
    if rec.is_file():
        try:
            info["recording"] = json.loads(rec.read_text(encoding="utf-8"))
        except ValueError:
            info["recording"] = "unreadable recording.json"
    if trajectories and any(t["type"] == TRAJECTORY_TYPE for t in topics):
        groups: dict = {}
        for i, (tp, _, _, msg) in enumerate(iter_messages(p, [t["topic"] for t in topics if t["type"] == TRAJECTORY_TYPE])):
            key = (tp, str(msg.system), str(msg.domain), str(msg.role), int(msg.horizon), int(msg.m), int(msg.k))
            g = groups.setdefault(key, {"batches": 0, "traces": 0, "iterations": [None, None]})
            g["batches"] += 1
            g["traces"] += int(msg.n)
            it = int(msg.iteration)
            g["iterations"] = [it if g["iterations"][0] is None else min(g["iterations"][0], it),
                               it if g["iterations"][1] is None else max(g["iterations"][1], it)]
        info["trajectories"] = [
            {"topic": tp, "system": s, "domain": d, "role": r, "horizon": h, "m": m, "k": k, **g}
            for (tp, s, d, r, h, m, k), g in sorted(groups.items())
        ]
    return info
