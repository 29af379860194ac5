"""Several hosts on one machine: network namespaces joined by a bridge, as root.

Host A runs the orchestrator with the learners and the source simulator; the target simulator runs
on host B and the alignment node on host C, both marked ``external`` and started by the test with
the command lines the orchestrator prints. Host B is found by multicast discovery (SUBNET); host C
runs LOCALHOST discovery with ``ROS_STATIC_PEERS`` (unicast only), host A names it in ``hosts``.
Fast DDS is held to UDPv4, so the traffic really crosses the veth pairs (not /dev/shm). The run
must give the single-host numbers (equal to the in-process run, as test_ros_graph shows for one
host). Addresses are only inside the namespaces this test creates (10.231.x.y); everything is
deleted in the end. Skips, saying why, where namespaces cannot be made (not root, no iproute2).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from ros_util import (assert_same_numbers, experiment_file, graph_numbers, in_process_numbers,  # noqa: E402
                      orchestrator_command, processes_with_env, run_dir_of, wait_for_log)

from maxdt_ros.ros.orchestrator import load_graph_experiment  # noqa: E402
from maxdt_ros.ros.process import NodeProcess, claim_domain, node_env, stop_all  # noqa: E402


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def _why_no_netns() -> str | None:
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (run the tests as root, as CI does)"
    if shutil.which("ip") is None:
        return "no `ip` command (apt-get install iproute2; .ci/run installs it)"
    probe = f"mxprobe{os.getpid()}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"`ip netns add` failed here: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """Namespaces A, B, C with 10.231.<n>.1/.2/.3, veth pairs into a bridge in a fourth namespace."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 100000}"
        self.net = 10 + os.getpid() % 240
        self.br = f"mxbr{tag}"
        self.ns = {h: f"mx{tag}{h}" for h in "abc"}
        self.addr = {h: f"10.231.{self.net}.{i}" for i, h in enumerate("abc", 1)}
        self.created: list[str] = []
        try:
            for name in [self.br, *self.ns.values()]:
                _ip("netns", "add", name)
                self.created.append(name)
                _ip("-n", name, "link", "set", "lo", "up")
            _ip("-n", self.br, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.br, "link", "set", "br0", "up")
            for h, name in self.ns.items():
                _ip("link", "add", "veth0", "netns", name, "type", "veth", "peer", "name", f"p{h}", "netns", self.br)
                _ip("-n", self.br, "link", "set", f"p{h}", "master", "br0")
                _ip("-n", self.br, "link", "set", f"p{h}", "up")
                _ip("-n", name, "addr", "add", f"{self.addr[h]}/24", "dev", "veth0")
                _ip("-n", name, "link", "set", "veth0", "up", "multicast", "on")
        except BaseException:
            self.delete()
            raise

    def command(self, host: str, cmd: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *cmd]

    def delete(self) -> None:
        for name in reversed(self.created):
            _ip("netns", "del", name, check=False)
        self.created = []


@pytest.fixture(scope="module")
def hosts():
    why = _why_no_netns()
    if why:
        print(f"\nSKIPPED multi-host test: {why}")
        pytest.skip(why)
    h = Hosts()
    try:
        yield h
    finally:
        h.delete()
        left = _ip("netns", "list", check=False).stdout
        assert not any(n in left for n in h.ns.values()), left


def _external_command(log: str, key: str) -> tuple[str, str]:
    """(params file, namespace) from the orchestrator's printed command line for external ``key``."""
    m = re.search(rf"  {key}: external, waiting for \S+; on its host run:\n\s+.*--params-file (\S+) -r __ns:=(\S+)", log)
    assert m, log[-3000:]
    return m.group(1), m.group(2)


def test_three_hosts_give_the_single_host_numbers(hosts, tmp_path):
    path = experiment_file(tmp_path, "three_hosts", baseline=False,
                           nodes={"target_sim": {"external": True}, "alignment": {"external": True}},
                           hosts=[hosts.addr["c"]], discovery_range="SUBNET",
                           timeouts={"startup": 60, "step": 10, "run": 150})
    claim = claim_domain()
    procs = []
    base = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    try:
        env_a = node_env(claim.id, extra=base)
        env_a.pop("ROS_STATIC_PEERS", None)
        orch = NodeProcess("orchestrator", hosts.command("a", orchestrator_command(path, "--out", tmp_path / "runs")),
                           env=env_a, log_path=tmp_path / "orchestrator.log")
        procs.append(orch)
        log = wait_for_log(orch, "alignment: external", 60)
        # host B: multicast discovery; host C: unicast only, to host A
        sim_params, sim_ns = _external_command(log, "target_sim")
        al_params, al_ns = _external_command(log, "alignment")
        env_b = node_env(claim.id, discovery_range="SUBNET", extra=base)
        env_c = node_env(claim.id, discovery_range="LOCALHOST", extra={**base, "ROS_STATIC_PEERS": hosts.addr["a"]})
        for host, exe, params, ns, env in (("b", "simulator", sim_params, sim_ns, env_b),
                                           ("c", "alignment", al_params, al_ns, env_c)):
            cmd = [sys.executable, "-m", f"maxdt_ros.ros.nodes.{exe}", "--ros-args", "--params-file", params,
                   "-r", f"__ns:={ns}"]
            procs.append(NodeProcess(f"{exe}_{host}", hosts.command(host, cmd), env=env,
                                     log_path=tmp_path / f"{exe}_{host}.log"))
        rc = orch.proc.wait(timeout=150)
        out = orch.log_text()
        assert rc == 0, out[-4000:] + "\n" + procs[1].log_text()[-2000:] + procs[2].log_text()[-2000:]
        assert "all 5 nodes up" in out and f"static peers {hosts.addr['c']}" in out
        res = json.loads((run_dir_of(tmp_path / "runs") / "results.json").read_text())
        assert res["nodes"]["target_sim"]["external"] and res["nodes"]["alignment"]["external"]
        assert {"/target_sim/simulator", "/alignment/alignment"} <= set(res["graph_nodes"])
        # the target learner drove the simulator on host B; the mapping came from host C
        assert res["learners"]["target"]["envs"]["/target_sim"]["steps"] > 0
        exp, sc, _ = load_graph_experiment(str(path))
        assert_same_numbers(graph_numbers(res), in_process_numbers(sc, exp.seed, baseline=False), 1e-9,
                            "three hosts vs one")
    finally:
        stop_all(procs)
        claim.release()
    assert processes_with_env("ROS_DOMAIN_ID", str(claim.id)) == []
