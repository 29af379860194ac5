"""Three-link cart-pole: a serial chain of three rods hinged on a cart, balanced upright by one
horizontal force on the cart.

Link model. Link i (i = 1, 2, 3; 1 is hinged on the cart) is a uniform rod of mass m_i and
length L_i: centre of mass at L_i/2 from its lower joint, inertia m_i L_i²/12 about the centre.
Every angle θ_i is *absolute*, measured from the upward vertical (θ = 0: all links up; positive
θ tips the link towards +x). Joint positions: p_0 = (x, 0), p_i = p_{i-1} + L_i (sinθ_i, cosθ_i).

Lagrangian with q = (x, θ1, θ2, θ3). With h_j = m_j L_j/2 + L_j Σ_{i>j} m_i (first moment of the
chain about joint j) and g_jj = m_j L_j²/3 + L_j² Σ_{i>j} m_i, g_jk = g_kj = L_j h_k (j < k):

    T = ½ (m_c + Σ m_i) ẋ² + ẋ Σ_j h_j cosθ_j θ̇_j + ½ Σ_jk g_jk cos(θ_j − θ_k) θ̇_j θ̇_k
    V = g Σ_j h_j cosθ_j

and the Euler–Lagrange equations M(q) q̈ = τ(q, q̇, F):

    (m_c + Σ m_i) ẍ + Σ_j h_j cosθ_j θ̈_j             = F − μ_c ẋ + Σ_j h_j sinθ_j θ̇_j²
    h_j cosθ_j ẍ + Σ_k g_jk cos(θ_j − θ_k) θ̈_k       = g h_j sinθ_j − Σ_k g_jk sin(θ_j − θ_k) θ̇_k² + τ_j

τ_j is viscous joint friction on the *relative* joint rates ω_1 = θ̇1, ω_2 = θ̇2 − θ̇1,
ω_3 = θ̇3 − θ̇2 (dissipation ½ μ_j Σ ω_j²); cart friction acts on ẋ. Both default to 0, so the
default system conserves T + V under zero force.

Defaults are chosen (not from a published rig): a 1 kg cart like the cart-pole's, links
0.3/0.2/0.1 kg and 0.5/0.4/0.3 m, heavier and longer at the bottom, g = 9.81 m/s². With these
the upright equilibrium is controllable from the cart force (equal links are too); its fastest unstable mode is about
13.8 1/s, so the start spread is small: a linear policy balances the chain, it cannot swing it
up.
"""

from __future__ import annotations

import numpy as np

from .base import System


class ThreeLinkCartPole(System):
    name = "three_link_cart_pole"
    state_names = (
        "x", "x_dot", "theta1", "theta1_dot", "theta2", "theta2_dot", "theta3", "theta3_dot"
    )
    angle_indices = (2, 4, 6)
    action_names = ("force",)
    parameter_defaults = {
        "cart_mass": 1.0,
        "link1_mass": 0.3,
        "link2_mass": 0.2,
        "link3_mass": 0.1,
        "link1_length": 0.5,
        "link2_length": 0.4,
        "link3_length": 0.3,
        "gravity": 9.81,
        "cart_friction": 0.0,
        "joint_friction": 0.0,
    }
    positive_parameters = frozenset(
        {"cart_mass", "link1_mass", "link2_mass", "link3_mass",
         "link1_length", "link2_length", "link3_length"}
    )
    nonnegative_parameters = frozenset({"gravity", "cart_friction", "joint_friction"})
    # 0.01 s control step, four RK4 sub-steps (h = 2.5 ms). Near upright every mode is slow
    # (|λ| < 14 1/s); h is set by the fast whipping of the light top link once the chain falls
    # (rates up to ~70 rad/s): with h = 2.5 ms a 10 s free fall keeps energy to ~3e-4 of g Σ h_j,
    # with h = 5 ms only to ~2e-2.
    default_dt = 0.01
    default_substeps = 4
    default_horizon = 300
    default_Q = (1.0, 0.1, 10.0, 0.1, 10.0, 0.1, 10.0, 0.1)
    default_R = (0.001,)
    default_start_spread = (0.05, 0.05, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02)
    default_action_limit = (50.0,)

    def _chain(self):
        """Constant coefficients h (3,) and g (3, 3) of the chain (see module docstring)."""
        p = self.params
        m = np.array([p["link1_mass"], p["link2_mass"], p["link3_mass"]])
        L = np.array([p["link1_length"], p["link2_length"], p["link3_length"]])
        above = np.array([m[1] + m[2], m[2], 0.0])  # mass carried above joint j
        h = m * L / 2.0 + L * above
        g = np.empty((3, 3))
        for j in range(3):
            g[j, j] = m[j] * L[j] ** 2 / 3.0 + L[j] ** 2 * above[j]
            for k in range(j + 1, 3):
                g[j, k] = g[k, j] = L[j] * h[k]
        return m, h, g

    def mass_matrix(self, s) -> np.ndarray:
        """M(q) for a batch of states: (n, 8) -> (n, 4, 4)."""
        s = np.asarray(s, dtype=np.float64)
        th = s[:, 2::2]
        return self._mass_matrix(np.cos(th), np.sin(th))

    def _mass_matrix(self, c, sn):
        m, h, g = self._chain()
        M = np.empty((c.shape[0], 4, 4))
        M[:, 0, 0] = self.params["cart_mass"] + m.sum()
        M[:, 0, 1:] = h * c
        M[:, 1:, 0] = M[:, 0, 1:]
        # cos(θ_j − θ_k) = c_j c_k + s_j s_k
        M[:, 1:, 1:] = g * (c[:, :, None] * c[:, None, :] + sn[:, :, None] * sn[:, None, :])
        return M

    def derivatives(self, s, a):
        p = self.params
        _, h, g = self._chain()
        n = s.shape[0]
        th, thd = s[:, 2::2], s[:, 3::2]
        c, sn = np.cos(th), np.sin(th)
        M = self._mass_matrix(c, sn)
        thd2 = thd * thd
        rhs = np.empty((n, 4))
        rhs[:, 0] = a[:, 0] - p["cart_friction"] * s[:, 1] + (h * sn * thd2).sum(axis=1)
        # sin(θ_j − θ_k) = s_j c_k − c_j s_k
        sin_diff = sn[:, :, None] * c[:, None, :] - c[:, :, None] * sn[:, None, :]
        rhs[:, 1:] = p["gravity"] * h * sn - ((g * sin_diff) @ thd2[:, :, None])[:, :, 0]
        mu = p["joint_friction"]
        if mu:
            w = np.diff(thd, axis=1, prepend=0.0)  # relative joint rates ω_1..ω_3
            rhs[:, 1:] -= mu * (w - np.concatenate([w[:, 1:], np.zeros((n, 1))], axis=1))
        qdd = np.linalg.solve(M, rhs[:, :, None])[:, :, 0]
        out = np.empty_like(s)
        out[:, 0::2] = s[:, 1::2]
        out[:, 1::2] = qdd
        return out

    def energy(self, s) -> np.ndarray:
        """Total mechanical energy T + V (potential zero at the cart's hinge height)."""
        s = np.asarray(s, dtype=np.float64)
        _, h, _ = self._chain()
        qd = s[:, 1::2]
        M = self.mass_matrix(s)
        ke = 0.5 * np.einsum("ni,nij,nj->n", qd, M, qd)
        return ke + self.params["gravity"] * (h * np.cos(s[:, 2::2])).sum(axis=1)
