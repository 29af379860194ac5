"""Alignment node: source and target trajectories in, the inter-state mapping χ_S out (latched).

Topics (names are parameters)::

    source_topic   maxdt_interfaces/TrajectoryBatch  in   default /source/trajectories
    target_topic   maxdt_interfaces/TrajectoryBatch  in   default /target/trajectories
    output_topic   maxdt_interfaces/InterStateMapping out latched (reliable, transient local, depth 1),
                                                          default /alignment/chi_s
    ~/status       std_msgs/String (JSON)            out  latched: traces held per domain, alignments done

**From bags** (offline Phase I): ``source_bag`` / ``target_bag`` name a rosbag2 bag (or a run
folder: its ``bag`` and ``bag.resume<N>`` read as one, exact copies once) whose TrajectoryBatch
traces of ``*_bag_role`` (and ``*_bag_topic``, if set) replace that domain's live topic: the node
reads the first n traces at start-up, does not subscribe to the topic, and aligns as soon as the
other domain (a bag too, or live) holds enough. A missing, corrupt or unsuitable bag stops the node
at start-up with an error naming the file (exit code 2).

**Aligner**: ``aligner`` names one of :func:`maxdt_ros.core.align.aligner_names` (``dynamics`` by
default, :data:`~maxdt_ros.core.align.DEFAULT_ALIGNER`, as everywhere in the package; ``uma``, the
paper's; ``gw``, ``anchored``) and ``aligner_params`` its parameters as
a JSON or YAML mapping string (``-p 'aligner_params:="{mode: feasible}"'``: -p reads its value as
YAML, so the inner quotes make it a string); for ``uma`` the k, mu, d, ... parameters
below apply as well. The traces' actions reach the aligner (``dynamics`` needs them).

**From a file**: ``mapping_file`` names an :class:`~maxdt_ros.core.mapping.InterStateMapping`
``.npz`` (``maxdt align --out``, ``InterStateMapping.save``): the node publishes it at start-up,
latched, and neither subscribes nor aligns (a reference mapping, or one learned offline).

The node keeps, per domain, the traces of the highest ``iteration`` it has seen (a batch with a
lower iteration is ignored and counted as ``ignored_batches``; identical batches are de-duplicated),
**at most** ``n_source`` / ``n_target`` of them: the first n in arrival order, all the alignment
uses; once a domain holds its n, later batches of the same iteration are ignored (counted), so the
memory held is bounded by those two parameters and an alignment runs once per iteration pair. A
batch that is not a valid set of traces (sizes that disagree with the data, n = 0, padded, states
not finite or beyond 1e100, iteration >= 2^63: :func:`maxdt_ros.ros.convert.msg_to_trajectories`)
is rejected, logged and counted (``rejected_batches``); an aligner failure of any kind is logged
(``alignment failed: ...``) and the node waits for the next batches. When both domains hold at least
``n_source`` / ``n_target`` traces, it runs the core's lines 1-2 of Algorithm 1
(:func:`maxdt_ros.core.transfer.learn_mapping` on the first n of each, in arrival order) and
publishes χ_S. **Re-triggering:** publish a new batch with a higher ``iteration`` on either topic;
once that domain again holds enough traces, the mapping is recomputed (with the other domain's
current traces) and re-published.
"""

from __future__ import annotations

import hashlib
import json
import time

import numpy as np
from rclpy.node import Node
from std_msgs.msg import String

from maxdt_interfaces.msg import InterStateMapping as MappingMsg, TrajectoryBatch

from ...core.mapping import procrustes_text
from ...core.systems import make_system, system_names
from ...core.transfer import learn_mapping
from .. import qos
from ..convert import ConversionError, check_trace_states, mapping_to_msg, msg_to_trajectories
from ..params import ParameterError, check_parameters, declare_and_read, help_text
from . import run_node, status_publisher
from .alignment_params import NODE_NAME, PARAMETERS, SUMMARY


