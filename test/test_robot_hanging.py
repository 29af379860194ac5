"""docs/robot.md "A robot of another convention" works as written (issue 24's first goal): its command
lines, read from the page itself, record a cart-pole robot whose hinge reads 0 hanging and counts the
other way (test/foreign_robots.py with ``hinge_zero`` = π, ``hinge_sign`` = -1, its own masses: cart
1.3 kg, pole 0.25 kg, half-length 0.6 m) under random excitation, align from the bag and run the
transferred policy with the controller; the lines differ from the plain robot's only in the joint
spec (names, offset and sign). The closed-loop cost is within 2x the robot's own LQR (run by the same
controller with the same joint spec, from the same start states) from <= 2 minutes of robot time, from
the JointState effort and from the command topic alone. The helpers are test_robot_readme's and
test_robot_transfer's."""

from __future__ import annotations

import math
import re
import shlex
import sys

import numpy as np
import pytest
import yaml

pytest.importorskip("rosbags", reason="rosbags is not installed")

from doc_pages import page  # noqa: E402
from ros_util import graph  # noqa: E402,F401  (fixture)

import test_robot_transfer  # noqa: E402
from test_robot_readme import (ROBOT_SECONDS, align_effort_and_command, as_local_command,  # noqa: E402
                               closed_loop_report, readme_robot_commands)
from test_robot_transfer import RTF, ROBOT, START_TIMEOUT, foreign_robots, start_robot, stop  # noqa: E402

#: the robot's convention: the hinge reads hinge_sign × θ + hinge_zero, wrapped to [-π, π)
HINGE = {"hinge_zero": math.pi, "hinge_sign": -1.0}
MARKER = "**A robot of another convention.**"


def hanging_robot_commands() -> list[list[str]]:
    """The code block that follows the page's paragraph on a robot of another convention."""
    text = page("robot")
    body = text[text.index(MARKER):]
    block = re.search(r"```[^\n]*\n(.*?)```", body, re.S).group(1)
    return [shlex.split(line) for line in block.splitlines() if line.strip()]


def _joint_spec(argv: list[str]) -> tuple[list[str], object]:
    """``argv`` without its joint spec (``--joints V`` of maxdt align, ``-p joints:=V`` of a node) and the spec."""
    if "--joints" in argv:  # nargs="+": up to the next option
        i = argv.index("--joints")
        j = next((k for k in range(i + 1, len(argv)) if argv[k].startswith("--")), len(argv))
        return argv[:i] + argv[j:], argv[i + 1:j]
    i = next((k for k, a in enumerate(argv) if a.startswith("joints:=")), None)
    if i is None:
        return argv, None
    return argv[:i] + argv[i + 1:], yaml.safe_load(argv[i][len("joints:="):])


def test_the_lines_differ_from_the_plain_robots_in_the_joint_spec_only():
    plain, hanging = readme_robot_commands(), hanging_robot_commands()
    assert len(plain) == len(hanging) == 3
    specs = []
    for p, h in zip(plain, hanging):
        (p_rest, _), (h_rest, spec) = _joint_spec(p), _joint_spec(h)
        assert p_rest == h_rest, (p, h)
        specs.append(spec)
    assert specs == [None, ["cart:x,pole:theta:offset=pi:sign=-1"], ["cart:x", "pole:theta:offset=pi:sign=-1"]]


def test_hanging_zero_robot_through_the_pages_lines_within_2x_its_lqr(graph, tmp_path, monkeypatch):
    g = graph
    rec_cmd, align_cmd, ctl_cmd = [as_local_command(c) for c in hanging_robot_commands()]
    joints = _joint_spec(ctl_cmd)[1]
    # every robot of this test, the closed-loop ones that run_controller starts included, in its own convention
    monkeypatch.setattr(test_robot_transfer, "start_robot",
                        lambda *a, **kw: start_robot(*a, **{**HINGE, **kw}))
    # 1. the robot, the page's recorder, then the user's excitation
    robot = test_robot_transfer.start_robot(g, "cart_pole", "/robot", "robot_rec", seed=1)
    rec = g.run_command(rec_cmd, label="recorder", cwd=tmp_path)
    g.wait_until(lambda: g.node.count_subscribers("/robot/joint_states") >= 1 and
                 g.node.count_subscribers("/robot/command") >= 2, START_TIMEOUT, "the recorder to subscribe")
    exc = g.run_command([sys.executable, ROBOT, "exciter", "--ros-args", "-r", "__ns:=/exc", "-p", "topic:=/robot/command",
                         "-p", "sigma:=3.0", "-p", "state_topic:=/robot/joint_states", "-p", "hold_steps:=5",
                         "-p", "seed:=3"], label="exciter")
    stamps: list = []
    hinge: list = []
    from rclpy.qos import qos_profile_sensor_data

    def on_state(m):
        stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
        hinge.append(m.position[list(m.name).index("pole")])

    g.node.create_subscription(foreign_robots.JointState, "/robot/joint_states", on_state, qos_profile_sensor_data)
    g.wait_until(lambda: len(stamps) > 1 and stamps[-1] - stamps[0] >= ROBOT_SECONDS,
                 START_TIMEOUT + ROBOT_SECONDS / RTF * 3, f"{ROBOT_SECONDS} s of robot time")
    stop([rec], [exc, robot])
    # the robot is of the other convention: near upright, its hinge reads about ±π, on both sides of the wrap
    h = np.asarray(hinge)
    assert np.median(np.abs(h)) > 2.5 and (h > 0).any() and (h < 0).any(), (h.min(), h.max())
    # 2. the page's maxdt align (effort), and the same bag from the command topic alone
    (summary, err), (summary_cmd, err_cmd) = align_effort_and_command(align_cmd, tmp_path, dict(g.env))
    assert "'theta'" not in err, err  # no warning: far from the goal, a full-turn jump
    assert "'theta'" not in err_cmd, err_cmd
    # 3. the page's controller on a fresh robot (same convention), against the robot's own LQR run by
    # the same controller with the same joint spec, from the same start states
    report = closed_loop_report(g, tmp_path, ctl_cmd, joints, "page", summary, summary_cmd)
    assert summary["robot_seconds"] <= 120.0 and summary_cmd["robot_seconds"] <= 120.0
    assert report["lqr_falls"] == 0, report
    assert report["falls"] == 0 and report["ratio"] <= 2.0, report
    assert report["command_topic"]["falls"] == 0 and report["command_topic"]["ratio"] <= 2.0, report
