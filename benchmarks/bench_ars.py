"""The ``ars`` row of the suite on dev seeds: episodes to 2·J* within its budget (JSON last).

    python benchmarks/bench_ars.py [--scenarios cp_to_cp,sm_to_cp] [--seeds 1000-1004] [--quick]

Per scenario: how many seeds reach 2·J* within the row's budget, the median episodes to it
(censored at the budget), the final log₁₀ J/J* and success, environment steps and wall time per
seed. Seeds default to 1000-1004 (the reported seeds 100-109 choose nothing).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="cp_to_cp,sm_to_cp,cp_to_cp_remapped,qr_to_qr,qr_to_qr_remapped,cp_to_qr,"
                                           "sm_to_sm")
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--rows", default="ars")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    out = {}
    for name in args.scenarios.split(","):
        sc = suite.load_scenario(name, quick=args.quick)
        pi_s, _ = suite.source_policy(sc, log=lambda *x: None)
        for row in args.rows.split(","):
            per = []
            for seed in seeds:
                t0 = time.perf_counter()
                r = suite.run_seed(sc, seed, pi_s, rows=[row])
                rec = r["rows"][row]
                e, ok = metrics.episodes_to_threshold(rec["episodes"], rec["curve"], 2.0 * r["j_star"])
                final = float(metrics.log_cost_ratio(rec["curve"][-1], r["j_star"]))
                per.append({"seed": seed, "reached": bool(ok), "episodes_to_2x": float(e), "final": final,
                            "success": rec["success"][1], "budget": rec["episodes"][-1], "env_steps": r["env_steps"],
                            "wall_s": time.perf_counter() - t0})
                print(f"{name} {row} seed {seed}: 2xJ* {'at ' + str(int(e)) if ok else 'not reached'} of "
                      f"{rec['episodes'][-1]}, final {final:.3f}, success {rec['success'][1]:.2f}, "
                      f"{per[-1]['wall_s']:.0f} s", file=sys.stderr, flush=True)
            out.setdefault(name, {})[row] = {
                "reached": sum(p["reached"] for p in per), "seeds": len(per),
                "median_episodes_to_2x": float(np.median([p["episodes_to_2x"] for p in per])),
                "final": float(np.mean([p["final"] for p in per])),
                "success": float(np.mean([p["success"] for p in per])),
                "env_steps_per_seed": float(np.mean([p["env_steps"] for p in per])),
                "wall_s_per_seed": float(np.mean([p["wall_s"] for p in per])), "per_seed": per}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
