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
          "task's order (cart-pole: ['cart', 'pole'] for x, theta; the rates come from the same joints' velocity); "
          "a joint of another zero, sign or unit as 'name:coordinate:offset=pi:sign=-1:scale=...', as maxdt align's "
          "--joints"),
    Param("state_map", None, "str_list", "instead of joints: one '<joint>.position' / '<joint>.velocity' per state "
          "coordinate (Imu: roll, pitch, yaw, roll_rate, pitch_rate, yaw_rate, p, q, r)"),
    Param("command_topic", "command", "str", "the robot's std_msgs/Float64MultiArray command topic"),
    Param("rate", 0.0, "float", "commands per second (wall clock) from the latest state; 0: one command on each "
          "state message", lambda v: None if math.isfinite(v) and 0 <= v <= 1e4 else "must be a number in [0, 10000]"),
    Param("action_limit", None, "float_list", "per-action saturation (one value > 0, or one per action); unset: "
          "the policy file's, else the task's"),
    Param("command_size", 0, "int", "values in each command (a robot that expects more values than the task's "
          "actions); 0: the task's action count", lambda v: None if v >= 0 else "must be >= 0"),
    Param("command_indices", None, "float_list", "the command index (an integer, from 0) of each of the task's "
          "actions, in the task's order; unset: 0, 1, ... (the other values of a longer command are "
          "safe_command's)"),
    Param("safe_command", None, "float_list", "the command_size values sent on pause, stop, stale states and "
          "before any exit (SIGINT, SIGTERM, an error), and in the command values no action fills; each "
          "action's value within its limit; unset: zeros"),
    Param("watchdog_timeout", 0.0, "float", "seconds without a valid state after which the controller stops "
          "commanding (stale_action); 0: automatic, from the measured state periods (publication to publication, "
          "the last 3000): the largest of 0.2 s, 5 times their median and 3 times their 99.9th percentile, "
          "at most 1 s (0.5 s until 20 periods are measured): no alarm in 5 minutes of a 100 Hz robot and of "
          "a 50 Hz one with 4 busy loops beside them on 2 cores (load 8-25; docs/robot.md); a steady robot that "
          "stops is stale after 0.2 s", nonnegative),
    Param("stale_action", "zero", "str", "when states go stale: zero (publish one safe_command, zeros unless set, "
          "then none) or "
          "hold (publish nothing: the robot holds the last command)", one_of("zero", "hold")),
    Param("state_timeout", 10.0, "float", "exit with an error naming state_topic if no state arrives within this "
          "many seconds of start-up (0: wait forever)", nonnegative),
    Param("control", "run", "str", "run, pause (no commands; one safe command on pausing) or stop (one safe "
          "command, then exit 0); changeable at run time: ros2 param set /controller control pause",
          one_of(*CONTROL_VALUES)),
    Param("realtime_priority", 0, "int", "SCHED_FIFO priority (1-99) for every thread of the node (its middleware's "
          "receive threads too), as ros2_control's loop runs; 0: the default scheduler. Where the OS refuses "
          "(no CAP_SYS_NICE or rtprio limit) the node says so once and runs on", lambda v: None if 0 <= v <= 99
          else "must be 0 (off) or a SCHED_FIFO priority in 1-99"),
    Param("cpu_affinity", None, "float_list", "the cores (integers) to pin the node to, e.g. [1] beside a robot "
          "driver on [0]; unset: any", lambda v: None if v and all(float(c).is_integer() and c >= 0 for c in v)
          else "must be a non-empty list of core numbers (integers >= 0)"),
    Param("lock_memory", False, "bool", "mlockall the node's memory (no page faults in the loop; needs a "
          "memlock limit or CAP_IPC_LOCK, else said once and the node runs on)"),
    Param("diagnostics_rate", 1.0, "float", "~/status (JSON) and /diagnostics (DiagnosticArray) are published "
          "this often, and at once on a change (stale, resumed, paused, refused)",
          lambda v: None if math.isfinite(v) and 1e-3 <= v <= 1e3 else "must be a number in [0.001, 1000]"),
]

EXTRA_HELP = """\
refusals (counted in ~/status, never commanded, the node stays up): a state with a NaN or inf, a JointState
without a mapped joint or with fewer positions/velocities than names, an Imu without orientation
(orientation_covariance[0] = -1 or a zero quaternion), a state whose command would not be finite (an
overflowing policy); policies on policy_topic of another system, of the wrong shape, with a non-finite
theta or a negative sigma, or older than the running one (a lower iteration of the same role). No valid
state within state_timeout of start-up: exit (2 if every state lacked a mapped joint, else 1).
Before any exit (stop, SIGINT, SIGTERM, an error) one safe command (zeros unless safe_command is set).

examples:
  ros2 run maxdt_ros controller --ros-args -p policy_file:=policy.json -p state_topic:=/robot/joint_states \\
      -p joints:="['cart', 'pole']" -p command_topic:=/robot/command
  a robot that takes 2 values, the task's force second:  -p command_size:=2 -p command_indices:="[1]"
  ros2 param set /controller control pause      (run | pause | stop)
  ros2 topic echo /controller/status            (JSON: state, counters, latency)"""
