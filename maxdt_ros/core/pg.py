"""Batched rollouts and episodic policy gradient: REINFORCE with the optimal baseline, and eNAC.

Everything runs through the :class:`~maxdt_ros.core.env.BatchedEnv` interface, so the same code
learns in-process and over the ROS graph. All randomness (start states, exploration noise) comes
from the ``numpy.random.Generator`` handed in, in a fixed order: per iteration, first the start
states, then one ``(n, k)`` standard-normal draw per time step.

Step-size rule (``step_rule``):

``"kl"`` (default)
    ``Δθ = sqrt(2ε / (gᵀ F g)) · g`` with ``F = mean(ψ ψᵀ)`` the episodic Fisher information and
    ``ε = step_size``: the step whose second-order KL divergence between the old and new
    trajectory distributions is ε (Peters & Schaal 2008). Invariant to the scale of the rewards,
    so one ε serves every task.
``"fixed"``
    ``Δθ = step_size · g``.

Either way the step shrinks as ``step_size / (1 + step_decay · iteration)`` (``step_decay = 0``:
constant), so a noisy gradient settles instead of circling the optimum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .env import BatchedEnv, EnvUnavailable
from .policy import LinearGaussianPolicy

__all__ = [
    "Rollouts",
    "rollout",
    "task_reward",
    "episodic_scores",
    "reinforce_gradient",
    "enac_gradient",
    "PGConfig",
    "PGResult",
    "policy_gradient",
    "evaluate",
    "rollout_with_eval",
    "bounded_reward",
    "safe_box",
    "box_cost",
    "left_box",
    "SAFE_FACTOR",
    "LQR_MARGIN",
]

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Rollouts:
    """A batch of n trajectories of horizon H.

    ``states`` (n, H+1, m) includes the start state; ``actions`` (n, H, k) are the sampled
    actions (before saturation: the likelihood is of these); ``rewards`` (n, H).
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray

    @property
    def returns(self) -> np.ndarray:
        """Eq. 2: the average reward ``(1/H) Σ_t r_t`` of each trajectory."""
        return self.rewards.mean(axis=1)

    @property
    def n(self) -> int:
        return self.states.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]


#: the safe box is at least goal ± SAFE_FACTOR · start_spread ...
SAFE_FACTOR = 10.0
#: ... and at least LQR_MARGIN times the optimal controller's largest excursion from the start box
LQR_MARGIN = 3.0


def safe_box(system) -> np.ndarray:
    """Half-widths of the task's safe box around the goal, per coordinate.

    ``max(SAFE_FACTOR · start_spread, LQR_MARGIN · e)`` with ``e`` the largest excursion of the
    LQR controller from the corners of the start box over the task's horizon: wide enough that
    the optimum never nears it (fast links of the three-link chain swing at rates far beyond
    ten start spreads while it balances), narrow enough that a falling system leaves it.
    """
    box = getattr(system, "_maxdt_safe_box", None)
    if box is None:
        from .lqr import lqr_policy

        m = system.state_dim
        spread = np.asarray(system.start_spread, dtype=np.float64)
        corners = system.goal + np.array(np.meshgrid(*[[-1.0, 1.0]] * m, indexing="ij")).reshape(m, -1).T * spread
        s = corners
        peak = np.zeros(m)
        pol = lqr_policy(system, 1.0)
        for _ in range(system.horizon):
            s = system.step(s, pol.mean(s))
            peak = np.maximum(peak, np.abs(s - system.goal).max(axis=0))
        box = np.maximum(SAFE_FACTOR * spread, LQR_MARGIN * peak)
        box.setflags(write=False)
        system._maxdt_safe_box = box
    return box


def box_cost(system) -> float:
    """The largest per-step cost inside the safe box: worst corner of ``eᵀQe`` plus ``aᵀRa`` at the limits."""
    w = safe_box(system)
    m = len(w)
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * m, indexing="ij")).reshape(m, -1).T
    e = signs * w
    state = float(np.einsum("ni,ij,nj->n", e, system.Q, e).max())
    a = system.action_limit
    return state + float(np.abs(a) @ np.abs(system.R) @ np.abs(a))


