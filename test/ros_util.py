"""Helpers of the graph tests: real nodes as subprocesses on a domain of their own.

``Graph`` claims a ROS_DOMAIN_ID no other cooperating process on the machine holds, opens an rclpy
context on it (localhost discovery) with a probe node, starts nodes as subprocesses
(``python -m maxdt_ros.ros.nodes.<name> --ros-args ...``, the working tree's code), waits on graph
state (never a fixed sleep) and always stops what it started (SIGINT -> SIGTERM -> SIGKILL by
process group). The ``graph`` fixture gives one per test; ``module_graph`` one per module.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy (the ROS 2 wheels) is not installed")
pytest.importorskip("maxdt_interfaces", reason="the interface package (msg_defs) is not built")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from maxdt_ros.ros import qos  # noqa: E402
from maxdt_ros.ros.process import NodeProcess, claim_domain, node_command, node_env, stop_all  # noqa: E402

__all__ = ["Graph", "graph", "module_graph", "wait_until"]


def wait_until(predicate, timeout: float, what: str, spin):
    """Return ``predicate()``'s first truthy value; each try waits on ``spin(0.05)`` (graph or
    message events), so this never sleeps blindly. Fails naming ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        spin(0.05)


class Graph:
    """One test's ROS world: a claimed domain, a probe node, and the node processes it started."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.claim = claim_domain()
        self.domain_id = self.claim.id
        self.env = node_env(self.domain_id, discovery_range="LOCALHOST")
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node("test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.procs: list[NodeProcess] = []

    # -------------------------------------------------------------- processes

    def start(self, executable: str, *, namespace: str | None = None, name: str | None = None,
              parameters: dict | None = None, params_file=None, ros_args=(), label: str | None = None) -> NodeProcess:
        label = label or f"{executable}{namespace.replace('/', '_') if namespace else ''}"
        cmd = node_command(executable, params_file=params_file, namespace=namespace, name=name,
                           parameters=parameters, ros_args=ros_args)
        proc = NodeProcess(label, cmd, env=self.env, log_path=self.log_dir / f"{label}.log", node=True)
        self.procs.append(proc)
        return proc

    def run_command(self, cmd, *, label: str, env_extra: dict | None = None, cwd=None) -> NodeProcess:
        env = dict(self.env, **(env_extra or {}))
        proc = NodeProcess(label, cmd, env=env, log_path=self.log_dir / f"{label}.log", cwd=cwd)
        self.procs.append(proc)
        return proc

    def stop_all(self, **graces) -> dict[str, int]:
        """SIGINT every process started here, then SIGTERM, then SIGKILL (``sigint_grace``,
        ``sigterm_grace``: :func:`~maxdt_ros.ros.process.stop_all`'s); their exit codes by name."""
        return stop_all(self.procs, **graces)

    # -------------------------------------------------------------- waiting

    def spin(self, timeout: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def wait_until(self, predicate, timeout: float, what: str, procs=None):
        procs = self.procs if procs is None else procs

        def check():
            for p in procs:
                if not p.alive():
                    pytest.fail(f"{p.name} exited with {p.returncode} while waiting for {what}:\n{p.log_text(3000)}")
            return predicate()

        return wait_until(check, timeout, what, spin=self.spin)

    def wait_for_service(self, srv_type, name: str, timeout: float = 30.0):
        client = self.node.create_client(srv_type, name)
        self.wait_until(client.service_is_ready, timeout, f"service {name}")
        return client

    def wait_for_node(self, fqn: str, timeout: float = 30.0) -> None:
        def present():
            return fqn in {(ns.rstrip("/") + "/" + n) for n, ns in self.node.get_node_names_and_namespaces()}
        self.wait_until(present, timeout, f"node {fqn} in the graph")

    def subscribe(self, msg_type, topic: str, qos_profile=10) -> list:
        """Collect every message on ``topic`` into the returned list (while this graph spins)."""
        got: list = []
        self.node.create_subscription(msg_type, topic, got.append, qos_profile)
        return got

    def latest_json(self, topic: str) -> dict | None:
        """The last message of a latched std_msgs/String JSON topic (description, a node's ~/status)."""
        box = getattr(self, "_json_boxes", {})
        self._json_boxes = box
        if topic not in box:
            box[topic] = self.subscribe(String, topic, qos.LATCHED)
        msgs = box[topic]
        return json.loads(msgs[-1].data) if msgs else None

    def wait_json(self, topic: str, predicate, timeout: float = 10.0, what: str | None = None) -> dict:
        def check():
            d = self.latest_json(topic)
            return d if d is not None and predicate(d) else None
        return self.wait_until(check, timeout, what or f"{topic} to satisfy the condition")

    def call(self, client, request, timeout: float = 10.0):
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            pytest.fail(f"service {client.srv_name} did not answer within {timeout} s")
        return future.result()

    # -------------------------------------------------------------- teardown

    def close(self) -> None:
        try:
            self.stop_all()
        finally:
            try:
                self.executor.shutdown(timeout_sec=1.0)
                self.node.destroy_node()
            finally:
                rclpy.try_shutdown(context=self.context)
                self.claim.release()

    def __enter__(self) -> "Graph":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@pytest.fixture
def graph(tmp_path):
    g = Graph(tmp_path / "logs")
    try:
        yield g
    finally:
        g.close()


@pytest.fixture(scope="module")
def module_graph(tmp_path_factory):
    g = Graph(tmp_path_factory.mktemp("graph_logs"))
    try:
        yield g
    finally:
        g.close()


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def descendants(root: int | None = None) -> list[int]:
    """PIDs of the live (not zombie) descendants of ``root`` (default: this test process), by the
    parent links in /proc. With this process a child subreaper (test/conftest.py), a node whose
    parent (an orchestrator) died is re-parented here and still counts: the test's own processes
    are found by parentage, never by an environment value another ROS program could share."""
    root = os.getpid() if root is None else root
    parent = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and st[0] != "Z":
                parent[int(entry.name)] = st[1]
    out = []
    for pid in parent:
        p, seen = pid, 0
        while p in parent and seen < 64:
            p, seen = parent[p], seen + 1
            if p == root:
                out.append(pid)
                break
    return sorted(out)


def processes_with_env(key: str, value: str) -> list[int]:
    """PIDs of this test process's live descendants (see :func:`descendants`) whose environment
    has ``key=value`` (to find orphans of one run among the test's own processes). A process that
    this test did not start is never counted, whatever its environment (a ROS node outside the
    project on the same ROS_DOMAIN_ID, say). Re-parented orphans that exit stay zombies (not
    counted) until the test session ends: reaping them could take a status subprocess waits for."""
    pids = []
    needle = f"{key}={value}".encode()
    for pid in descendants():
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes()
        except OSError:
            continue
        if needle in env.split(b"\0"):
            pids.append(pid)
    return pids



# ------------------------------------------------------------------------------- orchestrated runs

REPO = Path(__file__).resolve().parents[1]


def experiment_file(tmp_path: Path, name: str, base: str = "tiny", **changes) -> Path:
    """A graph experiment file: config/graph/<base>.yaml with ``changes`` deep-merged (and ``name``)."""
    import yaml

    from maxdt_ros.core.config import merge

    cfg = yaml.safe_load((REPO / "config" / "graph" / f"{base}.yaml").read_text())
    cfg = merge(cfg, {"name": name, **changes})
    path = Path(tmp_path) / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def orchestrator_command(*args) -> list[str]:
    import sys

    return [sys.executable, "-m", "maxdt_ros.cli", "run", *map(str, args)]


def own_domain_env(**extra) -> dict:
    """A child environment WITHOUT ROS_DOMAIN_ID: an orchestrator started with it claims a domain of
    its own (the default for users)."""
    env = node_env(None, discovery_range="LOCALHOST")
    env.pop("ROS_DOMAIN_ID", None)
    env.update(extra)
    return env


def start_orchestrator(label: str, log_dir: Path, *args, env=None) -> NodeProcess:
    return NodeProcess(label, orchestrator_command(*args), env=env or own_domain_env(),
                       log_path=Path(log_dir) / f"{label}.log")


def wait_for_log(proc: NodeProcess, needle: str, timeout: float) -> str:
    """Wait until ``needle`` is in the process's log: each try waits on the process's exit for up
    to 50 ms (an exit ends the wait at once), never a blind sleep."""
    deadline = time.monotonic() + timeout
    while True:
        text = proc.log_text()
        if needle in text:
            return text
        if not proc.alive():
            pytest.fail(f"{proc.name} exited with {proc.returncode} before '{needle}':\n{text[-3000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"no '{needle}' in {proc.name}'s output after {timeout:g} s:\n{text[-3000:]}")
        try:
            proc.proc.wait(timeout=0.05)  # returns at once when the process exits
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: still running
            pass


def wait_for_file(path_fn, needle: str, timeout: float, proc: NodeProcess, after: str | None = None) -> str:
    """Like :func:`wait_for_log` for another file (``path_fn()`` gives its path once it exists,
    e.g. a node's log in the run folder): each try waits on ``proc``'s exit for up to 50 ms.
    ``after``: only the text after the last occurrence of ``after`` counts (which must be there)."""
    deadline = time.monotonic() + timeout
    while True:
        path = path_fn()
        text = Path(path).read_text(errors="replace") if path is not None and Path(path).exists() else ""
        tail = text if after is None else (text[text.rindex(after) + len(after):] if after in text else "")
        if needle in tail:
            return text
        if not proc.alive():
            pytest.fail(f"{proc.name} exited with {proc.returncode} before '{needle}' in {path}:\n"
                        f"{proc.log_text()[-3000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"no '{needle}' in {path} after {timeout:g} s:\n{text[-3000:]}")
        try:
            proc.proc.wait(timeout=0.05)
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: still running
            pass


def run_dir_of(out: Path) -> Path:
    dirs = sorted(p for p in Path(out).iterdir() if p.is_dir())
    assert len(dirs) == 1, dirs
    return dirs[0]


def domain_of(log_text: str) -> int:
    import re

    m = re.search(r"ROS_DOMAIN_ID (\d+)", log_text)
    assert m, log_text[:2000]
    return int(m.group(1))


def in_process_numbers(sc, seed: int, baseline: bool = True) -> dict:
    """The numbers the graph must give: Algorithm 1 (and the baseline) in-process, same seed."""
    import numpy as np

    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.pg import policy_gradient
    from maxdt_ros.core.policy import LinearGaussianPolicy
    from maxdt_ros.core.transfer import rng_streams, run_maxdt
    from maxdt_ros.experiments.suite import source_policy

    ssys, tsys = sc.source.build(), sc.target.build()
    pi_s, _ = source_policy(sc, cache=False, log=lambda *a: None)
    tenv = InProcessEnv(tsys)
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    with np.errstate(over="ignore", invalid="ignore"):
        tr = run_maxdt(InProcessEnv(ssys), tenv, pi_s, sc.transfer, seed, eval_starts=eval_starts)
    out = {"source_theta": pi_s.theta, "chi_s": tr.mapping.chi_s, "theta0": tr.initial_policy.theta,
           "init_thetas": np.array(tr.init.thetas), "init_returns": np.array(tr.init.mean_returns),
           "thetas": np.array(tr.improve.thetas), "returns": np.array(tr.improve.mean_returns),
           "evals": np.array(tr.improve.eval_returns)}
    if baseline:
        rngs = rng_streams(seed)
        rand = LinearGaussianPolicy.random(tsys.state_dim, tsys.action_dim, sc.transfer.sigma, rngs["random_init"],
                                           sc.transfer.random_scale)
        with np.errstate(over="ignore", invalid="ignore"):
            base = policy_gradient(tenv, rand, sc.transfer.improve, rngs["baseline"], eval_starts=eval_starts)
        out.update(base_thetas=np.array(base.thetas), base_returns=np.array(base.mean_returns),
                   base_evals=np.array(base.eval_returns))
    return out


def graph_numbers(results: dict) -> dict:
    """The same numbers from a run's results.json."""
    import numpy as np

    L = results["learners"]
    t = L["target"]
    out = {"source_theta": np.array(L["source"]["source_policy"]["theta"]), "chi_s": np.array(t["mapping"]["chi_s"]),
           "theta0": np.array(t["theta0"]), "init_thetas": np.array(t["init"]["thetas"]),
           "init_returns": np.array(t["init"]["mean_returns"]), "thetas": np.array(t["improve"]["thetas"]),
           "returns": np.array(t["improve"]["mean_returns"]), "evals": np.array(t["improve"]["eval_returns"])}
    if "baseline" in L:
        b = L["baseline"]["improve"]
        out.update(base_thetas=np.array(b["thetas"]), base_returns=np.array(b["mean_returns"]),
                   base_evals=np.array(b["eval_returns"]))
    return out


def assert_same_numbers(got: dict, want: dict, tol: float = 0.0, what: str = "") -> None:
    """Every array of ``want`` in ``got``, equal to ``tol`` (0: bit for bit)."""
    import numpy as np

    for key, w in want.items():
        assert key in got, f"{what}: no {key}"
        g = got[key]
        assert g.shape == w.shape, f"{what}: {key} shape {g.shape} != {w.shape}"
        diff = float(np.max(np.abs(g - w))) if g.size else 0.0
        assert diff <= tol, f"{what}: {key} differs by {diff:g}"


def wait_gone(pids, timeout: float, what: str = "the processes") -> float:
    """Wait until every process in ``pids`` has exited, on pidfds (an event per exit, no polling);
    return the seconds it took; fail naming the survivors after ``timeout``."""
    import select

    t0 = time.monotonic()
    fds = {}
    for pid in pids:
        try:
            fds[os.pidfd_open(pid)] = pid
        except ProcessLookupError:
            pass  # already gone
    try:
        while fds:
            left = timeout - (time.monotonic() - t0)
            if left <= 0:
                alive = [p for p in fds.values() if Path(f"/proc/{p}").exists()
                         and ") Z " not in Path(f"/proc/{p}/stat").read_text()]
                if not alive:
                    break
                pytest.fail(f"{what}: still alive after {timeout:g} s: {alive}")
            ready, _, _ = select.select(list(fds), [], [], left)
            for fd in ready:
                os.close(fd)
                fds.pop(fd)
    finally:
        for fd in fds:
            os.close(fd)
    return time.monotonic() - t0
