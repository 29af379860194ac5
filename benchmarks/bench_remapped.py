"""The `*_remapped` scenarios (the same robot, another sensor convention): what a user gets (JSON on stdout).

For each scenario, on the scenario's evaluation starts with the target task's LQR as J* (as
:func:`maxdt_ros.experiments.suite.run_seed` measures a row's first policy):

- ``source_as_is``: π*_S run on the target unchanged (zero target episodes);
- ``source_as_is_plain``: the same on the target *without* the convention (the scenario's target
  with ``observe`` removed), for comparison: what the remap costs;
- ``oracle_mapped``: π*_S through the true convention, a_T = C · π*_S(χ⁺ y) with χ the scenario's
  ``oracle:`` and C = B_T⁺ χ B_S from the two tasks' linearisations at the goal (continuous-time
  input matrices B/dt);
- ``lqr``: the LQR of the remapped task (the target's own optimum: log₁₀ J/J* = 0 by definition);
- per seed, the default aligner (``transfer.aligner``, dynamics) on traces sampled as
  :func:`maxdt_ros.core.transfer.run_maxdt` samples them (π*_S traces from ``source_traces``,
  random-θ target traces from ``target_traces``): χ_S's scalar distance to the oracle
  (:func:`maxdt_ros.core.metrics.scalar_distance`, 0 = the convention up to a scalar; for the
  quadrotor also modulo the symmetries of its linearised hover dynamics, which no aligner that
  reads dynamics can tell apart: see :func:`distance_modulo_symmetry`), the rounded
  χ_S, and π*_S pushed through χ_S and the aligner's own action map (``metadata["action_map"]``).

    python benchmarks/bench_remapped.py [--scenarios cp_to_cp_remapped,qr_to_qr_remapped]
                                        [--seeds 1000-1004] [--quick]

Seeds default to 1000-1004 (dev seeds): the reported seeds (100-109) are never used to choose anything.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.lqr import equilibrium_input, linearize, lqr_policy  # noqa: E402
from maxdt_ros.core.pg import evaluate, rollout  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.transfer import learn_mapping, rng_streams, sample_traces  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402


def mapped_theta(theta_s: np.ndarray, mapping, C: np.ndarray) -> np.ndarray:
    """θ_T (state_bias features) of a_T = C · π_S(s_S), s_S = mapping.to_source(y)."""
    ms = mapping.source_dim
    pinv = mapping.chi_s_pinv
    shift = mapping.source_offset - mapping.target_offset @ pinv.T
    gain = pinv.T @ theta_s[:ms] @ C.T
    bias = (shift @ theta_s[:ms] + theta_s[ms]) @ C.T
    return np.vstack([gain, bias[None, :]])


def input_map(ssys, tsys, chi: np.ndarray) -> np.ndarray:
    """C = B_T⁺ χ B_S from the linearisations at the goals (continuous-time B = B_d / dt)."""
    bs = linearize(ssys, u=equilibrium_input(ssys))[1] / ssys.dt
    bt = linearize(tsys, u=equilibrium_input(tsys))[1] / tsys.dt
    return np.linalg.pinv(bt) @ chi @ bs


def distance_modulo_symmetry(chi: np.ndarray, ref: np.ndarray, tsys) -> float | None:
    """min over the linearised quadrotor's symmetries g of scalar_distance(χ, g χ_ref).

    At hover, with I_x = I_y, the linearised roll/pitch dynamics are unchanged by any turn or
    mirror of the (roll, pitch) plane (with the matching rotor map), and the yaw channel is
    decoupled (its sign is free): from dynamics alone the conventions g·χ_ref are
    indistinguishable. g: O(2) on (roll, pitch) and on their rates alike (0.25° grid, both
    orientations) times ±1 on yaw and its rate. None for other systems."""
    if tsys.name != "quadrotor":
        return None
    best = np.inf
    for phi in np.radians(np.arange(0.0, 360.0, 0.25)):
        c, s = np.cos(phi), np.sin(phi)
        for plane in ([[c, -s], [s, c]], [[c, s], [s, -c]]):
            for yaw in (1.0, -1.0):
                g = np.diag([1.0, 1.0, yaw, 1.0, 1.0, yaw])
                for i, j in ((0, 1), (3, 4)):
                    g[np.ix_([i, j], [i, j])] = plane
                best = min(best, metrics.scalar_distance(chi, g @ ref))
    return float(best)


def score(env, policy, starts, j_star) -> dict:
    j = evaluate(env, policy, starts)
    ok = metrics.success(env.system, rollout(env, policy, starts, None, None).states)
    return {"log10_J_over_Jstar": float(metrics.log_cost_ratio(j, j_star)), "success": float(ok.mean()), "J": j}


def one_scenario(name: str, seeds, quick: bool) -> dict:
    sc = suite.load_scenario(name, quick=quick)
    pi_s, _ = suite.source_policy(sc, log=lambda *a: print(*a, file=sys.stderr))
    cfg = suite.line8_config(sc)
    ssys, tsys = sc.source.build(), sc.target.build()
    plain = dataclasses.replace(sc.target, observe=None).build()
    starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    env, senv = InProcessEnv(tsys), InProcessEnv(ssys)
    j_star = evaluate(env, lqr_policy(tsys, cfg.sigma), starts)
    oracle = suite.oracle_mapping(sc, ssys, tsys)
    C = input_map(ssys, tsys, oracle.chi_s)
    out = {"target": repr(tsys), "convention": tsys.describe().get("observe"), "j_star": j_star,
           "source_as_is": score(env, pi_s, starts, j_star),
           "oracle_mapped": score(env, pi_s.with_theta(mapped_theta(pi_s.theta, oracle, C)), starts, j_star),
           "oracle_action_map": np.round(C, 3).tolist(),
           "lqr": score(env, lqr_policy(tsys, cfg.sigma), starts, j_star)}
    # the plain target, on its own evaluation starts and its own J*
    penv = InProcessEnv(plain)
    pstarts = plain.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    out["source_as_is_plain"] = score(penv, pi_s, pstarts, evaluate(penv, lqr_policy(plain, cfg.sigma), pstarts))
    per_seed = []
    for seed in seeds:
        rngs = rng_streams(seed)
        random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, cfg.sigma, rngs["random_init"],
                                                    cfg.random_scale)
        src = sample_traces(senv, pi_s, cfg.n_source, rngs["source_traces"], cfg.source_trace_horizon)
        tgt = sample_traces(env, random_policy, cfg.n_target, rngs["target_traces"], cfg.target_trace_horizon)
        m = learn_mapping(src, tgt, cfg, ssys, tsys, pi_s)
        rec = {"seed": seed, "aligner": m.metadata.get("aligner"),
               "distance_to_oracle": metrics.scalar_distance(m.chi_s, oracle.chi_s),
               "distance_to_oracle_modulo_symmetry": distance_modulo_symmetry(m.chi_s, oracle.chi_s, tsys),
               "chi_s": np.round(m.chi_s, 3).tolist()}
        if m.metadata.get("action_map") is not None:
            Cm = np.asarray(m.metadata["action_map"], dtype=np.float64)
            rec["action_map"] = np.round(Cm, 3).tolist()
            rec["mapped"] = score(env, pi_s.with_theta(mapped_theta(pi_s.theta, m, Cm)), starts, j_star)
        per_seed.append(rec)
    out["aligner"] = cfg.aligner
    out["seeds"] = per_seed
    d = [r["distance_to_oracle"] for r in per_seed]
    out["distance_to_oracle"] = {"median": float(np.median(d)), "max": float(np.max(d)), "n": len(d)} if d else None
    if tsys.name == "quadrotor" and d:
        dm = [r["distance_to_oracle_modulo_symmetry"] for r in per_seed]
        out["distance_to_oracle_modulo_symmetry"] = {"median": float(np.median(dm)), "max": float(np.max(dm)), "n": len(dm)}
    ok = [r["mapped"]["success"] for r in per_seed if "mapped" in r]
    out["aligner_mapped_success"] = {"min": float(min(ok)), "mean": float(np.mean(ok)), "n": len(ok)} if ok else None
    return out


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",") if x]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", default="cp_to_cp_remapped,qr_to_qr_remapped")
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    seeds = _seeds(args.seeds)
    res = {name: one_scenario(name, seeds, args.quick) for name in args.scenarios.split(",")}
    json.dump(res, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
