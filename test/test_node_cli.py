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

from doc_pages import all_pages, page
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


def test_the_readme_alignment_commands_use_the_scenario_aligner():
    """Defect 3: every `ros2 run maxdt_ros alignment` line of the README and docs/, and config/alignment.yaml
    that the hand-started graph uses, name the scenario's aligner (sm_to_sm: dynamics; the node's
    default, core.align.DEFAULT_ALIGNER, is the same today): else a scenario with another aligner
    would get another χ_S than `maxdt align --config` and the in-process run give."""
    from maxdt_ros.experiments.suite import load_scenario

    cfg = REPO / "config"
    learners = yaml.safe_load((cfg / "learner.yaml").read_text())
    spec = load_scenario(learners["/target/learner"]["ros__parameters"]["scenario"]).transfer.aligner
    name, params = spec["name"], {k: v for k, v in spec.items() if k != "name"}
    al = yaml.safe_load((cfg / "alignment.yaml").read_text())["/**/alignment"]["ros__parameters"]
    assert al.get("aligner") == name and (yaml.safe_load(al.get("aligner_params") or "{}") or {}) == params, al
    text = all_pages().replace("\\\n", " ")
    lines = [ln.split("#")[0] for ln in text.splitlines() if ln.startswith("ros2 run maxdt_ros alignment ")]
    assert len(lines) >= 2, lines
    for ln in lines:
        argv = shlex.split(ln)
        if "--params-file" in argv:
            assert argv[argv.index("--params-file") + 1] == "config/alignment.yaml", ln
        else:
            assert f"aligner:={name}" in argv, ln


def _readme_quadrotor():
    """The quadrotor paragraph of docs/graph.md and its example: (text, simulator argv, published data)."""
    text = page("graph")
    body = text[text.index("**The quadrotor is attitude-only**"):]
    block = re.search(r"```[^\n]*\n(.*?)```", body, re.S).group(1)
    lines = [shlex.split(ln) for ln in block.splitlines() if ln.strip()]
    sim = next(ln for ln in lines if ln[:4] == ["ros2", "run", "maxdt_ros", "simulator"])
    pub = next(ln for ln in lines if ln[:3] == ["ros2", "topic", "pub"])
    return body[:body.index("```")], sim, yaml.safe_load(pub[-1])["data"]


def test_quadrotor_mass_and_free_run_start_are_as_the_readme_says(graph):
    """Defect 8: the README says what params.mass does (not much: attitude model) and that a
    free-run quadrotor keeps its start rates; its example starts at rest and rolls at the rate it
    states."""
    import numpy as np
    from std_msgs.msg import Float64MultiArray

    from maxdt_interfaces.msg import StateBatch
    from maxdt_ros.core.systems import make_system
    from maxdt_ros.ros import qos
    from maxdt_ros.ros.convert import msg_to_states

    text, sim, data = _readme_quadrotor()
    a = np.array([data])

    def roll_out(steps, x, **params):
        q = make_system("quadrotor", params=params)
        for _ in range(steps):
            x = q.step(x, a)
        return x

    at_rest = np.zeros((1, 6))
    by_mass = [roll_out(50, at_rest, mass=m) for m in (0.52, 0.6, 5.0)]
    assert max(np.abs(x - by_mass[0]).max() for x in by_mass) < 3e-5 and "< 3·10⁻⁵ rad after 50 steps" in text
    assert np.abs(roll_out(50, at_rest, inertia_x=0.008) - by_mass[0]).max() > 0.01
    q = make_system("quadrotor")
    x = q.sample_start(np.random.default_rng(0), 1)  # the free-run start of seed 0
    for _ in range(400):
        x = q.step(x, np.zeros((1, 4)))
    said = float(re.search(r"roll about (−?[0-9.]+) rad after 8 s", text).group(1).replace("−", "-"))
    assert abs(x[0, 0] - said) < 0.01, x
    # the example as written: at rest until commanded, then the stated roll acceleration
    g = graph
    proc = g.run_command([sys.executable, "-m", "maxdt_ros.ros.nodes.simulator", *sim[4:]], label="quadrotor")
    states = g.subscribe(StateBatch, "/sim/state", qos.STATE)
    g.wait_until(lambda: len(states) >= 5, 60, "free-run states on /sim/state", procs=[proc])
    assert not any(msg_to_states(m).any() for m in states[:5]), msg_to_states(states[0])
    cmd = g.node.create_publisher(Float64MultiArray, "/sim/command", qos.FREERUN_COMMAND)
    g.wait_until(lambda: cmd.get_subscription_count() >= 1, 30, "the simulator on /sim/command", procs=[proc])
    cmd.publish(Float64MultiArray(data=[float(v) for v in data]))
    g.wait_until(lambda: msg_to_states(states[-1])[0, 3] > 0.05, 30, "the quadrotor to roll", procs=[proc])
    s1 = states[-1]
    g.wait_until(lambda: states[-1].step >= s1.step + 10, 30, "10 more steps", procs=[proc])
    s2 = states[-1]
    accel = (msg_to_states(s2)[0, 3] - msg_to_states(s1)[0, 3]) / ((s2.step - s1.step) * q.dt)
    stated = float(re.search(r"about ([0-9.]+) rad/s² with inertia_x", text).group(1))
    assert abs(accel - stated) < 0.01, accel


