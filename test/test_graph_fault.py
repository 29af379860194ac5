"""Faults and isolation over real node processes.

Two orchestrated runs at once, each on a ROS domain it claims itself (the users' default): run A
drives the target simulator as K = 2 workers and has one worker SIGKILLed in the middle of the
target phase, then the target learner itself (and, before either, the source learner in the middle
of the second stage of its π*_S training curriculum); run B is the same experiment with K = 1 and no
fault. Both must give the same numbers bit for bit, equal to the in-process run, and neither may
see the other's nodes.
"""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from ros_util import (assert_same_numbers, domain_of, experiment_file, graph_numbers, in_process_numbers,  # noqa: E402
                      processes_with_env, run_dir_of, start_orchestrator, wait_for_file, wait_for_log)

from maxdt_ros.ros.orchestrator import load_graph_experiment  # noqa: E402
from maxdt_ros.ros.process import stop_all  # noqa: E402

ITERATIONS = 12
SOURCE_STAGE = 16  # iterations per stage of the π*_S curriculum (two stages)
FAULT = {
    "baseline": False,
    "overrides": {"transfer": {"improve": {"iterations": ITERATIONS, "rollouts": 6}},
                  "source_policy": {"pg": {"iterations": SOURCE_STAGE}, "horizons": [50, 100]}},
    "timeouts": {"startup": 60, "step": 4, "run": 150},
}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fault")
    k2 = experiment_file(tmp, "fault_k2", **FAULT, nodes={"target_sim": {"workers": 2}})
    k1 = experiment_file(tmp, "fault_k1", **FAULT)
    a = start_orchestrator("orchestrator_k2", tmp, k2, "--out", tmp / "runs_a")
    b = start_orchestrator("orchestrator_k1", tmp, k1, "--out", tmp / "runs_b")
    procs = [a, b]
    try:
        text = wait_for_log(a, "target_learner: started", 60)
        victim = int(text.split("target_sim_w1: started")[1].split("(pid ")[1].split(")")[0])
        learner = int(text.split("target_learner: started")[1].split("(pid ")[1].split(")")[0])
        source = int(text.split("source_learner: started")[1].split("(pid ")[1].split(")")[0])

        def source_log():
            runs = list((tmp / "runs_a").glob("*/logs/source_learner.log"))
            return runs[0] if runs else None

        # the source learner in the second stage of its curriculum: restarted, it resumes from its checkpoint
        wait_for_file(source_log, f"source iteration {SOURCE_STAGE + 3}/", 120, a)
        os.kill(source, signal.SIGKILL)

        def learner_log():  # the learner's own log: no lag behind what it does
            runs = list((tmp / "runs_a").glob("*/logs/target_learner.log"))
            return runs[0] if runs else None

        # the first improvement iteration is done: the learner is stepping both workers now
        wait_for_file(learner_log, "target iteration 1/", 120, a)
        os.kill(victim, signal.SIGKILL)
        # then the learner itself: the orchestrator restarts it and it resumes from its checkpoint
        wait_for_file(learner_log, "target iteration 4/", 120, a)
        os.kill(learner, signal.SIGKILL)
        rc_a = a.proc.wait(timeout=150)
        rc_b = b.proc.wait(timeout=150)
        yield {"a": {"rc": rc_a, "log": a.log_text(), "dir": run_dir_of(tmp / "runs_a"), "victim": victim},
               "b": {"rc": rc_b, "log": b.log_text(), "dir": run_dir_of(tmp / "runs_b")}}
    finally:
        stop_all(procs)


def _results(run) -> dict:
    assert run["rc"] == 0, run["log"][-4000:]
    return json.loads((run["dir"] / "results.json").read_text())


