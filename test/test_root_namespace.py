"""Every executable in the root namespace (issue 19, item 2): each installed executable (setup.py's
ROS_EXECUTABLES, so a new node is included), started as `ros2 run maxdt_ros <exe>` starts it (no
namespace, no arguments; the simulator for every system and mode), either runs until SIGINT and
exits 0, or refuses with one clear line and exit 2; a misspelt parameter is one line naming the
closest name, exit 2, before the node says anything else; never a traceback; and the domain has one
/diagnostics of one type (diagnostic_msgs/DiagnosticArray) while they all run."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from ros_util import graph  # noqa: F401  (fixture)

from maxdt_ros.core.systems import system_names  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MODES = ("lockstep", "freerun")


def ros_executables() -> dict[str, str]:
    """setup.py's ROS_EXECUTABLES (name -> module:function), read with ast (setup.py is not run)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "ROS_EXECUTABLES" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py defines no ROS_EXECUTABLES")


def command(exe: str, *args: str) -> list[str]:
    """The installed launcher (``<prefix>/lib/maxdt_ros/<exe>``, what ``ros2 run`` runs; the graph's
    PYTHONPATH makes it run this source tree), or the launcher's own Python line if not installed."""
    installed = Path(sys.prefix) / "lib" / "maxdt_ros" / exe
    if installed.is_file():
        return [str(installed), *args]
    module, func = ros_executables()[exe].split(":")
    code = f"import sys; sys.argv[0] = {exe!r}; from {module} import {func}; sys.exit({func}())"
    return [sys.executable, "-c", code, *args]


def ros_args(**params) -> list[str]:
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={v}"]
    return out


#: (label, executable, arguments) of what runs until SIGINT
RUNNING = [(f"simulator_{s}_{m}", "simulator", ros_args(system=s, mode=m) if (s, m) != ("cart_pole", "lockstep")
            else []) for s in system_names() for m in MODES] + [
    ("simulator_ns_slash", "simulator", ["--ros-args", "-r", "__ns:=/"]),
    ("simulator_renamed", "simulator", ["--ros-args", "-r", "__node:=sim2"]),
    ("alignment", "alignment", []),
    ("learner", "learner", ros_args(scenario="sm_to_sm", quick="true", connect_timeout=600)),  # waits for /target_sim
    ("recorder", "recorder", []),
    ("controller", "controller", ros_args(system="cart_pole", policy_topic="/target/policy", joints="[cart,pole]",
                                          state_topic="/robot/joint_states", state_timeout=0.0)),  # waits
]

#: (label, executable, arguments, the one line it says) of what refuses (exit 2)
REFUSING = [(f"simulator_{s}_{m}_misspelt", "simulator", ros_args(system=s, mode=m, batch_sise=2),
             "simulator: error: parameter 'batch_sise': simulator has no such parameter; did you mean 'batch_size'?")
            for s in system_names() for m in MODES] + [
    ("simulator_misspelt_system", "simulator", ros_args(sytem="quadrotor"), "did you mean 'system'?"),
    ("alignment_misspelt", "alignment", ros_args(n_sorce=4), "alignment: error: parameter 'n_sorce': "),
    ("learner_no_arguments", "learner", [], "learner: error: parameter 'scenario' = '': must name a scenario"),
    ("learner_misspelt", "learner", ros_args(scenaro="sm_to_sm"), "did you mean 'scenario'?"),
    ("recorder_misspelt", "recorder", ros_args(outptu="bag"), "did you mean 'output'?"),
    ("controller_no_arguments", "controller", [], "controller: error: no policy: set policy_file"),
    ("controller_misspelt", "controller", ros_args(polcy_file="p.json"), "did you mean 'policy_file'?"),
    ("gym_simulator_no_arguments", "gym_simulator", [], "gym_simulator: error: parameter 'task_file': required"),
    ("gym_simulator_misspelt", "gym_simulator", ros_args(task_fiel="t.yaml"), "did you mean 'task_file'?"),
]


def test_every_node_main_goes_through_run_node():
    """One parameter path for every node (item 3): each node module's main() calls run_node (the
    orchestrator is a command, not a node)."""
    for exe, target in ros_executables().items():
        if exe == "orchestrator":
            continue
        module, func = target.split(":")
        path = REPO.joinpath(*module.split(".")).with_suffix(".py")
        if not path.is_file():
            path = REPO.joinpath(*module.split("."), "__init__.py")
        tree = ast.parse(path.read_text())
        main = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == func)
        calls = {getattr(c.func, "id", getattr(c.func, "attr", "")) for c in ast.walk(main) if isinstance(c, ast.Call)}
        assert "run_node" in calls, f"{exe}: {module}.{func} does not call run_node"


def test_every_ros_executable_is_covered():
    covered = {exe for _, exe, _ in RUNNING} | {exe for _, exe, _, _ in REFUSING} | {"orchestrator"}
    assert covered == set(ros_executables()), "a new executable needs its root-namespace cases here"


