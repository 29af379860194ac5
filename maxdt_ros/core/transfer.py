"""MAXDT-PG, Algorithm 1 of the paper, line by line.

Learn χ_S (lines 1-2) from n_S optimal source traces and n_T random-policy target traces; take m
target start states (3), map them to the source with χ_S⁺ (4), roll π*_S out there (5), map the
states back with χ_S into reflected target trajectories (6), score target rollouts from the same
start states by the tracking cost of Eq. 9 (7), and minimise Eq. 8 by policy gradient to get θ_T⁽⁰⁾
(8); then policy gradient on the target reward from θ_T⁽⁰⁾ (9-11).

Every random choice draws from one of the named streams of :func:`rng_streams`, so a run split
over processes (the ROS graph) draws exactly the numbers an in-process run draws.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from .env import BatchedEnv
from .mapping import InterStateMapping
from .pg import PGConfig, PGResult, Rollouts, bounded_reward, evaluate, policy_gradient, rollout
from .metrics import rank_candidates, success
from .policy import LinearGaussianPolicy
from .systems import System
from .align import DEFAULT_ALIGNER, AlignContext, Traces, align as align_traces
from .handover import action_map, fit_policy, mapped_policy, model_actions, reflection_gain

__all__ = [
    "STREAMS",
    "rng_streams",
    "TransferConfig",
    "TransferResult",
    "sample_traces",
    "trace_points",
    "learn_mapping",
    "reflect",
    "tracking_cost",
    "tracking_reward",
    "initialise_target",
    "run_maxdt",
    "null_mapping",
    "initial_policy",
    "ideal_reflection",
    "reference_mapping",
    "DEFAULT_CURRICULA",
    "INIT_STARTS",
    "INIT_METHODS",
    "mapped_policy",
    "start_policy",
    "initial_target_policy",
    "trace_policy",
]

#: where line 8 starts (``TransferConfig.init_start``) and how it gets θ_T⁽⁰⁾ (``init_method``)
INIT_STARTS = ("random", "zero", "mapped", "source", "arx")
INIT_METHODS = ("track", "fit", "fit_track", "none")

#: the horizon curriculum each target system needs in line 8 (that of π*_S on the system)
DEFAULT_CURRICULA = {
    "mass_spring_damper": (),
    "cart_pole": (10, 20, 40, 80, 150),
    "quadrotor": (10, 20, 40, 80, 150),
    "three_link_cart_pole": (10, 20, 40, 80, 150, 300),
}

#: named random streams, in a fixed order (adding one at the end keeps the others' numbers)
STREAMS = ("random_init", "source_traces", "target_traces", "start_states", "init", "improve", "baseline")


def rng_streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators, one per purpose, all derived from ``seed``."""
    children = np.random.SeedSequence(int(seed)).spawn(len(STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(STREAMS, children)}


@dataclass
class TransferConfig:
    """The inputs of Algorithm 1 that are not tasks or policies.

    Parameters
    ----------
    n_source, n_target : int
        n_S optimal source traces and n_T random target traces for the alignment (line 1).
    k, mu, d, graph, top_q, scale, constraint : see :func:`maxdt_ros.core.uma.align`.
        ``constraint`` defaults to ``"joint"`` here (D of Eq. 6 is the degree of the joint graph,
        as in Wang & Mahadevan's UMA): with the within-domain degrees only, trajectory sets whose
        cross-domain similarities are nearly uniform decouple the eigenproblem, every eigenvector
        lives in one domain, and χ_S degenerates (entries ~10³ between two mass-spring-dampers;
        measured, see the closing note of the transfer issue).
    center : bool
        Centre each domain's points before aligning (χ_S is then affine, with the domain means as
        offsets). Default ``False``: χ_S stays linear, as in Eq. 7, so goal states at the origin
        map onto each other; centring on random target traces that drift away shifts the
        reflected goal (measured: lower gap closed in every scenario tried).
    source_trace_horizon, target_trace_horizon : int, optional
        H_S and H_T of the alignment traces (the paper allows them to differ); default: the
        task horizons. Short random target traces stay near the start region.
    stride : int
        Keep every ``stride``-th state of each trace as an alignment point (1: all of them).
    aligner : dict
        The aligner of lines 1-2 (:mod:`maxdt_ros.core.align`): ``{"name": ..., **params}`` (a bare
        name is accepted); default :data:`~maxdt_ros.core.align.DEFAULT_ALIGNER` (``dynamics``), the
        package's one default. ``uma`` (the paper's) takes k, mu, d, ... from the fields above.
    m : int
        Initial target states (line 3).
    init_repeats : int
        Target rollouts per start state per iteration of the tracking phase (line 8).
    init : PGConfig
        Policy gradient on Eq. 8 (line 8); ``init.rollouts`` is ignored (m · init_repeats).
    init_horizons : tuple of int
        Horizon curriculum for line 8 (each stage runs ``init.iterations``); empty: the target
        horizon only. An unstable target needs one, as π*_S does (:data:`DEFAULT_CURRICULA`,
        which the suite uses when a scenario names none): from a random θ over the full
        horizon, tracking even the target's own optimal trajectories does not stabilise a pole.
    init_start : {"random", "zero", "mapped", "source"}
        Where line 8 starts: the paper's random θ (default; the same θ for every row of a seed),
        θ = 0, the mapped policy a_T = C · π*_S(χ_S⁺ s_T) (:func:`~maxdt_ros.core.handover.mapped_policy`,
        C from :func:`~maxdt_ros.core.handover.action_map`), or π*_S as it is (equal dims only).
    init_method : {"track", "fit", "fit_track", "none"}
        How line 8 gets θ_T⁽⁰⁾ from its start: the paper's tracking PG on Eq. 8 (``track``);
        ridge least squares on the reflected states and the actions that follow them (``fit``:
        C applied to π*_S's actions, or the actions a target model fitted to the alignment traces
        needs; the ideal reflection brings its own), then tracking PG from there (``fit_track``);
        or the start itself (``none``: zero-shot).
    candidates : tuple of str
        Other starts (of ``INIT_STARTS``) to compare with θ_T⁽⁰⁾ on the m line-3 start states
        (the first ``select_starts`` of them, if set),
        deterministically (one target episode per start each, counted); the best is kept (success first, then
        return: :func:`initial_target_policy`). E.g. ``[source]``
        keeps π*_S where it already works better than the mapped policy (skipped, as ``None``,
        where the tasks' dims differ; with no candidate left nothing is evaluated or spent).
    select_starts : int, optional
        The selection scores each candidate on the first ``select_starts`` line-3 starts only
        (default: all m): fewer target episodes for a coarser comparison.
    model_check : float, optional
        With ``init_start: arx`` and candidates: a factor ≥ 1. The ARX model's prediction of the
        ARX LQR's cost on the selection's starts is checked against the target's; where they agree
        within the factor (every start a success), candidates the model predicts cost more than the
        factor above the ARX LQR are not run on the target (:class:`_ModelCheck`). None: all run.
    fit_ridge : float
        Relative ridge of ``fit`` (:func:`~maxdt_ros.core.handover.fit_policy`).
    trace_policy : {"random", "zero"}
        The policy that draws the n_T target alignment traces (line 1): the seed's random θ (the
        paper's) or θ = 0, so that only the exploration noise σ excites the target: traces that
        do not depend on the units the target's sensors report in (a random gain per degree or
        per centimetre saturates the actuator where the same gain per radian or metre does not).
    improve : PGConfig
        Policy gradient on the target reward (lines 9-11); ``improve.rollouts`` is z_T.
    sigma : float
        Exploration noise of the target policy (random traces, lines 9-11).
    init_sigma : float, optional
        Exploration noise during the tracking phase (line 8); default ``sigma``. Noise makes a
        stiffer policy track better on average, so a large value biases θ_T⁽⁰⁾ towards high gains.
    random_scale : float
        Standard deviation of the random initial target parameters.
    """

    n_source: int = 20
    n_target: int = 10
    k: int = 4
    mu: float = 1.0
    d: int | None = None
    graph: str = "heat"
    top_q: int | None = None
    scale: float = 1.0
    constraint: str = "joint"
    center: bool = False
    source_trace_horizon: int | None = None
    target_trace_horizon: int | None = None
    stride: int = 1
    m: int = 20
    init_repeats: int = 3
    init: PGConfig = field(default_factory=lambda: PGConfig(iterations=30, rollouts=60, step_size=0.3))
    init_horizons: tuple[int, ...] = ()
    improve: PGConfig = field(default_factory=lambda: PGConfig(iterations=30, rollouts=50, step_size=0.3))
    sigma: float = 1.0
    init_sigma: float | None = None
    random_scale: float = 1.0
    aligner: dict = field(default_factory=lambda: {"name": DEFAULT_ALIGNER})
    init_start: str = "random"
    init_method: str = "track"
    candidates: tuple[str, ...] = ()
    fit_ridge: float = 1e-6
    trace_policy: str = "random"
    select_starts: int | None = None
    model_check: float | None = None

    def __post_init__(self) -> None:
        if self.trace_policy not in ("random", "zero"):
            raise ValueError(f"trace_policy: expected 'random' or 'zero', got {self.trace_policy!r}")
        if self.init_start not in INIT_STARTS:
            raise ValueError(f"init_start: expected one of {', '.join(INIT_STARTS)}, got {self.init_start!r}")
        if self.init_method not in INIT_METHODS:
            raise ValueError(f"init_method: expected one of {', '.join(INIT_METHODS)}, got {self.init_method!r}")
        self.candidates = tuple(self.candidates)
        bad = [c for c in self.candidates if c not in INIT_STARTS]
        if bad:
            raise ValueError(f"candidates: unknown start {bad[0]!r}; known: {', '.join(INIT_STARTS)}")
        if not (np.isfinite(self.fit_ridge) and self.fit_ridge >= 0):
            raise ValueError(f"fit_ridge must be >= 0, got {self.fit_ridge!r}")
        if isinstance(self.aligner, str):
            self.aligner = {"name": self.aligner}
        if not isinstance(self.aligner, dict) or not isinstance(self.aligner.get("name"), str):
            raise ValueError(f"aligner: expected a name or a mapping with 'name', got {self.aligner!r}")
        if self.model_check is not None and not (isinstance(self.model_check, (int, float, np.floating))
                                                 and not isinstance(self.model_check, bool)
                                                 and np.isfinite(self.model_check) and self.model_check >= 1):
            raise ValueError(f"model_check must be a factor >= 1 or null, got {self.model_check!r}")
        if self.select_starts is not None and (not isinstance(self.select_starts, (int, np.integer))
                                               or isinstance(self.select_starts, bool) or self.select_starts < 1):
            raise ValueError(f"select_starts must be a positive integer or null, got {self.select_starts!r}")
        for name in ("n_source", "n_target", "k", "stride", "m", "init_repeats"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.m * self.init_repeats < 2:
            raise ValueError(f"m * init_repeats must be >= 2, got {self.m} * {self.init_repeats}")
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"sigma must be > 0, got {self.sigma!r}")
        if self.init_sigma is not None and not (np.isfinite(self.init_sigma) and self.init_sigma > 0):
            raise ValueError(f"init_sigma must be > 0, got {self.init_sigma!r}")
        if not (np.isfinite(self.random_scale) and self.random_scale >= 0):
            raise ValueError(f"random_scale must be >= 0, got {self.random_scale!r}")
        self.init_horizons = tuple(int(h) for h in self.init_horizons)
        if any(h < 1 for h in self.init_horizons):
            raise ValueError(f"init_horizons must be positive, got {self.init_horizons}")
        for name in ("source_trace_horizon", "target_trace_horizon"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, (int, np.integer)) or v < 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("init", "improve"):
            v = getattr(self, name)
            if isinstance(v, dict):
                setattr(self, name, PGConfig(**v))
            elif not isinstance(v, PGConfig):
                raise ValueError(f"{name} must be a PGConfig or a mapping, got {type(v).__name__}")

    def as_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.__dict__.copy() if isinstance(v, PGConfig) else (list(v) if isinstance(v, tuple) else v)
        return out


@dataclass
class TransferResult:
    """What Algorithm 1 produced, with enough of its intermediates to inspect and plot."""

    mapping: InterStateMapping
    random_policy: LinearGaussianPolicy
    initial_policy: LinearGaussianPolicy  # θ_T⁽⁰⁾
    init: PGResult
    improve: PGResult | None
    start_states: np.ndarray  # (m, m_T)
    reflected: np.ndarray | None  # (m, H+1, m_T); None where no reflection was needed (zero-shot)
    timings: dict = field(default_factory=dict)
    #: target episodes spent, by phase: alignment traces, line 8 (tracking rollouts), selection
    episodes: dict = field(default_factory=dict)
    #: the start each candidate compared in the selection, and its return on the line-3 starts
    selection: dict = field(default_factory=dict)

    @property
    def policy(self) -> LinearGaussianPolicy:
        return self.improve.policy if self.improve is not None else self.initial_policy


def sample_traces(env: BatchedEnv, policy: LinearGaussianPolicy, n: int, rng: np.random.Generator,
                  horizon: int | None = None, stochastic: bool = True) -> Rollouts:
    """n traces of ``policy`` from the task's start distribution (start states, then noise, from ``rng``)."""
    starts = env.system.sample_start(rng, n)
    return rollout(env, policy, starts, horizon, rng if stochastic else None)


def trace_points(states: np.ndarray, stride: int = 1) -> np.ndarray:
    """Flatten traces (n, H+1, m) to an unordered point set (the paper's X), every ``stride``-th state."""
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 3:
        raise ValueError(f"traces: expected shape (n, H+1, m), got {states.shape}")
    return states[:, ::stride].reshape(-1, states.shape[2])


def aligner_spec(cfg: TransferConfig) -> tuple[str, dict]:
    """The aligner's name and parameters; ``uma`` takes its defaults from the config's UMA fields."""
    name = cfg.aligner["name"]
    params = {k: v for k, v in cfg.aligner.items() if k != "name"}
    if name == "uma":
        params = {"k": cfg.k, "mu": cfg.mu, "d": cfg.d, "scale": cfg.scale, "graph": cfg.graph, "top_q": cfg.top_q,
                  "constraint": cfg.constraint, "center": cfg.center, "stride": cfg.stride, **params}
    return name, params


def learn_mapping(source, target, cfg: TransferConfig, source_system: System, target_system: System,
                  source_policy: LinearGaussianPolicy | None = None) -> InterStateMapping:
    """Lines 1-2: the configured aligner (default: ``dynamics``; the paper's UMA by name) on the traces gives χ_S and χ_S⁺.

    ``source`` / ``target``: :class:`~maxdt_ros.core.align.Traces`, :class:`Rollouts` or state
    arrays (n, H+1, m) (then aligners that need actions cannot run).
    """
    src, tgt = _traces(source), _traces(target)
    for tr, sys_ in ((src, source_system), (tgt, target_system)):
        if tr.states.shape[2] != sys_.state_dim:
            raise ValueError(f"trace dims {src.states.shape[2]} / {tgt.states.shape[2]} do not match {source_system.name} "
                             f"({source_system.state_dim}) / {target_system.name} ({target_system.state_dim})")
    name, params = aligner_spec(cfg)
    ctx = AlignContext(source_system=source_system, target_system=target_system, source_policy=source_policy)
    return align_traces(name, src, tgt, params, ctx)


def _traces(x) -> Traces:
    if isinstance(x, Traces):
        return x
    if isinstance(x, Rollouts):
        return Traces(x.states, x.actions)
    return Traces(np.asarray(x, dtype=np.float64))


def reflect(mapping: InterStateMapping, source_env: BatchedEnv, source_policy: LinearGaussianPolicy,
            target_starts: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Lines 4-6: χ_S⁺ the target starts, roll π*_S out (deterministically), χ_S back.

    Returns the source trajectories (m, H+1, m_S) and the reflected target ones (m, H+1, m_T).
    """
    src_starts = mapping.to_source(target_starts)
    if not np.all(np.isfinite(src_starts)):
        raise ValueError("χ_S⁺ maps target start states to non-finite source states")
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            src = rollout(source_env, source_policy, src_starts, horizon, None).states
    except ValueError as exc:
        scale = float(np.abs(src_starts).max())
        raise ValueError(f"the source rollout from the mapped start states diverged (|s| up to {scale:.3g}): {exc}") from exc
    m, h1, ms = src.shape
    reflected = mapping.to_target(src.reshape(m * h1, ms)).reshape(m, h1, -1)
    return src, reflected


def tracking_cost(states: np.ndarray, reflected: np.ndarray) -> np.ndarray:
    """Eq. 9 per trajectory: ``(1/H) Σ_{t=1..H} ‖s_t − s̃_t‖²`` (the shared start is not counted)."""
    d = np.asarray(states)[:, 1:] - np.asarray(reflected)[:, 1:]
    return np.einsum("nhm,nhm->nh", d, d).mean(axis=1)


def tracking_reward(reflected: np.ndarray, repeats: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Per-step reward ``−‖s_{t+1} − s̃_{t+1}‖²`` against the reflected trajectory of each rollout.

    Rollouts come in ``repeats`` consecutive copies of each start state (``np.repeat`` order), so
    the returns are −Eq. 9 and the PG objective is Eq. 8.
    """
    ref = np.repeat(np.asarray(reflected), repeats, axis=0)

    def fn(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        h = actions.shape[1]
        d = states[:, 1:] - ref[:, 1 : h + 1]
        return -np.einsum("nhm,nhm->nh", d, d)

    return fn


def initialise_target(target_env: BatchedEnv, source_env: BatchedEnv, source_policy: LinearGaussianPolicy,
                      mapping: InterStateMapping, init_policy: LinearGaussianPolicy, cfg: TransferConfig,
                      rng: np.random.Generator, start_states: np.ndarray,
                      callback: Callable[[int, PGResult], None] | None = None, *,
                      resume: dict | None = None,
                      checkpoint: Callable[[dict], None] | None = None,
                      reflected: np.ndarray | None = None,
                      ) -> tuple[LinearGaussianPolicy, PGResult, np.ndarray]:
    """Lines 3-8: θ_T⁽⁰⁾ by policy gradient on the tracking objective (Eq. 8).

    Returns the initial target policy, the PG history of the tracking phase, and the reflected
    trajectories.

    ``checkpoint(state)``, if given, is called after every iteration with a JSON-safe ``state``
    (the horizon stage, the finished stages' and the current stage's :meth:`PGResult.checkpoint`);
    ``resume=state`` continues from it (``rng`` in the state it had at that call), giving the
    uninterrupted run's result. The reflection (lines 4-6, deterministic) is computed again.

    ``reflected`` (m, H+1, m_T), if given, replaces the reflection (lines 4-6): e.g.
    :func:`ideal_reflection`, the target's own optimal trajectories (``mapping`` is then unused).
    """
    tsys = target_env.system
    start_states = tsys.check_states(start_states)
    if reflected is None:
        _, reflected = reflect(mapping, source_env, source_policy, start_states, tsys.horizon)
    if not np.all(np.isfinite(reflected)):
        raise ValueError("the reflected trajectories are not finite: the mapping sends source states out of range")
    starts = np.repeat(start_states, cfg.init_repeats, axis=0)
    reward = tracking_reward(reflected, cfg.init_repeats)
    policy = LinearGaussianPolicy(init_policy.theta, cfg.init_sigma or init_policy.sigma, init_policy.features)
    history = PGResult(policy=policy.copy())
    stages = cfg.init_horizons or (tsys.horizon,)
    done: list[dict] = []
    first, current = 0, None
    if resume is not None:
        first = int(resume["stage"])
        done = list(resume["done"])
        if len(done) != first or not 0 <= first < len(stages):
            raise ValueError(f"resume: stage {first} with {len(done)} finished stages of {len(stages)}")
        current = PGResult.from_checkpoint(resume["current"]) if resume.get("current") else None
    for i, h in enumerate(stages):
        pg_cfg = PGConfig(**{**cfg.init.__dict__, "rollouts": len(starts), "horizon": min(h, tsys.horizon)})
        if i < first:
            res = PGResult.from_checkpoint(done[i])
        else:
            def cb(it, r, i=i):
                if callback is not None:
                    callback(it, r)
                if checkpoint is not None:
                    checkpoint({"stage": i, "done": list(done), "current": r.checkpoint()})
            res = policy_gradient(target_env, policy, pg_cfg, rng, starts_fn=lambda g: starts, reward_fn=reward,
                                  callback=cb, resume=current if i == first else None)
            done.append(res.checkpoint())
        history.thetas.extend(res.thetas[:-1])
        history.mean_returns.extend(res.mean_returns)
        history.std_returns.extend(res.std_returns)
        history.wall_time += res.wall_time
        policy = res.policy
    policy = LinearGaussianPolicy(policy.theta, init_policy.sigma, policy.features)
    history.thetas.append(policy.theta.copy())
    history.policy = policy
    return policy, history, reflected


def start_policy(name: str, cfg: TransferConfig, target_system: System, random_policy: LinearGaussianPolicy,
                 source_policy: LinearGaussianPolicy | None = None, mapping: InterStateMapping | None = None,
                 source_system: System | None = None, target_traces=None, arx_fit=None) -> LinearGaussianPolicy:
    """The policy a start of :data:`INIT_STARTS` names (``random``, ``zero``, ``mapped``, ``source``, ``arx``).

    ``arx``: the LQR (projected to a static gain) of a delay-aware ARX model of the target
    alignment traces (:func:`~maxdt_ros.core.sysid.fit_arx`): the ``model_arx`` row's first policy;
    ``arx_fit`` (a callable giving that model, e.g. one fit shared with the model check) replaces the fit.

    ``mapped``: C · π*_S(χ_S⁺ s_T) with C = :func:`~maxdt_ros.core.handover.action_map`, else
    the target gain the aligner reports for following its reflection; a mapping with neither
    cannot be handed over this way (ValueError). ``source``: π*_S as it is, with the target's noise.
    """
    tsys = target_system
    if name == "random":
        return random_policy
    if name == "zero":
        return LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma),
                                          random_policy.features)
    if name == "arx":
        return arx_policy(tsys, target_traces, random_policy.sigma, model=arx_fit() if arx_fit else None)
    if source_policy is None:
        raise ValueError(f"start {name!r} needs the source policy")
    if name == "source":
        if source_policy.theta.shape != random_policy.theta.shape:
            raise ValueError(f"start 'source': pi*_S has shape {source_policy.theta.shape}, the target needs "
                             f"{random_policy.theta.shape} (only tasks of equal dimensions can share a policy)")
        return LinearGaussianPolicy(source_policy.theta, random_policy.sigma, source_policy.features)
    if name != "mapped":
        raise ValueError(f"unknown start {name!r}; known: {', '.join(INIT_STARTS)}")
    if mapping is None:
        raise ValueError("start 'mapped' needs a mapping")
    C = action_map(mapping, source_system, tsys)
    if C is not None:
        return mapped_policy(source_policy, mapping, C, random_policy.sigma)
    gain = reflection_gain(mapping)
    if gain is not None:
        return mapped_policy(source_policy, mapping, sigma=random_policy.sigma, gain=gain)
    raise ValueError(f"start 'mapped': aligner {mapping.metadata.get('aligner', '?')!r} gives neither an action "
                     f"map nor a reflection gain")


def arx_model(target_system: System, target_traces):
    """The delay-aware ARX model of the target alignment traces that the ``arx`` start is the LQR of
    (:func:`~maxdt_ros.core.sysid.fit_arx`, the dynamics aligner's ridge and region)."""
    from .align.dynamics import DEFAULTS
    from .sysid import fit_arx

    if target_traces is None or getattr(_traces(target_traces), "actions", None) is None:
        raise ValueError("start 'arx' needs the target alignment traces with their actions")
    return fit_arx(_traces(target_traces), target_system, ridge=DEFAULTS["ridge"], region=DEFAULTS["region"])


def arx_policy(target_system: System, target_traces, sigma, model=None) -> LinearGaussianPolicy:
    """The ``arx`` start (see :func:`start_policy`; ``model``: that fit, made already); ValueError
    where the traces are missing or no static gain stabilises the fitted model."""
    from .lqr import lqr_policy
    from .sysid import arx_lqr

    if model is None:
        model = arx_model(target_system, target_traces)
    return lqr_policy(target_system, sigma, solution=arx_lqr(model, target_system))


class _Once:
    """``fn()`` computed on the first call and returned (or raised) again on every later one."""

    def __init__(self, fn) -> None:
        self.fn, self.done, self.value, self.error = fn, False, None, None

    def __call__(self):
        if not self.done:
            self.done = True
            try:
                self.value = self.fn()
            except ValueError as exc:
                self.error = exc
        if self.error is not None:
            raise self.error
        return self.value


def trace_sigma(system: System, sigma) -> np.ndarray:
    """The exploration noise ``sigma``, given in the task's own action units, in the units the task
    reports its actions in (``observe``: |the convention's action scale| × sigma; else ``sigma``).

    The alignment traces' excitation must not depend on the units a robot takes its commands in:
    a force given in daN with σ = 3 in the observed units is 30 N, the force limit."""
    obs = getattr(system, "observation", None)
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (system.action_dim,))
    if obs is None:
        return sig.copy()
    return sig * np.abs(obs.action.scale)


