"""The flight process's loop: simulator ticks in, motor commands out, links serviced.

Single-threaded. Each HIL_SENSOR tick runs, in order: estimator (predict
with the IMU, then the magnetometer, barometer and GPS samples of the tick),
commander (mode logic → setpoint), flight core (phases → law → allocation),
and the answer goes back at once. Between ticks, and whenever the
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
from autopilot.core import FlightCore
from autopilot.estimation import Estimator, EstimatorConfig
from autopilot.flight_log import FlightLog
from autopilot.hil_link import SimLink, SimTick
from autopilot.params import ParamRegistry
from autopilot.rc import pack_axmode
from autopilot.truth_estimator import TruthEstimator
from autopilot.vehicle_status import BatteryState, GpsRaw, Severity
from mav6.geo import GeoOrigin
from mav6.link.waiting import DEFAULT_BUDGET_S, SpinWait
from mav6.vehicle import RotorSpec


class Links(Protocol):
    """The ground-station links (``autopilot.gcs.link.GcsLinkSet``)."""

    def filenos(self) -> list[int]: ...
    def poll(self, now_wall_s: float) -> int: ...
    def tick(self, now_wall_s: float) -> None: ...


class FlightProcess:
    """Everything of one vehicle's flight software, minus the sockets' loop."""

    def __init__(self, rotors: tuple[RotorSpec, ...], params: ParamRegistry, estimator: str = "ekf",
                 params_file: Path | None = None, log: FlightLog | None = None) -> None:
        if estimator not in ("ekf", "truth"):
            raise ValueError(f"--estimator must be 'ekf' or 'truth', not {estimator!r}")
        self.params = params
        self.params_file = params_file
        if params_file is not None:  # (a scratch process for the warm-up leaves the real one's file alone)
            params.save_to(params_file)  # saved at each accepted set, before its PARAM_VALUE echo (issue 18)
        self.estimator_kind = estimator
        self.ekf = Estimator(1, EstimatorConfig.from_params(params))
        self.truth = TruthEstimator()
        self.core = FlightCore(rotors, params, 1)
        self.commander = Commander(params, len(rotors))
        self._param_version = params.version
        self._last_t_us: int | None = None
        self.ticks = 0
        self.log = log

    def _origin(self) -> GeoOrigin | None:
        if self.estimator_kind == "truth":
            return self.truth.origin
        return self.ekf.geo_origin(0) if bool(self.ekf.origin_set[0]) else None

    def on_params_changed(self) -> None:
        """Apply changed parameters: gains take effect on the next tick, in flight too."""
        self._param_version = self.params.version
        self.core.configure(self.params)
        self.ekf.config = EstimatorConfig.from_params(self.params)

    def step(self, tick: SimTick, now_wall_s: float) -> tuple[np.ndarray, bool]:
        """One simulator tick → (motor commands (n,), armed)."""
        if self.params.version != self._param_version:
            self.on_params_changed()
        t_us = tick.imu.time_us
        dt_s = 0.004 if self._last_t_us is None else min(max((t_us - self._last_t_us) * 1e-6, 1e-4), 0.1)
        self._last_t_us = t_us
        self.ekf.predict(tick.imu)
        if tick.mag is not None:
            self.ekf.fuse_mag(tick.mag)
        if tick.baro is not None:
            self.ekf.fuse_baro(tick.baro)
        if tick.gps is not None:
            self.ekf.fuse_gps(tick.gps)
        if tick.truth is not None and self.estimator_kind == "truth":  # truth is for debugging only
            self.truth.update(tick.truth)
        est = self.truth.state() if self.estimator_kind == "truth" else self.ekf.state()
        if est is None:  # truth requested but the SITL sent none
            return np.zeros(self.core.allocator.n_rotors), False
        gps = None
        if tick.gps is not None:
            g = tick.gps
            gps = GpsRaw(int(g.fix_type[0]), int(g.satellites[0]), float(g.eph_m[0]), float(g.epv_m[0]),
                         float(g.lat_deg[0]), float(g.lon_deg[0]), float(g.alt_amsl_m[0]),
                         tuple(float(v) for v in g.vel_ned_m_s[0]))
        battery = None
        if tick.battery is not None:
            b = tick.battery
            battery = BatteryState(b.voltage_v, b.current_a, float(b.remaining_pct), b.consumed_mah, b.cells)
        self.commander.on_sensors(tick.imu, tick.mag, tick.baro)  # for HIGHRES_IMU (issue 18)
        origin = self._origin() if self.commander.origin is None else None  # the commander keeps its first
        decision = self.commander.on_estimate(est, origin, t_us, now_wall_s, gps, battery)
        out = self.core.step(est, decision.setpoint, decision.flying, decision.armed, dt_s,
                             decision.overrides, decision.available, decision.force_loops, decision.no_position)
        self.commander.on_output(out)
        self.ticks += 1
        if self.log is not None:
            self.log.record(t_us, est, decision.setpoint, int(out.phase[0]), bool(decision.armed[0]),
                            bool(decision.flying[0]), float(out.law.thrust_n[0]), out.motor_cmd[0],
                            pack_axmode(self.commander.manual.modes))
        return out.motor_cmd[0], self.commander.armed


def warm_up(rotors: tuple[RotorSpec, ...], params: ParamRegistry) -> None:
    """Run every per-tick kernel once on a scratch vehicle (``autopilot.warmup``)."""
    from autopilot.warmup import everything

    everything(rotors, params)


def prepare_kernels(process: FlightProcess, links: Links | None, rotors: tuple[RotorSpec, ...],
                    params: ParamRegistry, say=None, jobs: int | None = None) -> None:
    """Load every kernel (compiling a cold cache first) while the ground-station links are served.

    On a cold cache (``mav6.kernels``) the compile runs in child processes,
    ``jobs`` at a time (default: the cores), and the terminal and every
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
                compile_groups(AUTOPILOT, jobs, progress)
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


