"""Environment for the graph benchmarks, set on import (before rclpy loads): synchronous Fast DDS
publication and localhost discovery unless the caller chose otherwise, this venv on the ament
prefix path, and the repository importable."""

import os
import sys
from pathlib import Path

os.environ.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
if sys.prefix not in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [sys.prefix] + [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p])
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
