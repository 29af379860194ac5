"""Issue 25 (item 2) and issue 24 (item 6): a controller safe to leave running, checked on the robot
side. One safe (zero) command after every kind of exit (stop, SIGINT, SIGTERM, a bad parameter
found after start, a fatal error); commands finite and within limits or none (an overflowing
θᵀΦ(s) is refused); states lacking a joint, with short arrays, empty, or an Imu without orientation:
refused and counted, not fatal, the watchdog's zero once they persist; the policy topic refuses
another system and older iterations and runs σ = 0; commands padded or indexed for a robot that
expects more values; policy files with fields of the wrong type and a missing policy said in one
line (exit 2); the automatic watchdog's rule."""

from __future__ import annotations

import math
import signal
import sys

import numpy as np
import pytest

from ros_util import Graph, graph  # noqa: E402,F401  (fixture)

from sensor_msgs.msg import Imu, JointState  # noqa: E402

from maxdt_ros.core.policy_file import read_policy_document, save_policy  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.ros import qos  # noqa: E402
from maxdt_ros.ros.nodes import controller as C  # noqa: E402
from maxdt_ros.ros.params import ParameterError  # noqa: E402
from maxdt_ros.ros.process import node_command  # noqa: E402

from test_controller import START, THETA, Rig, _joint_state, _policy  # noqa: E402


def _wait_last_command(g: Graph, rig: Rig, expect, what: str) -> None:
    """The robot's last command becomes ``expect`` (the controller may have exited)."""
    g.wait_until(lambda: rig.commands and rig.commands[-1][1] == expect, 10.0, what, procs=[])


def _commanding(rig: Rig) -> list:
    """A non-zero command reaches the robot (the state gives a = 0.5 + 10 * 0.2 = 2.5)."""
    return rig.send_until_commanded(_joint_state(0.0, 0.0, 0.2, 0.0), "a non-zero command", expect=[2.5])


# ----------------------------------------------------------------- a zero command after every exit


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_leaves_the_robot_a_zero_command(graph, tmp_path, sig):
    g = graph
    ns = f"/z{int(sig)}"
    rig = Rig(g, tmp_path, ns)
    _commanding(rig)
    rig.proc.proc.send_signal(sig)
    assert rig.proc.proc.wait(timeout=START) == 0
    _wait_last_command(g, rig, [0.0], f"the zero command after {sig.name}")
    assert [2.5] in [a for _, a in rig.commands]
    assert "one zero command sent" in rig.proc.log_text()


def test_a_bad_parameter_found_after_start_leaves_a_zero_command(graph, tmp_path):
    """Every state lacks the joint the map names: refused (not fatal at the first), then exit 2
    naming the parameter once state_timeout passes with no valid state, and a zero command."""
    g = graph
    rig = Rig(g, tmp_path, "/z3", joints=["cart", "hinge"], state_timeout=6.0)  # (discovery at load: seconds)
    g.wait_until(lambda: rig.state_pub.publish(_joint_state(0.0, 0.0, 0.0, 0.0)) or not rig.proc.alive(), 20.0,
                 "the controller to give up", procs=[])
    assert rig.proc.proc.wait(timeout=10) == 2
    _wait_last_command(g, rig, [0.0], "the zero command before exit 2")
    text = rig.proc.log_text()
    assert "parameter 'joints' = ['cart', 'hinge'] does not fit this robot" in text
    assert "has no joint 'hinge'" in text and "its joints: pole, cart" in text and "/z3/robot/state" in text
    assert "Traceback" not in text


FAULT = """
import sys
from maxdt_ros.ros.nodes import controller as c
orig, n = c.ControllerNode._on_state, [0]
def failing(self, *a):
    n[0] += 1
    if n[0] > 10:
        raise RuntimeError("injected fault after 10 states")
    return orig(self, *a)
c.ControllerNode._on_state = failing
sys.exit(c.main(sys.argv[1:]))
"""


