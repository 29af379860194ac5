"""Algorithm 1 (core/transfer.py) and the experiment suite on cases with known answers."""

import json

import numpy as np
import pytest

from maxdt_ros.core.config import ConfigError
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.mapping import InterStateMapping
from maxdt_ros.core.pg import PGConfig
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.systems.base import System
from maxdt_ros.core.transfer import (
    TransferConfig,
    initialise_target,
    reflect,
    rng_streams,
    run_maxdt,
    tracking_cost,
    tracking_reward,
)

T_MAP = np.array([[2.0, 0.5], [-0.3, 1.5]])  # the known change of coordinates z = T s


class TransformedMSD(System):
    """The default mass-spring-damper written in coordinates z = T s."""

    name = "msd_in_z"
    state_names = ("z1", "z2")
    action_names = ("force",)
    default_dt = 0.05
    default_horizon = 100
    default_Q = (1.0, 0.1)
    default_R = (0.01,)
    default_start_spread = (1.0, 0.5)
    default_action_limit = (20.0,)
    F = np.array([[0.0, 1.0], [-1.0, -0.5]])
    G = np.array([[0.0], [1.0]])

    def derivatives(self, z, a):
        Ti = np.linalg.inv(T_MAP)
        return z @ (T_MAP @ self.F @ Ti).T + a @ (T_MAP @ self.G).T


def exact_mapping():
    return InterStateMapping(T_MAP, np.linalg.inv(T_MAP), np.eye(2), np.linalg.inv(T_MAP).T)


def test_tracking_cost_is_zero_against_itself_and_grows_with_offset():
    rng = np.random.default_rng(0)
    traj = rng.standard_normal((5, 11, 3))
    np.testing.assert_array_equal(tracking_cost(traj, traj), np.zeros(5))
    costs = [tracking_cost(traj + c, traj) for c in (0.1, 0.2, 0.4)]
    for lo, hi in zip(costs, costs[1:]):
        assert np.all(hi > lo)
    # an offset c in every one of 3 dims costs 3 c² per step (Eq. 9)
    np.testing.assert_allclose(costs[1], 3 * 0.2**2)
    # the PG reward is −Eq. 9 per step, repeated per start state
    fn = tracking_reward(traj, repeats=2)
    states = np.repeat(traj, 2, axis=0) + 0.2
    np.testing.assert_allclose(fn(states, np.zeros((10, 10, 1))).mean(axis=1), -np.repeat(costs[1], 2))


def test_reflection_with_the_exact_mapping_is_the_target_optimal_trajectory():
    src, tgt = make_system("mass_spring_damper"), TransformedMSD()
    pi_s = lqr_policy(src, 1.0)
    starts = tgt.sample_start(np.random.default_rng(1), 6)
    _, reflected = reflect(exact_mapping(), InProcessEnv(src), pi_s, starts, tgt.horizon)
    K = pi_s.theta[:2].T  # a = K s (+ bias 0)
    true_pol = LinearGaussianPolicy(np.vstack([(K @ np.linalg.inv(T_MAP)).T, [[0.0]]]), [1.0])
    from maxdt_ros.core.pg import rollout
    direct = rollout(InProcessEnv(tgt), true_pol, starts, tgt.horizon).states
    np.testing.assert_allclose(reflected, direct, atol=1e-10)


def test_algorithm1_recovers_the_coordinate_changed_source_gain():
    """Lines 3-8 with the exact χ_S: θ_T⁽⁰⁾ must approach θ_S* expressed in target coordinates.

    Bound: relative error of the gain below 5% after 60 tracking iterations from θ = 0
    (measured: 1.3%). Tracking noise σ = 0.2: with σ = 1 the stochastic tracking optimum is a
    stiffer gain (75% off), which is why ``init_sigma`` exists.
    """
    src, tgt = make_system("mass_spring_damper"), TransformedMSD()
    pi_s = lqr_policy(src, 1.0)
    K = pi_s.theta[:2].T
    theta_true = np.vstack([(K @ np.linalg.inv(T_MAP)).T, [[0.0]]])
    cfg = TransferConfig(m=20, init_repeats=4, sigma=1.0, init_sigma=0.2,
                         init=PGConfig(iterations=60, rollouts=2, step_size=1.0, step_decay=0.05))
    start_pol = LinearGaussianPolicy.zeros(2, 1, 1.0)
    starts = tgt.sample_start(np.random.default_rng(3), cfg.m)
    pol, hist, _ = initialise_target(InProcessEnv(tgt), InProcessEnv(src), pi_s, exact_mapping(), start_pol, cfg,
                                     np.random.default_rng(4), starts)
    err = np.linalg.norm(pol.theta - theta_true) / np.linalg.norm(theta_true)
    assert err < 0.05, (err, pol.theta.ravel(), theta_true.ravel())
    assert hist.mean_returns[-1] > hist.mean_returns[0]


