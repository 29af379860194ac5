"""Targets of their own dimensions (maxdt_ros.core.systems.task_file): task files round trip, refusals
name the bad field, a 6-state/1-action target goes through alignment from a package source to a finite
policy, and a task file equal to the package's cart-pole gives the built-in system's mapping."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from maxdt_ros.core.align import Traces
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system, system_names
from maxdt_ros.core.systems.task_file import (TaskSystem, load_task, resolve_task, save_task, task_document,
                                              task_from_dict)
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, rng_streams, sample_traces, start_policy


@pytest.mark.parametrize("name", system_names())
def test_every_system_round_trips_through_a_task_file(tmp_path, name):
    system = make_system(name)
    doc = task_document(system)
    task = load_task(save_task(tmp_path / "task.yaml", system))
    assert isinstance(task, TaskSystem) and task_document(task) == doc
    for attr in ("state_names", "action_names", "angle_indices", "dt", "horizon"):
        assert getattr(task, attr) == getattr(system, attr), attr
    for attr in ("goal", "Q", "R", "action_limit", "start_spread"):
        np.testing.assert_array_equal(getattr(task, attr), getattr(system, attr), err_msg=attr)
    np.testing.assert_allclose(task.angle_periods, system.angle_periods)
    assert resolve_task(tmp_path / "task.yaml").state_names == system.state_names
    assert resolve_task(name).name == name


def test_a_task_with_a_model_and_degree_angles_round_trips(tmp_path):
    doc = {"name": "spinner", "state_names": "phi phi_dot", "action_names": ["torque"], "dt": 0.05,
           "Q": [[2.0, 0.5], [0.5, 1.0]], "R": [0.1], "action_limit": [2.0], "start_spread": [10.0, 1.0],
           "angles": {"phi": 360}, "safe_box": [90, 10], "model": {"A": [[0, 1], [0, -0.5]], "B": [[0], [3.0]]}}
    task = task_from_dict(doc)
    assert task.state_names == ("phi", "phi_dot") and task.angle_periods == (360.0,)
    from maxdt_ros.core.pg import safe_box

    assert safe_box(task).tolist() == [90.0, 10.0]
    back = load_task(save_task(tmp_path / "t.yaml", task))
    assert task_document(back) == task_document(task)
    # the model: ds/dt = A (s - goal) + B a, integrated by the base class's RK4
    s = back.step(np.array([[1.0, 0.0]]), np.array([[1.0]]))
    assert s[0, 1] > 0 and np.isfinite(s).all()
    with pytest.raises(NotImplementedError, match="no_model: a task without a model"):
        task_from_dict({**doc, "name": "no_model", "model": None}).step(np.zeros((1, 2)), np.zeros((1, 1)))


GOOD = {"name": "t", "state_names": ["x", "x_dot"], "action_names": ["u"], "dt": 0.02, "Q": [1, 0.1], "R": [0.01],
        "action_limit": [1.0], "start_spread": [0.1, 0.1]}


@pytest.mark.parametrize("change, message", [
    ({"Q": None}, "missing field 'Q'"),
    ({"qq": 1}, "unknown field 'qq'"),
    ({"Q": [1, 2, 3]}, "field 'Q'"),
    ({"R": [[1, 2], [3, 4]]}, "field 'R'"),
    ({"dt": -0.1}, "field 'dt'"),
    ({"dt": "fast"}, "field 'dt'"),
    ({"state_names": ["x", "x"]}, "field 'state_names'"),
    ({"action_names": []}, "field 'action_names'"),
    ({"start_spread": [0.1, -1]}, "field 'start_spread'"),
    ({"action_limit": [0.0]}, "field 'action_limit'"),
    ({"goal": [0, 0, 0]}, "field 'goal'"),
    ({"angles": ["theta"]}, "field 'angles': 'theta' is not a state name"),
    ({"angles": {"x": -1}}, "field 'angles'"),
    ({"horizon": 0}, "field 'horizon'"),
    ({"model": {"A": [[0]], "B": [[1]]}}, "field 'model'"),
    ({"safe_box": [1, -1]}, "field 'safe_box'"),
])
def test_bad_task_files_are_refused_naming_the_field(tmp_path, change, message):
    doc = {**GOOD, **change}
    doc = {k: v for k, v in doc.items() if v is not None}
    with pytest.raises(ValueError, match=message):
        task_from_dict(doc, "my_task.yaml")
    import yaml

    p = tmp_path / "task.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError) as err:
        load_task(p)
    assert str(p) in str(err.value) and message.split(":")[0] in str(err.value)


def test_resolve_task_names_what_it_takes():
    with pytest.raises(ValueError, match="unknown system 'cartpole'.*cart_pole.*a task file"):
        resolve_task("cartpole")


def _six_state_task() -> TaskSystem:
    """A known linear 6-state/1-action system: the cart-pole's linearisation (other gains) with a damped
    mass on a spring that the same force drives (ds/dt = A s + B a)."""
    cp = make_system("cart_pole")
    eps = 1e-6
    J = np.stack([cp.derivatives(np.eye(4)[i][None] * eps, np.zeros((1, 1)))[0] / eps for i in range(4)], axis=1)
    Bc = cp.derivatives(np.zeros((1, 4)), np.ones((1, 1)))[0][:, None]
    A = np.zeros((6, 6))
    A[:4, :4] = 1.2 * J
    A[4, 5], A[5, 4], A[5, 5] = 1.0, -4.0, -1.0
    B = np.zeros((6, 1))
    B[:4] = 0.8 * Bc
    B[5, 0] = 0.3
    return task_from_dict({"name": "cart_pole_and_spring", "state_names": ["x", "x_dot", "theta", "theta_dot", "y",
                                                                            "y_dot"],
                           "action_names": ["force"], "dt": 0.02, "Q": [1, 0.1, 10, 0.1, 1, 0.1], "R": [0.01],
                           "action_limit": [30], "start_spread": [0.2, 0.1, 0.1, 0.1, 0.1, 0.1], "angles": ["theta"],
                           "model": {"A": A.tolist(), "B": B.tolist()}})


def _source(seed=1000):
    cp = make_system("cart_pole")
    pi = lqr_policy(cp, 1.0)
    src = sample_traces(InProcessEnv(cp), pi, 20, rng_streams(seed)["source_traces"], 50)
    return cp, pi, Traces(src.states, src.actions, dt=cp.dt)


def test_a_six_state_one_action_target_goes_through_alignment_to_a_finite_policy(tmp_path):
    cp, pi, src = _source()
    six = _six_state_task()
    # the target file as a user would write it (without the model: its dynamics only in its traces)
    doc = task_document(six)
    doc.pop("model")
    import yaml

    (tmp_path / "six.yaml").write_text(yaml.safe_dump(doc))
    target = load_task(tmp_path / "six.yaml")
    assert target.model is None and target.state_dim == 6 and target.action_dim == 1
    tr = sample_traces(InProcessEnv(six), LinearGaussianPolicy.zeros(6, 1, 3.0, "state_bias"), 30,
                       rng_streams(1000)["target_traces"], 25)
    cfg = TransferConfig(aligner={"name": "dynamics"})
    mapping = learn_mapping(src, Traces(tr.states, tr.actions, dt=target.dt), cfg, cp, target, source_policy=pi)
    assert mapping.chi_s.shape == (6, 4) and np.isfinite(mapping.chi_s).all()
    assert mapping.metadata["mode"] == "feasible" and mapping.metadata["target_domain"] == "cart_pole_and_spring"
    # the aligner's fitted target model is the known linear system's (raw units, ds/dt = F s + G a + b)
    tm = mapping.metadata["target_model"]
    np.testing.assert_allclose(np.asarray(tm["G"]), six.model[1], atol=0.05 * np.abs(six.model[1]).max())
    np.testing.assert_allclose(np.asarray(tm["F"]), six.model[0], atol=0.1 * np.abs(six.model[0]).max())
    pol = start_policy("mapped", cfg, target, LinearGaussianPolicy.zeros(6, 1, 1.0, "state_bias"),
                       source_policy=pi, mapping=mapping, source_system=cp)
    assert pol.theta.shape == (7, 1) and np.isfinite(pol.theta).all()


def test_a_task_file_of_the_cart_pole_gives_the_built_in_systems_mapping():
    cp, pi, src = _source()
    robot = make_system("cart_pole", params={"cart_mass": 1.3, "pole_mass": 0.25})
    tr = sample_traces(InProcessEnv(robot), LinearGaussianPolicy.zeros(4, 1, 3.0, "state_bias"), 30,
                       rng_streams(1000)["target_traces"], 25)
    tgt = Traces(tr.states, tr.actions, dt=robot.dt)
    task = task_from_dict(task_document(make_system("cart_pole")))
    for aligner in ({"name": "dynamics"}, {"name": "dynamics", "mode": "feasible"}):
        cfg = TransferConfig(aligner=aligner)
        built_in = learn_mapping(src, tgt, cfg, cp, make_system("cart_pole"), source_policy=pi)
        from_file = learn_mapping(src, tgt, cfg, cp, copy.copy(task), source_policy=pi)
        np.testing.assert_array_equal(from_file.chi_s, built_in.chi_s)
        for key in ("action_map", "reflection_gain", "target_model"):
            assert from_file.metadata.get(key) == built_in.metadata.get(key), key
