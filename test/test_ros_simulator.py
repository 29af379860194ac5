"""The simulator node and the ROS-backed environment, with real node processes."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from ros_util import graph, module_graph  # noqa: F401  (fixtures)

from maxdt_interfaces.msg import CommandBatch, StateBatch  # noqa: E402
from maxdt_interfaces.srv import Reset  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.ros import qos  # noqa: E402
from maxdt_ros.ros.convert import actions_to_msg, msg_to_states, reset_request  # noqa: E402
from maxdt_ros.ros.ros_env import RosEnv, SimulatorMismatch, SimulatorTimeout  # noqa: E402

CP_PARAMS = {"pole_mass": 0.2, "cart_mass": 1.5}


@pytest.fixture(scope="module")
def cart_pole_sim(module_graph):
    """One lock-step cart-pole simulator (with parameter overrides) shared by the module."""
    g = module_graph
    params = {"system": "cart_pole", "batch_size": 2, **{f"params.{k}": v for k, v in CP_PARAMS.items()}}
    proc = g.start("simulator", namespace="/cp", parameters=params)
    g.wait_for_service(Reset, "/cp/reset")
    return proc


@pytest.fixture(scope="module")
def cp_env(module_graph, cart_pole_sim):
    env = RosEnv(module_graph.context, "/cp", make_system("cart_pole", params=CP_PARAMS), timeout=10.0)
    env.wait_ready()
    yield env
    env.close()


def _system():
    return make_system("cart_pole", params=CP_PARAMS)


def test_state_topic_decodes_to_named_states(module_graph, cp_env):
    g = module_graph
    got = g.subscribe(StateBatch, "/cp/state", qos.STATE)
    system = _system()
    starts = np.array([[0.1, 0.0, 0.05, 0.0], [-0.2, 0.1, -0.03, 0.2], [0.0, 0.0, 0.0, 0.0]])
    actions = np.array([[1.0], [-2.0], [0.5]])
    ref = InProcessEnv(system)
    ref.reset(starts)
    expected = ref.step(actions)
    episodes = set()

    def one_episode():
        # until discovery completes both ways, the simulator may not yet send to the probe
        assert np.array_equal(cp_env.reset(starts), starts)
        assert np.array_equal(cp_env.step(actions), expected)
        episodes.add(cp_env._episode)
        return next((m for m in got if m.step == 1 and m.episode_id in episodes), None)

    msg = g.wait_until(one_episode, 20, "a step-1 StateBatch on /cp/state")
    assert list(msg.state_names) == list(system.state_names) == ["x", "x_dot", "theta", "theta_dot"]
    assert (msg.n, msg.m) == (3, 4)
    assert np.array_equal(msg_to_states(msg, 4, system.state_names), expected)


def test_ros_env_equals_in_process_env(cp_env):
    system = _system()
    ref = InProcessEnv(system)
    rng = np.random.default_rng(3)
    for n in (1, 7):
        starts = system.sample_start(rng, n)
        assert np.array_equal(cp_env.reset(starts), ref.reset(starts))
        for _ in range(30):
            a = 5.0 * rng.standard_normal((n, 1))
            assert np.array_equal(cp_env.step(a), ref.step(a))


def test_reset_semantics(module_graph, cp_env):
    system = _system()
    s0 = system.sample_start(np.random.default_rng(0), 4)
    out = cp_env.reset(s0)
    assert np.array_equal(out, s0) and out is not s0
    first_episode = cp_env._episode
    cp_env.step(np.ones((4, 1)))
    cp_env.step(np.ones((4, 1)))
    assert cp_env._step == 2
    s1 = system.sample_start(np.random.default_rng(1), 2)  # a reset may change the batch size
    assert np.array_equal(cp_env.reset(s1), s1)
    assert cp_env._step == 0 and cp_env._episode != first_episode
    assert cp_env.step(np.zeros((2, 1))).shape == (2, 4)
    # the core's errors, raised before anything is sent
    with pytest.raises(ValueError, match="expected shape"):
        cp_env.reset(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        cp_env.reset(np.array([[0.0, math.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="batch of 2"):
        cp_env.step(np.zeros((3, 1)))
    # a raw reset with wrong dims is refused by the node, which stays up
    g = module_graph
    client = g.wait_for_service(Reset, "/cp/reset")
    bad = reset_request(np.zeros((2, 3)), 99)
    resp = g.call(client, bad)
    assert not resp.success and "expected 4" in resp.message
    g.wait_json("/cp/simulator/status", lambda d: d["rejected_resets"] >= 1, what="rejected_resets >= 1")
    assert np.array_equal(cp_env.reset(s1), s1)


def test_malformed_commands_are_rejected_and_node_stays_up(module_graph, cart_pole_sim, cp_env):
    g = module_graph
    pub = g.node.create_publisher(CommandBatch, "/cp/command", qos.COMMAND)
    g.wait_until(lambda: pub.get_subscription_count() >= 1, 10, "the simulator to subscribe /cp/command")
    before = g.wait_json("/cp/simulator/status", lambda d: True)["rejected_commands"]
    system = _system()
    cp_env.reset(system.sample_start(np.random.default_rng(2), 2))
    cp_env.step(np.zeros((2, 1)))
    ep, step = cp_env._episode, cp_env._step  # the simulator is at (ep, 1)

    def cmd(actions, episode=ep, st=step, n=None, k=None):
        m = actions_to_msg(np.asarray(actions, dtype=float).reshape(2, -1) if n is None and k is None
                           else np.zeros((1, 1)), episode_id=episode, step=st)
        if n is not None or k is not None:
            m.n, m.k = (n if n is not None else 2), (k if k is not None else 1)
            m.actions = [0.0] * (m.n * m.k + 1)  # wrong length as well
        return m

    bad = [
        ("NaN", cmd([[math.nan], [0.0]])),
        ("inf", cmd([[0.0], [math.inf]])),
        ("wrong k", cmd(np.zeros((2, 2)))),
        ("wrong n", cmd(None, n=3, k=1)),
        ("wrong length", cmd(None, n=2, k=1)),
        ("stale step", cmd([[7.0], [7.0]], st=step - 1)),  # not a repeat of the last command
        ("future step", cmd([[0.0], [0.0]], st=step + 5)),
        ("wrong episode", cmd([[0.0], [0.0]], episode=ep + 12345)),
    ]
    for _, m in bad:
        pub.publish(m)
    d = g.wait_json("/cp/simulator/status", lambda d: d["rejected_commands"] >= before + len(bad), timeout=10,
                    what=f"{len(bad)} more rejected commands")
    assert d["rejected_commands"] == before + len(bad)
    assert d["step"] == step and d["episode_id"] == ep  # nothing was applied
    assert "rejected" in d["last_error"]
    assert cart_pole_sim.alive()
    # and the episode goes on
    ref = InProcessEnv(system)
    ref.reset(cp_env.states)
    assert np.array_equal(cp_env.step(np.ones((2, 1))), ref.step(np.ones((2, 1))))
    log = cart_pole_sim.log_text()
    for needle in ("non-finite action", "k = 2", "batch n = 3", "stale step", "future step", "episode_id"):
        assert needle in log, f"no '{needle}' in the simulator's log"
    g.node.destroy_publisher(pub)


def test_ros_env_refuses_a_simulator_of_another_task(module_graph, cart_pole_sim):
    env = RosEnv(module_graph.context, "/cp", make_system("cart_pole"), connect_timeout=10)
    try:
        with pytest.raises(SimulatorMismatch, match="pole_mass"):
            env.wait_ready()
    finally:
        env.close()


def test_ros_env_timeout_names_the_simulator(module_graph):
    env = RosEnv(module_graph.context, "/nobody_here", make_system("mass_spring_damper"), connect_timeout=0.5)
    try:
        with pytest.raises(SimulatorTimeout, match="/nobody_here"):
            env.reset(np.zeros((1, 2)))
    finally:
        env.close()


def test_freerun_mode_holds_the_last_command_and_publishes_joint_states(graph):
    g = graph
    states = g.subscribe(StateBatch, "/fr/state", qos.STATE)
    joints = g.subscribe(JointState, "/fr/joint_states", qos.SENSOR)
    g.start("simulator", namespace="/fr", parameters={"system": "mass_spring_damper", "mode": "freerun",
                                                     "batch_size": 2, "dt": 0.01, "realtime_factor": 4.0})
    g.wait_until(lambda: len(states) >= 3 and joints, 30, "free-run states and joint_states")
    assert list(joints[-1].name) == ["x"] and len(joints[-1].velocity) == 1
    pub = g.node.create_publisher(Float64MultiArray, "/fr/command", qos.FREERUN_COMMAND)
    g.wait_until(lambda: pub.get_subscription_count() >= 1, 10, "the simulator to subscribe /fr/command")
    # a constant force pushes both masses to the positive side (they start near 0)
    pub.publish(Float64MultiArray(data=[5.0]))
    g.wait_until(lambda: states and np.all(msg_to_states(states[-1], 2)[:, 0] > 0.5), 30,
                 "the held force to move both masses")
    assert joints[-1].effort[0] == 5.0
    pub.publish(Float64MultiArray(data=[1.0, 2.0, 3.0]))  # neither k nor n*k values
    g.wait_json("/fr/simulator/status", lambda d: d["rejected_commands"] == 1, what="the free-run rejection")


def test_quadrotor_publishes_imu(graph):
    g = graph
    imu = g.subscribe(Imu, "/qr/imu", qos.SENSOR)
    g.start("simulator", namespace="/qr", parameters={"system": "quadrotor", "mode": "freerun",
                                                     "start_spread": [0.1, 0.1, 0.1, 0.0, 0.0, 0.0]})
    msg = g.wait_until(lambda: imu[-1] if imu else None, 30, "an Imu message on /qr/imu")
    q = np.array([msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w])
    assert abs(np.linalg.norm(q) - 1.0) < 1e-9 and msg.linear_acceleration_covariance[0] == -1.0


@pytest.mark.parametrize("params, needle", [
    ({"system": "cart_pole", "dt": -0.01}, "parameter 'dt' = -0.01"),
    ({"system": "no_such_system"}, "parameter 'system' = 'no_such_system'"),
    ({"system": "cart_pole", "params.pole_mass": -1.0}, "parameter 'params.pole_mass': cart_pole: parameter "
                                                         "'pole_mass' must be > 0, got -1.0"),
    ({"system": "cart_pole", "params.wheel_radius": 1.0}, "params.wheel_radius"),
    ({"system": "cart_pole", "mode": "fast"}, "parameter 'mode' = 'fast'"),
])
def test_bad_parameters_exit_2_naming_the_parameter(graph, params, needle):
    proc = graph.start("simulator", namespace="/bad", parameters=params)
    rc = proc.proc.wait(timeout=30)
    assert rc == 2, proc.log_text()
    assert needle in proc.log_text()
    assert "Traceback" not in proc.log_text()


def test_sigint_twice_shuts_down_cleanly(graph):
    g = graph
    proc = g.start("simulator", namespace="/int", parameters={"system": "mass_spring_damper"})
    g.wait_for_service(Reset, "/int/reset")
    proc.send_signal(signal.SIGINT)
    proc.send_signal(signal.SIGINT)
    rc = proc.proc.wait(timeout=10)
    assert rc == 0, proc.log_text()
    assert "Traceback" not in proc.log_text()


def test_sigint_to_idle_lockstep_simulators_is_a_clean_shutdown(graph):
    """A SIGINT that shuts the context down under the hot loop's wait or take (rcl then raises
    RCLError) is a shutdown, exit 0, never 'during start-up' or a traceback (issue 14, item 8)."""
    g = graph
    procs = [g.start("simulator", namespace=f"/idle{i}", parameters={"system": "cart_pole"}) for i in range(4)]
    for i in range(4):
        g.wait_for_service(Reset, f"/idle{i}/reset")
    for p in procs:
        p.send_signal(signal.SIGINT)
    for p in procs:
        assert p.proc.wait(timeout=15) == 0, p.log_text()
        log = p.log_text()
        assert "start-up" not in log and "Traceback" not in log, log
        assert "exiting" in log
