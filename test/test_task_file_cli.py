"""``maxdt align --target-task FILE`` on a robot's bag: a task file equal to the scenario's target task gives
the same mapping and policy as the scenario's own task, and a robot of its own dimensions (6 states,
1 action, three joints) gets a finite policy file of its shape."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from test_foreign_bags import CMD, JS, _align, write_robot_bag  # noqa: E402
from test_task_file import _six_state_task  # noqa: E402

from maxdt_ros.bags import BagWriter, make_qos, make_typestore  # noqa: E402
from maxdt_ros.core.mapping import InterStateMapping  # noqa: E402
from maxdt_ros.core.policy_file import load_policy  # noqa: E402
from maxdt_ros.core.systems.task_file import save_task, task_document  # noqa: E402

TOPICS = ("--target-state-topic", "/robot/joint_states", "--target-command-topic", "/robot/command")


def test_a_task_file_of_the_scenarios_target_gives_its_mapping_and_policy(tmp_path):
    from maxdt_ros.experiments.suite import load_scenario

    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=30.0, sigma=3.0, hold=5)
    target = load_scenario("config/experiments/cp_to_cp.yaml").target.build()
    save_task(tmp_path / "task.yaml", target)
    runs = {}
    for how, extra in (("scenario", ()), ("file", ("--target-task", tmp_path / "task.yaml"))):
        out, pol = tmp_path / f"{how}.npz", tmp_path / f"{how}.json"
        proc = _align("--config", "config/experiments/cp_to_cp.yaml", "--target-bag", bag, *TOPICS, "--joints", "cart",
                      "pole", "--out", out, "--policy-out", pol, *extra)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        runs[how] = (InterStateMapping.load(out), load_policy(pol))
    np.testing.assert_array_equal(runs["file"][0].chi_s, runs["scenario"][0].chi_s)
    np.testing.assert_array_equal(runs["file"][1][0].theta, runs["scenario"][1][0].theta)
    assert runs["file"][1][1]["state_names"] == runs["scenario"][1][1]["state_names"]


def _write_six_state_bag(path, seconds=30.0, rate=50.0, hold=4, sigma=3.0, seed=0):
    """A robot of 6 states (cart, pole, a mass on a spring: three joints) simulated by the known linear
    model at 50 Hz, random force commands held ``hold`` steps, reset when it leaves its start region by 5x."""
    six = _six_state_task()
    store = make_typestore([JS, CMD])
    T = store.types
    rng = np.random.default_rng(seed)
    s = six.sample_start(rng, 1)
    a = np.zeros(1)
    with BagWriter(path, typestore=store) as w:
        w.add_topic("/robot/joint_states", JS, [make_qos()])
        w.add_topic("/robot/command", CMD, [make_qos()])
        for i in range(int(seconds * rate)):
            if np.any(np.abs(s[0] - six.goal) > 5 * six.start_spread):
                s = six.sample_start(rng, 1)
            t = 100.0 + i / rate
            stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
            x, xd, th, thd, y, yd = s[0]
            msg = T[JS](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""), name=["cart", "pole", "spring"],
                        position=np.array([x, th, y]), velocity=np.array([xd, thd, yd]), effort=np.zeros(3))
            w.write("/robot/joint_states", bytes(store.serialize_cdr(msg, JS)), 10**18 + i * 2 * 10**7)
            if i % hold == 0:
                a = rng.normal(0.0, sigma, 1)
                cm = T[CMD](layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=a.copy())
                w.write("/robot/command", bytes(store.serialize_cdr(cm, CMD)), 10**18 + i * 2 * 10**7 + 10**6)
            s = six.step(s, a[None, :])
    return six


def test_a_six_state_robot_gets_a_policy_of_its_shape(tmp_path):
    bag = tmp_path / "bag"
    six = _write_six_state_bag(bag)
    doc = task_document(six)
    doc.pop("model")  # the user's file: names, dt, weights, limits; the dynamics are in the bag
    import yaml

    (tmp_path / "six.yaml").write_text(yaml.safe_dump(doc))
    out, pol = tmp_path / "m.npz", tmp_path / "p.json"
    proc = _align("--config", "config/experiments/cp_to_cp.yaml", "--target-bag", bag, *TOPICS, "--target-task",
                  tmp_path / "six.yaml", "--joints", "cart", "pole", "spring", "--out", out, "--policy-out", pol)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["target_system"] == "cart_pole_and_spring" and s["traces"] >= 10
    policy, d = load_policy(pol)
    assert d["state_names"] == list(six.state_names) and d["system"] == "cart_pole_and_spring"
    assert policy.theta.shape == (7, 1) and np.isfinite(policy.theta).all() and d["dt"] == 0.02
    assert InterStateMapping.load(out).chi_s.shape == (6, 4)


def test_target_task_refusals_are_one_line_exit_2(tmp_path):
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=2.0)
    (tmp_path / "bad.yaml").write_text("state_names: [x, x_dot]\naction_names: [u]\ndt: 0.02\n")
    proc = _align("--config", "config/experiments/cp_to_cp.yaml", "--target-bag", bag, *TOPICS, "--target-task",
                  tmp_path / "bad.yaml", "--joints", "cart", "--out", tmp_path / "m.npz")
    assert proc.returncode == 2 and "bad.yaml: missing field 'Q'" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    proc = _align("--config", "config/experiments/cp_to_cp.yaml", "--target-bag", bag, *TOPICS, "--target-task",
                  tmp_path / "bad.yaml", "--target-system", "cart_pole", "--out", tmp_path / "m.npz")
    assert proc.returncode == 2 and "give one" in proc.stderr, proc.stderr
