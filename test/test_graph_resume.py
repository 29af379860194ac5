"""Clean shutdown, no orphans, checkpoints and ``maxdt run --resume`` over real node processes.

One recorded run is stopped with SIGTERM in the middle of the target phase (every child must be
gone within 5 s, the results written and marked partial, the bag closed); ``--resume`` continues
it and is killed with SIGKILL (the children must go too: PR_SET_PDEATHSIG); a second ``--resume``
finishes it. The final numbers equal the uninterrupted (in-process) run's, and across the three
bags every iteration's rollouts are there exactly once.
"""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest

from ros_util import (assert_same_numbers, domain_of, experiment_file, graph_numbers, in_process_numbers,  # noqa: E402
                      processes_with_env, run_dir_of, start_orchestrator, wait_for_file, wait_for_log, wait_gone)

from maxdt_ros.ros.orchestrator import load_graph_experiment  # noqa: E402
from maxdt_ros.ros.process import stop_all  # noqa: E402

ITERATIONS = 12
CONFIG = {"overrides": {"transfer": {"improve": {"iterations": ITERATIONS, "rollouts": 6}}},
          "timeouts": {"startup": 60, "step": 10, "run": 150}}


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("resume")
    path = experiment_file(tmp, "resumable", **CONFIG)
    out = tmp / "runs"
    first = start_orchestrator("run", tmp, path, "--out", out, "--record")
    procs = [first]
    domains: list[int] = []  # every run's domain: what is left on it is killed at the end
    info = {}
    def learner_log():  # the target learner's own log: no lag behind what it does
        runs = list(out.glob("*/logs/target_learner.log"))
        return runs[0] if runs else None

    try:
        wait_for_file(learner_log, "target iteration 1/", 120, first)
        domain = domain_of(first.log_text())
        domains.append(domain)
        children = processes_with_env("ROS_DOMAIN_ID", str(domain))
        assert len(children) >= 7, children  # the nodes (the baseline learner may be done already)
        first.send_signal(signal.SIGTERM)
        info["gone_sigterm"] = wait_gone(children, 5.0, "the children of the orchestrator after SIGTERM")
        info["rc_sigterm"] = first.proc.wait(timeout=20)  # it writes the results (and plots) after that
        assert processes_with_env("ROS_DOMAIN_ID", str(domain)) == []
        run = run_dir_of(out)
        info["dir"] = run
        info["after_sigterm"] = json.loads((run / "results.json").read_text())
        info["log_sigterm"] = first.log_text()

        second = start_orchestrator("resume1", tmp, "--resume", run)
        procs.append(second)
        text = wait_for_log(second, "ROS_DOMAIN_ID", 60)
        domain2 = domain_of(text)
        domains.append(domain2)
        # a new iteration of the resumed learner
        wait_for_file(learner_log, "target iteration", 120, second, after="resume: target from iteration")
        children = processes_with_env("ROS_DOMAIN_ID", str(domain2))
        second.proc.kill()  # SIGKILL: no clean-up by the orchestrator at all
        info["gone_sigkill"] = wait_gone(children + [second.pid], 20.0, "the children of a SIGKILLed orchestrator")
        second.proc.wait(timeout=5)
        assert processes_with_env("ROS_DOMAIN_ID", str(domain2)) == []
        info["log_sigkill"] = second.log_text()

        third = start_orchestrator("resume2", tmp, "--resume", run)
        procs.append(third)
        info["rc_final"] = third.proc.wait(timeout=150)
        info["log_final"] = third.log_text()
        info["final"] = json.loads((run / "results.json").read_text())
        yield info
    finally:
        stop_all(procs)
        _kill_leftovers(domains)


