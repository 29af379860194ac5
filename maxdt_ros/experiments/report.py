"""Markdown tables from a suite's ``results.json`` (the README's Results section is this output)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["results_table"]


def _pm(d: dict, fmt: str = "{:.3g}") -> str:
    if not d or d.get("n", 0) == 0:
        return "–"
    return f"{fmt.format(d['mean'])} ± {fmt.format(d['ci95'])}"


def _scenario_table(name: str, s: dict) -> list[str]:
    head = (f"\n**{name}** ({s['kind'].replace('_', '-')}, {s['source']} → {s['target']}, {s['seeds']} seeds, "
            f"J* = {s['j_star']:.3g}, default aligner `{s['default_aligner']}`, line-8 curriculum "
            f"{s['line8_curriculum'] or 'none'})\n")
    lines = [head,
             "| row | episodes at θ0 | J(θ0) | log₁₀ J/J* at θ0 | success at θ0 | final log₁₀ J/J* | final success "
             "| episodes to 2·J* (reached) | episodes saved vs best no-source | vs control at θ0 "
             "| realised fraction (median) | χ distance to oracle |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row, r in s["rows"].items():
        c = s["comparisons"].get(row, {})
        rf = c.get("realised_fraction")
        e2 = r["episodes_to_2x"]
        rf_text = f"{rf['median']:.2f}" if rf and rf.get("n") else "–"
        lines.append(
            f"| {row} | {r['start_episodes']} | {_pm(r['start'])} | {_pm(r['log_cost_ratio']['start'], '{:.2f}')} | "
            f"{_pm(r['success_rate']['start'], '{:.2f}')} | {_pm(r['log_cost_ratio']['end'], '{:.2f}')} | "
            f"{_pm(r['success_rate']['end'], '{:.2f}')} | {e2['median']:.0f} ({e2['reached']}/{e2['n']}) | "
            f"{_pm(c.get('vs_best_baseline'), '{:.0f}')} | {_pm(c.get('vs_control'), '{:.2f}')} | "
            f"{rf_text} | {_pm(r.get('distance_to_oracle'), '{:.2f}')} |")
    return lines


NO_SOURCE = ("random", "zero", "budget_matched")


def _model_cell(r: dict | None) -> str:
    if not r:
        return "–"
    e2 = r["episodes_to_2x"]
    return (f"{e2['median']:.0f} ({e2['reached']}/{e2['n']}); {r['log_cost_ratio']['start']['mean']:.2f}, "
            f"{r['success_rate']['start']['mean']:.2f}")


def headline_table(res: dict) -> list[str]:
    """One line per scenario: the default row against π*_S as it is and the best no-source row.

    "Episodes saved" is ``comparisons.<default>.vs_best_baseline``: per seed, the fewest episodes to
    2·J* of the no-source PG rows (a row that never got there counts its budget, so where none got
    there it is a lower bound and so is the saving) minus the default row's. The last column is
    the model-based row (no source, not PG): LQR on a model fitted to the same n_T target traces."""
    lines = ["| scenario | default row: episodes to 2·J* (reached) | its first policy: log₁₀ J/J*, success "
             "| source_as_is: log₁₀ J/J*, success | best no-source row: episodes to 2·J* (reached) "
             "| episodes saved (paired, mean ± 95 %; median) "
             "| model_lqr (no source): episodes to 2·J* (reached); first policy log₁₀ J/J*, success |",
             "|---|---|---|---|---|---|---|"]
    for name, s in res["scenarios"].items():
        d = s.get("default_row", "transfer")
        if d not in s["rows"]:
            continue
        r = s["rows"][d]
        e2 = r["episodes_to_2x"]
        base = [b for b in NO_SOURCE if b in s["rows"]]
        # shown: the no-source row that reached 2·J* in the most seeds, then the fewest episodes
        best = min(base, key=lambda b: (-s["rows"][b]["episodes_to_2x"]["reached"],
                                        s["rows"][b]["episodes_to_2x"]["median"])) if base else None
        sa = s["rows"].get("source_as_is")
        sa_text = (f"{sa['log_cost_ratio']['start']['mean']:.2f}, {sa['success_rate']['start']['mean']:.2f}"
                   if sa else "– (other dims)")
        be = s["rows"][best]["episodes_to_2x"] if best else None
        vb = s["comparisons"].get(d, {}).get("vs_best_baseline")
        lines.append(
            f"| {name} | {e2['median']:.0f} ({e2['reached']}/{e2['n']}) | "
            f"{r['log_cost_ratio']['start']['mean']:.2f}, {r['success_rate']['start']['mean']:.2f} | {sa_text} | "
            + ((f"`{best}` {be['median']:.0f} ({be['reached']}/{be['n']})" if be["reached"] else
                "none within its budget") if best else "–") + " | "
            + (f"{_pm(vb, '{:.0f}')}; {vb['median']:.0f}" if vb and vb.get("n") else "–") + " | "
            + _model_cell(s["rows"].get("model_lqr")) + " |")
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
