"""Transfer to a foreign robot from its bag: the source side, the robot's traces, the aligner, the files.

One function, :func:`transfer_to_robot`, behind ``maxdt align --target-state-topic ...`` and the
alignment node's robot-bag parameters (``target_state_topic``, ...), so both give the same mapping
and policy from the same bag. No rclpy here.

The source side is a scenario's π*_S (trained once and cached, :func:`maxdt_ros.experiments.suite.
source_policy`) with ``n_source`` of its traces sampled from the seed's ``source_traces`` stream,
as the suite samples them; or a bag of the package's own (its ``source_optimal`` traces and policy).
The target side is the robot's bag, read by :func:`maxdt_ros.bags.foreign.robot_traces` on the
target task's time step. The result: the mapping file (``InterStateMapping.save``) and the
transferred policy file (:mod:`maxdt_ros.core.policy_file`) that the controller node runs.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["transfer_to_robot", "source_side"]


def source_side(*, scenario=None, source_bag: str | None = None, source_role: str | None = "source_optimal",
                n_source: int | None = None, seed: int = 0, cfg=None, log=print):
    """``(source Traces, source system, π*_S, description)`` from a scenario or a bag."""
    from ..core.align import Traces
    from ..core.env import InProcessEnv
    from ..core.transfer import rng_streams, sample_traces

    if source_bag:
        from ..bags import read_policy, read_traces
        from ..core.systems import make_system

        tr = read_traces(source_bag, source_role or None, max_traces=n_source)
        policy, system_name, role, _ = read_policy(source_bag, source_role or None)
        system = make_system(tr.system or system_name)
        return Traces(tr.states, tr.actions), system, policy, f"{source_bag} ({tr.n} {tr.role} traces)"
    if scenario is None:
        raise ValueError("the source side needs a scenario (--config) or a source bag (--source-bag)")
    from ..experiments.suite import load_scenario, source_policy

    sc = load_scenario(str(scenario)) if not hasattr(scenario, "source") else scenario
    system = sc.source.build()
    policy, info = source_policy(sc, log=log)
    cfg = cfg or sc.transfer
    n = int(n_source or cfg.n_source)
    ro = sample_traces(InProcessEnv(system), policy, n, rng_streams(seed)["source_traces"], cfg.source_trace_horizon)
    return (Traces(ro.states, ro.actions), system, policy,
            f"scenario {sc.name}'s π*_S ({info['method']}, {info['ratio_to_lqr']:.3f} x its LQR return; {n} traces)")


def transfer_to_robot(bag, *, state_topic: str, command_topic: str, target_system=None, scenario=None,
                      source_bag: str | None = None, source_role: str | None = "source_optimal", cfg=None,
                      joints=None, state_map=None, dt: float | None = None, horizon: int | None = None,
                      start_time: float = 0.0, end_time: float | None = None, n_source: int | None = None,
                      n_target: int | None = None, seed: int = 0, mapping_out=None, policy_out=None,
                      effort_joints=None, log=print) -> dict:
    """Phase I on a robot's bag and the transferred policy; writes ``mapping_out`` / ``policy_out``
    (each if given) and returns ``{"mapping", "policy", "traces", "summary"}``.

    ``target_system``: the robot's task (a System or a registered name); default the scenario's
    target task. ``cfg``: the TransferConfig (aligner, ...); default the scenario's.
    """
    from ..bags.foreign import robot_traces, transfer_from_robot
    from ..core.policy_file import save_policy
    from ..core.systems import make_system

    sc = None
    if scenario is not None:
        from ..experiments.suite import load_scenario

        sc = load_scenario(str(scenario)) if not hasattr(scenario, "source") else scenario
    if cfg is None:
        cfg = sc.transfer if sc is not None else None
    if cfg is None:
        from ..core.transfer import TransferConfig

        cfg = TransferConfig(aligner={"name": "dynamics"})
    if isinstance(target_system, str):
        target_system = make_system(target_system)
    if target_system is None:
        if sc is None:
            raise ValueError("the robot's task: give a target system or a scenario")
        target_system = sc.target.build()
    src, ssys, pi_s, src_desc = source_side(scenario=sc, source_bag=source_bag, source_role=source_role,
                                           n_source=n_source, seed=seed, cfg=cfg, log=log)
    h = int(horizon or cfg.target_trace_horizon or 25)
    traces = robot_traces(bag, state_topic, command_topic, target_system, joints=joints, state_map=state_map,
                          horizon=h, dt=dt, start_time=start_time, end_time=end_time, max_traces=n_target,
                          effort_joints=effort_joints)
    mapping, policy = transfer_from_robot(src, ssys, pi_s, traces, target_system, cfg)
    summary = {"source": src_desc, "source_system": ssys.name, "target_system": target_system.name,
               "bag": str(bag), "state_topic": state_topic, "command_topic": command_topic,
               "actions": f"effort of {', '.join(effort_joints)}" if effort_joints else f"commands on {command_topic}",
               "robot_seconds": traces.duration, "used_seconds": traces.used, "traces": traces.n, "horizon": h,
               "dt": traces.dt, "state_rate": traces.state_rate, "segments": traces.segments, "cuts": traces.cuts,
               "state_map": traces.state_map, "command_delay": traces.command_delay,
               "delay_residuals": traces.delay_residuals, "switches": list(traces.switches), "aligner": mapping.metadata.get("aligner"),
               "action_map": mapping.metadata.get("action_map"), "chi_s": mapping.chi_s.tolist(),
               "gain": policy.theta[:-1].T.tolist()}
    if mapping_out:
        Path(mapping_out).parent.mkdir(parents=True, exist_ok=True)
        mapping.save(mapping_out)
        summary["mapping"] = str(mapping_out)
    if policy_out:
        save_policy(policy_out, policy, system=target_system.name, state_names=target_system.state_names,
                    action_names=target_system.action_names, action_limit=target_system.action_limit,
                    dt=target_system.dt, metadata={k: summary[k] for k in ("source", "bag", "state_topic",
                                                                           "command_topic", "traces", "aligner",
                                                                           "action_map") if k in summary}
                    | {"mapping": str(mapping_out) if mapping_out else None, "transfer": "a_T = C pi*_S(chi_S+ s_T)"})
        summary["policy"] = str(policy_out)
    return {"mapping": mapping, "policy": policy, "traces": traces, "summary": summary}
