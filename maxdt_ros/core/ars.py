"""Augmented random search, ARS V2-t (Mania, Guy & Recht, NeurIPS 2018), over the linear policy class.

The policy is ``a = L ⊙ M (s − μ) / σ_s`` with ``L`` the task's action limits (so one noise scale ν
serves tasks whose forces differ by orders of magnitude), ``μ, σ_s`` the running mean and standard
deviation of every state visited so far (V2: state normalisation), and ``M`` (k × m) the learned
matrix. In the policy class of :class:`~maxdt_ros.core.policy.LinearGaussianPolicy` with
``state_bias`` features it is ``θ = [(L M / σ_s)ᵀ; −μᵀ (L M / σ_s)ᵀ]``: the same affine gains
every other row learns, evaluated the same way.

Each iteration draws N directions δ_i (k × m standard normal) and N start states, rolls out
``M ± ν δ_i`` deterministically from the same start (antithetic pairs, common random numbers),
keeps the b directions with the largest ``max(r⁺, r⁻)`` (V2-t: top b) and steps
``M += α / (b σ_R) Σ (r⁺ − r⁻) δ`` with σ_R the standard deviation of the 2b returns used.
Returns are the average reward of :func:`~maxdt_ros.core.pg.bounded_reward` (``reward="bounded"``):
a trajectory that leaves the safe box pays the box cost from then on, like an episode ended
there with a penalty, so a policy that keeps the pole up longer scores better even before any
policy balances it; the normalisation statistics only count states inside the safe box (the
states of an ended episode), so a falling system does not blow up σ_s.

Every random draw comes from the generator handed in, in a fixed order per iteration: the start
states, then the directions. Rollouts are deterministic, so the run is a function of the seed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .env import BatchedEnv
from .pg import bounded_reward, left_box, task_reward
from .policy import LinearGaussianPolicy

__all__ = ["ARSConfig", "ARSResult", "ars", "ars_theta"]


@dataclass
class ARSConfig:
    """Settings of one ARS V2-t run: ``iterations`` updates of ``2 · directions`` episodes each."""

    iterations: int = 100
    #: N = 8, b = 4, α = 0.05, ν = 0.1: chosen on cp_to_cp dev seeds 1001-1003 (2·J* after 112-320
    #: episodes; ν = 0.3, α = 0.1 missed on one), checked on sm_to_cp (3 of 3) and qr_to_qr (2 of 3)
    directions: int = 8
    top: int = 4
    step_size: float = 0.05
    noise: float = 0.1
    horizon: int | None = None
    reward: str = "bounded"
    #: "running": V2's running state statistics; "spread": fixed, the goal and the start spread
    normalise: str = "spread"
    #: evaluate the policy on the evaluation starts every this many iterations (and after the last)
    eval_every: int = 1
    #: a horizon curriculum for the rollouts (the iterations split evenly over the stages, the last
    #: one at ``horizon``); empty: ``horizon`` throughout. Evaluation is always at the task horizon.
    horizons: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for name in ("iterations", "directions", "top", "eval_every"):
            v = getattr(self, name)
            if int(v) != v or v < (0 if name == "iterations" else 1):
                raise ValueError(f"{name} must be an integer >= {0 if name == 'iterations' else 1}, got {v!r}")
        if self.top > self.directions:
            raise ValueError(f"top must be <= directions ({self.directions}), got {self.top!r}")
        for name in ("step_size", "noise"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon!r}")
        if self.reward not in ("bounded", "task"):
            raise ValueError(f"reward must be 'bounded' or 'task', got {self.reward!r}")
        self.horizons = tuple(int(h) for h in self.horizons)
        if any(h < 1 for h in self.horizons):
            raise ValueError(f"horizons must be positive, got {self.horizons}")
        if self.normalise not in ("running", "spread"):
            raise ValueError(f"normalise must be 'running' or 'spread', got {self.normalise!r}")

    @property
    def episodes_per_iteration(self) -> int:
        return 2 * int(self.directions)


@dataclass
class ARSResult:
    """The run: the final policy, θ and the evaluation return before each update and after the last."""

    policy: LinearGaussianPolicy
    thetas: list[np.ndarray] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    mean_returns: list[float] = field(default_factory=list)
    wall_time: float = 0.0


def ars_theta(M: np.ndarray, mean: np.ndarray, std: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """θ ((m+1) × k, ``state_bias`` features) of ``a = L ⊙ M (s − μ) / σ_s``."""
    gain = (np.asarray(limit)[:, None] * M / std[None, :]).T  # (m, k)
    return np.vstack([gain, -(mean @ gain)[None, :]])


class _Stats:
    """Running mean and variance (Chan et al.'s parallel update) of the states seen so far."""

    def __init__(self, m: int) -> None:
        self.n = 0
        self.mean = np.zeros(m)
        self.m2 = np.zeros(m)

    def update(self, x: np.ndarray) -> None:
        if x.shape[0] == 0:
            return
        n_b = x.shape[0]
        mean_b = x.mean(axis=0)
        m2_b = ((x - mean_b) ** 2).sum(axis=0)
        n = self.n + n_b
        delta = mean_b - self.mean
        self.mean = self.mean + delta * (n_b / n)
        self.m2 = self.m2 + m2_b + delta**2 * (self.n * n_b / n)
        self.n = n

    def std(self) -> np.ndarray:
        if self.n < 2:
            return np.ones_like(self.mean)
        s = np.sqrt(self.m2 / self.n)
        return np.where(s > 1e-8, s, 1.0)


def _rollout_thetas(env: BatchedEnv, thetas: np.ndarray, starts: np.ndarray, horizon: int):
    """Deterministic rollouts, row i acting with ``thetas[i]`` ((n, m+1, k)); states (n, H+1, m), actions (n, H, k)."""
    s = env.reset(starts)
    n, m = s.shape
    k = thetas.shape[2]
    states = np.empty((n, horizon + 1, m))
    actions = np.empty((n, horizon, k))
    states[:, 0] = s
    for t in range(horizon):
        a = np.einsum("np,npk->nk", np.concatenate([s, np.ones((n, 1))], axis=1), thetas)
        actions[:, t] = a
        s = env.step(a)
        states[:, t + 1] = s
    return states, actions


def ars(env: BatchedEnv, config: ARSConfig, rng: np.random.Generator, *, eval_starts: np.ndarray | None = None,
        sigma=1.0, callback=None) -> ARSResult:
    """ARS V2-t from M = 0 (θ = 0) on ``env``'s task; ``sigma`` is only the returned policy's noise.

    With ``eval_starts`` the deterministic policy is evaluated (bounded reward) before every
    ``eval_every``-th update and after the last, in the same batch as the update's rollouts
    (``thetas`` holds the policy of every evaluation).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    system = env.system
    m, k = system.state_dim, system.action_dim
    horizon = int(system.horizon if config.horizon is None else config.horizon)
    stages = [min(h, horizon) for h in config.horizons if h < horizon] + [horizon]
    limit = np.asarray(system.action_limit, dtype=np.float64)
    score = bounded_reward(env) if config.reward == "bounded" else task_reward(env)
    evaluate_fn = bounded_reward(env)
    N, b, nu = int(config.directions), int(config.top), float(config.noise)
    M = np.zeros((k, m))
    stats = _Stats(m)
    n_eval = 0 if eval_starts is None else len(eval_starts)
    result = ARSResult(policy=LinearGaussianPolicy.zeros(m, k, sigma))
    t0 = time.perf_counter()
    for it in range(config.iterations + 1):
        if config.normalise == "running":
            mean, std = stats.mean.copy(), stats.std()
        else:
            mean, std = np.asarray(system.goal, dtype=np.float64), np.asarray(system.start_spread, dtype=np.float64)
        center = ars_theta(M, mean, std, limit)
        if it == config.iterations or it % config.eval_every == 0:
            result.thetas.append(center.copy())
        if it == config.iterations:
            if n_eval:
                st, ac = _rollout_thetas(env, np.repeat(center[None], n_eval, axis=0), eval_starts, horizon)
                result.eval_returns.append(float(evaluate_fn(st, ac).mean(axis=1).mean()))
            break
        starts = system.sample_start(rng, N)
        delta = rng.standard_normal((N, k, m))
        plus = np.stack([ars_theta(M + nu * d, mean, std, limit) for d in delta])
        minus = np.stack([ars_theta(M - nu * d, mean, std, limit) for d in delta])
        n_ev = n_eval if it % config.eval_every == 0 else 0
        h_it = stages[min(it * len(stages) // max(config.iterations, 1), len(stages) - 1)]
        ev_theta = np.repeat(center[None], n_ev, axis=0)
        ev_starts = np.asarray(eval_starts, dtype=np.float64) if n_ev else np.zeros((0, m))
        if h_it == horizon:  # one batch: the update's rollouts and the evaluation
            st, ac = _rollout_thetas(env, np.concatenate([plus, minus, ev_theta]),
                                     np.concatenate([starts, starts, ev_starts]), horizon)
            train_s, train_a, ev_s, ev_a = st[:2 * N], ac[:2 * N], st[2 * N:], ac[2 * N:]
        else:
            train_s, train_a = _rollout_thetas(env, np.concatenate([plus, minus]), np.concatenate([starts, starts]),
                                               h_it)
            if n_ev:
                ev_s, ev_a = _rollout_thetas(env, ev_theta, ev_starts, horizon)
        r = score(train_s, train_a).mean(axis=1)
        if n_ev:
            result.eval_returns.append(float(evaluate_fn(ev_s, ev_a).mean(axis=1).mean()))
        r_plus, r_minus = r[:N], r[N:]
        order = np.argsort(-np.maximum(r_plus, r_minus), kind="stable")[:b]
        used = np.concatenate([r_plus[order], r_minus[order]])
        sd = float(used.std())
        if sd > 0:
            M = M + config.step_size / (b * sd) * np.einsum("i,ikm->km", r_plus[order] - r_minus[order], delta[order])
        if config.normalise == "running":
            stats.update(train_s[~left_box(system, train_s)])
        result.mean_returns.append(float(r.mean()))
        result.wall_time = time.perf_counter() - t0
        if callback is not None:
            callback(it, result)
    result.policy = LinearGaussianPolicy(result.thetas[-1], sigma)
    result.wall_time = time.perf_counter() - t0
    return result