def test_a_reloaded_learner_dump_does_not_reuse_the_old_runs_files(tmp_path):
    """Defect 8: parameters that name another run's results or checkpoint file (a reloaded `ros2
    param dump` of an orchestrated learner) are refused, naming the file; resume: true continues it."""
    from maxdt_ros.ros.params import ParameterError

    old_results, old_ck = tmp_path / "learners" / "target.json", tmp_path / "checkpoints" / "target.json"
    for f in (old_results, old_ck):
        f.parent.mkdir(parents=True)
        f.write_text("{}")
    before = {f: f.read_text() for f in (old_results, old_ck)}
    common = ["-p", "scenario:=sm_to_sm", "-p", "quick:=true"]
    with pytest.raises(ParameterError, match=r"parameter 'results_file' = '.*learners/target.json': exists already"):
        _learner_scenario(tmp_path, *common, "-p", f"results_file:={old_results}")
    with pytest.raises(ParameterError, match=r"parameter 'checkpoint_file' = .*: exists already .*resume: true"):
        _learner_scenario(tmp_path, *common, "-p", f"checkpoint_file:={old_ck}")
    assert {f: f.read_text() for f in before} == before
    assert _learner_scenario(tmp_path, *common, "-p", f"results_file:={tmp_path / 'new.json'}").name == "sm_to_sm"


@pytest.mark.parametrize("exe", ["learner", "alignment", "simulator", "recorder", "controller"])
def test_every_p_example_in_help_works_as_typed(exe):
    """Defect 7, for every node: each `-p '...'` example of `--help`, split as a shell splits it,
    is a parameter rcl accepts (a YAML scalar or list, not a mapping); a mapping-valued string
    holds the mapping."""
    from maxdt_ros.ros.nodes import _mapping_parameter

    out = subprocess.run([sys.executable, "-m", f"maxdt_ros.ros.nodes.{exe}", "--help"], capture_output=True,
                         text=True, timeout=60)
    examples = re.findall(r"-p ('[^']*'|[\w.]+:=\"[^\"]*\"|[\w.]+:=\S+)", out.stdout)
    assert examples or exe == "simulator", out.stdout
    for ex in examples:
        argv = ["--ros-args", "-p", *shlex.split(ex)]
        assert _mapping_parameter(argv) is None, (exe, ex)
        value = yaml.safe_load(argv[2].partition(":=")[2])
        if isinstance(value, str) and value.strip().startswith("{"):
            assert isinstance(yaml.safe_load(value), dict), (exe, ex)
