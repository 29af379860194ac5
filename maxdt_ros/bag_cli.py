"""``maxdt align`` (offline Phase I from recorded bags) and ``maxdt bag info``.

:func:`maxdt_ros.cli.build_parser` adds them (:func:`register_align`, :func:`register_bag`).
Importing this module loads nothing beyond the standard library: rosbags, numpy and the core are
imported when a command runs, so the rest of the CLI works without rosbags installed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["register_align", "register_bag", "align_from_bags"]


def _need_rosbags() -> None:
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ValueError("reading bags needs the rosbags package (pip install rosbags; `make venv` installs it)") from None


# --------------------------------------------------------------------------- align


def _transfer_config(args):
    """TransferConfig from --config's transfer section and the flags; also fills --n-source /
    --n-target from the section's n_source / n_target (as the alignment node uses them) unless given."""
    from .core.config import from_dict, load_yaml
    from .core.transfer import TransferConfig

    data: dict = {}
    if args.config:
        doc = load_yaml(args.config)
        if "transfer" not in doc and "scenario" in doc:
            raise ValueError(f"{args.config}: a graph experiment file; pass its scenario's file "
                             f"(config/experiments/{doc['scenario']}.yaml) to --config")
        data = dict(doc.get("transfer", doc) or {})
        # only the alignment's settings matter here; the rest of the section is validated anyway
        for side in ("source", "target"):
            if getattr(args, f"n_{side}") is None and f"n_{side}" in data:
                setattr(args, f"n_{side}", int(data[f"n_{side}"]))
    for key in ("k", "mu", "d", "graph", "top_q", "scale", "constraint", "stride"):
        v = getattr(args, key)
        if v is not None:
            data[key] = v
    if args.center is not None:
        data["center"] = args.center
    if args.aligner or args.aligner_params:
        spec = data.get("aligner") or {"name": "uma"}
        spec = {"name": spec} if isinstance(spec, str) else dict(spec)
        if args.aligner and args.aligner != spec.get("name"):
            spec = {"name": args.aligner}  # another aligner: the file's parameters were for its own
        if args.aligner_params:
            import yaml  # YAML is a superset of JSON

            extra = yaml.safe_load(args.aligner_params)
            if not isinstance(extra, dict) or "name" in extra:
                raise ValueError(f"--aligner-params {args.aligner_params!r}: expected a mapping of parameters "
                                 f"(the name goes in --aligner)")
            spec.update(extra)
        data["aligner"] = spec
    return from_dict(TransferConfig, data, "transfer") if data else TransferConfig()


def _system(flag: str | None, traces, which: str):
    from .bags import BagError
    from .core.systems import make_system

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
    from .bags import BagError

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
    from .bags import BagError, read_traces
    from .core.align import Traces
    from .core.transfer import TransferConfig, learn_mapping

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


def _cmd_align(args) -> int:
    _need_rosbags()
    cfg = _transfer_config(args)
    mapping, src, tgt = align_from_bags(
        args.source_bag, args.target_bag, cfg, source_role=args.source_role, target_role=args.target_role,
        source_domain=args.source_domain, target_domain=args.target_domain, source_topic=args.source_topic,
        target_topic=args.target_topic, n_source=args.n_source, n_target=args.n_target,
        source_system=args.source_system, target_system=args.target_system)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    mapping.save(out)
    meta = mapping.metadata
    score = float(meta.get("procrustes", float("nan")))
    print(f"mapping {src.system} ({src.n} traces, {src.role or 'any role'}) -> {tgt.system} ({tgt.n} traces, "
          f"{tgt.role or 'any role'}): aligner {meta.get('aligner')}, d = {meta.get('d')}; "
          f"Procrustes score {score:.6g}; written to {out}")
    print(json.dumps({"mapping": str(out), "procrustes": score, "source_bag": src.path, "target_bag": tgt.path,
                      "source_system": src.system, "target_system": tgt.system, "source_traces": src.n,
                      "target_traces": tgt.n, "aligner": meta.get("aligner"),
                      "aligner_params": meta.get("aligner_params"), "k": cfg.k, "mu": cfg.mu, "d": meta.get("d"),
                      "chi_s": mapping.chi_s.tolist()}))
    return 0


