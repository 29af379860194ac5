"""The paper's experiment suite, in-process: scenarios from ``config/experiments/*.yaml``, MAXDT-PG
against policy-gradient baselines on the same budget and seeds, statistics, CSV/JSON and plots."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.config import ConfigError, from_dict, load_yaml, merge
from ..core.env import InProcessEnv, LockstepGroup
from ..core.lqr import lqr_policy
from ..core.align import Traces, aligner_names
from ..core.pg import PGConfig, evaluate, policy_gradient, rollout
from ..core.policy import LinearGaussianPolicy
from ..core.systems import System, make_system
from ..core.transfer import (DEFAULT_CURRICULA, TransferConfig, ideal_reflection, initial_policy, null_mapping,
                             reference_mapping, rng_streams, run_maxdt, sample_traces, trace_points)
from ..core import metrics

__all__ = [
    "TaskSpec", "SourcePolicySpec", "EvalSpec", "Scenario", "SCENARIO_DIR", "SCENARIOS",
    "load_scenario", "scenario_path", "config_dirs", "source_policy", "train_source_policy", "run_seed", "summarise", "run_suite",
]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "config" / "experiments"
#: rows without a mapping (PG baselines), then the reference rows; aligner rows go between
BASELINE_ROWS = ("random", "zero", "budget_matched", "control")
REFERENCE_ROWS = ("oracle", "ideal")
#: every row of a table, in order, for a scenario whose only aligner is the default ``uma``
ROWS = BASELINE_ROWS + ("uma",) + REFERENCE_ROWS
#: rows whose θ_T⁽⁰⁾ comes from a mapping (compared with the control)
SCENARIOS = ("sm_to_sm", "cp_to_cp", "3cp_to_3cp", "qr_to_qr", "sm_to_cp", "cp_to_3cp", "cp_to_qr")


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

    def build(self) -> System:
        kw = {k: v for k, v in asdict(self).items() if k not in ("system", "params") and v is not None}
        return make_system(self.system, params=self.params, **kw)


@dataclass
class SourcePolicySpec:
    """How π*_S is obtained: policy gradient from θ = 0 (default) with a horizon curriculum, or LQR."""

    method: str = "pg"
    sigma: float = 1.0
    seed: int = 0
    pg: PGConfig = field(default_factory=lambda: PGConfig(iterations=40, rollouts=100, step_size=1.0))
    horizons: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.method not in ("pg", "lqr"):
            raise ConfigError(f"source_policy.method: expected 'pg' or 'lqr', got {self.method!r}")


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

    def row_names(self) -> list[str]:
        """The rows of this scenario's table, in order: baselines, aligners, references."""
        if self.rows:
            return list(self.rows)
        aligners = [self.transfer.aligner["name"]] + [a for a in self.aligners if a != self.transfer.aligner["name"]]
        return list(BASELINE_ROWS) + aligners + list(self.mapping_files) + list(REFERENCE_ROWS)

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
    return sc


# ----------------------------------------------------------------------------- source policy

def _cache_dir() -> Path:
    root = os.environ.get("MAXDT_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")),
                                                        "maxdt_ros")
    return Path(root) / "source_policies"


def train_source_policy(env, spec: SourcePolicySpec, callback=None, *, rng: np.random.Generator | None = None,
                        resume: Sequence | None = None) -> tuple[LinearGaussianPolicy, list]:
    """π*_S by policy gradient from θ = 0 over the horizon curriculum ``spec.horizons`` (or LQR).

    ``env`` is any batched environment (in-process or a simulator node). ``callback(stage, it,
    result)`` sees every iteration. Returns the policy and the PG history of each stage.

    ``rng``: the training generator (default: a new one from ``spec.seed``); pass your own to save
    its state from ``callback``. ``resume``: the :class:`~maxdt_ros.core.pg.PGResult` of each stage
    as ``callback`` last saw it (the finished stages, then the current one, as
    :meth:`~maxdt_ros.core.pg.PGResult.from_checkpoint` gives them back), with ``rng`` in its state
    of that moment: training continues there and ends with the uninterrupted run's numbers.
    """
    system = env.system
    if spec.method == "lqr":
        return lqr_policy(system, spec.sigma), []
    horizons = list(spec.horizons or [system.horizon])
    resume = list(resume or [])
    if len(resume) > len(horizons):
        raise ValueError(f"resume: {len(resume)} stages for a curriculum of {len(horizons)}")
    if resume and rng is None:
        raise ValueError("resume needs the generator in its checkpointed state (rng=)")
    rng = np.random.default_rng(spec.seed) if rng is None else rng
    pol = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, spec.sigma)
    history = []
    for stage, h in enumerate(horizons):
        cfg = PGConfig(**{**spec.pg.__dict__, "horizon": min(h, system.horizon)})
        cb = (lambda it, res, stage=stage: callback(stage, it, res)) if callback else None
        # a finished stage's resume only appends its final θ (no rollouts, the generator untouched)
        res = policy_gradient(env, pol, cfg, rng, callback=cb, resume=resume[stage] if stage < len(resume) else None)
        history.append(res)
        pol = res.policy
    return pol, history


