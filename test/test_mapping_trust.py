"""Mappings that say when they cannot be trusted (issue 17, item 7), and map goal to goal.

Each aligner checks what it needs from the traces and names what is missing: an error where it
cannot produce a mapping, a sentence in ``metadata["warnings"]`` where it can. Every aligner's
mapping is affine with the systems' goals as offsets, so to_target(g_S) = g_T.
"""

import numpy as np
import pytest

from maxdt_ros.core.align import AlignContext, Traces, align
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import reflect, sample_traces

SEED = 1000
ALIGNERS = {"uma": {}, "gw": {"n_points": 80}, "dynamics": {}, "anchored": {"pairs": [["theta", "theta", 1.0]]}}


def _random_traces(system, n, seed, horizon=25, scale=1.0, sigma=3.0):
    rng = np.random.default_rng(seed)
    pol = LinearGaussianPolicy.random(system.state_dim, system.action_dim, sigma, rng, scale)
    ro = sample_traces(InProcessEnv(system), pol, n, rng, horizon)
    return Traces(ro.states, ro.actions)


def _cp_pair(source_goal=None, target_goal=None):
    s_sys = make_system("cart_pole", goal=source_goal)
    t_sys = make_system("cart_pole", params={"cart_mass": 1.5, "pole_mass": 0.2, "pole_half_length": 0.7},
                        goal=target_goal)
    pi = lqr_policy(s_sys, 3.0)
    ro = sample_traces(InProcessEnv(s_sys), pi, 20, np.random.default_rng(SEED))
    return s_sys, t_sys, pi, Traces(ro.states, ro.actions), _random_traces(t_sys, 10, SEED + 1)


# ----------------------------------------------------------------------------- actions


def test_zero_target_actions_are_an_error_naming_the_action():
    """The actuator never excited: dynamics used to return, silently, a χ with action map 0."""
    s_sys, t_sys, pi, src, tgt = _cp_pair()
    dead = Traces(tgt.states, np.zeros_like(tgt.actions))
    ctx = AlignContext(s_sys, t_sys, pi)
    with pytest.raises(ValueError, match=r"target action 'force' never excited \(std 0"):
        align("dynamics", src, dead, {}, ctx)
    # anchored's dynamics prior needs the same; without a prior it needs no actions
    with pytest.raises(ValueError, match="target action 'force' never excited"):
        align("anchored", src, dead, {"pairs": [["theta", "theta", 1.0]]}, ctx)
    m = align("anchored", src, dead, {"pairs": [["theta", "theta", 1.0]], "prior": "none"}, ctx)
    assert m.metadata["warnings"] == []


def test_a_rotor_held_at_its_limit_is_a_warning_naming_it():
    """One of four quadrotor rotors never moves: the mapping is still made, and says which rotor."""
    s_sys = make_system("quadrotor")
    t_sys = make_system("quadrotor", params={"arm_length": 0.30, "mass": 0.65})
    rng = np.random.default_rng(SEED)
    pi = lqr_policy(s_sys, 0.3)
    ro = sample_traces(InProcessEnv(s_sys), pi, 20, rng)
    src = Traces(ro.states, ro.actions)
    tgt = _random_traces(t_sys, 10, SEED + 1, scale=0.5, sigma=0.3)
    acts = tgt.actions.copy()
    acts[..., 0] = 5.0  # saturated at the action limit (0.5) throughout
    m = align("dynamics", src, Traces(tgt.states, acts), {}, AlignContext(s_sys, t_sys, pi))
    w = [x for x in m.metadata["warnings"] if "'force1'" in x]
    assert len(w) == 1 and "never excited" in w[0] and "saturated" in w[0], m.metadata["warnings"]


# ----------------------------------------------------------------------------- states


@pytest.mark.parametrize("name", sorted(ALIGNERS))
def test_a_constant_state_coordinate_is_named(name):
    s_sys, t_sys, pi, src, tgt = _cp_pair()
    states = tgt.states.copy()
    states[..., 1] = 0.0  # the target's x_dot never moves
    m = align(name, src, Traces(states, tgt.actions), dict(ALIGNERS[name]), AlignContext(s_sys, t_sys, pi))
    assert any(w.startswith("target state 'x_dot' never excited") for w in m.metadata["warnings"]), \
        m.metadata["warnings"]


@pytest.mark.parametrize("name", sorted(ALIGNERS))
def test_traces_where_nothing_moves_are_an_error(name):
    s_sys, t_sys, pi, src, tgt = _cp_pair()
    still = Traces(np.zeros_like(tgt.states), tgt.actions)
    with pytest.raises(ValueError, match="no target state coordinate moves"):
        align(name, src, still, dict(ALIGNERS[name]), AlignContext(s_sys, t_sys, pi))


def test_too_few_distinct_samples_are_an_error():
    s_sys, t_sys, pi, src, tgt = _cp_pair()
    few = Traces(tgt.states[:1, :4], tgt.actions[:1, :3])  # 3 (s, a) samples for 6 coefficients per state
    with pytest.raises(ValueError, match=r"only 3 distinct target \(s, a\) samples"):
        align("dynamics", src, few, {}, AlignContext(s_sys, t_sys, pi))


