"""The navigator: the setpoint that the automatic modes share, and one object per mode.

As PX4's navigator module: the commander decides *which* mode flies (arming,
mode changes, failsafes); the navigator's active mode decides *where to*.
The state that outlives a mode sits here: the setpoint (``sp``), the goal a
mission item or a reposition approaches, the cruise speed, whether a
landing descent is under way. A new mode is one more :class:`NavigatorMode`
in :attr:`Navigator.modes`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from autopilot.navigator.base import NavContext, NavigatorMode, NavSetpoint
from autopilot.navigator.follow import FollowMe
from autopilot.navigator.land import Land
from autopilot.navigator.loiter import Loiter
from autopilot.navigator.mission import MissionExecutor
from autopilot.navigator.orbit import Orbit
from autopilot.navigator.rtl import Rtl
from autopilot.navigator.takeoff import Takeoff
from autopilot.vehicle_status import FlightMode, Severity, StatusTextEvent, VehicleEvent
from mav6.atmosphere import GRAVITY_M_S2


class Navigator:
    """The automatic modes' shared setpoint and the mode objects. ``emit`` receives the events the
    modes raise (STATUSTEXT, MISSION_ITEM_REACHED, MISSION_CURRENT), in order."""

    def __init__(self, emit: Callable[[VehicleEvent], None]) -> None:
        self.emit = emit
        self.sp = NavSetpoint(np.zeros(3), 0.0, np.zeros(3))
        self.goal: tuple[np.ndarray, float] | None = None  # a mission item's or reposition's target, heading
        self.cruise_speed_m_s = math.nan  # DO_CHANGE_SPEED / DO_REPOSITION speed; NaN: MPC_XY_CRUISE
        self.landing = False  # a landing descent is under way (LandedState.LANDING)
        self.takeoff = Takeoff(self)
        self.orbit = Orbit(self)
        self.loiter = Loiter(self)
        self.land = Land(self)
        self.rtl = Rtl(self)
        self.mission = MissionExecutor(self)
        self.follow = FollowMe(self)
        self.modes: dict[FlightMode, NavigatorMode] = {
            m.mode: m for m in (self.takeoff, self.loiter, self.land, self.rtl, self.mission, self.follow)}

    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.emit(StatusTextEvent(severity, text))

    def on_active(self, mode: FlightMode, ctx: NavContext) -> FlightMode | None:
        """Run the active mode's navigation for this tick; the mode it asks for next, if any."""
        m = self.modes.get(mode)
        if m is None:
            return None
        handover = m.on_active(ctx)
        if handover is not None and handover in self.modes:
            self.modes[handover].on_handover(ctx)
        return handover

    def on_mode_change(self) -> None:
        """Any mode change ends an orbit and a landing descent (Hold in the air is IN_AIR)."""
        self.orbit.on_inactive()
        self.landing = False

    # --- the setpoint, for every mode ------------------------------------------------
    def hold_here(self, ctx: NavContext) -> None:
        """Forget any goal and orbit; hold where the estimate is, at its heading."""
        self.goal = None
        self.orbit.on_inactive()
        self.sp = NavSetpoint(ctx.pos(), ctx.yaw(), np.zeros(3))
        if ctx.landed:
            self.sp.pos_ned_m[2] = ctx.pos()[2]

    def set_target(self, ctx: NavContext, pos_ned_m, yaw_rad: float | None = None) -> None:
        """Jump the setpoint to ``pos_ned_m`` (yaw None or NaN: the estimated heading), no feed-forward."""
        yaw = ctx.yaw() if yaw_rad is None or not math.isfinite(yaw_rad) else float(yaw_rad)
        self.sp = NavSetpoint(np.asarray(pos_ned_m, dtype=float).copy(), yaw, np.zeros(3))

    def approach_step(self, ctx: NavContext) -> None:
        """Move the setpoint toward the goal: at once (the law's own speed limit)
        or, when a lower cruise speed is asked, at that speed with feed-forward."""
        if self.goal is None:
            return
        p = ctx.params
        target, yaw = self.goal
        speed = self.cruise_speed_m_s if math.isfinite(self.cruise_speed_m_s) else p["MPC_XY_CRUISE"]
        natural = GRAVITY_M_S2 * p["CTL_ROLL_SAT4"] * p["CTL_TSCALE"]  # the law's own top speed
        dt_s = ctx.dt_s
        if speed >= natural or dt_s <= 0:
            # (the same test as np.array_equal, which costs ~2.5 µs a tick here: floats compared one by one)
            if np.asarray(self.sp.pos_ned_m).tolist() != np.asarray(target).tolist() or self.sp.yaw_rad != yaw:
                self.set_target(ctx, target, yaw)
            return
        d = target[:2] - self.sp.pos_ned_m[:2]
        dist = float(np.hypot(*d))
        # a trapezoid: speed up from the setpoint's own speed, slow down to stop at the target
        acc = p["NAV_SP_ACC"]
        v_now = min(speed, float(np.hypot(*self.sp.vel_ned_m_s[:2])) + acc * dt_s,
                    math.sqrt(2.0 * acc * dist))
        # and never run more than a metre ahead of the vehicle: the law then flies the asked
        # speed by its feed-forward instead of catching up a growing error at its own top speed
        lead = float(np.dot(self.sp.pos_ned_m[:2] - ctx.pos()[:2], d)) / dist if dist > 0 else 0.0
        if lead > 1.0:
            v_now = 0.0
        step = v_now * dt_s
        pos = self.sp.pos_ned_m.copy()
        pos[2] = target[2]
        if dist <= max(step, 1e-3):
            pos[:2] = target[:2]
            vel = np.zeros(3)
        else:
            pos[:2] += d / dist * step
            vel = np.array([d[0] / dist * v_now, d[1] / dist * v_now, 0.0])
        self.sp = NavSetpoint(pos, yaw, vel)

    def descend(self, ctx: NavContext) -> None:
        """Move the altitude setpoint down at MPC_LAND_SPEED, never more than 1 m below the vehicle."""
        if not ctx.armed or ctx.landed:
            return
        self.landing = True
        v = ctx.params["MPC_LAND_SPEED"]
        z_sp = self.sp.pos_ned_m[2] + v * ctx.dt_s
        self.sp.pos_ned_m[2] = min(z_sp, ctx.pos()[2] + 1.0)
        self.sp.vel_ned_m_s = np.array([0.0, 0.0, v])


__all__ = ["Navigator"]
