"""The nodes of the graph, each a thin rclpy Node over the core plus a ``main()``.

Each node module (``simulator``, ``alignment``, ``learner``, ``recorder``, ``controller``) defines its
``class XNode(Node)`` at module level and ``main(args=None)``, as ros2/examples do; its name,
summary and parameter table live beside it in ``<node>_params.py``, which imports no rclpy (tests,
tools and ``--help`` read them). The learner's three roles are classes in ``learner_roles.py``.

:func:`run_node` is the shared ``main()`` body (the ros2/examples shape): ``--help`` without
starting ROS; ``rclpy.init``; build the node; refuse parameters it does not declare (naming the
closest declared one) and ``use_sim_time`` (see :mod:`maxdt_ros.ros.params`); run it; on SIGINT or SIGTERM (any number) destroy
the node and shut down cleanly; a bad parameter prints one clear line and exits 2; any other
failure is logged with its traceback and exits 1. Every node goes through it, the recorder too
(``stop_event``: its signals only ask it to stop, so it drains and closes its bag). No signal
handler takes a lock (a second signal runs a handler inside the first: issue 25's deadlock), and
a node process leaves with ``os._exit`` once closed (see :func:`_exit_now`). A node calls
:func:`~maxdt_ros.ros.params.check_parameters` itself right after declaring, so a refused name is
the first thing it says; a Ctrl-C while it is still importing or starting ROS exits quietly.

:data:`STATUS_TOPIC` is every node's JSON status (std_msgs/String, latched), made by
:func:`status_publisher`: a private name (``<namespace>/<node>/status``), so that in the root
namespace it never lands on ``/diagnostics``, which is diagnostic_msgs/DiagnosticArray only (the
ROS tools' topic; a relative ``diagnostics`` there resolves to it and clashes).
"""

from __future__ import annotations

import os
import signal
import sys
import traceback
from typing import Callable

__all__ = ["run_node", "StopFlag", "critical", "signal_received", "BackgroundSpin", "EXIT_OK", "EXIT_FAILED",
           "EXIT_BAD_PARAMETER", "STATUS_TOPIC", "status_publisher"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_PARAMETER = 2

#: every node's JSON status (std_msgs/String, latched): private, never ``/diagnostics``
STATUS_TOPIC = "~/status"


def status_publisher(node):
    """The node's latched std_msgs/String publisher on :data:`STATUS_TOPIC`."""
    from std_msgs.msg import String

    from .. import qos

    return node.create_publisher(String, STATUS_TOPIC, qos.LATCHED)


class BackgroundSpin:
    """A SingleThreadedExecutor holding ``node``, spun in a daemon thread: the node's parameter
    services, timers and ordinary callbacks, while the main thread runs its hot path on manual
    entities. Shutdown races end the thread quietly; anything else is logged. :meth:`stop` lets
    the thread leave its wait, joins it, then shuts the executor down: rclpy's
    ``Executor.shutdown`` destroys the guard condition a thread still waiting on it uses (seen as
    a segfault on SIGINT at load 16), so it must come after the join."""

    #: the longest the thread waits before it looks at the stop flag again (s)
    WAKE_S = 0.1

    def __init__(self, node) -> None:
        import threading

        from rclpy.executors import SingleThreadedExecutor

        self.node = node
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, name="executor", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while not self._stop.is_set() and self.node.context.ok():
                self.executor.spin_once(timeout_sec=self.WAKE_S)
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except Exception as exc:  # noqa: BLE001 - shutdown races
            if self.node.context.ok():
                self.node.get_logger().error(f"executor thread: {exc}")

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=10.0)  # within WAKE_S, or longer on a loaded machine
        if not self.thread.is_alive():  # never destroy what a waiting thread still uses
            self.executor.shutdown(timeout_sec=1.0)


def _handling_interrupt() -> bool:
    """True while a KeyboardInterrupt is being handled or unwound somewhere on this thread's stack
    (an ``except`` or ``finally`` block it runs, directly or through what it caused)."""
    exc, seen = sys.exc_info()[1], 0
    while exc is not None and seen < 8:
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc, seen = exc.__context__, seen + 1
    return False


