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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.config import ConfigError, from_dict, load_yaml, merge
from ..core.env import InProcessEnv
from ..core.lqr import lqr_policy
from ..core.pg import PGConfig, evaluate, policy_gradient
from ..core.policy import LinearGaussianPolicy
from ..core.systems import System, make_system
from ..core.transfer import TransferConfig, null_mapping, rng_streams, run_maxdt
from ..core import metrics

__all__ = [
    "TaskSpec", "SourcePolicySpec", "EvalSpec", "Scenario", "SCENARIO_DIR", "SCENARIOS",
    "load_scenario", "scenario_path", "config_dirs", "source_policy", "train_source_policy", "run_seed", "summarise", "run_suite",
]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "config" / "experiments"
#: the learning curves of one seed
CURVES = ("transfer", "goal_tracking", "baseline_random", "baseline_zero")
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

    def __post_init__(self) -> None:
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

def run_seed(sc: Scenario, seed: int, pi_s: LinearGaussianPolicy) -> dict:
    """MAXDT-PG and both baselines for one seed; returns curves and per-seed numbers."""
    ssys, tsys = sc.source.build(), sc.target.build()
    senv, tenv = InProcessEnv(ssys), InProcessEnv(tsys)
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    cfg = sc.transfer
    t0 = time.perf_counter()
    rngs = rng_streams(seed)
    failure = None
    src_states, tgt_states = _bag_traces(sc)
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            tr = run_maxdt(senv, tenv, pi_s, cfg, seed, eval_starts=eval_starts, source_states=src_states,
                           target_states=tgt_states)
        theta0, transfer_curve = tr.initial_policy, tr.improve.eval_returns
    except ValueError as exc:
        # A transfer that cannot produce θ_T⁽⁰⁾ (diverging reflections) is recorded as failed and
        # learns from its random initial policy, so the seed still counts against the baseline.
        failure = str(exc)
        tr = None
        theta0 = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, cfg.sigma, rng_streams(seed)["random_init"],
                                             cfg.random_scale)
        transfer_curve = policy_gradient(tenv, theta0, cfg.improve, rngs["improve"], eval_starts=eval_starts).eval_returns
    t_transfer = time.perf_counter() - t0
    # Control: the same Algorithm 1 run (same seed, start states, noise) with χ_S = 0, i.e.
    # tracking the goal; the gap between this and the transfer is what the mapping contributes.
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            ctrl = run_maxdt(senv, tenv, pi_s, cfg, seed, eval_starts=eval_starts,
                             mapping=null_mapping(ssys.state_dim, tsys.state_dim))
        control_curve = ctrl.improve.eval_returns
    except ValueError:
        control_curve = [float("nan")] * (cfg.improve.iterations + 1)
    random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, cfg.sigma,
                                                rng_streams(seed)["random_init"], cfg.random_scale)
    base_rand = policy_gradient(tenv, random_policy, cfg.improve, rngs["baseline"], eval_starts=eval_starts)
    zero = LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim, cfg.sigma)
    base_zero = policy_gradient(tenv, zero, cfg.improve, rng_streams(seed)["baseline"], eval_starts=eval_starts)
    star = lqr_policy(tsys, cfg.sigma)
    j_star = evaluate(tenv, star, eval_starts)
    return {
        "seed": seed,
        "transfer": transfer_curve,
        "goal_tracking": control_curve,
        "failure": failure,
        "baseline_random": base_rand.eval_returns,
        "baseline_zero": base_zero.eval_returns,
        "j_star": j_star,
        "theta0": theta0.theta.tolist(),
        "theta_star": star.theta.tolist(),
        "theta_distance": float(np.linalg.norm(theta0.theta - star.theta)),
        "procrustes": float(tr.mapping.metadata.get("procrustes", float("nan"))) if tr else float("nan"),
        "tracking_cost_start": -tr.init.mean_returns[0] if tr and tr.init.mean_returns else float("nan"),
        "tracking_cost_end": -tr.init.mean_returns[-1] if tr and tr.init.mean_returns else float("nan"),
        "init_target_episodes": (len(tr.init.mean_returns) * cfg.m * cfg.init_repeats if tr else 0) + cfg.n_target,
        "timings": {**(tr.timings if tr else {}), "transfer_total": t_transfer},
    }


def _bag_traces(sc: Scenario) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Phase I traces from the scenario's bags (None where it names none)."""
    out = []
    for bag, role, n, system in ((sc.source_bag, "source_optimal", sc.transfer.n_source, sc.source.system),
                                 (sc.target_bag, "target_random", sc.transfer.n_target, sc.target.system)):
        if bag is None:
            out.append(None)
            continue
        from .. import bags

        out.append(bags.read_traces(bag, role, system=system, max_traces=n).states)
    return out[0], out[1]


