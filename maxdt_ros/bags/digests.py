"""Content digests of TrajectoryBatch messages: exact copies (a resumed learner's re-publication) are
recognised and read or written once."""

from __future__ import annotations


import numpy as np

from .reader import iter_messages, trajectory_topics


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
