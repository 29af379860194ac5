"""The aligners of maxdt_ros.core.align on cases with a known answer.

A linear change of coordinates, a permutation and scaling of coordinates, and the same system with
other parameters; every aligner returns a valid InterStateMapping stamped with its name.
"""

import json

import numpy as np
import pytest

from maxdt_ros.core.align import AlignContext, Traces, align, aligner_names
from maxdt_ros.core.align._linear import fit_dynamics, frob_distance, mapping_from_chi
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import linearize, lqr_policy
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, sample_traces

SEED = 1000


def _random_traces(system, n, seed, horizon=40, scale=0.5, sigma=1.0):
    rng = np.random.default_rng(seed)
    pol = LinearGaussianPolicy.random(system.state_dim, system.action_dim, sigma, rng, scale)
    ro = sample_traces(InProcessEnv(system), pol, n, rng, horizon)
    return Traces(ro.states, ro.actions)


def _transformed(tr: Traces, T: np.ndarray) -> Traces:
    """The same motion in the coordinates y = T x."""
    return Traces(tr.states @ T.T, tr.actions)


def test_registry_has_every_aligner():
    assert {"uma", "dynamics", "gw", "anchored"} <= set(aligner_names())


def test_mapping_from_chi_is_consistent():
    chi = np.array([[1.0, 2.0], [0.0, 1.0], [3.0, -1.0]])
    m = mapping_from_chi(chi, {"x": 1})
    assert np.allclose(np.linalg.pinv(m.alpha_t.T) @ m.alpha_s.T, chi)
    assert np.allclose(m.chi_s_pinv, np.linalg.pinv(chi))
    x = np.array([[0.3, -0.2]])
    assert np.allclose(m.embed_source(x), m.embed_target(m.to_target(x)))


def test_frob_distance_is_scale_free():
    R = np.eye(3)
    assert frob_distance(-2.5 * R, R) == pytest.approx(0.0, abs=1e-12)
    assert frob_distance(np.ones((3, 3)) - np.eye(3), R) == pytest.approx(1.0)


def test_fit_dynamics_is_exact_on_a_linear_system():
    sm = make_system("mass_spring_damper")
    tr = _random_traces(sm, 8, SEED)
    model = fit_dynamics(tr, sm)
    A, B = linearize(sm)
    # (s' - s)/dt of the RK4 map is exactly linear in (s, a): the fit is that map
    assert np.allclose(model.F, (A - np.eye(2)) / sm.dt, atol=1e-8)
    assert np.allclose(model.G, B / sm.dt, atol=1e-8)


def test_dynamics_recovers_a_linear_change_of_coordinates():
    sm = make_system("mass_spring_damper")
    T = np.array([[2.0, 0.5], [-1.0, 1.5]])
    src = _random_traces(sm, 10, SEED)
    tgt = _transformed(_random_traces(sm, 6, SEED + 1), T)  # other traces, same dynamics in y = T x
    m = align("dynamics", src, tgt, {"region": None, "select": "residual"})
    assert m.metadata["aligner"] == "dynamics" and m.metadata["mode"] == "intertwine"
    assert frob_distance(m.chi_s, T) < 1e-6
    # the default selection leans towards an isometry only within μ of the residual: T is not one,
    # and with a unique intertwiner the pull is of the order of μ (1e-4)
    iso = align("dynamics", src, tgt, {"region": None})
    assert iso.metadata["select"] == "isometry"
    assert frob_distance(iso.chi_s, T) < 1e-3
    assert np.allclose(m.chi_s_pinv, np.linalg.pinv(m.chi_s))
    # the learned action map of an exact intertwiner: a_T = C a_S with C ∝ 1 (same actuator)
    assert np.asarray(m.metadata["action_map"]).shape == (1, 1)


def test_dynamics_recovers_a_permutation_and_scaling():
    cp = make_system("cart_pole")
    perm = [2, 0, 3, 1]
    T = np.zeros((4, 4))
    for j, i in enumerate(perm):
        T[j, i] = [3.0, 0.5, -2.0, 1.0][j]
    src = _random_traces(cp, 20, SEED, horizon=25, scale=0.3, sigma=3.0)
    tgt = _transformed(_random_traces(cp, 10, SEED + 1, horizon=25, scale=0.3, sigma=3.0), T)
    m = align("dynamics", src, tgt, {})
    assert frob_distance(m.chi_s, T) < 0.1
    # every source coordinate lands on its target coordinate: the largest entry of each row
    assert [int(np.argmax(np.abs(r))) for r in m.chi_s] == perm


