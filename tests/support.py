"""Helpers for tests that start the real processes over real UDP."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

from mav6.ports import Ports

ROOT = Path(__file__).resolve().parent.parent
_instances = itertools.count(100 + (os.getpid() % 50) * 17)


def free_instance() -> int:
    """An instance number N whose whole port set (``-i N``) is free on loopback."""
    for n in _instances:
        if Ports(n).free():
            return n
    raise RuntimeError("no free instance")


def start(module: str, *args: str, **kw) -> subprocess.Popen:
    """Start ``python -m module args`` with the repository on the path; stderr captured."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[str, str]:
    """Stop a process (SIGINT, then kill) and return its (stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            return proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate()
