"""``maxdt experiments``: the paper's scenarios, MAXDT-PG against the policy-gradient baselines."""

from __future__ import annotations

from pathlib import Path

from ..experiments.rundir import run_dir


def run(args) -> int:
    from ..experiments.run import run_suite
    from ..experiments.suite import SCENARIOS

    names = list(SCENARIOS) if args.scenario == "all" else [n.strip() for n in args.scenario.split(",")]
    out = Path(args.out) if args.out else run_dir("runs", "experiments-quick" if args.quick else "experiments")
    print(f"experiments: {', '.join(names)} ({'quick' if args.quick else 'full'}, "
          f"{args.seeds or 'per-scenario'} seeds, {args.jobs} jobs) -> {out}", flush=True)
    run_suite(names, seeds=args.seeds, quick=args.quick, out=out, jobs=args.jobs,
              sweep=not args.no_studies, procrustes_study=not args.no_studies, first_seed=args.first_seed,
              log=lambda *a: print(*a, flush=True))
    return 0


def register(sub) -> None:
    s = sub.add_parser("experiments", help="the paper's scenarios: MAXDT-PG vs policy-gradient baselines")
    s.add_argument("--scenario", default="all", help="a scenario name, a comma-separated list, or 'all'")
    s.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default: the scenario file's)")
    s.add_argument("--quick", action="store_true", help="small budgets and few seeds (a few minutes)")
    s.add_argument("--out", default=None, help="output folder (default: runs/<time>-experiments)")
    s.add_argument("--jobs", type=int, default=1, help="worker processes")
    s.add_argument("--first-seed", type=int, default=0,
                   help="seeds are first_seed .. first_seed+N-1 (docs/results.md uses 100: seeds 0-3 tuned the settings)")
    s.add_argument("--no-studies", action="store_true", help="skip the sample-size sweep and Procrustes study")
    s.set_defaults(func=run)
