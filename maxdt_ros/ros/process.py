"""Node processes: start one in its own process group, stop it SIGINT -> SIGTERM -> SIGKILL.

Shared by the orchestrator and the graph tests. Nothing here imports rclpy.

* :func:`node_command` builds ``python -m maxdt_ros.ros.nodes.<name> --ros-args ...``.
* :func:`node_env` is the child environment: ROS_DOMAIN_ID, localhost discovery unless told
  otherwise, the ament prefix of this interpreter, the same ``maxdt_ros`` as this process
  (PYTHONPATH), and synchronous Fast DDS publication (lower, steadier lock-step latency).
* :class:`NodeProcess` runs one child with its output in a log file, in a new session (so signals
  go to its whole process group), with ``PR_SET_PDEATHSIG`` = SIGTERM on Linux (a child does not
  outlive an orchestrator that is killed).
* :func:`claim_domain` takes a ROS_DOMAIN_ID no cooperating process on this machine holds (a
  lock file per id) *and* on which no DDS participant of any software is running on this host
  (:func:`domain_ports`: the domain's RTPS ports bound here), so concurrent tests and runs never
  share a domain, with each other or with ROS nodes outside this project.
* :func:`choose_domain` is the orchestrator's rule: an exported ``ROS_DOMAIN_ID`` is used as it is
  (the ROS convention: the user wants to look at the run on that domain), otherwise a claimed one;
  it returns the reason, which the run prints.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterable, Mapping, Sequence

__all__ = ["node_command", "node_env", "NodeProcess", "claim_domain", "choose_domain", "domain_ports", "DomainClaim",
           "stop_all", "NODE_MODULES", "exit_now"]

#: executable name -> module run with ``python -m``
NODE_MODULES = {
    "simulator": "maxdt_ros.ros.nodes.simulator",
    "alignment": "maxdt_ros.ros.nodes.alignment",
    "learner": "maxdt_ros.ros.nodes.learner",
    "recorder": "maxdt_ros.ros.nodes.recorder",
    "controller": "maxdt_ros.ros.nodes.controller",
}

# seconds given to each stage of a stop
SIGINT_GRACE = 5.0
SIGTERM_GRACE = 2.0


def _package_root() -> str:
    import maxdt_ros

    return str(Path(maxdt_ros.__file__).resolve().parent.parent)


def node_command(executable: str, *, params_file: str | os.PathLike | None = None, namespace: str | None = None,
                 name: str | None = None, parameters: Mapping[str, object] | None = None,
                 ros_args: Sequence[str] = (), python: str | None = None) -> list[str]:
    """``python -m <module> --ros-args [--params-file F] [-r __ns:=NS] [-r __node:=N] [-p k:=v]...``."""
    try:
        module = NODE_MODULES[executable]
    except KeyError:
        raise ValueError(f"unknown node executable {executable!r}; known: {', '.join(NODE_MODULES)}") from None
    cmd = [python or sys.executable, "-m", module, "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    if namespace:
        cmd += ["-r", f"__ns:={namespace}"]
    if name:
        cmd += ["-r", f"__node:={name}"]
    for key, value in (parameters or {}).items():
        text = _yaml_scalar(value)
        cmd += ["-p", f"{key}:={text}"]
    cmd += list(ros_args)
    return cmd


def _yaml_scalar(value) -> str:
    """``-p name:=VALUE`` text: rcl reads VALUE as YAML, so strings are always double-quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_yaml_scalar(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def node_env(domain_id: int | None = None, *, base: Mapping[str, str] | None = None,
             discovery_range: str | None = None, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    if discovery_range is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range
    else:
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes and Path(sys.prefix, "share", "ament_index").is_dir():
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix] + prefixes)
    root = _package_root()
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if root not in paths and "site-packages" not in root and "dist-packages" not in root:
        env["PYTHONPATH"] = os.pathsep.join([root] + paths)
    env.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    env.update(extra or {})
    return env


def _child_setup(parent: int | None = None, hold_signals: bool = False) -> None:  # pragma: no cover - in the child
    # a node must stop on SIGINT even where this process inherited SIGINT/SIGQUIT as ignored (a
    # background job of a non-interactive shell): ignored dispositions survive exec
    for sig in (signal.SIGINT, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)
    if hold_signals:
        # a node executable: SIGINT/SIGTERM stay pending (the mask survives exec) until the node
        # package has its start-up handler (maxdt_ros.ros.nodes), so one that arrives while the
        # interpreter itself starts is a quiet exit, not a KeyboardInterrupt traceback from site.py
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except Exception:  # noqa: BLE001 - best effort, Linux only
        return
    if parent is not None and os.getppid() != parent:
        # the parent died between the fork and the prctl: no SIGTERM will ever come, so go now
        os._exit(1)


