"""The recorder node as a real process: a recorded session reads back (rosbags and the independent
mcap-ros2-support reader) with the published counts and arrays; SIGKILL leaves the flushed part
readable; offline alignment from the bag equals the core's on the same arrays; bad parameters."""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from ros_util import Graph, graph  # noqa: E402,F401  (fixture)

from maxdt_interfaces.msg import InterStateMapping as MappingMsg  # noqa: E402
from maxdt_interfaces.msg import LearningProgress, StateBatch, TrajectoryBatch  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from maxdt_ros import bags  # noqa: E402
from maxdt_ros.bags import align_from_bags  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, sample_traces  # noqa: E402
from maxdt_ros.ros import convert, qos  # noqa: E402

TRAJ = "maxdt_interfaces/msg/TrajectoryBatch"
STATE = "maxdt_interfaces/msg/StateBatch"
#: a burst of test messages must not overrun a publisher's history before the recorder acks it
BURST = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
START_TIMEOUT = 30.0


def _rollouts(system_name: str, n: int, horizon: int, seed: int, batches: int):
    system = make_system(system_name)
    env = InProcessEnv(system)
    rng = np.random.default_rng(seed)
    policy = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, sigma=1.0)
    return system, [sample_traces(env, policy, n, rng, horizon=horizon) for _ in range(batches)]


def _wait_matched(g: Graph, pubs, rec) -> None:
    g.wait_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs), START_TIMEOUT,
                 "the recorder to subscribe", procs=[rec])


def _acked(pubs) -> None:
    for p in pubs:
        assert p.wait_for_all_acked(Duration(seconds=10)), f"{p.topic_name}: not acknowledged by the recorder"


def _stop(rec, sig, timeout: float = 30.0) -> int:
    rec.send_signal(sig)
    rc = rec.proc.wait(timeout=timeout)
    rec.close_log()
    return rc


