"""gymnasium environments as tasks (maxdt_ros.core.gym_env): the adapter equals the in-process simulator
bit for bit on an environment of the package's own physics, steps a classic-control environment as the
environment itself does, is deterministic per seed, refuses what does not fit, and a cart-pole
environment of its own conventions is a target: its traces aligned against the package's cart-pole
give a policy that balances it."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="gymnasium is not installed (the extra `gym`)")

from gym_test_envs import ContinuousCartPole  # noqa: E402

from maxdt_ros.core.align import Traces  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.gym_env import GymEnv, gym_env  # noqa: E402
from maxdt_ros.core.lqr import lqr_policy  # noqa: E402
from maxdt_ros.core.pg import bounded_reward, evaluate, rollout  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.systems.task_file import task_document, task_from_dict  # noqa: E402
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, rng_streams, sample_traces, start_policy  # noqa: E402


def _task(**over):
    return task_from_dict({**task_document(make_system("cart_pole")), **over})


def test_an_environment_of_the_package_physics_equals_the_in_process_simulator_bit_for_bit():
    cp = make_system("cart_pole")
    env = GymEnv(lambda: ContinuousCartPole(hinge_sign=1.0), _task(), seed=3)
    pol = lqr_policy(cp, 0.5)
    starts = cp.sample_start(np.random.default_rng(1), 7)
    a = rollout(env, pol, starts, 60, np.random.default_rng(2))
    b = rollout(InProcessEnv(cp), pol, starts, 60, np.random.default_rng(2))
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert len(env.envs) == 7 and env.env_steps == 7 * 60
    reward = bounded_reward(InProcessEnv(cp))
    assert evaluate(env, pol, starts, reward_fn=reward) == evaluate(InProcessEnv(cp), pol, starts, reward_fn=reward)


def test_a_classic_control_environment_steps_as_the_environment_itself():
    env = gym_env({"name": "mountain_car", "gym": {"id": "MountainCarContinuous-v0"},
                   "state_names": ["position", "velocity"], "action_names": ["force"], "dt": 1.0,
                   "goal": [-0.5236, 0.0], "Q": [1.0, 10.0], "R": [0.1], "start_spread": [0.1, 0.01]}, seed=0)
    assert env.system.action_limit.tolist() == [1.0]  # from the Box
    starts = np.array([[-0.5, 0.0], [-0.3, 0.01], [-0.9, -0.02]])
    acts = np.array([[0.5], [-2.0], [1.0]])  # -2 saturated to the Box's -1
    got = env.step(acts) if env.reset(starts) is not None else None
    for s, a, g in zip(starts, acts, got):
        ref = gym.make("MountainCarContinuous-v0")
        ref.reset(seed=0)
        ref.unwrapped.state = s.copy()  # (after reset the state is float64)
        obs, *_ = ref.step(np.clip(a, -1, 1).astype(np.float32))
        np.testing.assert_array_equal(g, obs.astype(np.float64))
    pol = LinearGaussianPolicy.zeros(2, 1, 0.3, "state_bias")
    runs = [sample_traces(gym_env({"gym": "MountainCarContinuous-v0", "state_names": ["position", "velocity"],
                                   "action_names": ["force"], "dt": 1.0, "Q": [1, 1], "R": [1],
                                   "start_spread": [0.1, 0.01]}, seed=5), pol, 4, np.random.default_rng(9), 30)
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0].states, runs[1].states)
    assert np.isfinite(runs[0].states).all()


def test_copies_are_seeded_from_the_config_seed():
    def draws(seed):
        env = GymEnv(lambda: ContinuousCartPole(), _task(), seed=seed)
        env.reset(np.zeros((3, 4)))
        return [float(e.unwrapped.np_random.random()) for e in env.envs]

    assert draws(11) == draws(11)
    assert draws(11) != draws(12) and len(set(draws(11))) == 3


@pytest.mark.parametrize("make, task, message", [
    (lambda: ContinuousCartPole(dt=0.01), {}, "the environment steps dt = 0.01 s, the task cart_pole says dt = 0.02"),
    (lambda: ContinuousCartPole(), {"state_names": ["x", "x_dot", "theta"], "Q": [1, 1, 1],
                                    "start_spread": [1, 1, 1], "goal": [0, 0, 0], "angles": ["theta"]},
     "observations have 4 values, the task cart_pole has 3 states"),
    (lambda: gym.make("CartPole-v1"), {}, "the action space must be a 1-d Box"),
])
def test_environments_that_do_not_fit_the_task_are_refused(make, task, message):
    with pytest.raises(ValueError, match=message):
        GymEnv(make, _task(**task))


def test_a_cart_pole_environment_of_its_own_conventions_is_a_target():
    cp = make_system("cart_pole")
    pi = lqr_policy(cp, 1.0)
    streams = rng_streams(1000)
    src = sample_traces(InProcessEnv(cp), pi, 20, streams["source_traces"], 50)
    params = {"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6}
    env = GymEnv(lambda: ContinuousCartPole(params), _task(), seed=1000)
    tr = sample_traces(env, LinearGaussianPolicy.zeros(4, 1, 3.0, "state_bias"), 30, streams["target_traces"], 25)
    cfg = TransferConfig(aligner={"name": "dynamics"})
    mapping = learn_mapping(Traces(src.states, src.actions, dt=cp.dt), Traces(tr.states, tr.actions, dt=0.02), cfg,
                            cp, env.system, source_policy=pi)
    assert mapping.chi_s[2, 2] < 0 < mapping.chi_s[0, 0]  # the hinge counted the other way
    pol = start_policy("mapped", cfg, env.system, LinearGaussianPolicy.zeros(4, 1, 1.0, "state_bias"),
                       source_policy=pi, mapping=mapping, source_system=cp)
    # the environment's own LQR: the physical system's, in the environment's coordinates
    own = lqr_policy(make_system("cart_pole", params=params), 1.0)
    signs = np.array([1.0, 1.0, -1.0, -1.0])
    own = LinearGaussianPolicy(np.vstack([own.theta[:4] * signs[:, None], own.theta[4:]]), own.sigma, own.features)
    starts = env.system.sample_start(np.random.default_rng(5), 20)
    ratio = evaluate(env, pol, starts) / evaluate(env, own, starts)
    ro = rollout(env, pol, starts, 150, None)
    print({"ratio_to_env_lqr": ratio, "max_abs_theta": float(np.abs(ro.states[:, :, 2]).max())})
    assert np.abs(ro.states[:, :, 2]).max() < 0.5 and ratio < 2.0


def test_maxdt_align_takes_a_gymnasium_environment_as_the_target(tmp_path):
    """The documented path: a task file naming the environment, ``maxdt align --target-gym``; no bag."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    import yaml

    from maxdt_ros.core.policy_file import load_policy

    repo = Path(__file__).resolve().parents[1]
    doc = {**task_document(make_system("cart_pole")),
           "gym": {"id": "gym_test_envs:ContinuousCartPole-v0",
                   "kwargs": {"params": {"cart_mass": 1.3, "pole_mass": 0.25, "pole_half_length": 0.6}}}}
    (tmp_path / "task.yaml").write_text(yaml.safe_dump(doc))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(repo / "test"), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "maxdt_ros.cli", "align", "--config", "config/experiments/cp_to_cp.yaml",
           "--target-gym", str(tmp_path / "task.yaml"), "--n-target", "30", "--seed", "1000",
           "--out", str(tmp_path / "m.npz"), "--policy-out", str(tmp_path / "p.json")]
    runs = []
    for _ in range(2):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=repo, env=env)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert runs[0] == runs[1]  # deterministic per seed
    s = runs[0]
    assert s["traces"] == 30 and s["target_system"] == "cart_pole" and s["return"] > s["return_zero_policy"]
    policy, d = load_policy(tmp_path / "p.json")
    assert policy.theta.shape == (5, 1) and d["metadata"]["gym"] == "gym_test_envs:ContinuousCartPole-v0"
    print(json.dumps({"return": s["return"], "return_zero_policy": s["return_zero_policy"]}))
    bad = subprocess.run(cmd[:-4] + ["--target-bag", "x", "--out", "m.npz"], capture_output=True, text=True,
                         timeout=120, cwd=repo, env=env)
    assert bad.returncode == 2 and "drop --target-bag" in bad.stderr and "Traceback" not in bad.stderr
