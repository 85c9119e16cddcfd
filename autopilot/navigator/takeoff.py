"""AUTO_TAKEOFF: climb over where the vehicle is to MIS_TAKEOFF_ALT (or the NAV_TAKEOFF altitude) above home."""

from __future__ import annotations

import math

from autopilot.navigator.base import NavContext, NavigatorMode
from autopilot.params import ParamDef
from autopilot.vehicle_status import FlightMode

MIS_TAKEOFF_ALT = ParamDef("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0, "m",
                           "Take-off altitude above home (NAV_TAKEOFF without altitude)",
                           honoured=(0.5, 500.0), why="a take-off climbs 0.5 to 500 m")

TAKEOFF_XY_TOL_M = 1e9  # a take-off is complete at its altitude, wherever the vehicle drifted to


class Takeoff(NavigatorMode):
    """PX4: NAV_TAKEOFF while disarmed selects the mode and waits; arming climbs; at the altitude the
    mode hands over to Hold (AUTO_LOITER)."""

    mode = FlightMode.AUTO_TAKEOFF

    def __init__(self, nav) -> None:
        super().__init__(nav)
        self.alt_rel_m = math.nan  # the asked altitude above home; NaN: MIS_TAKEOFF_ALT

    def start(self, ctx: NavContext) -> None:
        """Aim straight up over here (called when armed in this mode)."""
        alt = self.alt_rel_m if math.isfinite(self.alt_rel_m) else ctx.params["MIS_TAKEOFF_ALT"]
        p = ctx.pos()
        self.nav.set_target(ctx, [p[0], p[1], ctx.home_ned()[2] - alt], ctx.yaw())

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        if ctx.armed and ctx.reached(self.nav.sp.pos_ned_m, xy_tol=TAKEOFF_XY_TOL_M):
            self.nav.say("Takeoff complete")
            return FlightMode.AUTO_LOITER
        return None
