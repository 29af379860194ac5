"""The system abstraction: data (names, parameters, limits, start distribution, reward) plus
vectorised dynamics ``f(s, a)`` and an RK4 step over a batch of environments."""

from __future__ import annotations

from typing import ClassVar, Mapping

import numpy as np

__all__ = ["System", "as_batch"]


def as_batch(x, width: int, what: str) -> np.ndarray:
    """Return ``x`` as a float64 array of shape (n, width); reject wrong shapes and non-finite values.

    A single vector of length ``width`` is promoted to a batch of one.
    """
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{what}: expected shape (n, {width}), got {np.shape(x)}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{what}: non-finite value {float(arr[tuple(bad)])!r} at index {tuple(int(i) for i in bad)}")
    return arr


def _vector(value, width: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(width, float(arr))
    if arr.shape != (width,):
        raise ValueError(f"{name}: expected {width} values, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite, got {arr.tolist()}")
    return arr


def _weight_matrix(value, width: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim <= 1:
        arr = np.diag(_vector(arr, width, name))
    if arr.shape != (width, width):
        raise ValueError(f"{name}: expected a ({width}, {width}) matrix or {width} diagonal values, got shape {arr.shape}")
    if not np.allclose(arr, arr.T) or np.linalg.eigvalsh(arr).min() < -1e-12:
        raise ValueError(f"{name}: must be symmetric positive semi-definite")
    return arr


class System:
    """Base class of the four simulated systems.

    Subclasses set the class attributes and implement :meth:`derivatives`. An instance is a
    *task*: the system with its physical parameters, time step, horizon, reward weights and
    start-state distribution fixed. Two tasks of one system differ only in these values.

    Parameters
    ----------
    params : mapping, optional
        Physical-parameter overrides, by name (see ``parameter_defaults``).
    dt : float, optional
        Integration (and control) time step in seconds.
    horizon : int, optional
        Episode length in steps.
    Q, R : array_like, optional
        State and action weights of the reward ``-(s-g)ᵀQ(s-g) - aᵀRa``; diagonals or matrices.
    goal : array_like, optional
        Goal state ``g``.
    start_spread : array_like, optional
        Start states are drawn uniformly from ``goal ± start_spread``.
    action_limit : array_like, optional
        Actions are saturated to ``[-action_limit, action_limit]`` before integration.
    substeps : int, optional
        RK4 sub-steps per control step (the command is held over the whole step).
    observe : mapping, optional
        Another sensor convention: the task reports its state and takes its actions in other
        coordinates (order, units, signs; a quadrotor's body axes turned about yaw), see
        :mod:`maxdt_ros.core.systems.observe`. Every other argument stays in the model's
        coordinates and units and is transformed; ``observation`` holds the parsed convention
        (None without one).
    actuation_delay, actuator_lag, sensor_noise, disturbance, process_noise, noise_seed : optional
        A lab bench instead of an ideal plant (whole steps of delay, a lag time constant in
        seconds, per-coordinate standard deviations in the task's units, the seed of the
        start-keyed noise), see :mod:`maxdt_ros.core.systems.conditions`: honoured by every
        environment that steps this task, never by :meth:`step` (the nominal model, which the
        LQR linearises). ``conditions`` holds them (None without any).
    """

    name: ClassVar[str] = ""
    state_names: ClassVar[tuple[str, ...]] = ()
    action_names: ClassVar[tuple[str, ...]] = ()
    #: indices of the state components that are angles, in which the dynamics are 2 pi-periodic
    #: (a free-running simulator node wraps them to [-pi, pi) for publishing)
    angle_indices: ClassVar[tuple[int, ...]] = ()
    #: the period of each angle in ``angle_indices`` (2 pi; 360 for an angle observed in degrees)
    angle_periods: ClassVar[tuple[float, ...]] = ()
    parameter_defaults: ClassVar[dict[str, float]] = {}
    #: parameters that must be > 0 (masses, lengths, inertias, ...); others only finite (>= 0 if
    #: listed in ``nonnegative_parameters``)
    positive_parameters: ClassVar[frozenset[str]] = frozenset()
    nonnegative_parameters: ClassVar[frozenset[str]] = frozenset()
    default_dt: ClassVar[float] = 0.02
    default_horizon: ClassVar[int] = 200
    default_Q: ClassVar[tuple[float, ...]] = ()
    default_R: ClassVar[tuple[float, ...]] = ()
    default_start_spread: ClassVar[tuple[float, ...]] = ()
    default_action_limit: ClassVar[tuple[float, ...]] = ()
    default_substeps: ClassVar[int] = 1

    def __init__(
        self,
        params: Mapping[str, float] | None = None,
        *,
        dt: float | None = None,
        horizon: int | None = None,
        Q=None,
        R=None,
        goal=None,
        start_spread=None,
        action_limit=None,
        substeps: int | None = None,
        observe=None,
        actuation_delay: int | None = None,
        actuator_lag: float | None = None,
        sensor_noise=None,
        disturbance=None,
        process_noise=None,
        noise_seed: int | None = None,
    ) -> None:
        p = dict(self.parameter_defaults)
        for key, value in (params or {}).items():
            if key not in p:
                raise ValueError(
                    f"{self.name}: unknown parameter {key!r}; known parameters: {sorted(p)}"
                )
            try:
                p[key] = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{self.name}: parameter {key!r} must be a number, got {value!r}") from None
        for key, value in p.items():
            if not np.isfinite(value):
                raise ValueError(f"{self.name}: parameter {key!r} must be finite, got {float(value)!r}")
            if key in self.positive_parameters and value <= 0:
                raise ValueError(f"{self.name}: parameter {key!r} must be > 0, got {float(value)!r}")
            if key in self.nonnegative_parameters and value < 0:
                raise ValueError(f"{self.name}: parameter {key!r} must be >= 0, got {float(value)!r}")
        self.params: dict[str, float] = p
        self.dt = float(self.default_dt if dt is None else dt)
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"{self.name}: dt must be > 0, got {dt!r}")
        self.horizon = int(self.default_horizon if horizon is None else horizon)
        if self.horizon < 1 or (horizon is not None and self.horizon != horizon):
            raise ValueError(f"{self.name}: horizon must be a positive integer, got {horizon!r}")
        self.substeps = int(self.default_substeps if substeps is None else substeps)
        if self.substeps < 1:
            raise ValueError(f"{self.name}: substeps must be >= 1, got {substeps!r}")
        m, k = self.state_dim, self.action_dim
        self.goal = _vector(np.zeros(m) if goal is None else goal, m, f"{self.name}: goal")
        self.Q = _weight_matrix(self.default_Q if Q is None else Q, m, f"{self.name}: Q")
        self.R = _weight_matrix(self.default_R if R is None else R, k, f"{self.name}: R")
        self.start_spread = _vector(
            self.default_start_spread if start_spread is None else start_spread, m, f"{self.name}: start_spread"
        )
        if np.any(self.start_spread < 0):
            raise ValueError(f"{self.name}: start_spread must be >= 0, got {self.start_spread.tolist()}")
        self.action_limit = _vector(
            self.default_action_limit if action_limit is None else action_limit, k, f"{self.name}: action_limit"
        )
        if np.any(self.action_limit <= 0):
            raise ValueError(f"{self.name}: action_limit must be > 0, got {self.action_limit.tolist()}")
        self._check_params()
        if not type(self).angle_periods:
            self.angle_periods = tuple(2.0 * np.pi for _ in self.angle_indices)
        self.observation = None
        if observe is not None:
            from .observe import parse_observation

            self.observation = parse_observation(observe, self)
            self.observation.transform_task(self)
        from .conditions import parse_conditions

        self.conditions = parse_conditions(self, actuation_delay=actuation_delay, actuator_lag=actuator_lag,
                                           sensor_noise=sensor_noise, disturbance=disturbance,
                                           process_noise=process_noise, noise_seed=noise_seed)

    # -- to implement -------------------------------------------------------------------------
    def derivatives(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Time derivative ``ds/dt`` for a batch: ``s`` (n, m), ``a`` (n, k) -> (n, m)."""
        raise NotImplementedError

    def _check_params(self) -> None:
        """Hook for cross-parameter checks in subclasses."""

    # -- shared machinery ---------------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    def describe(self) -> dict:
        """A JSON-ready description of this task."""
        d = {
            "name": self.name,
            "state_names": list(self.state_names),
            "action_names": list(self.action_names),
            "parameters": dict(self.params),
            "dt": self.dt,
            "horizon": self.horizon,
        }
        if self.observation is not None:
            d["observe"] = self.observation.describe(type(self))
        if self.conditions is not None:
            d["conditions"] = self.conditions.describe()
        return d

    def check_states(self, s) -> np.ndarray:
        return as_batch(s, self.state_dim, f"{self.name} states")

    def check_actions(self, a, n: int | None = None) -> np.ndarray:
        arr = as_batch(a, self.action_dim, f"{self.name} actions")
        if n is not None and arr.shape[0] != n:
            raise ValueError(f"{self.name} actions: expected a batch of {n}, got {arr.shape[0]}")
        return arr

    def saturate(self, a: np.ndarray) -> np.ndarray:
        return np.clip(a, -self.action_limit, self.action_limit)

    def step(self, s, a) -> np.ndarray:
        """One control step: validate, saturate the action, integrate ``dt`` with RK4."""
        s = self.check_states(s)
        a = self.check_actions(a, s.shape[0])
        return self.step_unchecked(s, self.saturate(a))

    def step_unchecked(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """RK4 over ``dt`` (in ``substeps`` pieces) with the action held; no validation.

        With an ``observe`` convention: ``P step(P⁻¹ s, P_a a)`` (the model's step, in and out
        of the observed coordinates)."""
        obs = self.observation
        if obs is not None:
            return obs.state_from_physical(self._rk4(obs.state_to_physical(s), obs.action_to_physical(a)))
        return self._rk4(s, a)

    def _rk4(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        h = self.dt / self.substeps
        f = self.derivatives
        for _ in range(self.substeps):
            k1 = f(s, a)
            k2 = f(s + 0.5 * h * k1, a)
            k3 = f(s + 0.5 * h * k2, a)
            k4 = f(s + h * k3, a)
            s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return s

    def reward(self, s, a) -> np.ndarray:
        """``-(s-g)ᵀQ(s-g) - aᵀRa`` per environment, for the applied (saturated) action."""
        e = np.asarray(s, dtype=np.float64) - self.goal
        a = self.saturate(np.asarray(a, dtype=np.float64))
        return -np.einsum("ni,ij,nj->n", e, self.Q, e) - np.einsum("ni,ij,nj->n", a, self.R, a)

    def sample_start(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Draw ``n`` start states uniformly from ``goal ± start_spread``."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        u = rng.uniform(-1.0, 1.0, size=(int(n), self.state_dim))
        return self.goal + u * self.start_spread

    def __repr__(self) -> str:
        overrides = {k: v for k, v in self.params.items() if v != self.parameter_defaults[k]}
        obs = "" if self.observation is None else f"{', ' if overrides else ''}observe={self.observation.spec!r}"
        cond = "" if self.conditions is None else \
            f"{', ' if overrides or obs else ''}conditions={self.conditions.describe()!r}"
        return f"{type(self).__name__}({overrides or ''}{obs}{cond})"
