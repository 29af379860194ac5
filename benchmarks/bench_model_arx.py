"""model_arx against model_lqr (and the default transfer, π*_S as it is) on a target whose commands
arrive ``delay`` control steps late, a delay no method is told about. The delay is simulated here
by wrapping the target environment (the suite's task options for it are another issue's); every
row runs as the suite runs it (``suite._run_row``: the same traces, streams and improvement).

Reference: J_ref, the cost under the delay of the static gain :func:`~maxdt_ros.core.sysid.arx_lqr`
finds on the exact delayed linearisation (full knowledge, no fitting). Prints one JSON line per
(scenario, delay, seed), then a summary JSON line last.

    .venv/bin/python benchmarks/bench_model_arx.py --scenario cp_to_cp,qr_to_qr --delays 0,1,2,3 --seeds 1000-1004 --quick
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr, lqr_policy
from maxdt_ros.core.metrics import FallCounter
from maxdt_ros.core.pg import evaluate
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.sysid import ARXModel, arx_lqr
from maxdt_ros.core.transfer import rng_streams
from maxdt_ros.experiments import suite


class DelayedEnv(InProcessEnv):
    """The task with its commands applied ``delay`` steps late (zero before the first arrives) and,
    with ``noise`` > 0, Gaussian sensor noise of ``noise`` start half-widths on every observed
    state after the first (seeded by ``seed``)."""

    def __init__(self, system, delay: int, noise: float = 0.0, seed: int = 0) -> None:
        super().__init__(system)
        self.delay = int(delay)
        self.noise = float(noise) * np.asarray(system.start_spread, dtype=np.float64)
        self._rng = np.random.default_rng([int(seed), 7])
        self._buf: list = []

    def reset(self, initial_states):
        out = super().reset(initial_states)
        self._buf = [np.zeros((out.shape[0], self.system.action_dim))] * self.delay
        return out

    def step(self, actions):
        if self.delay:
            self._buf.append(np.asarray(actions, dtype=np.float64))
            actions = self._buf.pop(0)
        out = super().step(actions)
        if np.any(self.noise):
            out = out + self.noise * self._rng.standard_normal(out.shape)
        return out


def reference(tsys, delay: int, sigma: float) -> LinearGaussianPolicy:
    sol = lqr(tsys)
    m, k = tsys.state_dim, tsys.action_dim
    model = ARXModel(F=((sol.A - np.eye(m)) / tsys.dt)[None], G=(sol.B / tsys.dt)[None], b=np.zeros(m),
                     delay=delay, dt=tsys.dt, samples=0, rms=np.zeros(m))
    return lqr_policy(tsys, sigma, solution=arx_lqr(model, tsys))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="cp_to_cp,qr_to_qr")
    ap.add_argument("--delays", default="0,1,2,3")
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rows", default="model_lqr,model_arx,transfer,source_as_is")
    ap.add_argument("--sensor-noise", type=float, default=0.0, help="sensor noise, in start half-widths")
    args = ap.parse_args(argv)
    lo, _, hi = args.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    rows = args.rows.split(",")
    summary = {}
    t0 = time.perf_counter()
    for name in args.scenario.split(","):
        sc = suite.load_scenario(name, quick=args.quick)
        pi_s, _ = suite.source_policy(sc, log=lambda *a: None)
        ssys, tsys = sc.source.build(), sc.target.build()
        cfg = suite.line8_config(sc)
        eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
        for delay in [int(d) for d in args.delays.split(",")]:
            ref_env = DelayedEnv(tsys, delay, args.sensor_noise)
            j_ref = evaluate(ref_env, reference(tsys, delay, cfg.sigma), eval_starts)
            for seed in seeds:
                rec_out = {"scenario": name, "delay": delay, "seed": seed, "j_ref": j_ref, "rows": {}}
                random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, cfg.sigma,
                                                            rng_streams(seed)["random_init"], cfg.random_scale)
                for row in rows:
                    tenv = FallCounter(DelayedEnv(tsys, delay, args.sensor_noise, seed), eval_starts)
                    try:
                        with np.errstate(over="ignore", invalid="ignore"):
                            rec = suite._run_row(row, sc, cfg, InProcessEnv(ssys), tenv, pi_s, seed, rng_streams(seed),
                                                 eval_starts, random_policy, evaluate(tenv, random_policy, eval_starts),
                                                 0, None, None)
                    except ValueError as exc:
                        rec_out["rows"][row] = {"failed": str(exc)}
                        continue
                    j0 = rec["curve"][rec["episodes"].index(rec["start_episodes"])]
                    rec_out["rows"][row] = {
                        "log_j_over_ref": float(np.log10(j0 / j_ref)), "success": rec["success"][0],
                        "final_log_j_over_ref": float(np.log10(rec["curve"][-1] / j_ref)),
                        "falls_to_first": tenv.summary(rec["start_episodes"])["to_first"],
                        **({"order": rec["model"].get("order")} if "model" in rec else {})}
                print(json.dumps(rec_out), flush=True)
                for row, r in rec_out["rows"].items():
                    d = summary.setdefault(f"{name} delay {delay}", {}).setdefault(row, {"lj": [], "succ": [], "fail": 0,
                                                                                       "orders": []})
                    if "failed" in r:
                        d["fail"] += 1
                        continue
                    d["lj"].append(r["log_j_over_ref"])
                    d["succ"].append(r["success"])
                    if r.get("order"):
                        d["orders"].append("".join(map(str, r["order"])))
    out = {k: {row: {"log_j_over_ref_median": float(np.median(d["lj"])) if d["lj"] else None,
                     "log_j_over_ref_range": [float(min(d["lj"])), float(max(d["lj"]))] if d["lj"] else None,
                     "success_mean": float(np.mean(d["succ"])) if d["succ"] else None, "failed": d["fail"],
                     **({"orders": d["orders"]} if d["orders"] else {})}
               for row, d in v.items()} for k, v in summary.items()}
    print(json.dumps({"summary": out, "quick": args.quick, "seeds": seeds, "sensor_noise": args.sensor_noise,
                      "wall_s": time.perf_counter() - t0}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
