"""Batch flights: N vehicles at once, in-process, without sockets.

The same functions as the two processes, vectorised over N: the SITL's
:class:`sitl.simulation.Simulation` (physics and sensors), the autopilot's
:class:`autopilot.estimation.Estimator`, and its
:class:`autopilot.core.FlightCore` (Table I phases, law, allocation). What
the simulator link's wire does to the numbers (float32 sensor fields, degE7
GPS, float32 motor commands) is applied by :mod:`mav6.hil_wire`, so a batch
flight with no dispersion is the lockstep MAVLink flight, bit for bit
(tests/integration/test_batch_agreement.py).

The flight is the autopilot's ``--goto`` (the paper's reference flight by
default): each vehicle arms at the first tick its estimator is ready, as the
commander's scripted goto does, and flies to the target. Seeded dispersions
vary the truth (the autopilot keeps its nominal model): mass, inertia, wind,
sensor-noise realisations (one generator per run), and a motor failure at a
random time.

Importable API: :func:`run_batch` with a :class:`BatchConfig`; the command
line is ``python -m gcs_tools batch``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from autopilot.commander import Commander
from autopilot.gcs.interface import MissionItemReachedEvent
from autopilot.hil_link import SimTick
from autopilot.messages import BaroSample, GpsSample, ImuSample, MagSample
from autopilot.pipeline import Commanders, ScriptedGotos, TickPipeline
from autopilot.registry import build_registry
from mav6 import hil_wire
from mav6.kernel_math import quat_to_euler
from mav6.vehicle import VehicleConfig, load_vehicle
from sitl.dynamics import POS, QUAT, VEL, BodyArrays
from sitl.environment import WindConfig
from sitl.sensors import SensorFrame
from sitl.simulation import SimConfig, Simulation

ARRIVAL_RADIUS_M = 0.5
ARRIVAL_TILT_RAD = math.radians(2.0)
CRASH_TILT_RAD = math.radians(60.0)  # tilted past this: a crash
TOUCHDOWN_MAX_M_S = 2.0  # a landing touching down faster than this is a crash (PX4 lands at MPC_LAND_SPEED 0.7)


@dataclass(frozen=True)
class Dispersion:
    """Seeded 1-sigma (or range) dispersions of the truth; zeros = the nominal vehicle."""

    mass_rel: float = 0.0  # relative 1-sigma of the mass
    inertia_rel: float = 0.0  # relative 1-sigma of the inertia (all axes together)
    wind_max_m_s: float = 0.0  # steady wind, speed uniform in [0, max], direction uniform
    turbulence_m_s: float = 0.0  # Gauss–Markov turbulence, 1-sigma per axis (SITL --wind's third number)
    heading_random: bool = False  # each flight's target heading uniform in (-180°, 180°]
    target_radius_m: float = 0.0  # each target moved horizontally, uniform over a disc of this radius
    motor_fail_prob: float = 0.0  # probability that one random motor stops ...
    motor_fail_window_s: tuple[float, float] = (10.0, 40.0)  # ... at a uniform time in this window
    motor_fail_thrust_left: float = 0.0  # ... keeping this fraction of its thrust (0: stopped)
    cg_offset_m: float = 0.0  # 1-sigma of the centre of gravity's offset, forward and right each, m (2-sigma clip)
    motor_tau_rel: float = 0.0  # relative 1-sigma of the motors' time constant (2-sigma clip)
    sensor_noise_scale: tuple[float, float] = (1.0, 1.0)  # every sensor's noise times a factor uniform in this
    gust_prob: float = 0.0  # probability of one gust per flight ...
    gust_max_m_s: float = 0.0  # ... of a speed uniform up to this, from a uniform direction, horizontal ...
    gust_window_s: tuple[float, float] = (10.0, 40.0)  # ... starting at a uniform time in this window ...
    gust_duration_s: float = 2.0  # ... and lasting this long


@dataclass(frozen=True)
class BatchConfig:
    n: int = 100
    duration_s: float = 60.0
    seed: int = 0
    target_ned_m: tuple[float, float, float] = (15.0, 20.0, -30.0)
    yaw_rad: float = 0.0
    dispersion: Dispersion = Dispersion()
    params: dict[str, float] = field(default_factory=dict)  # autopilot parameter overrides
    record_every: int = 25  # trajectory samples every this many ticks (10 Hz)
    arrival_radius_m: float = ARRIVAL_RADIUS_M  # arrived: this close, tilt under arrival_tilt_rad, ...
    arrival_tilt_rad: float = ARRIVAL_TILT_RAD  # (in wind the vehicle holds tilted: inf)
    arrival_speed_m_s: float = math.inf  # ... and slower than this
    wind_ned_m_s: tuple | None = None  # (n, 3) steady wind of each flight, NED m/s, instead of the drawn one
    # who flies the goto: "vectorised" (autopilot.pipeline.ScriptedGotos, ~0.1 µs a vehicle-tick) or "real"
    # (one autopilot.commander.Commander per vehicle, ~80 µs: modes, failsafes and the motor-failure action run)
    commander: str = "vectorised"
    # what each vehicle flies: "goto" (target_ned_m) or "mission" (these items, a .plan's or .waypoints' as
    # gcs_tools.mission reads them: started in AUTO_MISSION and armed once the pre-arm checks pass, as a pilot
    # would; flown by the real commander, so its RTL, land and DO items, failsafes and actions run)
    scenario: str = "goto"
    mission: tuple = ()  # (MissionItem, ...)
    # explicit motor failures on top of the drawn ones: (flight index, motor index 0-based, time s, thrust left 0..1)
    motor_failures: tuple[tuple[int, int, float, float], ...] = ()


@dataclass
class BatchResult:
    config: BatchConfig
    t_s: np.ndarray  # (T,) recorded times
    pos_ned_m: np.ndarray  # (T, N, 3) truth
    euler_rad: np.ndarray  # (T, N, 3) truth
    arrival_s: np.ndarray  # (N,) s after arming, NaN = never
    overshoot_m: np.ndarray  # (N,) farthest past the target along the approach, m
    worst_tilt_deg: np.ndarray  # (N,)
    final_error_m: np.ndarray  # (N,)
    crashed: np.ndarray  # (N,) bool: tilted past 60°, or hit the ground (a goto: at all after take-off; a
    #                       mission: faster than TOUCHDOWN_MAX_M_S)
    motor_fail_s: np.ndarray  # (N,) failure time, NaN = none
    mass_kg: np.ndarray  # (N,) true mass
    targets_ned_m: np.ndarray | None = None  # (N, 3) each flight's target (a mission's: where it ends)
    end_slack_m: float = 0.0  # a mission that lands "here": how far from its target it may end (_mission_end_ned_m)
    # what the real commanders did (NaN / 0 / empty with the vectorised goto, which has none of it)
    disarmed_s: np.ndarray | None = None  # (N,) s after arming when it disarmed again (landed), NaN = never
    motor_detected_s: np.ndarray | None = None  # (N,) when the detector declared a motor failed, NaN = never
    items_reached: np.ndarray | None = None  # (N,) mission items reached (MISSION_ITEM_REACHED)
    failsafes: list[tuple[str, ...]] | None = None  # per flight, the failsafes that fired, in order
    armed_at_s: np.ndarray | None = None  # (N,) simulated time of arming, NaN = never
    energy_wh: np.ndarray | None = None  # (N,) drawn from the battery over the flight (∫ V·I dt), Wh
    # the newer drawn inputs: CG offset (N, 2) forward/right m, motor time constant (N,) s, sensor-noise
    # factor (N,), gust start (N,) s (NaN = none) and its wind (N, 3) NED m/s
    cg_offset_m: np.ndarray | None = None
    motor_tau_s: np.ndarray | None = None
    noise_scale: np.ndarray | None = None
    gust_s: np.ndarray | None = None
    gust_ned_m_s: np.ndarray | None = None
    wind_ned_m_s: np.ndarray | None = None  # (N, 3) each flight's steady wind (air velocity, NED)

    @property
    def success(self) -> np.ndarray:
        """A goto: arrived, still within the arrival radius at the end, and never crashed.
        A mission: landed and disarmed within the arrival radius of where it ends, and never crashed."""
        near = (self.final_error_m < self.config.arrival_radius_m + self.end_slack_m) & ~self.crashed
        if self.config.scenario == "mission":
            return np.isfinite(self.disarmed_s) & near
        return np.isfinite(self.arrival_s) & near

    def summary(self) -> dict[str, float]:
        a = self.arrival_s[np.isfinite(self.arrival_s)]
        return {
            "flights": float(len(self.arrival_s)),
            "success_rate": float(np.mean(self.success)),
            "arrival_median_s": float(np.median(a)) if a.size else math.nan,
            "arrival_p95_s": float(np.percentile(a, 95)) if a.size else math.nan,
            "overshoot_median_m": float(np.median(self.overshoot_m)),
            "overshoot_max_m": float(np.max(self.overshoot_m)),
            "worst_tilt_median_deg": float(np.median(self.worst_tilt_deg)),
            "worst_tilt_max_deg": float(np.max(self.worst_tilt_deg)),
            "final_error_median_m": float(np.median(self.final_error_m)),
            "final_error_p95_m": float(np.percentile(self.final_error_m, 95)),
        }


def wire_samples(frame: SensorFrame, time_us: int) -> SimTick:
    """One sensor frame of N vehicles as the autopilot decodes it from the wire (its roundings applied):
    the tick pipeline's input (the in-process tests use it too)."""
    f32 = hil_wire.f32
    imu = ImuSample(time_us, f32(frame.imu.accel_frd_m_s2), f32(frame.imu.gyro_frd_rad_s))
    mag = MagSample(time_us, f32(frame.mag_frd_gauss)) if frame.mag_updated else None
    baro = BaroSample(time_us, f32(frame.pressure_hpa), f32(frame.temperature_c)) if frame.baro_updated else None
    gps = None
    g = frame.gps
    if g is not None:
        n = g.lat_deg.shape[0]
        gps = GpsSample(
            time_us=time_us, lat_deg=hil_wire.deg_e7(g.lat_deg), lon_deg=hil_wire.deg_e7(g.lon_deg),
            alt_amsl_m=hil_wire.gps_alt_m(g.alt_amsl_m), vel_ned_m_s=hil_wire.gps_vel_m_s(g.vel_ned_m_s),
            fix_type=np.full(n, g.fix_type), satellites=np.full(n, g.satellites),
            eph_m=np.full(n, float(hil_wire.gps_accuracy_m(g.eph_m))),
            epv_m=np.full(n, float(hil_wire.gps_accuracy_m(g.epv_m))))
    return SimTick(imu, mag, baro, gps, None, None)


