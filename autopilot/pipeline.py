"""The tick pipeline: one tick's sensor samples to motor commands, for N vehicles.

The one place where the flight software's per-tick order is written. On the
tick's critical path (:meth:`TickPipeline.fly`, the answer waits for it):

1. parameters changed since the last tick take effect (gains, estimator);
2. the estimator predicts with the IMU, then fuses the magnetometer, the
   barometer and the GPS samples that came with the tick;
3. the flight core flies the commanders' last decision: Table I phases, the
   law, the allocation, the motor-failure detector (one compiled call,
   ``FlightCore.run``, its arguments made ready after the last tick).

Once the answer is out (:meth:`TickPipeline.decide`, while the simulator integrates):

4. the core completes its output (``FlightCore.finish``) and the commanders
   hear what it did (phase changes, a failed motor);
5. the commanders (one per vehicle, or a vectorised stand-in that behaves as
   they do) turn this tick's estimate into the next tick's setpoint and the
   decision of who flies; the core prepares the next tick's call for it.

So a decision acts one tick (4 ms) after the estimate it was made from, as in
PX4, whose rate and attitude controllers fly the last setpoint the commander and
navigator published. The commanders are Python (~55 µs a tick); the lockstep
answer does not wait for them (README "Performance").

The commanders decide at ``COM_RATE_HZ`` (50 Hz by default: every fifth
250 Hz tick), the estimator and the flight core at every tick, as PX4 runs
its flight-mode manager and land detector at 50 Hz and its estimator and
controllers at the sensors' rate. Between two decisions the core flies the
last one again (prepared once: ``FlightCore.run``) and nothing of the
commanders runs; the samples that came between (a GPS fix, the battery, the
magnetometer and barometer for HIGHRES_IMU) reach them with the next decision,
and a motor failure declared between is seen from the detector's latched set.
While a touchdown may be near (flying and asked down, touching, or a pilot's
or offboard thrust flown) the commander asks to decide at every tick
(``TickDecision.every_tick``): the land detector's ground contact must hold
the motor-failure detector from the first tick the ground pushes on the gear.
Which ticks decide depends on simulated time only, so a batch and the flight
process decide at the same ticks, and a flight is as reproducible as before.
Why: at ``--speed 1`` the commanders' Python was half of the flight process's
CPU (README "Performance"), for decisions that a pilot, a mission or a
failsafe does not need 250 times a second.

It is called by the flight process (``autopilot.runner``, N = 1, samples
decoded from the wire), by the batch (``gcs_tools.batch``, N vehicles, the
same samples rounded as the wire rounds them, ``mav6.hil_wire``) and by the
in-process tests (``tests/inprocess.py``). No sockets and no clocks: the
caller passes the tick's samples and the wall-clock time (the commander's
link timeouts count wall time).

Which commanders fly a batch: :class:`Commanders` holds one real
:class:`autopilot.commander.Commander` per vehicle, so a batch flies exactly
what the flight process flies (missions, RTL, failsafes, the motor-failure
action); it costs about 80 µs per vehicle and tick (the commander is Python; bench/pipeline.py).
:class:`ScriptedGotos` is the commander's scripted goto (``--goto``)
vectorised over N, about 0.1 µs per vehicle and tick, for the goto
campaigns; ``tests/integration/test_batch_agreement.py`` holds the two to
the same flight bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from autopilot.commander import Commander, TickDecision
from autopilot.control import AxisOverrides, Setpoint
from autopilot.core import CoreOutput, FlightCore
from autopilot.estimation import Estimator, EstimatorConfig
from autopilot.gcs.interface import BatteryState, GpsRaw
from autopilot.hil_link import SimTick
from autopilot.messages import EstimatedState
from autopilot.params import ParamDef, ParamRegistry
from autopilot.truth_estimator import TruthEstimator
from mav6.geo import GeoOrigin
from mav6.vehicle import RotorSpec

DT_DEFAULT_S = 0.004  # the first tick's dt (one 250 Hz period)
DT_MIN_S, DT_MAX_S = 1e-4, 0.1  # a tick's dt is clamped to this: a stalled or repeated tick cannot kick the law

PIPELINE_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("COM_RATE_HZ", 50.0, 10.0, 1000.0, "Hz",
             "Rate of the commander's decisions (modes, navigator, pilot's axes, failsafes, land detector); the "
             "estimator and the control law run at every simulator tick. At or above the tick rate (250 Hz): "
             "every tick"),
)


def decision_period_ticks(rate_hz: float, dt_s: float) -> int:
    """How many ticks of ``dt_s`` a decision at ``rate_hz`` lasts (at least one)."""
    return max(1, round(1.0 / (rate_hz * dt_s)))


def tick_dt_s(t_us: int, last_t_us: int | None) -> float:
    """The control step between two ticks' sensor times, clamped."""
    if last_t_us is None:
        return DT_DEFAULT_S
    return min(max((t_us - last_t_us) * 1e-6, DT_MIN_S), DT_MAX_S)


