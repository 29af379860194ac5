"""The ``maxdt`` command: one module per verb, each with ``register(sub)`` (its argparse sub-command)
and the function it runs. Nothing in the package imports this one; it imports every layer below.

Verbs: ``systems``, ``lqr``, ``demo``, ``experiments``, ``report`` (the in-process method and the
suite), ``run`` (a graph experiment through the orchestrator), ``align`` (offline Phase I from bags)
and ``bag info``. A new verb is a module here with ``register(sub)``, listed in ``VERBS``. The verb
modules import no third-party package (rclpy, rosbags) until their command runs.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys


def _startup_interrupt(signum, frame) -> None:  # noqa: ARG001
    """Ctrl-C while ``maxdt`` still imports (numpy and the layers below: a few tenths of a second):
    a quiet exit 130, not a KeyboardInterrupt traceback from inside an import."""
    os.write(2, b"maxdt: interrupted\n")
    os._exit(130)


def _launched_as_maxdt() -> bool:
    orig = list(getattr(sys, "orig_argv", []))
    if "-m" in orig[:-1] and orig[orig.index("-m") + 1] == __name__:
        return True
    return bool(sys.argv) and os.path.basename(sys.argv[0]) == "maxdt"


class _State:
    closing = False  # main() is done: a signal is only counted
    signalled = 0


def _interrupt(signum, frame) -> None:  # noqa: ARG001
    """SIGINT/SIGTERM in ``maxdt`` (until a command installs its own, as ``maxdt run``): a
    KeyboardInterrupt, caught in :func:`main`; none while one is already being handled or once
    main() is done. Takes no lock."""
    _State.signalled += 1
    if _State.closing:
        return
    exc, seen = sys.exc_info()[1], 0
    while exc is not None and seen < 8:
        if isinstance(exc, KeyboardInterrupt):
            return
        exc, seen = exc.__context__, seen + 1
    raise KeyboardInterrupt("SIGTERM" if signum == signal.SIGTERM else "SIGINT")


if _launched_as_maxdt():  # (never in a process that only imports the package)
    for _sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(_sig) in (signal.default_int_handler, signal.SIG_DFL):
            signal.signal(_sig, _startup_interrupt)  # until main() runs

from ..experiments.rundir import run_dir  # noqa: E402
from . import align, bag, demo, experiments, lqr, report, run, systems  # noqa: E402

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
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) is _startup_interrupt:
                signal.signal(sig, _interrupt)  # from here: caught below
        rc = int(args.func(args) or 0)
    except ValueError as exc:
        _State.closing = True
        print(f"maxdt: error: {exc}", file=sys.stderr)
        rc = 2
    except BrokenPipeError:  # `maxdt ... | head`: the reader left; no traceback, as other tools
        _State.closing = True
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        rc = 141
    except KeyboardInterrupt:
        _State.closing = True  # (first: an attribute store runs no handler before it)
        print("maxdt: interrupted", file=sys.stderr)
        rc = 130
    except Exception as exc:
        _State.closing = True
        if not _State.signalled:
            raise  # a real failure: its traceback
        # a KeyboardInterrupt raised inside an extension (an import of scipy's compiled modules)
        # comes out as another exception, e.g. "ImportError: initialization failed"
        print(f"maxdt: interrupted (surfaced as {type(exc).__name__})", file=sys.stderr)
        rc = 130
    _State.closing = True
    if _launched_as_maxdt() and (rc == 130 or _State.signalled or getattr(args, "command", "") == "run"):
        _exit_now(rc)
    return rc


def _exit_now(rc: int) -> None:
    """Leave at once (:func:`maxdt_ros.ros.process.exit_now`): a signal arriving during Python's
    finalization (the rest of a burst) killed an orchestrator that had stopped cleanly."""
    from ..ros.process import exit_now

    exit_now(rc)