def make_commanders(config: BatchConfig, n_rotors: int, params, target: np.ndarray, yaw: np.ndarray):
    """The batch's commanders: the scripted goto vectorised, or one real commander per vehicle."""
    if config.commander == "vectorised":
        return ScriptedGotos(config.n, target, yaw)
    if config.commander != "real":
        raise ValueError(f"commander must be 'vectorised' or 'real', not {config.commander!r}")
    each = []
    for i in range(config.n):
        c = Commander(params, n_rotors)
        if config.scenario == "mission":
            c.replace_mission(config.mission)
        else:
            c.script_goto(target[i], float(yaw[i]))
        each.append(c)
    return Commanders(each)


def check_scenario(config: BatchConfig, n_rotors: int) -> None:
    """A campaign that cannot be flown is refused before it starts, with the reason."""
    from autopilot.mission import check_mission

    if config.scenario not in ("goto", "mission"):
        raise ValueError(f"scenario must be 'goto' or 'mission', not {config.scenario!r}")
    if config.scenario == "mission":
        if config.commander != "real":
            raise ValueError("a mission is flown by the real commander: commander='real'")
        if not config.mission:
            raise ValueError("scenario 'mission' needs mission items")
        issue = check_mission(config.mission)
        if issue is not None:
            raise ValueError(f"the mission cannot be flown: {issue.text}")
    for flight, motor, t_s, left in config.motor_failures:
        if not (0 <= flight < config.n and 0 <= motor < n_rotors and t_s >= 0 and 0.0 <= left <= 1.0):
            raise ValueError(f"motor failure {(flight, motor, t_s, left)}: wants (flight 0..{config.n - 1}, "
                             f"motor 0..{n_rotors - 1}, time >= 0 s, thrust left 0..1)")


