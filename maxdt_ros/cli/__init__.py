"""The ``maxdt`` command: one module per verb, each with ``register(sub)`` (its argparse sub-command)
and the function it runs. Nothing in the package imports this one; it imports every layer below.

Verbs: ``systems``, ``lqr``, ``demo``, ``experiments``, ``report`` (the in-process method and the
suite), ``run`` (a graph experiment through the orchestrator), ``align`` (offline Phase I from bags)
and ``bag info``. A new verb is a module here with ``register(sub)``, listed in ``VERBS``. The verb
modules import no third-party package (rclpy, rosbags) until their command runs.
"""

from __future__ import annotations

import argparse
import sys

from ..experiments.rundir import run_dir
from . import align, bag, demo, experiments, lqr, report, run, systems

__all__ = ["main", "build_parser", "run_dir", "VERBS"]

#: the sub-commands, in the order `maxdt --help` lists them
VERBS = (systems, lqr, demo, experiments, report, run, align, bag)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="maxdt", description="MAXDT-PG: cross-domain transfer for policy gradient RL.")
    sub = p.add_subparsers(dest="command", required=True)
    for verb in VERBS:
        verb.register(sub)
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