def test_dynamics_same_system_other_parameters_is_near_identity():
    s_sys = make_system("cart_pole")
    t_sys = make_system("cart_pole", params={"cart_mass": 1.5, "pole_mass": 0.2, "pole_half_length": 0.7})
    pi = lqr_policy(s_sys, 3.0)
    rng = np.random.default_rng(SEED)
    src = sample_traces(InProcessEnv(s_sys), pi, 20, rng)
    tgt = _random_traces(t_sys, 10, SEED + 1, horizon=25, scale=1.0, sigma=3.0)
    cfg = TransferConfig(aligner={"name": "dynamics"})
    m = learn_mapping(src, tgt, cfg, s_sys, t_sys, pi)
    assert m.metadata["mode"] == "intertwine"
    assert frob_distance(m.chi_s, np.eye(4)) < 0.3  # measured 0.17-0.18 (seeds 1000-1004)
    assert np.all(np.diag(m.chi_s) > 0)
    # scale: χ⁺ maps the target start box into the source's (largest spread ratio exactly 1)
    cov = (m.chi_s_pinv * (t_sys.start_spread / np.sqrt(3)) ** 2) @ m.chi_s_pinv.T
    assert np.max(np.sqrt(np.diag(cov)) / (s_sys.start_spread / np.sqrt(3))) == pytest.approx(1.0)


def test_dynamics_picks_a_well_conditioned_intertwiner_among_many():
    """The quadrotor's decoupled axes admit many intertwiners; the default picks a near-isometry.

    The smallest eigenvector alone is an arbitrary mixture (near-singular: χ⁺ would blow up the
    target's starts); ``select="isometry"`` keeps the residual near-null and χ well conditioned.
    """
    from maxdt_ros.core.align._linear import vec
    from maxdt_ros.core.align.dynamics import dynamics_objective

    s_sys, t_sys, pi, src, tgt = _qr_pair()
    ctx = AlignContext(source_system=s_sys, target_system=t_sys, source_policy=pi)
    obj = dynamics_objective(src, tgt, {}, ctx)
    lam_max = np.linalg.eigvalsh(obj["H"])[-1]
    conds, resid = {}, {}
    for sel in ("residual", "isometry"):
        m = align("dynamics", src, tgt, {"select": sel}, ctx)
        sv = np.linalg.svd(m.chi_s * s_sys.start_spread[None, :] / t_sys.start_spread[:, None], compute_uv=False)
        conds[sel] = sv[-1] / sv[0]
        w = vec(m.chi_s * obj["ds"][None, :] / obj["dt"][:, None])  # back to the whitened χ̃ of H
        resid[sel] = float(w @ obj["H"] @ w / (w @ w) / lam_max)
    assert conds["residual"] < 0.05  # measured 2e-4 (seed 1000): a near-singular mixture
    assert conds["isometry"] > 0.45  # measured 0.53 (0.53-0.82 on seeds 1000-1003; range G_T cut at G_RCOND)
    assert resid["isometry"] < 1e-4  # measured 1.5e-6 (residual: 2e-10): still a near-null intertwiner


def test_dynamics_needs_actions():
    sm = make_system("mass_spring_damper")
    tr = _random_traces(sm, 4, SEED)
    with pytest.raises(ValueError, match="actions"):
        align("dynamics", Traces(tr.states), tr, {})
    with pytest.raises(ValueError, match="unknown parameters"):
        align("dynamics", tr, tr, {"nonsense": 1})


def _sm_to_cp():
    sm, cp = make_system("mass_spring_damper"), make_system("cart_pole")
    pi = lqr_policy(sm, 2.0)
    src = sample_traces(InProcessEnv(sm), pi, 20, np.random.default_rng(SEED))
    tgt = _random_traces(cp, 10, SEED + 1, horizon=25, scale=1.0, sigma=3.0)
    return sm, cp, pi, Traces(src.states, src.actions), tgt