def _mission_end_ned_m(items, vehicle: VehicleConfig, acceptance_m: float) -> tuple[np.ndarray, float]:
    """Where a mission leaves the vehicle, and how far from there it may end for a reason of the
    mission's own: home after an RTL, else its last item with a position. A LAND without one lands
    where the vehicle is (PX4's): on the ground below the last waypoint, anywhere within that
    waypoint's acceptance radius (its param2, else ``acceptance_m``, NAV_ACC_RAD) of it."""
    from autopilot.mission import MavCmd, item_pos_ned_m
    from mav6.geo import GeoOrigin

    home = GeoOrigin(vehicle.home.lat_deg, vehicle.home.lon_deg, vehicle.home.alt_amsl_m)
    end, slack, radius = np.zeros(3), 0.0, 0.0
    for item in items:
        if item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            end, slack = np.zeros(3), 0.0
        elif item.command in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF) and (item.x or item.y):
            end, slack = item_pos_ned_m(item, home), 0.0
            radius = item.param2 if item.command == MavCmd.NAV_WAYPOINT and item.param2 > 0 else acceptance_m
            if item.command == MavCmd.NAV_LAND:
                end[2] = 0.0
        elif item.command == MavCmd.NAV_LAND:  # land here
            end, slack = np.array([end[0], end[1], 0.0]), radius
    return end, slack


def _start_missions(commanders: Commanders, waiting: np.ndarray) -> None:
    """Each vehicle still ``waiting`` (never armed): AUTO_MISSION, then arm once the pre-arm checks pass."""
    from autopilot.gcs.interface import FlightMode

    for c in (c for c, w in zip(commanders.each, waiting, strict=True) if w):
        if not c.armed:
            if c.mode != FlightMode.AUTO_MISSION:
                c.set_mode(FlightMode.AUTO_MISSION)
            c.arm(True, False)


