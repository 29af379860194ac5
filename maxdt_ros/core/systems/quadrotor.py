"""Quadrotor attitude: roll, pitch, yaw and their rates, driven by four rotor forces.

Model: the attitude part of Bouabdallah's OS4 model (S. Bouabdallah, "Design and control of
quadrotors with application to autonomous flying", PhD thesis, EPFL, 2007; S. Bouabdallah and
R. Siegwart, ICRA 2005), i.e. Euler's rigid-body equations with the rotors' gyroscopic torque:

    φ̈ = θ̇ψ̇ (I_y − I_z)/I_x + (J_r/I_x) θ̇ Ω_r + (l/I_x) U2
    θ̈ = φ̇ψ̇ (I_z − I_x)/I_y − (J_r/I_y) φ̇ Ω_r + (l/I_y) U3
    ψ̈ = φ̇θ̇ (I_x − I_y)/I_z + U4/I_z

    U2 = b(Ω4² − Ω2²),  U3 = b(Ω3² − Ω1²),  U4 = d(Ω2² + Ω4² − Ω1² − Ω3²),
    Ω_r = Ω2 + Ω4 − Ω1 − Ω3.

Conventions (every sign above follows from them; the test suite re-derives the torques from
this geometry). Body frame: x forward, y left, z up (thrust along +z); angles are right-handed
about x (roll φ), y (pitch θ), z (yaw ψ). Rotor 1 is at +x (front), 2 at −y (right), 3 at −x
(rear), 4 at +y (left), each at distance l = ``arm_length``. Rotors 1 and 3 spin
counter-clockwise seen from above (angular velocity +z), 2 and 4 clockwise (−z), so the rotors'
angular momentum is −J_r Ω_r ẑ and the drag reaction on the body is U4 ẑ as above. With this
momentum, the gyroscopic torque −ω × (−J_r Ω_r ẑ) = J_r Ω_r (q, −p, 0) gives the +/− signs of the
Ω_r terms (+ in φ̈, − in θ̈), the pattern usually quoted from Bouabdallah & Siegwart (2005); the
original text was not at hand to check. Flipping every spin direction flips both the Ω_r terms
and U4, so the Ω_r signs and U4 cannot be chosen independently. The rotor-acceleration torque
J_r Ω̇_r is neglected, as in the source.

Rates: the state holds Euler-angle rates (φ̇, θ̇, ψ̇), and, as in Bouabdallah's model, they are
identified with the body rates (p, q, r) in the dynamics — the small-angle approximation, exact at
level attitude and accurate near hover, which is where a linear stabilising policy works. What a
sensor would measure is still the body rate: the simulator node's sensor_msgs/Imu converts the
Euler rates with the ZYX kinematics (:func:`maxdt_ros.ros.nodes.simulator.body_rates`).

Attitude only: there is no position, velocity or altitude state; the total thrust is held at hover
by construction, so equal actions on all four rotors change nothing and only differences torque
the body. The angles' dynamics do not depend on the angles (``angle_indices``: a free-running
simulator wraps them to [-π, π)).

Actions are deviations from hover thrust: F_i = F_hover + a_i with F_hover = m g / 4, so a = 0 is
hover and the zero state is an equilibrium. Rotor speeds are Ω_i = sqrt(max(F_i, 0)/b). The
action limit must not exceed F_hover, so saturated actions never ask for negative thrust.

Default parameters are the OS4 values of Bouabdallah (2007) / Bouabdallah, Murrieri & Siegwart
(ICRA 2004), as quoted in this project's design notes (not re-read from the originals):
m = 0.52 kg, l = 0.232 m, I_x = I_y = 6.228e-3 kg m², I_z = 1.121e-2 kg m², J_r = 6.01e-5 kg m²,
b = 3.13e-5 N s², d = 7.5e-7 N m s², g = 9.81 m/s².
"""

from __future__ import annotations

import numpy as np

from .base import System


