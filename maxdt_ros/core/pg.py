"""Batched rollouts and episodic policy gradient: REINFORCE with the optimal baseline, eNAC, and
natural G(PO)MDP under an acceptance rule (the improvement phase, lines 9-11).

Everything runs through the :class:`~maxdt_ros.core.env.BatchedEnv` interface, so the same code
learns in-process and over the ROS graph. All randomness (start states, exploration noise) comes
from the ``numpy.random.Generator`` handed in, in a fixed order: per iteration, first the start
states, then one ``(n, k)`` standard-normal draw per time step (with the acceptance rule, its
acceptance starts are drawn once, first).

Step-size rule (``step_rule``):

``"kl"`` (default)
    ``Δθ = sqrt(2ε / (gᵀ F g)) · g`` with ``F = mean(ψ ψᵀ)`` the episodic Fisher information and
    ``ε = step_size``: the step whose second-order KL divergence between the old and new
    trajectory distributions is ε (Peters & Schaal 2008). Invariant to the scale of the rewards,
    so one ε serves every task.
``"fixed"``
    ``Δθ = step_size · g``.

Without the acceptance rule the step shrinks as ``step_size / (1 + step_decay · iteration)``
(``step_decay = 0``: constant) and every step is taken: at the optimum the gradient is noise and a
fixed-KL step walks away from it (measured on dev seeds 1000-1004 from the target's own LQR:
log₁₀ J/J* 0 -> 0.005-0.02 on cp_to_cp, 0.09-0.11 on qr_to_qr, 0.04-0.05 on 3cp_to_3cp).

The acceptance rule (``accept > 0``, the improvement phase of every row)
    ``accept`` of the ``rollouts`` episodes of each iteration run the *candidate* θ deterministically
    from fixed acceptance starts (drawn once from the generator), in the same batch as its
    ``rollouts - accept`` exploring episodes (so the x-axis counts them). The candidate replaces
    the incumbent only if its return on those starts is at least the incumbent's; the trust
    radius ε then grows (``· grow``, at most ``step_size``), else it shrinks (``· shrink``) and the
    gradient estimated around the rejected candidate is pooled with the incumbent's (more
    rollouts where steps stop paying, i.e. near the optimum). The next candidate is the incumbent
    plus the KL step of radius ε along the pooled direction. The result's policy and curve are
    the incumbent's, so the returned policy is never worse than the start on the acceptance
    starts, and only by the difference between two start sets on the evaluation starts (for an
    LQR-like task one gain is optimal from every start). Why this rule: measured on dev seeds
    (benchmarks/bench_improve.py) it keeps the target's own LQR at log₁₀ J/J* ≤ 0.0001 on
    cp_to_cp, qr_to_qr, sm_to_cp and 3cp_to_3cp, where every step taken drifted; a
    signal-to-noise step alone would still take noisy steps.
    ``method="npg"`` (natural G(PO)MDP, :func:`npg_direction`: per-step scores times the reward
    to go less a quadratic value baseline, premultiplied by the Gaussian policy's exact Fisher
    matrix) is the estimator it uses: from the default row's θ_T⁽⁰⁾ it converged further than eNAC
    under the same rule (cp_to_cp 0.04 -> 0.001 against 0.02; qr_to_qr 0.15 -> 0.07 against 0.13, mean of 5 seeds).

The improvement's own exploration noise (``PGConfig.sigma``; None: the policy's σ)
    The run learns with that σ (it is the run of the same θ with that σ, bit for bit) and the
    returned policy has the caller's σ again. Why: the quadrotor's σ = 0.3 N per rotor is 60 % of
    its 0.5 N action limit, so exploring actions saturate and the gradient of the noisy objective
    no longer points to the deterministic optimum: from π*_S the natural G(PO)MDP stalled at
    log₁₀ J/J* 0.04-0.11 and from θ = 0 at 1.6-1.8; with σ = 0.03 (qr_to_qr, qr_to_qr_remapped)
    or 0.05 with ``shrink`` 0.7 (qr_to_qr_real, where sensor and process noise need more
    exploration) it ends at ≤ 0.007 (≤ 0.02 under conditions) from both, on dev seeds 1000-1007
    (benchmarks/bench_improve.py --rule; the scenario files' ``improve:`` blocks).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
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
    actions (before saturation: the likelihood is of these); ``rewards`` (n, H). ``states`` are
    what the environment returned (under sensor noise the observed states: what the policy acted
    on and the rewards are computed from); ``true_states`` (n, H+1, m), where the environment
    offers them (``env.true_states``, a task with sensor noise in-process), are the plant's true
    states, on which success and falls are judged (:func:`~maxdt_ros.core.metrics.judged_states`);
    None where the returned states are the true ones.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    true_states: np.ndarray | None = None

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
    # the true states where the environment keeps them apart from the observed ones (sensor noise)
    true = getattr(env, "true_states", None)
    true_states = None
    if true is not None:
        true_states = np.empty((n, horizon + 1, m))
        true_states[:, 0] = true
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
        if true_states is not None:
            true_states[:, t + 1] = env.true_states
    rewards = (reward_fn or task_reward(env))(states, actions)
    return Rollouts(states, actions, rewards, true_states)


def rollout_with_eval(env, policy, starts, eval_starts, horizon, rng, reward_fn=None, eval_reward_fn=None):
    """One batched rollout of the stochastic ``starts`` rows and the deterministic ``eval_starts``.

    Returns (training rollouts, evaluation return). The noise drawn and every state are those of
    two separate :func:`rollout` calls (dynamics are row-wise), in one pass over the environment.
    """
    train, per_row = rollout_with_tail(env, policy, starts, eval_starts, horizon, rng, reward_fn, eval_reward_fn)
    return train, float(per_row.mean())


def rollout_with_tail(env, policy, starts, tail_starts, horizon, rng, reward_fn=None, tail_reward_fn=None):
    """:func:`rollout_with_eval` with the deterministic rows' returns one by one (``(n_tail,)``)."""
    starts = np.asarray(starts, dtype=np.float64)
    tail_starts = np.asarray(tail_starts, dtype=np.float64)
    n = starts.shape[0]
    horizon = int(env.system.horizon if horizon is None else horizon)
    recover = getattr(env, "recover", None)
    saved = rng.bit_generator.state if recover is not None else None
    attempt = 0
    while True:
        try:
            both = _rollout_once(env, policy, np.concatenate([starts, tail_starts]), horizon, rng,
                                 lambda st, ac: np.zeros(ac.shape[:2]), deterministic_tail=tail_starts.shape[0])
            break
        except EnvUnavailable as exc:
            attempt += 1
            if recover is None or not recover(exc, attempt):
                raise
            rng.bit_generator.state = saved
    tr_s, tr_a = both.states[:n], both.actions[:n]
    ev_s, ev_a = both.states[n:], both.actions[n:]
    train = Rollouts(tr_s, tr_a, (reward_fn or task_reward(env))(tr_s, tr_a),
                     None if both.true_states is None else both.true_states[:n])
    return train, (tail_reward_fn or bounded_reward(env))(ev_s, ev_a).mean(axis=1)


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
    #: > 0: the acceptance rule (module docstring): this many of the ``rollouts`` episodes per
    #: iteration are the deterministic candidate on fixed acceptance starts
    accept: int = 0
    #: trust-region factors of the acceptance rule: ε · grow after an accepted step (at most
    #: ``step_size``), ε · shrink after a rejected one
    grow: float = 1.5
    shrink: float = 0.5
    #: the exploration noise σ (per action or one for all, the policy's action units) of this run;
    #: None: the policy's own. The returned policy has the caller's σ again (module docstring)
    sigma: float | list | None = None

    @property
    def stochastic_rollouts(self) -> int:
        """Rollouts per iteration that explore (the rest, ``accept``, test the candidate)."""
        return int(self.rollouts) - int(self.accept)

    def __post_init__(self) -> None:
        if self.method not in ("enac", "reinforce", "npg"):
            raise ValueError(f"method must be 'enac', 'reinforce' or 'npg', got {self.method!r}")
        if self.method == "npg" and not self.accept:
            raise ValueError("method 'npg' runs with the acceptance rule only (accept > 0)")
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
        if int(self.accept) != self.accept or self.accept < 0 or (self.accept and self.rollouts - self.accept < 2):
            raise ValueError(f"accept must be an integer >= 0 that leaves >= 2 of the {self.rollouts} rollouts to "
                             f"explore, got {self.accept!r}")
        if not (np.isfinite(self.grow) and self.grow >= 1.0):
            raise ValueError(f"grow must be >= 1, got {self.grow!r}")
        if not (np.isfinite(self.shrink) and 0.0 < self.shrink < 1.0):
            raise ValueError(f"shrink must be in (0, 1), got {self.shrink!r}")
        if self.sigma is not None:
            sig = np.asarray(self.sigma, dtype=np.float64)
            if sig.ndim > 1 or sig.size == 0 or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
                raise ValueError(f"sigma must be None or finite values > 0 (one, or one per action), got {self.sigma!r}")


