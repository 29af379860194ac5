"""``maxdt bag info BAG``: files, size, duration, topics and trajectory content of a rosbag2 bag."""

from __future__ import annotations

import json


def need_rosbags() -> None:
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ValueError("reading bags needs the rosbags package (pip install rosbags; `make venv` installs it)") from None


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"


def info(args) -> int:
    need_rosbags()
    from ..bags import bag_info

    info = bag_info(args.bag, trajectories=not args.no_trajectories)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    lines = [
        f"Bag:               {info['bag']}",
        f"Files:             {', '.join(info['files']) or '(none)'}",
        f"Bag size:          {_size(info['bytes'])}",
        f"Storage id:        {info['storage']} (rosbag2 metadata version {info['version']})",
        f"Duration:          {info['duration_s']:.3f} s",
        f"Messages:          {info['messages']}",
        "Topic information:",
    ]
    for t in info["topics"]:
        dur = f" | QoS: {t['durability']}" if t["durability"] else ""
        lines.append(f"  {t['topic']} | {t['type']} | Count: {t['count']}{dur}")
    for g in info.get("trajectories", []):
        its = g["iterations"]
        lines.append(f"Trajectories on {g['topic']}: system {g['system']!r} domain {g['domain']!r} role "
                     f"{g['role']!r}: {g['traces']} traces in {g['batches']} batches, H = {g['horizon']}, "
                     f"m = {g['m']}, k = {g['k']}, iterations {its[0]}-{its[1]}")
    if info.get("unlisted_files"):
        lines.append(f"Not in metadata.yaml (complete; killed during a flush): {', '.join(info['unlisted_files'])}")
    if info.get("unfinished_files"):
        lines.append(f"Unfinished (not in the bag; the recorder was killed): {', '.join(info['unfinished_files'])}")
    rec = info.get("recording")
    if isinstance(rec, dict):
        lines.append(f"Recorder:          clean exit {rec.get('clean_exit')}, {rec.get('messages')} messages, "
                     f"{rec.get('wall_time_s')} s")
    print("\n".join(lines))
    return 0


def register(sub) -> None:
    s = sub.add_parser("bag", help="inspect rosbag2 bags (recorded runs)")
    bag_sub = s.add_subparsers(dest="bag_command", required=True)
    i = bag_sub.add_parser("info", help="files, size, duration, topics and trajectory content of a bag")
    i.add_argument("bag", help="bag folder (the one with metadata.yaml)")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.add_argument("--no-trajectories", action="store_true", help="do not decode the TrajectoryBatch messages")
    i.set_defaults(func=info)
