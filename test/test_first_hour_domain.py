"""A run's domain is really its own (issue 14, item 13): a domain with a DDS participant of any
software on this host is never claimed, an exported ROS_DOMAIN_ID is used and said so, and tests
count only the processes they started (by parentage, not by an environment value)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from ros_util import descendants, processes_with_env

from maxdt_ros.ros.process import NodeProcess, choose_domain, claim_domain, domain_ports, node_env


def _wait(predicate, timeout: float, what: str, proc: NodeProcess):
    """Wait on the process's exit for up to 50 ms per try (never a blind sleep)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}:\n{proc.log_text()[-2000:]}")
        try:
            proc.proc.wait(timeout=0.05)
        except subprocess.TimeoutExpired:
            pass


@pytest.fixture
def foreign_node(tmp_path):
    """A ROS node that takes no lock (as a node outside this project would) on a domain that
    was free: returns (domain id, process)."""
    with claim_domain() as c:
        d = c.id
    proc = NodeProcess("foreign", [sys.executable, "-m", "maxdt_ros.ros.nodes.simulator", "--ros-args", "-r",
                                   "__ns:=/foreign"], env=node_env(d, discovery_range="LOCALHOST"),
                       log_path=tmp_path / "foreign.log")
    try:
        _wait(lambda: domain_ports(d), 30, f"the foreign node's DDS ports on domain {d}", proc)
        yield d, proc
    finally:
        proc.stop()


def test_a_domain_with_a_foreign_participant_is_not_claimed(foreign_node):
    d, proc = foreign_node
    assert domain_ports(d), "the foreign node binds ports of its domain"
    with pytest.raises(RuntimeError, match=rf"participants on \[{d}\]"):
        claim_domain(lo=d, hi=d)
    proc.stop()
    _wait(lambda: not domain_ports(d), 10, f"domain {d}'s ports to be released", proc)
    with claim_domain(lo=d, hi=d) as c:
        assert c.id == d


def test_exported_domain_is_used_and_said_so(foreign_node):
    d, _ = foreign_node
    got, why, claim = choose_domain({"ROS_DOMAIN_ID": str(d)})
    assert (got, claim) == (d, None)
    assert "exported ROS_DOMAIN_ID" in why and "WARNING" in why and "already bound" in why
    got, why, claim = choose_domain({})
    try:
        assert got != d and claim is not None and why.startswith("its own")
        assert not domain_ports(got)
    finally:
        claim.release()
    with pytest.raises(ValueError, match="expected a domain id"):
        choose_domain({"ROS_DOMAIN_ID": "seven"})


def test_own_processes_are_found_by_parentage_not_by_environment(tmp_path):
    """A process with the same ROS_DOMAIN_ID that this test did not start (a daemon re-parented
    away from it) is not counted; the test's own child is."""
    import ctypes

    value = f"first-hour-{os.getpid()}"
    libc = ctypes.CDLL(None, use_errno=True)
    pidfile = tmp_path / "orphan.pid"
    libc.prctl(36, 0, 0, 0, 0)  # not a subreaper while the orphan is made: it leaves this tree
    try:
        subprocess.run(["sh", "-c", f"ROS_DOMAIN_ID={value} setsid sleep 60 >/dev/null 2>&1 & echo $! > {pidfile}"],
                       check=True)
    finally:
        libc.prctl(36, 1, 0, 0, 0)
    orphan = int(pidfile.read_text())
    child = subprocess.Popen(["sleep", "60"], env={**os.environ, "ROS_DOMAIN_ID": value})
    try:
        assert orphan not in descendants()  # re-parented to someone outside this test
        found = processes_with_env("ROS_DOMAIN_ID", value)
        assert found == [child.pid], (found, orphan, child.pid)
    finally:
        child.kill()
        child.wait()
        os.kill(orphan, 9)