def run_batch(config: BatchConfig, vehicle: VehicleConfig | None = None,
              progress: Callable[[float], None] | None = None) -> BatchResult:
    """Fly ``config.n`` vehicles for ``config.duration_s`` of simulated time."""
    vehicle = vehicle or load_vehicle()
    n = config.n
    rng = np.random.default_rng([config.seed, 0xB47C])  # dispersions: their own stream
    d = config.dispersion
    # normal draws clipped at 2 sigma (1-sigma 5 % gives ±10 %)
    mass_scale = 1.0 + np.clip(d.mass_rel * rng.standard_normal(n), -2 * d.mass_rel, 2 * d.mass_rel)
    inertia_scale = 1.0 + np.clip(d.inertia_rel * rng.standard_normal(n), -2 * d.inertia_rel, 2 * d.inertia_rel)
    wind_speed = d.wind_max_m_s * rng.random(n)
    wind_dir = 2 * np.pi * rng.random(n)
    fails = rng.random(n) < d.motor_fail_prob
    fail_motor = rng.integers(0, vehicle.n_rotors, n)
    fail_t = np.where(fails, rng.uniform(*d.motor_fail_window_s, n), np.nan)
    # drawn after the older dispersions, so that their draws for a given seed stay what they were
    yaw = np.broadcast_to(np.asarray(config.yaw_rad, dtype=float), (n,)).copy()
    if d.heading_random:
        yaw = np.pi - 2 * np.pi * rng.random(n)
    r_t, a_t = d.target_radius_m * np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
    target = np.tile(np.asarray(config.target_ned_m, dtype=float), (n, 1))
    if d.target_radius_m > 0:
        target[:, 0] = r_t * np.cos(a_t)
        target[:, 1] = r_t * np.sin(a_t)

    # the newest dispersions, drawn after all the others (whatever is enabled: a flight's draws for a seed
    # never depend on which dispersions are on)
    cg = np.clip(d.cg_offset_m * rng.standard_normal((n, 2)), -2 * d.cg_offset_m, 2 * d.cg_offset_m)
    tau_scale = 1.0 + np.clip(d.motor_tau_rel * rng.standard_normal(n), -2 * d.motor_tau_rel, 2 * d.motor_tau_rel)
    noise_scale = rng.uniform(*d.sensor_noise_scale, n)
    gusts = rng.random(n) < d.gust_prob
    gust_t = np.where(gusts, rng.uniform(*d.gust_window_s, n), np.nan)
    gust_speed, gust_dir = d.gust_max_m_s * rng.random(n), 2 * np.pi * rng.random(n)
    gust = np.stack([gust_speed * np.cos(gust_dir), gust_speed * np.sin(gust_dir), np.zeros(n)], axis=1)
    gust[~gusts] = 0.0

    check_scenario(config, vehicle.n_rotors)
    fail_left = np.full(n, float(d.motor_fail_thrust_left))
    for flight, motor, t_fail, left in config.motor_failures:
        fail_motor[flight], fail_t[flight], fail_left[flight] = motor, t_fail, left

    wind = WindConfig(turbulence_m_s=d.turbulence_m_s)
    sim = Simulation(vehicle, SimConfig(seed=config.seed, wind=wind), n=n)
    sim.body = BodyArrays.of(sim.model, n, mass_scale, inertia_scale, tau_scale,
                             np.concatenate([cg, np.zeros((n, 1))], axis=1))
    sim.sensors.scale_noise(noise_scale)
    sim.wind.gust_ned_m_s = np.stack([wind_speed * np.cos(wind_dir), wind_speed * np.sin(wind_dir),
                                      np.zeros(n)], axis=1)
    if config.wind_ned_m_s is not None:
        sim.wind.gust_ned_m_s = np.array(config.wind_ned_m_s, dtype=float).reshape(n, 3)
    wind_ned = sim.wind.gust_ned_m_s.copy()
    gust_on = np.zeros(n, dtype=bool)
    energy_wh = np.zeros(n)
    params = build_registry()
    for k, v in config.params.items():
        params.set(k, v)
    end_slack_m = 0.0
    if config.scenario == "mission":  # (the commanders fly to target: it is set before they are made)
        target[:], end_slack_m = _mission_end_ned_m(config.mission, vehicle, params["NAV_ACC_RAD"])
    commanders = make_commanders(config, vehicle.n_rotors, params, target, yaw)
    pipeline = TickPipeline(vehicle.rotors, params, commanders)
    real = commanders if isinstance(commanders, Commanders) else None
    disarmed_s, detected_s = np.full(n, np.nan), np.full(n, np.nan)
    reached = np.zeros(n, dtype=int)

    ticks = int(round(config.duration_s * 1e6 / sim.period_us))
    rec_t, rec_p, rec_e = [], [], []
    worst_tilt = np.zeros(n)
    arrival = np.full(n, np.nan)
    crashed = np.zeros(n, dtype=bool)
    start = sim.pos_ned_m.copy()
    approach = (target - start) / np.maximum(np.linalg.norm(target - start, axis=1, keepdims=True), 1e-9)
    overshoot = np.zeros(n)
    arm_time_s = np.full(n, np.nan)
    was_on_ground, descent_m_s = sim.on_ground.copy(), np.zeros(n)  # (the kernel updates them each tick)
    for k in range(ticks):
        t_us = sim.time_us
        t_s = t_us * 1e-6
        for v in np.flatnonzero(np.isfinite(fail_t) & (np.abs(fail_t - t_s) < 0.5 * sim.period_us * 1e-6)):
            sim.thrust_scale[v, fail_motor[v]] = fail_left[v]
        if gusts.any():  # the steady wind plus each gust while it blows
            on = (t_s >= gust_t) & (t_s < gust_t + d.gust_duration_s)
            if (on != gust_on).any():
                gust_on = on
                sim.wind.gust_ned_m_s = wind_ned + gust * on[:, None]
        if real is not None and config.scenario == "mission":
            _start_missions(real, np.isnan(arm_time_s))
        r = pipeline.step(wire_samples(sim.sense(), t_us), now_wall_s=t_s)  # (no link: wall time is sim time)
        armed = r.armed
        arm_time_s[armed & np.isnan(arm_time_s)] = t_s
        if real is not None:
            disarmed_s[~armed & np.isfinite(arm_time_s) & np.isnan(disarmed_s)] = t_s
            detected_s[r.out.motor_health.newly_failed.any(axis=1) & np.isnan(detected_s)] = t_s
            for i, c in enumerate(real.each):
                for ev in c.drain_events():
                    if isinstance(ev, MissionItemReachedEvent):
                        reached[i] += 1
        motor = hil_wire.f32(r.motor_cmd) * armed[:, None]

        # metrics on the truth (one compiled pass over the N vehicles: in numpy they cost a fifth of a tick)
        _metrics_kernel(sim.x, target, approach, arm_time_s, t_s, sim.on_ground, was_on_ground, descent_m_s,
                        config.scenario == "goto", config.arrival_radius_m, config.arrival_tilt_rad,
                        config.arrival_speed_m_s, worst_tilt, arrival, overshoot, crashed)
        if k % config.record_every == 0:
            rec_t.append(t_s)
            rec_p.append(sim.pos_ned_m.copy())
            rec_e.append(_euler(sim.q_ned_frd))
        sim.advance(motor)
        energy_wh += sim.battery.voltage_v * sim.battery.current_a * (sim.period_us * 1e-6 / 3600.0)
        if progress is not None and k % 250 == 0:
            progress(k / ticks)
    if progress is not None:
        progress(1.0)
    return BatchResult(config=config, t_s=np.array(rec_t), pos_ned_m=np.array(rec_p), euler_rad=np.array(rec_e),
                       arrival_s=arrival, overshoot_m=overshoot, worst_tilt_deg=np.degrees(worst_tilt),
                       final_error_m=np.linalg.norm(sim.pos_ned_m - target, axis=1), crashed=crashed,
                       motor_fail_s=fail_t, mass_kg=sim.body.mass_kg.copy(), targets_ned_m=target,
                       end_slack_m=end_slack_m,
                       disarmed_s=disarmed_s - arm_time_s, armed_at_s=arm_time_s, wind_ned_m_s=wind_ned,
                       motor_detected_s=detected_s, items_reached=reached, energy_wh=energy_wh,
                       cg_offset_m=cg, motor_tau_s=sim.body.motor_tau_s.copy(), noise_scale=noise_scale,
                       gust_s=gust_t, gust_ned_m_s=gust,
                       failsafes=[tuple(c.failsafes.fired) for c in real.each] if real is not None else [()] * n)


