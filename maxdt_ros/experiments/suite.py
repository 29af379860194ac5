"""The paper's experiment suite, in-process: scenarios from ``config/experiments/*.yaml``, MAXDT-PG
against policy-gradient baselines on the same budget and seeds, statistics, CSV/JSON and plots."""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.config import ConfigError, from_dict, load_yaml, merge
from ..core.env import InProcessEnv, LockstepGroup
from ..core.lqr import lqr_policy
from ..core.align import Traces, aligner_names
from ..core.pg import evaluate, policy_gradient, rollout
from ..core.policy import LinearGaussianPolicy
from ..core.systems import System, make_system
from ..core.systems.conditions import CONDITION_KEYS
from ..core.source_policy import SourcePolicySpec, train_source_policy
from ..core.transfer import (DEFAULT_CURRICULA, TransferConfig, ideal_reflection, initial_policy, null_mapping,
                             reference_mapping, rng_streams, run_maxdt, sample_traces, trace_points, trace_policy,
                             trace_sigma)
from ..core import metrics

__all__ = [
    "TaskSpec", "SourcePolicySpec", "EvalSpec", "Scenario", "SCENARIO_DIR", "SCENARIOS",
    "load_scenario", "scenario_path", "config_dirs", "source_policy", "train_source_policy", "run_seed", "summarise",
    "best_no_source", "NO_SOURCE_ROWS", "MODEL_ROWS", "source_policy_path",
]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "config" / "experiments"
#: rows without a mapping (PG baselines; ``source_as_is`` where the two tasks have equal dims),
#: then the reference rows; the transfer, mapped and aligner rows go between
BASELINE_ROWS = ("random", "zero", "budget_matched", "ars", "model_lqr", "model_arx", "control", "source_as_is")
#: the model-based rows: no source, LQR on a model of the same target traces the default aligner
#: sees: ``model_lqr`` the Euler model of the state, ``model_arx`` a delay-aware ARX model
#: (:mod:`maxdt_ros.core.sysid`)
MODEL_ROWS = ("model_lqr", "model_arx")
MODEL_ROW = "model_lqr"
#: the rows that use no source at all (PG baselines and the model-based rows): per seed, the one of
#: them that reached 2·J* soonest is what a transfer must beat (:func:`best_no_source`)
NO_SOURCE_ROWS = ("random", "zero", "budget_matched") + MODEL_ROWS + ("ars",)
#: rows the node graph does not run (the baseline learner runs PG from random or zero θ)
NO_GRAPH_ROWS = ("random", "zero", "budget_matched", "ars") + MODEL_ROWS + ("ideal",)
REFERENCE_ROWS = ("oracle", "ideal")
#: the default transfer row (docs/results.md: "transfer"): the scenario's ``transfer`` block with the
#: ``default`` overrides below (chosen on dev seeds and dev task variants, docs/results.md "The default transfer")
DEFAULT_ROW = "transfer"
#: the paper's configuration: UMA + line 8's tracking PG (the row of the ``uma`` aligner)
PAPER_ROW = "paper"
#: line 8 of the default row, unless a scenario's ``default:`` says otherwise: the LQR of a delay-aware
#: ARX model of the n_T traces (the ``model_arx`` row's first policy), π*_S as it is (equal dims) and
#: the mapped π*_S, compared on the first 5 line-3 starts; where the ARX model predicts its LQR's cost
#: there within 1.5x, the candidates it predicts cost 1.5x more are not run (chosen on dev seeds
#: 1000-1007 and the dev variants: benchmarks/bench_default_first.py, docs/results.md "The default transfer")
DEFAULT_LINE8 = {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"], "trace_policy": "zero",
                 "select_starts": 5, "model_check": 1.5}
#: zero-shot hand-over (the mapped rows): π*_S through χ_S and the action map, no line-8 PG
MAPPED_LINE8 = {"init_start": "mapped", "init_method": "none", "candidates": [], "trace_policy": "zero"}
#: every row of a table, in order, for a scenario whose only aligner is ``uma`` (the default is ``dynamics``)
ROWS = BASELINE_ROWS + (DEFAULT_ROW, "mapped_uma", PAPER_ROW) + REFERENCE_ROWS
#: rows whose θ_T⁽⁰⁾ comes from a mapping (compared with the control)
SCENARIOS = ("sm_to_sm", "cp_to_cp", "3cp_to_3cp", "qr_to_qr", "sm_to_cp", "cp_to_3cp", "cp_to_qr",
             "cp_to_cp_remapped", "qr_to_qr_remapped", "cp_to_cp_real", "qr_to_qr_real", "3cp_to_3cp_real", "sm_to_cp_real")