def _run_seed_job(args):
    sc, seed, theta, sigma = args
    return sc.name, run_seed(sc, seed, LinearGaussianPolicy(np.asarray(theta), sigma))


def summarise(sc: Scenario, runs: list[dict]) -> dict:
    """Jumpstart, AUC ratio, final returns and gap closed, as means with 95% CIs over seeds."""
    tr = np.array([r["transfer"] for r in runs])
    br = np.array([r["baseline_random"] for r in runs])
    bz = np.array([r["baseline_zero"] for r in runs])
    gt = np.array([r["goal_tracking"] for r in runs])
    js = np.array([r["j_star"] for r in runs])
    return {
        "kind": sc.kind,
        "source": sc.source.system,
        "target": sc.target.system,
        "seeds": len(runs),
        "jumpstart": metrics.mean_ci(tr[:, 0] - br[:, 0]),
        "jumpstart_vs_zero": metrics.mean_ci(tr[:, 0] - bz[:, 0]),
        "auc_ratio": metrics.auc_ratio(tr, br),
        "auc_ratio_vs_zero": metrics.auc_ratio(tr, bz),
        "jumpstart_vs_goal_tracking": metrics.mean_ci(tr[:, 0] - gt[:, 0]),
        "auc_ratio_vs_goal_tracking": metrics.auc_ratio(tr, gt),
        "gap_closed_goal_tracking": metrics.mean_ci(metrics.gap_closed(gt[:, 0], br[:, 0], js)),
        "final": {"transfer": metrics.mean_ci(tr[:, -1]), "baseline": metrics.mean_ci(br[:, -1]),
                  "baseline_zero": metrics.mean_ci(bz[:, -1]),
                  "goal_tracking": metrics.mean_ci(gt[:, -1]),
                  "difference": metrics.mean_ci(tr[:, -1] - br[:, -1])},
        "gap_closed": metrics.mean_ci(metrics.gap_closed(tr[:, 0], br[:, 0], js)),
        "j_star": float(js.mean()),
        "start": {"transfer": metrics.mean_ci(tr[:, 0]), "baseline": metrics.mean_ci(br[:, 0])},
        "procrustes": metrics.mean_ci(np.array([r["procrustes"] for r in runs])),
        "init_target_episodes": int(max(r["init_target_episodes"] for r in runs)),
        "failed_transfers": sum(r["failure"] is not None for r in runs),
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

    def collect(name, r):
        nonlocal done
        done += 1
        runs[name].append(r)
        note = f"  TRANSFER FAILED: {r['failure']}" if r["failure"] else ""
        log(f"[{name}] seed {r['seed']}: J_tr(0) {r['transfer'][0]:.4g}  J_rand(0) {r['baseline_random'][0]:.4g}  "
            f"final {r['transfer'][-1]:.4g} vs {r['baseline_random'][-1]:.4g}  J* {r['j_star']:.4g}  "
            f"({done}/{len(jobs_list)}, {time.perf_counter() - t0:.0f} s){note}")

    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for name, r in ex.map(_run_seed_job, jobs_list):
                collect(name, r)
    else:
        for job in jobs_list:
            collect(*_run_seed_job(job))
    results: dict[str, Any] = {"scenarios": {}, "quick": quick, "first_seed": first_seed,
                               "command": " ".join(sys.argv)}
    for sc in scenarios:
        rs = sorted(runs[sc.name], key=lambda r: r["seed"])
        summary = summarise(sc, rs)
        summary["source_policy"] = policies[sc.name][1]
        summary["per_seed"] = [{k: v for k, v in r.items() if k not in CURVES}
                               for r in rs]
        results["scenarios"][sc.name] = summary
        runs[sc.name] = rs
    _write_curves(out / "curves.csv", runs)
    plots.plot_suite(out, scenarios, runs)
    if sweep:
        results["sample_sweep"] = studies.sample_sweep(out, quick=quick, jobs=jobs, log=log,
                                                       seeds=2 if quick else 5, first_seed=first_seed)
    if procrustes_study:
        results["procrustes_study"] = studies.procrustes_study(out, quick=quick, jobs=jobs, log=log, seed=first_seed)
    results["wall_time"] = time.perf_counter() - t0
    (out / "results.json").write_text(json.dumps(results, indent=2, allow_nan=True))
    log(f"wrote {out / 'results.json'} in {results['wall_time']:.0f} s")
    return results


def _write_curves(path: Path, runs: dict[str, list[dict]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "seed", "method", "iteration", "return"])
        for name, rs in runs.items():
            for r in rs:
                for method in CURVES:
                    for i, v in enumerate(r[method]):
                        w.writerow([name, r["seed"], method, i, repr(float(v))])