def _mcap_messages(bag) -> dict:
    """topic -> decoded messages, read with mcap + mcap-ros2-support from every storage file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict = {}
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            for _, channel, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                out.setdefault(channel.topic, []).append(msg)
    return out


@pytest.mark.parametrize("storage,sig", [("mcap", signal.SIGINT), ("sqlite3", signal.SIGTERM)],
                         ids=["mcap-SIGINT", "sqlite3-SIGTERM"])
def test_recorded_session_reads_back_with_counts_and_arrays(graph, tmp_path, storage, sig):
    g = graph
    bag = tmp_path / "bag"
    topics = {"/run/source/trajectories": TRAJ, "/run/target/trajectories": TRAJ, "/run/target/state": STATE}
    rec = g.start("recorder", parameters={"output": str(bag), "storage": storage, "topics": list(topics),
                                          "types": list(topics.values())})
    src_pub = g.node.create_publisher(TrajectoryBatch, "/run/source/trajectories", qos.TRAJECTORIES)
    tgt_pub = g.node.create_publisher(TrajectoryBatch, "/run/target/trajectories", qos.TRAJECTORIES)
    st_pub = g.node.create_publisher(StateBatch, "/run/target/state", BURST)
    pubs = [src_pub, tgt_pub, st_pub]
    _wait_matched(g, pubs, rec)

    s_sys, src = _rollouts("cart_pole", 4, 15, 0, 3)
    t_sys, tgt = _rollouts("mass_spring_damper", 3, 10, 1, 2)
    for i, ro in enumerate(src):
        src_pub.publish(convert.trajectories_to_msg(ro, domain="source", system=s_sys.name, role="source_optimal",
                                                    state_names=s_sys.state_names, iteration=i))
    for i, ro in enumerate(tgt):
        tgt_pub.publish(convert.trajectories_to_msg(ro, domain="target", system=t_sys.name, role="target_random",
                                                    state_names=t_sys.state_names, iteration=i))
    states = [np.random.default_rng(7).normal(size=(5, 2)) + i for i in range(40)]
    for i, s in enumerate(states):
        st_pub.publish(convert.states_to_msg(s, episode_id=3, step=i, state_names=t_sys.state_names))
    _acked(pubs)
    assert _stop(rec, sig) == 0, rec.log_text(4000)

    expected = {"/run/source/trajectories": 3, "/run/target/trajectories": 2, "/run/target/state": 40}
    # rosbags
    info = bags.bag_info(bag)
    assert info["storage"] == storage
    assert {t["topic"]: t["count"] for t in info["topics"]} == expected
    got_states = [m for tp, _, _, m in bags.iter_messages(bag, ["/run/target/state"])]
    assert [m.step for m in got_states] == list(range(40))
    for m, s in zip(got_states, states):
        np.testing.assert_array_equal(np.asarray(m.states).reshape(5, 2), s)
    sr = bags.read_traces(bag, "source_optimal")
    np.testing.assert_array_equal(sr.states, np.concatenate([ro.states for ro in src]))
    np.testing.assert_array_equal(sr.actions, np.concatenate([ro.actions for ro in src]))
    np.testing.assert_array_equal(sr.rewards, np.concatenate([ro.rewards for ro in src]))
    tr = bags.read_traces(bag, "target_random")
    np.testing.assert_array_equal(tr.states, np.concatenate([ro.states for ro in tgt]))
    # the recorder's own report
    report = json.loads((bag / "recording.json").read_text())
    assert {t: v["count"] for t, v in report["topics"].items()} == expected and report["clean_exit"]
    assert "closed" in rec.log_text() and "/run/target/state: 40" in rec.log_text()
    # the independent reader (MCAP only): same counts, same arrays, from the schemas in the file
    if storage == "mcap":
        msgs = _mcap_messages(bag)
        assert {t: len(v) for t, v in msgs.items()} == expected
        np.testing.assert_array_equal(
            np.concatenate([np.asarray(m.states).reshape(m.n, m.horizon + 1, m.m) for m in msgs["/run/source/trajectories"]]),
            sr.states)
        for m, s in zip(msgs["/run/target/state"], states):
            np.testing.assert_array_equal(np.asarray(m.states).reshape(5, 2), s)

    # offline Phase I from the bag == the core on the published arrays, exactly
    cfg = TransferConfig(k=3, aligner="uma")
    mapping, _, _ = align_from_bags(bag, bag, cfg, source_role="source_optimal", target_role="target_random")
    ref = learn_mapping(np.concatenate([ro.states for ro in src]), np.concatenate([ro.states for ro in tgt]), cfg,
                        s_sys, t_sys)
    np.testing.assert_array_equal(mapping.chi_s, ref.chi_s)
    np.testing.assert_array_equal(mapping.chi_s_pinv, ref.chi_s_pinv)
    assert mapping.metadata["procrustes"] == ref.metadata["procrustes"]


def test_offline_alignment_from_the_bag_equals_the_online_alignment(graph, tmp_path):
    """The alignment node publishes χ_S from live trajectories while the recorder records them (and
    χ_S); `align_from_bags` on the bag, with the node's n_S, n_T and k, gives the same χ_S exactly."""
    g = graph
    bag = tmp_path / "online"
    src_t, tgt_t, map_t = "/al/source/trajectories", "/al/target/trajectories", "/al/chi_s"
    rec = g.start("recorder", parameters={
        "output": str(bag), "topics": [src_t, tgt_t, map_t], "types": [TRAJ, TRAJ, "maxdt_interfaces/msg/InterStateMapping"],
        "transient_local_topics": [map_t], "flush_every": 1})
    al = g.start("alignment", namespace="/al", parameters={
        "source_topic": src_t, "target_topic": tgt_t, "output_topic": map_t, "n_source": 8, "n_target": 6, "aligner": "uma", "k": 3})
    online = g.subscribe(MappingMsg, map_t, qos.LATCHED)
    src_pub = g.node.create_publisher(TrajectoryBatch, src_t, qos.TRAJECTORIES)
    tgt_pub = g.node.create_publisher(TrajectoryBatch, tgt_t, qos.TRAJECTORIES)
    g.wait_until(lambda: src_pub.get_subscription_count() >= 2 and tgt_pub.get_subscription_count() >= 2,
                 START_TIMEOUT, "the recorder and the alignment node to subscribe", procs=[rec, al])
    s_sys, src = _rollouts("cart_pole", 4, 12, 11, 3)  # 12 source traces: the first 8 are aligned
    t_sys, tgt = _rollouts("mass_spring_damper", 3, 9, 12, 2)
    for ro in src:
        src_pub.publish(convert.trajectories_to_msg(ro, domain="source", system=s_sys.name, role="source_optimal"))
    for ro in tgt:
        tgt_pub.publish(convert.trajectories_to_msg(ro, domain="target", system=t_sys.name, role="target_random"))
    _acked([src_pub, tgt_pub])
    g.wait_until(lambda: online, 60.0, "chi_S from the alignment node", procs=[rec, al])
    g.wait_until(lambda: "flushed: 6 messages readable" in rec.log_text(), 20.0,
                 "the recorder to hold the 5 batches and chi_S", procs=[rec])
    assert _stop(rec, signal.SIGINT) == 0, rec.log_text(3000)

    live = convert.msg_to_mapping(online[-1])
    offline, s_tr, t_tr = align_from_bags(bag, bag, TransferConfig(k=3, aligner="uma"), source_topic=src_t, target_topic=tgt_t,
                                          n_source=8, n_target=6)
    assert (s_tr.n, t_tr.n) == (8, 6)
    for name in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t"):
        np.testing.assert_array_equal(getattr(offline, name), getattr(live, name))
    assert offline.metadata["procrustes"] == live.metadata["procrustes"]
    # the recorded χ_S too (published once or, when a source batch arrives after the first alignment,
    # again; the probe may see only the latest: latched, depth 1). The node aligns the first n_S / n_T
    # traces in arrival order, so every publication is the same
    recorded = [m for _, _, _, m in bags.iter_messages(bag, [map_t])]
    assert recorded
    for m in recorded:
        np.testing.assert_array_equal(np.asarray(m.chi_s).reshape(m.target_dim, m.source_dim), offline.chi_s)
    # the alignment node reading the bag instead of live topics publishes the same χ_S
    al_bag = g.start("alignment", namespace="/albag", parameters={
        "source_bag": str(bag), "target_bag": str(bag), "source_bag_topic": src_t, "target_bag_topic": tgt_t,
        "output_topic": "/albag/chi_s", "n_source": 8, "n_target": 6, "aligner": "uma", "k": 3})
    from_bag = g.subscribe(MappingMsg, "/albag/chi_s", qos.LATCHED)
    g.wait_until(lambda: from_bag, 60.0, "chi_S from the alignment node reading the bag", procs=[al_bag])
    got = convert.msg_to_mapping(from_bag[-1])
    for name in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t"):
        np.testing.assert_array_equal(getattr(got, name), getattr(live, name))
    assert "read 8 source traces (cart_pole, role source_optimal, H=12)" in al_bag.log_text()
    g.wait_until(lambda: ("alignment", "/albag") in g.node.get_node_names_and_namespaces(), START_TIMEOUT,
                 "the bag-reading alignment node in the graph", procs=[al_bag])
    assert not [t for t, _ in g.node.get_subscriber_names_and_types_by_node("alignment", "/albag")
                if t.endswith("/trajectories")]  # no live topic for a domain that comes from a bag