class _DeferredSignals:
    """SIGINT and SIGTERM as KeyboardInterrupt in the main thread, held back inside :func:`critical`.

    With ``run_node(..., deferred_signals=True)`` rclpy's own handlers (which shut the context down
    at once, whatever the node is doing) are not installed; these Python handlers run in the main
    thread between bytecodes instead (the nodes' waits wake at least every 0.5 s), and a signal
    that arrives inside a critical section (publish an iteration, then checkpoint it) is raised when
    the section ends, so an interrupted learner never publishes an iteration it has not checkpointed.

    The handler takes no lock and calls nothing that does (a second signal can run it again inside
    the first, between any two bytecodes): it only sets attributes and raises. It is idempotent: a
    signal that arrives while a KeyboardInterrupt is already being handled or unwound (the node's
    ``except``/``finally`` clean-up) or once :func:`run_node` is closing the node is only recorded,
    so a burst of signals gives one KeyboardInterrupt and no traceback from the clean-up.
    """

    def __init__(self) -> None:
        self.depth = 0
        self.pending: int | None = None
        self.received: int | None = None  # the first signal, whatever became of its exception
        self.count = 0  # every SIGINT/SIGTERM that reached the handler
        self.closing = False  # set by run_node once the node is being closed: record, never raise

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002 - runs in the main thread, re-entrantly
        self.count += 1
        if self.received is None:
            self.received = signum
        if self.closing:
            return
        if self.depth:
            self.pending = signum
            return
        if _handling_interrupt():
            return
        raise KeyboardInterrupt(_SIGNAL_NAMES.get(signum, str(signum)))

    def __enter__(self) -> None:
        self.depth += 1

    def __exit__(self, *exc) -> None:
        self.depth -= 1
        if self.depth == 0 and self.pending is not None:
            signum, self.pending = self.pending, None
            if exc[0] is None and not self.closing:
                raise KeyboardInterrupt(_SIGNAL_NAMES.get(signum, str(signum)))


#: looked up once here: the handlers must not build an enum (or call anything) while they run
_SIGNAL_NAMES = {int(signal.SIGINT): "SIGINT", int(signal.SIGTERM): "SIGTERM"}

_DEFERRED = _DeferredSignals()


class StopFlag:
    """A stop request a signal handler can set: ``set()`` only assigns an attribute (a
    ``threading.Event.set()`` takes the event's lock, and a second signal whose handler runs while
    the first handler holds it waits for ever on a lock its own thread holds: the recorder that
    survived its SIGKILLed orchestrator). ``is_set()`` as an Event's; ``wait()`` polls it (every
    ``poll_s``) for the few places that block on it. Set from any thread or handler, any number
    of times."""

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None, poll_s: float = 0.05) -> bool:
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            left = poll_s if deadline is None else min(poll_s, deadline - time.monotonic())
            if left <= 0:
                break
            time.sleep(left)
        return self._set


class _StopSignals:
    """SIGINT and SIGTERM set a :class:`StopFlag` (``run_node(..., stop_event=flag)``) instead of
    raising: the node's ``run()`` returns once it sees it (its loop looks at least every 0.1 s),
    and its ``close()`` then runs with both signals ignored (the recorder drains what was
    delivered and closes its bag). The handler assigns attributes only: no lock, re-entrant."""

    def __init__(self) -> None:
        self.flag: StopFlag | None = None
        self.received: int | None = None
        self.count = 0

    def install(self, flag) -> None:
        if not isinstance(flag, StopFlag):  # a threading.Event here is the deadlock of issue 25
            raise TypeError(f"stop_event must be a StopFlag (set without a lock), not {type(flag).__name__}")
        self.flag = flag
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002 - runs in the main thread, re-entrantly
        self.count += 1
        if self.received is None:
            self.received = signum
        self.flag._set = True


_STOP = _StopSignals()


