"""``maxdt run CONFIG``: a graph experiment, nodes as processes (the orchestrator's command line,
:mod:`maxdt_ros.ros.orchestrator.command`; ``ros2 run maxdt_ros orchestrator`` is the same)."""

from __future__ import annotations


def register(sub) -> None:
    from ..ros.orchestrator.command import register_run  # imports no rclpy until a run starts

    register_run(sub)
