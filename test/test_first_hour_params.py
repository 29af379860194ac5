"""Parameters and diagnostics as a ROS user expects them (issue 14, items 4-7): a dump loads back,
unknown names are errors naming the closest one, read-only parameters say so, use_sim_time is
refused with the reason, /diagnostics is a steady DiagnosticArray that follows resets, the Imu
carries body rates and free-run wraps the angles."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import yaml

from ros_util import graph  # noqa: F401  (fixture)

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from maxdt_interfaces.msg import StateBatch  # noqa: E402
from maxdt_interfaces.srv import Reset  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.ros import qos  # noqa: E402
from maxdt_ros.ros.convert import msg_to_states, reset_request  # noqa: E402
from maxdt_ros.ros.nodes.simulator import body_rates, wrap_angles  # noqa: E402
from maxdt_ros.ros.ros_env import RosEnv, SimulatorMismatch  # noqa: E402


def _done(g, future, what: str, timeout: float = 10.0):
    g.executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), f"no answer to {what} within {timeout} s"
    return future.result()


def _param_client(g, fqn: str) -> AsyncParameterClient:
    """A parameter client whose requests are answered: services_are_ready sees only the request
    side of discovery, and a request sent before the server has matched the reply reader can be lost
    (seen once in a fresh-clone CI run), so a first list_parameters is repeated until it is answered."""
    client = AsyncParameterClient(g.node, fqn)
    g.wait_until(client.services_are_ready, 30, f"the parameter services of {fqn}")
    for _ in range(5):
        future = client.list_parameters()
        g.executor.spin_until_future_complete(future, timeout_sec=5.0)
        if future.done():
            return client
    raise AssertionError(f"the parameter services of {fqn} never answered list_parameters")


def dump(g, fqn: str) -> dict:
    """What `ros2 param dump` writes: {fqn: {ros__parameters: {...}}}, dotted names nested."""
    client = _param_client(g, fqn)
    names = sorted(_done(g, client.list_parameters(), "list_parameters").result.names)
    values = _done(g, client.get_parameters(names), "get_parameters").values
    params: dict = {}
    for name, value in zip(names, values):
        *path, leaf = name.split(".")
        d = params
        for part in path:
            d = d.setdefault(part, {})
        d[leaf] = parameter_value_to_python(value)
    return {fqn: {"ros__parameters": params}}


def test_param_dump_loads_back_with_params_file(graph, tmp_path):
    g = graph
    p = g.start("simulator", namespace="/pd", parameters={"system": "quadrotor", "batch_size": 3,
                                                         "params.mass": 0.6, "joint_states_rate": 20.0})
    first = dump(g, "/pd/simulator")
    desc1 = g.wait_json("/pd/description", lambda d: True, timeout=30)
    params = first["/pd/simulator"]["ros__parameters"]
    assert None not in [v for v in params.values() if not isinstance(v, dict)], params
    assert params["action_limit"] == [0.5] * 4 and params["params"]["mass"] == 0.6
    assert p.stop() == 0
    g.procs.remove(p)
    path = tmp_path / "dump.yaml"
    path.write_text(yaml.safe_dump(first))
    p2 = g.start("simulator", namespace="/pd", params_file=path, label="simulator_reloaded")
    second = dump(g, "/pd/simulator")
    assert second == first
    desc2 = g.wait_json("/pd/description", lambda d: d["instance"] != desc1["instance"], timeout=30)
    assert {k: v for k, v in desc2.items() if k != "instance"} == {k: v for k, v in desc1.items() if k != "instance"}
    assert p2.alive()


@pytest.mark.parametrize("executable, params, needle", [
    ("simulator", {"system": "cart_pole", "diagnostics_rate": 1e-12},
     "simulator: error: parameter 'diagnostics_rate' = 1e-12: must be between 1e-06 and 10000 Hz"),
    ("simulator", {"system": "cart_pole", "diagnostics_rate": 1e12}, "parameter 'diagnostics_rate' = 1000000000000.0"),
    ("simulator", {"system": "cart_pole", "mode": "freerun", "realtime_factor": 1e-12},
     "simulator: error: parameter 'realtime_factor' = 1e-12: gives a timer period of 2e+10 s (dt 0.02 s / "
     "realtime_factor); it must be between 0.0001 and 1e+06 s"),
    ("recorder", {"flush_period": 1e12},
     "recorder: error: parameter 'flush_period' = 1000000000000.0: must be 0 or between 0.0001 and 1e+06 s"),
])
def test_a_rate_or_period_the_timer_cannot_hold_is_one_line_exit_2(graph, tmp_path, executable, params, needle):
    """Values that passed validation and then overflowed rclpy's timer (a pybind11 TypeError, exit 1)."""
    if executable == "recorder":
        params = dict(params, output=str(tmp_path / "bag"))
    proc = graph.start(executable, namespace="/tp", parameters=params)
    assert proc.proc.wait(timeout=60) == 2, proc.log_text()
    text = proc.log_text()
    assert needle in text and "Traceback" not in text and "TypeError" not in text, text
    assert [ln for ln in text.splitlines() if ln.strip()] == [ln for ln in text.splitlines() if needle in ln], text