def trace_policy(cfg: TransferConfig, target_system: System,
                 random_policy: LinearGaussianPolicy) -> LinearGaussianPolicy:
    """The policy of the target alignment traces (``cfg.trace_policy``): the random θ or θ = 0, with
    the noise σ in the task's own action units (:func:`trace_sigma`)."""
    sigma = trace_sigma(target_system, cfg.sigma)
    if cfg.trace_policy == "random":
        if np.array_equal(sigma, random_policy.sigma):
            return random_policy
        return LinearGaussianPolicy(random_policy.theta, sigma, random_policy.features)
    return LinearGaussianPolicy.zeros(target_system.state_dim, target_system.action_dim, sigma,
                                      random_policy.features)


def initial_policy(cfg: TransferConfig, target_system: System, random_policy: LinearGaussianPolicy,
                   **kw) -> LinearGaussianPolicy:
    """Where line 8 starts (``cfg.init_start``); ``kw``: see :func:`start_policy`."""
    return start_policy(cfg.init_start, cfg, target_system, random_policy, **kw)


def _reflection_actions(reflected, src, mapping, source_policy, ssys, tsys, target_traces):
    """The target actions that follow the reflected trajectories (``fit``): C · π*_S's (saturated)
    actions along the source rollouts, else what a target model fitted to ``target_traces`` needs."""
    C = action_map(mapping, ssys, tsys) if mapping is not None else None
    if C is not None and src is not None:
        a_s = ssys.saturate(source_policy.mean(src[:, :-1].reshape(-1, src.shape[2])))
        return (a_s @ C.T).reshape(src.shape[0], src.shape[1] - 1, -1)
    if target_traces is None or getattr(target_traces, "actions", None) is None:
        raise ValueError("init_method 'fit': no action map and no target traces with actions to fit a target model")
    from .align._linear import fit_dynamics

    model = fit_dynamics(_traces(target_traces), tsys, region=2.0)
    return tsys.saturate(model_actions(reflected, model, tsys.dt, tsys).reshape(-1, tsys.action_dim)).reshape(
        reflected.shape[0], reflected.shape[1] - 1, -1)


