"""What the benchmarks that start the real processes share: a free instance, a process's CPU time.

Imported by the bench scripts (run as ``python bench/NAME.py``, so this folder is on the path).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import TextIO

from mav6.link.ports import Ports

ROOT = Path(__file__).resolve().parents[1]


def free_instance(start: int) -> int:
    """The first instance number from ``start`` whose whole port set is free on loopback."""
    return next(n for n in range(start, start + 500) if Ports(n).free())


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def context_switches(pid: int) -> tuple[int, int]:
    """(voluntary, involuntary) context switches of a process so far, all its threads (Linux /proc): a
    voluntary one is a wait (select, sleep), an involuntary one a preemption by another task."""
    vol = invol = 0
    for status in Path(f"/proc/{pid}/task").glob("*/status"):
        try:
            for line in status.read_text().splitlines():
                if line.startswith("voluntary_ctxt_switches:"):
                    vol += int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt_switches:"):
                    invol += int(line.split()[1])
        except OSError:  # a thread that ended meanwhile
            continue
    return vol, invol


def child(*args: str, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd: Path = ROOT) -> subprocess.Popen:
    """``python ARGS`` from the project's root (or another source tree: ``python -m`` runs the packages of
    its working directory), unbuffered, text pipes (by default)."""
    return subprocess.Popen([sys.executable, *args], cwd=cwd, env=dict(os.environ, PYTHONUNBUFFERED="1"),
                            stdout=stdout, stderr=stderr, text=True)


def wait_listening(autopilot: subprocess.Popen, stderr: TextIO, timeout_s: float = 60.0) -> None:
    """Until the autopilot says it listens for the SITL (``stderr``: the file its stderr goes to), so
    that a SITL started next does not resend its first tick; raises if it ends or never says so."""
    deadline = time.monotonic() + timeout_s
    while True:
        stderr.seek(0)
        if "listening" in stderr.read():
            return
        if autopilot.poll() is not None or time.monotonic() > deadline:
            stderr.seek(0)
            raise RuntimeError(f"autopilot did not start: {stderr.read()}")
        time.sleep(0.05)
