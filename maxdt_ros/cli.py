"""The ``maxdt`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .experiments.rundir import run_dir

__all__ = ["main", "run_dir"]


def _cmd_systems(args) -> int:
    from .core.systems import describe_systems

    systems = describe_systems()
    if args.json:
        print(json.dumps(systems, indent=2))
    else:
        for s in systems:
            print(f"{s['name']:22s} states {len(s['state_names'])}: {', '.join(s['state_names'])}")
            print(f"{'':22s} actions {len(s['action_names'])}: {', '.join(s['action_names'])}")
            print(f"{'':22s} parameters: " + ", ".join(f"{k}={v:g}" for k, v in s["parameters"].items()))
    return 0


def _cmd_lqr(args) -> int:
    from .core.env import InProcessEnv
    from .core.lqr import lqr, lqr_policy
    from .core.pg import evaluate
    from .core.systems import make_system

    system = make_system(args.system)
    sol = lqr(system)
    env = InProcessEnv(system)
    starts = system.sample_start(np.random.default_rng(args.seed), args.starts)
    j = evaluate(env, lqr_policy(system, sigma=1.0), starts)
    print(json.dumps({"system": system.name, "K": sol.K.tolist(), "return": j}))
    return 0


def _cmd_demo(args) -> int:
    from .core.env import InProcessEnv
    from .core.lqr import lqr_policy
    from .core.pg import PGConfig, evaluate, policy_gradient
    from .core.policy import LinearGaussianPolicy
    from .core.systems import make_system
    from .experiments.plots import plot_curves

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


def _cmd_experiments(args) -> int:
    from .experiments.run import run_suite
    from .experiments.suite import SCENARIOS

    names = list(SCENARIOS) if args.scenario == "all" else [n.strip() for n in args.scenario.split(",")]
    out = Path(args.out) if args.out else run_dir("runs", "experiments-quick" if args.quick else "experiments")
    print(f"experiments: {', '.join(names)} ({'quick' if args.quick else 'full'}, "
          f"{args.seeds or 'per-scenario'} seeds, {args.jobs} jobs) -> {out}", flush=True)
    run_suite(names, seeds=args.seeds, quick=args.quick, out=out, jobs=args.jobs,
              sweep=not args.no_studies, procrustes_study=not args.no_studies, first_seed=args.first_seed,
              log=lambda *a: print(*a, flush=True))
    return 0


def _cmd_report(args) -> int:
    from .experiments.report import results_table

    print(results_table(args.results))
    if args.plots:
        from .experiments.plots import replot

        for path in replot(Path(args.results).parent):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="maxdt", description="MAXDT-PG: cross-domain transfer for policy gradient RL.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("systems", help="list the simulated systems")
    s.add_argument("--json", action="store_true", help="print a JSON list")
    s.set_defaults(func=_cmd_systems)

    s = sub.add_parser("lqr", help="LQR gain and return of a system at its goal")
    s.add_argument("system")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--starts", type=int, default=150)
    s.set_defaults(func=_cmd_lqr)

    s = sub.add_parser("demo", help="policy gradient on cart-pole against LQR, with a learning-curve plot")
    s.add_argument("--out", default="runs", help="parent folder of the run folder (default: runs)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--iterations", type=int, default=40, help="iterations per horizon stage")
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser("experiments", help="the paper's scenarios: MAXDT-PG vs policy-gradient baselines")
    s.add_argument("--scenario", default="all", help="a scenario name, a comma-separated list, or 'all'")
    s.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default: the scenario file's)")
    s.add_argument("--quick", action="store_true", help="small budgets and few seeds (a few minutes)")
    s.add_argument("--out", default=None, help="output folder (default: runs/<time>-experiments)")
    s.add_argument("--jobs", type=int, default=1, help="worker processes")
    s.add_argument("--first-seed", type=int, default=0,
                   help="seeds are first_seed .. first_seed+N-1 (the README uses 100: seeds 0-3 tuned the settings)")
    s.add_argument("--no-studies", action="store_true", help="skip the sample-size sweep and Procrustes study")
    s.set_defaults(func=_cmd_experiments)

    s = sub.add_parser("report", help="print the Markdown results table of a suite's results.json")
    s.add_argument("results", help="path to results.json")
    s.add_argument("--plots", action="store_true", help="also redraw the learning-curve PNGs from curves.csv")
    s.set_defaults(func=_cmd_report)

    # their modules import no third-party package (rclpy, rosbags) until a command runs
    from . import bag_cli
    from .ros import orchestrator

    orchestrator.register_run(sub)  # `maxdt run`
    bag_cli.register_align(sub)  # `maxdt align`
    bag_cli.register_bag(sub)  # `maxdt bag info`
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"maxdt: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `maxdt ... | head`: the reader left; no traceback, as other tools
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print("maxdt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
