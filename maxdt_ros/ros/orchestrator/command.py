"""The orchestrator's command line: ``maxdt run`` and ``ros2 run maxdt_ros orchestrator``.

Run a graph experiment: nodes as processes, results in runs/<time>-<name>/ (see
:mod:`maxdt_ros.ros.orchestrator`).
"""

from __future__ import annotations

import argparse
import os
import sys

from .experiment import config_dirs
from .run import EXIT_CONFIG, EXIT_INTERRUPTED, run_experiment

__all__ = ["main", "register_run"]

DESCRIPTION = "The orchestrator: start a graph experiment's nodes, follow it, collect results, stop everything."


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", default=None,
                   help="graph experiment: a name in config/graph/ or a YAML path (default: demo)")
    p.add_argument("--out", default="runs", help="parent folder of the run folder (default: runs)")
    p.add_argument("--seed", type=int, default=None, help="override the experiment's seed")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue an interrupted run in RUN_DIR from the learners' checkpoints")
    p.add_argument("--record", action="store_true", help="record the run's topics into <run>/bag (a recorder node)")
    p.add_argument("--list", action="store_true", help="list the graph experiments and exit")
    p.add_argument("--hold", action="store_true",
                   help="after the run, keep every node up (for ros2 node/topic/param/service) until Ctrl-C")


def _cmd_run(args) -> int:
    if args.list:
        seen: set[str] = set()  # the first config dir that has a name wins, as in graph_experiment_path
        for d in config_dirs():
            for f in sorted(d.glob("*.yaml")) if d.is_dir() else []:
                if f.stem in seen:
                    continue
                seen.add(f.stem)
                first = next((ln[1:].strip() for ln in f.read_text().splitlines() if ln.startswith("#")), "")
                print(f"{f.stem:20s} {first}  ({f})")
        return 0
    prog = getattr(args, "prog", "maxdt run")
    if args.resume is not None and args.config is not None:
        print(f"{prog}: error: give either CONFIG or --resume RUN_DIR, not both", flush=True)
        return EXIT_CONFIG
    rc, _ = run_experiment(args.config or ("demo" if args.resume is None else None), args.out, args.seed,
                           log=lambda s: print(s, flush=True), resume=args.resume, record=args.record,
                           hold=args.hold, prog=prog)
    return rc


def register_run(sub) -> None:
    s = sub.add_parser("run", help="run a graph experiment: nodes as processes, results in runs/<time>-<name>/",
                       description=DESCRIPTION)
    _add_arguments(s)
    s.set_defaults(func=_cmd_run, prog="maxdt run")


def main(argv: list[str] | None = None) -> int:
    """``ros2 run maxdt_ros orchestrator CONFIG [--out DIR] [--seed S]``."""
    p = argparse.ArgumentParser(prog="orchestrator", description=DESCRIPTION)
    _add_arguments(p)
    p.set_defaults(prog="orchestrator")
    argv = sys.argv[1:] if argv is None else argv
    if "--ros-args" in argv:  # `ros2 run` may append ROS arguments; the orchestrator takes none
        argv = argv[: argv.index("--ros-args")]
    args = p.parse_args(argv)
    try:
        rc = _cmd_run(args)
    except KeyboardInterrupt:
        rc = EXIT_INTERRUPTED
    if _launched_as_orchestrator():
        from ..process import exit_now

        exit_now(rc)  # a late signal of a burst would kill a cleanly stopped run (as in ``maxdt``)
    return rc


def _launched_as_orchestrator() -> bool:
    orig = list(getattr(sys, "orig_argv", []))
    if "-m" in orig[:-1] and orig[orig.index("-m") + 1] in ("maxdt_ros.ros.orchestrator", __name__):
        return True
    return bool(sys.argv) and os.path.basename(sys.argv[0]) == "orchestrator"


if __name__ == "__main__":
    sys.exit(main())
