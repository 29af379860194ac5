"""gymnasium simulator node: a gymnasium environment standing in for a robot on the graph.

Topics (relative names resolve in the node's namespace)::

    state_topic    sensor_msgs/JointState       out  reliable, depth 100: one message per environment
                                                     step, stamped with the environment's own clock
                                                     (from 1000 s, running before the first command too)
    command_topic  std_msgs/Float64MultiArray   in   depth 10: k values, the actions (held until the next)

The environment and its task come from 'task_file' (maxdt_ros.core.systems.task_file, its
'gym' field naming the environment; maxdt_ros.core.gym_env.GymEnv, seeded from 'seed').
Each state coordinate that has a rate partner ('x' / 'x_dot') is one joint: its position is the
coordinate, its velocity the rate; 'joints' names them (default: the position coordinates' names),
so 'maxdt align --joints' and the controller read it as they read a robot. The node steps the
environment every 'dt / realtime_factor' wall seconds (after the first command with
'wait_for_command'), the command it holds saturated to the task's limits, and starts a new episode
from the task's start distribution (the 'seed''s generator) when the state leaves the task's safe
box or after 'episode_seconds' (0: only by leaving). A command of the wrong length or with a NaN is
logged and ignored. Bad or misspelt parameters: one line naming the parameter, exit 2 (through run_node, as every node).

Parameters::

    task_file         str      a task file with a gym field (required)
    joints            str[]    JointState joint names, one per position coordinate (default: their names)
    seed              int      0: the environment copies' and the start states' seed
    realtime_factor   float    1.0: environment seconds per wall second
    episode_seconds   float    0: a new episode after this long (0: only when the state leaves the safe box)
    wait_for_command  bool     true: hold the start state until the first command
    state_topic       str      joint_states
    command_topic     str      command

Example (the robot of 'docs/tasks.md''s commands)::

    python -m maxdt_ros.ros.nodes.gym_simulator --ros-args -r __ns:=/robot -p task_file:=my_env.yaml
"""

from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from . import run_node
from ..params import ParameterError, check_parameters

NODE_NAME = "gym_simulator"


def joint_layout(state_names) -> list[tuple[int, int | None]]:
    """(position index, rate index or None) per joint: ``x`` with ``x_dot`` / ``x_rate`` is one joint."""
    names = list(state_names)
    rates = {}
    for i, n in enumerate(names):
        for suffix in ("_dot", "_rate"):
            if n + suffix in names:
                rates[i] = names.index(n + suffix)
    taken = set(rates.values())
    return [(i, rates.get(i)) for i in range(len(names)) if i not in taken]


class GymSimulator(Node):
    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        d = self.declare_parameter
        task_file = str(d("task_file", "").value)
        joints = list(d("joints", [""]).value)
        self.seed = int(d("seed", 0).value)
        rtf = float(d("realtime_factor", 1.0).value)
        self.episode_seconds = float(d("episode_seconds", 0.0).value)
        self.wait_for_command = bool(d("wait_for_command", True).value)
        state_topic = str(d("state_topic", "joint_states").value)
        command_topic = str(d("command_topic", "command").value)
        check_parameters(self)
        self.env = None
        if not task_file:
            raise ParameterError("parameter 'task_file': required (a task file whose gym field names the environment)")
        if not (rtf > 0 and np.isfinite(rtf)):
            raise ParameterError(f"parameter 'realtime_factor' = {rtf!r}: must be > 0")
        from ...core.gym_env import gym_env

        try:
            self.env = gym_env(task_file, seed=self.seed)
        except (ValueError, ImportError, OSError) as exc:
            raise ParameterError(f"parameter 'task_file' = {task_file!r}: {exc}") from None
        self.system = self.env.system
        self.layout = joint_layout(self.system.state_names)
        joints = [j for j in joints if j] or [self.system.state_names[i] for i, _ in self.layout]
        if len(joints) != len(self.layout):
            raise ParameterError(f"parameter 'joints' = {joints!r}: the task has {len(self.layout)} joints "
                                 f"({', '.join(self.system.state_names[i] for i, _ in self.layout)})")
        self.joints = joints
        from ...core.pg import safe_box

        self.box = safe_box(self.system)
        self.rng = np.random.default_rng(self.seed)
        self.a = np.zeros(self.system.action_dim)
        self.started = not self.wait_for_command
        self.clock, self.steps, self.episode = 1000.0, 0, 0  # s, the environment's own clock
        self._new_episode()
        self.pub = self.create_publisher(JointState, state_topic,
                                         QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(Float64MultiArray, command_topic, self._on_command, 10)
        self.create_timer(self.system.dt / rtf, self._tick)

    def _new_episode(self) -> None:
        self.s = self.env.reset(self.system.sample_start(self.rng, 1))[0]
        self.steps = 0

    def _on_command(self, msg) -> None:
        data = np.asarray(msg.data, dtype=np.float64)
        if data.shape != (self.system.action_dim,) or not np.all(np.isfinite(data)):
            self.get_logger().error(f"command ignored: {data.tolist()} (expected {self.system.action_dim} finite "
                                    f"values: {', '.join(self.system.action_names)})", throttle_duration_sec=1.0)
            return
        self.a = data
        self.started = True

    def _tick(self) -> None:
        self.clock += self.system.dt  # the environment's clock runs (a zero stamp would read as none)
        if self.started:
            self.s = self.env.step(self.a[None, :])[0]
            self.steps += 1
            if np.any(np.abs(self.s - self.system.goal) > self.box) or (
                    self.episode_seconds > 0 and self.steps * self.system.dt >= self.episode_seconds - 1e-9):
                self.episode += 1
                self._new_episode()
        self._publish()

    def _publish(self) -> None:
        msg = JointState()
        sec = int(self.clock)
        msg.header.stamp.sec = sec
        msg.header.stamp.nanosec = min(int(round((self.clock - sec) * 1e9)), 999_999_999)
        msg.name = list(self.joints)
        msg.position = [float(self.s[i]) for i, _ in self.layout]
        msg.velocity = [float(self.s[r]) if r is not None else 0.0 for _, r in self.layout]
        self.pub.publish(msg)


    def run(self) -> int:
        """Step the environment on the timer until ROS shuts down (SIGINT/SIGTERM: run_node)."""
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        try:
            while self.context.ok():
                executor.spin_once(timeout_sec=0.25)
        finally:
            executor.shutdown(timeout_sec=1.0)
        return 0

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


def main(args=None) -> int:
    return run_node(GymSimulator, args, prog=NODE_NAME, help_text=lambda: __doc__)


if __name__ == "__main__":
    sys.exit(main())
