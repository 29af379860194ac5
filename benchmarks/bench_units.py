"""Default-row first-policy success over sensor conventions (order, signs, units up to 1e4), quick configs.

    python benchmarks/bench_units.py 1000 [scenario ...]          # a dev seed; JSON lines, one per convention
    python benchmarks/bench_units.py --full 1000 [scenario ...]   # the scenario's own budgets, one improvement
                                                                  # iteration (the first policy is what counts)
"""
import argparse, json, time
from maxdt_ros.experiments.suite import load_scenario, source_policy, run_seed
CONV = {
 "cp_to_cp": [None,
   {"state": [["x", 1000], ["x_dot", 1000], "theta", "theta_dot"]},
   {"state": ["theta_dot", ["theta", -1], ["x_dot", 1e4], ["x", 1e4]]},
   {"state": [["x", 1e4], ["x_dot", 1e4], ["theta", "deg"], ["theta_dot", "deg"]], "action": [["force", 0.1]]},
   {"state": [["x", 1e-2], ["x_dot", 1e-2], ["theta", 100], ["theta_dot", 100]], "action": [["force", 1e-3]]}],
 "sm_to_sm": [None,
   {"state": [["x", 1000], ["x_dot", 1000]]},
   {"state": [["x_dot", -1e4], ["x", 1]], "action": [["force", -0.01]]},
   {"state": [["x", 1e-2], ["x_dot", 100]], "action": [["force", 100]]}],
 "qr_to_qr": [None,
   {"state": [["roll", 1e4], "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate"]},
   {"yaw_turn": 90, "state": [["roll", "deg"], ["pitch", "deg"], "yaw", ["roll_rate", "deg"], ["pitch_rate", "deg"], ["yaw_rate", 1e-2]]},
   {"state": [["roll", 100], ["pitch", 1e-2], "yaw", ["roll_rate", 100], ["pitch_rate", 1e-2], "yaw_rate"], "action": [["force1", 100], "force2", ["force3", 100], "force4"]}],
 "3cp_to_3cp": [None,
   {"state": [["x", 1e4], ["x_dot", 1e4], "theta1", "theta1_dot", "theta2", "theta2_dot", "theta3", "theta3_dot"]},
   {"state": [["theta3_dot", "deg"], ["theta3", "-deg"], "theta2_dot", "theta2", "theta1_dot", ["theta1", -1], ["x_dot", 1000], ["x", 1000]], "action": [["force", -0.1]]}],
}
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("seed", type=int, help="a dev seed (never the reported 100-109)")
ap.add_argument("scenarios", nargs="*", metavar="scenario", default=[],
                help=f"scenarios to run (default: all of {', '.join(CONV)})")
ap.add_argument("--full", action="store_true", help="the scenario's own budgets, one improvement iteration "
                "(the first policy is what counts); default: the quick configs")
args = ap.parse_args()
unknown = [n for n in args.scenarios if n not in CONV]
if unknown:
    ap.error(f"unknown scenario {unknown[0]!r}; known: {', '.join(CONV)}")
full, seed = args.full, args.seed
names = args.scenarios or list(CONV)
rows = ["transfer"]
for name in names:
    for obs in CONV[name]:
        ov = {"target": {"observe": obs}} if obs else {}
        if full:
            ov["transfer"] = {"improve": {"iterations": 1}}
        sc = load_scenario(name, quick=not full, overrides=ov or None)
        pi, info = source_policy(sc, log=lambda *a: None)
        t = time.time()
        res = run_seed(sc, seed, pi, rows)
        rec = res["rows"]["transfer"] if "rows" in res else res["transfer"]
        print(json.dumps({"sc": name, "seed": seed, "full": full, "obs": obs, "success_first": rec["success"][0],
                          "success_last": rec["success"][1], "s": round(time.time() - t, 1)}), flush=True)
