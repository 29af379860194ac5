"""Test-session environment for ROS 2 from the pip wheels (see PLATFORM.md).

Kept minimal and fixture-free: it only makes a plain `python -m pytest` behave like `make test`.
- AMENT_PREFIX_PATH: the wheels' ament index lives under the venv root (sys.prefix); prepend it,
  keeping what is there, before anything asks the index.
- ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set (ROS_LOCALHOST_ONLY is ignored by this rcl).
- ROS_DOMAIN_ID: other processes on this machine may use domain 0; unless set, this session takes
  one from its process id (10..89). Subprocess nodes inherit it. Tests needing isolation from
  each other set their own.
- This process is a child subreaper (Linux): a node whose parent (an orchestrator) dies is
  re-parented here, so tests find their own processes by parentage (ros_util.descendants).
"""
import os
import sys

_prefix = sys.prefix
_paths = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
if _prefix not in _paths:
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join([_prefix] + _paths)
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 80))

if sys.platform == 'linux':
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
    except Exception:  # noqa: BLE001 - best effort
        pass
