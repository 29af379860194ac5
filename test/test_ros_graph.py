"""The whole graph: the alignment node, the orchestrator, and the key test — a graph run gives the
in-process run's numbers (same seed, same θ sequence and returns)."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_util import Graph, graph, processes_with_env, wait_gone  # noqa: F401  (fixtures)
from maxdt_ros.experiments import suite as suite_mod  # noqa: E402

from maxdt_interfaces.msg import InterStateMapping as MappingMsg  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.lqr import lqr_policy  # noqa: E402
from maxdt_ros.core.pg import policy_gradient  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, rng_streams, run_maxdt, sample_traces  # noqa: E402
from maxdt_ros.experiments.suite import source_policy  # noqa: E402
from maxdt_ros.ros.orchestrator import load_graph_experiment  # noqa: E402
from maxdt_ros.ros import qos  # noqa: E402
from maxdt_ros.ros.convert import msg_to_mapping, trajectories_to_msg  # noqa: E402

TOL = 1e-9


def _close(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b))) if a.size else 0.0


# ------------------------------------------------------------------------------- alignment node


def test_published_chi_s_equals_the_cores_and_realigns_on_a_newer_batch(graph):
    g = graph
    ssys, tsys = make_system("mass_spring_damper"), make_system("mass_spring_damper", params={"mass": 2.0})
    rng = np.random.default_rng(7)
    src = sample_traces(InProcessEnv(ssys), lqr_policy(ssys, 1.0), 6, rng, 30)
    rand = LinearGaussianPolicy.random(2, 1, 1.0, rng)
    tgt = sample_traces(InProcessEnv(tsys), rand, 4, rng, 25)
    tgt2 = sample_traces(InProcessEnv(tsys), rand, 4, rng, 25)
    cfg = TransferConfig(n_source=6, n_target=4, aligner="uma")  # the paper's: a Procrustes score, k
    expected = learn_mapping(src.states, tgt.states, cfg, ssys, tsys)
    expected2 = learn_mapping(src.states, tgt2.states, cfg, ssys, tsys)

    got = g.subscribe(MappingMsg, "/al/chi_s", qos.LATCHED)
    g.start("alignment", namespace="/al", parameters={
        "source_topic": "/s/trajectories", "target_topic": "/t/trajectories", "output_topic": "/al/chi_s",
        "n_source": 6, "n_target": 4, "aligner": "uma"})
    spub = g.node.create_publisher(type(trajectories_to_msg(src)), "/s/trajectories", qos.TRAJECTORIES)
    tpub = g.node.create_publisher(type(trajectories_to_msg(src)), "/t/trajectories", qos.TRAJECTORIES)
    names = list(ssys.state_names)
    # half the source traces first: not enough to align yet
    spub.publish(trajectories_to_msg(type(src)(src.states[:3], src.actions[:3], src.rewards[:3]), domain="source",
                                     system=ssys.name, state_names=names))
    spub.publish(trajectories_to_msg(type(src)(src.states[3:], src.actions[3:], src.rewards[3:]), domain="source",
                                     system=ssys.name, state_names=names))
    tpub.publish(trajectories_to_msg(tgt, domain="target", system=tsys.name, state_names=names))
    msg = g.wait_until(lambda: got[-1] if got else None, 60, "a mapping on /al/chi_s")
    mapping = msg_to_mapping(msg)
    for name in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t"):
        assert np.array_equal(getattr(mapping, name), getattr(expected, name)), name
    assert msg.procrustes == expected.metadata["procrustes"] and msg.n_source_points == 6 * 31
    assert (msg.source_domain, msg.target_domain, msg.k) == ("mass_spring_damper", "mass_spring_damper", 4)
    # re-trigger: a newer target batch
    tpub.publish(trajectories_to_msg(tgt2, domain="target", system=tsys.name, state_names=names, iteration=1))
    g.wait_until(lambda: len(got) >= 2, 60, "a second mapping after the newer target batch")
    assert np.array_equal(msg_to_mapping(got[-1]).chi_s, expected2.chi_s)
    d = g.wait_json("/al/alignment/status", lambda d: d["published"] == 2)
    assert d["target_iteration"] == 1 and d["source_traces"] == 6


ALIGNER_CASES = {  # every aligner, with parameters given as the node's YAML string
    "dynamics": ({"region": 3.0}, "{region: 3.0}"),
    "uma": ({"scale": 0.1}, "{scale: 0.1}"),
    "gw": ({}, ""),
    "anchored": ({"pairs": [["x", "x", 1.0]]}, "{pairs: [[x, x, 1.0]]}"),
}


@pytest.mark.parametrize("name", list(ALIGNER_CASES))
def test_alignment_node_runs_the_named_aligner_with_its_params(graph, name):
    """aligner + aligner_params (YAML) reach the core, with the traces' actions: the same mapping."""
    g = graph
    params, text = ALIGNER_CASES[name]
    ssys, tsys = make_system("mass_spring_damper"), make_system("mass_spring_damper", params={"mass": 2.0})
    rng = np.random.default_rng(8)
    src = sample_traces(InProcessEnv(ssys), lqr_policy(ssys, 1.0), 6, rng, 30)
    tgt = sample_traces(InProcessEnv(tsys), LinearGaussianPolicy.random(2, 1, 1.0, rng), 4, rng, 25)
    cfg = TransferConfig(n_source=6, n_target=4, aligner={"name": name, **params})
    expected = learn_mapping(src, tgt, cfg, ssys, tsys)
    ns = f"/ald_{name}"
    got = g.subscribe(MappingMsg, f"{ns}/chi_s", qos.LATCHED)
    node_params = {"source_topic": f"{ns}/s/trajectories", "target_topic": f"{ns}/t/trajectories",
                   "output_topic": f"{ns}/chi_s", "n_source": 6, "n_target": 4, "aligner": name}
    if text:
        node_params["aligner_params"] = text
    g.start("alignment", namespace=ns, parameters=node_params)
    spub = g.node.create_publisher(type(trajectories_to_msg(src)), f"{ns}/s/trajectories", qos.TRAJECTORIES)
    tpub = g.node.create_publisher(type(trajectories_to_msg(src)), f"{ns}/t/trajectories", qos.TRAJECTORIES)
    g.wait_until(lambda: g.node.count_subscribers(f"{ns}/s/trajectories") and
                 g.node.count_subscribers(f"{ns}/t/trajectories"), 30, "the alignment node's subscriptions")
    spub.publish(trajectories_to_msg(src, domain="source", system=ssys.name))
    tpub.publish(trajectories_to_msg(tgt, domain="target", system=tsys.name))
    msg = g.wait_until(lambda: got[-1] if got else None, 60, f"a mapping on {ns}/chi_s")
    assert msg.aligner == name
    got_m = msg_to_mapping(msg)
    untimed = lambda m: {k: v for k, v in m.metadata.items() if k != "timings"}  # uma's wall times differ
    assert all(np.array_equal(getattr(got_m, a), getattr(expected, a)) for a in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t"))
    assert json.dumps(untimed(got_m), sort_keys=True) == json.dumps(untimed(expected), sort_keys=True)
    recorded = got_m.metadata["aligner_params"]  # uma records its defaults too
    assert {k: recorded[k] for k in params} == params


def test_alignment_node_publishes_a_given_mapping_file(graph, tmp_path):
    from maxdt_ros.core.align._linear import mapping_from_chi

    g = graph
    m = mapping_from_chi(np.array([[0.0, 0.0], [0.0, 0.0], [0.1, 0.0], [0.0, 0.2]]),
                         {"aligner": "oracle", "source_domain": "mass_spring_damper", "target_domain": "cart_pole"})
    m.save(tmp_path / "oracle.npz")
    got = g.subscribe(MappingMsg, "/alf/chi_s", qos.LATCHED)
    g.start("alignment", namespace="/alf", parameters={
        "output_topic": "/alf/chi_s", "mapping_file": str(tmp_path / "oracle.npz"), "exit_after": 0})
    msg = g.wait_until(lambda: got[-1] if got else None, 60, "the given mapping on /alf/chi_s")
    assert msg.aligner == "oracle" and msg_to_mapping(msg) == m
    d = g.wait_json("/alf/alignment/status", lambda d: d["published"] == 1)
    assert d["source_traces"] == 0  # nothing aligned, nothing subscribed


# ------------------------------------------------------------------------------- orchestrator


def _orchestrate(g: Graph, config: str, out: Path, label: str = "orchestrator", extra=()):
    cmd = [sys.executable, "-m", "maxdt_ros.cli", "run", config, "--out", str(out), *extra]
    return g.run_command(cmd, label=label)


def _run_dir(out: Path) -> Path:
    dirs = sorted(p for p in out.iterdir() if p.is_dir())
    assert len(dirs) == 1, dirs
    return dirs[0]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One orchestrated run of config/graph/tiny.yaml on a domain of its own."""
    tmp = tmp_path_factory.mktemp("tiny_run")
    g = Graph(tmp / "logs")
    try:
        t0 = time.monotonic()
        proc = _orchestrate(g, "tiny", tmp / "runs")
        rc = proc.proc.wait(timeout=170)
        wall = time.monotonic() - t0
        yield {"rc": rc, "dir": _run_dir(tmp / "runs"), "stdout": proc.log_text(), "wall": wall,
               "domain": g.domain_id}
    finally:
        g.close()


def test_orchestrator_end_to_end(tiny_run):
    out = tiny_run["stdout"]
    assert tiny_run["rc"] == 0, out
    d = tiny_run["dir"]
    for f in ("config.yaml", "scenario.yaml", "results.json", "curves.csv", "curves.png"):
        assert (d / f).is_file(), f
    for key in ("source_sim", "target_sim", "baseline_sim", "alignment", "source_learner", "target_learner",
                "baseline_learner"):
        params = yaml.safe_load((d / "params" / f"{key}.yaml").read_text())
        assert list(params)[0].endswith(("/simulator", "/alignment", "/learner"))
        assert (d / "logs" / f"{key}.log").is_file()
    res = json.loads((d / "results.json").read_text())
    assert res["status"] == "ok" and res["partial"] is False
    assert all(n["exit_code"] == 0 for n in res["nodes"].values()), res["nodes"]
    assert set(res["learners"]) == {"source", "target", "baseline"}
    # progress per iteration was printed
    assert "[target  ] target" in out and "[baseline] baseline" in out and "all 7 nodes up" in out
    exp, sc, _ = load_graph_experiment("tiny")
    lines = (d / "curves.csv").read_text().splitlines()
    assert lines[0] == ("iteration,target_target_episodes,target_eval_return,baseline_target_episodes,"
                        "baseline_eval_return")
    assert len(lines) == 1 + sc.transfer.improve.iterations + 1
    # nothing of the run is left
    assert processes_with_env("ROS_DOMAIN_ID", str(tiny_run["domain"])) == []


def test_graph_run_equals_the_in_process_run(tiny_run):
    """THE test: same seed, same numbers. Every θ and every return of the graph run (three
    simulators, three learners, the alignment node, in seven processes) equals the in-process
    Algorithm 1 and baseline (to 1e-9; in practice bit for bit)."""
    assert tiny_run["rc"] == 0, tiny_run["stdout"]
    res = json.loads((tiny_run["dir"] / "results.json").read_text())
    L = res["learners"]
    exp, sc, _ = load_graph_experiment("tiny")
    ssys, tsys = sc.source.build(), sc.target.build()
    pi_s, _ = source_policy(sc, cache=False, log=lambda *a: None)
    tenv = InProcessEnv(tsys)
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    with np.errstate(over="ignore", invalid="ignore"):
        tr = run_maxdt(InProcessEnv(ssys), tenv, pi_s, sc.transfer, exp.seed, eval_starts=eval_starts)
    rngs = rng_streams(exp.seed)
    rand = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, sc.transfer.sigma, rngs["random_init"],
                                       sc.transfer.random_scale)
    base = policy_gradient(tenv, rand, sc.transfer.improve, rngs["baseline"], eval_starts=eval_starts)

    assert _close(L["source"]["source_policy"]["theta"], pi_s.theta) <= TOL
    assert _close(L["target"]["source_policy"]["theta"], pi_s.theta) <= TOL  # π*_S as the target learner got it
    assert _close(L["target"]["mapping"]["chi_s"], tr.mapping.chi_s) <= TOL
    assert _close(L["target"]["mapping"]["chi_s_pinv"], tr.mapping.chi_s_pinv) <= TOL
    assert _close(L["target"]["start_states"], tr.start_states) <= TOL
    assert L["target"]["failure"] is None
    init, imp = L["target"]["init"], L["target"]["improve"]
    assert len(init["thetas"]) == len(tr.init.thetas) > 1
    assert _close(init["thetas"], tr.init.thetas) <= TOL
    assert _close(init["mean_returns"], tr.init.mean_returns) <= TOL
    assert _close(L["target"]["theta0"], tr.initial_policy.theta) <= TOL
    assert len(imp["thetas"]) == len(tr.improve.thetas) == sc.transfer.improve.iterations + 1
    assert _close(imp["thetas"], tr.improve.thetas) <= TOL
    assert _close(imp["mean_returns"], tr.improve.mean_returns) <= TOL
    assert _close(imp["eval_returns"], tr.improve.eval_returns) <= TOL
    assert _close(L["baseline"]["improve"]["thetas"], base.thetas) <= TOL
    assert _close(L["baseline"]["improve"]["eval_returns"], base.eval_returns) <= TOL
    assert _close(L["baseline"]["improve"]["mean_returns"], base.mean_returns) <= TOL


def test_graph_oracle_row_equals_the_in_process_oracle_row(graph, tmp_path):
    """A graph experiment with ``mapping: oracle``: the alignment node publishes the scenario's
    hand-made mapping instead of aligning, and the target learner's line 8 and improvement equal
    the in-process suite's oracle row (run_maxdt with that mapping), bit for bit. The experiment is
    the tiny one on qr_to_qr, whose line 8 starts from θ = 0 and has a horizon curriculum."""
    tiny = yaml.safe_load((Path(__file__).parents[1] / "config" / "graph" / "tiny.yaml").read_text())
    tiny.update(name="tiny_oracle", scenario="qr_to_qr", mapping="oracle", baseline=False)
    tiny["overrides"]["transfer"]["init_horizons"] = [5, 10]
    cfg_file = tmp_path / "tiny_oracle.yaml"
    cfg_file.write_text(yaml.safe_dump(tiny))
    proc = _orchestrate(graph, str(cfg_file), tmp_path / "runs")
    assert proc.proc.wait(timeout=170) == 0, proc.log_text()
    d = _run_dir(tmp_path / "runs")
    L = json.loads((d / "results.json").read_text())["learners"]
    exp, sc, _ = load_graph_experiment(str(cfg_file))
    assert sc.transfer.init_start == "zero" and list(sc.transfer.init_horizons) == [5, 10]
    from maxdt_ros.experiments.suite import oracle_mapping

    ssys, tsys = sc.source.build(), sc.target.build()
    oracle = oracle_mapping(sc, ssys, tsys)
    assert (d / "mapping-oracle.npz").is_file()
    pi_s, _ = source_policy(sc, cache=False, log=lambda *a: None)
    tenv = InProcessEnv(tsys)
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    tr = run_maxdt(InProcessEnv(ssys), tenv, pi_s, sc.transfer, exp.seed, eval_starts=eval_starts, mapping=oracle)
    assert _close(L["target"]["mapping"]["chi_s"], oracle.chi_s) == 0.0
    assert L["target"]["mapping"]["metadata"]["aligner"] == "oracle"
    assert _close(L["target"]["init"]["thetas"], tr.init.thetas) <= TOL
    assert _close(L["target"]["theta0"], tr.initial_policy.theta) <= TOL
    assert _close(L["target"]["improve"]["eval_returns"], tr.improve.eval_returns) <= TOL


#: graph rows of the suite's table, each run as a graph and compared with run_seed's row (tiny budgets)
ROW_CASES = {
    # the default row (mapped π*_S, zero-shot, compared with π*_S as it is) with the control learner beside it
    "transfer": ({"row": "transfer", "control": True}, {}),
    # zero-shot hand-over through the dynamics aligner's mapping and action map
    "mapped_dynamics": ({"row": "mapped_dynamics"}, {}),
    # line 8 by `fit` (UMA gives no action map: a target model fitted to the alignment traces gives
    # the actions), then tracking from there, then the selection against π*_S
    "fit_track": ({"row": "transfer"}, {"transfer": {"aligner": {"name": "uma"}},
                                        "default": {"init_start": "zero", "init_method": "fit_track",
                                                    "candidates": ["source"]}}),
}


@pytest.mark.parametrize("case", list(ROW_CASES))
def test_graph_rows_equal_the_in_process_rows(graph, tmp_path, case):
    """``row:`` in a graph experiment runs that row of the suite's table (experiments.suite.row_config,
    one definition): θ_T⁽⁰⁾, the target episodes by phase, the selection and the whole improvement
    curve of the target learner (and of the control learner, ``control: true``) equal
    experiments.suite.run_seed's rows of the same seed, bit for bit."""
    from maxdt_ros.experiments.suite import run_seed

    updates, overrides = ROW_CASES[case]
    tiny = yaml.safe_load((Path(__file__).parents[1] / "config" / "graph" / "tiny.yaml").read_text())
    tiny.update(name=f"tiny_{case}", baseline=False, **updates)
    for key, value in overrides.items():
        tiny["overrides"][key] = {**tiny["overrides"].get(key, {}), **value}
    cfg_file = tmp_path / f"tiny_{case}.yaml"
    cfg_file.write_text(yaml.safe_dump(tiny))
    proc = _orchestrate(graph, str(cfg_file), tmp_path / "runs")
    assert proc.proc.wait(timeout=170) == 0, proc.log_text()
    res = json.loads((_run_dir(tmp_path / "runs") / "results.json").read_text())
    exp, sc, _ = load_graph_experiment(str(cfg_file))
    pi_s, _ = source_policy(sc, cache=False, log=lambda *a: None)
    roles = {"target": exp.row, **({"control": "control"} if exp.control else {})}
    with np.errstate(over="ignore", invalid="ignore"):
        suite = run_seed(sc, exp.seed, pi_s, rows=list(roles.values()), lockstep=False)
    assert not suite["failures"], suite["failures"]
    for role, row in roles.items():
        L, rec, summ = res["learners"][role], suite["rows"][row], res["summary"]["rows"][role]
        assert L["failure"] is None and L["row"] == row
        assert _close(L["theta0"], rec["theta0"]) == 0.0, (role, row)
        assert L["episodes"] == {**rec["episodes_by_phase"], "improve": sc.transfer.improve.rollouts *
                                 sc.transfer.improve.iterations}, (role, row)
        assert L.get("selection") == rec.get("selection"), (role, row)
        curve = L["improve"]["eval_returns"]
        assert len(curve) == sc.transfer.improve.iterations + 1
        assert _close(curve, rec["curve"][-len(curve):]) == 0.0, (role, row)  # the suite adds J(random θ) at 0
        assert summ["start_episodes"] == rec["start_episodes"]
        assert summ["success"] == rec["success"]
    t = res["learners"]["target"]
    if case == "transfer":  # no tracking: the ARX model's LQR, π*_S as it is and the mapped π*_S compared
        assert t["episodes"]["line8"] == 0
        assert set(t["selection"]) == {"arx", "mapped", "source", "success", "chosen", "model_check"}
        ruled_out = t["selection"]["model_check"]["ruled_out"]  # not run on the target: no episodes
        assert all(t["selection"][c] is None for c in ruled_out) and set(t["selection"]["success"]) == (
            {"arx", "mapped", "source"} - set(ruled_out))
        assert t["episodes"]["select"] == len(t["selection"]["success"]) * min(
            sc.transfer.m, suite_mod.DEFAULT_LINE8["select_starts"])
    if case == "mapped_dynamics":
        assert t["episodes"]["select"] == 0 and t["episodes"]["traces"] == sc.transfer.n_target
    if case == "fit_track":
        assert t["episodes"]["line8"] > 0 and t["init"]["mean_returns"]
    if exp.control:  # χ_S = 0 given: no alignment traces, its reflection the goal, no source rollouts
        c = res["learners"]["control"]
        assert c["episodes"]["traces"] == 0 and "traces" not in c and c["reflected_sum"] == 0.0
        assert "/control_sim/simulator" in res["graph_nodes"]
        assert all(e["simulator"] != "/source_sim" for e in [{"simulator": k} for k in c["envs"]])


