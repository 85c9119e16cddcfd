"""Campaign throughput on Dask against the multiprocessing pool, in one run; and flat memory.

    .venv/bin/python bench/campaign.py [--count 1000] [--duration 20] [--chunk 500] [--repeats 2]
    .venv/bin/python bench/campaign.py --full              # the issue's 10,000 x 60 s, flown and timed
    .venv/bin/python bench/campaign.py --memory 100000     # 100,000 flights of 1 s, client RSS sampled

Throughput: the same goto campaign (the vectorised scripted goto, dispersions of
``gcs_tools batch``'s defaults) flown by ``gcs_tools.batch.run_campaign`` (a
multiprocessing pool, today's engine) and by ``gcs_tools.campaign.run`` (a Dask
LocalCluster, results to Parquet), alternating; prints flights per second and
simulated flight-seconds per wall second, medians, the ratio (Dask ÷ pool; the
issue asks at least 0.9), and what 10,000 flights of 60 s would take at that
rate. Start-up of the cluster and its workers is counted (it is what a user pays); the
results files a Dask campaign writes after its last chunk (flights.parquet, summary.csv,
the plot: the pool writes none) are timed apart. ``--full`` flies the 10,000 x 60 s.

Memory: a campaign of COUNT one-second flights on Dask with the client's resident
memory sampled twice a second; results go to disk chunk by chunk, so it must stay
flat whatever COUNT is.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from any directory

from gcs_tools.batch import CHUNK_FLIGHTS, BatchConfig, Dispersion, run_campaign  # noqa: E402
from gcs_tools.campaign import Campaign, run  # noqa: E402

DISPERSION = Dispersion(mass_rel=0.05, inertia_rel=0.05, wind_max_m_s=3.0)


def _campaign(count: int, duration_s: float, chunk: int) -> Campaign:
    return Campaign(BatchConfig(n=count, duration_s=duration_s, seed=1, dispersion=DISPERSION, record_every=10 ** 9),
                    ({},), chunk)


def pool_s(count: int, duration_s: float, chunk: int, workers: int) -> float:
    t0 = time.perf_counter()
    run_campaign(_campaign(count, duration_s, chunk).base, workers=workers, show_progress=False, chunk=chunk)
    return time.perf_counter() - t0


FINISH_S: list[float] = []  # per Dask run: what writing flights.parquet, summary.csv and the plot took


def dask_s(count: int, duration_s: float, chunk: int, workers: int) -> float:
    """Wall time of the campaign on Dask up to its last chunk on disk (cluster start-up included); the
    results files written after it (the pool writes none) are timed apart, in FINISH_S."""
    import gcs_tools.campaign as campaign

    finish = campaign.finish
    marks: list[float] = []

    def timed_finish(*args, **kwargs):
        marks.append(time.perf_counter())
        try:
            return finish(*args, **kwargs)
        finally:
            marks.append(time.perf_counter())

    campaign.finish = timed_finish
    try:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run(_campaign(count, duration_s, chunk), Path(d), workers=workers, show_progress=False,
                say=lambda s: None)
    finally:
        campaign.finish = finish
    FINISH_S.append(marks[1] - marks[0])
    return marks[0] - t0


def memory(count: int, chunk: int, workers: int) -> None:
    import psutil

    me = psutil.Process()
    samples: list[tuple[float, float]] = []
    stop = threading.Event()

    def sample() -> None:
        t0 = time.perf_counter()
        while not stop.wait(0.5):
            samples.append((time.perf_counter() - t0, me.memory_info().rss / 2 ** 20))

    threading.Thread(target=sample, daemon=True).start()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run(_campaign(count, 1.0, chunk), Path(d), workers=workers, show_progress=False, say=lambda s: None)
        wall = time.perf_counter() - t0
    stop.set()
    rss = [m for _, m in samples]
    n = len(rss)
    print(f"{count} flights of 1 s in {wall:.1f} s wall, {count // chunk} chunks of {chunk}")
    print(f"client RSS (MiB): at 10 % {rss[n // 10]:.0f}, at 50 % {rss[n // 2]:.0f}, at 90 % {rss[9 * n // 10]:.0f}, "
          f"max {max(rss):.0f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per flight (default 20)")
    ap.add_argument("--chunk", type=int, default=CHUNK_FLIGHTS)
    ap.add_argument("--full", action="store_true",
                    help="fly the issue's 10,000 flights of 60 s on the Dask LocalCluster once, and time it")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--memory", type=int, default=0, metavar="COUNT", help="the memory run instead, COUNT flights")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {args.workers} workers")
    if args.memory:
        memory(args.memory, args.chunk, args.workers)
        return 0
    if args.full:  # measured, not extrapolated: cluster start-up and the last chunks' imbalance included
        wall = dask_s(10_000, 60.0, args.chunk, args.workers) + FINISH_S[-1]
        print(f"10,000 flights x 60 s on Dask, chunks of {args.chunk}: {wall:.0f} s wall = {wall / 60:.2f} min "
              f"(target <= 5; results files included, {FINISH_S[-1]:.1f} s of it), "
              f"{10_000 * 60 / wall:.0f} simulated s per wall s")
        return 0
    pool, dask = [], []
    for r in range(args.repeats):
        for engine in (("pool", "dask") if r % 2 == 0 else ("dask", "pool")):
            (pool if engine == "pool" else dask).append(
                (pool_s if engine == "pool" else dask_s)(args.count, args.duration, args.chunk, args.workers))
        print(f"repeat {r + 1}: pool {pool[-1]:.1f} s, dask {dask[-1]:.1f} s", flush=True)
    p, d = statistics.median(pool), statistics.median(dask)
    fs = args.count * args.duration
    print(f"multiprocessing pool: {args.count / p:.1f} flights/s ({fs / p:.0f} simulated s per wall s)")
    print(f"Dask LocalCluster:    {args.count / d:.1f} flights/s ({fs / d:.0f} simulated s per wall s)")
    print(f"ratio dask / pool (throughput): {p / d:.2f} (target >= 0.9); then the results files (Parquet merge, "
          f"summary, plot), which the pool does not write: {statistics.median(FINISH_S):.1f} s")
    print(f"10,000 flights x 60 s at the Dask rate: {10_000 * 60 / (fs / d) / 60:.1f} min (target <= 5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