def test_a_killed_simulator_is_restarted_and_the_lost_rollout_repeated(two_runs):
    a = two_runs["a"]
    res = _results(a)
    assert "target_sim_w1: /target_sim/w1/simulator (pid %d) was killed by signal 9: restarting it (1/3)" % a["victim"] \
        in a["log"]
    assert [r["node"] for r in res["restarts"]] == ["source_learner", "target_sim_w1", "target_learner"]
    assert res["nodes"]["target_sim_w1"]["restarts"] == 1 and res["nodes"]["target_learner"]["restarts"] == 1
    assert res["learners"]["target"]["resumed_from"]["phase"] == "target"  # the restarted learner resumed
    # the learner lost a rollout in flight (mid-iteration), waited for the new instance and repeated it
    log = (a["dir"] / "logs" / "target_learner.log").read_text()
    assert "discarding the partial rollout" in log and "repeating the rollout from its start" in log
    assert "resume: target from iteration" in log
    # the source learner resumed its π*_S training inside the second stage, not from the start
    import re

    slog = (a["dir"] / "logs" / "source_learner.log").read_text()
    m = re.search(r"resume: pi\*_S training from stage (\d)/2, iteration (\d+)/%d" % SOURCE_STAGE, slog)
    # killed once stage 2's third iteration was logged: its checkpoint is written just after the
    # log line, so the resume starts after the second or the third
    assert m and m.group(1) == "2" and int(m.group(2)) >= 2, slog[-3000:]
    done = [int(i) for i in re.findall(r"source iteration (\d+)/%d" % (2 * SOURCE_STAGE), slog)]
    assert sorted(set(done)) == list(range(1, 2 * SOURCE_STAGE + 1))  # every iteration, repeated at most once
    assert res["nodes"]["source_learner"]["restarts"] == 1
    env = res["learners"]["target"]["envs"]  # (of the restarted learner)
    # resumed in the improvement phase, it needs no reflection: the source simulator is connected
    # only when a reflection needs it (the learner's lazy source environment)
    assert set(env) == {"/target_sim/w0", "/target_sim/w1"}
    its = [d for d in res["progress"]["target"] if d["phase"] == "target"]
    assert [d["iteration"] for d in its] == list(range(1, ITERATIONS + 1))  # each once, in order
    rec = res["recoveries"]  # kept across the learner's restart (in its checkpoint)
    assert len(rec) >= 1 and all(r["simulator"] == "/target_sim/w1" for r in rec), rec
    sim_lost = [line for line in log.splitlines() if "simulator lost during a rollout" in line]
    assert sim_lost and all("/target_sim/w1" in line for line in sim_lost), sim_lost
    # what the simulator crash cost: the iteration it interrupted took this much longer than the others
    first = its[: 4]
    gaps = np.diff([d["wall_time"] for d in first])
    print(f"\nsimulator crash cost: slowest of the first iterations {gaps.max():.2f} s vs median "
          f"{np.median(np.diff([d['wall_time'] for d in its[4:]])):.3f} s")


def test_kill_and_restart_with_two_workers_equals_one_worker_without_fault_and_in_process(two_runs):
    ra, rb = _results(two_runs["a"]), _results(two_runs["b"])
    na, nb = graph_numbers(ra), graph_numbers(rb)
    assert_same_numbers(na, nb, 0.0, "K=2 with a SIGKILL vs K=1 without")  # bit for bit
    exp, sc, _ = load_graph_experiment(str(two_runs["a"]["dir"] / "config.yaml"))
    assert_same_numbers(na, in_process_numbers(sc, exp.seed, baseline=False), 1e-9, "graph vs in-process")
    assert len(na["thetas"]) == ITERATIONS + 1 and rb["restarts"] == [] and rb["recoveries"] == []


def test_two_concurrent_runs_are_isolated(two_runs):
    ra, rb = _results(two_runs["a"]), _results(two_runs["b"])
    da, db = domain_of(two_runs["a"]["log"]), domain_of(two_runs["b"]["log"])
    assert da != db and ra["domain_id"] == da and rb["domain_id"] == db
    assert ra["discovery"] == rb["discovery"] == "LOCALHOST"
    own_a = {n["fqn"] for n in ra["nodes"].values()} | {"/orchestrator"}
    own_b = {n["fqn"] for n in rb["nodes"].values()} | {"/orchestrator"}
    # the same namespaces in both runs; each saw only its own nodes (A: two workers, B: one simulator)
    assert set(ra["graph_nodes"]) <= own_a and set(rb["graph_nodes"]) <= own_b, (ra["graph_nodes"], rb["graph_nodes"])
    assert "/target_sim/w0/simulator" in ra["graph_nodes"] and "/target_sim/simulator" in rb["graph_nodes"]
    assert "/target_sim/simulator" not in ra["graph_nodes"] and "/target_sim/w0/simulator" not in rb["graph_nodes"]
    for d in (da, db):  # and nothing of either run is left
        assert processes_with_env("ROS_DOMAIN_ID", str(d)) == []


def test_external_nodes_that_never_appear_are_named(tmp_path):
    nodes = {k: {"external": True} for k in ("source_sim", "target_sim", "alignment", "source_learner",
                                              "target_learner")}
    path = experiment_file(tmp_path, "nobody", baseline=False, nodes=nodes, timeouts={"startup": 1.0})
    proc = start_orchestrator("orchestrator", tmp_path, path, "--out", tmp_path / "runs")
    try:
        rc = proc.proc.wait(timeout=60)
    finally:
        stop_all([proc])
    out = proc.log_text()
    assert rc == 1, out
    assert "nodes not in the graph after 1 s" in out
    for fqn in ("/source_sim/simulator", "/target_sim/simulator", "/alignment/alignment", "/target/learner"):
        assert fqn in out.split("FAILED:")[1]
    # each external node's command line, to run on its host
    assert "ros2 run maxdt_ros simulator --ros-args --params-file" in out and "-r __ns:=/target_sim" in out
    res = json.loads((run_dir_of(tmp_path / "runs") / "results.json").read_text())
    assert res["status"] == "failed" and res["partial"] is True and res["nodes"]["alignment"]["external"] is True