@numba.njit(cache=True)
def _metrics_kernel(x, target, approach, arm_time_s, t_s, on_ground, was_on_ground, descent_m_s, goto,
                    arrival_radius_m, arrival_tilt_rad, arrival_speed_m_s, worst_tilt, arrival, overshoot,
                    crashed):
    """One tick's outcomes, in place, on the truth ``x`` (N, S packed as ``sitl.dynamics``): worst tilt
    (roll or pitch, ZYX: ``mav6.kernel_math.quat_to_euler``) once 3 s after arming; the first arrival (within
    the radius, under the tilt, slower than the speed); the overshoot past the target along the
    approach; a crash: tilted past 60°, or on the ground (a goto: at all 5 s after arming; a mission: a
    touchdown faster than TOUCHDOWN_MAX_M_S). ``was_on_ground``, ``descent_m_s`` carry to the next tick."""
    for v in range(x.shape[0]):
        roll, pitch, _ = quat_to_euler(x[v, QUAT], x[v, QUAT + 1], x[v, QUAT + 2], x[v, QUAT + 3])
        tilt = max(abs(roll), abs(pitch))
        since_arm = t_s - arm_time_s[v]  # NaN before arming: every comparison below is then False
        flying_now = since_arm > 3.0
        if flying_now and tilt > worst_tilt[v]:
            worst_tilt[v] = tilt
        e0, e1, e2 = x[v, POS] - target[v, 0], x[v, POS + 1] - target[v, 1], x[v, POS + 2] - target[v, 2]
        dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        vn, ve, vd = x[v, VEL], x[v, VEL + 1], x[v, VEL + 2]
        slow = math.sqrt(vn * vn + ve * ve + vd * vd) < arrival_speed_m_s
        if arrival[v] != arrival[v] and flying_now and dist < arrival_radius_m and tilt < arrival_tilt_rad and slow:
            arrival[v] = since_arm
        along = e0 * approach[v, 0] + e1 * approach[v, 1] + e2 * approach[v, 2]
        if along > overshoot[v]:
            overshoot[v] = along
        if goto:  # a goto never comes down: any ground contact after take-off is a crash
            down = on_ground[v] and since_arm > 5.0
        else:  # a mission lands: a crash is a touchdown faster than TOUCHDOWN_MAX_M_S
            down = on_ground[v] and not was_on_ground[v] and descent_m_s[v] > TOUCHDOWN_MAX_M_S
        if flying_now and (down or tilt > CRASH_TILT_RAD):
            crashed[v] = True
        was_on_ground[v] = on_ground[v]
        descent_m_s[v] = vd


