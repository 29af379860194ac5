"""The gymnasium simulator node: a gymnasium environment stands in for a robot on the graph. Every
JointState it publishes is the environment's step of the previous one under the held command (checked
against the in-process GymEnv, exactly); a command of the wrong length is ignored; a bad task file
exits 2 naming the parameter."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
import yaml

pytest.importorskip("gymnasium", reason="gymnasium is not installed (the extra `gym`)")

from ros_util import REPO, graph  # noqa: E402,F401  (fixture)

from maxdt_ros.core.gym_env import gym_env  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.systems.task_file import task_document  # noqa: E402


def _command(argv):
    return [sys.executable, "-m", "maxdt_ros.ros.nodes.gym_simulator", "--ros-args", *argv]


def test_gym_simulator_publishes_the_environments_steps(graph, tmp_path):  # noqa: F811
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    g = graph
    doc = {**task_document(make_system("cart_pole")), "gym": {"id": "gym_test_envs:ContinuousCartPole-v0"},
           "safe_box": [100.0] * 4}  # no new episode within the steps checked
    task = tmp_path / "task.yaml"
    task.write_text(yaml.safe_dump(doc))
    env_extra = {"PYTHONPATH": os.pathsep.join([str(REPO / "test"), os.environ.get("PYTHONPATH", "")])}
    got: list = []
    g.node.create_subscription(JointState, "/gym/joint_states", got.append, 100)
    node = g.run_command(_command(["-r", "__ns:=/gym", "-p", f"task_file:={task}", "-p", "joints:=[cart, pole]",
                                   "-p", "seed:=4"]), label="gym_simulator", env_extra=env_extra)
    g.wait_until(lambda: got and g.node.count_subscribers("/gym/command") >= 1, 60.0, "the first state",
                 procs=[node])
    pub = g.node.create_publisher(Float64MultiArray, "/gym/command", 10)
    pub.publish(Float64MultiArray(data=[1.0, 2.0]))  # wrong length: ignored
    g.wait_until(lambda: "command ignored" in node.log_text(), 30.0, "the refusal", procs=[node])
    n0 = len(got)
    pub.publish(Float64MultiArray(data=[0.5]))
    g.wait_until(lambda: len(got) >= n0 + 40, 60.0, "40 steps", procs=[node])
    node.stop()
    msgs = got[n0 - 1:]
    assert all(m.name == ["cart", "pole"] for m in msgs)
    states = np.array([[m.position[0], m.velocity[0], m.position[1], m.velocity[1]] for m in msgs])
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs])
    np.testing.assert_allclose(np.diff(stamps), 0.02, atol=1e-6)  # one message per step of its clock
    first = int(np.flatnonzero(np.any(np.diff(states, axis=0) != 0, axis=1))[0])  # the first step (the command's)
    ref = gym_env(task, seed=0)
    for i in range(first, len(states) - 1):  # from then on every message is a step under the held command
        ref.reset(states[i][None])
        np.testing.assert_array_equal(ref.step(np.array([[0.5]]))[0], states[i + 1])
    assert len(states) - 1 - first >= 30


def test_gym_simulator_refuses_a_bad_task_file(graph, tmp_path):  # noqa: F811
    bad = tmp_path / "bad.yaml"
    bad.write_text("gym: {id: MountainCarContinuous-v0}\nstate_names: [x, x_dot]\n")
    node = graph.run_command(_command(["-p", f"task_file:={bad}"]), label="gym_bad")
    assert node.proc.wait(timeout=60) == 2
    assert "parameter 'task_file'" in node.log_text() and "missing field" in node.log_text()


def test_a_gymnasium_environment_stands_in_for_a_robot_record_align(graph, tmp_path):  # noqa: F811
    """gym_simulator + the package's recorder + random excitation -> a bag; ``maxdt align --target-task``
    on it -> a policy that balances the environment (its hinge counted the other way, its own masses),
    evaluated in-process on the same environment against its own LQR."""
    import json
    import subprocess

    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from maxdt_ros.core.gym_env import GymEnv
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.pg import evaluate, rollout
    from maxdt_ros.core.policy import LinearGaussianPolicy
    from maxdt_ros.core.policy_file import load_policy

    g = graph
    params = {"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6}
    doc = {**task_document(make_system("cart_pole")),
           "gym": {"id": "gym_test_envs:ContinuousCartPole-v0", "kwargs": {"params": params}}}
    task = tmp_path / "task.yaml"
    task.write_text(yaml.safe_dump(doc))
    env_extra = {"PYTHONPATH": os.pathsep.join([str(REPO / "test"), os.environ.get("PYTHONPATH", "")])}
    bag = tmp_path / "bag"
    sim = g.run_command(_command(["-r", "__ns:=/robot", "-p", f"task_file:={task}", "-p", "joints:=[cart, pole]",
                                  "-p", "realtime_factor:=4.0", "-p", "episode_seconds:=3.0", "-p", "seed:=1"]),
                        label="gym_robot", env_extra=env_extra)
    rec = g.start("recorder", namespace="/rec", label="gym_recorder",
                  parameters={"output": str(bag), "topics": ["/robot/joint_states", "/robot/command"],
                              "types": ["sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray"],
                              "flush_period": 5.0})
    g.wait_until(lambda: g.node.count_subscribers("/robot/joint_states") >= 1
                 and g.node.count_subscribers("/robot/command") >= 2, 60.0, "the recorder and the simulator",
                 procs=[sim, rec])
    robot = REPO / "test" / "foreign_robots.py"
    exc = g.run_command([sys.executable, str(robot), "exciter", "--ros-args", "-r", "__ns:=/exc", "-p",
                         "topic:=/robot/command", "-p", "k:=1", "-p", "sigma:=3.0", "-p",
                         "state_topic:=/robot/joint_states", "-p", "state_type:=joint_state", "-p", "hold_steps:=5",
                         "-p", "seed:=3"], label="gym_exciter")
    clock: list = []
    g.node.create_subscription(JointState, "/robot/joint_states", lambda m: clock.append(
        m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec), qos_profile_sensor_data)
    g.wait_until(lambda: clock and clock[-1] - clock[0] >= 30.0, 120.0, "30 s of environment time",
                 procs=[sim, rec, exc])
    for p in (rec, exc, sim):
        p.stop()
    out, pol = tmp_path / "m.npz", tmp_path / "p.json"
    proc = subprocess.run([sys.executable, "-m", "maxdt_ros.cli", "align", "--config", "config/experiments/cp_to_cp.yaml",
                           "--target-bag", str(bag), "--target-state-topic", "/robot/joint_states",
                           "--target-command-topic", "/robot/command", "--target-task", str(task), "--joints", "cart",
                           "pole", "--out", str(out), "--policy-out", str(pol)], capture_output=True, text=True,
                          timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    policy, _ = load_policy(pol)
    from gym_test_envs import ContinuousCartPole

    env = GymEnv(lambda: ContinuousCartPole(params), _load(task), seed=0)
    own = lqr_policy(make_system("cart_pole", params=params), 1.0)
    signs = np.array([1.0, 1.0, -1.0, -1.0])
    own = LinearGaussianPolicy(np.vstack([own.theta[:4] * signs[:, None], own.theta[4:]]), own.sigma, own.features)
    starts = env.system.sample_start(np.random.default_rng(5), 20)
    ratio = evaluate(env, policy, starts) / evaluate(env, own, starts)
    theta = np.abs(rollout(env, policy, starts, 150, None).states[:, :, 2]).max()
    print(json.dumps({"traces": json.loads(proc.stdout.strip().splitlines()[-1])["traces"], "ratio_to_env_lqr": ratio,
                      "max_abs_theta": float(theta)}))
    assert theta < 0.5 and ratio < 2.0, ratio


def _load(path):
    from maxdt_ros.core.systems.task_file import load_task

    return load_task(path)