@dataclass
class TaskSpec:
    """A system plus overrides: what makes a source or target task."""

    system: str
    params: dict[str, float] = field(default_factory=dict)
    dt: float | None = None
    horizon: int | None = None
    Q: list[float] | None = None
    R: list[float] | None = None
    start_spread: list[float] | None = None
    action_limit: list[float] | None = None
    substeps: int | None = None
    #: another sensor convention (order, units, signs; a quadrotor's frame turned about yaw): see
    #: maxdt_ros.core.systems.observe; every other field stays in the model's coordinates and units
    observe: dict[str, Any] | None = None
    #: a lab bench (whole steps of actuation delay, an actuator lag in s, per-coordinate stds of sensor
    #: noise, a disturbance force and process noise, in the task's units; the noise's seed): see
    #: maxdt_ros.core.systems.conditions. J* is then :func:`reference` (cached), not the LQR's J
    actuation_delay: int | None = None
    actuator_lag: float | None = None
    sensor_noise: list[float] | float | None = None
    disturbance: list[float] | float | None = None
    process_noise: list[float] | float | None = None
    noise_seed: int | None = None

    def build(self) -> System:
        kw = {k: v for k, v in asdict(self).items() if k not in ("system", "params") and v is not None}
        return make_system(self.system, params=self.params, **kw)


@dataclass
class EvalSpec:
    """The fixed, seeded evaluation start states (the paper: 150)."""

    starts: int = 150
    seed: int = 12345


@dataclass
class Scenario:
    name: str
    source: TaskSpec
    target: TaskSpec
    kind: str = "same_domain"
    description: str = ""
    source_policy: SourcePolicySpec = field(default_factory=SourcePolicySpec)
    transfer: TransferConfig = field(default_factory=TransferConfig)
    evaluation: EvalSpec = field(default_factory=EvalSpec)
    seeds: int = 10
    quick: dict[str, Any] = field(default_factory=dict)
    #: rosbag2 bags of recorded traces for Phase I (offline alignment): the source bag's
    #: ``source_optimal`` traces replace the n_S sampled ones (then no source rollouts are needed
    #: for χ_S); the target bag's ``target_random`` traces replace the n_T random target traces.
    source_bag: str | None = None
    target_bag: str | None = None
    #: the hand-made reference mapping (see :func:`~maxdt_ros.core.transfer.reference_mapping`):
    #: "identity", or {pairs: [[source_coordinate, target_coordinate, scale], ...], reasons: {...}}
    oracle: Any = None
    #: extra aligner rows: name -> parameters (the default aligner, transfer.aligner, is always a row)
    aligners: dict[str, dict] = field(default_factory=dict)
    #: rows of given mappings: row name -> an InterStateMapping file (.npz, InterStateMapping.save)
    mapping_files: dict[str, str] = field(default_factory=dict)
    #: the rows to run (default: every row)
    rows: list[str] | None = None
    #: line-8 overrides of the default row (``transfer``): init_start, init_method, candidates, ...
    default: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_LINE8))
    #: the zero-shot rows ``mapped_<name>``: aligners (or ``oracle``) whose mapping hands π*_S over
    mapped: list[str] | None = None

    def same_dims(self) -> bool:
        """The two tasks have equal state and action dims (π*_S can run on the target as it is)."""
        s, t = self.source.build(), self.target.build()
        return (s.state_dim, s.action_dim) == (t.state_dim, t.action_dim)

    def row_names(self) -> list[str]:
        """The rows of this scenario's table, in order: baselines, transfer, mapped, aligners, references."""
        if self.rows:
            return list(self.rows)
        default = self.transfer.aligner["name"]
        aligners = [default] + [a for a in self.aligners if a != default]
        mapped = self.mapped if self.mapped is not None else [default, "oracle"]
        base = [r for r in BASELINE_ROWS if r != "source_as_is" or self.same_dims()]
        return (base + [DEFAULT_ROW] + [f"mapped_{a}" for a in mapped] + [PAPER_ROW if a == "uma" else a for a in aligners]
                + list(self.mapping_files) + list(REFERENCE_ROWS))

    def __post_init__(self) -> None:
        if isinstance(self.oracle, dict):
            self.oracle = {k: v for k, v in self.oracle.items() if k != "reasons"}
        if self.kind not in ("same_domain", "cross_domain"):
            raise ConfigError(f"kind: expected 'same_domain' or 'cross_domain', got {self.kind!r}")
        if self.seeds < 1:
            raise ConfigError(f"seeds: must be >= 1, got {self.seeds}")


