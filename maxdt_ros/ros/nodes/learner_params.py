"""The learner node's name, summary and parameter table (no rclpy: read by `--help`, tests and tools)."""

from __future__ import annotations

import math

from ..params import Param, nonnegative, one_of

NODE_NAME = "learner"
SUMMARY = ("Run policy gradient and MAXDT-PG (Algorithm 1) over simulator nodes: role source, target or "
           "baseline.")

DEFAULT_SIMULATOR = {"source": "/source_sim", "target": "/target_sim", "baseline": "/baseline_sim"}

PARAMETERS = [
    Param("role", "target", "str", "source | target | baseline", one_of("source", "target", "baseline")),
    Param("scenario", "", "str", "scenario name (config/experiments/<name>.yaml) or path to a scenario YAML",
          lambda v: None if v else "must name a scenario (e.g. sm_to_sm) or a YAML file"),
    Param("quick", False, "bool", "apply the scenario's quick: overrides"),
    Param("overrides", "", "str", "YAML mapping deep-merged into the scenario, as a string: -p "
          "'overrides:=\"{transfer: {m: 5}}\"' (-p reads its value as YAML: the inner quotes make it a string); "
          "in a params file a mapping works too: overrides: {transfer: {m: 5}}"),
    Param("seed", 0, "int", "the run's seed (rng_streams(seed))", lambda v: None if v >= 0 else "must be >= 0"),
    Param("simulator", "", "str", "namespace of the simulator this learner drives; empty: /source_sim, "
          "/target_sim or /baseline_sim by role"),
    Param("source_simulator", "/source_sim", "str", "target role: namespace of the source simulator (lines 4-6)"),
    Param("mapping_topic", "/alignment/chi_s", "str", "target role: InterStateMapping topic (latched)"),
    Param("source_policy_topic", "/source/policy", "str", "target role: PolicyParameters topic of pi*_S"),
    Param("source_policy_cache", False, "bool", "source role: take pi*_S from the in-process suite's cache "
          "(experiments.suite.source_policy: $MAXDT_CACHE or ~/.cache/maxdt_ros/source_policies, the same key) "
          "when it is there, without training; when not, train through the simulator and write it there"),
    Param("baseline_init", "random", "str", "baseline role: initial policy", one_of("random", "zero")),
    Param("row", "", "str", "target role: the row of the suite's table to run (maxdt_ros/ros/rows.py: transfer, "
          "source_as_is, control, oracle, paper, mapped_<aligner|oracle>, <aligner>); empty: the scenario's "
          "transfer block as written. Its line 8 is experiments.suite.row_config's"),
    Param("mapping_file", "", "str", "target role: a given chi_S (InterStateMapping .npz) instead of waiting on "
          "mapping_topic (the graph's control learner)"),
    Param("alignment_traces", True, "bool", "target role: sample and publish the n_T random alignment traces "
          "(line 1); false where chi_S is given (no target episodes are spent on them)"),
    Param("evaluate", True, "bool", "evaluate the deterministic policy on the scenario's evaluation starts "
          "before every update and after the last (the learning curve)"),
    Param("results_file", "", "str", "write the history as JSON here at the end (empty: do not); {role}, "
          "{time}, {pid} and {node} are replaced, so one params file gives each run its own file; an existing file "
          "is refused unless resume is true"),
    Param("step_timeout", 10.0, "float", "seconds to wait for a simulator's answer",
          lambda v: None if math.isfinite(v) and v > 0 else "must be > 0"),
    Param("connect_timeout", 60.0, "float", "seconds to wait for a simulator to appear in the graph",
          lambda v: None if math.isfinite(v) and v > 0 else "must be > 0"),
    Param("mapping_timeout", 0.0, "float", "target role: seconds to wait for chi_S and pi*_S; 0 = forever",
          nonnegative),
    Param("progress_subscribers", 0, "int", "before starting, wait (up to connect_timeout) until this many "
          "subscribers follow `progress` (the orchestrator sets 1, so it sees every iteration)",
          lambda v: None if v >= 0 else "must be >= 0"),
    Param("linger", False, "bool", "keep running after the work is done (latched topics stay available) until "
          "interrupted"),
    Param("simulators", None, "str_list", "K simulator namespaces (parallel workers) this learner drives; "
          "unset or empty: just `simulator`"),
    Param("source_simulators", None, "str_list", "target role: K source simulator namespaces; unset or empty: "
          "just `source_simulator`"),
    Param("max_retries", 3, "int", "rollouts in a row a lost simulator may cost before the learner fails",
          lambda v: None if v >= 0 else "must be >= 0"),
    Param("checkpoint_file", "", "str", "write a checkpoint here after every iteration (empty: do not); an "
          "existing file is refused unless resume is true (it holds another run)"),
    Param("resume", False, "bool", "continue from checkpoint_file (if it exists)"),
    Param("publish_rollouts", True, "bool", "publish every iteration's rollouts on `rollouts`"),
    Param("rollouts_subscribers", 0, "int", "before starting, wait (up to connect_timeout) until this many "
          "subscribers follow `rollouts` (the orchestrator sets 1 when it records, for the recorder)",
          lambda v: None if v >= 0 else "must be >= 0"),
]
