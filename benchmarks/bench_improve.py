"""The improvement phase (lines 9-11) under candidate step rules, on dev seeds (JSON last).

For each scenario and dev seed: the target's own LQR (the ``ideal``-like start) and the default
row's first policy θ_T⁽⁰⁾ (:func:`maxdt_ros.experiments.suite.row_config`, no improvement) are
improved by PG with the scenario's ``improve`` block under each rule, as the suite runs it (its
``improve`` stream, its evaluation starts). Per rule and start: first -> final log₁₀ J/J*,
success first -> final, the worst per-seed change, environment steps and wall time.

    python benchmarks/bench_improve.py [--scenarios cp_to_cp,qr_to_qr] [--seeds 1000-1004]
                                       [--rules old,accept] [--quick] [--iterations N]
                                       [--starts ideal,default,mapped,source,zero]
                                       [--rule 'NAME={"sigma": 0.03}']

Seeds default to 1000-1004 (the reported seeds 100-109 choose nothing).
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

from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.pg import evaluate, policy_gradient, rollout  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.transfer import rng_streams, run_maxdt  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402

#: candidate rules: overrides of the scenario's improve block
RULES = {
    "old": {"method": "enac", "accept": 0, "step_size": 0.3},  # the rule before issue 23
    "chosen": {},  # the scenario's improve block as it is
    "accept": {"method": "enac", "accept": 10, "step_size": 0.3, "grow": 1.5},
    "accept5": {"method": "enac", "accept": 5, "step_size": 0.3, "grow": 1.5},
    "accept20": {"method": "enac", "accept": 20, "step_size": 0.3, "grow": 1.5},
    "accept_s3": {"method": "enac", "accept": 10, "step_size": 3.0, "grow": 2.0},
    "accept_reinforce": {"method": "reinforce", "accept": 10, "step_size": 0.3, "grow": 1.5},
    "npg": {"method": "npg", "accept": 10, "step_size": 0.3, "grow": 1.5},
    "npg_s1": {"method": "npg", "accept": 10, "step_size": 1.0, "grow": 1.5},
    "npg_s3": {"method": "npg", "accept": 10, "step_size": 3.0, "grow": 2.0},
    # the improvement's own exploration noise (PGConfig.sigma); sigma None: the line-8 σ (before it)
    "line8_sigma": {"sigma": None},
    "s03": {"sigma": 0.03},
    "s05": {"sigma": 0.05},
    "s07": {"sigma": 0.07},
    "s1": {"sigma": 0.1},
}

#: the default row's line 8 before the ARX candidate (the reported results' θ_T⁽⁰⁾: the mapped π*_S)
OLD_DEFAULT_LINE8 = {"init_start": "mapped", "init_method": "none", "candidates": ("source",), "trace_policy": "zero"}


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="cp_to_cp,qr_to_qr,sm_to_cp,3cp_to_3cp")
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--rules", default="old,chosen")
    ap.add_argument("--starts", default="ideal,default",
                    help="of ideal, default, zero (θ = 0), source (π*_S as it is), mapped (the mapped π*_S: "
                         "the default row before the ARX candidate)")
    ap.add_argument("--rule", action="append", default=[], metavar="NAME=JSON",
                    help="an extra rule: NAME={json overrides of the improve block}")
    ap.add_argument("--quick", action="store_true", help="the scenarios' quick settings")
    ap.add_argument("--iterations", type=int, default=None, help="improvement iterations (default: the scenario's)")
    ap.add_argument("--eval-starts", type=int, default=None)
    args = ap.parse_args(argv)
    for spec in args.rule:
        key, _, js = spec.partition("=")
        RULES[key] = json.loads(js)
    out = {}
    for name in args.scenarios.split(","):
        sc = suite.load_scenario(name, quick=args.quick)
        if args.eval_starts:
            sc.evaluation.starts = args.eval_starts
        pi_s, _ = suite.source_policy(sc, log=lambda *a: None)
        tsys, ssys = sc.target.build(), sc.source.build()
        cfg = suite.line8_config(sc)
        eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
        probe = InProcessEnv(tsys)
        star = suite.reference(sc, tsys, log=lambda *a: None)[0]  # the LQR; under conditions the best linear
        j_star = evaluate(probe, star, eval_starts)
        per = {}
        for seed in _seeds(args.seeds):
            starts = {}
            if "ideal" in args.starts:
                starts["ideal"] = star
            if "default" in args.starts:
                dcfg = suite.row_config(sc, cfg, suite.DEFAULT_ROW)
                tr = run_maxdt(InProcessEnv(ssys), InProcessEnv(tsys), pi_s, dcfg, seed, improve=False)
                starts["default"] = tr.initial_policy
            if "mapped" in args.starts:
                mcfg = replace(suite.row_config(sc, cfg, suite.DEFAULT_ROW), **OLD_DEFAULT_LINE8)
                tr = run_maxdt(InProcessEnv(ssys), InProcessEnv(tsys), pi_s, mcfg, seed, improve=False)
                starts["mapped"] = tr.initial_policy
            if "source" in args.starts:
                if pi_s.theta.shape == star.theta.shape:  # same-domain only
                    starts["source"] = star.with_theta(pi_s.theta)
            if "zero" in args.starts:
                starts["zero"] = LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim, cfg.sigma)
            for rule in args.rules.split(","):
                imp = replace(cfg.improve, **RULES[rule])
                if args.iterations is not None:
                    imp = replace(imp, iterations=args.iterations)
                for sname, pol in starts.items():
                    env = InProcessEnv(tsys)
                    t0 = time.perf_counter()
                    res = policy_gradient(env, pol, imp, rng_streams(seed)["improve"], eval_starts=eval_starts)
                    wall = time.perf_counter() - t0
                    lcr = metrics.log_cost_ratio(np.array([res.eval_returns[0], res.eval_returns[-1]]), j_star)
                    succ = [float(metrics.success(tsys, rollout(probe, p, eval_starts, None, None).states).mean())
                            for p in (pol, res.policy)]
                    per.setdefault(f"{rule}/{sname}", []).append(
                        {"seed": seed, "first": float(lcr[0]), "final": float(lcr[1]), "success": succ,
                         "env_steps": env.env_steps, "wall_s": wall,
                         "accepted": sum(res.accept["accepted"]) if res.accept else None})
                    print(f"{name} seed {seed} {rule}/{sname}: {lcr[0]:.4f} -> {lcr[1]:.4f}, success "
                          f"{succ[0]:.2f} -> {succ[1]:.2f}, {wall:.1f} s", file=sys.stderr, flush=True)
        out[name] = {k: {"first": float(np.mean([r["first"] for r in v])),
                         "final": float(np.mean([r["final"] for r in v])),
                         "worst_change": float(max(r["final"] - r["first"] for r in v)),
                         "success_first": float(np.mean([r["success"][0] for r in v])),
                         "success_final": float(np.mean([r["success"][1] for r in v])),
                         "env_steps_per_seed": float(np.mean([r["env_steps"] for r in v])),
                         "wall_s_per_seed": float(np.mean([r["wall_s"] for r in v])), "per_seed": v}
                     for k, v in per.items()}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