def test_graph_rows_are_checked_and_planned(tmp_path):
    """``row:`` names a row a graph can run (else a ConfigError naming the graph rows); a row with
    a given χ_S sets ``mapping`` (a contradicting one is an error) and the target learner then
    spends no alignment traces; ``control: true`` plans the control learner with χ_S = 0 given."""
    from maxdt_ros.core.config import ConfigError
    from maxdt_ros.ros.orchestrator.plan import plan_nodes

    def load(**kw):
        f = tmp_path / "x.yaml"
        f.write_text(yaml.safe_dump({"name": "x", "scenario": "sm_to_sm", "quick": True, **kw}))
        return load_graph_experiment(str(f))

    for row, text in (("ideal", "has no graph path"), ("budget_matched", "has no graph path"),
                      ("model_lqr", "has no graph path"),
                      ("nonsense", "unknown row")):
        with pytest.raises(ConfigError, match=text) as info:
            load(row=row)
        assert "transfer" in str(info.value) and "mapped_dynamics" in str(info.value)
    with pytest.raises(ConfigError, match="contradicts"):
        load(row="source_as_is", mapping="oracle")
    with pytest.raises(ConfigError, match="twice"):
        load(row="control", control=True)
    exp, sc, _ = load(row="source_as_is", control=True)
    assert exp.mapping == "control"
    plan = {n.key: n for n in plan_nodes(exp, sc, tmp_path)}
    t, c = plan["target_learner"].parameters, plan["control_learner"].parameters
    assert (t["row"], t["alignment_traces"]) == ("source_as_is", False)
    assert (c["row"], c["alignment_traces"], c["role"]) == ("control", False, "target")
    assert c["mapping_file"].endswith("mapping-control.npz") and c["simulator"] == "/control_sim"
    assert c["results_file"].endswith("learners/control.json") and "control_sim" in plan
    exp, sc, _ = load(row="paper")
    plan = {n.key: n for n in plan_nodes(exp, sc, tmp_path)}
    assert plan["alignment"].parameters["aligner"] == "uma" and plan["target_learner"].parameters["alignment_traces"]
    assert "control_learner" not in plan


