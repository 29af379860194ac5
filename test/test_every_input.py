"""Issue 19, findings 9-19: each one's minimal reproducer (every one failed on 16196e7).

Most run the node classes in this process (``AlignmentNode(context=..., parameter_overrides=...)``)
and call their callbacks directly with the message that broke them: exact, fast, no discovery.
The params-file, recorder, description and reset-burst ones need real processes and the graph
(``ros_util.Graph``: own domain, LOCALHOST, waits on graph state, stops what it starts). The
property-based fuzz over every input is ``test_fuzz.py``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy (the ROS 2 wheels) is not installed")
pytest.importorskip("maxdt_interfaces", reason="the interface package (msg_defs) is not built")

from rclpy.parameter import Parameter  # noqa: E402

from maxdt_interfaces.msg import TrajectoryBatch  # noqa: E402
from maxdt_interfaces.srv import Reset  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.lqr import lqr_policy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.transfer import sample_traces  # noqa: E402
from maxdt_ros.ros import convert, qos  # noqa: E402
from maxdt_ros.ros.params import ParameterError  # noqa: E402
from maxdt_ros.ros.process import claim_domain  # noqa: E402

from ros_util import graph  # noqa: E402,F401  (fixture)

U32 = 2**32 - 1
U64 = 2**64 - 1
MSD = "mass_spring_damper"


@pytest.fixture(scope="module")
def ctx():
    """An rclpy context of its own (a claimed domain) for nodes built in this process."""
    claim = claim_domain()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=claim.id)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
        claim.release()


def build(cls, ctx, **params):
    return cls(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def traces_msg(n: int = 6, horizon: int = 5, seed: int = 0, iteration: int = 0, domain: str = "source"):
    system = make_system(MSD)
    ro = sample_traces(InProcessEnv(system), lqr_policy(system, 1.0), n, np.random.default_rng(seed), horizon)
    return convert.trajectories_to_msg(ro, domain=domain, system=MSD, role="x", iteration=iteration,
                                       state_names=list(system.state_names))


@pytest.fixture
def alignment(ctx):
    from maxdt_ros.ros.nodes.alignment import AlignmentNode

    made = []

    def make(**params):
        node = build(AlignmentNode, ctx, **{"n_source": 5, "n_target": 5, "source_topic": "/ei/s",
                                            "target_topic": "/ei/t", "output_topic": "/ei/chi", **params})
        made.append(node)
        return node

    yield make
    for node in made:
        node.destroy_node()


def feed_valid(node, iteration: int = 0) -> None:
    node._on_batch("source", traces_msg(seed=1, iteration=iteration))
    node._on_batch("target", traces_msg(seed=2, iteration=iteration, domain="target"))


# --------------------------------------------------------------------------- 9-11, 13, 15: alignment


def test_9_a_batch_claiming_huge_empty_arrays_is_rejected_not_fatal(alignment):
    node = alignment()
    bad = TrajectoryBatch()
    bad.n, bad.horizon, bad.m, bad.k = 0, U32, U32, U32  # empty arrays: "array is too big" on reshape
    node._on_batch("source", bad)
    assert node.rejected == 1 and "TrajectoryBatch" in node.last_error
    feed_valid(node)
    assert node.published == 1


def test_9_one_state_of_1e308_among_the_traces_is_rejected_not_fatal(alignment):
    node = alignment()
    msg = traces_msg(seed=3)
    msg.states[7] = 1e308  # finite: the old check let it through to an IndexError in core/uma.py
    node._on_batch("source", msg)
    assert node.rejected == 1 and "1e+308" in node.last_error
    feed_valid(node)
    assert node.published == 1


def _write_bag(path, states, iteration: int = 0):
    from maxdt_ros import bags

    system = make_system(MSD)
    n, h1, _ = states.shape
    bags.write_traces(path, [dict(states=states, actions=np.zeros((n, h1 - 1, 1)), rewards=np.zeros((n, h1 - 1)),
                                  system=system.name, role="r", iteration=iteration,
                                  state_names=list(system.state_names))])


@pytest.mark.parametrize("case", ["1e308", "iteration 2^63"])
def test_9_13_a_source_bag_with_1e308_or_a_huge_iteration_is_refused_naming_the_file(alignment, tmp_path, case):
    states = np.random.default_rng(0).normal(size=(6, 6, 2))
    if case == "1e308":
        states[2, 3, 1] = 1e308
    _write_bag(tmp_path / "src", states, iteration=2**63 if case != "1e308" else 0)
    _write_bag(tmp_path / "tgt", np.random.default_rng(1).normal(size=(6, 6, 2)))
    with pytest.raises(ParameterError, match="parameter 'source_bag' = .*src"):
        alignment(source_bag=str(tmp_path / "src"), target_bag=str(tmp_path / "tgt"), source_bag_role="",
                  target_bag_role="", source_system=MSD, target_system=MSD)


def test_10_an_empty_batch_of_iteration_2_64_minus_1_does_not_stop_the_alignment(alignment):
    node = alignment()
    bad = TrajectoryBatch()
    bad.n, bad.iteration = 0, U64
    node._on_batch("source", bad)
    assert node.rejected == 1
    feed_valid(node)  # iteration 0: was "ignored (iteration 0 < current 2^64-1)" for good
    assert node.published == 1


def test_11_held_traces_are_bounded_by_n_and_each_iteration_aligns_once(alignment, monkeypatch):
    import maxdt_ros.ros.nodes.alignment as mod

    calls = []
    real = mod.learn_mapping
    monkeypatch.setattr(mod, "learn_mapping", lambda *a, **k: calls.append(1) or real(*a, **k))
    node = alignment()
    for i in range(60):  # 60 distinct batches of 6 traces per domain, same iteration
        node._on_batch("source", traces_msg(seed=100 + i))
        node._on_batch("target", traces_msg(seed=200 + i, domain="target"))
    src, tgt = node.domains["source"], node.domains["target"]
    assert src.count == 5 and tgt.count == 5  # n_source / n_target: all the alignment uses
    assert len(src.seen) <= 1 and sum(s.nbytes for s in src.states) == 5 * 6 * 2 * 8
    assert len(calls) == 1 and node.published == 1
    assert src.ignored == 59 and tgt.ignored == 59
    feed_valid(node, iteration=1)  # a newer iteration still re-triggers (once per domain's batch)
    assert node.published == 3 and len(calls) == 3


@pytest.mark.parametrize("aligner, params", [("gw", "{no_such: 1}"), ("uma", "{kk: 3}"),
                                             ("dynamics", '{"mode": "auto", "typo": 1}')])
def test_15_unknown_aligner_params_are_refused_at_start_up(alignment, aligner, params):
    with pytest.raises(ParameterError, match="parameter 'aligner_params': aligner .*unknown parameters"):
        alignment(aligner=aligner, aligner_params=params)


# --------------------------------------------------------------------------- 16: simulator resets


@pytest.fixture
def simulator(ctx):
    from maxdt_ros.ros.nodes.simulator import SimulatorNode

    made = []

    def make(**params):
        node = build(SimulatorNode, ctx, **params)
        made.append(node)
        return node

    yield make
    for node in made:
        node.destroy_node()


@pytest.mark.parametrize("value", [1e308, 1e7, float("inf")])
def test_16_a_reset_with_a_huge_rate_is_refused(simulator, value):
    node = simulator(system="cart_pole")
    req = convert.reset_request(np.zeros((2, 4)), episode_id=3)
    req.initial_states[3] = value  # theta_dot of env 0
    res = node._on_reset(req, Reset.Response())
    assert not res.success and "initial_states" in res.message and node.counters["rejected_resets"] == 1
    # ... and a valid reset + command steps it as before
    good = np.array([[0.1, 0.0, 0.2, 0.0]])
    res = node._on_reset(convert.reset_request(good, episode_id=4), Reset.Response())
    assert res.success
    node._on_command(convert.actions_to_msg(np.array([[1.0]]), episode_id=4, step=0))
    assert np.array_equal(node._states, node.system.step(good, np.array([[1.0]])))


def test_16_a_start_whose_first_step_is_not_finite_is_refused(simulator):
    node = simulator(system="three_link_cart_pole")
    start = np.zeros((1, node.system.state_dim))
    start[0, 3] = 1e3  # within MAX_ABS_STATE, but one RK4 step from it overflows
    res = node._on_reset(convert.reset_request(start, episode_id=1), Reset.Response())
    assert not res.success and "not finite" in res.message


def test_16_free_run_keeps_its_rate_when_the_state_diverges(simulator, monkeypatch):
    node = simulator(system="cart_pole", mode="freerun")
    published = []
    monkeypatch.setattr(node, "_publish_state", lambda: published.append(node._states.copy()))
    node._states = np.full_like(node._states, 1e200)  # diverges at once
    for _ in range(3):
        node._tick()
    assert len(published) == 3 and np.isfinite(published[-1]).all() and "diverged" in node._last_error


# --------------------------------------------------------------------------- 17: orchestrator progress


def test_17_the_orchestrator_takes_only_its_learners_progress(tmp_path):
    from maxdt_ros.ros.orchestrator import load_graph_experiment
    from maxdt_ros.ros.orchestrator.run import Run

    exp, sc, _ = load_graph_experiment("tiny")
    run = Run.__new__(Run)
    run.exp, run.sc, run.dir, run.done_roles, lines = exp, sc, tmp_path, set(), []
    run.progress, run.log = {"source": [], "target": [], "baseline": []}, lines.append
    total = sc.transfer.improve.iterations

    def msg(**kw):
        d = dict(role="target", phase="target", iteration=1, total_iterations=total, mean_return=-1.0,
                 std_return=0.1, eval_return=float("nan"), wall_time=1.0)
        d.update(kw)
        return convert.progress_to_msg(**d)

    bad = [msg(role="baseline"), msg(phase="fake"), msg(phase="x" * 100_000), msg(role="y" * 100_000),
           msg(iteration=0), msg(iteration=total + 1), msg(total_iterations=total + 7),
           msg(phase="done", iteration=1, total_iterations=1), msg(phase="source"), msg(wall_time=float("nan"))]
    for m in bad:
        run._take_progress("target", m, convert.progress_to_dict)
    run._take_progress("target", msg(), convert.progress_to_dict)
    run._take_progress("target", msg(), convert.progress_to_dict)  # a repeat: kept once
    assert [d["iteration"] for d in run.progress["target"]] == [1] and not run.done_roles
    assert run.rejected_progress == len(bad)
    assert len((tmp_path / "progress.jsonl").read_text().splitlines()) == 1
    assert len(lines) == 3 + 1 and all(len(x) < 400 for x in lines)  # the first few said, the rest counted


# --------------------------------------------------------------------------- 14: params files (processes)


@pytest.mark.parametrize("executable, text, needle", [
    ("simulator", "/**:\n  ros__parameters:\n    seed: -1\n", "parameter 'seed' = -1: must be >= 0"),
    ("simulator", "/**:\n  ros__parameters:\n    batch_size: 1000000000000\n",
     "parameter 'batch_size' = 1000000000000: must be in [1, 100000]"),
    ("recorder", "recorder: {ros__parameters: [unclosed\n", "error"),
    ("simulator", "simulator: {ros__parameters: [unclosed\n", "error"),
    ("alignment", "::: not yaml\n\t- x", "error"),
    ("learner", "learner:\n  ros__parameters: 7\n", "error"),
])
def test_14_a_bad_params_file_exits_2_naming_the_problem_never_a_traceback(graph, tmp_path, executable, text,
                                                                           needle):
    f = tmp_path / "params.yaml"
    f.write_text(text)
    parameters = {"output": str(tmp_path / "bag")} if executable == "recorder" else None
    proc = graph.start(executable, namespace="/ei14", params_file=f, parameters=parameters)
    rc = proc.proc.wait(timeout=60)
    proc.close_log()
    log = proc.log_text()
    assert rc == 2, log
    assert needle in log and "Traceback" not in log and "MemoryError" not in log, log


# --------------------------------------------------------------------------- 12: description (processes)


def test_12_a_foreign_description_message_does_not_derail_a_simulator_client(graph):
    from std_msgs.msg import String

    from maxdt_ros.ros.ros_env import RosEnv

    g = graph
    g.start("simulator", namespace="/ei12", parameters={"system": MSD})
    system = make_system(MSD)
    env = RosEnv(g.node, "/ei12", system, timeout=10.0, connect_timeout=60.0)
    try:
        env.wait_ready()
        pub = g.node.create_publisher(String, "/ei12/description", qos.LATCHED)
        g.wait_until(lambda: pub.get_subscription_count() >= 1, 30, "the client's description subscription")
        starts = system.sample_start(np.random.default_rng(0), 3)
        for text in ("not json {", "[1, 2]", '{"system": 7}', "", "x" * 100_000):
            pub.publish(String(data=text))
            from rclpy.duration import Duration

            assert pub.wait_for_all_acked(Duration(seconds=10))
            s0 = env.reset(starts)  # raised ValueError / AttributeError on 16196e7
            s1 = env.step(np.ones((3, 1)))
            assert np.array_equal(s0, starts) and np.array_equal(s1, system.step(starts, np.ones((3, 1))))
        assert env.stats["foreign_descriptions"] == 5
    finally:
        env.close()


# --------------------------------------------------------------------------- 18: recorder (processes)


def test_18_the_recorder_never_writes_what_its_own_reader_cannot_read_back(graph, tmp_path):
    from rclpy.duration import Duration
    from rclpy.serialization import serialize_message

    from maxdt_ros import bags

    g = graph
    bag = tmp_path / "bag"
    rec = g.start("recorder", parameters={"output": str(bag), "topics": ["/ei18/trajectories"],
                                          "types": ["maxdt_interfaces/msg/TrajectoryBatch"], "flush_period": 0.0})
    pub = g.node.create_publisher(TrajectoryBatch, "/ei18/trajectories", qos.TRAJECTORIES)
    g.wait_until(lambda: pub.get_subscription_count() >= 1, 60, "the recorder to subscribe", procs=[rec])
    good = traces_msg(seed=5)
    empty = TrajectoryBatch()  # decodes, but read_traces refuses an empty batch
    wrong = traces_msg(seed=6)
    wrong.n = 7  # sizes disagree with the data
    raw = bytes(serialize_message(good))
    pub.publish(good)
    for m in (empty, wrong):
        pub.publish(m)
    pub.publish(raw[: len(raw) // 2])  # cut short: does not decode
    pub.publish(good)
    assert pub.wait_for_all_acked(Duration(seconds=10))
    import signal

    rec.send_signal(signal.SIGINT)
    assert rec.proc.wait(timeout=60) == 0, rec.log_text()
    rec.close_log()
    tr = bags.read_traces(bag)  # BagError on 16196e7 ("empty batch")
    assert tr.messages == 1 and tr.duplicates == 1 and tr.n == 6
    info = bags.bag_info(bag)
    assert info["messages"] == 2
    assert json.loads((bag / "recording.json").read_text())["unreadable"] == {"/ei18/trajectories": 3}


# --------------------------------------------------------------------------- 19: reset burst (processes)


def test_19_a_burst_of_40_resets_from_one_client_is_answered(graph):
    g = graph
    g.start("simulator", namespace="/ei19", parameters={"system": MSD})
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    # the client's own response queue deep enough for 40 answers (the simulator's is qos.SERVICE)
    client = g.node.create_client(Reset, "/ei19/reset",
                                  qos_profile=QoSProfile(depth=256, reliability=ReliabilityPolicy.RELIABLE))
    g.wait_until(client.service_is_ready, 60, "the reset service")
    futures = [client.call_async(convert.reset_request(np.zeros((1, 2)), episode_id=i)) for i in range(40)]
    g.wait_until(lambda: all(f.done() for f in futures), 60, "40 answers")
    assert all(f.result().success for f in futures)
    assert sorted(f.result().state.episode_id for f in futures) == list(range(40))
