"""A lab bench instead of an ideal plant: actuation delay, actuator lag, sensor noise, disturbances.

A task built with any of these options (``make_system(name, actuation_delay=1, sensor_noise=...)``,
a scenario task's keys of the same names, the simulator node's parameters of the same names) is
stepped by every environment (:class:`~maxdt_ros.core.env.InProcessEnv`, the lock-step group, the
simulator node) through one :class:`ConditionsRun` per batch. Per environment row and control step
t, with c_t the command the policy sent (the task's action coordinates and units)::

    d_t = c_{t-k}                         k = actuation_delay whole steps; c_{<0} = 0 (the equilibrium
                                          command: every system's zero action); a reset clears the buffer
    u_t = u_{t-1} + α (d_t - u_{t-1})     first-order actuator lag, α = 1 - exp(-dt / actuator_lag),
                                          u_{-1} = 0; actuator_lag = 0: u_t = d_t
    a_t = u_t + w_t                       w_t ~ N(0, diag(disturbance²)): a random force/torque per
                                          action coordinate; the plant saturates a_t at action_limit
    s_{t+1} = step(s_t, a_t) + p_t        p_t ~ N(0, diag(process_noise²)) on the state (optional)
    y_t = s_t + v_t                       v_t ~ N(0, diag(sensor_noise²)): what reset/step return

The environment keeps the true state s; everything a learner sees (reset's and step's return) is
y. Rewards (and so J, J* and the curves) are therefore measured on what the robot reports, as on
a bench. Success and falls are judged on s (a robot falls when it leaves the safe box, not when a
noisy reading does): the in-process environments offer it as ``true_states`` under sensor noise,
rollouts record it (``Rollouts.true_states``) and :func:`~maxdt_ros.core.metrics.judged_states`
picks it; without sensor noise y = s and nothing extra is kept.

Noise is a function of the start state, not of a stream that advances: row i's draws for the
whole episode come from ``SeedSequence([noise_seed, bits of row i's start state])``. So the same
start states give the same noise whoever asks (every row of a seed, the graph's simulator node,
any split over K simulator workers, an evaluation riding along with training rollouts), the fixed
evaluation starts always meet the same fixed noise (J on fixed, seeded noise: a deterministic
function of θ, which the J* optimiser needs), and training starts, drawn from each seed's own
streams, meet fresh noise that no policy-noise draw disturbs (common random numbers across rows).
Repeated identical start rows share their noise (PEGASUS-style fixed scenarios; Ng & Jordan 2000).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Conditions", "ConditionsError", "ConditionsRun", "CONDITION_KEYS", "parse_conditions"]

#: the task options (System keyword arguments, scenario task keys, simulator node parameters)
CONDITION_KEYS = ("actuation_delay", "actuator_lag", "sensor_noise", "disturbance", "process_noise", "noise_seed")
#: the longest delay accepted (whole control steps); beyond it a typo is refused by name
MAX_DELAY = 1000


class ConditionsError(ValueError):
    """A bad task option (the message names the option and the value)."""


def _std(system, value, width: int, key: str) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, bool):
        raise ConditionsError(f"{system.name}: {key}: expected a number or {width} numbers >= 0, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConditionsError(f"{system.name}: {key}: expected a number or {width} numbers >= 0, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(width, float(arr))
    if arr.shape != (width,):
        raise ConditionsError(f"{system.name}: {key}: expected one number or {width} (one per coordinate), "
                              f"got {len(arr) if arr.ndim == 1 else arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ConditionsError(f"{system.name}: {key}: standard deviations must be finite and >= 0, got {arr.tolist()}")
    return arr if np.any(arr > 0) else None


@dataclass(frozen=True)
class Conditions:
    """Parsed, validated bench conditions of one task (see the module docstring)."""

    actuation_delay: int
    actuator_lag: float
    sensor_noise: np.ndarray | None
    disturbance: np.ndarray | None
    process_noise: np.ndarray | None
    noise_seed: int
    dt: float

    @property
    def random(self) -> bool:
        return any(x is not None for x in (self.sensor_noise, self.disturbance, self.process_noise))

    @property
    def alpha(self) -> float:
        return 1.0 if self.actuator_lag == 0 else 1.0 - math.exp(-self.dt / self.actuator_lag)

    def describe(self) -> dict:
        """JSON-ready; two tasks with equal descriptions step alike."""
        vec = lambda x: None if x is None else [float(v) for v in x]  # noqa: E731
        return {"actuation_delay": self.actuation_delay, "actuator_lag": self.actuator_lag,
                "sensor_noise": vec(self.sensor_noise), "disturbance": vec(self.disturbance),
                "process_noise": vec(self.process_noise), "noise_seed": self.noise_seed}

    def runner(self, state_dim: int, action_dim: int, horizon: int) -> "ConditionsRun":
        return ConditionsRun(self, state_dim, action_dim, horizon)


def parse_conditions(system, *, actuation_delay=None, actuator_lag=None, sensor_noise=None, disturbance=None,
                     process_noise=None, noise_seed=None) -> Conditions | None:
    """Validate the options for ``system`` (its state and action coordinates, after any ``observe``);
    None where they change nothing (no delay, no lag, every std 0)."""
    name = system.name
    d = 0 if actuation_delay is None else actuation_delay
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= int(d) <= MAX_DELAY:
        raise ConditionsError(f"{name}: actuation_delay: expected whole control steps in 0..{MAX_DELAY}, got {d!r}")
    lag = 0.0 if actuator_lag is None else actuator_lag
    if isinstance(lag, bool) or not isinstance(lag, (int, float, np.integer, np.floating)) \
            or not math.isfinite(lag) or lag < 0:
        raise ConditionsError(f"{name}: actuator_lag: expected a time constant in seconds >= 0, got {lag!r}")
    seed = 0 if noise_seed is None else noise_seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ConditionsError(f"{name}: noise_seed: expected an integer >= 0, got {seed!r}")
    m, k = system.state_dim, system.action_dim
    c = Conditions(int(d), float(lag), _std(system, sensor_noise, m, "sensor_noise"),
                   _std(system, disturbance, k, "disturbance"), _std(system, process_noise, m, "process_noise"),
                   int(seed), float(system.dt))
    if c.actuation_delay == 0 and c.actuator_lag == 0 and not c.random:
        return None
    return c


class ConditionsRun:
    """The conditions' state for one batch of environments: delay buffer, lag state, noise."""

    def __init__(self, conditions: Conditions, state_dim: int, action_dim: int, horizon: int) -> None:
        self.c = conditions
        self.m, self.k = int(state_dim), int(action_dim)
        self._block = int(horizon) + 1
        self._t = 0
        self._n = 0

    def reset(self, states: np.ndarray) -> np.ndarray:
        """Start episodes at the true ``states`` (n, m): clear the buffer and the lag, draw the
        rows' noise; the observed start states."""
        n = states.shape[0]
        self._n = n
        self._t = 0
        self._buffer = [np.zeros((n, self.k)) for _ in range(self.c.actuation_delay)]
        self._u = np.zeros((n, self.k))
        if self.c.random:
            seed = np.frombuffer(np.int64(self.c.noise_seed).tobytes(), dtype=np.uint32)
            self._rngs = [np.random.default_rng(np.random.SeedSequence(
                np.concatenate([seed, np.frombuffer(np.ascontiguousarray(row).tobytes(), dtype=np.uint32)])))
                for row in states]
            self._noise = np.empty((n, 0, 2 * self.m + self.k))
            self._extend()
        return self.observe(states)

    def _extend(self) -> None:
        w = 2 * self.m + self.k
        more = np.stack([g.standard_normal((self._block, w)) for g in self._rngs])
        self._noise = np.concatenate([self._noise, more], axis=1)

    def _draw(self, t: int) -> np.ndarray:
        while t >= self._noise.shape[1]:
            self._extend()
        return self._noise[:, t]

    def command(self, actions: np.ndarray) -> np.ndarray:
        """The action the plant gets this step for the policy's ``actions`` (n, k)."""
        if actions.shape[0] != self._n:
            raise ValueError(f"actions: expected a batch of {self._n} (the reset's), got {actions.shape[0]}")
        c = self.c
        if c.actuation_delay:
            self._buffer.append(np.array(actions, dtype=np.float64))
            d = self._buffer.pop(0)
        else:
            d = np.asarray(actions, dtype=np.float64)
        if c.actuator_lag:
            self._u = self._u + c.alpha * (d - self._u)
            u = self._u
        else:
            u = d
        if c.disturbance is not None:
            u = u + c.disturbance * self._draw(self._t)[:, 2 * self.m:]
        return u

    def after_step(self, states: np.ndarray) -> np.ndarray:
        """The true next states with the process noise added (the step counter advances)."""
        self._t += 1
        if self.c.process_noise is not None:
            return states + self.c.process_noise * self._draw(self._t - 1)[:, self.m:2 * self.m]
        return states

    def observe(self, states: np.ndarray) -> np.ndarray:
        """What the sensors report of the true ``states`` at the current step."""
        if self.c.sensor_noise is None:
            return np.array(states, dtype=np.float64)
        return states + self.c.sensor_noise * self._draw(self._t)[:, :self.m]
