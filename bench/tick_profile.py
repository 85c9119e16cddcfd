"""Where one lockstep tick's time goes, SITL side and autopilot side, in µs per tick.

Runs the real ``sitl.runner.run_lockstep`` and the autopilot's per-tick
service (``SimLink.read`` → ``WireTick.fly``, its one compiled call, or the
general path ``SimLink.tick_from`` → ``FlightProcess.fly`` → ``SimLink.answer``;
then the commander: the body of ``autopilot.runner.run`` but its compiled loop,
``serve_ticks``, which waits for datagrams itself and so cannot share one
process with the SITL; ``--no-one-call``: the general path only) in ONE process over real UDP
loopback sockets: whenever the SITL waits for its answer, the autopilot
side is served first. The flight is ``--goto 15,20,30`` with the EKF, as
``bench/loop.py`` flies it. Each stage is wrapped with a perf_counter
timer (≈0.2 µs of overhead per wrapped call), so the figures are CPU time
per tick without the two processes' wake-up latency; ``bench/loop.py``'s
µs per step minus the sum of both sides is that latency.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script from any directory

import autopilot.hil_frames as ap_frames  # noqa: E402
import autopilot.hil_link as ap_hil  # noqa: E402
import autopilot.wire_tick as ap_wire  # noqa: E402
import sitl.hil_link as sitl_hil  # noqa: E402
from autopilot.hil_link import SimLink  # noqa: E402
from autopilot.registry import build_registry  # noqa: E402
from autopilot.runner import FlightProcess  # noqa: E402
from autopilot.wire_tick import WireTick  # noqa: E402
from mav6.geo import GeoOrigin  # noqa: E402
from mav6.link.ports import Ports  # noqa: E402
from mav6.link.urls import UdpAddress  # noqa: E402
from mav6.vehicle import load_vehicle  # noqa: E402
from sitl.hil_link import HilLink  # noqa: E402
from sitl.lockstep_tick import LockstepTick  # noqa: E402
from sitl.runner import RunConfig, run_lockstep  # noqa: E402
from sitl.simulation import SimConfig, Simulation  # noqa: E402

GOTO_NED_M = (15.0, 20.0, -30.0)
INSTANCE = 390
WARMUP_TICKS = 250  # first simulated second: numba cache loads and first-call costs, not counted

totals: dict[str, float] = defaultdict(float)
calls: dict[str, int] = defaultdict(int)


def timed(owner: object, attr: str, label: str) -> None:
    """Replace ``owner.attr`` (a method or module function) by a timed wrapper booking into ``label``."""
    fn = getattr(owner, attr)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[label] += time.perf_counter() - t0
            calls[label] += 1

    setattr(owner, attr, wrapper)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--no-one-call", action="store_true",
                   help="the autopilot's general path at every tick (as python -m autopilot --no-one-call)")
    args = p.parse_args(argv)

    vehicle = load_vehicle()
    port = Ports(INSTANCE).sim
    sim = Simulation(vehicle, SimConfig())
    link = HilLink(UdpAddress("out", "127.0.0.1", port),
                   GeoOrigin(vehicle.home.lat_deg, vehicle.home.lon_deg, vehicle.home.alt_amsl_m))
    ap_link = SimLink(UdpAddress("in", "127.0.0.1", port), want_truth=False)  # as the EKF autopilot (__main__)
    process = FlightProcess(vehicle.rotors, build_registry(), "ekf")
    process.commander.script_goto(GOTO_NED_M, math.radians(0.0))

    # autopilot side, nested labels "ap/..."
    timed(ap_link, "read", "ap/receive (recvfrom)")
    timed(ap_link, "tick_from", "ap/tick_from (the general path: parse, typed samples)")
    timed(ap_frames, "parse_tick", "ap/receive/parse (autopilot.hil_frames, compiled)")
    timed(ap_link, "_from_arrays", "ap/receive/_from_arrays (typed samples)")
    timed(ap_hil, "parse_tick", "ap/receive/slow parse (mav6.link.fast_mavlink, pymavlink)")
    timed(ap_link, "_decode", "ap/receive/slow _decode (typed samples)")
    timed(process.pipeline, "fly", "ap/fly")
    ekf = process.ekf
    timed(ekf, "step", "ap/fly/ekf.step (one call; with a GPS fix or before the heading is aligned, the calls below)")
    for name in ("predict", "fuse_mag", "fuse_baro", "fuse_gps", "state"):
        timed(ekf, name, f"ap/fly/ekf.step/{name}")
    timed(process.pipeline.truth, "update", "ap/fly/truth.update")
    timed(process.commander, "on_estimate", "ap/after the answer (commander, log)/commander.on_estimate")
    # the flight core's step in its three parts (FlightCore.run on the critical path; finish and the next
    # tick's prepare after the answer). Phases, law, detector and the fast allocation are one compiled call
    # inside run; the general allocator, numpy, runs only for a saturated wrench or a failed rotor.
    timed(process.core, "run", "ap/fly/core.run (the kernel call)")
    timed(process.core, "finish", "ap/after the answer (commander, log)/core.finish")
    timed(process.core, "prepare", "ap/after the answer (commander, log)/core.prepare (the next tick's)")
    timed(process.core.allocator, "allocate", "ap/fly/core.run/allocator.allocate (general path)")
    timed(process.commander, "on_output", "ap/after the answer (commander, log)/commander.on_output")
    timed(ap_link, "answer", "ap/answer (encode+send)")
    timed(ap_link, "_send", "ap/answer/sendto")

    wire = None if args.no_one_call else WireTick(process, ap_link)
    if wire is not None:
        timed(wire, "fly", "ap/one compiled call (WireTick.fly: parse, estimator, core, answer packed and sent)")
        timed(ap_wire, "wire_tick", "ap/one compiled call (WireTick.fly: parse, estimator, core, answer packed and "
                                    "sent)/the kernel (wire_tick)")
        timed(ap_link, "send_answer", "ap/one compiled call (WireTick.fly: parse, estimator, core, answer packed and "
                                      "sent)/send_answer")
        timed(wire, "after", "ap/after the answer (commander, log)")

    def serve_autopilot() -> None:
        """The body of autopilot.runner.run for the simulator socket (but its compiled loop: see the docstring)."""
        t_start = t0 = time.perf_counter()
        now = time.monotonic()
        for _ in range(8):
            got = ap_link.read()
            if got is None:
                break
            n, addr = got
            if wire is not None and addr == ap_link.peer and wire.fly(n):
                t1 = time.perf_counter()
                wire.after(now)
            else:
                tick = ap_link.tick_from(n, addr)
                if tick is None:
                    continue
                cmd, armed = process.fly(tick)
                ap_link.answer(tick.imu.time_us, cmd, armed)
                t1 = time.perf_counter()
                process.after(now)
                totals["ap/after the answer (commander, log)"] += time.perf_counter() - t1
                calls["ap/after the answer (commander, log)"] += 1
            totals["ap/critical path (receive + fly + answer)"] += t1 - t0
            calls["ap/critical path (receive + fly + answer)"] += 1
            break
        totals["ap"] += time.perf_counter() - t_start

    # SITL side, nested labels "sitl/..."
    timed(LockstepTick, "step", "sitl/tick.step (one compiled call: advance, sense, datagram)")
    timed(LockstepTick, "advance", "sitl/tick.advance (a fault due: advance apart)")
    timed(LockstepTick, "sense", "sitl/tick.sense (a fault due: sense apart)")
    timed(link, "send", "sitl/sendto")
    timed(LockstepTick, "receive", "sitl/tick.receive (recv_into + compiled parse)")
    timed(sitl_hil, "parse_tick", "sitl/tick.receive/slow parse (mav6.link.fast_mavlink, pymavlink)")
    select_wait = link.wait

    def wait(timeout_s: float, spin: bool = False) -> bool:
        serve_autopilot()
        t0 = time.perf_counter()
        try:
            return select_wait(timeout_s, spin)
        finally:
            totals["sitl/select"] += time.perf_counter() - t0

    link.wait = wait
    started = [0.0]

    def on_tick(s: Simulation) -> None:
        if s.tick == WARMUP_TICKS:
            totals.clear()
            calls.clear()
            started[0] = time.perf_counter()

    stats = run_lockstep(sim, link, RunConfig(speed=math.inf, duration_s=args.duration), say=lambda s: None,
                         on_tick=on_tick)
    wall_s = time.perf_counter() - started[0]
    link.close()
    ap_link.close()

    n = stats.ticks - WARMUP_TICKS
    sitl_total = wall_s - totals["ap"]
    print(f"{n} ticks after {WARMUP_TICKS} warm-up ticks, {stats.resends} resends, {wall_s:.2f} s wall in one "
          f"process ({n / wall_s:.0f} ticks/s); µs per tick (calls per tick):")
    print(f"  SITL total (run_lockstep minus the autopilot)  {sitl_total / n * 1e6:8.1f}")
    for label in sorted(k for k in totals if k.startswith("sitl/")):
        depth = label.count("/") - 1
        print(f"  {'  ' * depth}{label[5:]:<44}{totals[label] / n * 1e6:8.1f}   ({calls[label] / n:.2f})")
    print(f"  autopilot total (receive + step + answer)     {totals['ap'] / n * 1e6:8.1f}")
    for label in sorted(k for k in totals if k.startswith("ap/")):
        depth = label.count("/") - 1
        per_call = totals[label] / max(calls[label], 1) * 1e6
        print(f"  {'  ' * depth}{label[3:]:<44}{totals[label] / n * 1e6:8.1f}   ({calls[label] / n:.2f}, "
              f"{per_call:.1f} per call)")
    hot = sitl_total / n * 1e6 + totals["ap"] / n * 1e6
    # README "Performance", the seventh session of 2026-12-18: each process at --speed 1 costs a wake-up
    # floor (12-57 µs by the VM's hour, bench/wake_cost.py) plus 1.5-2.5 times its hot µs here, so < 10 % of
    # a core together needs ~125 µs here in a slow hour
    print(f"  both sides, hot: {hot:.0f} µs a tick (the --speed 1 target of < 10 % of a core needs ~125, the "
          "real loops' own included, which this does not count)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
