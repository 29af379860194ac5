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

__all__ = ["transfer_to_robot", "transfer_to_gym", "source_side", "with_dt"]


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
    return (Traces(ro.states, ro.actions, dt=system.dt), system, policy,
            f"scenario {sc.name}'s π*_S ({info['method']}, {info['ratio_to_lqr']:.3f} x its LQR return; {n} traces)")


def with_dt(system, dt: float):
    """A copy of the task ``system`` with control step ``dt`` (everything else the same)."""
    import copy

    out = copy.copy(system)
    out.dt = float(dt)
    return out


def transfer_to_robot(bag, *, state_topic: str, command_topic: str, target_system=None, scenario=None,
                      source_bag: str | None = None, source_role: str | None = "source_optimal", cfg=None,
                      joints=None, state_map=None, dt: float | None = None, horizon: int | None = None,
                      start_time: float = 0.0, end_time: float | None = None, n_source: int | None = None,
                      n_target: int | None = None, seed: int = 0, mapping_out=None, policy_out=None,
                      effort_joints=None, command_delay: int | None = None, log=print) -> dict:
    """Phase I on a robot's bag and the transferred policy; writes ``mapping_out`` / ``policy_out``
    (each if given) and returns ``{"mapping", "policy", "traces", "summary"}``.

    ``target_system``: the robot's task (a System, a registered name or a task file's path,
    :mod:`maxdt_ros.core.systems.task_file`); default the scenario's target task. ``cfg``: the TransferConfig (aligner, ...); default the scenario's.
    """
    from ..bags.foreign import robot_traces, transfer_from_robot
    from ..core.systems.task_file import resolve_task

    sc = None
    if scenario is not None:
        from ..experiments.suite import load_scenario

        sc = load_scenario(str(scenario)) if not hasattr(scenario, "source") else scenario
    if cfg is None:
        cfg = sc.transfer if sc is not None else None
    if cfg is None:
        from ..core.transfer import TransferConfig

        cfg = TransferConfig()
    if isinstance(target_system, (str, Path)):
        target_system = resolve_task(target_system)
    if target_system is None:
        if sc is None:
            raise ValueError("the robot's task: give a target system or a scenario")
        target_system = sc.target.build()
    src, ssys, pi_s, src_desc = source_side(scenario=sc, source_bag=source_bag, source_role=source_role,
                                           n_source=n_source, seed=seed, cfg=cfg, log=log)
    h = int(horizon or cfg.target_trace_horizon or 25)
    traces = robot_traces(bag, state_topic, command_topic, target_system, joints=joints, state_map=state_map,
                          horizon=h, dt=dt, start_time=start_time, end_time=end_time, max_traces=n_target,
                          effort_joints=effort_joints, command_delay=command_delay)
    notes = []
    if abs(traces.dt - float(target_system.dt)) > 1e-9 * traces.dt:
        # one dt from the data to the fit to the policy: the robot's task at the step its traces are on
        notes.append(f"the robot's task runs at the traces' step dt = {traces.dt:g} s (--target-dt; the task's "
                     f"own is {float(target_system.dt):g} s): the fit, the mapping and the policy file use it")
        target_system = with_dt(target_system, traces.dt)
    mapping, policy = transfer_from_robot(src, ssys, pi_s, traces, target_system, cfg)
    mapping.metadata["warnings"] = list(traces.warnings) + [w for w in mapping.metadata.get("warnings", [])
                                                            if w not in traces.warnings]
    summary = {"source": src_desc, "source_system": ssys.name, "target_system": target_system.name,
               "bag": str(bag), "state_topic": state_topic, "command_topic": command_topic,
               "actions": f"effort of {', '.join(effort_joints)}" if effort_joints else f"commands on {command_topic}",
               "robot_seconds": traces.duration, "used_seconds": traces.used, "traces": traces.n,
               "short_traces": 0 if traces.lengths is None else int((traces.lengths < h).sum()),
               "steps": traces.steps, "horizon": h,
               "dt": traces.dt, "state_rate": traces.state_rate, "segments": traces.segments, "cuts": traces.cuts,
               "state_map": traces.state_map, "command_delay": traces.command_delay,
               "delay_residuals": traces.delay_residuals, "switches": list(traces.switches), "aligner": mapping.metadata.get("aligner"),
               "action_map": mapping.metadata.get("action_map"), "chi_s": mapping.chi_s.tolist(),
               "gain": policy.theta[:-1].T.tolist(), "notes": notes,
               "warnings": list(mapping.metadata.get("warnings", []))}
    write_outputs(summary, mapping, policy, target_system, mapping_out, policy_out,
                  {k: summary[k] for k in ("source", "bag", "state_topic", "command_topic", "traces", "aligner",
                                           "action_map") if k in summary})
    return {"mapping": mapping, "policy": policy, "traces": traces, "summary": summary}


