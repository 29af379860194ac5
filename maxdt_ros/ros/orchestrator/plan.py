"""The plan of a run: which nodes, in which namespaces, with which parameters (the params files)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .experiment import EXECUTABLE, NODE_KEYS, GraphExperiment

__all__ = ["PlannedNode", "plan_nodes", "write_params_file", "given_mapping_file"]


@dataclass
class PlannedNode:
    key: str  # NODE_KEYS entry, or <key>_w<i> for the i-th of K simulator workers, or "recorder"
    executable: str
    namespace: str
    node_name: str
    parameters: dict
    external: bool
    group: str = ""  # the NODE_KEYS entry it belongs to

    @property
    def fqn(self) -> str:
        return f"{self.namespace}/{self.node_name}"


def _task_parameters(task) -> dict:
    p: dict[str, Any] = {"system": task.system, "mode": "lockstep", "batch_size": 1}
    if task.params:
        p["params"] = {k: float(v) for k, v in task.params.items()}
    if task.dt is not None:
        p["dt"] = float(task.dt)
    if task.substeps is not None:
        p["substeps"] = int(task.substeps)
    if task.action_limit is not None:
        p["action_limit"] = [float(v) for v in task.action_limit]
    if task.start_spread is not None:
        p["start_spread"] = [float(v) for v in task.start_spread]
    if getattr(task, "observe", None):
        p["observe"] = json.dumps(task.observe)  # the simulator's parameter is a YAML/JSON string
    # bench conditions (core.systems.conditions): the simulator node's parameters of the same names
    for key in ("actuation_delay", "noise_seed"):
        if getattr(task, key, None) is not None:
            p[key] = int(getattr(task, key))
    if getattr(task, "actuator_lag", None) is not None:
        p["actuator_lag"] = float(task.actuator_lag)
    for key in ("sensor_noise", "disturbance", "process_noise"):
        v = getattr(task, key, None)
        if v is not None:
            p[key] = [float(x) for x in (v if isinstance(v, (list, tuple)) else [v])]
    return p


def _previous_bags(run_dir: Path, record_dir: Path) -> list[str]:
    """The run's earlier bags that open, in order: a resumed run's recorder does not write again
    what they hold."""
    from ...bags import run_bags

    return [str(b) for b in run_bags(run_dir) if b != Path(record_dir) and (b / "metadata.yaml").is_file()]


def given_mapping_file(exp: GraphExperiment, sc, run_dir: Path, mapping: str | None = None) -> str:
    """The InterStateMapping file the alignment node publishes for ``exp.mapping`` (or ``mapping``;
    written into the run folder for "oracle" and "control", which the in-process suite's rows of
    those names use)."""
    mapping = exp.mapping if mapping is None else mapping
    if mapping not in ("oracle", "control"):
        return str(Path(mapping).resolve())
    from ...core.transfer import null_mapping
    from ...experiments.suite import oracle_mapping

    ssys, tsys = sc.source.build(), sc.target.build()
    m = oracle_mapping(sc, ssys, tsys) if mapping == "oracle" else null_mapping(ssys.state_dim, tsys.state_dim)
    path = Path(run_dir) / f"mapping-{mapping}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    m.save(path)
    return str(path)


def plan_nodes(exp: GraphExperiment, sc, run_dir: Path, *, resume: bool = False,
               record_dir: Path | None = None, hold: bool = False) -> list[PlannedNode]:
    """The nodes of the run with their parameters (what goes into the params files). ``hold``:
    every learner lingers after its work (``maxdt run --hold``), so the graph stays up."""
    from ..rows import resolve_row

    ns = {k: exp.nodes[k].namespace for k in NODE_KEYS}
    sims = {k: exp.worker_namespaces(k) for k in ("source_sim", "target_sim", "baseline_sim", "control_sim")}
    cfg = resolve_row(sc, exp.row).cfg  # the target learner's row: its aligner is the alignment node's
    t = exp.timeouts
    scenario_file = str(run_dir / "scenario.yaml")
    learner_common = {"scenario": scenario_file, "quick": False, "seed": exp.seed, "evaluate": exp.evaluate,
                      "step_timeout": t.step, "connect_timeout": t.startup, "mapping_timeout": t.mapping,
                      "source_simulator": sims["source_sim"][0], "mapping_topic": f"{ns['alignment']}/chi_s",
                      "source_policy_topic": f"{ns['source_learner']}/policy", "progress_subscribers": 1,
                      "max_retries": exp.restarts, "resume": bool(resume),
                      "rollouts_subscribers": 1 if record_dir is not None else 0}

    def learner(role: str, sim: str, **extra) -> dict:
        return {**learner_common, "role": role, "simulator": sims[sim][0], "simulators": sims[sim],
                "results_file": str(run_dir / "learners" / f"{role}.json"),
                "checkpoint_file": str(run_dir / "checkpoints" / f"{role}.json"), **extra}

    params = {
        "source_sim": _task_parameters(sc.source),
        "target_sim": _task_parameters(sc.target),
        "baseline_sim": _task_parameters(sc.target),
        "control_sim": _task_parameters(sc.target),
        "alignment": {
            "source_topic": f"{ns['source_learner']}/trajectories",
            "target_topic": f"{ns['target_learner']}/trajectories",
            "output_topic": f"{ns['alignment']}/chi_s",
            "n_source": cfg.n_source, "n_target": cfg.n_target, "k": cfg.k, "mu": float(cfg.mu),
            "d": cfg.d or 0, "graph": cfg.graph, "top_q": cfg.top_q or 0, "scale": float(cfg.scale),
            "constraint": cfg.constraint, "center": bool(cfg.center), "stride": cfg.stride,
            "source_system": sc.source.system, "target_system": sc.target.system,
            # the scenario's aligner (transfer.aligner), or a given mapping (the experiment's `mapping`)
            "aligner": cfg.aligner["name"],
            "aligner_params": json.dumps({k: v for k, v in cfg.aligner.items() if k != "name"}),
            **({"mapping_file": given_mapping_file(exp, sc, run_dir)} if exp.mapping else {}),
            # offline Phase I: the scenario's recorded traces instead of the learners' live ones
            **({"source_bag": str(sc.source_bag)} if sc.source_bag else {}),
            **({"target_bag": str(sc.target_bag)} if sc.target_bag else {}),
        },
        "source_learner": learner("source", "source_sim", linger=True),
        "target_learner": learner("target", "target_sim", linger=hold, source_simulators=sims["source_sim"],
                                  row=exp.row, alignment_traces=not exp.mapping),
        "baseline_learner": learner("baseline", "baseline_sim", linger=hold, baseline_init=exp.baseline_init),
    }
    if exp.control:  # the control row: χ_S = 0 given, its reflection the goal (no source rollouts)
        params["control_learner"] = {
            **learner("target", "control_sim", linger=hold, row="control", alignment_traces=False,
                      mapping_file=given_mapping_file(exp, sc, run_dir, "control")),
            "results_file": str(run_dir / "learners" / "control.json"),
            "checkpoint_file": str(run_dir / "checkpoints" / "control.json")}
    out = []
    for key in exp.active:
        exe = EXECUTABLE[key]
        p = {**params[key], **exp.nodes[key].parameters}
        if key in sims and len(sims[key]) > 1:
            for i, wns in enumerate(sims[key]):
                out.append(PlannedNode(f"{key}_w{i}", exe, wns, exe, dict(p), exp.nodes[key].external, key))
        else:
            out.append(PlannedNode(key, exe, ns[key], exe, p, exp.nodes[key].external, key))
    if record_dir is not None:
        out.append(PlannedNode("recorder", "recorder", "/recorder", "recorder",
                               {"output": str(record_dir), "exclude": list(exp.record_exclude) or [""],
                                "flush_period": 2.0, "drain_wait_publishers": 3.0, "skip_copies": True,
                                "previous_bags": _previous_bags(run_dir, record_dir) or [""]}, False, "recorder"))
    return out


def write_params_file(path: Path, node: PlannedNode) -> None:
    import yaml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node.fqn: {"ros__parameters": node.parameters}}, sort_keys=False))
