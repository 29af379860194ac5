"""Node parameters: declared up front with descriptions, read once, validated with a clear error.

Each node lists its parameters as :class:`Param` specs. :func:`declare_and_read` declares them
(read-only unless the spec says otherwise: the description then ends with "read-only: restart the
node to change it", which ``ros2 param describe`` shows), reads them once and validates them; a
wrong value raises :class:`ParameterError` naming the parameter, the value and what was expected.
:func:`help_text` renders the same specs for ``--help``.

Two checks make the nodes behave as ROS users expect (:func:`check_parameters` runs both; a node
calls it as soon as it has declared its parameters, before it logs or publishes anything, and
:func:`maxdt_ros.ros.nodes.run_node` runs it on a built node that did not):

* :func:`refuse_undeclared`: a parameter given on the command line or in a params file that the
  node never declared is an error naming the closest declared name (``-p sytem:=quadrotor`` would
  otherwise start a cart-pole in silence: rclpy ignores overrides of undeclared names).
* :func:`refuse_sim_time`: ``use_sim_time`` is refused at start-up and at run time with the
  reason: the simulators are stepped by commands or by their own wall-clock timer, nothing
  publishes ``/clock``, so a node following simulated time would stop (a free-run simulator's
  timer would never fire again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ["ParameterError", "Param", "declare_and_read", "help_text", "positive", "nonnegative", "one_of",
           "rate", "period", "period_or_zero", "timer_period", "MIN_TIMER_PERIOD_S", "MAX_TIMER_PERIOD_S",
           "READ_ONLY_NOTE", "closest_name", "refuse_undeclared", "refuse_sim_time", "check_parameters",
           "parameters_checked", "expand_path", "plain_text"]

#: appended to every read-only parameter's description (``ros2 param describe`` shows it)
READ_ONLY_NOTE = "read-only: set at start-up (-p or --params-file); restart the node to change it"

#: what rcl gives back for a YAML null (``ros2 param dump`` of an unset parameter): a string
_NULLS = ("null", "~", "None")

#: parameters rclpy declares on every node itself
_BUILTIN = ("use_sim_time", "start_type_description_service")
_BUILTIN_PREFIXES = ("qos_overrides.",)


class ParameterError(ValueError):
    """A node parameter is missing, of the wrong type or out of range."""


# kind -> (python check, human name)
_KINDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "str": (lambda v: isinstance(v, str), "a string"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "int": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "float": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    "float_list": (lambda v: isinstance(v, (list, tuple)) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v), "a list of numbers"),
    "str_list": (lambda v: isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v), "a list of strings"),
}


@dataclass(frozen=True)
class Param:
    """One parameter: name, default (None: not set unless given), kind, description, check.

    ``check(value)`` returns an error text (e.g. ``"must be > 0"``) or None.
    """

    name: str
    default: Any
    kind: str
    description: str
    check: Callable[[Any], str | None] | None = None

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"unknown parameter kind {self.kind!r}")


def positive(v) -> str | None:
    return None if math.isfinite(v) and v > 0 else "must be a finite number > 0"


def nonnegative(v) -> str | None:
    return None if math.isfinite(v) and v >= 0 else "must be a finite number >= 0"


#: the shortest timer period a node accepts (s): a Python timer cannot keep up with more than about
#: 10 kHz, and a period that rounds to 0 ns would fire without a pause
MIN_TIMER_PERIOD_S = 1e-4
#: the longest (s, about 11.6 days): rclpy keeps a timer's period in int64 nanoseconds (at most 292
#: years, or ``create_timer`` raises a TypeError), and a longer period is a typo, not a wish
MAX_TIMER_PERIOD_S = 1e6


def rate(v) -> str | None:
    """A timer's rate (Hz): its period 1/v within [MIN_TIMER_PERIOD_S, MAX_TIMER_PERIOD_S]."""
    if not (math.isfinite(v) and v > 0):
        return "must be a finite number > 0"
    if not 1.0 / MAX_TIMER_PERIOD_S <= v <= 1.0 / MIN_TIMER_PERIOD_S:
        return f"must be between {1.0 / MAX_TIMER_PERIOD_S:g} and {1.0 / MIN_TIMER_PERIOD_S:g} Hz (a timer's rate)"
    return None


def period(v) -> str | None:
    """A timer's period (s) within [MIN_TIMER_PERIOD_S, MAX_TIMER_PERIOD_S]."""
    if not (math.isfinite(v) and v > 0):
        return "must be a finite number > 0"
    if not MIN_TIMER_PERIOD_S <= v <= MAX_TIMER_PERIOD_S:
        return f"must be between {MIN_TIMER_PERIOD_S:g} and {MAX_TIMER_PERIOD_S:g} s (a timer's period)"
    return None


