"""The orchestrator: start a graph experiment's nodes, follow it, collect results, stop everything.

``maxdt run CONFIG [--out DIR] [--seed S] [--record]`` (also ``ros2 run maxdt_ros orchestrator
CONFIG``) and ``maxdt run --resume RUN_DIR`` read one graph experiment file
(``config/graph/<name>.yaml`` or a path), and:

1. makes ``<out>/<UTC time>-<name>/`` with the config used (``config.yaml``), the resolved scenario
   (``scenario.yaml``), one ROS 2 parameter file per node (``params/<node>.yaml``) and the node
   logs (``logs/<node>.log``);
2. takes its own ROS_DOMAIN_ID (one no other run holds and no DDS participant on this host is on)
   unless ROS_DOMAIN_ID is exported (then that one, as ROS tools do; it warns if DDS participants
   are already on it), says which and why, and uses localhost-only discovery (unless the
   experiment names ``hosts``: then ``ROS_STATIC_PEERS`` and SUBNET discovery);
3. starts each local node as its own process (``python -m maxdt_ros.ros.nodes.<exe> --ros-args
   --params-file F -r __ns:=NS``) in its own process group (a simulator with ``workers: K`` as K
   processes in ``NS/w0`` .. ``NS/w<K-1>``), prints the command line of each ``external`` node (to
   run on its host), and waits for every node to appear in the graph, naming any that does not;
4. prints each learner's progress per iteration; a node killed by a signal (SIGKILL, a crash) is
   restarted, up to ``restarts`` times per node, logged (a learner comes back with ``resume``
   from its checkpoint; a learner driving a restarted simulator repeats the lost rollout); a node
   that exits with an error fails the run, naming it and quoting its log;
5. writes ``results.json`` (every learner's history, the summary, the nodes' exit codes),
   ``curves.csv`` and ``curves.png``;
6. stops everything SIGINT -> SIGTERM -> SIGKILL (by process group, on timers: within
   ``stop_sigint + stop_sigterm`` = 4 s by default), also when itself interrupted (SIGINT/SIGTERM:
   partial results are written and marked ``"partial": true``, a recorder closes its bag).

Learners checkpoint every iteration into ``checkpoints/<role>.json``; ``--resume RUN_DIR`` starts
the graph again in RUN_DIR (same config, scenario and seed; a new ROS domain) and the learners
continue from their checkpoints, ending with the numbers of an uninterrupted run. ``--record``
(or ``record: true``) adds a recorder node writing ``bag/`` (``bag.resume<N>/`` on a resume).

Exit codes: 0 success, 1 a node failed or timed out, 2 a bad config, 130 interrupted.

The nodes (namespaces by default): simulators ``/source_sim``, ``/target_sim``, ``/baseline_sim``
(and ``/control_sim`` with ``control: true``); learners ``/source``, ``/target``, ``/baseline``
(and ``/control``); the alignment node ``/alignment`` (χ_S on ``/alignment/chi_s``). The target
learner runs the experiment's ``row`` of the suite's table (:mod:`maxdt_ros.ros.rows`), the
control learner the control row; ``curves.png`` plots each row's J against its target episodes.

The package: :mod:`.experiment` (the experiment file: dataclasses, validation, loading),
:mod:`.plan` (the nodes, their namespaces and parameter files), :mod:`.processes` (domain,
discovery, start, watch, restart, stop), :mod:`.run` (:class:`Run`: one run from its folder to its
results, following the graph), :mod:`.results` (results.json, curves.csv, curves.png) and
:mod:`.command` (``maxdt run`` and the ``orchestrator`` executable).
"""

from .command import main, register_run
from .experiment import (NODE_KEYS, GraphExperiment, NodeSpec, Timeouts, graph_experiment_path, load_graph_experiment,
                         load_resume, scenario_dict)
from .plan import PlannedNode, plan_nodes, write_params_file
from .run import EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, Run, run_experiment

__all__ = ["NodeSpec", "Timeouts", "GraphExperiment", "load_graph_experiment", "graph_experiment_path",
           "plan_nodes", "write_params_file", "scenario_dict", "PlannedNode", "Run", "run_experiment", "load_resume",
           "main", "register_run", "NODE_KEYS", "EXIT_OK", "EXIT_FAILED", "EXIT_CONFIG", "EXIT_INTERRUPTED"]
