"""The orchestrator: start a graph experiment's nodes, follow it, collect results, stop everything.

``maxdt run CONFIG [--out DIR] [--seed S] [--record]`` (also ``ros2 run maxdt_ros orchestrator
CONFIG``) and ``maxdt run --resume RUN_DIR`` read one graph experiment file
(``config/graph/<name>.yaml`` or a path), and:

1. makes ``<out>/<UTC time>-<name>/`` with the config used (``config.yaml``), the resolved scenario
   (``scenario.yaml``), one ROS 2 parameter file per node (``params/<node>.yaml``) and the node
   logs (``logs/<node>.log``);
2. takes its own ROS_DOMAIN_ID (one no other run holds and no DDS participant on this host is on)
   unless ROS_DOMAIN_ID is exported (then that one, as ROS tools do; it warns if DDS participants
   are already on it), says which and why, and uses localhost-only discovery (unless the
   experiment names ``hosts``: then ``ROS_STATIC_PEERS`` and SUBNET discovery);
3. starts each local node as its own process (``python -m maxdt_ros.ros.nodes.<exe> --ros-args
   --params-file F -r __ns:=NS``) in its own process group (a simulator with ``workers: K`` as K
   processes in ``NS/w0`` .. ``NS/w<K-1>``), prints the command line of each ``external`` node (to
   run on its host), and waits for every node to appear in the graph, naming any that does not;
4. prints each learner's progress per iteration; a node killed by a signal (SIGKILL, a crash) is
   restarted, up to ``restarts`` times per node, logged (a learner comes back with ``resume``
   from its checkpoint; a learner driving a restarted simulator repeats the lost rollout); a node
   that exits with an error fails the run, naming it and quoting its log;
5. writes ``results.json`` (every learner's history, the summary, the nodes' exit codes),
   ``curves.csv`` and ``curves.png``;
6. stops everything SIGINT -> SIGTERM -> SIGKILL (by process group, on timers: within
   ``stop_sigint + stop_sigterm`` = 4 s by default), also when itself interrupted (SIGINT/SIGTERM:
   partial results are written and marked ``"partial": true``, a recorder closes its bag).

Learners checkpoint every iteration into ``checkpoints/<role>.json``; ``--resume RUN_DIR`` starts
the graph again in RUN_DIR (same config, scenario and seed; a new ROS domain) and the learners
continue from their checkpoints, ending with the numbers of an uninterrupted run. ``--record``
(or ``record: true``) adds a recorder node writing ``bag/`` (``bag.resume<N>/`` on a resume).

Exit codes: 0 success, 1 a node failed or timed out, 2 a bad config, 130 interrupted.

The nodes (namespaces by default): simulators ``/source_sim``, ``/target_sim``, ``/baseline_sim``;
learners ``/source``, ``/target``, ``/baseline``; the alignment node ``/alignment`` (χ_S on
``/alignment/chi_s``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NodeSpec", "Timeouts", "GraphExperiment", "load_graph_experiment", "graph_experiment_path",
           "plan_nodes", "run_experiment", "load_resume", "main", "NODE_KEYS"]

NODE_KEYS = ("source_sim", "target_sim", "baseline_sim", "alignment", "source_learner", "target_learner",
             "baseline_learner")
DEFAULT_NS = {"source_sim": "/source_sim", "target_sim": "/target_sim", "baseline_sim": "/baseline_sim",
              "alignment": "/alignment", "source_learner": "/source", "target_learner": "/target",
              "baseline_learner": "/baseline"}
EXECUTABLE = {"source_sim": "simulator", "target_sim": "simulator", "baseline_sim": "simulator",
              "alignment": "alignment", "source_learner": "learner", "target_learner": "learner",
              "baseline_learner": "learner"}
EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


@dataclass
class NodeSpec:
    """Placement and extra parameters of one node of the graph."""

    namespace: str = ""
    external: bool = False  # started elsewhere (another host, a real robot): only waited for
    parameters: dict[str, Any] = field(default_factory=dict)  # extra ROS parameters (override the plan's)
    workers: int = 1  # simulators only: K parallel simulator processes (namespaces NS/w0 .. NS/w<K-1>)
    enclave: str = ""  # SROS2: the node's security enclave (``--ros-args --enclave``); empty: the default "/"


@dataclass
class Timeouts:
    startup: float = 60.0  # every node in the graph
    step: float = 10.0  # a simulator's answer to one command or reset
    mapping: float = 0.0  # the target learner's wait for χ_S and π*_S (0: bounded by `run` only)
    run: float = 900.0  # the whole run
    stop_sigint: float = 3.0  # grace after SIGINT before SIGTERM
    stop_sigterm: float = 1.0  # grace after SIGTERM before SIGKILL


@dataclass
class GraphExperiment:
    """A graph experiment file: a scenario (config/experiments/) run as a graph of nodes."""

    name: str
    scenario: str
    description: str = ""
    quick: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    baseline: bool = True
    baseline_init: str = "random"
    evaluate: bool = True
    nodes: dict[str, NodeSpec] = field(default_factory=dict)
    hosts: list[str] = field(default_factory=list)
    discovery_range: str = ""
    timeouts: Timeouts = field(default_factory=Timeouts)
    restarts: int = 3  # per node: restarts of a node killed by a signal before the run fails
    record: bool = False  # a recorder node writes the run's topics into <run>/bag (also: --record)
    record_exclude: list[str] = field(default_factory=lambda: [".*/state", ".*/command"])  # lock-step traffic
    #: "" aligns with the scenario's aligner; "oracle" / "control" publish the scenario's reference
    #: mapping / χ_S = 0 instead; any other value is an InterStateMapping file (.npz) to publish
    mapping: str = ""

    def __post_init__(self) -> None:
        from .core.config import ConfigError

        unknown = [k for k in self.nodes if k not in NODE_KEYS]
        if unknown:
            raise ConfigError(f"nodes.{unknown[0]}: unknown node; expected one of {', '.join(NODE_KEYS)}")
        for key in NODE_KEYS:
            self.nodes.setdefault(key, NodeSpec())
            if not self.nodes[key].namespace:
                self.nodes[key].namespace = DEFAULT_NS[key]
            ns = self.nodes[key].namespace
            if not ns.startswith("/") or ns.endswith("/") or " " in ns:
                raise ConfigError(f"nodes.{key}.namespace: expected an absolute namespace like /ns, got {ns!r}")
            enc = self.nodes[key].enclave
            if enc and (not enc.startswith("/") or " " in enc):
                raise ConfigError(f"nodes.{key}.enclave: expected an absolute enclave path like /maxdt/{key}, got "
                                  f"{enc!r}")
        if self.baseline_init not in ("random", "zero"):
            raise ConfigError(f"baseline_init: expected 'random' or 'zero', got {self.baseline_init!r}")
        if self.discovery_range not in ("", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF"):
            raise ConfigError(f"discovery_range: expected LOCALHOST, SUBNET, SYSTEM_DEFAULT or OFF, got "
                              f"{self.discovery_range!r}")
        if self.seed < 0:
            raise ConfigError(f"seed: must be >= 0, got {self.seed}")
        if self.restarts < 0:
            raise ConfigError(f"restarts: must be >= 0, got {self.restarts}")
        for key in NODE_KEYS:
            w = self.nodes[key].workers
            if w < 1 or (w > 1 and EXECUTABLE[key] != "simulator"):
                raise ConfigError(f"nodes.{key}.workers: {'only simulators have workers' if w > 1 else 'must be >= 1'}"
                                  f", got {w}")
        for h in self.hosts:
            if not h.strip() or any(c in h for c in " ;,"):
                raise ConfigError(f"hosts: expected a list of host names or IP addresses, got {h!r}")
        for f in dataclasses.fields(Timeouts):
            v = getattr(self.timeouts, f.name)
            if not (np.isfinite(v) and v >= 0) or (f.name in ("startup", "step", "run") and v <= 0):
                raise ConfigError(f"timeouts.{f.name}: must be a positive number, got {v!r}")

    @property
    def active(self) -> list[str]:
        return [k for k in NODE_KEYS if self.baseline or not k.startswith("baseline")]

    def worker_namespaces(self, key: str) -> list[str]:
        ns, k = self.nodes[key].namespace, self.nodes[key].workers
        return [ns] if k == 1 else [f"{ns}/w{i}" for i in range(k)]


# ------------------------------------------------------------------------------------ loading


def _config_dirs() -> list[Path]:
    from .experiments.suite import config_dirs

    return config_dirs("graph")


def graph_experiment_path(name_or_path: str) -> Path:
    from .core.config import ConfigError

    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if p.exists():
            return p
        raise ConfigError(f"{p}: no such graph experiment file")
    for d in _config_dirs():
        cand = d / f"{name_or_path}.yaml"
        if cand.exists():
            return cand
    known = sorted({x.stem for d in _config_dirs() if d.is_dir() for x in d.glob("*.yaml")})
    raise ConfigError(f"unknown graph experiment {name_or_path!r}; known: {', '.join(known) or 'none'} "
                      f"(in {', '.join(str(d) for d in _config_dirs())})")


def load_graph_experiment(name_or_path: str, seed: int | None = None):
    """(GraphExperiment, Scenario, path): the experiment file validated, its scenario resolved."""
    from .core.config import ConfigError, from_dict, load_yaml
    from .experiments.suite import load_scenario

    path = graph_experiment_path(name_or_path)
    data = load_yaml(path)
    try:
        exp = from_dict(GraphExperiment, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if seed is not None:
        exp.seed = int(seed)
    sc = load_scenario(exp.scenario, quick=exp.quick, overrides=exp.overrides or None)
    # the nodes run in the run folder: a scenario's bags are named from where the run was started
    bags = {k: str(Path(getattr(sc, k)).expanduser().resolve()) for k in ("source_bag", "target_bag")
            if getattr(sc, k)}
    if bags:
        sc = dataclasses.replace(sc, **bags)
    return exp, sc, path


def _plain(obj):
    """Dataclasses / tuples / numpy scalars to YAML-safe plain data."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def scenario_dict(sc) -> dict:
    d = _plain(sc)
    d["quick"] = {}
    return d