def config_dirs(sub: str) -> list[Path]:
    """``config/<sub>`` beside the source tree, then of the installed package: the ament index's
    ``share/maxdt_ros`` (colcon, or pip with ``AMENT_PREFIX_PATH``), then this Python's
    ``<prefix>/share/maxdt_ros`` (a plain ``pip install .`` without any ROS environment)."""
    dirs = [SCENARIO_DIR.parent / sub]
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory("maxdt_ros")) / "config" / sub)
    except Exception:  # noqa: BLE001 - no ament index (plain pip without AMENT_PREFIX_PATH)
        pass
    dirs.append(Path(sys.prefix) / "share" / "maxdt_ros" / "config" / sub)
    out = []
    for d in dirs:  # the same folder found twice is listed once
        if d.resolve() not in [x.resolve() for x in out]:
            out.append(d)
    return out


def scenario_dirs() -> list[Path]:
    """Where scenario files live (see :func:`config_dirs`)."""
    return config_dirs("experiments")


def scenario_path(name_or_path: str) -> Path:
    """A scenario file: an existing .yaml path, or ``<name>.yaml`` from :func:`scenario_dirs`."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.exists():
            raise ConfigError(f"{p}: no such scenario file")
        return p
    for d in scenario_dirs():
        if (d / f"{name_or_path}.yaml").is_file():
            return d / f"{name_or_path}.yaml"
    known = sorted({x.stem for d in scenario_dirs() if d.is_dir() for x in d.glob("*.yaml")})
    raise ConfigError(f"unknown scenario {name_or_path!r}; known: {', '.join(known)}")


def load_scenario(name_or_path: str, quick: bool = False, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario file; ``quick`` applies its ``quick:`` overrides."""
    path = scenario_path(name_or_path)
    data = load_yaml(path)
    if quick:
        q = data.get("quick") or {}
        if not isinstance(q, dict):
            raise ConfigError(f"{path}: quick: expected a mapping")
        data = merge(data, q)
    if overrides:
        data = merge(data, overrides)
    try:
        sc = from_dict(Scenario, data)
        sc.source.build(), sc.target.build()
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    sc.transfer = line8_config(sc)
    try:
        row_config(sc, sc.transfer, DEFAULT_ROW)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: default: {exc}") from None
    return sc


# ----------------------------------------------------------------------------- source policy

def _cache_dir() -> Path:
    root = os.environ.get("MAXDT_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")),
                                                        "maxdt_ros")
    return Path(root) / "source_policies"


def source_policy_path(sc: Scenario) -> tuple[Path, str]:
    """Where π*_S of the scenario is cached, ``<cache>/source_policies/<system>-<key>.npz`` (it may
    not exist), and the key: a hash of the source task and the source-policy settings. The one
    definition for the suite and the graph's source learner (``source_policy_cache``)."""
    task = {k: v for k, v in asdict(sc.source).items()
            if not (k in ("observe",) + CONDITION_KEYS and v is None)}  # keys as before observe
    spec = {"task": task, "policy": asdict(sc.source_policy), "version": 1}
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    return _cache_dir() / f"{sc.source.build().name}-{key}.npz", key


def source_policy(sc: Scenario, cache: bool = True, log=print) -> tuple[LinearGaussianPolicy, dict]:
    """π*_S for the scenario, trained once and cached by a hash of the source task and settings."""
    system = sc.source.build()
    path, key = source_policy_path(sc)
    env = InProcessEnv(system)
    starts = system.sample_start(np.random.default_rng(sc.evaluation.seed + 1), sc.evaluation.starts)
    j_lqr = evaluate(env, lqr_policy(system, sc.source_policy.sigma), starts)
    sp = sc.source_policy
    if sp.method == "lqr":
        pol = lqr_policy(system, sp.sigma)
    elif cache and path.exists():
        pol = LinearGaussianPolicy(np.load(path)["theta"], sp.sigma)
    else:
        t0 = time.perf_counter()
        pol, _ = train_source_policy(env, sp)
        log(f"  source policy for {system.name} trained in {time.perf_counter() - t0:.1f} s")
        if cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, theta=pol.theta)
            os.replace(tmp, path)
    j = evaluate(env, pol, starts)
    return pol, {"method": sp.method, "return": j, "lqr_return": j_lqr, "ratio_to_lqr": j / j_lqr, "cache_key": key}


# ----------------------------------------------------------------------------- J* reference

_REFERENCES: dict[str, tuple] = {}