class NodeProcess:
    """One node (or any command) as a child process in its own process group. ``node``: the
    command is a node executable of this package (:func:`node_command`), which takes SIGINT and
    SIGTERM held back from the fork until its start-up handler is in place."""

    def __init__(self, name: str, cmd: Sequence[str], *, env: Mapping[str, str] | None = None,
                 log_path: str | os.PathLike | None = None, cwd: str | os.PathLike | None = None,
                 node: bool = False) -> None:
        self.name = name
        self.cmd = list(cmd)
        self.log_path = Path(log_path) if log_path is not None else None
        self._log = open(self.log_path, "ab") if self.log_path is not None else subprocess.DEVNULL
        self.proc = subprocess.Popen(self.cmd, env=dict(env) if env is not None else None, cwd=cwd,
                                     stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True,
                                     preexec_fn=functools.partial(_child_setup, os.getpid(), node)
                                     if sys.platform == "linux" else None)
        self.pid = self.proc.pid
        self.started = time.monotonic()
        self.stop_signal: str | None = None

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            pass
        except PermissionError:  # pragma: no cover
            self.proc.send_signal(sig)

    def send_signal(self, sig: int) -> None:
        self._signal_group(sig)

    def stop(self, sigint_grace: float = SIGINT_GRACE, sigterm_grace: float = SIGTERM_GRACE) -> int:
        """SIGINT the group, then SIGTERM, then SIGKILL, each after its grace; return the exit code."""
        for sig, grace, label in ((signal.SIGINT, sigint_grace, "SIGINT"), (signal.SIGTERM, sigterm_grace, "SIGTERM"),
                                  (signal.SIGKILL, 5.0, "SIGKILL")):
            if self.proc.poll() is not None:
                break
            self.stop_signal = label
            self._signal_group(sig)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                continue
        rc = self.proc.wait()
        if _group_alive(self.pid):  # whatever is left of the group (grandchildren) goes too
            self._signal_group(signal.SIGKILL)
        self.close_log()
        return rc

    def close_log(self) -> None:
        if self._log not in (subprocess.DEVNULL, None):
            try:
                self._log.close()
            except OSError:
                pass
            self._log = None

    def log_text(self, tail: int | None = None) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        text = self.log_path.read_text(errors="replace")
        return text[-tail:] if tail else text

    def __repr__(self) -> str:
        return f"NodeProcess({self.name!r}, pid={self.pid}, rc={self.returncode})"


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def stop_all(procs: Iterable[NodeProcess], sigint_grace: float = SIGINT_GRACE,
             sigterm_grace: float = SIGTERM_GRACE, *, then: Iterable[NodeProcess] = ()) -> dict[str, int]:
    """Stop several processes together: SIGINT to all, wait, SIGTERM to the rest, wait, SIGKILL.

    ``then``: processes that get their SIGINT only once ``procs`` are gone (or when the SIGTERM
    stage begins), e.g. a recorder that should record what the others publish while stopping;
    they are SIGKILLed with the rest at the end, so the whole stop stays within
    ``sigint_grace + sigterm_grace`` (plus the SIGKILL wait).
    """
    procs, then = list(procs), list(then)
    everyone = procs + then

    def send(ps, sig) -> list:
        alive = [p for p in ps if p.alive()]
        for p in alive:
            p.stop_signal = signal.Signals(sig).name
            p.send_signal(sig)
        return alive

    def wait(ps, deadline) -> None:
        for p in ps:
            try:
                p.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass

    t0 = time.monotonic()
    wait(send(procs, signal.SIGINT), t0 + sigint_grace)
    send(then, signal.SIGINT)
    send(procs, signal.SIGTERM)
    if then:  # the late ones have the SIGTERM stage to finish (their SIGINT handling), then SIGTERM
        mid = time.monotonic() + sigterm_grace * 0.8
        wait(everyone, mid)
        send(then, signal.SIGTERM)
    wait(everyone, t0 + sigint_grace + sigterm_grace)
    wait(send(everyone, signal.SIGKILL), time.monotonic() + 5.0)
    out = {}
    for p in everyone:
        if _group_alive(p.pid):
            p.send_signal(signal.SIGKILL)
        out[p.name] = p.proc.wait()
        p.close_log()
    return out


# ------------------------------------------------------------------------------------ domains

_DOMAIN_DIR = Path(os.environ.get("MAXDT_DOMAIN_LOCK_DIR", "/tmp/maxdt_ros_domains"))


class DomainClaim:
    """A ROS_DOMAIN_ID held through a lock file until :meth:`release` (or process exit)."""

    def __init__(self, domain_id: int, fd: int | None) -> None:
        self.id = domain_id
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def __enter__(self) -> "DomainClaim":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __int__(self) -> int:
        return self.id

    def __repr__(self) -> str:
        return f"DomainClaim({self.id})"


