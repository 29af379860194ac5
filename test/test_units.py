"""The hand-over does not depend on the units a robot reports in (issue 24, item 4): the pseudo-inverses
are taken in the tasks' own scales, and the alignment traces are excited in the task's own action units."""

from __future__ import annotations

import numpy as np
import pytest

from maxdt_ros.core.align._linear import PINV_RCOND, fix_scale, mapping_from_chi, scaled_pinv
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import TransferConfig, trace_policy, trace_sigma

DEV_SEED = 1000  # a dev seed (never the reported 100-109)

#: pure changes of units, ratios up to 1e4 between coordinates (no sign, no order: the random streams then
#: draw the same starts and noise, and the hand-over must be the plain one in the other units, to rounding)
UNITS = {
    "cp_to_cp": {"state": [["x", 1e4], ["x_dot", 1e4], "theta", "theta_dot"], "action": [["force", 0.1]]},
    "sm_to_sm": {"state": [["x", 1e-2], ["x_dot", 100]], "action": [["force", 100]]},
    "qr_to_qr": {"state": [["roll", 100], ["pitch", 1e-2], "yaw", ["roll_rate", 100], ["pitch_rate", 1e-2], "yaw_rate"],
                 "action": [["force1", 100], "force2", ["force3", 100], "force4"]},
    "3cp_to_3cp": {"state": [["x", 1e4], ["x_dot", 1e4], "theta1", "theta1_dot", "theta2", "theta2_dot",
                             ["theta3", "deg"], ["theta3_dot", "deg"]], "action": [["force", 1e-3]]},
}
#: conventions of order, sign and units (ratios up to 1e4) on the systems whose default succeeds in the
#: model's own convention on the quick config and the dev seed
CONVENTIONS = [
    ("cp_to_cp", {"state": [["x", 1000], ["x_dot", 1000], "theta", "theta_dot"]}),  # the cart in mm
    ("cp_to_cp", {"state": ["theta_dot", ["theta", -1], ["x_dot", 1e4], ["x", 1e4]]}),
    ("cp_to_cp", {"state": [["x", 1e-2], ["x_dot", 1e-2], ["theta", 100], ["theta_dot", 100]],
                  "action": [["force", -1e-3]]}),
    ("cp_to_cp", {"state": [["x", 1000, 500.0], ["x_dot", 1000], ["theta", -1, "pi"], ["theta_dot", -1]]}),  # offsets
    ("sm_to_sm", {"state": [["x_dot", -1e4], ["x", 1]], "action": [["force", -0.01]]}),
    ("qr_to_qr", {"state": [["roll", 1e4], "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate"]}),
    ("qr_to_qr", {"yaw_turn": 90, "state": [["roll", "deg"], ["pitch", "-deg"], "yaw", ["roll_rate", "deg"],
                                            ["pitch_rate", "-deg"], ["yaw_rate", 1e-2]]}),
]


def _signed_scaled_permutation(rng, n, ratio=1e4):
    P = np.zeros((n, n))
    P[np.arange(n), rng.permutation(n)] = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(0, np.log10(ratio), n)
    return P


def test_scaled_pinv_closed_form_and_equivariance():
    rng = np.random.default_rng(DEV_SEED)
    M = rng.standard_normal((4, 3))
    np.testing.assert_allclose(scaled_pinv(M), np.linalg.pinv(M), rtol=1e-12)
    # full column rank: the exact inverse does not depend on the scales; M⁺ M = I
    np.testing.assert_allclose(scaled_pinv(M, [1, 1e3, 1e-3, 5], [2, 3, 1e4]) @ M, np.eye(3), atol=1e-9)
    # a change of units, order and sign on either side: M → P_r M P_c⁻¹ gives M⁺ → P_c M⁺ P_r⁻¹ (cut included)
    M = np.diag([1.0, 0.05, 0.002]) @ rng.standard_normal((3, 3))
    r, c = np.array([1.0, 2.0, 0.5]), np.array([0.3, 1.0, 4.0])
    Pr, Pc = _signed_scaled_permutation(rng, 3), _signed_scaled_permutation(rng, 3)
    want = Pc @ scaled_pinv(M, r, c, PINV_RCOND) @ np.linalg.inv(Pr)
    got = scaled_pinv(Pr @ M @ np.linalg.inv(Pc), np.abs(Pr) @ r, np.abs(Pc) @ c, PINV_RCOND)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    with pytest.raises(ValueError, match="positive scales"):
        scaled_pinv(M, [1.0, 0.0, 1.0])