class CommanderSet(Protocol):
    """Who decides each vehicle's setpoint: N commanders seen as one."""

    n: int

    def decide(self, tick: SimTick, est: EstimatedState, origins: Sequence[GeoOrigin | None] | None,
               t_us: int, now_wall_s: float) -> TickDecision: ...

    def needs_origin(self) -> np.ndarray: ...  # (N,) bool: still waiting for its estimator's origin

    def on_output(self, out: CoreOutput) -> None: ...

    @property
    def armed(self) -> np.ndarray: ...  # (N,) bool


def row(x, i: int):
    """Vehicle ``i`` of an N-vehicle record (dataclasses of (N, ...) arrays, nested), read as the record
    is: ``row(est, i).pos_ned_m`` is ``est.pos_ned_m[i:i + 1]`` (N = 1). Fields are sliced when first
    read (a commander reads a few of the core output's forty), which a copy of the record would not."""
    if isinstance(x, np.ndarray):
        return x[i:i + 1]
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _Row(x, i)
    return x


class _Row:
    """One vehicle's view of an N-vehicle record (see :func:`row`); each field is sliced once, when read."""

    def __init__(self, record, i: int) -> None:
        self._record, self._i = record, i

    def __getattr__(self, name: str):  # only for names not yet in the instance's __dict__
        if name.startswith("__"):
            raise AttributeError(name)
        value = row(getattr(self._record, name), self._i)
        setattr(self, name, value)
        return value


def _gps_raw(tick: SimTick, i: int) -> GpsRaw | None:
    g = tick.gps
    if g is None:
        return None
    return GpsRaw(int(g.fix_type[i]), int(g.satellites[i]), float(g.eph_m[i]), float(g.epv_m[i]),
                  float(g.lat_deg[i]), float(g.lon_deg[i]), float(g.alt_amsl_m[i]),
                  tuple(float(v) for v in g.vel_ned_m_s[i]))


def _battery(tick: SimTick) -> BatteryState | None:
    b = tick.battery
    if b is None:
        return None
    return BatteryState(b.voltage_v, b.current_a, float(b.remaining_pct), b.consumed_mah, b.cells)


class Commanders:
    """One real commander per vehicle (the flight process has one)."""

    def __init__(self, commanders: Sequence[Commander]) -> None:
        self.each = list(commanders)
        self.n = len(self.each)

    @property
    def armed(self) -> np.ndarray:
        return np.array([c.armed for c in self.each])

    def needs_origin(self) -> np.ndarray:
        return np.array([c.origin is None for c in self.each])

    def decide(self, tick: SimTick, est: EstimatedState, origins: Sequence[GeoOrigin | None] | None,
               t_us: int, now_wall_s: float) -> TickDecision:
        if self.n == 1:  # the flight process: the tick's records are the vehicle's own
            c = self.each[0]
            c.on_sensors(tick.imu, tick.mag, tick.baro)  # for HIGHRES_IMU (issue 18)
            return c.on_estimate(est, origins[0] if origins else None, t_us, now_wall_s, _gps_raw(tick, 0),
                                 _battery(tick))
        battery = _battery(tick)
        decisions = [c.on_estimate(row(est, i), origins[i] if origins else None, t_us, now_wall_s,
                                   _gps_raw(tick, i), battery) for i, c in enumerate(self.each)]
        return stack_decisions(decisions, self.each[0].n_rotors)

    def on_output(self, out: CoreOutput) -> None:
        if self.n == 1:
            self.each[0].on_output(out)
            return
        for i, c in enumerate(self.each):
            c.on_output(row(out, i))


