"""The bad-input table: every row gives a clear error naming the value, and a node that got the bad
input over a topic stays up. Rows already tested elsewhere point to that test (``BAD_INPUT``: input,
what happens, where it is tested); :func:`test_every_row_points_to_a_test_that_exists` keeps the
table true, and the rows not tested elsewhere are tested here."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent

#: (bad input, what happens, where tested) -- the table of docs/bad_input.md (test_docs.py keeps it equal)
BAD_INPUT = [
    ("command with NaN/inf actions (over `command`)",
     "simulator rejects it (`command rejected: non-finite action nan at env 0, action 0`), logs it, counts "
     "`rejected_commands` in `~/status`, integrates nothing, stays up; `RosEnv.step` refuses it before "
     "sending (`non-finite`)",
     "test_ros_simulator.py::test_malformed_commands_are_rejected_and_node_stays_up, "
     "test_systems.py::test_non_finite_input_is_never_integrated"),
    ("command of the wrong length (n*k values)", "rejected: `3 action values, expected n*k = 2`; node up",
     "test_ros_simulator.py::test_malformed_commands_are_rejected_and_node_stays_up"),
    ("command for the wrong batch (n) or action count (k)",
     "rejected: `batch n = 3, the simulator has 2 environments` / `k = 2 actions per environment, cart_pole "
     "takes 1`; node up; `RosEnv.step`: `expected a batch of 2, got 3`",
     "test_ros_simulator.py::test_malformed_commands_are_rejected_and_node_stays_up, "
     "test_ros_simulator.py::test_reset_semantics"),
    ("stale / future step, wrong episode",
     "rejected: `stale step 0, current step 1 (episode E)` / `future step ...` / `episode_id X, current episode E`;"
     " an exact repeat of the last command is answered again (retransmit); node up",
     "test_ros_simulator.py::test_malformed_commands_are_rejected_and_node_stays_up"),
    ("reset with wrong state dims (over `reset`)",
     "response `success: false`, `... expected 4 ...`; `rejected_resets` + 1; node up; `RosEnv.reset` refuses it "
     "before sending (`expected shape (n, 4)`)",
     "test_ros_simulator.py::test_reset_semantics"),
    ("non-positive physical parameter (mass, length, inertia, ...)",
     "`make_system`: `pole_mass must be > 0, got -1.0`; simulator exits 2 naming `params.pole_mass`; a scenario "
     "file: ConfigError naming it; a graph run: the orchestrator names the node",
     "test_systems.py::test_bad_parameters_are_rejected, test_ros_simulator.py::test_bad_parameters_exit_2_naming_"
     "the_parameter, test_transfer.py::test_scenario_files_validate_and_reject_unknown_or_mistyped_keys"),
    ("dt <= 0", "`make_system`: `dt must be > 0, got -0.01`; simulator: `parameter 'dt' = -0.01: must be a finite "
     "number >= 0` (0 = the system's default), exit 2; in a graph run: `node target_sim (/target_sim/simulator, "
     "pid N) exited with code 2: ... parameter 'dt' = -0.5`, exit 1",
     "test_systems.py::test_bad_parameters_are_rejected, test_ros_simulator.py::test_bad_parameters_exit_2_naming_"
     "the_parameter, test_ros_graph.py::test_orchestrator_names_the_node_that_failed"),
    ("unknown parameter name (`-p sytem:=quadrotor`, a params file)",
     "`parameter 'sytem': simulator has no such parameter; did you mean 'system'?`, exit 2 (every node)",
     "test_first_hour_params.py::test_unknown_parameter_is_an_error_naming_the_closest"),
    ("`use_sim_time: true`, at start-up or by `param set`",
     "start-up: `parameter 'use_sim_time' = true: use_sim_time is not supported: ...`, exit 2; `param set`: refused "
     "with that reason, the node keeps running on wall-clock time",
     "test_first_hour_params.py::test_read_only_parameters_say_so_and_use_sim_time_is_refused"),
    ("`param set` of a bad physical parameter (`params.mass -1`, a string) or of a read-only one",
     "refused with the reason (`parameter 'params.mass': ... must be > 0, got -1.0`, `expected a number`, "
     "read-only); the simulator keeps its task",
     "test_first_hour_params.py::test_physical_parameters_change_at_run_time, "
     "test_first_hour_params.py::test_read_only_parameters_say_so_and_use_sim_time_is_refused"),
    ("unknown system", "`unknown system 'four_link_cart_pole'; known: ...` (every name listed); simulator: "
     "`parameter 'system' = 'no_such_system': unknown system`, exit 2",
     "test_systems.py::test_unknown_system_lists_known_names, "
     "test_ros_simulator.py::test_bad_parameters_exit_2_naming_the_parameter"),
    ("malformed YAML (experiment or scenario file), or a YAML tag such as `!!python/object` (`yaml.safe_load` "
     "only)", "`<file>: malformed YAML: ...` with line and column; `maxdt run` exits 2 before starting anything",
     "test_bad_input.py::test_graph_experiment_file_errors_name_the_key_and_the_expected_type, "
     "test_transfer.py::test_scenario_files_validate_and_reject_unknown_or_mistyped_keys"),
    ("unknown or mistyped key in an experiment file",
     "`nodez: unknown key; expected one of ...`, `timeouts.step: expected float, got str 'fast'`, "
     "`nodes.target_sim.workers: expected int, got str 'two'`, `transfer.k: expected int, got str 'four'`; exit 2",
     "test_bad_input.py::test_graph_experiment_file_errors_name_the_key_and_the_expected_type, "
     "test_ros_graph.py::test_orchestrator_rejects_a_bad_config"),
    ("`--resume` of a folder that is not a run", "`--resume DIR: not a run folder (no config.yaml)`, exit 2",
     "test_bad_input.py::test_resume_of_a_folder_that_is_not_a_run"),
    ('a rate or period a timer cannot hold (`diagnostics_rate:=1e-12`, `realtime_factor:=1e-12`, '
     '`flush_period:=1e12`)',
     "one line naming the parameter, its value and the bounds (a timer's period from 1e-4 to 1e6 s; "
     '`realtime_factor`: the period dt / factor), exit 2 (was a pybind11 TypeError, exit 1)',
     'test_first_hour_params.py::test_a_rate_or_period_the_timer_cannot_hold_is_one_line_exit_2'),
    ('an experiment or scenario file that is not UTF-8; an `--out` that cannot be created; a bad value in '
     '`overrides`',
     '`<file>: not UTF-8 text (byte 0xe9 at offset 32); save it as UTF-8`; `--out DIR: cannot create the '
     'run folder: Not a directory (...)`; `<experiment file>: overrides.transfer.improve: iterations must '
     'be an integer >= 0, got -3 (scenario sm_to_sm)`; one line, exit 2, starting with the program that '
     'ran (`maxdt run:` or `orchestrator:`)',
     'test_bad_input.py::test_a_non_utf8_experiment_file_and_an_out_that_cannot_be_made_are_one_line_exit_'
     '2, test_bad_input.py::test_graph_experiment_file_errors_name_the_key_and_the_expected_type, '
     'test_bad_input.py::test_the_orchestrators_errors_name_the_program_that_ran'),
    ('SIGINT and SIGTERM, any number, in any order, at any moment (start-up, run, close)',
     'every node and the orchestrator stop once and exit (0; the orchestrator 130), no traceback, bags, '
     'results and checkpoints whole; no handler takes a lock (a second signal inside the first handler '
     'deadlocked the recorder); `pytest -m signal_stress test/test_signals.py`: 200 bursts per node kind',
     'test_signals.py::test_signal_bursts, '
     'test_signals.py::test_the_recorders_stop_handler_re_entered_at_every_call_finishes, '
     'test_signals.py::test_a_signal_while_the_recorders_stop_object_is_locked_sets_it'),
    ("alignment with too few points (core, and over `trajectories`)",
     "`aligner uma: only 2 distinct source states (for k = 4 neighbours) in the traces, needs at least 5` "
     "(`core.uma.align` itself: `X_source: needs at least k+1 = 5 points ...`); the alignment node logs "
     "`alignment failed: ...`, sets `last_error` in `~/status`, stays up and aligns once enough arrive",
     "test_uma.py::test_too_few_points, test_bad_input.py::test_nodes_that_get_bad_input_over_a_topic_stay_up"),
    ("a mapping with mismatched dims (core, and over `chi_s`)",
     "`states_target: expected shape (n, 8) or (8,), got (4,)`; the target learner ignores a χ_S of the wrong "
     "shape (`chi_S is 3x2 (target x source dims), expected 2x2 for mass_spring_damper <- mass_spring_damper`), "
     "reports it in `~/status` and waits for another",
     "test_mapping.py::test_dimension_mismatch_names_expected_and_got, "
     "test_bad_input.py::test_nodes_that_get_bad_input_over_a_topic_stay_up"),
    ("a corrupt bag (truncated, garbage, bad metadata.yaml)", "`<bag>: corrupt or unreadable bag: ...` (BagError); "
     "`maxdt align` exits 2", "test_bags.py::test_corrupt_bag"),
    # issue 19: every node, every input (the command line)
    ('a node started with no namespace (`ros2 run maxdt_ros simulator`, `-r __ns:=/`), any executable',
     'runs until Ctrl-C and exits 0, or refuses in one line with exit 2 (the learner without a `scenario`); '
     'its JSON status is the private `~/status` (`/simulator/status`), so `/diagnostics` stays '
     'diagnostic_msgs/DiagnosticArray only; never a traceback',
     'test_root_namespace.py::test_every_executable_in_the_root_namespace'),
    ("a misspelt parameter name for any node (`-p sytem:=quadrotor`; the recorder's `outptu`, `exlcude`), or "
     '`use_sim_time: true`',
     "one line before the node says anything else: `parameter 'outptu': recorder has no such parameter; did "
     "you mean 'output'?`, exit 2 (every node goes through one runner, the recorder included)",
     'test_root_namespace.py::test_every_executable_in_the_root_namespace, '
     'test_recorder.py::test_bad_parameters_are_named'),
    ("a YAML mapping as a `-p` value (`-p overrides:='{transfer: {m: 5}}'`)",
     'one line with the fix: `a string holding YAML needs inner quotes: -p \'overrides:="{transfer: {m: '
     '5}}"\'`, exit 2 (a mapping in a params file works: `overrides: {transfer: {m: 5}}`)',
     'test_node_cli.py::test_a_mapping_given_with_p_is_one_clear_line, '
     'test_node_cli.py::test_overrides_as_the_help_types_them_and_as_a_mapping'),
    ('a learner whose simulator is missing (or in another namespace)',
     "a WARN every 10 s naming what is missing (`waiting for simulator '/target_sim' ...: missing reset "
     'service, ...`), then `SimulatorTimeout: ... not found in the graph within 60 s` (connect_timeout), exit '
     '1, no traceback',
     'test_node_cli.py::test_a_learner_without_its_simulator_warns_every_10_s_then_fails'),
    ('a results or checkpoint file of another run without `resume` (a reloaded `ros2 param dump`)',
     "refused: `parameter 'results_file' = '...': exists already (another run's results, never overwritten by "
     'a learner that does not resume)`, exit 2',
     'test_node_cli.py::test_a_reloaded_learner_dump_does_not_reuse_the_old_runs_files'),
    ("a JointState without a joint the map names (controller, a robot's bag)",
     "controller: refused and counted (`refused_by_reason.state_map` in `~/status`; `state refused: JointState on "
     "/c9/robot/state has no joint 'hinge' (state coordinate theta); its joints: pole, cart`), no command from it, "
     "node up (another publisher's subset of the joints is not fatal); only if no valid state comes within "
     "`state_timeout` of start-up: `parameter 'joints' = ['cart', 'hinge'] does not fit this robot: no valid state "
     "within 6 s, N refused: JointState on /c9/robot/state has no joint 'hinge' ...`, one zero command, exit 2; "
     "bag: `state message 0: JointState on /robot/joint_states has no joint 'pole' (state coordinate theta); its "
     "joints: cart`, `maxdt align` exits 2",
     "test_controller.py::test_a_joint_state_without_a_named_joint_stops_the_controller, "
     "test_controller_safety.py::test_states_that_lack_a_joint_or_overflow_are_refused_not_fatal, "
     "test_controller_safety.py::test_a_bad_parameter_found_after_start_leaves_a_zero_command, "
     "test_foreign_bags.py::test_a_joint_state_without_a_named_joint_names_it"),
    ("joints in another order than the task's coordinates",
     'not an error: joints are looked up by name (`x <- cart.position, ..., theta_dot <- pole.velocity`), live and in bags',
     'test_controller.py::test_commands_are_the_saturated_policy_mean_with_joints_by_name, test_foreign_bags.py::test_state_maps_for_joint_state_and_imu'),
    ("a robot's bag without the command topic (or the state topic, or of another type)",
     "`<bag>: no command topic /robot/command in the bag (topics: /other/cmd (std_msgs/msg/Float64MultiArray), ...); the aligner needs the actions: record the robot's command topic too`; `maxdt align` exits 2; the alignment node exits 2 naming `target_bag`",
     'test_foreign_bags.py::test_a_bag_without_the_command_topic_names_it, test_foreign_bags.py::test_maxdt_align_on_a_bad_robot_bag_exits_2_naming_the_topic, test_robot_transfer.py::test_alignment_node_aligns_a_robot_bag_as_maxdt_align_does'),
    ("commands of the wrong length in a robot's bag",
     '`<bag>: command 0 on /robot/command has 2 values in data, the task takes k = 1 actions`',
     'test_foreign_bags.py::test_commands_of_the_wrong_length_are_named'),
    ('a robot that never publishes (controller)',
     '`no state on /nobody/joint_states (joint_state) within 1.5 s of start-up (0 publishers on it): is the robot running, and is state_topic right?` (`state_timeout`, default 10 s), exit 1, no traceback',
     'test_controller.py::test_a_robot_that_never_publishes_is_an_error_naming_the_topic'),
    ("a robot's bag too short to align",
     '`<bag>: too short to align: 0.49 s of robot time on /robot/joint_states (50 states, 17 commands on /robot/command) gave 0 traces of 25 steps of 0.02 s in 1 uncut segments (cuts: ...); at least 2 traces (1.00 s of uncut, commanded robot time) are needed`',
     'test_foreign_bags.py::test_a_bag_too_short_to_align_says_how_much_is_needed'),
    ('a state with NaN/inf (controller)',
     'refused: `state refused: non-finite x_dot = nan on /c3/robot/state`, counted (`refused_states`), no command from it; the watchdog takes over if no valid state follows; node up',
     'test_controller.py::test_non_finite_states_are_refused'),
    ('a policy of the wrong shape (controller: policy file or policy topic)',
     "file: `parameter 'policy_file' = '...': the policy has 4 features (state_bias), the task cart_pole has 4 states (...): 5 features needed` / `gives 2 actions, the task cart_pole takes 1`, exit 2; topic: refused, counted (`refused_policies`), the running policy kept",
     'test_controller.py::test_bad_policies_and_joint_maps_exit_2_naming_them, test_controller.py::test_a_policy_topic_of_the_wrong_shape_is_refused'),
    ("a checkpoint of another run (`resume: true`)", "the learner refuses it: `the checkpoint has seed = 0, this "
     "learner 1 (another run's checkpoint?)`, exit 2",
     "test_bad_input.py::test_a_checkpoint_of_another_run_is_refused"),
    # issue 19, findings 9-19 and the fuzz
    ('a TrajectoryBatch whose sizes disagree with its data or claim more than 2^24 (n = 0 and horizon = m = k = 4294967295 with empty arrays), n = 0, padded, or iteration >= 2^63 (over `trajectories`)',
     'the alignment node rejects it (`TrajectoryBatch.horizon + 1 = 4294967296: more than 16777216`, `empty batch`, `iteration ... must be <= 9223372036854775807`), counts `rejected_batches` in `~/status`, stays up and aligns the next valid traces (an empty batch of iteration 2^64 - 1 no longer locks a domain)',
     'test_every_input.py::test_9_a_batch_claiming_huge_empty_arrays_is_rejected_not_fatal, test_every_input.py::test_10_an_empty_batch_of_iteration_2_64_minus_1_does_not_stop_the_alignment'),
    ('a finite but huge trace state (1e308) over `trajectories` or in a `source_bag`; a bag with iteration >= 2^63',
     'topic: rejected (`TrajectoryBatch.states: value 1e+308 at index (0, 3, 1) is not finite or exceeds 1e+100 in magnitude`), node up; bag: the alignment node exits 2 naming `source_bag` and the file',
     'test_every_input.py::test_9_one_state_of_1e308_among_the_traces_is_rejected_not_fatal, test_every_input.py::test_9_13_a_source_bag_with_1e308_or_a_huge_iteration_is_refused_naming_the_file'),
    ("many distinct trajectory batches of one iteration (the alignment node's memory)",
     'at most `n_source` / `n_target` traces held per domain (the first n, all the alignment uses); later batches of that iteration are ignored (WARN, `ignored_batches`); one alignment per iteration pair',
     'test_every_input.py::test_11_held_traces_are_bounded_by_n_and_each_iteration_aligns_once'),
    ('an unknown `aligner_params` key',
     "`parameter 'aligner_params': aligner gw: unknown parameters ['no_such']; known: [...]`, exit 2 at start-up (not at the first alignment)",
     'test_every_input.py::test_15_unknown_aligner_params_are_refused_at_start_up'),
    ("a foreign message on a simulator's `description` (`not json {`, `[1, 2]`, 100 kB)",
     "a learner's simulator client drops it (WARN, `foreign_descriptions` in its stats) and keeps the simulator's own; its description subscription is 10 deep, so a late joiner still gets the simulator's",
     'test_every_input.py::test_12_a_foreign_description_message_does_not_derail_a_simulator_client'),
    ('a params file with `seed: -1`, `batch_size: 10^12`, or one that does not parse (any node)',
     "`parameter 'seed' = -1: must be >= 0 (a numpy seed)`, `parameter 'batch_size' = 1000000000000: must be in [1, 100000]`, `cannot start ROS with these arguments: ...`; exit 2, no traceback, no MemoryError",
     'test_every_input.py::test_14_a_bad_params_file_exits_2_naming_the_problem_never_a_traceback'),
    ('a reset with θ̇ = 1e308 (any start state beyond 1e6, or one whose first step is not finite)',
     '`success: false`: `Reset.initial_states: value 1e+308 at index (0, 3) is not finite or exceeds 1e+06 in magnitude` / `one step from it is not finite`; a free-run simulator whose state diverges holds its last finite state and keeps publishing at its rate',
     'test_every_input.py::test_16_a_reset_with_a_huge_rate_is_refused, test_every_input.py::test_16_a_start_whose_first_step_is_not_finite_is_refused, test_every_input.py::test_16_free_run_keeps_its_rate_when_the_state_diverges'),
    ("a progress message that is not the learner's (another role or phase, a wrong total, an iteration out of range, 100 kB strings, a fake `done`)",
     "the orchestrator drops it (the first three logged, all counted as `rejected_progress` in results.json); progress.jsonl holds one entry per (phase, iteration) of the learner's own",
     'test_every_input.py::test_17_the_orchestrator_takes_only_its_learners_progress'),
    ("a message the recorder's own reader could not read back (corrupt CDR, sizes that disagree, n = 0)",
     'not written; counted per topic as `unreadable` in recording.json and logged; the bag stays readable (`maxdt bag info`, `read_traces`)',
     'test_every_input.py::test_18_the_recorder_never_writes_what_its_own_reader_cannot_read_back'),
    ('a burst of resets from one client (40 at once)',
     "every one answered: the reset service keeps 256 requests (`qos.SERVICE`; rclpy's default 10 answered 14-25 of 40); the client's own response queue must be as deep",
     'test_every_input.py::test_19_a_burst_of_40_resets_from_one_client_is_answered'),
    ('anything else on any input of any node: **the fuzz**',
     '`test/test_fuzz.py` (pytest marker `fuzz`, hypothesis): bursts over every topic and service of every node (wrong sizes, NaN/inf/1e308/-0.0, wrong ids, steps and iterations, inconsistent shapes, empty and 100 kB strings, corrupt CDR, duplicates, shuffled order, valid messages interleaved, 10^6-value messages); every node stays up, answers a valid reset + command bit for bit within 2x its latency before, aligns valid traces exactly, its RSS grows <= 20 MB on a second pass; `MAXDT_FUZZ_MESSAGES` (default 2000 in the suite; e.g. 20000 for a long run), `MAXDT_FUZZ_SEED`',
     'test_fuzz.py::test_fuzz_every_node_input, test_fuzz.py::test_fuzz_orchestrator_progress'),
]


def _test_functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")}


def test_every_row_points_to_a_test_that_exists():
    for bad, _, where in BAD_INPUT:
        for ref in [r.strip() for r in where.split(",")]:
            file, func = ref.split("::")
            assert (HERE / file).is_file(), f"{bad}: {file} does not exist"
            assert func in _test_functions(HERE / file), f"{bad}: no {func} in {file}"


def markdown_table() -> str:
    """The table of docs/bad_input.md, as it stands there (``python test/test_bad_input.py`` prints it)."""
    rows = ["| bad input | what happens | tested in |", "|---|---|---|"]
    for bad, what, where in BAD_INPUT:
        tests = ", ".join(r.strip() for r in where.split(","))
        rows.append(f"| {bad} | {what} | {tests} |")
    return "\n".join(rows)


def test_the_pages_table_is_this_table():
    """docs/bad_input.md shows BAD_INPUT as it is (rows, wording and tests), so the page cannot drift
    from what is tested."""
    from doc_pages import page

    lines = page("bad_input").splitlines()
    i = lines.index("| bad input | what happens | tested in |")
    j = i
    while j < len(lines) and lines[j].startswith("|"):
        j += 1
    assert "\n".join(lines[i:j]) == markdown_table()


# ------------------------------------------------------------------------------- experiment files

@pytest.mark.parametrize("text, message", [
    ("name: x\nscenario: [unclosed\n", "malformed YAML: while parsing a flow sequence"),
    ("name: x\nscenario: sm_to_sm\nx: !!python/object/apply:os.system ['echo hi']\n",
     "malformed YAML: could not determine a constructor for the tag 'tag:yaml.org,2002:python/object/apply"),
    ("name: x\nscenario: sm_to_sm\nnodez: {}\n", "nodez: unknown key; expected one of baseline,"),
    ("name: x\nscenario: sm_to_sm\nnodes: {target_simulator: {}}\n", "nodes.target_simulator: unknown node"),
    ("name: x\nscenario: sm_to_sm\nnodes: {target_sim: {externel: true}}\n", "nodes.target_sim.externel: unknown key"),
    ("name: x\nscenario: sm_to_sm\ntimeouts: {step: fast}\n", "timeouts.step: expected float, got str 'fast'"),
    ("name: x\nscenario: sm_to_sm\ntimeouts: {step: -1}\n", "timeouts.step: must be a positive number, got -1.0"),
    ("name: x\nscenario: sm_to_sm\nnodes: {target_sim: {workers: two}}\n",
     "nodes.target_sim.workers: expected int, got str 'two'"),
    ("name: x\nscenario: sm_to_sm\nnodes: {alignment: {workers: 2}}\n", "nodes.alignment.workers: only simulators"),
    ("name: x\nscenario: sm_to_sm\nnodes: {target_sim: {workers: 0}}\n", "nodes.target_sim.workers: must be >= 1"),
    ("name: x\nscenario: sm_to_sm\nhosts: 10.0.0.1\n", "hosts: expected a list (list[str]), got str '10.0.0.1'"),
    ("name: x\nscenario: sm_to_sm\nnodes: {target_sim: {enclave: target}}\n",
     "nodes.target_sim.enclave: expected an absolute enclave path like /maxdt/target_sim, got 'target'"),
    ("name: x\nscenario: sm_to_sm\nhosts: ['10.0.0.1;10.0.0.2']\n", "hosts: expected a list of host names"),
    ("name: x\nscenario: sm_to_sm\nseed: 1.5\n", "seed: expected int, got float 1.5"),
    ("name: x\nscenario: sm_to_sm\nrestarts: -1\n", "restarts: must be >= 0, got -1"),
    ("name: x\nscenario: sm_to_sm\ndiscovery_range: LAN\n", "discovery_range: expected LOCALHOST, SUBNET"),
    ("name: x\nscenario: no_such\n", "unknown scenario 'no_such'; known: "),
    ("name: x\nscenario: sm_to_sm\noverrides: {transfer: {k: four}}\n",
     "bad.yaml: overrides.transfer.k: expected int, got str 'four'"),
    # a value the overrides made wrong: the experiment file and the override's key, not the scenario file
    ("name: x\nscenario: sm_to_sm\noverrides: {transfer: {improve: {iterations: -3}}}\n",
     "bad.yaml: overrides.transfer.improve: iterations must be an integer >= 0, got -3 (scenario sm_to_sm)"),
    ("scenario: sm_to_sm\n", "name: required key missing"),
])
def test_graph_experiment_file_errors_name_the_key_and_the_expected_type(tmp_path, text, message):
    from maxdt_ros.ros.orchestrator import EXIT_CONFIG, run_experiment

    path = tmp_path / "bad.yaml"
    path.write_text(text)
    lines: list[str] = []
    rc, run = run_experiment(str(path), tmp_path / "runs", log=lines.append)
    assert rc == EXIT_CONFIG and run is None
    assert len(lines) == 1 and lines[0].startswith("maxdt run: error: ") and message in lines[0], lines
    assert not (tmp_path / "runs").exists()  # nothing was started or written


def test_a_non_utf8_experiment_file_and_an_out_that_cannot_be_made_are_one_line_exit_2(tmp_path):
    from maxdt_ros.ros.orchestrator import EXIT_CONFIG, run_experiment

    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: x\nscenario: sm_to_sm\n# caf\u00e9\n".encode("latin-1"))
    lines: list[str] = []
    assert run_experiment(str(path), tmp_path / "runs", log=lines.append) == (EXIT_CONFIG, None)
    assert lines == [f"maxdt run: error: {path}: not UTF-8 text (byte 0xe9 at offset 32); save it as UTF-8"]
    (tmp_path / "a_file").write_text("")
    lines.clear()
    rc, run = run_experiment("tiny", tmp_path / "a_file" / "runs", log=lines.append, prog="orchestrator")
    assert (rc, run) == (EXIT_CONFIG, None) and len(lines) == 1, lines
    assert lines[0].startswith(f"orchestrator: error: --out {tmp_path / 'a_file' / 'runs'}: cannot create the run "
                               f"folder: Not a directory"), lines


@pytest.mark.parametrize("argv, prog", [(["-m", "maxdt_ros.cli", "run"], "maxdt run"),
                                        (["-m", "maxdt_ros.ros.orchestrator"], "orchestrator")])
def test_the_orchestrators_errors_name_the_program_that_ran(tmp_path, argv, prog):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, *argv, str(tmp_path / "none.yaml")], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    assert out.stdout.strip() == f"{prog}: error: {tmp_path / 'none.yaml'}: no such graph experiment file", out


def test_resume_of_a_folder_that_is_not_a_run(tmp_path):
    from maxdt_ros.ros.orchestrator import EXIT_CONFIG, run_experiment

    lines: list[str] = []
    rc, _ = run_experiment(None, tmp_path, resume=tmp_path, log=lines.append)
    assert rc == EXIT_CONFIG and f"--resume {tmp_path}: not a run folder (no config.yaml)" in lines[0]


# ------------------------------------------------------------------------------- over topics

pytest.importorskip("rclpy", reason="rclpy (the ROS 2 wheels) is not installed")
pytest.importorskip("maxdt_interfaces", reason="the interface package (msg_defs) is not built")

from ros_util import Graph  # noqa: E402


@pytest.fixture(scope="module")
def target_learner_graph(tmp_path_factory):
    """A target simulator and a target learner (sm_to_sm, tiny budgets) waiting for χ_S, and an
    alignment node, from the orchestrator's own plan and parameter files."""
    import yaml

    from maxdt_ros.ros.orchestrator import load_graph_experiment, plan_nodes, scenario_dict, write_params_file

    tmp = tmp_path_factory.mktemp("bad_input")
    exp, sc, _ = load_graph_experiment("tiny")
    (tmp / "scenario.yaml").write_text(yaml.safe_dump(scenario_dict(sc), sort_keys=False))
    plan = {n.key: n for n in plan_nodes(exp, sc, tmp)}
    plan["target_learner"].parameters.update(progress_subscribers=0, checkpoint_file="", results_file="")
    # aligner uma: its k-NN geometry needs k+1 points (the scenario's default aligner may need fewer)
    plan["alignment"].parameters.update(n_source=1, n_target=1, source_topic="/bad/source",
                                        target_topic="/bad/target", output_topic="/bad/chi_s", aligner="uma")
    g = Graph(tmp / "logs")
    try:
        procs = {}
        for key in ("target_sim", "target_learner", "alignment"):
            f = tmp / f"{key}.yaml"
            write_params_file(f, plan[key])
            procs[key] = g.start(plan[key].executable, namespace=plan[key].namespace, params_file=f, label=key)
        yield g, procs
    finally:
        g.close()


