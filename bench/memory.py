"""Resident memory of the two processes over a long simulated flight, beside a baseline.

Starts the real ``python -m autopilot -i N --goto 15,20,30 --log FILE`` (ground-station
links on, as a user runs it; the autopilot log exercises the per-tick path) and
``python -m sitl -i N --speed max --duration D --log FILE``, reads each process's
VmRSS from /proc every ``--every`` seconds of wall time, and prints the series
against the SITL's simulated clock, the peak, and the growth per simulated hour
(a least-squares slope over the second half of the run, after start-up
allocations). The baseline, measured in the same run, is a bare interpreter that
imports what both processes import (numpy, numba, pymavlink, the project's
packages) and does nothing else.

Target (issue: "Faster than real time"): each process under 150 MB resident, flat
over an hour of simulated flight::

    .venv/bin/python bench/memory.py --sim-seconds 3600
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ("import numpy, numba, pymavlink.dialects.v20.common, autopilot.registry, sitl.simulation, "
            "autopilot.runner; import sys; sys.stdout.write('ready\\n'); sys.stdout.flush(); sys.stdin.read()")


def rss_mb(pid: int) -> float:
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024.0


def pss_mb(pid: int) -> float:
    """Proportional set size: shared pages (numpy's and LLVM's libraries) split among their users."""
    text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    return int(re.search(r"Pss:\s+(\d+) kB", text).group(1)) / 1024.0


def last_time_s(csv_path: Path) -> float:
    """The simulated time of the last complete row of a log (read from its end)."""
    try:
        with open(csv_path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(size - 8192, 0))
            rows = fh.read().decode(errors="replace").splitlines()
    except OSError:
        return 0.0
    for row in reversed(rows[1:-1] if len(rows) > 2 else rows):
        try:
            return float(row.split(",", 1)[0])
        except ValueError:
            continue
    return 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-seconds", type=float, default=3600.0, help="simulated flight length (default 3600)")
    ap.add_argument("--every", type=float, default=2.0, help="wall seconds between samples (default 2)")
    ap.add_argument("-i", "--instance", type=int, default=310, help="instance number (default 310)")
    args = ap.parse_args()

    base = subprocess.Popen([sys.executable, "-c", BASELINE], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    base.stdout.readline()
    baseline_mb = rss_mb(base.pid)
    base.stdin.close()
    base.wait()

    tmp = Path(tempfile.mkdtemp())
    ap_proc = subprocess.Popen([sys.executable, "-m", "autopilot", "-i", str(args.instance), "--goto", "15,20,30",
                                "--log", str(tmp / "ap.csv")], cwd=ROOT, stderr=subprocess.DEVNULL)
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "-i", str(args.instance), "--speed", "max",
                             "--duration", str(args.sim_seconds), "--log", str(tmp / "truth.csv")],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    samples = []  # (sim seconds, autopilot MB, sitl MB)
    t0 = time.monotonic()
    try:
        while sitl.poll() is None:
            time.sleep(args.every)  # the sampling period of a monitor, not synchronisation
            try:
                a, s = rss_mb(ap_proc.pid), rss_mb(sitl.pid)
            except (FileNotFoundError, AttributeError):
                break
            t_sim = last_time_s(tmp / "ap.csv")
            pss = (pss_mb(ap_proc.pid), pss_mb(sitl.pid))
            samples.append((t_sim, a, s, *pss))
            print(f"  t_sim {t_sim:7.0f} s   autopilot {a:6.1f} MB   sitl {s:6.1f} MB", flush=True)
    finally:
        err = sitl.communicate()[1] if sitl.poll() is not None else ""
        ap_proc.terminate()
        ap_proc.wait()
        if sitl.poll() is None:
            sitl.terminate()
    wall = time.monotonic() - t0
    arr = np.array(samples)
    half = arr[len(arr) // 2:]
    print(f"\nsimulated {args.sim_seconds:g} s in {wall:.0f} s wall; {err.strip().splitlines()[-1] if err else ''}")
    print(f"baseline (bare interpreter with the same imports): {baseline_mb:.1f} MB")
    for col, name in ((1, "autopilot"), (2, "sitl")):
        peak = arr[:, col].max()
        slope = np.polyfit(half[:, 0], half[:, col], 1)[0] * 3600.0 if len(half) > 2 else float("nan")
        print(f"{name:9s}: peak RSS {peak:6.1f} MB ({peak / baseline_mb:.2f}x baseline), "
              f"PSS {arr[:, col + 2].max():6.1f} MB, "
              f"growth over the second half {slope:+.2f} MB per simulated hour")
    return 0


if __name__ == "__main__":
    sys.exit(main())
