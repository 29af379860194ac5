#!/usr/bin/env python3
"""The controller node's command latency and its watchdog, against a JointState robot at 100 Hz.

This process plays the robot: it publishes a cart-pole ``sensor_msgs/JointState`` (joints ``pole``,
``cart``; sensor-data QoS) every 1/rate seconds and takes the controller's
``std_msgs/Float64MultiArray`` commands in a wait-set loop. The controller
(``python -m maxdt_ros.ros.nodes.controller``, a subprocess on a domain of its own, localhost
discovery) runs a cart-pole policy file with one command per state. Latency: from just before
``publish`` of a state to this process's take of the command answering it (one clock, this
process). Beside it: ``arrival_latency_p99_ms``, from the state's publish to the command's arrival
in this process's middleware (its ``received_timestamp``, system clock: this process's own wake-up
left out), and the controller's own share (take of the state to publish of the command, from its
``~/status``) as ``controller_take_to_publish_p99_ms``. Watchdog: ``--stalls`` times, the robot
stops publishing after a run of states; the delay from its last state to the controller's zero
command, in state periods (the goal: within 2).

False alarms (``--soak SECONDS``): instead, the robot publishes at ``--rate`` for that long (an
absolute schedule, never waiting on the controller) while the controller runs its automatic
watchdog (or ``--watchdog-timeout``); the JSON then holds the controller's ``stale`` count (each a
false alarm: the robot never stopped), its final ``watchdog_timeout`` and the robot's own
publication gaps (median, p99.9, max); its latency is the same measure, the robot waiting for
commands between its scheduled states.

``--load N`` (old name ``--hogs N``) runs N busy-loop processes (at the bench's niceness) beside it
for the load; the bench starts them and always stops them (also on an error, SIGINT or SIGTERM;
with ``PR_SET_PDEATHSIG`` they go if the bench is killed). ``--domain D`` runs on ROS_DOMAIN_ID D
(default: a free domain the bench claims). ``--realtime PRIO`` runs the controller with
``realtime_priority`` PRIO and this process, the robot, at SCHED_FIFO PRIO too (a robot's driver
runs real-time beside its controller; the busy processes never do); ``--repeat R`` makes R latency
runs of ``--seconds`` each, one JSON line per run, then the summary (the goal: ``--repeat 10``).

The last line is one JSON object, in every mode: ``{"latency_p50_ms", "latency_p99_ms",
"latency_p999_ms", "controller_take_to_publish_p50_ms", "controller_take_to_publish_p99_ms",
"load", "domain_id", "loadavg_1min", ...}`` (plus ``watchdog_periods_max`` ... or the soak's counts).

    python benchmarks/bench_controller.py [--seconds 10] [--rate 100] [--stalls 5] [--load N] [--domain D]
    python benchmarks/bench_controller.py --load 2 --stalls 0 --repeat 10 --realtime 50
    python benchmarks/bench_controller.py --soak 300 --rate 100 --load 4
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import _ros_bench_env  # noqa: E402,F401 - sets the environment before rclpy loads

import numpy as np  # noqa: E402


def _policy_file(folder: Path) -> Path:
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.policy_file import save_policy
    from maxdt_ros.core.systems import make_system

    system = make_system("cart_pole")
    return save_policy(folder / "policy.json", lqr_policy(system, 1.0), system="cart_pole",
                       state_names=system.state_names, action_limit=system.action_limit)


def _die_with_parent(parent: int) -> None:  # pragma: no cover - in the child
    """preexec: SIGKILL when the bench goes (PR_SET_PDEATHSIG), so no busy loop outlives it."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - best effort, Linux only
        return
    if os.getppid() != parent:  # the bench died between the fork and the prctl
        os._exit(1)


