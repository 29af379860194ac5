"""The delay-aware identification of ``model_arx`` (maxdt_ros.core.sysid): oracle recoveries and
the projection of the augmented LQR to a static gain."""

import numpy as np
import pytest

from maxdt_ros.core.align import Traces
from maxdt_ros.core.lqr import lqr, lqr_policy, model_lqr
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.sysid import arx_lqr, fit_arx, fit_arx_order, realise, static_gain_cost


class _View:
    """A task as the fit sees it, without action limits (the tests' actions are unclipped)."""

    def __init__(self, system):
        self.dt, self.goal, self.action_limit, self.start_spread = system.dt, system.goal, None, system.start_spread
        self.Q, self.R, self.name = system.Q, system.R, system.name


def _delayed_traces(A, B, delay, system, n=6, h=60, seed=0, sigma=0.3):
    """Noise-excited traces of s′ − g = A (s − g) + B u_{t−delay} (u = 0 before the start)."""
    rng = np.random.default_rng(seed)
    m, k = B.shape
    s = np.empty((n, h + 1, m))
    u = sigma * rng.standard_normal((n, h, k))
    s[:, 0] = system.goal + 0.3 * system.start_spread * rng.uniform(-1, 1, (n, m))
    for t in range(h):
        applied = u[:, t - delay] if t >= delay else np.zeros((n, k))
        s[:, t + 1] = system.goal + (s[:, t] - system.goal) @ A.T + applied @ B.T
    return Traces(s, u)


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_the_fit_recovers_a_known_linear_system_and_its_input_delay(delay):
    cp = make_system("cart_pole")
    sol = lqr(cp)
    model = fit_arx(_delayed_traces(sol.A, sol.B, delay, cp), _View(cp), ridge=0.0, region=None)
    assert model.order == (1, delay, 1)
    np.testing.assert_allclose(model.A, sol.A, atol=1e-6)
    np.testing.assert_allclose(model.dt * model.G[0], sol.B, atol=1e-6)
    # the wrong dead times predict held-out steps far worse than the right one
    right = model.cv_error[f"1,{delay},1"]
    for d in range(5):
        if d != delay:
            assert model.cv_error[f"1,{d},1"] > 1e3 * right + 1e-6


@pytest.mark.parametrize("name", ["cart_pole", "quadrotor"])
def test_on_a_delay_free_linearisation_the_arx_row_is_the_tasks_lqr(name):
    """Traces stepped by the discrete linearisation: the base order is chosen, its fit is
    fit_dynamics's, and the gain is lqr's (as model_lqr's is)."""
    from maxdt_ros.core.align._linear import fit_dynamics

    system = make_system(name)
    sol = lqr(system)
    traces = _delayed_traces(sol.A, sol.B, 0, system, h=40)
    model = fit_arx(traces, _View(system), ridge=0.0, region=None)
    assert model.order == (1, 0, 1)
    got = arx_lqr(model, system)
    np.testing.assert_allclose(got.K, sol.K, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(lqr_policy(system, 1.0, solution=got).theta, lqr_policy(system, 1.0).theta,
                               rtol=1e-6, atol=1e-8)
    # the base order is the Euler fit model_lqr uses, bit for bit (its defaults: ridge, region, clipping)
    base = fit_arx_order(traces.states, traces.actions, system, (1, 0, 1))
    ref = fit_dynamics(traces, system, bias=True, ridge=1e-8, region=2.0)
    assert np.array_equal(base.F[0], ref.F) and np.array_equal(base.G[0], ref.G)
    assert np.array_equal(arx_lqr(base, system).K, model_lqr(ref.F, ref.G, ref.b, system).K)


def test_realisation_steps_like_the_arx_recursion():
    """Ã, B̃ on z = [e_t, e_{t−1}, u_{t−1}, u_{t−2}] give the same e_{t+1} as the ARX equation."""
    rng = np.random.default_rng(1)
    m, k = 3, 2
    from maxdt_ros.core.sysid import ARXModel

    model = ARXModel(F=rng.standard_normal((2, m, m)), G=rng.standard_normal((2, m, k)), b=np.zeros(m), delay=1,
                     dt=0.1, samples=0, rms=np.zeros(m))
    A, B = realise(model)
    e = rng.standard_normal((6, m))
    u = rng.standard_normal((6, k))
    for t in range(2, 5):
        z = np.concatenate([e[t], e[t - 1], u[t - 1], u[t - 2]])
        want = e[t] + model.dt * (model.F[0] @ e[t] + model.F[1] @ e[t - 1] + model.G[0] @ u[t - 1]
                                  + model.G[1] @ u[t - 2])
        z1 = A @ z + B @ u[t]
        np.testing.assert_allclose(z1[:m], want, atol=1e-12)
        np.testing.assert_allclose(z1[m:2 * m], e[t], atol=0)
        np.testing.assert_allclose(z1[2 * m:], np.concatenate([u[t], u[t - 1]]), atol=0)


def test_static_gain_cost_gradient_matches_finite_differences():
    cp = make_system("cart_pole")
    sol = lqr(cp)
    from maxdt_ros.core.sysid import ARXModel, _initial_cov

    F = ((sol.A - np.eye(4)) / cp.dt)[None]
    model = ARXModel(F=F, G=(sol.B / cp.dt)[None], b=np.zeros(4), delay=1, dt=cp.dt, samples=0, rms=np.zeros(4))
    A, B = realise(model)
    S0 = _initial_cov(cp, 1, A.shape[0], 4)
    K = 0.5 * sol.K
    j, g = static_gain_cost(K, A, B, cp.Q, cp.R, S0, 4)
    assert np.isfinite(j)
    num = np.zeros_like(K)
    for idx in np.ndindex(K.shape):
        d = np.zeros_like(K)
        d[idx] = 1e-6 * max(1.0, abs(K[idx]))
        num[idx] = (static_gain_cost(K + d, A, B, cp.Q, cp.R, S0, 4)[0]
                    - static_gain_cost(K - d, A, B, cp.Q, cp.R, S0, 4)[0]) / (2 * d[idx])
    np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-6 * np.abs(num).max())


