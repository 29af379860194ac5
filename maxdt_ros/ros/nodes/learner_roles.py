"""The learner node's three roles, one class each, over the node's shared machinery.

:class:`~maxdt_ros.ros.nodes.learner.LearnerNode` holds what every role needs (parameters, the
scenario, publishers, simulator environments, checkpoints, progress); a role says what the node
does with it (``run()``): train π*_S and publish its traces (:class:`SourceRole`), run Algorithm 1
(:class:`TargetRole`), or run policy gradient from a random or zero policy (:class:`BaselineRole`).
See the node module's docstring for what each role publishes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from maxdt_interfaces.msg import InterStateMapping as MappingMsg, PolicyParameters

from ...core.mapping import procrustes_text
from ...core.pg import PGResult, evaluate
from ...core.policy import LinearGaussianPolicy
from ...core.source_policy import train_source_policy
from ...core.transfer import initial_target_policy, rng_streams, sample_traces, trace_policy, trace_sigma
from .. import qos
from ..convert import msg_to_mapping, msg_to_policy, policy_to_msg
from ..waitset import ManualCallbackGroup

__all__ = ["Role", "SourceRole", "TargetRole", "BaselineRole", "ROLES", "pg_dict", "source_policy_cache_file"]


def source_policy_cache_file(sc) -> Path:
    """The file in which the in-process suite caches the scenario's π*_S.

    The directory and the key are :func:`maxdt_ros.experiments.suite.source_policy`'s (a hash of
    the source task and the ``source_policy`` settings), so a policy this learner writes there is
    the one the suite loads for the scenario, and the other way round.

    Parameters
    ----------
    sc : Scenario
        The scenario (its ``source`` task and ``source_policy`` settings).

    Returns
    -------
    Path
        ``<cache>/source_policies/<system>-<key>.npz`` (it may not exist).
    """
    from ...experiments.suite import source_policy_path

    return source_policy_path(sc)[0]


def pg_dict(res) -> dict:
    """A PGResult as the results file holds it."""
    return {
        "thetas": [np.asarray(t).tolist() for t in res.thetas],
        "mean_returns": list(res.mean_returns),
        "std_returns": list(res.std_returns),
        "eval_returns": list(res.eval_returns),
        "wall_time": res.wall_time,
        "theta": res.policy.theta.tolist(),
    }


def _noop(_msg) -> None:
    pass


def _policy_from(d: dict) -> LinearGaussianPolicy:
    """A policy saved as {"theta", "sigma", "features"} (checkpoints, results)."""
    return LinearGaussianPolicy(np.asarray(d["theta"]), np.asarray(d["sigma"]), d.get("features", "state_bias"))


class Role:
    """The small base: the node, its scenario and transfer config, its results and checkpoint."""

    name = ""

    def __init__(self, node) -> None:
        self.node = node
        self.sc, self.cfg, self.p = node.sc, node.cfg, node.p
        self.log = node.get_logger()

    @property
    def results(self) -> dict:
        return self.node.results

    @property
    def completed(self) -> dict:
        return self.node._ck["completed"]

    def run(self) -> None:
        raise NotImplementedError


class SourceRole(Role):
    """π*_S the way the scenario says (trained through the source simulator, or LQR; with
    ``source_policy_cache``, from the suite's cache where it is there), published latched as role
    ``source_optimal``; then the n_S optimal source traces on ``trajectories``."""

    name = "source"

    def run(self) -> None:
        node, sp = self.node, self.sc.source_policy
        system = self.sc.source.build()
        env = node._env(node.sim_namespaces, system)
        done = self.completed.get("source_policy")
        if done is not None:  # resumed: π*_S is known
            pol = _policy_from(done)
            self.results["source_policy"] = done
            self.log.info("resume: pi*_S from the checkpoint")
        else:
            use_cache = self.p["source_policy_cache"] and sp.method != "lqr"
            pol = self._from_cache(system) if use_cache else None
            if pol is None:
                pol = self._train(env, system)
                if use_cache:
                    self._write_cache(pol)
        # role "source_optimal" marks the final π*_S (the per-iteration ones have role "source")
        iterations = len(self.results["source_policy"].get("stages", [])) * sp.pg.iterations
        node._policy_pub.publish(policy_to_msg(pol, system=system.name, role="source_optimal",
                                               iteration=iterations, stamp=node.get_clock().now().to_msg()))
        node._set_phase("traces")
        rngs = rng_streams(self.p["seed"])
        src = sample_traces(env, pol, self.cfg.n_source, rngs["source_traces"], self.cfg.source_trace_horizon)
        node._publish_traces(src, system, "source", "source_optimal")
        self.results["traces"] = {"n": src.n, "horizon": src.horizon, "states_sum": float(src.states.sum())}
        node._complete("traces", self.results["traces"])

    def _from_cache(self, system) -> LinearGaussianPolicy | None:
        """π*_S from the suite's cache (``source_policy_cache``), or None where there is none that
        fits (the learner then trains it). No source rollout: the return is evaluated in-process,
        as the suite reports it."""
        sc, sp = self.sc, self.sc.source_policy
        path = source_policy_cache_file(sc)
        if not path.is_file():
            self.log.info(f"pi*_S: not in the cache ({path}): training it through the source simulator")
            return None
        try:
            with np.load(path) as z:
                theta = np.array(z["theta"], dtype=np.float64)
            want = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, sp.sigma).theta.shape
            if theta.shape != want or not np.all(np.isfinite(theta)):
                raise ValueError(f"theta {theta.shape}, expected finite {want}")
        except Exception as exc:  # noqa: BLE001 - a broken cache file costs a training, never the run
            self.log.warning(f"pi*_S: the cache file {path} is unusable ({exc}): training it again")
            return None
        pol = LinearGaussianPolicy(theta, sp.sigma)
        rec = {"method": sp.method, "theta": pol.theta.tolist(), "sigma": pol.sigma.tolist(),
               "features": pol.features, "stages": [], "from": "cache", "cache_file": str(path)}
        if self.p["evaluate"]:
            from ...core.env import InProcessEnv

            rec["return"] = evaluate(InProcessEnv(system), pol, system.sample_start(
                np.random.default_rng(sc.evaluation.seed + 1), sc.evaluation.starts))
        self.results["source_policy"] = rec
        self.node._complete("source_policy", rec)
        self.log.info(f"pi*_S from the cache {path} (no source training)")
        return pol

    def _write_cache(self, pol: LinearGaussianPolicy) -> None:
        """The trained π*_S into the suite's cache, atomically (a failure is logged, not fatal)."""
        path = source_policy_cache_file(self.sc)
        rec = self.results["source_policy"]
        rec["cache_file"] = str(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
            np.savez(tmp, theta=pol.theta)
            os.replace(tmp, path)
            rec["cache_written"] = True
            self.log.info(f"pi*_S written to the cache {path}")
        except OSError as exc:
            rec["cache_written"] = False
            self.log.warning(f"pi*_S: could not write the cache file {path}: {exc}")
        self.node._complete("source_policy", rec)

    def _train(self, env, system) -> LinearGaussianPolicy:
        """train_source_policy, every stage's PG state and the generator checkpointed per iteration."""
        node, sc, sp = self.node, self.sc, self.sc.source_policy
        node._set_phase("source")
        stages = max(len(sp.horizons), 1)
        total = sp.pg.iterations * stages
        rng = np.random.default_rng(sp.seed)
        resume, done_stages = [], {}
        state = node._resume_state("source") if sp.method != "lqr" else None
        if state is not None:
            node._restore_rng(rng, state)
            resume = [PGResult.from_checkpoint(d) for d in state["state"]["stages"]]
            done_stages = {i: d for i, d in enumerate(state["state"]["stages"])}
            self.log.info(f"resume: pi*_S training from stage {len(resume)}/{stages}, iteration "
                          f"{resume[-1].iterations_done}/{sp.pg.iterations}")
        pg_cb = {i: node._pg_callback("source", total, i * sp.pg.iterations +
                                      (resume[i].iterations_done if i < len(resume) else 0), checkpoint=False,
                                      hold=True)
                 for i in range(stages)}

        def on_iteration(stage, it, res):
            pg_cb[stage](it, res)  # publishes; leaves the critical section open for the checkpoint
            done_stages[stage] = res.checkpoint()
            section, node._held = node._held, None
            try:
                node._save_checkpoint("source", {"stages": [done_stages[i] for i in range(stage + 1)]}, rng)
            finally:
                if section is not None:
                    section.__exit__(None, None, None)

        pol, results = train_source_policy(env, sp, callback=on_iteration, rng=rng, resume=resume)
        self.results["source_policy"] = {"method": sp.method, "theta": pol.theta.tolist(),
                                         "sigma": pol.sigma.tolist(), "features": pol.features,
                                         "stages": [pg_dict(r) for r in results],
                                         "from": "lqr" if sp.method == "lqr" else "trained"}
        if self.p["evaluate"]:  # as the suite reports it: on the evaluation seed + 1
            self.results["source_policy"]["return"] = evaluate(env, pol, system.sample_start(
                np.random.default_rng(sc.evaluation.seed + 1), sc.evaluation.starts))
        node._complete("source_policy", self.results["source_policy"])
        return pol


class TargetRole(Role):
    """Algorithm 1: random target traces out (lines 1-2 happen in the alignment node), χ_S and π*_S
    in (latched), lines 3-8 driving the source simulator for the reflections, lines 9-11 on the
    target reward."""

    name = "target"

    def __init__(self, node) -> None:
        super().__init__(node)
        manual = ManualCallbackGroup()
        self.mapping_sub = node.create_subscription(MappingMsg, self.p["mapping_topic"], _noop, qos.LATCHED,
                                                    callback_group=manual)
        self.policy_sub = node.create_subscription(PolicyParameters, self.p["source_policy_topic"], _noop,
                                                   qos.LATCHED, callback_group=manual)

    def run(self) -> None:
        node, cfg = self.node, self.cfg
        tsys, ssys = self.sc.target.build(), self.sc.source.build()
        tenv = node._env(node.sim_namespaces, tsys)
        rngs = rng_streams(self.p["seed"])
        random_policy = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma),
                                                    rngs["random_init"], cfg.random_scale)
        # the alignment traces: drawn again on resume (their own stream), so the alignment node
        # and a recorder of the resumed run get them too; none where χ_S is given (as in-process)
        tgt = None
        if self.p["alignment_traces"]:
            node._set_phase("traces")
            tgt = sample_traces(tenv, trace_policy(cfg, tsys, random_policy), cfg.n_target, rngs["target_traces"],
                                cfg.target_trace_horizon)
            node._publish_traces(tgt, tsys, "target", "target_random")
            self.results["traces"] = {"n": tgt.n, "horizon": tgt.horizon, "states_sum": float(tgt.states.sum())}
        self.results["row"] = self.p["row"]
        self.results["episodes"] = {"traces": tgt.n if tgt is not None else 0}
        mapping, pi_s = self._mapping_and_source_policy(ssys, tsys)
        # connected on first use: a row whose line 8 needs no source rollout (zero-shot, χ_S = 0)
        # never drives the source simulator
        senv = _LazyEnv(lambda: node._env(node.source_namespaces, ssys), ssys)
        starts = tsys.sample_start(rngs["start_states"], cfg.m)
        self.results["start_states"] = starts.tolist()
        eval_starts = node._eval_starts(tsys)
        with np.errstate(over="ignore", invalid="ignore"):
            theta0 = self._initialise(tenv, senv, tsys, pi_s, mapping, random_policy, rngs, starts, tgt)
            node._set_phase("target")
            improved = node._policy_gradient("target", tenv, theta0, cfg.improve, rngs["improve"], eval_starts)
        self.results["improve"] = pg_dict(improved)
        self.results["episodes"]["improve"] = cfg.improve.rollouts * cfg.improve.iterations
        node._final(improved, "target", cfg.improve.iterations, tsys.name)

    def _mapping_and_source_policy(self, ssys, tsys):
        """χ_S and π*_S: from the checkpoint when resumed, else waited for on their latched topics."""
        node, completed = self.node, self.completed
        if "mapping" in completed:
            from ...core.mapping import InterStateMapping

            mapping = InterStateMapping.from_dict(completed["mapping"])
            pi_s = _policy_from(completed["source_policy"])
            self.log.info("resume: chi_S and pi*_S from the checkpoint")
        else:
            node._set_phase("waiting_mapping")
            if self.p["mapping_file"]:  # given (the graph's control learner): no alignment node
                from ...core.mapping import InterStateMapping

                mapping = InterStateMapping.load(self.p["mapping_file"])
                if (mapping.target_dim, mapping.source_dim) != (tsys.state_dim, ssys.state_dim):
                    raise ValueError(f"mapping_file {self.p['mapping_file']}: chi_S is {mapping.target_dim}x"
                                     f"{mapping.source_dim}, expected {tsys.state_dim}x{ssys.state_dim}")
            else:
                mapping = msg_to_mapping(node._wait_latched(
                    self.mapping_sub, MappingMsg, "inter-state mapping",
                    accept=lambda m: self._mapping_fits(m, ssys, tsys)))
            pi_s = msg_to_policy(node._wait_latched(self.policy_sub, PolicyParameters, "source policy",
                                                    accept=lambda m: self._policy_fits(m, ssys)))
            self.log.info(f"got chi_S ({mapping.target_dim}x{mapping.source_dim}, "
                          f"{procrustes_text(mapping.metadata)}) and pi*_S")
            completed["source_policy"] = {"theta": pi_s.theta.tolist(), "sigma": pi_s.sigma.tolist(),
                                          "features": pi_s.features}
            node._complete("mapping", mapping.to_dict())
        self.results["mapping"] = mapping.to_dict()
        self.results["source_policy"] = completed["source_policy"]
        return mapping, pi_s

    def _initialise(self, tenv, senv, tsys, pi_s, mapping, random_policy, rngs, starts, tgt) -> LinearGaussianPolicy:
        """Lines 3-8 (θ_T⁽⁰⁾) as the row configures them (:func:`~maxdt_ros.core.transfer.
        initial_target_policy`: start, method, candidates; the alignment traces ``tgt`` let ``fit``
        fit a target model), the tracking part checkpointed per iteration; a failed initialisation
        learns from the random policy, as the suite does."""
        node, cfg = self.node, self.cfg
        keys = ("init", "reflected_sum", "selection")
        if "init" in self.completed:
            init = self.completed["init"]
            self.results.update({k: init[k] for k in keys if k in init})
            self.results["episodes"].update(init.get("episodes", {}))
            self.results["failure"] = init["failure"]
            theta0 = LinearGaussianPolicy(np.asarray(init["theta0"]), random_policy.sigma, random_policy.features)
            self.results["theta0"] = theta0.theta.tolist()
            return theta0
        node._set_phase("transfer_init")
        failure = None
        stages = len(cfg.init_horizons or (tsys.horizon,))
        state = node._resume_state("transfer_init")
        node._restore_rng(rngs["init"], state)
        resume = state["state"] if state else None
        offset = node._checkpoint_iterations() if state else 0
        episodes = {}
        try:
            theta0, init_hist, reflected, episodes, selection = initial_target_policy(
                tenv, senv, pi_s, mapping, random_policy, cfg, rngs["init"], starts, target_traces=tgt,
                reflected=_null_reflection(mapping, starts, tsys) if cfg.init_method != "none" else None,
                callback=node._pg_callback("transfer_init", cfg.init.iterations * stages, offset, checkpoint=False,
                                           hold=True),
                resume=resume, checkpoint=lambda st: node._init_checkpoint(st, rngs["init"]))
            self.results["init"] = pg_dict(init_hist)
            self.results["reflected_sum"] = None if reflected is None else float(np.sum(reflected))
            if selection:
                self.results["selection"] = selection
        except ValueError as exc:
            # as the suite: a transfer that cannot produce θ_T⁽⁰⁾ learns from the random policy
            failure = str(exc)
            self.log.error(f"transfer initialisation failed: {exc}; learning from the random initial policy")
            theta0 = random_policy
        self.results["episodes"].update(episodes)
        node._complete("init", {**{k: self.results.get(k) for k in keys}, "episodes": episodes,
                                "failure": failure, "theta0": theta0.theta.tolist()})
        if self.completed["init"]["init"] is None:
            del self.completed["init"]["init"]
        self.results["failure"] = failure
        self.results["theta0"] = theta0.theta.tolist()
        return theta0

    def _mapping_fits(self, msg, ssys, tsys) -> bool:
        """A χ_S for other dimensions than the two tasks' is refused (logged); the learner waits on."""
        try:
            mapping = msg_to_mapping(msg)
        except Exception as exc:  # noqa: BLE001 - a malformed message must not stop the learner
            problem = f"unreadable: {exc}"
        else:
            if (mapping.target_dim, mapping.source_dim) == (tsys.state_dim, ssys.state_dim):
                return True
            problem = (f"chi_S is {mapping.target_dim}x{mapping.source_dim} (target x source dims), expected "
                       f"{tsys.state_dim}x{ssys.state_dim} for {tsys.name} <- {ssys.name}")
        self.log.error(f"ignored a mapping on {self.mapping_sub.topic_name}: {problem}; waiting for another")
        self.node._publish_diagnostics(last_error=f"mapping rejected: {problem}")
        return False

    def _policy_fits(self, msg, ssys) -> bool:
        if msg.role != "source_optimal":
            return False
        try:
            pol = msg_to_policy(msg)
            if pol.action_dim == ssys.action_dim and pol.state_dim_ok(ssys.state_dim):
                return True
            problem = f"theta {pol.theta.shape} does not fit {ssys.name}"
        except Exception as exc:  # noqa: BLE001
            problem = f"unreadable: {exc}"
        self.log.error(f"ignored a source policy on {self.policy_sub.topic_name}: {problem}")
        self.node._publish_diagnostics(last_error=f"source policy rejected: {problem}")
        return False