#: the RTPS well-known port mapping (DDSI-RTPS 2.x, section 9.6.1.1; Fast DDS and Cyclone DDS use it):
#: a participant of domain d binds ports in [PB + DG d, PB + DG (d + 1))
_PORT_BASE, _DOMAIN_GAIN = 7400, 250


def domain_ports(domain_id: int) -> list[int]:
    """UDP ports of ``domain_id``'s RTPS port range bound on this host (this network namespace),
    by any process of any user, read from /proc/net/udp and /proc/net/udp6.

    Every DDS participant binds its unicast discovery (metatraffic) port there, also with
    localhost-only discovery (measured with Fast DDS: 7410 + 250 d + 2 i and the next port for
    participant i), so an empty list means no DDS participant runs on that domain here (unless one
    was configured with a non-standard port mapping or without UDP). Not Linux: always empty."""
    lo = _PORT_BASE + _DOMAIN_GAIN * int(domain_id)
    hi = lo + _DOMAIN_GAIN
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) < 2:
                continue
            try:
                port = int(fields[1].rsplit(":", 1)[1], 16)
            except (IndexError, ValueError):
                continue
            if lo <= port < hi:
                ports.add(port)
    return sorted(ports)


def choose_domain(environ: Mapping[str, str] | None = None) -> tuple[int, str, "DomainClaim | None"]:
    """(domain id, why, claim or None): the exported ``ROS_DOMAIN_ID`` if there is one, else a
    claimed domain of its own (see :func:`claim_domain`). ``why`` says which, and for an exported
    domain whether DDS participants are already on it (another ROS graph, or the external nodes the
    experiment waits for)."""
    env = os.environ if environ is None else environ
    text = env.get("ROS_DOMAIN_ID", "").strip()
    if text:
        if not text.isdigit():
            raise ValueError(f"ROS_DOMAIN_ID={text!r}: expected a domain id (an integer, 0-101 on Linux)")
        d = int(text)
        busy = domain_ports(d)
        why = "exported ROS_DOMAIN_ID (unset it to give the run a domain of its own)"
        if busy:
            why += (f"; WARNING: {len(busy)} DDS port(s) of domain {d} already bound on this host (another ROS "
                    f"graph shares this domain; its nodes will see this run's topics)")
        return d, why, None
    claim = claim_domain()
    return claim.id, "its own: no other run holds it and no DDS participant was on it", claim


def claim_domain(lo: int = 10, hi: int = 101, avoid: Iterable[int] = ()) -> DomainClaim:
    """Claim a free domain id in [lo, hi] (Linux-safe range), starting from one derived from the pid.

    Free: no lock held by a cooperating process (this package's tests and runs) and no DDS
    participant on it on this host (:func:`domain_ports`), checked after taking the lock."""
    avoid = set(avoid)
    env_id = os.environ.get("ROS_DOMAIN_ID")
    if env_id and env_id.isdigit():
        avoid.add(int(env_id))  # the session's own domain stays for its direct users
    _DOMAIN_DIR.mkdir(parents=True, exist_ok=True)
    span = hi - lo + 1
    in_use: list[int] = []
    start = (os.getpid() * 7 + int(time.monotonic() * 1000)) % span
    for i in range(span):
        d = lo + (start + i) % span
        if d in avoid:
            continue
        fd = os.open(_DOMAIN_DIR / f"{d}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                continue
            raise
        busy = domain_ports(d)
        if busy:  # a ROS node outside this project (or one that does not lock) is on it
            in_use.append(d)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            continue
        return DomainClaim(d, fd)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in [{lo}, {hi}]: every lock in {_DOMAIN_DIR} is held or a DDS "
                       f"participant is on the domain" + (f" (participants on {in_use})" if in_use else ""))


def exit_now(rc: int, *, destroy_ros: bool = False) -> None:
    """Leave the process at once, its output flushed and logging shut down: Python's finalization
    (module teardown, rclpy's C++ static destructors) puts SIGINT's and SIGTERM's default actions
    back, so the rest of a burst of signals killed a process that had stopped cleanly (-2 or -15).
    Call it only once everything is written and closed (bags, results, checkpoints).

    ``destroy_ros``: destroy rclpy's default context first (rmw_context_fini), so the DDS
    participant says goodbye to its peers, which an ``os._exit`` alone skips (a peer's reliable
    writer then waited for the vanished reader: a foreign robot took over 30 s to stop)."""
    import logging

    if destroy_ros:
        try:
            from rclpy.utilities import get_default_context

            get_default_context().destroy()
        except Exception:  # noqa: BLE001 - not initialised, or already gone
            pass
    try:
        logging.shutdown()
    except Exception:  # noqa: BLE001
        pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001
            pass
    os._exit(rc)
