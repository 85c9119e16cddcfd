"""AUTO_FOLLOW_TARGET (follow-me): fly the setpoint of :class:`autopilot.follow_target.FollowTarget`.

The law of following (target estimate, where to be, height) is
``autopilot.follow_target``; this mode feeds it the FOLLOW_TARGET fixes in the
local frame, asks it for a setpoint every tick, holds where the vehicle is
without a fresh fix (as PX4), and says when it starts and stops following.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.follow_target import TARGET_MAX_DIST_M, FollowState, FollowTarget, TargetFix
from autopilot.navigator.base import NavContext, NavigatorMode, NavSetpoint
from autopilot.vehicle_status import FlightMode, FollowTargetFix, Severity
from mav6.geo import lla_to_ned


class FollowMe(NavigatorMode):
    mode = FlightMode.AUTO_FOLLOW_TARGET

    def __init__(self, nav) -> None:
        super().__init__(nav)
        self.target = FollowTarget()

    def announce(self) -> None:
        """Entered: say what it does until the first fix."""
        self.nav.say(f"Follow me: {self.target.state.value}, holding")

    def add_fix(self, ctx: NavContext, fix: FollowTargetFix) -> str:
        """Take a target fix; why it is refused ("" when taken)."""
        if ctx.origin is None:
            return "Follow target ignored: no position estimate yet"
        has_alt = math.isfinite(fix.alt_amsl_m)
        if not has_alt and int(ctx.params["FLW_TGT_ALT_M"]) == 2:
            return "Follow target: no altitude for FLW_TGT_ALT_M 2"
        pos = lla_to_ned(ctx.origin, fix.lat_deg, fix.lon_deg, fix.alt_amsl_m if has_alt else ctx.origin.alt_m)
        away = float(np.hypot(*(pos[:2] - ctx.home_ned()[:2])))
        if away > TARGET_MAX_DIST_M:
            return f"Follow target: {away / 1000:.0f} km from home, over {TARGET_MAX_DIST_M / 1000:.0f} km"
        self.target.add_fix(TargetFix((float(pos[0]), float(pos[1]), float(pos[2]) if has_alt else math.nan),
                                      fix.vel_ned_m_s, ctx.time_us * 1e-6, fix.received_wall_s), ctx.params)
        return ""

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        if not ctx.armed or ctx.landed:
            return None
        nav, t = self.nav, self.target
        before = t.state
        sp = t.step(ctx.time_us * 1e-6, ctx.now_wall_s, ctx.dt_s, ctx.pos(), ctx.home_ned(), ctx.params)
        if sp is not None:
            nav.sp = NavSetpoint(sp.pos_ned_m, sp.yaw_rad, sp.vel_ned_m_s)
        elif before == FollowState.FOLLOWING:
            nav.hold_here(ctx)  # no fresh fix: hold where it is, as PX4
        if t.state != before:
            lost = t.state == FollowState.LOST
            nav.say("Follow me: target lost, holding" if lost else "Follow me: following the target",
                    Severity.WARNING if lost else Severity.INFO)
        return None
