"""``maxdt demo``: policy gradient on cart-pole against the LQR optimum, with a learning-curve plot."""

from __future__ import annotations

import json
import time

import numpy as np

from ..experiments.rundir import run_dir


def run(args) -> int:
    from ..core.env import InProcessEnv
    from ..core.lqr import lqr_policy
    from ..core.pg import PGConfig, evaluate, policy_gradient
    from ..core.policy import LinearGaussianPolicy
    from ..core.systems import make_system
    from ..experiments.plots import plot_curves

    system = make_system("cart_pole")
    env = InProcessEnv(system)
    rng = np.random.default_rng(args.seed)
    eval_starts = system.sample_start(np.random.default_rng(args.seed + 1), 150)
    j_lqr = evaluate(env, lqr_policy(system, sigma=1.0), eval_starts)
    out = run_dir(args.out, "demo")
    print(f"demo: episodic natural actor-critic on cart_pole from θ = 0, against the LQR optimum "
          f"(J* = {j_lqr:.4f}); writing to {out}", flush=True)
    policy = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, sigma=3.0)
    curve: list[float] = []
    horizons = [10, 20, 40, 80, system.horizon]
    t0 = time.perf_counter()
    for stage, h in enumerate(horizons):
        cfg = PGConfig(iterations=args.iterations, rollouts=100, step_size=1.0, horizon=h)

        def progress(it, res, h=h, stage=stage):
            if it % 10 == 9 or it == cfg.iterations - 1:
                j = evaluate(env, res.policy, eval_starts)
                print(f"  stage {stage + 1}/{len(horizons)} (horizon {h:3d}) iter {it + 1:3d}: "
                      f"J = {j:10.4f}  (J/J* = {j / j_lqr:8.2f})", flush=True)

        res = policy_gradient(env, policy, cfg, rng, eval_starts=eval_starts, eval_reward_fn=None, callback=progress)
        # evaluation always uses the full task horizon, whatever the training horizon
        curve.extend(evaluate(env, policy.with_theta(t), eval_starts) for t in res.thetas[:-1])
        policy = res.policy
    j_final = evaluate(env, policy, eval_starts)
    curve.append(j_final)
    wall = time.perf_counter() - t0
    results = {"system": system.name, "j_lqr": j_lqr, "j_final": j_final, "ratio": j_final / j_lqr,
               "theta": policy.theta.tolist(), "curve": curve, "wall_time": wall, "seed": args.seed}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    png = plot_curves(out / "learning_curve.png", {"eNAC from θ = 0": np.array(curve)[None, :]},
                      title="Cart-pole: policy gradient vs LQR", reference=("LQR optimum", j_lqr),
                      ylabel="average reward (Eq. 1)", symlog=True)
    print(f"done in {wall:.1f} s: J = {j_final:.4f}, J/J* = {j_final / j_lqr:.3f}; plot {png}")
    return 0


def register(sub) -> None:
    s = sub.add_parser("demo", help="policy gradient on cart-pole against LQR, with a learning-curve plot")
    s.add_argument("--out", default="runs", help="parent folder of the run folder (default: runs)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--iterations", type=int, default=40, help="iterations per horizon stage")
    s.set_defaults(func=run)
