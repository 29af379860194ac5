"""Mass-spring-damper: ``M ẍ = -K x - b ẋ + F``. Linear, so LQR is its exact optimum."""

from __future__ import annotations

import numpy as np

from .base import System


class MassSpringDamper(System):
    """A mass on a spring with viscous damping, pushed by one force.

    Defaults are textbook-sized values (M = 1 kg, K = 1 N/m, b = 0.5 N s/m): an under-damped
    oscillator with a period near 2π s (6.4 s), so the default 5 s episode (100 steps of 0.05 s)
    shows most of one period. A goal other than x = 0 needs a holding force F = K x, which
    :func:`maxdt_ros.core.lqr.lqr` adds as feed-forward.
    """

    name = "mass_spring_damper"
    state_names = ("x", "x_dot")
    action_names = ("force",)
    parameter_defaults = {"mass": 1.0, "spring": 1.0, "damping": 0.5}
    positive_parameters = frozenset({"mass"})
    nonnegative_parameters = frozenset({"spring", "damping"})
    default_dt = 0.05
    default_horizon = 100
    default_Q = (1.0, 0.1)
    default_R = (0.01,)
    default_start_spread = (1.0, 0.5)
    default_action_limit = (20.0,)

    def derivatives(self, s, a):
        p = self.params
        x, v = s[:, 0], s[:, 1]
        acc = (-p["spring"] * x - p["damping"] * v + a[:, 0]) / p["mass"]
        return np.stack([v, acc], axis=1)
