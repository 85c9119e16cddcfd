"""µs per call of the compiled estimator's kernels, at N = 1 and N = 1000.

Estimator (``predict``, ``state``, ``fuse_mag``, ``fuse_baro``, ``fuse_gps``) on the seeded
synthetic flight of tests/unit/test_estimation_kernels.py; every call of the timed window is timed
with perf_counter and the median is printed, with the per-tick total at the 250 Hz tick (fusions
amortised: mag and baro 50 Hz, GPS 10 Hz). The numpy reference it was once compared with is
retired (issue 15: one definition per formula), as the law's and the phases' were before; the law
and the phases are timed by bench/tick_profile.py. Noisy machines: compare runs with care.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from any directory

from autopilot.estimation import Estimator, EstimatorConfig  # noqa: E402
from tests.unit.test_estimation_kernels import DECL_RAD, _samples  # noqa: E402

PER_TICK = {"predict": 1.0, "state": 1.0, "fuse_mag": 0.2, "fuse_baro": 0.2, "fuse_gps": 0.04}
ESTIMATOR = ("predict", "state", "fuse_mag", "fuse_baro", "fuse_gps")


def _timed(times: dict[str, list[float]], name: str, fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    times[name].append(time.perf_counter() - t0)
    return out


def bench_estimator(cls, n: int, warm_s: float, timed_s: float) -> dict[str, list[float]]:
    est = cls(n, EstimatorConfig(mag_decl_rad=DECL_RAD))
    times: dict[str, list[float]] = defaultdict(list)
    warm_steps = int(warm_s * 250)
    for k, (_, imu, mag, baro, gps) in enumerate(_samples(warm_s + timed_s, tuple(range(n)))):
        if k == warm_steps:
            times.clear()
        _timed(times, "predict", est.predict, imu)
        if mag is not None:
            _timed(times, "fuse_mag", est.fuse_mag, mag)
        if baro is not None:
            _timed(times, "fuse_baro", est.fuse_baro, baro)
        if gps is not None:
            _timed(times, "fuse_gps", est.fuse_gps, gps)
        _timed(times, "state", est.state)
    return times


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, nargs="+", default=[1, 1000], help="batch sizes (default 1 1000)")
    p.add_argument("--seconds", type=float, default=2.0, help="simulated seconds timed per case (default 2)")
    args = p.parse_args(argv)
    for n in args.n:
        warm = 3.0  # origin set, every fusion running
        secs = args.seconds if n < 100 else max(args.seconds / 4, 0.5)
        bench_estimator(Estimator, n, 0.1, 0.1)  # compile / load the numba cache
        new = bench_estimator(Estimator, n, warm, secs)
        print(f"N = {n}: median µs per call (calls)")
        tick = 0.0
        for name in ESTIMATOR:
            w = statistics.median(new[name]) * 1e6
            tick += w * PER_TICK[name]
            print(f"  {name:<14} {w:8.1f}   ({len(new[name])})")
        print(f"  {'estimator per tick':<14} {tick:8.1f}   (fusions amortised)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
