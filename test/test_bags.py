"""Bags without ROS: the crash-safe rosbag2 writer, reading traces back, `maxdt align` and
`maxdt bag info`, and the clear errors on bad bags (maxdt_ros.bags, maxdt_ros.cli.align, maxdt_ros.cli.bag)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from maxdt_ros import bags  # noqa: E402
from maxdt_ros.cli import main  # noqa: E402
from maxdt_ros.core.env import InProcessEnv  # noqa: E402
from maxdt_ros.core.align import Traces  # noqa: E402
from maxdt_ros.core.mapping import InterStateMapping  # noqa: E402
from maxdt_ros.core.policy import LinearGaussianPolicy  # noqa: E402
from maxdt_ros.core.systems import make_system  # noqa: E402
from maxdt_ros.core.transfer import TransferConfig, learn_mapping, sample_traces  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _batches(system_name: str, n_batches: int, n: int, horizon: int, seed: int, *, domain: str, role: str):
    """TrajectoryBatch contents from real rollouts of a random linear policy."""
    system = make_system(system_name)
    env = InProcessEnv(system)
    rng = np.random.default_rng(seed)
    policy = LinearGaussianPolicy.zeros(system.state_dim, system.action_dim, sigma=1.0)
    out = []
    for i in range(n_batches):
        ro = sample_traces(env, policy, n, rng, horizon=horizon)
        out.append(dict(states=ro.states, actions=ro.actions, rewards=ro.rewards, domain=domain, system=system.name,
                        role=role, state_names=list(system.state_names), iteration=i))
    return out


def _states_msg(store, i: int) -> bytes:
    T = store.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    msg = T["maxdt_interfaces/msg/StateBatch"](header=header, episode_id=1, step=i, n=2, m=2,
                                               state_names=["x", "x_dot"], states=np.arange(4.0) + i)
    return bytes(store.serialize_cdr(msg, "maxdt_interfaces/msg/StateBatch"))


def _mcap_counts(bag: Path) -> dict:
    """Messages per topic, decoded by mcap + mcap-ros2-support (independent of rosbags)."""
    reader_mod = pytest.importorskip("mcap.reader")
    decoder = pytest.importorskip("mcap_ros2.decoder")
    counts: dict = {}
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            r = reader_mod.make_reader(fh, decoder_factories=[decoder.DecoderFactory()])
            for _, channel, _, msg in r.iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                assert msg is not None
    return counts


# --------------------------------------------------------------------------- types


def test_typestore_hashes_match_the_built_interfaces():
    """The type hashes stored in the bag are those rosidl generated for the installed package."""
    store = bags.make_typestore()
    checked = 0
    for d in bags.interface_msg_dirs():
        for f in d.glob("*.json"):
            hashes = json.loads(f.read_text())["type_hashes"]
            want = next(h["hash_string"] for h in hashes if h["type_name"].endswith("/" + f.stem))
            assert store.hash_rihs01(f"maxdt_interfaces/msg/{f.stem}") == want
            checked += 1
    if not checked:
        pytest.skip("maxdt_interfaces is not installed (no type descriptions to compare)")


def test_typestore_falls_back_to_the_repository_msg_defs(monkeypatch):
    monkeypatch.setattr(bags.typestore, "_prefixes", lambda: [])
    assert bags.interface_msg_dirs() == [REPO / "msg_defs" / "msg"]
    store = bags.make_typestore(["sensor_msgs/msg/JointState"])
    for f in (REPO / "msg_defs" / "msg").glob("*.msg"):
        assert f"maxdt_interfaces/msg/{f.stem}" in store.fielddefs


def test_unknown_type_is_a_clear_error():
    with pytest.raises(bags.BagError, match="no definition of message type nopkg/msg/Nothing"):
        bags.make_typestore(["nopkg/msg/Nothing"])


# --------------------------------------------------------------------------- writing and reading


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_written_bag_reads_back_bit_exact(tmp_path, storage):
    src = _batches("cart_pole", 3, 4, 12, 0, domain="source", role="source_optimal")
    tgt = _batches("mass_spring_damper", 2, 3, 8, 1, domain="target", role="target_random")
    store = bags.make_typestore()
    path = tmp_path / "run"
    with bags.BagWriter(path, storage=storage, flush_every=2, typestore=store) as w:
        w.add_topic("/source/trajectories", bags.TRAJECTORY_TYPE, [bags.make_qos(durability="transient_local")])
        w.add_topic("/target/trajectories", bags.TRAJECTORY_TYPE)
        w.add_topic("/target/state", "maxdt_interfaces/msg/StateBatch")
        t = 1_000
        for b in src:
            w.write("/source/trajectories", bags.serialize_trajectories(store, **b), t := t + 1)
        for b in tgt:
            w.write("/target/trajectories", bags.serialize_trajectories(store, **b), t := t + 1)
        for i in range(5):
            w.write("/target/state", _states_msg(store, i), t := t + 1)
    assert len(w.segments) == 5  # 10 messages, a flush every 2
    info = bags.bag_info(path)
    assert info["storage"] == storage and info["messages"] == 10
    assert {t["topic"]: t["count"] for t in info["topics"]} == {
        "/source/trajectories": 3, "/target/trajectories": 2, "/target/state": 5}
    assert [(g["system"], g["traces"]) for g in info["trajectories"]] == [("cart_pole", 12), ("mass_spring_damper", 6)]

    s = bags.read_traces(path, "source_optimal")
    np.testing.assert_array_equal(s.states, np.concatenate([b["states"] for b in src]))
    np.testing.assert_array_equal(s.actions, np.concatenate([b["actions"] for b in src]))
    np.testing.assert_array_equal(s.rewards, np.concatenate([b["rewards"] for b in src]))
    assert (s.system, s.domain, s.n, s.horizon, s.m) == ("cart_pole", "source", 12, 12, 4)
    assert s.iterations.tolist() == [0] * 4 + [1] * 4 + [2] * 4
    states, system, *_ = bags.read_traces(path, domain="target", max_traces=4)
    np.testing.assert_array_equal(states, np.concatenate([b["states"] for b in tgt])[:4])
    assert system == "mass_spring_damper"
    if storage == "mcap":
        assert _mcap_counts(path) == {"/source/trajectories": 3, "/target/trajectories": 2, "/target/state": 5}


_CRASH = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from maxdt_ros import bags
    store = bags.make_typestore()
    w = bags.BagWriter(sys.argv[1], storage=sys.argv[2], flush_every=3, typestore=store)
    w.add_topic("/trajectories", bags.TRAJECTORY_TYPE)
    rng = np.random.default_rng(0)
    for i in range(8):
        s = rng.normal(size=(2, 4, 2)); a = rng.normal(size=(2, 3, 1)); r = rng.normal(size=(2, 3))
        w.write("/trajectories", bags.serialize_trajectories(store, s, a, r, system="mass_spring_damper",
                                                             iteration=i), 1000 + i)
    os.kill(os.getpid(), signal.SIGKILL)
""")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_writer_killed_leaves_the_flushed_part_readable(tmp_path, storage):
    path = tmp_path / "crashed"
    proc = subprocess.run([sys.executable, "-c", _CRASH, str(path), storage], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    tr = bags.read_traces(path)  # rosbags opens it: metadata.yaml lists the two closed files
    assert tr.n == 12 and tr.iterations.tolist() == [i for i in range(6) for _ in range(2)]
    rng = np.random.default_rng(0)
    expected = []
    for _ in range(6):
        expected.append(rng.normal(size=(2, 4, 2)))
        rng.normal(size=(2, 3, 1)), rng.normal(size=(2, 3))
    np.testing.assert_array_equal(tr.states, np.concatenate(expected))
    info = bags.bag_info(path)
    assert info["messages"] == 6 and info["unfinished_files"]  # messages 7-8: in the unflushed file
    if storage == "mcap":
        assert _mcap_counts(path) == {"/trajectories": 6}


def test_writer_refuses_an_existing_bag(tmp_path):
    bags.write_traces(tmp_path / "b", _batches("cart_pole", 1, 2, 3, 0, domain="s", role="r"))
    with pytest.raises(bags.BagError, match="exists already"):
        bags.BagWriter(tmp_path / "b")


# --------------------------------------------------------------------------- maxdt align


def test_align_with_another_aligner_keeps_its_metadata(tmp_path, capsys):
    """maxdt align --aligner dynamics: the bags' actions reach it; the .npz says how it was made."""
    src = _batches("cart_pole", 2, 5, 20, 3, domain="source", role="source_optimal")
    tgt = _batches("cart_pole", 2, 4, 20, 4, domain="target", role="target_random")
    bags.write_traces(tmp_path / "src", src, topic="/source/trajectories")
    bags.write_traces(tmp_path / "tgt", tgt, topic="/target/trajectories")
    out = tmp_path / "chi.npz"
    rc = main(["align", "--source-bag", str(tmp_path / "src"), "--target-bag", str(tmp_path / "tgt"),
               "--out", str(out), "--aligner", "dynamics", "--aligner-params", '{"region": null}'])
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and line["aligner"] == "dynamics" and line["aligner_params"] == {"region": None}
    got = InterStateMapping.load(out)
    cfg = TransferConfig(aligner={"name": "dynamics", "region": None})
    cat = lambda bs, k: np.concatenate([b[k] for b in bs])  # noqa: E731
    ref = learn_mapping(Traces(cat(src, "states"), cat(src, "actions")), Traces(cat(tgt, "states"), cat(tgt, "actions")),
                        cfg, make_system("cart_pole"), make_system("cart_pole"))
    np.testing.assert_array_equal(got.chi_s, ref.chi_s)
    assert got.metadata["aligner"] == "dynamics" and got.metadata["mode"] == "intertwine"


def test_align_from_bags_equals_learn_mapping_on_the_same_arrays(tmp_path, capsys):
    src = _batches("cart_pole", 2, 5, 20, 3, domain="source", role="source_optimal")
    tgt = _batches("three_link_cart_pole", 2, 3, 10, 4, domain="target", role="target_random")
    bags.write_traces(tmp_path / "src", src, topic="/source/trajectories")
    bags.write_traces(tmp_path / "tgt", tgt, topic="/target/trajectories", storage="sqlite3")
    out = tmp_path / "maps" / "chi.npz"
    rc = main(["align", "--source-bag", str(tmp_path / "src"), "--target-bag", str(tmp_path / "tgt"),
               "--out", str(out), "--aligner", "uma", "--k", "3", "--mu", "0.5"])
    printed = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    got = InterStateMapping.load(out)
    cfg = TransferConfig(k=3, mu=0.5, aligner="uma")
    ref = learn_mapping(np.concatenate([b["states"] for b in src]), np.concatenate([b["states"] for b in tgt]), cfg,
                        make_system("cart_pole"), make_system("three_link_cart_pole"))
    for name in ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
    line = json.loads(printed[-1])
    assert line["procrustes"] == ref.metadata["procrustes"] == got.metadata["procrustes"]
    assert "Procrustes score" in printed[0] and line["source_traces"] == 10 and line["target_traces"] == 6
    assert got.metadata["source_bag"] == str(tmp_path / "src")


def test_align_with_an_aligner_without_embedding_prints_valid_json(tmp_path, capsys):
    """`maxdt align --aligner dynamics`: no Procrustes score, said in words and as JSON null (not NaN)."""
    src = _batches("mass_spring_damper", 2, 3, 10, 4, domain="source", role="source_optimal")
    tgt = _batches("mass_spring_damper", 2, 3, 10, 4, domain="target", role="target_random")
    bags.write_traces(tmp_path / "src", src, topic="/source/trajectories")
    bags.write_traces(tmp_path / "tgt", tgt, topic="/target/trajectories")
    rc = main(["align", "--source-bag", str(tmp_path / "src"), "--target-bag", str(tmp_path / "tgt"),
               "--out", str(tmp_path / "chi.npz"), "--aligner", "dynamics"])
    printed = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    assert "no Procrustes score: aligner dynamics has no embedding" in printed[0]
    line = json.loads(printed[-1], parse_constant=lambda c: pytest.fail(f"non-JSON constant {c} printed"))
    assert line["procrustes"] is None and line["aligner"] == "dynamics"


def test_align_one_bag_split_by_role_and_first_n_traces(tmp_path, capsys):
    src = _batches("cart_pole", 2, 4, 10, 5, domain="source", role="source_optimal")
    tgt = _batches("cart_pole", 2, 4, 10, 6, domain="target", role="target_random")
    store = bags.make_typestore()
    with bags.BagWriter(tmp_path / "run", typestore=store) as w:
        w.add_topic("/trajectories", bags.TRAJECTORY_TYPE)
        for i, b in enumerate([src[0], tgt[0], src[1], tgt[1]]):
            w.write("/trajectories", bags.serialize_trajectories(store, **b), 10 + i)
    rc = main(["align", "--source-bag", str(tmp_path / "run"), "--target-bag", str(tmp_path / "run"),
               "--source-role", "source_optimal", "--target-role", "target_random", "--n-target", "6",
               "--aligner", "uma", "--out", str(tmp_path / "m.npz")])
    assert rc == 0, capsys.readouterr().err
    ref = learn_mapping(np.concatenate([src[0]["states"], src[1]["states"]]),
                        np.concatenate([tgt[0]["states"], tgt[1]["states"]])[:6], TransferConfig(aligner="uma"),
                        make_system("cart_pole"), make_system("cart_pole"))
    np.testing.assert_array_equal(InterStateMapping.load(tmp_path / "m.npz").chi_s, ref.chi_s)
    # without a role the bag's two roles mix (same system, same shapes): allowed, and named so
    assert bags.read_traces(tmp_path / "run").role == "source_optimal,target_random"


def test_run_folder_reads_bag_and_resume_bags_as_one_without_copies(tmp_path):
    """A run folder's ``bag``, ``bag.resume1`` ... ``bag.resume10`` read in resume order (10 after 2);
    a batch re-published after a resume (same topic, role, iteration, arrays) is read once, while
    two different batches with the same key are both kept."""
    b = _batches("cart_pole", 6, 3, 8, 9, domain="target", role="target/target")
    other = dict(b[4], iteration=b[3]["iteration"])  # new arrays under iteration 3's key
    store = bags.make_typestore()
    run = tmp_path / "run"
    layout = {"bag": [b[0], b[1], b[2]], "bag.resume1": [b[2], b[3]], "bag.resume2": [b[3], other],
              "bag.resume10": [other, b[5]]}
    for name, batches in layout.items():
        with bags.BagWriter(run / name, typestore=store) as w:
            w.add_topic("/target/rollouts", bags.TRAJECTORY_TYPE)
            for i, x in enumerate(batches):
                w.write("/target/rollouts", bags.serialize_trajectories(store, **x), 100 + i)
    (run / "bag.resumeX").mkdir()  # not a resume bag: ignored
    assert [Path(x).name for x in bags.bag_paths(run)] == ["bag", "bag.resume1", "bag.resume2", "bag.resume10"]
    tr = bags.read_traces(run)
    want = [b[0], b[1], b[2], b[3], other, b[5]]
    np.testing.assert_array_equal(tr.states, np.concatenate([x["states"] for x in want]))
    np.testing.assert_array_equal(tr.actions, np.concatenate([x["actions"] for x in want]))
    assert tr.iterations.tolist() == [x["iteration"] for x in want for _ in range(3)]
    assert (tr.messages, tr.duplicates, len(tr.bags)) == (6, 3, 4)
    # one bag alone is read as before; the first N traces stop the reading early
    assert bags.read_traces(run / "bag.resume1").n == 6
    assert bags.read_traces(run, max_traces=10).n == 10
    # a run folder without any bag is named as such
    (tmp_path / "empty" / "bag").mkdir(parents=True)
    with pytest.raises(bags.BagError, match=r"empty/bag: not a rosbag2 bag: no metadata.yaml"):
        bags.read_traces(tmp_path / "empty")


def test_align_takes_settings_from_an_experiment_file(tmp_path, capsys):
    src = _batches("cart_pole", 1, 4, 10, 7, domain="source", role="s")
    bags.write_traces(tmp_path / "b", src)
    cfg_file = tmp_path / "exp.yaml"
    cfg_file.write_text("transfer:\n  aligner: uma\n  k: 2\n  mu: 2.0\n  n_source: 3\n")
    assert main(["align", "--source-bag", str(tmp_path / "b"), "--target-bag", str(tmp_path / "b"),
                 "--config", str(cfg_file), "--mu", "3", "--out", str(tmp_path / "m.npz")]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (line["k"], line["mu"], line["source_traces"], line["target_traces"]) == (2, 3.0, 3, 4)


# --------------------------------------------------------------------------- bag info


def test_bag_info_as_a_module_and_as_json(tmp_path):
    bags.write_traces(tmp_path / "b", _batches("cart_pole", 2, 2, 5, 0, domain="source", role="source_optimal"))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-m", "maxdt_ros.cli", "bag", "info", str(tmp_path / "b")], env=env,
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "/trajectories | maxdt_interfaces/msg/TrajectoryBatch | Count: 2" in out.stdout
    assert "system 'cart_pole' domain 'source' role 'source_optimal': 4 traces in 2 batches" in out.stdout
    js = subprocess.run([sys.executable, "-m", "maxdt_ros.cli", "bag", "info", "--json", str(tmp_path / "b")],
                        env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    info = json.loads(js.stdout)
    assert info["messages"] == 2 and info["storage"] == "mcap" and info["trajectories"][0]["horizon"] == 5


def test_cli_works_without_rosbags(tmp_path):
    code = ("import sys; sys.modules['rosbags'] = None\n"
            "from maxdt_ros.cli import main\n"
            "assert main(['systems']) == 0\n"
            f"sys.exit(main(['bag', 'info', {str(tmp_path)!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert proc.returncode == 2, proc.stderr
    assert "maxdt: error: reading bags needs the rosbags package" in proc.stderr


# --------------------------------------------------------------------------- bad input


@pytest.fixture
def good_bag(tmp_path):
    path = tmp_path / "good"
    bags.write_traces(path, _batches("cart_pole", 2, 3, 6, 0, domain="source", role="source_optimal"))
    return path


def _align_error(capsys, source, target=None, *extra) -> str:
    rc = main(["align", "--source-bag", str(source), "--target-bag", str(target or source),
               "--out", str(Path(str(source)).parent / "m.npz"), *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("maxdt: error: ")
    return err


def test_missing_bag(tmp_path, capsys, good_bag):
    err = _align_error(capsys, tmp_path / "nope", good_bag)
    assert f"{tmp_path / 'nope'}: no such bag" in err


def test_file_and_folder_without_metadata_are_not_bags(tmp_path, capsys, good_bag):
    (tmp_path / "x.txt").write_text("hello")
    assert f"{tmp_path / 'x.txt'}: is a file, not a rosbag2 bag" in _align_error(capsys, tmp_path / "x.txt")
    mcap = next(good_bag.glob("*.mcap"))
    assert "pass the bag folder" in _align_error(capsys, mcap)
    (tmp_path / "empty").mkdir()
    assert f"{tmp_path / 'empty'}: not a rosbag2 bag: no metadata.yaml" in _align_error(capsys, tmp_path / "empty")


@pytest.mark.parametrize("damage", ["truncate", "garbage", "metadata"])
def test_corrupt_bag(tmp_path, capsys, good_bag, damage):
    bad = tmp_path / "bad"
    shutil.copytree(good_bag, bad)
    mcap = next(bad.glob("*.mcap"))
    if damage == "truncate":
        data = mcap.read_bytes()
        mcap.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        mcap.write_bytes(os.urandom(4000))
    else:
        (bad / "metadata.yaml").write_text("rosbag2_bagfile_information: [this is: not, {a bag")
    err = _align_error(capsys, bad, good_bag)
    assert f"{bad}: corrupt or unreadable bag" in err or f"{bad}: corrupt" in err


def test_bag_without_trajectories(tmp_path, capsys, good_bag):
    store = bags.make_typestore()
    with bags.BagWriter(tmp_path / "states", typestore=store) as w:
        w.add_topic("/sim/state", "maxdt_interfaces/msg/StateBatch")
        w.write("/sim/state", _states_msg(store, 0), 5)
    err = _align_error(capsys, good_bag, tmp_path / "states")
    assert f"{tmp_path / 'states'}: no maxdt_interfaces/msg/TrajectoryBatch topic in the bag" in err
    assert "/sim/state (maxdt_interfaces/msg/StateBatch)" in err


def test_too_few_states_for_k(tmp_path, capsys, good_bag):
    bags.write_traces(tmp_path / "tiny", _batches("cart_pole", 1, 1, 2, 0, domain="target", role="r"))
    err = _align_error(capsys, good_bag, tmp_path / "tiny", "--aligner", "uma", "--k", "4")
    assert f"{tmp_path / 'tiny'}: too few target states for k = 4: 1 traces x 3 states" in err
    assert "at least k+1 = 5 needed" in err


def test_selection_that_matches_nothing_lists_what_is_there(capsys, good_bag):
    err = _align_error(capsys, good_bag, good_bag, "--target-role", "target_random")
    assert "no trajectories with role='target_random'" in err
    assert "system='cart_pole' domain='source' role='source_optimal': 6 traces" in err


def test_wrong_system_flag_and_mismatched_dims(capsys, good_bag):
    err = _align_error(capsys, good_bag, good_bag, "--target-system", "quadrotor")
    assert "the target trajectories are from 'cart_pole', not --target-system 'quadrotor'" in err


def test_inconsistent_message_is_named(tmp_path, capsys, good_bag):
    store = bags.make_typestore()
    T = store.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    bad = T[bags.TRAJECTORY_TYPE](header=header, domain="", system="cart_pole", role="", n=2, horizon=3, m=4, k=1,
                                  state_names=[], lengths=np.zeros(0, np.uint32), states=np.zeros(5),
                                  actions=np.zeros(6), rewards=np.zeros(6), iteration=0)
    with bags.BagWriter(tmp_path / "odd", typestore=store) as w:
        w.add_topic("/t", bags.TRAJECTORY_TYPE)
        w.write("/t", bytes(store.serialize_cdr(bad, bags.TRAJECTORY_TYPE)), 1)
    err = _align_error(capsys, good_bag, tmp_path / "odd")
    assert f"{tmp_path / 'odd'}: TrajectoryBatch 0 on /t: states has 5 values, expected 2x4x4 = 32" in err


def test_read_policy_gives_the_last_policy_of_a_role(tmp_path):
    store = bags.make_typestore()
    T = store.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    with bags.BagWriter(tmp_path / "p", typestore=store) as w:
        w.add_topic("/source/policy", bags.POLICY_TYPE)
        for i, role in enumerate(["source", "source", "target"]):
            theta = np.arange(5.0) + i
            msg = T[bags.POLICY_TYPE](header=header, system="cart_pole", role=role, iteration=i, n_features=5, k=1,
                                      theta=theta, sigma=np.array([0.5]), feature_map="state_bias")
            w.write("/source/policy", bytes(store.serialize_cdr(msg, bags.POLICY_TYPE)), 10 + i)
    policy, system, role, iteration = bags.read_policy(tmp_path / "p", "source")
    np.testing.assert_array_equal(policy.theta, (np.arange(5.0) + 1).reshape(5, 1))
    assert (system, role, iteration, policy.features) == ("cart_pole", "source", 1, "state_bias")
    with pytest.raises(bags.BagError, match="no policy with role='baseline'"):
        bags.read_policy(tmp_path / "p", "baseline")


def test_graph_experiment_with_a_source_bag_gives_the_alignment_node_its_absolute_path(tmp_path, monkeypatch):
    """An experiment naming `source_bag:` (relative to where the run starts) hands the alignment node
    that bag, absolute (the nodes run in the run folder), with the suite's selection: role
    source_optimal, the scenario's source system, the first n_S traces."""
    import yaml

    from maxdt_ros.ros.orchestrator import load_graph_experiment, plan_nodes

    cfg = yaml.safe_load((REPO / "config" / "graph" / "tiny.yaml").read_text())
    cfg["overrides"]["source_bag"] = "recorded/bag"
    (tmp_path / "exp.yaml").write_text(yaml.safe_dump(cfg))
    monkeypatch.chdir(tmp_path)
    exp, sc, _ = load_graph_experiment(str(tmp_path / "exp.yaml"))
    assert sc.source_bag == str(tmp_path / "recorded" / "bag") and sc.target_bag is None
    al = {n.key: n for n in plan_nodes(exp, sc, tmp_path / "run")}["alignment"].parameters
    assert al["source_bag"] == str(tmp_path / "recorded" / "bag") and "target_bag" not in al
    assert (al["source_system"], al["n_source"]) == (sc.source.system, sc.transfer.n_source)
    from maxdt_ros.ros.nodes.alignment_params import PARAMETERS

    assert {p.name: p.default for p in PARAMETERS}["source_bag_role"] == "source_optimal"


def test_uma_flags_without_uma_are_refused(tmp_path, capsys, good_bag):
    """--k / --mu are the paper's UMA parameters: with the default aligner (dynamics) they would be ignored."""
    err = _align_error(capsys, good_bag, good_bag, "--k", "4", "--mu", "2")
    assert "--k, --mu: parameters of the aligner uma; the aligner is dynamics (the default): add --aligner uma" in err
