"""Robots this package did not write: a cart-pole and an attitude platform, as ROS 2 nodes.

Written with rclpy, sensor_msgs, std_msgs and the standard library only; this file must not
import maxdt_ros (a test checks it). Each robot integrates its own few lines of physics at its own
rate on its own clock (``header.stamp`` is robot time, which runs ``realtime_factor`` times faster
than the wall), holds the last ``std_msgs/Float64MultiArray`` command it got (the ros2_control
forward-command convention), resets itself when it falls or at the end of an episode (nobody can reset it by a
service), and reports each episode's cost on ``episodes`` (std_msgs/String, JSON) with its own
quadratic cost, so a test can compare any controller with the robot's own LQR (and ``late``: the
steps taken without a new command since the previous one).

    python test/foreign_robots.py cart_pole --ros-args -r __ns:=/robot -p realtime_factor:=4.0
    python test/foreign_robots.py attitude --ros-args -r __ns:=/drone
    python test/foreign_robots.py exciter --ros-args -p topic:=/robot/command -p sigma:=3.0

Cart-pole: joints ``cart`` (prismatic, m) and ``pole`` (revolute, rad, 0 upright), published in the
order ``pole, cart`` (a JointState consumer must look joints up by name), 100 Hz by default.
``hinge_zero`` / ``hinge_sign`` (default 0, 1): the hinge reports ``hinge_sign × θ + hinge_zero``
wrapped to [-π, π) (``hinge_zero:=3.141592653589793 hinge_sign:=-1.0``: zero hanging, counted the
other way, so upright reads ±π) and ``hinge_sign × θ_dot``.
Attitude platform: sensor_msgs/Imu (orientation quaternion, body rates), four rotor-force
deviations as the command, 50 Hz by default.
"""

from __future__ import annotations

import faulthandler
import json
import math
import random
import signal
import sys

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray, String

# ------------------------------------------------------------------------------------- physics


class CartPolePhysics:
    """Cart of mass M on a rail, uniform pole of mass m and half-length l; force u on the cart."""

    names = ("x", "x_dot", "theta", "theta_dot")
    Q = (1.0, 0.1, 10.0, 0.1)
    R = (0.01,)
    k = 1

    def __init__(self, cart_mass=1.3, pole_mass=0.25, half_length=0.6, gravity=9.81, limit=30.0):
        self.M, self.m, self.l, self.g, self.limit = cart_mass, pole_mass, half_length, gravity, (limit,)
        self.spread = (0.2, 0.1, 0.1, 0.1)

    def f(self, s, a):
        x, xd, th, thd = s
        u = a[0]
        M, m, l, g = self.M, self.m, self.l, self.g
        c, sn = math.cos(th), math.sin(th)
        a11, a12, a22 = M + m, m * l * c, 4.0 / 3.0 * m * l * l
        b1 = u + m * l * sn * thd * thd
        b2 = m * g * l * sn
        det = a11 * a22 - a12 * a12
        return (xd, (a22 * b1 - a12 * b2) / det, thd, (a11 * b2 - a12 * b1) / det)

    def fallen(self, s) -> bool:
        return abs(s[2]) > 0.6 or abs(s[0]) > 3.0


