"""The results of a run: results.json (every learner's history, the summary, the nodes), curves.csv
and curves.png (each learner row's evaluation return against the target episodes it spent, as the
suite counts them) in the run folder."""

from __future__ import annotations

import csv
import json
import os
import time

import numpy as np

from ...core.mapping import procrustes_score
from ...core.policy import LinearGaussianPolicy

__all__ = ["RunResults"]


class RunResults:
    """The part of :class:`~maxdt_ros.ros.orchestrator.run.Run` that writes what the run produced."""

    def _write_json(self, name: str, data: dict) -> None:
        tmp = self.dir / f"{name}.tmp"
        tmp.write_text(json.dumps(data, indent=1, allow_nan=True))
        os.replace(tmp, self.dir / name)

    def _write_results(self) -> None:
        learners = self._read_learners()
        j_star = self._lqr_return()
        curves = self._curves(learners)
        summary = self._summary(learners, curves, j_star)
        recoveries = [dict(r, learner=role) for role, L in learners.items() if isinstance(L, dict)
                      for r in L.get("recoveries", [])]
        resumes = self.resumes
        if self.resuming and resumes:
            resumes[-1]["resumed_from"] = {role: L.get("resumed_from") for role, L in learners.items()
                                           if isinstance(L, dict)}
        results = {"name": self.exp.name, "scenario": self.sc.name, "quick": self.exp.quick, "seed": self.exp.seed,
                   "row": self.exp.row, "status": self.status, "partial": self.status != "ok", "failure": self.failure,
                   "domain_id": getattr(self, "domain_id", None), "discovery": getattr(self, "discovery", None),
                   "wall_time": time.monotonic() - self.t0, "stop_time": getattr(self, "stop_time", None),
                   "summary": summary, "nodes": self._nodes_table(), "restarts": self.restarts,
                   "rejected_progress": getattr(self, "rejected_progress", 0),
                   "recoveries": recoveries, "resumes": resumes, "graph_nodes": sorted(self.graph_nodes),
                   "bag": str(self.record_dir.relative_to(self.dir)) if self.record_dir else None,
                   "source_policy": self._source_policy_origin(learners),
                   "progress": self.progress, "learners": learners}
        self._write_json("results.json", results)
        origin = results["source_policy"]
        if origin.get("from"):
            self.log("pi*_S: " + {"cache": f"from the cache {origin.get('cache_file')} (no source training)",
                                  "lqr": "LQR (no source training)"}.get(
                origin["from"], "trained through the source simulator" + (
                    f", written to the cache {origin['cache_file']}" if origin.get("cache_written") else "")))
        if curves:
            self._write_curves(curves, j_star)
        if summary:
            self.log("summary: " + ", ".join(f"{k} {v:.5g}" for k, v in summary.items()
                                             if isinstance(v, (int, float)) and v is not None))
            for role, r in summary.get("rows", {}).items():
                self.log(f"  {role:8s} ({r['label']}): first policy after {r['start_episodes']} target episodes "
                         f"J = {r['start']:.4g}" + (f" ({r['start'] / j_star:.3g} x J*)" if j_star else "")
                         + (f", success {r['success'][0]:.2f}" if r.get("success") else "")
                         + f"; 2 J* {'after ' + format(r['episodes_to_2x'], '.0f') if r['reached_2x'] else 'not reached in ' + format(r['budget_episodes'], 'd')}"
                         + " target episodes")

    @staticmethod
    def _source_policy_origin(learners: dict) -> dict:
        """Where the run's π*_S came from (the source learner's ``source_policy``): ``from``
        (``cache``, ``trained``, ``lqr``), the cache file and whether it was written; {} if unknown."""
        L = learners.get("source")
        sp = L.get("source_policy") if isinstance(L, dict) else None
        if not isinstance(sp, dict):
            return {}
        return {k: sp[k] for k in ("method", "from", "cache_file", "cache_written", "return") if k in sp}

    def _read_learners(self) -> dict:
        """Each learner's results file (learners/<role>.json), as far as there is one."""
        learners = {}
        for role in ("source", "target", "baseline", "control"):
            f = self.dir / "learners" / f"{role}.json"
            if f.exists():
                try:
                    learners[role] = json.loads(f.read_text())
                except (OSError, ValueError):
                    learners[role] = {"status": "unreadable"}
        return learners

    def _curves(self, learners: dict) -> dict:
        """The learning curves of the target, baseline and control learners: {role: {"episodes",
        "returns"}}, evaluation returns against the *target episodes* spent before each policy (the
        alignment traces, line 8's rollouts and the selection, then z_T per improvement iteration),
        as the suite counts them."""
        curves = {}
        for role in ("target", "baseline", "control"):
            L = learners.get(role)
            if isinstance(L, dict) and "improve" in L:
                returns = L["improve"]["eval_returns"]
            elif self.progress[role]:  # external learner: the curve from its progress messages
                L = {}
                returns = [d["eval_return"] for d in self.progress[role]
                           if d["phase"] in ("target", "baseline", "done")]
            else:
                continue
            cfg = self.sc.transfer
            spent = L.get("episodes") or {}
            start = int(sum(v for k, v in spent.items() if k != "improve"))
            z = cfg.improve.rollouts
            curves[role] = {"episodes": [start + z * i for i in range(len(returns))], "returns": list(returns),
                            "start_episodes": start}
        return curves

    def _learner_episodes(self, role: str) -> dict | None:
        L = self._read_learners().get(role)
        return L.get("episodes") if isinstance(L, dict) else None

    def _row_label(self, role: str) -> str:
        if role == "baseline":
            return f"PG from θ = 0" if self.exp.baseline_init == "zero" else "PG from the random θ"
        if role == "control":
            return "control (Alg. 1, χ_S = 0)"
        row = self.exp.row or f"{self.sc.transfer.aligner['name']} (the scenario's transfer block)"
        return "default transfer" if row == "transfer" else f"MAXDT-PG, row {row}"

    def _summary(self, learners: dict, curves: dict, j_star) -> dict:
        """Per learner row: its first and last J, the target episodes before its first policy and
        in all, episodes to 2·J* (censored at the budget), the success of its first and last policy;
        the paired differences in episodes to 2·J* (> 0: the transfer saves episodes)."""
        from ...core import metrics

        summary: dict = {}
        if j_star is not None:
            summary["lqr_return"] = j_star
        rows = {}
        for role, c in curves.items():
            if not c["returns"]:
                continue
            r = {"label": self._row_label(role), "start": c["returns"][0], "final": c["returns"][-1],
                 "start_episodes": c["start_episodes"], "budget_episodes": c["episodes"][-1]}
            if j_star is not None:
                e, ok = metrics.episodes_to_threshold(c["episodes"], c["returns"], 2.0 * j_star)
                r.update(episodes_to_2x=e, reached_2x=ok)
            else:
                r.update(episodes_to_2x=None, reached_2x=False)
            L = learners.get(role) or {}
            r["success"] = self._success(L)
            if role in ("target", "control"):
                r["episodes_by_phase"] = L.get("episodes")
                if L.get("selection"):
                    r["selection"] = L["selection"]
            rows[role] = r
        summary["rows"] = rows
        for role in ("target", "baseline", "control"):
            if role in rows:
                summary[f"{role}_start"] = rows[role]["start"]
                summary[f"{role}_final"] = rows[role]["final"]
        t = rows.get("target")
        if t is not None and t.get("episodes_to_2x") is not None:
            for other in ("baseline", "control"):
                if other in rows:
                    # episodes to 2·J*: the other row minus the transfer (> 0: the transfer saves them);
                    # "at_least" where the other row never reached 2·J* (censored at its budget)
                    summary[f"episodes_saved_vs_{other}"] = {
                        "episodes": rows[other]["episodes_to_2x"] - t["episodes_to_2x"],
                        "at_least": not rows[other]["reached_2x"], "transfer_reached": t["reached_2x"]}
        tgt = learners.get("target", {})
        if "mapping" in tgt:
            # None where the aligner has no embedding (dynamics, gw, anchored): valid JSON, not NaN
            summary["procrustes"] = procrustes_score(tgt["mapping"].get("metadata", {}))
        return summary

    def _success(self, L: dict) -> list | None:
        """The success (metrics.success) of a learner's first and last policy on the evaluation
        starts: deterministic rollouts in-process, a reference like the LQR line."""
        try:
            from ...core.env import InProcessEnv
            from ...core.metrics import success
            from ...core.pg import rollout

            imp = L["improve"]
            thetas = [imp["thetas"][0], imp["theta"]]
            tsys = self.sc.target.build()
            ev = self.sc.evaluation
            starts = tsys.sample_start(np.random.default_rng(ev.seed), ev.starts)
            env = InProcessEnv(tsys)
            out = []
            for th in thetas:
                pol = LinearGaussianPolicy(np.asarray(th, dtype=float), np.full(tsys.action_dim, self.sc.transfer.sigma))
                with np.errstate(over="ignore", invalid="ignore"):
                    out.append(float(success(tsys, rollout(env, pol, starts, None, None)).mean()))  # true states
            return out
        except Exception:  # noqa: BLE001 - optional (an external learner's results are not here)
            return None

    def _lqr_return(self) -> float | None:
        """The LQR policy's return on the evaluation starts (the reference line), if there is one."""
        try:
            from ...core.env import InProcessEnv
            from ...core.lqr import lqr_policy
            from ...core.pg import evaluate

            tsys = self.sc.target.build()
            ev = self.sc.evaluation
            starts = tsys.sample_start(np.random.default_rng(ev.seed), ev.starts)
            star = lqr_policy(tsys, self.sc.transfer.sigma)
            if getattr(tsys, "conditions", None) is not None:  # a bench: the suite's cached J* policy
                from ...experiments.suite import reference

                star = reference(self.sc, tsys, log=lambda *a: None)[0]
            return evaluate(InProcessEnv(tsys), star, starts)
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
        """curves.csv (per improvement iteration, each row's target episodes and evaluation return)
        and curves.png, the returns against target episodes (a plot failure must not lose the results)."""
        n = max(len(c["returns"]) for c in curves.values())
        with open(self.dir / "curves.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration"] + [f"{r}_{col}" for r in curves for col in ("target_episodes", "eval_return")])
            for i in range(n):
                w.writerow([i] + [x for c in curves.values() for x in (
                    (c["episodes"][i], c["returns"][i]) if i < len(c["returns"]) else ("", ""))])
        try:
            from ...experiments.plots import _pyplot, plot_curves, save_figure

            order = [r for r in ("control", "baseline", "target") if r in curves and curves[r]["returns"]]
            labels = {r: self._row_label(r) for r in order}
            fig, ax = _pyplot().subplots(figsize=(7.2, 4.6), dpi=110)
            plot_curves(None, {labels[r]: np.asarray(curves[r]["returns"], dtype=float)[None, :] for r in order},
                        x={labels[r]: curves[r]["episodes"] for r in order}, ax=ax,
                        title=f"{self.exp.name}: {self.sc.name}, seed {self.exp.seed}, as a ROS 2 graph",
                        reference=("LQR J*", j_star) if j_star is not None else None,
                        threshold=("2 J*", 2.0 * j_star) if j_star is not None else None,
                        xlabel="target episodes (alignment traces, line 8, selection, then z_T per iteration)",
                        ylabel="J on the evaluation starts (0 is best)", symlog=True, mark_start=True)
            for r in order:  # what each row spent before its first policy
                c = curves[r]
                spent = {k: v for k, v in ((self._learner_episodes(r) or {}).items()) if k != "improve" and v}
                names = {"traces": "alignment-trace", "line8": "line-8", "select": "selection"}
                text = " + ".join(f"{v} {names.get(k, k)}" for k, v in spent.items()) + " episodes" if spent else \
                    "no episodes"
                ratio = f"{c['returns'][0] / j_star:.3g} J* " if j_star else ""
                ax.annotate(f"{ratio}after {text}", (c["episodes"][0], c["returns"][0]),
                            textcoords="offset points", xytext=(6, 6), fontsize=7)
            ax.legend(fontsize=8, loc="center right")
            save_figure(fig, self.dir / "curves.png")
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the results
            self.log(f"  (plot failed: {exc})")
