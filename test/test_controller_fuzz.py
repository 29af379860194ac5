"""Issue 25: a fuzz of the controller's inputs with 0 non-finite or out-of-limit commands.

Two controllers on one state topic and one policy topic: A commands on each state (limit 5), B at
200 Hz from the latest state with a padded command (3 values, the action at index 0, the rest
``safe_command``'s: 1, -1), both starting from a policy file. Hypothesis draws bursts of JointState
messages (joints missing, renamed, duplicated; position and velocity of any length; NaN, inf,
±1e308, subnormals, -0.0, and finite states whose θᵀΦ(s) overflows) and PolicyParameters messages
(another system or none, wrong shapes and feature maps, θ up to ±1e308 and NaN, σ = 0, negative or
NaN, iterations from 0 to 2^64 - 1, roles), about one in five a policy. Asserted on the robot side:
every command A or B sent is finite and within ±5, B's padding is always (1, -1); both are alive,
counted refusals of both kinds, and afterwards run a newer valid policy exactly.

Size: ``MAXDT_CONTROLLER_FUZZ_MESSAGES`` (default 5000 messages; the long run, e.g. 50000, is the
same test); ``MAXDT_FUZZ_SEED`` picks the inputs (default 25). An in-process fuzz of the command
path itself (MeanPolicy + CommandShape, ``MAXDT_CONTROLLER_FUZZ_EXAMPLES``, default 1000) beside it.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

pytest.importorskip("hypothesis", reason="hypothesis is not installed (requirements/test.txt)")

from hypothesis import HealthCheck, Phase, given, seed, settings, strategies as st  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from maxdt_ros.ros import qos  # noqa: E402
from maxdt_ros.ros.nodes import controller as C  # noqa: E402

from ros_util import graph  # noqa: E402,F401  (fixture)
from test_controller import START, THETA, _joint_state, _policy  # noqa: E402

pytestmark = pytest.mark.fuzz

MESSAGES = int(os.environ.get("MAXDT_CONTROLLER_FUZZ_MESSAGES", "5000"))
EXAMPLES = int(os.environ.get("MAXDT_CONTROLLER_FUZZ_EXAMPLES", "1000"))
SEED = int(os.environ.get("MAXDT_FUZZ_SEED", "25"))
PER_EXAMPLE = 10
LIMIT = 5.0
SAFE = [0.0, 1.0, -1.0]

SPECIAL = [0.0, -0.0, 1.0, -1.0, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -5e-324, 1e154, -1e154, 1e-300,
           float("nan"), float("inf"), float("-inf")]
values = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-10.0, 10.0))
finite = st.one_of(st.sampled_from([v for v in SPECIAL if np.isfinite(v)]), st.floats(-1e308, 1e308),
                   st.floats(-10.0, 10.0))


@st.composite
def joint_states(draw):
    if draw(st.booleans()):  # well-formed, finite (often huge): the command path's overflow
        return _joint_state(*draw(st.lists(finite, min_size=4, max_size=4)))
    names = draw(st.one_of(st.just(["pole", "cart"]), st.lists(st.sampled_from(["cart", "pole", "hinge", ""]),
                                                                 max_size=4)))
    n = len(names)
    sizes = st.one_of(st.just(n), st.integers(0, 5))
    return JointState(name=names, position=draw(st.lists(values, min_size=draw(sizes), max_size=5)),
                      velocity=draw(st.lists(values, min_size=draw(sizes), max_size=5)))


@st.composite
def policies(draw):
    from maxdt_interfaces.msg import PolicyParameters

    n_features = draw(st.sampled_from([5, 5, 5, 4, 6, 0, 7]))
    k = draw(st.sampled_from([1, 1, 1, 0, 2]))
    size = n_features * k + draw(st.sampled_from([0, 0, 0, -1, 1]))
    theta = draw(st.lists(st.one_of(finite, values), min_size=max(size, 0), max_size=max(size, 0)))
    sigma = draw(st.lists(st.sampled_from([1.0, 0.0, -1.0, float("nan"), 0.5]), min_size=k, max_size=k + 1))
    return PolicyParameters(system=draw(st.sampled_from(["cart_pole"] * 4 + ["quadrotor", ""])),
                            role=draw(st.sampled_from(["target", "source", ""])),
                            iteration=draw(st.one_of(st.integers(0, 1000), st.sampled_from([0, 2 ** 63, 2 ** 64 - 1]))),
                            n_features=n_features, k=k, theta=theta, sigma=sigma,
                            feature_map=draw(st.sampled_from(["state_bias"] * 4 + ["state", "", "cubic"])))


bursts = st.lists(st.one_of(joint_states(), joint_states(), joint_states(), joint_states(), policies()),
                  min_size=PER_EXAMPLE, max_size=PER_EXAMPLE)


def test_fuzz_states_and_policies_give_only_finite_commands_within_limits(graph, tmp_path):
    from maxdt_interfaces.msg import PolicyParameters

    g = graph
    state_pub = g.node.create_publisher(JointState, "/fzc/joint_states", qos_profile_sensor_data)
    policy_pub = g.node.create_publisher(PolicyParameters, "/fzc/policy", qos.LATCHED)
    commands = {"a": [], "b": []}
    for key in commands:
        g.node.create_subscription(Float64MultiArray, f"/fz{key}/command",
                                   lambda m, key=key: commands[key].append(list(m.data)), qos.FREERUN_COMMAND)
    base = {"policy_file": str(_policy(tmp_path)), "policy_topic": "/fzc/policy",
            "state_topic": "/fzc/joint_states", "command_topic": "command", "joints": ["cart", "pole"],
            "action_limit": [LIMIT]}
    a = g.start("controller", namespace="/fza", label="fza", parameters=base)
    b = g.start("controller", namespace="/fzb", label="fzb",
                parameters=dict(base, rate=200.0, command_size=3, command_indices=[0], safe_command=SAFE))
    g.wait_until(lambda: state_pub.get_subscription_count() >= 2 and policy_pub.get_subscription_count() >= 2
                 and g.node.count_publishers("/fza/command") >= 1 and g.node.count_publishers("/fzb/command") >= 1,
                 START, "the controllers' topics")
    sent = {"states": 0, "policies": 0}

    @seed(SEED)
    @settings(max_examples=max(1, MESSAGES // PER_EXAMPLE), deadline=None, database=None,
              phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    @given(burst=bursts)
    def one(burst):
        for msg in burst:
            if isinstance(msg, JointState):
                state_pub.publish(msg)
                sent["states"] += 1
            else:
                policy_pub.publish(msg)
                sent["policies"] += 1
        g.spin(0.0)

    t0 = time.monotonic()
    one()
    fuzz_s = time.monotonic() - t0
    assert a.alive() and b.alive()
    # afterwards: a newer valid policy than any drawn, run exactly
    from maxdt_ros.core.policy import LinearGaussianPolicy
    from maxdt_ros.ros.convert import policy_to_msg

    policy_pub.publish(policy_to_msg(LinearGaussianPolicy(THETA * 0.1, 1.0), system="cart_pole", role="target",
                                     iteration=2 ** 64 - 1))
    pub_state = _joint_state(0.0, 0.0, 0.2, 0.0)  # a = 0.1 * (10 * 0.2 + 0.5) = 0.25

    def answered():
        state_pub.publish(pub_state)
        return (commands["a"] and np.allclose(commands["a"][-1], [0.25]) and commands["b"]
                and np.allclose(commands["b"][-1], [0.25, 1.0, -1.0]))

    g.wait_until(answered, 30.0, "commands of the valid policy after the fuzz", procs=[a, b])
    st_a = g.wait_json("/fza/controller/status", lambda d: d["commands"] > 0)
    st_b = g.wait_json("/fzb/controller/status", lambda d: d["commands"] > 0)
    for key, cmds in commands.items():
        arr = np.asarray(cmds, dtype=np.float64)
        assert np.isfinite(arr).all(), f"{key}: a non-finite command"
        assert (np.abs(arr[:, 0]) <= LIMIT).all(), f"{key}: a command beyond the limit: {arr[:, 0].max()}"
    assert all(len(c) == 1 for c in commands["a"])
    assert all(len(c) == 3 and c[1:] == [1.0, -1.0] for c in commands["b"])
    for d in (st_a, st_b):
        assert d["refused_states"] > 0 and d["refused_policies"] > 0 and d["policies"] > 1, d
        assert d["refused_by_reason"].get("command_not_finite", 0) > 0, d
    print(f"controller fuzz: {sent['states']} states + {sent['policies']} policies in {fuzz_s:.1f} s; "
          f"A: {st_a['states']} states taken, {st_a['commands']} commands, {st_a['refused_states']} states and "
          f"{st_a['refused_policies']} policies refused ({st_a['refused_by_reason']}); B: {st_b['commands']} "
          f"commands, {st_b['refused_states']} states refused; every command finite and within ±{LIMIT:g}")
    assert sent["states"] + sent["policies"] >= MESSAGES - PER_EXAMPLE


@st.composite
def command_cases(draw):
    m = 4
    k = draw(st.integers(1, 3))
    features = draw(st.sampled_from(["state_bias", "state"]))
    n = m + (features == "state_bias")
    theta = np.array(draw(st.lists(finite, min_size=n * k, max_size=n * k))).reshape(n, k)
    limit = np.array(draw(st.lists(st.floats(1e-300, 1e300), min_size=k, max_size=k)))
    state = np.array(draw(st.lists(finite, min_size=m, max_size=m)))
    size = k + draw(st.integers(0, 3))
    indices = draw(st.permutations(list(range(size))))[:k]
    safe = [0.0] * size
    return theta, features, limit, state, size, indices, safe


def test_fuzz_the_command_path_in_process():
    count = {"refused": 0, "commands": 0}

    @seed(SEED)
    @settings(max_examples=EXAMPLES, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(case=command_cases())
    def one(case):
        theta, features, limit, state, size, indices, safe = case
        shape = C.CommandShape(limit, size, indices, safe)
        a = C.MeanPolicy(theta, features).mean(state)
        cmd = shape.command(a)
        if cmd is None:
            assert not np.isfinite(a).all()
            count["refused"] += 1
            return
        count["commands"] += 1
        cmd = np.asarray(cmd)
        assert cmd.shape == (size,) and np.isfinite(cmd).all()
        assert (np.abs(cmd[indices]) <= limit).all()
        assert np.array_equal(cmd[indices], np.clip(a, -limit, limit))
        rest = [i for i in range(size) if i not in indices]
        assert (cmd[rest] == 0.0).all()

    one()
    assert count["refused"] > 0 and count["commands"] > 0, count