def run(process: FlightProcess, sim: SimLink, links: Links | None = None,
        should_stop: Callable[[], bool] = lambda: False, idle_s: float = 0.02,
        spin_budget_s: float = DEFAULT_BUDGET_S) -> None:
    """Serve the simulator and the links until ``should_stop()``.

    When the SITL falls silent the autopilot says so once (STATUSTEXT) and
    simply has nothing to command: it never steps without sensor data. It
    says so again when the ticks come back.

    While the SITL runs flat out (``--speed max``: its next tick follows our
    answer within half of ``spin_budget_s``, its own compute time) the wait
    for the next tick spins before it blocks (``mav6.link.waiting``). A paced SITL
    (``--speed 1``, or 4: a tick every 1 ms of wall) sleeps between ticks and
    is never waited for by spinning.
    """
    sim_fd = sim.fileno()
    fds = [sim_fd] + (links.filenos() if links is not None else [])
    waiter = SpinWait(spin_budget_s)
    last_tick_wall = None
    answered_at = None  # perf_counter of the last answer sent
    sitl_turnaround_s = float("inf")  # from our answer to the SITL's next tick
    sim_lost = False
    while not should_stop():
        ready = waiter.wait(fds, idle_s, spin=sitl_turnaround_s < 0.5 * waiter.budget_s)
        now = time.monotonic()
        if sim_fd in ready:
            if answered_at is not None:
                sitl_turnaround_s = time.perf_counter() - answered_at
                answered_at = None
            for tick in sim.receive():
                cmd, armed = process.step(tick, now)
                sim.answer(tick.imu.time_us, cmd, armed, process.commander.take_sim_injections())
                answered_at = time.perf_counter()
                last_tick_wall = now
                if sim_lost:
                    sim_lost = False
                    process.commander.say("Simulator link regained")
        if last_tick_wall is not None and not sim_lost and now - last_tick_wall > SIM_SILENCE_S:
            sim_lost = True
            process.commander.say("Simulator link lost: no sensor data", Severity.CRITICAL)
        if links is not None:
            links.poll(now)
            links.tick(now)


__all__ = ["FlightProcess", "Links", "prepare_kernels", "run", "warm_up"]