def _null_reflection(mapping, starts, tsys):
    """χ_S = 0 (the control): every reflected trajectory is the goal, whatever π*_S does from χ_S⁺ s_T
    (0 · s = 0 exactly for the finite source states of a rollout from the origin), so lines 4-6 need
    no source rollout: zeros (m, H+1, m_T), the reflection the in-process run computes. None otherwise."""
    if mapping.metadata.get("kind") != "null" or np.any(mapping.chi_s) or np.any(mapping.target_offset):
        return None
    return np.zeros((len(starts), tsys.horizon + 1, tsys.state_dim))


class _LazyEnv:
    """An environment made on first use (``make()``); ``system`` is known before."""

    def __init__(self, make, system) -> None:
        self._make, self.system, self._env = make, system, None

    def __getattr__(self, name):
        if self._env is None:
            self._env = self._make()
        return getattr(self._env, name)


class BaselineRole(Role):
    """Policy gradient on the target from the random (or zero) initial policy, same budget."""

    name = "baseline"

    def run(self) -> None:
        node, cfg = self.node, self.cfg
        tsys = self.sc.target.build()
        env = node._env(node.sim_namespaces, tsys)
        rngs = rng_streams(self.p["seed"])
        if self.p["baseline_init"] == "random":
            pol = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma),
                                              rngs["random_init"], cfg.random_scale)
        else:
            pol = LinearGaussianPolicy.zeros(tsys.state_dim, tsys.action_dim, trace_sigma(tsys, cfg.sigma))
        node._set_phase("baseline")
        with np.errstate(over="ignore", invalid="ignore"):
            res = node._policy_gradient("baseline", env, pol, cfg.improve, rngs["baseline"], node._eval_starts(tsys))
        self.results["baseline_init"] = self.p["baseline_init"]
        self.results["improve"] = pg_dict(res)
        node._final(res, "baseline", cfg.improve.iterations, tsys.name)


ROLES = {cls.name: cls for cls in (SourceRole, TargetRole, BaselineRole)}
