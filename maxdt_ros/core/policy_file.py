"""Policy files: a linear-Gaussian policy with the task it acts on, as JSON (what the controller node runs).

A policy file holds θ, σ and the feature map, and the task's system, state and action names,
time step and action limits, so a controller can check it against its robot before it commands
anything. ``maxdt align ... --policy-out`` writes one (the transferred policy), and so does the
alignment node (``policy_out``).

The format (one JSON object; :func:`read_policy_document` checks every field and names the file,
the field and what is expected)::

    format        "maxdt_ros policy 1"                      (required)
    theta         [[θ_11, ..., θ_1k], ..., [θ_n1, ..., θ_nk]]  n_features rows of k finite numbers (required)
    sigma         a number or k numbers >= 0 (exploration noise; 0: deterministic; default 1)
    features      "state_bias" (Φ(s) = [s, 1], the default) or "state" (Φ(s) = s)
    system        a registered system name (the task), or "" / null
    state_names   the task's state names in order, or [] / null (checked against the system's)
    action_names  the task's action names, or [] / null
    action_limit  null (the task's), a number > 0 or k numbers > 0 (never 0 or [])
    dt            the task's time step in seconds (> 0), or null
    metadata      an object (free-form: where the policy came from), or null
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from .policy import FEATURE_MAPS, LinearGaussianPolicy

__all__ = ["FORMAT", "save_policy", "load_policy", "read_policy_document", "policy_document"]

FORMAT = "maxdt_ros policy 1"


def policy_document(policy: LinearGaussianPolicy, *, system: str = "", state_names=(), action_names=(),
                    action_limit=None, dt: float | None = None, metadata: dict | None = None) -> dict:
    return {
        "format": FORMAT,
        "system": system,
        "state_names": list(state_names),
        "action_names": list(action_names),
        "features": policy.features,
        "theta": np.asarray(policy.theta).tolist(),
        "sigma": np.asarray(policy.sigma).tolist(),
        "action_limit": None if action_limit is None else [float(x) for x in np.ravel(action_limit)],
        "dt": None if dt is None else float(dt),
        "metadata": dict(metadata or {}),
    }


def save_policy(path, policy: LinearGaussianPolicy, **task) -> Path:
    """Write ``policy`` and its task (see :func:`policy_document`) to ``path`` (atomically)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(policy_document(policy, **task), indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, p)
    return p


def _fail(p: Path, field: str, value, expected: str):
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    raise ValueError(f"{p}: field {field!r} = {text}: expected {expected}")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(p: Path, field: str, value, expected: str, *, nonempty: bool = True) -> np.ndarray:
    """A flat list of finite numbers (or one number) from ``value``, else ValueError naming ``field``."""
    flat = value if isinstance(value, list) else [value]
    if (nonempty and not flat) or not all(_number(x) and math.isfinite(x) for x in flat):
        _fail(p, field, value, expected)
    return np.asarray(flat, dtype=np.float64)


def read_policy_document(path) -> dict:
    """The validated document of a policy file: each field of the right type, else ValueError
    naming the file, the field and what is expected. ``sigma`` may be 0 (a deterministic policy:
    only the mean is used by a controller); ``action_limit`` is null or values > 0 (never 0 or [])."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the policy file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a policy file (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not a policy file (malformed JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{p}: not a policy file (format {doc.get('format') if isinstance(doc, dict) else None!r}, "
                         f"expected {FORMAT!r})")
    if "theta" not in doc:
        raise ValueError(f"{p}: policy file without 'theta'")
    out = dict(doc)
    for field in ("system",):
        v = doc.get(field)
        if v is not None and not isinstance(v, str):
            _fail(p, field, v, "a string (a registered system name) or null")
        out[field] = v or ""
    for field in ("state_names", "action_names"):
        v = doc.get(field)
        if v is not None and not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            _fail(p, field, v, "a list of strings or null")
        out[field] = list(v or [])
    features = doc.get("features", "state_bias")
    if not isinstance(features, str) or features not in FEATURE_MAPS:
        _fail(p, "features", features, f"one of {', '.join(repr(f) for f in FEATURE_MAPS)}")
    out["features"] = features
    theta = doc["theta"]
    if not (isinstance(theta, list) and theta and all(isinstance(r, list) and r for r in theta)
            and len({len(r) for r in theta}) == 1
            and all(_number(x) and math.isfinite(x) for r in theta for x in r)):
        _fail(p, "theta", theta, "a non-empty list of equally long, non-empty lists of finite numbers "
                                 "(n_features rows, one value per action)")
    out["theta"] = np.asarray(theta, dtype=np.float64)
    k = out["theta"].shape[1]
    sigma = _numbers(p, "sigma", doc.get("sigma", 1.0), f"a number >= 0 or {k} numbers >= 0 (one per action)")
    if sigma.size not in (1, k) or np.any(sigma < 0):
        _fail(p, "sigma", doc.get("sigma"), f"a number >= 0 or {k} numbers >= 0 (one per action)")
    out["sigma"] = np.broadcast_to(sigma, (k,)).copy()
    lim = doc.get("action_limit")
    if lim is not None:
        expected = f"null (the task's), a number > 0 or {k} numbers > 0 (one per action)"
        arr = _numbers(p, "action_limit", lim, expected)
        if arr.size not in (1, k) or np.any(arr <= 0):
            _fail(p, "action_limit", lim, expected)
        out["action_limit"] = np.broadcast_to(arr, (k,)).tolist()
    dt = doc.get("dt")
    if dt is not None and not (_number(dt) and math.isfinite(dt) and dt > 0):
        _fail(p, "dt", dt, "a number > 0 (seconds) or null")
    md = doc.get("metadata")
    if md is not None and not isinstance(md, dict):
        _fail(p, "metadata", md, "an object or null")
    out["metadata"] = dict(md or {})
    return out


def load_policy(path) -> tuple[LinearGaussianPolicy, dict]:
    """``(policy, document)`` of a policy file; ValueError naming the file and the field
    (σ must be > 0 here: a sampling policy; see :func:`read_policy_document` for the mean only)."""
    p = Path(path)
    doc = read_policy_document(p)
    try:
        policy = LinearGaussianPolicy(doc["theta"], doc["sigma"], doc["features"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{p}: {exc}") from None
    return policy, doc