def test_on_a_delayed_linear_cart_pole_the_projected_gain_beats_the_delay_blind_lqr():
    """Simulated on the true delayed linear system from the start box corners, the ARX row's static
    gain costs less than the task's own (delay-blind) LQR gain and than any gain it started from."""
    cp = make_system("cart_pole")
    sol = lqr(cp)
    delay = 2
    model = fit_arx(_delayed_traces(sol.A, sol.B, delay, cp), _View(cp), ridge=0.0, region=None)
    assert model.order == (1, delay, 1)
    got = arx_lqr(model, cp)

    def cost(K):
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4, indexing="ij")).reshape(4, -1).T * cp.start_spread
        e, buf, total = corners.copy(), [np.zeros((len(corners), 1))] * delay, 0.0
        for _ in range(400):
            u = -e @ K.T
            total += float(np.einsum("ni,ij,nj->", e, cp.Q, e) + np.einsum("ni,ij,nj->", u, cp.R, u))
            buf.append(u)
            e = e @ sol.A.T + buf.pop(0) @ sol.B.T
        return total if np.all(np.isfinite(e)) and np.abs(e).max() < 1e3 else np.inf

    assert cost(got.K) < cost(sol.K)
    assert np.isfinite(cost(got.K))


def test_one_trace_is_split_in_time_and_short_traces_try_short_lags_only():
    cp = make_system("cart_pole")
    sol = lqr(cp)
    assert fit_arx(_delayed_traces(sol.A, sol.B, 2, cp, n=1, h=60), _View(cp), region=None).order == (1, 2, 1)
    short = fit_arx(_delayed_traces(sol.A, sol.B, 1, cp, n=4, h=4), _View(cp), region=None)
    assert all(max(p - 1, d + r - 1) <= 2 for p, d, r in (tuple(map(int, k.split(","))) for k in short.cv_error))


class _Linear:
    """A linear task s′ − g = A (s − g) + B u_{t−delay}, as a batched environment and as the fit sees it."""

    def __init__(self, A, B, delay, view):
        self.A, self.B, self.delay, self.system = A, B, delay, view

    def check_states(self, s):
        return np.atleast_2d(np.asarray(s, dtype=np.float64))

    def reset(self, s):
        self.s = self.check_states(s).copy()
        self.past = [np.zeros((self.s.shape[0], self.B.shape[1]))] * self.delay
        return self.s.copy()

    def step(self, u):
        seq = [np.asarray(u, dtype=np.float64)] + self.past
        applied = seq[self.delay]
        self.past = seq[:self.delay]
        g = self.system.goal
        self.s = g + (self.s - g) @ self.A.T + applied @ self.B.T
        return self.s.copy()


@pytest.mark.parametrize("delay", [0, 2])
def test_the_arx_env_predicts_the_identified_system_exactly(delay):
    """Two independent paths: the fitted model stepped as an environment (ARXEnv) and the true linear
    system with its input delay, driven by the same actions from the same starts, agree."""
    from maxdt_ros.core.sysid import ARXEnv

    cp = make_system("cart_pole")
    sol = lqr(cp)
    view = _View(cp)
    view.check_states = lambda s: np.atleast_2d(np.asarray(s, dtype=np.float64))
    model = fit_arx(_delayed_traces(sol.A, sol.B, delay, cp), view, ridge=0.0, region=None)
    assert model.order == (1, delay, 1)
    env, true = ARXEnv(model, view), _Linear(sol.A, sol.B, delay, view)
    rng = np.random.default_rng(3)
    starts = cp.goal + 0.5 * cp.start_spread * rng.uniform(-1, 1, (4, cp.state_dim))
    a, b = env.reset(starts), true.reset(starts)
    np.testing.assert_array_equal(a, b)
    for _ in range(30):
        u = rng.standard_normal((4, cp.action_dim))
        a, b = env.step(u), true.step(u)
        np.testing.assert_allclose(a, b, atol=1e-7)


def test_the_arx_env_saturates_actions_at_the_task_limit():
    from maxdt_ros.core.sysid import ARXEnv

    cp = make_system("cart_pole")
    sol = lqr(cp)
    model = fit_arx(_delayed_traces(sol.A, sol.B, 0, cp), _View(cp), ridge=0.0, region=None)
    env = ARXEnv(model, cp)
    s0 = np.tile(cp.goal, (2, 1))
    env.reset(s0)
    big = env.step(np.array([[1e6], [cp.action_limit[0]]]))
    np.testing.assert_allclose(big[0], big[1], atol=1e-12)  # 1e6 N is applied as the 30 N limit
    with pytest.raises(RuntimeError, match="reset"):
        ARXEnv(model, cp).step(np.zeros((1, 1)))
