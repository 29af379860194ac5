"""The QoS profiles of the graph, in one place (see the table in ARCHITECTURE.md)."""

from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

__all__ = ["STATE", "COMMAND", "LATCHED", "TRAJECTORIES", "ROLLOUTS", "PROGRESS", "SENSOR", "FREERUN_COMMAND", "POLICY",
           "SERVICE", "DESCRIPTION_CLIENT"]


def _reliable(depth: int, *, latched: bool = False) -> QoSProfile:
    """Reliable, keep-last ``depth``; ``latched``: transient local (late joiners get the kept ones)."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


#: lock-step state batches (sim -> learner)
STATE = _reliable(10)
#: lock-step command batches (learner -> sim)
COMMAND = _reliable(10)
#: free-run commands (std_msgs/Float64MultiArray, the ros2_control forward-command convention)
FREERUN_COMMAND = _reliable(10)
#: latched: the last message reaches late joiners (mapping, policy, ~/status, description)
LATCHED = _reliable(1, latched=True)
#: a simulator client's description subscription: latched, 10 deep (a foreign latched message on
#: the topic must not push the simulator's own description out of a depth-1 queue)
DESCRIPTION_CLIENT = _reliable(10, latched=True)
#: trajectory batches, kept for late joiners (an alignment node or recorder that starts after the
#: learner published still gets them); receivers de-duplicate
TRAJECTORIES = _reliable(100, latched=True)
#: every iteration's rollouts (learner -> recorder, tools), the last 100 kept for late joiners;
#: published once the iteration is complete, keyed by (role, iteration): readers skip exact copies
ROLLOUTS = _reliable(100, latched=True)
#: learning progress, one message per iteration
PROGRESS = _reliable(100, latched=True)
#: a learner's policy after every update, the last 100 kept: a reader that matches late (a recorder
#: started first still matches 0.35 s or 2.3 s after the learner starts, when a source training may
#: be over) gets every one of them, not only the last; a reader that wants the current policy
#: subscribes with depth 1 (LATCHED) and gets the newest
POLICY = _reliable(100, latched=True)
#: the reset service (and a client that bursts requests): rclpy's default keeps 10 requests, so a
#: burst of 40 from one client got 14-25 answers; this one keeps 256 (a client's own response
#: queue must be as deep to take that many answers at once)
SERVICE = _reliable(256)
#: joint_states / imu for tools
SENSOR = qos_profile_sensor_data