@pytest.mark.parametrize("params, needle", [
    ({"source_bag": "/no/such/bag"}, "parameter 'source_bag' = '/no/such/bag': /no/such/bag: no such bag"),
    ({"target_bag": "BAG", "target_bag_role": "nobody"}, "no trajectories with role='nobody'"),
    ({"source_bag": "BAG", "n_source": 500}, "holds 20 source traces, n_source = 500"),
])
def test_alignment_node_with_a_bad_bag_exits_2_naming_it(graph, tmp_path, params, needle):
    store = bags.make_typestore()
    s_sys, src = _rollouts("cart_pole", 4, 6, 1, 5)
    with bags.BagWriter(tmp_path / "bag", typestore=store) as w:
        w.add_topic("/t", TRAJ)
        for i, ro in enumerate(src):
            w.write("/t", bags.serialize_trajectories(store, ro.states, ro.actions, ro.rewards, system=s_sys.name,
                                                      role="source_optimal"), 10 + i)
    params = {k: (str(tmp_path / "bag") if v == "BAG" else v) for k, v in params.items()}
    proc = graph.start("alignment", namespace="/badbag", parameters=params)
    rc = proc.proc.wait(timeout=30)
    assert rc == 2, proc.log_text()
    assert needle in proc.log_text()
    assert "Traceback" not in proc.log_text()