def test_dynamics_cross_domain_reflections_are_feasible_in_the_target():
    sm, cp, pi, src, tgt = _sm_to_cp()
    ctx = AlignContext(sm, cp, pi)
    m = align("dynamics", src, tgt, {}, ctx)
    assert m.metadata["mode"] == "feasible" and m.metadata["select"] == "lqr_ratio"
    # the true linearised models: χ F_S^cl − F_T χ must lie in range G_T (what an action can produce)
    A_s, B_s = linearize(sm)
    A_t, B_t = linearize(cp)
    Fcl = (A_s - np.eye(2)) / sm.dt + (B_s / sm.dt) @ pi.theta[:2].T
    Ft, Gt = (A_t - np.eye(4)) / cp.dt, B_t / cp.dt
    R = m.chi_s @ Fcl - Ft @ m.chi_s
    out = np.eye(4) - Gt @ np.linalg.pinv(Gt)
    assert np.linalg.norm(out @ R) < 0.05 * np.linalg.norm(Ft @ m.chi_s)
    # the selected reflection costs little more than the target's optimum from its start (ratio >= 1)
    assert 1.0 <= m.metadata["eigenvalues"][0] < 2.0
    # the pole angle carries the mass position (the row is not zero)
    assert np.linalg.norm(m.chi_s[2]) > 0.1 * np.linalg.norm(m.chi_s)


def test_dynamics_closed_loop_from_policy_agrees_with_traces():
    sm, cp, pi, src, tgt = _sm_to_cp()
    ctx = AlignContext(sm, cp, pi)
    a = align("dynamics", src, tgt, {"closed_loop": "traces"}, ctx)
    b = align("dynamics", src, tgt, {"closed_loop": "policy"}, ctx)
    assert frob_distance(a.chi_s, b.chi_s) < 0.2


def test_gw_recovers_a_permutation_of_one_point_cloud():
    rng = np.random.default_rng(SEED)
    X = rng.standard_normal((60, 3)) * np.array([3.0, 1.0, 0.3])  # anisotropic: no symmetry to confuse GW
    P = np.eye(3)[[1, 2, 0]]
    order = rng.permutation(60)
    src = Traces(X[:, None, :])
    tgt = Traces((X @ P.T)[order][:, None, :])
    m = align("gw", src, tgt, {"standardize": False, "n_points": 100})
    assert frob_distance(m.chi_s, P) < 1e-6
    assert m.metadata["aligner"] == "gw"


def test_gw_is_deterministic():
    sm = make_system("mass_spring_damper")
    a, b = _random_traces(sm, 6, SEED), _random_traces(sm, 6, SEED + 1)
    assert align("gw", a, b, {"n_points": 50}) == align("gw", a, b, {"n_points": 50})


def test_anchored_coordinate_pairs_without_prior_are_the_hand_mapping():
    sm, cp = make_system("mass_spring_damper"), make_system("cart_pole")
    src, tgt = _random_traces(sm, 2, SEED), _random_traces(cp, 2, SEED)
    ctx = AlignContext(sm, cp)
    m = align("anchored", src, tgt, {"prior": "none", "pairs": [["x", "theta", "spread"], [1, 3, 0.2]]}, ctx)
    expect = np.zeros((4, 2))
    expect[2, 0], expect[3, 1] = 0.1 / 1.0, 0.2
    assert np.allclose(m.chi_s, expect, atol=1e-9)
    assert m.metadata["pairs"] == [[0, 2, 0.1], [1, 3, 0.2]]
    json.dumps(m.metadata)  # YAML/JSON-safe


def test_anchored_state_pairs_give_the_exact_map():
    sm = make_system("mass_spring_damper")
    T = np.array([[2.0, 0.5], [-1.0, 1.5]])
    tr = _random_traces(sm, 2, SEED)
    pairs = [[[1.0, 0.0], T[:, 0].tolist()], [[0.0, 2.0], (2 * T[:, 1]).tolist()]]
    m = align("anchored", tr, _transformed(tr, T), {"prior": "none", "pairs": pairs})
    assert np.allclose(m.chi_s, T, atol=1e-6)


def test_anchored_one_pair_and_the_dynamics_prior_recover_the_whole_map():
    sm = make_system("mass_spring_damper")
    T = np.array([[2.0, 0.5], [-1.0, 1.5]])
    src = _random_traces(sm, 10, SEED)
    tgt = _transformed(_random_traces(sm, 6, SEED + 1), T)
    x = [1.0, -0.5]
    m = align("anchored", src, tgt, {"pairs": [[x, (T @ x).tolist()]], "dynamics": {"region": None}})
    assert np.allclose(m.chi_s, T, rtol=1e-4, atol=1e-4)  # scale too: the anchor fixes it
    assert m.metadata["anchor_residual"] < 1e-4