def test_rng_streams_are_independent_and_reproducible():
    a, b = rng_streams(5), rng_streams(5)
    for name in a:
        np.testing.assert_array_equal(a[name].standard_normal(4), b[name].standard_normal(4))
    c = rng_streams(5)
    assert not np.allclose(c["init"].standard_normal(4), c["improve"].standard_normal(4))


def test_run_maxdt_same_seed_same_numbers():
    src = make_system("mass_spring_damper")
    tgt = make_system("mass_spring_damper", params={"mass": 2.0})
    cfg = TransferConfig(n_source=4, n_target=2, m=4, init_repeats=2,
                         init=PGConfig(iterations=3, rollouts=2), improve=PGConfig(iterations=3, rollouts=6))
    pi_s = lqr_policy(src, 1.0)
    es = tgt.sample_start(np.random.default_rng(0), 10)
    runs = [run_maxdt(InProcessEnv(src), InProcessEnv(tgt), pi_s, cfg, 11, eval_starts=es) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].mapping.chi_s, runs[1].mapping.chi_s)
    assert runs[0].improve.eval_returns == runs[1].improve.eval_returns
    for ta, tb in zip(runs[0].improve.thetas, runs[1].improve.thetas):
        np.testing.assert_array_equal(ta, tb)


def test_transfer_config_rejects_bad_values():
    with pytest.raises(ValueError, match="n_source"):
        TransferConfig(n_source=0)
    with pytest.raises(ValueError, match="sigma"):
        TransferConfig(sigma=-1.0)


def test_scenario_files_validate_and_reject_unknown_or_mistyped_keys(tmp_path):
    from maxdt_ros.experiments.suite import SCENARIOS, load_scenario

    for name in SCENARIOS:
        sc = load_scenario(name)
        assert sc.name == name
        load_scenario(name, quick=True)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nsource: {system: cart_pole}\ntarget: {system: cart_pole}\ntransfer: {n_sourse: 3}\n")
    with pytest.raises(ConfigError, match="transfer.n_sourse: unknown key"):
        load_scenario(str(bad))
    bad.write_text("name: x\nsource: {system: cart_pole}\ntarget: {system: cart_pole}\ntransfer: {k: four}\n")
    with pytest.raises(ConfigError, match="transfer.k: expected int"):
        load_scenario(str(bad))
    bad.write_text("name: x\nsource: {system: cart_pole, params: {pole_mass: -1}}\ntarget: {system: cart_pole}\n")
    with pytest.raises(ConfigError, match="pole_mass"):
        load_scenario(str(bad))
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="malformed YAML"):
        load_scenario(str(bad))


