"""Handing π*_S over directly: the mapped policy, the action map, the fit, the selection (core.handover)."""

import numpy as np
import pytest

from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.handover import action_map, fit_policy, linear_gain, mapped_policy, model_actions
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.mapping import InterStateMapping
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import (TransferConfig, ideal_reflection, initial_target_policy, null_mapping,
                                     reference_mapping, start_policy)


def _affine_mapping(rng, m_s, m_t, offsets=True):
    chi = rng.standard_normal((m_t, m_s))
    d = min(m_s, m_t)
    return InterStateMapping(chi, np.linalg.pinv(chi), np.eye(m_s)[:, :d], np.eye(m_t)[:, :d],
                             source_offset=rng.standard_normal(m_s) if offsets else None,
                             target_offset=rng.standard_normal(m_t) if offsets else None)


def test_mapped_policy_is_the_source_policy_through_the_maps():
    """Closed form: a_T(y) = C · π*_S(o_S + χ⁺ (y − o_T)) at every y, offsets and bias included."""
    rng = np.random.default_rng(0)
    src = LinearGaussianPolicy(rng.standard_normal((4 + 1, 2)), [0.5, 0.5])
    for m_t, k_t in ((4, 2), (6, 3), (2, 1)):
        mp = _affine_mapping(rng, 4, m_t)
        C = rng.standard_normal((k_t, 2))
        pol = mapped_policy(src, mp, C, sigma=np.ones(k_t))
        y = rng.standard_normal((7, m_t))
        want = src.mean(mp.to_source(y)) @ C.T
        np.testing.assert_allclose(pol.mean(y), want, rtol=1e-12, atol=1e-12)
        assert pol.features == "state_bias" and pol.theta.shape == (m_t + 1, k_t)


def test_identity_mapping_hands_over_pi_s_unchanged():
    sys_ = make_system("cart_pole")
    pi = lqr_policy(sys_, 1.0)
    mp = reference_mapping("identity", sys_, sys_)
    C = action_map(mp, sys_, sys_)
    np.testing.assert_allclose(C, np.eye(1), atol=1e-6)  # the same task: B_T⁺ B_S = I
    np.testing.assert_allclose(mapped_policy(pi, mp, C).theta, pi.theta, atol=1e-5 * np.abs(pi.theta).max())


def test_reference_action_map_matches_the_accelerations():
    """C = B_T⁺ χ B_S: the mapped source action gives the target the acceleration the source gets
    (mass-spring-dampers of masses 1 and 2: C = 2)."""
    s, t = make_system("mass_spring_damper"), make_system("mass_spring_damper", params={"mass": 2.0})
    C = action_map(reference_mapping("identity", s, t), s, t)
    np.testing.assert_allclose(C, [[2.0]], rtol=2e-2)  # B of the discrete step over dt: O(dt) off
    assert action_map(null_mapping(2, 2)) is None


def test_fit_recovers_a_linear_gain_exactly():
    rng = np.random.default_rng(1)
    theta = rng.standard_normal((5, 2))
    states = rng.standard_normal((6, 21, 4))
    actions = LinearGaussianPolicy(theta, 1.0).mean(states[:, :-1])
    pol = fit_policy(states, actions, 1.0, ridge=0.0)
    np.testing.assert_allclose(pol.theta, theta, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="states .* and actions"):
        fit_policy(states[0], actions, 1.0)


def test_model_actions_invert_a_linear_model():
    rng = np.random.default_rng(2)
    F, G, b = rng.standard_normal((3, 3)), rng.standard_normal((3, 2)), rng.standard_normal(3)
    s0 = rng.standard_normal((4, 3))
    a = rng.standard_normal((4, 10, 2))
    dt = 0.01
    s = [s0]
    for t in range(10):  # Euler steps of the model: model_actions must give a back exactly
        s.append(s[-1] + dt * (s[-1] @ F.T + a[:, t] @ G.T + b))
    s = np.stack(s, axis=1)
    np.testing.assert_allclose(model_actions(s, type("M", (), {"F": F, "G": G, "b": b}), dt), a, atol=1e-9)


def test_fit_on_the_ideal_reflection_is_the_targets_lqr_on_the_three_link_chain():
    """Line 8's PG cannot reach gains of order 10³; the fit on the LQR's own trajectories does."""
    tsys = make_system("three_link_cart_pole")
    env = InProcessEnv(tsys)
    cfg = TransferConfig(init_method="fit", m=10, fit_ridge=0.0)
    rand = LinearGaussianPolicy.random(tsys.state_dim, 1, 1.0, np.random.default_rng(0))
    starts = tsys.sample_start(np.random.default_rng(3), 10)
    theta0, hist, ref, episodes, _ = initial_target_policy(
        env, env, rand, null_mapping(8, 8), rand, cfg, np.random.default_rng(4), starts,
        reflected=ideal_reflection(env, 1.0))
    star = lqr_policy(tsys, 1.0)
    assert np.abs(star.theta).max() > 100
    np.testing.assert_allclose(theta0.theta, star.theta, rtol=1e-6, atol=1e-6 * np.abs(star.theta).max())
    assert episodes == {"line8": 0, "select": 0} and hist.mean_returns == []


