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
                xlabel: str = "iteration", ylabel: str = "average reward", symlog: bool = False, ax=None,
                x: dict | None = None, threshold: tuple[str, float] | None = None,
                mark_start: bool = False) -> Path:
    """Plot each ``label -> (seeds, iterations)`` array as its mean with a 95% CI band, against
    ``x[label]`` (e.g. target episodes) where given, else the iteration; ``threshold`` draws a
    dotted level (e.g. 2·J*), ``mark_start`` a marker at each curve's first point."""
    plt = _pyplot()
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for label, arr in curves.items():
        arr = np.atleast_2d(np.asarray(arr, dtype=np.float64))
        mean, ci = t_interval(arr)
        xs = np.asarray(x[label], dtype=np.float64) if x and label in x else np.arange(mean.size)
        (line,) = ax.plot(xs, mean, label=f"{label} (n={arr.shape[0]})" if arr.shape[0] > 1 else label)
        if mark_start and mean.size:
            ax.plot(xs[:1], mean[:1], "o", color=line.get_color(), markersize=5)
        if arr.shape[0] > 1:
            ax.fill_between(xs, mean - ci, mean + ci, color=line.get_color(), alpha=0.2, linewidth=0)
    if threshold is not None:
        ax.axhline(threshold[1], color="0.4", linestyle=":", linewidth=1, label=threshold[0])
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


LABELS = {"random": "PG from random θ", "zero": "PG from θ = 0", "budget_matched": "PG, budget-matched",
          "ars": "ARS V2-t from θ = 0",
          "control": "control: Alg. 1 with χ_S = 0", "oracle": "Alg. 1, oracle mapping",
          "ideal": "ideal (target's own optimum)", "source_as_is": "π*_S as it is",
          "transfer": "transfer (default row)", "paper": "paper: UMA + line 8", "mapped_oracle": "oracle, mapped π*_S",
          "model_lqr": "no source: LQR on a model of the n_T traces",
          "model_arx": "no source: LQR on a delay-aware ARX model of the n_T traces",
          "ars": "no source: augmented random search"}
STYLES = {"random": ":", "zero": ":", "budget_matched": "-.", "control": "--", "oracle": "-", "ideal": "-",
          "source_as_is": "--", "transfer": "-", "paper": "-", "mapped_oracle": ":", "model_lqr": "-.",
          "model_arx": (0, (5, 1, 1, 1, 1, 1)), "ars": "-."}
#: the rows the figures draw (the tables have every row): the default, what needs no mapping, the paper, references
PLOT_ROWS = ("zero", "budget_matched", "model_lqr", "model_arx", "ars", "control", "source_as_is", "paper", "mapped_oracle", "ideal",
             "transfer")


def _label(row: str, default_aligner: str | None) -> str:
    if row in LABELS:
        return LABELS[row]
    return f"MAXDT-PG ({row})" + (" [default]" if row == default_aligner else "")


