"""The disturbance-rejection options of the law, each on the same envelope campaign.

    .venv/bin/python bench/envelope_options.py [--count 200] [--duration 150]

Every option flies the same seeded draws (gcs_tools batch --envelope: mass and
inertia 1-sigma 5 % clipped at ±10 %, wind 0-8 m/s from any direction with 1 m/s
turbulence, random heading, targets within 50 m at 30 m) and is judged the same
way: arrived within 1 m (moving slower than 0.5 m/s, any tilt), still within 1 m
at the end, never crashed. The README's table is this script's output.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from gcs_tools.batch import BatchConfig, Dispersion, run_campaign  # noqa: E402

OFF = {"CTL_DOB_T": 0.0, "CTL_XY_I": 0.0, "CTL_HOLD_VEL": 0}
OPTIONS = {
    "the paper's law (CTL_PAPER=1)": {"CTL_PAPER": 1},
    "altitude integral only": OFF,
    "+ velocity damping before the phase (CTL_HOLD_VEL=1)": {**OFF, "CTL_HOLD_VEL": 1},
    "+ x/y integral inside σ4 (CTL_XY_I=0.05)": {**OFF, "CTL_HOLD_VEL": 1, "CTL_XY_I": 0.05},
    "velocity damping + disturbance estimate (CTL_DOB_T=0.5), no x/y integral: the defaults": {},
    "defaults + x/y integral (CTL_XY_I=0.05)": {"CTL_XY_I": 0.05},
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=200)
    p.add_argument("--duration", type=float, default=150.0)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), platform.processor())
    print(f"machine: {os.cpu_count()} cores, {cpu}; {args.count} flights × {args.duration:g} s per option")
    d = Dispersion(mass_rel=0.05, inertia_rel=0.05, wind_max_m_s=8.0, turbulence_m_s=1.0, heading_random=True,
                   target_radius_m=50.0)
    print("\n| option | success | crashed | arrival median / 95 % | final error median / worst | worst tilt |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, params in OPTIONS.items():
        t0 = time.monotonic()
        r = run_campaign(BatchConfig(n=args.count, duration_s=args.duration, seed=0, dispersion=d, params=params,
                                     arrival_radius_m=1.0, arrival_tilt_rad=math.inf, arrival_speed_m_s=0.5),
                         workers=args.workers, show_progress=False)
        s = r.summary()
        print(f"| {name} | {100 * float(np.mean(r.success)):.1f} % | {int(np.sum(r.crashed))} | "
              f"{s['arrival_median_s']:.1f} / {s['arrival_p95_s']:.1f} s | "
              f"{s['final_error_median_m']:.2f} / {float(np.max(r.final_error_m)):.1f} m | "
              f"{s['worst_tilt_max_deg']:.1f}° | ({time.monotonic() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
