"""The controller node as a real process: commands from JointState / Imu states (joints by name),
saturation, the stale-state watchdog, refusals (non-finite states, wrong-shape policies, a missing
joint: refused, then exit 2 if it never comes; a robot that never publishes), start / pause / stop by parameter, ~/status and /diagnostics;
and the watchdog benchmark's goal (benchmarks/bench_controller.py)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ros_util import REPO, Graph, graph  # noqa: E402,F401  (fixture)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.policy_file import save_policy  # noqa: E402
from maxdt_ros.ros import qos  # noqa: E402

START = 30.0
THETA = np.array([[1.0], [2.0], [10.0], [3.0], [0.5]])  # a = x + 2 x_dot + 10 theta + 3 theta_dot + 0.5


def _policy(tmp_path: Path, theta=THETA, system="cart_pole", name="policy.json", **task) -> Path:
    return save_policy(tmp_path / name, LinearGaussianPolicy(theta, 1.0), system=system, **task)


def _joint_state(x, xd, th, thd, order=("pole", "cart")):
    vals = {"cart": (x, xd), "pole": (th, thd)}
    return JointState(name=list(order), position=[vals[j][0] for j in order], velocity=[vals[j][1] for j in order])


class Rig:
    """A controller on /<ns>, a state publisher and a command collector in the test's probe node."""

    def __init__(self, g: Graph, tmp_path: Path, ns: str, msg_type=JointState, **params) -> None:
        self.g, self.ns = g, ns
        self.state_pub = g.node.create_publisher(msg_type, f"{ns}/robot/state", qos_profile_sensor_data)
        self.commands: list = []
        g.node.create_subscription(Float64MultiArray, f"{ns}/robot/command",
                                   lambda m: self.commands.append((time.monotonic(), list(m.data))),
                                   qos.FREERUN_COMMAND)
        base = {"policy_file": str(_policy(tmp_path, name=f"{ns.strip('/')}.json")), "state_topic": "robot/state",
                "command_topic": "robot/command", "joints": ["cart", "pole"]}
        base.update(params)
        self.proc = g.start("controller", namespace=ns, label=f"controller{ns.replace('/', '_')}", parameters=base)
        g.wait_until(lambda: self.state_pub.get_subscription_count() >= 1 and
                     g.node.count_publishers(f"{ns}/robot/command") >= 1, START, "the controller's topics",
                     procs=[self.proc])

    def status(self) -> dict | None:
        return self.g.latest_json(f"{self.ns}/controller/status")

    def send_until_commanded(self, msg, what: str, expect=None) -> list:
        """Publish ``msg`` until a new command arrives (sensor-data QoS: the first may be lost) and
        return it. With ``expect``, until a new command equals it: repeats of an earlier state still
        in the controller's queue are answered first, so the first new command may be theirs; a
        timeout then names the commands seen instead."""
        n = len(self.commands)

        def got():
            new = self.commands[n:]
            if new and (expect is None or np.allclose(new[-1][1], expect, rtol=1e-6, atol=1e-9)):
                return new[-1][1]
            self.state_pub.publish(msg)
            return None

        try:
            return self.g.wait_until(got, 10.0, what, procs=[self.proc])
        except pytest.fail.Exception:
            seen = sorted({tuple(a) for _, a in self.commands[n:]})
            pytest.fail(f"{what}: expected {expect}, the controller commanded only {seen[:10]}")


