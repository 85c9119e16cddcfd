"""Waiting for a datagram: spin briefly, then block.

Lockstep is a relay: the SITL waits while the autopilot computes, then the
other way round, about 150 µs each at ``--speed max``. Blocking in
``select`` for such short gaps is expensive on a virtual machine: the idle
vCPU halts, the peer's ``sendto`` pays for waking it, and the woken
process starts on cold caches. Measured here (2-core VM, 2026-12-15,
``bench/loop.py``): the autopilot's tick took 206 µs inside the two-process
loop against 138 µs in one process, ``sendto`` 65 µs against 18 µs.
Polling the socket for up to ``budget_s`` first keeps both cores awake and
the relay hot.

Spinning burns a core, so it yields the core (``sched_yield``) at every
poll to anything else runnable there, and it is used only where it pays
and backs off where it does not: a wait whose data did not arrive within the budget is
a miss, and after ``MISSES_TO_BACK_OFF`` misses in a row the waiter blocks
for the next ``BACK_OFF_WAITS`` waits before it tries spinning again (a
loaded machine, a peer paced to wall-clock time, a stopped peer). Callers
decide when spinning makes sense at all (the SITL when it is not pacing,
the autopilot when the SITL's next tick follows its answer within half the
budget, i.e. the SITL is not pacing either).
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Sequence

_yield = getattr(os, "sched_yield", lambda: None)  # returns at once when nothing else wants the core

MISSES_TO_BACK_OFF = 3
BACK_OFF_WAITS = 500
DEFAULT_BUDGET_S = 0.001


class SpinWait:
    """``wait(fds, timeout_s, spin)`` → readable fds; spins up to ``budget_s`` when ``spin``."""

    def __init__(self, budget_s: float = DEFAULT_BUDGET_S) -> None:
        self.budget_s = max(budget_s, 0.0)
        self.misses = 0
        self.back_off = 0
        self.hits = 0  # counters, for benchmarks and tests
        self.blocks = 0

    def wait(self, fds: Sequence[int], timeout_s: float, spin: bool = True) -> list[int]:
        timeout_s = max(timeout_s, 0.0)
        if spin and self.budget_s > 0 and self.back_off == 0:
            start = time.perf_counter()
            end = start + min(self.budget_s, timeout_s)
            while True:
                ready, _, _ = select.select(fds, [], [], 0)
                if ready:
                    self.misses = 0
                    self.hits += 1
                    return ready
                now = time.perf_counter()
                if now >= end:
                    break
                _yield()  # polite: another runnable process on this core (a test's client) goes first
            self.misses += 1
            if self.misses >= MISSES_TO_BACK_OFF:
                self.misses = 0
                self.back_off = BACK_OFF_WAITS
            timeout_s = max(timeout_s - (now - start), 0.0)
        elif spin and self.back_off > 0:
            self.back_off -= 1
        self.blocks += 1
        ready, _, _ = select.select(fds, [], [], timeout_s)
        return ready


__all__ = ["SpinWait", "DEFAULT_BUDGET_S"]