def stack_decisions(decisions: Sequence[TickDecision], n_rotors: int) -> TickDecision:
    """N one-vehicle decisions as one N-vehicle decision (an absent part is each field's neutral value)."""
    def cat(get, neutral):
        parts = [get(d) for d in decisions]
        if all(p is None for p in parts):
            return None
        return np.concatenate([neutral() if p is None else p for p in parts])

    sps = [d.setpoint for d in decisions]
    sp = Setpoint(np.concatenate([s.pos_ned_m for s in sps]), np.concatenate([s.vel_ned_m_s for s in sps]),
                  np.concatenate([s.yaw_rad for s in sps]))
    overrides = None
    if any(d.overrides is not None for d in decisions):
        none = AxisOverrides(np.zeros((1, 2)), np.zeros((1, 2), bool), np.zeros(1), np.zeros(1, bool),
                             np.zeros(1), np.zeros(1, bool))
        ov = [d.overrides or none for d in decisions]
        overrides = AxisOverrides(*(np.concatenate([getattr(o, f.name) for o in ov])
                                    for f in dataclasses.fields(AxisOverrides)))
    return TickDecision(sp, np.concatenate([d.flying for d in decisions]),
                        np.concatenate([d.armed for d in decisions]), overrides,
                        cat(lambda d: d.available, lambda: np.ones((1, n_rotors), dtype=bool)),
                        cat(lambda d: d.force_loops, lambda: np.zeros((1, 4), dtype=bool)),
                        cat(lambda d: d.no_position, lambda: np.zeros(1, dtype=bool)),
                        cat(lambda d: d.ground_contact, lambda: np.zeros(1, dtype=bool)),
                        any(d.every_tick for d in decisions))


class ScriptedGotos:
    """The commander's scripted goto (:meth:`Commander.script_goto`), vectorised over N.

    Each vehicle arms at the first tick its estimate is ready (attitude,
    heading, position, velocity) and flies to its target; nothing else (no
    modes, no failsafes). For goto campaigns of many vehicles, where N real
    commanders would cost more than the rest of the flight software together."""

    def __init__(self, n: int, target_ned_m, yaw_rad) -> None:
        """``target_ned_m`` (3,) or (n, 3); ``yaw_rad`` a number or (n,)."""
        self.n = n
        self._armed = np.zeros(n, dtype=bool)
        self.sp = Setpoint(np.broadcast_to(np.asarray(target_ned_m, dtype=float), (n, 3)).copy(), np.zeros((n, 3)),
                           np.broadcast_to(np.asarray(yaw_rad, dtype=float), (n,)).copy())
        self.arm_time_us = np.full(n, -1, dtype=np.int64)

    @property
    def armed(self) -> np.ndarray:
        return self._armed

    def needs_origin(self) -> np.ndarray:
        return np.zeros(self.n, dtype=bool)

    def decide(self, tick: SimTick, est: EstimatedState, origins, t_us: int, now_wall_s: float) -> TickDecision:
        ready = est.attitude_ok & est.heading_ok & est.position_ok & est.velocity_ok
        newly = ready & ~self._armed
        if np.count_nonzero(newly):  # (numpy's any() costs 3x as much a tick)
            self._armed |= newly
            self.arm_time_us[newly] = t_us
        # flying once armed: the target is above the vehicle, as the commander decides it
        return TickDecision(self.sp, self._armed.copy(), self._armed.copy(), None, None)

    def on_output(self, out: CoreOutput) -> None:
        pass


@dataclasses.dataclass(slots=True)
class TickResult:
    motor_cmd: np.ndarray  # (N, n) in [0, 1], as the core commanded (the caller zeroes a disarmed one)
    armed: np.ndarray  # (N,) bool: the decision the core flew (a disarm the tick decides counts from the next)
    est: EstimatedState
    decision: TickDecision  # what the core flew: the commanders' decision after the previous tick
    tick: SimTick
    t_us: int
    out: CoreOutput | None = None  # the core's whole output: set by TickPipeline.decide (FlightCore.finish)
    decided: bool = False  # the commanders decided at this tick (TickPipeline.decide)