def test_anchored_rejects_bad_pairs():
    sm = make_system("mass_spring_damper")
    tr = _random_traces(sm, 2, SEED)
    ctx = AlignContext(sm, sm)
    for pairs, msg in (([], "non-empty"), ([["nope", 0]], "no state"), ([[0, 5, 1.0]], "index"),
                       ([[[1.0], [1.0, 2.0]]], "finite values")):
        with pytest.raises(ValueError, match=msg):
            align("anchored", tr, tr, {"pairs": pairs, "prior": "none"}, ctx)


@pytest.mark.parametrize("name", ["uma", "dynamics", "gw", "anchored"])
def test_every_aligner_through_learn_mapping(name):
    sm, cp, pi, src, tgt = _sm_to_cp()
    spec = {"name": name}
    if name == "anchored":
        spec["pairs"] = [["x", "theta", "spread"]]
    if name == "gw":
        spec["n_points"] = 60
    m = learn_mapping(src, tgt, TransferConfig(aligner=spec), sm, cp, pi)
    assert m.chi_s.shape == (4, 2) and m.chi_s_pinv.shape == (2, 4)
    assert m.metadata["aligner"] == name
    assert np.all(np.isfinite(m.to_source(cp.sample_start(np.random.default_rng(SEED), 5))))


def test_pinv_of_a_mapping_ignores_directions_it_barely_maps():
    """χ_S⁺ of a mapping with a tiny spurious entry is the clean mapping's, not a 500x gain."""
    from maxdt_ros.core.align._linear import mapping_from_chi

    clean = np.zeros((6, 4))
    clean[0, 2] = clean[1, 2] = clean[3, 3] = clean[4, 3] = 1.0
    noisy = clean.copy()
    noisy[2, 0] = 0.002  # a direction χ maps with 0.1 % of its gain
    m = mapping_from_chi(noisy, {})
    np.testing.assert_allclose(m.chi_s_pinv, np.linalg.pinv(clean), atol=1e-12)
    assert np.abs(np.linalg.pinv(noisy)).max() > 100  # what the plain pseudo-inverse would give


def _action_map_residual(m):
    """‖χ G_S − G_T C‖_F / ‖χ G_S‖_F of a returned mapping, with the aligner's own fitted models."""
    C = np.asarray(m.metadata["action_map"])
    Gs = np.asarray(m.metadata["source_model"]["G"])
    Gt = np.asarray(m.metadata["target_model"]["G"])
    cg = m.chi_s @ Gs
    assert C.shape == (Gt.shape[1], Gs.shape[1])
    return float(np.linalg.norm(cg - Gt @ C) / np.linalg.norm(cg))


def _cp_pair():
    s_sys = make_system("cart_pole")
    t_sys = make_system("cart_pole", params={"cart_mass": 1.5, "pole_mass": 0.2, "pole_half_length": 0.7})
    pi = lqr_policy(s_sys, 3.0)
    src = sample_traces(InProcessEnv(s_sys), pi, 20, np.random.default_rng(SEED))
    tgt = _random_traces(t_sys, 10, SEED + 1, horizon=25, scale=1.0, sigma=3.0)
    return s_sys, t_sys, pi, Traces(src.states, src.actions), tgt


def _qr_pair():
    s_sys = make_system("quadrotor")
    t_sys = make_system("quadrotor", params={"arm_length": 0.30, "mass": 0.65, "inertia_x": 0.00872,
                                             "inertia_y": 0.00872, "inertia_z": 0.0157})
    rng = np.random.default_rng(SEED)
    pi = lqr_policy(s_sys, 0.3)
    ro = sample_traces(InProcessEnv(s_sys), pi, 20, rng)
    src = Traces(ro.states, ro.actions)
    ro = sample_traces(InProcessEnv(t_sys), LinearGaussianPolicy.random(6, 4, 0.3, rng, 0.5), 10, rng, 25)
    return s_sys, t_sys, pi, src, Traces(ro.states, ro.actions)


