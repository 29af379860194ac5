"""The controller node's name, summary and parameter table (no rclpy: read by `--help`, tests and tools)."""

from __future__ import annotations

import math

from ..params import Param, nonnegative, one_of

NODE_NAME = "controller"
SUMMARY = ("Run a linear policy (a policy file, or a learner's latched policy topic) on a free-running robot: "
           "JointState / Imu / StateBatch in, std_msgs/Float64MultiArray commands out, with action limits, a "
           "stale-state watchdog and start / pause / stop.")

#: values of the run-time parameter ``control``
CONTROL_VALUES = ("run", "pause", "stop")

PARAMETERS = [
    Param("policy_file", "", "str", "policy file to run (JSON, `maxdt align --policy-out`, the alignment node's "
          "policy_out); empty: take the policy from policy_topic"),
    Param("policy_topic", "", "str", "maxdt_interfaces/PolicyParameters topic (latched, e.g. /target/policy): "
          "each new policy of the right shape replaces the one running; empty: none"),
    Param("system", "", "str", "the task (registered system name: state and action names, action limits); "
          "empty: the policy file's"),
    Param("state_topic", "joint_states", "str", "the robot's state topic"),
    Param("state_type", "joint_state", "str", "its message type: joint_state (sensor_msgs/JointState), imu "
          "(sensor_msgs/Imu) or state_batch (maxdt_interfaces/StateBatch, env 0)",
          one_of("joint_state", "imu", "state_batch")),
    Param("joints", None, "str_list", "JointState: one joint name per position coordinate of the task, in the "
          "task's order (cart-pole: ['cart', 'pole'] for x, theta; the rates come from the same joints' velocity)"),
    Param("state_map", None, "str_list", "instead of joints: one '<joint>.position' / '<joint>.velocity' per state "
          "coordinate (Imu: roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate, p, q, r)"),
    Param("command_topic", "command", "str", "the robot's std_msgs/Float64MultiArray command topic"),
    Param("rate", 0.0, "float", "commands per second (wall clock) from the latest state; 0: one command on each "
          "state message", nonnegative),
    Param("action_limit", None, "float_list", "per-action saturation; unset: the policy file's, else the task's"),
    Param("watchdog_timeout", 0.0, "float", "seconds without a valid state after which the controller stops "
          "commanding (stale_action); 0: 1.5 times the measured median state period, at least 1.2 times the 99th "
          "percentile of the last 200 periods (no false alarms from a robot whose states arrive irregularly)",
          nonnegative),
    Param("stale_action", "zero", "str", "when states go stale: zero (publish one zero command, then none) or "
          "hold (publish nothing: the robot holds the last command)", one_of("zero", "hold")),
    Param("state_timeout", 10.0, "float", "exit with an error naming state_topic if no state arrives within this "
          "many seconds of start-up (0: wait forever)", nonnegative),
    Param("control", "run", "str", "run, pause (no commands; one zero command on pausing) or stop (one zero "
          "command, then exit 0); changeable at run time: ros2 param set /controller control pause",
          one_of(*CONTROL_VALUES)),
    Param("diagnostics_rate", 1.0, "float", "~/status (JSON) and /diagnostics (DiagnosticArray) are published "
          "this often, and at once on a change (stale, resumed, paused, refused)",
          lambda v: None if math.isfinite(v) and v > 0 else "must be > 0"),
]

EXTRA_HELP = """\
examples:
  ros2 run maxdt_ros controller --ros-args -p policy_file:=policy.json -p state_topic:=/robot/joint_states \\
      -p joints:="['cart', 'pole']" -p command_topic:=/robot/command
  ros2 param set /controller control pause      (run | pause | stop)
  ros2 topic echo /controller/status            (JSON: state, counters, latency)"""
