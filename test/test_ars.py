"""ARS V2-t (core/ars.py) against a closed-form optimum, and its determinism per seed."""

import numpy as np
import pytest
from scipy.optimize import minimize

from maxdt_ros.core.ars import ARSConfig, ars, ars_theta
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.pg import evaluate
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems.base import System


class Unstable2(System):
    """ṡ = F s + G a, open-loop unstable, with limits the optimum never reaches (so J is closed-form)."""

    name = "unstable2"
    state_names = ("p", "v")
    action_names = ("u",)
    parameter_defaults = {}
    default_dt = 0.1
    default_horizon = 20
    default_Q = (1.0, 0.5)
    default_R = (0.2,)
    default_start_spread = (1.0, 0.6)
    default_action_limit = (10.0,)
    F = np.array([[0.0, 1.0], [0.8, -0.1]])
    G = np.array([[0.0], [1.0]])

    def derivatives(self, s, a):
        return s @ self.F.T + a @ self.G.T


def closed_form_return(system, theta):
    """E[R(τ)] of the deterministic a = θᵀ[s, 1] from uniform starts: second moments of z = [s; 1]
    through z' = (Ā + B̄θᵀ) z, with Ā, B̄ the exact matrices of one RK4 step (input held)."""
    n = system.state_dim
    M = system.dt * system.F
    poly = np.eye(n) + M / 2 + M @ M / 6 + M @ M @ M / 24
    A, B = np.eye(n) + M @ poly, system.dt * poly @ system.G
    Abar = np.block([[A, np.zeros((n, 1))], [np.zeros((1, n)), np.ones((1, 1))]])
    Bbar = np.vstack([B, np.zeros((1, 1))])
    K = np.asarray(theta).reshape(n + 1, 1).T
    S = np.zeros((n + 1, n + 1))
    S[:n, :n] = np.diag(system.start_spread**2 / 3.0)
    S[n, n] = 1.0
    Qz = np.zeros((n + 1, n + 1))
    Qz[:n, :n] = system.Q
    total = 0.0
    for _ in range(system.horizon):
        total -= np.trace(Qz @ S) + np.trace(system.R @ K @ S @ K.T)
        S = (Abar + Bbar @ K) @ S @ (Abar + Bbar @ K).T
    return total / system.horizon


def _run(seed, iterations=200):
    system = Unstable2()
    cfg = ARSConfig(iterations=iterations, directions=8, top=4, step_size=0.03, noise=0.02)
    return system, ars(InProcessEnv(system), cfg, np.random.default_rng(seed), sigma=1.0)


def test_closed_form_matches_simulation():
    system = Unstable2()
    theta = np.array([[-3.0], [-2.0], [0.1]])
    starts = system.sample_start(np.random.default_rng(0), 20000)
    mc = evaluate(InProcessEnv(system), LinearGaussianPolicy(theta, 1.0), starts, reward_fn=None)
    # the bounded reward equals the task reward here (this policy never leaves the safe box)
    assert mc == pytest.approx(closed_form_return(system, theta), rel=0.02)


@pytest.mark.parametrize("seed", [0, 1])
def test_ars_converges_to_the_closed_form_optimum(seed):
    """From θ = 0 (an unstable closed loop) ARS reaches the optimum of J(θ) found by BFGS on the
    closed form within 0.5 % of its cost, with gains within 5 % (200 iterations × 16 episodes;
    measured on seeds 0-2: within 0.02 % and 2 %)."""
    system, res = _run(seed)
    opt = minimize(lambda th: -closed_form_return(system, th), np.array([-3.0, -2.0, 0.0]), method="BFGS")
    j_opt = -opt.fun
    j_ars = closed_form_return(system, res.policy.theta)
    j_zero = closed_form_return(system, np.zeros(3))
    assert j_zero < 3 * j_opt  # θ = 0 is far from optimal
    assert j_ars <= j_opt + 1e-12 and -j_ars <= 1.005 * -j_opt, (j_ars, j_opt)
    np.testing.assert_allclose(res.policy.theta[:2, 0], opt.x[:2], rtol=0.05)


def test_ars_is_deterministic_per_seed():
    a, b, c = _run(3, 20)[1], _run(3, 20)[1], _run(4, 20)[1]
    assert len(a.thetas) == 21
    for ta, tb in zip(a.thetas, b.thetas):
        np.testing.assert_array_equal(ta, tb)
    assert not np.array_equal(a.thetas[-1], c.thetas[-1])


def test_ars_theta_is_the_normalised_linear_policy():
    rng = np.random.default_rng(0)
    M, mu, sd, L = rng.standard_normal((2, 3)), rng.standard_normal(3), rng.uniform(0.5, 2, 3), np.array([3.0, 0.5])
    s = rng.standard_normal((5, 3))
    pol = LinearGaussianPolicy(ars_theta(M, mu, sd, L), 1.0)
    np.testing.assert_allclose(pol.mean(s), L * (((s - mu) / sd) @ M.T), rtol=1e-12, atol=1e-12)


def test_ars_config_rejects_bad_values():
    with pytest.raises(ValueError, match="top"):
        ARSConfig(directions=4, top=5)
    with pytest.raises(ValueError, match="noise"):
        ARSConfig(noise=0.0)
    with pytest.raises(ValueError, match="normalise"):
        ARSConfig(normalise="batch")
