"""One orchestrated run: prepare its folder, start the nodes, follow their progress in the graph,
stop everything and write the results (see the package docstring)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np

from .experiment import FINISHING, GraphExperiment, _plain, load_graph_experiment, load_resume, scenario_dict
from .plan import plan_nodes, write_params_file
from .processes import NodeFailed, NodeProcesses, Stop, StopSignals
from .results import RunResults

__all__ = ["Run", "run_experiment", "EXIT_OK", "EXIT_FAILED", "EXIT_CONFIG", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


class Run(NodeProcesses, RunResults):
    """One orchestrated run (see the module docstring). ``resume_dir``: continue that run."""

    def __init__(self, exp: GraphExperiment, sc, source_path: Path, out: Path, log=print, *,
                 resume_dir: Path | None = None, record: bool = False, hold: bool = False) -> None:
        from ...experiments.rundir import run_dir

        self.exp, self.sc, self.log = exp, sc, log
        if record:
            exp.record = True  # kept in config.yaml, so a resumed run records too
        self.resuming = resume_dir is not None
        self.dir = Path(resume_dir).resolve() if self.resuming else run_dir(out, exp.name).resolve()
        self.t0 = time.monotonic()
        self.procs: dict = {}
        self.status = "running"
        self.failure: str | None = None
        self.progress: dict[str, list[dict]] = {"source": [], "target": [], "baseline": [], "control": []}
        self.done_roles: set[str] = set()
        self.claim = None
        self.restarts: list[dict] = []
        self.restart_counts: dict[str, int] = {}
        self.graph_nodes: set[str] = set()
        self.previous: dict = {}
        if self.resuming:
            self._load_previous()
        # one entry per resume, kept even if this orchestrator dies (results.json is written at the start)
        self.resumes = list(self.previous.get("resumes", []))
        if self.resuming:
            self.resumes.append({"previous_status": self.previous.get("status", "unknown (no results.json)"),
                                 "previous_wall_time": self.previous.get("wall_time")})
        else:
            self._write_configs(source_path)
        self.record_dir = None
        if exp.record:
            self.record_dir = self.dir / "bag"
            i = 1
            while self.record_dir.exists():
                self.record_dir = self.dir / f"bag.resume{i}"
                i += 1
        self.hold = hold
        self.plan = plan_nodes(exp, sc, self.dir, resume=self.resuming, record_dir=self.record_dir, hold=hold)
        self.nodes_by_key = {n.key: n for n in self.plan}
        for node in self.plan:
            write_params_file(self.dir / "params" / f"{node.key}.yaml", node)
        for sub in ("logs", "learners", "checkpoints"):
            (self.dir / sub).mkdir(exist_ok=True)

    def _load_previous(self) -> None:
        """Resuming: the previous results.json and the progress so far (from progress.jsonl, the
        log that survives a killed orchestrator)."""
        try:
            self.previous = json.loads((self.dir / "results.json").read_text())
        except (OSError, ValueError):
            self.previous = {}
        try:
            lines = (self.dir / "progress.jsonl").read_text().splitlines()
        except OSError:
            lines = []
        for line in lines:
            try:
                d = json.loads(line)
            except ValueError:  # a line cut short by a kill
                continue
            role = d.pop("learner", d.get("role"))
            if d.get("phase") != "done" and role in self.progress and not any(
                    x["phase"] == d["phase"] and x["iteration"] == d["iteration"] for x in self.progress[role]):
                self.progress[role].append(d)

    def _write_configs(self, source_path: Path) -> None:
        """A new run: the experiment and the resolved scenario it runs, into the run folder."""
        import yaml

        exp = self.exp
        (self.dir / "config.yaml").write_text(
            f"# graph experiment {source_path}\n" + yaml.safe_dump(_plain(exp), sort_keys=False))
        (self.dir / "scenario.yaml").write_text(
            f"# scenario {exp.scenario}{' (quick)' if exp.quick else ''} with the experiment's overrides\n"
            + yaml.safe_dump(scenario_dict(self.sc), sort_keys=False))

    def execute(self) -> int:
        if self.resuming and self.previous.get("status") == "ok":
            self.log(f"{self.dir}: the run finished (status ok): nothing to resume")
            return EXIT_OK
        self.env = self._environment()
        self._announce()
        self.signals = StopSignals()
        prev_term = signal.signal(signal.SIGTERM, self.signals.handler)
        # installed explicitly: a process started by a non-interactive shell's `&` inherits SIGINT as
        # SIG_IGN, and Python then never raises KeyboardInterrupt (the run would ignore every Ctrl-C)
        prev_int = signal.signal(signal.SIGINT, self.signals.handler)
        ctx = None
        rc = EXIT_FAILED
        try:
            import rclpy
            from rclpy.signals import SignalHandlerOptions

            # the orchestrator's own node first, so its progress subscriptions exist when the nodes start
            ctx = rclpy.Context()
            rclpy.init(context=ctx, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
            self._open(ctx)
            self.signals.check()
            self._start_nodes()
            self._follow()
            self.status = "ok"
            rc = EXIT_OK
            if self.hold:
                self._hold()
        except (KeyboardInterrupt, Stop) as exc:
            self.status = "interrupted"
            self.failure = "interrupted" + (" (SIGTERM)" if isinstance(exc, Stop) else " (SIGINT)")
            self.log("interrupted: stopping the nodes")
            rc = EXIT_INTERRUPTED
        except NodeFailed as exc:
            self.status = "failed"
            self.failure = str(exc)
            self.log(f"FAILED: {exc}")
            rc = EXIT_FAILED
        finally:
            self._clean_up(ctx, prev_term, prev_int)
        self.log(f"{self.status}: {self.dir} ({time.monotonic() - self.t0:.1f} s)")
        return rc

    def _announce(self) -> None:
        """A first results.json (what is left if this process is killed) and the run's one-line header."""
        self._write_json("results.json", {  # replaced at the end
            "name": self.exp.name, "scenario": self.sc.name, "seed": self.exp.seed, "status": "running",
            "partial": True, "domain_id": self.domain_id, "resumes": self.resumes, "progress": self.progress})
        self.log(f"{'resume' if self.resuming else 'run'} {self.exp.name}: scenario {self.sc.name}"
                 f"{' (quick)' if self.exp.quick else ''}, seed {self.exp.seed}, ROS_DOMAIN_ID {self.domain_id} "
                 f"({self.domain_reason}), "
                 f"discovery {self.discovery}" + (f", static peers {self.env['ROS_STATIC_PEERS']}"
                                                  if self.exp.hosts else "")
                 + f"; writing {self.dir}")

    def _start_nodes(self) -> None:
        """Every local node as its own process; for an external one, the command to run on its host."""
        for node in self.plan:
            self.signals.check()
            if node.external:
                self.log(f"  {node.key}: external, waiting for {node.fqn}; on its host run:\n"
                         f"    {self._external_hint(node)}")
                continue
            proc = self._start(node)
            self.log(f"  {node.key}: started {node.fqn} (pid {proc.pid})")

    def _clean_up(self, ctx, prev_term, prev_int) -> None:
        """Stop every node, close the orchestrator's own node, write the results; release the domain,
        put the environment and the signal handlers back."""
        # a second Ctrl-C (or a SIGTERM) must not cut the clean-up short; the children still get
        # SIGINT -> SIGTERM -> SIGKILL on their timers
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            t_stop = time.monotonic()
            self._stop_all()
            self.stop_time = time.monotonic() - t_stop
            self._close()
            if ctx is not None:
                import rclpy

                try:
                    rclpy.try_shutdown(context=ctx)
                except Exception:  # noqa: BLE001
                    pass
            self._write_results()
        finally:
            if self.claim is not None:
                self.claim.release()
            for k, v in getattr(self, "_saved_env", {}).items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
            signal.signal(signal.SIGTERM, prev_term)
            signal.signal(signal.SIGINT, prev_int)

    _ROLES = {"source_learner": "source", "target_learner": "target", "baseline_learner": "baseline",
              "control_learner": "control"}

    def _open(self, ctx) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from maxdt_interfaces.msg import LearningProgress

        from .. import qos
        from ..convert import progress_to_dict

        self._node = rclpy.create_node("orchestrator", context=ctx, start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=ctx)
        self._executor.add_node(self._node)
        for n in self.plan:
            if n.key in self._ROLES:
                role = self._ROLES[n.key]
                self._node.create_subscription(LearningProgress, f"{n.namespace}/progress",
                                               lambda m, r=role: self._take_progress(r, m, progress_to_dict),
                                               qos.PROGRESS)

    def _close(self) -> None:
        ex, node = getattr(self, "_executor", None), getattr(self, "_node", None)
        self._executor = self._node = None
        try:
            if ex is not None:
                ex.shutdown(timeout_sec=1.0)
            if node is not None:
                node.destroy_node()
        except Exception:  # noqa: BLE001 - context already gone
            pass

    def _look_at_graph(self) -> set[str]:
        names = {(ns.rstrip("/") + "/" + name) for name, ns in self._node.get_node_names_and_namespaces()}
        self.graph_nodes |= names
        return names

    def _follow(self) -> None:
        executor, roles = self._executor, self._ROLES
        finished: set[str] = set()
        # 1. every node in the graph
        deadline = time.monotonic() + self.exp.timeouts.startup
        wanted = {n.fqn: n.key for n in self.plan}
        seen: set[str] = set()
        while True:
            self.signals.check()
            seen |= self._look_at_graph()
            self._check_children(finished)
            # a learner that already finished (exit 0) was up, even if this node never saw it
            missing = [f"{k} ({f})" for f, k in wanted.items() if f not in seen and k not in finished]
            if not missing:
                break
            if time.monotonic() > deadline:
                ext = [f"{self.nodes_by_key[k].key} ({f})" for f, k in wanted.items()
                       if f not in seen and self.nodes_by_key[k].external]
                raise NodeFailed(f"nodes not in the graph after {self.exp.timeouts.startup:g} s: "
                                  f"{', '.join(missing)}" + (
                                      f" (external nodes must be started elsewhere, on ROS_DOMAIN_ID {self.domain_id} "
                                      f"with discovery that reaches this host; never seen: {', '.join(ext)})"
                                      if ext else ""))
            executor.spin_once(timeout_sec=0.1)
        self.log(f"all {len(wanted)} nodes up after {time.monotonic() - self.t0:.1f} s")
        # 2. until the target (and baseline) learners are done
        need = {roles[n.key] for n in self.plan if n.key in FINISHING}
        deadline = time.monotonic() + self.exp.timeouts.run
        next_look = time.monotonic() + 1.0
        while True:
            executor.spin_once(timeout_sec=0.2)
            self.signals.check()
            self._check_children(finished)
            if time.monotonic() > next_look:
                self._look_at_graph()
                next_look = time.monotonic() + 1.0
            local_done = {roles[k] for k in finished}
            if need <= (self.done_roles | local_done) and all(
                    self.procs[k].returncode == 0 or (self.hold and k in self.done_keys())
                    for k in self.procs if k in FINISHING):
                break
            if time.monotonic() > deadline:
                raise NodeFailed(f"the run did not finish within timeouts.run = {self.exp.timeouts.run:g} s "
                                  f"(waiting for {', '.join(sorted(need - self.done_roles - local_done))})")

    def done_keys(self) -> set[str]:
        """The learners' node keys whose ``done`` progress arrived."""
        return {k for k, r in self._ROLES.items() if r in self.done_roles}

    def _hold(self) -> None:
        """``--hold``: keep the finished graph up (the learners linger) for ``ros2 node/topic/param``
        until Ctrl-C or SIGTERM, watching that no node fails meanwhile."""
        self.log(f"holding the graph up for inspection: ROS_DOMAIN_ID={self.domain_id} "
                 f"ROS_AUTOMATIC_DISCOVERY_RANGE={self.discovery}; Ctrl-C to stop it (results are written then)")
        finished: set[str] = set()
        try:
            while True:
                self._executor.spin_once(timeout_sec=0.5)
                self.signals.check()
                self._check_children(finished)
        except (KeyboardInterrupt, Stop):
            self.log("stopping the held graph")

    def progress_totals(self, role: str) -> dict:
        """The phases a learner of ``role`` reports, with each one's total iterations (from the
        scenario): a progress message with another phase or total is not that learner's."""
        from ..rows import resolve_row

        sp = self.sc.source_policy
        cfg = resolve_row(self.sc, "control" if role == "control" else self.exp.row).cfg  # the learner's row
        if role == "source":
            out = {"done": 1}
            if sp.method != "lqr":
                out["source"] = sp.pg.iterations * max(len(sp.horizons), 1)
            return out
        if role in ("target", "control"):
            return {"transfer_init": cfg.init.iterations * len(cfg.init_horizons or (1,)),
                    "target": cfg.improve.iterations, "done": cfg.improve.iterations}
        return {"baseline": cfg.improve.iterations, "done": cfg.improve.iterations}

    def _take_progress(self, role: str, msg, to_dict) -> None:
        """A progress message of the learner ``role``, checked (:func:`~maxdt_ros.ros.convert.
        progress_to_dict` with the role and its phases' totals): anything else on the topic (another
        role, phase or total, an iteration out of range, a 100 kB string) is dropped and counted in
        ``rejected_progress`` (the first few are logged), so results.json and progress.jsonl hold only
        what the learners sent, at most one entry per (phase, iteration)."""
        from ..convert import ConversionError

        try:
            # the control learner is a target learner (of the control row)
            d = to_dict(msg, expect={"role": "target" if role == "control" else role,
                                     "totals": self.progress_totals(role)})
        except ConversionError as exc:
            self.rejected_progress = getattr(self, "rejected_progress", 0) + 1
            if self.rejected_progress <= 3:
                self.log(f"  [{role:8s}] ignored a progress message: {str(exc)[:200]}"
                         + (" (further ones are counted, not logged)" if self.rejected_progress == 3 else ""))
            return
        self._on_progress(role, d)

    def _on_progress(self, role: str, d: dict) -> None:
        # a repeated iteration (a resumed or restarted learner) is kept once: de-duplicated on (phase, iteration)
        if any(x["phase"] == d["phase"] and x["iteration"] == d["iteration"] for x in self.progress[role]):
            return
        self.progress[role].append(d)
        with open(self.dir / "progress.jsonl", "a") as f:  # survives this process being killed
            f.write(json.dumps({"learner": role, **d}) + "\n")
        if d["phase"] == "done":
            self.done_roles.add(role)
            self.log(f"  [{role:8s}] done" + (f": eval return {d['eval_return']:.5g}" if np.isfinite(d["eval_return"])
                                              else ""))
            return
        ev = f", eval {d['eval_return']:.5g}" if np.isfinite(d["eval_return"]) else ""
        self.log(f"  [{role:8s}] {d['phase']:13s} {d['iteration']:4d}/{d['total_iterations']:<4d} mean return "
                 f"{d['mean_return']:.5g}{ev}  ({d['wall_time']:.1f} s)")


def run_experiment(config: str | None, out: str | Path = "runs", seed: int | None = None, log=print, *,
                   resume: str | Path | None = None, record: bool = False,
                   hold: bool = False, prog: str = "maxdt run") -> tuple[int, Path | None]:
    """Run one graph experiment (or, with ``resume``, continue the run in that folder); returns
    (exit code, run folder). ``prog`` starts its error lines (``maxdt run``, ``orchestrator``)."""
    from ...core.config import ConfigError

    try:
        if resume is not None:
            exp, sc, path = load_resume(resume, seed)
        else:
            exp, sc, path = load_graph_experiment(config, seed)
    except ConfigError as exc:
        log(f"{prog}: error: {exc}")
        return EXIT_CONFIG, None
    try:
        run = Run(exp, sc, path, Path(out), log=log, resume_dir=Path(resume) if resume is not None else None,
                  record=record, hold=hold)
    except OSError as exc:
        where = f"--resume {resume}" if resume is not None else f"--out {out}"
        log(f"{prog}: error: {where}: cannot create the run folder: {exc.strerror or exc}"
            + (f" ({exc.filename})" if exc.filename else ""))
        return EXIT_CONFIG, None
    return run.execute(), run.dir