class TickPipeline:
    """Estimator → commanders → flight core for N vehicles, one tick per :meth:`step`."""

    def __init__(self, rotors: tuple[RotorSpec, ...], params: ParamRegistry, commanders: CommanderSet,
                 estimator: str = "ekf") -> None:
        if estimator not in ("ekf", "truth"):
            raise ValueError(f"--estimator must be 'ekf' or 'truth', not {estimator!r}")
        if estimator == "truth" and commanders.n != 1:
            raise ValueError("the truth estimator is for one vehicle (debugging), not a batch")
        self.params = params
        self.n = commanders.n
        self.commanders = commanders
        self.estimator_kind = estimator
        self.ekf = Estimator(self.n, EstimatorConfig.from_params(params))
        self.truth = TruthEstimator()
        self.core = FlightCore(rotors, params, self.n)
        self._param_version = params.version
        # the last tick's time (-1: none yet) and control step (fly), in arrays that the flight process's
        # compiled tick writes too (autopilot.wire_tick); _last_t_us and _dt_s are properties over them
        self.clock = np.array([-1], dtype=np.int64)
        self.dt = np.array([DT_DEFAULT_S])
        # the commanders' latest decision (decide), which the next tick flies; before their first, nothing
        # (an attribute, not a property: it is read twice a tick, and a Python call costs most at --speed 1)
        self.decision: TickDecision = self.idle_decision()
        self._ticks_to_decision = 0  # ticks until the commanders decide again (0: none yet, at the next decide)
        # the samples of the ticks since the last decision, for the next (None: none came)
        self._held_mag = self._held_baro = self._held_gps = self._held_battery = None
        self._origins_done = False  # every commander has its origin (decide)

    _last_t_us = property(lambda self: None if self.clock[0] < 0 else int(self.clock[0]),
                          lambda self, v: self.clock.__setitem__(0, -1 if v is None else v))
    _dt_s = property(lambda self: float(self.dt[0]), lambda self, v: self.dt.__setitem__(0, v))

    def origins(self) -> list[GeoOrigin | None]:
        """Each vehicle's estimator origin (home), None until it is set."""
        if self.estimator_kind == "truth":
            return [self.truth.origin]
        return [self.ekf.geo_origin(i) if bool(self.ekf.origin_set[i]) else None for i in range(self.n)]

    def on_params_changed(self) -> None:
        """Apply changed parameters: gains take effect on the next tick, in flight too."""
        self._param_version = self.params.version
        self.core.configure(self.params)
        self.ekf.config = EstimatorConfig.from_params(self.params)

    def estimate(self, tick: SimTick) -> EstimatedState | None:
        """Steps 1-2: the estimate after this tick's samples (None: truth asked for and none came)."""
        if self.params.version != self._param_version:
            self.on_params_changed()
        est = self.ekf.step(tick.imu, tick.mag, tick.baro, tick.gps)
        if self.estimator_kind != "truth":
            return est
        # (the filter runs beside the truth, which is for debugging only)
        if tick.truth is not None:
            self.truth.update(tick.truth)
        return self.truth.state()

    def idle_decision(self) -> TickDecision:
        """What the core flies before the commanders' first decision: nothing (disarmed, not flying)."""
        n = self.n
        no = np.zeros(n, dtype=bool)
        return TickDecision(Setpoint(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)), no, no, None, None)

    def fly(self, tick: SimTick) -> TickResult | None:
        """Steps 1, 2 and 4: the tick's critical path, from its samples to its motor commands. The core
        flies the commanders' decision made after the previous tick (:meth:`decide`), as PX4's
        controllers fly the last setpoint the commander and navigator published; so the answer goes
        back without waiting for the commanders (Python) to run. None when there is no estimate to fly
        on (the motors stay off)."""
        t_us = int(tick.imu.time_us)
        dt_s = self._dt_s = tick_dt_s(t_us, self._last_t_us)
        self._last_t_us = t_us
        est = self.estimate(tick)
        if est is None:
            return None
        d = self.decision
        cmd = self.core.run(est, d.setpoint, d.flying, d.armed, dt_s, d.overrides, d.available, d.force_loops,
                            d.no_position, d.ground_contact)
        return TickResult(cmd, d.armed.copy(), est, d, tick, t_us)

    def decide(self, r: TickResult, now_wall_s: float) -> None:
        """Steps 5 and 3, once the tick's answer is out, at ``COM_RATE_HZ`` (see the module docstring;
        ``r.decided`` says whether the commanders decided at this tick): the commanders hear what the core did
        (phase changes, a failed motor; a motor-failure action may disarm), then decide the next
        ticks' setpoint from this tick's estimate; the core gets the next tick ready for that decision
        (``FlightCore.prepare``), so the next tick's critical path is its kernel call."""
        if self._ticks_to_decision > 1:
            tick = r.tick
            self.between_decisions(tick.mag, tick.baro, tick.gps, tick.battery)
            return
        tick = self._with_held(r.tick)
        r.decided = True
        self.output(r)
        self.commanders.on_output(r.out)
        # the origin is looked up only until each commander has its own (it keeps the first, and never gives
        # it back: once none needs one, the question is not asked again)
        origins = None
        if not self._origins_done:
            if np.count_nonzero(self.commanders.needs_origin()):
                origins = self.origins()
            else:
                self._origins_done = True
        d = self.decision = self.commanders.decide(tick, r.est, origins, r.t_us, now_wall_s)
        self._ticks_to_decision = 1 if d.every_tick else decision_period_ticks(self.params.table["COM_RATE_HZ"],
                                                                               self._dt_s)
        self.core.prepare(d.setpoint, d.flying, d.armed, d.overrides, d.available, d.force_loops, d.no_position,
                          d.ground_contact)
        self.ekf.prepare_state(kept=self._ticks_to_decision == 1)

    def between_decisions(self, mag, baro, gps, battery, ticks: int = 1) -> None:
        """:meth:`decide` at ``ticks`` ticks between two decisions (``_ticks_to_decision`` above ``ticks`` before
        them), given the last sample of each kind they brought (None: none came): held for the next decision (a
        tick without a sample leaves the last held), and the next estimate's arrays made ready (kept when the
        next tick decides)."""
        self._ticks_to_decision -= ticks
        if mag is not None:
            self._held_mag = mag
        if baro is not None:
            self._held_baro = baro
        if gps is not None:
            self._held_gps = gps
        if battery is not None:
            self._held_battery = battery
        self.ekf.prepare_state(kept=self._ticks_to_decision == 1)

    def _with_held(self, tick: SimTick) -> SimTick:
        """``tick`` with the samples held since the last decision where it has none of its own."""
        mag, baro, gps, battery = self._held_mag, self._held_baro, self._held_gps, self._held_battery
        if mag is None and baro is None and gps is None and battery is None:
            return tick
        self._held_mag = self._held_baro = self._held_gps = self._held_battery = None
        return SimTick(tick.imu, mag if tick.mag is None else tick.mag, baro if tick.baro is None else tick.baro,
                       gps if tick.gps is None else tick.gps, tick.truth,
                       battery if tick.battery is None else tick.battery)

    def output(self, r: TickResult) -> CoreOutput:
        """The tick's whole core output (``FlightCore.finish``): made by :meth:`decide` when the
        commanders decide (kept: the commanders hold it until their next decision), else now, for a
        caller that reads it in its tick (the log, a batch)."""
        if r.out is None:
            r.out = self.core.finish(kept=r.decided)
        return r.out

    def step(self, tick: SimTick, now_wall_s: float) -> TickResult | None:
        """One tick where nothing waits for its answer (a batch, the in-process tests): :meth:`fly`,
        then :meth:`decide`; the result's output is complete."""
        r = self.fly(tick)
        if r is not None:
            self.decide(r, now_wall_s)
            self.output(r)
        return r


__all__ = ["PIPELINE_PARAMS", "CommanderSet", "Commanders", "ScriptedGotos", "TickPipeline", "TickResult",
           "decision_period_ticks", "row", "stack_decisions", "tick_dt_s"]
