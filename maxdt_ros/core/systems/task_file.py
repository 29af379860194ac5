"""Tasks of their own dimensions from a small YAML file: a robot or a simulator the package never saw.

A target need not be one of the package's four systems. A *task file* says what the core needs of a
task it only sees through traces (a robot's bag, a gymnasium environment): its coordinates, time
step, goal, weights, limits and start spread::

    name: my_robot                       # any name; the policy file carries it (the name of one of the
                                         # four systems: aligned as that system, the same-domain criterion)
    state_names: [x, x_dot, theta, theta_dot, phi, phi_dot]
    action_names: [force]
    dt: 0.02                             # the control step, seconds
    horizon: 200                         # steps per episode (optional, default 200)
    goal: [0, 0, 0, 0, 0, 0]             # optional, default zeros
    Q: [1, 0.1, 10, 0.1, 10, 0.1]        # diagonal, or an m x m matrix
    R: [0.01]                            # diagonal, or a k x k matrix
    action_limit: [30]                   # actions are saturated to +-action_limit
    start_spread: [0.2, 0.1, 0.1, 0.1, 0.1, 0.1]   # starts uniform in goal +- start_spread
    angles: [theta, phi]                 # angle coordinates (period 2 pi); or {theta: 360} for degrees
    gym: {id: InvertedPendulum-v5}       # optional: the gymnasium environment it is (maxdt_ros.core.gym_env)
    safe_box: [2, 1, 1, 1, 1, 1]         # optional: half-widths about the goal past which evaluation counts a
                                         # failure (default: 10 start spreads without a model; with one, from its LQR)
    model:                               # optional: ds/dt = A (s - goal) + B a, to simulate it in-process
      A: [[...], ...]
      B: [[...], ...]

:func:`load_task` reads one into a :class:`TaskSystem` (a :class:`~maxdt_ros.core.systems.System`
whose dynamics, if it has no ``model``, exist only in its traces); :func:`task_document` /
:func:`save_task` write any task (one of the four included) as such a file; :func:`resolve_task`
takes a registered system name, a task file's path or a System. ``maxdt align --target-task FILE``
uses it for a robot's bag. Every refusal is a ValueError naming the file and the field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from .base import System

__all__ = ["TaskSystem", "load_task", "task_from_dict", "task_document", "save_task", "resolve_task", "FIELDS"]

#: the fields of a task file (required ones first)
REQUIRED = ("state_names", "action_names", "dt", "Q", "R", "action_limit", "start_spread")
OPTIONAL = ("name", "horizon", "goal", "angles", "model", "substeps", "gym", "safe_box")
FIELDS = REQUIRED + OPTIONAL


class TaskSystem(System):
    """A task given by its data alone (a task file): names, dt, goal, Q, R, limits, start spread, angles.

    Without ``model`` it has no dynamics of its own (:meth:`derivatives` raises, naming the task):
    the aligners fit its model from its traces. With ``model`` (A, B), ``ds/dt = A (s − goal) + B a``.
    """

    def __init__(self, *, name: str, state_names, action_names, angles=None, model=None, **kwargs) -> None:
        self.name = str(name)
        self.state_names = tuple(str(x) for x in state_names)
        self.action_names = tuple(str(x) for x in action_names)
        m, k = len(self.state_names), len(self.action_names)
        idx, periods = [], []
        for coord, period in (angles or {}).items():
            idx.append(self.state_names.index(coord))
            periods.append(float(period))
        self.angle_indices = tuple(idx)
        super().__init__(**kwargs)
        self.angle_periods = tuple(periods)
        self.model = None
        self.gym = None
        self.safe_box = None
        if model is not None:
            A = np.asarray(model["A"], dtype=np.float64)
            B = np.asarray(model["B"], dtype=np.float64)
            self.model = (A, B)
            if A.shape != (m, m) or B.shape != (m, k):
                raise ValueError(f"{self.name}: model: expected A ({m}, {m}) and B ({m}, {k}), "
                                 f"got {A.shape} and {B.shape}")

    def derivatives(self, s, a):
        if self.model is None:
            raise NotImplementedError(f"{self.name}: a task without a model cannot be simulated; its dynamics come "
                                      f"from its traces (a robot's bag, a gymnasium environment)")
        A, B = self.model
        return (s - self.goal) @ A.T + a @ B.T

    def describe(self) -> dict:
        d = super().describe()
        d["task_file"] = True
        return d

    def __repr__(self) -> str:
        return f"TaskSystem({self.name!r}, {self.state_dim} states, {self.action_dim} actions)"


def _names(doc, key: str, where: str) -> list[str]:
    v = doc[key]
    if isinstance(v, str):
        v = [p.strip() for p in v.replace(",", " ").split()]
    if not isinstance(v, (list, tuple)) or not v or not all(isinstance(x, str) and x for x in v):
        raise ValueError(f"{where}: field {key!r}: expected a non-empty list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ValueError(f"{where}: field {key!r}: names must be distinct, got {v!r}")
    return list(v)


def _angles(v, state_names, where: str) -> dict[str, float]:
    if v is None:
        return {}
    items = v.items() if isinstance(v, Mapping) else ((x, 2 * math.pi) for x in (v if isinstance(v, (list, tuple))
                                                                                 else [v]))
    out = {}
    for coord, period in items:
        if coord not in state_names:
            raise ValueError(f"{where}: field 'angles': {coord!r} is not a state name ({', '.join(state_names)})")
        try:
            p = float(period)
        except (TypeError, ValueError):
            p = float("nan")
        if not (math.isfinite(p) and p > 0):
            raise ValueError(f"{where}: field 'angles': the period of {coord!r} must be a positive number, got {period!r}")
        out[str(coord)] = p
    return out


def task_from_dict(doc, where: str = "task", defaults: Mapping | None = None) -> TaskSystem:
    """A :class:`TaskSystem` from a task file's mapping; ``defaults`` fill fields it leaves out
    (e.g. a gymnasium environment's action limit from its Box). ValueError naming ``where`` and the field."""
    if not isinstance(doc, Mapping):
        raise ValueError(f"{where}: a task file is a mapping of {', '.join(FIELDS)}, got {type(doc).__name__}")
    doc = {**dict(defaults or {}), **dict(doc)}
    unknown = [k for k in doc if k not in FIELDS]
    if unknown:
        raise ValueError(f"{where}: unknown field {unknown[0]!r}; a task file has {', '.join(FIELDS)}")
    missing = [k for k in REQUIRED if doc.get(k) is None]
    if missing:
        raise ValueError(f"{where}: missing field {missing[0]!r} (a task file needs {', '.join(REQUIRED)})")
    states, actions = _names(doc, "state_names", where), _names(doc, "action_names", where)
    name = doc.get("name") or Path(str(where)).stem
    if not isinstance(name, str):
        raise ValueError(f"{where}: field 'name': expected a string, got {name!r}")
    try:
        dt = float(doc["dt"])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: field 'dt': expected a number of seconds, got {doc['dt']!r}") from None
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{where}: field 'dt': must be > 0, got {doc['dt']!r}")
    horizon = doc.get("horizon")
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1):
        raise ValueError(f"{where}: field 'horizon': expected a positive integer, got {horizon!r}")
    model = doc.get("model")
    if model is not None and (not isinstance(model, Mapping) or set(model) != {"A", "B"}):
        raise ValueError(f"{where}: field 'model': expected a mapping with A and B, got {model!r}")
    kwargs = {}
    for key in ("Q", "R", "goal", "start_spread", "action_limit"):
        if doc.get(key) is not None:
            try:
                kwargs[key] = np.asarray(doc[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: field {key!r}: expected numbers, got {doc[key]!r}") from None
    try:
        task = TaskSystem(name=name, state_names=states, action_names=actions, angles=_angles(doc.get("angles"),
                          states, where), model=model, dt=dt, horizon=horizon, substeps=doc.get("substeps"), **kwargs)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        field = next((k for k in ("start_spread", "action_limit", "goal", "Q", "R", "model") if f" {k}" in msg
                      or msg.startswith(f"{k}")), None)
        raise ValueError(f"{where}: field {field!r}: {msg}" if field else f"{where}: {msg}") from None
    task.gym = doc.get("gym")  # the gymnasium environment it describes (maxdt_ros.core.gym_env), if any
    box = doc.get("safe_box")
    if box is None and model is None:  # no model to find the LQR's excursion (core.pg.safe_box) with
        from ..pg import SAFE_FACTOR

        box = SAFE_FACTOR * task.start_spread
    if box is not None:
        try:
            box = np.broadcast_to(np.asarray(box, dtype=np.float64), (task.state_dim,)).copy()
        except (TypeError, ValueError):
            raise ValueError(f"{where}: field 'safe_box': expected {task.state_dim} positive numbers, got {box!r}") from None
        if not (np.all(np.isfinite(box)) and np.all(box > 0)):
            raise ValueError(f"{where}: field 'safe_box': expected {task.state_dim} positive numbers, got {box.tolist()}")
        box.setflags(write=False)
        task._maxdt_safe_box = box  # what core.pg.safe_box caches
        task.safe_box = box if doc.get("safe_box") is not None else None  # (written back only if given)
    return task


def load_task(path, defaults: Mapping | None = None) -> TaskSystem:
    """The task of a task file (YAML); ValueError naming the file and the field."""
    from ..config import load_yaml

    p = Path(path)
    return task_from_dict(load_yaml(p), str(p), defaults)  # (load_yaml's errors name the file)


def _plain(x):
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 2 and np.array_equal(arr, np.diag(np.diag(arr))):
        arr = np.diag(arr)
    return arr.tolist()


def task_document(system: System) -> dict:
    """The task file of any task (one of the four systems too): what :func:`task_from_dict` reads back."""
    periods = list(getattr(system, "angle_periods", ()) or ())
    angles = {system.state_names[i]: (periods[j] if j < len(periods) else 2 * math.pi)
              for j, i in enumerate(system.angle_indices)}
    doc = {"name": system.name, "state_names": list(system.state_names), "action_names": list(system.action_names),
           "dt": float(system.dt), "horizon": int(system.horizon), "goal": _plain(system.goal), "Q": _plain(system.Q),
           "R": _plain(system.R), "action_limit": _plain(system.action_limit),
           "start_spread": _plain(system.start_spread)}
    if angles:
        doc["angles"] = angles if any(p != 2 * math.pi for p in angles.values()) else list(angles)
    if getattr(system, "gym", None) is not None:
        doc["gym"] = system.gym
    if getattr(system, "safe_box", None) is not None:
        doc["safe_box"] = np.asarray(system.safe_box).tolist()
    model = getattr(system, "model", None)
    if model is not None:
        doc["model"] = {"A": np.asarray(model[0]).tolist(), "B": np.asarray(model[1]).tolist()}
    return doc


def save_task(path, system: System) -> Path:
    """Write ``system`` as a task file (YAML)."""
    import yaml

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(yaml.safe_dump(task_document(system), sort_keys=False), encoding="utf-8")
    return p


def resolve_task(spec, **kwargs) -> System:
    """A System from ``spec``: a System as it is, a registered system name (``make_system(spec,
    **kwargs)``) or the path of a task file (``.yaml`` / ``.yml``, or any existing file)."""
    from . import SYSTEMS, make_system

    if isinstance(spec, System):
        return spec
    s = str(spec)
    if s in SYSTEMS:
        return make_system(s, **kwargs)
    if s.endswith((".yaml", ".yml")) or Path(s).is_file():
        return load_task(s)
    raise ValueError(f"unknown system {s!r}: expected one of {', '.join(SYSTEMS)} or a task file (.yaml)")
