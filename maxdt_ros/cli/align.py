"""``maxdt align``: learn the inter-state mapping χ_S offline from recorded trajectory bags.

Importing this module loads nothing beyond the standard library: rosbags, numpy and the core are
imported when the command runs, so the rest of the CLI works without rosbags installed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..core.mapping import procrustes_score, procrustes_text
from .bag import need_rosbags


def _transfer_config(args):
    """TransferConfig from --config's transfer section and the flags; also fills --n-source /
    --n-target from the section's n_source / n_target (as the alignment node uses them) unless given."""
    from ..core.config import from_dict, load_yaml
    from ..core.transfer import TransferConfig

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
    from ..core.align import DEFAULT_ALIGNER

    uma_flags = []
    for key in ("k", "mu", "d", "graph", "top_q", "scale", "constraint", "stride"):
        v = getattr(args, key)
        if v is not None:
            data[key] = v
            uma_flags.append("--" + key.replace("_", "-"))
    if args.center is not None:
        data["center"] = args.center
        uma_flags.append("--center" if args.center else "--no-center")
    if args.aligner or args.aligner_params:
        spec = data.get("aligner") or {"name": DEFAULT_ALIGNER}  # = TransferConfig's, the suite's, the node's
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
    spec = data.get("aligner") or TransferConfig().aligner
    name = spec if isinstance(spec, str) else spec.get("name")
    if uma_flags and name != "uma":
        raise ValueError(f"{', '.join(uma_flags)}: parameters of the aligner uma; the aligner is {name} "
                         f"({'--aligner' if args.aligner else '--config' if args.config else 'the default'}): "
                         f"add --aligner uma, or drop them")
    return from_dict(TransferConfig, data, "transfer")


def print_warnings(warnings, notes=()) -> None:
    """The mapping's warnings and the notes of its making, one line each on stderr (nothing if none)."""
    for n in notes or ():
        print(f"note: {n}", file=sys.stderr)
    for w in warnings or ():
        print(f"warning: {w}", file=sys.stderr)


def run(args) -> int:
    if args.target_gym:
        return run_gym(args)  # no bag: rosbags not needed
    need_rosbags()
    from ..bags.align import align_from_bags

    if not args.target_bag:
        raise ValueError("--target-bag is required (or --target-gym: a gymnasium environment's task file)")
    if args.target_state_topic or args.target_command_topic:
        return run_robot(args)
    if getattr(args, "target_task", None):
        raise ValueError(f"--target-task {args.target_task}: a task file is the task of a robot's bag (with "
                         f"--target-state-topic and --target-command-topic); the package's bags name their system")
    if not args.source_bag:
        raise ValueError("--source-bag is required (without it: a robot's bag with --target-state-topic and "
                         "--target-command-topic, the source from --config's scenario)")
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
    print_warnings(meta.get("warnings"))
    score = procrustes_score(meta)  # None (JSON null) for aligners without an embedding
    print(f"mapping {src.system} ({src.n} traces, {src.role or 'any role'}) -> {tgt.system} ({tgt.n} traces, "
          f"{tgt.role or 'any role'}): aligner {meta.get('aligner')}, d = {meta.get('d')}; "
          f"{procrustes_text(meta)}; written to {out}")
    print(json.dumps({"mapping": str(out), "procrustes": score, "source_bag": src.path, "target_bag": tgt.path,
                      "source_system": src.system, "target_system": tgt.system, "source_traces": src.n,
                      "target_traces": tgt.n, "aligner": meta.get("aligner"),
                      "aligner_params": meta.get("aligner_params"), "k": cfg.k, "mu": cfg.mu, "d": meta.get("d"),
                      "chi_s": mapping.chi_s.tolist()}))
    return 0


