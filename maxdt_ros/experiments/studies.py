"""Two studies beside the scenarios: the sample-size sweep (paper Fig. 3's legend) and Procrustes
alignment quality against transfer quality (Fig. 4d)."""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy import stats

from ..core.env import InProcessEnv
from ..core.lqr import lqr_policy
from ..core.transfer import rng_streams, run_maxdt, sample_traces, trace_points
from ..core import metrics
from .plots import _pyplot, label_axes, save_figure

__all__ = ["SWEEP_SCENARIOS", "SWEEP_SIZES", "PROCRUSTES_PAIRS", "sample_sweep", "procrustes_study"]

SWEEP_SCENARIOS = ("sm_to_sm", "sm_to_cp")
#: (n_S, n_T) trace counts
SWEEP_SIZES = ((4, 2), (10, 5), (20, 10), (40, 20))

#: (base scenario, target parameter overrides): 12 source→target pairs among SM, CP and 3CP tasks
PROCRUSTES_PAIRS = (
    ("sm_to_sm", {"mass": 1.2}), ("sm_to_sm", {"mass": 2.0, "spring": 1.5}),
    ("sm_to_sm", {"mass": 3.0, "spring": 0.5}), ("sm_to_sm", {"damping": 0.1, "spring": 3.0}),
    ("cp_to_cp", {"pole_mass": 0.12}), ("cp_to_cp", {"pole_mass": 0.2, "pole_half_length": 0.7}),
    ("cp_to_cp", {"cart_mass": 2.0, "pole_half_length": 0.35}), ("cp_to_cp", {"pole_mass": 0.3, "cart_mass": 0.6}),
    ("sm_to_cp", {}), ("sm_to_cp", {"pole_mass": 0.2}),
    ("cp_to_3cp", {}), ("cp_to_3cp", {"link1_mass": 0.4}),
)


def _sweep_job(args):
    from .suite import load_scenario, run_seed, source_policy

    name, quick, ns, nt, seed = args
    sc = load_scenario(name, quick=quick, overrides={"transfer": {"n_source": ns, "n_target": nt}})
    pol, _ = source_policy(sc, log=lambda *a: None)
    row = sc.transfer.aligner["name"]
    r = run_seed(sc, seed, pol, rows=["control", row])
    tr, ctrl = r["rows"][row], r["rows"]["control"]
    start = tr["curve"][tr["episodes"].index(tr["start_episodes"])]
    c0 = ctrl["curve"][ctrl["episodes"].index(ctrl["start_episodes"])]
    vs = float(metrics.log_cost_ratio(c0, r["j_star"]) - metrics.log_cost_ratio(start, r["j_star"]))
    return name, ns, nt, seed, vs, tr["curve"][-1], start


def sample_sweep(out, *, quick: bool, jobs: int, log, seeds: int = 5, first_seed: int = 0) -> dict:
    """Jumpstart and final return against the number of source/target traces used for χ_S."""
    t0 = time.perf_counter()
    tasks = [(name, quick, ns, nt, s) for name in SWEEP_SCENARIOS for ns, nt in SWEEP_SIZES
             for s in range(first_seed, first_seed + seeds)]
    rows = _map(_sweep_job, tasks, jobs)
    result = {}
    for name in SWEEP_SCENARIOS:
        entries = []
        for ns, nt in SWEEP_SIZES:
            sel = [r for r in rows if r[0] == name and r[1] == ns and r[2] == nt]
            entries.append({"n_source": ns, "n_target": nt,
                            "vs_control": metrics.mean_ci([r[4] for r in sel]),
                            "start": metrics.mean_ci([r[6] for r in sel]),
                            "final": metrics.mean_ci([r[5] for r in sel])})
        x = np.repeat([ns for ns, _ in SWEEP_SIZES], seeds)
        y = [r[6] for ns, nt in SWEEP_SIZES for r in rows if r[0] == name and r[1] == ns]
        rho = stats.spearmanr(x, y).statistic if len(set(y)) > 1 else float("nan")
        result[name] = {"sizes": entries, "spearman_start_vs_samples": float(rho)}
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(SWEEP_SCENARIOS), figsize=(4.6 * len(SWEEP_SCENARIOS), 3.8), dpi=100, squeeze=False)
    for ax, name in zip(axes[0], SWEEP_SCENARIOS):
        xs = [e["n_source"] for e in result[name]["sizes"]]
        for key, label in (("start", "J(θ0)"), ("final", "final J")):
            m = [e[key]["mean"] for e in result[name]["sizes"]]
            c = [e[key]["ci95"] for e in result[name]["sizes"]]
            ax.errorbar(xs, m, yerr=c, marker="o", capsize=3, label=label)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-2)
        label_axes(ax, "n_S source traces (n_T = n_S / 2)", "average reward",
                   f"{name}: ρ(start, n) = {result[name]['spearman_start_vs_samples']:.2f}")
    save_figure(fig, Path(out) / "sample_sweep.png")
    log(f"sample sweep done in {time.perf_counter() - t0:.0f} s")
    return result