def write_outputs(summary: dict, mapping, policy, system, mapping_out, policy_out, metadata: dict) -> None:
    """The mapping file and the policy file (each if its path is given), their paths in ``summary``;
    the policy file carries ``metadata``, the mapping's path and the transfer's formula."""
    from ..core.policy_file import save_policy

    if mapping_out:
        Path(mapping_out).parent.mkdir(parents=True, exist_ok=True)
        mapping.save(mapping_out)
        summary["mapping"] = str(mapping_out)
    if policy_out:
        save_policy(policy_out, policy, system=system.name, state_names=system.state_names,
                    action_names=system.action_names, action_limit=system.action_limit, dt=system.dt,
                    metadata={**metadata, "mapping": str(mapping_out) if mapping_out else None,
                              "transfer": "a_T = C pi*_S(chi_S+ s_T)"})
        summary["policy"] = str(policy_out)


def transfer_to_gym(task, *, scenario=None, source_bag: str | None = None, source_role: str | None = "source_optimal",
                    cfg=None, n_source: int | None = None, n_target: int | None = None, horizon: int | None = None,
                    seed: int = 0, eval_starts: int = 20, mapping_out=None, policy_out=None, log=print) -> dict:
    """Phase I and the transferred policy with a gymnasium environment as the target, in-process.

    ``task``: a task file (path or mapping) whose ``gym`` field names the environment
    (:func:`maxdt_ros.core.gym_env.gym_env`; copies seeded from ``seed``). Its ``n_target`` traces
    of ``horizon`` steps (default: the config's ``n_target`` and ``target_trace_horizon``) are driven
    by θ = 0 with the config's σ (in the task's action units) from the ``target_traces`` stream; the
    aligner (default ``dynamics``) maps a scenario's π*_S (or a source bag's) to it, the mapped policy
    is ``transfer.start_policy("mapped")``, and both it and θ = 0 are evaluated on the environment from
    ``eval_starts`` starts of the ``start_states`` stream. Returns ``{"mapping", "policy", "summary"}``.
    """
    from ..core.align import Traces
    from ..core.gym_env import gym_env
    from ..core.pg import evaluate
    from ..core.policy import LinearGaussianPolicy
    from ..core.transfer import TransferConfig, learn_mapping, rng_streams, sample_traces, start_policy, trace_sigma

    sc = None
    if scenario is not None:
        from ..experiments.suite import load_scenario

        sc = load_scenario(str(scenario)) if not hasattr(scenario, "source") else scenario
    cfg = cfg or (sc.transfer if sc is not None else TransferConfig())
    env = gym_env(task, seed=seed)
    tsys = env.system
    try:
        src, ssys, pi_s, src_desc = source_side(scenario=sc, source_bag=source_bag, source_role=source_role,
                                               n_source=n_source, seed=seed, cfg=cfg, log=log)
        streams = rng_streams(seed)
        n, h = int(n_target or cfg.n_target), int(horizon or cfg.target_trace_horizon or 25)
        zero = LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma), "state_bias")
        ro = sample_traces(env, zero, n, streams["target_traces"], h)
        mapping = learn_mapping(src, Traces(ro.states, ro.actions, dt=tsys.dt), cfg, ssys, tsys, source_policy=pi_s)
        policy = start_policy("mapped", cfg, tsys, zero, source_policy=pi_s, mapping=mapping, source_system=ssys)
        starts = tsys.sample_start(streams["start_states"], int(eval_starts))
        j, j0 = evaluate(env, policy, starts), evaluate(env, zero, starts)
    finally:
        env.close()
    mapping.metadata.update({"target_gym": env.label, "target_traces": n})
    summary = {"source": src_desc, "source_system": ssys.name, "target_system": tsys.name, "gym": env.label,
               "traces": n, "horizon": h, "dt": tsys.dt, "seed": int(seed), "aligner": mapping.metadata.get("aligner"),
               "chi_s": mapping.chi_s.tolist(), "gain": policy.theta[:-1].T.tolist(), "return": j,
               "return_zero_policy": j0, "eval_starts": int(eval_starts),
               "warnings": list(mapping.metadata.get("warnings", []))}
    write_outputs(summary, mapping, policy, tsys, mapping_out, policy_out,
                  {"source": src_desc, "gym": env.label, "traces": n, "aligner": summary["aligner"]})
    return {"mapping": mapping, "policy": policy, "summary": summary}
