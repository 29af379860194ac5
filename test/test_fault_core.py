"""Fault tolerance in the core (no ROS): K-way split environments, a lost rollout repeated with the
generator restored, and policy-gradient / Algorithm 1 runs resumed from a JSON checkpoint. Each
gives the fault-free, uninterrupted numbers bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from maxdt_ros.core.env import EnvUnavailable, InProcessEnv, SplitEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.pg import PGConfig, PGResult, policy_gradient, rollout
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import TransferConfig, initialise_target, learn_mapping, rng_streams, sample_traces


def _same(a: PGResult, b: PGResult) -> None:
    assert len(a.thetas) == len(b.thetas)
    for x, y in zip(a.thetas, b.thetas):
        assert np.array_equal(x, y)
    assert a.mean_returns == b.mean_returns and a.std_returns == b.std_returns
    assert a.eval_returns == b.eval_returns
    assert np.array_equal(a.policy.theta, b.policy.theta)


class Flaky:
    """An in-process env that loses its episode at the given global step numbers (like a killed
    simulator), and comes back when asked to recover."""

    def __init__(self, system, fail_at=(), max_retries=3):
        self.env = InProcessEnv(system)
        self.system = system
        self.fail_at = set(fail_at)
        self.steps = 0
        self.lost = 0
        self.max_retries = max_retries

    def reset(self, s):
        return self.env.reset(s)

    def step(self, a):
        self.steps += 1
        if self.steps in self.fail_at:
            self.lost += 1
            raise EnvUnavailable(f"lost at step {self.steps}")
        return self.env.step(a)

    def recover(self, exc, attempt):
        return attempt <= self.max_retries


@pytest.mark.parametrize("name", ["mass_spring_damper", "cart_pole", "three_link_cart_pole", "quadrotor"])
def test_split_env_gives_the_same_numbers_for_every_k(name):
    system = make_system(name)
    starts = system.sample_start(np.random.default_rng(1), 10)
    rng = np.random.default_rng(2)
    actions = [rng.uniform(-1.2, 1.2, (10, system.action_dim)) * system.action_limit for _ in range(25)]
    ref = InProcessEnv(system)
    expected = [ref.reset(starts)] + [ref.step(a) for a in actions]
    for k in (1, 2, 3, 4, 12):  # 12 > n: only the first 10 environments are used
        env = SplitEnv([InProcessEnv(system) for _ in range(k)])
        got = [env.reset(starts)] + [env.step(a) for a in actions]
        for x, y in zip(got, expected):
            assert np.array_equal(x, y), k


def test_policy_gradient_over_k_workers_equals_one():
    system = make_system("mass_spring_damper", params={"mass": 2.0})
    cfg = PGConfig(iterations=4, rollouts=7, step_size=0.3, horizon=30)
    pol = LinearGaussianPolicy.random(2, 1, 1.0, np.random.default_rng(0))
    ev = system.sample_start(np.random.default_rng(5), 5)
    ref = policy_gradient(InProcessEnv(system), pol, cfg, np.random.default_rng(3), eval_starts=ev)
    for k in (2, 3, 4):
        res = policy_gradient(SplitEnv([InProcessEnv(system) for _ in range(k)]), pol, cfg,
                              np.random.default_rng(3), eval_starts=ev)
        _same(res, ref)


def test_split_env_refuses_different_tasks_and_bad_shapes():
    with pytest.raises(ValueError, match="environment 1 simulates"):
        SplitEnv([InProcessEnv(make_system("cart_pole")), InProcessEnv(make_system("cart_pole", params={"pole_mass": 0.2}))])
    env = SplitEnv([InProcessEnv(make_system("cart_pole")) for _ in range(2)])
    with pytest.raises(ValueError, match="expected shape"):
        env.reset(np.zeros((3, 2)))
    env.reset(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="batch of 3"):
        env.step(np.zeros((2, 1)))


def test_a_lost_rollout_is_repeated_with_the_generator_restored():
    system = make_system("cart_pole")
    cfg = PGConfig(iterations=5, rollouts=6, step_size=0.5, horizon=40)
    pol = LinearGaussianPolicy.zeros(4, 1, 2.0)
    ev = system.sample_start(np.random.default_rng(9), 4)
    ref = policy_gradient(InProcessEnv(system), pol, cfg, np.random.default_rng(11), eval_starts=ev)
    # lost in the middle of training rollouts (the evaluation rides along them), twice in a row, in
    # the final evaluation, and in a K=3 split
    flaky = Flaky(system, fail_at={17, 100, 101, 150, 265})
    res = policy_gradient(flaky, pol, cfg, np.random.default_rng(11), eval_starts=ev)
    assert flaky.lost == 5
    _same(res, ref)
    parts = [InProcessEnv(system), Flaky(system, fail_at={30, 31, 200}), InProcessEnv(system)]
    res = policy_gradient(SplitEnv(parts), pol, cfg, np.random.default_rng(11), eval_starts=ev)
    assert parts[1].lost == 3
    _same(res, ref)


def test_recovery_is_bounded():
    system = make_system("mass_spring_damper")
    flaky = Flaky(system, fail_at=set(range(1, 100)), max_retries=2)
    with pytest.raises(EnvUnavailable, match="lost at step 3"):
        rollout(flaky, lqr_policy(system, 1.0), np.zeros((2, 2)), 10, np.random.default_rng(0))
    assert flaky.lost == 3  # two repeats, then the third loss is final
    with pytest.raises(EnvUnavailable):  # without recover(): no repeat at all
        rollout(SplitEnv([Flaky(system, fail_at={1}, max_retries=0)]), lqr_policy(system, 1.0), np.zeros((2, 2)), 5)


def _checkpoints(result_box, rng):
    """A callback saving (PG checkpoint, generator state) after every iteration, through JSON."""
    def cb(it, res):
        result_box.append(json.loads(json.dumps({"pg": res.checkpoint(), "rng": rng.bit_generator.state})))
    return cb


@pytest.mark.parametrize("decay", [0.0, 0.3])
def test_policy_gradient_resumed_from_a_checkpoint_equals_the_uninterrupted_run(decay):
    system = make_system("cart_pole")
    cfg = PGConfig(iterations=6, rollouts=8, step_size=0.4, horizon=30, step_decay=decay)
    pol = LinearGaussianPolicy.random(4, 1, 1.5, np.random.default_rng(4))
    ev = system.sample_start(np.random.default_rng(6), 3)
    rng = np.random.default_rng(21)
    box: list = []
    ref = policy_gradient(InProcessEnv(system), pol, cfg, rng, eval_starts=ev, callback=_checkpoints(box, rng))
    assert len(box) == cfg.iterations
    for at in (0, 3, cfg.iterations - 1):  # after the first, a middle and the last iteration
        g = np.random.default_rng()
        g.bit_generator.state = box[at]["rng"]
        res = policy_gradient(InProcessEnv(system), LinearGaussianPolicy.zeros(4, 1, 9.0), cfg, g, eval_starts=ev,
                              resume=PGResult.from_checkpoint(box[at]["pg"]))
        _same(res, ref)
    with pytest.raises(ValueError, match="inconsistent checkpoint"):
        policy_gradient(InProcessEnv(system), pol, cfg, rng, resume=PGResult.from_checkpoint(box[2]["pg"]))


def test_algorithm1_tracking_phase_resumed_in_a_later_stage_equals_the_uninterrupted_run():
    ssys, tsys = make_system("mass_spring_damper"), make_system("mass_spring_damper", params={"mass": 2.0})
    cfg = TransferConfig(n_source=4, n_target=3, m=3, init_repeats=2, init_horizons=(10, 20), aligner="uma",
                         init=PGConfig(iterations=3, rollouts=2, step_size=0.3))
    rngs = rng_streams(5)
    pi_s = lqr_policy(ssys, 1.0)
    rand = LinearGaussianPolicy.random(2, 1, cfg.sigma, rngs["random_init"])
    src = sample_traces(InProcessEnv(ssys), pi_s, cfg.n_source, rngs["source_traces"], 20)
    tgt = sample_traces(InProcessEnv(tsys), rand, cfg.n_target, rngs["target_traces"], 20)
    mapping = learn_mapping(src.states, tgt.states, cfg, ssys, tsys)
    starts = tsys.sample_start(rngs["start_states"], cfg.m)
    rng = rngs["init"]
    saved: list = []
    theta0, hist, refl = initialise_target(InProcessEnv(tsys), InProcessEnv(ssys), pi_s, mapping, rand, cfg, rng, starts,
                                           checkpoint=lambda st: saved.append(json.loads(json.dumps(
                                               {"state": st, "rng": rng.bit_generator.state}))))
    assert len(saved) == 6 and [s["state"]["stage"] for s in saved] == [0, 0, 0, 1, 1, 1]
    for at in (1, 2, 4):
        g = np.random.default_rng()
        g.bit_generator.state = saved[at]["rng"]
        t2, h2, r2 = initialise_target(InProcessEnv(tsys), InProcessEnv(ssys), pi_s, mapping, rand, cfg, g, starts,
                                       resume=saved[at]["state"])
        assert np.array_equal(t2.theta, theta0.theta) and np.array_equal(r2, refl)
        assert h2.mean_returns == hist.mean_returns
        assert all(np.array_equal(a, b) for a, b in zip(h2.thetas, hist.thetas)) and len(h2.thetas) == len(hist.thetas)


def test_a_signal_that_surfaces_as_another_exception_is_still_an_interruption():
    """A SIGTERM whose KeyboardInterrupt is raised while rclpy's C++ code calls back into Python
    (converting a taken message) reaches the node as a RuntimeError: run_node (deferred signals,
    as the learner runs) must still call that an interruption (exit 0, no traceback), not a failure."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent('''
        import os, signal, sys
        from maxdt_ros.ros.nodes import run_node, signal_received

        class Node:
            def run(self):
                try:
                    os.kill(os.getpid(), signal.SIGTERM)
                    for _ in range(10 ** 7):  # the handler runs between bytecodes
                        pass
                except KeyboardInterrupt:
                    assert signal_received() == "SIGTERM"
                    raise RuntimeError("Unable to convert call argument '0' to Python object") from None
                return 3

            def destroy_node(self):
                pass

        sys.exit(run_node(Node, [], prog="fake", deferred_signals=True))
    ''')
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "fake: interrupted (SIGTERM, surfaced as RuntimeError): exiting" in proc.stderr
    assert "Traceback" not in proc.stderr
