#!/usr/bin/env python3
"""Lock-step stepping through a simulator node vs the in-process backend, in the same run.

Starts one simulator node (a subprocess on a domain of its own, localhost discovery), drives it
with :class:`maxdt_ros.ros.ros_env.RosEnv` at batch sizes 1, 64 and 1024, and steps an
:class:`~maxdt_ros.core.env.InProcessEnv` of the same task with the same actions. Per batch:
env-steps/s of both, their ratio, and the lock-step round trip (``RosEnv.step``: command out,
integration in the node, state back, decoded) p50/p99 in µs. The last line is one JSON object::

    {"batch": {"1": {...}, "64": {...}, "1024": {...}}, ...}

Goals (issue 5): ratio >= 0.15 at 64 and >= 0.4 at 1024; p50 <= 400 µs at batch 1.

Scaling with parallel simulator workers (issue 7): K = 1..4 simulator nodes, one batch of
``--worker-batch`` environments split over them (:class:`maxdt_ros.core.env.SplitEnv`, every
command out before the first state is awaited), env-steps/s per K in ``"workers"``. The numbers
do not depend on K (checked here against the in-process env, bit for bit); the speed depends on
spare cores: the learner is one process, each worker another.

    python benchmarks/bench_graph.py [--system cart_pole] [--seconds 3] [--batches 1 64 1024]
                                     [--workers 1 2 3 4] [--worker-batch 1024]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import _ros_bench_env  # noqa: E402,F401 - sets the environment before rclpy loads

import numpy as np  # noqa: E402


def _time_steps(env, actions: np.ndarray, min_steps: int, seconds: float) -> tuple[float, np.ndarray]:
    """Step ``env`` with the rows of ``actions`` (cycled) for ~``seconds``; total time, per-step µs."""
    lat = []
    t_end = time.perf_counter() + seconds
    t0 = time.perf_counter()
    i = 0
    while i < min_steps or time.perf_counter() < t_end:
        a = actions[i % len(actions)]
        t = time.perf_counter()
        env.step(a)
        lat.append(time.perf_counter() - t)
        i += 1
    return time.perf_counter() - t0, np.array(lat) * 1e6


def _worker_scaling(args, system, domain, ctx, SplitEnv, RosEnv, InProcessEnv, NodeProcess, node_command,
                    node_env) -> dict:
    """env-steps/s of one batch split over K = args.workers simulator nodes."""
    kmax = max(args.workers)
    logs = Path(os.environ.get("TMPDIR", "/tmp"))
    sims = [NodeProcess(f"worker{i}", node_command("simulator", namespace=f"/bench_w/w{i}",
                                                   parameters={"system": args.system, "joint_states_rate": 0.0}),
                        env=node_env(domain), log_path=logs / f"bench_graph_w{i}_{os.getpid()}.log")
            for i in range(kmax)]
    envs = []
    out: dict = {}
    try:
        envs = [RosEnv(ctx, f"/bench_w/w{i}", system, timeout=10.0, connect_timeout=60.0) for i in range(kmax)]
        for e in envs:
            e.wait_ready()
        rng = np.random.default_rng(1)
        for n in args.worker_batch:
            starts = system.sample_start(rng, n)
            actions = 0.1 * rng.standard_normal((64, n, system.action_dim))
            ref = InProcessEnv(system)
            ref.reset(starts)
            expected = [ref.step(actions[i]) for i in range(20)]
            row = {}
            for k in args.workers:
                split = SplitEnv(envs[:k])
                split.reset(starts)
                same = all(np.array_equal(split.step(actions[i]), expected[i]) for i in range(20))
                for i in range(args.warmup // 4):
                    split.step(actions[i % 64])
                split.reset(starts)
                t, lat = _time_steps(split, actions, 20, args.worker_seconds)
                row[str(k)] = {"env_steps_per_s": round(n * len(lat) / t, 1),
                               "step_p50_us": round(float(np.percentile(lat, 50)), 1),
                               "equal_to_in_process": bool(same)}
            base = row[str(min(args.workers))]["env_steps_per_s"]
            for k, r in row.items():
                r["speedup"] = round(r["env_steps_per_s"] / base, 3)
            out[str(n)] = row
            print(f"workers, batch {n:5d}: " + "  ".join(
                f"K={k} {r['env_steps_per_s']:11,.0f} env-steps/s (x{r['speedup']:.2f}, p50 {r['step_p50_us']:.0f} µs)"
                for k, r in row.items()), flush=True)
    finally:
        for e in envs:
            e.close()
        for s in sims:
            s.stop()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--system", default="cart_pole")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--seconds", type=float, default=3.0, help="timed seconds per batch and backend")
    ap.add_argument("--warmup", type=int, default=200, help="untimed steps per batch")
    ap.add_argument("--rounds", type=int, default=10, help="interleaved graph / in-process blocks per batch")
    ap.add_argument("--workers", type=int, nargs="*", default=[1, 2, 3, 4], help="K values of the scaling row "
                    "(none: skip it)")
    ap.add_argument("--worker-batch", type=int, nargs="+", default=[64, 1024],
                    help="environments split over the K workers")
    ap.add_argument("--worker-seconds", type=float, default=1.5, help="timed seconds per K and batch")
    args = ap.parse_args(argv)

    import rclpy

    from maxdt_ros.core.env import InProcessEnv, SplitEnv
    from maxdt_ros.core.systems import make_system
    from maxdt_ros.ros.process import NodeProcess, claim_domain, node_command, node_env
    from maxdt_ros.ros.ros_env import RosEnv

    system = make_system(args.system)
    claim = claim_domain()
    log = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_graph_sim_{os.getpid()}.log"
    sim = NodeProcess("simulator", node_command("simulator", namespace="/bench",
                                                parameters={"system": args.system, "joint_states_rate": 0.0}),
                      env=node_env(claim.id), log_path=log)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=claim.id)
    results = {}
    try:
        env = RosEnv(ctx, "/bench", system, timeout=10.0, connect_timeout=60.0)
        t0 = time.perf_counter()
        env.wait_ready()
        print(f"simulator node up in {time.perf_counter() - t0:.2f} s ({args.system}, domain {claim.id})", flush=True)
        local = InProcessEnv(system)
        rng = np.random.default_rng(0)
        for n in args.batches:
            starts = system.sample_start(rng, n)
            actions = 0.1 * rng.standard_normal((64, n, system.action_dim))
            env.reset(starts)
            local.reset(starts)
            for i in range(args.warmup):
                env.step(actions[i % 64])
                local.step(actions[i % 64])
            # Interleaved blocks (graph, then in-process, `--rounds` times), so both backends are
            # timed under the same machine load; the state restarts before each block.
            lat, lat_local, t_graph, t_local = [], [], 0.0, 0.0
            for _ in range(args.rounds):
                env.reset(starts)
                t, l = _time_steps(env, actions, 20, args.seconds / args.rounds)
                t_graph += t
                lat.append(l)
                local.reset(starts)
                t, l = _time_steps(local, actions, 20, min(args.seconds, 1.0) / args.rounds)
                t_local += t
                lat_local.append(l)
            lat, lat_local = np.concatenate(lat), np.concatenate(lat_local)
            graph_rate = n * len(lat) / t_graph
            local_rate = n * len(lat_local) / t_local
            results[str(n)] = {
                "graph_env_steps_per_s": round(graph_rate, 1),
                "inprocess_env_steps_per_s": round(local_rate, 1),
                "ratio": round(graph_rate / local_rate, 4),
                "rt_p50_us": round(float(np.percentile(lat, 50)), 1),
                "rt_p99_us": round(float(np.percentile(lat, 99)), 1),
                "inprocess_step_p50_us": round(float(np.percentile(lat_local, 50)), 1),
                "steps_timed": len(lat),
                # the same from the medians (less sensitive to other processes on the machine)
                "ratio_of_medians": round(float(np.percentile(lat_local, 50) / np.percentile(lat, 50)), 4),
            }
            r = results[str(n)]
            print(f"batch {n:5d}: graph {r['graph_env_steps_per_s']:12,.0f} env-steps/s  in-process "
                  f"{r['inprocess_env_steps_per_s']:12,.0f}  ratio {r['ratio']:.3f}  round trip p50 "
                  f"{r['rt_p50_us']:7.1f} µs  p99 {r['rt_p99_us']:7.1f} µs  (in-process step p50 "
                  f"{r['inprocess_step_p50_us']:.1f} µs)", flush=True)
        stats = dict(env.stats)
        env.close()
        workers = _worker_scaling(args, system, claim.id, ctx, SplitEnv, RosEnv, InProcessEnv, NodeProcess,
                                  node_command, node_env) if args.workers else {}
    finally:
        rc = sim.stop()
        rclpy.try_shutdown(context=ctx)
        claim.release()
    goals = {}
    if "1" in results:
        goals["p50_batch1_le_400us"] = results["1"]["rt_p50_us"] <= 400
    if "64" in results:
        goals["ratio_64_ge_0.15"] = results["64"]["ratio"] >= 0.15
    if "1024" in results:
        goals["ratio_1024_ge_0.4"] = results["1024"]["ratio"] >= 0.4
    out = {"batch": results, "workers": workers, "system": args.system, "goals_met": goals, "env_stats": stats,
           "simulator_exit": rc, "rmw_publication_mode": os.environ.get("RMW_FASTRTPS_PUBLICATION_MODE"),
           "cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2), "python": platform.python_version()}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