def _euler(q: np.ndarray) -> np.ndarray:
    from mav6.quat import quat_to_euler

    return quat_to_euler(q)


# --- campaign: several worker processes, progress, summary, plot ------------------

def _worker(args) -> BatchResult:
    config, index, queue = args
    last = [0.0]

    def report(frac: float) -> None:
        if queue is not None and (frac - last[0] >= 0.01 or frac >= 1.0):
            queue.put((index, frac))
            last[0] = frac

    return run_batch(config, progress=report)


# flights per chunk: large enough to keep the vectorised kernels busy. Measured on a 2-vCPU AMD EPYC, one core,
# 6 s goto flights: 3.7 µs a vehicle-tick at 250, 2.7 at 500, 2.6 at 1000 (the per-tick Python is shared by
# fewer vehicles below that); 500 keeps 20 chunks in a 10,000-flight campaign to balance two workers and resume
CHUNK_FLIGHTS = 500


def chunk_configs(config: BatchConfig, chunk: int = CHUNK_FLIGHTS) -> list[BatchConfig]:
    """The campaign cut into chunks of ``chunk`` flights; chunk k flies with seed (campaign seed, k).

    A flight's draws depend on the campaign seed, the chunk size and its index only, so a campaign
    gives the same per-flight results whatever flies the chunks: one worker, two, or another machine.
    Per-flight inputs (yaw, wind, explicit motor failures) go with their flights."""
    out = []
    for k, lo in enumerate(range(0, config.n, chunk)):
        hi = min(lo + chunk, config.n)
        yaw = np.broadcast_to(np.asarray(config.yaw_rad, dtype=float), (config.n,))[lo:hi]
        wind = None if config.wind_ned_m_s is None else \
            tuple(map(tuple, np.asarray(config.wind_ned_m_s, dtype=float).reshape(config.n, 3)[lo:hi]))
        fails = tuple((f - lo, m, t, left) for f, m, t, left in config.motor_failures if lo <= f < hi)
        out.append(dataclasses.replace(config, n=hi - lo, seed=hash_seed(config.seed, k), yaw_rad=yaw,
                                       wind_ned_m_s=wind, motor_failures=fails))
    return out


