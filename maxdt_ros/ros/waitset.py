"""A small wait-set loop for the lock-step hot path.

PLATFORM.md measured about 2,000 round trips/s with ``SingleThreadedExecutor.spin_once`` and about
2,900/s with a wait-set loop. This module gives the nodes the latter without giving up the
executor for everything else:

* entities created in a :class:`ManualCallbackGroup` are never waited on or run by an executor
  (its ``can_execute`` is always False), so a node can still be spun (parameter services, timers)
  in another thread while its owner takes from those entities directly;
* :class:`Waiter` waits on such entities (plus the SIGINT guard condition, so Ctrl-C interrupts a
  wait at once) and raises :class:`KeyboardInterrupt` / ``ExternalShutdownException`` when the
  process is interrupted or the context is shut down.

It uses ``rclpy.impl.implementation_singleton.rclpy_implementation.WaitSet`` exactly as
``rclpy.wait_for_message`` does (Jazzy and Kilted).
"""

from __future__ import annotations

import time

from rclpy.callback_groups import CallbackGroup
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

try:  # rclpy >= Iron
    from rclpy.signals import SignalHandlerGuardCondition
except ImportError:  # pragma: no cover - older rclpy
    SignalHandlerGuardCondition = None

__all__ = ["ManualCallbackGroup", "Waiter"]

# One wait never blocks longer than this (so a shut-down context is noticed even without the
# SIGINT guard condition); a ready entity ends a wait at once, so this adds no latency.
_MAX_WAIT_S = 0.25


class ManualCallbackGroup(CallbackGroup):
    """A callback group whose entities no executor ever runs: their owner takes from them."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class Waiter:
    """Wait until one of a fixed set of subscriptions, clients or services has something."""

    def __init__(self, context, *, subscriptions=(), clients=(), services=()) -> None:
        self._context = context
        self._subs = [s.handle for s in subscriptions]
        self._clients = [c.handle for c in clients]
        self._services = [s.handle for s in services]
        self._sigint = SignalHandlerGuardCondition(context=context) if SignalHandlerGuardCondition else None
        n_guards = 1 if self._sigint is not None else 0
        self._ws = _rclpy.WaitSet(len(self._subs), n_guards, 0, len(self._clients), len(self._services), 0,
                                  context.handle)

    def _wait_set(self, timeout_s: float):
        """Arm the wait set with every entity and the SIGINT guard, wait once; raise on SIGINT or
        shutdown; return the wait set (its ready entities)."""
        ws = self._ws
        ws.clear_entities()
        for h in self._subs:
            ws.add_subscription(h)
        for h in self._clients:
            ws.add_client(h)
        for h in self._services:
            ws.add_service(h)
        if self._sigint is not None:
            ws.add_guard_condition(self._sigint.handle)
        ws.wait(int(timeout_s * 1e9))
        if self._sigint is not None and ws.get_ready_entities("guard_condition"):
            if not self._context.ok():
                raise ExternalShutdownException()
            raise KeyboardInterrupt
        return ws

    def wait(self, timeout_s: float) -> bool:
        """Block until something is ready or ``timeout_s`` passed; True if something may be ready.

        Raises KeyboardInterrupt on SIGINT and ExternalShutdownException if the context was shut
        down, so a caller blocked here stops at once.
        """
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            if not self._context.ok():
                raise ExternalShutdownException()
            remaining = deadline - time.monotonic()
            chunk = min(max(remaining, 0.0), _MAX_WAIT_S)
            ws = self._wait_set(chunk)
            if (ws.get_ready_entities("subscription") if self._subs else False) or \
                    (ws.get_ready_entities("client") if self._clients else False) or \
                    (ws.get_ready_entities("service") if self._services else False):
                return True
            if remaining <= chunk:
                return False

    def wait_once(self, timeout_s: float) -> None:
        """One wait of at most ``timeout_s`` (capped), without saying what is ready: for loops that
        simply try to take from every entity afterwards (the hot path). SIGINT and shutdown raise
        as in :meth:`wait`."""
        self._wait_set(min(max(timeout_s, 0.0), _MAX_WAIT_S))

    def destroy(self) -> None:
        if self._sigint is not None:
            try:
                self._sigint.destroy()
            except Exception:  # noqa: BLE001 - already gone at shutdown
                pass
            self._sigint = None
        try:
            self._ws.destroy_when_not_in_use()
        except Exception:  # noqa: BLE001
            pass
