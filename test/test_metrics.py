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
