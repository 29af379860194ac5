"""Issue 19, item 4: a bounded property-based fuzz (hypothesis) over every input of every node.

One graph (its own domain, LOCALHOST): a lock-step simulator (cart_pole), a free-run simulator
(mass_spring_damper), an alignment node, a target learner waiting for χ_S (sm_to_sm, the tiny
experiment's plan) with its simulator, and a recorder of every interface topic. Hypothesis draws
bursts of messages for each input -- the simulators' ``command`` (CommandBatch / Float64MultiArray),
``reset`` service and parameter service (``params.<name>``), the alignment node's two
TrajectoryBatch topics, the learner's mapping, source-policy, state and description topics, the
progress topic (recorded) -- with wrong sizes (0, 1, off by one, 10^6, 2^32 - 1), NaN, inf, 1e308,
-0.0, subnormals, wrong ids, steps and iterations (stale, 2^63, 2^64 - 1), sizes that disagree
between fields, empty and 100 kB strings, JSON that is not a description, corrupt CDR bytes,
duplicates and shuffled order, interleaved with valid messages, published as bursts. The
orchestrator's progress check takes its own share in-process (its only input).

Asserted afterwards: every node is alive; the lock-step simulator answers a valid reset and command
bit for bit as the core steps (and as before the fuzz), with a median round trip within 2x (+1 ms)
of the one measured before; the free-run simulator still publishes at its rate; the alignment node
aligns valid traces (the core's mapping, exactly); the learner still waits and still says why it
refuses a wrong mapping; the recorder's bag reads back (``bag_info``, every message, ``read_traces``
of the valid batch); each node's RSS grows by at most 20 MB on a second pass of the same fuzz.

Size: ``MAXDT_FUZZ_MESSAGES`` (default 2000) messages over the two passes, plus WARM_BIG rounds of
10^6-value (8 MB) messages on every array input before them (DDS keeps a reader's history slots at
the largest sample they held: warmed first, the passes measure the nodes, not those pools). The
default runs in the normal suite: 57 s for this test at load 7 on the 2-core machine (106 s at
load 17; 38 s on a quieter moment). ``MAXDT_FUZZ_MESSAGES=20000`` is the long run (measured at
0d83206: 20,180 messages in 67 s of passes after 30 messages of 8 MB, 2,722 resets and 1,154
parameter sets answered, second-pass RSS growth <= 2.2 MB per node, lock-step round trip 0.62 ms
before, 0.86 ms after; the recorder wrote 8,508 messages and refused 3,932 it could not read back). ``MAXDT_FUZZ_SEED`` picks the inputs (default
19; a fresh clone may choose its own); ``MAXDT_FUZZ_PASSES`` (default 2) and ``MAXDT_FUZZ_DEBUG=1``
(RSS per pass) help when memory is in question. The report (messages, RSS per node and pass,
latencies, phase times) is printed and written to ``fuzz_report.json`` in the test's tmp dir.

Not fuzzed here: a 0-byte serialized payload. Published from rclpy with these wheels it stalls
the *publishing* writer (its later messages never arrive; other writers on the topic are not
affected), which says nothing about the node receiving it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import statistics
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("hypothesis", reason="hypothesis is not installed (requirements/test.txt)")
rclpy = pytest.importorskip("rclpy", reason="rclpy (the ROS 2 wheels) is not installed")
pytest.importorskip("maxdt_interfaces", reason="the interface package (msg_defs) is not built")

from hypothesis import HealthCheck, Phase, given, seed, settings, strategies as st  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from maxdt_interfaces.msg import (CommandBatch, InterStateMapping as MappingMsg, LearningProgress,  # noqa: E402
                                  PolicyParameters, StateBatch, TrajectoryBatch)
from maxdt_interfaces.srv import Reset  # noqa: E402

from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.lqr import lqr_policy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, null_mapping, sample_traces  # noqa: E402
from maxdt_ros.ros import convert, qos  # noqa: E402

from ros_util import Graph  # noqa: E402

pytestmark = pytest.mark.fuzz

MESSAGES = int(os.environ.get("MAXDT_FUZZ_MESSAGES", "2000"))
SEED = int(os.environ.get("MAXDT_FUZZ_SEED", "19"))
PER_EXAMPLE = 10  # messages per hypothesis example (one burst; larger ones overrun its buffer)
RSS_SECOND_PASS_MB = 20.0
WARM_BIG = 6  # rounds of 10^6-value messages before the passes (the DDS slots they fill stay filled)

U32, U64, I63 = 2**32 - 1, 2**64 - 1, 2**63
SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, -0.0, 0.0, 5e-324, 1.0, -2.5, 1e6]
BIG = 10**6
VALID_ITERATIONS = 10**6  # valid-looking batches stay below it; the final valid ones are above
MSD = "mass_spring_damper"

#: a publisher QoS deep enough that a burst reaches the node's own queue (which then may drop)
BURST = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
BURST_LATCHED = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def status_topic(namespace: str, node: str) -> str:
    """The node's JSON status topic, whatever the code calls it now (``~/status`` or the older
    ``diagnostics``)."""
    from maxdt_ros.ros import nodes

    return f"{namespace}/{node}/status" if hasattr(nodes, "STATUS_TOPIC") else f"{namespace}/diagnostics"


# --------------------------------------------------------------------------- strategies


_INDEX: dict = {}


def pick(draw, options):
    """One of ``options`` (a cached integer strategy: building strategies per draw is slow)."""
    n = len(options)
    if n not in _INDEX:
        _INDEX[n] = st.integers(0, n - 1)
    return options[draw(_INDEX[n])]


def sizes(draw, correct: int) -> int:
    """0, 1, off by one or correct (10^6 comes from the bursts' own "big" kind, a few per run)."""
    return pick(draw, (0, 1, max(correct - 1, 0), correct, correct, correct + 1))


_FILL = SPECIAL[5:]
_UNIT = st.floats(-10, 10)
_WHERE = st.floats(0, 1, exclude_max=True)


def values(draw, size: int):
    """``size`` float64s: a fill value with up to three special ones at drawn places."""
    a = np.full(size, draw(_UNIT) if draw(st.booleans()) else pick(draw, _FILL))
    if size:
        for _ in range(pick(draw, (0, 0, 1, 3))):
            a[int(draw(_WHERE) * size)] = pick(draw, SPECIAL)
    return a


def f64(a) -> "array":
    return convert.f64(a)


_TEXTS = ("", "x" * 100_000, "cart_pole", MSD, "source", "target", "\x00\xff", "é" * 3, "a/b")
_SHORT = st.text(max_size=12)


def text(draw) -> str:
    return draw(_SHORT) if pick(draw, (0, 0, 0, 1)) else pick(draw, _TEXTS)


_UINT32 = (0, 1, 2, 3, 4, 5, 7, U32)
_UINT64 = (0, 1, 2, I63, U64, None)
_ITER = st.integers(0, VALID_ITERATIONS)


def uint64(draw) -> int:
    v = pick(draw, _UINT64)
    return draw(_ITER) if v is None else v


@st.composite
def command_batches(draw):
    n, k = sizes(draw, 1), sizes(draw, 1)
    msg = CommandBatch()
    msg.episode_id, msg.step = uint64(draw), pick(draw, (0, 1, 2, U64))
    msg.n, msg.k = n, k
    msg.actions = f64(values(draw, sizes(draw, n * k)))
    return msg


@st.composite
def freerun_commands(draw):
    return Float64MultiArray(data=f64(values(draw, sizes(draw, 1))))


@st.composite
def reset_requests(draw, m: int):
    n = pick(draw, (0, 1, 2, 3, 7))
    req = Reset.Request()
    req.episode_id = uint64(draw)
    req.n, req.m = n, pick(draw, (0, m - 1, m, m, m + 1, U32))
    req.initial_states = f64(values(draw, sizes(draw, n * m)))
    return req


_SEEDS = st.integers(0, 2**32 - 1)


@st.composite
def trajectory_batches(draw, valid: bool = False):
    n, h, m, k = pick(draw, (1, 3, 6)), pick(draw, (1, 2, 5)), 2, 1
    msg = TrajectoryBatch()
    if valid:  # a well-formed batch of the alignment's system (states from a normal draw)
        rng = np.random.default_rng(draw(_SEEDS))
        msg.n, msg.horizon, msg.m, msg.k = n, h, m, k
        msg.states = f64(rng.normal(size=n * (h + 1) * m))
        msg.actions = f64(rng.normal(size=n * h * k))
        msg.rewards = f64(rng.normal(size=n * h))
        msg.system, msg.iteration = MSD, draw(_ITER)
        return msg
    msg.n, msg.horizon, msg.m, msg.k = (v if pick(draw, (0, 1)) else pick(draw, _UINT32) for v in (n, h, m, k))
    msg.states = f64(values(draw, sizes(draw, n * (h + 1) * m)))
    msg.actions = f64(values(draw, sizes(draw, n * h * k)))
    msg.rewards = f64(values(draw, sizes(draw, n * h)))
    if pick(draw, (0, 1)):
        msg.lengths = [pick(draw, (0, h - 1, h, h + 1, U32)) for _ in range(pick(draw, (0, n - 1, n, n + 1)))]
    if pick(draw, (0, 1)):
        msg.state_names = [pick(draw, ("x", "x_dot", "", "y" * 1000)) for _ in range(pick(draw, (0, 1, 2, 3)))]
    msg.domain, msg.role = text(draw), text(draw)
    msg.system = MSD if pick(draw, (0, 1)) else text(draw)
    msg.iteration = uint64(draw)
    return msg


@st.composite
def mappings(draw):
    """Never a valid 2x2 mapping: the waiting learner must keep waiting."""
    ms, mt, d = (pick(draw, (0, 1, 2, 3, U32)) for _ in range(3))
    if (ms, mt) == (2, 2):
        mt = 3
    msg = MappingMsg()
    msg.source_dim, msg.target_dim, msg.d = ms, mt, d

    def fit(a, b):
        return f64(values(draw, sizes(draw, a * b if a * b < BIG else 4)))

    msg.chi_s, msg.chi_s_pinv = fit(mt, ms), fit(ms, mt)
    msg.alpha_s, msg.alpha_t = fit(ms, d), fit(mt, d)
    msg.source_offset = f64(values(draw, pick(draw, (0, 1, 2, 3))))
    msg.metadata_json = pick(draw, ("", "not json {", "[1, 2]", "{}", '{"k": NaN}', "x" * 100_000))
    msg.mu, msg.procrustes = pick(draw, SPECIAL), pick(draw, SPECIAL)
    msg.source_domain, msg.aligner = text(draw), text(draw)
    return msg


@st.composite
def policies(draw):
    msg = PolicyParameters()
    msg.n_features, msg.k = pick(draw, _UINT32), pick(draw, _UINT32)
    msg.theta = f64(values(draw, sizes(draw, 3)))
    msg.sigma = f64(values(draw, sizes(draw, 1)))
    msg.role = pick(draw, ("", "source", "target", "x" * 100_000))  # never source_optimal
    msg.feature_map, msg.system, msg.iteration = text(draw), text(draw), uint64(draw)
    return msg


@st.composite
def states(draw):
    msg = StateBatch()
    msg.episode_id, msg.step = uint64(draw), uint64(draw)
    msg.n, msg.m = pick(draw, _UINT32), pick(draw, _UINT32)
    msg.states = f64(values(draw, sizes(draw, 2)))
    if pick(draw, (0, 1)):
        msg.state_names = [text(draw) for _ in range(pick(draw, (0, 1, 3)))]
    return msg


_DESCRIPTIONS = ("not json {", "[1, 2]", "", "null", '{"system": 7}', '{"system": "cart_pole"}',
                 '{"system": "cart_pole", "instance": 5}', "x" * 100_000,
                 '{"system": "cart_pole", "state_names": "x", "instance": "i"}',
                 '{"system": "cart_pole", "parameters": [1], "instance": "i"}', None)


def description(draw) -> str:
    v = pick(draw, _DESCRIPTIONS)
    return draw(_SHORT) if v is None else v


@st.composite
def progress_msgs(draw):
    d = dict(role=pick(draw, ("target", "source", "baseline", "", "x" * 100_000)),
             phase=pick(draw, ("target", "transfer_init", "source", "done", "fake", "x" * 100_000)),
             iteration=uint64(draw), total_iterations=pick(draw, (0, 1, 2, 4, 6, U64)),
             mean_return=pick(draw, SPECIAL), std_return=pick(draw, SPECIAL),
             eval_return=pick(draw, SPECIAL), wall_time=pick(draw, SPECIAL))
    return convert.progress_to_msg(**d)


def corrupt_bytes(msg, draw) -> bytes:
    """The CDR of ``msg`` cut short, or with garbage appended or flipped."""
    from rclpy.serialization import serialize_message

    raw = bytearray(serialize_message(msg))
    how, where = pick(draw, ("cut", "flip", "junk")), draw(_CORRUPT)
    if how == "cut":  # never under the 4-byte encapsulation header: a 0-byte payload stalls the
        # *publishing* writer in these wheels (its later messages never arrive; other writers do)
        return bytes(raw[: 4 + int(where * (len(raw) - 4))])
    if how == "flip" and len(raw) > 8:
        raw[4 + int(where * (len(raw) - 4))] ^= 0xFF
        return bytes(raw)
    return bytes(raw) + b"\xff" * (1 + int(where * 64))


# --------------------------------------------------------------------------- the graph


class FuzzGraph:
    def __init__(self, g: Graph, tmp: Path) -> None:
        import yaml

        from maxdt_ros.ros.orchestrator import load_graph_experiment, plan_nodes, scenario_dict, write_params_file

        self.g, self.tmp = g, tmp
        self.procs = {}
        self.bag = tmp / "bag"
        exp, sc, _ = load_graph_experiment("tiny")
        (tmp / "scenario.yaml").write_text(yaml.safe_dump(scenario_dict(sc), sort_keys=False))
        plan = {n.key: n for n in plan_nodes(exp, sc, tmp)}
        plan["target_learner"].parameters.update(progress_subscribers=0, checkpoint_file="", results_file="")
        self.learner_ns = plan["target_learner"].namespace
        self.learner_name = plan["target_learner"].node_name
        self.learner_sim = plan["target_sim"].namespace
        self.mapping_topic = plan["target_learner"].parameters.get("mapping_topic", "/alignment/chi_s")
        self.policy_topic = plan["target_learner"].parameters.get("source_policy_topic", "/source/policy")
        # the recorder first, so it sees every topic from its first message
        self.procs["recorder"] = g.start("recorder", namespace="/fz", label="fz_recorder", parameters={
            "output": str(self.bag), "flush_every": 500, "flush_period": 2.0, "qos_depth": 10})
        self.procs["lockstep"] = g.start("simulator", namespace="/fz/ls", label="fz_ls",
                                         parameters={"system": "cart_pole"})
        self.procs["freerun"] = g.start("simulator", namespace="/fz/fr", label="fz_fr",
                                        parameters={"system": MSD, "mode": "freerun"})
        self.procs["alignment"] = g.start("alignment", namespace="/fz/al", label="fz_al", parameters={
            "n_source": 5, "n_target": 5, "source_topic": "/fz/al/source", "target_topic": "/fz/al/target",
            "output_topic": "/fz/al/chi_s", "source_system": MSD, "target_system": MSD})
        for key in ("target_sim", "target_learner"):
            f = tmp / f"{key}.yaml"
            write_params_file(f, plan[key])
            self.procs[key] = g.start(plan[key].executable, namespace=plan[key].namespace, params_file=f,
                                      label=f"fz_{key}")
        node = g.node
        self.pub = {
            "ls_command": node.create_publisher(CommandBatch, "/fz/ls/command", BURST),
            "ls_description": node.create_publisher(String, "/fz/ls/description", qos.LATCHED),
            "ls_state": node.create_publisher(StateBatch, "/fz/ls/state", BURST),
            "fr_command": node.create_publisher(Float64MultiArray, "/fz/fr/command", BURST),
            "al_source": node.create_publisher(TrajectoryBatch, "/fz/al/source", BURST_LATCHED),
            "al_target": node.create_publisher(TrajectoryBatch, "/fz/al/target", BURST_LATCHED),
            "mapping": node.create_publisher(MappingMsg, self.mapping_topic, BURST_LATCHED),
            "policy": node.create_publisher(PolicyParameters, self.policy_topic, BURST_LATCHED),
            "l_state": node.create_publisher(StateBatch, f"{self.learner_sim}/state", BURST),
            "l_description": node.create_publisher(String, f"{self.learner_sim}/description", qos.LATCHED),
            "progress": node.create_publisher(LearningProgress, f"{self.learner_ns}/progress", BURST),
        }
        # the 8 MB messages go through publishers of their own: a reliable writer delivers in
        # order, and one slow 8 MB sample must not hold the fuzz's other messages back
        for name in ("ls_command", "al_source", "fr_command", "mapping"):
            p = self.pub[name]
            self.pub["big_" + name] = node.create_publisher(p.msg_type, p.topic_name, p.qos_profile)  # (same
            # durability: a volatile writer never reaches the nodes' transient-local readers)
        from rcl_interfaces.srv import SetParameters

        deep = QoSProfile(depth=256, reliability=ReliabilityPolicy.RELIABLE)
        self.reset_ls = node.create_client(Reset, "/fz/ls/reset", qos_profile=deep)
        self.reset_fr = node.create_client(Reset, "/fz/fr/reset", qos_profile=deep)
        self.set_params = node.create_client(SetParameters, "/fz/fr/simulator/set_parameters")
        self.fr_states = g.subscribe(StateBatch, "/fz/fr/state", qos.STATE)
        self.chi = g.subscribe(MappingMsg, "/fz/al/chi_s", qos.LATCHED)
        self.sent = 0
        self.resets_answered = 0
        self.params_answered = 0

    def wait_ready(self) -> None:
        g = self.g
        for client in (self.reset_ls, self.reset_fr, self.set_params):
            g.wait_until(client.service_is_ready, 90, f"service {client.srv_name}")
        for name in ("ls_command", "fr_command", "al_source", "al_target", "mapping"):
            g.wait_until(lambda p=self.pub[name]: p.get_subscription_count() >= 1, 90,
                         f"a subscriber of {self.pub[name].topic_name}")
        g.wait_json(status_topic(self.learner_ns, self.learner_name),
                    lambda d: d.get("phase") == "waiting_mapping", timeout=120,
                    what="the target learner to wait for chi_S")
        # the recorder has found the interface topics
        g.wait_until(lambda: self.pub["al_source"].get_subscription_count() >= 2, 60,
                     "the recorder to subscribe to the alignment topics")

    def rss_mb(self) -> dict:
        out = {}
        for key, p in self.procs.items():
            for line in Path(f"/proc/{p.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out[key] = int(line.split()[1]) / 1024.0
        return out

    def assert_alive(self) -> None:
        for key, p in self.procs.items():
            assert p.alive(), f"{key} died:\n{p.log_text(4000)}"

    def flush(self, futures) -> None:
        """Every fuzzed request answered (bounded). Bursts are not waited for: a reader's queue
        may drop what it cannot take in time (burst delivery), and waiting for acknowledgements
        costs a DDS heartbeat period (about 3 s) whenever a sample was dropped."""
        self.g.wait_until(lambda: all(f.done() for f in futures), 60, "answers to the fuzzed requests",
                          procs=list(self.procs.values()))
        for f in futures:
            r = f.result()
            if isinstance(r, Reset.Response):
                self.resets_answered += 1
            else:
                self.params_answered += 1


# --------------------------------------------------------------------------- checks


def quiescent(fz: FuzzGraph) -> None:
    """Wait until the lock-step simulator has taken what the fuzz left in its queues: two of its
    status messages (1 Hz, and at once on a change) in a row with the same counters."""
    topic = status_topic("/fz/ls", "simulator")
    last = {"d": None, "same": 0, "seen": 0}

    def settled():
        d = fz.g.latest_json(topic)
        if d is None:
            return False
        key = json.dumps({k: v for k, v in d.items() if k != "last_error"}, sort_keys=True)
        box = fz.g._json_boxes[topic]
        if len(box) != last["seen"]:
            last["seen"] = len(box)
            last["same"] = last["same"] + 1 if key == last["d"] else 0
            last["d"] = key
        return last["same"] >= 1

    fz.g.wait_until(settled, 60, "the lock-step simulator to settle", procs=list(fz.procs.values()))


def lockstep_check(fz: FuzzGraph, episode: int) -> float:
    """A valid reset + 30 commands on the lock-step simulator: bit for bit the core's steps;
    returns the median command round trip (s)."""
    from maxdt_ros.ros.ros_env import RosEnv

    system = make_system("cart_pole")
    env = RosEnv(fz.g.node, "/fz/ls", system, timeout=10.0, connect_timeout=60.0)
    try:
        starts = system.sample_start(np.random.default_rng(episode), 4)
        s = env.reset(starts)
        assert np.array_equal(s, starts)
        rng = np.random.default_rng(1)
        times = []
        for _ in range(30):
            a = rng.uniform(-1, 1, size=(4, 1))
            t0 = time.perf_counter()
            got = env.step(a)
            times.append(time.perf_counter() - t0)
            want = system.step(s, a)
            assert np.array_equal(got, want)
            s = want
        return statistics.median(times)
    finally:
        env.close()


def freerun_check(fz: FuzzGraph) -> None:
    """A valid reset of the free-run simulator answers, and states keep coming at its rate."""
    g = fz.g
    future = fz.reset_fr.call_async(convert.reset_request(np.zeros((1, 2)), episode_id=7))
    g.wait_until(future.done, 30, "the free-run reset")
    assert future.result().success, future.result().message
    before = len(fz.fr_states)
    t0 = time.monotonic()
    g.wait_until(lambda: len(fz.fr_states) >= before + 10, 30, "10 free-run states")
    assert time.monotonic() - t0 < 5.0  # ~50 Hz: 10 states in 0.2 s, not 0 Hz


def alignment_check(fz: FuzzGraph, iteration: int) -> None:
    """Valid traces of a new iteration on both topics: the core's mapping, exactly."""
    system = make_system(MSD)
    rng = np.random.default_rng(iteration)
    src = sample_traces(InProcessEnv(system), lqr_policy(system, 1.0), 5, rng, 20)
    tgt = sample_traces(InProcessEnv(system), lqr_policy(system, 1.0), 5, rng, 20)
    want = learn_mapping(src, tgt, TransferConfig(n_source=5, n_target=5), system, system)
    n = len(fz.chi)
    fz.pub["al_source"].publish(convert.trajectories_to_msg(src, domain="source", system=MSD, role="fz_final",
                                                            iteration=iteration))
    fz.pub["al_target"].publish(convert.trajectories_to_msg(tgt, domain="target", system=MSD, role="fz_final",
                                                            iteration=iteration))

    def fresh():  # the mapping of these traces (an earlier fuzz mapping may still be arriving)
        for m in fz.chi[n:]:
            got = convert.msg_to_mapping(m)
            if np.array_equal(got.chi_s, want.chi_s):
                return got
        return None

    got = fz.g.wait_until(fresh, 90, "the alignment node to align the valid traces",
                          procs=list(fz.procs.values()))
    for name in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name


def learner_check(fz: FuzzGraph) -> None:
    """The learner still waits, and says why it refuses a mapping of the wrong dims."""
    fz.pub["mapping"].publish(convert.mapping_to_msg(null_mapping(2, 5)))
    d = fz.g.wait_json(status_topic(fz.learner_ns, fz.learner_name),
                       lambda d: "chi_S is 5x2" in d.get("last_error", ""), timeout=60,
                       what="the learner to refuse a 5x2 mapping after the fuzz")
    assert d["phase"] == "waiting_mapping"


# --------------------------------------------------------------------------- the fuzz


_KINDS = ("ls_command", "ls_command", "ls_command_valid", "ls_reset", "fr_command", "fr_reset", "fr_param", "al",
          "al", "al_valid", "mapping", "policy", "state", "description", "progress", "raw")
_PARAMS = ((math.nan, -1.0, 0.0, 1e308, "heavy", True, 2.0, 1.0))
_CORRUPT = st.floats(0, 1, exclude_max=True)


def big_messages():
    """One message of 10^6 values (8 MB) on each input that takes arrays; sent WARM_BIG times before
    the passes (hypothesis draws everything else): DDS keeps every reader's history slot at the
    largest sample it held (qos depth x the largest message), so the passes measure the nodes."""
    a = np.full(BIG, 1e308)
    # a TrajectoryBatch of 10^5 values (0.8 MB), not 10^6: with an 8 MB one the alignment node's
    # source subscription stopped delivering in two runs here (a DDS-level stall, not understood yet)
    traj = TrajectoryBatch(n=1, horizon=BIG // 20 - 1, m=2, k=0, system=MSD)
    traj.states = f64(a[: BIG // 10])
    chi = MappingMsg(source_dim=1000, target_dim=1000, d=1)
    chi.chi_s = f64(a)
    return [("big_ls_command", CommandBatch(n=BIG, k=1, actions=f64(a))), ("big_al_source", traj),
            ("ls_reset", Reset.Request(n=BIG // 4, m=4, initial_states=f64(a))),
            ("big_fr_command", Float64MultiArray(data=f64(a))), ("big_mapping", chi)]


@st.composite
def bursts(draw):
    """One burst of PER_EXAMPLE messages over the inputs, some valid, some duplicated, in drawn
    order; one in about 40 bursts also carries a 10^6-value message."""
    out = []
    while len(out) < PER_EXAMPLE:
        kind = pick(draw, _KINDS)
        if kind == "ls_command":
            item = ("ls_command", draw(command_batches()))
        elif kind == "ls_command_valid":
            item = ("ls_command", convert.actions_to_msg(np.zeros((1, 1)), episode_id=pick(draw, (0, 1, 2, 3)),
                                                         step=pick(draw, (0, 1, 2))))
        elif kind in ("ls_reset", "fr_reset"):
            item = (kind, draw(reset_requests(4 if kind == "ls_reset" else 2)))
        elif kind == "fr_command":
            item = ("fr_command", draw(freerun_commands()))
        elif kind == "fr_param":
            item = ("fr_param", ("params." + pick(draw, ("mass", "stiffness", "nope")), pick(draw, _PARAMS)))
        elif kind in ("al", "al_valid"):
            item = (pick(draw, ("al_source", "al_target")), draw(trajectory_batches(valid=kind == "al_valid")))
        elif kind == "mapping":
            item = ("mapping", draw(mappings()))
        elif kind == "policy":
            item = ("policy", draw(policies()))
        elif kind == "state":
            item = (pick(draw, ("ls_state", "l_state")), draw(states()))
        elif kind == "description":
            item = (pick(draw, ("ls_description", "l_description")), String(data=description(draw)))
        elif kind == "progress":
            item = ("progress", draw(progress_msgs()))
        else:  # corrupt CDR bytes on a topic of the right type
            topic = pick(draw, ("ls_command", "al_source", "mapping", "progress"))
            base = {"ls_command": command_batches, "al_source": trajectory_batches, "mapping": mappings,
                    "progress": progress_msgs}[topic]()
            item = (topic, corrupt_bytes(draw(base), draw))
        out.append(item)
        if pick(draw, (0, 0, 0, 0, 0, 0, 0, 0, 0, 1)):  # a duplicate, delivered again later
            out.append(item)
    return draw(st.permutations(out))


def send(fz: FuzzGraph, burst) -> None:
    from rcl_interfaces.msg import Parameter as ParamMsg, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    futures = []
    for kind, msg in burst:
        if kind == "ls_reset":
            futures.append(fz.reset_ls.call_async(msg))
        elif kind == "fr_reset":
            futures.append(fz.reset_fr.call_async(msg))
        elif kind == "fr_param":
            name, value = msg
            req = SetParameters.Request()
            req.parameters = [ParamMsg(name=name, value=Parameter(name, value=value).get_parameter_value())
                              if not isinstance(value, ParameterValue) else ParamMsg(name=name, value=value)]
            futures.append(fz.set_params.call_async(req))
        else:
            fz.pub[kind].publish(msg)
        fz.sent += 1
    fz.flush(futures)


def run_pass(fz: FuzzGraph, messages: int) -> None:
    examples = max(1, messages // PER_EXAMPLE)
    try:
        _run_pass(fz, examples)
    finally:
        for name, p in fz.pub.items():  # the pass delivered before the next step
            if not name.startswith("big_"):
                p.wait_for_all_acked(Duration(seconds=10))


def _run_pass(fz: FuzzGraph, examples: int) -> None:

    @seed(SEED)
    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
              phases=[Phase.generate], suppress_health_check=list(HealthCheck), print_blob=True)
    @given(burst=bursts())
    def one(burst):
        send(fz, burst)

    one()


def test_fuzz_every_node_input(tmp_path):
    g = Graph(tmp_path / "logs")
    try:
        phases, tp = {}, time.monotonic()

        def phase(name):
            nonlocal tp
            phases[name] = round(time.monotonic() - tp, 1)
            tp = time.monotonic()

        fz = FuzzGraph(g, tmp_path)
        fz.wait_ready()
        phase("start-up")
        lat0 = lockstep_check(fz, episode=1000)
        # DDS keeps each reader's history slots at the largest sample they held (qos depth x the
        # largest message): fill the slots with the 8 MB messages first, so that the passes
        # measure the nodes, not the sample pools filling
        for _ in range(WARM_BIG):
            send(fz, big_messages())
        acked = [p.wait_for_all_acked(Duration(seconds=30)) for p in fz.pub.values()]
        if os.environ.get("MAXDT_FUZZ_DEBUG"):
            print("after warm-up: acked", acked, "latency ms", [lockstep_check(fz, episode=900 + i) * 1e3 for i in range(3)])
        rss0 = fz.rss_mb()
        phase("warm-up")
        t0 = time.monotonic()
        passes = int(os.environ.get("MAXDT_FUZZ_PASSES", "2"))
        history = [rss0]
        for _ in range(passes):  # the same inputs each pass (same seed): memory must level off
            run_pass(fz, MESSAGES // passes)
            fz.assert_alive()
            history.append(fz.rss_mb())
            if os.environ.get("MAXDT_FUZZ_DEBUG"):
                print("rss after pass:", {k: round(v, 1) for k, v in history[-1].items()})
        sent1 = fz.sent // passes
        rss1, rss2 = history[-2], history[-1]
        took = time.monotonic() - t0
        phase("passes")
        quiescent(fz)
        # up to three tries (this machine is shared): each is a median of 30 round trips
        tries = []
        while len(tries) < 3 and (not tries or min(tries) > 2.0 * lat0 + 1e-3):
            tries.append(lockstep_check(fz, episode=1001 + len(tries)))
        lat1 = min(tries)
        freerun_check(fz)
        alignment_check(fz, VALID_ITERATIONS + 1)
        learner_check(fz)
        fz.assert_alive()
        phase("checks")
        grown = {k: rss2[k] - rss1[k] for k in rss2}
        report = {"messages": fz.sent, "first_pass": sent1, "seconds": round(took, 1),
                  "resets_answered": fz.resets_answered, "parameter_sets_answered": fz.params_answered,
                  "rss_mb_before": rss0, "rss_mb_after_pass_1": rss1, "rss_mb_after_pass_2": rss2,
                  "rss_mb_second_pass_growth": grown, "lockstep_median_rtt_ms": [lat0 * 1e3, lat1 * 1e3],
                  "lockstep_after_tries_ms": [t * 1e3 for t in tries], "phases_s": phases}
        print("fuzz report:", json.dumps(report, default=lambda x: round(x, 2)))
        (tmp_path / "fuzz_report.json").write_text(json.dumps(report, indent=1))
        assert fz.sent >= MESSAGES - PER_EXAMPLE
        for key, mb in grown.items():
            assert mb <= RSS_SECOND_PASS_MB, f"{key}: RSS grew by {mb:.1f} MB on the second pass ({report})"
        assert lat1 <= 2.0 * lat0 + 1e-3, f"lock-step round trip {lat1 * 1e3:.2f} ms after, {lat0 * 1e3:.2f} before"
        # the recorder: a bag its own reader reads back, every message of it
        from maxdt_ros import bags

        rec = fz.procs.pop("recorder")

        seen_flush = {"mtime": None}

        def final_flushed() -> bool:
            # a stop drains only what DDS has delivered, and the recorder can still be behind the
            # fuzz's bursts (a CI run stopped it first and the bag lacked these traces): wait until
            # a flush holds them (a flushed bag reads back while it is being written); read the
            # bag again only after a flush has rewritten its metadata
            meta = fz.bag / "metadata.yaml"
            mtime = meta.stat().st_mtime_ns if meta.exists() else None
            if mtime is None or mtime == seen_flush["mtime"]:
                return False
            seen_flush["mtime"] = mtime
            try:
                return bags.read_traces(fz.bag, role="fz_final").n == 10
            except bags.BagError:  # not these traces yet: the next flush
                return False
            except OSError:  # a storage file renamed under the reader: read again
                seen_flush["mtime"] = None
                return False

        g.wait_until(final_flushed, 120, "the recorder to flush the alignment check's traces", procs=[rec])
        rec.send_signal(signal.SIGINT)
        assert rec.proc.wait(timeout=60) == 0, rec.log_text(3000)
        rec.close_log()
        info = bags.bag_info(fz.bag)
        assert info["messages"] > 0
        assert sum(1 for _ in bags.iter_messages(fz.bag)) == info["messages"]
        tr = bags.read_traces(fz.bag, role="fz_final")
        assert tr.n == 10 and tr.system == MSD
        summary = json.loads((fz.bag / "recording.json").read_text())
        print("recorder:", json.dumps({"messages": summary["messages"], "unreadable": summary.get("unreadable")}))
    finally:
        g.close()


# --------------------------------------------------------------------------- the orchestrator's input


def test_fuzz_orchestrator_progress(tmp_path):
    """The orchestrator's only input, its learners' progress: whatever arrives, progress holds only
    valid entries, one per (phase, iteration), and nothing is raised."""
    from maxdt_ros.ros.orchestrator import load_graph_experiment
    from maxdt_ros.ros.orchestrator.run import Run

    exp, sc, _ = load_graph_experiment("tiny")
    run = Run.__new__(Run)
    run.exp, run.sc, run.dir, run.done_roles, lines = exp, sc, tmp_path, set(), []
    run.progress, run.log = {"source": [], "target": [], "baseline": []}, lines.append
    counted = {"n": 0}

    @seed(SEED)
    @settings(max_examples=max(10, MESSAGES // 500), deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(st.lists(st.tuples(st.sampled_from(["source", "target", "baseline"]), progress_msgs()), max_size=50))
    def one(items):
        for role, msg in items:
            run._take_progress(role, msg, convert.progress_to_dict)
            counted["n"] += 1

    one()
    for role, entries in run.progress.items():
        totals = run.progress_totals(role)
        keys = [(d["phase"], d["iteration"]) for d in entries]
        assert len(keys) == len(set(keys))
        assert all(d["role"] == role and d["phase"] in totals and d["total_iterations"] == totals[d["phase"]]
                   and 1 <= d["iteration"] <= d["total_iterations"] for d in entries)
    assert counted["n"] > 0 and len(lines) <= 3 + sum(len(e) for e in run.progress.values()) + 10
