"""Learner node: policy gradient (and Algorithm 1) over simulator nodes, with the core's code.

Roles (parameter ``role``):

``source``
    Gets π*_S the way the scenario says (``source_policy.method``: ``pg`` trains it by policy
    gradient *through the source simulator*, ``lqr`` computes it; ``source_policy_cache: true``
    takes a ``pg`` π*_S from the in-process suite's cache, same key, and writes it there after
    training where it was not; the results file says which in ``source_policy.from``: ``cache``,
    ``trained`` or ``lqr``), publishes it on ``policy``
    (latched), samples the n_S optimal source traces (stream ``source_traces``) and publishes them
    on ``trajectories``.
``target``
    Algorithm 1 as the row ``row`` configures it (:mod:`maxdt_ros.ros.rows`: the suite's
    ``row_config``; empty: the scenario's transfer block): draws the random target policy
    (``random_init``), samples n_T random target traces (``target_traces``; not where χ_S is
    given: ``alignment_traces: false``) and publishes them on ``trajectories``; waits for χ_S on
    ``mapping_topic`` (or loads ``mapping_file``) and for π*_S on ``source_policy_topic``; runs
    lines 3-8 (:func:`~maxdt_ros.core.transfer.initial_target_policy`: the row's start, method
    (track, fit, fit_track, none) and candidates, the alignment traces for ``fit``'s target model,
    the source simulator for the reflections only where they are needed) and lines 9-11 (policy
    gradient on the target reward). The results file has the target episodes by phase
    (``episodes``) and the selection.
``baseline``
    Policy gradient on the target from the random (or zero) initial policy, same budget.

Every random number comes from :func:`maxdt_ros.core.transfer.rng_streams` (``seed``) in the
order the in-process :func:`~maxdt_ros.core.transfer.run_maxdt` and the experiment suite use, so
the graph gives the in-process numbers. Outputs (relative to the namespace): ``trajectories``
(TrajectoryBatch: the alignment traces), ``rollouts`` (TrajectoryBatch: the rollouts every update
learned from, role ``<role>/<phase>``, published once the iteration is complete), ``policy``
(PolicyParameters, latched, after every update), ``progress`` (LearningProgress, one per
iteration), ``~/status`` (JSON, latched: phase, simulators' round trips, recoveries) and, with
``results_file``, a JSON file with the whole history (θ sequence, returns, ...).

Parallel workers: ``simulators`` (and ``source_simulators``) list K simulator namespaces; each
batch of rollouts is split over them in a fixed order (:class:`~maxdt_ros.core.env.SplitEnv`), so
the numbers do not depend on K.

Faults: a simulator lost during a rollout (no answer within ``step_timeout``, or restarted) costs
that rollout: it is discarded and repeated from its start states with the generator restored
(:func:`maxdt_ros.core.pg.rollout`), up to ``max_retries`` times in a row. With
``checkpoint_file`` the learner writes, after every iteration (after publishing it), everything
needed to continue: the finished phases' results, the policy-gradient state of the current phase
and its generator state. ``resume: true`` continues from that file (the alignment traces, the
random initial policy and the start states come from their own seeded streams and are drawn
again, identically); the run ends with the uninterrupted run's numbers. The source role's
policy-gradient training of π*_S (``train_source_policy``, every stage of its horizon curriculum)
checkpoints and resumes per iteration too.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import String

from maxdt_interfaces.msg import LearningProgress, PolicyParameters, TrajectoryBatch

from ...core.env import SplitEnv
from ...core.pg import PGResult, policy_gradient
from .. import qos
from ..convert import policy_to_msg, progress_to_msg, trajectories_to_msg
from ..params import ParameterError, check_parameters, declare_and_read, expand_path, help_text
from ..ros_env import RosEnv
from ..waitset import Waiter
from . import BackgroundSpin, critical, run_node, signal_received, status_publisher
from .learner_params import DEFAULT_SIMULATOR, NODE_NAME, PARAMETERS, SUMMARY
from .learner_roles import ROLES


CHECKPOINT_VERSION = 1


def load_scenario_from_params(p: dict):
    import yaml

    from ...core.config import ConfigError
    from ...experiments.suite import load_scenario

    overrides = p.get("overrides_mapping") or None  # a mapping in a params file (LearnerNode._overrides_mapping)
    if overrides is None and p["overrides"].strip():
        try:
            overrides = yaml.safe_load(p["overrides"])
        except yaml.YAMLError as exc:
            raise ParameterError(f"parameter 'overrides': malformed YAML: {exc}") from None
        if not isinstance(overrides, dict):
            raise ParameterError(f"parameter 'overrides' = {p['overrides']!r}: expected a YAML mapping")
    try:
        return load_scenario(p["scenario"], quick=p["quick"], overrides=overrides)
    except ConfigError as exc:
        raise ParameterError(f"parameter 'scenario' = {p['scenario']!r}: {exc}") from None


def _refuse_other_runs_files(p: dict) -> None:
    """A learner that does not resume never writes over an existing results or checkpoint file:
    another run's (a reloaded `ros2 param dump` of an orchestrated learner names that run's files)."""
    if p["resume"]:
        return
    for key, what in (("results_file", "results"), ("checkpoint_file", "checkpoint")):
        if p[key] and os.path.exists(p[key]):
            raise ParameterError(f"parameter '{key}' = {p[key]!r}: exists already (another run's {what}, never "
                                 f"overwritten by a learner that does not resume): name a new file ({{time}} and "
                                 f"{{pid}} are replaced in results_file), or set resume: true to continue that run")


def _write_json(path: str, data: dict) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=True))
    os.replace(tmp, p)


class LearnerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p = declare_and_read(self, PARAMETERS)
        p["overrides_mapping"] = self._overrides_mapping(p["overrides"])
        check_parameters(self)
        # {role}, {time}, {pid}, {node}: one params file, a results file per run and user
        p["results_file"] = expand_path(p["results_file"], node=self.get_fully_qualified_name(), role=p["role"])
        _refuse_other_runs_files(p)
        self.p = p
        self.role = p["role"]
        self.sc = load_scenario_from_params(p)
        self.cfg = self._row_config(p)
        self.sim_ns = p["simulator"] or DEFAULT_SIMULATOR[self.role]
        self.t0 = time.monotonic()
        self.phase = "starting"
        self.envs: list = []
        self.results: dict = {"role": self.role, "seed": p["seed"], "scenario": self.sc.name,
                              "quick": p["quick"], "node": self.get_fully_qualified_name(), "status": "running"}
        # the alignment traces: the source role, and a target that samples them (not one given chi_S,
        # alignment_traces: false, as the graph's control learner): no topic is advertised that stays silent
        publishes_traces = self.role == "source" or (self.role == "target" and p["alignment_traces"])
        self._traj_pub = self.create_publisher(TrajectoryBatch, "trajectories", qos.TRAJECTORIES) \
            if publishes_traces else None
        self._rollouts_pub = self.create_publisher(TrajectoryBatch, "rollouts", qos.ROLLOUTS)
        self.sim_namespaces = [n for n in (p["simulators"] or []) if n.strip()] or [self.sim_ns]
        self.source_namespaces = [n for n in (p["source_simulators"] or []) if n.strip()] or \
            [p["source_simulator"]]
        self.checkpoint = self._load_checkpoint() if p["resume"] else None
        self._ck: dict = {"version": CHECKPOINT_VERSION, "role": self.role, "seed": p["seed"],
                          "scenario": self.sc.name, "scenario_digest": self._scenario_digest(),
                          "completed": {}, "current": None}
        if self.checkpoint is not None:
            self._ck["completed"] = dict(self.checkpoint.get("completed", {}))
            self._ck["current"] = self.checkpoint.get("current")
            self.results["resumed_from"] = {"phase": (self.checkpoint.get("current") or {}).get("phase"),
                                            "completed": sorted(self._ck["completed"]),
                                            "iterations": self._checkpoint_iterations()}
        self._policy_pub = self.create_publisher(PolicyParameters, "policy", qos.POLICY)  # the last 100 kept
        self._progress_pub = self.create_publisher(LearningProgress, "progress", qos.PROGRESS)
        self._diag_pub = status_publisher(self)
        self.task = ROLES[self.role](self)  # what this role does (learner_roles); the target role subscribes here
        self._spin = None  # the executor thread of run()
        self._held = None  # an open critical section (publish, then checkpoint) of the tracking phase
        self._kept_finished = False  # (see _keep_finished_results)
        self._publish_diagnostics()
        self.get_logger().info(f"role {self.role}, scenario {self.sc.name}{' (quick)' if p['quick'] else ''}, "
                               f"seed {p['seed']}, simulator{'s' if len(self.sim_namespaces) > 1 else ''} "
                               f"{', '.join(self.sim_namespaces)}"
                               + (f"; results to {p['results_file']}" if p["results_file"] else "")
                               + (f"; resuming from {p['checkpoint_file']} ({self.results['resumed_from']})"
                                  if self.checkpoint is not None else ""))

    def _row_config(self, p: dict):
        """The transfer config of the row this learner runs (``row``; ros/rows.py, one definition
        with the suite's); the scenario's transfer block where ``row`` is empty."""
        from ..rows import resolve_row

        try:
            return resolve_row(self.sc, p["row"]).cfg
        except ValueError as exc:
            raise ParameterError(f"parameter 'row' = {p['row']!r}: {exc}") from None

    def _overrides_mapping(self, text: str) -> dict:
        """``overrides`` given as a mapping in a params file (``overrides: {transfer: {m: 5}}``,
        which rcl hands over as ``overrides.transfer.m``): declared, and nested again; {} if none.
        The string form (``-p 'overrides:="{transfer: {m: 5}}"'``) and a mapping are not both allowed."""
        from rcl_interfaces.msg import ParameterDescriptor

        given = getattr(self, "_parameter_overrides", None) or {}
        mapping: dict = {}
        for name in sorted(k for k in given if k.startswith("overrides.")):
            desc = ParameterDescriptor(description="a key of the overrides mapping", read_only=True,
                                       dynamic_typing=True)
            value = self.declare_parameter(name, given[name].value, desc).value
            *path, leaf = name.split(".")[1:]
            d = mapping
            for part in path:
                d = d.setdefault(part, {})
            d[leaf] = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
        if mapping and text.strip():
            raise ParameterError(f"parameter 'overrides': given both as a string ({text!r}) and as a mapping "
                                 f"({mapping}); give one")
        return mapping

    # ------------------------------------------------------------- checkpoints

    def _scenario_digest(self) -> str:
        import hashlib
        from dataclasses import asdict

        return hashlib.sha256(json.dumps(asdict(self.sc), sort_keys=True, default=str).encode()).hexdigest()[:16]

    def _load_checkpoint(self) -> dict | None:
        path = self.p["checkpoint_file"]
        if not path:
            raise ParameterError("parameter 'resume' = True needs 'checkpoint_file'")
        if not os.path.exists(path):
            self.get_logger().info(f"resume: no checkpoint {path} yet: starting from the beginning")
            return None
        try:
            ck = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ParameterError(f"parameter 'checkpoint_file' = {path!r}: unreadable checkpoint: {exc}") from None
        want = {"version": CHECKPOINT_VERSION, "role": self.role, "seed": self.p["seed"],
                "scenario_digest": self._scenario_digest()}
        for key, value in want.items():
            if ck.get(key) != value:
                raise ParameterError(f"parameter 'checkpoint_file' = {path!r}: the checkpoint has {key} = "
                                     f"{ck.get(key)!r}, this learner {value!r} (another run's checkpoint?)")
        return ck

    def _checkpoint_iterations(self) -> int:
        cur = (self.checkpoint or {}).get("current") or {}
        st = cur.get("state") or {}
        if "stage" in st:
            return sum(len(d["mean_returns"]) for d in st["done"]) + len(st["current"]["mean_returns"])
        return len(st.get("mean_returns", []))

    def _resume_state(self, phase: str):
        """The checkpointed state of ``phase`` if the learner resumes inside it, else None."""
        cur = (self.checkpoint or {}).get("current") or {}
        return cur if cur.get("phase") == phase else None

    def _save_checkpoint(self, phase: str | None = None, state=None, rng=None) -> None:
        if not self.p["checkpoint_file"]:
            return
        self._ck["current"] = None if phase is None else {
            "phase": phase, "state": state, "rng": None if rng is None else rng.bit_generator.state}
        self._ck["wall"] = time.time()
        self._ck["recoveries"] = self._recoveries()
        _write_json(self.p["checkpoint_file"], self._ck)

    def _init_checkpoint(self, state: dict, rng) -> None:
        # called right after the iteration's callback published it, inside its critical section
        section, self._held = self._held, None
        try:
            self._save_checkpoint("transfer_init", state, rng)
        finally:
            if section is not None:
                section.__exit__(None, None, None)

    def _complete(self, key: str, value) -> None:
        """A phase's result is final: in the checkpoint from now on."""
        self._ck["completed"][key] = value
        self._save_checkpoint()

    def _restore_rng(self, rng, state: dict | None) -> None:
        if state is not None and state.get("rng") is not None:
            rng.bit_generator.state = state["rng"]

    # ------------------------------------------------------------- outputs

    def _publish_diagnostics(self, **extra) -> None:
        d = {"node": self.get_fully_qualified_name(), "role": self.role, "phase": self.phase,
             "wall_time": time.monotonic() - self.t0,
             "envs": {e.simulator: dict(e.stats) for e in self.envs}, "recoveries": self._recoveries(), **extra}
        self._diag_pub.publish(String(data=json.dumps(d)))

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self.get_logger().info(f"phase: {phase}")
        self._publish_diagnostics()

    def _progress(self, phase: str, iteration: int, total: int, mean: float, std: float, ev: float) -> None:
        msg = progress_to_msg(role=self.role, phase=phase, iteration=iteration, total_iterations=total,
                              mean_return=mean, std_return=std, eval_return=ev,
                              wall_time=time.monotonic() - self.t0, stamp=self.get_clock().now().to_msg())
        self._progress_pub.publish(msg)

    def _recoveries(self) -> list:
        """Every lost rollout of this run, those before a resume included (from the checkpoint)."""
        before = list((self.checkpoint or {}).get("recoveries", []))
        return before + [dict(r, simulator=e.simulator) for e in self.envs for r in getattr(e, "recoveries", [])]

    def _pg_callback(self, phase: str, total: int, offset: int = 0, rng=None, checkpoint: bool = True,
                     hold: bool = False):
        """Per iteration: publish progress, policy and rollouts, then (``checkpoint``) save the
        PG state with ``rng``'s state. Iterations are numbered from 1 across a phase's stages.
        ``hold``: leave the critical section open for the checkpoint hook that follows
        (:meth:`_init_checkpoint`)."""
        system = self.sc.source.system if self.role == "source" else self.sc.target.system
        domain = "source" if self.role == "source" else "target"
        counter = {"n": offset}

        def cb(it, res) -> None:
            counter["n"] += 1
            i = counter["n"]
            ev = res.eval_returns[-1] if res.eval_returns else float("nan")
            # publish the finished iteration, then checkpoint it, with SIGINT/SIGTERM held back in
            # between: an interrupted learner has published exactly the iterations it checkpointed
            section = critical()
            section.__enter__()
            try:
                if self.p["publish_rollouts"] and res.rollouts is not None:
                    key = {"domain": domain, "system": system, "role": f"{self.role}/{phase}", "iteration": i}
                    self._rollouts_pub.publish(trajectories_to_msg(res.rollouts, **key,
                                                                   stamp=self.get_clock().now().to_msg()))
                    self._keep_last_rollouts(res.rollouts, key)
                self._progress(phase, i, total, res.mean_returns[-1], res.std_returns[-1], ev)
                self._policy_pub.publish(policy_to_msg(res.policy, system=system, role=self.role, iteration=i,
                                                       stamp=self.get_clock().now().to_msg()))
                if checkpoint:
                    self._save_checkpoint(phase, res.checkpoint(), rng)
            except BaseException:
                section.__exit__(None, None, None)
                raise
            if hold:
                self._held = section
            else:
                section.__exit__(None, None, None)
            self.get_logger().info(f"{phase} iteration {i}/{total}: mean return "
                                   f"{res.mean_returns[-1]:.5g}" + (f", eval {ev:.5g}" if res.eval_returns else ""))
        return cb

    def _publish_traces(self, ro, system, domain: str, role: str) -> None:
        msg = trajectories_to_msg(ro, domain=domain, system=system.name, role=role,
                                  state_names=list(system.state_names), iteration=0,
                                  stamp=self.get_clock().now().to_msg())
        self._traj_pub.publish(msg)
        self.get_logger().info(f"published {ro.n} {role} traces (H={ro.horizon}) on {self._traj_pub.topic_name}")

    def _env(self, namespaces, system):
        """One RosEnv per simulator namespace (ready); with several, a SplitEnv over them."""
        envs = []
        for ns in ([namespaces] if isinstance(namespaces, str) else namespaces):
            env = RosEnv(self, ns, system, timeout=self.p["step_timeout"],
                         connect_timeout=self.p["connect_timeout"], max_retries=self.p["max_retries"])
            self.envs.append(env)
            envs.append(env)
        for env in envs:
            env.wait_ready()
        return envs[0] if len(envs) == 1 else SplitEnv(envs)

    def _eval_starts(self, system) -> np.ndarray | None:
        if not self.p["evaluate"]:
            return None
        ev = self.sc.evaluation
        return system.sample_start(np.random.default_rng(ev.seed), ev.starts)

    def _wait_latched(self, sub, msg_type, what: str, accept=None):
        waiter = Waiter(self.context, subscriptions=[sub])
        timeout = self.p["mapping_timeout"] or math.inf
        deadline = time.monotonic() + timeout
        try:
            while True:
                taken = sub.handle.take_message(msg_type, False)
                if taken is not None:
                    if accept is None or accept(taken[0]):
                        return taken[0]
                    continue
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {what} on {sub.topic_name} within {timeout:g} s")
                # a waiting node says what it waits for (WARN, throttled)
                self.get_logger().warning(
                    f"waiting for {what} on {sub.topic_name} ({sub.get_publisher_count()} publisher(s) so far)",
                    throttle_duration_sec=10.0, skip_first=True)
                waiter.wait(min(left, 5.0))
        finally:
            waiter.destroy()

    def _policy_gradient(self, phase: str, env, policy, pg_cfg, rng, eval_starts):
        """policy_gradient with a checkpoint after every iteration, resumed from one if there is."""
        state = self._resume_state(phase)
        resume = None
        if state is not None:
            self._restore_rng(rng, state)
            resume = PGResult.from_checkpoint(state["state"])
            self.get_logger().info(f"resume: {phase} from iteration {resume.iterations_done}")
        return policy_gradient(env, policy, pg_cfg, rng, eval_starts=eval_starts, resume=resume,
                               callback=self._pg_callback(phase, pg_cfg.iterations,
                                                          resume.iterations_done if resume else 0, rng=rng))

    def _final(self, res, phase: str, total: int, system: str) -> None:
        self._ck["completed"]["final"] = {"result": res.checkpoint(), "phase": phase, "total": total,
                                          "system": system}
        ev = res.eval_returns[-1] if res.eval_returns else float("nan")
        # stamped: a controller orders a role's policies by stamp (its iterations restart with each phase)
        self._policy_pub.publish(policy_to_msg(res.policy, system=system, role=self.role, iteration=total,
                                               stamp=self.get_clock().now().to_msg()))
        self._progress("done", total, total, res.mean_returns[-1] if res.mean_returns else float("nan"),
                       res.std_returns[-1] if res.std_returns else float("nan"), ev)

    def _keep_last_rollouts(self, ro, key: dict) -> None:
        """The last published rollouts beside the checkpoint: a resumed learner publishes them
        again, in case they were in flight when it stopped (receivers de-duplicate on the key)."""
        if not self.p["checkpoint_file"]:
            return
        path = self.p["checkpoint_file"] + ".rollouts.npz"
        tmp = path + ".tmp"
        with open(tmp, "wb") as f:
            np.savez(f, states=ro.states, actions=ro.actions, rewards=ro.rewards)
        os.replace(tmp, path)
        self._ck["last_rollouts"] = dict(key, file=path)

    def _republish_last_rollouts(self) -> None:
        last = (self.checkpoint or {}).get("last_rollouts")
        if not last or not self.p["publish_rollouts"]:
            return
        try:
            with np.load(last["file"]) as z:
                from ...core.pg import Rollouts

                ro = Rollouts(z["states"], z["actions"], z["rewards"])
        except (OSError, KeyError, ValueError) as exc:
            self.get_logger().warning(f"resume: could not read the last rollouts {last['file']}: {exc}")
            return
        key = {k: last[k] for k in ("domain", "system", "role", "iteration")}
        self._rollouts_pub.publish(trajectories_to_msg(ro, **key, stamp=self.get_clock().now().to_msg()))
        self._ck["last_rollouts"] = last
        self.get_logger().info(f"resume: published the last checkpointed rollouts again ({key['role']}, iteration "
                               f"{key['iteration']})")

    def _flush_publishers(self, seconds: float) -> None:
        """Wait (bounded) until every reliable reader acknowledged what was published: what this
        learner published before it stops reaches the orchestrator and a recorder."""
        deadline = time.monotonic() + seconds
        for pub in (p for p in (self._rollouts_pub, self._progress_pub, self._policy_pub, self._traj_pub) if p):
            try:
                pub.wait_for_all_acked(_duration(max(0.0, deadline - time.monotonic())))
            except Exception:  # noqa: BLE001 - the context may be gone
                return

    @staticmethod
    def _iterations_in(cur: dict) -> int:
        st = cur.get("state") or {}
        if "stage" in st:
            return sum(len(d["mean_returns"]) for d in st["done"]) + len(st["current"]["mean_returns"])
        return len(st.get("mean_returns", []))

    def _republish_progress(self) -> None:
        """Resumed: the progress of the checkpointed iterations again (an orchestrator that was
        killed may have missed the last ones; receivers de-duplicate on (phase, iteration))."""
        if self.checkpoint is None:
            return
        cur = self.checkpoint.get("current") or {}
        histories = []
        init = (self._ck["completed"].get("init") or {}).get("init")
        if init is not None:
            histories.append(("transfer_init", init, False))
        if cur.get("phase") == "transfer_init":
            st = cur["state"]
            merged = {"mean_returns": [], "std_returns": []}
            for d in list(st["done"]) + [st["current"]]:
                merged["mean_returns"] += d["mean_returns"]
                merged["std_returns"] += d["std_returns"]
            histories.append(("transfer_init", merged, False))
        elif cur.get("phase") in ("target", "baseline"):
            histories.append((cur["phase"], cur["state"], True))
        totals = {"transfer_init": self.cfg.init.iterations * len(self.cfg.init_horizons or (1,)),
                  "target": self.cfg.improve.iterations, "baseline": self.cfg.improve.iterations}
        for phase, h, with_eval in histories:
            ev = h.get("eval_returns", []) if with_eval else []
            for it, (mean, std) in enumerate(zip(h["mean_returns"], h["std_returns"])):
                self._progress(phase, it + 1, totals[phase], mean, std, ev[it] if it < len(ev) else float("nan"))

    def _keep_finished_results(self) -> None:
        """Resumed after the work was done: the results as its results file holds them (this run's
        ``resumed_from`` and ``node`` on top), read once, so that whatever this run saves, even when
        interrupted before it replays anything, keeps them."""
        if self._kept_finished:
            return
        self._kept_finished = True
        try:
            prev = json.loads(Path(self.p["results_file"]).read_text()) if self.p["results_file"] else {}
        except (OSError, ValueError):
            prev = {}
        keep = {k: self.results[k] for k in ("resumed_from", "node") if k in self.results}
        self.results.update({k: v for k, v in prev.items() if k not in ("status", "error", "wall_time")})
        self.results.update(keep)

    def _replay_final(self, final: dict) -> None:
        """Resumed after the work was done: the results as they were, the final messages again."""
        self.get_logger().info("resume: this learner had finished; publishing its final policy and progress")
        self._keep_finished_results()
        self._final(PGResult.from_checkpoint(final["result"]), final["phase"], final["total"], final["system"])

    # ------------------------------------------------------------- run

    def run(self) -> int:
        final = self._ck["completed"].get("final") if self.role != "source" else None
        try:
            # a signal here waits for the section's end, inside the try: an interrupted resume then
            # saves its results (a SIGINT right after start-up had left a finished learner's
            # results file untouched, status 'done'), and a finished learner's results file keeps
            # them (a CI run: 'improve' was gone)
            with critical():
                self._spin = BackgroundSpin(self)
                if final is not None:
                    self._keep_finished_results()
            self._wait_for_followers()
            self._republish_progress()
            self._republish_last_rollouts()
            if final is not None:
                self._replay_final(final)
            else:
                self.task.run()
        except BaseException as exc:
            if self._held is not None:
                self._held, held = None, self._held
                held.depth, held.pending = 0, None
            sig = signal_received()
            interrupted = isinstance(exc, KeyboardInterrupt) or sig is not None
            self.results["status"] = "interrupted" if interrupted else "failed"
            self.results["error"] = f"{type(exc).__name__}: {exc}" if isinstance(exc, KeyboardInterrupt) or \
                not interrupted else f"KeyboardInterrupt: {sig} (surfaced as {type(exc).__name__}: {exc})"
            self.results["recoveries"] = self._recoveries()
            self._save()
            cur = self._ck.get("current") or {}
            log = self.get_logger().info if interrupted else self.get_logger().error
            log(f"{self.results['status']} ({self.results['error']}); checkpointed: "
                                   f"{sorted(self._ck['completed'])}" + (
                                       f", {cur.get('phase')} after {self._iterations_in(cur)} iterations"
                                       if cur else ""))
            self._flush_publishers(1.0)
            raise
        self.results["status"] = "done"
        self.results["wall_time"] = time.monotonic() - self.t0
        self.results["envs"] = {e.simulator: dict(e.stats) for e in self.envs}
        self.results["recoveries"] = self._recoveries()
        self._save()
        self._ck["completed"]["done"] = True
        self._save_checkpoint()
        if self.role == "source":
            self._progress("done", 1, 1, float("nan"), float("nan"), float("nan"))
        self._set_phase("done")
        self.get_logger().info(f"done in {self.results['wall_time']:.1f} s")
        self._flush_publishers(2.0)  # the last messages reach who follows them
        if self.p["linger"]:
            waiter = Waiter(self.context)
            try:
                while True:
                    waiter.wait(3600.0)
            finally:
                waiter.destroy()
        return 0

    def _wait_for_followers(self) -> None:
        """Before any work: the orchestrator on ``progress`` and (recording) the recorder on
        ``rollouts``, so that everything published reaches them."""
        wants = [(self._progress_pub, self.p["progress_subscribers"]),
                 (self._rollouts_pub, self.p["rollouts_subscribers"])]
        wants = [(pub, n) for pub, n in wants if n]
        if not wants:
            return
        waiter = Waiter(self.context)
        deadline = time.monotonic() + self.p["connect_timeout"]
        try:
            for pub, want in wants:
                while pub.get_subscription_count() < want:
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"{want} subscriber(s) of {pub.topic_name} did not appear within "
                                           f"{self.p['connect_timeout']:g} s")
                    waiter.wait(0.02)  # graph changes wake no wait set: poll the graph
        finally:
            waiter.destroy()

    def _save(self) -> None:
        if self.p["results_file"]:
            _write_json(self.p["results_file"], self.results)

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []
        if self._spin is not None:
            self._spin.stop()
            self._spin = None


def _duration(seconds: float):
    return Duration(nanoseconds=int(seconds * 1e9))


def main(args=None) -> int:
    return run_node(LearnerNode, args, prog="learner", deferred_signals=True,
                    help_text=lambda: help_text("learner", SUMMARY, PARAMETERS, __doc__.split("\n\n", 1)[1]))


if __name__ == "__main__":
    import sys

    sys.exit(main())