def test_a_fatal_error_leaves_the_robot_a_zero_command(graph, tmp_path):
    g = graph
    ns = "/z4"
    cmd = node_command("controller", namespace=ns, parameters={
        "policy_file": str(_policy(tmp_path, name="z4.json")), "state_topic": "robot/state",
        "command_topic": "robot/command", "joints": ["cart", "pole"]})
    cmd = [sys.executable, "-c", FAULT] + cmd[cmd.index("--ros-args"):]
    # the Rig's publisher and command collector around a controller started by hand
    rig = Rig.__new__(Rig)
    rig.g, rig.ns, rig.commands = g, ns, []
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import Float64MultiArray
    import time

    rig.state_pub = g.node.create_publisher(JointState, f"{ns}/robot/state", qos_profile_sensor_data)
    g.node.create_subscription(Float64MultiArray, f"{ns}/robot/command",
                               lambda m: rig.commands.append((time.monotonic(), list(m.data))), qos.FREERUN_COMMAND)
    rig.proc = g.run_command(cmd, label="z4")
    g.wait_until(lambda: rig.state_pub.get_subscription_count() >= 1 and
                 g.node.count_publishers(f"{ns}/robot/command") >= 1, START, "the controller's topics",
                 procs=[rig.proc])
    _commanding(rig)
    g.wait_until(lambda: rig.state_pub.publish(_joint_state(0.0, 0.0, 0.2, 0.0)) or not rig.proc.alive(), 20.0,
                 "the injected fault", procs=[])
    assert rig.proc.proc.wait(timeout=10) == 1
    _wait_last_command(g, rig, [0.0], "the zero command after a fatal error")
    text = rig.proc.log_text()
    assert "injected fault after 10 states" in text and "RuntimeError: one zero command sent" in text


def test_stop_and_a_configured_safe_command_on_a_padded_command(graph, tmp_path):
    """A robot expecting 3 values with the task's force at index 2: commands [s0, s1, a], the rest
    safe_command's; its safe command on SIGINT."""
    g = graph
    rig = Rig(g, tmp_path, "/z5", command_size=3, command_indices=[2], safe_command=[7.0, -1.0, 0.25])
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.2, 0.0), "a padded command", expect=[7.0, -1.0, 2.5])
    rig.send_until_commanded(_joint_state(0.0, 0.0, 3.0, 0.0), "a saturated padded command",
                             expect=[7.0, -1.0, 30.0])
    rig.proc.proc.send_signal(signal.SIGINT)
    assert rig.proc.proc.wait(timeout=START) == 0
    _wait_last_command(g, rig, [7.0, -1.0, 0.25], "the safe command after SIGINT")
    assert "one safe command sent" in rig.proc.log_text()


# ----------------------------------------------------------------- refusals


def test_states_that_lack_a_joint_or_overflow_are_refused_not_fatal(graph, tmp_path):
    g = graph
    rig = Rig(g, tmp_path, "/r1", watchdog_timeout=0.4)
    _commanding(rig)
    bad = [
        JointState(name=["cart"], position=[0.0], velocity=[0.0]),  # another publisher's subset
        JointState(name=["pole", "cart"], position=[0.0, 0.0], velocity=[]),  # empty velocity
        JointState(name=["pole", "cart"], position=[0.0], velocity=[0.0, 0.0]),  # position shorter than name
        JointState(),  # empty (a corrupt sample deserialised)
        JointState(name=["pole", "cart"], position=[0.0, -1e308], velocity=[1e308, 0.0]),  # θᵀΦ(s) overflows
    ]
    n = len(rig.commands)

    def refused_all():
        for m in bad:
            rig.state_pub.publish(m)
        d = rig.status()
        return d if d and d["refused_by_reason"].get("state_map", 0) >= 3 and \
            d["refused_by_reason"].get("command_not_finite", 0) >= 1 and d else None

    st = g.wait_until(refused_all, 15.0, "the refusals", procs=[rig.proc])
    assert rig.proc.alive()
    # the refused states persisted past the watchdog: one zero command, said once
    st = g.wait_json("/r1/controller/status", lambda d: d["state"] == "stale", what="the watchdog")
    after = [a for _, a in rig.commands[n:]]
    assert after and after[-1] == [0.0] and all(a in ([0.0], [2.5]) for a in after), after
    assert all(np.isfinite(a).all() and abs(a[0]) <= 30.0 for _, a in rig.commands)
    text = rig.proc.log_text()
    assert "has no joint 'pole'" in text and "velocity has 0 values for 2 joints" in text
    assert "not finite (θᵀΦ(s) overflows" in text and "stopped commanding" in text
    _commanding(rig)  # valid states again: commanding again


