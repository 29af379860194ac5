"""Learning-curve statistics of core.metrics against closed forms and scipy's own interval."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from maxdt_ros.core import metrics


def test_mean_ci_equals_scipy_t_interval():
    v = np.random.default_rng(0).normal(3.0, 2.0, size=9)
    lo, hi = stats.t.interval(0.95, df=v.size - 1, loc=v.mean(), scale=stats.sem(v))
    d = metrics.mean_ci(v)
    assert d["mean"] == pytest.approx(v.mean()) and d["n"] == 9 and d["median"] == np.median(v)
    assert d["ci95"] == pytest.approx((hi - lo) / 2, rel=1e-12)
    one = metrics.mean_ci([4.0])
    assert one["mean"] == 4.0 and np.isnan(one["ci95"])


def test_t_interval_along_an_axis_is_the_per_column_interval():
    a = np.random.default_rng(1).normal(size=(6, 4))
    mean, half = metrics.t_interval(a, axis=0)
    for j in range(4):
        assert mean[j] == pytest.approx(metrics.mean_ci(a[:, j])["mean"])
        assert half[j] == pytest.approx(metrics.mean_ci(a[:, j])["ci95"])


def test_auc_is_the_mean_of_a_constant_and_of_a_linear_curve():
    assert metrics.auc(np.full((2, 7), -3.0)).tolist() == [-3.0, -3.0]
    line = np.linspace(-10.0, -2.0, 5)  # trapezoid is exact on a line: the mean of its ends
    assert metrics.auc(line)[0] == pytest.approx(-6.0)
    assert metrics.auc([[-5.0]])[0] == -5.0  # one point: that value


def test_auc_ratio_above_one_when_the_transfer_accumulates_less_cost():
    transfer, baseline = np.full((3, 5), -1.0), np.full((3, 5), -4.0)
    assert metrics.auc_ratio(transfer, baseline) == pytest.approx(4.0)
    assert metrics.auc_ratio(baseline, transfer) == pytest.approx(0.25)
    assert metrics.auc_ratio(np.zeros((1, 3)), baseline) == float("inf")


def test_gap_closed_is_zero_at_the_random_start_and_one_at_the_optimum():
    jr, js = np.array([-10.0, -8.0]), np.array([-1.0, -2.0])
    np.testing.assert_allclose(metrics.gap_closed(jr, jr, js), [0.0, 0.0])
    np.testing.assert_allclose(metrics.gap_closed(js, jr, js), [1.0, 1.0])
    np.testing.assert_allclose(metrics.gap_closed([-5.5, -5.0], jr, js), [0.5, 0.5])


# ----------------------------------------------------------------------------- falls, best rows, selection

def test_fall_counter_counts_spent_episodes_that_leave_the_box_and_not_the_evaluations():
    """A cart-pole from θ = 0 falls, the LQR does not; evaluation rows (a whole batch, or the tail
    rollout_with_eval appends) are not counted; the states passed through are the env's own."""
    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.pg import left_box, rollout, rollout_with_eval
    from maxdt_ros.core.policy import LinearGaussianPolicy
    from maxdt_ros.core.systems import make_system

    cp = make_system("cart_pole")
    ev = cp.sample_start(np.random.default_rng(0), 5)
    starts = cp.sample_start(np.random.default_rng(1), 3)
    env = metrics.FallCounter(InProcessEnv(cp), ev)
    zero = LinearGaussianPolicy.zeros(4, 1, 1.0)
    star = lqr_policy(cp, 1.0)
    plain = rollout(InProcessEnv(cp), zero, starts)
    ro = rollout(env, zero, starts)
    assert np.array_equal(ro.states, plain.states)
    rollout(env, zero, ev)  # an evaluation
    rollout_with_eval(env, star, starts, ev, None, np.random.default_rng(3))  # 3 spent + the evaluation tail
    f = env.falls()
    assert f.size == 6
    assert np.array_equal(f[:3], left_box(cp, plain.states)[:, -1]) and f[:3].all() and not f[3:].any()
    assert env.summary(first=3) == {"to_first": 3, "total": 3, "episodes": 6}
    assert env.summary(first=0)["to_first"] == 0
    assert env.env_steps == env.env.env_steps == 16 * cp.horizon  # attributes pass through


def _run(j_star, **rows):
    """One synthetic seed: row -> (episodes, curve)."""
    return {"j_star": j_star, "rows": {r: {"episodes": e, "curve": c} for r, (e, c) in rows.items()}}


