"""Which line 8 the default row (``transfer``) uses: candidates on dev seeds and dev task variants (JSON).

For each scenario (and each dev task variant: a scenario with another target task, none of them
in config/experiments) and each dev seed, the no-source baselines (``zero``, ``budget_matched``),
``source_as_is`` where the dims agree, and the default row under each candidate line 8 run as in
the suite (:func:`maxdt_ros.experiments.suite.run_seed`). Per candidate: the first policy's
log₁₀ J/J* and success, target episodes to 2·J* (censored at the budget), and the paired
differences to ``source_as_is`` and to the best no-source row of the seed.

    python benchmarks/bench_default_row.py [--scenarios sm_to_sm,cp_to_cp] [--seeds 1000-1004]
                                           [--candidates mapped,mapped_source,fit] [--variants-only]

Seeds default to 1000-1004: the reported seeds (100-109) are never used to choose anything.
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402

#: candidate line 8s of the default row (overrides of the scenario's ``default:``)
CANDIDATES = {
    "track_random": {"init_start": "random", "init_method": "track", "candidates": [], "trace_policy": "random"},
    "mapped": {"init_start": "mapped", "init_method": "none", "candidates": [], "trace_policy": "zero"},
    "mapped_source": {"init_start": "mapped", "init_method": "none", "candidates": ["source"], "trace_policy": "zero"},
    "mapped_source_random_traces": {"init_start": "mapped", "init_method": "none", "candidates": ["source"],
                                    "trace_policy": "random"},
    "mapped_source_zero": {"init_start": "mapped", "init_method": "none", "candidates": ["source", "zero"],
                           "trace_policy": "zero"},
    "fit_source": {"init_start": "mapped", "init_method": "fit", "candidates": ["source"], "trace_policy": "zero"},
    # the default since session 9: the model_arx row's LQR, pi*_S and the mapped pi*_S on 5 starts
    "arx_source_mapped": {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"],
                          "trace_policy": "zero", "select_starts": 5},
    "arx_source_mapped_20": {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"],
                             "trace_policy": "zero"},
    "arx_source_mapped_3": {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"],
                            "trace_policy": "zero", "select_starts": 3},
    "arx_checked_1.5": {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"],
                        "trace_policy": "zero", "select_starts": 5, "model_check": 1.5},
    "arx_checked_2": {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"],
                      "trace_policy": "zero", "select_starts": 5, "model_check": 2.0},
    "arx_source_mapped_2": {"init_start": "arx", "init_method": "none", "candidates": ["source", "mapped"],
                            "trace_policy": "zero", "select_starts": 2},
}

#: dev task variants: other targets of the same scenarios (never reported, never in config/experiments)
VARIANTS = {
    "cp_to_cp_heavy": ("cp_to_cp", {"target": {"params": {"cart_mass": 3.0, "pole_mass": 0.5, "pole_half_length": 1.0}}}),
    "cp_to_cp_light": ("cp_to_cp", {"target": {"params": {"cart_mass": 0.7, "pole_mass": 0.08, "pole_half_length": 0.4}}}),
    "sm_to_sm_stiff": ("sm_to_sm", {"target": {"params": {"mass": 0.5, "spring": 3.0, "damping": 0.1}}}),
    "qr_to_qr_big": ("qr_to_qr", {"target": {"params": {"arm_length": 0.4, "mass": 1.0, "inertia_x": 0.015,
                                                        "inertia_y": 0.015, "inertia_z": 0.027}}}),
    "3cp_to_3cp_long": ("3cp_to_3cp", {"target": {"params": {"link1_length": 0.7, "link2_length": 0.5,
                                                             "link3_length": 0.4}}}),
    # the *_real scenarios at other bench levels and other noise seeds (the reported ones use noise_seed 0)
    "cp_to_cp_real_delay2": ("cp_to_cp_real", {"target": {"actuation_delay": 2, "noise_seed": 1001}}),
    "cp_to_cp_real_noisy": ("cp_to_cp_real", {"target": {"sensor_noise": [0.01, 0.01, 0.005, 0.01], "disturbance": 1.0,
                                                         "noise_seed": 1002}}),
    "cp_to_cp_real_lag": ("cp_to_cp_real", {"target": {"actuator_lag": 0.04, "disturbance": 0.2, "noise_seed": 1003}}),
    "qr_to_qr_real_delay2": ("qr_to_qr_real", {"target": {"actuation_delay": 2, "actuator_lag": 0.04,
                                                          "noise_seed": 1004}}),
    "3cp_to_3cp_real_delay1": ("3cp_to_3cp_real", {"target": {"actuation_delay": 1, "disturbance": 0.5,
                                                              "noise_seed": 1005}}),
    "sm_to_cp_real_delay2": ("sm_to_cp_real", {"target": {"actuation_delay": 2, "sensor_noise": [0.01, 0.01, 0.005, 0.01],
                                                          "noise_seed": 1006}}),
}
#: the dev variants of the bench conditions (benchmarks/bench_real.py measures them)
REAL_VARIANTS = tuple(k for k, (base, _) in VARIANTS.items() if base.endswith("_real"))


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def dev_tasks(text: str, error) -> list[tuple[str, str, dict | None]]:
    """(label, scenario, overrides) of each comma-separated dev task: a :data:`VARIANTS` label or a
    scenario name; ``error(message)`` (argparse's) for anything else."""
    out = []
    for label in [t for t in text.split(",") if t]:
        if label not in VARIANTS and label not in suite.SCENARIOS:
            error(f"unknown task {label!r}")
        out.append((label, *VARIANTS.get(label, (label, None))))
    return out


def quietly(fn, *args):
    """``fn(*args)`` with numpy's overflow warnings and Python's warnings silenced (diverging candidates)."""
    import warnings

    with warnings.catch_warnings(), np.errstate(over="ignore", invalid="ignore"):
        warnings.simplefilter("ignore")
        return fn(*args)


def _row_stats(rec: dict, j_star: float) -> dict:
    i = rec["episodes"].index(rec["start_episodes"])
    e, ok = metrics.episodes_to_threshold(rec["episodes"], rec["curve"], 2.0 * j_star)
    return {"lcr0": float(metrics.log_cost_ratio(rec["curve"][i], j_star)), "success0": rec["success"][0],
            "e2x": e, "reached": bool(ok), "start_episodes": rec["start_episodes"]}


def run_task(label: str, scenario: str, overrides: dict | None, seeds: list[int], candidates: list[str]) -> dict:
    sc = suite.load_scenario(scenario, overrides=overrides)
    pi_s, _ = suite.source_policy(sc, log=lambda *a: None)
    base_rows = ["zero", "budget_matched"] + (["source_as_is"] if sc.same_dims() else [])
    per: dict[str, list[dict]] = {}
    for seed in seeds:
        t0 = time.perf_counter()
        out = suite.run_seed(sc, seed, pi_s, base_rows)
        js = out["j_star"]
        for r in base_rows:
            per.setdefault(r, []).append(_row_stats(out["rows"][r], js))
        for c in candidates:
            sc_c = suite.load_scenario(scenario, overrides={**(overrides or {}), "default": CANDIDATES[c]})
            res = suite.run_seed(sc_c, seed, pi_s, [suite.DEFAULT_ROW])
            per.setdefault(c, []).append({**_row_stats(res["rows"][suite.DEFAULT_ROW], js),
                                          "failure": res["failures"].get(suite.DEFAULT_ROW)})
            if res["failures"]:
                print(f"{label} seed {seed} {c}: FAILED {res['failures']}", file=sys.stderr, flush=True)
        print(f"{label} seed {seed}: {time.perf_counter() - t0:.0f} s "
              + " ".join(f"{c}={per[c][-1]['lcr0']:.3f}/{per[c][-1]['e2x']:.0f}" for c in candidates),
              file=sys.stderr, flush=True)
    best = np.min([[x["e2x"] for x in per[r]] for r in ("zero", "budget_matched")], axis=0)
    summary = {}
    for name, xs in per.items():
        lcr0 = np.array([x["lcr0"] for x in xs])
        e2x = np.array([x["e2x"] for x in xs])
        s = {"lcr0": metrics.mean_ci(lcr0), "success0": metrics.mean_ci([x["success0"] for x in xs]),
             "e2x_median": float(np.median(e2x)), "reached": int(sum(x["reached"] for x in xs)),
             "vs_best_baseline": metrics.paired_ci(best, e2x),
             "failed": int(sum(bool(x.get("failure")) for x in xs))}
        if "source_as_is" in per and name != "source_as_is":
            s["lcr0_vs_source_as_is"] = metrics.paired_ci(lcr0, [x["lcr0"] for x in per["source_as_is"]])
        summary[name] = s
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="sm_to_sm,cp_to_cp,qr_to_qr,3cp_to_3cp,sm_to_cp,cp_to_qr,"
                                           "cp_to_cp_remapped,qr_to_qr_remapped")
    ap.add_argument("--variants", default=",".join(v for v in VARIANTS if v not in REAL_VARIANTS),
                    help="dev task variants ('' for none; the bench ones: " + ",".join(REAL_VARIANTS) + ")")
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--candidates", default="mapped,mapped_source,mapped_source_random_traces,fit_source")
    args = ap.parse_args()
    seeds, cands = _seeds(args.seeds), [c for c in args.candidates.split(",") if c]
    unknown = [c for c in cands if c not in CANDIDATES]
    if unknown:
        ap.error(f"unknown candidate {unknown[0]!r}; known: {', '.join(CANDIDATES)}")
    tasks = [(s, s, None) for s in args.scenarios.split(",") if s]
    tasks += [(v, *VARIANTS[v]) for v in args.variants.split(",") if v]
    t0 = time.perf_counter()
    out = {"seeds": seeds, "candidates": {c: CANDIDATES[c] for c in cands}, "tasks": {}}
    for label, scenario, over in tasks:
        out["tasks"][label] = run_task(label, scenario, over, seeds, cands)
    out["wall_time"] = time.perf_counter() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
