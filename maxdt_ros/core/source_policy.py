"""π*_S: the optimal source policy, by policy gradient from θ = 0 over a horizon curriculum, or LQR.

Training the source policy is part of the method (Algorithm 1's input), so it lives in the core:
the experiment suite and the graph's source learner call the same function.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .config import ConfigError
from .lqr import lqr_policy
from .pg import PGConfig, policy_gradient
from .policy import LinearGaussianPolicy

__all__ = ["SourcePolicySpec", "train_source_policy"]


@dataclass
class SourcePolicySpec:
    """How π*_S is obtained: policy gradient from θ = 0 (default) with a horizon curriculum, or LQR."""

    method: str = "pg"
    sigma: float = 1.0
    seed: int = 0
    pg: PGConfig = field(default_factory=lambda: PGConfig(iterations=40, rollouts=100, step_size=1.0))
    horizons: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.method not in ("pg", "lqr"):
            raise ConfigError(f"source_policy.method: expected 'pg' or 'lqr', got {self.method!r}")


def train_source_policy(env, spec: SourcePolicySpec, callback=None, *, rng: np.random.Generator | None = None,
                        resume: Sequence | None = None) -> tuple[LinearGaussianPolicy, list]:
    """π*_S by policy gradient from θ = 0 over the horizon curriculum ``spec.horizons`` (or LQR).

    ``env`` is any batched environment (in-process or a simulator node). ``callback(stage, it,
    result)`` sees every iteration. Returns the policy and the PG history of each stage.

    ``rng``: the training generator (default: a new one from ``spec.seed``); pass your own to save
    its state from ``callback``. ``resume``: the :class:`~maxdt_ros.core.pg.PGResult` of each stage
    as ``callback`` last saw it (the finished stages, then the current one, as
    :meth:`~maxdt_ros.core.pg.PGResult.from_checkpoint` gives them back), with ``rng`` in its state
    of that moment: training continues there and ends with the uninterrupted run's numbers.
    """
    system = env.system
    if spec.method == "lqr":
        return lqr_policy(system, spec.sigma), []
    horizons = list(spec.horizons or [system.horizon])
    resume = list(resume or [])
    if len(resume) > len(horizons):
        raise ValueError(f"resume: {len(resume)} stages for a curriculum of {len(horizons)}")
    if resume and rng is None:
        raise ValueError("resume needs the generator in its checkpointed state (rng=)")
    rng = np.random.default_rng(spec.seed) if rng is None else rng
    pol = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, spec.sigma)
    history = []
    for stage, h in enumerate(horizons):
        cfg = PGConfig(**{**spec.pg.__dict__, "horizon": min(h, system.horizon)})
        cb = (lambda it, res, stage=stage: callback(stage, it, res)) if callback else None
        # a finished stage's resume only appends its final θ (no rollouts, the generator untouched)
        res = policy_gradient(env, pol, cfg, rng, callback=cb, resume=resume[stage] if stage < len(resume) else None)
        history.append(res)
        pol = res.policy
    return pol, history