def source_policy(sc: Scenario, cache: bool = True, log=print) -> tuple[LinearGaussianPolicy, dict]:
    """π*_S for the scenario, trained once and cached by a hash of the source task and settings."""
    system = sc.source.build()
    spec = {"task": asdict(sc.source), "policy": asdict(sc.source_policy), "version": 1}
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    env = InProcessEnv(system)
    starts = system.sample_start(np.random.default_rng(sc.evaluation.seed + 1), sc.evaluation.starts)
    j_lqr = evaluate(env, lqr_policy(system, sc.source_policy.sigma), starts)
    path = _cache_dir() / f"{system.name}-{key}.npz"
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


# ----------------------------------------------------------------------------- one seed

def line8_config(sc: Scenario) -> TransferConfig:
    """The scenario's transfer config with line 8's curriculum filled in (the scenario's, else the
    one the target system needs: :data:`~maxdt_ros.core.transfer.DEFAULT_CURRICULA`)."""
    cfg = sc.transfer
    if cfg.init_horizons:
        return cfg
    h = DEFAULT_CURRICULA.get(sc.target.system, ())
    return replace(cfg, init_horizons=tuple(x for x in h if x <= sc.target.build().horizon))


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
    succ = [float(metrics.success(tsys, rollout(tenv, p, eval_starts, None, None).states).mean()) for p in (first, last)]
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
    random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, cfg.sigma,
                                                rng_streams(seed)["random_init"], cfg.random_scale)
    probe = InProcessEnv(tsys)
    star = lqr_policy(tsys, cfg.sigma)
    j_star = evaluate(probe, star, eval_starts)
    j_random = evaluate(probe, random_policy, eval_starts)
    out: dict[str, Any] = {"seed": seed, "j_star": j_star, "theta_star": star.theta.tolist(), "rows": {},
                           "failures": {}, "line8_episodes": line8_episodes}
    src_states, tgt_states = _bag_traces(sc)
    group = LockstepGroup(tsys) if lockstep else None
    envs = {row: (group.env() if group else InProcessEnv(tsys), InProcessEnv(ssys)) for row in rows}

    def one(row):
        tenv, senv = envs[row]
        t0 = time.perf_counter()
        rngs = rng_streams(seed)
        try:
            try:
                with np.errstate(over="ignore", invalid="ignore"):
                    rec = _run_row(row, sc, cfg, senv, tenv, pi_s, seed, rngs, eval_starts, random_policy,
                                   j_random, line8_episodes, src_states, tgt_states)
                failure = None
            except ValueError as exc:
                # a mapping that cannot produce θ_T⁽⁰⁾ (diverging reflections) is a failed row: it
                # keeps the random θ (so it still counts against the others) and says why
                failure = str(exc)
                res = policy_gradient(tenv, random_policy, cfg.improve, rngs["improve"], eval_starts=eval_starts)
                rec = _row_record(tenv, res.eval_returns, line8_episodes, cfg.improve.rollouts, eval_starts,
                                  random_policy, res.policy, {"failed": True})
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
        pol = random_policy if row == "random" else LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim, cfg.sigma)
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
    kw: dict[str, Any] = {}
    spent = line8_episodes
    if row == "control":
        kw["mapping"] = null_mapping(ssys.state_dim, tsys.state_dim)
    elif row == "oracle":
        kw["mapping"] = oracle_mapping(sc, ssys, tsys)
    elif row in sc.mapping_files:
        from ..core.mapping import InterStateMapping

        kw["mapping"] = InterStateMapping.load(sc.mapping_files[row])
    elif row == "ideal":
        kw["mapping"] = null_mapping(ssys.state_dim, tsys.state_dim)
        kw["reflected"] = ideal_reflection(tenv, cfg.sigma)
    else:  # an aligner: the default one (``transfer``) or ``aligner:<name>``
        name = _aligner_of(row, cfg)
        run_cfg = cfg if name == cfg.aligner["name"] else replace(cfg, aligner={"name": name, **sc.aligners.get(name, {})})
        kw.update(source_states=src_states, target_states=tgt_states)
        spent += cfg.n_target if tgt_states is None else 0
        cfg = run_cfg
    tr = run_maxdt(senv, tenv, pi_s, cfg, seed, eval_starts=eval_starts, **kw)
    rec = _row_record(tenv, tr.improve.eval_returns, spent, z, eval_starts, tr.initial_policy, tr.improve.policy,
                      {"tracking_cost_start": -tr.init.mean_returns[0], "tracking_cost_end": -tr.init.mean_returns[-1],
                       "timings": tr.timings})
    rec["episodes"] = [0] + rec["episodes"]
    rec["curve"] = [j_random] + rec["curve"]
    if row not in ("control", "ideal"):
        m = tr.mapping
        ref = oracle_mapping(sc, ssys, tsys) if (sc.oracle is not None or sc.kind == "same_domain") else None
        rec["mapping"] = {"chi_s": m.chi_s.tolist(), "aligner": m.metadata.get("aligner"),
                          "procrustes_within": float(m.metadata.get("procrustes", float("nan")))}
        if ref is not None:
            src = sample_traces(senv, pi_s, cfg.n_source, rng_streams(seed)["source_traces"], cfg.source_trace_horizon)
            rec["mapping"]["distance_to_oracle"] = metrics.scalar_distance(m.chi_s, ref.chi_s)
            rec["mapping"]["cross_procrustes"] = metrics.cross_domain_procrustes(m, ref, trace_points(src.states))
    return rec