@pytest.mark.parametrize("executable, params, needle", [
    ("simulator", {"sytem": "quadrotor"}, "parameter 'sytem': simulator has no such parameter; did you mean 'system'?"),
    ("simulator", {"system": "cart_pole", "batch_sise": 4}, "did you mean 'batch_size'?"),
    ("alignment", {"n_sorce": 4}, "did you mean 'n_source'?"),
])
def test_unknown_parameter_is_an_error_naming_the_closest(graph, executable, params, needle):
    proc = graph.start(executable, namespace="/unk", parameters=params)
    rc = proc.proc.wait(timeout=30)
    assert rc == 2, proc.log_text()
    assert needle in proc.log_text()
    assert "Traceback" not in proc.log_text()


def test_read_only_parameters_say_so_and_use_sim_time_is_refused(graph):
    g = graph
    proc = g.start("simulator", namespace="/st", parameters={"system": "mass_spring_damper", "use_sim_time": True},
                   label="sim_time_at_start")
    assert proc.proc.wait(timeout=30) == 2
    assert "parameter 'use_sim_time' = true: use_sim_time is not supported" in proc.log_text()
    g.procs.remove(proc)

    states = g.subscribe(StateBatch, "/fr/state", qos.STATE)
    g.start("simulator", namespace="/fr", parameters={"system": "mass_spring_damper", "mode": "freerun"})
    client = _param_client(g, "/fr/simulator")
    desc = _done(g, client.describe_parameters(["system", "mode", "params.mass"]), "describe").descriptors
    for d in desc[:2]:
        assert d.read_only and "restart the node to change it" in d.description, d
    assert not desc[2].read_only and "changeable at run time" in desc[2].description
    res = _done(g, client.set_parameters([Parameter("use_sim_time", value=True)]), "set use_sim_time").results[0]
    assert not res.successful and "nothing publishes /clock" in res.reason
    res = _done(g, client.set_parameters([Parameter("mass", value=3.0)]), "set an undeclared name").results[0]
    assert not res.successful
    res = _done(g, client.set_parameters([Parameter("mode", value="lockstep")]), "set a read-only").results[0]
    assert not res.successful and "read-only" in res.reason.lower()
    # still free-running on wall-clock time after the refused set
    n = len(states)
    g.wait_until(lambda: len(states) > n + 10, 20, "free-run states after the refused use_sim_time")


