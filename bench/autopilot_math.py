"""µs per call of the autopilot's math, the numpy reference vs the compiled kernels, at N = 1 and N = 1000.

Estimator (``predict``, ``state``, ``fuse_mag``, ``fuse_baro``, ``fuse_gps``). The reference is
the numpy implementation kept in tests/unit/test_estimation_speed.py (the control law's and the
phases' numpy references were retired with tests/unit/test_control_speed.py, so the law and the
phases are timed by bench/tick_profile.py only). Both run
the same seeded synthetic flight; every call of the timed window is timed with perf_counter and
the median is printed, with the per-tick total at the 250 Hz tick (fusions amortised: mag and
baro 50 Hz, GPS 10 Hz) and the ratio reference / new. Noisy machines: compare the two columns
of one run, not runs.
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
from tests.unit.test_estimation_speed import DECL_RAD, ReferenceEstimator, _samples  # noqa: E402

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
        ref = bench_estimator(ReferenceEstimator, n, warm, secs)
        new = bench_estimator(Estimator, n, warm, secs)
        print(f"N = {n}: median µs per call (calls), reference numpy → compiled, ratio")
        tick_ref = defaultdict(float)
        tick_new = defaultdict(float)
        for name in ESTIMATOR:
            r, w = statistics.median(ref[name]) * 1e6, statistics.median(new[name]) * 1e6
            group = "estimator"
            tick_ref[group] += r * PER_TICK[name]
            tick_new[group] += w * PER_TICK[name]
            print(f"  {name:<14} {r:10.1f} → {w:8.1f}   ×{r / w:6.1f}   ({len(new[name])})")
        for group in tick_ref:
            print(f"  {group + ' per tick':<26} {tick_ref[group]:10.1f} → {tick_new[group]:8.1f}   "
                  f"×{tick_ref[group] / tick_new[group]:6.1f}   (fusions amortised)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