def period_or_zero(v) -> str | None:
    """0 (no timer) or a timer's period (:func:`period`)."""
    if math.isfinite(v) and v == 0:
        return None
    problem = period(v)
    return None if problem is None else problem.replace("must be", "must be 0 or", 1)


def timer_period(name: str, value, period_s: float, what: str = "") -> float:
    """``period_s``, the timer period that parameter ``name`` = ``value`` gives (with ``what``: how),
    or a :class:`ParameterError` naming both when it is outside [MIN_TIMER_PERIOD_S,
    MAX_TIMER_PERIOD_S] (for a period that depends on more than one value, e.g. dt / realtime_factor)."""
    if not (math.isfinite(period_s) and MIN_TIMER_PERIOD_S <= period_s <= MAX_TIMER_PERIOD_S):
        raise ParameterError(f"parameter '{name}' = {value!r}: gives a timer period of {period_s:g} s"
                             f"{' (' + what + ')' if what else ''}; it must be between {MIN_TIMER_PERIOD_S:g} "
                             f"and {MAX_TIMER_PERIOD_S:g} s")
    return period_s


def one_of(*choices: str) -> Callable[[Any], str | None]:
    def check(v) -> str | None:
        return None if v in choices else f"must be one of {', '.join(choices)}"
    return check


def _coerce(spec: Param, value):
    """ROS gives arrays as array.array / lists and may give ints for floats; normalise."""
    if value is None:
        return None
    if spec.default is None and value in _NULLS:
        # ``ros2 param dump`` writes an unset parameter as ``null``, and rcl's YAML reader gives it
        # back as the string "null": read it as "unset" again, so a dump loads back
        return None
    if spec.kind in ("float_list", "str_list", "int_list") and not isinstance(value, (list, tuple, str)):
        try:
            value = list(value)
        except TypeError:
            pass
    if isinstance(value, tuple):
        value = list(value)
    ok, expected = _KINDS[spec.kind]
    if not ok(value):
        raise ParameterError(f"parameter '{spec.name}': expected {expected}, got {value!r}")
    if spec.kind == "float":
        value = float(value)
    elif spec.kind == "float_list":
        value = [float(x) for x in value]
    return value


def declare_and_read(node, specs: Sequence[Param]) -> dict[str, Any]:
    """Declare every spec on ``node`` (read-only, dynamically typed so ``1`` is accepted for ``1.0``),
    read the values once and validate them. Returns ``{name: value}``."""
    from rcl_interfaces.msg import ParameterDescriptor

    out: dict[str, Any] = {}
    for spec in specs:
        expected = _KINDS[spec.kind][1]
        desc = ParameterDescriptor(
            description=spec.description,
            additional_constraints=f"{expected}" + (f"; default {spec.default!r}" if spec.default is not None else ""),
            read_only=True,
            dynamic_typing=True,
        )
        desc.description = f"{spec.description} ({READ_ONLY_NOTE})"
        # an unset parameter dumped as null comes back as the string "null": declare it unset again
        given = (getattr(node, "_parameter_overrides", None) or {}).get(spec.name)
        null = spec.default is None and given is not None and given.value in _NULLS
        param = node.declare_parameter(spec.name, spec.default, desc, ignore_override=null)
        try:
            value = _coerce(spec, param.value)
            if value is not None and spec.check is not None:
                problem = spec.check(value)
                if problem:
                    raise ParameterError(f"parameter '{spec.name}' = {value!r}: {problem}")
        except ParameterError:
            _refuse_misspelling_of(node, spec.name)  # `-p scenaro:=x`: say that, not "scenario is unset"
            raise
        out[spec.name] = value
    return out


def _refuse_misspelling_of(node, name: str) -> None:
    """Raise the unknown-name error of an override that looks like a misspelling of ``name``."""
    overrides = getattr(node, "_parameter_overrides", None) or {}
    declared = set(node._parameters)
    if any(k not in declared and closest_name(k, [name]) == name for k in overrides):
        refuse_undeclared(node)