class AttitudePhysics:
    """A rigid body with four rotors. Internal state: roll, pitch, yaw (ZYX) and the body rates p, q, r;
    forces are deviations from hover (N): rotor 4 minus rotor 2 rolls, 3 minus 1 pitches,
    (2 + 4) - (1 + 3) yaws. The cost is on the angles and their (Euler) rates."""

    names = ("roll", "pitch", "yaw", "p", "q", "r")
    Q = (10.0, 10.0, 10.0, 0.1, 0.1, 0.1)
    R = (1.0, 1.0, 1.0, 1.0)
    k = 4

    def __init__(self, arm=0.27, inertia=(0.0075, 0.0081, 0.0140), yaw_coefficient=0.024, limit=0.5):
        self.arm, self.I, self.c, self.limit = arm, inertia, yaw_coefficient, (limit,) * 4
        self.spread = (0.1,) * 6

    def f(self, s, a):
        roll, pitch, _, p, q, r = s
        sr, cr, cp = math.sin(roll), math.cos(roll), math.cos(pitch)
        tp = math.tan(pitch)
        ix, iy, iz = self.I
        tx, ty = self.arm * (a[3] - a[1]), self.arm * (a[2] - a[0])
        tz = self.c * ((a[1] + a[3]) - (a[0] + a[2]))
        return (p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp,
                (tx - (iz - iy) * q * r) / ix, (ty - (ix - iz) * p * r) / iy, (tz - (iy - ix) * p * q) / iz)

    def task_state(self, s):
        """roll, pitch, yaw and their rates (what the cost weighs)."""
        d = self.f(s, (0.0,) * 4)
        return [s[0], s[1], s[2], d[0], d[1], d[2]]

    def fallen(self, s) -> bool:
        return abs(s[0]) > 1.0 or abs(s[1]) > 1.0


def rk4(f, s, a, dt):
    k1 = f(s, a)
    k2 = f([x + 0.5 * dt * d for x, d in zip(s, k1)], a)
    k3 = f([x + 0.5 * dt * d for x, d in zip(s, k2)], a)
    k4 = f([x + dt * d for x, d in zip(s, k3)], a)
    return [x + dt / 6.0 * (d1 + 2 * d2 + 2 * d3 + d4) for x, d1, d2, d3, d4 in zip(s, k1, k2, k3, k4)]


PHYSICS = {"cart_pole": CartPolePhysics, "attitude": AttitudePhysics}


# ------------------------------------------------------------------------------------- robot node

EPISODES_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Robot(Node):
    def __init__(self, kind: str) -> None:
        super().__init__(f"{kind}_robot")
        self.kind = kind
        self.phys = PHYSICS[kind]()
        d = self.declare_parameter
        default_rate = 100.0 if kind == "cart_pole" else 50.0
        self.rate = float(d("rate", default_rate).value)  # robot steps per robot second
        self.rtf = float(d("realtime_factor", 1.0).value)
        self.seed = int(d("seed", 0).value)
        self.episode_seconds = float(d("episode_seconds", 0.0).value)  # 0: episodes end only by a fall
        self.wait_for_command = bool(d("wait_for_command", True).value)
        self.hinge_zero = float(d("hinge_zero", 0.0).value)  # the hinge's reading with the pole upright
        self.hinge_sign = float(d("hinge_sign", 1.0).value)
        self.dt = 1.0 / self.rate
        self.clock = 1000.0  # robot time, s (its own clock)
        self.episode = 0
        self.a = [0.0] * self.phys.k
        self.fresh = False  # a command came since the last step
        self.started = not self.wait_for_command
        self._new_episode()
        if kind == "cart_pole":
            self.pub = self.create_publisher(JointState, "joint_states", 100)
        else:
            self.pub = self.create_publisher(Imu, "imu", 100)
        # the last 100 episodes reach a late subscriber too (transient local)
        self.ep_pub = self.create_publisher(String, "episodes", EPISODES_QOS)
        self.create_subscription(Float64MultiArray, "command", self._on_command, 10)
        self.create_timer(self.dt / self.rtf, self._tick)

    def _new_episode(self) -> None:
        rng = random.Random(self.seed * 100003 + self.episode)
        self.s = [rng.uniform(-w, w) for w in self.phys.spread]
        self.start = list(self.s)
        self.cost, self.steps, self.late = 0.0, 0, 0

    def _on_command(self, msg) -> None:
        data = list(msg.data)
        if len(data) != self.phys.k or not all(math.isfinite(v) for v in data):
            self.get_logger().error(f"command ignored: {data} (expected {self.phys.k} finite values)",
                                    throttle_duration_sec=1.0)
            return
        self.a = [max(-lim, min(lim, v)) for v, lim in zip(data, self.phys.limit)]
        self.started = self.fresh = True

    def _end_episode(self, fell: bool) -> None:
        self.ep_pub.publish(String(data=json.dumps({
            "episode": self.episode, "cost": self.cost / max(self.steps, 1), "steps": self.steps, "fell": fell,
            "late": self.late, "start": self.start, "time": self.clock})))
        self.episode += 1
        self._new_episode()

    def _tick(self) -> None:
        self.clock += self.dt
        if self.started:
            # a step without a new command since the last one: the controller was late (a controller
            # commanding on each state answers before the next step unless the machine stalls it)
            self.late += not self.fresh
            self.fresh = False
            s, a = self.s, self.a
            e = self.phys.task_state(s) if self.kind == "attitude" else s
            self.cost += sum(q * x * x for q, x in zip(self.phys.Q, e)) + sum(r * u * u for r, u in zip(self.phys.R, a))
            self.s = rk4(self.phys.f, s, a, self.dt)
            self.steps += 1
            if self.phys.fallen(self.s):
                self._end_episode(True)
            elif self.episode_seconds > 0 and self.steps * self.dt >= self.episode_seconds - 1e-9:
                self._end_episode(False)
        self._publish()

    def _publish(self) -> None:
        sec = int(self.clock)
        stamp_ns = int(round((self.clock - sec) * 1e9))
        s = self.s
        if self.kind == "cart_pole":
            msg = JointState()
            msg.name = ["pole", "cart"]
            hinge = self.hinge_sign * s[2]
            if self.hinge_zero or self.hinge_sign != 1.0:
                hinge = (hinge + self.hinge_zero + math.pi) % (2 * math.pi) - math.pi
            msg.position = [hinge, s[0]]
            msg.velocity = [self.hinge_sign * s[3], s[1]]
            msg.effort = [0.0, self.a[0]]
        else:
            msg = Imu()
            roll, pitch, yaw = s[0], s[1], s[2]
            cr, sr = math.cos(roll / 2), math.sin(roll / 2)
            cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
            cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
            msg.orientation.x = sr * cp * cy - cr * sp * sy
            msg.orientation.y = cr * sp * cy + sr * cp * sy
            msg.orientation.z = cr * cp * sy - sr * sp * cy
            msg.orientation.w = cr * cp * cy + sr * sp * sy
            p, q, r = s[3], s[4], s[5]
            msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = p, q, r
            msg.linear_acceleration_covariance[0] = -1.0
        msg.header.stamp.sec = sec
        msg.header.stamp.nanosec = min(stamp_ns, 999_999_999)
        msg.header.frame_id = "base_link"
        self.pub.publish(msg)


