"""The recorder node's name, summary and parameter table (no rclpy: read by `--help`, tests and tools)."""

from __future__ import annotations

from ..params import Param, nonnegative, one_of, period_or_zero

NODE_NAME = "recorder"
SUMMARY = ("Record topics of a run into a rosbag2 bag (MCAP by default, or sqlite3) with rosbags, from the raw "
           "wire bytes; crash-safe up to the last flush.")

EXTRA_HELP = """\
flush and crash policy:
  the bag is a rosbag2 split bag: every flush (each flush_period seconds, each flush_every messages)
  closes the current storage file (<bag>_<i>.mcap / .db3) and atomically rewrites metadata.yaml. After
  SIGKILL every message up to the last flush is readable; SIGINT/SIGTERM drain, close the bag and write
  the counts per topic to <output>/recording.json.

examples:
  ros2 run maxdt_ros recorder --ros-args -p output:=runs/demo/bag
  python -m maxdt_ros.ros.nodes.recorder --ros-args -p output:=bag \\
      -p topics:="['/source/trajectories', '/target/state']" \\
      -p types:="['maxdt_interfaces/msg/TrajectoryBatch', 'maxdt_interfaces/msg/StateBatch']"
  maxdt bag info bag        (or `ros2 bag info bag` on a ROS 2 install)"""


def _type_list(v):
    from ...bags import normalize_type

    try:
        [normalize_type(t) for t in v]
    except ValueError as exc:
        return str(exc)
    return None


def _regex_list(v):
    import re

    for x in v:
        try:
            re.compile(x)
        except re.error as exc:
            return f"{x!r} is not a regular expression: {exc}"
    return None


PARAMETERS = [
    Param("topics", None, "str_list", "topics to record (relative names resolve in the node's namespace); "
          "unset or empty: every topic with a maxdt_interfaces type, as it appears"),
    Param("types", None, "str_list", "their message types, in the same order (e.g. "
          "maxdt_interfaces/msg/TrajectoryBatch); unset or empty: taken from the graph", _type_list),
    Param("output", "", "str", "bag folder to create (must not exist); empty: rosbag2_<UTC time> in the "
          "working directory"),
    Param("storage", "mcap", "str", "storage plugin: mcap or sqlite3", one_of("mcap", "sqlite3")),
    Param("flush_every", 0, "int", "flush after this many messages (0: by flush_period only)",
          lambda v: None if v >= 0 else "must be >= 0"),
    Param("flush_period", 10.0, "float", "flush every this many seconds when there are new messages (0: "
          "by flush_every only; with both 0 nothing is readable after SIGKILL until the bag is closed)",
          period_or_zero),
    Param("discovery_timeout", 10.0, "float", "seconds to wait for the publishers of topics given without "
          "types; then the recorder fails naming them (0: wait forever)", nonnegative),
    Param("qos_depth", 1000, "int", "history depth of each subscription",
          lambda v: None if v >= 1 else "must be >= 1"),
    Param("exclude", None, "str_list", "without 'topics': regular expressions (Python re, full match) of "
          "topics not to record, e.g. ['.*/state', '.*/command'] to leave out the lock-step traffic",
          _regex_list),
    Param("transient_local_topics", None, "str_list", "topics to subscribe to transient-local even before a "
          "publisher shows up (latched topics); their publishers must be transient-local"),
    Param("drain_wait_publishers", 0.0, "float", "on SIGINT/SIGTERM, first wait up to this many seconds "
          "for the publishers of the recorded topics to leave the graph, recording what they still publish "
          "while they stop (the orchestrator sets it: a killed orchestrator stops all its nodes at once)",
          nonnegative),
    Param("skip_copies", False, "bool", "do not write a TrajectoryBatch that is an exact copy of one already "
          "recorded (same topic, role, iteration and arrays: what a resumed or restarted learner publishes "
          "again); counted per topic as skipped_copies in the summary"),
    Param("previous_bags", None, "str_list", "with skip_copies: bags whose TrajectoryBatch messages count as "
          "recorded already (the earlier bags of a resumed run)"),
    Param("summary_file", "", "str", "where the counts per topic are written on exit; empty: "
          "<output>/recording.json"),
]
