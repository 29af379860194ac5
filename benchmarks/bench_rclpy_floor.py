#!/usr/bin/env python3
"""The floor under the graph's lock-step round trip: the same messages, no simulation.

One process publishes a 1-env CommandBatch and waits for a StateBatch; an echo process (its own
subprocess, on a domain of its own, localhost discovery) answers each command with a prepared
StateBatch. Both use the same wait-set loop and QoS as RosEnv and the simulator node, so the
difference to ``bench_graph.py``'s batch-1 round trip is what the simulator step and our own code
add. The last line is one JSON object: ``{"rt_p50_us", "rt_p99_us", "round_trips", ...}``.

    python benchmarks/bench_rclpy_floor.py [--seconds 4]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import _ros_bench_env  # noqa: E402,F401 - sets the environment before rclpy loads

import numpy as np  # noqa: E402

COMMAND, STATE = "/floor/command", "/floor/state"


def _node(ctx, name: str):
    import rclpy

    return rclpy.create_node(name, context=ctx, start_parameter_services=False)


def echo() -> int:
    """Answer every CommandBatch with a StateBatch of the same step, until interrupted."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from maxdt_interfaces.msg import CommandBatch, StateBatch
    from maxdt_ros.ros import qos
    from maxdt_ros.ros.waitset import ManualCallbackGroup, Waiter

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = _node(ctx, "floor_echo")
    sub = node.create_subscription(CommandBatch, COMMAND, lambda m: None, qos.COMMAND,
                                   callback_group=ManualCallbackGroup())
    pub = node.create_publisher(StateBatch, STATE, qos.STATE)
    out = StateBatch(n=1, m=4, states=[0.0] * 4)
    waiter = Waiter(ctx, subscriptions=[sub])
    try:
        while True:
            waiter.wait_once(0.25)
            while (taken := sub.handle.take_message(CommandBatch, False)) is not None:
                out.episode_id, out.step = taken[0].episode_id, taken[0].step
                pub.publish(out)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        waiter.destroy()
        rclpy.try_shutdown(context=ctx)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="timed seconds")
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.echo:
        return echo()

    import rclpy

    from maxdt_interfaces.msg import CommandBatch, StateBatch
    from maxdt_ros.ros import qos
    from maxdt_ros.ros.process import NodeProcess, claim_domain, node_env
    from maxdt_ros.ros.waitset import ManualCallbackGroup, Waiter

    claim = claim_domain()
    log = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_floor_echo_{os.getpid()}.log"
    peer = NodeProcess("echo", [sys.executable, __file__, "--echo"], env=node_env(claim.id), log_path=log)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=claim.id)
    try:
        node = _node(ctx, "floor_ping")
        pub = node.create_publisher(CommandBatch, COMMAND, qos.COMMAND)
        sub = node.create_subscription(StateBatch, STATE, lambda m: None, qos.STATE,
                                       callback_group=ManualCallbackGroup())
        waiter = Waiter(ctx, subscriptions=[sub])
        deadline = time.monotonic() + 60.0
        while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:  # graph state, not a sleep
            if time.monotonic() > deadline or not peer.alive():
                raise SystemExit(f"the echo process did not connect (log: {log})")
            waiter.wait_once(0.05)
        cmd = CommandBatch(n=1, k=1, actions=[0.0])
        lat, step = [], 0
        end = time.monotonic() + 0.5 + args.seconds  # the first 0.5 s warm up
        while time.monotonic() < end:
            step += 1
            cmd.step = step
            t0 = time.perf_counter()
            pub.publish(cmd)
            while True:
                taken = sub.handle.take_message(StateBatch, False)
                if taken is not None and taken[0].step == step:
                    break
                if taken is None:
                    waiter.wait_once(1.0)
            lat.append(time.perf_counter() - t0)
        lat = np.array(lat[len(lat) // 9:]) * 1e6  # drop about the warm-up
        res = {"rt_p50_us": round(float(np.percentile(lat, 50)), 1), "rt_p99_us": round(float(np.percentile(lat, 99)), 1),
               "round_trips": int(lat.size), "rmw_publication_mode": os.environ["RMW_FASTRTPS_PUBLICATION_MODE"],
               "cpus": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)}
        print(f"1-env CommandBatch -> StateBatch echo: p50 {res['rt_p50_us']:.1f} µs, p99 {res['rt_p99_us']:.1f} µs "
              f"over {res['round_trips']} round trips")
        print(json.dumps(res))
        return 0
    finally:
        peer.stop()
        rclpy.try_shutdown(context=ctx)
        claim.release()


if __name__ == "__main__":
    sys.exit(main())
