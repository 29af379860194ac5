"""Every aligner on every scenario: wall time and distance to the reference mapping (JSON on stdout).

For each scenario in config/experiments/*.yaml and each seed, the alignment traces are sampled
exactly as :func:`maxdt_ros.core.transfer.run_maxdt` samples them (same streams: π*_S traces from
``source_traces``, random-θ target traces from ``target_traces``), then each aligner learns χ_S.
The distance is ``min_c ‖c χ_S − χ_ref‖_F / ‖χ_ref‖_F`` (0: the reference up to a scalar; 1:
orthogonal to it), against the scenario's oracle (identity for same-domain scenarios; the
scenario's hand-made ``oracle:`` where the suite provides one).

    python benchmarks/bench_aligners.py [--scenarios sm_to_sm,cp_to_cp] [--seeds 1000-1004]
                                        [--aligners uma,dynamics,gw,anchored1,...] [--quick] [--zero-shot]

``--zero-shot``: for mappings with a hand-over in their metadata (dynamics: ``action_map`` C, or
``reflection_gain`` K_T across domains), π*_S pushed through the mapping, zero target episodes:
a_T = C π*_S(χ_S⁺-mapped s_T), resp. a_T = K_T (s_T − g_T), evaluated on the scenario's evaluation
starts: log₁₀ J/J* and success (J*: the target's LQR).

Seeds default to 1000-1004: the reported seeds (100-109) are never used to choose anything.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maxdt_ros.core.align import aligner_names  # noqa: E402
from maxdt_ros.core.align._linear import frob_distance  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.transfer import learn_mapping, rng_streams, sample_traces  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402

#: name -> aligner spec; "anchoredN" takes the reference's N largest entries as coordinate pairs
ALIGNERS = {
    "uma": {"name": "uma"},
    # UMA's sharpening (uma.align's Notes): a smaller distance scale, the q best matches, centring
    "uma_scale0.01": {"name": "uma", "scale": 0.01},
    "uma_scale0.1": {"name": "uma", "scale": 0.1},
    "uma_top1": {"name": "uma", "top_q": 1},
    "uma_top5": {"name": "uma", "top_q": 5},
    "uma_center": {"name": "uma", "center": True},
    "dynamics": {"name": "dynamics"},
    "dynamics_intertwine": {"name": "dynamics", "mode": "intertwine"},
    "dynamics_feasible": {"name": "dynamics", "mode": "feasible"},
    "dynamics_feasible_policy": {"name": "dynamics", "mode": "feasible", "closed_loop": "policy"},
    "dynamics_feasible_residual": {"name": "dynamics", "mode": "feasible", "select": "residual"},
    "dynamics_intertwine_residual": {"name": "dynamics", "mode": "intertwine", "select": "residual"},
    "dynamics_intertwine_rho10": {"name": "dynamics", "mode": "intertwine", "rho": 10.0},
    "dynamics_intertwine_rho1000": {"name": "dynamics", "mode": "intertwine", "rho": 1000.0},
    "dynamics_iso": {"name": "dynamics", "select": "isometry"},
    "dynamics_iso_mu1e-3": {"name": "dynamics", "select": "isometry", "mu": 1e-3},
    "dynamics_iso_mu1e-5": {"name": "dynamics", "select": "isometry", "mu": 1e-5},
    "dynamics_feasible_iso": {"name": "dynamics", "mode": "feasible", "select": "isometry"},
    # range G_T with every numerical input direction (the quadrotor's noisy collective thrust too)
    "dynamics_grcond_none": {"name": "dynamics", "g_rcond": "none"},
    "dynamics_grcond_all": {"name": "dynamics", "g_rcond": "all"},
    "dynamics_global": {"name": "dynamics", "region": None},
    "dynamics_r1": {"name": "dynamics", "region": 1.0},
    "dynamics_r3": {"name": "dynamics", "region": 3.0},
    "gw": {"name": "gw"},
    "gw_delta": {"name": "gw", "features": "state_delta"},
    "anchored1": {"name": "anchored", "n_pairs": 1},
    "anchored2": {"name": "anchored", "n_pairs": 2},
    "anchored3": {"name": "anchored", "n_pairs": 3},
}
DEFAULT = "uma,dynamics,dynamics_intertwine,dynamics_feasible,gw,anchored1,anchored2"


#: hand-made correspondences for cross-domain scenarios whose file has no ``oracle:`` yet (the
#: pole angle is what the source's regulated coordinate drives; scale: the ratio of start spreads);
#: reported as ``reference: "bench"`` so they are not mistaken for the scenario's oracle
BENCH_REFERENCES = {
    "sm_to_cp": [["x", "theta"], ["x_dot", "theta_dot"]],
    "cp_to_3cp": [["x", "x"], ["x_dot", "x_dot"], ["theta", "theta1"], ["theta_dot", "theta1_dot"]],
    "cp_to_qr": [["theta", "roll"], ["theta_dot", "roll_rate"]],
}


def reference(sc, ssys, tsys):
    """(χ_ref, where it came from): the scenario's oracle, identity when same-domain, or the bench's."""
    fn = getattr(suite, "oracle_mapping", None)
    if fn is not None and getattr(sc, "oracle", None) is not None:
        return fn(sc, ssys, tsys).chi_s, "scenario"
    if sc.kind == "same_domain" and ssys.state_dim == tsys.state_dim:
        return np.eye(tsys.state_dim), "identity"
    pairs = BENCH_REFERENCES.get(sc.name)
    if pairs is None:
        return None, None
    chi = np.zeros((tsys.state_dim, ssys.state_dim))
    for a, b in pairs:
        i, j = ssys.state_names.index(a), tsys.state_names.index(b)
        chi[j, i] = tsys.start_spread[j] / ssys.start_spread[i]
    return chi, "bench"


def anchor_pairs(ref: np.ndarray, n: int) -> list:
    """The n largest-magnitude entries of the reference as [source, target, scale], one per target row."""
    order = np.argsort(-np.abs(ref), axis=None, kind="stable")
    pairs, rows = [], set()
    for flat in order:
        j, i = np.unravel_index(flat, ref.shape)
        if ref[j, i] == 0 or j in rows:
            continue
        pairs.append([int(i), int(j), float(ref[j, i])])
        rows.add(j)
        if len(pairs) == n:
            break
    return pairs


def traces(sc, ssys, tsys, pi_s, seed):
    cfg = sc.transfer
    r = rng_streams(seed)
    rand = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, cfg.sigma, r["random_init"], cfg.random_scale)
    src = sample_traces(InProcessEnv(ssys), pi_s, cfg.n_source, r["source_traces"], cfg.source_trace_horizon)
    tgt = sample_traces(InProcessEnv(tsys), rand, cfg.n_target, r["target_traces"], cfg.target_trace_horizon)
    return src, tgt


def handed_over(m, pi_s, ssys, tsys):
    """π*_S through the mapping's action map (or the reflection gain), as a target policy; None without one."""
    g_s, g_t = m.source_offset, m.target_offset
    if "action_map" in m.metadata and pi_s.features == "state_bias":
        C = np.asarray(m.metadata["action_map"])
        n = ssys.state_dim
        K, c = pi_s.theta[:n].T, pi_s.theta[n]
        KT = C @ K @ m.chi_s_pinv  # a_T = C (K (g_S + χ⁺ (s − g_T)) + c)
        bias = C @ (c + K @ (g_s - m.chi_s_pinv @ g_t))
    elif "reflection_gain" in m.metadata:
        KT = np.asarray(m.metadata["reflection_gain"])
        bias = -KT @ g_t
    else:
        return None
    return LinearGaussianPolicy(np.vstack([KT.T, bias[None, :]]), pi_s.sigma[:1].repeat(tsys.action_dim), "state_bias")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default=",".join(suite.SCENARIOS))
    ap.add_argument("--seeds", default="1000-1004", help="a range a-b or a comma list (never 100-109 to choose)")
    ap.add_argument("--aligners", default=DEFAULT, help=f"comma list of {', '.join(ALIGNERS)}")
    ap.add_argument("--quick", action="store_true", help="the scenarios' quick settings")
    ap.add_argument("--zero-shot", action="store_true", help="evaluate π*_S handed over through each mapping")
    args = ap.parse_args(argv)
    if "-" in args.seeds:
        a, b = (int(x) for x in args.seeds.split("-"))
        seeds = list(range(a, b + 1))
    else:
        seeds = [int(x) for x in args.seeds.split(",")]
    names = [n for n in args.aligners.split(",") if n]
    known = set(aligner_names())
    out = {"seeds": seeds, "aligners": {n: ALIGNERS[n] for n in names}, "scenarios": {}}
    for scn in args.scenarios.split(","):
        sc = suite.load_scenario(scn, quick=args.quick)
        ssys, tsys = sc.source.build(), sc.target.build()
        pi_s, _ = suite.source_policy(sc, log=lambda *a: print(*a, file=sys.stderr))
        ref, ref_kind = reference(sc, ssys, tsys)
        if args.zero_shot:
            from maxdt_ros.core.lqr import lqr_policy
            from maxdt_ros.core.metrics import log_cost_ratio, success
            from maxdt_ros.core.pg import evaluate, rollout

            tenv = InProcessEnv(tsys)
            ev = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
            j_star = evaluate(tenv, lqr_policy(tsys, sc.transfer.sigma), ev)
        rows: dict = {}
        for seed in seeds:
            src, tgt = traces(sc, ssys, tsys, pi_s, seed)
            for n in names:
                spec = dict(ALIGNERS[n])
                if spec["name"] not in known:
                    continue
                if spec["name"] == "anchored":
                    if ref is None:
                        continue
                    spec = {"name": "anchored", "pairs": anchor_pairs(ref, spec.pop("n_pairs"))}
                cfg = dataclasses.replace(sc.transfer, aligner=spec)
                t0 = time.perf_counter()
                try:
                    m = learn_mapping(src, tgt, cfg, ssys, tsys, pi_s)
                    err = None
                except (ValueError, np.linalg.LinAlgError) as exc:
                    m, err = None, str(exc)
                wall = time.perf_counter() - t0
                r = rows.setdefault(n, {"distance": [], "wall_s": [], "errors": [], "action_map_residual": [],
                                        "warnings": []})
                r["wall_s"].append(wall)
                if m is None:
                    r["errors"].append(err)
                    r["distance"].append(float("nan"))
                else:
                    r["distance"].append(frob_distance(m.chi_s, ref) if ref is not None else float("nan"))
                    # ‖χ G_S − G_T C‖/‖χ G_S‖ of the reported action map (dynamics, intertwine)
                    r["action_map_residual"].append(m.metadata.get("action_map_residual"))
                    r["warnings"].append(list(m.metadata.get("warnings", [])))
                    pol = handed_over(m, pi_s, ssys, tsys) if args.zero_shot else None
                    if pol is not None:
                        j = evaluate(tenv, pol, ev)
                        r.setdefault("zero_shot_log_ratio", []).append(float(log_cost_ratio(j, j_star)))
                        r.setdefault("zero_shot_success", []).append(
                            float(success(tsys, rollout(tenv, pol, ev, None, None).states).mean()))
        for r in rows.values():
            d = np.asarray(r["distance"], float)
            r["distance_median"] = float(np.nanmedian(d)) if np.isfinite(d).any() else None
            r["wall_s_median"] = float(np.median(r["wall_s"]))
        out["scenarios"][scn] = {"kind": sc.kind, "reference_kind": ref_kind, "reference": None if ref is None else ref.tolist(), "rows": rows}
        print(f"{scn}: " + ", ".join(f"{n} {r['distance_median'] if r['distance_median'] is None else round(r['distance_median'], 3)}"
                                     f" ({r['wall_s_median'] * 1e3:.0f} ms)" for n, r in rows.items()), file=sys.stderr)
    print(json.dumps(out, allow_nan=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