# ------------------------------------------------------------------------------------ plan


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
    return p


def _previous_bags(run_dir: Path, record_dir: Path) -> list[str]:
    """The run's earlier bags that open, in order: a resumed run's recorder does not write again
    what they hold."""
    from .bags import run_bags

    return [str(b) for b in run_bags(run_dir) if b != Path(record_dir) and (b / "metadata.yaml").is_file()]


def given_mapping_file(exp: GraphExperiment, sc, run_dir: Path) -> str:
    """The InterStateMapping file the alignment node publishes for ``exp.mapping`` (written into the
    run folder for "oracle" and "control", which the in-process suite's rows of those names use)."""
    if exp.mapping not in ("oracle", "control"):
        return str(Path(exp.mapping).resolve())
    from .core.transfer import null_mapping
    from .experiments.suite import oracle_mapping

    ssys, tsys = sc.source.build(), sc.target.build()
    m = oracle_mapping(sc, ssys, tsys) if exp.mapping == "oracle" else null_mapping(ssys.state_dim, tsys.state_dim)
    path = Path(run_dir) / f"mapping-{exp.mapping}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    m.save(path)
    return str(path)


def plan_nodes(exp: GraphExperiment, sc, run_dir: Path, *, resume: bool = False,
               record_dir: Path | None = None, hold: bool = False) -> list[PlannedNode]:
    """The nodes of the run with their parameters (what goes into the params files). ``hold``:
    every learner lingers after its work (``maxdt run --hold``), so the graph stays up."""
    ns = {k: exp.nodes[k].namespace for k in NODE_KEYS}
    sims = {k: exp.worker_namespaces(k) for k in ("source_sim", "target_sim", "baseline_sim")}
    cfg = sc.transfer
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
        "target_learner": learner("target", "target_sim", linger=hold, source_simulators=sims["source_sim"]),
        "baseline_learner": learner("baseline", "baseline_sim", linger=hold, baseline_init=exp.baseline_init),
    }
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


