"""Run folders: ``<base>/<UTC time>-<name>/``, for the suite and the graph runs alike."""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["run_dir"]


def run_dir(base: str | Path, name: str) -> Path:
    """A new folder ``base/<UTC time>-<name>/`` (suffixed if it already exists)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    root = Path(base)
    path = root / f"{stamp}-{name}"
    i = 1
    while path.exists():
        path = root / f"{stamp}-{name}-{i}"
        i += 1
    path.mkdir(parents=True)
    return path
