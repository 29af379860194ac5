"""Linear-Gaussian policies ``π(a|s) = N(θᵀΦ(s), diag(σ²))`` over pluggable features Φ."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["FEATURE_MAPS", "feature_map", "GainShape", "LinearGaussianPolicy"]


def _state(s: np.ndarray) -> np.ndarray:
    return s


def _state_bias(s: np.ndarray) -> np.ndarray:
    return np.concatenate([s, np.ones(s.shape[:-1] + (1,))], axis=-1)


#: name -> (Φ, number of features given the state dimension)
FEATURE_MAPS: dict[str, tuple[Callable[[np.ndarray], np.ndarray], Callable[[int], int]]] = {
    "state": (_state, lambda m: m),
    "state_bias": (_state_bias, lambda m: m + 1),
}


def feature_map(name: str) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[int], int]]:
    """Look up a feature map by name."""
    try:
        return FEATURE_MAPS[name]
    except KeyError:
        raise ValueError(f"unknown feature map {name!r}; known: {', '.join(FEATURE_MAPS)}") from None


class GainShape:
    """What the shape of a gain ``self.theta`` (n_features, k) under its feature map
    (``self._n_features``: state dims -> features) says: shared by every policy class."""

    @property
    def n_features(self) -> int:
        return self.theta.shape[0]

    @property
    def action_dim(self) -> int:
        return self.theta.shape[1]

    def state_dim_ok(self, state_dim: int) -> bool:
        return self._n_features(state_dim) == self.n_features


@dataclass
class LinearGaussianPolicy(GainShape):
    """``a = θᵀΦ(s) + ε``, ``ε ~ N(0, diag(σ²))``.

    Parameters
    ----------
    theta : ndarray, shape (n_features, action_dim)
        Gain matrix; with the default ``state_bias`` features its last row is the bias.
    sigma : ndarray, shape (action_dim,)
        Exploration noise standard deviations (fixed, not learned).
    features : str
        Name of the feature map (see :data:`FEATURE_MAPS`).
    """

    theta: np.ndarray
    sigma: np.ndarray
    features: str = "state_bias"

    def __post_init__(self) -> None:
        self.theta = np.array(self.theta, dtype=np.float64)
        if self.theta.ndim != 2:
            raise ValueError(f"theta: expected a 2-D (n_features, action_dim) array, got shape {self.theta.shape}")
        self.sigma = np.broadcast_to(np.asarray(self.sigma, dtype=np.float64), (self.theta.shape[1],)).copy()
        if not np.all(np.isfinite(self.theta)):
            raise ValueError("theta: must be finite")
        if not np.all(np.isfinite(self.sigma)) or np.any(self.sigma <= 0):
            raise ValueError(f"sigma: must be finite and > 0, got {self.sigma.tolist()}")
        self._phi, self._n_features = feature_map(self.features)

    @classmethod
    def zeros(cls, state_dim: int, action_dim: int, sigma, features: str = "state_bias") -> "LinearGaussianPolicy":
        n = feature_map(features)[1](state_dim)
        return cls(np.zeros((n, action_dim)), sigma, features)

    @classmethod
    def random(cls, state_dim: int, action_dim: int, sigma, rng: np.random.Generator, scale: float = 1.0,
               features: str = "state_bias") -> "LinearGaussianPolicy":
        """θ with i.i.d. ``N(0, scale²)`` entries: the paper's "randomly initialised" policy."""
        n = feature_map(features)[1](state_dim)
        return cls(scale * rng.standard_normal((n, action_dim)), sigma, features)

    def phi(self, s: np.ndarray) -> np.ndarray:
        f = self._phi(np.asarray(s, dtype=np.float64))
        if f.shape[-1] != self.n_features:
            raise ValueError(
                f"features {self.features!r} of states with {np.shape(s)[-1]} dims give {f.shape[-1]} features; "
                f"theta expects {self.n_features}"
            )
        return f

    def mean(self, s: np.ndarray) -> np.ndarray:
        """Deterministic action ``θᵀΦ(s)`` for a batch (n, m) -> (n, k)."""
        return self.phi(s) @ self.theta

    def sample(self, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draw actions for a batch; the noise comes from ``rng`` (one standard normal per entry)."""
        mu = self.mean(s)
        return mu + rng.standard_normal(mu.shape) * self.sigma

    def log_prob(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        z = (np.asarray(a) - self.mean(s)) / self.sigma
        return -0.5 * np.sum(z * z, axis=-1) - np.sum(np.log(self.sigma)) - 0.5 * self.action_dim * np.log(2 * np.pi)

    def grad_log_prob(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``∇_θ log π(a|s) = Φ(s) (a − θᵀΦ(s))ᵀ / σ²``; shape (..., n_features, k)."""
        f = self.phi(s)
        e = (np.asarray(a) - f @ self.theta) / self.sigma**2
        return f[..., :, None] * e[..., None, :]

    def with_theta(self, theta: np.ndarray) -> "LinearGaussianPolicy":
        return LinearGaussianPolicy(np.asarray(theta).reshape(self.theta.shape), self.sigma, self.features)

    def copy(self) -> "LinearGaussianPolicy":
        return self.with_theta(self.theta.copy())
