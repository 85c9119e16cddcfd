"""The tick pipeline's cost per vehicle and tick, by commander, in one run.

    .venv/bin/python bench/pipeline.py [--count 50] [--duration 20] [--repeats 3]

Flies the same goto campaign (``gcs_tools.batch.run_batch``, one process) with
the vectorised scripted goto (``ScriptedGotos``) and with one real commander per
vehicle (``Commanders``), alternating, and prints the median CPU µs per
vehicle-tick of each and their ratio: what chooses the batch's default commander
(README "Batch flights"). The flights are the same flight bit for bit
(tests/integration/test_batch_agreement.py), so only the cost differs.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from any directory

from gcs_tools.batch import BatchConfig, run_batch  # noqa: E402


def cpu_us_per_vehicle_tick(commander: str, n: int, duration_s: float) -> float:
    t0 = time.process_time()
    run_batch(BatchConfig(n=n, duration_s=duration_s, commander=commander))
    return (time.process_time() - t0) / (n * duration_s * 250) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50, help="vehicles in the batch (default 50)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    run_batch(BatchConfig(n=2, duration_s=0.1, commander="real"))  # load the kernels
    out: dict[str, list[float]] = {"vectorised": [], "real": []}
    for r in range(args.repeats):
        for c in (("vectorised", "real") if r % 2 == 0 else ("real", "vectorised")):
            out[c].append(cpu_us_per_vehicle_tick(c, args.count, args.duration))
        print(f"repeat {r + 1}: vectorised {out['vectorised'][-1]:.1f}, real {out['real'][-1]:.1f} "
              f"µs per vehicle-tick", flush=True)
    v, c = statistics.median(out["vectorised"]), statistics.median(out["real"])
    print(f"machine: {platform.processor() or platform.machine()}, N = {args.count}, {args.duration:g} s")
    print(f"whole pipeline + physics, vectorised scripted goto: {v:.1f} µs per vehicle-tick (median)")
    print(f"whole pipeline + physics, one real commander each:  {c:.1f} µs per vehicle-tick (median)")
    print(f"ratio real / vectorised: {c / v:.1f}; the real commanders' own share: {c - v:.1f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