def plot_suite(out, scenarios, runs: dict, default_aligner: dict | None = None) -> list[Path]:
    """``same_domain.png`` (paper Fig. 3) and ``cross_domain.png`` (Fig. 4a-c): one panel per scenario.

    Each row's curve (of :data:`PLOT_ROWS`) is log₁₀(J / J*) (0 = optimal) against the target
    episodes it has spent (alignment traces, line 8 and the selection included), mean over seeds
    with a 95 % band. Under each panel, its caption: every drawn row's falls (target episodes that
    left the safe box) before its first policy / in total, medians over seeds. ``runs[name]``:
    per-seed dicts with ``rows`` (``episodes``, ``curve``, ``falls`` where counted) and ``j_star``.
    """
    from ..core.metrics import log_cost_ratio

    plt = _pyplot()
    written = []
    for kind, fname in (("same_domain", "same_domain.png"), ("cross_domain", "cross_domain.png")):
        group = [sc for sc in scenarios if sc.kind == kind and runs.get(sc.name)]
        if not group:
            continue
        ncol = min(len(group), 3)
        nrow = -(-len(group) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 4.3 * nrow + 1.3), dpi=100, squeeze=False)
        for ax in axes.ravel()[len(group):]:
            ax.set_visible(False)
        handles = {}
        for ax, sc in zip(axes.ravel(), group):
            rs = runs[sc.name]
            drawn = [r for r in PLOT_ROWS if r in rs[0]["rows"]]
            for row in drawn:
                # a row's curve starts where its own policy is first evaluated (θ0, after the
                # episodes line 8 and the alignment spent): no line is drawn across that budget
                rec0 = rs[0]["rows"][row]
                i0 = rec0["episodes"].index(rec0.get("start_episodes", rec0["episodes"][0]))
                x = np.asarray(rec0["episodes"][i0:], dtype=float)
                y = np.array([log_cost_ratio(r["rows"][row]["curve"][i0:], r["j_star"]) for r in rs])
                mean, ci = t_interval(y)
                (line,) = ax.plot(x, mean, linestyle=STYLES.get(row, "-"), marker="o", markevery=[0], markersize=3,
                                  linewidth=2.2 if row == "transfer" else 1.2, color="k" if row == "transfer" else None,
                                  label=_label(row, (default_aligner or {}).get(sc.name)))
                if y.shape[0] > 1:
                    ax.fill_between(x, mean - ci, mean + ci, color=line.get_color(), alpha=0.15, linewidth=0)
                handles.setdefault(line.get_label(), line)
            ax.axhline(np.log10(2.0), color="k", linewidth=0.8, linestyle=(0, (1, 3)), label="2 × optimal cost")
            ax.set_xscale("symlog", linthresh=10)  # the zero-shot rows start at 0-50 episodes, budgets run to 5,000
            ax.set_xlim(left=0)
            label_axes(ax, "target episodes (symlog)", "log₁₀(J / J*)", f"{sc.name} ({len(rs)} seeds)")
            ax.set_ylim(bottom=min(-0.05, ax.get_ylim()[0]))
            ax.get_legend().remove()
            caption = _falls_caption(rs, drawn)
            if caption:
                ax.text(0.0, -0.3, caption, transform=ax.transAxes, fontsize=6, va="top", wrap=True)
        fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), 3), fontsize=8,
                   frameon=False)
        fig.suptitle("cost ratio to the LQR optimum against target episodes spent: mean over seeds, 95 % bands",
                     fontsize=9)
        written.append(save_figure(fig, Path(out) / fname, rect=(0, 1.3 / (4.3 * nrow + 1.3), 1, 0.97)))
    return written


def _falls_caption(rs: list[dict], rows) -> str:
    """"falls before θ0 / in total (median): row a/b, ..." for the rows whose falls were counted."""
    parts = []
    for row in rows:
        fs = [r["rows"][row].get("falls") for r in rs]
        if fs and all(f is not None for f in fs):
            parts.append(f"{row} {np.median([f['to_first'] for f in fs]):.0f}/{np.median([f['total'] for f in fs]):.0f}")
    if not parts:
        return ""
    lines, line = [], "falls before θ0 / in total (median): "
    for p in parts:
        if len(line) + len(p) > 70:
            lines.append(line.rstrip())
            line = ""
        line += p + ", "
    return "\n".join(lines + [line.rstrip(", ")])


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
            r = seeds.setdefault(int(row["seed"]), {"rows": {}})
            rec = r["rows"].setdefault(row["row"], {"episodes": [], "curve": []})
            rec["episodes"].append(int(row["target_episodes"]))
            rec["curve"].append(float(row["return"]))
    scenarios, by_name = [], {}
    for name, s in res["scenarios"].items():
        scenarios.append(SimpleNamespace(name=name, kind=s["kind"]))
        per_seed = {p["seed"]: p for p in s["per_seed"]}
        for seed, r in runs.get(name, {}).items():
            for row, rec in r["rows"].items():
                rec["start_episodes"] = per_seed[seed]["rows"][row]["start_episodes"]
                if "falls" in per_seed[seed]["rows"][row]:
                    rec["falls"] = per_seed[seed]["rows"][row]["falls"]
        by_name[name] = [{**r, "j_star": per_seed[seed]["j_star"]} for seed, r in sorted(runs.get(name, {}).items())]
    return plot_suite(out, scenarios, by_name, {n: s.get("default_aligner") for n, s in res["scenarios"].items()})
