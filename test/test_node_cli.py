"""The nodes as a new user meets them from the command line (issue 19, defects 3, 5, 7, 8): a
learner without its simulator WARNs every 10 s and then fails clearly; the learner's `overrides`
example works as typed and a mapping in a params file works too; a -p mapping is one clear line;
the shipped alignment parameters use the scenario's aligner."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ros_util import graph, wait_for_log  # noqa: F401  (fixture)

REPO = Path(__file__).resolve().parents[1]


def test_a_learner_without_its_simulator_warns_every_10_s_then_fails(graph):
    """Defect 5: no silence while the simulator is missing (or in another namespace)."""
    g = graph
    learner = g.start("learner", namespace="/target", parameters={
        "scenario": "sm_to_sm", "quick": True, "connect_timeout": 12.0, "simulator": "/no_such_sim"})
    rc = learner.proc.wait(timeout=120)
    text = learner.log_text()
    warns = [ln for ln in text.splitlines() if "[WARN]" in ln and "waiting for simulator '/no_such_sim'" in ln]
    assert len(warns) == 1 and "missing reset service, command subscriber, state publisher" in warns[0], text
    assert rc == 1, text
    assert "SimulatorTimeout: simulator '/no_such_sim'" in text and "not found in the graph within 12 s" in text
    assert "Traceback" not in text


def _learner_scenario(tmp_path, *ros_args):
    """Build a LearnerNode in this process with ``ros_args``; return its scenario."""
    import rclpy

    from maxdt_ros.ros.nodes.learner import LearnerNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["learner", "--ros-args", *ros_args])  # (conftest: a domain of this session)
    try:
        node = LearnerNode(context=ctx, start_parameter_services=False)
        try:
            return node.sc
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_overrides_as_the_help_types_them_and_as_a_mapping(tmp_path):
    """Defect 7: the --help example, as typed in a shell, reaches the scenario; so does a mapping
    in a params file; both at once are refused."""
    from maxdt_ros.ros.nodes.learner_params import PARAMETERS
    from maxdt_ros.ros.params import ParameterError

    desc = next(p.description for p in PARAMETERS if p.name == "overrides")
    typed = re.search(r"-p ('overrides:=[^']*')", desc).group(1)
    argv = shlex.split(f"-p {typed}")  # what the shell hands over
    assert _learner_scenario(tmp_path, *argv, "-p", "scenario:=sm_to_sm").transfer.m == 5
    f = tmp_path / "learner.yaml"
    f.write_text(yaml.safe_dump({"/**/learner": {"ros__parameters": {
        "scenario": "sm_to_sm", "overrides": {"transfer": {"m": 6}}}}}))
    assert _learner_scenario(tmp_path, "--params-file", str(f)).transfer.m == 6
    with pytest.raises(ParameterError, match="given both as a string"):
        _learner_scenario(tmp_path, "--params-file", str(f), *argv)


def test_a_mapping_given_with_p_is_one_clear_line():
    env_cmd = [sys.executable, "-m", "maxdt_ros.ros.nodes.learner", "--ros-args", "-p", "scenario:=sm_to_sm",
               "-p", "overrides:={transfer: {m: 5}}"]
    out = subprocess.run(env_cmd, capture_output=True, text=True, timeout=60)
    lines = [ln for ln in (out.stdout + out.stderr).splitlines() if ln.strip()]
    assert out.returncode == 2 and len(lines) == 1, out
    assert "a string holding YAML needs inner quotes: -p 'overrides:=\"{transfer: {m: 5}}\"'" in lines[0]
