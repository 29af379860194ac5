"""Markdown tables from a suite's ``results.json`` (docs/results.md's tables; README.md copies the first)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["results_table", "headline_table"]

#: the model-based no-source rows, each a column of the headline
MODEL_COLUMNS = ("model_lqr", "model_arx")


def _pm(d: dict, fmt: str = "{:.3g}") -> str:
    if not d or d.get("n", 0) == 0:
        return "–"
    return f"{fmt.format(d['mean'])} ± {fmt.format(d['ci95'])}"


def _falls(r: dict | None) -> str:
    """Median falls before the first policy / in total (the episodes that left the safe box)."""
    f = (r or {}).get("falls")
    if not f:
        return "–"
    return f"{f['to_first']['median']:.0f} / {f['total']['median']:.0f}"


def _saved(c: dict | None) -> str:
    """Episodes saved vs the best no-source row, marked where some seeds had none that reached."""
    if not c or not c.get("n"):
        return "–"
    b = c.get("bound_seeds", 0)
    return _pm(c, "{:.0f}") + (f" (≥: none reached in {b})" if b else "")


def _scenario_table(name: str, s: dict) -> list[str]:
    head = (f"\n**{name}** ({s['kind'].replace('_', '-')}, {s['source']} → {s['target']}, {s['seeds']} seeds, "
            f"J* = {s['j_star']:.3g}, default aligner `{s['default_aligner']}`, line-8 curriculum "
            f"{s['line8_curriculum'] or 'none'})\n")
    lines = [head,
             "| row | episodes at θ0 | J(θ0) | log₁₀ J/J* at θ0 | success at θ0 | final log₁₀ J/J* | final success "
             "| episodes to 2·J* (reached) | episodes saved vs best no-source | vs control at θ0 "
             "| realised fraction (median) | χ distance to oracle | falls before θ0 / in total (median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row, r in s["rows"].items():
        c = s["comparisons"].get(row, {})
        rf = c.get("realised_fraction")
        e2 = r["episodes_to_2x"]
        rf_text = f"{rf['median']:.2f}" if rf and rf.get("n") else "–"
        lines.append(
            f"| {row} | {r['start_episodes']} | {_pm(r['start'])} | {_pm(r['log_cost_ratio']['start'], '{:.2f}')} | "
            f"{_pm(r['success_rate']['start'], '{:.2f}')} | {_pm(r['log_cost_ratio']['end'], '{:.2f}')} | "
            f"{_pm(r['success_rate']['end'], '{:.2f}')} | {e2['median']:.0f} ({e2['reached']}/{e2['n']}) | "
            f"{_saved(c.get('vs_best_baseline'))} | {_pm(c.get('vs_control'), '{:.2f}')} | "
            f"{rf_text} | {_pm(r.get('distance_to_oracle'), '{:.2f}')} | {_falls(r)} |")
    b = s.get("best_no_source")
    if b:
        e2 = b["episodes_to_2x"]
        who = ", ".join(f"`{k}` {v}" for k, v in b["times_best"].items()) or "none"
        lines.append(f"\nBest no-source row per seed (the one that reached 2·J* soonest): {who} of {e2['n']} seeds; "
                     f"median {e2['median']:.0f} episodes (reached {e2['reached']}/{e2['n']})"
                     + (f"; in {b['bound_seeds']} seeds none reached 2·J* within its budget (there the episodes "
                        "saved are a lower bound)" if b["bound_seeds"] else "") + ".")
    return lines


def _model_cell(r: dict | None) -> str:
    if not r:
        return "–"
    e2 = r["episodes_to_2x"]
    return (f"{e2['median']:.0f} ({e2['reached']}/{e2['n']}); {r['log_cost_ratio']['start']['mean']:.2f}, "
            f"{r['success_rate']['start']['mean']:.2f}; falls {_falls(r)}")


def _best_cell(b: dict | None) -> str:
    if not b:
        return "–"
    e2 = b["episodes_to_2x"]
    if not e2["reached"]:
        return "none reached 2·J* within its budget"
    who = ", ".join(f"`{k}` {v}" for k, v in b["times_best"].items())
    f = b.get("falls")
    falls = f"; falls {f['to_first']['median']:.0f} / {f['total']['median']:.0f}" if f else ""
    return f"{e2['median']:.0f} ({e2['reached']}/{e2['n']}; {who}){falls}"


def headline_table(res: dict) -> list[str]:
    """One line per scenario: the default row against π*_S as it is, the best no-source row and the
    model-based rows.

    The best no-source row of a seed is the row of ``NO_SOURCE_ROWS`` (PG baselines, the
    model-based rows, ``ars``) that reached 2·J* soonest; a row that never got there is not best at
    its budget. "Episodes saved" is ``comparisons.<default>.vs_best_baseline``: per seed, that row's
    episodes minus the default row's; in a seed where no such row reached 2·J*, their largest budget
    stands in and the saving is a lower bound (``≥``, with the number of such seeds). Falls: the
    target episodes that left the safe box, before the first policy / in total (medians)."""
    lines = ["| scenario | default row: episodes to 2·J* (reached) | its first policy: log₁₀ J/J*, success "
             "| its falls before θ0 / in total | source_as_is: log₁₀ J/J*, success "
             "| best no-source row: episodes to 2·J* (reached; which row, seeds) "
             "| episodes saved (paired, mean ± 95 %; median) "
             + "".join(f"| {m} (no source): episodes to 2·J* (reached); first policy log₁₀ J/J*, success; falls "
                       for m in MODEL_COLUMNS) + "|",
             "|---|---|---|---|---|---|---|" + "---|" * len(MODEL_COLUMNS)]
    for name, s in res["scenarios"].items():
        d = s.get("default_row", "transfer")
        if d not in s["rows"]:
            continue
        r = s["rows"][d]
        e2 = r["episodes_to_2x"]
        sa = s["rows"].get("source_as_is")
        sa_text = (f"{sa['log_cost_ratio']['start']['mean']:.2f}, {sa['success_rate']['start']['mean']:.2f}"
                   if sa else "– (other dims)")
        vb = s["comparisons"].get(d, {}).get("vs_best_baseline")
        lines.append(
            f"| {name} | {e2['median']:.0f} ({e2['reached']}/{e2['n']}) | "
            f"{r['log_cost_ratio']['start']['mean']:.2f}, {r['success_rate']['start']['mean']:.2f} | {_falls(r)} | "
            f"{sa_text} | {_best_cell(s.get('best_no_source'))} | "
            + (f"{_saved(vb)}; {vb['median']:.0f}" if vb and vb.get("n") else "–") + " | "
            + " | ".join(_model_cell(s["rows"].get(m)) for m in MODEL_COLUMNS) + " |")
    return lines


def results_table(path) -> str:
    """One table per scenario, every row: start and final cost ratios, success, episodes to 2·J*,
    the paired comparison with the control and the realised fraction of the oracle's advantage."""
    res = json.loads(Path(path).read_text())
    out: list[str] = headline_table(res)
    for kind in ("same_domain", "cross_domain"):
        for name, s in res["scenarios"].items():
            if s["kind"] == kind:
                out += _scenario_table(name, s)
    sweep = res.get("sample_sweep")
    if sweep:
        out.append("\n| sweep scenario | n_S / n_T | J(θ0) | vs control at θ0 | final |\n|---|---|---|---|---|")
        for name, s in sweep.items():
            for e in s["sizes"]:
                out.append(f"| {name} | {e['n_source']} / {e['n_target']} | {_pm(e['start'])} | "
                           f"{_pm(e.get('vs_control'), '{:.2f}')} | {_pm(e['final'])} |")
            out.append(f"| {name} | Spearman ρ(J(θ0), n) = {s['spearman_start_vs_samples']:.2f} | | | |")
    ps = res.get("procrustes_study")
    if ps:
        within = ps.get("spearman_rho_within", float("nan"))
        within = (f"ρ = {within:.2f}" if np.isfinite(within) else
                  "not defined (the default aligner has no embedding of its own)")
        out.append(f"\nFig. 4d over {len(ps['pairs'])} transfer pairs: Spearman ρ(cross-domain Procrustes, "
                   f"‖θ0 − θ*‖/‖θ*‖) = {ps['spearman_rho']:.2f} (p = {ps['p_value']:.2g}); the paper's within-domain "
                   f"score: {within}; {ps.get('failed_pairs', 0)} pairs failed.")
    out.append(f"\nWall time: {res.get('wall_time', float('nan')):.0f} s with --jobs {res.get('jobs', '?')}.")
    return "\n".join(out)