def test_commands_are_the_saturated_policy_mean_with_joints_by_name(graph, tmp_path):
    g = graph
    rig = Rig(g, tmp_path, "/c1", action_limit=[5.0])
    # joints in the message's order pole, cart; the map is by name
    a = rig.send_until_commanded(_joint_state(0.1, -0.2, 0.05, 0.1), "a command")
    assert a == pytest.approx([0.1 - 0.4 + 0.5 + 0.3 + 0.5])
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0, order=("cart", "pole")), "a command (other order)",
                             expect=[0.5])
    rig.send_until_commanded(_joint_state(0.0, 0.0, 1.0, 0.0), "a saturated command", expect=[5.0])
    st = g.wait_json("/c1/controller/status", lambda d: d["commands"] >= 3)
    assert st["refused_states"] == 0 and st["latency_p99_ms"] is not None
    # /diagnostics carries the same as one status
    diags: list = []
    g.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    arr = g.wait_until(lambda: next((d for d in diags if any("controller" in s.name and "/c1/" in s.name
                                                             for s in d.status)), None), 10.0, "/diagnostics")
    st = next(s for s in arr.status if "/c1/" in s.name)
    assert {kv.key for kv in st.values} >= {"commands", "stale", "refused_states", "latency_p99_ms"}


def test_watchdog_stops_commanding_says_so_once_and_resumes(graph, tmp_path):
    g = graph
    rig = Rig(g, tmp_path, "/c2", watchdog_timeout=0.2, rate=50.0)
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "a first command")
    # at 50 Hz from the latest state until it is 0.2 s old: then one zero command and silence
    t_last = time.monotonic()
    rig.state_pub.publish(_joint_state(0.0, 0.0, 0.01, 0.0))
    st = g.wait_json("/c2/controller/status", lambda d: d["state"] == "stale", what="the watchdog")
    assert st["stale"] == 1
    zero = [t for t, a in rig.commands if a == [0.0]]
    assert zero and zero[-1] - t_last < 0.2 + 0.15, "the zero command came late"
    n = len(rig.commands)
    g.wait_until(lambda: time.monotonic() - zero[-1] > 0.3, 5.0, "0.3 s of silence")
    assert len(rig.commands) == n, "commands after the watchdog fired"
    assert rig.proc.log_text().count("stopped commanding") == 1
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "commands after states return")
    st = g.wait_json("/c2/controller/status", lambda d: d["resumed"] == 1 and d["state"] == "running")
    assert "are back" in rig.proc.log_text()


def test_non_finite_states_are_refused(graph, tmp_path):
    g = graph
    rig = Rig(g, tmp_path, "/c3")
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "a first command")
    n = len(rig.commands)
    st = g.wait_until(lambda: (rig.state_pub.publish(_joint_state(0.0, float("nan"), 0.0, 0.0)) or
                               ((d := rig.status()) and d["refused_states"] >= 1 and d)), 10.0, "a refusal")
    assert "non-finite x_dot = nan" in st["last_error"] and "/c3/robot/state" in st["last_error"]
    assert all(np.isfinite(a).all() for _, a in rig.commands)
    assert len(rig.commands) == n
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "a command after the refusal")
    assert rig.proc.alive()


def test_pause_run_and_stop_by_parameter(graph, tmp_path):
    g = graph
    rig = Rig(g, tmp_path, "/c4")
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "a first command")
    client = AsyncParameterClient(g.node, "/c4/controller")
    g.wait_until(client.services_are_ready, 10.0, "the parameter services")

    def set_control(value: str):
        fut = client.set_parameters([Parameter("control", value=value)])
        g.executor.spin_until_future_complete(fut, timeout_sec=10.0)
        return fut.result().results[0]

    bad = set_control("fly")
    assert not bad.successful and "run, pause, stop" in bad.reason
    assert set_control("pause").successful
    g.wait_json("/c4/controller/status", lambda d: d["state"] == "paused")
    # the pause's zero command and the status travel on two topics: either may arrive first
    g.wait_until(lambda: rig.commands[-1][1] == [0.0], 5.0, "the zero command of pause", procs=[rig.proc])
    n = len(rig.commands)
    for _ in range(5):
        rig.state_pub.publish(_joint_state(0.0, 0.0, 0.1, 0.0))
        g.spin(0.05)
    assert rig.commands[-1][1] == [0.0] and len(rig.commands) == n, "paused: one zero command, then none"
    assert set_control("run").successful
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "commands after run", expect=[0.5])
    assert set_control("stop").successful
    assert rig.proc.proc.wait(timeout=15) == 0
    g.wait_until(lambda: rig.commands[-1][1] == [0.0], 5.0, "the zero command of stop", procs=[])