@pytest.mark.parametrize("pair", [_cp_pair, _qr_pair], ids=["cart_pole", "quadrotor"])
@pytest.mark.parametrize("select", ["isometry", "residual"])
def test_dynamics_action_map_is_the_one_of_the_returned_chi(pair, select):
    """metadata["action_map"] is C with χ G_S = G_T C for the returned χ_S (after sign and scale), raw units.

    It used to be computed from the unit-norm whitened χ before the sign flip and the scale fix, with
    the action whitening undone the wrong way round (residual 0.19-2.31 on cp_to_cp dev seeds).
    """
    from maxdt_ros.core.align._linear import scaled_pinv, start_std
    from maxdt_ros.core.align.dynamics import G_RCOND

    s_sys, t_sys, pi, src, tgt = pair()
    m = align("dynamics", src, tgt, {"select": select}, AlignContext(s_sys, t_sys, pi))
    assert m.metadata["mode"] == "intertwine"
    assert _action_map_residual(m) < 0.01  # measured ≤ 3e-4 (seed 1000)
    C = np.asarray(m.metadata["action_map"])
    Gs = np.asarray(m.metadata["source_model"]["G"])
    Gt = np.asarray(m.metadata["target_model"]["G"])
    # G_T⁺ in the target's own scales (start spread, action limit): unit-free (test_units.py)
    Gp = scaled_pinv(Gt, start_std(tgt, t_sys), t_sys.action_limit, G_RCOND)
    np.testing.assert_allclose(C, Gp @ m.chi_s @ Gs, rtol=1e-10, atol=1e-12)
    for key in ("F", "G", "b"):  # the fitted target model in raw units
        assert np.asarray(m.metadata["target_model"][key]).shape == {"F": (t_sys.state_dim,) * 2,
                                                                     "G": (t_sys.state_dim, t_sys.action_dim),
                                                                     "b": (t_sys.state_dim,)}[key]
    assert m.metadata["action_map_residual"] == pytest.approx(_action_map_residual(m))


@pytest.mark.parametrize("pair", [_cp_pair, _qr_pair], ids=["cart_pole", "quadrotor"])
def test_dynamics_action_map_hands_the_policy_over(pair):
    """π*_S pushed through the returned mapping, a_T = C K_S χ⁺ s_T, stabilises the other task.

    On the quadrotor χ is one of the axis mixings the dynamics cannot tell apart (roll and pitch are
    symmetric); the action map makes any of them work: C mixes the rotors the same way.
    """
    from maxdt_ros.core.metrics import success
    from maxdt_ros.core.pg import rollout

    s_sys, t_sys, pi, src, tgt = pair()
    m = align("dynamics", src, tgt, {}, AlignContext(s_sys, t_sys, pi))
    C = np.asarray(m.metadata["action_map"])
    n = s_sys.state_dim
    K = C @ pi.theta[:n].T @ m.chi_s_pinv
    mapped = LinearGaussianPolicy(np.vstack([K.T, (C @ pi.theta[n])[None, :]]), 0.3)
    starts = t_sys.sample_start(np.random.default_rng(12345), 30)
    assert success(t_sys, rollout(InProcessEnv(t_sys), mapped, starts, None, None).states).mean() == 1.0


def test_dynamics_feasible_reports_the_reflection_gain():
    """Cross-domain: K_T = G_T⁺ (χ F_S^cl − F_T χ) χ⁺ makes the fitted target model follow y = χ x."""
    sm, cp, pi, src, tgt = _sm_to_cp()
    m = align("dynamics", src, tgt, {}, AlignContext(sm, cp, pi))
    assert m.metadata["mode"] == "feasible" and "action_map" not in m.metadata
    K = np.asarray(m.metadata["reflection_gain"])
    assert K.shape == (cp.action_dim, cp.state_dim)
    F, G = (np.asarray(m.metadata["target_model"][k]) for k in ("F", "G"))
    Fcl = np.asarray(m.metadata["source_model"]["F"]) + np.asarray(m.metadata["source_model"]["G"]) @ pi.theta[:2].T
    chi = m.chi_s
    # on the reflected subspace, (F_T + G_T K_T) χ ≈ χ F_S^cl (up to what no action produces)
    lhs, rhs = (F + G @ K) @ chi, chi @ Fcl
    assert np.linalg.norm(lhs - rhs) < 0.1 * np.linalg.norm(rhs)
    assert m.metadata["reflection_residual"] < 0.1