@dataclass
class PGResult:
    """The learning history: θ before each update and after the last, returns per iteration."""

    policy: LinearGaussianPolicy
    thetas: list[np.ndarray] = field(default_factory=list)
    mean_returns: list[float] = field(default_factory=list)
    std_returns: list[float] = field(default_factory=list)
    eval_returns: list[float] = field(default_factory=list)
    wall_time: float = 0.0
    #: the acceptance rule's state (JSON-safe; None without it): acceptance starts, incumbent's
    #: returns, candidate, trust radius, pooled direction, accepted flag per iteration
    accept: dict | None = None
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
                   eval_returns=[float(x) for x in d["eval_returns"]], wall_time=float(d.get("wall_time", 0.0)),
                   accept=_copy_state(d.get("accept")))

    def as_dict(self) -> dict:
        extra = {} if self.accept is None else {"accept": _copy_state(self.accept)}
        return {**extra, 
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
    if config.sigma is not None:
        sig = np.asarray(config.sigma, dtype=np.float64)
        if sig.size not in (1, policy.action_dim):
            raise ValueError(f"config.sigma has {sig.size} values for {policy.action_dim} actions")
        obs = getattr(system, "observation", None)
        if obs is not None:  # given in the task's own action units, as the policies' σ (transfer.trace_sigma)
            sig = np.broadcast_to(sig, (policy.action_dim,)) * np.abs(obs.action.scale)
        caller_sigma = policy.sigma
        explore = LinearGaussianPolicy(policy.theta, sig, policy.features)
        if resume is not None:
            resume = PGResult.from_checkpoint({**resume.checkpoint(), "sigma": explore.sigma.tolist()})
        result = policy_gradient(env, explore, replace(config, sigma=None), rng, starts_fn=starts_fn,
                                 reward_fn=reward_fn, eval_starts=eval_starts, eval_reward_fn=eval_reward_fn,
                                 callback=callback, resume=resume)
        result.policy = LinearGaussianPolicy(result.policy.theta, caller_sigma, result.policy.features)
        return result
    if config.accept:
        return _accept_gradient(env, policy, config, rng, starts_fn, reward_fn, eval_starts, eval_reward_fn,
                                callback, resume)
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


def _copy_state(state: dict | None) -> dict | None:
    """A deep copy of the acceptance state (lists of floats, so a checkpoint shares nothing)."""
    if state is None:
        return None
    import copy

    return copy.deepcopy(state)


def _direction(policy: LinearGaussianPolicy, ro: Rollouts, config: PGConfig) -> tuple[np.ndarray, np.ndarray]:
    """The gradient estimate of ``config.method`` (flat) and the episodic Fisher matrix ``mean(ψ ψᵀ)``."""
    if config.method == "npg":
        return npg_direction(policy, ro, config.ridge)
    psi = episodic_scores(policy, ro)
    R = ro.returns
    g = enac_gradient(psi, R, config.ridge)[0] if config.method == "enac" else reinforce_gradient(psi, R)
    return g, psi.T @ psi / psi.shape[0]


def value_baseline(states: np.ndarray, to_go: np.ndarray, ridge: float = 1e-9) -> np.ndarray:
    """Least-squares fit of the reward to go on quadratic features of the state, each also times
    the elapsed fraction t/H (a near-LQR policy's value is nearly quadratic in the state and
    shrinks with the time left); the fitted values, (n, H). A baseline: it lowers the variance,
    the score having mean zero at every state."""
    n, h, m = states.shape
    s = states.reshape(n * h, m)
    iu = np.triu_indices(m)
    quad = (s[:, :, None] * s[:, None, :])[:, iu[0], iu[1]]
    base = np.hstack([quad, s, np.ones((n * h, 1))])
    frac = np.tile(np.arange(h) / h, n)[:, None]
    X = np.hstack([base, base * frac])
    X = X / np.maximum(np.abs(X).max(axis=0), 1e-300)
    # einsum, not BLAS, for the tall products: multi-threaded BLAS in the suite's row threads on a
    # loaded machine took 0.5 s for what takes 1 ms on one thread (measured)
    A = np.einsum("ni,nj->ij", X, X)
    A[np.diag_indices_from(A)] += max(ridge, 1e-9) * max(np.trace(A) / len(A), 1e-300)
    coef = np.linalg.solve(A, np.einsum("ni,n->i", X, to_go.reshape(-1)))
    return np.einsum("ni,i->n", X, coef).reshape(n, h)


def npg_direction(policy: LinearGaussianPolicy, ro: Rollouts, ridge: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Natural G(PO)MDP: per-step scores times the reward to go (less a per-step mean baseline),
    premultiplied by the inverse of the Gaussian policy's exact trajectory Fisher matrix
    ``Σ_t E[Φ Φᵀ] ⊗ diag(σ⁻²)``. Returns the natural gradient (flat) and that Fisher matrix.

    Each step's noise is credited only with the rewards after it, and the Fisher matrix is an
    average over n·H states rather than n episodes: far less noise than eNAC's episodic
    regression when there are about as many parameters as rollouts (quadrotor: 28 and 40).
    """
    f = policy.phi(ro.states[:, :-1])  # (n, H, P)
    e = (ro.actions - f @ policy.theta) / policy.sigma**2  # (n, H, k)
    n, h = ro.rewards.shape
    to_go = np.cumsum(ro.rewards[:, ::-1], axis=1)[:, ::-1] / h
    adv = to_go - value_baseline(ro.states[:, :-1], to_go, ridge)
    F2 = f.reshape(n * h, -1)
    g = np.einsum("np,nk->pk", F2 * adv.reshape(-1, 1), e.reshape(n * h, -1)) / n
    A = np.einsum("np,nq->pq", F2, F2) / n
    A[np.diag_indices_from(A)] += ridge * max(np.trace(A) / len(A), 1e-300)
    w = np.linalg.solve(A, g) * policy.sigma**2
    return w.reshape(-1), np.kron(A, np.diag(policy.sigma**-2.0))


def _propose(theta: np.ndarray, g: np.ndarray, fisher: np.ndarray, radius: float, config: PGConfig) -> np.ndarray:
    """θ + the step of size ``radius`` along ``g`` (KL radius for ``kl``, a factor for ``fixed``)."""
    if config.step_rule == "kl":
        fisher_norm = float(g @ fisher @ g)
        scale = np.sqrt(2.0 * radius / fisher_norm) if fisher_norm > 0 else 0.0
    else:
        scale = radius
    return theta + scale * g.reshape(theta.shape)


def _accept_gradient(env, policy, config, rng, starts_fn, reward_fn, eval_starts, eval_reward_fn, callback,
                     resume) -> PGResult:
    """:func:`policy_gradient` with the acceptance rule (``config.accept > 0``; module docstring)."""
    system = env.system
    n_explore = config.stochastic_rollouts
    starts_fn = starts_fn or (lambda g: system.sample_start(g, n_explore))
    with_eval = eval_starts is not None
    if resume is None:
        state = {"starts": system.sample_start(rng, config.accept).tolist(), "candidate": policy.theta.tolist(),
                 "incumbent_accept": None, "incumbent_eval": None, "radius": float(config.step_size),
                 "g_sum": None, "fisher_sum": None, "pooled": 0, "accepted": []}
        result = PGResult(policy=policy.copy(), accept=state)
        start = 0
    else:
        start = resume.iterations_done
        state = _copy_state(resume.accept)
        n_points = start + 1 if start else 0
        if state is None or len(resume.thetas) != n_points or len(resume.std_returns) != start or \
                start > config.iterations or len(resume.eval_returns) != (n_points if with_eval else 0) or \
                len(state["accepted"]) != start:
            raise ValueError(f"resume: inconsistent checkpoint ({len(resume.thetas)} thetas, {start} returns, "
                             f"{len(resume.eval_returns)} evaluations, acceptance state "
                             f"{'missing' if state is None else 'present'}) for {config.iterations} iterations "
                             f"with the acceptance rule{' and' if with_eval else ' without'} evaluation")
        result = PGResult(policy=resume.policy.copy(), thetas=[t.copy() for t in resume.thetas],
                          mean_returns=list(resume.mean_returns), std_returns=list(resume.std_returns),
                          eval_returns=list(resume.eval_returns), wall_time=resume.wall_time, accept=state)
    accept_starts = np.asarray(state["starts"], dtype=np.float64)
    t0 = time.perf_counter() - result.wall_time
    if config.iterations == 0:
        result.thetas.append(policy.theta.copy())
        if with_eval:
            result.eval_returns.append(evaluate(env, policy, eval_starts, config.horizon, eval_reward_fn))
    for it in range(start, config.iterations):
        cand = result.policy.with_theta(np.asarray(state["candidate"], dtype=np.float64))
        tail = accept_starts if not with_eval else np.concatenate([accept_starts, eval_starts])
        ro, per_row = rollout_with_tail(env, cand, starts_fn(rng), tail, config.horizon, rng, reward_fn,
                                        eval_reward_fn)
        j_acc = float(per_row[:config.accept].mean())
        j_eval = float(per_row[config.accept:].mean()) if with_eval else None
        g, fisher = _direction(cand, ro, config)
        first = state["incumbent_accept"] is None
        ok = first or j_acc >= state["incumbent_accept"]
        if ok:
            if not first:
                state["radius"] = min(state["radius"] * config.grow, float(config.step_size))
            state.update(incumbent_accept=j_acc, incumbent_eval=j_eval, g_sum=g.tolist(),
                         fisher_sum=fisher.tolist(), pooled=1)
            result.policy = cand
        else:
            # rollouts at a rejected candidate (inside the trust region) refine the direction at the incumbent
            state["radius"] *= config.shrink
            state.update(g_sum=(np.asarray(state["g_sum"]) + g).tolist(),
                         fisher_sum=(np.asarray(state["fisher_sum"]) + fisher).tolist(), pooled=state["pooled"] + 1)
        state["accepted"].append(bool(ok))
        if first:  # point 0: the start policy
            result.thetas.append(cand.theta.copy())
            if with_eval:
                result.eval_returns.append(j_eval)
        result.thetas.append(result.policy.theta.copy())
        if with_eval:
            result.eval_returns.append(state["incumbent_eval"])
        R = ro.returns
        result.mean_returns.append(float(R.mean()))
        result.std_returns.append(float(R.std()))
        k = state["pooled"]
        state["candidate"] = _propose(result.policy.theta, np.asarray(state["g_sum"]) / k,
                                      np.asarray(state["fisher_sum"]) / k, state["radius"], config).tolist()
        result.rollouts = ro
        result.wall_time = time.perf_counter() - t0
        if callback is not None:
            callback(it, result)
    result.wall_time = time.perf_counter() - t0
    return result
