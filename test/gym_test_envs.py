"""gymnasium environments for the tests (test/test_gym_env.py); importing this module registers
``gym_test_envs:ContinuousCartPole-v0`` (gymnasium's "module:id" form imports it), so a task file's
``gym: {id: gym_test_envs:ContinuousCartPole-v0}`` names it in a subprocess too (PYTHONPATH=test)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from maxdt_ros.core.systems import make_system


class ContinuousCartPole(gym.Env):
    """A cart-pole with a continuous force (gymnasium's CartPole-v1 has a discrete one): the package's
    physics with other masses, its hinge counted the other way (obs θ = −θ, θ̇ = −θ̇), a ``dt`` and a
    ``state``, and noise only in ``reset`` (from its own seeded generator)."""

    metadata = {"render_modes": []}

    def __init__(self, params=None, hinge_sign=-1.0, dt=0.02):
        self.physics = make_system("cart_pole", params=params or {}, dt=dt)
        self.dt = dt
        self.signs = np.array([1.0, 1.0, hinge_sign, hinge_sign])
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = gym.spaces.Box(-30.0, 30.0, (1,), np.float64)
        self.state = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.05, 0.05, 4)
        return self.state.copy(), {}

    def step(self, action):
        phys = self.state * self.signs
        phys = self.physics.step(phys[None, :], np.asarray(action, float)[None, :])[0]
        self.state = phys * self.signs
        return self.state.copy(), 0.0, bool(abs(phys[2]) > 0.5), False, {}


gym.register("ContinuousCartPole-v0", entry_point=ContinuousCartPole)
