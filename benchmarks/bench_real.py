"""Where the ranking flips: the *_real scenarios and their dev variants, first policies (JSON).

For each task (a ``*_real`` scenario, or a dev variant of one from ``bench_default_row.VARIANTS``)
and each dev seed, the rows ``source_as_is`` (where the dims agree), ``model_lqr``, the default
``transfer`` and ``ideal`` run as in the suite (:func:`maxdt_ros.experiments.suite.run_seed`,
one row after the other). Per row: the first policy's log₁₀ J/J* and success, and the target
episodes that left the safe box before the first policy (falls: counted here on the target
environment's training episodes, in the order they ran, the first ``start_episodes`` of them;
the fixed evaluation starts are not episodes).

    python benchmarks/bench_real.py [--tasks cp_to_cp_real,cp_to_cp_real_delay2] [--seeds 1000-1004] [--full]

Seeds default to 1000-1004 (never the reported 100-109); ``--full``: the scenarios' full configs
(default: their ``quick:`` ones). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_default_row import REAL_VARIANTS, VARIANTS, _seeds  # noqa: E402
from maxdt_ros.core import metrics  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.pg import left_box  # noqa: E402
from maxdt_ros.experiments import suite  # noqa: E402

REAL = ("cp_to_cp_real", "qr_to_qr_real", "3cp_to_3cp_real", "sm_to_cp_real")


class CountingEnv(InProcessEnv):
    """An in-process env that records, per training episode (a reset row that is not one of the
    fixed evaluation starts), whether it left the safe box."""

    created: list["CountingEnv"] = []
    eval_rows: set = set()

    def __init__(self, system):
        super().__init__(system)
        self.falls: list[bool] = []
        self._rows = None
        CountingEnv.created.append(self)

    def reset(self, initial_states):
        y = super().reset(initial_states)
        s = self.system.check_states(initial_states)
        self._rows = [i for i, r in enumerate(s) if r.tobytes() not in CountingEnv.eval_rows]
        self._left = left_box(self.system, y[self._rows, None, :])[:, 0]
        self._base = len(self.falls)
        self.falls.extend(bool(x) for x in self._left)
        return y

    def step(self, actions):
        y = super().step(actions)
        if self._rows:
            self._left |= left_box(self.system, y[self._rows, None, :])[:, 0]
            self.falls[self._base:] = [bool(x) for x in self._left]
        return y


def run_task(label: str, scenario: str, overrides: dict | None, seeds: list[int], quick: bool) -> dict:
    sc = suite.load_scenario(scenario, quick=quick, overrides=overrides)
    pi_s, _ = suite.source_policy(sc, log=lambda *a: None)
    t0 = time.perf_counter()
    _, ref = suite.reference(sc, log=lambda *a: print(label, *a, file=sys.stderr, flush=True))
    print(f"{label}: J* {ref.get('j')} ({ref.get('start')}; {time.perf_counter() - t0:.0f} s)", file=sys.stderr,
          flush=True)
    rows = (["source_as_is"] if sc.same_dims() else []) + ["model_lqr", suite.DEFAULT_ROW, "ideal"]
    tsys = sc.target.build()
    ev = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    CountingEnv.eval_rows = {r.tobytes() for r in ev}
    per: dict[str, list[dict]] = {r: [] for r in rows}
    orig = suite.InProcessEnv
    for seed in seeds:
        t1 = time.perf_counter()
        CountingEnv.created = []
        suite.InProcessEnv = CountingEnv
        try:
            out = suite.run_seed(sc, seed, pi_s, rows, lockstep=False)
        finally:
            suite.InProcessEnv = orig
        # run_seed's creation order: the J* probe, then (target, source) per row in row order
        targets = CountingEnv.created[1::2]
        assert len(targets) == len(rows) and all(e.system.name == tsys.name for e in targets)
        js = out["j_star"]
        for r, env in zip(rows, targets):
            rec = out["rows"][r]
            i = rec["episodes"].index(rec["start_episodes"])
            per[r].append({"lcr0": float(metrics.log_cost_ratio(rec["curve"][i], js)), "success0": rec["success"][0],
                           "falls_to_first": int(sum(env.falls[:rec["start_episodes"]])),
                           "start_episodes": rec["start_episodes"], "failed": r in out["failures"],
                           "selected": (rec.get("selection") or {})})
        print(f"{label} seed {seed}: {time.perf_counter() - t1:.0f} s " + " ".join(
            f"{r}={per[r][-1]['lcr0']:.2f}/{per[r][-1]['success0']:.2f}/{per[r][-1]['falls_to_first']}" for r in rows),
            file=sys.stderr, flush=True)
    summary = {"j_star": ref, "rows": {}}
    for r, xs in per.items():
        summary["rows"][r] = {
            "lcr0": metrics.mean_ci([x["lcr0"] for x in xs]), "success0": metrics.mean_ci([x["success0"] for x in xs]),
            "falls_to_first": metrics.mean_ci([x["falls_to_first"] for x in xs]),
            "start_episodes": int(max(x["start_episodes"] for x in xs)), "failed": int(sum(x["failed"] for x in xs)),
            "per_seed": xs}
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(REAL + REAL_VARIANTS))
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--full", action="store_true", help="the full configs (default: the quick ones)")
    args = ap.parse_args()
    seeds = _seeds(args.seeds)
    if any(100 <= s <= 109 for s in seeds):
        ap.error("seeds 100-109 are the reported ones: choose nothing on them (use 1000+)")
    out = {"seeds": seeds, "quick": not args.full, "tasks": {}}
    t0 = time.perf_counter()
    for label in [t for t in args.tasks.split(",") if t]:
        if label in VARIANTS:
            scenario, over = VARIANTS[label]
        else:
            scenario, over = label, None
        out["tasks"][label] = run_task(label, scenario, over, seeds, not args.full)
    out["wall_time"] = time.perf_counter() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
