"""Helpers for tests that start the real processes over real UDP."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

from mav6.link.ports import Ports

ROOT = Path(__file__).resolve().parent.parent
# Instance N adds N to every port (mav6.link.ports), so instances 10, 30, 40 and 1030 apart share a port:
# instance N's API port (14540+N) is instance N-10's QGroundControl port (14550+N-10), where that
# instance's autopilot sends. Ports(N).free() sees only bound ports, not a peer sending there. The tests
# take instances from multiples of 7, which none of those distances is.
_INSTANCE_STEP = 7
_INSTANCE_MAX = 990  # the programs take -i 0..1000; a few above N are left for `stack --count K` at N


def _instance_cycle():
    """This test process's instances: the multiples of 7 up to _INSTANCE_MAX, dealt to the xdist workers
    in turn (worker w of W takes every W-th), so two workers never pick the same one between one's
    free-port check and its processes binding; from a pid-derived start, and round again at the end
    (a worker flies more stacks than there are numbers: counting upwards, a late test was given an
    instance past 1000, which the autopilot refuses)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    w = int(worker[2:]) if worker[2:].isdigit() else 0
    workers = max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1), 1)
    numbers = range(_INSTANCE_STEP, _INSTANCE_MAX + 1, _INSTANCE_STEP)
    mine = [n for k, n in enumerate(numbers) if k % workers == w % workers]
    start = (os.getpid() % 50) * 17 % len(mine)
    return itertools.cycle(mine[start:] + mine[:start]), len(mine)


_instances, _instance_count = _instance_cycle()


def free_instance() -> int:
    """An instance number N whose whole port set (``-i N``) is free on loopback."""
    for _ in range(_instance_count):
        n = next(_instances)
        if Ports(n).free():
            return n
    raise RuntimeError("no free instance")


def start(module: str, *args: str, env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    """Start ``python -m module args`` with the repository on the path; stderr captured.

    ``env`` adds to (or overrides) this process's environment."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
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


MAVSDK3_VENV = ROOT / ".venv-mavsdk3"
MAVSDK3_REQUIREMENT = "mavsdk>=3.0,<4"  # the API most published MAVSDK-Python scripts are written for


def mavsdk3_python() -> Path:
    """A Python interpreter with MAVSDK-Python 3.x (``.venv-mavsdk3``, made by the test session)."""
    return MAVSDK3_VENV / "bin" / "python"


def ensure_mavsdk3() -> Path:
    """Make ``.venv-mavsdk3`` with MAVSDK 3.x unless it is there already; fail loudly if pip cannot."""
    py = mavsdk3_python()
    probe = "import importlib.metadata as m; v = m.version('mavsdk'); assert v.startswith('3.'), v"
    if py.exists() and subprocess.run([str(py), "-c", probe], capture_output=True).returncode == 0:
        return py
    subprocess.run([sys.executable, "-m", "venv", "--clear", str(MAVSDK3_VENV)], check=True)
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", MAVSDK3_REQUIREMENT],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"installing {MAVSDK3_REQUIREMENT} into {MAVSDK3_VENV} failed:\n{r.stderr}")
    return py


CHROMIUM = Path("/usr/bin/chromium")


def ensure_chromium() -> Path:
    """Debian's Chromium, which the gcs_tools view tests drive with Playwright: installed with
    apt-get when missing (an apt-get update only when the package index does not know it)."""
    if CHROMIUM.exists():
        return CHROMIUM
    sudo = [] if os.geteuid() == 0 else ["sudo"]
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    if subprocess.run(["apt-cache", "show", "chromium"], capture_output=True).returncode != 0:
        subprocess.run([*sudo, "apt-get", "update", "-q"], env=env, capture_output=True)
    r = subprocess.run([*sudo, "apt-get", "install", "-y", "-q", "--no-install-recommends", "chromium"], env=env,
                       capture_output=True, text=True)
    if r.returncode != 0 or not CHROMIUM.exists():
        raise RuntimeError(f"installing Debian's chromium for the view tests failed:\n{r.stderr[-2000:]}")
    return CHROMIUM
