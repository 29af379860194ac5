"""The alignment node's robot-bag parameters with a task file as ``target_system``: a 6-state/1-action
robot's bag gives the mapping and policy file of ``maxdt align --target-task`` on the same bag; a bad
task file stops the node at start (exit 2) naming the parameter and the field."""

from __future__ import annotations

import signal

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from ros_util import graph  # noqa: E402,F401  (fixture)
from test_foreign_bags import _align  # noqa: E402
from test_task_file_cli import TOPICS, _write_six_state_bag  # noqa: E402

from maxdt_ros.core.mapping import InterStateMapping  # noqa: E402
from maxdt_ros.core.policy_file import load_policy  # noqa: E402
from maxdt_ros.core.systems.task_file import task_document  # noqa: E402


def test_alignment_node_takes_a_task_file_target(graph, tmp_path):  # noqa: F811
    import yaml

    bag = tmp_path / "bag"
    doc = task_document(_write_six_state_bag(bag))
    doc.pop("model")
    task = tmp_path / "six.yaml"
    task.write_text(yaml.safe_dump(doc))
    cfg = "config/experiments/cp_to_cp.yaml"
    proc = _align("--config", cfg, "--target-bag", bag, *TOPICS, "--target-task", task, "--joints", "cart", "pole",
                  "spring", "--out", tmp_path / "cli.npz", "--policy-out", tmp_path / "cli.json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    params = {"target_bag": str(bag), "target_state_topic": "/robot/joint_states",
              "target_command_topic": "/robot/command", "joints": ["cart", "pole", "spring"], "scenario": cfg,
              "target_system": str(task), "policy_out": str(tmp_path / "node.json"),
              "mapping_out": str(tmp_path / "node.npz")}
    node = graph.start("alignment", namespace="/al", label="alignment_task_file", parameters=params)
    graph.wait_until(lambda: (tmp_path / "node.json").exists(), 120.0, "the policy file from the robot's bag",
                     procs=[node])
    node.send_signal(signal.SIGINT)
    assert node.proc.wait(timeout=30) == 0, node.log_text(3000)
    np.testing.assert_array_equal(InterStateMapping.load(tmp_path / "node.npz").chi_s,
                                  InterStateMapping.load(tmp_path / "cli.npz").chi_s)
    policy, d = load_policy(tmp_path / "node.json")
    assert policy.theta.shape == (7, 1) and d["state_names"] == doc["state_names"]
    np.testing.assert_array_equal(policy.theta, load_policy(tmp_path / "cli.json")[0].theta)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({k: v for k, v in doc.items() if k != "R"}))
    node = graph.start("alignment", namespace="/al2", label="alignment_bad_task",
                       parameters={**params, "target_system": str(bad), "policy_out": "", "mapping_out": ""})
    assert node.proc.wait(timeout=60) == 2
    assert "parameter 'target_system'" in node.log_text() and "missing field 'R'" in node.log_text()
