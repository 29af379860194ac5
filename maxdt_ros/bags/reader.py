"""Opening bags: a bag folder or a run folder's bags, rosbags' reader with errors that name the file,
and the messages of chosen topics."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Sequence


from .errors import BagError
from .typestore import TRAJECTORY_TYPE, make_typestore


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