def _procrustes_job(args):
    from .suite import load_scenario, source_policy

    from .suite import line8_config, oracle_mapping

    base, params, quick, seed = args
    sc = load_scenario(base, quick=quick, overrides={"target": {"params": params}} if params else None)
    pol, _ = source_policy(sc, log=lambda *a: None)
    ssys, tsys = sc.source.build(), sc.target.build()
    star = lqr_policy(tsys, sc.transfer.sigma)
    cfg = line8_config(sc)
    senv = InProcessEnv(ssys)
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            tr = run_maxdt(senv, InProcessEnv(tsys), pol, cfg, seed, improve=False)
    except ValueError as exc:
        return {"base": base, "target_params": params, "seed": seed, "procrustes": float("nan"),
                "procrustes_within": float("nan"), "theta_distance": float("nan"),
                "relative_theta_distance": float("nan"), "failure": str(exc)}
    src = sample_traces(senv, pol, cfg.n_source, rng_streams(seed)["source_traces"], cfg.source_trace_horizon)
    cross = metrics.cross_domain_procrustes(tr.mapping, oracle_mapping(sc, ssys, tsys), trace_points(src.states))
    return {"base": base, "target_params": params, "seed": seed, "failure": None,
            "procrustes": cross,
            "procrustes_within": float(tr.mapping.metadata.get("procrustes", float("nan"))),
            "theta_distance": float(np.linalg.norm(tr.initial_policy.theta - star.theta)),
            "relative_theta_distance": float(np.linalg.norm(tr.initial_policy.theta - star.theta)
                                             / np.linalg.norm(star.theta))}


def procrustes_study(out, *, quick: bool, jobs: int, log, seed: int = 0) -> dict:
    """Procrustes metric of the alignment vs ‖θ_tr − θ*‖ over :data:`PROCRUSTES_PAIRS`, Spearman ρ."""
    t0 = time.perf_counter()
    rows = _map(_procrustes_job, [(b, p, quick, seed) for b, p in PROCRUSTES_PAIRS], jobs)
    x = np.array([r["procrustes"] for r in rows])
    y = np.array([r["relative_theta_distance"] for r in rows])
    ok = np.isfinite(x) & np.isfinite(y)
    rho, p = stats.spearmanr(x[ok], y[ok]) if ok.sum() > 2 else (float("nan"), float("nan"))
    xw = np.array([r["procrustes_within"] for r in rows])
    okw = np.isfinite(xw) & np.isfinite(y)
    rho_w = stats.spearmanr(xw[okw], y[okw]).statistic if okw.sum() > 2 else float("nan")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 4.0), dpi=100)
    for base in dict.fromkeys(r["base"] for r in rows):
        sel = [i for i, r in enumerate(rows) if r["base"] == base and ok[i]]
        ax.scatter(x[sel], y[sel], label=base)
    ax.set_yscale("log")
    label_axes(ax, "cross-domain Procrustes: χ_S vs the oracle on the source points", "‖θ0 − θ*‖ / ‖θ*‖",
               f"Spearman ρ = {rho:.2f} (p = {p:.2g}, {int(ok.sum())} of {len(rows)} pairs)")
    save_figure(fig, Path(out) / "procrustes.png")
    log(f"Procrustes study done in {time.perf_counter() - t0:.0f} s: ρ = {rho:.2f}")
    return {"pairs": rows, "spearman_rho": float(rho), "p_value": float(p), "spearman_rho_within": float(rho_w),
            "measure": "cross_domain_procrustes", "failed_pairs": int((~ok).sum())}


def _map(fn, tasks, jobs):
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            return list(ex.map(fn, tasks))
    return [fn(t) for t in tasks]
