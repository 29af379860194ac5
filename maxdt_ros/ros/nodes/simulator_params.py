"""The simulator node's name, summary and parameter table (no rclpy: read by `--help`, tests and tools)."""

from __future__ import annotations

import math

from ..params import MAX_TIMER_PERIOD_S, MIN_TIMER_PERIOD_S, Param, nonnegative, one_of, positive, rate

NODE_NAME = "simulator"

#: the most environments one simulator batch may hold (the batch_size parameter, a reset's n):
#: beyond it a typo (10^12) is refused by name instead of failing with MemoryError
MAX_BATCH = 100_000
SUMMARY = ("Simulate one of the systems (mass_spring_damper, cart_pole, three_link_cart_pole, quadrotor) for a "
           "batch of environments; lock-step (one dt per command) or free-run (timer at 1/dt).")

PARAMETERS = [
    Param("system", "cart_pole", "str", "registered system name (maxdt systems lists them)"),
    Param("mode", "lockstep", "str", "lockstep: one dt per CommandBatch; freerun: a timer at 1/dt holds the "
          "last Float64MultiArray command", one_of("lockstep", "freerun")),
    Param("batch_size", 1, "int", "environments simulated before the first reset (and in free-run); a reset "
          "sets the batch to its n", lambda v: None if 1 <= v <= MAX_BATCH else f"must be in [1, {MAX_BATCH}]"),
    Param("dt", 0.0, "float", "integration step in seconds; 0 = the system's default", nonnegative),
    Param("substeps", 0, "int", "RK4 sub-steps per control step; 0 = the system's default",
          lambda v: None if v >= 0 else "must be >= 0"),
    Param("action_limit", None, "float_list", "per-action saturation limits; unset = the system's default "
          "(declared with that value, so `ros2 param dump` shows and reloads it)"),
    Param("start_spread", None, "float_list", "free-run start states are drawn from goal +- start_spread, "
          "rates included (an undamped quadrotor keeps turning at them with no command; zeros start at rest); "
          "unset = the system's default (declared with that value)"),
    Param("seed", 0, "int", "seed of the free-run start states only (the dynamics are deterministic)",
          lambda v: None if v >= 0 else "must be >= 0 (a numpy seed)"),
    Param("realtime_factor", 1.0, "float", "free-run: simulated seconds per wall second (timer period dt / "
          f"factor, between {MIN_TIMER_PERIOD_S:g} and {MAX_TIMER_PERIOD_S:g} s)",
          lambda v: None if math.isfinite(v) and v > 0 else "must be > 0"),
    Param("joint_states_rate", 50.0, "float", "lock-step: at most this many joint_states/imu messages per "
          "second (0: none); free-run publishes one per tick", nonnegative),
    Param("frame_id", "", "str", "header.frame_id of the published messages"),
    Param("observe", "", "str", "another sensor convention, a YAML/JSON mapping (maxdt_ros.core.systems.observe): "
          "state/action order, units and signs, yaw_turn (quadrotor); e.g. '{yaw_turn: 90}' or "
          "'{state: [[theta, -deg], [x, 100], [theta_dot, -deg], [x_dot, 100]]}'; \"\" = the model's coordinates"),
    Param("actuation_delay", 0, "int", "bench conditions (maxdt_ros.core.systems.conditions): the command is "
          "applied this many whole control steps late (a reset clears the buffer, which starts at zero)",
          lambda v: None if 0 <= v <= 1000 else "must be whole control steps in [0, 1000]"),
    Param("actuator_lag", 0.0, "float", "first-order actuator lag time constant in seconds (0: none)",
          lambda v: None if math.isfinite(v) and v >= 0 else "must be a time constant >= 0"),
    Param("sensor_noise", [0.0], "float_list", "Gaussian noise std on each published (observed) state coordinate, "
          "in the task's units: one value (every coordinate) or one per coordinate; 0 = none"),
    Param("disturbance", [0.0], "float_list", "a random force/torque each step: Gaussian std per action "
          "coordinate, added to the applied action; one value or one per action; 0 = none"),
    Param("process_noise", [0.0], "float_list", "Gaussian noise std added to each true state coordinate after "
          "each step; one value or one per coordinate; 0 = none"),
    Param("noise_seed", 0, "int", "seed of the bench noise (drawn per environment from its reset start state, "
          "so the same starts meet the same noise in-process and here)",
          lambda v: None if v >= 0 else "must be >= 0"),
    Param("diagnostics_rate", 1.0, "float", "~/status (JSON) and /diagnostics (DiagnosticArray) are published "
          "this often, and at once on a reset or a rejection", rate),
]

#: how the physical parameters' descriptions end (``ros2 param describe``)
RUNTIME_NOTE = ("changeable at run time (ros2 param set): validated, a bad value is refused with the reason; "
                "applied at the next reset (lock-step) or tick (free-run)")

#: parameters whose unset default is the system's own value (declared once the system is known)
SYSTEM_DEFAULTS = {"action_limit": "default_action_limit", "start_spread": "default_start_spread"}

EXTRA_HELP = ("physical parameters: params.<name> (e.g. -p params.pole_mass:=0.2, or a `params:` mapping in a "
              "--params-file); `maxdt systems` lists each system's parameters. The quadrotor is attitude-only: "
              "params.mass sets only the hover thrust m g / 4 (the bound of action_limit and the rotor speeds), "
              "so it hardly changes the rotational dynamics; inertia_x/y/z, arm_length and the thrust and drag "
              "factors do.")
