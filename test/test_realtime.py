"""Real-time scheduling for a node's process (maxdt_ros.ros.realtime) and the controller's
plain-float state path (StateMap.values, the same doubles as StateMap.__call__).

Scheduling is tried in a child process (never this one: a SCHED_FIFO test process could starve
the machine): every thread gets the policy, a child it forks does not (SCHED_RESET_ON_FORK), and
where the OS refuses, the refusal names what to grant."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("hypothesis", reason="hypothesis is not installed (requirements/test.txt)")

from hypothesis import HealthCheck, Phase, given, seed, settings, strategies as st  # noqa: E402

from maxdt_ros.bags.foreign import StateMap, StateMapError  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.ros import realtime  # noqa: E402

linux = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling calls only")

CHILD = r"""
import json, os, sys, threading
from maxdt_ros.ros import realtime
ev = threading.Event()
t = threading.Thread(target=ev.wait, daemon=True)
t.start()  # a thread that exists before (as the middleware's receive threads do)
cpus = json.loads(sys.argv[2])
out = realtime.apply(int(sys.argv[1]), cpus)
out["threads"] = [realtime.current(int(tid)) for tid in os.listdir("/proc/self/task")]
r, w = os.pipe()
pid = os.fork()
if pid == 0:
    os.write(w, json.dumps(realtime.current()).encode())
    os._exit(0)
os.waitpid(pid, 0)
out["child"] = json.loads(os.read(r, 100))
out["affinity"] = sorted(os.sched_getaffinity(0))
print(json.dumps(out))
"""


def _child(priority: int, cpus=None) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(priority), json.dumps(cpus)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@linux
def test_fifo_reaches_every_thread_and_no_forked_child():
    out = _child(10)
    if out["refused"]:  # a machine without CAP_SYS_NICE: the refusal says what to grant
        assert out["priority"] == 0 and "CAP_SYS_NICE" in out["refused"][0], out
        pytest.skip(f"this machine refuses SCHED_FIFO: {out['refused'][0]}")
    assert out["priority"] == 10 and len(out["threads"]) >= 2
    assert all(t == ["fifo", 10] for t in out["threads"]), out["threads"]
    assert out["child"] == ["other", 0]  # a process the node starts is not real-time


@linux
def test_affinity_pins_and_a_core_that_is_not_ours_is_named():
    first = min(os.sched_getaffinity(0))
    out = _child(0, [first])
    assert out["cpus"] == [first] and out["affinity"] == [first] and out["priority"] == 0
    with pytest.raises(ValueError, match=r"cpu_affinity \[100000\]: this process may use cores \["):
        realtime.set_affinity([100000])


@pytest.mark.parametrize("bad", [0, 100, -1, 2.5, True])
def test_a_priority_out_of_range_is_named(bad):
    with pytest.raises(ValueError, match="SCHED_FIFO priority is an integer in 1-99"):
        realtime.set_fifo(bad)


finite = st.floats(-1e6, 1e6, allow_nan=False)


@st.composite
def joint_cases(draw):
    """A cart-pole JointState with its joints in any order, extra joints, and a map of any zero,
    sign and scale (the hinge wrapped about the goal)."""
    extra = draw(st.lists(st.sampled_from(["a", "b", "c"]), unique=True, max_size=3))
    names = draw(st.permutations(["cart", "pole"] + extra))
    pos = draw(st.lists(finite, min_size=len(names), max_size=len(names)))
    vel = draw(st.lists(finite, min_size=len(names), max_size=len(names)))
    off = draw(st.sampled_from(["", ":offset=pi", ":offset=-1.5", ":offset=0.3"]))
    sign = draw(st.sampled_from(["", ":sign=-1"]))
    scale = draw(st.sampled_from(["", ":scale=0.001", ":scale=57.29577951308232"]))
    return names, pos, vel, [f"cart:x{sign}", f"pole:theta{off}{sign}{scale}"]


def test_plain_float_state_path_is_the_numpy_one_bit_for_bit():
    from sensor_msgs.msg import JointState

    system = make_system("cart_pole")
    count = {"n": 0, "wrapped": 0}

    @seed(26)
    @settings(max_examples=600, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(case=joint_cases())
    def one(case):
        names, pos, vel, joints = case
        sm = StateMap.for_task("joint_state", system.state_names, joints=joints, system=system)
        msg = JointState(name=names, position=pos, velocity=vel)
        ref = sm(msg)
        got = sm.values(msg)
        assert isinstance(got, list) and all(type(v) is float for v in got)
        assert np.array_equal(np.asarray(got), ref), (joints, got, ref.tolist())
        count["n"] += 1
        count["wrapped"] += bool(sm.wrap) and abs(sm.raw(msg)[2]) > np.pi

    one()
    assert count["n"] == 600 and count["wrapped"] > 50, count


def test_plain_float_state_path_refuses_as_the_numpy_one():
    from sensor_msgs.msg import JointState

    system = make_system("cart_pole")
    sm = StateMap.for_task("joint_state", system.state_names, joints=["cart", "pole"], system=system)
    with pytest.raises(StateMapError, match="has no joint 'pole'"):
        sm.values(JointState(name=["cart"], position=[0.0], velocity=[0.0]))
    with pytest.raises(StateMapError, match="velocity has 1 values for 2 joints"):
        sm.values(JointState(name=["cart", "pole"], position=[0.0, 0.1], velocity=[0.0]))