def test_diagnostics_array_is_steady_and_follows_a_reset(graph):
    g = graph
    arrays = g.subscribe(DiagnosticArray, "/diagnostics", 50)
    g.start("simulator", namespace="/dg", parameters={"system": "cart_pole", "diagnostics_rate": 4.0})
    ours = lambda: [a.status[0] for a in arrays if a.status and a.status[0].name == "maxdt_ros simulator: /dg/simulator"]  # noqa: E731
    g.wait_until(lambda: len(ours()) >= 1, 30, "a DiagnosticArray from /dg/simulator")
    client = g.wait_for_service(Reset, "/dg/reset")
    req = reset_request(np.array([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, -0.1, 0.0]]), episode_id=7)
    assert g.call(client, req).success
    values = lambda st: {kv.key: kv.value for kv in st.values}  # noqa: E731
    g.wait_until(lambda: any(values(st)["episode_id"] == "7" and values(st)["n"] == "2" for st in ours()), 10,
                 "the reset (episode 7, n 2) in /diagnostics")
    # steady: with nothing happening, about diagnostics_rate arrays per second keep coming
    t0, k0 = time.monotonic(), len(ours())
    g.wait_until(lambda: len(ours()) >= k0 + 6, 10, "six more DiagnosticArrays")
    rate = (len(ours()) - k0) / (time.monotonic() - t0)
    assert 2.0 < rate < 8.0, rate
    assert ours()[-1].level == DiagnosticStatus.OK and ours()[-1].hardware_id == "cart_pole"
    # a rejected command turns the status to WARN at once, with the reason
    from maxdt_interfaces.msg import CommandBatch

    pub = g.node.create_publisher(CommandBatch, "/dg/command", qos.COMMAND)
    g.wait_until(lambda: pub.get_subscription_count() >= 1, 10, "the simulator to subscribe /dg/command")
    pub.publish(CommandBatch(episode_id=7, step=5, n=2, k=1, actions=[0.0, 0.0]))
    st = g.wait_until(lambda: next((s for s in reversed(ours()) if s.level == DiagnosticStatus.WARN), None), 10,
                      "a WARN status after the rejected command")
    assert "future step 5" in st.message and values(st)["rejected_commands"] == "1"


def test_freerun_diagnostics_count_steps(graph):
    g = graph
    g.start("simulator", namespace="/fs", parameters={"system": "mass_spring_damper", "mode": "freerun"})
    d1 = g.wait_json("/fs/simulator/status", lambda d: d["steps"] > 0, timeout=30, what="steps > 0")
    g.wait_json("/fs/simulator/status", lambda d: d["steps"] > d1["steps"], timeout=10, what="more steps")