def test_the_mm_cart_keeps_its_inverse():
    """χ_S = P (the identity correspondence seen with the cart in mm): the raw cut at 1e-2 lost the pole
    (χ_S's gain 1 on the angles is under 1e-2 of its 1000 on the cart, so χ⁺'s angle columns were 0);
    in the tasks' scales χ⁺ is the exact inverse."""
    plain = make_system("cart_pole")
    mm = make_system("cart_pole", observe={"state": [["x", 1000], ["x_dot", 1000], "theta", "theta_dot"]})
    chi = mm.observation.P
    raw = np.linalg.pinv(chi, rcond=PINV_RCOND)
    assert raw[2, 2] == 0.0 and raw[3, 3] == 0.0  # what it was: the pole cut away
    m = mapping_from_chi(chi, {}, source_scale=plain.start_spread, target_scale=mm.start_spread)
    np.testing.assert_allclose(m.chi_s_pinv, np.linalg.inv(chi), rtol=1e-12)
    # fix_scale sees the same inverse: χ⁺ maps the target start spread exactly onto the source's
    _, factor = fix_scale(chi, plain.start_spread, mm.start_spread)
    assert factor == pytest.approx(1.0, rel=1e-12)


def test_trace_excitation_is_in_the_task_units():
    """σ = 3 N on a robot that takes its force in daN and in mN: 0.3 daN, 3000 mN; the model: 3."""
    for scale in (0.1, -1e3, 1.0):
        sys_ = make_system("cart_pole", observe={"action": [["force", scale]]})
        np.testing.assert_allclose(trace_sigma(sys_, 3.0), [3.0 * abs(scale)], rtol=1e-15)
        rand = LinearGaussianPolicy.zeros(4, 1, 3.0)
        for kind in ("zero", "random"):
            pol = trace_policy(TransferConfig(sigma=3.0, trace_policy=kind), sys_, rand)
            np.testing.assert_allclose(pol.sigma, [3.0 * abs(scale)], rtol=1e-15)
    plain = make_system("cart_pole")
    assert trace_sigma(plain, 3.0).tolist() == [3.0]


def _row(name, observe, row):
    from maxdt_ros.experiments.suite import load_scenario, run_seed, source_policy

    sc = load_scenario(name, quick=True, overrides={"target": {"observe": observe}} if observe else None)
    pi, _ = source_policy(sc, log=lambda *a: None)
    res = run_seed(sc, DEV_SEED, pi, [row])
    rec = res["rows"][row] if "rows" in res else res[row]
    return np.asarray(rec["theta0"]), rec["success"][0], sc.target.build()


@pytest.mark.parametrize("name", sorted(UNITS))
def test_mapped_policy_is_the_same_in_any_units(name):
    """The zero-shot hand-over (mapped_dynamics, quick, dev seed) under a change of units with ratios up to
    1e4 is the plain one expressed in those units: K_obs = P_a⁻¹ K P⁻¹, b_obs = P_a⁻¹ b, and the same success."""
    th_p, succ_p, _ = _row(name, None, "mapped_dynamics")
    th_o, succ_o, tsys = _row(name, UNITS[name], "mapped_dynamics")
    P, Pa = tsys.observation.P, tsys.observation.P_a
    m = P.shape[0]
    K_want = np.linalg.inv(Pa) @ th_p[:m].T @ np.linalg.inv(P)
    np.testing.assert_allclose(th_o[:m].T, K_want, rtol=1e-6, atol=1e-8 * np.abs(K_want).max())
    np.testing.assert_allclose(th_o[m], np.linalg.inv(Pa) @ th_p[m], atol=1e-8 * max(np.abs(th_p[m]).max(), 1.0))
    assert succ_o == succ_p


@pytest.mark.parametrize("name, observe", CONVENTIONS)
def test_default_succeeds_in_any_convention(name, observe):
    """The default row's first policy (quick, dev seed) succeeds in every convention where it does in the
    model's own (before: the mm cart-pole 0.0, the 1e4 roll quadrotor 0.0)."""
    _, succ_plain, _ = _row(name, None, "transfer")
    assert succ_plain >= 0.9  # the premise: it does in the model's own convention
    _, succ, _ = _row(name, observe, "transfer")
    assert succ >= 0.9, f"{name} observed as {observe}: success {succ}"


def test_the_improvement_explores_in_the_task_units():
    """PG from θ = 0 (the zero row, quick, dev seed) on the mass-spring-damper observed with its force in units of
    1/100 N learns as in newtons: its exploration noise σ is in the task's own action units. Before, σ = 1 in the
    observed units was 0.01 N and the row stayed at 0.18 where the plain one reaches 0.046 (log ratio 0.59)."""
    from maxdt_ros.experiments.suite import load_scenario, run_seed, source_policy

    finals = {}
    for key, observe in (("plain", None), ("units", UNITS["sm_to_sm"])):
        sc = load_scenario("sm_to_sm", quick=True, overrides={"target": {"observe": observe}} if observe else None)
        pi, _ = source_policy(sc, log=lambda *a: None)
        rec = run_seed(sc, DEV_SEED, pi, ["zero"])["rows"]["zero"]
        finals[key] = (rec["curve"][0], rec["curve"][-1])
    assert finals["units"][0] == pytest.approx(finals["plain"][0], rel=1e-9)  # the same θ = 0 start
    assert finals["plain"][-1] > 2 * finals["plain"][0]  # it learns (returns are negative costs)
    assert abs(np.log10(finals["units"][-1] / finals["plain"][-1])) < 0.01, finals
