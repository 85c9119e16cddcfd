"""mav6.kernels: numba's cache is read right, and a cold cache is filled with progress."""

from __future__ import annotations

import os
import subprocess
import sys

from mav6.kernels import ALL, AUTOPILOT, GROUPS, SITL, cold_kernels, dispatchers
from tests.support import ROOT


def test_every_kernel_belongs_to_a_group():
    """A new njit kernel in a flight module is compiled by some group's warm-up (else its first
    call would compile mid-flight): every flight module with kernels is listed in a group."""
    import importlib
    import pkgutil

    import autopilot
    import sitl

    listed = {m for g in GROUPS.values() for m in g.modules}
    with_kernels = set()
    for pkg in (autopilot, sitl):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name.endswith("__main__"):
                continue
            mod = importlib.import_module(info.name)
            if dispatchers([mod.__name__]):
                with_kernels.add(mod.__name__)
    assert with_kernels - listed == set()
    assert set(AUTOPILOT) | set(SITL) == set(ALL)


def test_session_left_the_cache_warm():
    """conftest compiled everything before the tests: nothing of either side is cold."""
    assert cold_kernels(ALL) == []


def test_cold_cache_is_detected_and_filled(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    probe = "from mav6.kernels import SITL, cold_kernels; print(len(cold_kernels(SITL)))"

    def cold_count() -> int:
        return int(subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True,
                                  text=True, check=True).stdout)

    before = cold_count()
    assert before == len(dispatchers(GROUPS["sitl"].modules)) > 0
    r = subprocess.run([sys.executable, "-m", "mav6.kernels", "--side", "sitl"], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "compiling flight kernels, first start only" in r.stderr
    assert f"{before}/{before} kernels" in r.stderr
    assert cold_count() == 0
    again = subprocess.run([sys.executable, "-m", "mav6.kernels", "--side", "sitl"], cwd=ROOT, env=env,
                           capture_output=True, text=True)
    assert "all cached" in again.stderr