def test_sigint_to_the_orchestrator_leaves_no_child(graph, tmp_path):
    """Started with SIGINT inherited as ignored (what a non-interactive shell's ``&`` does, and the
    cause of the once-intermittent failure of this test), the orchestrator still stops on the first
    SIGINT, and its nodes stop on theirs (no escalation to SIGTERM)."""
    g = graph
    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "graph" / "tiny.yaml").read_text())
    cfg["name"] = "long"
    cfg["overrides"]["transfer"]["improve"]["iterations"] = 100000  # runs until interrupted
    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump(cfg))
    argv = [sys.executable, "-m", "maxdt_ros.cli", "run", str(path), "--out", str(tmp_path / "runs")]
    proc = g.run_command([sys.executable, "-c", "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                          f"os.execv(sys.executable, {argv!r})"], label="orchestrator")
    g.wait_until(lambda: "[target  ] target" in proc.log_text(), 120, "the target learner's first iterations",
                 procs=[proc])
    children = [p for p in processes_with_env("ROS_DOMAIN_ID", str(g.domain_id)) if p != proc.pid]
    assert len(children) >= 7, children  # its seven nodes
    proc.send_signal(signal.SIGINT)
    gone = wait_gone(children, 5.0, "the orchestrator's nodes after SIGINT")  # the bound
    rc = proc.proc.wait(timeout=60)  # then it writes the results and plots
    assert rc == 130, proc.log_text()
    assert not processes_with_env("ROS_DOMAIN_ID", str(g.domain_id))
    print(f"\nSIGINT: every node gone after {gone:.2f} s")
    res = json.loads((_run_dir(tmp_path / "runs") / "results.json").read_text())
    assert res["status"] == "interrupted" and res["partial"] is True
    assert res["learners"]["target"]["status"] == "interrupted"
    assert {k: n["stopped_with"] for k, n in res["nodes"].items()} == {k: "SIGINT" for k in res["nodes"]}
    assert "Traceback" not in proc.log_text()


def test_orchestrator_names_the_node_that_failed(graph, tmp_path):
    g = graph
    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "graph" / "tiny.yaml").read_text())
    cfg["name"] = "broken"
    cfg["nodes"] = {"target_sim": {"parameters": {"dt": -0.5}}}
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(cfg))
    proc = _orchestrate(g, str(path), tmp_path / "runs")
    rc = proc.proc.wait(timeout=90)
    out = proc.log_text()
    assert rc == 1, out
    assert "node target_sim (/target_sim/simulator" in out and "parameter 'dt' = -0.5" in out
    res = json.loads((_run_dir(tmp_path / "runs") / "results.json").read_text())
    assert res["status"] == "failed" and "target_sim" in res["failure"]
    assert not processes_with_env("ROS_DOMAIN_ID", str(g.domain_id))


def test_orchestrator_rejects_a_bad_config(graph, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\nscenario: sm_to_sm\nnodez: {}\n")
    proc = _orchestrate(graph, str(path), tmp_path / "runs")
    assert proc.proc.wait(timeout=30) == 2
    assert "nodez: unknown key" in proc.log_text()