def plain_text(text: str) -> str:
    """A docstring's reST as ``--help`` text: ``x`` and **x** become x, :func:`~a.b.c` becomes
    c (:func:`a.b.c`: a.b.c), a line's closing ``::`` a colon."""
    import re

    def role(m) -> str:
        target = m.group(1).strip()
        return target.rsplit(".", 1)[-1] if target.startswith("~") else target

    text = re.sub(r":[a-z]+:`([^`]*)`", role, text)
    text = re.sub(r"``([^`]*)``", r"\1", text)
    text = re.sub(r"\*\*([^*]+)\*\*", r"\1", text)
    return re.sub(r"::$", ":", text, flags=re.M)


def help_text(prog: str, summary: str, specs: Sequence[Param], extra: str = "") -> str:
    """The ``--help`` text: usage, summary, every parameter, then ``extra`` (reST is made plain)."""
    extra = plain_text(extra)
    lines = [f"usage: {prog} [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r __ns:=/NS] ...]", "", summary, "",
             "parameters:"]
    for s in specs:
        default = "" if s.default is None else f" (default {s.default!r})"
        lines.append(f"  {s.name} [{s.kind}]{default}")
        lines.append(f"      {s.description}")
    if extra:
        lines += ["", extra]
    return "\n".join(lines)


def closest_name(name: str, known) -> str | None:
    """The declared name nearest to ``name`` (difflib's ratio, at least 0.6), or None."""
    import difflib

    hit = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return hit[0] if hit else None


def refuse_undeclared(node) -> None:
    """Raise :class:`ParameterError` if a parameter override given to ``node`` (``-p``, a params
    file) names no parameter the node declared, naming the closest declared one.

    rclpy keeps such overrides in ``node._parameter_overrides`` and never looks at them again, so
    without this check a misspelt name is silently ignored."""
    overrides = getattr(node, "_parameter_overrides", None) or {}
    declared = set(node._parameters)
    unknown = sorted(k for k in overrides if k not in declared and k not in _BUILTIN
                     and not k.startswith(_BUILTIN_PREFIXES))
    if not unknown:
        return
    name = unknown[0]
    near = closest_name(name, declared)
    hint = f"; did you mean '{near}'?" if near else ""
    rest = f" (also unknown: {', '.join(unknown[1:])})" if len(unknown) > 1 else ""
    raise ParameterError(f"parameter '{name}': {node.get_name()} has no such parameter{hint}{rest} "
                         f"(`--help` lists them)")


SIM_TIME_REASON = ("use_sim_time is not supported: the simulators are stepped by commands (lock-step) or by "
                   "their own wall-clock timer (free-run) and nothing publishes /clock, so a node on simulated "
                   "time would stop")


def refuse_sim_time(node) -> None:
    """Refuse ``use_sim_time: true`` at start-up (ParameterError) and at run time (a set-parameters
    callback that answers ``successful: false`` with :data:`SIM_TIME_REASON`)."""
    from rcl_interfaces.msg import SetParametersResult

    if node.get_parameter("use_sim_time").value:
        raise ParameterError(f"parameter 'use_sim_time' = true: {SIM_TIME_REASON}")

    def on_set(params):
        for prm in params:
            if prm.name == "use_sim_time" and prm.value:
                return SetParametersResult(successful=False, reason=SIM_TIME_REASON)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


def check_parameters(node) -> None:
    """:func:`refuse_undeclared` and :func:`refuse_sim_time`, once per node: call it right after
    the last ``declare_parameter``, so a node refusing a parameter has not yet said it started."""
    if parameters_checked(node):
        return
    try:
        refuse_undeclared(node)
        refuse_sim_time(node)
    except ParameterError:
        # the refusal leaves the node half-built (its constructor raises): destroy its handles now,
        # while the context lives, not in a collection after rclpy.shutdown (one exit -11 seen)
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 - best effort: the refusal is what matters
            pass
        raise
    node._maxdt_parameters_checked = True


def parameters_checked(node) -> bool:
    return bool(getattr(node, "_maxdt_parameters_checked", False))


def expand_path(template: str, *, node: str = "", role: str = "") -> str:
    """A file name with ``{time}`` (UTC, ``YYYYmmdd-HHMMSS``), ``{pid}``, ``{node}`` (the node's
    name with ``/`` as ``_``) and ``{role}`` replaced, so that one params file gives every run (and
    every user) its own file; ``~`` is expanded. Other braces are left as they are."""
    import os
    import time as _time

    if not template:
        return template
    fields = {"time": _time.strftime("%Y%m%d-%H%M%S", _time.gmtime()), "pid": str(os.getpid()),
              "node": node.strip("/").replace("/", "_"), "role": role}
    out = template
    for key, value in fields.items():
        out = out.replace("{" + key + "}", value)
    return os.path.expanduser(out)
