"""README "Transfer to your robot" (now docs/robot.md) works as written, and meets the issue's goal: its
command lines, read from the page itself, record a foreign cart-pole robot (test/foreign_robots.py: rclpy,
sensor_msgs, std_msgs only) under random excitation, align from the bag and run the transferred
policy with the controller; its closed-loop cost is within 2x the robot's own LQR (run by the same
controller from the same start states) from <= 2 minutes of robot time; and so is the policy
aligned from the same bag's command topic alone (no effort)."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from doc_pages import page  # noqa: E402
from ros_util import REPO, graph  # noqa: E402,F401  (fixture)

from test_robot_transfer import (RTF, ROBOT, START_TIMEOUT, foreign_robots, lqr_policy_file,  # noqa: E402
                                 robot_lqr_gain, run_controller, start_robot, stop)

ROBOT_SECONDS = 30.0


def readme_robot_commands() -> list[list[str]]:
    text = page("robot")
    body = text[text.index("# Transfer to your robot"):]
    block = re.search(r"```[^\n]*\n(.*?)```", body, re.S).group(1)
    return [shlex.split(line) for line in block.splitlines() if line.strip()]


def as_local_command(argv: list[str]) -> list[str]:
    """``ros2 run maxdt_ros EXE ...`` -> ``python -m maxdt_ros.ros.nodes.EXE ...``; ``maxdt ...`` ->
    ``python -m maxdt_ros.cli ...``; the repository's config/ paths made absolute."""
    fix = [str(REPO / a) if a.startswith("config/") else a for a in argv]
    if fix[:3] == ["ros2", "run", "maxdt_ros"]:
        return [sys.executable, "-m", f"maxdt_ros.ros.nodes.{fix[3]}", *fix[4:]]
    assert fix[0] == "maxdt", fix
    return [sys.executable, "-m", "maxdt_ros.cli", *fix[1:]]


def test_readme_lines_are_record_align_control():
    cmds = readme_robot_commands()
    assert [c[:4] if c[0] == "ros2" else c[:2] for c in cmds] == [
        ["ros2", "run", "maxdt_ros", "recorder"], ["maxdt", "align"], ["ros2", "run", "maxdt_ros", "controller"]]


def test_readme_transfer_to_your_robot_within_2x_its_lqr(graph, tmp_path):
    g = graph
    rec_cmd, align_cmd, ctl_cmd = [as_local_command(c) for c in readme_robot_commands()]
    # 1. the user's robot, the README's recorder, then the user's excitation
    robot = start_robot(g, "cart_pole", "/robot", "robot_rec", seed=1)
    rec = g.run_command(rec_cmd, label="recorder", cwd=tmp_path)
    g.wait_until(lambda: g.node.count_subscribers("/robot/joint_states") >= 1 and
                 g.node.count_subscribers("/robot/command") >= 2, START_TIMEOUT, "the recorder to subscribe")
    exc = g.run_command([sys.executable, ROBOT, "exciter", "--ros-args", "-r", "__ns:=/exc", "-p", "topic:=/robot/command",
                         "-p", "sigma:=3.0", "-p", "state_topic:=/robot/joint_states", "-p", "hold_steps:=5",
                         "-p", "seed:=3"], label="exciter")
    stamps: list = []
    from rclpy.qos import qos_profile_sensor_data

    g.node.create_subscription(foreign_robots.JointState, "/robot/joint_states",
                               lambda m: stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec),
                               qos_profile_sensor_data)
    g.wait_until(lambda: len(stamps) > 1 and stamps[-1] - stamps[0] >= ROBOT_SECONDS,
                 START_TIMEOUT + ROBOT_SECONDS / RTF * 3, f"{ROBOT_SECONDS} s of robot time")
    stop([rec], [exc, robot])
    # 2. the README's maxdt align (effort), and the same bag from the command topic alone
    (summary, _), (summary_cmd, _) = align_effort_and_command(align_cmd, tmp_path, dict(g.env))
    assert (tmp_path / "mapping.npz").is_file() and (tmp_path / "policy.json").is_file()
    # 3. the README's controller on a fresh robot, against the robot's own LQR (same start states)
    report = closed_loop_report(g, tmp_path, ctl_cmd, ["cart", "pole"], "readme", summary, summary_cmd)
    assert summary["robot_seconds"] <= 120.0
    assert report["falls"] == 0, report
    assert report["ratio"] <= 2.0, report
    # from the command topic's timing alone (the recorder stamps by arrival): 1.01-1.10 in six runs
    assert report["command_topic"]["falls"] == 0 and report["command_topic"]["ratio"] <= 2.0, report