def _startup_interrupt(signum, frame) -> None:  # noqa: ARG001
    """SIGINT while a node executable is still importing (a second or two on a loaded machine): a
    quiet exit 0 instead of a KeyboardInterrupt traceback from deep inside an import."""
    name = os.path.splitext(os.path.basename(sys.argv[0]))[0] if sys.argv and sys.argv[0] not in ("-m", "-c") \
        else "node"
    os.write(2, f"{name}: interrupted during start-up: exiting\n".encode())
    os._exit(EXIT_OK)


def _launched_as_a_node() -> bool:
    """True in a process started as ``python -m maxdt_ros.ros.nodes.<node>`` or by a ``ros2 run``
    launcher (which sets argv[0] to the executable's name before it imports the node)."""
    orig = list(getattr(sys, "orig_argv", []))
    if "-m" in orig[:-1] and orig[orig.index("-m") + 1].startswith(__name__ + "."):
        return True
    return bool(sys.argv) and os.path.basename(sys.argv[0]) in ("simulator", "alignment", "learner", "recorder",
                                                                "controller")


if _launched_as_a_node():
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _startup_interrupt)  # until run_node takes over
        if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
            signal.signal(signal.SIGTERM, _startup_interrupt)
    # a launcher may hold SIGINT/SIGTERM back from the fork (maxdt_ros.ros.process.NodeProcess):
    # what came meanwhile is delivered now, to the handler above
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})


def critical():
    """``with critical(): ...``: SIGINT/SIGTERM wait until the block is done (see _DeferredSignals)."""
    return _DEFERRED


def signal_received() -> str | None:
    """The name of the SIGINT/SIGTERM a deferred-signals node got (None: none). A KeyboardInterrupt
    raised while rclpy's C++ code was calling back into Python (converting a taken message) comes
    out as a RuntimeError; this says it was an interruption all the same."""
    return None if _DEFERRED.received is None else signal.Signals(_DEFERRED.received).name


