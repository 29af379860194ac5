"""The batched environment interface every algorithm is written against, and its in-process backend.

``reset(initial_states) -> states`` and ``step(actions) -> states`` over a batch of n
environments. The learner draws start states and noise from its own generator, so any backend that
integrates the same system (in-process here, a simulator node over topics in ``maxdt_ros.ros``)
gives the same numbers for the same seed. A task with bench conditions (actuation delay, lag,
sensor noise, disturbances: :mod:`maxdt_ros.core.systems.conditions`) is stepped through them by
every backend; ``reset`` clears the delay buffer and the states returned are the observed ones.
A backend that keeps the true states offers them as ``true_states`` after each ``reset``/``step``
(None where the observed states are the true ones, i.e. no sensor noise; a backend without the
attribute, such as the ROS-backed one, has none to give): what success and falls are judged on.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .systems import System

__all__ = ["BatchedEnv", "InProcessEnv", "EnvUnavailable", "SplitEnv", "LockstepGroup", "LockstepEnv"]


class EnvUnavailable(RuntimeError):
    """The backend lost the episode in flight (e.g. a simulator process died or stopped answering).

    A backend that can come back offers ``recover(exc, attempt) -> bool``: it waits until it can
    serve again and says whether the episode should be done again (False: give up). The core's
    :func:`~maxdt_ros.core.pg.rollout` then discards the partial rollout and repeats it from the
    same start states with the noise generator restored to the state it had when the rollout
    began, so a run with a failure gives the numbers of a run without one.
    """


@runtime_checkable
class BatchedEnv(Protocol):
    """What the core needs of an environment."""

    system: System

    def reset(self, initial_states: np.ndarray) -> np.ndarray:
        """Put the n environments in ``initial_states`` (n, m); return the states (n, m)."""

    def step(self, actions: np.ndarray) -> np.ndarray:
        """Apply actions (n, k) for one ``dt``; return the next states (n, m)."""


class InProcessEnv:
    """Vectorised in-process simulator of one task."""

    def __init__(self, system: System) -> None:
        self.system = system
        self._states: np.ndarray | None = None
        #: environment steps integrated so far (batch rows × steps): the suite's throughput
        self.env_steps = 0
        #: the bench conditions' state of the current batch (None: an ideal plant)
        self._run = None

    @property
    def states(self) -> np.ndarray:
        if self._states is None:
            raise RuntimeError("step() before reset(): call reset(initial_states) first")
        return self._states

    @property
    def true_states(self) -> np.ndarray | None:
        """The true states (n, m) of the last reset/step where they differ from those returned
        (a task with sensor noise); None otherwise (the returned states are the true ones)."""
        run = self._run
        if run is None or run.c.sensor_noise is None or self._states is None:
            return None
        return self._states.copy()

    def reset(self, initial_states) -> np.ndarray:
        self._states = self.system.check_states(initial_states).copy()
        c = getattr(self.system, "conditions", None)
        if c is None:
            return self._states.copy()
        self._run = c.runner(self.system.state_dim, self.system.action_dim, self.system.horizon)
        return self._run.reset(self._states)

    def step(self, actions) -> np.ndarray:
        run = self._run
        if run is None:
            self._states = self.system.step(self.states, actions)
            self.env_steps += self._states.shape[0]
            return self._states.copy()
        a = self.system.check_actions(actions, self.states.shape[0])
        self._states = run.after_step(self.system.step(self.states, run.command(a)))
        self.env_steps += self._states.shape[0]
        return run.observe(self._states)

    def close(self) -> None:
        self._states = None


def _same_task(a: System, b: System) -> bool:
    return (a.name == b.name and list(a.state_names) == list(b.state_names) and a.action_dim == b.action_dim
            and dict(a.params) == dict(b.params) and a.dt == b.dt and a.substeps == b.substeps
            and np.array_equal(a.action_limit, b.action_limit) and _convention(a) == _convention(b)
            and _conditions(a) == _conditions(b))


def _conditions(system: System):
    c = getattr(system, "conditions", None)
    return None if c is None else c.describe()


def _convention(system: System):
    obs = getattr(system, "observation", None)
    return None if obs is None else obs.describe(type(system))


class SplitEnv:
    """K environments of one task served as one batched environment (parallel simulator workers).

    The n rows of every reset are split into K contiguous blocks in ``numpy.array_split`` order
    (the first ``n % K`` blocks one row longer; with n < K only the first n environments are
    used); block i goes to ``envs[i]`` and the answers are gathered in that fixed order. Every
    system integrates its rows independently (``System.step`` is row-wise, bit for bit), so the
    states, and everything learned from them, do not depend on K.

    Environments that offer ``send(actions)`` / ``receive()`` (and ``reset_send`` /
    ``reset_receive``), such as the ROS-backed one, are driven concurrently: every block's command
    goes out before the first answer is awaited. ``recover`` delegates to the environment that
    failed (see :class:`EnvUnavailable`).
    """

    def __init__(self, envs) -> None:
        envs = list(envs)
        if not envs:
            raise ValueError("SplitEnv needs at least one environment")
        self.system = envs[0].system
        for i, e in enumerate(envs[1:], 1):
            if not _same_task(e.system, self.system):
                raise ValueError(f"SplitEnv: environment {i} simulates {e.system!r}, environment 0 {self.system!r}")
        self.envs = envs
        self._blocks: list[tuple[int, int]] = []
        self._failed: int | None = None

    @property
    def k(self) -> int:
        return len(self.envs)

    @staticmethod
    def split(n: int, k: int) -> list[tuple[int, int]]:
        """The (start, stop) row ranges of the non-empty blocks of n rows over k environments."""
        sizes = [n // k + (1 if i < n % k else 0) for i in range(k)]
        out, lo = [], 0
        for size in sizes:
            if size:
                out.append((lo, lo + size))
            lo += size
        return out

    def _call(self, i: int, fn, *args):
        try:
            return fn(*args)
        except EnvUnavailable:
            self._failed = i
            raise

    def reset(self, initial_states) -> np.ndarray:
        s = self.system.check_states(initial_states)
        self._blocks = self.split(s.shape[0], self.k)
        envs = self.envs[: len(self._blocks)]
        if all(hasattr(e, "reset_send") for e in envs):
            for i, (e, (lo, hi)) in enumerate(zip(envs, self._blocks)):
                self._call(i, e.reset_send, s[lo:hi])
            parts = [self._call(i, e.reset_receive) for i, e in enumerate(envs)]
        else:
            parts = [self._call(i, e.reset, s[lo:hi]) for i, (e, (lo, hi)) in enumerate(zip(envs, self._blocks))]
        return np.concatenate(parts, axis=0)

    def step(self, actions) -> np.ndarray:
        if not self._blocks:
            raise RuntimeError("step() before reset(): call reset(initial_states) first")
        a = self.system.check_actions(actions, self._blocks[-1][1])
        envs = self.envs[: len(self._blocks)]
        if all(hasattr(e, "send") for e in envs):
            for i, (e, (lo, hi)) in enumerate(zip(envs, self._blocks)):
                self._call(i, e.send, a[lo:hi])
            parts = [self._call(i, e.receive) for i, e in enumerate(envs)]
        else:
            parts = [self._call(i, e.step, a[lo:hi]) for i, (e, (lo, hi)) in enumerate(zip(envs, self._blocks))]
        return np.concatenate(parts, axis=0)

    @property
    def true_states(self) -> np.ndarray | None:
        """The blocks' true states (see :attr:`InProcessEnv.true_states`), gathered in block order;
        None unless every environment of the last reset has them."""
        envs = self.envs[: len(self._blocks)]
        parts = [getattr(e, "true_states", None) for e in envs]
        if not parts or any(p is None for p in parts):
            return None
        return np.concatenate(parts, axis=0)

    def recover(self, exc: Exception, attempt: int) -> bool:
        i = self._failed
        self._failed = None
        self._blocks = []
        env = self.envs[i] if i is not None else None
        recover = getattr(env, "recover", None)
        return bool(recover(exc, attempt)) if recover is not None else False

    def close(self) -> None:
        for e in self.envs:
            close = getattr(e, "close", None)
            if close is not None:
                close()

    def __repr__(self) -> str:
        return f"SplitEnv({self.envs!r})"


class LockstepGroup:
    """Environments of one task in several threads, stepped together as one batch.

    Each thread gets its own :meth:`env`; a ``step`` blocks until every live member has asked for
    one, then all of them are integrated in one :meth:`System.step_unchecked` call over the
    stacked rows and each gets its own rows back. Dynamics are row-wise (as :class:`SplitEnv`
    relies on), so every member sees exactly the states it would alone, and independent runs
    (the suite's rows of one seed) cost one large batch instead of many small ones. A member's
    invalid states or actions raise in that member only. Members ``join`` before they start and
    ``leave`` when done (``with group.member():``).
    """

    def __init__(self, system: System) -> None:
        import threading

        self.system = system
        self._cv = threading.Condition()
        self._live = 0
        self._pending: dict = {}
        #: environment steps integrated by the group (batch rows × steps)
        self.env_steps = 0
        #: batched integration calls (steps of the group)
        self.batches = 0

    def env(self) -> "LockstepEnv":
        return LockstepEnv(self)

    def join(self) -> None:
        with self._cv:
            self._live += 1

    def leave(self) -> None:
        with self._cv:
            self._live -= 1
            self._run_if_ready()

    def _step(self, env: "LockstepEnv", actions) -> np.ndarray:
        with self._cv:
            self._pending[env] = actions
            self._run_if_ready()
            while env in self._pending:
                self._cv.wait()
        if isinstance(env._result, Exception):
            raise env._result
        return env._states.copy()

    def _run_if_ready(self) -> None:
        if not self._pending or len(self._pending) < self._live:
            return
        sys_ = self.system
        members, blocks, S, A = [], [], [], []
        for env, actions in self._pending.items():
            try:
                s = sys_.check_states(env.states)
                a = sys_.check_actions(actions, s.shape[0])
            except (ValueError, RuntimeError) as exc:
                env._result = exc
                continue
            members.append(env)
            blocks.append(s.shape[0])
            S.append(s)
            A.append(sys_.saturate(a))
        if members:
            out = sys_.step_unchecked(np.concatenate(S), np.concatenate(A))
            lo = 0
            for env, n in zip(members, blocks):
                env._states = out[lo:lo + n]
                env._result = None
                env.env_steps += n
                lo += n
            self.env_steps += lo
            self.batches += 1
        self._pending.clear()
        self._cv.notify_all()


class LockstepEnv(InProcessEnv):
    """One member's view of a :class:`LockstepGroup` (a batched environment like any other)."""

    def __init__(self, group: LockstepGroup) -> None:
        super().__init__(group.system)
        self.group = group
        self._result = None

    def step(self, actions) -> np.ndarray:
        run = self._run
        if run is None:
            return self.group._step(self, actions)
        a = self.system.check_actions(actions, self.states.shape[0])
        s = run.after_step(self.group._step(self, run.command(a)))
        if run.c.process_noise is not None:
            self._states = s
        return run.observe(s)