def run_robot(args) -> int:
    """``maxdt align`` on a foreign robot's bag: its state and command topics, resampled and cut into
    traces (maxdt_ros.bags.foreign), aligned with the scenario's π*_S; the mapping and the
    transferred policy file (for the controller node)."""
    from ..ros.robot_transfer import transfer_to_robot

    if not (args.target_state_topic and (args.target_command_topic or args.effort_joints)):
        raise ValueError("a robot's bag needs --target-state-topic and --target-command-topic (or --effort-joints)")
    if args.target_task:
        if args.target_system:
            raise ValueError(f"--target-task {args.target_task} and --target-system {args.target_system}: give one "
                             f"(the robot's task)")
        from ..core.systems.task_file import load_task

        args.target_system = load_task(args.target_task)
    if not args.config and not (args.source_bag and args.target_system):
        raise ValueError("a robot's bag: --config names the scenario (its source task and π*_S, its target task) "
                         "or give --source-bag and --target-system (or --target-task)")
    scenario = None
    if args.config:
        from ..core.config import load_yaml

        doc = load_yaml(args.config)
        if "source" in doc and "target" in doc:
            scenario = args.config
    n_target = args.n_target  # a robot's bag: every trace it gives, unless --n-target caps them
    cfg = _transfer_config(args)
    res = transfer_to_robot(args.target_bag, state_topic=args.target_state_topic,
                            command_topic=args.target_command_topic, target_system=args.target_system,
                            scenario=scenario, source_bag=args.source_bag, source_role=args.source_role or
                            "source_optimal", cfg=cfg, joints=args.joints, state_map=args.state_map, dt=args.target_dt,
                            horizon=args.horizon, start_time=args.start_time, end_time=args.end_time,
                            n_source=args.n_source, n_target=n_target, seed=args.seed, mapping_out=args.out,
                            policy_out=args.policy_out, effort_joints=args.effort_joints,
                            command_delay=args.command_delay)
    s = res["summary"]
    print_warnings(s.get("warnings"), s.get("notes"))
    print(f"robot {s['target_system']} from {s['bag']}: {s['robot_seconds']:.1f} s of robot time at "
          f"{s['state_rate']:.1f} states/s, {s['traces']} traces of {s['horizon']} steps of {s['dt']:g} s "
          f"({s['used_seconds']:.1f} s used; cuts {s['cuts']}); source {s['source']}; aligner {s['aligner']}; "
          f"mapping {args.out}" + (f", policy {args.policy_out}" if args.policy_out else ""))
    print(json.dumps(s))
    return 0


def run_gym(args) -> int:
    """``maxdt align --target-gym TASK``: a gymnasium environment as the target, in-process
    (maxdt_ros.core.gym_env): its traces, the alignment with the scenario's π*_S, the mapping, the
    policy file and both returns on the environment."""
    from ..ros.robot_transfer import transfer_to_gym

    if args.target_bag or args.target_state_topic or args.target_command_topic or args.target_task:
        raise ValueError("--target-gym: the target is the environment; drop --target-bag, --target-state-topic, "
                         "--target-command-topic and --target-task")
    if not args.config and not args.source_bag:
        raise ValueError("--target-gym: --config names the scenario (its π*_S) or give --source-bag")
    scenario = None
    if args.config:
        from ..core.config import load_yaml

        doc = load_yaml(args.config)
        if "source" in doc and "target" in doc:
            scenario = args.config
    cfg = _transfer_config(args)
    try:
        from ..core.gym_env import need_gymnasium

        need_gymnasium()
    except ImportError as exc:
        raise ValueError(f"--target-gym {args.target_gym}: {exc}") from None
    res = transfer_to_gym(args.target_gym, scenario=scenario, source_bag=args.source_bag,
                          source_role=args.source_role or "source_optimal", cfg=cfg, n_source=args.n_source,
                          n_target=args.n_target, horizon=args.horizon, seed=args.seed, mapping_out=args.out,
                          policy_out=args.policy_out)
    s = res["summary"]
    print_warnings(s.get("warnings"))
    print(f"gymnasium {s['gym']} as {s['target_system']}: {s['traces']} traces of {s['horizon']} steps of "
          f"{s['dt']:g} s; source {s['source']}; aligner {s['aligner']}; return {s['return']:.4g} "
          f"(theta = 0: {s['return_zero_policy']:.4g}) over {s['eval_starts']} starts; mapping {args.out}"
          + (f", policy {args.policy_out}" if args.policy_out else ""))
    print(json.dumps(s))
    return 0