def _ignore_further_interrupts() -> None:
    """A second Ctrl-C during the (short) clean-up must not turn into a traceback."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if signal.getsignal(signal.SIGTERM) in (_DEFERRED._handler, _STOP._handler):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
    except (ValueError, OSError):  # not the main thread
        pass


def _quiet_unraisable() -> None:
    """Drop the destructor noise of rclpy objects an interruption left half-built: Executor.__del__
    on an executor whose guard condition was never created, and Future.__del__ on a Task whose
    constructor the shutdown cut short ("'Task' object has no attribute '_exception'": one free-run
    simulator's stop in a CI run). Anything else still reaches the default hook. Idempotent."""
    if getattr(sys.unraisablehook, "_maxdt_quiet", False):
        return
    default = sys.unraisablehook

    def hook(u):
        what, exc = repr(getattr(u, "object", "")), u.exc_value
        if isinstance(exc, AttributeError) and ("Executor" in what or (
                "Future.__del__" in what and "'Task' object has no attribute" in str(exc))):
            return
        default(u)

    hook._maxdt_quiet = True
    sys.unraisablehook = hook


def _exit_now(rc: int) -> None:
    """Leave a node process at once (:func:`maxdt_ros.ros.process.exit_now`, its DDS participant
    destroyed first): after the node closed, a late signal of a burst killed a node that had exited
    cleanly (-2; 1 in 12 alignment nodes under bursts of signals)."""
    from ..process import exit_now

    exit_now(rc, destroy_ros=True)


def run_node(factory: Callable[[], object], args: list[str] | None = None, *, prog: str,
             help_text: Callable[[], str] | None = None, deferred_signals: bool = False,
             stop_event=None) -> int:
    """Run the node ``factory()`` builds until it finishes or is interrupted; return the exit code
    (in a node process, exit with it: see :func:`_exit_now`).

    The node must have ``run()`` (block until done; KeyboardInterrupt/ExternalShutdownException
    end it) and ``destroy_node()``. ``stop_event`` (a :class:`StopFlag`, never a threading.Event,
    whose lock a handler would take): SIGINT/SIGTERM set it and raise nothing (see _StopSignals);
    a ``close()`` that fails then makes the exit code 1.

    Nodes that run a :class:`BackgroundSpin` thread use ``deferred_signals``: with rclpy's own
    handlers a signal shuts the context down while that thread may still be inside rcl, and
    simulators so stopped exited −11 after "interrupted: exiting" (about once in a few hundred
    stops at load, never a learner, which already deferred). In a node process (``ros2 run``,
    ``python -m maxdt_ros.ros.nodes.<node>``) a segfault prints every thread's Python stack into
    the node's log (faulthandler).
    """
    rc = _run_node(factory, args, prog=prog, help_text=help_text, deferred_signals=deferred_signals,
                   stop_event=stop_event)
    if _launched_as_a_node():
        _exit_now(rc)
    return rc


def _run_node(factory, args, *, prog, help_text, deferred_signals, stop_event) -> int:
    if _launched_as_a_node():
        import faulthandler

        faulthandler.enable()
    argv = sys.argv[1:] if args is None else list(args)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    plain = argv[: len(argv) - len(ros_args)]
    if any(a in ("-h", "--help") for a in plain):
        print(help_text() if help_text else f"usage: {prog} [--ros-args ...]")
        return EXIT_OK

    # Synchronous publication: lower and steadier lock-step latency than the asynchronous
    # default (measured: p99 ~0.4 ms instead of ~4 ms); the caller may choose otherwise.
    os.environ.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")
    # from here a signal is a KeyboardInterrupt (raised once, however many arrive; see
    # _DeferredSignals), caught below: rclpy chains to the handler it finds
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) in (_startup_interrupt, signal.default_int_handler, signal.SIG_DFL):
            signal.signal(sig, _DEFERRED._handler)
    try:  # a Ctrl-C before the node runs is an interruption, not a traceback
        import rclpy
        import rclpy.node
        from rclpy.executors import ExternalShutdownException

        from ..params import ParameterError, check_parameters

        problem = _mapping_parameter(argv)
        if problem:  # rcl would refuse it with "Unknown YAML event" (and an rcl ERROR line first)
            print(f"{prog}: error: {problem}", file=sys.stderr, flush=True)
            return EXIT_BAD_PARAMETER
        if not _init_ros(prog, argv, own_signal_handlers=deferred_signals or stop_event is not None):
            return EXIT_BAD_PARAMETER
        if stop_event is not None:
            _STOP.install(stop_event)
        elif deferred_signals:
            _DEFERRED.install()
    except KeyboardInterrupt:
        _DEFERRED.closing = True  # (first: an attribute store runs no handler before it)
        _ignore_further_interrupts()
        print(f"{prog}: interrupted during start-up: exiting", file=sys.stderr, flush=True)
        _destroy(None)
        return EXIT_OK
    node = None
    rc = EXIT_OK
    try:
        node = factory()
        if isinstance(node, rclpy.node.Node):  # (run_node also runs plain objects with run())
            check_parameters(node)  # (a no-op for a node that checked them itself, before its first log)
        result = node.run()
        rc = int(result or 0)
    except (KeyboardInterrupt, ExternalShutdownException) as exc:
        _DEFERRED.closing = True
        _ignore_further_interrupts()
        why = "interrupted" if isinstance(exc, KeyboardInterrupt) else "ROS shut down (SIGINT, SIGTERM or shutdown)"
        print(f"{prog}: {why}: exiting", file=sys.stderr, flush=True)
        rc = EXIT_OK
    except ParameterError as exc:
        _DEFERRED.closing = True
        _ignore_further_interrupts()
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        rc = EXIT_BAD_PARAMETER
    except Exception as exc:  # noqa: BLE001 - the node failed: say why, exit non-zero
        _DEFERRED.closing = True
        _ignore_further_interrupts()
        rc = _failure(prog, exc, started=node is not None)
    finally:
        _DEFERRED.closing = True
        _ignore_further_interrupts()
        close_error = _destroy(node)
    if close_error is not None and stop_event is not None:
        print(f"{prog}: error while closing: {type(close_error).__name__}: {close_error}", file=sys.stderr, flush=True)
        rc = rc or EXIT_FAILED
    return rc