class Quadrotor(System):
    name = "quadrotor"
    state_names = ("roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate")
    angle_indices = (0, 1, 2)
    action_names = ("force1", "force2", "force3", "force4")
    parameter_defaults = {
        "mass": 0.52,  # kg, OS4 (Bouabdallah 2007)
        "arm_length": 0.232,  # m, rotor to centre of mass, OS4
        "inertia_x": 6.228e-3,  # kg m², OS4
        "inertia_y": 6.228e-3,  # kg m², OS4
        "inertia_z": 1.121e-2,  # kg m², OS4
        "rotor_inertia": 6.01e-5,  # kg m², J_r, OS4 (rotor + motor)
        "thrust_factor": 3.13e-5,  # N s², b, OS4
        "drag_factor": 7.5e-7,  # N m s², d, OS4
        "gravity": 9.81,  # m/s²
    }
    positive_parameters = frozenset(
        {"mass", "arm_length", "inertia_x", "inertia_y", "inertia_z", "thrust_factor",
         "drag_factor", "gravity"}
    )
    nonnegative_parameters = frozenset({"rotor_inertia"})
    # 0.02 s and 150 steps, like the cart-pole it is transferred from; hover attitude modes are
    # double integrators, well resolved by RK4 at this step.
    default_dt = 0.02
    default_horizon = 150
    default_Q = (10.0, 10.0, 10.0, 0.1, 0.1, 0.1)
    default_R = (1.0, 1.0, 1.0, 1.0)
    default_start_spread = (0.1, 0.1, 0.1, 0.1, 0.1, 0.1)  # rad, rad/s: small attitude errors
    default_action_limit = (0.5, 0.5, 0.5, 0.5)  # N per rotor, ~40 % of the 1.275 N hover thrust

    @property
    def hover_force(self) -> float:
        """Per-rotor hover thrust m g / 4 in newtons."""
        return self.params["mass"] * self.params["gravity"] / 4.0

    def _check_params(self) -> None:
        p = self.params
        ix, iy, iz = p["inertia_x"], p["inertia_y"], p["inertia_z"]
        if ix + iy < iz or iy + iz < ix or iz + ix < iy:
            raise ValueError(
                f"{self.name}: inertias (inertia_x={ix!r}, inertia_y={iy!r}, inertia_z={iz!r}) "
                "violate the triangle inequality of a rigid body"
            )
        f_hover = self.hover_force
        if np.any(self.action_limit > f_hover):
            raise ValueError(
                f"{self.name}: action_limit {self.action_limit.tolist()} exceeds the hover thrust "
                f"m g / 4 = {f_hover!r} N; rotors cannot pull down"
            )

    def rotor_speeds(self, a) -> np.ndarray:
        """Rotor speeds Ω_i (rad/s) for actions ``a`` (n, 4): sqrt(max(F_hover + a_i, 0)/b)."""
        f = np.maximum(self.hover_force + np.asarray(a, dtype=np.float64), 0.0)
        return np.sqrt(f / self.params["thrust_factor"])

    def derivatives(self, s, a):
        p = self.params
        ix, iy, iz = p["inertia_x"], p["inertia_y"], p["inertia_z"]
        b, d, l, jr = p["thrust_factor"], p["drag_factor"], p["arm_length"], p["rotor_inertia"]
        w = self.rotor_speeds(a)
        w2 = b * w * w  # rotor thrusts b Ω_i² (= max(F_i, 0))
        u2 = w2[:, 3] - w2[:, 1]
        u3 = w2[:, 2] - w2[:, 0]
        u4 = (d / b) * ((w2[:, 1] + w2[:, 3]) - (w2[:, 0] + w2[:, 2]))
        omega_r = (w[:, 1] + w[:, 3]) - (w[:, 0] + w[:, 2])
        pr, qr, rr = s[:, 3], s[:, 4], s[:, 5]
        out = np.empty_like(s)
        out[:, 0:3] = s[:, 3:6]
        out[:, 3] = qr * rr * (iy - iz) / ix + (jr / ix) * qr * omega_r + (l / ix) * u2
        out[:, 4] = pr * rr * (iz - ix) / iy - (jr / iy) * pr * omega_r + (l / iy) * u3
        out[:, 5] = pr * qr * (ix - iy) / iz + u4 / iz
        return out

    def energy(self, s) -> np.ndarray:
        """Rotational kinetic energy ½ Σ I ω² of the body (rates taken as body rates)."""
        s = np.asarray(s, dtype=np.float64)
        p = self.params
        inertia = np.array([p["inertia_x"], p["inertia_y"], p["inertia_z"]])
        return 0.5 * (inertia * s[:, 3:6] ** 2).sum(axis=1)
