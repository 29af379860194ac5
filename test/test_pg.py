"""Policy, policy gradient and LQR against closed forms and independent computations."""

import json

import numpy as np
import pytest

from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import linearize, lqr, lqr_policy
from maxdt_ros.core.pg import (
    PGConfig,
    PGResult,
    npg_direction,
    enac_gradient,
    episodic_scores,
    evaluate,
    policy_gradient,
    reinforce_gradient,
    rollout,
)
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.systems.base import System


class Linear2(System):
    """A small linear test system ṡ = F s + G a (no saturation in practice)."""

    name = "linear2"
    state_names = ("p", "v")
    action_names = ("u",)
    parameter_defaults = {}
    default_dt = 0.1
    default_horizon = 6
    default_Q = (1.0, 0.5)
    default_R = (0.2,)
    default_start_spread = (1.0, 0.6)
    default_action_limit = (1e9,)
    F = np.array([[0.0, 1.0], [-0.5, -0.1]])
    G = np.array([[0.0], [1.0]])

    def derivatives(self, s, a):
        return s @ self.F.T + a @ self.G.T


def rk4_matrices(F, G, h):
    """Exact discrete matrices of one RK4 step of a linear ODE with the input held."""
    n = F.shape[0]
    M = h * F
    poly = np.eye(n) + M / 2 + M @ M / 6 + M @ M @ M / 24
    return np.eye(n) + M @ poly, h * poly @ G


def expected_return(system, theta, sigma):
    """Closed-form E[R(τ)] for a linear system, linear-Gaussian policy over [s, 1], uniform starts.

    Propagates the second moment of z = [s; 1] through z' = (Ā + B̄θᵀ) z + B̄ σ ε.
    """
    A, B = rk4_matrices(system.F, system.G, system.dt)
    m = system.state_dim
    Abar = np.zeros((m + 1, m + 1))
    Abar[:m, :m] = A
    Abar[m, m] = 1.0
    Bbar = np.vstack([B, np.zeros((1, B.shape[1]))])
    Kz = theta.T  # a = Kz z
    S = np.zeros((m + 1, m + 1))
    S[:m, :m] = np.diag(system.start_spread**2 / 3.0) + np.outer(system.goal, system.goal)
    S[:m, m] = S[m, :m] = system.goal
    S[m, m] = 1.0
    Qz = np.zeros((m + 1, m + 1))
    Qz[:m, :m] = system.Q
    total = 0.0
    Cl = Abar + Bbar @ Kz
    noise = Bbar @ np.diag(sigma**2) @ Bbar.T
    for _ in range(system.horizon):
        Eaa = Kz @ S @ Kz.T + np.diag(sigma**2)
        total -= np.trace(Qz @ S) + np.trace(system.R @ Eaa)
        S = Cl @ S @ Cl.T + noise
    return total / system.horizon


def test_closed_form_expected_return_matches_monte_carlo():
    sysm = Linear2()
    theta = np.array([[-0.4], [-0.3], [0.1]])
    sigma = np.array([0.3])
    pol = LinearGaussianPolicy(theta, sigma)
    ro = rollout(InProcessEnv(sysm), pol, sysm.sample_start(np.random.default_rng(0), 100_000), rng=np.random.default_rng(1))
    R = ro.returns
    assert abs(R.mean() - expected_return(sysm, theta, sigma)) < 4 * R.std() / np.sqrt(R.size)


@pytest.mark.parametrize("method", ["reinforce", "enac", "npg"])
def test_score_function_gradient_matches_finite_difference_of_closed_form(method):
    sysm = Linear2()
    theta = np.array([[-0.4], [-0.3], [0.1]])
    sigma = np.array([0.3])
    pol = LinearGaussianPolicy(theta, sigma)
    # central finite differences of the closed-form expected return
    g_true = np.zeros(theta.size)
    for i in range(theta.size):
        d = np.zeros(theta.size)
        d[i] = 1e-6
        g_true[i] = (expected_return(sysm, theta + d.reshape(theta.shape), sigma)
                     - expected_return(sysm, theta - d.reshape(theta.shape), sigma)) / 2e-6
    n = 400_000
    ro = rollout(InProcessEnv(sysm), pol, sysm.sample_start(np.random.default_rng(2), n), rng=np.random.default_rng(3))
    psi = episodic_scores(pol, ro)
    R = ro.returns
    if method == "reinforce":
        g = reinforce_gradient(psi, R)
        target = g_true
    elif method == "npg":
        w, fisher = npg_direction(pol, ro)
        g = fisher @ w  # the exact Gaussian Fisher times the natural gradient: the vanilla gradient
        target = g_true
        np.testing.assert_allclose(fisher, psi.T @ psi / n, rtol=0.02, atol=1e-3 * np.abs(fisher).max())
    else:
        w, J = enac_gradient(psi, R)
        g = (psi.T @ psi / n) @ w  # F w must equal the vanilla gradient
        target = g_true
        assert abs(J - R.mean()) < 0.05 * abs(R.mean())
    # per-component Monte-Carlo standard error of the plain estimator bounds the tolerance
    se = (psi * (R - R.mean())[:, None]).std(axis=0) / np.sqrt(n)
    assert np.all(np.abs(g - target) < 5 * se + 1e-3 * np.abs(target)), (g, target, se)