def register(sub) -> None:
    s = sub.add_parser("align", help="learn the inter-state mapping χ_S offline from recorded trajectory bags",
                       description="Phase I of MAXDT-PG from rosbag2 bags: read the TrajectoryBatch messages of "
                       "the source and target bags (the same bag twice works, with --*-role/--*-domain to split "
                       "it), align them with the core's UMA and write the mapping (.npz) and its Procrustes score.")
    s.add_argument("--source-bag", help="bag folder with the source (optimal) trajectories (with a robot's bag: "
                   "optional, default the --config scenario's π*_S)")
    s.add_argument("--target-bag", help="bag folder with the target (random) trajectories, or a "
                   "foreign robot's bag (its state and command topics, with --target-state-topic); required "
                   "unless --target-gym")
    s.add_argument("--out", required=True, help="where to write the mapping (.npz)")
    s.add_argument("--config", help="an experiment file (config/experiments/): its transfer section sets k, mu, d, "
                   "..., and n_source / n_target cap the traces used, as in the alignment node (flags override)")
    for side in ("source", "target"):
        s.add_argument(f"--{side}-role", help=f"only {side} batches with this role (e.g. source_optimal)")
        s.add_argument(f"--{side}-domain", help=f"only {side} batches with this domain field")
        s.add_argument(f"--{side}-topic", help=f"only this {side} topic (default: every TrajectoryBatch topic)")
        s.add_argument(f"--n-{side}", type=int, help=f"use the first N {side} traces (default: all selected)")
        s.add_argument(f"--{side}-system", help=f"the {side} system, if the bag's messages do not name it")
    s.add_argument("--aligner", help="aligner of core.align: dynamics (the default; with --config: the file's "
                   "transfer.aligner, as in the suite), uma (the paper's; --k, --mu, ... are its parameters), gw, "
                   "anchored")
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
    r = s.add_argument_group("a foreign robot's bag (state topic + command topic, any rates)")
    r.add_argument("--target-state-topic", help="the robot's sensor_msgs/JointState, sensor_msgs/Imu or StateBatch "
                   "topic in --target-bag")
    r.add_argument("--target-command-topic", help="its std_msgs/Float64MultiArray command topic in --target-bag")
    r.add_argument("--target-task", help="the robot's task as a task file (YAML: state_names, action_names, dt, "
                   "goal, Q, R, action_limit, start_spread, angles; see maxdt_ros.core.systems.task_file), for a "
                   "robot of its own dimensions; instead of --target-system or the scenario's target task")
    r.add_argument("--target-gym", help="instead of a bag: a gymnasium environment as the target, given by a task "
                   "file whose gym field names it (maxdt_ros.core.gym_env; pip install 'maxdt_ros[gym]'): its "
                   "traces are sampled in-process (--n-target, --horizon, --seed), no bag needed")
    r.add_argument("--joints", nargs="+", help="JointState: one joint per position coordinate of the task, in its "
                   "order (cart-pole: cart pole), each optionally joint[:coordinate][:offset=V][:sign=-1][:scale=V] "
                   "(the coordinate is sign x scale x (reading - offset); space- or comma-separated), e.g. "
                   "cart:x,pole:theta:offset=pi:sign=-1 for a hinge that reads 0 hanging, counted the other way")
    r.add_argument("--state-map", nargs="+", help="instead of --joints: <joint>.position / <joint>.velocity per "
                   "state coordinate (Imu: roll pitch yaw roll_rate pitch_rate yaw_rate p q r)")
    r.add_argument("--effort-joints", nargs="+", help="JointState: the actions are these joints' effort (what the "
                   "robot reports it applied), exact whatever the topics' timing; then --target-command-topic is "
                   "optional")
    r.add_argument("--target-dt", type=float, help="resample onto this step (default: the target task's dt); the "
                   "robot's task, its fit and the policy file then use this dt")
    r.add_argument("--command-delay", type=int, help="state periods between a command in the bag and the step it "
                   "acted on (default: estimated in -3..3, with a warning when the estimate is flat or at an edge)")
    r.add_argument("--horizon", type=int, help="steps per trace (default: the config's target_trace_horizon, or 25)")
    r.add_argument("--start-time", type=float, default=0.0, help="excitation segment: robot seconds from the "
                   "first state (default 0)")
    r.add_argument("--end-time", type=float, help="excitation segment end (default: the end of the bag)")
    r.add_argument("--seed", type=int, default=0, help="seed of the source traces (default 0)")
    r.add_argument("--policy-out", help="also write the transferred policy a_T = C π*_S(χ_S⁺ s_T) here (JSON, "
                   "what `ros2 run maxdt_ros controller -p policy_file:=...` runs)")
    s.set_defaults(func=run)
