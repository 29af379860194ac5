"""Real-time scheduling, CPU affinity and memory locking for a node's process (no rclpy).

The practice of ros2_control's control loop (``realtime_tools``): SCHED_FIFO at a fixed priority
for the loop's threads, the process pinned to chosen cores, its pages locked, and the garbage
collector kept out of the loop. Each step says plainly when the OS refuses it (no
``CAP_SYS_NICE`` / ``rtprio`` limit, a core that is not this process's): the node runs on, under
the default scheduler, and the refusal is in its log and status.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os

#: SCHED_FIFO priorities Linux accepts (ros2_control's loop defaults to 50)
PRIORITY_RANGE = (1, 99)


def _threads() -> list[int]:
    try:
        return sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        return [0]


def set_fifo(priority: int, threads: list[int] | None = None) -> str | None:
    """SCHED_FIFO at ``priority`` for every thread of this process (the middleware's receive
    threads too: a state reaches the loop through them), reset to the default policy in any child
    it forks (``SCHED_RESET_ON_FORK``). None on success, else the OS's refusal in words."""
    lo, hi = PRIORITY_RANGE
    if not isinstance(priority, int) or isinstance(priority, bool) or not lo <= priority <= hi:
        raise ValueError(f"a SCHED_FIFO priority is an integer in {lo}-{hi}, got {priority!r}")
    if not hasattr(os, "sched_setscheduler"):
        return "this OS has no sched_setscheduler (Linux only)"
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    param = os.sched_param(priority)
    for tid in threads if threads is not None else _threads():
        try:
            os.sched_setscheduler(tid, policy, param)
        except ProcessLookupError:  # a thread that ended meanwhile
            continue
        except PermissionError:
            return (f"SCHED_FIFO priority {priority} refused by the OS (EPERM): give the process CAP_SYS_NICE "
                    f"or an rtprio limit >= {priority} (/etc/security/limits.conf, docker --cap-add SYS_NICE)")
        except OSError as exc:
            return f"SCHED_FIFO priority {priority} refused by the OS: {exc}"
    return None


def set_affinity(cpus: list[int]) -> str | None:
    """Pin this process (every thread) to ``cpus``; None on success, else why not. ValueError for
    a core this process may not use (naming the ones it may)."""
    if not hasattr(os, "sched_setaffinity"):
        return "this OS has no sched_setaffinity (Linux only)"
    allowed = os.sched_getaffinity(0)
    bad = [c for c in cpus if not isinstance(c, int) or isinstance(c, bool) or c not in allowed]
    if bad or not cpus:
        raise ValueError(f"cpu_affinity {list(cpus)!r}: this process may use cores {sorted(allowed)}")
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, set(cpus))
        except ProcessLookupError:
            continue
        except OSError as exc:
            return f"cpu_affinity {list(cpus)} refused by the OS: {exc}"
    return None


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault in the loop; None on success, else why not."""
    path = ctypes.util.find_library("c")
    if path is None:
        return "no C library to call mlockall in"
    libc = ctypes.CDLL(path, use_errno=True)
    if not hasattr(libc, "mlockall"):
        return "this C library has no mlockall"
    if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
        err = ctypes.get_errno()
        return (f"mlockall refused by the OS ({os.strerror(err)}): raise the memlock limit (ulimit -l, "
                f"/etc/security/limits.conf) or give the process CAP_IPC_LOCK")
    return None


def freeze_gc() -> None:
    """Move every object alive now out of the collector's reach (``gc.freeze``): the loop's
    collections then scan only what the loop itself allocates, so a pause is a short one."""
    gc.collect()
    gc.freeze()


def apply(priority: int = 0, cpus: list[int] | None = None, memory: bool = False) -> dict:
    """Apply what is asked (priority 0: none; cpus empty/None: none); returns
    ``{"priority": p or 0, "cpus": [...] or None, "memory_locked": bool, "refused": [reasons]}``."""
    out = {"priority": 0, "cpus": None, "memory_locked": False, "refused": []}
    if cpus:
        why = set_affinity(list(cpus))
        if why:
            out["refused"].append(why)
        else:
            out["cpus"] = sorted(cpus)
    if memory:
        why = lock_memory()
        if why:
            out["refused"].append(why)
        else:
            out["memory_locked"] = True
    if priority:
        why = set_fifo(priority)
        if why:
            out["refused"].append(why)
        else:
            out["priority"] = priority
    freeze_gc()
    return out


def current(tid: int = 0) -> tuple[str, int]:
    """(policy name, priority) of a thread (0: the calling one)."""
    pol = os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    names = {os.SCHED_OTHER: "other", os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}
    return names.get(pol, str(pol)), os.sched_getparam(tid).sched_priority
