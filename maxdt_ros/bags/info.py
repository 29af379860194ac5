"""What a bag holds (``maxdt bag info``): files, storage, duration, topics with types and counts, and
the trajectory batches per role."""

from __future__ import annotations

import json


from .reader import _bag_dir, _metadata, _reader, iter_messages
from .typestore import TRAJECTORY_TYPE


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
