"""The source learner's ``source_policy_cache`` (what `make demo` turns on): π*_S from the
in-process suite's cache, same key, so a second graph run does no source training and gives the
first run's numbers, which are the in-process run's."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from ros_util import Graph, assert_same_numbers, experiment_file, graph, graph_numbers, in_process_numbers  # noqa: F401

from maxdt_ros.experiments import suite  # noqa: E402
from maxdt_ros.ros.nodes.learner_roles import source_policy_cache_file  # noqa: E402
from maxdt_ros.ros.orchestrator import load_graph_experiment  # noqa: E402


def _run(g: Graph, config: Path, out: Path, cache: Path, label: str) -> dict:
    cmd = [sys.executable, "-m", "maxdt_ros.cli", "run", str(config), "--out", str(out)]
    proc = g.run_command(cmd, label=label, env_extra={"MAXDT_CACHE": str(cache)})
    rc = proc.proc.wait(timeout=170)
    text = proc.log_text()
    assert rc == 0, text[-3000:]
    dirs = sorted(p for p in out.iterdir() if p.is_dir())
    assert len(dirs) == 1, dirs
    return {"dir": dirs[0], "stdout": text, "results": json.loads((dirs[0] / "results.json").read_text())}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The tiny experiment with the cache on, twice, on one domain and one empty cache folder."""
    tmp = tmp_path_factory.mktemp("demo_cache")
    cache = tmp / "cache"
    config = experiment_file(tmp, "tiny_cache", nodes={"source_learner": {"parameters": {"source_policy_cache": True}}})
    g = Graph(tmp / "logs")
    try:
        cold = _run(g, config, tmp / "runs1", cache, "cold")
        warm = _run(g, config, tmp / "runs2", cache, "warm")
        yield {"cold": cold, "warm": warm, "cache": cache, "config": config}
    finally:
        g.close()


def test_cache_file_is_the_suites(tmp_path, monkeypatch):
    """The learner's cache file is the one the in-process suite writes for the scenario (same key)."""
    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path))
    _, sc, _ = load_graph_experiment("tiny")
    _, info = suite.source_policy(sc, cache=True, log=lambda *a: None)
    written = sorted((tmp_path / "source_policies").iterdir())
    assert written == [source_policy_cache_file(sc)]
    assert written[0].stem.endswith(info["cache_key"])


def test_second_run_takes_pi_s_from_the_cache_and_gives_the_same_numbers(two_runs, monkeypatch):
    cold, warm = two_runs["cold"]["results"], two_runs["warm"]["results"]
    exp, sc, _ = load_graph_experiment(str(two_runs["config"]))
    monkeypatch.setenv("MAXDT_CACHE", str(two_runs["cache"]))
    path = source_policy_cache_file(sc)

    # first run: trained through the source simulator, then written to the cache
    assert cold["source_policy"]["from"] == "trained" and cold["source_policy"]["cache_written"] is True
    assert cold["source_policy"]["cache_file"] == str(path) and path.is_file()
    assert "pi*_S: trained through the source simulator, written to the cache" in two_runs["cold"]["stdout"]
    assert [d for d in cold["progress"]["source"] if d["phase"] == "source"]  # it trained
    # what it wrote is the in-process π*_S bit for bit, and the suite takes it from the cache (same key)
    pi_s, _ = suite.source_policy(sc, cache=False, log=lambda *a: None)
    with np.load(path) as z:
        assert np.array_equal(z["theta"], pi_s.theta)
    said: list = []
    cached, _ = suite.source_policy(sc, cache=True, log=said.append)
    assert said == [] and np.array_equal(cached.theta, pi_s.theta)  # loaded, not trained

    # second run: from the cache, no source training (no progress of the phase, no PG rollouts:
    # the source simulator saw one reset, the n_S traces' batch)
    assert warm["source_policy"]["from"] == "cache" and warm["source_policy"]["cache_file"] == str(path)
    assert "pi*_S: from the cache" in two_runs["warm"]["stdout"]
    log = (two_runs["warm"]["dir"] / "logs" / "source_learner.log").read_text()
    assert "pi*_S from the cache" in log
    assert [d["phase"] for d in warm["progress"]["source"]] in ([], ["done"])
    src_cold, src_warm = cold["learners"]["source"], warm["learners"]["source"]
    assert src_warm["source_policy"]["stages"] == []
    (sim,) = src_warm["envs"]
    assert src_warm["envs"][sim]["resets"] == 1 < src_cold["envs"][sim]["resets"]
    assert src_warm["envs"][sim]["steps"] == src_warm["traces"]["horizon"]
    assert src_warm["traces"] == src_cold["traces"]
    assert src_warm["source_policy"]["return"] == src_cold["source_policy"]["return"]

    # the same θ0 and curves as the first run, which are the in-process run's
    assert_same_numbers(graph_numbers(warm), graph_numbers(cold), 0.0, "warm vs cold")
    assert (two_runs["warm"]["dir"] / "curves.csv").read_text() == (two_runs["cold"]["dir"] / "curves.csv").read_text()
    assert_same_numbers(graph_numbers(warm), in_process_numbers(sc, exp.seed), 1e-9, "warm vs in-process")


def test_a_bad_source_policy_cache_value_is_refused_by_name(graph):
    p = graph.start("learner", namespace="/bad_cache", parameters={
        "role": "source", "scenario": "sm_to_sm", "source_policy_cache": "maybe"})
    assert p.proc.wait(timeout=60) == 2, p.log_text()
    text = p.log_text()
    assert "parameter 'source_policy_cache'" in text and "true or false" in text, text


class _Log:
    def __init__(self) -> None:
        self.lines: list = []

    def info(self, text, **_) -> None:
        self.lines.append(("info", text))

    def warning(self, text, **_) -> None:
        self.lines.append(("warning", text))


def test_the_source_role_reads_the_suites_file_and_retrains_on_a_broken_one(tmp_path, monkeypatch):
    """The source role's cache read, in-process (a stand-in node): none, unreadable, the wrong shape
    -> None (the learner trains); the suite's file -> the suite's π*_S and its return."""
    from types import SimpleNamespace

    from maxdt_ros.ros.nodes.learner_roles import SourceRole

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path))
    _, sc, _ = load_graph_experiment("tiny")
    log, completed = _Log(), {}
    node = SimpleNamespace(sc=sc, cfg=None, p={"evaluate": True}, results={}, get_logger=lambda: log,
                           _complete=completed.__setitem__)
    role, system = SourceRole(node), sc.source.build()
    path = source_policy_cache_file(sc)
    assert role._from_cache(system) is None and "not in the cache" in log.lines[-1][1]
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    assert role._from_cache(system) is None and log.lines[-1][0] == "warning"
    np.savez(path, theta=np.zeros((2, 1)))
    assert role._from_cache(system) is None and "expected finite" in log.lines[-1][1]
    path.unlink()
    pi_s, info = suite.source_policy(sc, cache=True, log=lambda *a: None)  # writes the file
    pol = role._from_cache(system)
    assert np.array_equal(pol.theta, pi_s.theta) and np.array_equal(pol.sigma, pi_s.sigma)
    rec = node.results["source_policy"]
    assert rec["from"] == "cache" and rec["cache_file"] == str(path) and rec["stages"] == []
    assert rec["return"] == info["return"] and completed["source_policy"] is rec
