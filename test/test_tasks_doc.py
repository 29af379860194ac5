"""docs/tasks.md works as written: its task files, read from the page, are the tasks the tests use
(the 6-state robot's is the known linear system's, less its model), and each of its commands and its
Python block runs (exit 0) from a folder holding those files and a bag of that robot."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rosbags", reason="rosbags is not installed")
pytest.importorskip("gymnasium", reason="gymnasium is not installed (the extra `gym`)")

from ros_util import graph  # noqa: E402,F401  (fixture)
from test_task_file_cli import _write_six_state_bag  # noqa: E402

from maxdt_ros.core.systems.task_file import load_task, task_document  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "tasks.md"


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", PAGE.read_text(), re.S)


def _files(folder: Path) -> dict[str, Path]:
    out = {}
    for text in blocks("yaml"):
        name = text.splitlines()[0].lstrip("# ").strip()
        (folder / name).write_text(text)
        out[name] = folder / name
    return out


def _local(line: str) -> list[str]:
    argv = [str(REPO / a) if a.startswith("config/") else a for a in shlex.split(line)]
    assert argv[0] == "maxdt", argv
    return [sys.executable, "-m", "maxdt_ros.cli", *argv[1:]]


def test_the_pages_task_files_are_the_tested_tasks(tmp_path):
    files = _files(tmp_path)
    assert set(files) == {"my_robot.yaml", "mountain_car.yaml"}
    six = _write_six_state_bag(tmp_path / "robot_bag")
    want = task_document(six)
    want.pop("model")
    assert task_document(load_task(files["my_robot.yaml"])) == want


def _lines():
    return [ln for b in blocks("sh") for ln in b.splitlines() if ln.strip()]


def test_the_pages_commands_run_as_written(tmp_path):
    _files(tmp_path)
    _write_six_state_bag(tmp_path / "robot_bag")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    lines = [ln for ln in _lines() if ln.startswith("maxdt ")]
    assert [shlex.split(ln)[:2] for ln in lines] == [["maxdt", "align"]] * 2
    out = []
    for line in lines:
        proc = subprocess.run(_local(line), capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
        assert proc.returncode == 0, line + "\n" + proc.stdout + proc.stderr
        out.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert out[0]["target_system"] == "cart_pole_and_spring" and len(out[0]["gain"][0]) == 6
    assert out[1]["gym"] == "MountainCarContinuous-v0" and (tmp_path / "gym_policy.json").exists()
    for block in blocks("python"):
        proc = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                              env=env)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert float(proc.stdout.strip().splitlines()[-1]) < 0


def test_the_pages_gym_simulator_line_publishes_the_environment(graph, tmp_path):  # noqa: F811
    from sensor_msgs.msg import JointState

    _files(tmp_path)
    (line,) = [ln for ln in _lines() if ln.startswith("ros2 run")]
    argv = shlex.split(line)
    assert argv[:4] == ["ros2", "run", "maxdt_ros", "gym_simulator"]
    got: list = []
    graph.node.create_subscription(JointState, "/robot/joint_states", got.append, 10)
    node = graph.run_command([sys.executable, "-m", "maxdt_ros.ros.nodes.gym_simulator", *argv[4:]],
                             label="doc_gym_simulator", cwd=tmp_path)
    graph.wait_until(lambda: got, 60.0, "a JointState from the page's gym_simulator line", procs=[node])
    node.stop()
    assert got[0].name == ["x"] and len(got[0].position) == 1 and len(got[0].velocity) == 1
