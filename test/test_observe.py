"""The `observe` task option: the same robot in another sensor convention (core only, no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr, lqr_policy
from maxdt_ros.core.pg import evaluate
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.systems.observe import DEG, ObservationError

CP_SPEC = {"state": [["theta", "-deg"], ["x", 100], ["theta_dot", "-deg"], ["x_dot", 100]], "action": [["force", -2.0]]}
CASES = [
    ("cart_pole", {"cart_mass": 1.5, "pole_mass": 0.2}, CP_SPEC),
    ("quadrotor", {"arm_length": 0.3}, {"yaw_turn": 90}),
    ("quadrotor", {}, {"yaw_turn": -90, "turn_rotors": False, "state": [["yaw", 2.0], 1, 0, 3, 4, 5]}),
    ("three_link_cart_pole", {}, {"state": [7, 6, 5, 4, 3, 2, 1, [0, -0.5]]}),
]


def _pair(name, params, spec):
    return make_system(name, params=params), make_system(name, params=params, observe=spec)


@pytest.mark.parametrize("name, params, spec", CASES)
def test_trajectories_are_P_times_the_plain_ones(name, params, spec):
    """y_t = P s_t for every t, from y_0 = P s_0 and a_phys = P_a a_obs (saturation included)."""
    plain, obs = _pair(name, params, spec)
    P, Pa = obs.observation.P, obs.observation.P_a
    rng = np.random.default_rng(0)
    s = plain.sample_start(rng, 6)
    y = s @ P.T
    for _ in range(40):
        a_obs = 3.0 * obs.action_limit * rng.standard_normal((6, obs.action_dim))  # often saturated
        s = plain.step(s, a_obs @ Pa.T)
        y = obs.step(y, a_obs)
        np.testing.assert_allclose(y, s @ P.T, rtol=1e-9, atol=1e-9 * np.abs(P).max())
    # rewards are the same numbers in either coordinates
    a = rng.standard_normal((6, obs.action_dim))
    np.testing.assert_allclose(obs.reward(y, a), plain.reward(s, a @ Pa.T), rtol=1e-10, atol=1e-12)


def test_closed_form_cart_pole_convention():
    """P and P_a written out for the cart-pole spec, and the task in observed units."""
    plain, obs = _pair("cart_pole", {}, CP_SPEC)
    P = np.zeros((4, 4))
    P[0, 2], P[1, 0], P[2, 3], P[3, 1] = -DEG, 100.0, -DEG, 100.0
    np.testing.assert_array_equal(obs.observation.P, P)
    np.testing.assert_allclose(obs.observation.P_a, [[-0.5]])
    assert obs.state_names == ("theta", "x", "theta_dot", "x_dot")
    assert type(obs).state_names == ("x", "x_dot", "theta", "theta_dot")  # the class keeps the model's
    assert obs.angle_indices == (0,) and obs.angle_periods == pytest.approx((360.0,))
    assert plain.angle_periods == pytest.approx((2 * math.pi,))
    np.testing.assert_allclose(obs.start_spread, [0.1 * DEG, 20.0, 0.1 * DEG, 10.0])
    np.testing.assert_allclose(obs.action_limit, [60.0])
    np.testing.assert_allclose(np.diag(obs.Q), [10.0 / DEG**2, 1.0 / 1e4, 0.1 / DEG**2, 0.1 / 1e4])
    np.testing.assert_allclose(obs.R, [[0.01 / 4]])
    assert obs.describe()["observe"]["state"][0] == ["theta", -DEG]
    assert "observe" not in plain.describe()


def test_quadrotor_yaw_turn_is_the_documented_signed_permutation():
    obs = make_system("quadrotor", observe={"yaw_turn": 90})
    d = obs.observation.describe(type(obs))
    assert d["state"] == [["pitch", 1.0], ["roll", -1.0], ["yaw", 1.0], ["pitch_rate", 1.0], ["roll_rate", -1.0],
                          ["yaw_rate", 1.0]]
    assert d["action"] == [["force4", 1.0], ["force1", 1.0], ["force2", 1.0], ["force3", 1.0]]
    # four quarter turns are no turn; 180 degrees flips roll and pitch and swaps opposite rotors
    half = make_system("quadrotor", observe={"yaw_turn": 180}).observation.describe(type(obs))
    assert half["state"][:2] == [["roll", -1.0], ["pitch", -1.0]]
    assert half["action"] == [["force3", 1.0], ["force4", 1.0], ["force1", 1.0], ["force2", 1.0]]
    full = make_system("quadrotor", observe={"yaw_turn": 360}).observation
    np.testing.assert_array_equal(full.P, np.eye(6))
    np.testing.assert_array_equal(full.P_a, np.eye(4))
    # a positive roll torque in the turned frame (turned rotor 4 up, turned rotor 2 down) is the model's
    # rotors 3 up and 1 down: a positive model pitch torque U3 = F3 - F1
    plain = make_system("quadrotor")
    a_obs = np.array([[0.0, -0.1, 0.0, 0.1]])
    d_model = plain.derivatives(np.zeros((1, 6)), a_obs @ obs.observation.P_a.T)[0]
    assert d_model[4] > 0 and abs(d_model[3]) < 1e-12  # model pitch accelerates
    y_next = obs.step(np.zeros((1, 6)), a_obs)[0]
    # the observed roll rate goes up (pitch only by the rotors' small gyroscopic coupling)
    assert y_next[3] > 0 and abs(y_next[4]) < 1e-4 * y_next[3]


@pytest.mark.parametrize("name, params, spec", CASES[:2])
def test_lqr_of_the_remapped_task_is_the_plain_lqr_transformed(name, params, spec):
    """K_obs = P_a⁻¹ K P⁻¹, Riccati P_obs = P⁻ᵀ P_ric P⁻¹; J* is the same number."""
    plain, obs = _pair(name, params, spec)
    P, Pa = obs.observation.P, obs.observation.P_a
    a, b = lqr(plain), lqr(obs)
    np.testing.assert_allclose(b.K, np.linalg.inv(Pa) @ a.K @ np.linalg.inv(P), rtol=1e-5, atol=1e-8 * np.abs(b.K).max())
    np.testing.assert_allclose(b.P, np.linalg.inv(P).T @ a.P @ np.linalg.inv(P), rtol=1e-5,
                               atol=1e-8 * np.abs(b.P).max())
    s0 = plain.sample_start(np.random.default_rng(1), 20)
    j_plain = evaluate(InProcessEnv(plain), lqr_policy(plain, 0.1), s0)
    j_obs = evaluate(InProcessEnv(obs), lqr_policy(obs, 0.1), s0 @ P.T)
    assert j_obs == pytest.approx(j_plain, rel=1e-6)


def test_observed_names_can_be_given():
    obs = make_system("cart_pole", observe={"state": ["theta", "x", "theta_dot", "x_dot"],
                                            "names": ["pole", "cart", "pole_rate", "cart_rate"]})
    assert obs.state_names == ("pole", "cart", "pole_rate", "cart_rate")


@pytest.mark.parametrize("spec, needle", [
    ({"state": ["x", "x", "theta", "theta_dot"]}, "not a permutation: state 'x' appears at entries 0 and 1"),
    ({"state": [["x", 0], "x_dot", "theta", "theta_dot"]}, "state[0]: scale must be finite and non-zero, got 0"),
    ({"state": [["x", float("nan")], "x_dot", "theta", "theta_dot"]}, "scale must be finite and non-zero, got nan"),
    ({"state": [["x", "cm"], "x_dot", "theta", "theta_dot"]}, "state[0]: scale 'cm' is not a number"),
    ({"state": ["x", "x_dot", "theta"]}, "state: expected 4 entries"),
    ({"state": ["x", "x_dot", "theta", "phi"]}, "state[3]: unknown state 'phi'"),
    ({"state": ["x", "x_dot", "theta", 7]}, "state[3]: state index 7 out of range 0..3"),
    ({"action": [["torque", 1.0]]}, "action[0]: unknown action 'torque'"),
    ({"stat": ["x", "x_dot", "theta", "theta_dot"]}, "unknown key 'stat'"),
    ({"yaw_turn": 90}, "yaw_turn: cart_pole has no body axes to turn"),
    ({"names": ["a", "a", "b", "c"]}, "names: must be distinct"),
    ("theta first", "expected a mapping"),
])
def test_bad_cart_pole_specs_name_the_value(spec, needle):
    with pytest.raises(ObservationError) as exc:
        make_system("cart_pole", observe=spec)
    assert needle in str(exc.value)
    assert str(exc.value).startswith("cart_pole: observe:")


@pytest.mark.parametrize("spec, needle", [
    ({"yaw_turn": 45}, "yaw_turn: expected a multiple of 90 degrees, got 45"),
    ({"yaw_turn": "90"}, "yaw_turn: expected a multiple of 90 degrees, got '90'"),
    ({"turn_rotors": False}, "turn_rotors without yaw_turn"),
    ({"yaw_turn": 90, "turn_rotors": "no"}, "turn_rotors: expected true or false, got 'no'"),
    ({"action": ["force1", "force2", "force3", "force3"]}, "not a permutation: action 'force3'"),
])
def test_bad_quadrotor_specs_name_the_value(spec, needle):
    with pytest.raises(ObservationError, match=None) as exc:
        make_system("quadrotor", observe=spec)
    assert needle in str(exc.value)


def test_remapped_scenarios_load_and_their_oracle_is_the_convention():
    """The scenarios' oracle χ is the convention's P (the targets differ physically, not in coordinates)."""
    from maxdt_ros.experiments.suite import SCENARIOS, load_scenario, oracle_mapping

    for name in ("cp_to_cp_remapped", "qr_to_qr_remapped"):
        assert name in SCENARIOS
        sc = load_scenario(name)
        assert sc.kind == "same_domain" and sc.target.observe
        ssys, tsys = sc.source.build(), sc.target.build()
        np.testing.assert_allclose(oracle_mapping(sc, ssys, tsys).chi_s, tsys.observation.P, rtol=1e-15)


def test_split_env_refuses_workers_of_another_convention():
    from maxdt_ros.core.env import SplitEnv

    obs = make_system("cart_pole", observe=CP_SPEC)
    SplitEnv([InProcessEnv(obs), InProcessEnv(make_system("cart_pole", observe=CP_SPEC))])
    with pytest.raises(ValueError, match="SplitEnv: environment 1"):
        SplitEnv([InProcessEnv(obs), InProcessEnv(make_system("cart_pole", observe={"state": CP_SPEC["state"]}))])


def test_dynamics_aligner_is_equivariant_under_a_convention():
    """The same target traces seen through the convention give χ_S = P χ_S(plain): the aligner finds
    the convention wherever it found the identity."""
    import dataclasses

    from maxdt_ros.core.align import Traces
    from maxdt_ros.core.policy import LinearGaussianPolicy
    from maxdt_ros.core.transfer import TransferConfig, learn_mapping, sample_traces

    ssys = make_system("cart_pole")
    plain, obs = _pair("cart_pole", {"cart_mass": 1.5, "pole_mass": 0.2}, CP_SPEC)
    rng = np.random.default_rng(3)
    src = sample_traces(InProcessEnv(ssys), lqr_policy(ssys, 3.0), 12, rng, 60)
    tgt = sample_traces(InProcessEnv(plain), LinearGaussianPolicy.random(4, 1, 3.0, rng), 8, rng, 25)
    cfg = dataclasses.replace(TransferConfig(), aligner={"name": "dynamics"}, center=False)
    m_plain = learn_mapping(src, tgt, cfg, ssys, plain)
    seen = Traces(obs.observation.state_from_physical(tgt.states), obs.observation.action_from_physical(tgt.actions))
    m_obs = learn_mapping(src, seen, cfg, ssys, obs)
    want = obs.observation.P @ m_plain.chi_s
    np.testing.assert_allclose(m_obs.chi_s, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())


HANG = {"state": ["x", "x_dot", ["theta", -1, "pi"], ["theta_dot", -1]]}  # a hinge that reads 0 hanging, other sign


def test_an_offset_is_part_of_the_convention():
    """y = P s + o: the hanging-zero, sign-flipped hinge (θ_obs = π − θ): its goal is π, its trajectories are
    P s + o at every step, its LQR is the plain one (K_obs = K P⁻¹ about the observed goal), J* the same."""
    plain, obs = _pair("cart_pole", {}, HANG)
    o = obs.observation
    np.testing.assert_allclose(o.offset, [0, 0, math.pi, 0])
    np.testing.assert_allclose(obs.goal, [0, 0, math.pi, 0])
    assert o.describe(type(obs))["state"][2] == ["theta", -1.0, math.pi]
    rng = np.random.default_rng(1000)
    s = plain.sample_start(rng, 5)
    y = s @ o.P.T + o.offset
    np.testing.assert_allclose(o.state_to_physical(y), s, atol=1e-12)
    for _ in range(30):
        a = rng.standard_normal((5, 1)) * 5.0
        s, y = plain.step(s, a), obs.step(y, a)
        np.testing.assert_allclose(y, s @ o.P.T + o.offset, atol=1e-9)
    a, b = lqr(plain), lqr(obs)
    np.testing.assert_allclose(b.K, a.K @ np.linalg.inv(o.P), rtol=1e-5, atol=1e-8 * np.abs(b.K).max())
    s0 = plain.sample_start(np.random.default_rng(1), 20)
    j_plain = evaluate(InProcessEnv(plain), lqr_policy(plain, 0.1), s0)
    j_obs = evaluate(InProcessEnv(obs), lqr_policy(obs, 0.1), s0 @ o.P.T + o.offset)
    assert j_obs == pytest.approx(j_plain, rel=1e-6)


@pytest.mark.parametrize("spec, needle", [
    ({"state": ["x", "x_dot", ["theta", -1, "pie"], "theta_dot"]}, "state[2]: offset: expected a number (or pi"),
    ({"state": ["x", "x_dot", ["theta", -1, float("inf")], "theta_dot"]}, "state[2]: offset: expected a finite"),
    ({"action": [["force", 1, 2]]}, "action[0]: expected [name, scale], got"),
    ({"state": ["x", "x_dot", ["theta", -1, 1, 2], "theta_dot"]}, "expected [name, scale] or [name, scale, offset]"),
])
def test_bad_offsets_are_named(spec, needle):
    with pytest.raises(ObservationError) as exc:
        make_system("cart_pole", observe=spec)
    assert needle in str(exc.value)