def test_sigkill_leaves_the_flushed_part_readable(graph, tmp_path):
    """Types from the graph; a flush every 4 messages; killed after 10: the first 8 decode."""
    g = graph
    bag = tmp_path / "killed"
    rec = g.start("recorder", parameters={"output": str(bag), "topics": ["/k/trajectories"], "flush_every": 4,
                                          "flush_period": 0.0})
    pub = g.node.create_publisher(TrajectoryBatch, "/k/trajectories", qos.TRAJECTORIES)
    _wait_matched(g, [pub], rec)
    system, batches = _rollouts("cart_pole", 2, 6, 3, 10)
    for i, ro in enumerate(batches):
        pub.publish(convert.trajectories_to_msg(ro, system=system.name, role="source_optimal", iteration=i))
    _acked([pub])
    g.wait_until(lambda: "flushed: 8 messages readable in 2 files" in rec.log_text(), 20.0,
                 "the recorder's second flush", procs=[rec])
    assert _stop(rec, signal.SIGKILL) == -signal.SIGKILL

    assert not (bag / "recording.json").exists()
    tr = bags.read_traces(bag)
    assert tr.iterations.tolist() == [i for i in range(8) for _ in range(2)]
    np.testing.assert_array_equal(tr.states, np.concatenate([ro.states for ro in batches[:8]]))
    info = bags.bag_info(bag)
    assert info["messages"] == 8 and len(info["files"]) == 2 and info["unfinished_files"]
    assert {t: len(v) for t, v in _mcap_messages(bag).items()} == {"/k/trajectories": 8}


def test_a_stopping_recorder_records_until_its_publishers_leave(graph, tmp_path):
    """With ``drain_wait_publishers`` (the orchestrator's setting), a recorder stopped while its
    publishers are still stopping (a killed orchestrator: every node gets SIGTERM at once) records
    what they publish after its signal, and closes as soon as they have left the graph."""
    import time

    g = graph
    bag = tmp_path / "late"
    rec = g.start("recorder", parameters={"output": str(bag), "topics": ["/late/trajectories"], "types": [TRAJ],
                                          "drain_wait_publishers": 30.0})
    pub = g.node.create_publisher(TrajectoryBatch, "/late/trajectories", qos.TRAJECTORIES)
    _wait_matched(g, [pub], rec)
    system, batches = _rollouts("cart_pole", 2, 5, 4, 4)
    msgs = [convert.trajectories_to_msg(ro, system=system.name, role="target/target", iteration=i)
            for i, ro in enumerate(batches)]
    pub.publish(msgs[0])
    _acked([pub])
    rec.send_signal(signal.SIGTERM)
    g.wait_until(lambda: "stopping: waiting up to 30 s for the 1 publishers" in rec.log_text(), 20.0,
                 "the recorder to wait for its publisher", procs=[rec])
    for m in msgs[1:]:  # published after the recorder's stop signal
        pub.publish(m)
    _acked([pub])
    t0 = time.monotonic()
    g.node.destroy_publisher(pub)
    assert rec.proc.wait(timeout=30) == 0, rec.log_text(3000)
    assert time.monotonic() - t0 < 10.0  # it noticed the publisher leave, it did not wait out the 30 s
    tr = bags.read_traces(bag)
    assert tr.iterations.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    np.testing.assert_array_equal(tr.states, np.concatenate([ro.states for ro in batches]))
    summary = json.loads((bag / "recording.json").read_text())
    # the 3 batches published after the signal, and batch 0 too where it was still queued when the signal
    # landed (its publisher's ack means the reader's middleware has it, not that the recorder took it)
    assert summary["clean_exit"] is True and summary["drained_on_stop"] in (3, 4), summary


