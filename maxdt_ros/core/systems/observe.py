"""The same robot read through another sensor convention: a fixed change of observed coordinates.

A task built with ``observe=spec`` (``make_system(name, observe=...)``, a scenario task's
``observe:`` key, the simulator node's ``observe`` parameter) reports its state and takes its
actions in other coordinates than the model's:

    y = P s + o        (observed state; s is the model's; o: per-coordinate offsets, default 0)
    a_phys = P_a a     (the model's action from the observed one)
    y' = P step(P⁻¹ (y − o), P_a a) + o

with P and P_a⁻¹ signed, scaled permutations (each row one non-zero entry): another order, other
units (a scale), other signs. Everything the task exposes is then in the observed coordinates:
``state_names``, ``action_names``, ``angle_indices`` (and ``angle_periods``: 2π times the scale),
``goal`` (P goal + o), ``Q``, ``R``, ``start_spread``, ``action_limit``, ``step``, ``reward``,
``sample_start``; the LQR (:mod:`maxdt_ros.core.lqr` linearises ``step`` numerically) is the model's
LQR transformed, and J* is unchanged. ``derivatives`` and the systems' own helpers (``energy``,
``rotor_speeds``) stay in the model's coordinates.

What the user gives stays physical: the physical parameters, ``goal``, ``Q``, ``R``,
``start_spread`` and ``action_limit`` are given in the model's coordinates and units (SI, the
model's order and signs) and are transformed here: ``goal_obs = P goal``, ``Q_obs = P⁻ᵀ Q P⁻¹``,
``R_obs = P_aᵀ R P_a``, ``start_spread_obs = |P| start_spread``, ``action_limit_obs = |P_a⁻¹|
action_limit`` (boxes map to boxes: the start distribution and the saturation are the model's).

The spec, a mapping (YAML, or JSON for the node parameter)::

    yaw_turn: 90        # quadrotor only: the body frame (x forward, y left, z up) turned by this many
                        # degrees about +z (a multiple of 90). Attitude and rates are components in
                        # the turned frame: a 90° turn gives roll' = pitch, pitch' = -roll, yaw' = yaw
                        # (and the same for the rates). The rotor numbering turns with the frame
                        # (rotor 1 is the one at the turned +x): 90° gives force1' = force4,
                        # force2' = force1, force3' = force2, force4' = force3.
    turn_rotors: true   # false: the rotors keep the model's numbering (only the attitude turns)
    state:              # one entry per observed coordinate, in the observed order:
      - [theta, -deg]   #   [name or index, scale]: observed = scale × that coordinate (of the turned
      - [x, 100]        #   frame, if yaw_turn); a bare name or index is scale 1. scale: a non-zero
      - theta_dot       #   number (negative flips the sign) or "deg" / "-deg" (180/π, for radians
      - x_dot           #   reported in degrees). Every coordinate exactly once.
                        # [name, scale, offset]: observed = scale × coordinate + offset (observed
                        #   units; a number or "pi", "-pi", "pi/2", "2*pi"): a hinge that reads 0
                        #   hanging and π upright, counted the other way, is [theta, -1, pi]
    action: [[force, -1]]   # the same for the actions: observed action = scale × that actuator's
    names: [...]        # optional: observed state names (default: the named coordinates' names)

Missing ``state`` / ``action`` keep the (turned) order with scale 1. Errors (unknown key or name,
a coordinate missing or repeated, zero or non-finite scale, wrong length, a yaw turn on a system
without body axes) raise :class:`ObservationError` naming the value.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Observation", "ObservationError", "parse_observation", "observe_from_text", "parse_number", "DEG"]

DEG = 180.0 / math.pi
_KEYS = ("yaw_turn", "turn_rotors", "state", "action", "names")
#: systems with body axes to turn: (angle coordinates about x, y, z; their rates; rotor angles)
_BODY = {
    "quadrotor": {"angles": (0, 1, 2), "rates": (3, 4, 5),
                  # rotor i's position angle about +z in the body frame: 1 at +x, 2 at -y, 3 at -x, 4 at +y
                  "rotor_angles": (0, 270, 180, 90)},
}


class ObservationError(ValueError):
    """A bad ``observe`` spec (the message names the value)."""


def _err(system, msg: str) -> ObservationError:
    return ObservationError(f"{system.name}: observe: {msg}")


def parse_number(value, where: str = "value") -> float:
    """A finite number from a number or a text: ``1.5``, ``pi``, ``-pi``, ``pi/2``, ``2*pi``, ``-0.5pi``.

    ValueError naming ``where`` and the value otherwise (offsets of hinges are multiples of π)."""
    if isinstance(value, bool):
        raise ValueError(f"{where}: expected a number (or pi, -pi, pi/2, 2*pi), got {value!r}")
    if isinstance(value, (int, float, np.integer, np.floating)):
        v = float(value)
    else:
        text = str(value).strip().lower().replace(" ", "").replace("π", "pi")
        m = re.fullmatch(r"([+-]?(?:\d+\.?\d*|\.\d+)?)\*?pi(?:/([+-]?(?:\d+\.?\d*|\.\d+)))?", text)
        try:
            if m:
                head = m.group(1)
                c = -1.0 if head == "-" else 1.0 if head in ("", "+") else float(head)
                v = c * math.pi / (float(m.group(2)) if m.group(2) else 1.0)
            else:
                v = float(text)
        except (ValueError, ZeroDivisionError):
            raise ValueError(f"{where}: expected a number (or pi, -pi, pi/2, 2*pi), got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class _SignedPermutation:
    """``out[:, i] = scale[i] * x[:, index[i]] + offset[i]`` (offset None: 0)."""

    index: np.ndarray
    scale: np.ndarray
    offset: np.ndarray | None = None

    def apply(self, x: np.ndarray) -> np.ndarray:
        y = x[..., self.index] * self.scale
        return y if self.offset is None else y + self.offset

    def invert(self, y: np.ndarray) -> np.ndarray:
        out = np.empty_like(y)
        out[..., self.index] = (y if self.offset is None else y - self.offset) / self.scale
        return out

    def then(self, other: "_SignedPermutation") -> "_SignedPermutation":
        """``other`` applied after ``self``."""
        off = None
        if self.offset is not None or other.offset is not None:
            off = (np.zeros(len(other.index)) if self.offset is None else self.offset[other.index] * other.scale) + \
                (0.0 if other.offset is None else other.offset)
        return _SignedPermutation(self.index[other.index], self.scale[other.index] * other.scale, off)

    def matrix(self) -> np.ndarray:
        m = np.zeros((len(self.index), len(self.index)))
        m[np.arange(len(self.index)), self.index] = self.scale
        return m

    @staticmethod
    def identity(n: int) -> "_SignedPermutation":
        return _SignedPermutation(np.arange(n), np.ones(n))


@dataclass(frozen=True)
class Observation:
    """A parsed, validated ``observe`` spec for one system (see the module docstring).

    ``state``: y = state.apply(s); ``action``: a_obs = action.apply(a_phys)."""

    state: _SignedPermutation
    action: _SignedPermutation
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    spec: Any

    # -- conversions (batches (n, m) / (n, k), or single vectors) ------------------------------
    def state_from_physical(self, s) -> np.ndarray:
        return self.state.apply(np.asarray(s, dtype=np.float64))

    def state_to_physical(self, y) -> np.ndarray:
        return self.state.invert(np.asarray(y, dtype=np.float64))

    def action_from_physical(self, a) -> np.ndarray:
        return self.action.apply(np.asarray(a, dtype=np.float64))

    def action_to_physical(self, a) -> np.ndarray:
        return self.action.invert(np.asarray(a, dtype=np.float64))

    @property
    def P(self) -> np.ndarray:
        """y = P s + o (the linear part)."""
        return self.state.matrix()

    @property
    def offset(self) -> np.ndarray:
        """o in y = P s + o (zeros without offsets)."""
        return np.zeros(len(self.state.index)) if self.state.offset is None else self.state.offset.copy()

    @property
    def P_a(self) -> np.ndarray:
        """a_phys = P_a a_obs."""
        return np.linalg.inv(self.action.matrix())

    def describe(self, system_cls) -> dict:
        """The composed convention, JSON-ready: observed coordinate i = scale × the model's coordinate."""
        sn, an = system_cls.state_names, system_cls.action_names
        off = self.offset
        return {
            "state": [[sn[int(i)], float(c)] + ([float(o)] if o else []) for i, c, o in
                      zip(self.state.index, self.state.scale, off)],
            "action": [[an[int(i)], float(c)] for i, c in zip(self.action.index, self.action.scale)],
            "state_names": list(self.state_names),
            "action_names": list(self.action_names),
        }

    def transform_task(self, system) -> None:
        """Express ``system``'s goal, weights, start box, limits, names and angles in the observed
        coordinates (instance attributes; the class attributes keep the model's)."""
        Pinv = np.linalg.inv(self.P)
        Pa = self.P_a
        system.goal = self.state_from_physical(system.goal) + 0.0  # no -0.0
        system.Q = _symmetric(Pinv.T @ system.Q @ Pinv)
        system.R = _symmetric(Pa.T @ system.R @ Pa)
        system.start_spread = np.abs(self.state.scale) * system.start_spread[self.state.index]
        system.action_limit = np.abs(self.action.scale) * system.action_limit[self.action.index]
        angles = set(type(system).angle_indices)
        obs_angles = [i for i, j in enumerate(self.state.index) if int(j) in angles]
        system.angle_indices = tuple(obs_angles)
        system.angle_periods = tuple(2.0 * math.pi * abs(float(self.state.scale[i])) for i in obs_angles)
        system.state_names = self.state_names
        system.action_names = self.action_names