def _percentiles(ms) -> dict:
    """p50, p99, p99.9 and max of latencies in ms (None where there are none)."""
    a = np.asarray(ms, dtype=float)
    if not a.size:
        return {"latency_p50_ms": None, "latency_p99_ms": None, "latency_p999_ms": None, "latency_max_ms": None}
    return {"latency_p50_ms": float(np.percentile(a, 50)), "latency_p99_ms": float(np.percentile(a, 99)),
            "latency_p999_ms": float(np.percentile(a, 99.9)), "latency_max_ms": float(a.max())}


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of states at --rate for the latency")
    ap.add_argument("--rate", type=float, default=100.0, help="state messages per second")
    ap.add_argument("--stalls", type=int, default=5, help="watchdog trials")
    ap.add_argument("--watchdog-timeout", type=float, default=0.0, help="the controller's watchdog_timeout (0: its "
                    "automatic one: the largest of 0.2 s, 5 median state periods and 3 times their 99.9th "
                    "percentile, at most 1 s)")
    ap.add_argument("--soak", type=float, default=0.0, help="seconds of states at --rate, counting the "
                    "controller's watchdog alarms (false alarms: the robot never stops)")
    ap.add_argument("--load", "--hogs", dest="load", type=int, default=0, metavar="N",
                    help="N busy-loop processes beside it (at this process's niceness), started and always stopped "
                    "by the bench (--hogs: the old name)")
    ap.add_argument("--domain", type=int, default=None, metavar="D",
                    help="the ROS_DOMAIN_ID to use (0-232; default: claim a free one)")
    ap.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                    help="SCHED_FIFO priority for the controller (its realtime_priority) and for this process, "
                    "the robot (0: off; the busy processes never get it); where the OS refuses, said and run without")
    ap.add_argument("--lock-memory", action="store_true", help="the controller's lock_memory (mlockall)")
    ap.add_argument("--cpu", type=int, default=None, metavar="C",
                    help="the controller's cpu_affinity: pin it to core C (default: any)")
    ap.add_argument("--repeat", type=int, default=1, metavar="R",
                    help="latency runs of --seconds each, one JSON line per run and a summary line (the goal's "
                    "10 runs of 10 s: --repeat 10)")
    args = ap.parse_args(argv)
    if not 0 <= args.realtime <= 99:
        ap.error(f"--realtime: a SCHED_FIFO priority is in 1-99 (0: off), got {args.realtime}")
    if args.repeat < 1:
        ap.error(f"--repeat: must be >= 1, got {args.repeat}")
    if args.load < 0:
        ap.error(f"--load: must be >= 0, got {args.load}")
    if args.domain is not None and not 0 <= args.domain <= 232:
        ap.error(f"--domain: a ROS_DOMAIN_ID is in 0-232 (0-101 on Linux is safe), got {args.domain}")

    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    from maxdt_ros.ros import qos
    from maxdt_ros.ros.process import DomainClaim, NodeProcess, claim_domain, node_command, node_env
    from maxdt_ros.ros.waitset import ManualCallbackGroup, Waiter

    claim = claim_domain() if args.domain is None else DomainClaim(args.domain, None)
    tmp = Path(tempfile.mkdtemp(prefix="bench_controller_"))
    env = node_env(claim.id, discovery_range="LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=claim.id)
    node = rclpy.create_node("bench_robot", context=ctx, start_parameter_services=False)
    pub = node.create_publisher(JointState, "/bench/joint_states", qos_profile_sensor_data)
    sub = node.create_subscription(Float64MultiArray, "/bench/command", lambda m: None, qos.FREERUN_COMMAND,
                                   callback_group=ManualCallbackGroup())
    waiter = Waiter(ctx, subscriptions=[sub])
    cmd = node_command("controller", parameters={
        "policy_file": str(_policy_file(tmp)), "state_topic": "/bench/joint_states", "joints": ["cart", "pole"],
        "command_topic": "/bench/command", "watchdog_timeout": args.watchdog_timeout,
        "realtime_priority": args.realtime, "lock_memory": args.lock_memory,
        **({"cpu_affinity": [float(args.cpu)]} if args.cpu is not None else {})})
    ctl = NodeProcess("controller", cmd, env=env, log_path=tmp / "controller.log")
    period = 1.0 / args.rate
    msg = JointState(name=["pole", "cart"], position=[0.01, 0.0], velocity=[0.0, 0.0], effort=[0.0, 0.0])

    def take_all():
        out = []
        while (taken := sub.handle.take_message(Float64MultiArray, False)) is not None:
            out.append((time.perf_counter(), list(taken[0].data), int(taken[1].get("received_timestamp", 0) or 0)))
        return out

    sent_wall_ns = {}

    def send(i: int) -> float:
        msg.position = [0.01 * math.sin(0.05 * i), 0.001 * i % 0.2]
        sent_wall_ns["last"] = time.time_ns()
        t = time.perf_counter()
        pub.publish(msg)
        return t

    status_sub = node.create_subscription(String, "/controller/status", lambda m: None, qos.LATCHED,
                                          callback_group=ManualCallbackGroup())
    status_waiter = Waiter(ctx, subscriptions=[status_sub])

    def controller_latency(n_commands: int) -> dict:
        """The controller's own take -> publish percentiles (its ~/status), once it has counted
        ``n_commands``: the share of the round trip that is the node's, not the middleware's."""
        deadline = time.monotonic() + 10.0
        last: dict = {}
        while time.monotonic() < deadline and last.get("commands", 0) < n_commands:
            status_waiter.wait(0.2)
            while (taken := status_sub.handle.take_message(String, False)) is not None:
                last = json.loads(taken[0].data)
        # the last status seen (it has fewer commands only if the controller stopped reporting)
        return {"controller_take_to_publish_p50_ms": last.get("latency_p50_ms"),
                "controller_take_to_publish_p99_ms": last.get("latency_p99_ms"),
                "controller_commands": last.get("commands")}

    import subprocess

    hogs: list = []

    def _stop(signum, _frame):
        raise SystemExit(128 + signum)  # the finally below stops the load and the controller

    prev_term = signal.signal(signal.SIGTERM, _stop)
    load0 = os.getloadavg()[0]

    def last_status(timeout: float = 10.0) -> dict:
        deadline, st = time.monotonic() + timeout, None
        while time.monotonic() < deadline and st is None:
            status_waiter.wait(0.2)
            while (taken := status_sub.handle.take_message(String, False)) is not None:
                st = json.loads(taken[0].data)
        return st or {}

    try:
        me = os.getpid()
        for _ in range(args.load):  # at this niceness; SIGKILLed with the bench if it is killed
            hogs.append(subprocess.Popen([sys.executable, "-c", "while 1: pass"],
                                         preexec_fn=lambda: _die_with_parent(me)))
        deadline = time.monotonic() + 60.0
        i = 0
        while not take_all():  # until the controller answers (discovery)
            if time.monotonic() > deadline or not ctl.alive():
                raise SystemExit(f"the controller did not answer within 60 s:\n{ctl.log_text(2000)}")
            send(i)
            i += 1
            waiter.wait(0.05)
        if args.soak > 0:
            gaps, t_prev, soak_lat = [], None, []
            n = int(args.soak * args.rate)
            next_t = time.perf_counter()
            t_report = time.monotonic() + 30.0
            answered = True
            for j in range(n):
                next_t += period
                # until the next state is due: the commands, the first answering the last state
                while (left := next_t - time.perf_counter()) > 0:
                    waiter.wait(left)
                    for t_cmd, _, _ in take_all():
                        if not answered:
                            soak_lat.append(t_cmd - t_prev)
                            answered = True
                t = send(j)
                answered = False
                if t_prev is not None:
                    gaps.append(t - t_prev)
                t_prev = t
                if time.monotonic() > t_report:
                    t_report += 30.0
                    print(f"soak: {j + 1} of {n} states", file=sys.stderr, flush=True)
            while take_all():
                pass
            # the status after the last state (published at least once a second)
            st = {}
            end = time.monotonic() + 5.0
            while time.monotonic() < end and st.get("states", 0) < n * 0.9:
                st = last_status(2.0) or st
            g = np.asarray(gaps) * 1e3
            lat_p = _percentiles(np.asarray(soak_lat) * 1e3)
            out = {"rate_hz": args.rate, "soak_s": args.soak, "hogs": args.load, "load": args.load,
                   "domain_id": claim.id, "loadavg_1min": [load0, os.getloadavg()[0]], "answered": len(soak_lat),
                   **lat_p, "controller_take_to_publish_p50_ms": st.get("latency_p50_ms"),
                   "controller_take_to_publish_p99_ms": st.get("latency_p99_ms"),
                   "watchdog_timeout": args.watchdog_timeout or "auto", "states_sent": n,
                   "controller_states": st.get("states"), "commands": st.get("commands"),
                   "false_alarms": st.get("stale"), "final_watchdog_timeout_s": st.get("watchdog_timeout"),
                   "robot_gap_median_ms": float(np.median(g)), "robot_gap_p999_ms": float(np.percentile(g, 99.9)),
                   "robot_gap_max_ms": float(g.max()), "robot_gaps_over_50ms": int((g > 50).sum())}
            print(f"soak {args.soak:g} s at {args.rate:g} Hz with {args.load} hogs: {out['false_alarms']} watchdog "
                  f"alarms (timeout {out['final_watchdog_timeout_s']}); robot gaps max {out['robot_gap_max_ms']:.1f} ms")
            print(f"latency state -> command: p50 {_fmt(out['latency_p50_ms'])} ms, p99 {_fmt(out['latency_p99_ms'])} "
                  f"ms, p99.9 {_fmt(out['latency_p999_ms'])} ms; the controller's own take -> publish p50 "
                  f"{_fmt(out['controller_take_to_publish_p50_ms'])} ms, p99 "
                  f"{_fmt(out['controller_take_to_publish_p99_ms'])} ms")
            print(json.dumps(out))
            return 0
        if args.realtime:
            from maxdt_ros.ros import realtime

            why = realtime.set_fifo(args.realtime)  # the robot: this process (the busy ones started before)
            bench_rt = args.realtime if why is None else 0
            if why:
                print(f"bench: {why}; running without it", file=sys.stderr)
        else:
            bench_rt = 0

        def latency_run(n: int, answered_before: int) -> dict:
            lat, arrival = [], []
            next_t = time.perf_counter()
            for j in range(n):
                t_pub = send(j)
                got = []
                while not got and time.perf_counter() - t_pub < period * 0.95:
                    waiter.wait(max(period * 0.95 - (time.perf_counter() - t_pub), 0.0))
                    got = take_all()
                if got:
                    lat.append(got[0][0] - t_pub)
                    if got[0][2] > 0:
                        arrival.append((got[0][2] - sent_wall_ns["last"]) * 1e-9)
                next_t += period
                time.sleep(max(next_t - time.perf_counter(), 0.0))
            r = {"states": n, "answered": len(lat), **_percentiles(np.asarray(lat) * 1e3)}
            if arrival:  # without this process's own wake-up: the command's arrival in its middleware
                arr_ms = np.asarray(arrival) * 1e3
                r.update(arrival_latency_p50_ms=float(np.percentile(arr_ms, 50)),
                         arrival_latency_p99_ms=float(np.percentile(arr_ms, 99)))
            # at least the answers this process took (its window: the controller's last 2000 commands)
            r.update(controller_latency(answered_before + len(lat)))
            return r

        n = int(args.seconds * args.rate)
        runs, answered = [], 0
        for r in range(args.repeat):
            runs.append(latency_run(n, answered))
            answered += runs[-1]["answered"]
            if args.repeat > 1:
                print(json.dumps({"run": r + 1, **runs[-1]}), flush=True)
        own = {k: runs[-1][k] for k in ("controller_take_to_publish_p50_ms", "controller_take_to_publish_p99_ms",
                                         "controller_commands")}
        stalls = []
        for _ in range(args.stalls):
            t_last = None
            for j in range(50):
                t_last = send(j)
                next_t = t_last + period
                waiter.wait(period * 0.5)
                take_all()
                time.sleep(max(next_t - time.perf_counter(), 0.0))
            t_zero = None
            end = t_last + 2.0
            while t_zero is None and time.perf_counter() < end:
                waiter.wait(0.01)
                for t, data, _ in take_all():
                    if all(v == 0.0 for v in data):
                        t_zero = t
                        break
            stalls.append(float("inf") if t_zero is None else (t_zero - t_last) / period)
        st = last_status(2.0)
        last = runs[-1]
        out = {"rate_hz": args.rate, "watchdog_timeout": args.watchdog_timeout or "auto",
               **{k: v for k, v in last.items() if k not in own}, "load": args.load, "domain_id": claim.id,
               "loadavg_1min": [load0, os.getloadavg()[0]], "realtime_priority": args.realtime,
               "bench_realtime_priority": bench_rt, "controller_realtime": st.get("realtime"),
               "watchdog_periods": [round(x, 3) for x in stalls],
               "watchdog_periods_max": float(max(stalls)) if stalls else None,
               "watchdog_within_2_periods": bool(max(stalls) <= 2.0) if stalls else None, **own}
        if args.repeat > 1:  # the summary of every run (the top-level percentiles: the last run's)
            p99 = [x["latency_p99_ms"] for x in runs]
            out.update(runs=args.repeat, runs_latency_p99_ms=p99, runs_latency_p999_ms=[x["latency_p999_ms"] for x in runs],
                       runs_controller_p99_ms=[x["controller_take_to_publish_p99_ms"] for x in runs],
                       runs_p99_within_2ms=sum(v is not None and v <= 2.0 for v in p99),
                       runs_p999_within_5ms=sum(x["latency_p999_ms"] is not None and x["latency_p999_ms"] <= 5.0 for x in runs))
        print(f"latency state -> command at {args.rate:g} Hz with {args.load} busy processes: p50 "
              f"{_fmt(out['latency_p50_ms'])} ms, p99 {_fmt(out['latency_p99_ms'])} ms, p99.9 "
              f"{_fmt(out['latency_p999_ms'])} ms ({out['answered']} of {n} answered within a period); the controller's own "
              f"take -> publish p50 {_fmt(out['controller_take_to_publish_p50_ms'])} ms, p99 "
              f"{_fmt(out['controller_take_to_publish_p99_ms'])} ms; watchdog: zero "
              f"command {', '.join(f'{x:.2f}' for x in stalls)} state periods after the last state")
        print(json.dumps(out))
        return 0
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the clean-up short
        for h in hogs:
            h.kill()
        for h in hogs:
            h.wait()
        signal.signal(signal.SIGTERM, prev_term)
        ctl.stop()
        waiter.destroy()
        status_waiter.destroy()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        claim.release()


if __name__ == "__main__":
    sys.exit(main())