def reference(sc: Scenario, tsys: System | None = None, cache: bool = True, log=print
              ) -> tuple[LinearGaussianPolicy, dict]:
    """The J* policy of the scenario's target: its LQR, or under bench conditions the best linear
    policy found with full knowledge (:func:`maxdt_ros.core.reference.reference_policy`, on the
    fixed evaluation starts and their fixed noise), computed once and cached (in memory and beside
    the source policies) by a hash of the target task, the evaluation starts and σ."""
    from ..core.reference import reference_policy

    tsys = sc.target.build() if tsys is None else tsys
    sigma = sc.transfer.sigma
    if tsys.conditions is None:
        return lqr_policy(tsys, sigma), {"method": "lqr"}
    spec = {"task": asdict(sc.target), "evaluation": asdict(sc.evaluation), "sigma": np.asarray(sigma).tolist(),
            "version": 3}
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    if key in _REFERENCES:
        return _REFERENCES[key]
    path = _cache_dir().parent / "references" / f"{tsys.name}-{key}.npz"
    base = lqr_policy(tsys, sigma)
    if cache and path.exists():
        z = np.load(path)
        out = (base.with_theta(z["theta"]), json.loads(str(z["info"])))
    else:
        eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
        t0 = time.perf_counter()
        pol, info = reference_policy(tsys, eval_starts, sigma, log=log)
        info["seconds"] = time.perf_counter() - t0
        out = (pol, info)
        if cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, theta=pol.theta, info=json.dumps(info))
            os.replace(tmp, path)
    _REFERENCES[key] = out
    return out


# ----------------------------------------------------------------------------- one seed

def line8_config(sc: Scenario) -> TransferConfig:
    """The scenario's transfer config with line 8's curriculum filled in (the scenario's, else the
    one the target system needs: :data:`~maxdt_ros.core.transfer.DEFAULT_CURRICULA`)."""
    cfg = sc.transfer
    if cfg.init_horizons:
        return cfg
    h = DEFAULT_CURRICULA.get(sc.target.system, ())
    return replace(cfg, init_horizons=tuple(x for x in h if x <= sc.target.build().horizon))


def row_config(sc: Scenario, cfg: TransferConfig, row: str) -> TransferConfig:
    """The transfer config of a row that is not one of the paper's Algorithm 1 rows: the default
    row (the scenario's ``default:`` line 8), the zero-shot ``mapped_*`` rows, ``source_as_is``
    and ``ideal`` (the default row's way to θ_T⁽⁰⁾; with ``none`` there is nothing to hand over
    and the ideal's known actions are fitted)."""
    default = {**DEFAULT_LINE8, **(sc.default or {})}
    if row == DEFAULT_ROW:
        return replace(cfg, **default)
    if row.startswith("mapped_"):
        return replace(cfg, **MAPPED_LINE8)
    if row == "source_as_is":
        return replace(cfg, init_start="source", init_method="none", candidates=())
    if row == "ideal":
        return replace(cfg, init_method={"track": "track", "fit_track": "fit_track"}.get(default["init_method"], "fit"),
                       candidates=())
    return cfg


def oracle_mapping(sc: Scenario, ssys: System, tsys: System):
    """The scenario's hand-made reference mapping (``oracle:``; same-domain default: identity)."""
    spec = sc.oracle if sc.oracle is not None else ("identity" if sc.kind == "same_domain" else None)
    if spec is None:
        raise ConfigError(f"{sc.name}: a cross-domain scenario needs an 'oracle:' mapping (pairs with reasons)")
    return reference_mapping(spec, ssys, tsys)


def _row_record(tenv, policy_curve, episodes0: int, z: int, eval_starts, first, last, extra=None) -> dict:
    """One row of one seed: its curve against target episodes and the success of its first/last policy."""
    tsys = tenv.system
    curve = [float(v) for v in policy_curve]
    episodes = [episodes0 + z * i for i in range(len(curve))]
    succ = [float(metrics.success(tsys, rollout(tenv, p, eval_starts, None, None)).mean()) for p in (first, last)]
    return {"episodes": episodes, "curve": curve, "start_episodes": int(episodes0), "success": succ,
            "theta0": first.theta.tolist(), **(extra or {})}


