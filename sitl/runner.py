"""The SITL's lockstep loop over MAVLink (PROTOCOL.md "Lockstep").

The SITL is the clock. Each tick it sends the sensors for time t_k and
advances physics only when the autopilot's HIL_ACTUATOR_CONTROLS for t_k
has arrived. If no answer arrives within ``resend_s`` of wall-clock time it
resends the very same datagram; answers for other times are ignored. So a
lost datagram in either direction costs a little wall time and changes
nothing, and the run cannot deadlock. Pacing (``speed``) only delays
sending; it never alters what is computed. Paced, the loop reads an answer
at the next tick's deadline, not when it arrives: one wake-up a tick (see
run_lockstep), and the autopilot is not preempted by a SITL woken by its
answer (bench/realtime_cpu.py, README "Performance").

Faults (:mod:`sitl.faults`): the schedule's events due at a tick are applied
before its sensors are read. An INJECT_FAILURE the autopilot forwarded in
its answer for t_k is scheduled for t_k+1, the next tick (a resent answer is
the same datagram and is consumed once, with its tick).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mav6.failures import InjectedFault, map_inject_failure
from mav6.link.fast_mavlink import frame
from mav6.link.process import freeze_startup_objects
from mav6.link.urls import parse_udp_url
from mav6.vehicle import VehicleConfig
from sitl.faults import FaultSchedule, parse_spec
from sitl.hil_link import HilLink
from sitl.lockstep_tick import SERVE_MAX_TICKS, SERVE_MAX_WALL_S, SV_DONE, Answer, LockstepTick
from sitl.log import TruthLog
from sitl.simulation import SimConfig, Simulation


def warm_up(vehicle: VehicleConfig, config: SimConfig) -> None:
    """Fly the lockstep tick (:mod:`sitl.lockstep_tick`) of a scratch copy of the vehicle once, its answer
    parser on a real answer's bytes included, then throw it away.

    Numba loads each compiled kernel from its cache on its first call; done
    here, before the clock starts, the first tick costs what every tick does.
    The real simulation keeps its own state and random generator untouched.
    """
    scratch = Simulation(vehicle, config)
    link = HilLink(parse_udp_url("udpout:127.0.0.1:9", default_mode="out"), scratch.sensors.origin)
    try:
        tick = LockstepTick(scratch, link)
        tick.sense()
        tick.exchange(-1, 0, 0)  # (its datagram to the discard port; no sleep, no answer)
        tick.serve(1, time.monotonic() - 1.0, 0.0, 0.1, 0, math.inf)  # (the same, through the compiled loop)
        answer = frame(link.mav, "HIL_ACTUATOR_CONTROLS", 0, [0.5] * 16, 0, 1)
        tick.rx[:len(answer)] = answer
        tick.parse(len(answer))
        tick.step(Answer(True))
    finally:
        link.close()


def warm_up_default() -> None:
    """``warm_up`` on the default vehicle and configuration, and the batch's path (:meth:`Simulation.sense`
    and :meth:`Simulation.advance`, which the SITL process does not run): ``mav6.kernels``' "sitl" group."""
    from mav6.vehicle import DEFAULT_VEHICLE, load_vehicle

    vehicle = load_vehicle(DEFAULT_VEHICLE)
    warm_up(vehicle, SimConfig())
    scratch = Simulation(vehicle, SimConfig())
    scratch.sense()
    scratch.advance(np.full((scratch.n, scratch.model.n_rotors), 0.5))
    scratch.sense()


@dataclass(frozen=True)
class RunConfig:
    speed: float = 1.0  # wall-clock pacing: 1 real time, N times faster, inf = as fast as lockstep allows
    duration_s: float = 0.0  # simulated seconds to run; 0 = until stopped
    resend_s: float = 0.02  # wall-clock wait before resending a tick (≤ 0.1 s, PROTOCOL.md)
    silent_warn_s: float = 2.0  # say so when the autopilot has not answered for this long
    # Paced and further behind the pace than this (wall clock), the pace starts again from now rather than
    # catching up: the speed is a ceiling, not a debt. Else a stall (the autopilot held in a debugger, a
    # loaded machine) was repaid flat out, seconds of simulated time in a burst, while a pilot's sticks
    # and a script's timers ran on the wall clock (Gazebo's real-time factor just drops, too).
    # Under it, the jitter of a sleep is caught up, and the mean pace stays exact.
    pace_slack_s: float = 0.1


