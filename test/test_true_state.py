"""Success and falls are judged on the plant's true state, not on a noisy reading of it.

Under sensor noise the environments return the observed states y = s + v (what the learners see,
what the rewards are computed from); they also keep the true states s, which a rollout records as
``Rollouts.true_states`` and :func:`metrics.success` and :class:`metrics.FallCounter` judge on.
Each check against an independent construction: the condition-free task driven by the recorded
actions, the noise draws rebuilt from a fresh conditions run, a plain loop over the task.
"""

from __future__ import annotations

import numpy as np
import pytest

from maxdt_ros.core import metrics
from maxdt_ros.core.env import InProcessEnv, LockstepGroup, SplitEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.pg import bounded_reward, left_box, rollout, rollout_with_eval, task_reward
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system

MSD = "mass_spring_damper"  # start spread (1, 0.5), safe box (10, 5); its LQR stabilises it
ALL = {"actuation_delay": 1, "actuator_lag": 0.03, "sensor_noise": [0.006, 0.005, 0.003, 0.005],
       "disturbance": 0.5, "process_noise": 0.001, "noise_seed": 3}


def _starts(system, n=50, seed=0):
    return system.sample_start(np.random.default_rng(seed), n)


def test_true_states_are_the_plant_driven_by_the_recorded_actions_and_the_noise_is_the_difference():
    """Sensor noise only: the true states are the condition-free task's states under the actions
    the policy took (acting on the noisy readings), bit for bit; observed − true is the sensor
    noise a fresh conditions run draws for those starts."""
    plain = make_system("cart_pole")
    noisy = make_system("cart_pole", sensor_noise=[0.02, 0.01, 0.01, 0.01])
    s0 = _starts(plain, n=8)
    ro = rollout(InProcessEnv(noisy), lqr_policy(noisy, 1.0), s0, None, np.random.default_rng(1))
    assert ro.true_states is not None and ro.true_states.shape == ro.states.shape
    s = s0
    assert np.array_equal(ro.true_states[:, 0], s0)
    for t in range(ro.horizon):
        s = plain.step(s, ro.actions[:, t])
        assert np.array_equal(ro.true_states[:, t + 1], s)
    run = noisy.conditions.runner(plain.state_dim, plain.action_dim, plain.horizon)
    assert np.array_equal(run.reset(s0), ro.states[:, 0])
    for t in range(ro.horizon):
        run.after_step(ro.true_states[:, t + 1])  # no process noise: advances the step only
        assert np.array_equal(run.observe(ro.true_states[:, t + 1]), ro.states[:, t + 1])
    assert not np.array_equal(ro.states, ro.true_states)
    # the learners' numbers are those of the observed states
    assert np.array_equal(ro.rewards, task_reward(InProcessEnv(noisy))(ro.states, ro.actions))


def test_lqr_under_heavy_velocity_noise_succeeds_on_the_true_state_and_fails_on_the_readings():
    """Velocity readings with σ = the start half-width (0.5): the LQR keeps the true state in the
    box and ends in the start region from every start; judged on the readings it fails often."""
    noisy = make_system(MSD, sensor_noise=[0.0, 0.5])
    ev = _starts(noisy)
    ro = rollout(InProcessEnv(noisy), lqr_policy(noisy, 1.0), ev, None, None)
    assert metrics.success(noisy, ro).mean() == 1.0
    assert np.array_equal(metrics.success(noisy, ro), metrics.success(noisy, ro.true_states))
    assert metrics.judged_states(ro) is ro.true_states
    assert metrics.success(noisy, ro.states).mean() <= 0.8


def test_a_policy_blind_to_the_readings_has_the_nominal_true_trajectory():
    """The zero policy ignores the readings, so under any sensor noise its true trajectory is the
    nominal one bit for bit: success 1 as on the ideal plant, while the readings (σ = 5 start
    half-widths) leave the safe box."""
    plain = make_system(MSD)
    noisy = make_system(MSD, sensor_noise=[5.0, 2.5])
    ev = _starts(plain)
    zero = LinearGaussianPolicy.zeros(2, 1, 1.0)
    nominal = rollout(InProcessEnv(plain), zero, ev, None, None)
    ro = rollout(InProcessEnv(noisy), zero, ev, None, None)
    assert np.array_equal(ro.true_states, nominal.states)
    assert metrics.success(plain, nominal).mean() == 1.0 == metrics.success(noisy, ro).mean()
    assert metrics.success(noisy, ro.states).mean() == 0.0
    assert left_box(noisy, ro.states)[:, -1].all() and not left_box(noisy, ro.true_states).any()


