"""The evaluation (issue: an evaluation that can see a good mapping): bounded costs, success,
cost ratios, episodes to 2·J*, paired comparisons, reference mappings, and line 8 that uses them."""

import numpy as np
import pytest

from maxdt_ros.core import metrics
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.pg import (PGConfig, box_cost, bounded_reward, evaluate, left_box, policy_gradient, rollout,
                               safe_box, task_reward)
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import null_mapping, reference_mapping


@pytest.mark.parametrize("name", ["mass_spring_damper", "cart_pole", "quadrotor"])
def test_evaluation_riding_along_the_training_rollout_equals_separate_evaluations(name):
    """policy_gradient evaluates θ_i in the same env pass as its training rollouts: the curve equals
    evaluate(θ_i) for every θ_i, and the θ path equals a run without evaluation (same noise)."""
    system = make_system(name)
    env = InProcessEnv(system)
    cfg = PGConfig(iterations=4, rollouts=7, step_size=0.3)
    pol = LinearGaussianPolicy.random(system.state_dim, system.action_dim, 1.0, np.random.default_rng(1), 0.3)
    starts = system.sample_start(np.random.default_rng(2), 5)
    with_eval = policy_gradient(env, pol, cfg, np.random.default_rng(3), eval_starts=starts)
    without = policy_gradient(env, pol, cfg, np.random.default_rng(3))
    assert len(with_eval.eval_returns) == cfg.iterations + 1
    for theta, j in zip(with_eval.thetas, with_eval.eval_returns):
        assert j == evaluate(env, pol.with_theta(theta), starts)
    np.testing.assert_array_equal(np.array(with_eval.thetas), np.array(without.thetas))
    assert with_eval.mean_returns == without.mean_returns


def test_task_cost_is_bounded_by_the_safe_box_and_leaves_the_optimum_unchanged():
    """Inside the safe box the reward is the quadratic; from the first state outside it every step
    costs box_cost, so two ways of failing cost the same; LQR never leaves the box."""
    system = make_system("cart_pole")
    env = InProcessEnv(system)
    w = safe_box(system)
    assert np.all(w >= 10 * system.start_spread)
    c = box_cost(system)
    corner = w * np.array([1, -1, 1, -1])
    assert c == pytest.approx(corner @ system.Q @ corner + system.action_limit @ system.R @ system.action_limit)
    # a hand-made trajectory: inside, then out at t = 2, then back in: absorbing from t = 2 on
    states = np.zeros((1, 5, 4))
    states[0, 2, 2] = 2 * w[2]
    actions = np.zeros((1, 4, 1))
    r = bounded_reward(env)(states, actions)
    np.testing.assert_array_equal(r[0], [0.0, 0.0, -c, -c])
    np.testing.assert_array_equal(left_box(system, states)[0], [False, False, True, True, True])
    spin, hang = states.copy(), states.copy()
    spin[0, 2:, 2] = [4.0, 9.0, 20.0]
    hang[0, 2:, 2] = np.pi
    np.testing.assert_array_equal(bounded_reward(env)(spin, actions), bounded_reward(env)(hang, actions))
    # the optimum: LQR from the start box never leaves the safe box, so its return is the quadratic one
    starts = system.sample_start(np.random.default_rng(0), 50)
    star = lqr_policy(system, 1.0)
    ro = rollout(env, star, starts)
    assert not left_box(system, ro.states).any()
    assert evaluate(env, star, starts) == evaluate(env, star, starts, reward_fn=task_reward(env))
    assert float(task_reward(env)(spin, actions).sum()) < float(task_reward(env)(hang, actions).sum())  # unbounded: differs


@pytest.mark.parametrize("name", ["mass_spring_damper", "cart_pole", "three_link_cart_pole", "quadrotor"])
def test_success_is_what_lqr_achieves_and_a_falling_policy_does_not(name):
    system = make_system(name)
    env = InProcessEnv(system)
    starts = system.sample_start(np.random.default_rng(0), 20)
    assert metrics.success(system, rollout(env, lqr_policy(system, 1.0), starts).states).all()
    if name != "mass_spring_damper":  # the oscillator is stable: θ = 0 also stays; the others fall
        zero = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, 1.0)
        push = LinearGaussianPolicy(np.vstack([np.zeros((system.state_dim, system.action_dim)),
                                               system.action_limit[None, :]]), 1.0)
        pol = zero if name != "quadrotor" else push
        assert not metrics.success(system, rollout(env, pol, starts).states).any()