def _imu(roll=0.1, cov0=0.0, zero=False):
    m = Imu()
    if not zero:
        m.orientation.x, m.orientation.w = math.sin(roll / 2), math.cos(roll / 2)
    else:
        m.orientation.w = 0.0
    m.orientation_covariance[0] = cov0
    return m


def test_an_imu_without_orientation_is_refused(graph, tmp_path):
    g = graph
    theta = np.zeros((7, 4))
    theta[0, 0] = 1.0  # force1 = roll
    pol = _policy(tmp_path, theta, system="quadrotor", name="qr.json")
    rig = Rig(g, tmp_path, "/r2", msg_type=Imu, policy_file=str(pol), state_type="imu", joints=[])
    a = rig.send_until_commanded(_imu(0.1), "a command from an Imu")
    assert a == pytest.approx([0.1, 0.0, 0.0, 0.0], abs=1e-9)
    n = len(rig.commands)
    st = g.wait_until(lambda: (rig.state_pub.publish(_imu(0.2, cov0=-1.0)) or rig.state_pub.publish(_imu(zero=True))
                               or ((d := rig.status()) and d["refused_by_reason"].get("imu_no_orientation", 0) >= 2
                                   and d)), 10.0, "the Imu refusals", procs=[rig.proc])
    assert len(rig.commands) == n and rig.proc.alive()
    text = rig.proc.log_text()
    assert "orientation_covariance[0] = -1" in text and "no orientation" in st["last_error"]


def test_policy_topic_checks_system_and_iteration_and_runs_a_deterministic_policy(graph, tmp_path):
    from maxdt_interfaces.msg import PolicyParameters

    from maxdt_ros.ros.convert import policy_to_msg

    g = graph
    pub = g.node.create_publisher(PolicyParameters, "/r3/policy", qos.LATCHED)
    rig = Rig(g, tmp_path, "/r3", policy_file="", system="cart_pole", policy_topic="/r3/policy")

    def sent(msg, refused: int, policies: int):
        pub.publish(msg)
        return g.wait_json("/r3/controller/status",
                           lambda d: d["refused_policies"] == refused and d["policies"] == policies)

    # a quadrotor policy of the right shape for a cart-pole (5 features, 1 action): refused by system
    st = sent(policy_to_msg(LinearGaussianPolicy(THETA, 1.0), system="quadrotor", role="target", iteration=1), 1, 0)
    assert "for system 'quadrotor', the controller runs cart_pole" in st["last_error"]
    # σ = 0 (deterministic: only the mean is used)
    det = PolicyParameters(system="cart_pole", role="target", iteration=5, n_features=5, k=1,
                           theta=THETA.ravel().tolist(), sigma=[0.0], feature_map="state_bias")
    sent(det, 1, 1)
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "the deterministic policy", expect=[0.5])
    # an older iteration after a newer one: refused, the running policy kept
    old = policy_to_msg(LinearGaussianPolicy(np.zeros((5, 1)), 1.0), system="cart_pole", role="target", iteration=3)
    st = sent(old, 2, 1)
    assert "iteration 3 is older than the running policy's 5" in st["last_error"]
    rig.send_until_commanded(_joint_state(0.0, 0.0, 0.0, 0.0), "the running policy kept", expect=[0.5])
    # a finite θ whose commands overflow: accepted, its overflowing commands refused
    huge = np.array([[1e308], [-1e308], [0.0], [0.0], [0.0]])
    sent(policy_to_msg(LinearGaussianPolicy(huge, 1.0), system="cart_pole", role="target", iteration=6), 2, 2)
    n = len(rig.commands)
    st = g.wait_until(lambda: rig.state_pub.publish(_joint_state(2.0, 0.0, 0.0, 0.0)) or
                      ((d := rig.status()) and d["refused_by_reason"].get("command_not_finite", 0) >= 1 and d),
                      10.0, "the overflow refusal", procs=[rig.proc])
    assert all(np.isfinite(a).all() for _, a in rig.commands[n:])
    rig.send_until_commanded(_joint_state(1e-307, 0.0, 0.0, 0.0), "a finite command from the huge policy",
                             expect=[10.0])


