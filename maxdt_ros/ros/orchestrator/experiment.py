"""A graph experiment file (config/graph/<name>.yaml): its dataclasses, validation and loading."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["NodeSpec", "Timeouts", "GraphExperiment", "load_graph_experiment", "graph_experiment_path",
           "load_resume", "scenario_dict", "config_dirs", "check_row", "NODE_KEYS", "DEFAULT_NS", "EXECUTABLE",
           "FINISHING"]

NODE_KEYS = ("source_sim", "target_sim", "baseline_sim", "control_sim", "alignment", "source_learner",
             "target_learner", "baseline_learner", "control_learner")
DEFAULT_NS = {"source_sim": "/source_sim", "target_sim": "/target_sim", "baseline_sim": "/baseline_sim",
              "control_sim": "/control_sim", "alignment": "/alignment", "source_learner": "/source",
              "target_learner": "/target", "baseline_learner": "/baseline", "control_learner": "/control"}
EXECUTABLE = {"source_sim": "simulator", "target_sim": "simulator", "baseline_sim": "simulator",
              "control_sim": "simulator", "alignment": "alignment", "source_learner": "learner",
              "target_learner": "learner", "baseline_learner": "learner", "control_learner": "learner"}
#: the learners that finish (exit 0) when their work is done, and the role key each reports under
FINISHING = {"target_learner": "target", "baseline_learner": "baseline", "control_learner": "control"}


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
    #: the row of the suite's table the target learner runs (ros/rows.py): "" the scenario's transfer
    #: block as written; transfer (the default row), source_as_is, control, oracle, paper, mapped_<aligner|oracle>,
    #: <aligner>, a mapping_files row. A row with a given mapping implies `mapping` (which must then agree)
    row: str = ""
    #: also the control row (Algorithm 1 with χ_S = 0) on a simulator of its own (control_sim, control_learner)
    control: bool = False

    def __post_init__(self) -> None:
        from ...core.config import ConfigError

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
        return [k for k in NODE_KEYS if (self.baseline or not k.startswith("baseline"))
                and (self.control or not k.startswith("control"))]

    def worker_namespaces(self, key: str) -> list[str]:
        ns, k = self.nodes[key].namespace, self.nodes[key].workers
        return [ns] if k == 1 else [f"{ns}/w{i}" for i in range(k)]


# ------------------------------------------------------------------------------------ loading


def config_dirs() -> list[Path]:
    from ...experiments.suite import config_dirs

    return config_dirs("graph")


def graph_experiment_path(name_or_path: str) -> Path:
    from ...core.config import ConfigError

    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if p.exists():
            return p
        raise ConfigError(f"{p}: no such graph experiment file")
    for d in config_dirs():
        cand = d / f"{name_or_path}.yaml"
        if cand.exists():
            return cand
    known = sorted({x.stem for d in config_dirs() if d.is_dir() for x in d.glob("*.yaml")})
    raise ConfigError(f"unknown graph experiment {name_or_path!r}; known: {', '.join(known) or 'none'} "
                      f"(in {', '.join(str(d) for d in config_dirs())})")


def load_graph_experiment(name_or_path: str, seed: int | None = None):
    """(GraphExperiment, Scenario, path): the experiment file validated, its scenario resolved."""
    from ...core.config import ConfigError, from_dict, load_yaml
    from ...experiments.suite import load_scenario

    path = graph_experiment_path(name_or_path)
    data = load_yaml(path)
    try:
        exp = from_dict(GraphExperiment, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if seed is not None:
        exp.seed = int(seed)
    sc = _scenario_with_overrides(exp, path)
    check_row(exp, sc, path)
    # the nodes run in the run folder: a scenario's bags are named from where the run was started
    bags = {k: str(Path(getattr(sc, k)).expanduser().resolve()) for k in ("source_bag", "target_bag")
            if getattr(sc, k)}
    if bags:
        sc = dataclasses.replace(sc, **bags)
    return exp, sc, path


def _scenario_with_overrides(exp: GraphExperiment, path: Path):
    """The experiment's scenario with its ``overrides``; a value the overrides made wrong is blamed on
    the experiment file and the override's key, not on the scenario file (which is fine without them)."""
    from ...core.config import ConfigError
    from ...experiments.suite import load_scenario, scenario_path

    try:
        return load_scenario(exp.scenario, quick=exp.quick, overrides=exp.overrides or None)
    except ConfigError as exc:
        if not exp.overrides:
            raise
        try:
            load_scenario(exp.scenario, quick=exp.quick)
        except ConfigError:
            raise exc from None  # the scenario itself is wrong: its own message
        text, prefix = str(exc), f"{scenario_path(exp.scenario)}: "
        text = text[len(prefix):] if text.startswith(prefix) else text
        key, sep, rest = text.partition(": ")
        where = f"overrides.{key}: {rest}" if sep and " " not in key else f"overrides: {text}"
        raise ConfigError(f"{path}: {where} (scenario {exp.scenario})") from None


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


def load_resume(run_dir: str | Path, seed: int | None = None):
    """(GraphExperiment, Scenario, path) of an existing run folder: its config.yaml and scenario.yaml."""
    from ...core.config import ConfigError, from_dict, load_yaml
    from ...experiments.suite import load_scenario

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
    sc = load_scenario(str(d / "scenario.yaml"))
    check_row(exp, sc, d / "config.yaml")
    return exp, sc, d / "config.yaml"


def check_row(exp: GraphExperiment, sc, path) -> None:
    """``row`` names a row the graph can run; a row with a given mapping sets ``mapping`` (a
    ``mapping`` that says otherwise is an error)."""
    from ...core.config import ConfigError
    from ..rows import resolve_row

    if exp.control and exp.row == "control":
        raise ConfigError(f"{path}: control: true runs the control row beside the target's; row: control too "
                          f"would run it twice")
    try:
        row = resolve_row(sc, exp.row)
        resolve_row(sc, "control")
    except ValueError as exc:
        raise ConfigError(f"{path}: row: {exc}") from None
    if row.mapping:
        if exp.mapping and exp.mapping != row.mapping:
            raise ConfigError(f"{path}: row {exp.row!r} uses the mapping {row.mapping!r}; mapping: {exp.mapping!r} "
                              f"contradicts it (leave mapping out)")
        exp.mapping = row.mapping
