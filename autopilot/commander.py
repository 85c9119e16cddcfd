"""The commander: arming, flight modes, navigation and the land detector.

One vehicle (the flight process). It implements the ground-station seam
(:class:`autopilot.gcs.interface.VehicleInterface`) and, once per simulator
tick, turns the estimate and the active mode into a :class:`Setpoint` and
a decision of who flies, which the :class:`autopilot.core.FlightCore`
flies. No sockets, no clocks: the runner passes the simulated time of the
tick and the wall-clock time (for link timeouts, which count wall time).

PX4 semantics, since clients assume them:

- NAV_TAKEOFF while disarmed switches to AUTO_TAKEOFF and waits; arming
  then climbs to MIS_TAKEOFF_ALT above home, and the mode becomes
  AUTO_LOITER (hold) once there.
- Arming in OFFBOARD on the ground with a setpoint streaming takes off to
  it. OFFBOARD needs a setpoint newer than COM_OF_LOSS_T to be entered; when
  the stream stops in flight the vehicle holds (AUTO_LOITER).
- AUTO_LAND descends at MPC_LAND_SPEED over where it is; the land detector
  sees it down; it disarms after COM_DISARM_LAND seconds and the mode goes
  back to AUTO_LOITER so it can be armed again.
- AUTO_RTL climbs to RTL_RETURN_ALT (if lower), flies home, descends to
  RTL_DESCEND_ALT, waits RTL_LAND_DELAY, lands and disarms.
- DO_REPOSITION flies to a point and holds there (AUTO_LOITER).
- AUTO_FOLLOW_TARGET (follow-me, entered only in flight) follows FOLLOW_TARGET
  fixes by ``autopilot.follow_target``; without a fresh fix it holds.
- Home is the estimator's NED origin until arming, then where it armed.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.control import AxisOverrides, Setpoint
from autopilot.core import CoreOutput
from autopilot.failsafe import RCL_ACTIONS, Action, FailsafeInputs, Failsafes
from autopilot.follow_target import TARGET_MAX_DIST_M, FollowState, FollowTarget, TargetFix
from autopilot.gcs.interface import (
    AutopilotVersion,
    BatteryState,
    CommandOutcome,
    FlightMode,
    FollowTargetFix,
    GpsRaw,
    HomePosition,
    ImuReport,
    LandedState,
    MavResult,
    MissionCurrentChangedEvent,
    MissionItemReachedEvent,
    OffboardSetpoint,
    PhaseBeganEvent,
    RcOverride,
    SensorHealth,
    Severity,
    StatusTextEvent,
    Telemetry,
    VehicleEvent,
)
from autopilot.gcs.px4_modes import QGC_NAMES
from autopilot.geofence import Geofence
from autopilot.messages import EstimatedState
from autopilot.mission import MavCmd, MissionItem, MissionType, item_alt_amsl_m
from autopilot.offboard import OffboardOutput, OffboardTracker
from autopilot.params import ParamDef, ParamRegistry
from autopilot.rc import AxisMode, ManualControl, ManualOutput, RcInput, describe, pack_axmode
from mav6.failures import InjectedFault, map_inject_failure
from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla

COMMANDER_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "s",
             "Disarm when armed on the ground this long without taking off (-1: never)"),
    ParamDef("LNDMC_Z_VEL_MAX", 0.25, 0.05, 2.0, "m/s", "Land detector: vertical speed below this"),
    ParamDef("LNDMC_XY_VEL_MAX", 0.5, 0.05, 5.0, "m/s", "Land detector: horizontal speed below this"),
    ParamDef("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "Land detector: conditions held this long"),
    ParamDef("NAV_ALT_TOL", 0.5, 0.05, 10.0, "m", "Altitude error at which a climb or descent target is reached"),
    ParamDef("NAV_SP_ACC", 0.5, 0.05, 5.0, "m/s²",
             "Acceleration of the setpoint on a leg flown below the law's own speed: it starts and stops on "
             "ramps, so the vehicle does not lag and then catch up faster than asked"),
    # PX4's name, numbering and range
    ParamDef("COM_ACT_FAIL_ACT", 2, 0, 4, "",
             "Action when a motor failure is detected: 0 warn and continue, 1 hold, 2 land, 3 return, "
             "4 terminate", "int"),
)

# Modes a pilot may arm in (PX4 refuses arming in LAND and RTL).
_ARMABLE = frozenset({FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ALTCTL, FlightMode.POSCTL,
                      FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_LOITER, FlightMode.AUTO_MISSION,
                      FlightMode.OFFBOARD})


class RtlStage(enum.Enum):
    CLIMB = 1
    RETURN = 2
    DESCEND = 3
    WAIT = 4
    LAND = 5


@dataclass
class _Nav:
    """Where the commander wants the vehicle: NED position, heading, feed-forward."""

    pos_ned_m: np.ndarray
    yaw_rad: float
    vel_ned_m_s: np.ndarray


def _semi_mask(modes) -> np.ndarray | None:
    """(1, 4) bool of the semi-automatic axes, None when there are none (the core skips the mask)."""
    if AxisMode.SEMI not in modes:
        return None
    return np.array([[m == AxisMode.SEMI for m in modes]])


@dataclass
class _Orbit:
    """MAV_CMD_DO_ORBIT: a circle about ``centre_ned_m`` (its z is the height), direction sign(radius)."""

    centre_ned_m: np.ndarray
    radius_m: float  # > 0 clockwise seen from above, < 0 counter-clockwise (MAVLink)
    speed_m_s: float
    yaw_behaviour: int  # ORBIT_YAW_BEHAVIOUR: 0 face the centre, 1 initial heading, 2 uncontrolled, 3 tangent, 4 RC
    angle_rad: float
    initial_yaw_rad: float


ORBIT_RADIUS_MAX_M = 1000.0  # PX4's MC_ORBIT_RAD_MAX default
ORBIT_SPEED_DEFAULT_M_S = 1.0  # PX4's orbit default tangential speed
ORBIT_ACCEL_MAX_M_S2 = 2.0  # centripetal limit: the speed is lowered to sqrt(a·r), as PX4 limits it


@dataclass(frozen=True)
class TickDecision:
    """What the commander decided for one tick (N = 1 arrays, for the core)."""

    setpoint: Setpoint
    flying: np.ndarray  # (1,) bool
    armed: np.ndarray  # (1,) bool
    overrides: AxisOverrides | None
    available: np.ndarray | None  # (1, n) bool
    force_loops: np.ndarray | None = None  # (1, 4) bool: semi axes keep their loops closed (rc.ALT, ...)
    no_position: np.ndarray | None = None  # (1,) bool: no position estimate, x/y loops open


PHASE_NAMES = ("altitude", "yaw", "roll/y", "pitch/x")  # Table I, phases 1-4


class Commander:
    """One vehicle's state machine. See the module docstring."""

    def __init__(self, params: ParamRegistry, n_rotors: int, version: AutopilotVersion | None = None) -> None:
        self.params = params
        self.autopilot_version = version or AutopilotVersion()
        self.n_rotors = n_rotors
        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        self.landed = True
        self.time_us = 0
        self._dt_s = 0.0
        self._t0_us: int | None = None
        self.now_wall_s = 0.0
        self.est: EstimatedState | None = None
        self.origin: GeoOrigin | None = None
        self.home: HomePosition | None = None
        self.nav = _Nav(np.zeros(3), 0.0, np.zeros(3))
        self._events: list[VehicleEvent] = []
        self._offboard: OffboardSetpoint | None = None
        self._mission: list[MissionItem] = []
        self._mission_seq = 0
        self._takeoff_alt_rel_m = math.nan
        self._rtl_stage = RtlStage.CLIMB
        self._stage_since_us = 0
        self._land_candidate_since_us: int | None = None
        self._landed_since_us = 0
        self._has_flown = False
        self._armed_since_us = 0
        self._landing = False
        self._thrust_n = 0.0
        self._hover_thrust_n = params["MDL_MASS"] * 9.80665
        self.last_output: CoreOutput | None = None
        self.gps = GpsRaw()
        self.battery = BatteryState()
        self.cruise_speed_m_s = math.nan
        self._scripted_goto: tuple[np.ndarray, float] | None = None
        self._goal: tuple[np.ndarray, float] | None = None  # a mission item's or reposition's target
        self._item_active = False
        self._item_hold_since_us: int | None = None
        self._mission_finished = False
        self._gcs_heartbeat_wall_s = -math.inf
        self.rc = RcInput()
        self._rc_polled_wall_s = -math.inf  # the previous tick's wall time (see _manual_step)
        self._rc_unused_said_wall_s = -math.inf
        self.manual = ManualControl()
        self._manual_out: ManualOutput | None = None
        self._last_phase = 0
        self._wind_limited_since_us: int | None = None
        self._wind_ok_since_us = 0
        self._wind_warned = False
        self._sim_injections: list[tuple[int, int, int]] = []  # INJECT_FAILURE for the SITL, next tick
        self.failsafes = Failsafes()
        self._blind = False  # landing without a position estimate: lateral loops open, attitude level
        self._sensors: tuple = (None, None, None)  # latest (ImuSample, MagSample, BaroSample), for telemetry
        self._ofb = OffboardTracker()  # offboard forms (autopilot.offboard)
        self._ofb_out: OffboardOutput | None = None
        self._plans: dict[int, list[MissionItem]] = {MissionType.FENCE: [], MissionType.RALLY: []}
        self._fence: Geofence | None = None  # the fence plan in the local frame, built once the origin is known
        self._orbit: _Orbit | None = None  # MAV_CMD_DO_ORBIT in progress (mode Hold, as PX4 reports it here)
        self._follow = FollowTarget()  # AUTO_FOLLOW_TARGET (autopilot.follow_target)

    def script_goto(self, pos_ned_m, yaw_rad: float) -> None:
        """Arm as soon as the pre-arm checks pass and fly to ``pos_ned_m`` (``--goto``).

        For scripted and batch-comparable runs: the arming instant then depends
        only on simulated time, so a flight is reproducible bit for bit."""
        self._scripted_goto = (np.asarray(pos_ned_m, dtype=float), float(yaw_rad))

    # --- helpers -------------------------------------------------------------
    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        # whole: the link splits a text over 50 bytes into chunks (id, chunk_seq) that clients join
        self._events.append(StatusTextEvent(severity, text))

    def _est_pos(self) -> np.ndarray:
        return self.est.pos_ned_m[0].copy() if self.est is not None else np.zeros(3)

    def _est_yaw(self) -> float:
        return float(self.est.euler_rad[0, 2]) if self.est is not None else 0.0

    def _hold_here(self) -> None:
        self._goal = None
        self._orbit = None
        self.nav = _Nav(self._est_pos(), self._est_yaw(), np.zeros(3))
        if self.landed:
            self.nav.pos_ned_m[2] = self._est_pos()[2]

    def _set_target(self, pos_ned_m, yaw_rad: float | None = None) -> None:
        yaw = self._est_yaw() if yaw_rad is None or not math.isfinite(yaw_rad) else float(yaw_rad)
        self.nav = _Nav(np.asarray(pos_ned_m, dtype=float).copy(), yaw, np.zeros(3))

    def _home_ned(self) -> np.ndarray:
        return np.array(self.home.pos_ned_m) if self.home is not None else np.zeros(3)

    def _estimator_ready(self) -> tuple[bool, str]:
        e = self.est
        if e is None:
            return False, "no sensor data yet"
        if not e.attitude_ok[0]:
            return False, "attitude estimate not ready"
        if not e.heading_ok[0]:
            return False, "heading estimate not ready"
        if not (e.position_ok[0] and e.velocity_ok[0]) and self.params["COM_ARM_WO_GPS"] == 0:
            return False, "no position estimate (waiting for GPS)"
        return True, ""

    def _reached(self, target: np.ndarray, xy_tol: float | None = None) -> bool:
        p = self._est_pos()
        v = self.est.vel_ned_m_s[0] if self.est is not None else np.zeros(3)
        xy = self.params["NAV_ACC_RAD"] if xy_tol is None else xy_tol
        return bool(np.hypot(*(p[:2] - target[:2])) < xy and abs(p[2] - target[2]) < self.params["NAV_ALT_TOL"]
                    and np.linalg.norm(v) < 0.5)

    def _switch(self, mode: FlightMode, announce: bool = True) -> None:
        if mode != self.mode:
            self._orbit = None  # any mode change ends an orbit
            self._landing = False  # a landing ends with its mode: Hold in the air is IN_AIR (issue 18)
            self._ofb_out = None
            if mode == FlightMode.OFFBOARD:  # every offboard form starts from the current setpoint: no jump
                eul = self.est.euler_rad[0] if self.est is not None else (0.0, 0.0, 0.0)
                self._ofb.reset(self.nav.pos_ned_m, self.nav.yaw_rad, float(eul[0]), float(eul[1]))
            if announce:
                self.say(f"Mode {QGC_NAMES[mode]}")  # the name QGroundControl shows
        self.mode = mode

    # --- the tick ------------------------------------------------------------
    def on_estimate(self, est: EstimatedState, origin: GeoOrigin | None, time_us: int, now_wall_s: float,
                    gps: GpsRaw | None = None, battery: BatteryState | None = None) -> TickDecision:
        """Decide this tick's setpoint from the estimate (called by the runner)."""
        if self._t0_us is None:
            self._t0_us = time_us
        self._dt_s = min(max((time_us - self.time_us) * 1e-6, 0.0), 0.1) if self.time_us else 0.0
        self.time_us, self.now_wall_s, self.est = time_us, now_wall_s, est
        if gps is not None:
            self.gps = gps
        if battery is not None:
            self.battery = battery
        if origin is not None and self.origin is None:
            self.origin = origin
            self.home = HomePosition(origin.lat_deg, origin.lon_deg, origin.alt_m, (0.0, 0.0, 0.0))
            self.say("Home set")
        if self._scripted_goto is not None and not self.armed and self._estimator_ready()[0]:
            target, yaw = self._scripted_goto
            self._scripted_goto = None
            if self.arm(True, False).accepted:
                self.say("Scripted goto started")
                self._set_target(target, yaw)
        self._update_mode()
        mo = self._manual_step()
        self._failsafe_step()
        flying = self.armed and self._wants_air()
        if flying and self.landed:
            self.landed = False
            self._has_flown = True
            self._land_candidate_since_us = None
        self._land_detector(flying)
        self._auto_disarm()
        flying = self.armed and not self.landed
        sp = Setpoint(mo.pos_ned_m[None, :].copy(), mo.vel_ned_m_s[None, :].copy(), np.array([mo.yaw_rad]))
        force = _semi_mask(mo.modes)
        if (self._orbit is not None and self.mode == FlightMode.AUTO_LOITER) \
                or self.mode == FlightMode.AUTO_FOLLOW_TARGET:
            # a continuous trajectory whose heading turns with it: every loop stays closed, as for a pilot's
            # semi-automatic axis (the yaw phase would otherwise never settle on a turning heading)
            force = np.ones((1, 4), dtype=bool)
        return TickDecision(sp, np.array([flying]), np.array([self.armed]),
                            self._offboard_overrides() or self._overrides(mo), None,
                            force, np.array([True]) if self._blind else None)

    # --- failsafes (autopilot.failsafe) ----------------------------------------
    def _failsafe_step(self) -> None:
        e = self.est
        north, east, down = e.pos_ned_m[0].tolist() if e is not None else (0.0, 0.0, 0.0)
        home_n, home_e, home_d = self.home.pos_ned_m if self.home is not None else (0.0, 0.0, 0.0)
        x = FailsafeInputs(
            armed=self.armed, flying=not self.landed, mode=self.mode, now_wall_s=self.now_wall_s,
            gcs_heartbeat_wall_s=self._gcs_heartbeat_wall_s,
            offboard_setpoint_wall_s=self._offboard.received_wall_s if self._offboard else -math.inf,
            position_ok=bool(e is not None and e.position_ok[0] and e.velocity_ok[0]),
            battery_remaining=self.battery.remaining_pct / 100.0,
            dist_from_home_m=math.hypot(north - home_n, east - home_e), alt_above_home_m=home_d - down,
            fence_breached=self._fence_breached())
        for trig in self.failsafes.update(x, self.params):
            self.say(trig.text, trig.severity)
            self._failsafe_action(trig.action)

    # --- geofence and rally points (autopilot.geofence) -------------------------------
    def _fence_breached(self) -> bool:
        if not self._plans[MissionType.FENCE] or self.origin is None or self.est is None:
            return False
        if self._fence is None:
            self._fence = Geofence(self._plans[MissionType.FENCE], self.origin)
        return self._fence.breached(self.est.pos_ned_m[0])

    def _rtl_destination(self) -> np.ndarray:
        """PX4's RTL_TYPE 0: the closest (horizontally) of home and the rally points, in the local frame."""
        home = self._home_ned()
        best, here = home, self._est_pos()
        if self.origin is not None:
            for it in self._plans[MissionType.RALLY]:
                p = lla_to_ned(self.origin, it.lat_deg, it.lon_deg, self.origin.alt_m)
                p[2] = home[2]
                if np.hypot(*(p[:2] - here[:2])) < np.hypot(*(best[:2] - here[:2])):
                    best = p
        return np.array(best, dtype=float)

    def plan_items(self, mission_type: int) -> list[MissionItem]:
        return list(self._plans.get(mission_type, []))

    def replace_plan(self, mission_type: int, items: Sequence[MissionItem]) -> CommandOutcome:
        if mission_type not in self._plans:
            return CommandOutcome.unsupported(f"Mission type {mission_type} is not supported")
        self._plans[mission_type] = list(items)
        if mission_type == MissionType.FENCE:
            self._fence = None
            self.failsafes.clear("geofence")  # a new fence is judged afresh
        return CommandOutcome.ok()

    def _failsafe_action(self, action: Action) -> None:
        if action == Action.WARN or not self.armed:
            return
        if action == Action.TERMINATE:
            self.say("Flight terminated: motors off", Severity.EMERGENCY)
            self._disarm("Disarmed (terminated)")
            return
        if action == Action.RETURN and self.home is not None and not self._blind:
            self._rtl_stage = RtlStage.CLIMB
            self._hold_here()
            self._switch(FlightMode.AUTO_RTL)
            return
        if action == Action.HOLD and not self._blind:
            self._hold_here()
            self._switch(FlightMode.AUTO_LOITER)
            return
        # LAND, LAND_BLIND, and any action that needs a position we no longer have
        if action == Action.LAND_BLIND:
            self._blind = True
        self._hold_here()
        self._switch(FlightMode.AUTO_LAND)

    def _rc_loss_failsafe(self) -> None:
        """NAV_RCL_ACT once the sticks are gone (issue 18): 1 hold is what the axes already do; 2 return,
        3 land, 5 terminate, 6 disarm (in the air: terminate) act as PX4's, in flight."""
        action = RCL_ACTIONS.get(int(self.params["NAV_RCL_ACT"]))
        if action is not None and action != Action.HOLD and self.armed and not self.landed:
            self.say(f"RC loss failsafe: {action.value}", Severity.CRITICAL)
            self._failsafe_action(action)

    # --- the pilot's axes (autopilot.rc) -----------------------------------------
    _HOLD_MODES = frozenset({FlightMode.AUTO_LOITER, FlightMode.MANUAL, FlightMode.STABILIZED,
                             FlightMode.ALTCTL, FlightMode.POSCTL})
    _PILOT_MODES = frozenset({FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ALTCTL, FlightMode.POSCTL})

    def _manual_step(self) -> ManualOutput:
        now = self.now_wall_s
        self.rc.settle(now, self.params["RC_SW_DEBOUNCE"])
        # The loss is judged at the previous tick's wall time: every stick message that arrived before it
        # has been read since (the runner polls the links after each tick), so an autopilot that was
        # itself descheduled does not take a queue it has not read yet for a lost pilot.
        polled, self._rc_polled_wall_s = self._rc_polled_wall_s, now
        lost = self.rc.check_loss(polled, self.params["COM_RC_LOSS_T"], int(self.params["COM_RC_IN_MODE"]))
        if lost is not None:  # every channel released: the axes go back to the flight mode's preset
            if self.mode in self._PILOT_MODES or any(m != AxisMode.AUTO for m in self.manual.modes):
                self.say(f"{lost.label} lost: every axis auto, holding", Severity.WARNING)
                if self.mode in self._PILOT_MODES:
                    self._hold_here()
                    self._switch(FlightMode.AUTO_LOITER)
                self._rc_loss_failsafe()
            else:  # the pilot flew nothing (e.g. a cockpit that switched to Hold and closed)
                self.say(f"{lost.label} released" + (": holding" if self.mode == FlightMode.AUTO_LOITER else ""))
        before = self.manual.modes
        thrust_max = self.params["MDL_K"] * self.params["MDL_OMEGA_MAX"] ** 2 * self.n_rotors
        mo = self.manual.step(self.rc, self.mode, self.params, self._est_pos(), self._est_yaw(),
                              self.nav.pos_ned_m, self.nav.vel_ned_m_s, self.nav.yaw_rad, self._dt_s,
                              self._hover_thrust_n, thrust_max)
        if self.mode in self._HOLD_MODES and self._goal is None:
            for axis, value in mo.hold_updates.items():
                if axis == 1:  # rc.YAW
                    self.nav.yaw_rad = float(value)
                else:
                    self.nav.pos_ned_m[{0: 2, 2: 1, 3: 0}[axis]] = float(value)
        if mo.modes != before:
            self.say(describe(mo.modes))
        self._manual_out = mo
        return mo

    def _overrides(self, mo: ManualOutput) -> AxisOverrides | None:
        if mo.thrust_n is None and mo.tilt_sp_rad == (None, None) and mo.yaw_rate_sp_rad_s is None:
            return None
        tilt = [0.0 if a is None else a for a in mo.tilt_sp_rad]
        return AxisOverrides(
            tilt_sp_rad=np.array([tilt]), tilt_on=np.array([[a is not None for a in mo.tilt_sp_rad]]),
            yaw_rate_sp_rad_s=np.array([mo.yaw_rate_sp_rad_s or 0.0]),
            yaw_rate_on=np.array([mo.yaw_rate_sp_rad_s is not None]),
            thrust_n=np.array([mo.thrust_n or 0.0]), thrust_on=np.array([mo.thrust_n is not None]))

    def _offboard_overrides(self) -> AxisOverrides | None:
        """The attitude and rate forms of offboard fly the law's inner loop alone (autopilot.offboard)."""
        o = self._ofb_out
        if o is None or o.tilt_rad is None or self.mode != FlightMode.OFFBOARD:
            return None
        return AxisOverrides(
            tilt_sp_rad=np.array([o.tilt_rad]), tilt_on=np.ones((1, 2), dtype=bool),
            yaw_rate_sp_rad_s=np.array([o.yaw_rate_rad_s or 0.0]), yaw_rate_on=np.array([o.yaw_rate_rad_s is not None]),
            thrust_n=np.array([o.thrust_n or 0.0]), thrust_on=np.array([o.thrust_n is not None]))

    def on_output(self, out: CoreOutput) -> None:
        self.last_output = out
        if out.motor_health.newly_failed.any():
            self._motor_failure(out)
        self._thrust_n = float(out.law.thrust_n[0])
        self._watch_wind(bool(out.law.dist_limited[0]))
        phase = int(out.phase[0])
        if phase != self._last_phase:
            # Table I stays visible: every phase that begins is announced, in order, also those
            # that begin and end in the same tick because their axis had already settled
            first = self._last_phase + 1 if phase > self._last_phase else phase
            for p in range(max(first, 1), phase + 1):
                settled = " (already settled)" if p < phase else ""
                self.say(f"Table I phase {p}: {PHASE_NAMES[p - 1]}{settled}")
                self._events.append(PhaseBeganEvent(p))
            self._last_phase = phase

    WIND_WARN_S = 2.0  # the disturbance needs more tilt than CTL_DOB_TILT for this long: say so

    def _watch_wind(self, limited: bool) -> None:
        """Say once when the wind (any disturbance) is beyond what the law may tilt against, and
        once when it is back within; the law meanwhile holds with its bounded tilt (it drifts,
        it never flips)."""
        t_us = self.est.time_us if self.est is not None else 0
        if not limited:
            self._wind_limited_since_us = None
            if self._wind_warned and t_us - self._wind_ok_since_us > 5e6:
                self._wind_warned = False
                self.say("Wind back within limits: holding position")
            elif not self._wind_warned:
                self._wind_ok_since_us = t_us
            return
        self._wind_ok_since_us = t_us
        if self._wind_limited_since_us is None:
            self._wind_limited_since_us = t_us
        if not self._wind_warned and t_us - self._wind_limited_since_us >= self.WIND_WARN_S * 1e6:
            self._wind_warned = True
            self.say("Wind too strong to hold position: drifting", Severity.WARNING)

    def _wants_air(self) -> bool:
        """Is the target above where the vehicle is, or the manual throttle up (so the law should fly)?"""
        if not self.landed:
            return True
        o = self._ofb_out
        if self.mode == FlightMode.OFFBOARD and o is not None and o.thrust_n is not None:
            return o.thrust_n > 0.3 * self._hover_thrust_n  # an offboard thrust, as a manual throttle
        mo = self._manual_out
        if mo is not None and mo.thrust_n is not None:
            return mo.thrust_n > 0.3 * self._hover_thrust_n
        z_sp = mo.pos_ned_m[2] if mo is not None else self.nav.pos_ned_m[2]
        return bool(z_sp < self._est_pos()[2] - 0.3)

    def _update_mode(self) -> None:
        m = self.mode
        if m == FlightMode.AUTO_TAKEOFF:
            if self.armed and self._reached(self.nav.pos_ned_m, xy_tol=1e9):
                self.say("Takeoff complete")
                self._switch(FlightMode.AUTO_LOITER)
        elif m == FlightMode.OFFBOARD:
            if self._offboard_fresh():  # when stale, the offboard failsafe acts (autopilot.failsafe)
                eul = self.est.euler_rad[0] if self.est is not None else np.zeros(3)
                out = self._ofb.step(self._offboard, self._est_pos(), eul, self._dt_s, self.params)
                self.nav = _Nav(out.pos_ned_m, out.yaw_rad, out.vel_ned_m_s)
                self._ofb_out = out
        elif m == FlightMode.AUTO_LOITER:
            if self._orbit is not None:
                self._orbit_step()
            else:
                self._approach_step()
        elif m == FlightMode.AUTO_LAND:
            self._descend()
        elif m == FlightMode.AUTO_RTL:
            self._rtl()
        elif m == FlightMode.AUTO_MISSION:
            self._mission_step()
        elif m == FlightMode.AUTO_FOLLOW_TARGET:
            self._follow_step()

    def _descend(self) -> None:
        """Move the altitude setpoint down at the landing speed, never more than 1 m below the vehicle."""
        if not self.armed or self.landed:
            return
        self._landing = True
        v = self.params["MPC_LAND_SPEED"]
        z_sp = self.nav.pos_ned_m[2] + v * self._dt_s
        self.nav.pos_ned_m[2] = min(z_sp, self._est_pos()[2] + 1.0)
        self.nav.vel_ned_m_s = np.array([0.0, 0.0, v])

    def _rtl(self) -> None:
        if not self.armed or self.landed:
            return
        home = self._home_ned()
        ret_alt = self.params["RTL_RETURN_ALT"]
        desc_alt = self.params["RTL_DESCEND_ALT"]
        p = self._est_pos()
        s = self._rtl_stage
        if s == RtlStage.CLIMB:
            target = np.array([self.nav.pos_ned_m[0], self.nav.pos_ned_m[1], min(p[2], home[2] - ret_alt)])
            self.nav.pos_ned_m = target
            if self._reached(target):
                self._rtl_stage = RtlStage.RETURN
                dest = self._rtl_destination()  # home or the closest rally point
                self._set_target([dest[0], dest[1], target[2]], self.nav.yaw_rad)
        elif s == RtlStage.RETURN:
            if self._reached(self.nav.pos_ned_m):
                self._rtl_stage = RtlStage.DESCEND
        elif s == RtlStage.DESCEND:
            # A ramp at MPC_Z_VEL_MAX_DN, not a jump: a jump would restart Table I and open the
            # x/y loops (phase 1 first) for the whole descent, and the vehicle would drift off home.
            z_goal = max(self.nav.pos_ned_m[2], home[2] - desc_alt)
            v = self.params["MPC_Z_VEL_MAX_DN"]
            self.nav.pos_ned_m[2] = min(self.nav.pos_ned_m[2] + v * self._dt_s, z_goal)
            self.nav.vel_ned_m_s = np.array([0.0, 0.0, v if self.nav.pos_ned_m[2] < z_goal else 0.0])
            if self.nav.pos_ned_m[2] >= z_goal and self._reached(self.nav.pos_ned_m):
                self._rtl_stage = RtlStage.WAIT
                self._stage_since_us = self.time_us
        elif s == RtlStage.WAIT:
            delay = self.params["RTL_LAND_DELAY"]
            if delay >= 0 and self.time_us - self._stage_since_us >= delay * 1e6:
                self._rtl_stage = RtlStage.LAND
        elif s == RtlStage.LAND:
            self._descend()

    # --- missions ---------------------------------------------------------------
    def _mission_step(self) -> None:
        """Fly the current mission item; report it reached and move on (PX4's navigator)."""
        if not self.armed or self.origin is None:
            return
        if self._mission_finished or self._mission_seq >= len(self._mission):
            self._approach_step()  # finished: hold at the last target (each item is reported once)
            return
        item = self._mission[self._mission_seq]
        if not self._item_active:
            self._begin_item(item)
            self._item_active = True
        self._approach_step()
        if self._item_done(item):
            self._events.append(MissionItemReachedEvent(self._mission_seq))
            self._item_active = False
            self._item_hold_since_us = None
            if item.command == MavCmd.NAV_RETURN_TO_LAUNCH:
                self._rtl_stage = RtlStage.CLIMB
                self._switch(FlightMode.AUTO_RTL)
                return
            if self._mission_seq + 1 < len(self._mission):
                self._mission_seq += 1
                self._events.append(MissionCurrentChangedEvent(self._mission_seq))
            else:
                self._mission_finished = True
                self.say("Mission finished")

    def _item_target(self, item: MissionItem) -> np.ndarray:
        """The item's NED position; an item without lat/lon means "here" at its altitude."""
        home_alt = self.home.alt_amsl_m if self.home is not None else self.origin.alt_m
        alt = item_alt_amsl_m(item, home_alt)
        here = self._est_pos()
        if item.has_position:
            return lla_to_ned(self.origin, item.lat_deg, item.lon_deg, alt)
        down = self.origin.alt_m - alt
        return np.array([here[0], here[1], down])

    def _begin_item(self, item: MissionItem) -> None:
        cmd = item.command
        self._landing = False
        if cmd == MavCmd.DO_CHANGE_SPEED:
            speed = item.param2
            self.cruise_speed_m_s = math.nan if speed == -1 else float(speed)
            return
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            return
        if cmd == MavCmd.NAV_DELAY:  # wait where the vehicle is going (MAVSDK's loiter_time_s)
            self._goal = (self.nav.pos_ned_m.copy(), self.nav.yaw_rad) if self._goal is None else self._goal
            return
        target = self._item_target(item)
        if cmd == MavCmd.NAV_TAKEOFF:
            here = self._est_pos()
            target[:2] = here[:2]
            if not self.landed:  # PX4: a takeoff item flown in the air is reached at once
                target = here
        if cmd == MavCmd.NAV_LAND:
            target[2] = self._est_pos()[2]  # fly there at this height first, then descend
        # A first waypoint flown from the ground needs no implicit takeoff: Table I
        # closes the altitude loop first, so the vehicle climbs before it moves.
        yaw = math.radians(item.param4) if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF) \
            and math.isfinite(item.param4) else self.nav.yaw_rad
        self._goal = (target, yaw)

    def _approach_step(self) -> None:
        """Move the setpoint toward the goal: at once (the law's own speed limit)
        or, when a lower cruise speed is asked, at that speed with feed-forward."""
        if self._goal is None:
            return
        target, yaw = self._goal
        speed = self.cruise_speed_m_s if math.isfinite(self.cruise_speed_m_s) else self.params["MPC_XY_CRUISE"]
        natural = 9.80665 * self.params["CTL_ROLL_SAT4"] * self.params["CTL_TSCALE"]
        if speed >= natural or self._dt_s <= 0:
            if not np.array_equal(self.nav.pos_ned_m, target) or self.nav.yaw_rad != yaw:
                self._set_target(target, yaw)
            return
        d = target[:2] - self.nav.pos_ned_m[:2]
        dist = float(np.hypot(*d))
        # a trapezoid: speed up from the setpoint's own speed, slow down to stop at the target
        acc = self.params["NAV_SP_ACC"]
        v_now = min(speed, float(np.hypot(*self.nav.vel_ned_m_s[:2])) + acc * self._dt_s,
                    math.sqrt(2.0 * acc * dist))
        # and never run more than a metre ahead of the vehicle: the law then flies the asked
        # speed by its feed-forward instead of catching up a growing error at its own top speed
        lead = float(np.dot(self.nav.pos_ned_m[:2] - self._est_pos()[:2], d)) / dist if dist > 0 else 0.0
        if lead > 1.0:
            v_now = 0.0
        step = v_now * self._dt_s
        pos = self.nav.pos_ned_m.copy()
        pos[2] = target[2]
        if dist <= max(step, 1e-3):
            pos[:2] = target[:2]
            vel = np.zeros(3)
        else:
            pos[:2] += d / dist * step
            vel = np.array([d[0] / dist * v_now, d[1] / dist * v_now, 0.0])
        self.nav = _Nav(pos, yaw, vel)

    def _item_done(self, item: MissionItem) -> bool:
        cmd = item.command
        if cmd in (MavCmd.DO_CHANGE_SPEED, MavCmd.NAV_RETURN_TO_LAUNCH):
            return True
        if self._goal is None:
            return False
        target = self._goal[0]
        if cmd == MavCmd.NAV_LAND:
            if self.landed:
                return True
            if self._landing or self._reached(np.array([target[0], target[1], self._est_pos()[2]])):
                self._goal = (np.array([target[0], target[1], self.nav.pos_ned_m[2]]), self.nav.yaw_rad)
                self._descend()
                self._goal = (self.nav.pos_ned_m.copy(), self.nav.yaw_rad)
            return False
        radius = item.param2 if cmd == MavCmd.NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0 \
            else self.params["NAV_ACC_RAD"]
        p = self._est_pos()
        there = bool(np.hypot(*(p[:2] - target[:2])) < radius and abs(p[2] - target[2]) < self.params["NAV_ALT_TOL"])
        if not there:
            return False
        hold_s = item.param1 if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_DELAY) else 0.0
        if self._item_hold_since_us is None:
            self._item_hold_since_us = self.time_us
        return self.time_us - self._item_hold_since_us >= hold_s * 1e6

    def _land_detector(self, flying: bool) -> None:
        if self.landed or self.est is None:
            return
        v = self.est.vel_ned_m_s[0]
        low_thrust = self._thrust_n < 0.85 * self._hover_thrust_n
        mo = self._manual_out
        o = self._ofb_out if self.mode == FlightMode.OFFBOARD else None
        if (mo is not None and mo.thrust_n is not None) or (o is not None and o.thrust_n is not None):
            wants_down = True  # a manual throttle below hover, with the vehicle not moving: on the ground
        else:
            z_sp = mo.pos_ned_m[2] if mo is not None else self.nav.pos_ned_m[2]
            wants_down = z_sp > self._est_pos()[2] + 0.3
        calm = abs(v[2]) < self.params["LNDMC_Z_VEL_MAX"] and (
            self._blind or np.hypot(v[0], v[1]) < self.params["LNDMC_XY_VEL_MAX"])  # unaided velocity drifts
        if calm and low_thrust and wants_down:
            if self._land_candidate_since_us is None:
                self._land_candidate_since_us = self.time_us
            elif self.time_us - self._land_candidate_since_us >= self.params["LNDMC_TRIG_TIME"] * 1e6:
                self.landed = True
                self._landed_since_us = self.time_us
                self.say("Landing detected")
                if self.mode == FlightMode.AUTO_MISSION:
                    self._mission_step()  # a LAND item is reached at touchdown: report it in this tick
        else:
            self._land_candidate_since_us = None

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        if self._has_flown:
            if self.time_us - self._landed_since_us >= self.params["COM_DISARM_LAND"] * 1e6 \
                    and self.params["COM_DISARM_LAND"] >= 0:
                self._disarm("Disarmed after landing")
        else:
            t = self.params["COM_DISARM_PRFLT"]
            if t >= 0 and self.time_us - self._armed_since_us >= t * 1e6 and not self._wants_air():
                self._disarm("Disarmed: no takeoff")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._landing = False
        self._blind = False
        self.say(why)
        if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL, FlightMode.AUTO_TAKEOFF):
            self._switch(FlightMode.AUTO_LOITER)
        self._hold_here()

    def on_sensors(self, imu, mag, baro) -> None:
        """The tick's raw samples (the runner's; ``mag``/``baro`` None on ticks without one): kept as they
        are, converted only when a stream asks (HIGHRES_IMU and its kin)."""
        _, last_mag, last_baro = self._sensors
        self._sensors = (imu, mag if mag is not None else last_mag, baro if baro is not None else last_baro)

    def imu_report(self) -> ImuReport | None:
        imu, mag, baro = self._sensors
        if imu is None:
            return None
        nan3 = (math.nan,) * 3
        return ImuReport(
            imu.time_us - (self._t0_us or imu.time_us), tuple(float(v) for v in imu.accel_frd_m_s2[0]),
            tuple(float(v) for v in imu.gyro_frd_rad_s[0]),
            tuple(float(v) for v in mag.field_frd_gauss[0]) if mag is not None else nan3,
            float(baro.pressure_hpa[0]) if baro is not None else math.nan,
            float(baro.temperature_c[0]) if baro is not None else math.nan)

    # --- VehicleInterface ------------------------------------------------------
    def telemetry(self) -> Telemetry:
        e = self.est
        if e is None:
            pos = vel = eul = om = (0.0, 0.0, 0.0)
            q = (1.0, 0.0, 0.0, 0.0)
        else:
            pos, vel, eul, om = (tuple(float(x) for x in a[0]) for a in
                                 (e.pos_ned_m, e.vel_ned_m_s, e.euler_rad, e.omega_frd_rad_s))
            q = tuple(float(x) for x in e.q_ned_frd[0])
        lat = lon = alt = math.nan
        if self.origin is not None:
            la, lo, al = ned_to_lla(self.origin, np.array(pos))
            lat, lon, alt = float(la), float(lo), float(al)
        alt_rel = -pos[2] + (self._home_ned()[2] if self.home is not None else 0.0)
        out = self.last_output
        motors = tuple(float(c) for c in out.motor_cmd[0]) if out is not None else (0.0,) * self.n_rotors
        phase = int(out.phase[0]) if out is not None else 0
        thrust_max = self.params["MDL_K"] * self.params["MDL_OMEGA_MAX"] ** 2 * self.n_rotors
        ok, _ = self._estimator_ready()
        fence = self.params["GF_ACTION"] != 0 and (self.params["GF_MAX_HOR_DIST"] > 0
                                                   or self.params["GF_MAX_VER_DIST"] > 0)
        health = SensorHealth(estimator_ok=bool(e is not None and e.attitude_ok[0] and e.position_ok[0]),
                              gps_healthy=self.gps.fix_type >= 3, mag_healthy=bool(e is not None and e.heading_ok[0]),
                              fence_enabled=bool(fence), fence_ok=not self.failsafes.active("geofence"))
        return Telemetry(
            time_boot_ms=(self.time_us - (self._t0_us or 0)) // 1000, armed=self.armed, mode=self.mode,
            landed_state=self._landed_state(), pos_ned_m=pos, vel_ned_m_s=vel, euler_rad=eul,
            omega_frd_rad_s=om, q_ned_frd=q, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_m=alt_rel,
            home=self.home, gps=self.gps, battery=self.battery, motor_outputs=motors, phase=phase,
            axmode=pack_axmode(self.manual.modes),
            mission_seq=self._mission_seq, mission_finished=self._mission_finished and bool(self._mission),
            sensors=health,
            throttle_pct=100.0 * self._thrust_n / thrust_max if self.armed else 0.0,
            rc_channels_us=tuple(self.rc.channels_us), prearm_ok=ok and not self.armed,
            origin=None if self.origin is None else HomePosition(self.origin.lat_deg, self.origin.lon_deg,
                                                                 self.origin.alt_m),
            **self._setpoint_telemetry(),
        )

    def _setpoint_telemetry(self) -> dict:
        """The setpoint the law flies (POSITION_TARGET_LOCAL_NED), once a tick has made one."""
        mo = self._manual_out
        if mo is None:
            return {}
        return {"setpoint_pos_ned_m": tuple(float(v) for v in mo.pos_ned_m), "setpoint_yaw_rad": float(mo.yaw_rad)}

    def _landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self._landing:
            return LandedState.LANDING
        if -self._est_pos()[2] < 1.0 and self.nav.pos_ned_m[2] < self._est_pos()[2]:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def arm(self, arm: bool, force: bool) -> CommandOutcome:
        if not arm:
            if not self.armed:
                return CommandOutcome.ok()
            if not self.landed and not force:
                return CommandOutcome.denied("Disarm refused: not landed")
            self._disarm("Disarmed")
            return CommandOutcome.ok()
        if self.armed:
            return CommandOutcome.ok()
        if not force:
            ok, why = self._estimator_ready()
            if not ok:
                return CommandOutcome.denied(f"Arming denied: {why}")
            if self.mode not in _ARMABLE:
                return CommandOutcome.denied(f"Arming denied: not in {self.mode.value}")
            if self.mode == FlightMode.OFFBOARD and not self._offboard_fresh():
                return CommandOutcome.denied("Arming denied: no offboard setpoint")
            if self.mode == FlightMode.AUTO_MISSION and not self._mission:
                return CommandOutcome.denied("Arming denied: no mission")
            crit = self.params["BAT_CRIT_THR"] * 100.0
            if math.isfinite(self.battery.remaining_pct) and self.battery.remaining_pct < crit:
                return CommandOutcome.denied("Arming denied: battery critical")
        self.armed = True
        self._armed_since_us = self.time_us
        self._has_flown = False
        self._landing = False
        if self.origin is not None:  # home is where it armed, as PX4
            p = self._est_pos()
            la, lo, al = ned_to_lla(self.origin, p)
            self.home = HomePosition(float(la), float(lo), float(al), tuple(float(x) for x in p))
        self.say("Armed")
        if self.mode == FlightMode.AUTO_TAKEOFF:
            self._start_takeoff()
        elif self.mode == FlightMode.AUTO_LOITER:
            self._hold_here()
        elif self.mode == FlightMode.AUTO_MISSION:
            self._restart_mission(self._mission_seq if not self._mission_finished else 0)
        return CommandOutcome.ok()

    def _restart_mission(self, seq: int) -> None:
        self._mission_finished = False
        self._item_active = False
        self._item_hold_since_us = None
        self._goal = None
        if seq != self._mission_seq:
            self._mission_seq = seq
            self._events.append(MissionCurrentChangedEvent(seq))

    def _offboard_fresh(self) -> bool:
        sp = self._offboard
        return sp is not None and self.now_wall_s - sp.received_wall_s <= self.params["COM_OF_LOSS_T"]

    def set_mode(self, mode: FlightMode) -> CommandOutcome:
        if mode == self.mode:
            return CommandOutcome.ok()
        if mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            return CommandOutcome.denied("Offboard refused: no setpoint stream")
        if mode in (FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ALTCTL, FlightMode.POSCTL):
            self._hold_here()
        if mode == FlightMode.AUTO_LOITER:
            self._hold_here()
        elif mode == FlightMode.AUTO_TAKEOFF:
            self._takeoff_alt_rel_m = self.params["MIS_TAKEOFF_ALT"]
            if self.armed:
                self._start_takeoff()
        elif mode == FlightMode.AUTO_LAND:
            self._hold_here()
        elif mode == FlightMode.AUTO_RTL:
            if self.home is None:
                return CommandOutcome.denied("RTL refused: no home position")
            self._rtl_stage = RtlStage.CLIMB
            self._hold_here()
        elif mode == FlightMode.AUTO_MISSION:
            if not self._mission:
                return CommandOutcome.denied("Mission refused: no mission uploaded")
            self._restart_mission(0 if self._mission_finished else self._mission_seq)
            self._hold_here()
        elif mode == FlightMode.AUTO_FOLLOW_TARGET:
            if self.origin is None or not self.armed or self.landed:
                return CommandOutcome.denied("Follow me refused: not flying")
            self._hold_here()  # until the first fix, as PX4
            self._follow.reset()
            self._switch(mode)
            self.say(f"Follow me: {self._follow.state.value}, holding")
            return CommandOutcome.ok()
        self._switch(mode)
        return CommandOutcome.ok()

    # --- follow-me (autopilot.follow_target) ------------------------------------------
    def follow_target(self, fix: FollowTargetFix) -> CommandOutcome:
        if self.origin is None:
            return CommandOutcome.denied("Follow target ignored: no position estimate yet")
        has_alt = math.isfinite(fix.alt_amsl_m)
        if not has_alt and int(self.params["FLW_TGT_ALT_M"]) == 2:
            return CommandOutcome.denied("Follow target: no altitude for FLW_TGT_ALT_M 2")
        pos = lla_to_ned(self.origin, fix.lat_deg, fix.lon_deg, fix.alt_amsl_m if has_alt else self.origin.alt_m)
        away = float(np.hypot(*(pos[:2] - self._home_ned()[:2])))
        if away > TARGET_MAX_DIST_M:
            return CommandOutcome.denied(f"Follow target: {away / 1000:.0f} km from home, "
                                         f"over {TARGET_MAX_DIST_M / 1000:.0f} km")
        self._follow.add_fix(TargetFix((float(pos[0]), float(pos[1]), float(pos[2]) if has_alt else math.nan),
                                       fix.vel_ned_m_s, self.time_us * 1e-6, fix.received_wall_s), self.params)
        return CommandOutcome.ok()

    def _follow_step(self) -> None:
        if not self.armed or self.landed:
            return
        before = self._follow.state
        sp = self._follow.step(self.time_us * 1e-6, self.now_wall_s, self._dt_s, self._est_pos(), self._home_ned(),
                               self.params)
        if sp is not None:
            self.nav = _Nav(sp.pos_ned_m, sp.yaw_rad, sp.vel_ned_m_s)
        elif before == FollowState.FOLLOWING:
            self._hold_here()  # no fresh fix: hold where it is, as PX4
        if self._follow.state != before:
            lost = self._follow.state == FollowState.LOST
            self.say("Follow me: target lost, holding" if lost else "Follow me: following the target",
                     Severity.WARNING if lost else Severity.INFO)

    def _start_takeoff(self) -> None:
        alt = self._takeoff_alt_rel_m if math.isfinite(self._takeoff_alt_rel_m) else self.params["MIS_TAKEOFF_ALT"]
        p = self._est_pos()
        self._set_target([p[0], p[1], self._home_ned()[2] - alt], self._est_yaw())

    def takeoff(self, alt_rel_m: float | None, lat_deg: float | None = None, lon_deg: float | None = None,
                yaw_rad: float | None = None) -> CommandOutcome:
        if not self.landed:
            return CommandOutcome.denied("Takeoff refused: already flying")
        alt = self.params["MIS_TAKEOFF_ALT"] if alt_rel_m is None or not math.isfinite(alt_rel_m) else alt_rel_m
        if not 0.5 <= alt <= 500.0:
            return CommandOutcome(MavResult.DENIED, f"Takeoff refused: altitude {alt:g} m out of range")
        self._takeoff_alt_rel_m = alt
        self._switch(FlightMode.AUTO_TAKEOFF)
        if self.armed:
            self._start_takeoff()
        return CommandOutcome.ok()

    def land(self) -> CommandOutcome:
        if not self.armed or self.landed:
            return CommandOutcome.denied("Land refused: not flying")
        self._hold_here()
        self._switch(FlightMode.AUTO_LAND)
        return CommandOutcome.ok()

    def return_to_launch(self) -> CommandOutcome:
        return self.set_mode(FlightMode.AUTO_RTL)

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float,
                   speed_m_s: float) -> CommandOutcome:
        if self.origin is None:
            return CommandOutcome.denied("Reposition refused: no position estimate")
        if not self.armed or self.landed:
            return CommandOutcome.denied("Reposition refused: not flying")
        here = self._est_pos()
        la, lo, al = (float(x) for x in ned_to_lla(self.origin, here))
        target = lla_to_ned(self.origin, lat_deg if math.isfinite(lat_deg) else la,
                            lon_deg if math.isfinite(lon_deg) else lo,
                            alt_amsl_m if math.isfinite(alt_amsl_m) else al)
        if np.hypot(*(target[:2] - here[:2])) > 10_000:
            return CommandOutcome.denied("Reposition refused: target over 10 km away")
        if math.isfinite(speed_m_s) and speed_m_s > 0:
            self.cruise_speed_m_s = speed_m_s
        self._goal = (target, yaw_rad if math.isfinite(yaw_rad) else self.nav.yaw_rad)
        self._switch(FlightMode.AUTO_LOITER)
        self._approach_step()
        return CommandOutcome.ok()

    def orbit(self, radius_m: float, speed_m_s: float, yaw_behaviour: int, lat_deg: float, lon_deg: float,
              alt_amsl_m: float) -> CommandOutcome:
        """MAV_CMD_DO_ORBIT as PX4: circle the centre (NaN: here) at ``radius_m`` (sign: direction), at
        ``speed_m_s`` (NaN: the default), with the yaw behaviour; refused when the circle would leave the
        fence. The vehicle flies onto the circle, then round it until another command or mode."""
        if self.origin is None or not self.armed or self.landed:
            return CommandOutcome.denied("Orbit refused: not flying")
        if not (math.isfinite(radius_m) and radius_m != 0.0):
            return CommandOutcome.denied("Orbit refused: radius must be non-zero")
        r = abs(radius_m)
        if r > ORBIT_RADIUS_MAX_M:
            return CommandOutcome.denied(f"Orbit refused: radius {r:g} m over {ORBIT_RADIUS_MAX_M:g} m")
        if yaw_behaviour not in (0, 1, 2, 3, 4):
            return CommandOutcome.denied(f"Orbit refused: yaw behaviour {yaw_behaviour} unknown")
        here = self._est_pos()
        la, lo, al = (float(x) for x in ned_to_lla(self.origin, here))
        centre = lla_to_ned(self.origin, lat_deg if math.isfinite(lat_deg) else la,
                            lon_deg if math.isfinite(lon_deg) else lo, alt_amsl_m if math.isfinite(alt_amsl_m) else al)
        if self._plans[MissionType.FENCE] or self.params["GF_MAX_HOR_DIST"] > 0:
            home = self._home_ned()
            for a in np.linspace(0.0, 2.0 * math.pi, 72, endpoint=False):
                p = centre + np.array([r * math.cos(a), r * math.sin(a), 0.0])
                h_max = self.params["GF_MAX_HOR_DIST"]
                if (self._fence is None and self._plans[MissionType.FENCE]):
                    self._fence = Geofence(self._plans[MissionType.FENCE], self.origin)
                if (self._fence is not None and self._fence.breached(p)) \
                        or (h_max > 0 and np.hypot(*(p[:2] - home[:2])) > h_max):
                    return CommandOutcome.denied("Orbit refused: the circle leaves the geofence")
        v = speed_m_s if math.isfinite(speed_m_s) and speed_m_s > 0 else ORBIT_SPEED_DEFAULT_M_S
        v = min(v, math.sqrt(ORBIT_ACCEL_MAX_M_S2 * r), self.params["MPC_XY_VEL_MAX"])
        d = here[:2] - centre[:2]
        angle = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-3 else 0.0
        self._goal = None
        self._switch(FlightMode.AUTO_LOITER)
        self._orbit = _Orbit(centre, float(radius_m), v, int(yaw_behaviour), angle, self._est_yaw())
        self.say(f"Orbit: radius {r:g} m at {v:.1f} m/s")
        self._orbit_step()
        return CommandOutcome.ok()

    def _orbit_step(self) -> None:
        o = self._orbit
        r = abs(o.radius_m)
        sign = 1.0 if o.radius_m > 0 else -1.0  # clockwise seen from above: north → east
        o.angle_rad = (o.angle_rad + sign * o.speed_m_s / r * self._dt_s) % (2.0 * math.pi)
        c, s_ = math.cos(o.angle_rad), math.sin(o.angle_rad)
        pos = o.centre_ned_m + np.array([r * c, r * s_, 0.0])
        vel = sign * o.speed_m_s * np.array([-s_, c, 0.0])
        yaw = {0: math.atan2(-s_, -c), 1: o.initial_yaw_rad, 3: math.atan2(vel[1], vel[0])}.get(o.yaw_behaviour,
                                                                                                 self.nav.yaw_rad)
        self.nav = _Nav(pos, yaw, vel)

    def change_speed(self, speed_m_s: float) -> CommandOutcome:
        if not (math.isfinite(speed_m_s) and 0 < speed_m_s <= self.params["MPC_XY_VEL_MAX"]):
            return CommandOutcome.denied(f"Speed {speed_m_s:g} m/s out of range")
        self.cruise_speed_m_s = speed_m_s
        return CommandOutcome.ok()

    def start_mission(self, first_seq: int, last_seq: int) -> CommandOutcome:
        if not self._mission:
            return CommandOutcome.denied("Mission refused: no mission uploaded")
        if first_seq:
            r = self.set_mission_current(first_seq)
            if not r.accepted:
                return r
        return self.set_mode(FlightMode.AUTO_MISSION)

    def set_mission_current(self, seq: int) -> CommandOutcome:
        if not 0 <= seq < max(len(self._mission), 1):
            return CommandOutcome.denied(f"Mission item {seq} does not exist")
        self._restart_mission(seq)
        return CommandOutcome.ok()

    def inject_failure(self, unit: int, failure_type: int, instance: int) -> CommandOutcome:
        """Forward to the SITL with the next actuator answer (the link checked SYS_FAILURE_EN)."""
        fault = map_inject_failure(unit, failure_type, instance, self.n_rotors)
        if not isinstance(fault, InjectedFault):
            return CommandOutcome.unsupported(f"Failure injection: {fault}")
        self._sim_injections.append((unit, failure_type, instance))
        self.say(f"Failure injected: {fault.text}", Severity.WARNING)
        return CommandOutcome.ok()

    def take_sim_injections(self) -> list[tuple[int, int, int]]:
        """The INJECT_FAILURE (unit, type, instance) to send to the SITL now (the runner's)."""
        out, self._sim_injections = self._sim_injections, []
        return out

    def _motor_failure(self, out: CoreOutput) -> None:
        """A motor failure was just detected (autopilot.fault_detection): tell, then COM_ACT_FAIL_ACT."""
        health = out.motor_health
        for i in np.flatnonzero(health.newly_failed[0]):
            left = 100.0 * float(health.effectiveness[0, i])
            self.say(f"Motor {i + 1} failure detected: {left:.0f}% thrust left", Severity.CRITICAL)
        act = int(self.params["COM_ACT_FAIL_ACT"])
        action = {0: Action.WARN, 1: Action.HOLD, 2: Action.LAND, 3: Action.RETURN,
                  4: Action.TERMINATE}.get(act, Action.LAND)
        if action != Action.WARN and self.armed and not self.landed:
            self.say(f"Motor failure: {action.value}", Severity.CRITICAL)
        self._failsafe_action(action)

    def set_offboard_target(self, setpoint: OffboardSetpoint) -> bool:
        self._offboard = setpoint  # any form, validated by the link (autopilot.gcs.offboard_decode)
        return True

    def rc_override(self, override: RcOverride) -> None:
        was_active = self.rc.chosen == override.source and self.rc.active()
        unused = self.rc.update(override.channels_us, override.received_wall_s, self.params["RC_SW_DEBOUNCE"],
                                override.source, int(self.params["COM_RC_IN_MODE"]), self.params["COM_RC_LOSS_T"],
                                override.buttons)
        # sticks that fly nothing are said so, at most every 5 s (wall clock): a pilot must know
        if unused is not None and override.received_wall_s - self._rc_unused_said_wall_s >= 5.0:
            self._rc_unused_said_wall_s = override.received_wall_s
            self.say(unused, Severity.WARNING)
        if was_active and self.rc.chosen == override.source and not self.rc.active():  # every channel 0
            self.say(f"{override.source.label} released" + (": holding" if self.mode == FlightMode.AUTO_LOITER else ""))

    def mission_items(self) -> list[MissionItem]:
        return list(self._mission)

    def replace_mission(self, items: Sequence[MissionItem]) -> CommandOutcome:
        # PX4 accepts a new mission in flight too; it then starts from item 0.
        self._mission = list(items)
        self._mission_seq = -1  # so the restart below announces item 0
        self._restart_mission(0)
        if self.mode == FlightMode.AUTO_MISSION:
            self._hold_here()
        return CommandOutcome.ok()

    def mission_current(self) -> int:
        return self._mission_seq

    def drain_events(self) -> list[VehicleEvent]:
        ev, self._events = self._events, []
        return ev

    def gcs_heartbeat(self, received_wall_s: float) -> None:
        self._gcs_heartbeat_wall_s = received_wall_s

    def on_param_changed(self, name: str) -> None:
        if name == "MDL_MASS":
            self._hover_thrust_n = self.params["MDL_MASS"] * 9.80665


__all__ = ["COMMANDER_PARAMS", "Commander", "TickDecision"]