def initial_target_policy(target_env: BatchedEnv, source_env: BatchedEnv, source_policy: LinearGaussianPolicy,
                          mapping: InterStateMapping, random_policy: LinearGaussianPolicy, cfg: TransferConfig,
                          rng: np.random.Generator, start_states: np.ndarray, *, target_traces=None,
                          reflected=None, callback=None, resume=None, checkpoint=None):
    """Lines 3-8 in every configured form: θ_T⁽⁰⁾ from ``cfg.init_start`` by ``cfg.init_method``,
    then the comparison with ``cfg.candidates``. One implementation for the suite and the graph.

    ``reflected``: replaces lines 4-6 (an array, or a callable of the start states giving the
    states or (states, actions): :func:`ideal_reflection`). Returns (θ_T⁽⁰⁾, the tracking
    history (empty without tracking), the reflection or None, episodes spent {line8, select},
    the selection {start: return, "success": {start: rate}, "chosen": start}).

    The selection ranks the candidates by success on the line-3 starts first and return second
    (:func:`~maxdt_ros.core.metrics.rank_candidates`): rates within
    :data:`~maxdt_ros.core.metrics.SUCCESS_TOLERANCE` are equal, so a policy whose pole falls on
    some starts does not win by a lower average cost (the bounded cost of a fall is finite, and a
    stiff mapped policy that keeps half the starts up could cost less than a gentle one that keeps
    all of them), while noise of one or two starts leaves the choice to the cost.
    """
    tsys, ssys = target_env.system, source_env.system
    # one ARX fit for the arx start and the model check (the same traces give the same model)
    arx_fit = _Once(lambda: arx_model(tsys, target_traces))
    kw = dict(source_policy=source_policy, mapping=mapping, source_system=ssys, target_traces=target_traces,
              arx_fit=arx_fit)
    method = cfg.init_method
    # π*_S as it is is no candidate between tasks of other dims (recorded as None)
    usable = [c for c in cfg.candidates if c != "source" or source_policy.theta.shape == random_policy.theta.shape]
    try:
        start = initial_policy(cfg, tsys, random_policy, **kw)
    except ValueError:
        # a zero-shot start that cannot be built (a model no static gain stabilises) leaves the
        # choice to the other candidates
        if method != "none" or not usable:
            raise
        start = None
    hist = PGResult(policy=start.copy() if start is not None else random_policy.copy())
    episodes = {"line8": 0, "select": 0}
    ref_states = ref_actions = src = None
    if reflected is not None:
        r = reflected(start_states) if callable(reflected) else reflected
        ref_states, ref_actions = r if isinstance(r, tuple) else (r, None)
    if method in ("fit", "fit_track"):
        if ref_states is None:
            src, ref_states = reflect(mapping, source_env, source_policy, tsys.check_states(start_states), tsys.horizon)
        if not np.all(np.isfinite(ref_states)):
            raise ValueError("the reflected trajectories are not finite: the mapping sends source states out of range")
        if ref_actions is None:
            ref_actions = _reflection_actions(ref_states, src, mapping, source_policy, ssys, tsys, target_traces)
        start = fit_policy(ref_states, ref_actions, random_policy.sigma, random_policy.features, cfg.fit_ridge)
        hist = PGResult(policy=start.copy())
    if method in ("track", "fit_track"):
        start, hist, ref_states = initialise_target(target_env, source_env, source_policy, mapping, start, cfg, rng,
                                                    start_states, callback, resume=resume, checkpoint=checkpoint,
                                                    reflected=ref_states)
        episodes["line8"] = len(hist.mean_returns) * cfg.m * cfg.init_repeats
    theta0, selection = start, {}
    selection.update({c: None for c in cfg.candidates if c not in usable})
    if usable:
        starts = tsys.check_states(start_states)[:cfg.select_starts]
        first = method if method != "none" else cfg.init_start
        check = _ModelCheck(cfg, tsys, arx_fit, starts) if first == "arx" and theta0 is not None else None
        pols, scored = {}, {}
        for name in [first] + usable:
            if name in pols or name in selection:
                continue
            try:
                pol = theta0 if name == first else start_policy(name, cfg, tsys, random_policy, **kw)
            except ValueError:
                pol = None
            if pol is None:  # a candidate that cannot be built is not scored (and spends nothing)
                selection[name] = None
                continue
            if check is not None and name != first and check.rules_out(name, pol):
                selection[name] = None  # the validated model says it cannot beat the ARX LQR: not run
                continue
            ro = rollout(target_env, pol, starts, None, None, bounded_reward(target_env))  # = evaluate()
            selection[name] = float(ro.returns.mean())
            scored[name] = (selection[name], float(success(tsys, ro).mean()))  # on the true states
            pols[name] = pol
            if check is not None and name == first:
                check.validate(pol, *scored[name])
        if not scored:
            raise ValueError(f"no candidate of line 8 could be built ({', '.join([first] + usable)})")
        selection["chosen"] = rank_candidates(scored)
        theta0 = pols[selection["chosen"]]
        selection["success"] = {k: v[1] for k, v in scored.items()}
        if check is not None and check.record:
            selection["model_check"] = check.record
        episodes["select"] = len(scored) * len(starts)
    return theta0, hist, ref_states, episodes, selection