def test_nodes_that_get_bad_input_over_a_topic_stay_up(target_learner_graph):
    from maxdt_interfaces.msg import InterStateMapping as MappingMsg, TrajectoryBatch

    from maxdt_ros.core.env import InProcessEnv
    from maxdt_ros.core.lqr import lqr_policy
    from maxdt_ros.core.systems import make_system
    from maxdt_ros.core.transfer import null_mapping, sample_traces
    from maxdt_ros.ros import qos
    from maxdt_ros.ros.convert import mapping_to_msg, trajectories_to_msg

    g, procs = target_learner_graph
    # 1. a χ_S for 3 target dims (the target has 2) on the learner's mapping topic
    pub = g.node.create_publisher(MappingMsg, "/alignment/chi_s", qos.LATCHED)
    pub.publish(mapping_to_msg(null_mapping(2, 3)))
    d = g.wait_json("/target/learner/status", lambda d: "mapping rejected" in d.get("last_error", ""), timeout=60,
                    what="the target learner to reject the 3x2 mapping")
    assert "chi_S is 3x2 (target x source dims), expected 2x2 for mass_spring_damper <- mass_spring_damper" \
        in d["last_error"]
    assert d["phase"] == "waiting_mapping"  # still waiting for a good one
    # 2. too few points for the alignment: one source and one target trace of 2 states each (k = 4)
    system = make_system("mass_spring_damper")
    src = sample_traces(InProcessEnv(system), lqr_policy(system, 1.0), 1, np.random.default_rng(0), 1)
    tpub = {s: g.node.create_publisher(TrajectoryBatch, f"/bad/{s}", qos.TRAJECTORIES) for s in ("source", "target")}
    for side in ("source", "target"):
        tpub[side].publish(trajectories_to_msg(src, domain=side, system=system.name))
    d = g.wait_json("/alignment/alignment/status", lambda d: "alignment failed" in d.get("last_error", ""), timeout=60,
                    what="the alignment node to fail on too few points")
    assert "only 2 distinct source states (for k = 4 neighbours) in the traces, needs at least 5" in d["last_error"]
    # ... and it is still up: enough points (a newer batch on each side) give a mapping
    more = sample_traces(InProcessEnv(system), lqr_policy(system, 1.0), 1, np.random.default_rng(1), 20)
    for side in ("source", "target"):
        tpub[side].publish(trajectories_to_msg(more, domain=side, system=system.name, iteration=1))
    g.wait_json("/alignment/alignment/status", lambda d: d["published"] == 1, timeout=60, what="a mapping after all")
    for key, proc in procs.items():
        assert proc.alive(), f"{key} died:\n{proc.log_text()[-2000:]}"
    log = procs["target_learner"].log_text()
    assert "ignored a mapping on /alignment/chi_s" in log and "Traceback" not in log


def test_a_checkpoint_of_another_run_is_refused(target_learner_graph, tmp_path):
    import json

    g, _ = target_learner_graph
    ck = tmp_path / "target.json"
    ck.write_text(json.dumps({"version": 1, "role": "target", "seed": 0, "scenario_digest": "x"}))
    proc = g.start("learner", namespace="/other", label="resume_other",
                   parameters={"role": "target", "scenario": "sm_to_sm", "quick": True, "seed": 1,
                               "checkpoint_file": str(ck), "resume": True})
    assert proc.proc.wait(timeout=30) == 2, proc.log_text()
    assert "the checkpoint has seed = 0, this learner 1 (another run's checkpoint?)" in proc.log_text()


if __name__ == "__main__":  # print the table of docs/bad_input.md
    sys.exit(print(markdown_table()))
