"""Transfer to a robot this package did not write (issue 18), end to end.

The robots are test/foreign_robots.py: rclpy, sensor_msgs and std_msgs only, their own physics,
rate and clock (robot time runs ``RTF`` times faster than the wall). Here the Imu attitude robot:
record it with the package's recorder under random excitation, align from the bag with ``maxdt
align`` (qr_to_qr's source task and π*_S), run the transferred policy with the controller node on
a fresh robot and compare its closed-loop cost, episode by episode from the same start states,
with the robot's own LQR run by the same controller; and the alignment node on a robot's bag. The
cart-pole robot's end-to-end test is test/test_robot_readme.py (it runs the lines of docs/robot.md). The
helpers here are shared with it.
"""

from __future__ import annotations

import ast
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is not installed")

from ros_util import REPO, Graph, graph  # noqa: E402,F401  (fixture)

from std_msgs.msg import String  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_robots  # noqa: E402

ROBOT = str(Path(__file__).resolve().parent / "foreign_robots.py")
RTF = 4.0  # robot seconds per wall second (recording)
EVAL_RTF = 2.0  # ... in the closed-loop runs
EPISODE_S = 3.0  # robot seconds per evaluation episode
START_TIMEOUT = 30.0


def robot_lqr_gain(phys, dt: float) -> np.ndarray:
    """The robot's own discrete LQR gain u = -K s at its step dt, from its own physics (numerical
    linearisation of one RK4 step at the upright / level state)."""
    import scipy.linalg

    m, k = len(phys.names), phys.k
    step = lambda s, a: np.array(foreign_robots.rk4(phys.f, list(s), list(a), dt))  # noqa: E731
    z, u, eps = np.zeros(m), np.zeros(k), 1e-6
    A = np.stack([(step(z + eps * e, u) - step(z - eps * e, u)) / (2 * eps) for e in np.eye(m)], axis=1)
    B = np.stack([(step(z, u + eps * e) - step(z, u - eps * e)) / (2 * eps) for e in np.eye(k)], axis=1)
    Q, R = np.diag(phys.Q), np.diag(phys.R)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def stop(ours: list, foreign: list, timeout: float = 30.0) -> None:
    """SIGINT ``ours`` (the package's nodes) and ``foreign`` (robots, exciters) together. Ours must
    exit 0 within ``timeout``. A foreign process that has not stopped by then is not this package's
    failure: its Python stacks go into its log (SIGUSR1: faulthandler), it is killed, and a warning
    carries the stacks (a CI run saw a robot still running 30 s after its SIGINT)."""
    import warnings

    for p in ours + foreign:
        p.send_signal(signal.SIGINT)
    for p in ours:
        rc = p.proc.wait(timeout=timeout)
        assert rc == 0, f"{p.name} exited {rc} on SIGINT:\n{p.log_text(3000)}"
    for p in foreign:
        try:
            p.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGUSR1)
            deadline = time.monotonic() + 5.0
            while "most recent call first" not in p.log_text() and time.monotonic() < deadline:
                try:
                    p.proc.wait(timeout=0.1)
                except subprocess.TimeoutExpired:
                    pass
            p.proc.kill()
            p.proc.wait(timeout=timeout)
            warnings.warn(f"{p.name} had not stopped {timeout:g} s after SIGINT: killed; its log's tail, stacks "
                          f"included:\n{p.log_text(4000)}")


def start_robot(g: Graph, kind: str, ns: str, label: str, rtf: float = RTF, **params):
    args = [sys.executable, ROBOT, kind, "--ros-args", "-r", f"__ns:={ns}", "-p", f"realtime_factor:={rtf}"]
    for key, value in params.items():
        args += ["-p", f"{key}:={json.dumps(value) if not isinstance(value, bool) else str(value).lower()}"]
    return g.run_command(args, label=label)


def episodes_of(g: Graph, topic: str) -> list:
    got: list = []
    g.node.create_subscription(String, topic, lambda m: got.append(json.loads(m.data)), foreign_robots.EPISODES_QOS)
    return got