def test_imu_states_give_the_attitude_and_rates(graph, tmp_path):
    g = graph
    theta = np.zeros((7, 4))
    theta[0, 0], theta[3, 1], theta[2, 2] = 1.0, 1.0, 1.0  # force1 = roll, force2 = roll_rate, force3 = yaw
    pol = _policy(tmp_path, theta, system="quadrotor", name="qr.json")
    rig = Rig(g, tmp_path, "/c5", msg_type=Imu, policy_file=str(pol), state_type="imu", joints=[])
    import math

    roll, yaw = 0.1, -0.2
    m = Imu()
    m.orientation.x, m.orientation.y = math.sin(roll / 2) * math.cos(yaw / 2), math.sin(roll / 2) * math.sin(yaw / 2)
    m.orientation.z, m.orientation.w = math.cos(roll / 2) * math.sin(yaw / 2), math.cos(roll / 2) * math.cos(yaw / 2)
    m.angular_velocity.x = 0.3  # p = roll rate at pitch 0
    a = rig.send_until_commanded(m, "a command from an Imu")
    assert a == pytest.approx([roll, 0.3, yaw, 0.0], abs=1e-9)


def _run(cmd, timeout=60):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)


def test_bad_policies_and_joint_maps_exit_2_naming_them(graph, tmp_path):
    g = graph
    wrong = _policy(tmp_path, np.zeros((4, 1)), name="wrong.json")  # 4 features for 4 states + bias
    p = g.start("controller", namespace="/c6", label="c6", parameters={"policy_file": str(wrong), "joints": ["cart", "pole"]})
    assert p.proc.wait(timeout=START) == 2
    assert "parameter 'policy_file'" in p.log_text() and "5 features needed" in p.log_text()
    two = _policy(tmp_path, np.zeros((5, 2)), name="two.json")
    p = g.start("controller", namespace="/c7", label="c7", parameters={"policy_file": str(two), "joints": ["cart", "pole"]})
    assert p.proc.wait(timeout=START) == 2 and "gives 2 actions, the task cart_pole takes 1" in p.log_text()
    p = g.start("controller", namespace="/c8", label="c8", parameters={"policy_file": str(_policy(tmp_path)),
                                                                        "joints": ["cart"]})
    assert p.proc.wait(timeout=START) == 2 and "joints has 1 names, the task has 2 position coordinates" in p.log_text()


def test_a_joint_state_without_a_named_joint_stops_the_controller(graph, tmp_path):
    """Refused and counted while it lasts (another publisher's joint subset is not fatal); a robot
    that never has the joint: exit 2 naming it once state_timeout passes without a valid state."""
    g = graph
    rig = Rig(g, tmp_path, "/c9", joints=["cart", "hinge"], state_timeout=6.0)  # (discovery at load: seconds)
    st = g.wait_until(lambda: (rig.state_pub.publish(_joint_state(0.0, 0.0, 0.0, 0.0)) or
                               ((d := rig.status()) and d["refused_states"] >= 2 and d)), 10.0, "refusals",
                      procs=[rig.proc])
    assert "has no joint 'hinge'" in st["last_error"] and st["state"] == "waiting_for_state"
    g.wait_until(lambda: rig.state_pub.publish(_joint_state(0.0, 0.0, 0.0, 0.0)) or not rig.proc.alive(), 15.0,
                 "the controller to stop", procs=[])
    assert rig.proc.proc.wait(timeout=10) == 2
    text = rig.proc.log_text()
    assert "parameter 'joints' = ['cart', 'hinge'] does not fit this robot: no valid state within 6 s" in text
    assert "has no joint 'hinge'" in text and "its joints: pole, cart" in text and "/c9/robot/state" in text