def _aligner_of(row: str, cfg: TransferConfig) -> str:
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


def _run_seed_job(args):
    sc, seed, theta, sigma = args
    return sc.name, run_seed(sc, seed, LinearGaussianPolicy(np.asarray(theta), sigma))


def summarise(sc: Scenario, runs: list[dict]) -> dict:
    """Per row: start/final J, success rate, log₁₀ cost ratio, episodes to 2·J*; per mapping row:
    paired comparisons with the control at iteration 0. Every entry is ``{mean, ci95, median, n}``."""
    js = np.array([r["j_star"] for r in runs])
    rows = list(runs[0]["rows"])
    out_rows, comparisons = {}, {}
    lcr0 = {}
    j0 = {}
    for row in rows:
        recs = [r["rows"][row] for r in runs]
        start = np.array([x["curve"][x["episodes"].index(x["start_episodes"])] for x in recs])
        final = np.array([x["curve"][-1] for x in recs])
        e2x = [metrics.episodes_to_threshold(x["episodes"], x["curve"], 2.0 * j) for x, j in zip(recs, js)]
        lcr0[row] = metrics.log_cost_ratio(start, js)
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
    if "control" in rows:
        for row in rows:
            if row in BASELINE_ROWS:
                continue
            c = {"vs_control": metrics.paired_ci(lcr0["control"], lcr0[row])}
            if "oracle" in rows:
                rf = metrics.realised_fraction(j0[row], j0["control"], j0["oracle"])
                c["realised_fraction"] = metrics.mean_ci(rf[np.isfinite(rf)]) if np.isfinite(rf).any() else \
                    {"mean": float("nan"), "ci95": float("nan"), "median": float("nan"), "n": 0}
            comparisons[row] = c
    return {
        "kind": sc.kind, "source": sc.source.system, "target": sc.target.system, "seeds": len(runs),
        "j_star": float(js.mean()), "default_aligner": sc.transfer.aligner["name"],
        "line8_curriculum": list(line8_config(sc).init_horizons), "rows": out_rows, "comparisons": comparisons,
        "failures": {row: sum(row in r["failures"] for r in runs) for row in rows},
    }


# ----------------------------------------------------------------------------- the suite