def record(g: Graph, tmp_path: Path, kind: str, ns: str, state_topic: str, state_type: str, k: int, sigma: float,
           robot_seconds: float, episode_seconds: float = 0.0) -> Path:
    """Record ``robot_seconds`` of the robot under random excitation with the package's recorder
    (the robot resets itself when it falls and, with ``episode_seconds``, that often)."""
    bag = tmp_path / f"{kind}_bag"
    robot = start_robot(g, kind, ns, f"{kind}_robot_rec", seed=1, episode_seconds=episode_seconds)
    rec = g.start("recorder", namespace="/rec", label=f"{kind}_recorder",
                  parameters={"output": str(bag), "topics": [state_topic, f"{ns}/command"],
                              "types": [state_type, "std_msgs/msg/Float64MultiArray"], "flush_period": 5.0})
    g.wait_until(lambda: g.node.count_subscribers(state_topic) >= 1 and g.node.count_subscribers(f"{ns}/command") >= 2,
                 START_TIMEOUT, "the recorder and the robot to subscribe")
    # a new random command every 5 robot steps, sent right after a state (the robot's own timing)
    exc = g.run_command([sys.executable, ROBOT, "exciter", "--ros-args", "-r", "__ns:=/exc", "-p",
                         f"topic:={ns}/command", "-p", f"k:={k}", "-p", f"sigma:={sigma}", "-p",
                         f"state_topic:={state_topic}", "-p",
                         f"state_type:={'joint_state' if state_type.endswith('JointState') else 'imu'}",
                         "-p", "hold_steps:=5", "-p", "seed:=3"], label=f"{kind}_exciter")
    eps = episodes_of(g, f"{ns}/episodes")
    clock = {"t": None, "t0": None}

    def on_state(msg):
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        clock["t0"] = t if clock["t0"] is None else clock["t0"]
        clock["t"] = t

    from rclpy.qos import qos_profile_sensor_data

    msg_type = foreign_robots.JointState if state_type.endswith("JointState") else foreign_robots.Imu
    g.node.create_subscription(msg_type, state_topic, on_state, qos_profile_sensor_data)
    g.wait_until(lambda: eps, START_TIMEOUT, "the excited robot's first episode")  # it moves
    g.wait_until(lambda: clock["t"] is not None and clock["t"] - clock["t0"] >= robot_seconds,
                 START_TIMEOUT + robot_seconds / RTF * 3, f"{robot_seconds} s of robot time")
    stop([rec], [exc, robot])
    return bag


#: a closed-loop run whose robot took more than this share of its steps without a fresh command
#: measured the loaded test machine, not the policy: it is run again (up to LATE_TRIES runs in all)
LATE_SHARE = 0.02
LATE_TRIES = 3


def run_controller(g: Graph, kind: str, ns: str, policy_file: Path | None, label: str, episodes: int, extra: dict,
                   command: list | None = None, cwd=None):
    """Episode costs of ``policy_file`` on a fresh robot (seed 7: the same start states every time);
    ``command``: the controller's command line instead (in the root namespace, run in ``cwd``).
    A run in which the controller was late on more than ``LATE_SHARE`` of the robot's steps (the
    robot counts them: a CI run at load gave a near-LQR gain 12.7x the LQR's cost) is run again, up
    to ``LATE_TRIES`` runs; the run with the fewest late steps is returned, its share in the status
    (``late_share``, ``runs``)."""
    best = None
    for attempt in range(1, LATE_TRIES + 1):
        eps, status = _run_controller_once(g, kind, ns, policy_file, f"{label}{'' if attempt == 1 else attempt}",
                                           episodes, extra, command, cwd)
        steps = sum(e["steps"] for e in eps)
        share = sum(e.get("late", 0) for e in eps) / max(steps, 1)
        if best is None or share < best[1]["late_share"]:
            best = (eps, dict(status, late_share=share))
        if share <= LATE_SHARE:
            break
        print(f"{label}: the controller was late on {share:.1%} of the robot's steps (run {attempt}): again")
    return best[0], dict(best[1], runs=attempt)