def test_a_robot_that_never_publishes_is_an_error_naming_the_topic(graph, tmp_path):
    g = graph
    p = g.start("controller", namespace="/c10", label="c10",
                parameters={"policy_file": str(_policy(tmp_path)), "joints": ["cart", "pole"],
                            "state_topic": "/nobody/joint_states", "state_timeout": 1.5})
    assert p.proc.wait(timeout=START) == 1
    text = p.log_text()
    assert "no state on /nobody/joint_states (joint_state) within 1.5 s" in text and "Traceback" not in text


def test_a_policy_topic_of_the_wrong_shape_is_refused(graph, tmp_path):
    from maxdt_interfaces.msg import PolicyParameters

    from maxdt_ros.ros.convert import policy_to_msg

    g = graph
    pub = g.node.create_publisher(PolicyParameters, "/c11/policy", qos.LATCHED)
    rig = Rig(g, tmp_path, "/c11", policy_file="", system="cart_pole", policy_topic="/c11/policy")
    g.wait_json("/c11/controller/status", lambda d: d["state"] == "no_policy")
    pub.publish(policy_to_msg(LinearGaussianPolicy(np.zeros((3, 1)), 1.0), system="cart_pole", role="target"))
    st = g.wait_json("/c11/controller/status", lambda d: d["refused_policies"] == 1)
    assert "refused" in st["last_error"] and st["state"] == "no_policy"
    pub.publish(policy_to_msg(LinearGaussianPolicy(THETA, 1.0), system="cart_pole", role="target"))
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "a command from the topic's policy", expect=[0.5])


def test_realtime_scheduling_is_applied_or_its_refusal_said(graph, tmp_path):
    """realtime_priority / cpu_affinity: in the status (every thread SCHED_FIFO, the process on
    the core asked), or, where the OS refuses, the refusal in the log and status and the node runs
    on; out-of-range values and a core not the node's: exit 2 naming the parameter."""
    import os

    g = graph
    core = min(os.sched_getaffinity(0))
    rig = Rig(g, tmp_path, "/c12", realtime_priority=5, cpu_affinity=[float(core)])
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "a command under SCHED_FIFO", expect=[0.5])
    rt = g.wait_json("/c12/controller/status", lambda d: d["commands"] >= 1)["realtime"]
    assert rt["cpus"] == [core], rt
    if rt["refused"]:
        assert rt["priority"] == 0 and "CAP_SYS_NICE" in rt["refused"][0]
        assert "running on without it" in rig.proc.log_text()
    else:
        assert rt["priority"] == 5
        from maxdt_ros.ros.realtime import current

        pid = rig.proc.proc.pid
        tids = os.listdir(f"/proc/{pid}/task")
        assert tids and all(current(int(t)) == ("fifo", 5) for t in tids)
        assert os.sched_getaffinity(pid) == {core}
    for label, params, needle in [("c13", {"realtime_priority": 100}, "parameter 'realtime_priority'"),
                                  ("c14", {"cpu_affinity": [100000.0]}, "parameter 'cpu_affinity' = [100000.0]")]:
        p = g.start("controller", namespace=f"/{label}", label=label,
                    parameters={"policy_file": str(_policy(tmp_path)), "joints": ["cart", "pole"],
                                "state_topic": f"/{label}/s", **params})
        assert p.proc.wait(timeout=START) == 2, p.log_text()
        assert needle in p.log_text(), p.log_text()


def test_bench_controller_watchdog_fires_on_every_stall():
    # behaviour only: every stall of the bench's robot trips the watchdog and the bench says how
    # late, in state periods; how late on a loaded machine is a speed goal, read from the bench's
    # JSON (benchmarks/bench_controller.py), not asserted in a timed test
    proc = _run([sys.executable, str(REPO / "benchmarks" / "bench_controller.py"), "--seconds", "2", "--stalls", "3",
                 "--watchdog-timeout", "0.015"], timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["latency_p99_ms"] > 0 and out["answered"] > 0
    periods = out["watchdog_periods"]
    assert len(periods) == 3 and all(math.isfinite(p) and p > 0 for p in periods), out