def test_refusals_at_start_up_say_what_is_missing(graph, tmp_path):
    g = graph
    p = g.start("controller", namespace="/s1", label="s1", parameters={"joints": ["cart", "pole"]})
    assert p.proc.wait(timeout=START) == 2
    assert "no policy: set policy_file" in p.log_text() and "names no system" not in p.log_text()
    p = g.start("controller", namespace="/s2", label="s2", parameters={"policy_topic": "/x/policy",
                                                                        "joints": ["cart", "pole"]})
    assert p.proc.wait(timeout=START) == 2
    assert "with policy_topic alone the controller needs the task: set system" in p.log_text()
    bad = tmp_path / "bad_limit.json"
    bad.write_text(_policy(tmp_path).read_text().replace('"action_limit": null', '"action_limit": "abc"'))
    p = g.start("controller", namespace="/s3", label="s3", parameters={"policy_file": str(bad),
                                                                        "joints": ["cart", "pole"]})
    assert p.proc.wait(timeout=START) == 2
    text = p.log_text()
    assert f"{bad}: field 'action_limit' = 'abc': expected" in text and "Traceback" not in text
    p = g.start("controller", namespace="/s4", label="s4", parameters={
        "policy_file": str(_policy(tmp_path, name="s4.json")), "joints": ["cart", "pole"], "command_size": 2,
        "command_indices": [2]})
    assert p.proc.wait(timeout=START) == 2
    assert "parameter 'command_indices' = [2]: index 2 is outside the command (command_size 2" in p.log_text()


# ----------------------------------------------------------------- in-process: files, shapes, the rule


