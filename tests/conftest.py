"""Test-wide settings, and what the test session prepares once before any worker flies.

Before the xdist workers start (``pytest_configure`` runs in the controller
first), the session:

- fills numba's cache with every flight kernel (``python -m mav6.kernels``,
  both cores): on a fresh clone the first flights would otherwise start while
  four processes compile the same kernels on two cores;
- makes ``.venv-mavsdk3``, a virtual environment with MAVSDK-Python's 3.x API,
  in which the tests run the scripts that users bring written for 3.x (our
  own tests and ``.[test]`` use 4.x). It is made once and kept;
- installs Debian's Chromium when it is missing (apt-get), the browser the
  ``gcs_tools view`` tests drive with Playwright.

All three run at once, and are idempotent and quick when already done (under a second).
"""

from __future__ import annotations

import os

# MAVLink 2 for every pymavlink connection of the session: mavutil takes its dialect from the environment
# when it is first imported, and whichever test module a worker imported first decided it (a worker that
# began with one that does not set it ran test_sensor_streams on MAVLink 1 and found no ODOMETRY).
os.environ.setdefault("MAVLINK20", "1")

import subprocess  # noqa: E402
import sys
from concurrent.futures import ThreadPoolExecutor

from hypothesis import settings

from tests.support import ROOT, ensure_chromium, ensure_mavsdk3

# Property tests draw the same examples on every run, so a CI result never
# depends on luck; the examples themselves are still hypothesis's search.
settings.register_profile("deterministic", derandomize=True, deadline=None)
settings.load_profile("deterministic")


def _compile_kernels() -> None:
    r = subprocess.run([sys.executable, "-m", "mav6.kernels"], cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"compiling the flight kernels failed:\n{r.stderr}")


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has prepared everything
        return
    # All three at once: the compile keeps both cores busy while pip and apt-get mostly wait on the
    # network, so a fresh machine pays for the longest of them rather than their sum.
    with ThreadPoolExecutor(max_workers=3) as pool:
        for job in [pool.submit(f) for f in (_compile_kernels, ensure_mavsdk3, ensure_chromium)]:
            job.result()