class _ModelCheck:
    """``model_check``: the ARX model, once its prediction of the ARX LQR's cost on the selection's
    starts agrees with the target's (within the factor ``cfg.model_check``, with every start a
    success), rules out the candidates it predicts cost more than that factor above the ARX LQR's,
    so they spend no target episode (and no fall). Where it does not agree (a model the traces
    got wrong: the quadrotor's from short traces) every candidate is run on the target."""

    def __init__(self, cfg: TransferConfig, tsys: System, arx_fit, starts: np.ndarray) -> None:
        self.factor = cfg.model_check
        self.record: dict = {}
        self.valid = False
        if self.factor is None:
            return
        from .sysid import ARXEnv

        self.env = ARXEnv(arx_fit(), tsys)
        self.starts = starts
        self.reward = bounded_reward(self.env)

    def predict(self, pol: LinearGaussianPolicy) -> float:
        with np.errstate(over="ignore", invalid="ignore"):
            j = float(rollout(self.env, pol, self.starts, None, None, self.reward).returns.mean())
        return j if np.isfinite(j) else -np.inf

    def validate(self, pol: LinearGaussianPolicy, measured: float, succ: float) -> None:
        if self.factor is None:
            return
        self.predicted = self.predict(pol)
        ratio = measured / self.predicted if self.predicted < 0 else np.inf  # returns are negative costs
        self.valid = bool(succ >= 1.0 and 1.0 / self.factor <= ratio <= self.factor)
        self.record = {"factor": self.factor, "predicted": {"arx": self.predicted}, "measured_over_predicted": ratio,
                       "valid": self.valid, "ruled_out": []}

    def rules_out(self, name: str, pol: LinearGaussianPolicy) -> bool:
        if self.factor is None or not self.valid:
            return False
        j = self.predict(pol)
        self.record["predicted"][name] = j
        out = not (j >= self.predicted * self.factor)  # cost above factor × the ARX LQR's (NaN/inf too)
        if out:
            self.record["ruled_out"].append(name)
        return out


