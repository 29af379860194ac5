"""A foreign robot's conventions on the bag path, without ROS (issue 24): one dt from the data to the fit
to the policy (``--target-dt``); per-coordinate offsets, signs and scales (``--joints cart:x,pole:theta:...``);
angles unwrapped about the goal; warnings by coordinate for states far from the goal or 2π jumps."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_foreign_bags import REPO, _align, write_robot_bag  # noqa: E402

from maxdt_ros.core.align import AlignContext, Traces, align  # noqa: E402
from maxdt_ros.core.mapping import InterStateMapping  # noqa: E402
from maxdt_ros.core.policy_file import load_policy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402

CP = str(REPO / "config/experiments/cp_to_cp.yaml")
STATE, COMMAND = "/robot/joint_states", "/robot/command"


def test_traces_on_another_step_than_their_task_are_refused():
    rng = np.random.default_rng(1000)
    s = make_system("cart_pole")
    tr = Traces(rng.normal(size=(4, 11, 4)) * 0.1, rng.normal(size=(4, 10, 1)), dt=0.04)
    with pytest.raises(ValueError, match=r"target traces are sampled every 0.04 s, the target task cart_pole's dt "
                                         r"is 0.02 s: its fitted model would run 2x too fast"):
        align("dynamics", Traces(tr.states, tr.actions, dt=0.02), tr, {}, AlignContext(s, s))
    with pytest.raises(ValueError, match="dt must be a positive number"):
        Traces(tr.states, tr.actions, dt=0.0)


def test_target_dt_is_one_dt_from_the_data_to_the_fit_to_the_policy(tmp_path):
    """--target-dt 0.04 on a 100 Hz robot: the fitted model is the one at the task's 0.02 s (it was exactly
    2x too fast: F[theta_dot, theta] 27.96 against 13.92, the action map 0.94 against 1.57), and the
    policy file says 0.04 s."""
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=40.0, sigma=3.0, hold=5)
    runs = {}
    for dt in (None, 0.04):
        out, pol = tmp_path / f"m{dt}.npz", tmp_path / f"p{dt}.json"
        args = ["--config", CP, "--target-bag", bag, "--target-state-topic", STATE, "--target-command-topic",
                COMMAND, "--joints", "cart", "pole", "--out", out, "--policy-out", pol]
        proc = _align(*args, *(["--target-dt", dt] if dt else []))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        runs[dt] = (InterStateMapping.load(out), load_policy(pol)[1], proc.stdout)
    F = {dt: np.asarray(m.metadata["target_model"]["F"]) for dt, (m, _, _) in runs.items()}
    C = {dt: float(np.asarray(m.metadata["action_map"])[0, 0]) for dt, (m, _, _) in runs.items()}
    assert F[0.04][3, 2] == pytest.approx(F[None][3, 2], rel=0.05), (F[0.04][3, 2], F[None][3, 2])
    assert C[0.04] == pytest.approx(C[None], rel=0.1), C
    assert runs[None][1]["dt"] == 0.02 and runs[0.04][1]["dt"] == 0.04
    assert "traces' step dt = 0.04 s" in runs[0.04][2] and "traces' step" not in runs[None][2]


def test_a_hanging_zero_sign_flipped_hinge_reads_as_the_task(tmp_path):
    """The same robot run twice, once with its hinge reporting the model's θ, once from hanging and counted the
    other way (upright = ±π, where [-π, π) wraps): with pole:theta:offset=pi:sign=-1 the traces are the same
    numbers; without it the aligner names θ (far from the goal, jumps by 2π)."""
    from maxdt_ros.bags.foreign import robot_traces

    plain, hang = tmp_path / "plain", tmp_path / "hang"
    write_robot_bag(plain, seconds=8.0, sigma=2.0, hold=5)
    write_robot_bag(hang, seconds=8.0, sigma=2.0, hold=5, pole_zero=np.pi, pole_sign=-1.0)
    task = make_system("cart_pole")
    a = robot_traces(plain, STATE, COMMAND, task, joints=["cart", "pole"], horizon=25)
    b = robot_traces(hang, STATE, COMMAND, task, joints=["cart:x,pole:theta:offset=pi:sign=-1"], horizon=25)
    assert a.n == b.n > 5 and a.cuts == b.cuts
    np.testing.assert_allclose(b.states, a.states, atol=1e-9)
    np.testing.assert_allclose(b.actions, a.actions, atol=1e-12)
    assert "theta <- -(pole.position - 3.14159) (wrapped about the goal)" in b.state_map
    assert "theta_dot <- -pole.velocity" in b.state_map
    # coordinates named, in another order: the same
    c = robot_traces(hang, STATE, COMMAND, task, joints=["pole:theta:sign=-1:offset=pi", "cart:x"], horizon=25)
    np.testing.assert_array_equal(c.states, b.states)
    # as recorded: θ sits at ±π, and wrapping in [-π, π) makes it jump by 2π
    raw = robot_traces(hang, STATE, COMMAND, task, joints=["cart", "pole"], horizon=25)
    from maxdt_ros.core.align import _checks

    w = _checks.check_goal_region(raw.states, task, "target")
    assert any(x.startswith("target state 'theta' sits far from the task's goal") for x in w), w
    assert any(x.startswith("target state 'theta' jumps by about 6.28") for x in w), w
    assert not any("'x'" in x for x in w), w
    assert _checks.check_goal_region(b.states, task, "target") == []


@pytest.mark.parametrize("joints, needle", [
    (["cart", "pole:offset=pie"], "entry 'pole:offset=pie': offset: expected a number (or pi, -pi, pi/2, 2*pi)"),
    (["cart", "pole:sign=2"], "sign must be 1 or -1, got '2'"),
    (["cart", "pole:scale=0"], "scale must be non-zero"),
    (["cart", "pole:gain=2"], "'gain=2' is not offset=<value>, sign=<+1|-1> or scale=<value>"),
    (["cart:x", "pole:phi"], "'phi' is not a position coordinate of the task (x, theta)"),
    (["cart:x", "pole"], "name the task's coordinate for every joint or for none"),
    (["cart:x", "pole:x"], "a coordinate is named twice"),
])
def test_bad_joint_transforms_are_named(joints, needle):
    from maxdt_ros.bags.foreign import StateMap, StateMapError

    with pytest.raises(StateMapError) as exc:
        StateMap.for_task("joint_state", make_system("cart_pole").state_names, joints=joints)
    assert needle in str(exc.value)


def test_hanging_zero_robot_through_maxdt_align_is_within_2x_its_lqr(tmp_path):
    """The lines of docs/robot.md with the hinge's offset and sign only: the transferred policy, run on the robot's own
    physics in the robot's convention (hinge from hanging, other sign), within 2x the robot's own LQR; maxdt
    align prints no warning. Without the offset it names θ on the terminal."""
    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.pg import rollout

    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=40.0, sigma=3.0, hold=5, pole_zero=np.pi, pole_sign=-1.0)
    out, pol = tmp_path / "m.npz", tmp_path / "policy.json"
    base = ["--config", CP, "--target-bag", bag, "--target-state-topic", STATE, "--target-command-topic", COMMAND,
            "--out", out, "--policy-out", pol]
    proc = _align(*base, "--joints", "cart:x,pole:theta:offset=pi:sign=-1")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning:" not in proc.stderr, proc.stderr
    policy, _ = load_policy(pol)
    params = {"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6}
    robot = make_system("cart_pole", params=params, dt=0.01, horizon=400)
    starts = robot.sample_start(np.random.default_rng(5), 30)
    cost = lambda p: -rollout(InProcessEnv(robot), p, starts, None, None).returns.mean()  # noqa: E731
    ratio = cost(policy) / cost(lqr_policy(robot, 1.0))
    print(json.dumps({"ratio_to_robot_lqr": ratio}))
    assert ratio < 2.0, ratio
    bad = _align(*base, "--joints", "cart", "pole")
    assert bad.returncode == 0, bad.stderr
    lines = [x for x in bad.stderr.splitlines() if x.startswith("warning: ")]
    assert any("target state 'theta' sits far from the task's goal" in x for x in lines), bad.stderr
    assert any("target state 'theta' jumps by about 6.28" in x for x in lines), bad.stderr
    # and the policy it gives fails on the robot: that is why it is named
    bad_policy, _ = load_policy(pol)
    print(json.dumps({"ratio_without_offset": cost(bad_policy) / cost(lqr_policy(robot, 1.0))}))


def test_delay_estimates_that_the_bag_does_not_determine_are_named():
    from maxdt_ros.bags.foreign import _delay_warnings

    sharp = {-1: 1.26, 0: 0.0034, 1: 1.26}
    assert _delay_warnings(sharp, 0, 1, "/c") == []
    edge = _delay_warnings({1: 0.9, 2: 0.5, 3: 0.1}, 3, 3, "/c")
    assert len(edge) == 1 and "the command delay estimate is +3 state periods, the edge of its range -3..3" in edge[0]
    flat = _delay_warnings({-1: 1.00, 0: 0.95, 1: 1.02}, 0, 3, "/c")
    assert len(flat) == 1 and "flat: delay +0 fits with residual 0.95, delay -1 with 1" in flat[0]
    assert "--command-delay" in flat[0]
    assert "no command delay could be estimated" in _delay_warnings({}, 0, 3, "/c")[0]


def test_command_delay_is_taken_as_given(tmp_path):
    """--command-delay: no estimate (no residuals, no warning about it), the delay in the summary."""
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=40.0, sigma=3.0, hold=5)
    out = tmp_path / "m.npz"
    base = ["--config", CP, "--target-bag", bag, "--target-state-topic", STATE, "--target-command-topic", COMMAND,
            "--joints", "cart", "pole", "--out", out]
    proc = _align(*base, "--command-delay", "0")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["command_delay"] == 0 and s["delay_residuals"] == {} and "delay" not in proc.stderr
    est = json.loads(_align(*base).stdout.strip().splitlines()[-1])
    assert est["command_delay"] == 0 and len(est["delay_residuals"]) == 7  # the test robot: sharp at 0


def test_a_live_message_reads_as_in_the_bag_about_the_goal():
    """The controller's path (StateMap on one message, with the task): the hinge at ±π ∓ 0.01 (upright, either
    side of the wrap) is θ = ±0.01, no jump; without the task the angle is not wrapped (the controller must
    pass system=... to StateMap.for_task)."""
    from types import SimpleNamespace

    from maxdt_ros.bags.foreign import StateMap

    task = make_system("cart_pole")
    smap = StateMap.for_task("joint_state", task.state_names, joints=["cart:x,pole:theta:offset=pi:sign=-1"],
                             system=task)
    for th in (0.01, -0.01, 0.4, -3.0):
        hinge = (-th + np.pi + np.pi) % (2 * np.pi) - np.pi
        msg = SimpleNamespace(name=["pole", "cart"], position=[hinge, 0.25], velocity=[-0.5, 0.1], effort=[0.0, 0.0])
        np.testing.assert_allclose(smap(msg), [0.25, 0.1, th, 0.5], atol=1e-12)
    bare = StateMap.for_task("joint_state", task.state_names, joints=["cart:x,pole:theta:offset=pi:sign=-1"])
    msg = SimpleNamespace(name=["pole", "cart"], position=[-np.pi + 0.01, 0.0], velocity=[0.0, 0.0], effort=[0.0, 0.0])
    assert bare(msg)[2] == pytest.approx(2 * np.pi - 0.01)  # what the controller sees without the task


def test_short_episodes_are_used(tmp_path):
    """A robot that falls often (σ = 15 N, resets within about a second): with traces of 100 steps (2 s) no
    episode is long enough for a whole one (the bag was 'too short to align'); its short traces are used,
    every step of them, and the policy is within 2x the robot's LQR."""
    from maxdt_ros.bags import BagError
    from maxdt_ros.bags.foreign import robot_traces
    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.pg import rollout

    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=30.0, sigma=15.0, hold=5)
    task = make_system("cart_pole")
    with pytest.raises(BagError, match="too short to align"):
        robot_traces(bag, STATE, COMMAND, task, joints=["cart", "pole"], horizon=100, min_steps=100)
    tr = robot_traces(bag, STATE, COMMAND, task, joints=["cart", "pole"], horizon=100)
    assert tr.lengths is not None and tr.n == tr.segments and tr.steps == int(tr.lengths.sum()) > 1000
    # every step of the uncut segments: the same steps as traces of 25 (their whole windows and tails)
    assert robot_traces(bag, STATE, COMMAND, task, joints=["cart", "pole"], horizon=25).steps == tr.steps
    out, pol = tmp_path / "m.npz", tmp_path / "policy.json"
    proc = _align("--config", CP, "--target-bag", bag, "--target-state-topic", STATE, "--target-command-topic",
                  COMMAND, "--joints", "cart", "pole", "--horizon", "100", "--out", out, "--policy-out", pol)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["short_traces"] == s["traces"] == tr.n and s["steps"] == tr.steps
    robot = make_system("cart_pole", params={"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6}, dt=0.01,
                        horizon=400)
    starts = robot.sample_start(np.random.default_rng(5), 30)
    cost = lambda p: -rollout(InProcessEnv(robot), p, starts, None, None).returns.mean()  # noqa: E731
    ratio = cost(load_policy(pol)[0]) / cost(lqr_policy(robot, 1.0))
    print(json.dumps({"short_traces": tr.n, "steps": tr.steps, "ratio_to_robot_lqr": ratio}))
    assert ratio < 2.0, ratio