def run_seed(sc: Scenario, seed: int, pi_s: LinearGaussianPolicy, rows: Sequence[str] | None = None, *,
             lockstep: bool = True) -> dict:
    """Every row (see :meth:`Scenario.row_names`) for one seed, with common random numbers between rows.

    All rows of a seed share the random θ, the line-3 start states and the noise streams, so
    their paired differences measure what differs (the mapping, the reference) and little else.
    ``lockstep``: the rows run in threads whose target environments step together as one batch
    (:class:`~maxdt_ros.core.env.LockstepGroup`): the same numbers, several times fewer steps.
    """
    from concurrent.futures import ThreadPoolExecutor

    rows = list(rows or sc.row_names())
    ssys, tsys = sc.source.build(), sc.target.build()
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    cfg = line8_config(sc)
    per_iter = cfg.m * cfg.init_repeats
    line8_episodes = per_iter * cfg.init.iterations * len(cfg.init_horizons or (tsys.horizon,))
    random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma),
                                                rng_streams(seed)["random_init"], cfg.random_scale)
    probe = InProcessEnv(tsys)
    star = reference(sc, tsys)[0]  # the LQR; under bench conditions the cached best linear policy
    j_star = evaluate(probe, star, eval_starts)
    j_random = evaluate(probe, random_policy, eval_starts)
    out: dict[str, Any] = {"seed": seed, "j_star": j_star, "theta_star": star.theta.tolist(), "rows": {},
                           "failures": {}, "line8_episodes": line8_episodes}
    src_states, tgt_states = _bag_traces(sc)
    group = LockstepGroup(tsys) if lockstep else None
    envs = {row: (group.env() if group else InProcessEnv(tsys), InProcessEnv(ssys)) for row in rows}

    def one(row):
        senv = envs[row][1]
        tenv = metrics.FallCounter(envs[row][0], eval_starts)  # counts the episodes spent and their falls
        t0 = time.perf_counter()
        rngs = rng_streams(seed)
        try:
            try:
                with np.errstate(over="ignore", invalid="ignore"):
                    rec = _run_row(row, sc, cfg, senv, tenv, pi_s, seed, rngs, eval_starts, random_policy,
                                   j_random, line8_episodes, src_states, tgt_states)
                failure, first = None, rec["start_episodes"]
            except ValueError as exc:
                # a mapping that cannot produce θ_T⁽⁰⁾ (diverging reflections) is a failed row: it
                # keeps the random θ (so it still counts against the others) and says why
                failure, first = str(exc), tenv.falls().size
                res = policy_gradient(tenv, random_policy, cfg.improve, rngs["improve"], eval_starts=eval_starts)
                if row in MODEL_ROWS:  # laid out as the row's other seeds: its traces spent, then PG
                    rec = _row_record(tenv, res.eval_returns, first, cfg.improve.rollouts, eval_starts,
                                      random_policy, res.policy, {"failed": True})
                    if first > 0:
                        rec["episodes"] = [0] + rec["episodes"]
                        rec["curve"] = [j_random] + rec["curve"]
                else:
                    rec = _row_record(tenv, res.eval_returns, line8_episodes, cfg.improve.rollouts, eval_starts,
                                      random_policy, res.policy, {"failed": True})
            # falls: the spent episodes that left the safe box before the first policy, and in all
            rec["falls"] = tenv.summary(first)
        finally:
            if group:
                group.leave()
        rec["wall_time"] = time.perf_counter() - t0
        return row, rec, failure

    if group:
        for _ in rows:
            group.join()
        with ThreadPoolExecutor(max_workers=len(rows)) as ex:
            results = list(ex.map(one, rows))
    else:
        results = [one(row) for row in rows]
    for row, rec, failure in results:
        out["rows"][row] = rec
        if failure is not None:
            out["failures"][row] = failure
    out["env_steps"] = int(sum(t.env_steps + s.env_steps for t, s in envs.values()))
    out["batched_steps"] = group.batches if group else None
    return out


