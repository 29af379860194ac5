"""A foreign robot's bag -> traces (maxdt_ros.bags.foreign), without ROS: resampling onto the task's
step, cuts at resets / gaps / the excitation segment, bad bags named by topic, joint or field;
the transferred policy's formula; policy files; ``maxdt align`` on a robot's bag."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from maxdt_ros.bags import BagError, BagWriter, make_qos, make_typestore  # noqa: E402
from maxdt_ros.bags.foreign import StateMap, StateMapError, robot_traces  # noqa: E402
from maxdt_ros.core.mapping import InterStateMapping  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.policy_file import load_policy, save_policy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
JS, CMD = "sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray"


def write_robot_bag(path: Path, *, seconds=20.0, rate=100.0, hold=3, sigma=2.0, seed=0, names=("pole", "cart"),
                    command_len=1, command_topic="/robot/command", resets=True, gap_at=None, drop_joint=None,
                    pole_zero=0.0, pole_sign=1.0):
    """A cart-pole robot (the package's physics, other masses) at ``rate`` Hz on its own clock
    (stamps from 500 s), random commands held ``hold`` steps, self-resets when the pole falls.
    Its hinge reports ``pole_sign × θ + pole_zero`` wrapped to [-π, π) (``pole_zero=π, pole_sign=-1``:
    zero hanging, counted the other way) and ``pole_sign × θ_dot``.
    Returns the true series ``(t, states, actions)`` (actions[i] held over step i -> i+1), the model's θ."""
    sysr = make_system("cart_pole", params={"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6},
                       dt=1.0 / rate)
    store = make_typestore([JS, CMD])
    T = store.types
    rng = np.random.default_rng(seed)
    s = sysr.sample_start(rng, 1)
    ts, S, A = [], [], []
    with BagWriter(path, typestore=store) as w:
        w.add_topic("/robot/joint_states", JS, [make_qos(reliability="best_effort")])
        w.add_topic(command_topic, CMD, [make_qos()])
        wall = 10**18
        a = np.zeros(1)
        n = int(seconds * rate)
        for i in range(n):
            t = 500.0 + i / rate
            if gap_at is not None and gap_at[0] <= t - 500.0 < gap_at[1]:
                s = sysr.step(s, a[None, :])
                continue
            if resets and (abs(s[0, 2]) > 0.5 or abs(s[0, 0]) > 2.0):
                s = sysr.sample_start(rng, 1)
            x, xd, th, thd = s[0]
            hinge = (pole_sign * th + pole_zero + np.pi) % (2 * np.pi) - np.pi
            vals = {"cart": (x, xd), "pole": (hinge, pole_sign * thd)}
            jn = [j for j in names if j != drop_joint]
            stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
            msg = T[JS](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""), name=jn,
                        position=np.array([vals[j][0] for j in jn]), velocity=np.array([vals[j][1] for j in jn]),
                        effort=np.zeros(len(jn)))
            w.write("/robot/joint_states", bytes(store.serialize_cdr(msg, JS)), wall + i * 10**7)
            if i % hold == 0:
                a = rng.normal(0.0, sigma, 1)
                layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
                cm = T[CMD](layout=layout, data=np.repeat(a, command_len))
                w.write(command_topic, bytes(store.serialize_cdr(cm, CMD)), wall + i * 10**7 + 10**6)
            ts.append(t)
            S.append(s[0].copy())
            A.append(a.copy())
            s = sysr.step(s, a[None, :])
    return np.array(ts), np.array(S), np.array(A)


def test_resampling_onto_the_task_step_is_exact_for_held_commands(tmp_path):
    bag = tmp_path / "bag"
    t, S, A = write_robot_bag(bag, seconds=6.0, hold=3, resets=False, sigma=0.5)
    task = make_system("cart_pole")  # dt 0.02: every second robot state, commands held 3 robot steps
    tr = robot_traces(bag, "/robot/joint_states", "/robot/command", task, joints=["cart", "pole"], horizon=10)
    assert tr.dt == 0.02 and tr.state_rate == pytest.approx(100.0, rel=1e-6)
    assert tr.cuts["reset"] == 0 and tr.cuts["gap"] == 0 and tr.segments == 1
    # grid point j of trace i is robot state 20 i + 2 j; the action is the mean of the two held ones
    assert tr.lengths.tolist() == [10] * 29 + [9]  # and the segment's last 9 steps: a short trace
    for i in range(tr.n):
        for j in range(tr.lengths[i] + 1):
            d = tr.states[i, j] - S[20 * i + 2 * j]
            d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi  # theta is wrapped to [-pi, pi)
            np.testing.assert_allclose(d, 0.0, atol=1e-9)
        for j in range(tr.lengths[i]):
            np.testing.assert_allclose(tr.actions[i, j], 0.5 * (A[20 * i + 2 * j] + A[20 * i + 2 * j + 1]), atol=1e-9)
    assert tr.n == 30 and tr.steps == 299  # 600 states span 5.99 s: 299 steps of 0.02 s, 29 whole traces of 10
    assert np.isnan(tr.states[29, 10]).all() and np.isnan(tr.actions[29, 9]).all()  # the padding
    assert "x <- cart.position" in tr.state_map and "theta_dot <- pole.velocity" in tr.state_map


def test_traces_are_cut_at_resets_gaps_and_the_excitation_segment(tmp_path):
    bag = tmp_path / "bag"
    t, S, A = write_robot_bag(bag, seconds=30.0, sigma=3.0, gap_at=(10.0, 10.5))
    task = make_system("cart_pole")
    tr = robot_traces(bag, "/robot/joint_states", "/robot/command", task, joints=["cart", "pole"], horizon=10)
    assert tr.cuts["reset"] >= 3 and tr.cuts["gap"] == 1
    # no trace spans a reset: consecutive states follow the dynamics (small steps)
    step = np.nanmax(np.abs(np.diff(tr.states, axis=1)), axis=(0, 1))
    assert step[2] < 0.1 and step[0] < 0.1, step
    later = robot_traces(bag, "/robot/joint_states", "/robot/command", task, joints=["cart", "pole"], horizon=10,
                         start_time=20.0)
    assert 0 < later.n < tr.n and later.used <= 10.0 + 1e-9


def _cart_pole_traces(bag, state="/robot/joint_states", command="/robot/command", joints=("cart", "pole"), **kw):
    """``robot_traces`` of the test bag for the cart-pole task (joints cart, pole by default)."""
    return robot_traces(bag, state, command, make_system("cart_pole"), joints=list(joints), **kw)


def test_a_bag_without_the_command_topic_names_it(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=2.0, command_topic="/other/cmd")
    with pytest.raises(BagError, match=r"no command topic /robot/command in the bag \(topics: "
                                       r"/other/cmd \(std_msgs/msg/Float64MultiArray\), /robot/joint_states"):
        _cart_pole_traces(bag)
    with pytest.raises(BagError, match=r"no state topic /robot/js in the bag"):
        _cart_pole_traces(bag, "/robot/js", "/other/cmd")
    with pytest.raises(BagError, match=r"state topic /other/cmd is std_msgs/msg/Float64MultiArray, expected one of"):
        _cart_pole_traces(bag, "/other/cmd", "/other/cmd")


def test_commands_of_the_wrong_length_are_named(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=2.0, command_len=2)
    with pytest.raises(BagError, match=r"command 0 on /robot/command has 2 values in data, the task takes k = 1"):
        _cart_pole_traces(bag)


def test_a_joint_state_without_a_named_joint_names_it(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=1.0, drop_joint="pole")
    with pytest.raises(BagError, match=r"state message 0: JointState on /robot/joint_states has no joint 'pole' "
                                       r"\(state coordinate theta\); its joints: cart"):
        _cart_pole_traces(bag)
    with pytest.raises(BagError, match=r"joints has 3 names, the task has 2 position coordinates \(x, theta\)"):
        _cart_pole_traces(bag, joints=["a", "b", "c"])


def test_a_bag_too_short_to_align_says_how_much_is_needed(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=0.5, resets=False)
    with pytest.raises(BagError, match=r"too short to align: 0.49 s of robot time on /robot/joint_states \(50 "
                                       r"states, 17 commands on /robot/command\) gave 1 traces of up to 25 steps of "
                                       r"0.02 s \(24 steps in all\)"
                                       r".* at least 2 traces \(1.00 s of uncut, commanded robot time\) are needed"):
        _cart_pole_traces(bag)


def test_state_maps_for_joint_state_and_imu():
    names = make_system("cart_pole").state_names
    sm = StateMap.for_task("joint_state", names, state_map=["cart.position", "cart.velocity", "pole.position",
                                                            "pole.velocity"])

    class J:
        name = ["pole", "cart"]
        position = [0.1, 2.0]
        velocity = [0.3, 4.0]

    assert sm(J()).tolist() == [2.0, 4.0, 0.1, 0.3]
    with pytest.raises(StateMapError, match="expected '<joint>.position' or '<joint>.velocity'"):
        StateMap.for_task("joint_state", names, state_map=["cart", "cart.velocity", "pole.position", "pole.velocity"])
    with pytest.raises(StateMapError, match="need a state_map"):
        StateMap.for_task("imu", names)


def test_policy_files_round_trip_and_name_bad_files(tmp_path):
    pol = LinearGaussianPolicy(np.arange(5.0)[:, None], 1.5)
    p = save_policy(tmp_path / "p.json", pol, system="cart_pole", action_limit=[30.0])
    back, doc = load_policy(p)
    assert np.array_equal(back.theta, pol.theta) and doc["system"] == "cart_pole" and doc["action_limit"] == [30.0]
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a policy file"):
        load_policy(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="cannot read the policy file"):
        load_policy(tmp_path / "missing.json")


def _align(*args):
    return subprocess.run([sys.executable, "-m", "maxdt_ros.cli", "align", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=REPO)


def test_maxdt_align_on_a_robot_bag_writes_the_mapping_and_the_policy(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=40.0, sigma=3.0, hold=5)
    out, pol = tmp_path / "m.npz", tmp_path / "policy.json"
    proc = _align("--config", "config/experiments/cp_to_cp.yaml", "--target-bag", bag, "--target-state-topic",
                  "/robot/joint_states", "--target-command-topic", "/robot/command", "--joints", "cart", "pole",
                  "--out", out, "--policy-out", pol)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["traces"] > 20 and s["aligner"] == "dynamics" and s["target_system"] == "cart_pole"
    mp = InterStateMapping.load(out)
    assert mp.metadata["target_bag"] == str(bag) and "action_map" in mp.metadata
    policy, doc = load_policy(pol)
    assert doc["state_names"] == ["x", "x_dot", "theta", "theta_dot"] and policy.theta.shape == (5, 1)
    # the robot's own LQR (its physics at 100 Hz, the task's weights): the transferred policy stabilises it
    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.pg import rollout

    robot = make_system("cart_pole", params={"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6}, dt=0.01,
                        horizon=400)
    starts = robot.sample_start(np.random.default_rng(5), 30)
    cost = lambda p: -rollout(InProcessEnv(robot), p, starts, None, None).returns.mean()  # noqa: E731
    ratio = cost(policy) / cost(lqr_policy(robot, 1.0))
    print(json.dumps({"traces": s["traces"], "ratio_to_robot_lqr": ratio}))
    assert ratio < 2.0, ratio


def test_maxdt_align_on_a_bad_robot_bag_exits_2_naming_the_topic(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=1.0, command_topic="/other/cmd")
    proc = _align("--config", "config/experiments/cp_to_cp.yaml", "--target-bag", bag, "--target-state-topic",
                  "/robot/joint_states", "--target-command-topic", "/robot/command", "--joints", "cart", "pole",
                  "--out", tmp_path / "m.npz")
    assert proc.returncode == 2 and "no command topic /robot/command in the bag" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
