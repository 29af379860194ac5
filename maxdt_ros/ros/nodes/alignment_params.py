"""The alignment node's name, summary and parameter table (no rclpy: read by `--help`, tests and tools)."""

from __future__ import annotations

from ...core.align import DEFAULT_ALIGNER
from ..params import Param, nonnegative, one_of, positive

NODE_NAME = "alignment"
SUMMARY = ("Aggregate source and target trajectories and publish the inter-state mapping chi_S learned by the "
           "core's unsupervised manifold alignment (latched).")

PARAMETERS = [
    Param("source_topic", "/source/trajectories", "str", "TrajectoryBatch topic of the source traces"),
    Param("target_topic", "/target/trajectories", "str", "TrajectoryBatch topic of the target traces"),
    Param("output_topic", "/alignment/chi_s", "str", "InterStateMapping topic (latched)"),
    Param("n_source", 20, "int", "n_S: source traces to aggregate before aligning", lambda v: None if v >= 1
          else "must be >= 1"),
    Param("n_target", 10, "int", "n_T: target traces to aggregate before aligning", lambda v: None if v >= 1
          else "must be >= 1"),
    Param("source_bag", "", "str", "read the source traces from this bag (or run folder) instead of source_topic"),
    Param("target_bag", "", "str", "read the target traces from this bag (or run folder) instead of target_topic"),
    Param("source_bag_role", "source_optimal", "str", "role of the source traces in source_bag; empty: any"),
    Param("target_bag_role", "target_random", "str", "role of the target traces in target_bag; empty: any"),
    Param("source_bag_topic", "", "str", "TrajectoryBatch topic in source_bag; empty: every trajectory topic"),
    Param("target_bag_topic", "", "str", "TrajectoryBatch topic in target_bag; empty: every trajectory topic"),
    Param("source_system", "", "str", "source system name; empty: taken from the trajectories"),
    Param("target_system", "", "str", "target system name; empty: taken from the trajectories (with target_bag: a robot's task, a name or a task file .yaml, maxdt_ros.core.systems.task_file)"),
    Param("k", 4, "int", "neighbours of the local geometry (see core.uma.align)", lambda v: None if 1 <= v <= 8
          else "must be in [1, 8]"),
    Param("mu", 1.0, "float", "weight of the cross-domain term", positive),
    Param("d", 0, "int", "latent dimension; 0 = min(m_S, m_T)", lambda v: None if v >= 0 else "must be >= 0"),
    Param("graph", "heat", "str", "within-domain graphs", one_of("heat", "geometry")),
    Param("top_q", 0, "int", "keep the q strongest cross matches per source point; 0 = dense W",
          lambda v: None if v >= 0 else "must be >= 0"),
    Param("scale", 1.0, "float", "distance scale of W", positive),
    Param("constraint", "joint", "str", "D of Eq. 6", one_of("within", "joint")),
    Param("center", False, "bool", "centre each domain's points first (affine chi_S)"),
    Param("stride", 1, "int", "keep every stride-th state of each trace", lambda v: None if v >= 1
          else "must be >= 1"),
    Param("aligner", DEFAULT_ALIGNER, "str", "aligner of core.align (dynamics, uma: the paper's, gw, anchored); the "
          "default is the package's one default, core.align.DEFAULT_ALIGNER"),
    Param("aligner_params", "", "str", "the aligner's parameters as a JSON/YAML mapping string, e.g. -p "
          "'aligner_params:=\"{mode: feasible}\"' (the inner quotes make it a string); empty: defaults"),
    Param("mapping_file", "", "str", "publish this InterStateMapping .npz instead of aligning"),
    # a foreign robot's bag (its state and command topics) as the target side (issue 18)
    Param("target_state_topic", "", "str", "target_bag is a robot's bag: its sensor_msgs/JointState, sensor_msgs/Imu "
          "or StateBatch topic (resampled onto the target task's dt, cut into traces; maxdt_ros.bags.foreign)"),
    Param("target_command_topic", "", "str", "the robot's std_msgs/Float64MultiArray command topic in target_bag"),
    Param("joints", None, "str_list", "JointState: one joint per position coordinate of the target task, in its order"),
    Param("state_map", None, "str_list", "instead of joints: '<joint>.position' / '<joint>.velocity' per state "
          "coordinate (Imu: roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate, p, q, r)"),
    Param("effort_joints", None, "str_list", "JointState: the actions are these joints' effort (what the robot "
          "reports it applied; exact whatever the topics' timing); target_command_topic is then not needed"),
    Param("robot_start_time", 0.0, "float", "excitation segment: robot seconds from the bag's first state",
          nonnegative),
    Param("robot_end_time", 0.0, "float", "excitation segment end (0: the end of the bag)", nonnegative),
    Param("scenario", "", "str", "with a robot's bag: the scenario (name or file) whose pi*_S is the source (when "
          "source_bag is empty), whose target task is the robot's (unless target_system) and whose transfer "
          "section configures the aligner (unless aligner is given)"),
    Param("mapping_out", "", "str", "with a robot's bag: also write the mapping here (.npz)"),
    Param("policy_out", "", "str", "with a robot's bag: write the transferred policy a_T = C pi*_S(chi_S+ s_T) here "
          "(JSON, for the controller node)"),
    Param("max_wait", 0.0, "float", "seconds to wait for enough traces before failing; 0 = forever", nonnegative),
    Param("exit_after", 0, "int", "exit (code 0) after publishing this many mappings; 0 = keep running",
          lambda v: None if v >= 0 else "must be >= 0"),
]