def _symmetric(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def _scale(system, value, where: str) -> float:
    if isinstance(value, str):
        v = value.strip().lower()
        if v in ("deg", "+deg"):
            return DEG
        if v == "-deg":
            return -DEG
        raise _err(system, f"{where}: scale {value!r} is not a number, 'deg' or '-deg'")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _err(system, f"{where}: scale {value!r} is not a number, 'deg' or '-deg'")
    c = float(value)
    if not math.isfinite(c) or c == 0.0:
        raise _err(system, f"{where}: scale must be finite and non-zero, got {value!r}")
    return c


def _coordinate(system, value, names: tuple[str, ...], what: str, where: str) -> int:
    if isinstance(value, str):
        if value not in names:
            raise _err(system, f"{where}: unknown {what} {value!r}; {what}s: {list(names)}")
        return names.index(value)
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        if not 0 <= int(value) < len(names):
            raise _err(system, f"{where}: {what} index {value!r} out of range 0..{len(names) - 1}")
        return int(value)
    raise _err(system, f"{where}: expected a {what} name or index, got {value!r}")


def _entries(system, entries, names: tuple[str, ...], what: str, key: str) -> _SignedPermutation:
    """A ``state:`` / ``action:`` list as a signed permutation (states: with offsets); each coordinate once."""
    n = len(names)
    if not isinstance(entries, (list, tuple)):
        raise _err(system, f"{key}: expected a list of {n} entries ([name, scale] or name), got {entries!r}")
    if len(entries) != n:
        raise _err(system, f"{key}: expected {n} entries (one per {what}: {list(names)}), got {len(entries)}: "
                           f"{list(entries)!r}")
    index, scale, offset = [], [], []
    for i, entry in enumerate(entries):
        where = f"{key}[{i}]"
        o = 0.0
        if isinstance(entry, (list, tuple)):
            if key == "state" and len(entry) == 3:
                c, s, o = entry
                try:
                    o = parse_number(o, f"{where}: offset")
                except ValueError as exc:
                    raise _err(system, str(exc)) from None
            elif len(entry) != 2:
                raise _err(system, f"{where}: expected [name, scale]" + (" or [name, scale, offset]" if key == "state"
                                                                         else "") + f", got {list(entry)!r}")
            else:
                c, s = entry
        else:
            c, s = entry, 1.0
        index.append(_coordinate(system, c, names, what, where))
        scale.append(_scale(system, s, where))
        offset.append(o)
    seen: dict[int, int] = {}
    for i, j in enumerate(index):
        if j in seen:
            raise _err(system, f"{key}: not a permutation: {what} {names[j]!r} appears at entries {seen[j]} and {i}"
                               f" (every {what} exactly once)")
        seen[j] = i
    off = np.array(offset, dtype=np.float64) if any(offset) else None
    return _SignedPermutation(np.array(index, dtype=np.intp), np.array(scale, dtype=np.float64), off)


def _yaw_turn(system, degrees, turn_rotors: bool) -> tuple[_SignedPermutation, _SignedPermutation]:
    body = _BODY.get(system.name)
    if body is None:
        raise _err(system, f"yaw_turn: {system.name} has no body axes to turn (only {', '.join(_BODY)})")
    if isinstance(degrees, bool) or not isinstance(degrees, (int, float)) or not math.isfinite(degrees) \
            or float(degrees) % 90.0 != 0.0:
        raise _err(system, f"yaw_turn: expected a multiple of 90 degrees, got {degrees!r}")
    psi = int(round(float(degrees))) % 360
    c, s = round(math.cos(math.radians(psi))), round(math.sin(math.radians(psi)))
    # components in the turned frame: v' = Rz(psi)^T v; for the x, y components (z unchanged)
    rt = np.array([[c, s], [-s, c]], dtype=np.float64)
    m, k = len(type(system).state_names), len(type(system).action_names)
    index, scale = np.arange(m), np.ones(m)
    for axes in (body["angles"], body["rates"]):
        for row in range(2):
            col = int(np.flatnonzero(rt[row])[0])
            index[axes[row]] = axes[col]
            scale[axes[row]] = rt[row, col]
    state = _SignedPermutation(index, scale)
    if not turn_rotors:
        return state, _SignedPermutation.identity(k)
    ang = list(body["rotor_angles"])
    # turned rotor i sits at turned angle ang[i], i.e. at body angle ang[i] + psi
    rotors = np.array([ang.index((ang[i] + psi) % 360) for i in range(k)], dtype=np.intp)
    return state, _SignedPermutation(rotors, np.ones(k))


def parse_observation(spec, system) -> Observation:
    """Validate ``spec`` for ``system`` (a System built in the model's coordinates)."""
    cls = type(system)
    if not isinstance(spec, dict):
        raise _err(system, f"expected a mapping with keys {', '.join(_KEYS)}, got {spec!r}")
    unknown = [k for k in spec if k not in _KEYS]
    if unknown:
        raise _err(system, f"unknown key {unknown[0]!r}; expected one of {', '.join(_KEYS)}")
    m, k = len(cls.state_names), len(cls.action_names)
    state, action = _SignedPermutation.identity(m), _SignedPermutation.identity(k)
    turn_rotors = spec.get("turn_rotors", True)
    if not isinstance(turn_rotors, bool):
        raise _err(system, f"turn_rotors: expected true or false, got {turn_rotors!r}")
    if "turn_rotors" in spec and "yaw_turn" not in spec:
        raise _err(system, "turn_rotors without yaw_turn")
    if spec.get("yaw_turn") is not None:
        state, action = _yaw_turn(system, spec["yaw_turn"], turn_rotors)
    names = tuple(cls.state_names)
    if spec.get("state") is not None:
        sel = _entries(system, spec["state"], tuple(cls.state_names), "state", "state")
        state = state.then(sel)
        names = tuple(cls.state_names[int(i)] for i in sel.index)
    anames = tuple(cls.action_names)
    if spec.get("action") is not None:
        sel = _entries(system, spec["action"], tuple(cls.action_names), "action", "action")
        action = action.then(sel)
        anames = tuple(cls.action_names[int(i)] for i in sel.index)
    if spec.get("names") is not None:
        given = spec["names"]
        if not isinstance(given, (list, tuple)) or len(given) != m or not all(isinstance(x, str) and x for x in given):
            raise _err(system, f"names: expected {m} non-empty strings, got {given!r}")
        if len(set(given)) != m:
            raise _err(system, f"names: must be distinct, got {list(given)!r}")
        names = tuple(given)
    return Observation(state, action, names, anames, spec)


def observe_from_text(text: str):
    """The spec from a YAML or JSON string (the simulator node's ``observe`` parameter); "" is None."""
    if text is None or not str(text).strip():
        return None
    import yaml

    try:
        spec = yaml.safe_load(str(text))
    except yaml.YAMLError as exc:
        raise ObservationError(f"observe: not YAML/JSON: {text!r} ({str(exc).splitlines()[0]})") from None
    if not isinstance(spec, dict):
        raise ObservationError(f"observe: expected a mapping (e.g. '{{yaw_turn: 90}}'), got {text!r}")
    return spec