def hash_seed(seed: int, index: int) -> int:
    """A chunk's (or a sweep point's) seed from its parent's: numpy's SeedSequence of (seed, index), so
    siblings draw independent streams."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint32)[0])


def merge_results(config: BatchConfig, parts: list[BatchResult]) -> BatchResult:
    """The chunks' results as one campaign's, flights in order."""
    return BatchResult(
        config=config, t_s=parts[0].t_s, end_slack_m=parts[0].end_slack_m,
        pos_ned_m=np.concatenate([p.pos_ned_m for p in parts], axis=1),
        euler_rad=np.concatenate([p.euler_rad for p in parts], axis=1),
        failsafes=[f for p in parts for f in p.failsafes],
        **{f: np.concatenate([getattr(p, f) for p in parts]) for f in
           ("arrival_s", "overshoot_m", "worst_tilt_deg", "final_error_m", "crashed", "motor_fail_s", "mass_kg",
            "targets_ned_m", "disarmed_s", "motor_detected_s", "items_reached", "armed_at_s", "wind_ned_m_s",
            "energy_wh", "cg_offset_m", "motor_tau_s", "noise_scale", "gust_s", "gust_ned_m_s")})


def run_campaign(config: BatchConfig, workers: int = 2, show_progress: bool = True,
                 chunk: int = CHUNK_FLIGHTS) -> BatchResult:
    """``config.n`` flights in chunks of ``chunk`` (:func:`chunk_configs`), ``workers`` processes at a time.

    The result does not depend on ``workers``: each chunk's seed is (campaign seed, chunk index)."""
    import multiprocessing as mp

    configs = chunk_configs(config, chunk)
    workers = max(1, min(workers, len(configs)))
    sizes = [c.n for c in configs]
    if workers == 1 and not show_progress:
        return merge_results(config, [run_batch(c) for c in configs])
    ctx = mp.get_context("fork")
    manager = ctx.Manager()
    queue = manager.Queue()
    with ctx.Pool(workers) as pool:
        pending = pool.map_async(_worker, [(c, k, queue) for k, c in enumerate(configs)], chunksize=1)
        done = [0.0] * len(configs)
        if show_progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            with Progress(TextColumn("[bold]flights"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                          TimeElapsedColumn(), TimeRemainingColumn()) as bar:
                task = bar.add_task("batch", total=1.0)
                while not pending.ready():
                    pending.wait(0.25)
                    while not queue.empty():
                        k, frac = queue.get()
                        done[k] = frac
                    bar.update(task, completed=sum(d * s for d, s in zip(done, sizes, strict=True)) / config.n)
        parts = pending.get()
    manager.shutdown()
    return merge_results(config, parts)


def summary_table(result: BatchResult):
    from rich.table import Table

    s = result.summary()
    c = result.config
    where = (f"targets within {c.dispersion.target_radius_m:g} m at {-c.target_ned_m[2]:g} m" if
             c.dispersion.target_radius_m > 0 else f"{tuple(round(x, 1) for x in c.target_ned_m)} (NED)")
    if c.scenario == "mission":
        where = f"fly a mission of {len(c.mission)} items"
    t = Table(title=f"{int(s['flights'])} flights of {c.duration_s:g} s to {where}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    tilt = "" if not math.isfinite(c.arrival_tilt_rad) else f", tilt < {math.degrees(c.arrival_tilt_rad):g}°"
    if c.scenario == "mission":
        slack = f" (+ {result.end_slack_m:g} m: it lands where it is)" if result.end_slack_m else ""
        t.add_row(f"success rate (landed and disarmed within {c.arrival_radius_m:g} m{slack} of the mission's end, "
                  "no crash)",
                  f"{100 * s['success_rate']:.1f} %")
        t.add_row("failsafes fired (flights)", f"{sum(1 for f in result.failsafes if f)}")
        t.add_row("motor failures detected", f"{int(np.sum(np.isfinite(result.motor_detected_s)))}")
    else:
        t.add_row(f"success rate (arrived within {c.arrival_radius_m:g} m{tilt}, still there at the end, no crash)",
                  f"{100 * s['success_rate']:.1f} %")
    t.add_row("crashed", f"{int(np.sum(result.crashed))}")
    t.add_row("arrival time, median / 95th percentile", f"{s['arrival_median_s']:.1f} s / {s['arrival_p95_s']:.1f} s")
    t.add_row("overshoot, median / worst", f"{s['overshoot_median_m']:.2f} m / {s['overshoot_max_m']:.2f} m")
    t.add_row("worst tilt, median / worst", f"{s['worst_tilt_median_deg']:.1f}° / {s['worst_tilt_max_deg']:.1f}°")
    t.add_row("error at the end, median / 95th percentile",
              f"{s['final_error_median_m']:.2f} m / {s['final_error_p95_m']:.2f} m")
    t.add_row("motor failures injected", f"{int(np.sum(np.isfinite(result.motor_fail_s)))}")
    return t


def plot_spread(result: BatchResult, path, max_paths: int = 200):
    """Top-down paths, height against time, and the arrival-time histogram; returns the Figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_xy, ax_h, ax_hist) = plt.subplots(1, 3, figsize=(15, 4.8))
    n = result.pos_ned_m.shape[1]
    idx = np.linspace(0, n - 1, min(n, max_paths)).astype(int)
    for i in idx:
        ok = bool(result.success[i])
        ax_xy.plot(result.pos_ned_m[:, i, 1], result.pos_ned_m[:, i, 0], lw=0.6, alpha=0.5,
                   color="tab:blue" if ok else "tab:red")
    tx, ty, tz = result.config.target_ned_m
    if result.config.dispersion.target_radius_m > 0 and result.targets_ned_m is not None:
        t = result.targets_ned_m[idx]
        ax_xy.plot(t[:, 1], t[:, 0], "k.", ms=3, label="targets")
    else:
        ax_xy.plot([ty], [tx], "k*", ms=12, label="target")
    ax_xy.set_xlabel("y east (m)")
    ax_xy.set_ylabel("x north (m)")
    ax_xy.set_title("paths, top-down (red: not arrived or crashed)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(loc="lower right")
    h = -result.pos_ned_m[:, :, 2]
    for lo, hi, a in ((0, 100, 0.15), (5, 95, 0.25), (25, 75, 0.4)):
        ax_h.fill_between(result.t_s, np.percentile(h, lo, axis=1), np.percentile(h, hi, axis=1), alpha=a,
                          color="tab:blue", lw=0, label=f"{lo}-{hi} %")
    ax_h.plot(result.t_s, np.median(h, axis=1), color="tab:blue", label="median")
    ax_h.axhline(-tz, color="k", ls="--", lw=0.8, label="setpoint")
    ax_h.set_xlabel("time (s)")
    ax_h.set_ylabel("h (m)")
    ax_h.set_title("height spread")
    ax_h.legend(loc="lower right", fontsize=8)
    arrival_histogram(ax_hist, result.arrival_s)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fig


def arrival_histogram(ax, arrival_s: np.ndarray) -> None:
    """Arrival times after arming (NaN: never arrived), as the batch and the campaign plots draw them."""
    a = arrival_s[np.isfinite(arrival_s)]
    ax.hist(a, bins=30, color="tab:green")
    ax.set_xlabel("arrival time after arming (s)")
    ax.set_ylabel("flights")
    ax.set_title(f"arrival ({len(a)} of {len(arrival_s)} arrived)")


def compare_table(results: dict[str, BatchResult]):
    """Side by side: the same campaign flown by each law (``--compare-paper``)."""
    from rich.table import Table

    first = next(iter(results.values())).config
    t = Table(title=f"{first.n} flights of {first.duration_s:g} s: the same draws, each law")
    t.add_column("figure")
    for name in results:
        t.add_column(name, justify="right")
    sums = {k: r.summary() for k, r in results.items()}
    rows = [("success rate", lambda s, r: f"{100 * s['success_rate']:.1f} %"),
            ("crashed", lambda s, r: f"{int(np.sum(r.crashed))}"),
            ("arrival median / 95 %", lambda s, r: f"{s['arrival_median_s']:.1f} / {s['arrival_p95_s']:.1f} s"),
            ("final error median / 95 %", lambda s, r: f"{s['final_error_median_m']:.2f} / "
                                                        f"{s['final_error_p95_m']:.2f} m"),
            ("final error worst", lambda s, r: f"{float(np.max(r.final_error_m)):.1f} m"),
            ("worst tilt median / max", lambda s, r: f"{s['worst_tilt_median_deg']:.1f} / "
                                                      f"{s['worst_tilt_max_deg']:.1f}°")]
    for label, cell in rows:
        t.add_row(label, *(cell(sums[k], r) for k, r in results.items()))
    return t


def main_batch(args) -> int:
    """``gcs_tools batch``: see ``--help``."""
    import sys
    import time as _time

    from rich.console import Console

    if args.envelope:  # the README's envelope campaign (issue "Fly the whole envelope")
        d = Dispersion(mass_rel=0.05, inertia_rel=0.05, wind_max_m_s=8.0, turbulence_m_s=1.0, heading_random=True,
                       target_radius_m=50.0, motor_fail_prob=args.motor_fail_prob)
        duration, radius, compare = (args.duration if args.duration != 60.0 else 150.0), 1.0, True
    else:
        d = Dispersion(mass_rel=args.mass_sigma, inertia_rel=args.inertia_sigma, wind_max_m_s=args.wind_max,
                       turbulence_m_s=args.turbulence, heading_random=args.random_heading,
                       target_radius_m=args.target_radius, motor_fail_prob=args.motor_fail_prob)
        duration, radius, compare = args.duration, args.arrival_radius, args.compare_paper
    from autopilot.params import ParamError
    from autopilot.registry import build_registry

    params: dict[str, float] = {}
    registry = build_registry()
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ParamError(f"--param wants NAME=VALUE, not {item!r}")
            params[name] = registry.set(name, value)
        except ParamError as e:
            print(f"gcs_tools: error: {e}", file=sys.stderr)
            return 2
    scenario: dict = {}
    if getattr(args, "mission", None):
        from gcs_tools.connect import ToolError
        from gcs_tools.mission import read_mission

        try:
            items = tuple(read_mission(args.mission).items)
        except ToolError as e:  # names the file and the bad line or item
            print(f"gcs_tools: error: {e}", file=sys.stderr)
            return 2
        if args.commander == "vectorised":
            print("gcs_tools: error: a mission is flown by the real commander (--commander real)", file=sys.stderr)
            return 2
        scenario = {"scenario": "mission", "mission": items, "commander": "real"}
    elif getattr(args, "commander", None):
        scenario = {"commander": args.commander}
    wind_args = {"arrival_tilt_rad": math.inf, "arrival_speed_m_s": 0.5} if (args.envelope or d.wind_max_m_s > 0
                                                                              or d.turbulence_m_s > 0) else {}
    config = BatchConfig(n=args.count, duration_s=duration, seed=args.seed,
                         target_ned_m=(args.target[0], args.target[1], -args.target[2]), dispersion=d, params=params,
                         arrival_radius_m=radius, **wind_args, **scenario)
    laws = {"defaults" if not params else "these parameters": config}
    if compare:
        laws["CTL_PAPER=1"] = dataclasses.replace(config, params={**params, "CTL_PAPER": 1})
    console = Console(stderr=False)
    results: dict[str, BatchResult] = {}
    t0 = _time.monotonic()
    try:
        for name, c in laws.items():
            if compare and not args.quiet:
                console.print(f"[bold]{name}[/bold]")
            results[name] = run_campaign(c, workers=args.workers, show_progress=not args.quiet,
                                         chunk=args.chunk or CHUNK_FLIGHTS)
    except KeyboardInterrupt:
        print("gcs_tools: batch interrupted", file=sys.stderr)
        return 130
    except ValueError as e:  # a campaign that cannot be flown (run_batch says why)
        print(f"gcs_tools: error: {e}", file=sys.stderr)
        return 2
    wall = _time.monotonic() - t0
    result = next(iter(results.values()))
    console.print(summary_table(result))
    if compare:
        console.print(compare_table(results))
    flights = args.count * len(results)
    console.print(f"{flights} flights × {duration:g} s simulated in {wall:.1f} s wall "
                  f"({flights * duration / wall:.0f} simulated seconds per wall second)")
    if args.plot:
        plot_spread(result, args.plot)
        console.print(f"spread plot: {args.plot}")
    if args.save:
        np.savez(args.save, arrival_s=result.arrival_s, overshoot_m=result.overshoot_m,
                 worst_tilt_deg=result.worst_tilt_deg, final_error_m=result.final_error_m, crashed=result.crashed,
                 motor_fail_s=result.motor_fail_s, mass_kg=result.mass_kg)
        console.print(f"per-flight figures: {args.save}")
    return 0