def test_reduced_quick_suite_writes_every_file_and_is_reproducible(tmp_path, monkeypatch):
    """Two scenarios, one seed, the studies skipped: the suite's files exist and repeat exactly."""
    from maxdt_ros.experiments.run import run_suite

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path / "cache"))
    outs = []
    for rep in range(2):
        out = tmp_path / f"run{rep}"
        run_suite(["sm_to_sm", "sm_to_cp"], seeds=1, quick=True, out=out, sweep=False, procrustes_study=False,
                  log=lambda *a: None)
        outs.append(out)
        for f in ("results.json", "curves.csv", "same_domain.png", "cross_domain.png"):
            assert (out / f).stat().st_size > 0, f
    r0, r1 = (json.loads((o / "results.json").read_text()) for o in outs)
    assert set(r0["scenarios"]) == {"sm_to_sm", "sm_to_cp"}
    mapping_rows = ("transfer", "mapped_dynamics", "mapped_oracle", "dynamics", "paper", "gw", "anchored", "oracle",
                    "ideal")
    for name, s in r0["scenarios"].items():
        rows = ("random", "zero", "budget_matched", "ars", "model_lqr", "model_arx", "control") + \
            (("source_as_is",) if name == "sm_to_sm" else ()) + mapping_rows
        assert tuple(s["rows"]) == rows and s["default_aligner"] == "dynamics" and s["default_row"] == "transfer"
        for row in rows:
            r = s["rows"][row]
            for key in ("start", "final", "success_rate", "log_cost_ratio", "episodes_to_2x"):
                assert key in r, (row, key)
            assert {"mean", "ci95", "median", "n"} <= set(r["episodes_to_2x"])
            assert {"mean", "ci95", "median"} <= set(r["falls"]["to_first"]) and "total" in r["falls"]
        for p in s["per_seed"]:
            for row, rec in p["rows"].items():
                f = rec["falls"]
                # every target episode the row spent was counted (the budget), none of the evaluations
                assert f["episodes"] == rec["start_episodes"] + 8 * 20 or rec.get("failed"), (name, row, f)
                assert 0 <= f["to_first"] <= f["total"] <= f["episodes"]
                assert f["to_first"] <= rec["start_episodes"]
        assert s["best_no_source"]["episodes_to_2x"]["n"] == 1
        assert set(s["comparisons"]) == set(mapping_rows)
        assert {"vs_control", "realised_fraction", "vs_best_baseline"} <= set(s["comparisons"]["oracle"])
        # episodes: the zero-shot rows spend the alignment traces only, source_as_is none
        n_t = 4  # the quick n_T
        assert s["rows"]["mapped_dynamics"]["start_episodes"] == n_t and s["rows"]["mapped_oracle"]["start_episodes"] == 0
        assert s["rows"]["model_lqr"]["start_episodes"] == n_t  # the same alignment traces, no source
        assert s["rows"]["model_arx"]["start_episodes"] == n_t
        if "source_as_is" in s["rows"]:
            assert s["rows"]["source_as_is"]["start_episodes"] == 0
            assert "vs_source_as_is" in s["comparisons"]["transfer"]
        assert s["rows"] == r1["scenarios"][name]["rows"] or _same_but_time(s["rows"], r1["scenarios"][name]["rows"])
    assert "/" not in r0["command"].split()[0] and str(tmp_path) not in r0["command"]
    assert (outs[0] / "curves.csv").read_text() == (outs[1] / "curves.csv").read_text()
    # the tables and figures of docs/results.md regenerate from the files alone
    from maxdt_ros.experiments.plots import replot
    from maxdt_ros.experiments.report import results_table

    (outs[0] / "same_domain.png").unlink()
    assert {p.name for p in replot(outs[0])} == {"same_domain.png", "cross_domain.png"}
    table = results_table(outs[0] / "results.json")
    assert table.count("**sm_to_") == 2 and table.count("\n| oracle |") == 2 and "vs control" in table
    assert table.count("\n| model_arx |") == 2 and "falls before θ0" in table


def _same_but_time(a: dict, b: dict) -> bool:
    strip = lambda d: {row: {k: v for k, v in r.items() if k not in ("wall_time", "align_time")} for row, r in d.items()}
    return strip(a) == strip(b)


def test_scenario_with_a_source_bag_equals_the_live_run(tmp_path, monkeypatch):
    """Offline Phase I: the same n_S traces from a rosbag2 bag give the same χ_S and the same run."""
    from maxdt_ros import bags
    from maxdt_ros.core.transfer import sample_traces
    from maxdt_ros.experiments.suite import load_scenario, run_seed, source_policy

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path / "cache"))
    sc = load_scenario("sm_to_sm", quick=True)
    pi_s, _ = source_policy(sc, log=lambda *a: None)
    ssys = sc.source.build()
    seed = 3
    ro = sample_traces(InProcessEnv(ssys), pi_s, sc.transfer.n_source, rng_streams(seed)["source_traces"],
                       sc.transfer.source_trace_horizon)
    bag = tmp_path / "source_bag"
    bags.write_traces(bag, [dict(states=ro.states, actions=ro.actions, rewards=ro.rewards, system=ssys.name,
                                 domain="source", role="source_optimal", state_names=ssys.state_names)])
    live = run_seed(sc, seed, pi_s)
    offline = run_seed(load_scenario("sm_to_sm", quick=True, overrides={"source_bag": str(bag)}), seed, pi_s)
    for row in ("dynamics", "paper", "transfer"):
        assert offline["rows"][row]["curve"] == live["rows"][row]["curve"]
        assert json.dumps(offline["rows"][row]["mapping"]) == json.dumps(live["rows"][row]["mapping"])  # NaN-safe
    with pytest.raises(ValueError, match="no_such_bag"):
        run_seed(load_scenario("sm_to_sm", quick=True, overrides={"source_bag": str(tmp_path / "no_such_bag")}),
                 seed, pi_s)