def _rotation(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = map(float, (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw),
                                         np.sin(yaw)))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def test_body_rates_are_R_transpose_R_dot():
    """Closed form against the definition: [omega_body]x = R^T dR/dt (central differences)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        e = rng.uniform(-1.4, 1.4, 3)
        de = rng.uniform(-1, 1, 3)
        h = 1e-6
        dR = (_rotation(*(e + h * de)) - _rotation(*(e - h * de))) / (2 * h)
        W = _rotation(*e).T @ dR
        want = np.array([W[2, 1], W[0, 2], W[1, 0]])
        got = np.array(body_rates(e[0], e[1], *de))
        assert np.allclose(got, want, atol=1e-7), (e, de, got, want)
    # at level attitude, body rates are the Euler rates
    assert body_rates(0.0, 0.0, 0.1, 0.2, 0.3) == (0.1, 0.2, 0.3)
    assert np.allclose(wrap_angles([math.pi, -math.pi, 7.0, -64.0]),
                       [-math.pi, -math.pi, 7.0 - 2 * math.pi, -64.0 + 20 * math.pi])


def test_imu_angular_velocity_is_the_body_rate(graph):
    g = graph
    imu = g.subscribe(Imu, "/qi/imu", qos.SENSOR)
    g.start("simulator", namespace="/qi", parameters={"system": "quadrotor", "joint_states_rate": 1000.0})
    system = make_system("quadrotor")
    env = RosEnv(g.context, "/qi", system, timeout=10.0)
    try:
        env.wait_ready()
        s0 = np.array([[0.8, -0.6, 0.3, 0.43, -0.39, 0.41]])
        s1 = None

        def one_step():
            nonlocal s1
            env.reset(s0)
            s1 = env.step(np.zeros((1, 4)))
            return imu[-1] if imu else None

        msg = g.wait_until(one_step, 20, "an Imu message after a lock-step step")
        want = body_rates(s1[0, 0], s1[0, 1], s1[0, 3], s1[0, 4], s1[0, 5])
        got = (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z)
        assert np.allclose(got, want, rtol=0, atol=1e-12), (got, want)
        assert not np.allclose(got, s1[0, 3:6], atol=1e-2)  # not the Euler rates
    finally:
        env.close()


def test_freerun_wraps_the_angles(graph):
    g = graph
    states = g.subscribe(StateBatch, "/qw/state", qos.STATE)
    g.start("simulator", namespace="/qw", parameters={"system": "quadrotor", "mode": "freerun",
                                                     "realtime_factor": 4.0, "start_spread": [0.0] * 6})
    pub = g.node.create_publisher(Float64MultiArray, "/qw/command", qos.FREERUN_COMMAND)
    g.wait_until(lambda: pub.get_subscription_count() >= 1, 30, "the simulator to subscribe /qw/command")
    pub.publish(Float64MultiArray(data=[0.0, -0.05, 0.0, 0.05]))  # rotor 4 > rotor 2: rolls

    def rolled_over():
        rolls = [msg_to_states(m, 6)[0, 0] for m in states]
        return len(rolls) > 2 and max(rolls) > 3.0 and rolls[-1] < rolls[-2]  # passed pi and came round
    g.wait_until(rolled_over, 60, "the roll to pass pi")
    rolls = np.array([msg_to_states(m, 6)[0, 0] for m in states])
    assert np.all(rolls >= -math.pi) and np.all(rolls < math.pi)
    assert np.any(np.diff(rolls) < -5.0)  # a wrap: from near pi to near -pi


def test_physical_parameters_change_at_run_time(graph):
    """A valid params.<name> is applied at the next reset (the description follows, and a RosEnv
    of the old task refuses the changed simulator naming both values); a bad one is refused."""
    g = graph
    g.start("simulator", namespace="/rt", parameters={"system": "mass_spring_damper"})
    client = _param_client(g, "/rt/simulator")
    res = _done(g, client.set_parameters([Parameter("params.mass", value=-1.0)]), "set a bad mass").results[0]
    assert not res.successful and "parameter 'params.mass'" in res.reason and "must be > 0" in res.reason
    res = _done(g, client.set_parameters([Parameter("params.mass", value="heavy")]), "set a string").results[0]
    assert not res.successful and "expected a number" in res.reason
    old = make_system("mass_spring_damper")
    env = RosEnv(g.context, "/rt", old, timeout=10.0)
    try:
        env.wait_ready()
        s0 = np.array([[1.0, 0.0]])
        env.reset(s0)
        res = _done(g, client.set_parameters([Parameter("params.mass", value=2.5)]), "set mass 2.5").results[0]
        assert res.successful, res.reason
        got = _done(g, client.get_parameters(["params.mass"]), "get").values[0]
        assert parameter_value_to_python(got) == 2.5
        # not applied before the next reset: this episode goes on with the old dynamics
        assert np.array_equal(env.step(np.zeros((1, 1))), old.step(s0, np.zeros((1, 1))))
        new = make_system("mass_spring_damper", params={"mass": 2.5})
        with pytest.raises(SimulatorMismatch, match=r"parameter mass: the simulator has 2.5, this task 1.0"):
            for _ in range(200):  # the republished description reaches the env within a few steps
                env.reset(s0)
                env.step(np.zeros((1, 1)))
    finally:
        env.close()
    env2 = RosEnv(g.context, "/rt", new, timeout=10.0)
    try:
        env2.wait_ready()
        env2.reset(s0)
        assert np.array_equal(env2.step(np.ones((1, 1))), new.step(s0, np.ones((1, 1))))
    finally:
        env2.close()


def test_learner_param_dump_loads_back(graph, tmp_path):
    """A learner's unset list parameters (simulators) dump as null, which rcl reads back as the
    string "null": that loads back as unset, not as an error."""
    g = graph
    params = {"role": "baseline", "scenario": "sm_to_sm", "quick": True, "simulator": "/nowhere",
              "connect_timeout": 120.0}
    p = g.start("learner", namespace="/ld", parameters=params)
    first = dump(g, "/ld/learner")
    assert first["/ld/learner"]["ros__parameters"]["simulators"] is None
    assert p.stop() == 0
    g.procs.remove(p)
    path = tmp_path / "dump.yaml"
    path.write_text(yaml.safe_dump(first))
    p2 = g.start("learner", namespace="/ld", params_file=path, label="learner_reloaded")
    second = dump(g, "/ld/learner")
    assert p2.alive(), p2.log_text()
    assert second == first
