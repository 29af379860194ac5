"""The experiment suite's driver: every scenario's seeds (in worker processes), the studies, and
the files (``results.json``, ``curves.csv``, the figures). The scenarios and one seed's rows are
:mod:`.suite`; the studies :mod:`.studies`; this module is the only one that uses all of them."""

from __future__ import annotations

import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..core.policy import LinearGaussianPolicy
from . import plots, studies
from .suite import load_scenario, run_seed, source_policy, summarise

__all__ = ["run_suite"]


def run_suite(names: list[str], *, seeds: int | None = None, quick: bool = False, out: Path,
              jobs: int = 1, sweep: bool = True, procrustes_study: bool = True, first_seed: int = 0,
              log=print) -> dict:
    """Run the scenarios, write ``results.json``, ``curves.csv`` and the plots into ``out``."""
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
    # one line: indented, every per-seed θ and curve number took its own line (2.4 MB for the full suite)
    (out / "results.json").write_text(json.dumps(results, allow_nan=True) + "\n")
    log(f"wrote {out / 'results.json'} in {results['wall_time']:.0f} s")
    return results


def _run_seed_job(args):
    sc, seed, theta, sigma = args
    return sc.name, run_seed(sc, seed, LinearGaussianPolicy(np.asarray(theta), sigma))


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
