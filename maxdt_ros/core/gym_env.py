"""gymnasium environments as tasks of the core: a vector of ``gymnasium.Env`` copies as a batched environment.

gymnasium (the optional extra ``gym``: ``pip install .[gym]``) is the field's environment API, but it
has no goal, no Q and no R, and its observation may not be settable. :class:`GymEnv` takes them from
a task file (:mod:`maxdt_ros.core.systems.task_file`; its ``gym`` field names the environment)::

    name: mountain_car
    gym: {id: MountainCarContinuous-v0}       # or {id: ..., kwargs: {...}}
    state_names: [position, velocity]         # the environment's observation, in its order
    action_names: [force]
    dt: 1.0                                   # the environment's own step (checked against env.dt)
    goal: [-0.5236, 0.0]
    Q: [1, 10]
    R: [0.1]
    start_spread: [0.1, 0.01]                 # action_limit: from the Box when left out

and serves ``reset(initial_states)`` / ``step(actions)`` of :class:`~maxdt_ros.core.env.BatchedEnv`
over n copies (one per batch row, made as the batch grows; copy i seeded once from the config's
seed and i), so the core's traces, transfer and evaluation run on it in-process::

    from maxdt_ros.core.gym_env import gym_env
    env = gym_env("task.yaml", seed=cfg_seed)          # env.system: the task
    traces = sample_traces(env, policy, 20, rng)       # and learn_mapping, evaluate, run_maxdt, ...

The task's state is the environment's observation, and the core puts each copy in a given state:
through ``set_state`` (a callable ``(env, state) -> observation``), else a MuJoCo environment's
``set_state(qpos, qvel)`` (state = qpos then qvel), else a classic-control environment's ``state``
attribute. The environment's ``terminated`` / ``truncated`` are ignored (the task's horizon is the
episode; its reward replaces the environment's); actions are saturated to the task's limits and
clipped to the Box. Refusals name the environment and what does not fit.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .systems import System
from .systems.task_file import load_task, task_from_dict

__all__ = ["GymEnv", "gym_env", "need_gymnasium", "box_defaults"]


def need_gymnasium():
    """The gymnasium module; ImportError saying how to install it."""
    try:
        import gymnasium
    except ImportError:
        raise ImportError("gymnasium environments need gymnasium: pip install 'maxdt_ros[gym]' "
                          "(or pip install gymnasium)") from None
    return gymnasium


def _box(space, what: str, name: str):
    gym = need_gymnasium()
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{name}: the {what} space must be a 1-d Box, got {space!r}")
    return space


def box_defaults(env) -> dict:
    """Task-file fields a Box action space gives: ``action_limit`` (its bound, if symmetric and finite)."""
    act = env.action_space
    lo, hi = np.asarray(act.low, float), np.asarray(act.high, float)
    if np.all(np.isfinite(hi)) and np.allclose(lo, -hi) and np.all(hi > 0):
        return {"action_limit": hi.tolist()}
    return {}


def _seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(i)]).generate_state(1)[0])


class GymEnv:
    """n copies of a ``gymnasium.Env`` (Box observation and action) as one batched environment of ``system``.

    Parameters
    ----------
    make : str or callable
        A gymnasium id (``gymnasium.make(make, **kwargs)``) or a function returning a new Env.
    system : System
        The task: names, dt, goal, Q, R, limits, start spread (a task file's :class:`TaskSystem`).
    seed : int
        Copy i is reset once with a seed drawn from (seed, i), when it is made.
    set_state : callable, optional
        ``(env, state) -> observation``: puts one copy in ``state``; default: see the module docstring.
    kwargs : dict, optional
        Keyword arguments of ``gymnasium.make``.
    """

    def __init__(self, make, system: System, *, seed: int = 0, set_state: Callable | None = None,
                 kwargs: dict | None = None) -> None:
        self.system = system
        self.seed = int(seed)
        self._set_state = set_state
        if isinstance(make, str):
            gym = need_gymnasium()
            env_id, kw = make, dict(kwargs or {})
            self._make = lambda: gym.make(env_id, **kw)
            self.label = env_id
        elif callable(make):
            self._make = make
            self.label = getattr(make, "__name__", type(make).__name__)
        else:
            raise TypeError(f"make: a gymnasium id or a function returning an Env, got {make!r}")
        self.envs: list = []
        self.env_steps = 0
        self._n = 0
        first = self._grow(1)
        obs = _box(first.observation_space, "observation", self.label)
        act = _box(first.action_space, "action", self.label)
        m, k = system.state_dim, system.action_dim
        if obs.shape[0] != m:
            raise ValueError(f"{self.label}: observations have {obs.shape[0]} values, the task {system.name} has "
                             f"{m} states ({', '.join(system.state_names)})")
        if act.shape[0] != k:
            raise ValueError(f"{self.label}: actions have {act.shape[0]} values, the task {system.name} has {k} "
                             f"({', '.join(system.action_names)})")
        env_dt = getattr(first.unwrapped, "dt", None)
        if env_dt is not None and abs(float(env_dt) - system.dt) > 1e-9 * max(float(env_dt), 1e-12):
            raise ValueError(f"{self.label}: the environment steps dt = {float(env_dt):g} s, the task {system.name} "
                             f"says dt = {system.dt:g} s: set the task file's dt to the environment's")
        self._low, self._high = np.asarray(act.low, float), np.asarray(act.high, float)
        self._dtype = act.dtype

    def _grow(self, n: int):
        while len(self.envs) < n:
            env = self._make()
            env.reset(seed=_seed(self.seed, len(self.envs)))
            self.envs.append(env)
        return self.envs[0]

    def _put(self, env, state: np.ndarray) -> np.ndarray:
        env.reset()
        u = env.unwrapped
        if self._set_state is not None:
            obs = self._set_state(env, state.copy())
        elif hasattr(u, "set_state") and hasattr(u, "init_qpos"):
            nq = int(np.size(u.init_qpos))
            u.set_state(state[:nq], state[nq:])
            obs = u._get_obs() if hasattr(u, "_get_obs") else state
        elif hasattr(u, "state"):
            u.state = np.asarray(state, dtype=np.asarray(u.state).dtype if u.state is not None else np.float64)
            obs = u.state
        else:
            raise ValueError(f"{self.label}: cannot put the environment in a given state (no set_state(qpos, qvel), "
                             f"no state attribute): pass set_state=(env, state) -> observation")
        return np.asarray(obs, dtype=np.float64)

    def reset(self, initial_states) -> np.ndarray:
        s = self.system.check_states(initial_states)
        self._grow(s.shape[0])
        self._n = s.shape[0]
        return self.system.check_states(np.stack([self._put(self.envs[i], s[i]) for i in range(self._n)]))

    def step(self, actions) -> np.ndarray:
        if not self._n:
            raise RuntimeError("step() before reset(): call reset(initial_states) first")
        a = np.clip(self.system.saturate(self.system.check_actions(actions, self._n)), self._low, self._high)
        out = []
        for env, ai in zip(self.envs[: self._n], a):
            obs, *_ = env.step(ai.astype(self._dtype))
            out.append(np.asarray(obs, dtype=np.float64))
        self.env_steps += self._n
        return self.system.check_states(np.stack(out))

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs, self._n = [], 0

    def __repr__(self) -> str:
        return f"GymEnv({self.label!r}, {self.system!r}, {len(self.envs)} copies)"


def gym_env(task, *, seed: int = 0, make=None, set_state: Callable | None = None) -> GymEnv:
    """A :class:`GymEnv` from a task file (path or mapping) whose ``gym`` field names the environment
    (``{id: ..., kwargs: {...}}`` or the id alone), or from ``make`` (an id or a function) with the task.

    Fields the task file leaves out that the environment's Box gives (``action_limit``) come from it."""
    doc = None
    if isinstance(task, System):
        spec = getattr(task, "gym", None)
    else:
        if isinstance(task, dict):
            doc, where = dict(task), "task"
        else:
            from .config import load_yaml

            doc, where = load_yaml(task), str(task)
        spec = doc.get("gym")
    kwargs = {}
    if make is None:
        if spec is None:
            raise ValueError(f"{task}: no gymnasium environment: give the task file a gym field ({{id: ...}}) or make=")
        if isinstance(spec, str):
            make = spec
        elif isinstance(spec, dict) and isinstance(spec.get("id"), str) and set(spec) <= {"id", "kwargs"}:
            make, kwargs = spec["id"], dict(spec.get("kwargs") or {})
        else:
            raise ValueError(f"{task}: field 'gym': expected an id or {{id: ..., kwargs: {{...}}}}, got {spec!r}")
    if doc is None:
        return GymEnv(make, task, seed=seed, set_state=set_state, kwargs=kwargs)
    probe = (need_gymnasium().make(make, **kwargs) if isinstance(make, str) else make())
    defaults = box_defaults(probe)
    probe.close()
    system = task_from_dict(doc, where, defaults) if isinstance(task, dict) else load_task(task, defaults)
    return GymEnv(make, system, seed=seed, set_state=set_state, kwargs=kwargs)