def test_selection_keeps_the_better_start_and_counts_its_episodes():
    sys_ = make_system("cart_pole")
    env = InProcessEnv(sys_)
    pi = lqr_policy(sys_, 1.0)
    rand = LinearGaussianPolicy.random(4, 1, 1.0, np.random.default_rng(0))
    starts = sys_.sample_start(np.random.default_rng(1), 8)
    cfg = TransferConfig(init_start="zero", init_method="none", candidates=("source",), m=8)
    theta0, _, _, episodes, sel = initial_target_policy(env, env, pi, null_mapping(4, 4), rand, cfg,
                                                        np.random.default_rng(2), starts)
    assert set(sel) == {"zero", "source", "success", "chosen"} and sel["source"] > sel["zero"]
    assert sel["chosen"] == "source"
    assert sel["success"] == {"zero": 0.0, "source": 1.0}
    np.testing.assert_array_equal(theta0.theta, pi.theta)
    assert episodes == {"line8": 0, "select": 16}


def test_selection_keeps_the_policy_that_succeeds_over_a_cheaper_one_that_fails():
    """A constructed case: π*_S with soft cart gains costs less on the line-3 starts but ends outside
    the start region on 4 of 10; a stiff pole gain costs more and succeeds on all. Success is
    ranked first, so the stiff one is kept (by cost alone the soft one was). Within the success
    tolerance the cost decides."""
    from maxdt_ros.core.metrics import SUCCESS_TOLERANCE

    cp = make_system("cart_pole")
    env = InProcessEnv(cp)
    star = lqr_policy(cp, 1.0)
    soft = LinearGaussianPolicy(star.theta * np.array([[0.1], [0.1], [1], [1], [1]]), 1.0)
    stiff = LinearGaussianPolicy(star.theta * np.array([[1], [1], [5], [1], [1]]), 1.0)
    starts = cp.sample_start(np.random.default_rng(1), 10)
    cfg = TransferConfig(init_start="random", init_method="none", candidates=("source",), m=10)
    theta0, _, _, episodes, sel = initial_target_policy(env, env, soft, null_mapping(4, 4), stiff, cfg,
                                                        np.random.default_rng(2), starts)
    assert sel["source"] > sel["random"]  # the soft π*_S is cheaper ...
    assert sel["success"]["source"] < sel["success"]["random"] - SUCCESS_TOLERANCE  # ... and fails more
    np.testing.assert_array_equal(theta0.theta, stiff.theta)
    assert sel["chosen"] == "random" and episodes["select"] == 20
    # both succeed everywhere: the cheaper one (the task's LQR as π*_S) is kept
    theta0, _, _, _, sel = initial_target_policy(env, env, star, null_mapping(4, 4), stiff, cfg,
                                                 np.random.default_rng(2), starts)
    assert sel["success"] == {"random": 1.0, "source": 1.0} and sel["source"] > sel["random"]
    np.testing.assert_array_equal(theta0.theta, star.theta)


def test_bad_starts_and_methods_are_named():
    with pytest.raises(ValueError, match="init_method.*'tracking'"):
        TransferConfig(init_method="tracking")
    with pytest.raises(ValueError, match="candidates: unknown start 'best'"):
        TransferConfig(candidates=["best"])
    cp, qr = make_system("cart_pole"), make_system("quadrotor")
    rand = LinearGaussianPolicy.random(6, 4, 1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="only tasks of equal dimensions"):
        start_policy("source", TransferConfig(), qr, rand, source_policy=lqr_policy(cp, 1.0))
    # a mapping with neither an action map nor a gain (as uma's)
    mp = _affine_mapping(np.random.default_rng(3), 4, 6, offsets=False)
    with pytest.raises(ValueError, match="neither an action map nor a reflection gain"):
        start_policy("mapped", TransferConfig(), qr, rand, source_policy=lqr_policy(cp, 1.0), mapping=mp)


def test_linear_gain_refuses_other_features():
    pol = LinearGaussianPolicy(np.zeros((3, 1)), 1.0)
    with pytest.raises(ValueError, match="cannot read a linear gain"):
        linear_gain(pol, 4)
