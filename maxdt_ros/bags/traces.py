"""TrajectoryBatch messages into (n, H+1, m) trace arrays (:func:`read_traces`), and the recorded
policy (:func:`read_policy`)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from .digests import batch_digest
from .errors import BagError
from .reader import _reader, bag_paths, iter_messages
from .typestore import TRAJECTORY_TYPE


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
    if int(msg.iteration) > (1 << 63) - 1:  # stored as int64 (and by every numpy reader)
        raise BagError(f"{where}: iteration {int(msg.iteration)} does not fit an int64")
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
    traj = _trajectory_topics(p, paths, topic)
    if max_traces is not None and int(max_traces) < 1:
        raise ValueError(f"max_traces must be >= 1, got {max_traces!r}")
    batches, seen, duplicates = _select_batches(paths, traj, role, domain, system, max_traces)
    systems = _check_selection(p, traj, batches, seen, role=role, domain=domain, system=system)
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



def _trajectory_topics(p: Path, paths, topic: str | None) -> list[str]:
    """The TrajectoryBatch topics of the bags (or just ``topic``), or a BagError naming what is there."""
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
    return traj


def _select_batches(paths, traj, role, domain, system, max_traces):
    """The selected batches in time order, exact copies once (``seen``: traces per (system, domain,
    role), selected or not; ``duplicates``: copies skipped), up to ``max_traces`` traces."""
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
    return batches, seen, duplicates


def _check_selection(p: Path, traj, batches, seen, *, role, domain, system) -> list[str]:
    """The one system of the selection; a BagError listing what the bag holds if the selection is
    empty, or holds several systems or shapes."""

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
    return systems


POLICY_TYPE = "maxdt_interfaces/msg/PolicyParameters"


def read_policy(bag_path, role: str | None = None, *, topic: str | None = None):
    """The last PolicyParameters message of a bag (``role`` / ``topic`` select) as a core
    :class:`~maxdt_ros.core.policy.LinearGaussianPolicy`, with ``(system, role, iteration)``:
    e.g. the source optimal policy π*_S recorded by a source learner, for a transfer without a
    live source learner."""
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
    return _policy_of(p, tp, msg), str(msg.system), str(msg.role), int(msg.iteration)


def _policy_of(p, tp: str, msg):
    from ..core.policy import LinearGaussianPolicy

    theta = np.asarray(msg.theta, dtype=np.float64)
    if theta.size != int(msg.n_features) * int(msg.k) or len(msg.sigma) != int(msg.k):
        raise BagError(f"{p}: PolicyParameters on {tp}: theta has {theta.size} values for n_features={msg.n_features}, "
                       f"k={msg.k} (sigma {len(msg.sigma)})")
    try:
        return LinearGaussianPolicy(theta.reshape(int(msg.n_features), int(msg.k)),
                                    np.asarray(msg.sigma, dtype=np.float64), str(msg.feature_map) or "state_bias")
    except ValueError as exc:
        raise BagError(f"{p}: PolicyParameters on {tp}: {exc}") from None


def check_readable(msgtype: str, msg, where: str = "message", topic: str = "") -> None:
    """Raise BagError if :func:`read_traces` / :func:`read_policy` would refuse ``msg`` (a decoded
    message of ``msgtype``) in a bag: the recorder writes nothing its own reader cannot read back."""
    if msgtype == TRAJECTORY_TYPE:
        _batch_arrays(where, topic, 0, msg)
    elif msgtype == POLICY_TYPE:
        _policy_of(where, topic, msg)
