"""``maxdt lqr SYSTEM``: the LQR gain and return of a system at its goal."""

from __future__ import annotations

import json

import numpy as np


def run(args) -> int:
    from ..core.env import InProcessEnv
    from ..core.lqr import lqr, lqr_policy
    from ..core.pg import evaluate
    from ..core.systems import make_system

    system = make_system(args.system)
    sol = lqr(system)
    env = InProcessEnv(system)
    starts = system.sample_start(np.random.default_rng(args.seed), args.starts)
    j = evaluate(env, lqr_policy(system, sigma=1.0), starts)
    print(json.dumps({"system": system.name, "K": sol.K.tolist(), "return": j}))
    return 0


def register(sub) -> None:
    s = sub.add_parser("lqr", help="LQR gain and return of a system at its goal")
    s.add_argument("system")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--starts", type=int, default=150)
    s.set_defaults(func=run)
