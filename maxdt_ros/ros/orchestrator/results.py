"""The results of a run: results.json (every learner's history, the summary, the nodes), curves.csv
and curves.png in the run folder."""

from __future__ import annotations

import csv
import json
import os
import time

import numpy as np

from ...core.mapping import procrustes_score

__all__ = ["RunResults"]


class RunResults:
    """The part of :class:`~maxdt_ros.ros.orchestrator.run.Run` that writes what the run produced."""

    def _write_json(self, name: str, data: dict) -> None:
        tmp = self.dir / f"{name}.tmp"
        tmp.write_text(json.dumps(data, indent=1, allow_nan=True))
        os.replace(tmp, self.dir / name)

    def _write_results(self) -> None:
        learners = self._read_learners()
        curves = self._curves(learners)
        summary = self._summary(learners, curves)
        j_star = self._lqr_return()
        if j_star is not None:
            summary["lqr_return"] = j_star
        recoveries = [dict(r, learner=role) for role, L in learners.items() if isinstance(L, dict)
                      for r in L.get("recoveries", [])]
        resumes = self.resumes
        if self.resuming and resumes:
            resumes[-1]["resumed_from"] = {role: L.get("resumed_from") for role, L in learners.items()
                                           if isinstance(L, dict)}
        results = {"name": self.exp.name, "scenario": self.sc.name, "quick": self.exp.quick, "seed": self.exp.seed,
                   "status": self.status, "partial": self.status != "ok", "failure": self.failure,
                   "domain_id": getattr(self, "domain_id", None), "discovery": getattr(self, "discovery", None),
                   "wall_time": time.monotonic() - self.t0, "stop_time": getattr(self, "stop_time", None),
                   "summary": summary, "nodes": self._nodes_table(), "restarts": self.restarts,
                   "rejected_progress": getattr(self, "rejected_progress", 0),
                   "recoveries": recoveries, "resumes": resumes, "graph_nodes": sorted(self.graph_nodes),
                   "bag": str(self.record_dir.relative_to(self.dir)) if self.record_dir else None,
                   "progress": self.progress, "learners": learners}
        self._write_json("results.json", results)
        if curves:
            self._write_curves(curves, j_star)
        if summary:
            self.log("summary: " + ", ".join(f"{k} {v:.5g}" for k, v in summary.items()
                                             if isinstance(v, (int, float)) and v is not None))

    def _read_learners(self) -> dict:
        """Each learner's results file (learners/<role>.json), as far as there is one."""
        learners = {}
        for role in ("source", "target", "baseline"):
            f = self.dir / "learners" / f"{role}.json"
            if f.exists():
                try:
                    learners[role] = json.loads(f.read_text())
                except (OSError, ValueError):
                    learners[role] = {"status": "unreadable"}
        return learners

    def _curves(self, learners: dict) -> dict:
        """The target and baseline learning curves (evaluation returns per iteration)."""
        curves = {}
        for role in ("target", "baseline"):
            if role in learners and "improve" in learners[role]:
                curves[role] = learners[role]["improve"]["eval_returns"]
            elif self.progress[role]:  # external learner: the curve from its progress messages
                curves[role] = [d["eval_return"] for d in self.progress[role]
                                if d["phase"] in ("target", "baseline", "done")]
        return curves

    @staticmethod
    def _summary(learners: dict, curves: dict) -> dict:
        summary = {}
        if curves.get("target"):
            summary["transfer_start"] = curves["target"][0]
            summary["transfer_final"] = curves["target"][-1]
        if curves.get("baseline"):
            summary["baseline_start"] = curves["baseline"][0]
            summary["baseline_final"] = curves["baseline"][-1]
        if "transfer_start" in summary and "baseline_start" in summary:
            summary["jumpstart"] = summary["transfer_start"] - summary["baseline_start"]
        tgt = learners.get("target", {})
        if "mapping" in tgt:
            # None where the aligner has no embedding (dynamics, gw, anchored): valid JSON, not NaN
            summary["procrustes"] = procrustes_score(tgt["mapping"].get("metadata", {}))
        return summary

    def _lqr_return(self) -> float | None:
        """The LQR policy's return on the evaluation starts (the reference line), if there is one."""
        try:
            from ...core.env import InProcessEnv
            from ...core.lqr import lqr_policy
            from ...core.pg import evaluate

            tsys = self.sc.target.build()
            ev = self.sc.evaluation
            starts = tsys.sample_start(np.random.default_rng(ev.seed), ev.starts)
            return evaluate(InProcessEnv(tsys), lqr_policy(tsys, self.sc.transfer.sigma), starts)
        except Exception:  # noqa: BLE001 - the reference is optional (e.g. no LQR solution)
            return None

    def _nodes_table(self) -> dict:
        nodes = {}
        for n in self.plan:
            p = self.procs.get(n.key)
            nodes[n.key] = {"fqn": n.fqn, "external": n.external, "restarts": self.restart_counts.get(n.key, 0),
                            "pid": p.pid if p else None,
                            "exit_code": getattr(self, "exit_codes", {}).get(n.key) if p else None,
                            "stopped_with": p.stop_signal if p else None,
                            "log": str(p.log_path.relative_to(self.dir)) if p and p.log_path else None,
                            "params_file": f"params/{n.key}.yaml"}
        return nodes

    def _write_curves(self, curves: dict, j_star) -> None:
        """curves.csv and curves.png (a plot failure must not lose the results)."""
        n = max(len(c) for c in curves.values())
        with open(self.dir / "curves.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration"] + [f"{r}_eval_return" for r in curves])
            for i in range(n):
                w.writerow([i] + [c[i] if i < len(c) else "" for c in curves.values()])
        try:
            from ...experiments.plots import plot_curves

            labels = {"target": "MAXDT-PG (graph)", "baseline": f"PG from {self.exp.baseline_init} θ (graph)"}
            plot_curves(self.dir / "curves.png",
                        {labels[r]: np.asarray(c, dtype=float)[None, :] for r, c in curves.items() if len(c)},
                        title=f"{self.exp.name}: {self.sc.name}, seed {self.exp.seed}",
                        reference=("LQR", j_star) if j_star is not None else None,
                        ylabel="average reward (Eq. 1)", symlog=True)
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the results
            self.log(f"  (plot failed: {exc})")
