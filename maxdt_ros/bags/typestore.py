"""A rosbags typestore that knows the maxdt_interfaces messages, built from their .msg text (see the
package docstring for where the definitions come from)."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Iterator, Sequence


from .errors import BagError


INTERFACE_PACKAGE = "maxdt_interfaces"


TRAJECTORY_TYPE = "maxdt_interfaces/msg/TrajectoryBatch"


_REPO_MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"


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
