"""The scheduling priority of a control loop's process.

A paced loop on a shared host is late when the scheduler gives its core to another
process for a whole period. Linux's fair scheduler shares a core by weight, and a
niceness of −10 weighs about nine times the default: the loop's wake-ups then preempt a
busy neighbour. (Real-time classes such as SCHED_FIFO would do more, but a busy-waiting
thread at such a priority can starve the process's own receive and heartbeat threads.)
"""

from __future__ import annotations

import os

__all__ = ["raise_priority"]


def _threads() -> list[int]:
    # on Linux a niceness belongs to each thread (task) of a process, and a new thread
    # takes its creator's: every thread that exists now, and so all it starts later
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]                      # elsewhere: the process as a whole


def raise_priority(niceness: int) -> tuple[int, str]:
    """Set this process's niceness (every thread's; threads started later inherit it).

    Parameters
    ----------
    niceness : the niceness wanted, −20 (highest priority) … 19; below the current one
        needs the right to (root, CAP_SYS_NICE, or an ``RLIMIT_NICE`` that allows it).

    Returns
    -------
    (niceness, note) : the niceness the process has now, and an empty note, or one line
        saying why it is not the one asked for (what to do about it).
    """
    if not -20 <= niceness <= 19:
        raise ValueError(f"a niceness is between -20 and 19 (got {niceness})")
    if not hasattr(os, "setpriority"):
        return 0, "this platform has no process niceness; the loop runs at its default"
    before = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        for tid in _threads():
            try:
                os.setpriority(os.PRIO_PROCESS, tid, niceness)
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except PermissionError:
        return before, (f"could not set niceness {niceness} (it stays {before}): run as "
                        "root, give the interpreter CAP_SYS_NICE, or allow it in "
                        "/etc/security/limits.conf ('@group - nice -10')")
    return os.getpriority(os.PRIO_PROCESS, 0), ""
