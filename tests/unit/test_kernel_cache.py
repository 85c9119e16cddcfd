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


def test_an_edit_of_the_shared_helpers_recompiles_the_kernels_that_inline_them(tmp_path):
    """numba checks only a kernel's own file: mav6.kernel_math drops the project's cached kernels
    when its source changes, so an edit there is flown, not the old machine code."""
    tree = tmp_path / "tree"
    files = subprocess.run(["git", "ls-files", "mav6", "autopilot", "sitl"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    for f in files:
        (tree / f).parent.mkdir(parents=True, exist_ok=True)
        (tree / f).write_bytes((ROOT / f).read_bytes())
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"} | {"PYTHONPATH": str(tree)}
    # core._jump_kernel inlines kernel_math.wrap_pi: a heading step of 6 rad wraps to -0.28 (no jump)
    probe = ("import numpy as np; import autopilot.core as c; out = np.empty(1, np.bool_); "
             "c._jump_kernel(np.zeros((1, 3)), np.zeros((1, 3)), np.array([3.0]), np.array([-3.0]), "
             "1.0, 1.0, 0.5, out); print(bool(out[0]))")

    def jumped() -> str:
        return subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env, capture_output=True, text=True,
                              check=True).stdout.strip()

    assert jumped() == "False"
    helpers = tree / "mav6" / "kernel_math.py"
    text = helpers.read_text()
    edited = text.replace("a = (angle_rad + math.pi) % TWO_PI - math.pi\n",
                          "a = (angle_rad + math.pi) % TWO_PI - math.pi + 1.0\n")
    assert edited != text
    helpers.write_text(edited)
    assert jumped() == "True"  # the cached kernel was dropped and compiled again from the edit
    assert jumped() == "True"  # (and cached again)


def test_the_autopilot_alone_leaves_none_of_its_kernels_cold(tmp_path):
    """A cache the autopilot's own groups filled (its first start on a cold cache does that) holds every
    kernel it counts: before the core group named the codec's few kernels of mav6.link.wire_arrays, the
    SITL's two there stayed cold for it, and every start said it was compiling them."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    r = subprocess.run([sys.executable, "-m", "mav6.kernels", "--side", "autopilot"], cwd=ROOT, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    probe = "from mav6.kernels import AUTOPILOT, cold_kernels; print(cold_kernels(AUTOPILOT))"
    left = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True, text=True,
                          check=True).stdout.strip()
    assert left == "[]"


def test_an_edit_of_any_kernel_file_drops_every_cached_kernel(tmp_path, monkeypatch):
    """Numba's cache checks only a kernel's own file: the flight core's cached kernel kept the law's old code
    after an edit of law.py (seen: a law made to add 100 N still flew 15.69 N). So an edit of any file
    that defines a kernel drops them all; an edit of a file without one does not."""
    import numba

    from mav6.kernel_math import drop_stale_kernel_caches

    monkeypatch.setattr(numba.config, "CACHE_DIR", "")  # (the caches beside the sources, as by default)
    (tmp_path / "mav6").mkdir()
    (tmp_path / "autopilot" / "__pycache__").mkdir(parents=True)
    source = tmp_path / "mav6" / "kernel_math.py"
    source.write_text("# helpers\n")
    law = tmp_path / "autopilot" / "law.py"
    law.write_text("@numba.njit(cache=True)\ndef k(x):\n    return x\n")
    plain = tmp_path / "autopilot" / "commander.py"
    plain.write_text("x = 1\n")
    cached = tmp_path / "autopilot" / "__pycache__" / "core._core_kernel-1.py311.nbi"

    def cache_file_left_after(edit) -> bool:
        cached.write_bytes(b"index")
        edit()
        drop_stale_kernel_caches(source)
        return cached.exists()

    assert not cache_file_left_after(lambda: None)  # the first call: no digest yet, dropped
    assert cache_file_left_after(lambda: None)  # nothing changed: kept
    assert cache_file_left_after(lambda: plain.write_text("x = 2\n"))  # no kernel in it: kept
    assert not cache_file_left_after(lambda: law.write_text(law.read_text().replace("return x", "return x + 100")))
    assert cache_file_left_after(lambda: None)
