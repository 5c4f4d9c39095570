"""How much memory the process may still use, and byte counts for people.

Checked before any large allocation (a replay buffer, a batch of rollouts), so a
run that cannot fit is refused with the figures instead of being killed later.
"""

from __future__ import annotations

import os


def available_memory() -> int:
    """Memory [bytes] the process may still use: ``MemAvailable`` of /proc/meminfo
    (Linux), else the physical memory."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def format_bytes(n: float) -> str:
    """``n`` bytes as a short decimal figure, e.g. ``"1.5 GB"``."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    raise AssertionError("unreachable")
