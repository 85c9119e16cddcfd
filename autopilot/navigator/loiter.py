"""AUTO_LOITER (Hold): hold the setpoint, fly to a DO_REPOSITION goal and hold there, or fly an orbit."""

from __future__ import annotations

import math

import numpy as np

from autopilot.navigator.base import NavContext, NavigatorMode
from autopilot.vehicle_status import FlightMode


class Loiter(NavigatorMode):
    mode = FlightMode.AUTO_LOITER

    def set_goal(self, target_ned_m: np.ndarray, yaw_rad: float, speed_m_s: float) -> None:
        """DO_REPOSITION: approach ``target_ned_m`` (yaw NaN: keep the heading; speed NaN or ≤ 0: keep)."""
        nav = self.nav
        if math.isfinite(speed_m_s) and speed_m_s > 0:
            nav.cruise_speed_m_s = speed_m_s
        nav.goal = (target_ned_m, yaw_rad if math.isfinite(yaw_rad) else nav.sp.yaw_rad)

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        if self.nav.orbit.circle is not None:  # (orbit.active without its property call, per tick)
            self.nav.orbit.on_active(ctx)
        else:
            self.nav.approach_step(ctx)
        return None
