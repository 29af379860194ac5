"""Bench conditions (actuation delay, actuator lag, sensor noise, disturbances) in-process: each
against an independent construction from the nominal task, the start-keyed noise's invariants,
the refusals, and the J* reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maxdt_ros.core.env import InProcessEnv, LockstepGroup, SplitEnv
from maxdt_ros.core.lqr import lqr, lqr_policy
from maxdt_ros.core.pg import evaluate, rollout, rollout_with_eval
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.systems.conditions import ConditionsError

CP_NOISE = [0.006, 0.005, 0.003, 0.005]


def _starts(system, n=6, seed=3):
    return system.sample_start(np.random.default_rng(seed), n)


def _commands(rng, system, n, steps):
    return 3.0 * system.action_limit * rng.standard_normal((steps, n, system.action_dim))


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_delay_applies_the_command_k_steps_late_from_zero(delay):
    """The delayed task's states are the nominal task's driven by the commands shifted k steps,
    the first k of them zero (the equilibrium command); a reset clears the buffer."""
    plain, late = make_system("cart_pole"), make_system("cart_pole", actuation_delay=delay)
    s0 = _starts(plain)
    cmds = _commands(np.random.default_rng(1), plain, len(s0), 30)
    shifted = np.concatenate([np.zeros((delay,) + cmds.shape[1:]), cmds[:-delay]])
    env = InProcessEnv(late)
    for _ in range(2):  # the second episode starts with an empty buffer again
        assert np.array_equal(env.reset(s0), s0)
        s = s0
        for a, a_late in zip(cmds, shifted):
            s = plain.step(s, a_late)
            assert np.array_equal(env.step(a), s)


def test_actuator_lag_is_a_first_order_filter_of_the_command():
    tau = 0.05
    plain, lagged = make_system("mass_spring_damper"), make_system("mass_spring_damper", actuator_lag=tau)
    alpha = 1.0 - math.exp(-plain.dt / tau)
    s0 = _starts(plain)
    cmds = _commands(np.random.default_rng(2), plain, len(s0), 40) * 0.1
    env = InProcessEnv(lagged)
    env.reset(s0)
    s, u = s0, np.zeros((len(s0), 1))
    for a in cmds:
        u = u + alpha * (a - u)
        s = plain.step(s, u)
        np.testing.assert_allclose(env.step(a), s, rtol=1e-12, atol=1e-12)
    # a constant command's filtered value after t steps: 1 - (1 - alpha)^t of it (closed form)
    env.reset(s0)
    c = np.full((len(s0), 1), 0.5)
    for _ in range(10):
        env.step(c)
    assert np.allclose(env._run._u, 0.5 * (1.0 - (1.0 - alpha) ** 10))


def test_sensor_noise_is_on_the_observation_only_with_the_given_std():
    noisy = make_system("cart_pole", sensor_noise=CP_NOISE)
    plain = make_system("cart_pole")
    s0 = _starts(plain, n=4000)
    env = InProcessEnv(noisy)
    y0 = env.reset(s0)
    a = np.zeros((len(s0), 1))
    y1 = env.step(a)
    # the true state moves as the nominal one (the noise never enters the dynamics)
    assert np.array_equal(env._states, plain.step(s0, a))
    for err in (y0 - s0, y1 - env._states):
        np.testing.assert_allclose(err.std(axis=0), CP_NOISE, rtol=0.05)
        assert np.all(np.abs(err.mean(axis=0)) < 4 * np.array(CP_NOISE) / math.sqrt(len(s0)))
    # successive steps' noise is independent
    assert abs(np.corrcoef((y0 - s0)[:, 0], (y1 - env._states)[:, 0])[0, 1]) < 0.06


def test_disturbance_is_a_force_with_the_given_std_on_the_applied_action():
    """On the (linear) mass-spring-damper the one-step deviation from the nominal step is B w:
    recover w and check its std and mean."""
    sigma = 0.7
    plain, dist = make_system("mass_spring_damper"), make_system("mass_spring_damper", disturbance=sigma)
    s0 = _starts(plain, n=4000)
    a = np.full((len(s0), 1), 0.3)
    env = InProcessEnv(dist)
    env.reset(s0)
    s1 = env.step(a)
    dev = s1 - plain.step(s0, a)
    B = plain.step(np.zeros((1, 2)), np.ones((1, 1)))[0] - plain.step(np.zeros((1, 2)), np.zeros((1, 1)))[0]
    w = dev @ B / (B @ B)
    np.testing.assert_allclose(w.std(), sigma, rtol=0.05)
    assert abs(w.mean()) < 4 * sigma / math.sqrt(len(s0))
    np.testing.assert_allclose(np.outer(w, B), dev, atol=1e-12)


def test_noise_is_keyed_on_the_start_rows():
    """The same start rows meet the same noise in any batch, order, split or grouping, with any
    block length; other starts or another noise_seed meet other noise."""
    sys_ = make_system("cart_pole", actuation_delay=1, sensor_noise=CP_NOISE, disturbance=0.5, process_noise=0.001)
    s0 = _starts(sys_, n=7)
    cmds = _commands(np.random.default_rng(4), sys_, 7, 200)  # beyond the 150-step horizon: extension

    def run(env, starts, order=None):
        out = [env.reset(starts)]
        for a in cmds:
            out.append(env.step(a if order is None else a[order]))
        return np.stack(out)

    ref = run(InProcessEnv(sys_), s0)
    assert np.array_equal(run(InProcessEnv(sys_), s0), ref)
    perm = np.random.default_rng(0).permutation(7)
    assert np.array_equal(run(InProcessEnv(sys_), s0[perm], perm), ref[:, perm])
    assert np.array_equal(run(SplitEnv([InProcessEnv(sys_) for _ in range(3)]), s0), ref)
    group = LockstepGroup(sys_)
    group.join()
    try:
        assert np.array_equal(run(group.env(), s0), ref)
    finally:
        group.leave()
    run_short = sys_.conditions.runner(4, 1, 3)  # draws in blocks of 4 steps instead of 151
    run_long = sys_.conditions.runner(4, 1, 500)
    y_s, y_l = run_short.reset(s0), run_long.reset(s0)
    assert np.array_equal(y_s, y_l)
    for _ in range(20):
        assert np.array_equal(run_short.command(cmds[0]), run_long.command(cmds[0]))
        assert np.array_equal(run_short.after_step(s0), run_long.after_step(s0))
        assert np.array_equal(run_short.observe(s0), run_long.observe(s0))
    other = make_system("cart_pole", actuation_delay=1, sensor_noise=CP_NOISE, disturbance=0.5, process_noise=0.001,
                        noise_seed=1)
    assert not np.array_equal(run(InProcessEnv(other), s0), ref)
    assert not np.array_equal(run(InProcessEnv(sys_), s0 + 1e-9)[0], ref[0])


def test_the_evaluation_meets_fixed_noise_alone_and_riding_along():
    """J is a deterministic function of θ (fixed starts, fixed noise), and the evaluation rows
    that ride along with training rollouts see what a separate evaluation sees."""
    sys_ = make_system("cart_pole", actuation_delay=1, sensor_noise=CP_NOISE, disturbance=0.5)
    env = InProcessEnv(sys_)
    ev = _starts(sys_, n=20, seed=12345)
    pol = lqr_policy(sys_, 1.0)
    j = evaluate(env, pol, ev)
    assert evaluate(env, pol, ev) == j
    assert j != evaluate(InProcessEnv(make_system("cart_pole")), pol, ev)
    train = _starts(sys_, n=5, seed=9)
    _, j_along = rollout_with_eval(env, pol, train, ev, None, np.random.default_rng(0))
    from maxdt_ros.core.pg import bounded_reward

    ro = rollout(env, pol, ev, None, None, bounded_reward(env))
    assert j_along == float(ro.rewards.mean(axis=1).mean())


@pytest.mark.parametrize("kw, needle", [
    ({"actuation_delay": -1}, "actuation_delay: expected whole control steps"),
    ({"actuation_delay": 1.5}, "actuation_delay: expected whole control steps"),
    ({"actuator_lag": -0.1}, "actuator_lag: expected a time constant"),
    ({"sensor_noise": [0.1, 0.1]}, "sensor_noise: expected one number or 4"),
    ({"sensor_noise": [0.1, -0.1, 0, 0]}, "sensor_noise: standard deviations must be finite and >= 0"),
    ({"disturbance": "big"}, "disturbance: expected a number or 1 numbers"),
    ({"process_noise": float("nan")}, "process_noise: standard deviations must be finite"),
    ({"noise_seed": -3}, "noise_seed: expected an integer >= 0"),
])
def test_bad_options_are_refused_by_name(kw, needle):
    with pytest.raises(ConditionsError, match="cart_pole: " + needle.split(":")[0]) as exc:
        make_system("cart_pole", **kw)
    assert needle in str(exc.value)


def test_options_that_change_nothing_leave_an_ideal_plant():
    assert make_system("cart_pole", actuation_delay=0, sensor_noise=0.0, disturbance=[0.0]).conditions is None
    d = make_system("cart_pole", actuation_delay=2, sensor_noise=0.01).describe()
    assert d["conditions"]["actuation_delay"] == 2 and d["conditions"]["sensor_noise"] == [0.01] * 4


def test_conditions_are_in_observed_coordinates_with_observe():
    """With another sensor convention the stds are in the observed units (here degrees)."""
    obs = {"state": [["theta", "deg"], "x", "theta_dot", "x_dot"]}
    sys_ = make_system("cart_pole", observe=obs, sensor_noise=[1.0, 0, 0, 0])
    s0 = _starts(sys_, n=3000)
    y = InProcessEnv(sys_).reset(s0)
    np.testing.assert_allclose((y - s0).std(axis=0)[0], 1.0, rtol=0.05)
    assert np.all((y - s0)[:, 1:] == 0)


def test_augmented_lqr_without_conditions_is_the_lqr_and_the_reference_is_no_worse_than_its_start():
    from maxdt_ros.core.reference import augmented_lqr, projected_gain, reference_policy

    plain = make_system("cart_pole")
    K, _, _ = augmented_lqr(plain)
    np.testing.assert_allclose(K, lqr(plain).K, rtol=1e-9, atol=1e-9)
    late = make_system("cart_pole", actuation_delay=2)
    Kz, Az, Bz = augmented_lqr(late)
    assert Kz.shape == (1, 4 + 2) and np.all(np.abs(np.linalg.eigvals(Az - Bz @ Kz)) < 1)
    Ks, block = projected_gain(late)
    assert Ks.shape == block.shape == (1, 4)
    ev = _starts(late, n=20, seed=12345)
    pol, info = reference_policy(late, ev, 1.0, maxiter=5)
    assert info["j"] >= max(info["candidates"].values())
    assert info["j"] == evaluate(InProcessEnv(late), pol, ev)
    assert reference_policy(plain, ev, 1.0)[1]["method"] == "lqr"
    # a gain with both signs (the quadrotor's): the optimiser starts at the best candidate itself
    qr = make_system("quadrotor", actuation_delay=1, sensor_noise=0.002)
    ev = _starts(qr, n=8, seed=12345)
    assert np.any(lqr_policy(qr, 1.0).theta < -1e-3) and np.any(lqr_policy(qr, 1.0).theta > 1e-3)
    pol, info = reference_policy(qr, ev, 1.0, maxiter=1, maxfun=30)
    assert info["j"] >= max(info["candidates"].values())
    assert info["j"] == evaluate(InProcessEnv(qr), pol, ev)


# ----------------------------------------------------------------------------- the *_real scenarios

REAL = ("cp_to_cp_real", "qr_to_qr_real", "3cp_to_3cp_real", "sm_to_cp_real")


@pytest.mark.parametrize("name", REAL)
def test_real_scenarios_are_the_shipped_pairs_with_a_bench_target(name):
    from dataclasses import asdict, replace

    from maxdt_ros.experiments.suite import SCENARIOS, load_scenario

    assert name in SCENARIOS
    sc, twin = load_scenario(name), load_scenario(name[:-len("_real")])
    assert sc.target.build().conditions is not None and sc.source.build().conditions is None
    assert asdict(sc.source) == asdict(twin.source)
    same = {k: v for k, v in asdict(sc.target).items() if k not in ("actuation_delay", "actuator_lag", "sensor_noise",
                                                                     "disturbance", "process_noise", "noise_seed")}
    assert same == {k: v for k, v in asdict(twin.target).items() if k in same}
    # the improvement's exploration noise may differ (qr_to_qr_real's sensor noise already excites: its own
    # sigma and shrink, measured on dev seeds and written in the file); everything else is the twin's
    assert replace(sc.transfer, improve=twin.transfer.improve) == twin.transfer and sc.evaluation == twin.evaluation
    assert replace(sc.transfer.improve, sigma=None, shrink=0.5) == replace(twin.transfer.improve, sigma=None, shrink=0.5)


def test_unset_options_keep_the_source_policy_cache_key(monkeypatch, tmp_path):
    """π*_S's cache key hashes the source task as before the options existed (cached policies stay valid)."""
    import hashlib
    import json
    from dataclasses import asdict

    from maxdt_ros.experiments.suite import load_scenario, source_policy

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path))
    sc = load_scenario("3cp_to_3cp", quick=True)  # an LQR source: nothing trained
    before = ("system", "params", "dt", "horizon", "Q", "R", "start_spread", "action_limit", "substeps")
    task = {k: v for k, v in asdict(sc.source).items() if k in before}
    spec = {"task": task, "policy": asdict(sc.source_policy), "version": 1}
    key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    assert source_policy(sc, log=lambda *a: None)[1]["cache_key"] == key


