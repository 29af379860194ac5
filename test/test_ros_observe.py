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


def test_graph_run_of_a_remapped_scenario_equals_the_in_process_run(graph, tmp_path):
    """The tiny graph experiment on cp_to_cp_remapped with the oracle mapping (the true convention):
    the orchestrator hands the target simulator the task's ``observe``, the target learner's
    simulator check passes, and line 8 and the improvement equal the in-process run bit for bit."""
    from pathlib import Path

    import yaml
    from test_ros_graph import TOL, _close, _orchestrate, _run_dir

    from maxdt_ros.core.transfer import run_maxdt
    from maxdt_ros.experiments.suite import oracle_mapping, source_policy
    from maxdt_ros.ros.orchestrator import load_graph_experiment

    tiny = yaml.safe_load((Path(__file__).parents[1] / "config" / "graph" / "tiny.yaml").read_text())
    tiny.update(name="tiny_remapped", scenario="cp_to_cp_remapped", mapping="oracle", baseline=False)
    tiny["overrides"]["transfer"]["init_horizons"] = [5, 10]
    cfg_file = tmp_path / "tiny_remapped.yaml"
    cfg_file.write_text(yaml.safe_dump(tiny))
    proc = _orchestrate(graph, str(cfg_file), tmp_path / "runs")
    assert proc.proc.wait(timeout=170) == 0, proc.log_text()
    d = _run_dir(tmp_path / "runs")
    params = yaml.safe_load((d / "params" / "target_sim.yaml").read_text())
    assert yaml.safe_load(next(iter(params.values()))["ros__parameters"]["observe"]) == CP_OBSERVE
    L = json.loads((d / "results.json").read_text())["learners"]
    exp, sc, _ = load_graph_experiment(str(cfg_file))
    ssys, tsys = sc.source.build(), sc.target.build()
    assert tsys.state_names == ("theta", "x", "theta_dot", "x_dot")
    pi_s, _ = source_policy(sc, cache=False, log=lambda *a: None)
    tenv = InProcessEnv(tsys)
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    tr = run_maxdt(InProcessEnv(ssys), tenv, pi_s, sc.transfer, exp.seed, eval_starts=eval_starts,
                   mapping=oracle_mapping(sc, ssys, tsys))
    assert L["target"]["failure"] is None
    assert _close(L["target"]["init"]["thetas"], tr.init.thetas) <= TOL
    assert _close(L["target"]["theta0"], tr.initial_policy.theta) <= TOL
    assert _close(L["target"]["improve"]["eval_returns"], tr.improve.eval_returns) <= TOL


def test_free_run_publishes_observed_states_and_model_joint_states(graph):
    """Free-run: StateBatch in the observed convention, JointState in the model's names and SI units."""
    from maxdt_interfaces.msg import StateBatch
    from sensor_msgs.msg import JointState

    from maxdt_ros.ros import qos
    from maxdt_ros.ros.convert import msg_to_states

    g = graph
    states = g.subscribe(StateBatch, "/fro/state", qos.STATE)
    joints = g.subscribe(JointState, "/fro/joint_states", qos.SENSOR)
    g.start("simulator", namespace="/fro", parameters={"system": "cart_pole", "mode": "freerun",
                                                      "observe": json.dumps(CP_OBSERVE)})
    g.wait_until(lambda: states and joints, 30, "a StateBatch and a JointState from the free-run simulator")
    assert list(states[-1].state_names) == ["theta", "x", "theta_dot", "x_dot"]
    assert list(joints[-1].name) == ["x", "theta"]
    y = msg_to_states(states[-1], 4, ["theta", "x", "theta_dot", "x_dot"])[0]
    assert abs(y[0]) <= 180.0  # degrees, wrapped to [-180, 180)