def test_skip_copies_writes_each_batch_once_across_bags(graph, tmp_path):
    """skip_copies: a batch an earlier bag holds, or one already written, is not written again
    (a re-published batch has a new stamp but the same topic, role, iteration and arrays); a batch
    with the same key but other arrays is written."""
    g = graph
    store = bags.make_typestore()
    system, batches = _rollouts("cart_pole", 2, 5, 8, 3)
    msgs = [convert.trajectories_to_msg(ro, system=system.name, role="target/target", iteration=i)
            for i, ro in enumerate(batches)]
    with bags.BagWriter(tmp_path / "bag", typestore=store) as w:  # the earlier bag holds batch 0
        w.add_topic("/sc/rollouts", TRAJ)
        ro = batches[0]
        w.write("/sc/rollouts", bags.serialize_trajectories(store, ro.states, ro.actions, ro.rewards,
                                                            system=system.name, role="target/target"), 5)
    rec = g.start("recorder", parameters={"output": str(tmp_path / "bag.resume1"), "topics": ["/sc/rollouts"],
                                          "types": [TRAJ], "skip_copies": True,
                                          "previous_bags": [str(tmp_path / "bag")]})
    pub = g.node.create_publisher(TrajectoryBatch, "/sc/rollouts", BURST)
    _wait_matched(g, [pub], rec)
    other = convert.trajectories_to_msg(batches[2], system=system.name, role="target/target", iteration=1)
    for m in (msgs[0], msgs[1], msgs[1], other, msgs[2]):
        m.header.stamp = g.node.get_clock().now().to_msg()
        pub.publish(m)
    _acked([pub])
    g.wait_until(lambda: "skipped an exact copy of a recorded batch (2 so far)" in rec.log_text(), 20.0,
                 "the recorder to skip the two copies", procs=[rec])
    assert _stop(rec, signal.SIGINT) == 0, rec.log_text(3000)
    got = [m for _, _, _, m in bags.iter_messages(tmp_path / "bag.resume1")]
    assert [int(m.iteration) for m in got] == [1, 1, 2]
    np.testing.assert_array_equal(np.asarray(got[1].states).reshape(batches[2].states.shape), batches[2].states)
    summary = json.loads((tmp_path / "bag.resume1" / "recording.json").read_text())
    assert summary["skipped_copies"] == {"/sc/rollouts": 2}
    tr = bags.read_traces(tmp_path)  # the folder as a run: bag, then bag.resume1, each batch once
    assert tr.iterations.tolist() == [0, 0, 1, 1, 1, 1, 2, 2] and tr.duplicates == 0


def test_records_every_interface_topic_by_default_and_survives_two_sigints(graph, tmp_path):
    g = graph
    bag = tmp_path / "all"
    rec = g.start("recorder", parameters={"output": str(bag)})
    prog = g.node.create_publisher(LearningProgress, "/a/progress", qos.PROGRESS)
    other = g.node.create_publisher(String, "/a/chatter", BURST)
    _wait_matched(g, [prog], rec)
    for i in range(3):
        prog.publish(LearningProgress(role="target", phase="target", iteration=i, total_iterations=3))
        other.publish(String(data=f"hello {i}"))
    _acked([prog])
    rec.send_signal(signal.SIGINT)
    assert _stop(rec, signal.SIGINT) == 0, rec.log_text(4000)
    info = bags.bag_info(bag)
    assert [(t["topic"], t["count"], t["durability"]) for t in info["topics"]] == [("/a/progress", 3, "transient_local")]
    assert [m.iteration for _, _, _, m in bags.iter_messages(bag)] == [0, 1, 2]


def test_bad_parameters_are_named(graph, tmp_path):
    g = graph
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "x").write_text("")
    cases = [
        ({"output": str(tmp_path / "a"), "topics": ["/x", "/y"], "types": [TRAJ]}, 2, "parameter 'types': 1 types for 2 topics"),
        ({"output": str(tmp_path / "taken"), "topics": ["/x"], "types": [TRAJ]}, 2, "parameter 'output'"),
        ({"output": str(tmp_path / "b"), "storage": "rosbag1"}, 2, "parameter 'storage'"),
        ({"output": str(tmp_path / "c"), "topics": ["/x"], "types": ["not a type"]}, 2, "not a message type name"),
        ({"output": str(tmp_path / "d"), "topics": ["/nobody/publishes"], "discovery_timeout": 0.5}, 1,
         "no publisher of /nobody/publishes appeared within discovery_timeout = 0.5 s"),
        # the shared node runner (issue 19, item 4): misspelt names and use_sim_time are refused
        ({"outptu": str(tmp_path / "e")}, 2, "parameter 'outptu': recorder has no such parameter; did you "
         "mean 'output'?"),
        ({"output": str(tmp_path / "f"), "exlcude": [".*/state"]}, 2, "did you mean 'exclude'?"),
        ({"output": str(tmp_path / "g"), "use_sim_time": True}, 2, "parameter 'use_sim_time' = true"),
    ]
    procs = [(g.start("recorder", parameters=p, label=f"recorder_bad{i}"), rc, text) for i, (p, rc, text) in enumerate(cases)]
    for proc, rc, text in procs:
        got = proc.proc.wait(timeout=60)
        proc.close_log()
        assert got == rc and text in proc.log_text(), proc.log_text(3000)
    for name in "aefg":  # nothing left behind by a recorder that did not start
        assert not (tmp_path / name).exists(), name
    assert bags.bag_info(tmp_path / "d")["messages"] == 0  # failed discovery: an empty, valid bag