def test_suite_j_star_and_ideal_use_the_cached_reference(monkeypatch, tmp_path):
    """run_seed's J* on a bench scenario is the reference policy's J on the fixed evaluation (at
    least the LQR's there), computed once (the second call reads the cache), and the ideal row
    starts from it."""
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.experiments import suite

    monkeypatch.setenv("MAXDT_CACHE", str(tmp_path))
    monkeypatch.setattr(suite, "_REFERENCES", {})
    sc = suite.load_scenario("cp_to_cp_real", quick=True, overrides={"evaluation": {"starts": 12}})
    tsys = sc.target.build()
    pol, info = suite.reference(sc, log=lambda *a: None)
    assert list((tmp_path / "references").glob("cart_pole-*.npz"))
    monkeypatch.setattr(suite, "_REFERENCES", {})
    again, info2 = suite.reference(sc, log=lambda *a: None)
    assert np.array_equal(again.theta, pol.theta) and info2 == info
    ev = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    j_ref = evaluate(InProcessEnv(tsys), pol, ev)
    assert j_ref == info["j"] >= evaluate(InProcessEnv(tsys), lqr_policy(tsys, 1.0), ev)
    pi_s, _ = suite.source_policy(sc, cache=False, log=lambda *a: None)
    out = suite.run_seed(sc, 1000, pi_s, ["ideal"])
    assert out["j_star"] == j_ref and np.array_equal(out["theta_star"], pol.theta)
    assert out["rows"]["ideal"]["curve"][0] >= j_ref * 1.5  # fitted to the reference's own trajectories