def left_box(system, states: np.ndarray) -> np.ndarray:
    """(n, H+1) bool: from the first state outside the safe box on (absorbing), per trajectory."""
    w = safe_box(system)
    out = np.any(np.abs(np.asarray(states) - system.goal) > w, axis=-1)
    return np.logical_or.accumulate(out, axis=1)


def task_reward(env: BatchedEnv) -> RewardFn:
    """The task's quadratic reward ``r_t = r(s_t, a_t)`` for t = 0..H-1, vectorised (what PG learns from)."""
    system = env.system

    def fn(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        n, h, k = actions.shape
        s = states[:, :-1].reshape(n * h, -1)
        return system.reward(s, actions.reshape(n * h, k)).reshape(n, h)

    return fn


def bounded_reward(env: BatchedEnv) -> RewardFn:
    """The task reward bounded by the safe box: what every evaluation (J, J*, the curves) measures.

    A trajectory that leaves the safe box (:func:`safe_box`) pays :func:`box_cost` for that step
    and every later one, so a failing policy's cost does not depend on how it fails (a spinning
    and a hanging pole cost the same). Inside the box it is the quadratic task reward, so the LQR
    optimum, which never leaves the box, is unchanged. Learning keeps the quadratic
    :func:`task_reward` (a plateau outside the box would have no gradient).
    """
    system = env.system
    cost = box_cost(system)
    quadratic = task_reward(env)

    def fn(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        h = actions.shape[1]
        return np.where(left_box(system, states[:, :h]), -cost, quadratic(states, actions))

    return fn


def rollout(
    env: BatchedEnv,
    policy: LinearGaussianPolicy,
    initial_states: np.ndarray,
    horizon: int | None = None,
    rng: np.random.Generator | None = None,
    reward_fn: RewardFn | None = None,
) -> Rollouts:
    """Roll ``policy`` out from ``initial_states`` for ``horizon`` steps.

    With ``rng=None`` the policy acts deterministically (its mean); otherwise noise is drawn from
    ``rng``. Rewards come from ``reward_fn(states, actions)`` (default: the task reward).

    If the environment raises :class:`~maxdt_ros.core.env.EnvUnavailable` (it lost the episode,
    e.g. a simulator process died) and offers ``recover(exc, attempt)``, the partial rollout is
    discarded, ``rng`` is put back to its state at the start of this call and the rollout is done
    again from the same start states, for as long as ``recover`` returns True: the result is the
    one a run without the failure gives.
    """
    horizon = int(env.system.horizon if horizon is None else horizon)
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    recover = getattr(env, "recover", None)
    saved = rng.bit_generator.state if (rng is not None and recover is not None) else None
    attempt = 0
    while True:
        try:
            return _rollout_once(env, policy, initial_states, horizon, rng, reward_fn)
        except EnvUnavailable as exc:
            attempt += 1
            if recover is None or not recover(exc, attempt):
                raise
            if saved is not None:
                rng.bit_generator.state = saved


def _rollout_once(env, policy, initial_states, horizon, rng, reward_fn, deterministic_tail=None) -> Rollouts:
    s = env.reset(initial_states)
    n, m = s.shape
    k = policy.action_dim
    states = np.empty((n, horizon + 1, m))
    actions = np.empty((n, horizon, k))
    states[:, 0] = s
    # rows [0, split) act with noise, rows [split, n) deterministically (the evaluation riding along)
    split = n if deterministic_tail is None else n - deterministic_tail
    for t in range(horizon):
        if rng is None:
            a = policy.mean(s)
        elif split == n:
            a = policy.sample(s, rng)
        else:
            a = np.concatenate([policy.sample(s[:split], rng), policy.mean(s[split:])], axis=0)
        actions[:, t] = a
        s = env.step(a)
        states[:, t + 1] = s
    rewards = (reward_fn or task_reward(env))(states, actions)
    return Rollouts(states, actions, rewards)


def rollout_with_eval(env, policy, starts, eval_starts, horizon, rng, reward_fn=None, eval_reward_fn=None):
    """One batched rollout of the stochastic ``starts`` rows and the deterministic ``eval_starts``.

    Returns (training rollouts, evaluation return). The noise drawn and every state are those of
    two separate :func:`rollout` calls (dynamics are row-wise), in one pass over the environment.
    """
    starts = np.asarray(starts, dtype=np.float64)
    eval_starts = np.asarray(eval_starts, dtype=np.float64)
    n = starts.shape[0]
    horizon = int(env.system.horizon if horizon is None else horizon)
    recover = getattr(env, "recover", None)
    saved = rng.bit_generator.state if recover is not None else None
    attempt = 0
    while True:
        try:
            both = _rollout_once(env, policy, np.concatenate([starts, eval_starts]), horizon, rng,
                                 lambda st, ac: np.zeros(ac.shape[:2]), deterministic_tail=eval_starts.shape[0])
            break
        except EnvUnavailable as exc:
            attempt += 1
            if recover is None or not recover(exc, attempt):
                raise
            rng.bit_generator.state = saved
    tr_s, tr_a = both.states[:n], both.actions[:n]
    ev_s, ev_a = both.states[n:], both.actions[n:]
    train = Rollouts(tr_s, tr_a, (reward_fn or task_reward(env))(tr_s, tr_a))
    j = float((eval_reward_fn or bounded_reward(env))(ev_s, ev_a).mean(axis=1).mean())
    return train, j


def episodic_scores(policy: LinearGaussianPolicy, ro: Rollouts) -> np.ndarray:
    """ψ_i = Σ_t ∇_θ log π(a_t|s_t) for each trajectory, flattened to (n, n_features·k)."""
    f = policy.phi(ro.states[:, :-1])  # (n, H, P)
    e = (ro.actions - f @ policy.theta) / policy.sigma**2  # (n, H, k)
    return np.einsum("nhp,nhk->npk", f, e).reshape(ro.n, -1)


def reinforce_gradient(psi: np.ndarray, returns: np.ndarray) -> np.ndarray:
    """Episodic REINFORCE with the variance-optimal per-component baseline.

    ``b_h = E[ψ_h² R] / E[ψ_h²]``, ``g_h = E[ψ_h (R − b_h)]`` (Peters & Schaal 2008, Eq. 12).
    """
    psi2 = psi * psi
    denom = psi2.mean(axis=0)
    b = np.divide((psi2 * returns[:, None]).mean(axis=0), denom, out=np.zeros_like(denom), where=denom > 0)
    return (psi * (returns[:, None] - b)).mean(axis=0)


def enac_gradient(psi: np.ndarray, returns: np.ndarray, ridge: float = 1e-9) -> tuple[np.ndarray, float]:
    """Episodic natural actor-critic: regress ``R_i ≈ ψ_iᵀ w + J``; ``w`` is the natural gradient.

    ``ridge`` (relative to the mean diagonal) keeps the normal equations solvable when there are
    fewer trajectories than parameters. Returns ``(w, J)``.
    """
    n, p = psi.shape
    X = np.hstack([psi, np.ones((n, 1))])
    A = X.T @ X
    reg = ridge * max(np.trace(A) / (p + 1), 1e-300)
    A[np.diag_indices(p)] += reg
    sol = np.linalg.solve(A, X.T @ returns)
    return sol[:p], float(sol[p])


@dataclass
class PGConfig:
    """Settings of one policy-gradient run (see the module docstring for the step rule)."""

    method: str = "enac"
    iterations: int = 100
    rollouts: int = 50
    step_size: float = 0.05
    step_rule: str = "kl"
    ridge: float = 1e-9
    horizon: int | None = None
    step_decay: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in ("enac", "reinforce"):
            raise ValueError(f"method must be 'enac' or 'reinforce', got {self.method!r}")
        if self.step_rule not in ("kl", "fixed"):
            raise ValueError(f"step_rule must be 'kl' or 'fixed', got {self.step_rule!r}")
        if int(self.iterations) != self.iterations or self.iterations < 0:
            raise ValueError(f"iterations must be an integer >= 0, got {self.iterations!r}")
        if int(self.rollouts) != self.rollouts or self.rollouts < 2:
            raise ValueError(f"rollouts must be an integer >= 2, got {self.rollouts!r}")
        if not np.isfinite(self.step_size) or self.step_size <= 0:
            raise ValueError(f"step_size must be > 0, got {self.step_size!r}")
        if not np.isfinite(self.step_decay) or self.step_decay < 0:
            raise ValueError(f"step_decay must be >= 0, got {self.step_decay!r}")
        if self.ridge < 0:
            raise ValueError(f"ridge must be >= 0, got {self.ridge!r}")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon!r}")


@dataclass
class PGResult:
    """The learning history: θ before each update and after the last, returns per iteration."""

    policy: LinearGaussianPolicy
    thetas: list[np.ndarray] = field(default_factory=list)
    mean_returns: list[float] = field(default_factory=list)
    std_returns: list[float] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    wall_time: float = 0.0
    #: the rollouts of the last iteration (what its update learned from); not in :meth:`as_dict`
    rollouts: Rollouts | None = field(default=None, repr=False, compare=False)

    @property
    def iterations_done(self) -> int:
        return len(self.mean_returns)

    def checkpoint(self) -> dict:
        """Everything :func:`policy_gradient` needs to continue this run (JSON-safe, exact floats):
        :meth:`as_dict` plus the policy's noise and features."""
        return {**self.as_dict(), "sigma": self.policy.sigma.tolist(), "features": self.policy.features}

    @classmethod
    def from_checkpoint(cls, d: dict) -> "PGResult":
        """The inverse of :meth:`checkpoint`."""
        policy = LinearGaussianPolicy(np.asarray(d["theta"], dtype=np.float64), np.asarray(d["sigma"], dtype=np.float64),
                                      d.get("features", "state_bias"))
        return cls(policy=policy, thetas=[np.asarray(t, dtype=np.float64) for t in d["thetas"]],
                   mean_returns=[float(x) for x in d["mean_returns"]], std_returns=[float(x) for x in d["std_returns"]],
                   eval_returns=[float(x) for x in d["eval_returns"]], wall_time=float(d.get("wall_time", 0.0)))

    def as_dict(self) -> dict:
        return {
            "theta": self.policy.theta.tolist(),
            "thetas": [t.tolist() for t in self.thetas],
            "mean_returns": self.mean_returns,
            "std_returns": self.std_returns,
            "eval_returns": self.eval_returns,
            "wall_time": self.wall_time,
        }


def pg_step(policy: LinearGaussianPolicy, ro: Rollouts, config: PGConfig, iteration: int = 0) -> np.ndarray:
    """The new θ after update number ``iteration`` from the rollouts ``ro`` (scored by ``ro.rewards``)."""
    step = config.step_size / (1.0 + config.step_decay * iteration)
    psi = episodic_scores(policy, ro)
    R = ro.returns
    if config.method == "enac":
        g, _ = enac_gradient(psi, R, config.ridge)
    else:
        g = reinforce_gradient(psi, R)
    if config.step_rule == "kl":
        fisher_norm = float(np.mean((psi @ g) ** 2))
        scale = np.sqrt(2.0 * step / fisher_norm) if fisher_norm > 0 else 0.0
    else:
        scale = step
    return policy.theta + scale * g.reshape(policy.theta.shape)


def evaluate(env: BatchedEnv, policy: LinearGaussianPolicy, starts: np.ndarray, horizon: int | None = None,
             reward_fn: RewardFn | None = None) -> float:
    """Eq. 1 for the deterministic policy: mean over ``starts`` of the average reward.

    Default reward: :func:`bounded_reward` (the task reward, bounded by the safe box).
    """
    return float(rollout(env, policy, starts, horizon, None, reward_fn or bounded_reward(env)).returns.mean())


def policy_gradient(
    env: BatchedEnv,
    policy: LinearGaussianPolicy,
    config: PGConfig,
    rng: np.random.Generator,
    *,
    starts_fn: Callable[[np.random.Generator], np.ndarray] | None = None,
    reward_fn: RewardFn | None = None,
    eval_starts: np.ndarray | None = None,
    eval_reward_fn: RewardFn | None = None,
    callback: Callable[[int, PGResult], None] | None = None,
    resume: PGResult | None = None,
) -> PGResult:
    """Run ``config.iterations`` policy-gradient updates from ``policy``.

    Each iteration draws ``config.rollouts`` start states with ``starts_fn(rng)`` (default: the
    task's start distribution), rolls the stochastic policy out, scores the trajectories with
    ``reward_fn`` (default: the task reward) and takes one step. With ``eval_starts``, the
    deterministic policy is evaluated before every update and after the last (so the curve has
    ``iterations + 1`` points, index 0 being the initial policy).

    ``resume`` continues a run from its :meth:`PGResult.checkpoint` as ``callback`` saw it after
    some iteration (``policy`` is then ignored); ``rng`` must be in the state it had at that
    moment. The result equals the one of the uninterrupted run.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    system = env.system
    if not policy.state_dim_ok(system.state_dim) or policy.action_dim != system.action_dim:
        raise ValueError(
            f"policy shape {policy.theta.shape} ({policy.features}) does not fit {system.name} "
            f"with {system.state_dim} states and {system.action_dim} actions"
        )
    starts_fn = starts_fn or (lambda g: system.sample_start(g, config.rollouts))
    result = PGResult(policy=policy.copy())
    start = 0
    if resume is not None:
        start = resume.iterations_done
        if len(resume.thetas) != start or len(resume.std_returns) != start or start > config.iterations or \
                len(resume.eval_returns) != (start if eval_starts is not None else 0):
            raise ValueError(f"resume: inconsistent checkpoint ({len(resume.thetas)} thetas, {start} returns, "
                             f"{len(resume.eval_returns)} evaluations) for {config.iterations} iterations"
                             f"{' with' if eval_starts is not None else ' without'} evaluation")
        result = PGResult(policy=resume.policy.copy(), thetas=[t.copy() for t in resume.thetas],
                          mean_returns=list(resume.mean_returns), std_returns=list(resume.std_returns),
                          eval_returns=list(resume.eval_returns), wall_time=resume.wall_time)
    t0 = time.perf_counter() - result.wall_time
    for it in range(start, config.iterations + 1):
        current = result.policy
        result.thetas.append(current.theta.copy())
        if it == config.iterations:
            if eval_starts is not None:
                result.eval_returns.append(evaluate(env, current, eval_starts, config.horizon, eval_reward_fn))
            break
        if eval_starts is not None:
            ro, j = rollout_with_eval(env, current, starts_fn(rng), eval_starts, config.horizon, rng, reward_fn,
                                      eval_reward_fn)
            result.eval_returns.append(j)
        else:
            ro = rollout(env, current, starts_fn(rng), config.horizon, rng, reward_fn)
        R = ro.returns
        result.mean_returns.append(float(R.mean()))
        result.std_returns.append(float(R.std()))
        result.policy = current.with_theta(pg_step(current, ro, config, it))
        result.rollouts = ro
        result.wall_time = time.perf_counter() - t0
        if callback is not None:
            callback(it, result)
    result.wall_time = time.perf_counter() - t0
    return result
