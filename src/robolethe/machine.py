"""The machine this process runs on, as thread defaults and reports need it."""

from __future__ import annotations

import os
import platform

__all__ = ["describe", "usable_cores"]


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask), at least 1.

    Smaller than :func:`os.cpu_count` in a container or under ``taskset``, which is what a
    thread count must respect.
    """
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # no affinity masks outside Linux
        return os.cpu_count() or 1


def describe() -> str:
    """One line for a report: processor, usable cores, Python version."""
    return (f"{platform.processor() or platform.machine()}, {usable_cores()} cores, "
            f"Python {platform.python_version()}")