def test_episodic_scores_match_per_step_grad_log_prob():
    sysm = Linear2()
    pol = LinearGaussianPolicy(np.array([[-0.4], [-0.3], [0.1]]), [0.3])
    ro = rollout(InProcessEnv(sysm), pol, sysm.sample_start(np.random.default_rng(0), 7), rng=np.random.default_rng(1))
    manual = np.zeros((7, 3))
    for i in range(7):
        for t in range(ro.horizon):
            manual[i] += pol.grad_log_prob(ro.states[i, t], ro.actions[i, t]).ravel()
    np.testing.assert_allclose(episodic_scores(pol, ro), manual, rtol=1e-12, atol=1e-12)
    # and grad_log_prob is the derivative of log_prob
    s, a = ro.states[0, 0], ro.actions[0, 0]
    d = 1e-6
    for idx in np.ndindex(pol.theta.shape):
        tp, tm = pol.theta.copy(), pol.theta.copy()
        tp[idx] += d
        tm[idx] -= d
        fd = (pol.with_theta(tp).log_prob(s, a) - pol.with_theta(tm).log_prob(s, a)) / (2 * d)
        assert abs(fd - pol.grad_log_prob(s, a)[idx]) < 1e-6


def test_lqr_gain_matches_independent_riccati_iteration():
    msd = make_system("mass_spring_damper", params={"mass": 1.5, "spring": 2.0, "damping": 0.3})
    p = msd.params
    F = np.array([[0.0, 1.0], [-p["spring"] / p["mass"], -p["damping"] / p["mass"]]])
    G = np.array([[0.0], [1.0 / p["mass"]]])
    A, B = rk4_matrices(F, G, msd.dt)
    A_fd, B_fd = linearize(msd)
    np.testing.assert_allclose(A_fd, A, atol=1e-9)
    np.testing.assert_allclose(B_fd, B, atol=1e-9)
    P = msd.Q.copy()
    for _ in range(20_000):
        K = np.linalg.solve(msd.R + B.T @ P @ B, B.T @ P @ A)
        P_next = msd.Q + A.T @ P @ (A - B @ K)
        if np.max(np.abs(P_next - P)) < 1e-14:
            break
        P = P_next
    K = np.linalg.solve(msd.R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(lqr(msd).K, K, rtol=1e-7)


@pytest.mark.parametrize("name", ["cart_pole", "quadrotor"])
def test_model_lqr_on_a_model_that_is_the_linearisation_is_the_tasks_lqr(name):
    """Traces stepped by the discrete linearisation at the goal (s′ − g = A (s − g) + B (a − u_eq))
    are fitted exactly by the Euler model, so model_lqr must give lqr's gain and equilibrium input,
    and the policy must be lqr_policy's."""
    from maxdt_ros.core.align import Traces
    from maxdt_ros.core.align._linear import fit_dynamics
    from maxdt_ros.core.lqr import model_lqr

    system = make_system(name)
    sol = lqr(system)
    rng = np.random.default_rng(0)
    n, h, m, k = 6, 40, system.state_dim, system.action_dim
    s = np.empty((n, h + 1, m))
    a = sol.u_eq + 0.1 * rng.standard_normal((n, h, k))
    s[:, 0] = system.goal + 0.05 * rng.standard_normal((n, m))
    for t in range(h):
        s[:, t + 1] = system.goal + (s[:, t] - system.goal) @ sol.A.T + (a[:, t] - sol.u_eq) @ sol.B.T
    model = fit_dynamics(Traces(s, a), _unclipped(system), ridge=0.0)
    got = model_lqr(model.F, model.G, model.b, system)
    np.testing.assert_allclose(got.K, sol.K, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(got.u_eq, sol.u_eq, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(lqr_policy(system, 1.0, solution=got).theta, lqr_policy(system, 1.0).theta,
                               rtol=1e-6, atol=1e-8)


def _unclipped(system):
    """``system`` as fit_dynamics sees it, without action limits (the test's actions are unclipped)."""
    class View:
        dt, goal, action_limit = system.dt, system.goal, None
    return View()


def test_model_lqr_refuses_a_model_it_cannot_stabilise_and_one_of_the_wrong_shape():
    from maxdt_ros.core.lqr import model_lqr

    cp = make_system("cart_pole")
    unstable = np.diag([1.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="no stabilising LQR solution for the fitted model"):
        model_lqr(unstable, np.zeros((4, 1)), np.zeros(4), cp)
    with pytest.raises(ValueError, match=r"F \(2, 2\).*4 states and 1 actions"):
        model_lqr(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros(2), cp)


def _msd_run(seed):
    msd = make_system("mass_spring_damper")
    env = InProcessEnv(msd)
    eval_starts = msd.sample_start(np.random.default_rng(1000), 150)
    rng = np.random.default_rng(seed)
    pol = LinearGaussianPolicy.zeros(msd.state_dim, msd.action_dim, sigma=2.0)
    cfg = PGConfig(method="enac", iterations=60, rollouts=100, step_size=0.3, step_decay=0.05)
    res = policy_gradient(env, pol, cfg, rng, eval_starts=eval_starts)
    return msd, env, eval_starts, res


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pg_on_mass_spring_damper_reaches_lqr_within_5_percent(seed):
    """Budget: 60 eNAC iterations × 100 rollouts (6,000 episodes of 100 steps) from θ = 0.

    Measured over seeds 0-9: cost ratio to LQR 1.002-1.031 (REINFORCE on the same budget: 1.05-1.14).
    """
    msd, env, eval_starts, res = _msd_run(seed)
    j_lqr = evaluate(env, lqr_policy(msd, sigma=1.0), eval_starts)
    j_pg = res.eval_returns[-1]
    assert j_lqr < 0 and j_pg < 0
    assert -j_pg <= 1.05 * -j_lqr, (j_pg, j_lqr)
    assert res.eval_returns[-1] > res.eval_returns[0]


def test_same_seed_gives_identical_theta_sequence():
    a = _msd_run(seed=3)[3]
    b = _msd_run(seed=3)[3]
    c = _msd_run(seed=4)[3]
    assert len(a.thetas) == 61
    for ta, tb in zip(a.thetas, b.thetas):
        np.testing.assert_array_equal(ta, tb)
    assert not np.array_equal(a.thetas[-1], c.thetas[-1])


def test_policy_and_config_reject_bad_values():
    with pytest.raises(ValueError, match="sigma"):
        LinearGaussianPolicy(np.zeros((3, 1)), [0.0])
    with pytest.raises(ValueError, match="theta"):
        LinearGaussianPolicy(np.zeros(3), [1.0])
    with pytest.raises(ValueError, match="unknown feature map 'poly9'"):
        LinearGaussianPolicy(np.zeros((3, 1)), [1.0], features="poly9")
    with pytest.raises(ValueError, match="method"):
        PGConfig(method="ppo")
    with pytest.raises(ValueError, match="step_size"):
        PGConfig(step_size=-1)
    msd = make_system("mass_spring_damper")
    with pytest.raises(ValueError, match="does not fit"):
        policy_gradient(InProcessEnv(msd), LinearGaussianPolicy(np.zeros((5, 1)), [1.0]), PGConfig(iterations=1),
                        np.random.default_rng(0))
    with pytest.raises(RuntimeError, match="reset"):
        InProcessEnv(msd).step(np.zeros((1, 1)))


def _accept_run(seed=5, iterations=12, **kw):
    cp = make_system("cart_pole")
    env = InProcessEnv(cp)
    eval_starts = cp.sample_start(np.random.default_rng(1000), 40)
    cfg = PGConfig(method="npg", iterations=iterations, rollouts=20, accept=6, step_size=3.0, grow=2.0)
    return cp, env, eval_starts, cfg, policy_gradient(env, lqr_policy(cp, sigma=3.0), cfg, np.random.default_rng(seed),
                                                      eval_starts=eval_starts, **kw)


def test_acceptance_rule_never_leaves_a_worse_incumbent():
    """From the task's own LQR: every incumbent's return on the acceptance starts is at least the
    previous one's (re-evaluated independently here), the returned policy is the last incumbent,
    the curve is the incumbents' evaluation, and the first point is the start policy."""
    cp, env, eval_starts, cfg, res = _accept_run()
    acc = np.asarray(res.accept["starts"])
    assert acc.shape == (cfg.accept, cp.state_dim) and len(res.accept["accepted"]) == cfg.iterations
    assert len(res.thetas) == len(res.eval_returns) == cfg.iterations + 1
    j = [evaluate(env, res.policy.with_theta(t), acc) for t in res.thetas]
    assert all(b >= a for a, b in zip(j, j[1:])), j
    assert j[-1] == res.accept["incumbent_accept"]
    np.testing.assert_array_equal(res.thetas[-1], res.policy.theta)
    np.testing.assert_array_equal(res.thetas[0], lqr_policy(cp, sigma=3.0).theta)
    ev = [evaluate(env, res.policy.with_theta(t), eval_starts) for t in res.thetas]
    np.testing.assert_allclose(res.eval_returns, ev, rtol=1e-12)
    assert res.eval_returns[-1] >= res.eval_returns[0] - 1e-3 * abs(res.eval_returns[0])


def test_acceptance_rule_resumes_bit_for_bit():
    """A run resumed from its checkpoint after iteration 4 (and the generator's state then) equals
    the uninterrupted run."""
    saved = {}

    def cb(it, res):
        if it == 4:
            saved["ck"] = json.loads(json.dumps(res.checkpoint()))
            saved["rng"] = rng_holder["rng"].bit_generator.state

    rng_holder = {}
    cp = make_system("cart_pole")
    env = InProcessEnv(cp)
    eval_starts = cp.sample_start(np.random.default_rng(1000), 20)
    cfg = PGConfig(method="npg", iterations=9, rollouts=16, accept=4, step_size=3.0, grow=2.0)
    rng_holder["rng"] = np.random.default_rng(11)
    full = policy_gradient(env, lqr_policy(cp, sigma=3.0), cfg, rng_holder["rng"], eval_starts=eval_starts, callback=cb)
    rng = np.random.default_rng()
    rng.bit_generator.state = saved["rng"]
    resumed = policy_gradient(env, lqr_policy(cp, sigma=3.0), cfg, rng, eval_starts=eval_starts,
                              resume=PGResult.from_checkpoint(saved["ck"]))
    assert resumed.eval_returns == full.eval_returns and resumed.accept == full.accept
    for a, b in zip(resumed.thetas, full.thetas, strict=True):
        np.testing.assert_array_equal(a, b)


def test_acceptance_config_is_checked():
    with pytest.raises(ValueError, match="accept"):
        PGConfig(rollouts=10, accept=9)
    with pytest.raises(ValueError, match="npg"):
        PGConfig(method="npg")
    with pytest.raises(ValueError, match="shrink"):
        PGConfig(accept=2, shrink=1.0)


def test_improvement_sigma_is_the_run_with_that_policy_noise():
    """``PGConfig.sigma``: the run equals the run of the same θ with that σ (two paths, bit for
    bit), the returned policy has the caller's σ again, resuming works, and bad σ is refused."""
    cp = make_system("cart_pole")
    env = InProcessEnv(cp)
    eval_starts = cp.sample_start(np.random.default_rng(1000), 20)
    base = PGConfig(method="npg", iterations=6, rollouts=16, accept=4, step_size=3.0, grow=2.0)
    saved = {}
    rng_holder = {"rng": np.random.default_rng(3)}

    def cb(it, res):
        if it == 2:
            saved["ck"] = json.loads(json.dumps(res.checkpoint()))
            saved["rng"] = rng_holder["rng"].bit_generator.state

    with_sigma = policy_gradient(env, lqr_policy(cp, sigma=3.0), PGConfig(**{**base.__dict__, "sigma": 0.5}),
                                 rng_holder["rng"], eval_starts=eval_starts, callback=cb)
    direct = policy_gradient(env, lqr_policy(cp, sigma=0.5), base, np.random.default_rng(3), eval_starts=eval_starts)
    assert with_sigma.eval_returns == direct.eval_returns and with_sigma.accept == direct.accept
    np.testing.assert_array_equal(with_sigma.policy.theta, direct.policy.theta)
    np.testing.assert_array_equal(with_sigma.policy.sigma, lqr_policy(cp, sigma=3.0).sigma)
    rng = np.random.default_rng()
    rng.bit_generator.state = saved["rng"]
    resumed = policy_gradient(env, lqr_policy(cp, sigma=3.0), PGConfig(**{**base.__dict__, "sigma": 0.5}), rng,
                              eval_starts=eval_starts, resume=PGResult.from_checkpoint(saved["ck"]))
    assert resumed.eval_returns == with_sigma.eval_returns and resumed.accept == with_sigma.accept
    np.testing.assert_array_equal(resumed.policy.theta, with_sigma.policy.theta)
    for bad in (0.0, -1.0, float("nan"), [[0.1]], []):
        with pytest.raises(ValueError, match="sigma"):
            PGConfig(sigma=bad)
    with pytest.raises(ValueError, match="sigma"):
        policy_gradient(env, lqr_policy(cp, sigma=3.0), PGConfig(**{**base.__dict__, "sigma": [0.1, 0.2]}),
                        np.random.default_rng(0))