def test_a_late_matching_recorder_records_every_policy_and_no_silent_topic(graph, tmp_path):
    """Issue 19, defect 6: a recorder whose subscription matches the learner's only after the
    policies were published (discovery takes 0.35 s or 2.3 s; a whole source training can be
    faster, so a recorder started first missed 79 of 81) records every one of them: the policy
    topic keeps the last 100 for late joiners, not 1. A learner advertises no topic it never
    publishes (the baseline's trajectories, the control learner's)."""
    from pathlib import Path

    from maxdt_ros.experiments.suite import load_scenario

    g = graph
    config = Path(__file__).resolve().parents[1] / "config"
    g.start("simulator", namespace="/source_sim", params_file=config / "simulator_mass_spring_damper.yaml")
    baseline = g.start("learner", namespace="/baseline", params_file=config / "learner.yaml",
                       parameters={"results_file": "", "connect_timeout": 600.0})  # waits: no /baseline_sim
    source = g.start("learner", namespace="/source", params_file=config / "learner.yaml")  # lingers when done
    # the graph's control learner: a target given chi_S (alignment_traces: false) samples no traces
    control = g.start("learner", namespace="/control", parameters={
        "role": "target", "scenario": "sm_to_sm", "quick": True, "simulator": "/control_sim",
        "alignment_traces": False, "connect_timeout": 600.0})  # waits: no /control_sim
    sc = load_scenario("sm_to_sm", quick=True)
    published = sc.source_policy.pg.iterations + 1  # every iteration's policy, then pi*_S
    g.wait_until(lambda: "phase: done" in source.log_text(), 300, "the source learner to finish")
    assert source.log_text().count(" iteration ") + 1 == published, source.log_text()
    bag = tmp_path / "bag"
    rec = g.start("recorder", parameters={"output": str(bag), "topics": ["/source/policy"], "flush_period": 0.5})

    def recorded() -> int:
        try:
            return {t["topic"]: t["count"] for t in bags.bag_info(bag)["topics"]}.get("/source/policy", 0)
        except Exception:  # noqa: BLE001 - no flush yet
            return 0

    g.wait_until(lambda: recorded() >= published, 60, f"{published} policies in the bag")
    assert _stop(rec, signal.SIGINT) == 0, rec.log_text()
    assert recorded() == published, rec.log_text(3000)
    g.wait_until(lambda: {"/baseline/progress", "/control/progress"} <= set(dict(g.node.get_topic_names_and_types())),
                 60, "the baseline's and the control learner's progress topics", procs=[baseline, control])
    topics = dict(g.node.get_topic_names_and_types())
    assert "/baseline/trajectories" not in topics and "/control/trajectories" not in topics, sorted(topics)
    assert "/source/trajectories" in topics, sorted(topics)
    assert baseline.alive() and control.alive()


