"""Offline Phase I from recorded bags: :func:`align_from_bags` reads the source and target
TrajectoryBatch messages (bit-exact) and aligns them with the core's learn_mapping, so the result
equals an in-process alignment of the same arrays (``maxdt align`` is its command line)."""

from __future__ import annotations

from .errors import BagError
from .traces import read_traces

__all__ = ["align_from_bags"]


def _system(flag: str | None, traces, which: str):
    from ..core.systems import make_system

    name = flag or traces.system
    if not name:
        raise BagError(f"{traces.path}: the {which} trajectories carry no system name; give --{which}-system")
    if flag and traces.system and flag != traces.system:
        raise BagError(f"{traces.path}: the {which} trajectories are from {traces.system!r}, not "
                       f"--{which}-system {flag!r}")
    system = make_system(name)
    if traces.m != system.state_dim:
        raise BagError(f"{traces.path}: the {which} trajectories have m = {traces.m} states, {name} has "
                       f"{system.state_dim} ({', '.join(system.state_names)})")
    if traces.state_names and list(traces.state_names) != list(system.state_names):
        raise BagError(f"{traces.path}: the {which} trajectories' state names {list(traces.state_names)} are not "
                       f"{name}'s {list(system.state_names)}")
    return system


def _check_points(traces, cfg, which: str) -> int:
    per_trace = len(range(0, traces.horizon + 1, cfg.stride))
    points = traces.n * per_trace
    if points < cfg.k + 1:
        raise BagError(f"{traces.path}: too few {which} states for k = {cfg.k}: {traces.n} traces x {per_trace} "
                       f"states (horizon {traces.horizon}, stride {cfg.stride}) = {points} points, at least "
                       f"k+1 = {cfg.k + 1} needed")
    return points


def align_from_bags(source_bag, target_bag, cfg=None, *, source_role=None, target_role=None, source_domain=None,
                    target_domain=None, source_topic=None, target_topic=None, n_source=None, n_target=None,
                    source_system=None, target_system=None):
    """Lines 1-2 of Algorithm 1 from recorded trajectories: ``(mapping, source Traces, target Traces)``.

    The traces are read with :func:`maxdt_ros.bags.read_traces` (bit-exact) and aligned with
    :func:`maxdt_ros.core.transfer.learn_mapping`, so the result equals an in-process alignment
    of the same arrays. Errors are :class:`maxdt_ros.bags.BagError` naming the bag.
    """
    from ..core.align import Traces
    from ..core.transfer import TransferConfig, learn_mapping

    cfg = cfg or TransferConfig()
    src = read_traces(source_bag, source_role, domain=source_domain, topic=source_topic, max_traces=n_source)
    tgt = read_traces(target_bag, target_role, domain=target_domain, topic=target_topic, max_traces=n_target)
    s_sys, t_sys = _system(source_system, src, "source"), _system(target_system, tgt, "target")
    _check_points(src, cfg, "source")
    _check_points(tgt, cfg, "target")
    try:
        mapping = learn_mapping(Traces(src.states, src.actions), Traces(tgt.states, tgt.actions), cfg, s_sys, t_sys)
    except ValueError as exc:
        raise BagError(f"aligning {src.path} ({src.n} traces) with {tgt.path} ({tgt.n} traces): {exc}") from None
    mapping.metadata.update({
        "source_bag": src.path, "target_bag": tgt.path,
        "source_role": src.role, "target_role": tgt.role,
        "source_traces": src.n, "target_traces": tgt.n,
    })
    return mapping, src, tgt