def test_best_no_source_row_is_the_one_that_reached_soonest_and_a_bound_where_none_reached():
    """Seed 0: model_lqr reaches at 10, zero at 100. Seed 1: only budget_matched reaches (3,000); zero,
    censored at its 2,000 budget, is not best. Seed 2: none reaches: the largest budget, no row."""
    from maxdt_ros.experiments.suite import best_no_source

    never = [-10.0, -9.0, -8.0]
    runs = [
        _run(-1.0, zero=([0, 50, 100], [-10.0, -5.0, -1.5]), budget_matched=([0, 2500, 5000], never),
             model_lqr=([0, 10, 2010], [-9.0, -1.9, -1.2]), transfer=([0, 50, 2050], [-9.0, -1.5, -1.1])),
        _run(-1.0, zero=([0, 1000, 2000], never), budget_matched=([0, 3000, 5000], [-9.0, -1.8, -1.5]),
             model_lqr=([0, 10, 2010], never), transfer=([0, 50, 2050], [-9.0, -1.5, -1.1])),
        _run(-1.0, zero=([0, 1000, 2000], never), budget_matched=([0, 3000, 5000], never),
             model_lqr=([0, 10, 2010], never), transfer=([0, 50, 2050], [-9.0, -1.5, -1.1])),
    ]
    b = best_no_source(runs)
    assert b["rows"] == ["model_lqr", "budget_matched", None]
    assert b["episodes"] == [10.0, 3000.0, 5000.0] and b["reached"] == [True, True, False] and b["bound_seeds"] == 1
    # the plain minimum over censored rows (the old rule) would have said 2,000 in seed 1
    assert metrics.best_reaching({"a": [5.0], "b": [7.0]}, {"a": [False], "b": [True]})[0].tolist() == [7.0]
    assert best_no_source(runs, rows=["transfer"]) is None


def test_summary_compares_with_the_best_no_source_row_without_a_control_row():
    from maxdt_ros.experiments.suite import load_scenario, summarise

    sc = load_scenario("cp_to_cp", quick=True)
    runs = []
    for seed, (zero_hit, model_hit) in enumerate(((True, True), (True, False), (False, False))):
        r = _run(-1.0, zero=([0, 100, 2000], [-9.0, -1.5 if zero_hit else -9.0, -9.0]),
                 model_lqr=([0, 10, 2010], [-9.0, -1.9 if model_hit else -9.0, -9.0]),
                 transfer=([0, 50, 2050], [-9.0, -1.5, -1.1]))
        for i, rec in enumerate(r["rows"].values()):
            rec.update(start_episodes=rec["episodes"][0], success=[1.0, 1.0],
                       falls={"to_first": i, "total": 2 * i + seed, "episodes": 10})
        r.update(seed=seed, failures={})
        runs.append(r)
    s = summarise(sc, runs)
    vb = s["comparisons"]["transfer"]["vs_best_baseline"]
    # per seed: 10 − 50, 100 − 50, 2,010 (the largest budget: none reached) − 50
    assert vb["n"] == 3 and vb["mean"] == pytest.approx((-40 + 50 + 1960) / 3) and vb["bound_seeds"] == 1
    assert s["best_no_source"]["rows"] == ["model_lqr", "zero", None]
    assert s["best_no_source"]["times_best"] == {"zero": 1, "model_lqr": 1}
    assert s["comparisons"]["transfer"]["vs_model_lqr"]["mean"] == pytest.approx((-40 + 1960 + 1960) / 3)
    assert "vs_control" not in s["comparisons"]["transfer"] and set(s["comparisons"]) == {"transfer"}
    assert s["rows"]["transfer"]["falls"]["to_first"]["median"] == 2
    assert s["rows"]["transfer"]["falls"]["total"]["mean"] == pytest.approx(5.0)
    # the best row's falls: model_lqr's (seed 0) and zero's (seed 1)
    assert s["best_no_source"]["falls"]["to_first"]["mean"] == pytest.approx(0.5)


def test_rank_candidates_puts_success_before_cost_within_a_tolerance():
    assert metrics.rank_candidates({"a": (-0.01, 0.5), "b": (-0.05, 1.0)}) == "b"
    assert metrics.rank_candidates({"a": (-0.01, 0.95), "b": (-0.05, 1.0)}) == "a"  # within the noise
    assert metrics.rank_candidates({"a": (-0.01, 0.0), "b": (-0.02, 0.0)}) == "a"
    assert metrics.rank_candidates({"a": (-0.02, 1.0), "b": (-0.02, 1.0)}) == "a"  # a tie keeps the first
