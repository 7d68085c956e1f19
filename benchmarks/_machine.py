"""The machine and its load, printed before and after every benchmark: these 2-core
machines are shared, and a figure without its load cannot be compared."""

from __future__ import annotations

import os
import platform


def describe(when: str = "start") -> str:
    """One line: cores, memory, CPU, Python, and the load averages (1, 5, 15 min)."""
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
        mem_txt = f"{mem:.0f} GiB"
    except (ValueError, OSError, AttributeError):
        mem_txt = "? GiB"
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    return (f"[machine at {when}] {os.cpu_count()} cores, {mem_txt}, "
            f"{platform.processor() or platform.machine()}, Python "
            f"{platform.python_version()}; load average {load}")