def _kill_leftovers(domains) -> None:
    """SIGKILL, by process group (each node leads its own), whatever this test started that is still
    alive on the runs' domains (a failed assertion must not leave nodes behind for the next tests)."""
    import os

    for domain in domains:
        for pid in processes_with_env("ROS_DOMAIN_ID", str(domain)):
            try:
                group = os.getpgid(pid)
                if group == os.getpgrp():  # never this test's own group
                    os.kill(pid, signal.SIGKILL)
                else:
                    os.killpg(group, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def test_sigterm_stops_every_child_within_5_s_and_writes_partial_results(resumed):
    assert resumed["rc_sigterm"] == 130, resumed["log_sigterm"][-3000:]
    assert resumed["gone_sigterm"] < 5.0, resumed["gone_sigterm"]
    res = resumed["after_sigterm"]
    assert res["status"] == "interrupted" and res["partial"] is True and "SIGTERM" in res["failure"]
    assert res["stop_time"] < 5.0
    print(f"\nSIGTERM: every child gone after {resumed['gone_sigterm']:.2f} s (the orchestrator's stop: "
          f"{res['stop_time']:.2f} s); SIGKILL: {resumed['gone_sigkill']:.2f} s")
    assert res["learners"]["target"]["status"] == "interrupted"
    assert all(n["exit_code"] is not None for n in res["nodes"].values())
    # the bag was closed: its summary is written, every message flushed
    rec = json.loads((resumed["dir"] / "bag" / "recording.json").read_text())
    assert rec["clean_exit"] is True and rec["messages"] == rec["flushed_messages"] > 0
    assert "Traceback" not in resumed["log_sigterm"]


def test_sigkill_to_the_orchestrator_leaves_no_orphan(resumed):
    assert resumed["gone_sigkill"] < 20.0, resumed["gone_sigkill"]


def test_resume_ends_with_the_numbers_of_an_uninterrupted_run(resumed):
    assert resumed["rc_final"] == 0, resumed["log_final"][-4000:]
    res = resumed["final"]
    assert res["status"] == "ok" and res["partial"] is False
    assert [r["previous_status"] for r in res["resumes"]] == ["interrupted", "running"]  # SIGTERM, then SIGKILL
    # the first resume continued inside the target phase, from the iterations checkpointed before SIGTERM
    # (its entry stays without "resumed_from": that orchestrator was SIGKILLed; the learner logs say it)
    import re

    log = (resumed["dir"] / "logs" / "target_learner.log").read_text()
    starts = [int(i) for i in re.findall(r"resume: target from iteration (\d+)", log)]
    assert starts and starts[0] >= 1, log[-3000:]
    assert res["resumes"][-1]["resumed_from"]["source"]["completed"] == ["done", "source_policy", "traces"]
    exp, sc, _ = load_graph_experiment(str(resumed["dir"] / "config.yaml"))
    got = graph_numbers(res)
    assert len(got["thetas"]) == ITERATIONS + 1
    assert_same_numbers(got, in_process_numbers(sc, exp.seed), 1e-9, "resumed twice vs uninterrupted")
    # the learning curve and progress have every iteration once
    target = [(d["phase"], d["iteration"]) for d in res["progress"]["target"]]
    assert [i for p, i in target if p == "target"] == list(range(1, ITERATIONS + 1))
    lines = (resumed["dir"] / "curves.csv").read_text().splitlines()
    assert len(lines) == 1 + ITERATIONS + 1


def test_across_the_crashes_no_rollout_is_lost_or_written_twice(resumed):
    """Every iteration's rollouts are in the run's bags, once. A batch is published once its iteration
    is complete, together with its checkpoint (SIGINT/SIGTERM wait for both), so a lost rollout is
    never recorded and a repeated iteration not twice; the one batch that may have been in flight
    when a learner stopped is published again by the resumed learner, and a resumed run's recorder
    does not write it again if an earlier bag holds it (same topic, role, iteration and arrays)."""
    import re

    from maxdt_ros.bags import iter_messages

    bags = sorted(p for p in resumed["dir"].iterdir() if p.name.startswith("bag"))
    assert [b.name for b in bags] == ["bag", "bag.resume1", "bag.resume2"]
    seen: dict = {}
    for b in bags:
        for topic, msgtype, _, msg in iter_messages(b):
            if not topic.endswith("/rollouts"):
                continue
            key = (topic, msg.role, int(msg.iteration))
            data = np.asarray(msg.states).tobytes() + np.asarray(msg.actions).tobytes()
            seen.setdefault(key, []).append((b.name, data))
    exp, sc, _ = load_graph_experiment(str(resumed["dir"] / "config.yaml"))
    want = {("/target/rollouts", "target/target", i) for i in range(1, ITERATIONS + 1)}
    want |= {("/target/rollouts", "target/transfer_init", i) for i in range(1, sc.transfer.init.iterations + 1)}
    want |= {("/baseline/rollouts", "baseline/baseline", i) for i in range(1, ITERATIONS + 1)}
    want |= {("/source/rollouts", "source/source", i) for i in range(1, sc.source_policy.pg.iterations + 1)}
    assert set(seen) == want, sorted(set(seen) ^ want)  # nothing lost, nothing else
    republished = set()
    for role in ("source", "target", "baseline"):
        log = (resumed["dir"] / "logs" / f"{role}_learner.log").read_text()
        republished |= {(f"/{role}/rollouts", r, int(i)) for r, i in
                        re.findall(r"published the last checkpointed rollouts again \((\S+), iteration (\d+)\)", log)}
    assert republished, "no learner re-published its last rollouts on resume"
    # the recorders skipped those copies (skip_copies, seeded with the earlier bags): each key once
    assert {k: len(c) for k, c in seen.items() if len(c) > 1} == {}
    skipped = [json.loads((b / "recording.json").read_text()).get("skipped_copies", {}) for b in bags[1:]
               if (b / "recording.json").is_file()]
    assert sum(sum(x.values()) for x in skipped) >= 1, skipped  # the first resume re-published a recorded batch
    # the library reader does that de-duplication: the run folder reads as one, each rollout once
    from maxdt_ros.bags import read_traces

    for topic, role, iterations in (("/target/rollouts", "target/target", ITERATIONS),
                                    ("/baseline/rollouts", "baseline/baseline", ITERATIONS)):
        tr = read_traces(resumed["dir"], role, topic=topic)
        assert tr.bags == [str(b) for b in bags]
        assert tr.messages == iterations
        assert sorted(set(tr.iterations.tolist())) == list(range(1, iterations + 1))
        assert np.all(np.diff(tr.iterations) >= 0)
        assert tr.duplicates == sum(len(c) - 1 for k, c in seen.items() if k[:2] == (topic, role))


def test_an_interrupted_resume_of_a_finished_learner_keeps_its_results(resumed, tmp_path):
    """A finished learner resumed (the orchestrator resumes every learner) and interrupted before
    it has replayed anything still leaves its results file whole: a CI run's final results had
    lost the baseline's 'improve', written over by such an interrupted resume."""
    import shutil

    import yaml
    from ros_util import Graph, wait_for_log

    run = resumed["dir"]
    results, checkpoint = tmp_path / "baseline.json", tmp_path / "checkpoint.json"
    shutil.copy(run / "learners" / "baseline.json", results)
    shutil.copy(run / "checkpoints" / "baseline.json", checkpoint)
    shutil.copy(run / "checkpoints" / "baseline.json.rollouts.npz", tmp_path / "checkpoint.json.rollouts.npz")
    before = json.loads(results.read_text())
    assert before["status"] == "done" and before["improve"]["thetas"], sorted(before)
    params = yaml.safe_load((run / "params" / "baseline_learner.yaml").read_text())
    (fqn, body), = params.items()
    body["ros__parameters"].update(results_file=str(results), checkpoint_file=str(checkpoint), resume=True,
                                   progress_subscribers=1, connect_timeout=120.0)  # waits: nobody follows it
    f = tmp_path / "baseline_learner.yaml"
    f.write_text(yaml.safe_dump(params))
    g = Graph(tmp_path / "logs")
    try:
        p = g.start("learner", namespace=fqn.rsplit("/", 1)[0], params_file=f, label="resumed_baseline")
        wait_for_log(p, "resuming from", 60)
        p.send_signal(signal.SIGINT)
        assert p.proc.wait(timeout=30) == 0, p.log_text(3000)
    finally:
        g.close()
    after = json.loads(results.read_text())
    assert after["status"] == "interrupted"
    for key in ("improve", "source_policy", "theta0"):
        if key in before:
            assert after[key] == before[key], key
