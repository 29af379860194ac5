"""The simulator node honours the `observe` option (another sensor convention) as the in-process task does."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ros_util import graph, module_graph  # noqa: F401  (fixtures)

from maxdt_interfaces.srv import Reset  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.ros.nodes.simulator import wrap_angles  # noqa: E402
from maxdt_ros.ros.ros_env import RosEnv, SimulatorMismatch  # noqa: E402

CP_PARAMS = {"pole_mass": 0.2, "cart_mass": 1.5}
CP_OBSERVE = {"state": [["theta", "-deg"], ["x", 100], ["theta_dot", "-deg"], ["x_dot", 100]]}
QR_OBSERVE = {"yaw_turn": 90}


@pytest.fixture(scope="module")
def observed_sims(module_graph):
    """A remapped cart-pole (/cpo, JSON spec) and a quadrotor turned about yaw (/qro, YAML flow spec)."""
    g = module_graph
    g.start("simulator", namespace="/cpo", parameters={
        "system": "cart_pole", "observe": json.dumps(CP_OBSERVE), **{f"params.{k}": v for k, v in CP_PARAMS.items()}})
    g.start("simulator", namespace="/qro", parameters={"system": "quadrotor", "observe": "{yaw_turn: 90}"})
    g.wait_for_service(Reset, "/cpo/reset")
    g.wait_for_service(Reset, "/qro/reset")


@pytest.mark.parametrize("ns, name, params, spec", [
    ("/cpo", "cart_pole", CP_PARAMS, CP_OBSERVE),
    ("/qro", "quadrotor", {}, QR_OBSERVE),
])
def test_observed_simulator_steps_as_the_in_process_task(module_graph, observed_sims, ns, name, params, spec):
    """Bit for bit: the node's states equal the in-process remapped task's, which are P times the model's."""
    system = make_system(name, params=params, observe=spec)
    env = RosEnv(module_graph.context, ns, system, timeout=10.0, connect_timeout=20.0)
    try:
        env.wait_ready()
        assert env.description["observe"] == system.observation.describe(type(system))
        assert env.description["state_names"] == list(system.state_names)
        ref = InProcessEnv(system)
        plain = make_system(name, params=params)
        P, Pa = system.observation.P, system.observation.P_a
        rng = np.random.default_rng(5)
        starts = system.sample_start(rng, 4)
        assert np.array_equal(env.reset(starts), ref.reset(starts))
        s = starts @ np.linalg.inv(P).T
        for _ in range(25):
            a = 2.0 * system.action_limit * rng.standard_normal((4, system.action_dim))
            y = env.step(a)
            assert np.array_equal(y, ref.step(a))
            s = plain.step(s, a @ Pa.T)
            np.testing.assert_allclose(y, s @ P.T, rtol=1e-9, atol=1e-9 * np.abs(P).max())
    finally:
        env.close()


def test_a_client_of_the_plain_task_is_refused_naming_observe(module_graph, observed_sims):
    env = RosEnv(module_graph.context, "/qro", make_system("quadrotor"), connect_timeout=20.0)
    try:
        with pytest.raises(SimulatorMismatch, match="observe"):
            env.wait_ready()
    finally:
        env.close()


@pytest.mark.parametrize("observe, needle", [
    ('{"state": [["x", 0], "x_dot", "theta", "theta_dot"]}', "state[0]: scale must be finite and non-zero, got 0"),
    ("{state: [x, x, theta, theta_dot]}", "not a permutation: state 'x' appears at entries 0 and 1"),
    ("{yaw_turn: 90}", "yaw_turn: cart_pole has no body axes to turn"),
    ("{state: [", "not YAML/JSON"),
])
def test_bad_observe_exits_2_naming_the_parameter_and_value(graph, observe, needle):
    proc = graph.start("simulator", namespace="/bad", parameters={"system": "cart_pole", "observe": observe})
    rc = proc.proc.wait(timeout=30)
    log = proc.log_text()
    assert rc == 2, log
    assert "parameter 'observe'" in log and needle in log, log
    assert "Traceback" not in log


def test_free_run_wraps_an_angle_observed_in_degrees_to_180():
    assert wrap_angles(np.array([190.0, -181.0]), 360.0).tolist() == [-170.0, 179.0]
    out = wrap_angles(np.array([[3.5, 190.0]]), np.array([2 * math.pi, 360.0]))
    np.testing.assert_allclose(out, [[3.5 - 2 * math.pi, -170.0]])
