"""The flight process's loop: simulator ticks in, motor commands out, links serviced.

Single-threaded. Each HIL_SENSOR tick runs through the tick pipeline's
critical path (:mod:`autopilot.pipeline`: estimator, flight core), the answer
goes back at once, and then the commander decides the next tick's setpoint
(and the flight log writes its row) while the simulator integrates. Between ticks, and whenever the
simulator is quiet, the ground-station links are polled and their streams
sent. Nothing on a socket can raise out of here: the links drop what they
cannot parse.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from autopilot.commander import Commander
from autopilot.flight_log import FlightLog
from autopilot.hil_link import SimLink, SimTick
from autopilot.params import ParamRegistry
from autopilot.pipeline import Commanders, TickPipeline
from autopilot.rc import pack_axmode
from autopilot.vehicle_status import Severity
from autopilot.wire_tick import WHY_ALLOC, WHY_DATAGRAM, WHY_DONE, WireTick
from mav6.geo import GeoOrigin
from mav6.link.mavlink_io import MAX_DATAGRAMS_PER_READ
from mav6.link.process import freeze_startup_objects
from mav6.link.waiting import DEFAULT_BUDGET_S, SpinWait
from mav6.vehicle import RotorSpec


class Links(Protocol):
    """The ground-station links (``autopilot.gcs.link.GcsLinkSet``)."""

    next_service_wall_s: float  # when they next have something to do (set by tick and poll)
    coalesce_s: float  # how late the compiled loop may hand back for that service (wall)

    def filenos(self) -> list[int]: ...
    def poll(self, now_wall_s: float) -> int: ...
    def tick(self, now_wall_s: float) -> None: ...


class FlightProcess:
    """Everything of one vehicle's flight software, minus the sockets' loop: the tick pipeline
    (:mod:`autopilot.pipeline`) with the vehicle's one commander, its parameters and its log."""

    def __init__(self, rotors: tuple[RotorSpec, ...], params: ParamRegistry, estimator: str = "ekf",
                 params_file: Path | None = None, log: FlightLog | None = None) -> None:
        self.params = params
        self.params_file = params_file
        self.commander = Commander(params, len(rotors))
        self.pipeline = TickPipeline(rotors, params, Commanders([self.commander]), estimator)
        if params_file is not None:  # (a scratch process for the warm-up leaves the real one's file alone)
            params.save_to(params_file)  # saved at each accepted set, before its PARAM_VALUE echo (issue 18)
        self.ekf, self.core = self.pipeline.ekf, self.pipeline.core
        self.ticks = 0
        self.log = log
        self._wants_of, self._log_wants = None, None  # the log whose wants() _log_wants is (after)
        self._flown = None  # the tick flown and answered, until after() has run its commander
        self.wire = None  # the run's autopilot.wire_tick.WireTick (run() sets it; its counters say what flew how)

    def _origin(self) -> GeoOrigin | None:
        return self.pipeline.origins()[0]

    def fly(self, tick: SimTick) -> tuple[np.ndarray, bool]:
        """One simulator tick's answer → (motor commands (n,), armed): the pipeline's critical path
        (``TickPipeline.fly``). Call :meth:`after` once the answer is sent."""
        r = self._flown = self.pipeline.fly(tick)
        if r is None:  # truth requested but the SITL sent none
            return np.zeros(self.core.allocator.n_rotors), False
        return r.motor_cmd[0], bool(r.armed[0])

    def after(self, now_wall_s: float) -> None:
        """What the tick's answer does not wait for: the commander (it decides the next tick), the log."""
        r, self._flown = self._flown, None
        if r is None:
            return
        self.pipeline.decide(r, now_wall_s)
        self.ticks += 1
        if self.log is None:
            return
        d = self.pipeline.decision
        armed = bool(d.armed[0])
        # the row (the ULog takes the ticks the commanders decide at, at most 50 Hz): the estimate, the latest
        # decision, what the core did
        if self.log_wants(r.t_us, armed, r.decided):
            out = self.pipeline.output(r)
            self.log.record(r.t_us, r.est, d.setpoint, int(out.phase[0]), armed, bool(d.flying[0]),
                            float(out.law.thrust_n[0]), out.motor_cmd[0], pack_axmode(self.commander.manual.modes))

    def log_wants(self, t_us: int, armed: bool, decided: bool) -> bool:
        """Whether the log wants this tick's row (``ulog.log_wants``, its lookup once per log); False: no log."""
        if self.log is None:
            return False
        if self.log is not self._wants_of:
            self._wants_of, self._log_wants = self.log, getattr(self.log, "wants", None)
        return self._log_wants is None or self._log_wants(t_us, armed, decided)

    def step(self, tick: SimTick, now_wall_s: float) -> tuple[np.ndarray, bool]:
        """:meth:`fly` then :meth:`after`, for callers with nobody waiting on the answer (the core's output
        made at every tick, as ``TickPipeline.step`` makes it: the in-process tests read it)."""
        answer = self.fly(tick)
        r = self._flown
        self.after(now_wall_s)
        if r is not None:
            self.pipeline.output(r)
        return answer


