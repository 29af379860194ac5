"""The simulator node honours the bench conditions (actuation delay, lag, sensor noise,
disturbances: core.systems.conditions) as the in-process task does, bit for bit, and a graph run
with them equals the in-process run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ros_util import graph, module_graph  # noqa: F401  (fixtures)

from maxdt_interfaces.srv import Reset  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.ros.ros_env import RosEnv, SimulatorMismatch  # noqa: E402

CP = {"actuation_delay": 2, "actuator_lag": 0.03, "sensor_noise": [0.006, 0.005, 0.003, 0.005], "disturbance": 0.5,
      "process_noise": 0.001, "noise_seed": 7}
QR = {"actuation_delay": 1, "sensor_noise": [0.002] * 3 + [0.005] * 3, "disturbance": 0.01}
QR_OBSERVE = {"yaw_turn": 90}


def _node_params(system: str, kw: dict, **extra) -> dict:
    p = {"system": system, **extra}
    for k, v in kw.items():
        p[k] = [float(x) for x in (v if isinstance(v, list) else [v])] if k in (
            "sensor_noise", "disturbance", "process_noise") else v
    return p


@pytest.fixture(scope="module")
def bench_sims(module_graph):
    g = module_graph
    g.start("simulator", namespace="/cpb", parameters=_node_params("cart_pole", CP))
    g.start("simulator", namespace="/qrb", parameters=_node_params("quadrotor", QR, observe=json.dumps(QR_OBSERVE)))
    g.wait_for_service(Reset, "/cpb/reset")
    g.wait_for_service(Reset, "/qrb/reset")


@pytest.mark.parametrize("ns, name, kw, observe", [
    ("/cpb", "cart_pole", CP, None),
    ("/qrb", "quadrotor", QR, QR_OBSERVE),
])
def test_bench_simulator_steps_as_the_in_process_task(module_graph, bench_sims, ns, name, kw, observe):
    """Bit for bit over two episodes (the second reset clears the delay buffer and the lag), and
    the observation is noisy (not the noise-free task's states)."""
    system = make_system(name, observe=observe, **kw)
    env = RosEnv(module_graph.context, ns, system, timeout=10.0, connect_timeout=20.0)
    try:
        env.wait_ready()
        assert env.description["conditions"] == system.conditions.describe()
        ref = InProcessEnv(system)
        rng = np.random.default_rng(5)
        for episode in range(2):
            starts = system.sample_start(rng, 4)
            y = env.reset(starts)
            assert np.array_equal(y, ref.reset(starts))
            assert not np.array_equal(y, starts)  # sensor noise on the first observation
            for _ in range(20):
                a = 0.5 * system.action_limit * rng.standard_normal((4, system.action_dim))
                assert np.array_equal(env.step(a), ref.step(a))
    finally:
        env.close()


def test_a_client_of_the_ideal_task_is_refused_naming_conditions(module_graph, bench_sims):
    env = RosEnv(module_graph.context, "/cpb", make_system("cart_pole"), connect_timeout=20.0)
    try:
        with pytest.raises(SimulatorMismatch, match="conditions"):
            env.wait_ready()
    finally:
        env.close()


@pytest.mark.parametrize("params, needle", [
    ({"actuation_delay": -1}, "parameter 'actuation_delay'"),
    ({"actuator_lag": -0.5}, "parameter 'actuator_lag'"),
    ({"sensor_noise": [0.1, 0.1]}, "parameter 'sensor_noise'"),
    ({"disturbance": [-1.0]}, "parameter 'disturbance'"),
])
def test_bad_bench_parameters_exit_2_naming_the_parameter(graph, params, needle):
    proc = graph.start("simulator", namespace="/badb", parameters={"system": "cart_pole", **params})
    rc = proc.proc.wait(timeout=30)
    log = proc.log_text()
    assert rc == 2, log
    assert needle in log, log
    assert "Traceback" not in log


def test_graph_run_with_bench_conditions_equals_the_in_process_run(graph, tmp_path):
    """The tiny graph experiment on sm_to_sm with a bench target (delay, lag, noise, a force):
    the orchestrator hands the target simulator the conditions, and line 8 and the improvement
    equal the in-process run bit for bit."""
    from pathlib import Path

    import yaml
    from test_ros_graph import TOL, _close, _orchestrate, _run_dir

    from maxdt_ros.core.transfer import run_maxdt
    from maxdt_ros.experiments.suite import oracle_mapping, source_policy
    from maxdt_ros.ros.orchestrator import load_graph_experiment

    bench = {"actuation_delay": 1, "actuator_lag": 0.05, "sensor_noise": [0.02, 0.01], "disturbance": 0.3}
    tiny = yaml.safe_load((Path(__file__).parents[1] / "config" / "graph" / "tiny.yaml").read_text())
    tiny.update(name="tiny_bench", mapping="oracle", baseline=False)
    tiny["overrides"]["target"] = dict(bench)
    cfg_file = tmp_path / "tiny_bench.yaml"
    cfg_file.write_text(yaml.safe_dump(tiny))
    proc = _orchestrate(graph, str(cfg_file), tmp_path / "runs")
    assert proc.proc.wait(timeout=170) == 0, proc.log_text()
    d = _run_dir(tmp_path / "runs")
    params = next(iter(yaml.safe_load((d / "params" / "target_sim.yaml").read_text()).values()))["ros__parameters"]
    assert params["actuation_delay"] == 1 and params["sensor_noise"] == [0.02, 0.01] and params["disturbance"] == [0.3]
    L = json.loads((d / "results.json").read_text())["learners"]
    exp, sc, _ = load_graph_experiment(str(cfg_file))
    ssys, tsys = sc.source.build(), sc.target.build()
    assert tsys.conditions is not None and tsys.conditions.actuation_delay == 1
    pi_s, _ = source_policy(sc, cache=False, log=lambda *a: None)
    eval_starts = tsys.sample_start(np.random.default_rng(sc.evaluation.seed), sc.evaluation.starts)
    tr = run_maxdt(InProcessEnv(ssys), InProcessEnv(tsys), pi_s, sc.transfer, exp.seed, eval_starts=eval_starts,
                   mapping=oracle_mapping(sc, ssys, tsys))
    assert L["target"]["failure"] is None
    assert _close(L["target"]["init"]["thetas"], tr.init.thetas) <= TOL
    assert _close(L["target"]["theta0"], tr.initial_policy.theta) <= TOL
    assert _close(L["target"]["improve"]["eval_returns"], tr.improve.eval_returns) <= TOL


def test_free_run_with_bench_conditions_ticks_and_describes_them(graph):
    """Free-run: the conditions hold a lagging, delayed command and a noisy published state;
    the node keeps ticking and its description carries them."""
    from maxdt_interfaces.msg import StateBatch

    from maxdt_ros.ros import qos
    from maxdt_ros.ros.convert import msg_to_states

    g = graph
    states = g.subscribe(StateBatch, "/frb/state", qos.STATE)
    g.start("simulator", namespace="/frb", parameters=_node_params("cart_pole", {
        "actuation_delay": 3, "actuator_lag": 0.02, "sensor_noise": [0.01, 0.0, 0.0, 0.0]}, mode="freerun",
        start_spread=[0.0, 0.0, 0.0, 0.0]))
    desc = g.wait_json("/frb/description", lambda d: True, timeout=30)
    assert desc["conditions"]["actuation_delay"] == 3 and desc["conditions"]["sensor_noise"] == [0.01, 0, 0, 0]
    g.wait_until(lambda: len(states) >= 5, 30, "five StateBatch messages from the free-run bench simulator")
    ys = np.array([msg_to_states(m, 4, ["x", "x_dot", "theta", "theta_dot"])[0] for m in states[:5]])
    # at rest at the goal with no command: only the sensor noise on x moves the published state
    assert np.all(ys[:, 1:] == 0.0) and np.all(ys[:, 0] != 0.0) and np.all(np.abs(ys[:, 0]) < 0.06)