class Exciter(Node):
    """Random commands N(0, sigma) per action: a new one every ``hold_steps`` messages of the
    robot's ``state_topic`` (``state_type`` joint_state or imu), sent right after the state (so it
    acts on the robot's next step, whatever the load), or, without a state topic, every ``hold``
    wall seconds."""

    def __init__(self) -> None:
        super().__init__("exciter")
        d = self.declare_parameter
        self.k = int(d("k", 1).value)
        self.sigma = float(d("sigma", 1.0).value)
        self.rng = random.Random(int(d("seed", 0).value))
        self.pub = self.create_publisher(Float64MultiArray, str(d("topic", "command").value), 100)
        state_topic = str(d("state_topic", "").value)
        self.hold_steps = int(d("hold_steps", 5).value)
        kind = str(d("state_type", "joint_state").value)
        self.count = 0
        if state_topic:
            self.create_subscription(JointState if kind == "joint_state" else Imu, state_topic, self._on_state, 10)
        else:
            self.create_timer(float(d("hold", 0.05).value), self._tick)

    def _on_state(self, msg) -> None:
        if self.count % self.hold_steps == 0:
            self._tick()
        self.count += 1

    def _tick(self) -> None:
        self.pub.publish(Float64MultiArray(data=[self.rng.gauss(0.0, self.sigma) for _ in range(self.k)]))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    kind = argv[0] if argv and not argv[0].startswith("-") else "cart_pole"
    faulthandler.register(signal.SIGUSR1)  # a test that finds this robot stuck asks where it is
    rclpy.init(args=argv)
    node = Exciter() if kind == "exciter" else Robot(kind)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
