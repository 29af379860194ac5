"""The README's "Running the nodes" (now docs/graph.md) works as written: its command lines, read from
the page itself, start the hand-started sm_to_sm graph, and the target and baseline learners finish."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

from doc_pages import page
from ros_util import graph  # noqa: F401  (fixture)

REPO = Path(__file__).resolve().parents[1]


def readme_node_commands(section: str = "## Running the nodes") -> list[list[str]]:
    """The ``ros2 run maxdt_ros ...`` lines of the first code block of ``section``."""
    text = page("graph")
    body = text[text.index(section):]
    block = re.search(r"```[^\n]*\n(.*?)```", body, re.S).group(1)
    return [shlex.split(line) for line in block.splitlines() if line.startswith("ros2 run maxdt_ros ")]


def as_module_command(argv: list[str]) -> list[str]:
    """``ros2 run maxdt_ros EXE ARGS`` -> ``python -m maxdt_ros.ros.nodes.EXE ARGS`` (the wheels
    have no ros2cli), with the repository's config/ paths made absolute."""
    assert argv[:3] == ["ros2", "run", "maxdt_ros"], argv
    args = [str(REPO / a) if a.startswith("config/") else a for a in argv[4:]]
    return [sys.executable, "-m", f"maxdt_ros.ros.nodes.{argv[3]}", *args]


def test_readme_lists_the_whole_graph():
    cmds = readme_node_commands()
    namespaces = [c[c.index("-r") + 1] for c in cmds]
    assert namespaces == ["__ns:=/source_sim", "__ns:=/target_sim", "__ns:=/baseline_sim", "__ns:=/alignment",
                          "__ns:=/source", "__ns:=/target", "__ns:=/baseline"]
    for c in cmds:  # every params file it names exists
        f = c[c.index("--params-file") + 1]
        assert (REPO / f).is_file(), f


def test_readme_hand_started_graph_finishes(graph, tmp_path):
    g = graph
    procs = {}
    for argv in readme_node_commands():
        ns = argv[argv.index("-r") + 1].split(":=")[1]
        procs[ns] = g.run_command(as_module_command(argv), label=f"{argv[3]}{ns.replace('/', '_')}", cwd=tmp_path)
    learners = [procs["/target"], procs["/baseline"]]
    g.wait_until(lambda: all(not p.alive() for p in learners), 180, "the target and baseline learners to finish",
                 procs=[p for p in g.procs if p not in learners])
    for p in learners:
        assert p.returncode == 0, p.log_text()
    # one results file per learner and run, under the directory the learner was started in
    for role in ("target", "baseline"):
        files = sorted((tmp_path / "maxdt_results").glob(f"{role}-*.json"))
        assert len(files) == 1, files
        res = json.loads(files[0].read_text())
        assert res["status"] == "done" and res["role"] == role and res["scenario"] == "sm_to_sm"
    align_log = procs["/alignment"].log_text()
    assert "published chi_S #1" in align_log
    assert "aligner dynamics" in align_log  # the scenario's aligner (issue 19, defect 3), not the node's uma


def test_a_mismatched_simulator_is_an_error_naming_both_values(graph):
    """The issue's first try: the README's old cart-pole target simulator with learner.yaml (a
    mass-spring-damper scenario): the learner exits 1 with an ERROR naming both values."""
    g = graph
    g.start("simulator", namespace="/target_sim", params_file=REPO / "config" / "simulator_cart_pole.yaml")
    learner = g.start("learner", namespace="/target", params_file=REPO / "config" / "learner.yaml",
                      parameters={"results_file": ""})
    assert learner.proc.wait(timeout=120) == 1, learner.log_text()
    log = learner.log_text()
    assert "[ERROR]" in log and "SimulatorMismatch" in log
    assert "system: the simulator has 'cart_pole', this task 'mass_spring_damper'" in log


def test_a_waiting_alignment_node_says_what_it_waits_for(graph):
    g = graph
    proc = g.start("alignment", namespace="/alignment", params_file=REPO / "config" / "alignment.yaml")
    needle = "still waiting for enough traces to align: 0/8 source traces on /source/trajectories, 0/4 target"
    deadline = time.monotonic() + 40
    while needle not in proc.log_text():
        assert time.monotonic() < deadline, proc.log_text()
        assert proc.alive(), proc.log_text()
        try:
            proc.proc.wait(timeout=0.1)  # wakes at once if it exits; never a blind sleep
        except subprocess.TimeoutExpired:
            pass
    assert "[WARN]" in proc.log_text()


def test_shipped_params_files_agree_with_each_other():
    """alignment.yaml waits for what learner.yaml's scenario publishes, and the target/baseline
    simulator file simulates that scenario's target task (else the hand-started graph hangs or
    fails: issue 14, items 1-2)."""
    import yaml

    from maxdt_ros.experiments.suite import load_scenario

    cfg = REPO / "config"
    learners = yaml.safe_load((cfg / "learner.yaml").read_text())
    lt = learners["/target/learner"]["ros__parameters"]
    sc = load_scenario(lt["scenario"], quick=lt["quick"])
    al = yaml.safe_load((cfg / "alignment.yaml").read_text())["/**/alignment"]["ros__parameters"]
    assert (al["n_source"], al["n_target"]) == (sc.transfer.n_source, sc.transfer.n_target)
    sim = yaml.safe_load((cfg / "simulator_sm_to_sm_target.yaml").read_text())["/**/simulator"]["ros__parameters"]
    target = sc.target.build()
    assert sim["system"] == target.name
    assert {k: float(v) for k, v in sim["params"].items()} == {k: v for k, v in target.params.items()
                                                              if k in sim["params"]}
    assert all(float(target.params[k]) == float(v) for k, v in sim["params"].items())
    src = yaml.safe_load((cfg / "simulator_mass_spring_damper.yaml").read_text())["/**/simulator"]["ros__parameters"]
    assert {k: float(v) for k, v in src["params"].items()} == sc.source.build().params
    assert len({learners[k]["ros__parameters"]["scenario"] for k in learners}) == 1


def test_a_waiting_target_learner_says_what_it_waits_for(graph):
    """Its traces published, the target learner waits for chi_S (no alignment node here) and
    says so, with the publisher count, as a WARN (item 2)."""
    g = graph
    g.start("simulator", namespace="/target_sim", params_file=REPO / "config" / "simulator_sm_to_sm_target.yaml")
    learner = g.start("learner", namespace="/target", params_file=REPO / "config" / "learner.yaml",
                      parameters={"results_file": ""})
    needle = "waiting for inter-state mapping on /alignment/chi_s (0 publisher(s) so far)"
    deadline = time.monotonic() + 60
    while needle not in learner.log_text():
        assert time.monotonic() < deadline, learner.log_text()
        assert learner.alive(), learner.log_text()
        try:
            learner.proc.wait(timeout=0.1)  # wakes at once if it exits; never a blind sleep
        except subprocess.TimeoutExpired:
            pass
    assert "[WARN]" in learner.log_text()