def test_cost_ratio_episodes_to_threshold_and_paired_statistics_closed_forms():
    np.testing.assert_allclose(metrics.log_cost_ratio([-0.2, -1.0, -0.1], -0.1), [np.log10(2), 1.0, 0.0])
    with pytest.raises(ValueError, match="J\\* must be < 0"):
        metrics.log_cost_ratio([-1.0], 0.0)
    x = [0, 100, 150, 200]
    assert metrics.episodes_to_threshold(x, [-9, -5, -1.9, -1.0], -2.0) == (150.0, True)
    assert metrics.episodes_to_threshold(x, [-9, -5, -3, -2.5], -2.0) == (200.0, False)  # censored at the budget
    d = metrics.paired_ci([1.0, 2.0, 3.0, np.nan], [0.5, 1.0, 1.5, 1.0])
    assert d["n"] == 3 and d["mean"] == pytest.approx(1.0)
    np.testing.assert_allclose(metrics.realised_fraction([-5.0, -1.0, -3.0], [-9.0, -9.0, -2.0], [-1.0, -1.0, -3.0]),
                               [0.5, 1.0, np.nan])


def test_scalar_distance_and_cross_domain_procrustes_see_a_wrong_mapping():
    ssys, tsys = make_system("mass_spring_damper"), make_system("cart_pole")
    oracle = reference_mapping({"pairs": [["x", "theta", "spread"], ["x_dot", "theta_dot", "spread"]]}, ssys, tsys)
    np.testing.assert_allclose(oracle.chi_s[2:, :], np.diag([0.1 / 1.0, 0.1 / 0.5]))
    np.testing.assert_array_equal(oracle.chi_s[:2], 0.0)
    assert metrics.scalar_distance(3.0 * oracle.chi_s, oracle.chi_s) == pytest.approx(0.0, abs=1e-12)
    assert metrics.scalar_distance(-oracle.chi_s, oracle.chi_s) == pytest.approx(0.0, abs=1e-12)
    wrong = reference_mapping({"pairs": [["x", "x", 1.0], ["x_dot", "x_dot", 1.0]]}, ssys, tsys)  # the cart, not the pole
    assert metrics.scalar_distance(wrong.chi_s, oracle.chi_s) == pytest.approx(1.0)
    X = ssys.sample_start(np.random.default_rng(0), 200)
    assert metrics.cross_domain_procrustes(oracle, oracle, X) == pytest.approx(0.0, abs=1e-12)
    assert metrics.cross_domain_procrustes(wrong, oracle, X) == pytest.approx(1.0)
    assert metrics.cross_domain_procrustes(null_mapping(2, 4), oracle, X) == pytest.approx(1.0)


def test_reference_mapping_identity_and_bad_specs_name_the_problem():
    cp = make_system("cart_pole")
    m = reference_mapping("identity", cp, make_system("cart_pole", params={"pole_mass": 0.2}))
    np.testing.assert_array_equal(m.chi_s, np.eye(4))
    np.testing.assert_array_equal(m.chi_s_pinv, np.eye(4))
    with pytest.raises(ValueError, match="equal state dims"):
        reference_mapping("identity", make_system("mass_spring_damper"), cp)
    with pytest.raises(ValueError, match="no state 'phi'"):
        reference_mapping({"pairs": [["x", "phi", 1.0]]}, cp, cp)
    with pytest.raises(ValueError, match="scale must be a number"):
        reference_mapping({"pairs": [["x", "x", "big"]]}, cp, cp)