def test_every_executable_in_the_root_namespace(graph, tmp_path):
    g = graph
    running = {label: g.run_command(command(exe, *args), label=label, cwd=tmp_path) for label, exe, args in RUNNING}
    refusing = [(g.run_command(command(exe, *args), label=label, cwd=tmp_path), line)
                for label, exe, args, line in REFUSING]
    listing = g.run_command(command("orchestrator", "--list"), label="orchestrator_list", cwd=tmp_path)
    listing_typo = g.run_command(command("orchestrator", "--lsit"), label="orchestrator_typo", cwd=tmp_path)

    for proc, line in refusing:
        rc = proc.proc.wait(timeout=120)
        proc.close_log()
        text = proc.log_text()
        lines = [ln for ln in text.splitlines() if ln.strip()]
        assert rc == 2 and len(lines) == 1 and line in lines[0], f"{proc.name}: rc {rc}:\n{text}"
    assert listing.proc.wait(timeout=120) == 0, listing.log_text()
    assert "demo" in listing.log_text() and "Traceback" not in listing.log_text()
    assert listing_typo.proc.wait(timeout=120) == 2, listing_typo.log_text()
    assert "unrecognized arguments: --lsit" in listing_typo.log_text()
    assert "Traceback" not in listing_typo.log_text()

    # all of them up together, in the root namespace
    want = {"simulator": 2 * len(system_names()) + 1, "sim2": 1, "alignment": 1, "learner": 1, "recorder": 1,
            "controller": 1}

    def up():
        names = [n for n, ns in g.node.get_node_names_and_namespaces() if ns == "/"]
        return all(names.count(n) == k for n, k in want.items())

    statuses = [f"/{node}/status" for node in ("simulator", "sim2", "alignment", "learner", "controller")]  # private

    def published():
        arrays = want["simulator"] + want["sim2"] + want["controller"]
        return g.node.count_publishers("/diagnostics") >= arrays and all(g.node.count_publishers(t) for t in statuses)

    g.wait_until(up, 120, f"every node in the root namespace ({want})", procs=list(running.values()))
    g.wait_until(published, 60, f"every simulator's /diagnostics and {', '.join(statuses)}",
                 procs=list(running.values()))
    topics = dict(g.node.get_topic_names_and_types())
    assert topics["/diagnostics"] == ["diagnostic_msgs/msg/DiagnosticArray"], topics["/diagnostics"]
    for t in statuses:
        assert topics[t] == ["std_msgs/msg/String"], (t, topics[t])
    # fourteen processes stopping at once on two cores: at a load of 4 one simulator had printed
    # "interrupted: exiting" and was still closing when the default 5 s grace ran out (SIGKILLed);
    # what is tested is that each exits 0 on SIGINT, so each gets the time its exit takes
    codes = g.stop_all(sigint_grace=60.0)
    for label, proc in running.items():
        text = proc.log_text()
        assert codes[label] == 0 and proc.stop_signal == "SIGINT", f"{label}: rc {codes[label]}:\n{text[-3000:]}"
        assert "Traceback" not in text and "[ERROR]" not in text, f"{label}:\n{text[-3000:]}"


@pytest.mark.parametrize("exe", sorted(ros_executables()))
def test_help_is_plain_text(exe):
    """`--help` prints plain text: no reST roles or double back-quotes (issue 19, item 8)."""
    import re

    out = subprocess.run(command(exe, "--help"), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert not re.search(r":(func|class|mod|meth|data|attr):`|``", out.stdout), out.stdout


def test_ctrl_c_during_start_up_is_no_traceback(graph, tmp_path):
    """SIGINT while a node is still importing (a second or two on a loaded machine) or starting ROS:
    a quiet exit, never a KeyboardInterrupt traceback."""
    import signal
    import time

    g = graph
    procs = []
    for delay in (0.3, 0.8, 1.5, 3.0):
        cases = [("simulator", []), ("learner", ros_args(scenario="sm_to_sm")),
                 ("recorder", ros_args(output=str(tmp_path / f"bag_{delay}")))]
        for exe, args in cases:
            procs.append((delay, g.run_command(command(exe, *args), label=f"{exe}_{delay}", cwd=tmp_path)))
    t0 = time.monotonic()
    for delay, proc in sorted(procs, key=lambda x: x[0]):
        left = delay - (time.monotonic() - t0)
        if left > 0:
            try:
                proc.proc.wait(timeout=left)  # waits on the process, not blindly
            except subprocess.TimeoutExpired:
                pass
        proc.send_signal(signal.SIGINT)
    for _, proc in procs:
        rc = proc.proc.wait(timeout=60)
        proc.close_log()
        text = proc.log_text()
        assert rc in (0, -signal.SIGINT) and "Traceback" not in text, f"{proc.name}: rc {rc}\n{text[-2000:]}"