def _run_controller_once(g: Graph, kind: str, ns: str, policy_file: Path | None, label: str, episodes: int,
                         extra: dict, command: list | None, cwd):
    eps = episodes_of(g, f"{ns}/episodes")
    # closed loop at half the recording's speed: at 4x the controller has 2.5 ms per robot step,
    # which a loaded 2-core machine does not always give (late commands, falls, in the LQR runs too)
    robot = start_robot(g, kind, ns, f"{label}_robot", rtf=EVAL_RTF, seed=7, episode_seconds=EPISODE_S,
                        wait_for_command=True)
    if command is None:
        ctl = g.start("controller", namespace=f"/{label}", label=f"{label}_controller",
                      parameters={"policy_file": str(policy_file), "command_topic": f"{ns}/command", **extra})
        topic = f"/{label}/controller/status"
    else:
        ctl = g.run_command(command, label=f"{label}_controller", cwd=cwd)
        topic = "/controller/status"
    g.wait_until(lambda: len(eps) >= episodes, START_TIMEOUT + episodes * EPISODE_S / EVAL_RTF * 4,
                 f"{episodes} episodes of {label}", procs=[robot, ctl])
    status = g.wait_until(lambda: (d := g.latest_json(topic)) is not None and d["commands"] > 0 and d, 10.0,
                          f"{topic} with commands", procs=[robot, ctl])
    stop([ctl], [robot])
    return eps[:episodes], status


def lqr_policy_file(tmp_path: Path, phys, dt: float, system: str) -> Path:
    from maxdt_ros.core.policy import LinearGaussianPolicy
    from maxdt_ros.core.policy_file import save_policy

    K = robot_lqr_gain(phys, dt)
    pol = LinearGaussianPolicy(np.vstack([-K.T, np.zeros((1, phys.k))]), 1.0)
    return save_policy(tmp_path / "lqr_policy.json", pol, system=system, action_limit=phys.limit)


def test_foreign_robots_use_no_maxdt_ros():
    tree = ast.parse(Path(ROBOT).read_text())
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert "maxdt_ros" not in mods and "maxdt_interfaces" not in mods
    assert mods <= {"__future__", "faulthandler", "json", "math", "random", "signal", "sys", "rclpy", "sensor_msgs",
                    "std_msgs"}, mods


