"""Learning-curve plots with 95% confidence bands (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.metrics import t_interval

__all__ = ["plot_curves", "label_axes", "save_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def label_axes(ax, xlabel: str, ylabel: str, title: str = "") -> None:
    """The house style of every panel: labels, optional title, a light grid, a small legend."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def save_figure(fig, path, **tight) -> Path:
    """Lay out, write and close ``fig`` (closing matters: suites draw many figures)."""
    fig.tight_layout(**tight)
    fig.savefig(path)
    _pyplot().close(fig)
    return Path(path)


def plot_curves(path, curves: dict, *, title: str = "", reference: tuple[str, float] | None = None,
                xlabel: str = "iteration", ylabel: str = "average reward", symlog: bool = False, ax=None) -> Path:
    """Plot each ``label -> (seeds, iterations)`` array as its mean with a 95% CI band."""
    plt = _pyplot()
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for label, arr in curves.items():
        arr = np.atleast_2d(np.asarray(arr, dtype=np.float64))
        mean, ci = t_interval(arr)
        x = np.arange(mean.size)
        (line,) = ax.plot(x, mean, label=f"{label} (n={arr.shape[0]})" if arr.shape[0] > 1 else label)
        if arr.shape[0] > 1:
            ax.fill_between(x, mean - ci, mean + ci, color=line.get_color(), alpha=0.2, linewidth=0)
    if reference is not None:
        ax.axhline(reference[1], color="k", linestyle="--", linewidth=1, label=reference[0])
    if symlog:
        ax.set_yscale("symlog", linthresh=max(abs(reference[1]) if reference else 1e-3, 1e-6))
        lo, hi = ax.get_ylim()
        if hi > 0 >= max(np.nanmax(np.asarray(a, dtype=float)) for a in curves.values()):
            ax.set_ylim(lo, 0.0)
    label_axes(ax, xlabel, ylabel, title)
    if own:
        save_figure(fig, path)
    return None if path is None else Path(path)


LABELS = {"transfer": "MAXDT-PG (transfer)", "goal_tracking": "control: Alg. 1 with χ_S = 0",
          "baseline_random": "PG from random θ", "baseline_zero": "PG from θ = 0"}


def plot_suite(out, scenarios, runs: dict) -> list[Path]:
    """``same_domain.png`` (paper Fig. 3) and ``cross_domain.png`` (Fig. 4a-c): one panel per scenario.

    ``scenarios``: objects with ``name`` and ``kind``; ``runs[name]``: per-seed dicts holding the
    curves named in :data:`LABELS` and ``j_star``.
    """
    plt = _pyplot()
    written = []
    for kind, fname in (("same_domain", "same_domain.png"), ("cross_domain", "cross_domain.png")):
        group = [sc for sc in scenarios if sc.kind == kind and runs.get(sc.name)]
        if not group:
            continue
        fig, axes = plt.subplots(1, len(group), figsize=(4.0 * len(group), 3.9), dpi=100, squeeze=False)
        for ax, sc in zip(axes[0], group):
            rs = runs[sc.name]
            curves = {LABELS[m]: np.array([r[m] for r in rs]) for m in LABELS if m in rs[0]}
            j_star = float(np.mean([r["j_star"] for r in rs]))
            plot_curves(None, curves, title=f"{sc.name} ({len(rs)} seeds)", reference=("LQR optimum", j_star),
                        symlog=True, ax=ax, ylabel="average reward (symlog)")
            ax.get_legend().remove()
        handles, labels = axes[0][0].get_legend_handles_labels()
        labels = [lab.split(" (n=")[0] for lab in labels]
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
        fig.suptitle("mean over seeds with 95% confidence bands", fontsize=9)
        written.append(save_figure(fig, Path(out) / fname, rect=(0, 0.07, 1, 0.97)))
    return written


def replot(out) -> list[Path]:
    """Redraw a suite's learning-curve figures from its ``curves.csv`` and ``results.json``."""
    import csv
    import json
    from types import SimpleNamespace

    out = Path(out)
    res = json.loads((out / "results.json").read_text())
    runs: dict = {}
    with open(out / "curves.csv", newline="") as f:
        for row in csv.DictReader(f):
            seeds = runs.setdefault(row["scenario"], {})
            r = seeds.setdefault(int(row["seed"]), {})
            r.setdefault(row["method"], []).append(float(row["return"]))
    scenarios, by_name = [], {}
    for name, s in res["scenarios"].items():
        scenarios.append(SimpleNamespace(name=name, kind=s["kind"]))
        by_name[name] = [{**r, "j_star": s["j_star"]} for _, r in sorted(runs.get(name, {}).items())]
    return plot_suite(out, scenarios, by_name)