@dataclass
class RunStats:
    ticks: int = 0
    resends: int = 0
    wall_s: float = 0.0
    pace_restarts: int = 0  # paced: times the loop was over pace_slack_s behind and paced again from then
    looped: int = 0  # ticks flown by the compiled loop (LockstepTick.serve)


def run_lockstep(sim: Simulation, link: HilLink, config: RunConfig, log: TruthLog | None = None,
                 say: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
                 should_stop: Callable[[], bool] | None = None,
                 on_tick: Callable[[Simulation], None] | None = None,
                 on_tick_due: Callable[[], float] | None = None,
                 faults: FaultSchedule | None = None) -> RunStats:
    """Run until ``duration_s`` of simulated time (or forever); returns counters.

    Each tick is one compiled call (:mod:`sitl.lockstep_tick`): the answer's commands, physics, the
    next tick's sensors and its datagram. A tick with a fault due is two (advance; the faults;
    sense), so that a fault acts on the tick it is due at, as ever.
    """
    faults = faults if faults is not None else FaultSchedule()
    stats = RunStats()
    end_us = int(round(config.duration_s * 1e6)) if config.duration_s > 0 else None
    tick = LockstepTick(sim, link)
    n_rot = sim.model.n_rotors
    wall0 = start_wall = time.monotonic()  # wall0: when simulated time 0 is due (moved on by a pace restart)
    connected = False
    # The log row of the tick just answered is written once the next tick's datagram is out, while the
    # autopilot computes: the row (and every 500 rows a CSV write of ~15 ms) is then off the lockstep's
    # critical path. Same rows, same order; the last one is written when the loop ends.
    pending_row: tuple | None = None

    def write_pending() -> None:
        nonlocal pending_row
        if pending_row is not None and log is not None:
            log.record(*pending_row)
        pending_row = None

    def before_sensing() -> None:  # the hooks of a tick, before its sensors are read
        if on_tick is not None:
            on_tick(sim)
        for event in faults.apply_due(sim):
            say(f"sitl: fault at {event.describe()}")

    paced = config.speed != float("inf")
    # Paced, without a log and a stop callback, the ticks go in runs through one compiled call; a hook wants
    # ``on_tick_due`` (the wall time of its next turn, time.monotonic's clock) for the loop to hand back then.
    serving = paced and log is None and should_stop is None and (on_tick is None or on_tick_due is not None)
    wall_per_us = 1e-6 / config.speed  # paced: the datagram of the tick at t_us is due at wall0 + t_us * wall_per_us
    period_us, resend_s, slack_s = sim.period_us, config.resend_s, config.pace_slack_s
    max_run = max(1, min(SERVE_MAX_TICKS, int(SERVE_MAX_WALL_S / (period_us * wall_per_us)))) if paced else 0
    resend_ns = int(resend_s * 1e9)
    # (locals, and no call that a line can do: at --speed 1 each Python call costs most, on cold caches)

    freeze_startup_objects()
    say(f"sitl: sending sensors to {link.autopilot}, waiting for the autopilot")
    before_sensing()
    tick.sense()
    while True:
        t_us = sim.tick * period_us  # (sim.time_us)
        if (end_us is not None and t_us >= end_us) or (should_stop is not None and should_stop()):
            break
        datagram = tick.datagram
        reply, handed_back = None, False
        if serving and connected and tick.servable():
            # the ticks up to the next fault, the run's end or the truth stream's turn in one compiled call
            # (LockstepTick.serve): each as below, paced, without a log
            limit_us = end_us if end_us is not None else math.inf
            if faults.events:
                limit_us = min(limit_us, faults.events[0].t_us)
            n = max_run if limit_us == math.inf else min(max_run, (limit_us - t_us - 1) // period_us)
            if n >= 1:
                served, restarts, reply, wall0, why = tick.serve(n, wall0, wall_per_us, slack_s, resend_ns,
                                                                  on_tick_due() if on_tick_due else math.inf)
                stats.ticks += served
                stats.looped += served
                stats.pace_restarts += restarts
                if served and on_tick is not None:
                    on_tick(sim)
                if why == SV_DONE:
                    continue
                # it stopped at a tick it sent and slept after, unanswered: that tick goes on below
                t_us, datagram = sim.tick * period_us, tick.datagram
                sent_at, flat_out, handed_back = tick.sent_ns * 1e-9, False, True
        if not handed_back:
            flat_out = True  # not pacing: spin for the answer (mav6.link.waiting) rather than block
        if paced and not handed_back:  # (the compiled loop paces its own ticks)
            ahead = wall0 + t_us * wall_per_us - time.monotonic()
            if ahead < -slack_s:  # far behind: pace from now (RunConfig.pace_slack_s)
                wall0 -= ahead
                ahead = 0.0
                stats.pace_restarts += 1
            if ahead > 0:  # (the first tick, a pace slower than resend_s a tick cut the sleep below short,
                # or the answer came late; else the sleep after the last send reached this deadline)
                time.sleep(ahead)
                flat_out = False
        # Paced, the loop sleeps to the NEXT tick's deadline before it reads this tick's answer (which
        # waits in the socket meanwhile), then steps and sends at once: it wakes once a tick instead of
        # twice (once for the answer, once for the deadline), the same datagrams sent a step's compute
        # later (~0.1 ms). The sleep is cut at the resend time, so a lost datagram is resent as before.
        if handed_back:
            pass  # (sent by the compiled loop: sent_at, datagram and reply are its)
        elif paced and log is None:  # (with a log its row is written between the send and the sleep)
            # the send, the sleep and the answer's read in one compiled call (LockstepTick.exchange)
            wake_ns = int((wall0 + (t_us + period_us) * wall_per_us) * 1e9)
            reply = tick.exchange(t_us, wake_ns, resend_ns)
            sent_at = tick.sent_ns * 1e-9
            flat_out = flat_out and wake_ns <= tick.sent_ns  # (it slept: the resend loop blocks)
        else:
            link.send(datagram)
            if pending_row is not None:
                write_pending()
            sent_at = time.monotonic()
            reply = None
            if paced:
                ahead = min(wall0 + (t_us + period_us) * wall_per_us - sent_at, resend_s)
                if ahead > 0:
                    time.sleep(ahead)
                    flat_out = False
                    reply = tick.receive(t_us)
        last_answer_wall = sent_at
        warned = False
        while reply is None:
            if should_stop is not None and should_stop():
                write_pending()
                return stats
            if link.wait(resend_s - (time.monotonic() - sent_at), spin=flat_out):
                reply = tick.receive(t_us)
            if reply is None and time.monotonic() - sent_at >= resend_s:
                link.send(datagram)
                stats.resends += 1
                sent_at = time.monotonic()
                if connected and not warned and sent_at - last_answer_wall > config.silent_warn_s:
                    say(f"sitl: no answer from the autopilot for {config.silent_warn_s:g} s; "
                        f"holding the clock at t = {t_us * 1e-6:.3f} s and resending")
                    warned = True
        if not connected:
            connected = True
            say(f"sitl: autopilot connected at t = {t_us * 1e-6:.3f} s")
            wall0 = time.monotonic() - t_us * wall_per_us  # the pace starts here (its start-up is not a stall)
        elif warned:
            say("sitl: autopilot answering again")
        for unit, ftype, instance in reply.injections:
            fault = map_inject_failure(unit, ftype, instance, n_rot)
            if isinstance(fault, InjectedFault):
                faults.add(parse_spec(fault.spec, n_rot, default_t_s=(t_us + period_us) * 1e-6))
            else:
                say(f"sitl: INJECT_FAILURE ignored: {fault}")
        if log is not None:  # the state at t_k (the tick changes sim.x in place), written after the next send
            cmd = np.clip(tick.controls[:n_rot], 0.0, 1.0) if reply.armed else np.zeros(n_rot)
            pending_row = (t_us, sim.x[0].copy(), cmd, reply.armed, bool(sim.on_ground[0]))
        next_us = t_us + period_us
        if end_us is not None and next_us >= end_us:
            tick.advance(reply)  # the last tick: nothing is sensed after it
        elif faults.events and faults.pending_at(next_us):  # (the test's first half, without a call)
            tick.advance(reply)  # a fault due at the next tick acts before its sensors are read
            before_sensing()
            tick.sense()
        else:
            tick.step(reply)
            if on_tick is not None:  # (it reads the truth, which sensing leaves alone)
                on_tick(sim)
        stats.ticks += 1
    write_pending()
    stats.wall_s = time.monotonic() - start_wall
    return stats
