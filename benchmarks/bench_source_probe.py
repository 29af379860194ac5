"""π*_S first: run the source policy as it is on a few line-3 starts before any trace, keep it if it
holds, else the default transfer; against the default alone, on dev seeds and dev task variants.

A measurement for the next default (issue 22), not a mode of the package: it composes the core's
pieces as such a default would. Per task and seed, π*_S (deterministic) runs on the first ``k`` of
the seed's line-3 start states on the target (k target episodes; its falls counted as the suite
counts them, ``metrics.FallCounter``). Kept when every one of them succeeds (on the true state:
``metrics.success``); then the first policy is π*_S after k episodes and no alignment trace is drawn.
Otherwise the default row's line 8 runs as the suite runs it (``suite.row_config`` of the default
row, ``transfer.run_maxdt`` without improvement), after the k probe episodes. Reported per task:
seeds kept, the first policy's median log₁₀ J/J* and success on the evaluation starts, seeds within
2·J*, median episodes and median falls before the first policy; the same for the default alone.
Same-domain tasks only (π*_S as it is needs the target's dims).

    python benchmarks/bench_source_probe.py [--tasks sm_to_sm,cp_to_cp_real_delay2] [--seeds 1000-1007] [--k 1,3,5]

Seeds default to 1000-1007 and the tasks to the same-domain nominal scenarios and every same-domain
dev variant of ``bench_default_row.VARIANTS``; the reported seeds (100-109) and the shipped
``*_real`` levels are never used. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_default_row import VARIANTS, _seeds, dev_tasks, quietly  # noqa: E402
from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.pg import bounded_reward, evaluate, rollout  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.transfer import rng_streams, run_maxdt  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402

SAME_DOMAIN = ("sm_to_sm", "cp_to_cp", "qr_to_qr", "3cp_to_3cp", "cp_to_cp_remapped", "qr_to_qr_remapped")


def _first_policy(env, tsys, p, es, js) -> tuple[float, float]:
    return (float(metrics.log_cost_ratio(evaluate(env, p, es), js)),
            float(metrics.success(tsys, rollout(env, p, es, None, None)).mean()))


def run_task(scenario: str, overrides: dict | None, seeds: list[int], ks: list[int]) -> dict | None:
    sc = suite.load_scenario(scenario, overrides=overrides)
    if not sc.same_dims():
        return None
    tsys, ssys = sc.target.build(), sc.source.build()
    env, senv = InProcessEnv(tsys), InProcessEnv(ssys)
    es = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    js = evaluate(env, suite.reference(sc, tsys, log=lambda *a: None)[0], es)
    pi_s, _ = suite.source_policy(sc, log=lambda *a: None)
    cfg = suite.row_config(sc, suite.line8_config(sc), suite.DEFAULT_ROW)
    src = LinearGaussianPolicy(pi_s.theta, pi_s.sigma, pi_s.features)
    src_first = _first_policy(env, tsys, src, es, js)
    default, probes = [], {k: [] for k in ks}
    for seed in seeds:
        counter = metrics.FallCounter(InProcessEnv(tsys), es)
        try:
            tr = run_maxdt(senv, counter, pi_s, cfg, seed, improve=False)
            spent = int(sum(tr.episodes.values()))
            d = (*_first_policy(env, tsys, tr.initial_policy, es, js), spent, counter.summary(spent)["to_first"])
        except ValueError:
            d = (float("inf"), 0.0, cfg.n_target, counter.summary(cfg.n_target)["to_first"])
        default.append(d)
        starts = tsys.sample_start(rng_streams(seed)["start_states"], cfg.m)  # the line-3 starts, as run_maxdt
        for k in ks:
            probe = metrics.FallCounter(InProcessEnv(tsys), es)
            ro = rollout(probe, src, starts[:k], None, None, bounded_reward(probe))
            fell = int(probe.falls().sum())
            if float(metrics.success(tsys, ro).min()) >= 1.0:
                probes[k].append((*src_first, k, fell, True))
            else:
                probes[k].append((d[0], d[1], k + d[2], fell + d[3], False))

    def summary(rows) -> dict:
        a = np.array([r[:4] for r in rows], dtype=float)
        return {"lcr0": [round(v, 3) for v in a[:, 0]], "median_lcr0": float(np.median(a[:, 0])),
                "success0": float(a[:, 1].mean()), "within_2x": int((a[:, 0] <= np.log10(2.0)).sum()),
                "episodes_median": float(np.median(a[:, 2])), "falls_to_first_median": float(np.median(a[:, 3])),
                "falls_to_first": [int(v) for v in a[:, 3]]}

    out = {"source_as_is": {"lcr0": round(src_first[0], 3), "success0": src_first[1]}, "default": summary(default)}
    for k in ks:
        out[f"probe_{k}"] = {**summary(probes[k]), "kept": int(sum(r[4] for r in probes[k]))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(SAME_DOMAIN + tuple(VARIANTS)))
    ap.add_argument("--seeds", default="1000-1007")
    ap.add_argument("--k", default="1,3,5", help="probe sizes: line-3 starts π*_S runs on before any trace")
    args = ap.parse_args()
    seeds = _seeds(args.seeds)
    try:
        ks = [int(k) for k in args.k.split(",") if k]
    except ValueError:
        ap.error(f"--k: comma-separated positive integers, got {args.k!r}")
    if not ks or min(ks) < 1:
        ap.error(f"--k: comma-separated positive integers, got {args.k!r}")
    t0 = time.perf_counter()
    out = {"seeds": seeds, "k": ks, "tasks": {}}
    for label, scenario, over in dev_tasks(args.tasks, ap.error):
        res = quietly(run_task, scenario, over, seeds, ks)
        if res is None:
            continue
        out["tasks"][label] = res
        print(f"{label}: default {res['default']['median_lcr0']:.2f} ({res['default']['within_2x']}/{len(seeds)}, "
              f"{res['default']['episodes_median']:g} ep, falls {res['default']['falls_to_first_median']:g}); "
              + "; ".join(f"probe {k}: kept {res[f'probe_{k}']['kept']}, {res[f'probe_{k}']['median_lcr0']:.2f} "
                          f"({res[f'probe_{k}']['within_2x']}/{len(seeds)}, {res[f'probe_{k}']['episodes_median']:g} ep, "
                          f"falls {res[f'probe_{k}']['falls_to_first_median']:g})" for k in ks),
              file=sys.stderr, flush=True)
    out["wall_time"] = time.perf_counter() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