def register_align(sub) -> None:
    s = sub.add_parser("align", help="learn the inter-state mapping χ_S offline from recorded trajectory bags",
                       description="Phase I of MAXDT-PG from rosbag2 bags: read the TrajectoryBatch messages of "
                       "the source and target bags (the same bag twice works, with --*-role/--*-domain to split "
                       "it), align them with the core's UMA and write the mapping (.npz) and its Procrustes score.")
    s.add_argument("--source-bag", required=True, help="bag folder with the source (optimal) trajectories")
    s.add_argument("--target-bag", required=True, help="bag folder with the target (random) trajectories")
    s.add_argument("--out", required=True, help="where to write the mapping (.npz)")
    s.add_argument("--config", help="an experiment file (config/experiments/): its transfer section sets k, mu, d, "
                   "..., and n_source / n_target cap the traces used, as in the alignment node (flags override)")
    for side in ("source", "target"):
        s.add_argument(f"--{side}-role", help=f"only {side} batches with this role (e.g. source_optimal)")
        s.add_argument(f"--{side}-domain", help=f"only {side} batches with this domain field")
        s.add_argument(f"--{side}-topic", help=f"only this {side} topic (default: every TrajectoryBatch topic)")
        s.add_argument(f"--n-{side}", type=int, help=f"use the first N {side} traces (default: all selected)")
        s.add_argument(f"--{side}-system", help=f"the {side} system, if the bag's messages do not name it")
    s.add_argument("--aligner", help="aligner of core.align: uma (the paper's, default), dynamics, gw, anchored")
    s.add_argument("--aligner-params", dest="aligner_params",
                   help="the aligner's parameters as a JSON/YAML mapping, e.g. '{mode: feasible}'")
    s.add_argument("--k", type=int, help="nearest neighbours of the local geometry (default 4)")
    s.add_argument("--mu", type=float, help="weight of the cross-domain similarity (default 1)")
    s.add_argument("--d", type=int, help="latent dimension (default: min(m_S, m_T))")
    s.add_argument("--graph", help="within-domain graph (heat, ...)")
    s.add_argument("--top-q", dest="top_q", type=int, help="keep the q strongest cross-domain similarities")
    s.add_argument("--scale", type=float, help="heat-kernel scale")
    s.add_argument("--constraint", choices=("joint", "within"), help="degree constraint of Eq. 6 (default joint)")
    s.add_argument("--stride", type=int, help="use every stride-th state of each trace (default 1)")
    s.add_argument("--center", dest="center", action="store_true", default=None, help="centre each domain (affine χ_S)")
    s.add_argument("--no-center", dest="center", action="store_false", help="linear χ_S (the default)")
    s.set_defaults(func=_cmd_align)


# --------------------------------------------------------------------------- bag info


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def _cmd_bag_info(args) -> int:
    _need_rosbags()
    from .bags import bag_info

    info = bag_info(args.bag, trajectories=not args.no_trajectories)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    lines = [
        f"Bag:               {info['bag']}",
        f"Files:             {', '.join(info['files']) or '(none)'}",
        f"Bag size:          {_size(info['bytes'])}",
        f"Storage id:        {info['storage']} (rosbag2 metadata version {info['version']})",
        f"Duration:          {info['duration_s']:.3f} s",
        f"Messages:          {info['messages']}",
        "Topic information:",
    ]
    for t in info["topics"]:
        dur = f" | QoS: {t['durability']}" if t["durability"] else ""
        lines.append(f"  {t['topic']} | {t['type']} | Count: {t['count']}{dur}")
    for g in info.get("trajectories", []):
        its = g["iterations"]
        lines.append(f"Trajectories on {g['topic']}: system {g['system']!r} domain {g['domain']!r} role "
                     f"{g['role']!r}: {g['traces']} traces in {g['batches']} batches, H = {g['horizon']}, "
                     f"m = {g['m']}, k = {g['k']}, iterations {its[0]}-{its[1]}")
    if info.get("unlisted_files"):
        lines.append(f"Not in metadata.yaml (complete; killed during a flush): {', '.join(info['unlisted_files'])}")
    if info.get("unfinished_files"):
        lines.append(f"Unfinished (not in the bag; the recorder was killed): {', '.join(info['unfinished_files'])}")
    rec = info.get("recording")
    if isinstance(rec, dict):
        lines.append(f"Recorder:          clean exit {rec.get('clean_exit')}, {rec.get('messages')} messages, "
                     f"{rec.get('wall_time_s')} s")
    print("\n".join(lines))
    return 0


def register_bag(sub) -> None:
    s = sub.add_parser("bag", help="inspect rosbag2 bags (recorded runs)")
    bag_sub = s.add_subparsers(dest="bag_command", required=True)
    i = bag_sub.add_parser("info", help="files, size, duration, topics and trajectory content of a bag")
    i.add_argument("bag", help="bag folder (the one with metadata.yaml)")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.add_argument("--no-trajectories", action="store_true", help="do not decode the TrajectoryBatch messages")
    i.set_defaults(func=_cmd_bag_info)