def align_effort_and_command(align_cmd: list[str], tmp_path, env: dict):
    """The page's ``maxdt align`` as written (the JointState effort), then the same bag from the
    command topic alone (``--effort-joints`` dropped, its own output files): each run's summary
    (its last stdout line) and its stderr. The working tree's package first (the run is in tmp_path)."""
    proc = subprocess.run(align_cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cmd_only = list(align_cmd)
    i = cmd_only.index("--effort-joints")
    del cmd_only[i:i + 2]
    cmd_only[cmd_only.index("policy.json")] = "policy_command.json"
    cmd_only[cmd_only.index("mapping.npz")] = "mapping_command.npz"
    proc_cmd = subprocess.run(cmd_only, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert proc_cmd.returncode == 0, proc_cmd.stdout + proc_cmd.stderr
    return ((json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr),
            (json.loads(proc_cmd.stdout.strip().splitlines()[-1]), proc_cmd.stderr))


def closed_loop_report(g, tmp_path, ctl_cmd: list[str], joints: list[str], label: str, summary: dict,
                       summary_cmd: dict) -> dict:
    """The page's controller line on a fresh robot, the robot's own LQR and the command-only policy,
    each run by the same controller with the same joint spec from the same start states; the costs,
    their ratios to the LQR's and the falls, printed and written as report.json.

    The robot's clock runs 4x the wall and stalls with the loaded test machine: a watchdog on the
    wall clock at 1.5 periods (2.5 ms here) would fire at every stall and inject zero commands, so
    every run has ``watchdog_timeout: 0.25``."""
    params = {"state_topic": "/robot/joint_states", "joints": joints, "watchdog_timeout": 0.25}
    ctl_cmd = ctl_cmd + ["-p", "watchdog_timeout:=0.25"]
    eps, st = run_controller(g, "cart_pole", "/robot", None, label, 4, params, command=ctl_cmd, cwd=tmp_path)
    phys = foreign_robots.CartPolePhysics()
    lqr, lqr_st = run_controller(g, "cart_pole", "/robot", lqr_policy_file(tmp_path, phys, 0.01, "cart_pole"), "lqr",
                                 4, params)
    cmd_eps, cmd_st = run_controller(g, "cart_pole", "/robot", tmp_path / "policy_command.json", "command", 4, params)
    assert [e["start"] for e in eps] == [e["start"] for e in lqr] == [e["start"] for e in cmd_eps]
    j, j_lqr, j_cmd = (float(np.mean([e["cost"] for e in x])) for x in (eps, lqr, cmd_eps))
    report = {"robot_seconds": summary["robot_seconds"], "traces": summary["traces"], "cuts": summary["cuts"],
              "cost": j, "lqr_cost": j_lqr, "ratio": j / j_lqr, "falls": sum(e["fell"] for e in eps),
              "lqr_falls": sum(e["fell"] for e in lqr),
              "gain": summary["gain"], "lqr_gain": (-robot_lqr_gain(phys, 0.01)).tolist(),
              "action_map": summary["action_map"],
              "late_share": {label: st["late_share"], "lqr": lqr_st["late_share"], "command": cmd_st["late_share"]},
              "runs": {label: st["runs"], "lqr": lqr_st["runs"], "command": cmd_st["runs"]},
              "command_topic": {"ratio": j_cmd / j_lqr, "falls": sum(e["fell"] for e in cmd_eps),
                                "gain": summary_cmd["gain"], "command_delay": summary_cmd["command_delay"],
                                "switches": summary_cmd["switches"], "robot_seconds": summary_cmd["robot_seconds"]}}
    print(json.dumps(report))
    (tmp_path / "report.json").write_text(json.dumps(report))
    return report