@pytest.mark.parametrize("name", sorted(ALIGNERS))
def test_good_traces_give_no_warning(name):
    s_sys, t_sys, pi, src, tgt = _cp_pair()
    m = align(name, src, tgt, dict(ALIGNERS[name]), AlignContext(s_sys, t_sys, pi))
    assert m.metadata["warnings"] == []


# ----------------------------------------------------------------------------- goals


@pytest.mark.parametrize("name", sorted(ALIGNERS))
def test_every_aligner_maps_goal_to_goal(name):
    gs, gt = np.array([0.5, 0.0, 0.0, 0.0]), np.array([-0.4, 0.0, 0.0, 0.0])
    s_sys, t_sys, pi, src, tgt = _cp_pair(gs, gt)
    m = align(name, src, tgt, dict(ALIGNERS[name]), AlignContext(s_sys, t_sys, pi))
    np.testing.assert_allclose(m.source_offset, gs)
    np.testing.assert_allclose(m.target_offset, gt)
    np.testing.assert_allclose(m.to_target(gs), gt, atol=1e-12)
    np.testing.assert_allclose(m.to_source(gt), gs, atol=1e-12)
    assert m.metadata["warnings"] == []


@pytest.mark.parametrize("name", sorted(ALIGNERS))
def test_zero_goals_give_zero_offsets(name):
    s_sys, t_sys, pi, src, tgt = _cp_pair()
    m = align(name, src, tgt, dict(ALIGNERS[name]), AlignContext(s_sys, t_sys, pi))
    assert not m.source_offset.any() and not m.target_offset.any()


def test_goal_offset_cart_pole_reflection_converges_to_the_target_goal():
    """A source whose goal is off the origin: the reflection of π*_S ends at the target's goal, not χ g_S."""
    gs, gt = np.array([0.5, 0.0, 0.0, 0.0]), np.array([-0.4, 0.0, 0.0, 0.0])
    s_sys, t_sys, pi, src, tgt = _cp_pair(gs, gt)
    m = align("dynamics", src, tgt, {}, AlignContext(s_sys, t_sys, pi))
    starts = t_sys.sample_start(np.random.default_rng(SEED + 2), 10)
    _, reflected = reflect(m, InProcessEnv(s_sys), pi, starts, 400)
    assert np.abs(reflected[:, -1] - gt).max() < 0.02
    # and the start states go to the source's start box around its goal
    src_starts = m.to_source(starts)
    assert np.all(np.abs(src_starts - gs) <= 1.5 * s_sys.start_spread)


def test_uma_centred_says_it_maps_mean_to_mean():
    gs, gt = np.array([0.5, 0.0, 0.0, 0.0]), np.array([-0.4, 0.0, 0.0, 0.0])
    s_sys, t_sys, pi, src, tgt = _cp_pair(gs, gt)
    m = align("uma", src, tgt, {"center": True}, AlignContext(s_sys, t_sys, pi))
    assert any("center=True" in w for w in m.metadata["warnings"])
    assert any("takes the source goal to" in w for w in m.metadata["warnings"])


# ----------------------------------------------------------------------------- the node


def test_alignment_node_logs_the_mappings_warnings(tmp_path):
    """The alignment node publishes a mapping and logs each of its warnings as a WARN line."""
    pytest.importorskip("rclpy")
    from ros_util import Graph, wait_for_log

    from maxdt_ros.core.align._linear import mapping_from_chi

    m = mapping_from_chi(np.array([[1.0, 0.0], [0.0, 1.0]]),
                         {"aligner": "dynamics", "warnings": ["target state 'x_dot' never excited (std 0 over 250 "
                                                              "states): the mapping cannot place it"]})
    m.save(tmp_path / "chi.npz")
    g = Graph(tmp_path / "logs")
    try:
        proc = g.start("alignment", namespace="/alw", parameters={
            "output_topic": "/alw/chi_s", "mapping_file": str(tmp_path / "chi.npz"), "exit_after": 0})
        text = wait_for_log(proc, "never excited", 60)
    finally:
        g.close()
    line = next(x for x in text.splitlines() if "never excited" in x)
    assert "WARN" in line and "target state 'x_dot'" in line and "chi_S #1 (dynamics)" in line


def test_target_traces_of_a_noiseless_linear_policy_make_an_ill_conditioned_fit():
    """a = K s + c exactly: the fit cannot tell G_T from F_T; dynamics says so, naming a regressor."""
    s_sys, t_sys, pi, src, _ = _cp_pair()
    ro = sample_traces(InProcessEnv(t_sys), lqr_policy(t_sys, 1.0), 10, np.random.default_rng(SEED + 3), 25,
                       stochastic=False)
    m = align("dynamics", src, Traces(ro.states, ro.actions), {}, AlignContext(s_sys, t_sys, pi))
    w = [x for x in m.metadata["warnings"] if "target dynamics fit ill-conditioned" in x]
    assert len(w) == 1 and "nearly a combination of the other regressors" in w[0], m.metadata["warnings"]