def run_maxdt(source_env: BatchedEnv, target_env: BatchedEnv, source_policy: LinearGaussianPolicy,
              cfg: TransferConfig, seed: int, *, eval_starts: np.ndarray | None = None,
              improve: bool = True, mapping: InterStateMapping | None = None,
              source_states: np.ndarray | None = None, target_states: np.ndarray | None = None,
              reflected: np.ndarray | None = None,
              progress: Callable[[str, int, PGResult], None] | None = None) -> TransferResult:
    """Algorithm 1 in-process: χ_S, θ_T⁽⁰⁾ and (with ``improve``) PG on the target from θ_T⁽⁰⁾.

    ``mapping`` skips lines 1-2 (e.g. a mapping learned from recorded bags). ``source_states`` /
    ``target_states`` ((n, H+1, m) arrays, :class:`~maxdt_ros.core.align.Traces` or
    :class:`Rollouts`, e.g. read from a bag) replace the sampled alignment traces of line 1; the
    random streams are drawn the same either way. ``reflected`` replaces lines 4-6 (the ideal
    row: :func:`ideal_reflection`; ``mapping`` should then be given too and is only recorded).
    Line 8 follows ``cfg.init_start``, ``cfg.init_method`` and ``cfg.candidates``
    (:func:`initial_target_policy`); ``result.episodes`` counts the target episodes of each phase.
    """
    ssys, tsys = source_env.system, target_env.system
    if source_policy.action_dim != ssys.action_dim or not source_policy.state_dim_ok(ssys.state_dim):
        raise ValueError(f"source policy shape {source_policy.theta.shape} does not fit {ssys.name}")
    rngs = rng_streams(seed)
    timings: dict[str, float] = {}
    random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma),
                                                rngs["random_init"],
                                                cfg.random_scale)
    t0 = time.perf_counter()
    traces_spent = 0
    if mapping is None:
        if source_states is None:
            source_states = sample_traces(source_env, source_policy, cfg.n_source, rngs["source_traces"],
                                          cfg.source_trace_horizon)
        if target_states is None:
            target_states = sample_traces(target_env, trace_policy(cfg, tsys, random_policy), cfg.n_target,
                                          rngs["target_traces"],
                                          cfg.target_trace_horizon)
            traces_spent = cfg.n_target
        timings["traces"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        mapping = learn_mapping(source_states, target_states, cfg, ssys, tsys, source_policy)
        timings["align"] = time.perf_counter() - t1
    starts = tsys.sample_start(rngs["start_states"], cfg.m)
    t2 = time.perf_counter()
    cb = (lambda it, res: progress("init", it, res)) if progress else None
    theta0, init_hist, reflected, episodes, selection = initial_target_policy(
        target_env, source_env, source_policy, mapping, random_policy, cfg, rngs["init"], starts,
        target_traces=target_states, reflected=reflected, callback=cb)
    episodes = {"traces": traces_spent, **episodes}
    timings["init"] = time.perf_counter() - t2
    improved = None
    if improve:
        t3 = time.perf_counter()
        cb = (lambda it, res: progress("improve", it, res)) if progress else None
        improved = policy_gradient(target_env, theta0, cfg.improve, rngs["improve"], eval_starts=eval_starts,
                                   callback=cb)
        timings["improve"] = time.perf_counter() - t3
    timings["total"] = time.perf_counter() - t0
    return TransferResult(mapping=mapping, random_policy=random_policy, initial_policy=theta0, init=init_hist,
                          improve=improved, start_states=starts, reflected=reflected, timings=timings,
                          episodes=episodes, selection=selection)


def ideal_reflection(target_env: BatchedEnv, sigma, star=None) -> Callable[[np.ndarray], np.ndarray]:
    """The ideal row's "reflection": the target's own LQR trajectories (states, actions) from the given starts
    (``star``: another J* policy, e.g. the best linear policy under bench conditions).

    No mapping can reflect better; Algorithm 1 with these in place of lines 4-6 bounds what any
    χ_S can give.
    """
    from .lqr import lqr_policy

    star = lqr_policy(target_env.system, sigma) if star is None else star

    def fn(starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ro = rollout(target_env, star, starts, None, None)
        return ro.states, target_env.system.saturate(ro.actions.reshape(-1, ro.actions.shape[2])).reshape(ro.actions.shape)

    return fn


def reference_mapping(spec, source_system: System, target_system: System, *, name: str = "oracle") -> InterStateMapping:
    """A hand-made inter-state mapping (the classic hand-coded inter-task mapping).

    ``spec``: ``"identity"`` (same coordinates; the dims must match), or a mapping with ``pairs``:
    a list of ``[source_coordinate, target_coordinate, scale]`` (names or indices; ``scale`` a
    number or ``"spread"``, the ratio of the two coordinates' start spreads, which maps the source
    start box onto the target's). Target coordinates named by no pair get 0. χ_S⁺ = pinv χ_S.
    """
    ms, mt = source_system.state_dim, target_system.state_dim
    if spec == "identity":
        if ms != mt:
            raise ValueError(f"{name}: 'identity' needs equal state dims, got {ms} and {mt}")
        chi = np.eye(mt)
        pairs = [[i, i, 1.0] for i in range(mt)]
    else:
        if not isinstance(spec, dict) or not isinstance(spec.get("pairs"), list) or not spec["pairs"]:
            raise ValueError(f"{name}: expected 'identity' or a mapping with a non-empty 'pairs' list, got {spec!r}")
        chi = np.zeros((mt, ms))
        pairs = []
        for entry in spec["pairs"]:
            if not isinstance(entry, (list, tuple)) or len(entry) != 3:
                raise ValueError(f"{name}: each pair is [source_coordinate, target_coordinate, scale], got {entry!r}")
            i = _coordinate(entry[0], source_system, name)
            j = _coordinate(entry[1], target_system, name)
            c = entry[2]
            if c == "spread":
                c = float(target_system.start_spread[j] / source_system.start_spread[i])
            try:
                c = float(c)
            except (TypeError, ValueError):
                raise ValueError(f"{name}: scale must be a number or 'spread', got {entry[2]!r}") from None
            chi[j, i] += c
            pairs.append([i, j, c])
    pinv = np.linalg.pinv(chi)
    d = min(ms, mt)
    u, _, vt = np.linalg.svd(chi)
    return InterStateMapping(chi, pinv, vt.T[:, :d], u[:, :d], metadata={
        "kind": "reference", "aligner": name, "aligner_params": {"pairs": pairs},
        "source_domain": source_system.name, "target_domain": target_system.name, "procrustes": float("nan")})


def _coordinate(c, system: System, name: str) -> int:
    if isinstance(c, str):
        if c not in system.state_names:
            raise ValueError(f"{name}: {system.name} has no state {c!r}; states: {list(system.state_names)}")
        return system.state_names.index(c)
    if not isinstance(c, (int, np.integer)) or not 0 <= c < system.state_dim:
        raise ValueError(f"{name}: coordinate {c!r} out of range for {system.name} ({system.state_dim} states)")
    return int(c)


def null_mapping(source_dim: int, target_dim: int) -> InterStateMapping:
    """χ_S = 0: every reflected trajectory is the origin (the goal of all four systems).

    Algorithm 1 with this mapping is the control experiment for the learned χ_S: it keeps the
    tracking-cost shaping of Eq. 8-9 and removes every bit of source knowledge.
    """
    d = min(source_dim, target_dim)
    return InterStateMapping(np.zeros((target_dim, source_dim)), np.zeros((source_dim, target_dim)),
                             np.eye(source_dim)[:, :d], np.eye(target_dim)[:, :d],
                             metadata={"kind": "null", "procrustes": float("nan")})


def evaluate_policy(env: BatchedEnv, policy: LinearGaussianPolicy, starts: np.ndarray) -> float:
    """Eq. 1 of the deterministic policy on fixed start states (re-exported for the suite)."""
    return evaluate(env, policy, starts)
