"""mav6.link.process.release_llvm_pages and the autopilot's warm-up (issue 8, memory)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from autopilot.registry import build_registry
from autopilot.runner import FlightProcess, warm_up
from mav6.vehicle import load_vehicle

ROOT = Path(__file__).resolve().parents[2]

# In a fresh interpreter: load a kernel (numba links it with LLVM), count libllvmlite's
# resident kB, release, count again, and run the kernel once more.
PROBE = textwrap.dedent("""
    import numba, numpy as np
    from mav6.link.process import release_llvm_pages

    def llvm_rss_kb():
        kb, in_llvm = 0, False
        for line in open("/proc/self/smaps"):
            head = line.split()
            if "-" in head[0] and len(head) >= 5 and not head[0].endswith(":"):
                in_llvm = "libllvmlite" in line
            elif in_llvm and head[0] == "Rss:":
                kb += int(head[1])
        return kb

    @numba.njit
    def twice(a):
        return 2.0 * a

    assert twice(np.ones(3)).sum() == 6.0
    before = llvm_rss_kb()
    released = release_llvm_pages()
    after = llvm_rss_kb()
    assert twice(np.arange(3.0)).sum() == 6.0  # still runs, a new type specialisation compiles too
    assert twice(np.int64(2)) == 4.0
    print(before, released, after)
""")


def test_release_llvm_pages_drops_llvm_from_rss_and_kernels_still_run():
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    before_kb, released_b, after_kb = (int(x) for x in out.stdout.split())
    assert before_kb > 20_000  # LLVM is tens of MB resident once a kernel is linked
    assert released_b > 20_000_000
    assert after_kb < before_kb / 2


def test_warm_up_leaves_parameters_and_a_fresh_process_alone():
    vehicle = load_vehicle()
    params = build_registry()
    version, values = params.version, params.values()
    warm_up(vehicle.rotors, params)
    assert params.version == version and params.values() == values
    process = FlightProcess(vehicle.rotors, params, "ekf")
    assert process.ticks == 0 and not process.commander.armed
    assert not bool(process.ekf.origin_set[0])