@pytest.mark.parametrize("field,value,expected", [
    ("action_limit", "abc", "expected null (the task's), a number > 0 or 1 numbers > 0"),
    ("action_limit", {"a": 1}, "expected null (the task's)"),
    ("action_limit", 0, "expected null (the task's)"),
    ("action_limit", [], "expected null (the task's)"),
    ("action_limit", [1.0, 2.0], "expected null (the task's)"),
    ("action_limit", True, "expected null (the task's)"),
    ("state_names", 5, "expected a list of strings or null"),
    ("state_names", ["x", 1], "expected a list of strings or null"),
    ("system", 3, "expected a string"),
    ("theta", "abc", "expected a non-empty list of equally long"),
    ("theta", [[1.0], [2.0, 3.0]], "expected a non-empty list of equally long"),
    ("theta", [[float("nan")]], "expected a non-empty list of equally long"),
    ("sigma", -1.0, "expected a number >= 0"),
    ("sigma", "x", "expected a number >= 0"),
    ("features", "cubic", "expected one of 'state', 'state_bias'"),
    ("dt", -0.1, "expected a number > 0"),
    ("metadata", [1], "expected an object or null"),
])
def test_policy_file_fields_of_the_wrong_type_name_file_and_field(tmp_path, field, value, expected):
    import json

    path = _policy(tmp_path)
    doc = json.loads(path.read_text())
    doc[field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as err:
        read_policy_document(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: field '{field}' = ") and expected in msg, msg
    assert "\n" not in msg


def test_policy_file_round_trip_and_a_deterministic_policy(tmp_path):
    path = save_policy(tmp_path / "p.json", LinearGaussianPolicy(THETA, 1.0), system="cart_pole",
                       state_names=["x", "x_dot", "theta", "theta_dot"], action_limit=[30.0], dt=0.02)
    doc = read_policy_document(path)
    assert np.array_equal(doc["theta"], THETA) and doc["action_limit"] == [30.0] and doc["dt"] == 0.02
    text = path.read_text().replace('"sigma": [\n  1.0\n ]', '"sigma": [0.0]')
    assert '"sigma": [0.0]' in text
    path.write_text(text)
    assert read_policy_document(path)["sigma"].tolist() == [0.0]  # deterministic: the controller runs it
    pol = C.MeanPolicy(read_policy_document(path)["theta"], "state_bias")
    s = np.array([0.1, -0.2, 0.05, 0.1])
    assert np.array_equal(pol.mean(s), LinearGaussianPolicy(THETA, 1.0).mean(s[None, :])[0])


def test_the_controllers_mean_is_the_policys_mean_bit_for_bit():
    """The controller's plain-float hot path (one action) and its numpy path (several) give the
    doubles LinearGaussianPolicy.mean gives (what the in-process path runs)."""
    rng = np.random.default_rng(1002)
    for i in range(3000):
        k, m, f = int(rng.integers(1, 5)), int(rng.integers(1, 7)), ("state", "state_bias")[i % 2]
        theta = rng.standard_normal((m + (f == "state_bias"), k)) * 10.0 ** rng.uniform(-3, 3)
        s = rng.standard_normal(m) * 10.0 ** rng.uniform(-3, 3)
        assert np.array_equal(C.MeanPolicy(theta, f).mean(s), LinearGaussianPolicy(theta, 1.0, f).mean(s[None])[0])


def test_command_shape_pads_indexes_saturates_and_refuses_inconsistent_values():
    shape = C.CommandShape(np.array([5.0, 1.0]), 4, [3, 0], [0.5, 9.0, -9.0, 0.0])
    assert shape.command(np.array([7.0, -0.25])) == [-0.25, 9.0, -9.0, 5.0]
    assert shape.command(np.array([np.nan, 0.0])) is None and shape.command(np.array([np.inf, 0.0])) is None
    assert shape.safe == [0.5, 9.0, -9.0, 0.0]
    plain = C.CommandShape(np.array([2.0]))
    assert plain.command(np.array([-3.0])) == [-2.0] and plain.safe == [0.0] and plain.is_zero_safe()
    cases = [
        ((np.array([1.0, 1.0]), 1, None, None), "parameter 'command_size' = 1: the task has 2 actions"),
        ((np.array([1.0, 1.0]), 3, [0], None), "parameter 'command_indices' = [0]: expected 2 (one per action"),
        ((np.array([1.0, 1.0]), 3, [0, 0], None), "the indices must be distinct"),
        ((np.array([1.0, 1.0]), 3, [0, 3], None), "index 3 is outside the command (command_size 3: 0 to 2)"),
        ((np.array([1.0, 1.0]), 3, [0, 1.5], None), "parameter 'command_indices' = [0, 1.5]: expected integers"),
        ((np.array([1.0, 1.0]), 3, [0, 1], [0.0, 0.0]), "parameter 'safe_command' = [0.0, 0.0]: expected 3 values"),
        ((np.array([1.0, 1.0]), 3, [0, 1], [0.0, 2.0, 0.0]), "value 2.0 at index 1 (action 1) is outside its limit"),
        ((np.array([1.0]), 0, None, [float("nan")]), "expected finite values"),
    ]
    for args, text in cases:
        with pytest.raises(ParameterError) as err:
            C.CommandShape(*args)
        assert text in str(err.value), str(err.value)


def test_the_automatic_watchdog_rule():
    assert C.auto_watchdog_timeout([0.01] * 5) == C.AUTO_UNMEASURED_S  # not measured yet
    # a steady 100 Hz and 50 Hz robot: the 0.2 s floor (20 and 10 periods)
    assert C.auto_watchdog_timeout([0.01] * 3000) == pytest.approx(C.AUTO_FLOOR_S)
    assert C.auto_watchdog_timeout([0.02] * 3000) == pytest.approx(C.AUTO_FLOOR_S)
    # a 20 Hz robot: 5 periods
    assert C.auto_watchdog_timeout([0.05] * 3000) == pytest.approx(0.25)
    # a loaded machine: 0.2 % of the periods 80 ms -> 3 times the 99.9th percentile
    per = [0.01] * 2994 + [0.08] * 6
    assert C.auto_watchdog_timeout(per) == pytest.approx(C.AUTO_QUANTILE_FACTOR * np.percentile(per, 99.9))
    assert C.AUTO_QUANTILE_FACTOR == 3.0 and C.auto_watchdog_timeout(per) == pytest.approx(0.24)
    assert C.AUTO_FLOOR_S == 0.2
    # never longer than the ceiling
    assert C.auto_watchdog_timeout([0.5] * 100) == C.AUTO_CEILING_S