# ------------------------------------------------------------------------------------ run


class _Stop(Exception):
    """SIGTERM to the orchestrator (handled like SIGINT)."""


def _on_sigterm(signum, frame):  # pragma: no cover - signal handler
    raise _Stop()


def _on_sigint(signum, frame):  # pragma: no cover - signal handler
    raise KeyboardInterrupt()


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join("    " + s for s in text.rstrip().splitlines()[-lines:])


def _failure_reason(log: str) -> str:
    for line in reversed(log.strip().splitlines()):
        if ": error:" in line or "Error" in line or "error" in line.lower():
            return line.strip()
    return log.strip().splitlines()[-1].strip() if log.strip() else "(no output)"


class Run:
    """One orchestrated run (see the module docstring). ``resume_dir``: continue that run."""

    def __init__(self, exp: GraphExperiment, sc, source_path: Path, out: Path, log=print, *,
                 resume_dir: Path | None = None, record: bool = False, hold: bool = False) -> None:
        from .experiments.rundir import run_dir

        self.exp, self.sc, self.log = exp, sc, log
        if record:
            exp.record = True  # kept in config.yaml, so a resumed run records too
        self.resuming = resume_dir is not None
        self.dir = Path(resume_dir).resolve() if self.resuming else run_dir(out, exp.name).resolve()
        self.t0 = time.monotonic()
        self.procs: dict = {}
        self.status = "running"
        self.failure: str | None = None
        self.progress: dict[str, list[dict]] = {"source": [], "target": [], "baseline": []}
        self.done_roles: set[str] = set()
        self.claim = None
        self.restarts: list[dict] = []
        self.restart_counts: dict[str, int] = {}
        self.graph_nodes: set[str] = set()
        self.previous: dict = {}
        import yaml

        if self.resuming:
            try:
                self.previous = json.loads((self.dir / "results.json").read_text())
            except (OSError, ValueError):
                self.previous = {}
            # the progress so far, from the log that survives a killed orchestrator
            try:
                lines = (self.dir / "progress.jsonl").read_text().splitlines()
            except OSError:
                lines = []
            for line in lines:
                try:
                    d = json.loads(line)
                except ValueError:  # a line cut short by a kill
                    continue
                role = d.pop("learner", d.get("role"))
                if d.get("phase") != "done" and role in self.progress and not any(
                        x["phase"] == d["phase"] and x["iteration"] == d["iteration"] for x in self.progress[role]):
                    self.progress[role].append(d)
        # one entry per resume, kept even if this orchestrator dies (results.json is written at the start)
        self.resumes = list(self.previous.get("resumes", []))
        if self.resuming:
            self.resumes.append({"previous_status": self.previous.get("status", "unknown (no results.json)"),
                                 "previous_wall_time": self.previous.get("wall_time")})
        else:
            (self.dir / "config.yaml").write_text(
                f"# graph experiment {source_path}\n" + yaml.safe_dump(_plain(exp), sort_keys=False))
            (self.dir / "scenario.yaml").write_text(
                f"# scenario {exp.scenario}{' (quick)' if exp.quick else ''} with the experiment's overrides\n"
                + yaml.safe_dump(scenario_dict(sc), sort_keys=False))
        self.record_dir = None
        if exp.record:
            self.record_dir = self.dir / "bag"
            i = 1
            while self.record_dir.exists():
                self.record_dir = self.dir / f"bag.resume{i}"
                i += 1
        self.hold = hold
        self.plan = plan_nodes(exp, sc, self.dir, resume=self.resuming, record_dir=self.record_dir, hold=hold)
        self.nodes_by_key = {n.key: n for n in self.plan}
        for node in self.plan:
            write_params_file(self.dir / "params" / f"{node.key}.yaml", node)
        for sub in ("logs", "learners", "checkpoints"):
            (self.dir / sub).mkdir(exist_ok=True)

    # -------------------------------------------------------------- environment

    def _environment(self) -> dict:
        from .ros.process import choose_domain, node_env

        domain, self.domain_reason, self.claim = choose_domain()
        self.domain_id = domain
        extra = {}
        discovery = self.exp.discovery_range or None
        if self.exp.hosts:
            extra["ROS_STATIC_PEERS"] = ";".join(self.exp.hosts)
            discovery = discovery or "SUBNET"
        if discovery is None and not os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
            discovery = "LOCALHOST"
        self.discovery = discovery or os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
        # the orchestrator's own participant (progress, graph) discovers the same way as its nodes
        # (rcl reads these when the context starts; execute() puts the old values back at the end)
        self._saved_env = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")}
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = self.discovery
        if "ROS_STATIC_PEERS" in extra:
            os.environ["ROS_STATIC_PEERS"] = extra["ROS_STATIC_PEERS"]
        return node_env(domain, discovery_range=discovery, extra=extra)

    def _command(self, node: PlannedNode, *, resume: bool = False) -> list[str]:
        from .ros.process import node_command

        spec = self.exp.nodes.get(node.group)
        enclave = spec.enclave if spec is not None else ""
        return node_command(node.executable, params_file=self.dir / "params" / f"{node.key}.yaml",
                            namespace=node.namespace, parameters={"resume": True} if resume else None,
                            ros_args=["--enclave", enclave] if enclave else ())

    def _start(self, node: PlannedNode, *, resume: bool = False):
        from .ros.process import NodeProcess

        proc = NodeProcess(node.key, self._command(node, resume=resume), env=self.env,
                           log_path=self.dir / "logs" / f"{node.key}.log", cwd=str(self.dir))
        self.procs[node.key] = proc
        return proc

    def _external_hint(self, node: PlannedNode) -> str:
        peers = self.env.get("ROS_STATIC_PEERS", "")
        env = f"ROS_DOMAIN_ID={self.domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE={self.discovery}" + (
            f" ROS_STATIC_PEERS='<this host>'" if peers else "")
        return (f"{env} ros2 run maxdt_ros {node.executable} --ros-args --params-file "
                f"{self.dir / 'params' / (node.key + '.yaml')} -r __ns:={node.namespace}")

    # -------------------------------------------------------------- main loop

    def execute(self) -> int:
        if self.resuming and self.previous.get("status") == "ok":
            self.log(f"{self.dir}: the run finished (status ok): nothing to resume")
            return EXIT_OK
        env = self._environment()
        self.env = env
        self._write_json("results.json", {  # replaced at the end; what is left if this process is killed
            "name": self.exp.name, "scenario": self.sc.name, "seed": self.exp.seed, "status": "running",
            "partial": True, "domain_id": self.domain_id, "resumes": self.resumes, "progress": self.progress})
        self.log(f"{'resume' if self.resuming else 'run'} {self.exp.name}: scenario {self.sc.name}"
                 f"{' (quick)' if self.exp.quick else ''}, seed {self.exp.seed}, ROS_DOMAIN_ID {self.domain_id} "
                 f"({self.domain_reason}), "
                 f"discovery {self.discovery}" + (f", static peers {env['ROS_STATIC_PEERS']}" if self.exp.hosts else "")
                 + f"; writing {self.dir}")
        prev_term = signal.signal(signal.SIGTERM, _on_sigterm)
        # installed explicitly: a process started by a non-interactive shell's `&` inherits SIGINT as
        # SIG_IGN, and Python then never raises KeyboardInterrupt (the run would ignore every Ctrl-C)
        prev_int = signal.signal(signal.SIGINT, _on_sigint)
        ctx = None
        rc = EXIT_FAILED
        try:
            import rclpy
            from rclpy.signals import SignalHandlerOptions

            # the orchestrator's own node first, so its progress subscriptions exist when the nodes start
            ctx = rclpy.Context()
            rclpy.init(context=ctx, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
            self._open(ctx)
            for node in self.plan:
                if node.external:
                    self.log(f"  {node.key}: external, waiting for {node.fqn}; on its host run:\n"
                             f"    {self._external_hint(node)}")
                    continue
                proc = self._start(node)
                self.log(f"  {node.key}: started {node.fqn} (pid {proc.pid})")
            self._follow()
            self.status = "ok"
            rc = EXIT_OK
            if self.hold:
                self._hold()
        except (KeyboardInterrupt, _Stop) as exc:
            self.status = "interrupted"
            self.failure = "interrupted" + (" (SIGTERM)" if isinstance(exc, _Stop) else " (SIGINT)")
            self.log("interrupted: stopping the nodes")
            rc = EXIT_INTERRUPTED
        except _NodeFailed as exc:
            self.status = "failed"
            self.failure = str(exc)
            self.log(f"FAILED: {exc}")
            rc = EXIT_FAILED
        finally:
            # a second Ctrl-C (or a SIGTERM) must not cut the clean-up short; the children still get
            # SIGINT -> SIGTERM -> SIGKILL on their timers
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            try:
                t_stop = time.monotonic()
                self._stop_all()
                self.stop_time = time.monotonic() - t_stop
                self._close()
                if ctx is not None:
                    try:
                        rclpy.try_shutdown(context=ctx)
                    except Exception:  # noqa: BLE001
                        pass
                self._write_results()
            finally:
                if self.claim is not None:
                    self.claim.release()
                for k, v in getattr(self, "_saved_env", {}).items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
                signal.signal(signal.SIGTERM, prev_term)
                signal.signal(signal.SIGINT, prev_int)
        self.log(f"{self.status}: {self.dir} ({time.monotonic() - self.t0:.1f} s)")
        return rc

    def _check_children(self, finished_ok: set[str]) -> None:
        for key, p in list(self.procs.items()):
            rc = p.returncode
            if rc is None or key in finished_ok:
                continue
            node = self.nodes_by_key[key]
            expected_exit = node.group in ("target_learner", "baseline_learner") and rc == 0
            if expected_exit:
                finished_ok.add(key)
                continue
            log = p.log_text()
            what = f"exited with code {rc}" if rc >= 0 else f"was killed by signal {-rc}"
            if rc < 0 and self.restart_counts.get(key, 0) < self.exp.restarts:
                self._restart(node, p, what)
                continue
            more = f" (after {self.restart_counts[key]} restarts)" if self.restart_counts.get(key) else ""
            raise _NodeFailed(f"node {key} ({node.fqn}, pid {p.pid}) {what}{more}: {_failure_reason(log)}\n"
                              f"  last lines of {p.log_path}:\n{_tail(log)}")

    def _restart(self, node: PlannedNode, old, what: str) -> None:
        """A node killed by a signal comes back (a learner from its checkpoint)."""
        n = self.restart_counts.get(node.key, 0) + 1
        self.restart_counts[node.key] = n
        old.close_log()
        t = time.monotonic() - self.t0
        proc = self._start(node, resume=node.executable == "learner")
        self.restarts.append({"node": node.key, "fqn": node.fqn, "reason": what, "old_pid": old.pid,
                              "new_pid": proc.pid, "attempt": n, "at_s": round(t, 3)})
        self.log(f"  {node.key}: {node.fqn} (pid {old.pid}) {what}: restarting it ({n}/{self.exp.restarts}), "
                 f"pid {proc.pid}")

    _ROLES = {"source_learner": "source", "target_learner": "target", "baseline_learner": "baseline"}

    def _open(self, ctx) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from maxdt_interfaces.msg import LearningProgress

        from .ros import qos
        from .ros.convert import progress_to_dict

        self._node = rclpy.create_node("orchestrator", context=ctx, start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=ctx)
        self._executor.add_node(self._node)
        for n in self.plan:
            if n.key in self._ROLES:
                role = self._ROLES[n.key]
                self._node.create_subscription(LearningProgress, f"{n.namespace}/progress",
                                               lambda m, r=role: self._on_progress(r, progress_to_dict(m)),
                                               qos.PROGRESS)

    def _close(self) -> None:
        ex, node = getattr(self, "_executor", None), getattr(self, "_node", None)
        self._executor = self._node = None
        try:
            if ex is not None:
                ex.shutdown(timeout_sec=1.0)
            if node is not None:
                node.destroy_node()
        except Exception:  # noqa: BLE001 - context already gone
            pass

    def _look_at_graph(self) -> set[str]:
        names = {(ns.rstrip("/") + "/" + name) for name, ns in self._node.get_node_names_and_namespaces()}
        self.graph_nodes |= names
        return names

    def _follow(self) -> None:
        node, executor, roles = self._node, self._executor, self._ROLES
        finished: set[str] = set()
        # 1. every node in the graph
        deadline = time.monotonic() + self.exp.timeouts.startup
        wanted = {n.fqn: n.key for n in self.plan}
        seen: set[str] = set()
        while True:
            seen |= self._look_at_graph()
            self._check_children(finished)
            # a learner that already finished (exit 0) was up, even if this node never saw it
            missing = [f"{k} ({f})" for f, k in wanted.items() if f not in seen and k not in finished]
            if not missing:
                break
            if time.monotonic() > deadline:
                ext = [f"{self.nodes_by_key[k].key} ({f})" for f, k in wanted.items()
                       if f not in seen and self.nodes_by_key[k].external]
                raise _NodeFailed(f"nodes not in the graph after {self.exp.timeouts.startup:g} s: "
                                  f"{', '.join(missing)}" + (
                                      f" (external nodes must be started elsewhere, on ROS_DOMAIN_ID {self.domain_id} "
                                      f"with discovery that reaches this host; never seen: {', '.join(ext)})"
                                      if ext else ""))
            executor.spin_once(timeout_sec=0.1)
        self.log(f"all {len(wanted)} nodes up after {time.monotonic() - self.t0:.1f} s")
        # 2. until the target (and baseline) learners are done
        need = {roles[n.key] for n in self.plan if n.key in ("target_learner", "baseline_learner")}
        deadline = time.monotonic() + self.exp.timeouts.run
        next_look = time.monotonic() + 1.0
        while True:
            executor.spin_once(timeout_sec=0.2)
            self._check_children(finished)
            if time.monotonic() > next_look:
                self._look_at_graph()
                next_look = time.monotonic() + 1.0
            local_done = {roles[k] for k in finished}
            if need <= (self.done_roles | local_done) and all(
                    self.procs[k].returncode == 0 or (self.hold and k in self.done_keys())
                    for k in self.procs if k in ("target_learner", "baseline_learner")):
                break
            if time.monotonic() > deadline:
                raise _NodeFailed(f"the run did not finish within timeouts.run = {self.exp.timeouts.run:g} s "
                                  f"(waiting for {', '.join(sorted(need - self.done_roles - local_done))})")

    def done_keys(self) -> set[str]:
        """The learners' node keys whose ``done`` progress arrived."""
        return {k for k, r in self._ROLES.items() if r in self.done_roles}

    def _hold(self) -> None:
        """``--hold``: keep the finished graph up (the learners linger) for ``ros2 node/topic/param``
        until Ctrl-C or SIGTERM, watching that no node fails meanwhile."""
        self.log(f"holding the graph up for inspection: ROS_DOMAIN_ID={self.domain_id} "
                 f"ROS_AUTOMATIC_DISCOVERY_RANGE={self.discovery}; Ctrl-C to stop it (results are written then)")
        finished: set[str] = set()
        try:
            while True:
                self._executor.spin_once(timeout_sec=0.5)
                self._check_children(finished)
        except (KeyboardInterrupt, _Stop):
            self.log("stopping the held graph")

    def _on_progress(self, role: str, d: dict) -> None:
        # a repeated iteration (a resumed or restarted learner) is kept once: de-duplicated on (phase, iteration)
        if any(x["phase"] == d["phase"] and x["iteration"] == d["iteration"] for x in self.progress[role]):
            return
        self.progress[role].append(d)
        with open(self.dir / "progress.jsonl", "a") as f:  # survives this process being killed
            f.write(json.dumps({"learner": role, **d}) + "\n")
        if d["phase"] == "done":
            self.done_roles.add(role)
            self.log(f"  [{role:8s}] done" + (f": eval return {d['eval_return']:.5g}" if np.isfinite(d["eval_return"])
                                              else ""))
            return
        ev = f", eval {d['eval_return']:.5g}" if np.isfinite(d["eval_return"]) else ""
        self.log(f"  [{role:8s}] {d['phase']:13s} {d['iteration']:4d}/{d['total_iterations']:<4d} mean return "
                 f"{d['mean_return']:.5g}{ev}  ({d['wall_time']:.1f} s)")

    def _stop_all(self) -> None:
        """Every node SIGINT -> SIGTERM -> SIGKILL within ``stop_sigint + stop_sigterm`` (4 s by
        default); a recorder gets its SIGINT once the others are gone (or at the SIGTERM stage), so it
        records what they publish while stopping (a learner's last iteration)."""
        from .ros.process import stop_all

        if self.procs:
            last = [p for k, p in self.procs.items() if k == "recorder"]
            first = [p for k, p in self.procs.items() if k != "recorder"]
            self.exit_codes = stop_all(first, self.exp.timeouts.stop_sigint, self.exp.timeouts.stop_sigterm,
                                       then=last)
        else:
            self.exit_codes = {}

    # -------------------------------------------------------------- results

    def _write_json(self, name: str, data: dict) -> None:
        tmp = self.dir / f"{name}.tmp"
        tmp.write_text(json.dumps(data, indent=1, allow_nan=True))
        os.replace(tmp, self.dir / name)

    def _write_results(self) -> None:
        learners = {}
        for role in ("source", "target", "baseline"):
            f = self.dir / "learners" / f"{role}.json"
            if f.exists():
                try:
                    learners[role] = json.loads(f.read_text())
                except (OSError, ValueError):
                    learners[role] = {"status": "unreadable"}
        curves = {}
        for role in ("target", "baseline"):
            if role in learners and "improve" in learners[role]:
                curves[role] = learners[role]["improve"]["eval_returns"]
            elif self.progress[role]:  # external learner: the curve from its progress messages
                curves[role] = [d["eval_return"] for d in self.progress[role]
                                if d["phase"] in ("target", "baseline", "done")]
        summary = {}
        if curves.get("target"):
            summary["transfer_start"] = curves["target"][0]
            summary["transfer_final"] = curves["target"][-1]
        if curves.get("baseline"):
            summary["baseline_start"] = curves["baseline"][0]
            summary["baseline_final"] = curves["baseline"][-1]
        if "transfer_start" in summary and "baseline_start" in summary:
            summary["jumpstart"] = summary["transfer_start"] - summary["baseline_start"]
        tgt = learners.get("target", {})
        if "mapping" in tgt:
            summary["procrustes"] = tgt["mapping"].get("metadata", {}).get("procrustes")
        j_star = None
        try:
            from .core.env import InProcessEnv
            from .core.lqr import lqr_policy
            from .core.pg import evaluate

            tsys = self.sc.target.build()
            ev = self.sc.evaluation
            starts = tsys.sample_start(np.random.default_rng(ev.seed), ev.starts)
            j_star = evaluate(InProcessEnv(tsys), lqr_policy(tsys, self.sc.transfer.sigma), starts)
            summary["lqr_return"] = j_star
        except Exception:  # noqa: BLE001 - the reference is optional (e.g. no LQR solution)
            pass
        nodes = {}
        for n in self.plan:
            p = self.procs.get(n.key)
            nodes[n.key] = {"fqn": n.fqn, "external": n.external, "restarts": self.restart_counts.get(n.key, 0),
                            "pid": p.pid if p else None,
                            "exit_code": getattr(self, "exit_codes", {}).get(n.key) if p else None,
                            "stopped_with": p.stop_signal if p else None,
                            "log": str(p.log_path.relative_to(self.dir)) if p and p.log_path else None,
                            "params_file": f"params/{n.key}.yaml"}
        recoveries = [dict(r, learner=role) for role, L in learners.items() if isinstance(L, dict)
                      for r in L.get("recoveries", [])]
        resumes = self.resumes
        if self.resuming and resumes:
            resumes[-1]["resumed_from"] = {role: L.get("resumed_from") for role, L in learners.items()
                                           if isinstance(L, dict)}
        results = {"name": self.exp.name, "scenario": self.sc.name, "quick": self.exp.quick, "seed": self.exp.seed,
                   "status": self.status, "partial": self.status != "ok", "failure": self.failure,
                   "domain_id": getattr(self, "domain_id", None), "discovery": getattr(self, "discovery", None),
                   "wall_time": time.monotonic() - self.t0, "stop_time": getattr(self, "stop_time", None),
                   "summary": summary, "nodes": nodes, "restarts": self.restarts, "recoveries": recoveries,
                   "resumes": resumes, "graph_nodes": sorted(self.graph_nodes),
                   "bag": str(self.record_dir.relative_to(self.dir)) if self.record_dir else None,
                   "progress": self.progress, "learners": learners}
        self._write_json("results.json", results)
        if curves:
            n = max(len(c) for c in curves.values())
            with open(self.dir / "curves.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["iteration"] + [f"{r}_eval_return" for r in curves])
                for i in range(n):
                    w.writerow([i] + [c[i] if i < len(c) else "" for c in curves.values()])
            try:
                from .experiments.plots import plot_curves

                labels = {"target": "MAXDT-PG (graph)", "baseline": f"PG from {self.exp.baseline_init} θ (graph)"}
                plot_curves(self.dir / "curves.png",
                            {labels[r]: np.asarray(c, dtype=float)[None, :] for r, c in curves.items() if len(c)},
                            title=f"{self.exp.name}: {self.sc.name}, seed {self.exp.seed}",
                            reference=("LQR", j_star) if j_star is not None else None,
                            ylabel="average reward (Eq. 1)", symlog=True)
            except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the results
                self.log(f"  (plot failed: {exc})")
        if summary:
            self.log("summary: " + ", ".join(f"{k} {v:.5g}" for k, v in summary.items()
                                             if isinstance(v, (int, float)) and v is not None))


class _NodeFailed(RuntimeError):
    pass


def run_experiment(config: str | None, out: str | Path = "runs", seed: int | None = None, log=print, *,
                   resume: str | Path | None = None, record: bool = False,
                   hold: bool = False) -> tuple[int, Path | None]:
    """Run one graph experiment (or, with ``resume``, continue the run in that folder); returns
    (exit code, run folder)."""
    from .core.config import ConfigError

    try:
        if resume is not None:
            exp, sc, path = load_resume(resume, seed)
        else:
            exp, sc, path = load_graph_experiment(config, seed)
    except ConfigError as exc:
        log(f"maxdt run: error: {exc}")
        return EXIT_CONFIG, None
    run = Run(exp, sc, path, Path(out), log=log, resume_dir=Path(resume) if resume is not None else None,
              record=record, hold=hold)
    return run.execute(), run.dir


def load_resume(run_dir: str | Path, seed: int | None = None):
    """(GraphExperiment, Scenario, path) of an existing run folder: its config.yaml and scenario.yaml."""
    from .core.config import ConfigError, from_dict, load_yaml
    from .experiments.suite import load_scenario

    d = Path(run_dir)
    for f in ("config.yaml", "scenario.yaml"):
        if not (d / f).is_file():
            raise ConfigError(f"--resume {d}: not a run folder (no {f})")
    try:
        exp = from_dict(GraphExperiment, load_yaml(d / "config.yaml"))
    except ConfigError as exc:
        raise ConfigError(f"{d / 'config.yaml'}: {exc}") from None
    if seed is not None and seed != exp.seed:
        raise ConfigError(f"--seed {seed}: a resumed run keeps its seed ({exp.seed})")
    return exp, load_scenario(str(d / "scenario.yaml")), d / "config.yaml"


# ------------------------------------------------------------------------------------ CLI


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", default=None,
                   help="graph experiment: a name in config/graph/ or a YAML path (default: demo)")
    p.add_argument("--out", default="runs", help="parent folder of the run folder (default: runs)")
    p.add_argument("--seed", type=int, default=None, help="override the experiment's seed")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue an interrupted run in RUN_DIR from the learners' checkpoints")
    p.add_argument("--record", action="store_true", help="record the run's topics into <run>/bag (a recorder node)")
    p.add_argument("--list", action="store_true", help="list the graph experiments and exit")
    p.add_argument("--hold", action="store_true",
                   help="after the run, keep every node up (for ros2 node/topic/param/service) until Ctrl-C")


def _cmd_run(args) -> int:
    if args.list:
        seen: set[str] = set()  # the first config dir that has a name wins, as in graph_experiment_path
        for d in _config_dirs():
            for f in sorted(d.glob("*.yaml")) if d.is_dir() else []:
                if f.stem in seen:
                    continue
                seen.add(f.stem)
                first = next((ln[1:].strip() for ln in f.read_text().splitlines() if ln.startswith("#")), "")
                print(f"{f.stem:20s} {first}  ({f})")
        return 0
    if args.resume is not None and args.config is not None:
        print("maxdt run: error: give either CONFIG or --resume RUN_DIR, not both", flush=True)
        return EXIT_CONFIG
    rc, _ = run_experiment(args.config or ("demo" if args.resume is None else None), args.out, args.seed,
                           log=lambda s: print(s, flush=True), resume=args.resume, record=args.record,
                           hold=args.hold)
    return rc


def register_run(sub) -> None:
    s = sub.add_parser("run", help="run a graph experiment: nodes as processes, results in runs/<time>-<name>/",
                       description=__doc__.split("\n\n")[0])
    _add_arguments(s)
    s.set_defaults(func=_cmd_run)


def main(argv: list[str] | None = None) -> int:
    """``ros2 run maxdt_ros orchestrator CONFIG [--out DIR] [--seed S]``."""
    p = argparse.ArgumentParser(prog="orchestrator", description=__doc__.split("\n\n")[0])
    _add_arguments(p)
    argv = sys.argv[1:] if argv is None else argv
    if "--ros-args" in argv:  # `ros2 run` may append ROS arguments; the orchestrator takes none
        argv = argv[: argv.index("--ros-args")]
    args = p.parse_args(argv)
    try:
        return _cmd_run(args)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
