"""Core fixes of issue 14 (item 15, item 8): LQR holds a goal that needs a holding force and
refuses one that is no equilibrium, without changing the optimum of the shipped zero-goal tasks;
error texts carry plain numbers; the mass-spring-damper docstring says its default episode."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from maxdt_ros.core.lqr import equilibrium_input, linearize, lqr, lqr_policy
from maxdt_ros.core.systems import SYSTEMS, make_system


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_zero_goal_tasks_keep_their_lqr_optimum(name):
    system = make_system(name)
    sol = lqr(system)
    assert np.array_equal(sol.u_eq, np.zeros(system.action_dim))
    A, B = linearize(system)  # at (goal, 0), as before the feed-forward existed
    P = scipy.linalg.solve_discrete_are(A, B, system.Q, system.R)
    K = np.linalg.solve(system.R + B.T @ P @ B, B.T @ P @ A)
    assert np.array_equal(sol.K, K)
    theta = lqr_policy(system, 1.0).theta
    assert np.array_equal(theta[-1], K @ system.goal)  # the bias row: no feed-forward


def test_goal_needing_a_holding_force_is_reached():
    """Mass-spring-damper at x = 1: the equilibrium input is F = K x = spring (exactly, a linear
    system), and the closed loop settles at the goal (without the feed-forward it stopped at
    K_lqr / (K_lqr + spring) of the way: 0.888 with the defaults)."""
    system = make_system("mass_spring_damper", params={"spring": 1.5}, goal=[1.0, 0.0])
    u = equilibrium_input(system)
    assert u == pytest.approx([1.5], abs=1e-9)
    pol = lqr_policy(system, 1.0)
    x = np.zeros((1, 2))
    for _ in range(3000):
        x = system.step(x, pol.mean(x))
    assert np.allclose(x, [[1.0, 0.0]], atol=1e-9), x


def test_a_goal_that_is_no_equilibrium_is_refused():
    system = make_system("cart_pole", goal=[0.0, 0.0, 0.3, 0.0])  # a pole held at 0.3 rad
    with pytest.raises(ValueError, match="is not an equilibrium"):
        lqr(system)
    # a holding force beyond the action limit is refused too
    system = make_system("mass_spring_damper", goal=[30.0, 0.0])  # needs 30 N, the limit is 20 N
    with pytest.raises(ValueError, match=r"action limits \[20.0\]"):
        lqr(system)


def test_error_texts_carry_plain_numbers():
    system = make_system("cart_pole")
    with pytest.raises(ValueError) as exc:
        system.check_states(np.array([[0.0, np.inf, 0.0, 0.0]]))
    assert "non-finite value inf at index (0, 1)" in str(exc.value) and "np.float64" not in str(exc.value)
    with pytest.raises(ValueError) as exc:
        make_system("cart_pole", params={"pole_mass": np.float64(-1.0)})
    assert "got -1.0" in str(exc.value) and "np.float64" not in str(exc.value)


def test_mass_spring_damper_docstring_says_its_episode():
    cls = SYSTEMS["mass_spring_damper"]
    seconds = cls.default_dt * cls.default_horizon
    assert f"default {seconds:g} s episode" in cls.__doc__


def test_policy_parameters_documents_the_roles_sent():
    """PolicyParameters.msg names every role a learner puts in it (item 14)."""
    import re
    from pathlib import Path

    from maxdt_ros.ros.nodes.learner_params import PARAMETERS

    repo = Path(__file__).resolve().parents[1]
    msg = (repo / "msg_defs" / "msg" / "PolicyParameters.msg").read_text()
    line = next(ln for ln in msg.splitlines() if ln.startswith("string role"))
    documented = set(re.findall(r"[a-z_]+", line.split("#", 1)[1]))
    learner = "".join((repo / "maxdt_ros" / "ros" / "nodes" / f).read_text() for f in ("learner.py", "learner_roles.py"))
    literal = set(re.findall(r'policy_to_msg\([^)]*role="([a-z_]+)"', learner))
    role_param = next(p for p in PARAMETERS if p.name == "role")
    sent = literal | {r for r in ("source", "target", "baseline") if role_param.check(r) is None}
    assert literal == {"source_optimal"} and documented == sent, (documented, sent)


def test_results_file_template_gives_each_run_its_own_file(monkeypatch):
    import os

    from maxdt_ros.ros.params import expand_path

    a = expand_path("maxdt_results/{role}-{time}-{pid}.json", role="target")
    assert a.startswith("maxdt_results/target-") and a.endswith(f"-{os.getpid()}.json") and "{" not in a
    assert expand_path("/x/{node}.json", node="/target/learner") == "/x/target_learner.json"
    assert expand_path("") == "" and expand_path("plain.json") == "plain.json"
    assert expand_path("~/r.json") == os.path.expanduser("~/r.json")