def test_a_recorder_given_types_records_a_latched_history_sent_before_it_matched(graph, tmp_path):
    """Issue 19, defect 6: `topics` with `types` subscribe at once, before the recorder knows any
    publisher (volatile: a transient-local reader would not match a volatile writer); when the
    publisher turns out transient-local and nothing has come, the recorder subscribes again
    transient-local, so a latched history published before it started is recorded too."""
    from maxdt_interfaces.msg import PolicyParameters

    g = graph
    pub = g.node.create_publisher(PolicyParameters, "/lt/policy", qos.POLICY)
    policy = LinearGaussianPolicy.zeros(4, 1, sigma=1.0)
    for i in range(20):
        pub.publish(convert.policy_to_msg(policy, system="cart_pole", role="source", iteration=i + 1))
    bag = tmp_path / "bag"
    rec = g.start("recorder", parameters={"output": str(bag), "topics": ["/lt/policy"],
                                          "types": ["maxdt_interfaces/msg/PolicyParameters"], "flush_period": 0.5})

    def recorded() -> int:
        try:
            return {t["topic"]: t["count"] for t in bags.bag_info(bag)["topics"]}.get("/lt/policy", 0)
        except Exception:  # noqa: BLE001 - no flush yet
            return 0

    g.wait_until(lambda: recorded() >= 20, 60, "20 policies in the bag", procs=[rec])
    assert _stop(rec, signal.SIGINT) == 0, rec.log_text()
    assert recorded() == 20
    assert [m.iteration for _, _, _, m in bags.iter_messages(bag)] == list(range(1, 21))


def test_records_a_topic_with_the_type_its_publishers_publish(graph, tmp_path):
    """In the root namespace /command has lock-step subscribers (CommandBatch) and a controller's
    publisher (Float64MultiArray): the recorder takes a topic's type from its publishers, so it does
    not subscribe to /command as CommandBatch (that crashed it once: SystemError in the executor)."""
    import sys

    from maxdt_interfaces.msg import CommandBatch

    g = graph
    g.node.create_subscription(CommandBatch, "/mixed/command", lambda m: None, 10)
    code = ("import rclpy; from std_msgs.msg import Float64MultiArray; from maxdt_interfaces.msg import StateBatch; "
            "rclpy.init(); n = rclpy.create_node('pub'); n.create_publisher(Float64MultiArray, '/mixed/command', 10); "
            "n.create_publisher(StateBatch, '/mixed/state', 10); rclpy.spin(n)")
    other = g.run_command([sys.executable, "-c", code], label="float_publisher")  # another process: another type
    g.wait_until(lambda: g.node.count_publishers("/mixed/command") >= 1 and g.node.count_publishers("/mixed/state"),
                 START_TIMEOUT, "the other process's publishers", procs=[other])
    rec = g.start("recorder", parameters={"output": str(tmp_path / "bag")})
    g.wait_until(lambda: "subscribed to /mixed/state" in rec.log_text(), START_TIMEOUT, "the recorder on /mixed/state",
                 procs=[rec])
    later = g.node.create_publisher(StateBatch, "/mixed/later", qos.STATE)  # a later discovery pass, to wait on
    g.wait_until(lambda: later.get_subscription_count() >= 1, START_TIMEOUT, "the recorder on /mixed/later",
                 procs=[rec])
    assert g.node.count_subscribers("/mixed/command") == 1, rec.log_text()  # the probe's own
    assert "/mixed/command" not in rec.log_text()
    assert _stop(rec, signal.SIGINT) == 0, rec.log_text()


def test_messages_are_stamped_when_they_arrived_in_topic_order():
    """The bag time is the middleware's receive time (not when the recorder got to the message),
    the node's clock where there is none or it lies in the future, and never earlier than the
    topic's previous message."""
    from types import SimpleNamespace

    from maxdt_ros.ros.nodes.recorder import RecorderNode

    now = {"ns": 5_000_000_000}
    fake = SimpleNamespace(_last_stamp={},
                           get_clock=lambda: SimpleNamespace(now=lambda: SimpleNamespace(nanoseconds=now["ns"])))
    stamp = lambda topic, info: RecorderNode._stamp(fake, topic, info)  # noqa: E731
    assert stamp("/a", {"received_timestamp": 4_000_000_000}) == 4_000_000_000  # arrived 1 s before it was taken
    assert stamp("/b", {"received_timestamp": 0}) == now["ns"]  # none given
    assert stamp("/c", {"received_timestamp": now["ns"] + 1}) == now["ns"]  # in the future
    assert stamp("/d", None) == now["ns"]
    assert stamp("/a", {"received_timestamp": 3_500_000_000}) == 4_000_000_000  # not before /a's previous one
    assert stamp("/b", {"received_timestamp": 4_500_000_000}) == now["ns"]  # nor /b's
    now["ns"] += 10
    assert stamp("/a", {"received_timestamp": 4_900_000_000}) == 4_900_000_000