def test_source_policy_training_resumes_mid_curriculum_with_the_same_numbers():
    """train_source_policy interrupted inside its second stage, resumed from what its callback saw
    (JSON round trip of each stage's checkpoint and of the generator state), ends exactly where the
    uninterrupted training ends: the same π*_S and the same history in every stage."""
    import json

    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.pg import PGConfig, PGResult
    from maxdt_ros.experiments.suite import SourcePolicySpec, train_source_policy

    env = InProcessEnv(make_system("cart_pole"))
    spec = SourcePolicySpec(seed=3, pg=PGConfig(iterations=4, rollouts=8, step_size=0.5), horizons=[5, 9, 12])
    pol, hist = train_source_policy(env, spec)
    assert len(hist) == 3 and all(h.iterations_done == 4 for h in hist)

    class Stop(Exception):
        pass

    rng, saved = np.random.default_rng(spec.seed), {}

    def cb(stage, it, res):
        saved[stage] = res.checkpoint()
        saved["rng"] = json.loads(json.dumps(rng.bit_generator.state))
        saved["last"] = stage
        if (stage, it) == (1, 1):
            raise Stop

    with pytest.raises(Stop):
        train_source_policy(env, spec, cb, rng=rng)
    stages = [PGResult.from_checkpoint(json.loads(json.dumps(saved[s]))) for s in range(saved["last"] + 1)]
    assert [s.iterations_done for s in stages] == [4, 2]
    rng2 = np.random.default_rng(12345)
    rng2.bit_generator.state = saved["rng"]
    seen = []
    pol2, hist2 = train_source_policy(env, spec, lambda s, it, r: seen.append((s, it)), rng=rng2, resume=stages)
    assert seen == [(1, 2), (1, 3)] + [(2, i) for i in range(4)]  # only what was not done before
    np.testing.assert_array_equal(pol2.theta, pol.theta)
    for a, b in zip(hist, hist2):
        assert a.mean_returns == b.mean_returns and a.std_returns == b.std_returns
        np.testing.assert_array_equal(np.array(a.thetas), np.array(b.thetas))
    with pytest.raises(ValueError, match="needs the generator"):
        train_source_policy(env, spec, resume=stages)


def test_studies_on_a_reduced_grid_write_their_figures_and_consistent_statistics(tmp_path, monkeypatch):
    """The sample sweep and the Procrustes study, on two sizes / three pairs: each writes its
    figure, and its Spearman ρ is the one of the rows it returns."""
    from scipy import stats

    from maxdt_ros.experiments import studies

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(studies, "SWEEP_SCENARIOS", ("sm_to_sm",))
    monkeypatch.setattr(studies, "SWEEP_SIZES", ((4, 2), (8, 4)))
    monkeypatch.setattr(studies, "PROCRUSTES_PAIRS", studies.PROCRUSTES_PAIRS[:3])
    sweep = studies.sample_sweep(tmp_path, quick=True, jobs=1, log=lambda *a: None, seeds=2)
    assert [e["n_source"] for e in sweep["sm_to_sm"]["sizes"]] == [4, 8]
    assert (tmp_path / "sample_sweep.png").stat().st_size > 10_000
    pro = studies.procrustes_study(tmp_path, quick=True, jobs=1, log=lambda *a: None)
    assert (tmp_path / "procrustes.png").stat().st_size > 10_000
    rows = [r for r in pro["pairs"] if r["failure"] is None]
    assert len(rows) + pro["failed_pairs"] == 3
    if len(rows) > 2:
        rho = stats.spearmanr([r["procrustes"] for r in rows], [r["relative_theta_distance"] for r in rows]).statistic
        assert pro["spearman_rho"] == pytest.approx(rho)