def test_fall_counter_counts_the_true_falls_not_the_noisy_readings():
    """LQR with σ = 2 on the velocity readings (the box is ±5): most readings leave the box, the
    true state never does. Through a lock-step member too, and the evaluation tail still not counted."""
    noisy = make_system(MSD, sensor_noise=[0.0, 2.0])
    ev = _starts(noisy, n=5, seed=7)
    starts = _starts(noisy, n=40, seed=1)
    star = lqr_policy(noisy, 1.0)
    plain_ro = rollout(InProcessEnv(noisy), star, starts, None, None)
    assert left_box(noisy, plain_ro.states)[:, -1].mean() >= 0.5
    assert not left_box(noisy, plain_ro.true_states)[:, -1].any()
    group = LockstepGroup(noisy)
    for inner in (InProcessEnv(noisy), group.env()):
        group.join()
        try:
            env = metrics.FallCounter(inner, ev)
            ro = rollout(env, star, starts, None, None)
            assert np.array_equal(ro.states, plain_ro.states) and np.array_equal(ro.true_states, plain_ro.true_states)
            rollout_with_eval(env, star, starts, ev, None, np.random.default_rng(3))
            f = env.falls()
            assert f.size == 80 and not f.any()
        finally:
            group.leave()
    # a falling policy still counts: the zero policy on the cart-pole drops the pole (true state)
    cp = make_system("cart_pole", sensor_noise=[0.02, 0.01, 0.01, 0.01])
    env = metrics.FallCounter(InProcessEnv(cp))
    ro = rollout(env, LinearGaussianPolicy.zeros(4, 1, 1.0), _starts(cp, n=4), None, None)
    assert np.array_equal(env.falls(), left_box(cp, ro.true_states)[:, -1]) and env.falls().all()


@pytest.mark.parametrize("kw", [ALL, {"sensor_noise": ALL["sensor_noise"], "process_noise": 0.002}])
def test_every_in_process_backend_gives_the_same_true_states(kw):
    """In-process, split over 3 workers and as a lock-step member (which keeps process noise
    apart), under every condition at once: the same observed and true states."""
    sys_ = make_system("cart_pole", **kw)
    s0 = _starts(sys_, n=7)
    pol = lqr_policy(sys_, 1.0)
    ref = rollout(InProcessEnv(sys_), pol, s0, 60, np.random.default_rng(5))
    assert ref.true_states is not None and not np.array_equal(ref.true_states, ref.states)
    group = LockstepGroup(sys_)
    group.join()
    try:
        for env in (SplitEnv([InProcessEnv(sys_) for _ in range(3)]), group.env()):
            ro = rollout(env, pol, s0, 60, np.random.default_rng(5))
            assert np.array_equal(ro.states, ref.states) and np.array_equal(ro.true_states, ref.true_states)
            assert np.array_equal(ro.rewards, ref.rewards)
    finally:
        group.leave()
    # the environment itself: the true states of the last reset/step, a copy
    env = InProcessEnv(sys_)
    env.reset(s0)
    t = env.true_states
    t[:] = 0.0
    assert np.array_equal(env.true_states, s0)


def test_training_rows_riding_with_the_evaluation_keep_their_true_states():
    sys_ = make_system("cart_pole", **ALL)
    pol = lqr_policy(sys_, 1.0)
    starts, ev = _starts(sys_, n=5, seed=9), _starts(sys_, n=6, seed=12345)
    train, _ = rollout_with_eval(InProcessEnv(sys_), pol, starts, ev, None, np.random.default_rng(0))
    alone = rollout(InProcessEnv(sys_), pol, starts, None, np.random.default_rng(0))
    assert np.array_equal(train.true_states, alone.true_states) and np.array_equal(train.states, alone.states)


@pytest.mark.parametrize("kw", [{}, {"actuation_delay": 2}, {"disturbance": 0.5}, {"process_noise": 0.001}])
def test_without_sensor_noise_nothing_is_recorded_and_the_numbers_are_a_plain_loop(kw):
    """The returned states are the true ones: no ``true_states`` (memory and speed unchanged),
    success judged on the states. Nominal: states, actions and rewards equal a plain loop over
    the task, bit for bit."""
    sys_ = make_system("cart_pole", **kw)
    s0 = _starts(sys_, n=6)
    pol = lqr_policy(sys_, 1.0)
    env = InProcessEnv(sys_)
    ro = rollout(env, pol, s0, None, np.random.default_rng(2), bounded_reward(env))
    assert ro.true_states is None and env.true_states is None
    assert metrics.judged_states(ro) is ro.states
    assert np.array_equal(metrics.success(sys_, ro), metrics.success(sys_, ro.states))
    if kw:
        return
    rng = np.random.default_rng(2)
    s, states, actions = s0, [s0], []
    for _ in range(sys_.horizon):
        a = pol.sample(s, rng)
        s = sys_.step(s, a)
        actions.append(a)
        states.append(s)
    states, actions = np.stack(states, axis=1), np.stack(actions, axis=1)
    assert np.array_equal(ro.states, states) and np.array_equal(ro.actions, actions)
    quad = sys_.reward(states[:, :-1].reshape(-1, 4), actions.reshape(-1, 1)).reshape(6, -1)
    assert np.array_equal(ro.rewards, quad)  # the LQR never nears the box: the bounded reward is the quadratic one
    assert np.array_equal(ro.returns, quad.mean(axis=1))


def test_a_suite_row_records_success_on_the_true_state():
    from maxdt_ros.experiments.suite import _row_record

    noisy = make_system(MSD, sensor_noise=[0.0, 0.5])
    ev = _starts(noisy)
    star, zero = lqr_policy(noisy, 1.0), LinearGaussianPolicy.zeros(2, 1, 1.0)
    rec = _row_record(metrics.FallCounter(InProcessEnv(noisy), ev), [-1.0, -0.5], 0, 10, ev, zero, star)
    observed = metrics.success(noisy, rollout(InProcessEnv(noisy), star, ev, None, None).states).mean()
    assert rec["success"] == [1.0, 1.0] and observed < 1.0