def warm_up(rotors: tuple[RotorSpec, ...], params: ParamRegistry) -> None:
    """Run every per-tick kernel once on a scratch vehicle (``autopilot.warmup``)."""
    from autopilot.warmup import everything

    everything(rotors, params)


def prepare_kernels(process: FlightProcess, links: Links | None, rotors: tuple[RotorSpec, ...],
                    params: ParamRegistry, say=None, jobs: int | None = None) -> None:
    """Load every kernel (compiling a cold cache first) while the ground-station links are served.

    On a cold cache (``mav6.kernels``) the compile runs on ``jobs`` cores
    (default: all): the flight core's kernels in this process (a thread), the
    estimator's in a child process at the same time; and the terminal and every
    ground station hear its progress: QGroundControl shows the vehicle at
    once, with a STATUSTEXT that it is not ready yet, and can read its
    parameters meanwhile. Pre-arm checks refuse arming until the estimator
    has run, so nothing can fly before the kernels are loaded.
    """
    import os
    import sys
    import threading

    from mav6.kernels import AUTOPILOT, Progress, cold_kernels, compile_groups, on_each_compiled

    def tell(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    say = say or tell
    cold = cold_kernels(AUTOPILOT)
    progress = Progress()
    failed: list[BaseException] = []
    done = threading.Event()

    if jobs is None:  # MAV6_COMPILE_JOBS=0: compile in this process (bench/startup.py compares the two)
        env = os.environ.get("MAV6_COMPILE_JOBS", "")
        jobs = int(env) if env.isdigit() else (os.cpu_count() or 2)
    if cold and jobs == 0:
        todo = set(cold)
        progress.total = len(todo)

        def counted(kernel: str) -> None:
            if kernel in todo:
                todo.discard(kernel)
                progress.done += 1

        on_each_compiled(sorted({k.rsplit(".", 1)[0] for k in cold}), counted)

    def work() -> None:
        try:
            if cold and jobs > 0:
                compile_groups(AUTOPILOT, jobs, progress, here="core")  # the estimator in a child
                if progress.error:  # compile in-process instead: a real error is then raised here
                    say(f"autopilot: parallel compile failed ({progress.error}); compiling here")
            warm_up(rotors, params)
        except BaseException as e:  # noqa: BLE001 - re-raised in the main thread
            failed.append(e)
        finally:
            done.set()

    if cold:
        say(f"autopilot: compiling flight kernels, first start only ({len(cold)} kernels)")
    worker = threading.Thread(target=work, name="kernels", daemon=True)
    worker.start()
    shown, last_said = -1, -1e9
    while not done.wait(0.02 if links is not None else 0.2):
        now = time.monotonic()
        if cold and progress.done != shown and now - last_said >= 1.0:
            shown, last_said = progress.done, now
            say(f"autopilot:   {progress.line()} compiled")
            done_n = min(progress.done, progress.total)
            process.commander.say(f"Not ready: compiling flight kernels {done_n}/{progress.total}", Severity.WARNING)
        if links is not None:
            links.poll(now)
            links.tick(now)
    if failed:
        raise failed[0]
    if cold:
        say("autopilot: flight kernels ready")
        process.commander.say("Flight kernels ready")


SIM_SILENCE_S = 1.0  # wall-clock silence after which the simulator link counts as lost
# The ground-station links' streams and paced lists are serviced when they have something to do (a stream
# due, the 10 ms change check while somebody listens, a paced list: GcsLinkSet.next_service_wall_s, so with
# nobody connected a second's HEARTBEAT alone) or the vehicle has an event to tell (at once: a STATUSTEXT, a phase
# begun, as before), and at most this often (wall clock) otherwise: at --speed max the loop
# turns every ~0.5 ms, and servicing them at each turn cost ~35 % of the autopilot's time with a ground
# station connected (bench/loop.py --gcs). A 1 ms jitter on a 50 Hz stream is nothing; what arrives on a
# link socket is still handled as soon as the socket is readable, and the links are served right after.
LINK_SERVICE_S = 0.001
# The longest the compiled loop waits for ticks before it hands back (wall; the links' service and a decision
# end it sooner): the simulator's silence is told after SIM_SILENCE_S. Not idle_s (20 ms), which at --speed 1
# raced the decisions, 20 ms apart, and lost a third of the time (2026-12-25).
LOOP_IDLE_S = 0.1


def run(process: FlightProcess, sim: SimLink, links: Links | None = None,
        should_stop: Callable[[], bool] | None = None, idle_s: float = 0.02,
        spin_budget_s: float = DEFAULT_BUDGET_S, one_call: bool = True) -> None:
    """Serve the simulator and the links until ``should_stop()`` (None: until stopped by a signal).

    When the SITL falls silent the autopilot says so once (STATUSTEXT) and
    simply has nothing to command: it never steps without sensor data. It
    says so again when the ticks come back.

    While the SITL runs flat out (``--speed max``: its next tick follows our
    answer within half of ``spin_budget_s``, its own compute time) the wait
    for the next tick spins before it blocks (``mav6.link.waiting``). A paced SITL
    (``--speed 1``, or 4: a tick every 1 ms of wall) sleeps between ticks and
    is never waited for by spinning.

    With ``one_call`` (the default) a tick is flown in one compiled call when it can be
    (:mod:`autopilot.wire_tick`: the same numbers as the general path, ``--no-one-call``).
    """
    freeze_startup_objects()
    wire = WireTick(process, sim) if one_call else None
    if wire is not None and not wire.usable:
        wire = None
    process.wire = wire
    sim_fd = sim.fileno()
    link_fds = set(links.filenos()) if links is not None else set()
    fds = [sim_fd] + sorted(link_fds)
    next_allowed = -float("inf")  # the links' next service, at the earliest (LINK_SERVICE_S)
    waiter = SpinWait(spin_budget_s)
    last_tick_wall = None
    answered_at = None  # perf_counter of the last answer sent
    sitl_turnaround_s = float("inf")  # from our answer to the SITL's next tick
    sim_lost = False
    sorted_link_fds = sorted(link_fds)
    while should_stop is None or not should_stop():
        spin = sitl_turnaround_s < 0.5 * waiter.budget_s
        ready = left = None
        if wire is not None and not spin and not sim_lost and (links is None or not process.commander.events):
            # a paced SITL: the ticks up to the commanders' next decision in one compiled loop, which waits for
            # them itself (autopilot.wire_tick.serve_ticks), until the links have something to do
            due = time.monotonic() + LOOP_IDLE_S
            if links is not None:  # (a service due before the next decision waits for it: Links.coalesce_s)
                due = min(due, max(next_allowed, links.next_service_wall_s + links.coalesce_s))
            why = wire.serve(due, sorted_link_fds)
            if why is not None:
                if wire.served:
                    last_tick_wall = time.monotonic()
                    answered_at = None  # (the turnaround is measured at the ticks the loop below answers)
                if why == WHY_DATAGRAM or why == WHY_ALLOC:
                    left = wire.left
                    ready = [sim_fd]
                elif why != WHY_DONE:  # the links' readiness, or the time for their service
                    ready = waiter.wait(fds, 0.0, spin=False)
        if ready is None:
            ready = waiter.wait(fds, idle_s, spin=spin)
        now = time.monotonic()
        if sim_fd in ready:
            if answered_at is not None:
                sitl_turnaround_s = time.perf_counter() - answered_at
                answered_at = None
            # one tick a turn (more waiting make the next wait return at once), bounded: a flood of datagrams
            # that are not ticks must not starve the links
            for _ in range(MAX_DATAGRAMS_PER_READ):
                declined = False  # (the compiled loop's datagram: its kernel declined it, or another sent it)
                if left is not None:  # (the compiled loop's: in the buffer already)
                    got, left, declined = left, None, True
                    if why == WHY_ALLOC:  # flown by the loop up to its allocation
                        wire.complete()
                        answered_at = time.perf_counter()
                        wire.after(now)
                        last_tick_wall = now
                        break
                else:
                    got = sim.read()
                if got is None:
                    break
                n, addr = got
                # the tick in one compiled call when it can be (autopilot.wire_tick), else the general path
                if wire is not None and not declined and addr == sim.peer and wire.fly(n):
                    answered_at = time.perf_counter()
                    wire.after(now)  # the commander and the log, while the SITL integrates
                else:
                    tick = sim.tick_from(n, addr)
                    if tick is None:
                        continue
                    cmd, armed = process.fly(tick)
                    commander = process.commander
                    sim.answer(tick.imu.time_us, cmd, armed,
                               commander.take_sim_injections() if commander.sim_injections else ())
                    answered_at = time.perf_counter()
                    process.after(now)  # the commander and the log, while the SITL integrates
                last_tick_wall = now
                if sim_lost:
                    sim_lost = False
                    process.commander.say("Simulator link regained")
                break
        if last_tick_wall is not None and not sim_lost and now - last_tick_wall > SIM_SILENCE_S:
            sim_lost = True
            process.commander.say("Simulator link lost: no sensor data", Severity.CRITICAL)
        if links is not None:
            if link_fds.intersection(ready):
                links.poll(now)
            # (after a poll only when what came asks for it: GcsLinkSet.poll; 20 Hz of offboard setpoints made
            # as many services of nothing)
            if sim_lost or process.commander.events or now >= max(next_allowed, links.next_service_wall_s):
                links.tick(now)
                next_allowed = now + LINK_SERVICE_S


__all__ = ["FlightProcess", "Links", "prepare_kernels", "run", "warm_up"]