def _run_row(row, sc, cfg, senv, tenv, pi_s, seed, rngs, eval_starts, random_policy, j_random, line8_episodes,
             src_states, tgt_states) -> dict:
    tsys, ssys = tenv.system, senv.system
    z = cfg.improve.rollouts
    if row in ("random", "zero"):
        pol = random_policy if row == "random" else LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim,
                                                                               trace_sigma(tsys, cfg.sigma))
        res = policy_gradient(tenv, pol, cfg.improve, rngs["baseline"], eval_starts=eval_starts)
        return _row_record(tenv, res.eval_returns, 0, z, eval_starts, pol, res.policy)
    if row == "budget_matched":
        # PG on the task reward from the same θ, the same curriculum, start states, rollouts per
        # iteration and noise stream as line 8: the same target episodes without any source
        starts = np.repeat(tsys.sample_start(rngs["start_states"], cfg.m), cfg.init_repeats, axis=0)
        pol = initial_policy(cfg, tsys, random_policy)
        for h in cfg.init_horizons or (tsys.horizon,):
            pg_cfg = replace(cfg.init, rollouts=len(starts), horizon=min(h, tsys.horizon))
            pol = policy_gradient(tenv, pol, pg_cfg, rngs["init"], starts_fn=lambda g: starts).policy
        res = policy_gradient(tenv, pol, cfg.improve, rngs["improve"], eval_starts=eval_starts)
        rec = _row_record(tenv, res.eval_returns, line8_episodes, z, eval_starts, pol, res.policy)
        rec["episodes"] = [0] + rec["episodes"]
        rec["curve"] = [j_random] + rec["curve"]
        return rec
    if row == "ars":
        return _ars_row(tenv, cfg, rngs, eval_starts)
    if row in MODEL_ROWS:
        return _model_lqr_row(tenv, row_config(sc, cfg, DEFAULT_ROW), rngs, random_policy, j_random, eval_starts,
                              tgt_states, arx=row == "model_arx")
    kw: dict[str, Any] = {}
    base = row[len("mapped_"):] if row.startswith("mapped_") else row
    cfg = row_config(sc, cfg, row)
    if base in ("control", "source_as_is"):
        kw["mapping"] = null_mapping(ssys.state_dim, tsys.state_dim)
    elif base == "oracle":
        kw["mapping"] = oracle_mapping(sc, ssys, tsys)
    elif base in sc.mapping_files:
        from ..core.mapping import InterStateMapping

        kw["mapping"] = InterStateMapping.load(sc.mapping_files[base])
    elif base == "ideal":
        kw["mapping"] = null_mapping(ssys.state_dim, tsys.state_dim)
        # a reference: no episodes (the unwrapped env: the fall counter counts only spent ones)
        kw["reflected"] = ideal_reflection(getattr(tenv, "env", tenv), cfg.sigma, reference(sc, tsys)[0])
    else:  # an aligner: the default one (``transfer``), ``paper`` (uma) or another
        name = cfg.aligner["name"] if base == DEFAULT_ROW else _aligner_of(base, cfg)
        if name != cfg.aligner["name"]:
            cfg = replace(cfg, aligner={"name": name, **sc.aligners.get(name, {})})
        kw.update(source_states=src_states, target_states=tgt_states)
    tr = run_maxdt(senv, tenv, pi_s, cfg, seed, eval_starts=eval_starts, **kw)
    spent = int(sum(tr.episodes.values()))
    extra = {"timings": tr.timings, "episodes_by_phase": tr.episodes}
    if tr.init.mean_returns:
        extra.update(tracking_cost_start=-tr.init.mean_returns[0], tracking_cost_end=-tr.init.mean_returns[-1])
    if tr.selection:
        extra["selection"] = tr.selection
    rec = _row_record(tenv, tr.improve.eval_returns, spent, z, eval_starts, tr.initial_policy, tr.improve.policy, extra)
    if spent > 0:  # the random policy drew the alignment traces or started line 8
        rec["episodes"] = [0] + rec["episodes"]
        rec["curve"] = [j_random] + rec["curve"]
    if row not in ("control", "ideal", "source_as_is"):
        m = tr.mapping
        ref = oracle_mapping(sc, ssys, tsys) if (sc.oracle is not None or sc.kind == "same_domain") else None
        rec["mapping"] = {"chi_s": m.chi_s.tolist(), "aligner": m.metadata.get("aligner"),
                          "procrustes_within": float(m.metadata.get("procrustes", float("nan")))}
        if ref is not None:
            src = sample_traces(senv, pi_s, cfg.n_source, rng_streams(seed)["source_traces"], cfg.source_trace_horizon)
            rec["mapping"]["distance_to_oracle"] = metrics.scalar_distance(m.chi_s, ref.chi_s)
            rec["mapping"]["cross_procrustes"] = metrics.cross_domain_procrustes(m, ref, trace_points(src.states))
    return rec


def _model_lqr_row(tenv, cfg: TransferConfig, rngs, random_policy, j_random, eval_starts, tgt_states,
                   arx: bool = False) -> dict:
    """No source, no PG to start: the target's n_T alignment traces (the default row's: the same
    trace policy and random stream, or the scenario's target bag), a linear model fitted to them as
    the dynamics aligner fits its target model (``arx``: the delay-aware ARX model of
    :func:`~maxdt_ros.core.sysid.fit_arx`, its LQR projected to a static gain), the task's LQR on
    that model, then the improvement phase. A model that cannot be stabilised is a failed row
    (ValueError)."""
    from ..core.align._linear import fit_dynamics
    from ..core.align.dynamics import DEFAULTS
    from ..core.lqr import model_lqr

    tsys = tenv.system
    if tgt_states is not None:
        traces = tgt_states if isinstance(tgt_states, Traces) else Traces(np.asarray(tgt_states))
        spent = 0
    else:
        ro = sample_traces(tenv, trace_policy(cfg, tsys, random_policy), cfg.n_target, rngs["target_traces"],
                           cfg.target_trace_horizon)
        traces, spent = Traces(ro.states, ro.actions), cfg.n_target
    if getattr(traces, "actions", None) is None:
        raise ValueError("model_lqr needs the target traces' actions (the target bag has none)")
    if arx:
        from ..core.sysid import arx_lqr, fit_arx

        model = fit_arx(traces, tsys, ridge=DEFAULTS["ridge"], region=DEFAULTS["region"])
        pol = lqr_policy(tsys, trace_sigma(tsys, cfg.sigma), solution=arx_lqr(model, tsys))
        info = {"rms": model.rms.tolist(), "samples": model.samples, "order": list(model.order),
                "cv_error": model.cv_error}
    else:
        model = fit_dynamics(traces, tsys, bias=DEFAULTS["bias"], ridge=DEFAULTS["ridge"], region=DEFAULTS["region"])
        pol = lqr_policy(tsys, trace_sigma(tsys, cfg.sigma), solution=model_lqr(model.F, model.G, model.b, tsys))
        info = {"rms": model.rms.tolist(), "cond": model.cond, "samples": model.samples}
    res = policy_gradient(tenv, pol, cfg.improve, rngs["improve"], eval_starts=eval_starts)
    rec = _row_record(tenv, res.eval_returns, spent, cfg.improve.rollouts, eval_starts, pol, res.policy,
                      {"model": info})
    if spent > 0:
        rec["episodes"] = [0] + rec["episodes"]
        rec["curve"] = [j_random] + rec["curve"]
    return rec


