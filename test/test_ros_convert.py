"""Message <-> ndarray conversions (no processes: messages only)."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="rclpy (the ROS 2 wheels) is not installed")
pytest.importorskip("maxdt_interfaces", reason="the interface package (msg_defs) is not built")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from maxdt_interfaces.msg import InterStateMapping as MappingMsg, StateBatch, TrajectoryBatch  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.mapping import InterStateMapping  # noqa: E402
from maxdt_ros.core.pg import rollout  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.ros import convert as C  # noqa: E402


def _wire(msg):
    """Through the serializer and back: what a subscriber gets."""
    return deserialize_message(serialize_message(msg), type(msg))


def test_states_round_trip_exactly_with_names():
    rng = np.random.default_rng(0)
    s = rng.standard_normal((5, 4))
    msg = C.states_to_msg(s, episode_id=2**40 + 3, step=17, state_names=["x", "x_dot", "theta", "theta_dot"])
    assert isinstance(msg.states, array.array) and msg.states.typecode == "d"
    back = _wire(msg)
    assert (back.episode_id, back.step, back.n, back.m) == (2**40 + 3, 17, 5, 4)
    out = C.msg_to_states(back, 4, ["x", "x_dot", "theta", "theta_dot"])
    assert np.array_equal(out, s) and out.flags.writeable
    with pytest.raises(C.ConversionError, match="expected 3"):
        C.msg_to_states(back, 3)
    with pytest.raises(C.ConversionError, match="state_names"):
        C.msg_to_states(back, 4, ["a", "b", "c", "d"])
    back.n = 6  # claims more than it holds
    with pytest.raises(C.ConversionError, match="expected 24 values"):
        C.msg_to_states(back)


def test_refilling_a_message_does_not_share_memory():
    s = np.ones((2, 2))
    msg = C.states_to_msg(s, state_names=["x", "x_dot"])
    first = C.msg_to_states(msg)
    C.states_to_msg(2 * s, state_names=["x", "x_dot"], msg=msg)
    assert np.array_equal(first, s) and np.array_equal(C.msg_to_states(msg), 2 * s)


def test_actions_and_reset_round_trip():
    a = np.arange(6.0).reshape(3, 2)
    msg = _wire(C.actions_to_msg(a, episode_id=9, step=4))
    assert np.array_equal(C.msg_to_actions(msg, k=2, n=3), a)
    with pytest.raises(C.ConversionError, match="k = 2"):
        C.msg_to_actions(msg, k=1)
    with pytest.raises(C.ConversionError, match="batch of 4"):
        C.msg_to_actions(msg, n=4)
    req = C.reset_request(a, 5)
    assert np.array_equal(C.request_to_states(req, 2), a) and req.episode_id == 5
    with pytest.raises(C.ConversionError, match="expected 3 state dims"):
        C.request_to_states(req, 3)


def test_non_contiguous_and_integer_input():
    s = np.arange(12, dtype=np.int64).reshape(3, 4)[:, ::2]  # a strided int view
    msg = C.states_to_msg(s)
    assert np.array_equal(C.msg_to_states(msg), s.astype(float))


def test_trajectories_round_trip():
    system = make_system("cart_pole")
    env = InProcessEnv(system)
    pol = LinearGaussianPolicy.random(4, 1, 1.0, np.random.default_rng(1), 0.1)
    ro = rollout(env, pol, system.sample_start(np.random.default_rng(2), 3), 7, np.random.default_rng(3))
    msg = _wire(C.trajectories_to_msg(ro, domain="target", system=system.name, role="target_random",
                                      state_names=system.state_names, iteration=4))
    assert isinstance(msg, TrajectoryBatch) and (msg.n, msg.horizon, msg.m, msg.k) == (3, 7, 4, 1)
    data = C.msg_to_trajectories(msg)
    assert (data.domain, data.system, data.role, data.iteration) == ("target", "cart_pole", "target_random", 4)
    for name in ("states", "actions", "rewards"):
        assert np.array_equal(getattr(data, name), getattr(ro, name))
    assert data.lengths.tolist() == [7, 7, 7]
    assert np.array_equal(data.rollouts().returns, ro.returns)
    with pytest.raises(C.ConversionError, match="disagree"):
        C.trajectories_to_msg(type(ro)(ro.states, ro.actions[:, :-1], ro.rewards))


def test_mapping_round_trip_exactly():
    rng = np.random.default_rng(4)
    a_s, a_t = rng.standard_normal((4, 2)), rng.standard_normal((2, 2))
    m = InterStateMapping(np.linalg.pinv(a_t.T) @ a_s.T, np.linalg.pinv(a_s.T) @ a_t.T, a_s, a_t,
                          source_offset=rng.standard_normal(4), target_offset=rng.standard_normal(2),
                          metadata={"source_domain": "cart_pole", "target_domain": "mass_spring_damper", "k": 4,
                                    "mu": 1.0, "procrustes": 0.25, "n_source": 100, "n_target": 50,
                                    "feature_map": "state"})
    msg = _wire(C.mapping_to_msg(m))
    assert isinstance(msg, MappingMsg) and (msg.source_dim, msg.target_dim, msg.d) == (4, 2, 2)
    back = C.msg_to_mapping(msg)
    for name in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t", "source_offset", "target_offset"):
        assert np.array_equal(getattr(back, name), getattr(m, name)), name
    assert back.metadata["procrustes"] == 0.25 and back.metadata["n_source"] == 100
    x = rng.standard_normal((3, 4))
    assert np.array_equal(back.to_target(x), m.to_target(x))
    msg.source_offset = array.array("d")  # empty offsets mean zero
    assert np.array_equal(C.msg_to_mapping(msg).source_offset, np.zeros(4))
    msg.d = 3
    with pytest.raises(C.ConversionError, match="alpha_s"):
        C.msg_to_mapping(msg)


def test_mapping_metadata_round_trips():
    """aligner, its parameters and scores survive the message (metadata_json), NaN included."""
    from maxdt_ros.core.align import Traces, align
    from maxdt_ros.core.systems import make_system

    sm = make_system("mass_spring_damper")
    rng = np.random.default_rng(6)
    states = rng.standard_normal((3, 6, 2))
    tr = Traces(states, rng.standard_normal((3, 5, 1)))
    m = align("anchored", tr, tr, {"prior": "none", "pairs": [[0, 1, 2.0], [1, 0, 1.0]]})
    assert m.metadata["aligner"] == "anchored" and m.metadata["aligner_params"]["pairs"]
    msg = _wire(C.mapping_to_msg(m))
    assert msg.aligner == "anchored"
    back = C.msg_to_mapping(msg)
    assert back == m  # arrays bit-exact and the whole metadata (json-equal)
    assert math.isnan(back.metadata["procrustes"])
    msg.metadata_json = ""  # an older publisher: the typed fields, with the aligner's name
    old = C.msg_to_mapping(msg)
    assert old.metadata["aligner"] == "anchored" and "aligner_params" not in old.metadata
    msg.metadata_json = "[1, 2]"
    with pytest.raises(C.ConversionError, match="metadata_json"):
        C.msg_to_mapping(msg)


def test_policy_and_progress_round_trip():
    pol = LinearGaussianPolicy.random(4, 2, [0.5, 2.0], np.random.default_rng(5))
    back = C.msg_to_policy(_wire(C.policy_to_msg(pol, system="quadrotor", role="target", iteration=3)))
    assert np.array_equal(back.theta, pol.theta) and np.array_equal(back.sigma, pol.sigma)
    assert back.features == pol.features
    d = C.progress_to_dict(_wire(C.progress_to_msg(role="target", phase="target", iteration=2, total_iterations=5,
                                                   mean_return=-1.5, std_return=0.5, eval_return=-1.0,
                                                   wall_time=3.0)))
    assert d == {"role": "target", "phase": "target", "iteration": 2, "total_iterations": 5, "mean_return": -1.5,
                 "std_return": 0.5, "eval_return": -1.0, "wall_time": 3.0}


def test_state_batch_is_the_documented_type():
    assert StateBatch.get_fields_and_field_types()["states"] == "sequence<double>"


def test_procrustes_log_text_says_when_an_aligner_has_no_score():
    from maxdt_ros.core.mapping import procrustes_text

    assert procrustes_text({"procrustes": 0.25, "aligner": "uma"}) == "Procrustes score 0.25"
    for meta in ({"procrustes": float("nan"), "aligner": "dynamics"}, {"aligner": "dynamics"}):
        assert procrustes_text(meta) == "no Procrustes score: aligner dynamics has no embedding"