# 3cp_to_3cp is not here: within its budget no row, not even the ideal, stabilises the three-link
# chain from line 8 (docs/results.md, "What these numbers say"); the test would fail, and says so by absence.
@pytest.mark.parametrize("name,row", [("cp_to_cp", "oracle"), ("qr_to_qr", "oracle"), ("sm_to_cp", "ideal")])
def test_line8_with_a_reference_mapping_stabilises_the_target(name, row, tmp_path, monkeypatch):
    """Algorithm 1's line 8 with the target's horizon curriculum can use a good reflection: with the
    scenario's reference (hand-made oracle χ_S, or the ideal reflection), θ_T⁽⁰⁾ stabilises the
    unstable target from every evaluation start, while the control (χ_S = 0) does not (one seed,
    the scenario's own budgets, no improvement phase). sm_to_cp's hand-made oracle does not
    (see docs/results.md), so the ideal stands for it there."""
    from maxdt_ros.core.transfer import ideal_reflection, run_maxdt
    from maxdt_ros.experiments.suite import load_scenario, oracle_mapping, source_policy

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path / "cache"))
    sc = load_scenario(name, overrides={"evaluation": {"starts": 30}})
    assert sc.transfer.init_horizons, "the target's curriculum is filled in"
    pi_s, _ = source_policy(sc, log=lambda *a: None)
    ssys, tsys = sc.source.build(), sc.target.build()
    senv, tenv = InProcessEnv(ssys), InProcessEnv(tsys)
    starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    kw = {"mapping": oracle_mapping(sc, ssys, tsys)} if row == "oracle" else \
        {"mapping": null_mapping(ssys.state_dim, tsys.state_dim), "reflected": ideal_reflection(tenv, sc.transfer.sigma)}
    tr = run_maxdt(senv, tenv, pi_s, sc.transfer, 7, improve=False, **kw)
    assert metrics.success(tsys, rollout(tenv, tr.initial_policy, starts).states).mean() >= 0.9
    ctrl = run_maxdt(senv, tenv, pi_s, sc.transfer, 7, improve=False, mapping=null_mapping(ssys.state_dim, tsys.state_dim))
    j_ref, j_ctrl = evaluate(tenv, tr.initial_policy, starts), evaluate(tenv, ctrl.initial_policy, starts)
    assert j_ref > j_ctrl


@pytest.mark.parametrize("name", ["sm_to_sm", "cp_to_qr"])
def test_rows_stepped_in_lockstep_equal_rows_run_one_by_one(name, tmp_path, monkeypatch):
    """run_seed's rows in threads over one batched target environment give, bit for bit, what
    they give one after another (every curve, θ_T⁽⁰⁾, success and mapping)."""
    import json

    from maxdt_ros.experiments.suite import load_scenario, run_seed, source_policy

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path / "cache"))
    sc = load_scenario(name, quick=True)
    pi_s, _ = source_policy(sc, log=lambda *a: None)
    a = run_seed(sc, 5, pi_s, lockstep=True)
    b = run_seed(sc, 5, pi_s, lockstep=False)
    strip = lambda r: {row: {k: v for k, v in rec.items() if k not in ("wall_time", "timings")}
                       for row, rec in r["rows"].items()}
    assert json.dumps(strip(a)) == json.dumps(strip(b))
    assert a["env_steps"] == b["env_steps"] and a["failures"] == b["failures"]
    assert a["batched_steps"] < a["env_steps"] / 100  # far fewer integration calls than rows stepped


def test_lockstep_member_with_bad_states_fails_alone():
    from maxdt_ros.core.env import LockstepGroup
    import threading

    system = make_system("cart_pole")
    g = LockstepGroup(system)
    good, bad = g.env(), g.env()
    g.join(), g.join()
    good.reset(np.zeros((2, 4)))
    bad.reset(np.zeros((3, 4)))
    out = {}

    def run(env, key, actions):
        try:
            out[key] = env.step(actions)
        except ValueError as exc:
            out[key] = exc
        finally:
            g.leave()

    t = threading.Thread(target=run, args=(bad, "bad", np.full((3, 1), np.nan)))
    t.start()
    run(good, "good", np.ones((2, 1)))
    t.join()
    assert isinstance(out["bad"], ValueError) and "non-finite" in str(out["bad"])
    np.testing.assert_array_equal(out["good"], system.step(np.zeros((2, 4)), np.ones((2, 1))))
