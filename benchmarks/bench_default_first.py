"""The default row's first policy under candidate line 8s, on dev seeds and dev task variants (JSON).

Cheap companion of ``bench_default_row.py``: no improvement phase and no PG baselines, only what
each line 8 hands the improvement phase and the target episodes it spent to get there. Per task
and candidate: the first policy's log₁₀ J/J* per seed, its success (on the true state), the
episodes spent, how many seeds start within 2·J*, and which candidate the selection kept.

    python benchmarks/bench_default_first.py [--tasks cp_to_cp,cp_to_cp_real_delay2] [--seeds 1000-1007]
                                             [--candidates mapped_source,arx_source_mapped,arx]

Seeds default to 1000-1007 and the tasks to the nominal scenarios' and every dev variant of
``bench_default_row.VARIANTS``; the reported seeds (100-109) and the shipped ``*_real`` levels are
never used to choose anything. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_default_row import CANDIDATES as ROW_CANDIDATES, VARIANTS, _seeds, dev_tasks, quietly  # noqa: E402
from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.pg import evaluate, rollout  # noqa: E402
from maxdt_ros.core.transfer import run_maxdt  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402

CANDIDATES = {**ROW_CANDIDATES,
              # the model_arx row's first policy (no source): the ARX LQR alone, no selection
              "arx": {"init_start": "arx", "init_method": "none", "candidates": [], "trace_policy": "zero"},
              "source_as_is": {"init_start": "source", "init_method": "none", "candidates": [], "trace_policy": "zero"}}
NOMINAL = ("sm_to_sm", "cp_to_cp", "qr_to_qr", "sm_to_cp", "cp_to_qr", "cp_to_cp_remapped", "qr_to_qr_remapped")


def run_task(scenario: str, overrides: dict | None, seeds: list[int], candidates: list[str]) -> dict:
    sc = suite.load_scenario(scenario, overrides=overrides)
    tsys, ssys = sc.target.build(), sc.source.build()
    env, senv = InProcessEnv(tsys), InProcessEnv(ssys)
    es = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    js = evaluate(env, suite.reference(sc, tsys, log=lambda *a: None)[0], es)
    pi_s, _ = suite.source_policy(sc, log=lambda *a: None)
    out = {}
    for c in candidates:
        line8 = CANDIDATES[c]
        if line8["init_start"] == "source" and not sc.same_dims():
            continue
        cfg = replace(suite.row_config(sc, suite.line8_config(sc), suite.DEFAULT_ROW), **line8)
        if "select_starts" not in line8:
            cfg = replace(cfg, select_starts=None)
        lcr, succ, spent, kept, checked = [], [], [], [], []
        for seed in seeds:
            try:
                tr = run_maxdt(senv, env, pi_s, cfg, seed, improve=False)
            except ValueError:
                lcr.append(float("inf")), succ.append(0.0), spent.append(cfg.n_target), kept.append("failed")
                continue
            p = tr.initial_policy
            lcr.append(float(metrics.log_cost_ratio(evaluate(env, p, es), js)))
            succ.append(float(metrics.success(tsys, rollout(env, p, es, None, None)).mean()))
            spent.append(int(sum(tr.episodes.values())))
            kept.append(tr.selection.get("chosen", line8["init_start"]))
            if "model_check" in tr.selection:
                checked.append(bool(tr.selection["model_check"]["valid"]))
        lc = np.array(lcr)
        out[c] = {"lcr0": [round(v, 3) for v in lcr], "median_lcr0": float(np.median(lc)),
                  "success0": float(np.mean(succ)), "episodes": int(np.median(spent)),
                  "within_2x": int((lc <= np.log10(2.0)).sum()), "kept": {k: kept.count(k) for k in set(kept)},
                  "model_valid": int(sum(checked)) if checked else None}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(NOMINAL + tuple(VARIANTS)))
    ap.add_argument("--seeds", default="1000-1007")
    ap.add_argument("--candidates", default="mapped_source,arx_source_mapped,arx_checked_1.5,arx_source_mapped_20,arx,"
                                            "source_as_is")
    args = ap.parse_args()
    seeds, cands = _seeds(args.seeds), [c for c in args.candidates.split(",") if c]
    unknown = [c for c in cands if c not in CANDIDATES]
    if unknown:
        ap.error(f"unknown candidate {unknown[0]!r}; known: {', '.join(CANDIDATES)}")
    t0 = time.perf_counter()
    out = {"seeds": seeds, "candidates": {c: CANDIDATES[c] for c in cands}, "tasks": {}}
    for label, scenario, over in dev_tasks(args.tasks, ap.error):
        out["tasks"][label] = quietly(run_task, scenario, over, seeds, cands)
        print(f"{label}: " + "; ".join(f"{c} {v['median_lcr0']:.2f} ({v['within_2x']}/{len(seeds)}, {v['episodes']} ep"
                                       + (f", model valid {v['model_valid']}" if v.get('model_valid') is not None else "") + ")"
                                       for c, v in out["tasks"][label].items()), file=sys.stderr, flush=True)
    out["wall_time"] = time.perf_counter() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