def _align(tmp_path: Path, bag: Path, config: str, state_topic: str, extra: list) -> tuple[Path, dict]:
    import subprocess

    policy = tmp_path / "policy.json"
    cmd = [sys.executable, "-m", "maxdt_ros.cli", "align", "--config", config, "--target-bag", str(bag),
           "--target-state-topic", state_topic, "--target-command-topic", state_topic.rsplit("/", 1)[0] + "/command",
           "--out", str(tmp_path / "mapping.npz"), "--policy-out", str(policy), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return policy, json.loads(proc.stdout.strip().splitlines()[-1])


def _transfer_and_compare(g: Graph, tmp_path: Path, *, kind: str, ns: str, state_topic: str, state_type: str,
                          config: str, sigma: float, robot_seconds: float, rate: float, system: str, variants: dict,
                          controller_extra: dict, episodes: int = 4, episode_seconds: float = 0.0) -> dict:
    """Record, align with ``maxdt align`` (once per variant: name -> extra flags), run each
    transferred policy and the robot's own LQR with the controller on fresh robots from the same
    start states; the report (costs, ratios, falls, ...) per variant."""
    phys = foreign_robots.PHYSICS[kind]()
    bag = record(g, tmp_path, kind, ns, state_topic, state_type, phys.k, sigma, robot_seconds, episode_seconds)
    ctl = {"state_topic": state_topic, **controller_extra}
    lqr, lqr_st = run_controller(g, kind, ns, lqr_policy_file(tmp_path, phys, 1.0 / rate, system), "lqr", episodes,
                                 ctl)
    j_lqr = float(np.mean([e["cost"] for e in lqr]))
    report = {"robot": kind, "lqr_cost": j_lqr, "lqr_falls": sum(e["fell"] for e in lqr),
              "lqr_late_share": lqr_st["late_share"], "lqr_runs": lqr_st["runs"],
              "lqr_gain": (-robot_lqr_gain(phys, 1.0 / rate)).tolist()}
    for name, extra in variants.items():
        out = tmp_path / name
        out.mkdir()
        policy, summary = _align(out, bag, config, state_topic, extra)
        mine, st = run_controller(g, kind, ns, policy, f"transferred_{name}", episodes, ctl)
        assert [e["start"] for e in mine] == [e["start"] for e in lqr]
        j = float(np.mean([e["cost"] for e in mine]))
        report[name] = {"robot_seconds": summary["robot_seconds"], "traces": summary["traces"],
                        "cuts": summary["cuts"], "actions": summary["actions"],
                        "command_delay": summary["command_delay"], "switches": summary["switches"], "cost": j,
                        "ratio": j / j_lqr, "falls": sum(e["fell"] for e in mine),
                        "action_map": summary["action_map"], "gain": summary["gain"],
                        "controller_latency_p99_ms": st["latency_p99_ms"], "late_share": st["late_share"],
                        "runs": st["runs"]}
    print(json.dumps(report))
    (tmp_path / "report.json").write_text(json.dumps(report))
    return report


def test_imu_attitude_robot_record_align_control(graph, tmp_path):
    """The Imu robot has no effort: its actions come from the command topic's timing. Within 3x the
    robot's LQR (1.50-1.79 in six runs with the recorder stamping by arrival; the old stamping by
    processing time gave up to 5.1 on this machine, 10.8 at load), and it does not fall."""
    r = _transfer_and_compare(graph, tmp_path, kind="attitude", ns="/drone", state_topic="/drone/imu",
                              state_type="sensor_msgs/msg/Imu", config="config/experiments/qr_to_qr.yaml",
                              sigma=0.1, robot_seconds=30.0, rate=50.0, system="quadrotor",
                              variants={"command": []}, controller_extra={"state_type": "imu", "watchdog_timeout": 0.25},
                              episode_seconds=1.0)
    assert r["command"]["robot_seconds"] <= 120.0 and r["command"]["traces"] >= 10, r
    assert r["command"]["falls"] == 0, r
    assert r["command"]["ratio"] <= 3.0, r


def test_alignment_node_aligns_a_robot_bag_as_maxdt_align_does(graph, tmp_path):
    """The alignment node's robot-bag parameters give the mapping and policy file of ``maxdt align``
    on the same bag, publish the mapping latched, and refuse a bag without the command topic (exit 2)."""
    from maxdt_interfaces.msg import InterStateMapping as MappingMsg

    from maxdt_ros.core.mapping import InterStateMapping
    from maxdt_ros.core.policy_file import load_policy
    from maxdt_ros.ros import qos
    from maxdt_ros.ros.convert import msg_to_mapping
    from test_foreign_bags import write_robot_bag

    g = graph
    bag = tmp_path / "bag"
    write_robot_bag(bag, seconds=30.0, sigma=3.0, hold=5)
    policy_cli, _ = _align(tmp_path, bag, "config/experiments/cp_to_cp.yaml", "/robot/joint_states",
                           ["--joints", "cart", "pole"])
    got: list = []
    g.node.create_subscription(MappingMsg, "/al/chi_s", got.append, qos.LATCHED)
    node = g.start("alignment", namespace="/al", label="alignment_robot", parameters={
        "target_bag": str(bag), "target_state_topic": "/robot/joint_states", "target_command_topic": "/robot/command",
        "joints": ["cart", "pole"], "scenario": "config/experiments/cp_to_cp.yaml", "output_topic": "/al/chi_s",
        "policy_out": str(tmp_path / "node_policy.json"), "mapping_out": str(tmp_path / "node_mapping.npz")})
    g.wait_until(lambda: got, 120.0, "the mapping from the robot's bag", procs=[node])
    node.send_signal(signal.SIGINT)
    assert node.proc.wait(timeout=30) == 0, node.log_text(3000)
    cli = InterStateMapping.load(tmp_path / "mapping.npz")
    assert np.array_equal(msg_to_mapping(got[-1]).chi_s, cli.chi_s)
    assert np.array_equal(InterStateMapping.load(tmp_path / "node_mapping.npz").chi_s, cli.chi_s)
    assert np.array_equal(load_policy(tmp_path / "node_policy.json")[0].theta, load_policy(policy_cli)[0].theta)
    bad = tmp_path / "bad"
    write_robot_bag(bad, seconds=1.0, command_topic="/other/cmd")
    node = g.start("alignment", namespace="/al2", label="alignment_bad", parameters={
        "target_bag": str(bad), "target_state_topic": "/robot/joint_states", "target_command_topic": "/robot/command",
        "joints": ["cart", "pole"], "scenario": "config/experiments/cp_to_cp.yaml"})
    assert node.proc.wait(timeout=60) == 2
    assert "parameter 'target_bag'" in node.log_text() and "no command topic /robot/command" in node.log_text()