def _mapping_parameter(argv: list[str]) -> str | None:
    """What is wrong with a ``-p NAME:=VALUE`` whose VALUE is a YAML mapping (rcl reads every
    value as YAML, and no parameter holds a mapping), with the fix; None if there is none."""
    import yaml

    args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    for flag, rule in zip(args, args[1:]):
        if flag not in ("-p", "--param") or ":=" not in rule:
            continue
        name, _, value = rule.partition(":=")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError:
            continue  # rcl says what is wrong with it
        if isinstance(parsed, dict):
            return (f"parameter '{name}': -p reads its value {value!r} as YAML, a mapping, which no parameter "
                    f"holds; a string holding YAML needs inner quotes: -p '{name}:=\"{value}\"'")
    return None


def _init_ros(prog: str, argv: list[str], own_signal_handlers: bool) -> bool:
    """``rclpy.init`` with the node's arguments (and, with ``own_signal_handlers``, without
    rclpy's signal handlers); False (said on stderr) when rcl refuses the arguments."""
    import rclpy

    try:
        if own_signal_handlers:
            from rclpy.signals import SignalHandlerOptions

            rclpy.init(args=[prog] + argv, signal_handler_options=SignalHandlerOptions.NO)
        else:
            rclpy.init(args=[prog] + argv)
    except Exception as exc:  # noqa: BLE001 - rcl refuses the arguments (e.g. a malformed -p or params file)
        print(f"{prog}: error: cannot start ROS with these arguments: {exc}", file=sys.stderr, flush=True)
        return False
    return True


def _failure(prog: str, exc: BaseException, *, started: bool) -> int:
    """The exit code of a node that raised ``exc``: an interruption surfaced as another exception
    exits 0; a real failure is said in one line (with a traceback for the unexpected) and exits 1."""
    import rclpy

    if signal_received() is not None:
        print(f"{prog}: interrupted ({signal_received()}, surfaced as {type(exc).__name__}): exiting",
              file=sys.stderr, flush=True)
        return EXIT_OK
    if not rclpy.ok():
        # SIGINT/SIGTERM shut the context down while the node was still being built (an
        # executor or guard condition then fails to initialise): an interruption, not a failure
        _quiet_unraisable()
        when = "while running" if started else "during start-up"
        print(f"{prog}: ROS shut down (SIGINT, SIGTERM or shutdown) {when} ({type(exc).__name__}): exiting",
              file=sys.stderr, flush=True)
        return EXIT_OK
    print(f"{prog}: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
    # a traceback for the unexpected only (MAXDT_TRACEBACK=1: always; =0: never)
    from ..ros_env import SimulatorError, SimulatorMismatch, SimulatorTimeout

    expected = isinstance(exc, (SimulatorTimeout, SimulatorError, SimulatorMismatch, TimeoutError))
    mode = os.environ.get("MAXDT_TRACEBACK", "")
    if mode == "1" or (mode != "0" and not expected):
        traceback.print_exc()
    return EXIT_FAILED


def _destroy(node) -> Exception | None:
    """Close and destroy the node (if built), then shut ROS down; the context may already be gone.
    Returns what ``close()`` raised (None: nothing)."""
    import rclpy

    _quiet_unraisable()  # the executor's half-built tasks are collected from here on
    close_error = None
    if node is not None:
        try:
            close = getattr(node, "close", None)
            if close is not None:
                close()
        except Exception as exc:  # noqa: BLE001 - the context may already be gone
            close_error = exc
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 - the context may already be gone
            pass
    # a node whose constructor raised is unreachable but may sit in a reference cycle: collect it
    # while the context lives, not at interpreter exit after the shutdown
    import gc

    gc.collect()
    try:
        rclpy.try_shutdown()
    except Exception:  # noqa: BLE001
        pass
    return close_error
