"""What a 250 Hz wake-up costs on this machine, apart from any work: the floor under ``realtime_cpu.py``.

Two figures, both in one Python process, CPU time from ``resource.getrusage``:

- the wake floor: a loop that only sleeps to each 4 ms deadline (nothing else), CPU per wake;
- work after a wake: a fixed pure-Python loop (``--work`` iterations) run back to back, then once
  every 4 ms (sleeping between), CPU per run of each and their ratio.

On this project's VM (a Firecracker microVM, 2 vCPU AMD EPYC, 2026-12-18) the floor was 46-57 µs a
wake (22.5 µs for the same loop in C) and work after a wake cost about twice its back-to-back CPU
for its first ~1 ms (158 µs of work: 298-324 µs). So a process at ``--speed 1`` costs about the
floor plus 2-2.5 times its hot µs a tick (``bench/tick_profile.py``): README "Performance", the
seventh session of 2026-12-18.

    .venv/bin/python bench/wake_cost.py
    .venv/bin/python bench/wake_cost.py --work 1000 --seconds 5
"""

from __future__ import annotations

import argparse
import resource
import time

PERIOD_S = 0.004  # the lockstep's 250 Hz


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _work(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def per_run_cpu_us(n: int, seconds: float, paced: bool) -> float:
    """CPU µs per run of ``_work(n)`` (n = 0: an empty wake-up), back to back or once a period."""
    c0, t0 = _cpu_s(), time.perf_counter()
    runs, deadline = 0, t0
    while time.perf_counter() - t0 < seconds:
        _work(n)
        runs += 1
        if paced:
            deadline += PERIOD_S
            ahead = deadline - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
    return (_cpu_s() - c0) / runs * 1e6


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=int, default=3000, help="iterations of the work loop (default 3000, ~160 µs)")
    p.add_argument("--seconds", type=float, default=3.0, help="seconds each figure is measured (default 3)")
    args = p.parse_args(argv)
    floor = per_run_cpu_us(0, args.seconds, paced=True)
    hot = per_run_cpu_us(args.work, args.seconds, paced=False)
    cold = per_run_cpu_us(args.work, args.seconds, paced=True)
    print(f"wake floor: {floor:.1f} µs of CPU a wake at 250 Hz ({floor * 250 / 1e4:.2f} % of a core)")
    print(f"work ({args.work} iterations): {hot:.1f} µs back to back, {cold:.1f} µs once every 4 ms "
          f"(ratio {cold / hot:.2f}; less the floor: {(cold - floor) / hot:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