def _ars_row(tenv, cfg: TransferConfig, rngs, eval_starts) -> dict:
    """ARS V2-t (:mod:`maxdt_ros.core.ars`, its dev-seed defaults) from θ = 0 on the episode budget of
    the random and zero rows (improve.iterations × improve.rollouts), evaluated about as often
    (every ``improve.rollouts`` episodes, rounded to whole iterations), from the baseline stream."""
    from ..core.ars import ARSConfig, ars

    base = ARSConfig()
    per = base.episodes_per_iteration
    every = max(1, round(cfg.improve.rollouts / per))
    iterations = (cfg.improve.iterations * cfg.improve.rollouts // (per * every)) * every
    a_cfg = replace(base, iterations=iterations, eval_every=every)
    sigma = trace_sigma(tenv.system, cfg.sigma)
    res = ars(tenv, a_cfg, rngs["baseline"], eval_starts=eval_starts, sigma=sigma)
    first = LinearGaussianPolicy(res.thetas[0], sigma)
    return _row_record(tenv, res.eval_returns, 0, per * every, eval_starts, first, res.policy)


def _aligner_of(row: str, cfg: TransferConfig) -> str:
    if row == PAPER_ROW:
        return "uma"
    if row in aligner_names():
        return row
    raise ConfigError(f"unknown row {row!r}; rows: {', '.join(BASELINE_ROWS + REFERENCE_ROWS)}, or an aligner "
                      f"({', '.join(aligner_names())})")


def _bag_traces(sc: Scenario) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Phase I traces from the scenario's bags (None where it names none)."""
    out = []
    for bag, role, n, system in ((sc.source_bag, "source_optimal", sc.transfer.n_source, sc.source.system),
                                 (sc.target_bag, "target_random", sc.transfer.n_target, sc.target.system)):
        if bag is None:
            out.append(None)
            continue
        from .. import bags

        tr = bags.read_traces(bag, role, system=system, max_traces=n)
        out.append(Traces(tr.states, getattr(tr, "actions", None)))
    return out[0], out[1]


def best_no_source(runs: list[dict], rows: Sequence[str] | None = None) -> dict | None:
    """Per seed, the no-source row (of :data:`NO_SOURCE_ROWS` that ran) that reached 2·J* soonest.

    A row that never reached 2·J* is not "best" at its budget: only rows that reached compete.
    Where none reached, the seed has no best row (``None``) and its episodes are the largest budget
    of those rows: any of them would need more, so a saving against it is a lower bound
    (``bound_seeds`` counts them). Returns None where no no-source row ran. ``episodes``,
    ``reached``, ``rows`` are per seed, in the runs' order.
    """
    rows = [r for r in NO_SOURCE_ROWS if r in (rows or runs[0]["rows"])]
    if not rows:
        return None
    e2x, hit = {}, {}
    for row in rows:
        res = [metrics.episodes_to_threshold(r["rows"][row]["episodes"], r["rows"][row]["curve"], 2.0 * r["j_star"])
               for r in runs]
        e2x[row], hit[row] = [e for e, _ in res], [ok for _, ok in res]
    episodes, reached, names = metrics.best_reaching(e2x, hit)
    return {"episodes": episodes.tolist(), "reached": reached.tolist(), "rows": names,
            "bound_seeds": int((~reached).sum())}


def summarise(sc: Scenario, runs: list[dict]) -> dict:
    """Per row: start/final J, success rate, log₁₀ cost ratio, episodes to 2·J*, falls; per row with
    a source: paired comparisons with the best no-source row of each seed (:func:`best_no_source`),
    the model-based rows and, where they ran, the control and π*_S as it is. Every entry is
    ``{mean, ci95, median, n}``."""
    js = np.array([r["j_star"] for r in runs])
    rows = list(runs[0]["rows"])
    out_rows, comparisons = {}, {}
    lcr0 = {}
    j0 = {}
    e2x_by_row = {}
    for row in rows:
        recs = [r["rows"][row] for r in runs]
        start = np.array([x["curve"][x["episodes"].index(x["start_episodes"])] for x in recs])
        final = np.array([x["curve"][-1] for x in recs])
        e2x = [metrics.episodes_to_threshold(x["episodes"], x["curve"], 2.0 * j) for x, j in zip(recs, js)]
        lcr0[row] = metrics.log_cost_ratio(start, js)
        e2x_by_row[row] = np.array([e for e, _ in e2x])
        j0[row] = start
        out_rows[row] = {
            "start": metrics.mean_ci(start), "final": metrics.mean_ci(final),
            "start_episodes": int(max(x["start_episodes"] for x in recs)),
            "budget_episodes": int(max(x["episodes"][-1] for x in recs)),
            "success_rate": {"start": metrics.mean_ci([x["success"][0] for x in recs]),
                             "end": metrics.mean_ci([x["success"][1] for x in recs])},
            "log_cost_ratio": {"start": metrics.mean_ci(lcr0[row]),
                               "end": metrics.mean_ci(metrics.log_cost_ratio(final, js))},
            "episodes_to_2x": {**metrics.mean_ci([e for e, _ in e2x]), "reached": int(sum(ok for _, ok in e2x))},
            "failed_seeds": sum(r["rows"][row].get("failed", False) for r in runs),
            "wall_time": float(sum(x.get("wall_time", 0.0) for x in recs)),
        }
        maps = [x["mapping"] for x in recs if "mapping" in x]
        if maps and "distance_to_oracle" in maps[0]:
            out_rows[row]["distance_to_oracle"] = metrics.mean_ci([m["distance_to_oracle"] for m in maps])
            out_rows[row]["cross_procrustes"] = metrics.mean_ci([m["cross_procrustes"] for m in maps])
        if any("timings" in x for x in recs):
            out_rows[row]["align_time"] = metrics.mean_ci([x.get("timings", {}).get("align", 0.0) for x in recs])
        if all("falls" in x for x in recs):
            out_rows[row]["falls"] = {k: metrics.mean_ci([x["falls"][k] for x in recs]) for k in ("to_first", "total")}
    best = best_no_source(runs, rows)
    best_summary = None
    if best is not None:
        e = np.array(best["episodes"])
        best_summary = {"episodes_to_2x": {**metrics.mean_ci(e), "reached": int(sum(best["reached"]))},
                        "rows": best["rows"], "bound_seeds": best["bound_seeds"],
                        "times_best": {r: best["rows"].count(r) for r in NO_SOURCE_ROWS if r in best["rows"]}}
        falls = [runs[i]["rows"][r].get("falls") for i, r in enumerate(best["rows"]) if r is not None]
        if falls and all(f is not None for f in falls):
            best_summary["falls"] = {k: metrics.mean_ci([f[k] for f in falls]) for k in ("to_first", "total")}
    for row in rows:
        if row in BASELINE_ROWS:
            continue
        c = {}
        if "control" in rows:
            c["vs_control"] = metrics.paired_ci(lcr0["control"], lcr0[row])
        if best is not None:
            # episodes to 2·J*: the best no-source row of each seed minus this row (> 0: saved); in
            # the seeds where no no-source row reached, a lower bound (bound_seeds)
            c["vs_best_baseline"] = {**metrics.paired_ci(best["episodes"], e2x_by_row[row]),
                                     "bound_seeds": best["bound_seeds"]}
        for m in MODEL_ROWS:
            if m in rows:
                # episodes to 2·J*: the model-based row minus this row (> 0: this row got there sooner)
                c[f"vs_{m}"] = metrics.paired_ci(e2x_by_row[m], e2x_by_row[row])
        if "source_as_is" in rows:
            c["vs_source_as_is"] = metrics.paired_ci(lcr0[row], lcr0["source_as_is"])
        if "oracle" in rows and "control" in rows:
            rf = metrics.realised_fraction(j0[row], j0["control"], j0["oracle"])
            c["realised_fraction"] = metrics.mean_ci(rf[np.isfinite(rf)]) if np.isfinite(rf).any() else \
                {"mean": float("nan"), "ci95": float("nan"), "median": float("nan"), "n": 0}
        comparisons[row] = c
    return {
        "kind": sc.kind, "source": sc.source.system, "target": sc.target.system, "seeds": len(runs),
        "j_star": float(js.mean()), "default_aligner": sc.transfer.aligner["name"],
        "default_row": DEFAULT_ROW, "default_line8": {**DEFAULT_LINE8, **(sc.default or {})},
        "line8_curriculum": list(line8_config(sc).init_horizons), "rows": out_rows, "comparisons": comparisons,
        "best_no_source": best_summary,
        "failures": {row: sum(row in r["failures"] for r in runs) for row in rows},
    }
