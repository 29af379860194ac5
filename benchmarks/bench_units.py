"""Default-row first-policy success over sensor conventions (order, signs, units up to 1e4), quick configs.

    python benchmarks/bench_units.py 1000 [scenario ...]     # a dev seed; JSON lines, one per convention
"""
import json, sys, time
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
seed = int(sys.argv[1])
names = sys.argv[2:] or list(CONV)
rows = ["transfer"]
for name in names:
    for obs in CONV[name]:
        ov = {"target": {"observe": obs}} if obs else None
        sc = load_scenario(name, quick=True, overrides=ov)
        pi, info = source_policy(sc, log=lambda *a: None)
        t = time.time()
        res = run_seed(sc, seed, pi, rows)
        rec = res["rows"]["transfer"] if "rows" in res else res["transfer"]
        print(json.dumps({"sc": name, "seed": seed, "obs": obs, "success_first": rec["success"][0],
                          "success_last": rec["success"][1], "s": round(time.time() - t, 1)}), flush=True)
