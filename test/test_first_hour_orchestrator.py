"""`maxdt run --hold` keeps a finished graph up until Ctrl-C, the run says which domain it uses
and why, and `--list` names each experiment once (issue 14, items 11-13)."""

from __future__ import annotations

import json
import signal
import sys

from ros_util import graph, run_dir_of  # noqa: F401  (fixture)

from maxdt_ros.cli import main as cli_main  # noqa: E402

NODES = ("/source_sim/simulator", "/target_sim/simulator", "/baseline_sim/simulator", "/alignment/alignment",
         "/source/learner", "/target/learner", "/baseline/learner")


def test_hold_keeps_the_graph_up_until_ctrl_c(graph, tmp_path):
    g = graph
    proc = g.run_command([sys.executable, "-m", "maxdt_ros.cli", "run", "tiny", "--hold", "--out",
                          str(tmp_path / "runs")], label="orchestrator")
    g.wait_until(lambda: "holding the graph up" in proc.log_text(), 170, "the run to finish and hold",
                 procs=[proc])
    log = proc.log_text()
    # the graph's environment exports ROS_DOMAIN_ID: the run uses it and says so
    assert f"ROS_DOMAIN_ID {g.domain_id} (exported ROS_DOMAIN_ID" in log
    for fqn in NODES:  # every node, the finished learners too, is still in the graph
        g.wait_for_node(fqn, timeout=10)
    proc.send_signal(signal.SIGINT)
    rc = proc.proc.wait(timeout=60)
    assert rc == 0, proc.log_text()
    res = json.loads((run_dir_of(tmp_path / "runs") / "results.json").read_text())
    assert res["status"] == "ok" and res["domain_id"] == g.domain_id
    assert res["learners"]["target"]["status"] == "done"


def test_list_names_each_experiment_once(capsys):
    assert cli_main(["run", "--list"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert "demo" in names and "tiny" in names
    assert len(names) == len(set(names)), names