def transfer_config(p: dict):
    """The TransferConfig of the alignment parameters (only the fields lines 1-2 use)."""
    from ...core.align import aligner_names
    from ...core.transfer import TransferConfig

    if p["aligner"] not in aligner_names():
        raise ParameterError(f"parameter 'aligner' = {p['aligner']!r}: unknown; known: {', '.join(aligner_names())}")
    params = aligner_params(p["aligner_params"])
    try:
        cfg = TransferConfig(n_source=p["n_source"], n_target=p["n_target"], k=p["k"], mu=p["mu"],
                             d=p["d"] or None, graph=p["graph"], top_q=p["top_q"] or None, scale=p["scale"],
                             constraint=p["constraint"], center=p["center"], stride=p["stride"],
                             aligner={**params, "name": p["aligner"]})
    except ValueError as exc:
        raise ParameterError(f"invalid alignment parameters: {exc}") from None
    _check_aligner_keys(cfg)
    return cfg


def _check_aligner_keys(cfg) -> None:
    """An ``aligner_params`` key the aligner does not take is refused at start-up (the aligner
    itself would refuse it only at the first alignment, and the node would never publish)."""
    import sys

    from ...core.align import ALIGNERS, with_defaults
    from ...core.transfer import aligner_spec

    name, params = aligner_spec(cfg)
    defaults = getattr(sys.modules.get(ALIGNERS[name].__module__), "DEFAULTS", None)
    if isinstance(defaults, dict):
        try:
            with_defaults(name, defaults, params)
        except ValueError as exc:
            raise ParameterError(f"parameter 'aligner_params': {exc}") from None


def aligner_params(text: str) -> dict:
    """The ``aligner_params`` string (JSON or YAML flow mapping) as a dict; empty: {}."""
    if not text.strip():
        return {}
    import yaml

    try:
        value = yaml.safe_load(text)  # YAML is a superset of JSON
    except yaml.YAMLError as exc:
        raise ParameterError(f"parameter 'aligner_params' = {text!r}: not JSON/YAML ({exc})") from None
    if not isinstance(value, dict) or "name" in value:
        raise ParameterError(f"parameter 'aligner_params' = {text!r}: expected a mapping of parameters "
                             f"(the name goes in 'aligner')")
    return value


class _Domain:
    """Traces held for one domain: the first ``cap`` of the highest iteration seen."""

    def __init__(self, name: str, cap: int | None = None) -> None:
        self.name = name
        self.cap = cap
        self.ignored = 0
        self.iteration = -1
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.seen: set[str] = set()
        self.system = ""
        self.state_names: list[str] = []

    @property
    def count(self) -> int:
        return sum(s.shape[0] for s in self.states)

    def add(self, data) -> str:
        """Take a batch; return what happened (for the log)."""
        if data.iteration < self.iteration:
            self.ignored += 1
            return f"ignored (iteration {data.iteration} < current {self.iteration})"
        if data.iteration == self.iteration and self.cap is not None and self.count >= self.cap:
            self.ignored += 1
            return f"ignored (already {self.count} traces of iteration {self.iteration}, all the alignment uses)"
        digest = hashlib.sha1(data.states.tobytes()).hexdigest() + f"-{data.iteration}"
        if data.iteration > self.iteration:
            self.iteration, self.states, self.actions, self.seen = data.iteration, [], [], set()
        if digest in self.seen:
            return "ignored (duplicate)"
        if self.states and data.states.shape[1:] != self.states[0].shape[1:]:
            return f"ignored (shape {data.states.shape[1:]} differs from {self.states[0].shape[1:]})"
        self.seen.add(digest)
        keep = data.n if self.cap is None else min(data.n, self.cap - self.count)
        self.states.append(data.states[:keep])
        self.actions.append(data.actions[:keep])
        self.system = data.system or self.system
        self.state_names = data.state_names or self.state_names
        return f"held ({self.count} traces of iteration {self.iteration})"

    def first(self, n: int):
        """The first ``n`` traces, with their actions when every batch has the same action width."""
        from ...core.align import Traces

        states = np.concatenate(self.states, axis=0)[:n]
        if len({a.shape[1:] for a in self.actions}) == 1:
            return Traces(states, np.concatenate(self.actions, axis=0)[:n])
        return Traces(states)

    def load_bag(self, path: str, role: str, topic: str, n: int, system: str) -> str:
        """Hold the first ``n`` traces of a bag (all of them, whatever their iterations)."""
        from ...bags import read_traces

        tr = read_traces(path, role or None, topic=topic or None, system=system or None, max_traces=n)
        check_trace_states(tr.states, f"{self.name} traces")  # what a live batch must pass too (ValueError)
        self.iteration = int(tr.iterations.max())
        self.states, self.actions, self.seen = [tr.states], [tr.actions], {f"bag:{path}"}
        self.system, self.state_names = tr.system, list(tr.state_names)
        dup = f", {tr.duplicates} duplicate batches skipped" if tr.duplicates else ""
        return (f"{tr.n} {self.name} traces ({tr.system}, role {tr.role or 'any'}, H={tr.horizon}) from "
                f"{', '.join(tr.bags)}{dup}")


class AlignmentNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        p = declare_and_read(self, PARAMETERS)
        check_parameters(self)
        for key in ("source_system", "target_system"):
            if key == "target_system" and p[key] and p["target_bag"] and p[key] not in system_names():
                from ...core.systems.task_file import load_task  # a robot's bag: its task may be a task file

                try:
                    load_task(p[key])
                except ValueError as exc:
                    raise ParameterError(f"parameter 'target_system' = {p[key]!r}: {exc}") from None
                continue
            if p[key] and p[key] not in system_names():
                raise ParameterError(f"parameter '{key}' = {p[key]!r}: unknown system; known: "
                                     f"{', '.join(system_names())}")
        self.p = p
        self.cfg = transfer_config(p)
        self.domains = {"source": _Domain("source", p["n_source"]), "target": _Domain("target", p["n_target"])}
        from ...bags import BagError

        self.given = None
        if p["mapping_file"]:
            from ...core.mapping import InterStateMapping

            try:
                self.given = InterStateMapping.load(p["mapping_file"])
            except (OSError, ValueError) as exc:
                raise ParameterError(f"parameter 'mapping_file' = {p['mapping_file']!r}: {exc}") from None
        robot = bool(p["target_state_topic"] or p["target_command_topic"] or p["effort_joints"])  # _align_robot_bag
        for key in ("source", "target"):
            if p[f"{key}_bag"] and self.given is None and not robot:
                try:
                    what = self.domains[key].load_bag(p[f"{key}_bag"], p[f"{key}_bag_role"],
                                                      p[f"{key}_bag_topic"], p[f"n_{key}"], p[f"{key}_system"])
                except (BagError, ValueError) as exc:
                    raise ParameterError(f"parameter '{key}_bag' = {p[key + '_bag']!r}: {exc}") from None
                if self.domains[key].count < p[f"n_{key}"]:
                    raise ParameterError(f"parameter '{key}_bag' = {p[key + '_bag']!r}: holds "
                                         f"{self.domains[key].count} {key} traces, n_{key} = {p['n_' + key]}")
                self.get_logger().info(f"read {what}")
        self.published = 0
        self.last_key = None
        self.last_error = ""
        self.rejected = 0
        self.started = time.monotonic()
        self._pub = self.create_publisher(MappingMsg, p["output_topic"], qos.LATCHED)
        self._diag = status_publisher(self)
        if robot and self.given is None:
            self._align_robot_bag(p)
            return
        if self.given is not None:
            self._pub.publish(mapping_to_msg(self.given, stamp=self.get_clock().now().to_msg()))
            self.published = 1
            self._publish_diagnostics()
            self.get_logger().info(f"published chi_S from {p['mapping_file']} ({self.given!r}, aligner "
                                   f"{self.given.metadata.get('aligner', '?')}) on {p['output_topic']}")
            self._log_mapping_warnings(self.given)
            return
        for key in ("source", "target"):
            if not p[f"{key}_bag"]:
                self.create_subscription(TrajectoryBatch, p[f"{key}_topic"],
                                         lambda m, k=key: self._on_batch(k, m), qos.TRAJECTORIES)
        self._publish_diagnostics()
        wait = [f"{p['n_' + k]} {k} traces on {p[k + '_topic']}" for k in ("source", "target") if not p[k + "_bag"]]
        self.get_logger().info((f"waiting for {' and '.join(wait)}" if wait else "both domains from bags")
                               + f"; chi_S goes to {p['output_topic']}")
        self._maybe_align()

    def _align_robot_bag(self, p: dict) -> None:
        """Phase I on a foreign robot's bag (maxdt_ros.ros.robot_transfer, as ``maxdt align
        --target-state-topic``): publish the mapping latched, write mapping_out / policy_out. A bag
        that cannot be aligned stops the node at start-up naming it (exit 2)."""
        from ...bags import BagError
        from ..robot_transfer import transfer_to_robot

        if not (p["target_bag"] and p["target_state_topic"] and (p["target_command_topic"] or p["effort_joints"])):
            raise ParameterError("parameter 'target_state_topic': a robot's bag needs target_bag, target_state_topic "
                                 "and target_command_topic (or effort_joints)")
        given = getattr(self, "_parameter_overrides", None) or {}
        cfg = None if p["scenario"] and "aligner" not in given else self.cfg  # the scenario's transfer section
        try:
            res = transfer_to_robot(
                p["target_bag"], state_topic=p["target_state_topic"], command_topic=p["target_command_topic"],
                target_system=p["target_system"] or None, scenario=p["scenario"] or None,
                source_bag=p["source_bag"] or None, source_role=p["source_bag_role"] or None, cfg=cfg,
                joints=p["joints"], state_map=p["state_map"], start_time=p["robot_start_time"],
                end_time=p["robot_end_time"] or None, n_source=p["n_source"] if "n_source" in given else None,
                n_target=p["n_target"] if "n_target" in given else None, mapping_out=p["mapping_out"] or None,
                policy_out=p["policy_out"] or None, effort_joints=p["effort_joints"] or None,
                log=self.get_logger().info)
        except (BagError, ValueError) as exc:
            raise ParameterError(f"parameter 'target_bag' = {p['target_bag']!r}: {exc}") from None
        mapping, s = res["mapping"], res["summary"]
        self._pub.publish(mapping_to_msg(mapping, stamp=self.get_clock().now().to_msg()))
        self.published = 1
        self.domains["target"].states = [res["traces"].states]
        self.domains["target"].actions = [res["traces"].actions]
        self._publish_diagnostics()
        self.get_logger().info(
            f"published chi_S from the robot's bag {s['bag']} ({s['robot_seconds']:.1f} s of robot time, {s['traces']} "
            f"traces of {s['horizon']} steps of {s['dt']:g} s; cuts {s['cuts']}; source {s['source']}; aligner "
            f"{s['aligner']}) on {p['output_topic']}" + (f"; policy {s['policy']}" if "policy" in s else "")
            + (f"; mapping {s['mapping']}" if "mapping" in s else ""))
        self._log_mapping_warnings(mapping)

    def _publish_diagnostics(self) -> None:
        d = {
            "node": self.get_fully_qualified_name(),
            "source_traces": self.domains["source"].count,
            "target_traces": self.domains["target"].count,
            "source_iteration": self.domains["source"].iteration,
            "target_iteration": self.domains["target"].iteration,
            "published": self.published,
            "rejected_batches": self.rejected,
            "ignored_batches": self.domains["source"].ignored + self.domains["target"].ignored,
            "last_error": self.last_error,
        }
        self._diag.publish(String(data=json.dumps(d)))

    def _on_batch(self, domain: str, msg) -> None:
        try:
            data = msg_to_trajectories(msg, traces=True)  # every check of a batch: convert.py
            expected = self.p[f"{domain}_system"]
            if expected and data.system and data.system != expected:
                raise ConversionError(f"system {data.system!r}, expected {expected!r}")
        except ConversionError as exc:
            self.rejected += 1
            self.last_error = f"{domain} batch rejected: {exc}"
            self.get_logger().error(self.last_error)
            self._publish_diagnostics()
            return
        what = self.domains[domain].add(data)
        text = f"{domain} batch of {data.n} traces (H={data.horizon}, iteration {data.iteration}, {data.system}): {what}"
        if what.startswith("ignored"):  # (one severity per call site: rclpy's logger)
            self.get_logger().warning(text, throttle_duration_sec=1.0)
        else:
            self.get_logger().info(text)
        self._publish_diagnostics()
        self._maybe_align()

    def _maybe_align(self) -> None:
        src, tgt = self.domains["source"], self.domains["target"]
        if src.count < self.p["n_source"] or tgt.count < self.p["n_target"]:
            return
        key = (src.iteration, src.count, tgt.iteration, tgt.count)  # held traces change only while filling
        if key == self.last_key:
            return
        self.last_key = key
        try:
            ssys = make_system(self.p["source_system"] or src.system)
            tsys = make_system(self.p["target_system"] or tgt.system)
            t0 = time.perf_counter()
            mapping = learn_mapping(src.first(self.p["n_source"]), tgt.first(self.p["n_target"]), self.cfg,
                                    ssys, tsys)  # π*_S is not known here: dynamics fits its closed loop
            seconds = time.perf_counter() - t0
        except Exception as exc:  # noqa: BLE001 - an aligner failing on odd (valid) traces must not stop the node
            self.last_error = f"alignment failed: {exc}" if isinstance(exc, ValueError) else \
                f"alignment failed: {type(exc).__name__}: {exc}"
            self.get_logger().error(self.last_error)
            self._publish_diagnostics()
            return
        msg = mapping_to_msg(mapping, stamp=self.get_clock().now().to_msg())
        self._pub.publish(msg)
        self.published += 1
        self.get_logger().info(
            f"published chi_S #{self.published} ({tsys.state_dim}x{ssys.state_dim}, aligner "
            f"{mapping.metadata.get('aligner')}, d={mapping.latent_dim}, "
            f"{procrustes_text(mapping.metadata)}) from "
            f"{mapping.metadata.get('n_source')} source and {mapping.metadata.get('n_target')} target points "
            f"in {seconds:.2f} s")
        self._log_mapping_warnings(mapping)
        self._publish_diagnostics()

    def _log_mapping_warnings(self, mapping) -> None:
        """What the aligner found doubtful about the published mapping (metadata["warnings"]), one WARN line each."""
        for text in mapping.metadata.get("warnings", None) or []:
            self.get_logger().warning(f"chi_S #{self.published} ({mapping.metadata.get('aligner', '?')}): {text}")

    def _warn_waiting(self) -> None:
        """A waiting node says what it waits for and what it has (WARN, at most every 10 s)."""
        if time.monotonic() - self.started < 10.0:
            return
        have = []
        for k in ("source", "target"):
            dom, n = self.domains[k], self.p[f"n_{k}"]
            if dom.count < n:
                where = self.p[f"{k}_bag"] or self.p[f"{k}_topic"]
                have.append(f"{dom.count}/{n} {k} traces on {where}"
                            + (f" (iteration {dom.iteration})" if dom.iteration >= 0 else ""))
        if have:
            self.get_logger().warning(
                f"still waiting for enough traces to align: {', '.join(have)}; a learner publishes its "
                f"scenario's n_source/n_target traces once (quick: fewer), so n_source/n_target here must "
                f"not exceed them", throttle_duration_sec=10.0)

    def run(self) -> int:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        try:
            while self.context.ok():
                executor.spin_once(timeout_sec=0.5)
                if self.p["exit_after"] and self.published >= self.p["exit_after"]:
                    return 0
                if not self.published:
                    self._warn_waiting()
                if self.p["max_wait"] and not self.published and \
                        time.monotonic() - self.started > self.p["max_wait"]:
                    s, t = self.domains["source"].count, self.domains["target"].count
                    raise TimeoutError(f"after {self.p['max_wait']:g} s only {s}/{self.p['n_source']} source "
                                       f"and {t}/{self.p['n_target']} target traces arrived")
        finally:
            executor.remove_node(self)
            executor.shutdown(timeout_sec=0.5)
        return 0


def main(args=None) -> int:
    return run_node(AlignmentNode, args, prog="alignment", deferred_signals=True,
                    help_text=lambda: help_text("alignment", SUMMARY, PARAMETERS, __doc__.split("\n\n", 1)[1]))


if __name__ == "__main__":
    import sys

    sys.exit(main())
