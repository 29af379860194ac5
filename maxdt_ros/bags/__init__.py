"""rosbag2 bags of maxdt runs, with `rosbags` (pure Python; no rclpy, no ROS install needed).

Three things live here:

* :func:`make_typestore`: a rosbags typestore that knows the ``maxdt_interfaces`` messages, built
  from their ``.msg`` text: the installed ``share/maxdt_interfaces/msg/*.msg`` (every prefix on
  ``AMENT_PREFIX_PATH``, then this Python's prefix), falling back to the repository's
  ``msg_defs/msg``. Standard types come from rosbags' store of the ROS 2 distro
  (``ROS_DISTRO``; Kilted by default) or, failing that, from an installed ``.msg`` file.
* :class:`BagWriter`: writes a real rosbag2 bag (metadata version 9, MCAP or sqlite3) from wire
  bytes, with the message definitions stored in the bag, **crash-safe up to the last flush**:
  the bag is written as a rosbag2 *split* bag, one storage file per flush. Each ``flush()``
  closes the current file (a complete MCAP file with its summary and footer, or a committed
  sqlite3 database), moves it into the bag folder and atomically replaces ``metadata.yaml``
  (write a temporary file, then rename) so that it lists exactly the closed files. A process
  killed at any moment leaves a bag that every rosbag2 reader opens, holding every message up
  to the last flush; the unflushed file is left in its own sub-folder ``<bag>_<i>/`` (not listed
  in the metadata; ``mcap recover`` may salvage it). rosbags' own writer keeps each MCAP chunk
  (up to 1 MiB) in memory and writes the summary and footer only on close, so a single
  rosbags MCAP file killed mid-run has no footer and rosbags cannot open it: hence the split.
* Reading: :func:`bag_info`, :func:`iter_messages`, :func:`read_traces` (TrajectoryBatch
  messages into ``(n, H+1, m)`` trace arrays, from one bag or a run folder's ``bag`` and
  ``bag.resume<N>`` bags as one, exact copies of a batch read once), each failing with a :class:`BagError` that names
  the file and the problem (missing, not a bag, corrupt, no trajectories, inconsistent content).

The package: :mod:`.typestore` (message definitions), :mod:`.writer` (BagWriter, QoS entries,
trajectory batches), :mod:`.reader` (opening bags and run folders, iterating messages),
:mod:`.digests` (exact copies of a batch), :mod:`.traces` (read_traces, read_policy), :mod:`.info`
(bag_info), :mod:`.align` (align_from_bags: offline Phase I) and :mod:`.foreign` (robot_traces: a
foreign robot's state and command topics as traces on the task's step). Every public name is importable
from ``maxdt_ros.bags``.
"""

from .align import align_from_bags
from .digests import batch_digest, trajectory_digests
from .errors import BagError
from .foreign import RobotTraces, StateMap, StateMapError, robot_traces, transfer_from_robot
from .info import bag_info
from .reader import bag_paths, iter_messages, run_bags, trajectory_topics
from .traces import POLICY_TYPE, Traces, check_readable, read_policy, read_traces
from .typestore import INTERFACE_PACKAGE, TRAJECTORY_TYPE, interface_msg_dirs, make_typestore, normalize_type
from .writer import STORAGES, BagWriter, make_qos, serialize_trajectories, write_traces

__all__ = [
    "BagError",
    "BagWriter",
    "Traces",
    "INTERFACE_PACKAGE",
    "TRAJECTORY_TYPE",
    "POLICY_TYPE",
    "STORAGES",
    "normalize_type",
    "interface_msg_dirs",
    "make_typestore",
    "bag_info",
    "iter_messages",
    "read_traces",
    "bag_paths",
    "run_bags",
    "batch_digest",
    "trajectory_digests",
    "trajectory_topics",
    "serialize_trajectories",
    "write_traces",
    "read_policy",
    "check_readable",
    "make_qos",
    "align_from_bags",
    "RobotTraces",
    "StateMap",
    "StateMapError",
    "robot_traces",
    "transfer_from_robot",
]
