"""Policy files: a linear-Gaussian policy with the task it acts on, as JSON (what the controller node runs).

A policy file holds θ, σ and the feature map, and the task's system, state and action names,
time step and action limits, so a controller can check it against its robot before it commands
anything. ``maxdt align ... --policy-out`` writes one (the transferred policy), and so does the
alignment node (``policy_out``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .policy import LinearGaussianPolicy

__all__ = ["FORMAT", "save_policy", "load_policy", "policy_document"]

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


def load_policy(path) -> tuple[LinearGaussianPolicy, dict]:
    """``(policy, document)`` of a policy file; ValueError naming the file and the field."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the policy file: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not a policy file (malformed JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{p}: not a policy file (format {doc.get('format') if isinstance(doc, dict) else None!r}, "
                         f"expected {FORMAT!r})")
    try:
        policy = LinearGaussianPolicy(np.asarray(doc["theta"], dtype=np.float64),
                                      np.asarray(doc["sigma"], dtype=np.float64), str(doc.get("features", "state_bias")))
    except KeyError as exc:
        raise ValueError(f"{p}: policy file without {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{p}: {exc}") from None
    return policy, doc
