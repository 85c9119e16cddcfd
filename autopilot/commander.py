"""The commander: arming, the mode machine and failsafe dispatch (PX4's commander module).

One vehicle (the flight process). It implements the ground-station seam
(:class:`autopilot.gcs.interface.VehicleInterface`) and, once per simulator
tick, turns the estimate and the active mode into a :class:`Setpoint` and
a decision of who flies, which the :class:`autopilot.core.FlightCore`
flies. No sockets, no clocks: the runner passes the simulated time of the
tick and the wall-clock time (for link timeouts, which count wall time).

Its rooms, as PX4's:

- where an automatic mode flies: :mod:`autopilot.navigator` (one class per
  mode: take-off, hold/reposition, orbit, land, RTL, the mission executor);
- on the ground or flying: :mod:`autopilot.land_detector`;
- the pre-arm checks and the auto-disarm: :mod:`autopilot.arming`;
- which failsafe fired: :mod:`autopilot.failsafe` (the commander applies the action);
- the pilot's sticks and per-axis modes: :mod:`autopilot.rc`;
- offboard forms: :mod:`autopilot.offboard`;
- the snapshot the link streams: :mod:`autopilot.telemetry`.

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

import math
from collections.abc import Sequence

import numpy as np

from autopilot.arming import COM_DISARM_PRFLT, auto_disarm_reason, estimator_refusal, prearm_refusal
from autopilot.control import AxisOverrides, Setpoint
from autopilot.core import CoreOutput
from autopilot.failsafe import RCL_ACTIONS, Action, FailsafeInputs, Failsafes
from autopilot.gcs.interface import AutopilotVersion, CommandOutcome, ImuReport, MavResult, RcOverride, Telemetry
from autopilot.gcs.px4_modes import QGC_NAMES
from autopilot.geofence import Geofence
from autopilot.land_detector import LAND_DETECTOR_PARAMS, LandDetector, LandDetectorInputs
from autopilot.messages import EstimatedState
from autopilot.mission import MissionItem, MissionType
from autopilot.navigator import NAVIGATOR_PARAMS, NavContext, Navigator, NavSetpoint
from autopilot.navigator.orbit import ORBIT_RADIUS_MAX_M, YAW_BEHAVIOURS, orbit_speed
from autopilot.offboard import OffboardOutput, OffboardTracker
from autopilot.params import ParamDef, ParamRegistry
from autopilot.rc import NED_INDEX, YAW, AxisMode, ManualControl, ManualOutput, RcInput, describe, pack_axmode
from autopilot.telemetry import build_telemetry, imu_report, landed_state
from autopilot.vehicle_status import (
    BatteryState,
    FlightMode,
    FollowTargetFix,
    GpsRaw,
    HomePosition,
    LandedState,
    OffboardSetpoint,
    PhaseBeganEvent,
    Severity,
    StatusTextEvent,
    VehicleEvent,
)
from mav6.atmosphere import GRAVITY_M_S2
from mav6.failures import InjectedFault, map_inject_failure
from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla
from mav6.records import record

# The registry's order is kept (PARAM_REQUEST_LIST indices): the land detector's and the navigator's
# own parameters sit in their modules and are listed here where they always were.
COMMANDER_PARAMS: tuple[ParamDef, ...] = (
    COM_DISARM_PRFLT,
    *LAND_DETECTOR_PARAMS,
    *NAVIGATOR_PARAMS,
    # PX4's name, numbering and range
    ParamDef("COM_ACT_FAIL_ACT", 2, 0, 4, "",
             "Action when a motor failure is detected: 0 warn and continue, 1 hold, 2 land, 3 return, "
             "4 terminate", "int"),
)

# COM_ACT_FAIL_ACT's numbering
_MOTOR_FAIL_ACTIONS = {0: Action.WARN, 1: Action.HOLD, 2: Action.LAND, 3: Action.RETURN, 4: Action.TERMINATE}

# The members the per-tick path compares, as module constants compared with ``is`` (members are singletons):
# reading one through its class costs ~0.27 µs on Python 3.11 (EnumType's __getattr__ hook), ``is`` 0.03
_OFFBOARD, _AUTO_LOITER = FlightMode.OFFBOARD, FlightMode.AUTO_LOITER
_AUTO_FOLLOW_TARGET = FlightMode.AUTO_FOLLOW_TARGET
_SEMI = AxisMode.SEMI  # (an IntEnum: compared with ==, C's int comparison, as a mode may come as an int)
_FENCE, _RALLY = MissionType.FENCE, MissionType.RALLY

AIR_MARGIN_M = 0.3  # the setpoint this far above (below) the vehicle asks to fly (to land)
IDLE_THRUST_FRACTION = 0.3  # a manual or offboard thrust above this fraction of hover asks to fly
REPOSITION_MAX_M = 10_000.0  # a DO_REPOSITION farther than this is refused


def _semi_mask(modes) -> np.ndarray:
    """(1, 4) bool of the semi-automatic axes of ``modes``, which has one (on_estimate asks; with none, the
    decision's mask is None and the core skips it)."""
    return np.array([[m == _SEMI for m in modes]])


@record
class TickDecision:
    """What the commander decided for one tick (N = 1 arrays, for the core)."""

    setpoint: Setpoint
    flying: np.ndarray  # (1,) bool
    armed: np.ndarray  # (1,) bool
    overrides: AxisOverrides | None
    available: np.ndarray | None  # (1, n) bool
    force_loops: np.ndarray | None = None  # (1, 4) bool: semi axes keep their loops closed (rc.ALT, ...)
    no_position: np.ndarray | None = None  # (1,) bool: no position estimate, x/y loops open
    ground_contact: np.ndarray | None = None  # (1,) bool: touching down (the motor-failure detector holds)
    every_tick: bool = False  # decide again at the next tick, not at COM_RATE_HZ: a touchdown may be near


# (1,) flags shared by every decision: the core, the pipeline and the batch only read a decision's arrays
# (not made read-only: numba types a read-only array apart, and would compile the core kernel again for it)
_YES, _NO = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
PHASE_NAMES = ("altitude", "yaw", "roll/y", "pitch/x")  # Table I, phases 1-4


class Commander:
    """One vehicle's state machine. See the module docstring."""

    def __init__(self, params: ParamRegistry, n_rotors: int, version: AutopilotVersion | None = None) -> None:
        self.params = params
        self.autopilot_version = version or AutopilotVersion()
        self.n_rotors = n_rotors
        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        self.time_us = 0
        self._dt_s = 0.0
        self._t0_us: int | None = None
        self.now_wall_s = 0.0
        self.est: EstimatedState | None = None
        self.origin: GeoOrigin | None = None
        self.home: HomePosition | None = None
        # what the links tell the ground stations (drain_events); the runner serves the links at once while it is
        # not empty, so an event (a STATUSTEXT, a phase begun) goes out with the tick it came in
        self.events: list[VehicleEvent] = []
        self.navigator = Navigator(self._emit)
        self.land_detector = LandDetector()
        self._offboard: OffboardSetpoint | None = None
        self._has_flown = False
        self._armed_since_us = 0
        self._thrust_n = 0.0
        self._hover_thrust_n = params["MDL_MASS"] * GRAVITY_M_S2
        self._thrust_max_version, self._thrust_max_n = -1, 0.0  # all rotors at MDL_OMEGA_MAX (_manual_step)
        self.last_output: CoreOutput | None = None
        self.gps = GpsRaw()
        self.battery = BatteryState()
        self._scripted_goto: tuple[np.ndarray, float] | None = None
        self._gcs_heartbeat_wall_s = -math.inf
        self.rc = RcInput()
        self._rc_polled_wall_s = -math.inf  # the previous tick's wall time (see _manual_step)
        self._rc_unused_said_wall_s = -math.inf
        self.manual = ManualControl()
        self._manual_out: ManualOutput | None = None
        self._telemetry_key: tuple | None = None  # telemetry(): the snapshot of the last key
        self._telemetry: Telemetry | None = None
        self._last_phase = 0
        self._failed_seen = bytes(n_rotors)  # the detector's latched failed set at the last on_output
        self._wind_limited_since_us: int | None = None
        self._wind_ok_since_us = 0
        self._wind_warned = False
        self.sim_injections: list[tuple[int, int, int]] = []  # INJECT_FAILURE for the SITL, next tick
        self.failsafes = Failsafes()
        self._blind = False  # landing without a position estimate: lateral loops open, attitude level
        self._sensors: tuple = (None, None, None)  # latest (ImuSample, MagSample, BaroSample), for telemetry
        self._ofb = OffboardTracker()  # offboard forms (autopilot.offboard)
        self._ofb_out: OffboardOutput | None = None
        self._plans: dict[int, list[MissionItem]] = {MissionType.FENCE: [], MissionType.RALLY: []}
        self._fence: Geofence | None = None  # the fence plan in the local frame, built once the origin is known

    def script_goto(self, pos_ned_m, yaw_rad: float) -> None:
        """Arm as soon as the pre-arm checks pass and fly to ``pos_ned_m`` (``--goto``).

        For scripted and batch-comparable runs: the arming instant then depends
        only on simulated time, so a flight is reproducible bit for bit."""
        self._scripted_goto = (np.asarray(pos_ned_m, dtype=float), float(yaw_rad))

    # --- state the rooms hold ------------------------------------------------------
    @property
    def landed(self) -> bool:
        return self.land_detector.landed

    @property
    def nav(self) -> NavSetpoint:
        """The navigator's setpoint (what the automatic modes ask)."""
        return self.navigator.sp

    @property
    def cruise_speed_m_s(self) -> float:
        return self.navigator.cruise_speed_m_s

    # --- helpers -------------------------------------------------------------
    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        # whole: the link splits a text over 50 bytes into chunks (id, chunk_seq) that clients join
        self.events.append(StatusTextEvent(severity, text))

    def _emit(self, event: VehicleEvent) -> None:
        self.events.append(event)

    def _ctx(self) -> NavContext:
        """The vehicle as the navigator sees it now."""
        return NavContext(self.time_us, self._dt_s, self.est, self.params, self.armed, self.land_detector.landed,
                          self.origin, self.home, self._plans[_RALLY], self.now_wall_s)

    def _est_pos(self) -> np.ndarray:
        return self.est.pos_ned_m[0].copy() if self.est is not None else np.zeros(3)

    def _est_yaw(self) -> float:
        return float(self.est.euler_rad[0, 2]) if self.est is not None else 0.0

    def _hold_here(self) -> None:
        self.navigator.hold_here(self._ctx())

    def _home_ned(self) -> np.ndarray:
        return np.array(self.home.pos_ned_m) if self.home is not None else np.zeros(3)

    def _estimator_ready(self) -> bool:
        return not estimator_refusal(self.est, self.params)

    def _switch(self, mode: FlightMode, announce: bool = True) -> None:
        if mode != self.mode:
            self.navigator.on_mode_change()  # ends an orbit and a landing descent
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
        if self._scripted_goto is not None and not self.armed and self._estimator_ready():
            target, yaw = self._scripted_goto
            self._scripted_goto = None
            if self.arm(True, False).accepted:
                self.say("Scripted goto started")
                self.navigator.set_target(self._ctx(), target, yaw)
        self._update_mode()
        mo = self._manual_step()
        self._failsafe_step()
        # (the helpers below that have this one caller are called only when they have work: their tests are here,
        # not in them, as a Python call costs the most on the caches a 4 ms sleep left cold, README "Performance")
        ld = self.land_detector
        flying = self.armed and self._wants_air()
        if flying and ld.landed:
            ld.took_off()
            self._has_flown = True
        if not ld.landed and self.est is not None:
            self._land_detector()
        if self.armed and ld.landed:
            self._auto_disarm()
        flying = self.armed and not ld.landed
        # a touchdown may be near (asked down, touching, or a thrust flown without an altitude setpoint): decide
        # at every tick, so that the ground contact holds the motor-failure detector from the first tick the
        # ground pushes (autopilot.pipeline, COM_RATE_HZ)
        every_tick = flying and (ld.ground_contact or mo.vel_ned_m_s[2] > 0.0
                                 or self._wants_down(self._direct_thrust() is not None))
        # (views: the manual output's arrays are its own, made this tick, and nothing writes them after)
        sp = Setpoint(mo.pos_ned_m.reshape(1, 3), mo.vel_ned_m_s.reshape(1, 3), np.array([mo.yaw_rad]))
        force = _semi_mask(mo.modes) if _SEMI in mo.modes else None
        if (self.navigator.orbit.circle is not None and self.mode is _AUTO_LOITER) or self.mode is _AUTO_FOLLOW_TARGET:
            # a continuous trajectory whose heading turns with it: every loop stays closed, as for a pilot's
            # semi-automatic axis (the yaw phase would otherwise never settle on a turning heading)
            force = np.ones((1, 4), dtype=bool)
        o = self._ofb_out
        overrides = None
        if o is not None and o.tilt_rad is not None and self.mode is _OFFBOARD:
            overrides = self._offboard_overrides(o)
        elif not (mo.thrust_n is None and mo.tilt_sp_rad == (None, None) and mo.yaw_rate_sp_rad_s is None):
            overrides = self._overrides(mo)
        return TickDecision(sp, _YES if flying else _NO, _YES if self.armed else _NO, overrides, None,
                            force, np.array([True]) if self._blind else None,
                            _YES if ld.ground_contact and flying else None, bool(every_tick))

    def _update_mode(self) -> None:
        """The active mode's setpoint for this tick: offboard's own, or the navigator's."""
        if self.mode is _OFFBOARD:
            if self._offboard_fresh():  # when stale, the offboard failsafe acts (autopilot.failsafe)
                eul = self.est.euler_rad[0] if self.est is not None else np.zeros(3)
                out = self._ofb.step(self._offboard, self._est_pos(), eul, self._dt_s, self.params)
                self.navigator.sp = NavSetpoint(out.pos_ned_m, out.yaw_rad, out.vel_ned_m_s)
                self._ofb_out = out
            return
        self._navigate()

    def _navigate(self) -> None:
        """The navigator's active mode for this tick; switch when it hands over (a take-off done, RTL)."""
        ctx = self._ctx()
        handover = self.navigator.on_active(self.mode, ctx)
        if handover is not None:
            self._switch(handover)

    # --- failsafes (autopilot.failsafe) ----------------------------------------
    def _failsafe_step(self) -> None:
        e = self.est
        north, east, down = e.pos_ned_m[0].tolist() if e is not None else (0.0, 0.0, 0.0)
        home_n, home_e, home_d = self.home.pos_ned_m if self.home is not None else (0.0, 0.0, 0.0)
        x = FailsafeInputs(
            armed=self.armed, flying=not self.land_detector.landed, mode=self.mode, now_wall_s=self.now_wall_s,
            gcs_heartbeat_wall_s=self._gcs_heartbeat_wall_s,
            offboard_setpoint_wall_s=self._offboard.received_wall_s if self._offboard else -math.inf,
            position_ok=bool(e is not None and e.position_ok[0] and e.velocity_ok[0]),
            battery_remaining=self.battery.remaining_pct / 100.0,
            dist_from_home_m=math.hypot(north - home_n, east - home_e), alt_above_home_m=home_d - down,
            fence_breached=bool(self._plans[_FENCE]) and self._fence_breached())
        for trig in self.failsafes.update(x, self.params.table):
            self.say(trig.text, trig.severity)
            self._failsafe_action(trig.action)

    # --- geofence and rally points (autopilot.geofence) -------------------------------
    def _fence_plan(self) -> Geofence | None:
        """The uploaded fence in the local frame (built once the origin is known), None without one."""
        if self._fence is None and self._plans[MissionType.FENCE] and self.origin is not None:
            self._fence = Geofence(self._plans[MissionType.FENCE], self.origin)
        return self._fence

    def _fence_breached(self) -> bool:
        """Outside the uploaded fence (_failsafe_step asks only when there is one)."""
        if self.origin is None or self.est is None:
            return False
        return self._fence_plan().breached(self.est.pos_ned_m[0])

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
            self.navigator.rtl.start()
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
        p = self.params.table  # (C lookups: see ParamRegistry.table)
        self.rc.settle(now, p["RC_SW_DEBOUNCE"])
        # The loss is judged at the previous tick's wall time: every stick message that arrived before it
        # has been read since (the runner polls the links after each tick), so an autopilot that was
        # itself descheduled does not take a queue it has not read yet for a lost pilot.
        polled, self._rc_polled_wall_s = self._rc_polled_wall_s, now
        lost = self.rc.check_loss(polled, p["COM_RC_LOSS_T"], int(p["COM_RC_IN_MODE"]))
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
        if self._thrust_max_version != self.params.version:  # (a parameter changed since: recompute)
            self._thrust_max_version = self.params.version
            self._thrust_max_n = self.params["MDL_K"] * self.params["MDL_OMEGA_MAX"] ** 2 * self.n_rotors
        thrust_max = self._thrust_max_n
        nav = self.nav
        mo = self.manual.step(self.rc, self.mode, self.params, self._est_pos(), self._est_yaw(),
                              nav.pos_ned_m, nav.vel_ned_m_s, nav.yaw_rad, self._dt_s,
                              self._hover_thrust_n, thrust_max)
        if self.mode in self._HOLD_MODES and self.navigator.goal is None:
            for axis, value in mo.hold_updates.items():  # where the pilot left an axis, the hold stays
                if axis == YAW:
                    nav.yaw_rad = float(value)
                else:
                    nav.pos_ned_m[NED_INDEX[axis]] = float(value)
        if mo.modes != before:
            self.say(describe(mo.modes))
        self._manual_out = mo
        return mo

    def _overrides(self, mo: ManualOutput) -> AxisOverrides:
        """The pilot's manual axes of ``mo``, which has one (on_estimate asks)."""
        tilt = [0.0 if a is None else a for a in mo.tilt_sp_rad]
        return AxisOverrides(
            tilt_sp_rad=np.array([tilt]), tilt_on=np.array([[a is not None for a in mo.tilt_sp_rad]]),
            yaw_rate_sp_rad_s=np.array([mo.yaw_rate_sp_rad_s or 0.0]),
            yaw_rate_on=np.array([mo.yaw_rate_sp_rad_s is not None]),
            thrust_n=np.array([mo.thrust_n or 0.0]), thrust_on=np.array([mo.thrust_n is not None]))

    def _offboard_overrides(self, o: OffboardOutput) -> AxisOverrides:
        """The attitude and rate forms of offboard fly the law's inner loop alone (autopilot.offboard): ``o``
        in OFFBOARD with a tilt (on_estimate asks)."""
        return AxisOverrides(
            tilt_sp_rad=np.array([o.tilt_rad]), tilt_on=np.ones((1, 2), dtype=bool),
            yaw_rate_sp_rad_s=np.array([o.yaw_rate_rad_s or 0.0]), yaw_rate_on=np.array([o.yaw_rate_rad_s is not None]),
            thrust_n=np.array([o.thrust_n or 0.0]), thrust_on=np.array([o.thrust_n is not None]))

    def on_output(self, out: CoreOutput) -> None:
        self.last_output = out
        # any rotor failed since the last decision: the detector's latched set changed (a byte compare, ~0.2 µs). The
        # commander decides every few ticks (COM_RATE_HZ), so a rotor declared at a tick between two decisions is
        # in the set, not in that tick's newly_failed; the set empties when the vehicle disarms.
        failed = out.motor_health.failed.tobytes()
        if failed != self._failed_seen:
            seen, self._failed_seen = self._failed_seen, failed
            if any(now and not before for now, before in zip(failed, seen, strict=True)):
                self._motor_failure(out, seen)
        self._thrust_n = float(out.law.thrust_n[0])
        self._watch_wind(bool(out.law.dist_limited[0]))
        phase = int(out.phase[0])
        if phase != self._last_phase:
            # Table I stays visible: every phase that begins is announced, in order, also those
            # that begin and end before the next decision because their axis had already settled
            first = self._last_phase + 1 if phase > self._last_phase else phase
            for p in range(max(first, 1), phase + 1):
                settled = " (already settled)" if p < phase else ""
                self.say(f"Table I phase {p}: {PHASE_NAMES[p - 1]}{settled}")
                self.events.append(PhaseBeganEvent(p))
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

    # --- on the ground or flying (autopilot.land_detector) ---------------------------
    def _direct_thrust(self) -> float | None:
        """The manual or offboard thrust flown instead of an altitude setpoint, None when there is none."""
        o = self._ofb_out
        if self.mode is _OFFBOARD and o is not None and o.thrust_n is not None:
            return o.thrust_n
        mo = self._manual_out
        if mo is not None and mo.thrust_n is not None:
            return mo.thrust_n
        return None

    def _z_sp(self) -> float:
        """The altitude setpoint the law flies (the pilot's, else the navigator's), NED down."""
        mo = self._manual_out
        return mo.pos_ned_m[2] if mo is not None else self.nav.pos_ned_m[2]

    def _wants_air(self) -> bool:
        """Is the target above where the vehicle is, or the manual throttle up (so the law should fly)?"""
        if not self.land_detector.landed:
            return True
        thrust = self._direct_thrust()
        if thrust is not None:
            return thrust > IDLE_THRUST_FRACTION * self._hover_thrust_n
        return bool(self._z_sp() < self._est_pos()[2] - AIR_MARGIN_M)

    def _wants_down(self, direct: bool) -> bool:
        """Does the setpoint ask to go down? A manual or offboard thrust flown (``direct``, the land detector
        then judges the thrust): yes."""
        z_m = float(self.est.pos_ned_m[0, 2]) if self.est is not None else 0.0
        return direct or bool(self._z_sp() > z_m + AIR_MARGIN_M)

    def _descending(self) -> bool:
        """Does the setpoint descend at about the landing speed (a landing, or a descent that the ground stops)?"""
        mo = self._manual_out
        vz = mo.vel_ned_m_s[2] if mo is not None else self.nav.vel_ned_m_s[2]
        return bool(vz >= 0.9 * self.params.table["MPC_LAND_SPEED"])

    def _land_detector(self) -> None:
        """Flying with an estimate (on_estimate asks): is it down?"""
        direct = self._direct_thrust() is not None  # (asked once: wants_down and the detector both need it)
        # (the velocity as Python floats: the same numbers, and the detector's arithmetic on them is a
        # fraction of numpy scalars')
        x = LandDetectorInputs(self.est.vel_ned_m_s[0].tolist(), self._thrust_n, self._hover_thrust_n,
                               self._wants_down(direct), self._blind, direct, self._descending())
        if self.land_detector.update(x, self.time_us, self.params.table):
            self.say("Landing detected")
            if self.mode == FlightMode.AUTO_MISSION:
                self._navigate()  # a LAND item is reached at touchdown: report it in this tick

    def _auto_disarm(self) -> None:
        """Armed on the ground (on_estimate asks): disarm when PX4 would."""
        why = auto_disarm_reason(self.time_us, self.land_detector.landed_since_us, self._armed_since_us,
                                 self._has_flown, not self._has_flown and self._wants_air(), self.params)
        if why is not None:
            self._disarm(why)

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.navigator.landing = False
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
        return imu_report(*self._sensors, self._t0_us)

    # --- VehicleInterface ------------------------------------------------------
    def telemetry(self) -> Telemetry:
        """The vehicle's snapshot for the ground-station links. Built at most once per flight tick: the
        links ask every time they are serviced (each link, several times between two ticks at
        ``--speed max``), and what can change between ticks (a command's mode, arming, home, a
        mission, the sticks, a parameter) is in the key, so it is never stale."""
        mission = self.navigator.mission
        key = (self.time_us, self.armed, self.mode, self.landed, self.navigator.landing, mission.seq,
               mission.finished, len(mission.items), id(self.home), id(self.origin), tuple(self.rc.channels_us),
               self.params.version, self.failsafes.active("geofence"), self.manual.modes)
        if key != self._telemetry_key:
            self._telemetry_key, self._telemetry = key, self._build_telemetry()
        return self._telemetry

    def change_key(self) -> tuple[object, ...]:
        """The link's change key (``VehicleInterface.change_key``): the snapshot's mode, armed, phase,
        axis modes and mission position, read without building the snapshot."""
        out, mission = self.last_output, self.navigator.mission
        return (self.mode, self.armed, int(out.phase[0]) if out is not None else 0, self.manual.modes,
                mission.seq, mission.finished, len(mission.items))

    def _build_telemetry(self) -> Telemetry:
        out = self.last_output
        ok = self._estimator_ready()
        mission = self.navigator.mission
        return build_telemetry(
            time_boot_ms=(self.time_us - (self._t0_us or 0)) // 1000, est=self.est, origin=self.origin,
            home=self.home, armed=self.armed, mode=self.mode, landed=self._landed_state(),
            motor_cmd=out.motor_cmd[0] if out is not None else None, n_rotors=self.n_rotors,
            phase=int(out.phase[0]) if out is not None else 0, params=self.params,
            prearm_ok=ok and not self.armed, gps=self.gps, battery=self.battery,
            fence_ok=not self.failsafes.active("geofence"), axmode=pack_axmode(self.manual.modes),
            mission_seq=mission.seq, mission_finished=mission.finished and bool(mission.items),
            thrust_n=self._thrust_n, rc_channels_us=self.rc.channels_us, setpoint=self._manual_out)

    def _landed_state(self) -> LandedState:
        return landed_state(self.landed, self.navigator.landing, self._est_pos()[2], self.nav.pos_ned_m[2])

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
            why = self._arming_refusal()
            if why:
                return CommandOutcome.denied(f"Arming denied: {why}")
        self.armed = True
        self._armed_since_us = self.time_us
        self._has_flown = False
        self.navigator.landing = False
        if self.origin is not None:  # home is where it armed, as PX4
            p = self._est_pos()
            la, lo, al = ned_to_lla(self.origin, p)
            self.home = HomePosition(float(la), float(lo), float(al), tuple(float(x) for x in p))
        self.say("Armed")
        mission = self.navigator.mission
        if self.mode == FlightMode.AUTO_TAKEOFF:
            self.navigator.takeoff.start(self._ctx())
        elif self.mode == FlightMode.AUTO_LOITER:
            self._hold_here()
        elif self.mode == FlightMode.AUTO_MISSION:
            mission.restart(mission.seq if not mission.finished else 0)
        return CommandOutcome.ok()

    def _arming_refusal(self) -> str:
        """Why the pre-arm checks refuse ("" when they pass)."""
        return prearm_refusal(self.est, self.params, self.mode, self._offboard_fresh(),
                              bool(self.navigator.mission.items), self.battery.remaining_pct)

    def _offboard_fresh(self) -> bool:
        sp = self._offboard
        return sp is not None and self.now_wall_s - sp.received_wall_s <= self.params.table["COM_OF_LOSS_T"]

    def set_mode(self, mode: FlightMode) -> CommandOutcome:
        if mode == self.mode:
            return CommandOutcome.ok()
        if mode == FlightMode.OFFBOARD and not self._offboard_fresh():
            return CommandOutcome.denied("Offboard refused: no setpoint stream")
        if mode in self._PILOT_MODES:
            self._hold_here()
        nav = self.navigator
        if mode == FlightMode.AUTO_LOITER:
            self._hold_here()
        elif mode == FlightMode.AUTO_TAKEOFF:
            nav.takeoff.alt_rel_m = self.params["MIS_TAKEOFF_ALT"]
            if self.armed:
                nav.takeoff.start(self._ctx())
        elif mode == FlightMode.AUTO_LAND:
            self._hold_here()
        elif mode == FlightMode.AUTO_RTL:
            if self.home is None:
                return CommandOutcome.denied("RTL refused: no home position")
            nav.rtl.start()
            self._hold_here()
        elif mode == FlightMode.AUTO_MISSION:
            if not nav.mission.items:
                return CommandOutcome.denied("Mission refused: no mission uploaded")
            nav.mission.restart(0 if nav.mission.finished else nav.mission.seq)
            self._hold_here()
        elif mode == FlightMode.AUTO_FOLLOW_TARGET:
            if self.origin is None or not self.armed or self.landed:
                return CommandOutcome.denied("Follow me refused: not flying")
            self._hold_here()  # until the first fix, as PX4
            nav.follow.target.reset()
            self._switch(mode)
            nav.follow.announce()
            return CommandOutcome.ok()
        self._switch(mode)
        return CommandOutcome.ok()

    def follow_target(self, fix: FollowTargetFix) -> CommandOutcome:
        why = self.navigator.follow.add_fix(self._ctx(), fix)
        return CommandOutcome.denied(why) if why else CommandOutcome.ok()

    def takeoff(self, alt_rel_m: float | None, lat_deg: float | None = None, lon_deg: float | None = None,
                yaw_rad: float | None = None) -> CommandOutcome:
        if not self.landed:
            return CommandOutcome.denied("Takeoff refused: already flying")
        alt = self.params["MIS_TAKEOFF_ALT"] if alt_rel_m is None or not math.isfinite(alt_rel_m) else alt_rel_m
        if not 0.5 <= alt <= 500.0:
            return CommandOutcome(MavResult.DENIED, f"Takeoff refused: altitude {alt:g} m out of range")
        self.navigator.takeoff.alt_rel_m = alt
        self._switch(FlightMode.AUTO_TAKEOFF)
        if self.armed:
            self.navigator.takeoff.start(self._ctx())
        return CommandOutcome.ok()

    def land(self) -> CommandOutcome:
        if not self.armed or self.landed:
            return CommandOutcome.denied("Land refused: not flying")
        self._hold_here()
        self._switch(FlightMode.AUTO_LAND)
        return CommandOutcome.ok()

    def return_to_launch(self) -> CommandOutcome:
        return self.set_mode(FlightMode.AUTO_RTL)

    def _lla_or_here(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        """A point in the local frame; a NaN coordinate is the vehicle's own."""
        la, lo, al = (float(x) for x in ned_to_lla(self.origin, self._est_pos()))
        return lla_to_ned(self.origin, lat_deg if math.isfinite(lat_deg) else la,
                          lon_deg if math.isfinite(lon_deg) else lo, alt_amsl_m if math.isfinite(alt_amsl_m) else al)

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float,
                   speed_m_s: float) -> CommandOutcome:
        if self.origin is None:
            return CommandOutcome.denied("Reposition refused: no position estimate")
        if not self.armed or self.landed:
            return CommandOutcome.denied("Reposition refused: not flying")
        here = self._est_pos()
        target = self._lla_or_here(lat_deg, lon_deg, alt_amsl_m)
        if np.hypot(*(target[:2] - here[:2])) > REPOSITION_MAX_M:
            return CommandOutcome.denied("Reposition refused: target over 10 km away")
        self.navigator.loiter.set_goal(target, yaw_rad, speed_m_s)
        self._switch(FlightMode.AUTO_LOITER)
        self.navigator.approach_step(self._ctx())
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
        if yaw_behaviour not in YAW_BEHAVIOURS:
            return CommandOutcome.denied(f"Orbit refused: yaw behaviour {yaw_behaviour} unknown")
        centre = self._lla_or_here(lat_deg, lon_deg, alt_amsl_m)
        if self._circle_leaves_fence(centre, r):
            return CommandOutcome.denied("Orbit refused: the circle leaves the geofence")
        v = orbit_speed(speed_m_s, r, self.params["MPC_XY_VEL_MAX"])
        self.navigator.goal = None
        self._switch(FlightMode.AUTO_LOITER)
        ctx = self._ctx()
        self.navigator.orbit.start(ctx, centre, radius_m, v, yaw_behaviour)
        self.say(f"Orbit: radius {r:g} m at {v:.1f} m/s")
        self.navigator.orbit.on_active(ctx)
        return CommandOutcome.ok()

    def _circle_leaves_fence(self, centre: np.ndarray, r: float) -> bool:
        """Does any of 72 points of the circle lie outside the fence plan or GF_MAX_HOR_DIST from home?"""
        h_max = self.params["GF_MAX_HOR_DIST"]
        if not (self._plans[MissionType.FENCE] or h_max > 0):
            return False
        home = self._home_ned()
        fence = self._fence_plan()
        for a in np.linspace(0.0, 2.0 * math.pi, 72, endpoint=False):
            p = centre + np.array([r * math.cos(a), r * math.sin(a), 0.0])
            if (fence is not None and fence.breached(p)) or (h_max > 0 and np.hypot(*(p[:2] - home[:2])) > h_max):
                return True
        return False

    def change_speed(self, speed_m_s: float) -> CommandOutcome:
        if not (math.isfinite(speed_m_s) and 0 < speed_m_s <= self.params["MPC_XY_VEL_MAX"]):
            return CommandOutcome.denied(f"Speed {speed_m_s:g} m/s out of range")
        self.navigator.cruise_speed_m_s = speed_m_s
        return CommandOutcome.ok()

    def start_mission(self, first_seq: int, last_seq: int) -> CommandOutcome:
        if not self.navigator.mission.items:
            return CommandOutcome.denied("Mission refused: no mission uploaded")
        if first_seq:
            r = self.set_mission_current(first_seq)
            if not r.accepted:
                return r
        return self.set_mode(FlightMode.AUTO_MISSION)

    def set_mission_current(self, seq: int) -> CommandOutcome:
        if not 0 <= seq < max(len(self.navigator.mission.items), 1):
            return CommandOutcome.denied(f"Mission item {seq} does not exist")
        self.navigator.mission.restart(seq)
        return CommandOutcome.ok()

    def inject_failure(self, unit: int, failure_type: int, instance: int) -> CommandOutcome:
        """Forward to the SITL with the next actuator answer (the link checked SYS_FAILURE_EN)."""
        fault = map_inject_failure(unit, failure_type, instance, self.n_rotors)
        if not isinstance(fault, InjectedFault):
            return CommandOutcome.unsupported(f"Failure injection: {fault}")
        self.sim_injections.append((unit, failure_type, instance))
        self.say(f"Failure injected: {fault.text}", Severity.WARNING)
        return CommandOutcome.ok()

    def take_sim_injections(self) -> list[tuple[int, int, int]]:
        """The INJECT_FAILURE (unit, type, instance) to send to the SITL now (the runner's)."""
        out, self.sim_injections = self.sim_injections, []
        return out

    def _motor_failure(self, out: CoreOutput, seen: bytes) -> None:
        """A motor failure was detected since the last decision (autopilot.fault_detection; ``seen``: the
        latched set the last decision knew, one byte a rotor): tell, then COM_ACT_FAIL_ACT."""
        health = out.motor_health
        for i in np.flatnonzero(health.failed[0] & ~np.frombuffer(seen, dtype=bool)):
            left = 100.0 * float(health.effectiveness[0, i])
            self.say(f"Motor {i + 1} failure detected: {left:.0f}% thrust left", Severity.CRITICAL)
        action = _MOTOR_FAIL_ACTIONS.get(int(self.params["COM_ACT_FAIL_ACT"]), Action.LAND)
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
        return list(self.navigator.mission.items)

    def replace_mission(self, items: Sequence[MissionItem]) -> CommandOutcome:
        # PX4 accepts a new mission in flight too; it then starts from item 0.
        self.navigator.mission.replace(items)
        if self.mode == FlightMode.AUTO_MISSION:
            self._hold_here()
        return CommandOutcome.ok()

    def mission_current(self) -> int:
        return self.navigator.mission.seq

    def drain_events(self) -> list[VehicleEvent]:
        ev, self.events = self.events, []
        return ev

    def gcs_heartbeat(self, received_wall_s: float) -> None:
        self._gcs_heartbeat_wall_s = received_wall_s

    def on_param_changed(self, name: str) -> None:
        if name == "MDL_MASS":
            self._hover_thrust_n = self.params["MDL_MASS"] * GRAVITY_M_S2


__all__ = ["COMMANDER_PARAMS", "Commander", "TickDecision"]