def test_a_failed_model_row_is_laid_out_as_its_other_seeds(tmp_path, monkeypatch):
    """A model row that fails on one seed (no stabilising gain: model_arx on a three-link seed in
    the full suite) keeps its traces on the x-axis and the curve length of the seeds where it
    worked, so the summary over seeds holds (an inhomogeneous curve array once ended a whole run)."""
    import maxdt_ros.core.sysid as sysid
    from maxdt_ros.experiments.suite import load_scenario, run_seed, source_policy, summarise

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path / "cache"))
    sc = load_scenario("sm_to_sm", quick=True)
    pi_s, _ = source_policy(sc, log=lambda *a: None)
    ok = run_seed(sc, 0, pi_s, rows=["model_arx", "zero"])

    def no_gain(*args, **kwargs):
        raise ValueError("no static gain on s_t stabilises the identified model")

    monkeypatch.setattr(sysid, "arx_lqr", no_gain)
    bad = run_seed(sc, 1, pi_s, rows=["model_arx", "zero"])
    a, b = ok["rows"]["model_arx"], bad["rows"]["model_arx"]
    assert b.get("failed") and not a.get("failed")
    assert b["start_episodes"] == a["start_episodes"] == sc.transfer.n_target
    assert len(b["curve"]) == len(a["curve"]) and b["episodes"] == a["episodes"]
    s = summarise(sc, [ok, bad])
    assert s["rows"]["model_arx"]["failed_seeds"] == 1


def _cart_pole_line8(**line8):
    from dataclasses import replace

    from maxdt_ros.experiments.suite import load_scenario, source_policy

    sc = load_scenario("cp_to_cp", quick=True)
    pi_s, _ = source_policy(sc, log=lambda *a: None)
    cfg = replace(sc.transfer, init_start="arx", init_method="none", trace_policy="zero", select_starts=5, **line8)
    tr = run_maxdt(InProcessEnv(sc.source.build()), InProcessEnv(sc.target.build()), pi_s, cfg, 7, improve=False)
    return tr, cfg


def test_the_default_line8_scores_every_candidate_and_keeps_the_ranked_best():
    from maxdt_ros.core.metrics import rank_candidates

    tr, cfg = _cart_pole_line8(candidates=("source", "zero"))
    sel = tr.selection
    scored = {k: (sel[k], sel["success"][k]) for k in ("arx", "source", "zero")}
    assert sel["chosen"] == rank_candidates(scored) == "arx"  # θ = 0 drops the pole; the model's LQR does not
    assert tr.episodes == {"traces": cfg.n_target, "line8": 0, "select": 3 * 5}
    assert "model_check" not in sel


def test_a_validated_model_rules_out_candidates_it_predicts_far_worse_and_they_spend_nothing():
    tr, cfg = _cart_pole_line8(candidates=("zero",), model_check=1.5)
    chk = tr.selection["model_check"]
    # the cart-pole's model from noise-only traces predicts its own LQR's cost on the 5 starts
    assert chk["valid"] and 1 / 1.5 <= chk["measured_over_predicted"] <= 1.5
    assert chk["ruled_out"] == ["zero"] and tr.selection["zero"] is None
    assert chk["predicted"]["zero"] < 1.5 * chk["predicted"]["arx"]  # returns: the fall costs far more
    assert tr.episodes["select"] == 5 and tr.selection["chosen"] == "arx"
    # a factor no prediction can meet: the model is not trusted and every candidate runs on the target
    tr2, _ = _cart_pole_line8(candidates=("zero",), model_check=1.0 + 1e-12)
    assert not tr2.selection["model_check"]["valid"] and tr2.selection["zero"] is not None
    assert tr2.episodes["select"] == 10
    np.testing.assert_array_equal(tr2.initial_policy.theta, tr.initial_policy.theta)


def test_model_check_and_select_starts_are_validated():
    from maxdt_ros.core.transfer import TransferConfig

    for bad in (0.5, float("nan"), True, "2"):
        with pytest.raises(ValueError, match="model_check"):
            TransferConfig(model_check=bad)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="select_starts"):
            TransferConfig(select_starts=bad)
