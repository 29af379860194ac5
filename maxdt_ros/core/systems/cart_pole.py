"""Cart-pole: a uniform rod hinged on a cart, θ = 0 upright, one horizontal force on the cart.

Equations from the Lagrangian with generalised coordinates (x, θ); the pole is a uniform rod of
mass m_p and half-length l (inertia m_p l²/3 about its centre):

    (m_c + m_p) ẍ + m_p l cosθ θ̈ − m_p l sinθ θ̇² = F − μ_c ẋ
    m_p l cosθ ẍ + (4/3) m_p l² θ̈ − m_p g l sinθ = − μ_p θ̇

solved for (ẍ, θ̈) as a 2×2 linear system. Defaults are Barto, Sutton & Anderson (1983):
m_c = 1 kg, m_p = 0.1 kg, l = 0.5 m, g = 9.8 m/s²; friction is zero by default.
"""

from __future__ import annotations

import numpy as np

from .base import System


class CartPole(System):
    name = "cart_pole"
    state_names = ("x", "x_dot", "theta", "theta_dot")
    angle_indices = (2,)
    action_names = ("force",)
    parameter_defaults = {
        "cart_mass": 1.0,
        "pole_mass": 0.1,
        "pole_half_length": 0.5,
        "gravity": 9.8,
        "cart_friction": 0.0,
        "pole_friction": 0.0,
    }
    positive_parameters = frozenset({"cart_mass", "pole_mass", "pole_half_length"})
    nonnegative_parameters = frozenset({"gravity", "cart_friction", "pole_friction"})
    default_dt = 0.02
    default_horizon = 150
    default_Q = (1.0, 0.1, 10.0, 0.1)
    default_R = (0.01,)
    default_start_spread = (0.2, 0.1, 0.1, 0.1)
    default_action_limit = (30.0,)

    def derivatives(self, s, a):
        p = self.params
        mc, mp, l, g = p["cart_mass"], p["pole_mass"], p["pole_half_length"], p["gravity"]
        xd, th, thd = s[:, 1], s[:, 2], s[:, 3]
        c, sn = np.cos(th), np.sin(th)
        m11 = mc + mp
        m12 = mp * l * c
        m22 = (4.0 / 3.0) * mp * l * l
        r1 = a[:, 0] - p["cart_friction"] * xd + mp * l * sn * thd * thd
        r2 = mp * g * l * sn - p["pole_friction"] * thd
        det = m11 * m22 - m12 * m12
        xdd = (m22 * r1 - m12 * r2) / det
        thdd = (m11 * r2 - m12 * r1) / det
        return np.stack([xd, xdd, thd, thdd], axis=1)

    def energy(self, s) -> np.ndarray:
        """Total mechanical energy (kinetic + potential, zero at the pivot height)."""
        p = self.params
        mc, mp, l, g = p["cart_mass"], p["pole_mass"], p["pole_half_length"], p["gravity"]
        xd, th, thd = s[:, 1], s[:, 2], s[:, 3]
        ke = 0.5 * (mc + mp) * xd**2 + mp * l * np.cos(th) * xd * thd + (2.0 / 3.0) * mp * l * l * thd**2
        return ke + mp * g * l * np.cos(th)
