"""What the benchmarks that start the real processes share: a free instance, a process's CPU time.

Imported by the bench scripts (run as ``python bench/NAME.py``, so this folder is on the path).
"""

from __future__ import annotations

import os
from pathlib import Path

from mav6.link.ports import Ports


def free_instance(start: int) -> int:
    """The first instance number from ``start`` whose whole port set is free on loopback."""
    return next(n for n in range(start, start + 500) if Ports(n).free())


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
