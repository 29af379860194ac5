"""The node processes of a run: their environment (ROS domain, discovery), command lines, start,
watch, restart and stop (SIGINT -> SIGTERM -> SIGKILL by process group, on timers)."""

from __future__ import annotations

import os
import signal
import time

from .experiment import FINISHING
from .plan import PlannedNode

__all__ = ["NodeProcesses", "NodeFailed", "Stop", "StopSignals"]


class Stop(Exception):
    """SIGTERM to the orchestrator (handled like SIGINT)."""


class StopSignals:
    """SIGINT and SIGTERM to the orchestrator, as a flag its loops look at (:meth:`check`, after
    each bounded wait: at least every 0.5 s). The handler only assigns attributes (no lock, no
    exception raised between two arbitrary bytecodes), so any number of signals in any order,
    during start-up, the run or the clean-up, ends the run once, cleanly."""

    def __init__(self) -> None:
        self.signum: int | None = None  # the first signal
        self.count = 0

    def handler(self, signum, frame) -> None:  # noqa: ARG002 - runs in the main thread, re-entrantly
        self.count += 1
        if self.signum is None:
            self.signum = signum

    def check(self) -> None:
        """Raise KeyboardInterrupt (SIGINT) or :class:`Stop` (SIGTERM) once a signal came."""
        if self.signum is None:
            return
        if self.signum == signal.SIGTERM:
            raise Stop()
        raise KeyboardInterrupt()


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join("    " + s for s in text.rstrip().splitlines()[-lines:])


def _failure_reason(log: str) -> str:
    for line in reversed(log.strip().splitlines()):
        if ": error:" in line or "Error" in line or "error" in line.lower():
            return line.strip()
    return log.strip().splitlines()[-1].strip() if log.strip() else "(no output)"


class NodeFailed(RuntimeError):
    """A node failed, timed out or never appeared: the run fails, naming it."""


class NodeProcesses:
    """The part of :class:`~maxdt_ros.ros.orchestrator.run.Run` that starts, watches, restarts and
    stops its node processes (``self.procs``: node key -> NodeProcess)."""

    def _environment(self) -> dict:
        from ..process import choose_domain, node_env

        domain, self.domain_reason, self.claim = choose_domain()
        self.domain_id = domain
        extra = {}
        discovery = self.exp.discovery_range or None
        if self.exp.hosts:
            extra["ROS_STATIC_PEERS"] = ";".join(self.exp.hosts)
            discovery = discovery or "SUBNET"
        if discovery is None and not os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
            discovery = "LOCALHOST"
        self.discovery = discovery or os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
        # the orchestrator's own participant (progress, graph) discovers the same way as its nodes
        # (rcl reads these when the context starts; execute() puts the old values back at the end)
        self._saved_env = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")}
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = self.discovery
        if "ROS_STATIC_PEERS" in extra:
            os.environ["ROS_STATIC_PEERS"] = extra["ROS_STATIC_PEERS"]
        return node_env(domain, discovery_range=discovery, extra=extra)

    def _command(self, node: PlannedNode, *, resume: bool = False) -> list[str]:
        from ..process import node_command

        spec = self.exp.nodes.get(node.group)
        enclave = spec.enclave if spec is not None else ""
        return node_command(node.executable, params_file=self.dir / "params" / f"{node.key}.yaml",
                            namespace=node.namespace, parameters={"resume": True} if resume else None,
                            ros_args=["--enclave", enclave] if enclave else ())

    def _start(self, node: PlannedNode, *, resume: bool = False):
        from ..process import NodeProcess

        proc = NodeProcess(node.key, self._command(node, resume=resume), env=self.env,
                           log_path=self.dir / "logs" / f"{node.key}.log", cwd=str(self.dir), node=True)
        self.procs[node.key] = proc
        return proc

    def _external_hint(self, node: PlannedNode) -> str:
        peers = self.env.get("ROS_STATIC_PEERS", "")
        env = f"ROS_DOMAIN_ID={self.domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE={self.discovery}" + (
            " ROS_STATIC_PEERS='<this host>'" if peers else "")
        return (f"{env} ros2 run maxdt_ros {node.executable} --ros-args --params-file "
                f"{self.dir / 'params' / (node.key + '.yaml')} -r __ns:={node.namespace}")

    def _check_children(self, finished_ok: set[str]) -> None:
        for key, p in list(self.procs.items()):
            rc = p.returncode
            if rc is None or key in finished_ok:
                continue
            node = self.nodes_by_key[key]
            expected_exit = node.group in FINISHING and rc == 0
            if expected_exit:
                finished_ok.add(key)
                continue
            log = p.log_text()
            what = f"exited with code {rc}" if rc >= 0 else f"was killed by signal {-rc}"
            if rc < 0 and self.restart_counts.get(key, 0) < self.exp.restarts:
                self._restart(node, p, what)
                continue
            more = f" (after {self.restart_counts[key]} restarts)" if self.restart_counts.get(key) else ""
            raise NodeFailed(f"node {key} ({node.fqn}, pid {p.pid}) {what}{more}: {_failure_reason(log)}\n"
                              f"  last lines of {p.log_path}:\n{_tail(log)}")

    def _restart(self, node: PlannedNode, old, what: str) -> None:
        """A node killed by a signal comes back (a learner from its checkpoint)."""
        n = self.restart_counts.get(node.key, 0) + 1
        self.restart_counts[node.key] = n
        old.close_log()
        t = time.monotonic() - self.t0
        proc = self._start(node, resume=node.executable == "learner")
        self.restarts.append({"node": node.key, "fqn": node.fqn, "reason": what, "old_pid": old.pid,
                              "new_pid": proc.pid, "attempt": n, "at_s": round(t, 3)})
        self.log(f"  {node.key}: {node.fqn} (pid {old.pid}) {what}: restarting it ({n}/{self.exp.restarts}), "
                 f"pid {proc.pid}")

    def _stop_all(self) -> None:
        """Every node SIGINT -> SIGTERM -> SIGKILL within ``stop_sigint + stop_sigterm`` (4 s by
        default); a recorder gets its SIGINT once the others are gone (or at the SIGTERM stage), so it
        records what they publish while stopping (a learner's last iteration)."""
        from ..process import stop_all

        if self.procs:
            last = [p for k, p in self.procs.items() if k == "recorder"]
            first = [p for k, p in self.procs.items() if k != "recorder"]
            self.exit_codes = stop_all(first, self.exp.timeouts.stop_sigint, self.exp.timeouts.stop_sigterm,
                                       then=last)
        else:
            self.exit_codes = {}