def run_suite(names: list[str], *, seeds: int | None = None, quick: bool = False, out: Path,
              jobs: int = 1, sweep: bool = True, procrustes_study: bool = True, first_seed: int = 0,
              log=print) -> dict:
    """Run the scenarios, write ``results.json``, ``curves.csv`` and the plots into ``out``."""
    from . import plots, studies

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenarios = [load_scenario(n, quick=quick) for n in names]
    policies = {}
    for sc in scenarios:
        log(f"[{sc.name}] source policy ({sc.source_policy.method}) ...")
        policies[sc.name] = source_policy(sc, log=log)
        info = policies[sc.name][1]
        log(f"[{sc.name}] π*_S return {info['return']:.4g} (LQR {info['lqr_return']:.4g}, ratio {info['ratio_to_lqr']:.3f})")
    jobs_list = []
    for sc in scenarios:
        n = seeds if seeds is not None else sc.seeds
        pol = policies[sc.name][0]
        jobs_list += [(sc, s, pol.theta.tolist(), pol.sigma.tolist()) for s in range(first_seed, first_seed + n)]
    runs: dict[str, list[dict]] = {sc.name: [] for sc in scenarios}
    done = 0
    t_runs0 = time.perf_counter()

    def collect(name, r):
        nonlocal done
        done += 1
        runs[name].append(r)
        note = "".join(f"  {row} FAILED: {msg}" for row, msg in r["failures"].items())
        starts = "  ".join(f"{row} {_start_of(rec):.3g}" for row, rec in r["rows"].items())
        log(f"[{name}] seed {r['seed']}: J(θ0) {starts}  J* {r['j_star']:.3g}  "
            f"({done}/{len(jobs_list)}, {time.perf_counter() - t0:.0f} s){note}")

    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for name, r in ex.map(_run_seed_job, jobs_list):
                collect(name, r)
    else:
        for job in jobs_list:
            collect(*_run_seed_job(job))
    results: dict[str, Any] = {"scenarios": {}, "quick": quick, "first_seed": first_seed, "jobs": jobs,
                               "command": " ".join(["maxdt", *(_portable(a) for a in sys.argv[1:])])}
    for sc in scenarios:
        rs = sorted(runs[sc.name], key=lambda r: r["seed"])
        summary = summarise(sc, rs)
        summary["source_policy"] = policies[sc.name][1]
        summary["per_seed"] = [{**{k: v for k, v in r.items() if k != "rows"},
                                "rows": {row: {k: v for k, v in rec.items() if k not in ("episodes", "curve")}
                                         for row, rec in r["rows"].items()}} for r in rs]
        results["scenarios"][sc.name] = summary
        runs[sc.name] = rs
    t_runs = time.perf_counter() - t_runs0
    _write_curves(out / "curves.csv", runs)
    plots.plot_suite(out, scenarios, runs, {sc.name: sc.transfer.aligner['name'] for sc in scenarios})
    if sweep:
        results["sample_sweep"] = studies.sample_sweep(out, quick=quick, jobs=jobs, log=log,
                                                       seeds=2 if quick else 5, first_seed=first_seed)
    if procrustes_study:
        results["procrustes_study"] = studies.procrustes_study(out, quick=quick, jobs=jobs, log=log, seed=first_seed)
    results["wall_time"] = time.perf_counter() - t0
    results["throughput"] = _throughput(scenarios, runs, t_runs)
    (out / "results.json").write_text(json.dumps(results, indent=2, allow_nan=True))
    log(f"wrote {out / 'results.json'} in {results['wall_time']:.0f} s")
    return results


def _throughput(scenarios, runs, wall: float, batch: int = 1024) -> dict:
    """The scenarios' env-steps/s (all rows, both domains, per wall second of the seed runs) beside the
    raw batched step rate of each target system at ``batch`` rows, measured now on this machine."""
    steps = sum(r.get("env_steps", 0) for rs in runs.values() for r in rs)
    raw = {}
    for sc in scenarios:
        system = sc.target.build()
        if system.name in raw:
            continue
        s = system.sample_start(np.random.default_rng(0), batch)
        a = np.zeros((batch, system.action_dim))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < 0.5:
            system.step_unchecked(s, a)
            n += 1
        raw[system.name] = batch * n / (time.perf_counter() - t0)
    return {"env_steps": int(steps), "seed_runs_wall_time": wall, "env_steps_per_s": steps / wall if wall else 0.0,
            "raw_step_rate_at_batch": batch, "raw_env_steps_per_s_one_core": raw}


def _start_of(rec: dict) -> float:
    return rec["curve"][rec["episodes"].index(rec["start_episodes"])]


def _portable(arg: str) -> str:
    """A command-line argument without this machine's home or temp folders in it."""
    p = Path(arg)
    if p.is_absolute():
        try:
            return str(p.relative_to(Path.cwd()))
        except ValueError:
            return p.name if p.exists() else arg
    return arg


def _write_curves(path: Path, runs: dict[str, list[dict]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "seed", "row", "target_episodes", "return"])
        for name, rs in runs.items():
            for r in rs:
                for row, rec in r["rows"].items():
                    for e, v in zip(rec["episodes"], rec["curve"]):
                        w.writerow([name, r["seed"], row, e, repr(float(v))])
