"""AUTO_RTL: climb to RTL_RETURN_ALT, fly home (or to the closest rally point), descend to
RTL_DESCEND_ALT, wait RTL_LAND_DELAY, land."""

from __future__ import annotations

import enum

import numpy as np

from autopilot.navigator.base import NavContext, NavigatorMode
from autopilot.params import ParamDef
from autopilot.vehicle_status import FlightMode
from mav6.geo import lla_to_ned

RTL_PARAMS: tuple[ParamDef, ...] = (  # PX4's; ground stations read them (autopilot.gcs.px4_params lists them)
    ParamDef("RTL_RETURN_ALT", 30.0, 0.0, 1000.0, "m",
             "RTL: climb to at least this altitude above home before returning"),
    ParamDef("RTL_DESCEND_ALT", 10.0, 0.0, 500.0, "m", "RTL: descend to this altitude above home before landing"),
    ParamDef("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "RTL: hover time before landing; -1 = hover, do not land"),
)


class RtlStage(enum.Enum):
    CLIMB = 1
    RETURN = 2
    DESCEND = 3
    WAIT = 4
    LAND = 5


def rtl_destination(ctx: NavContext) -> np.ndarray:
    """PX4's RTL_TYPE 0: the closest (horizontally) of home and the rally points, in the local frame,
    at home's height."""
    home = ctx.home_ned()
    best, here = home, ctx.pos()
    if ctx.origin is not None:
        for it in ctx.rally:
            p = lla_to_ned(ctx.origin, it.lat_deg, it.lon_deg, ctx.origin.alt_m)
            p[2] = home[2]
            if np.hypot(*(p[:2] - here[:2])) < np.hypot(*(best[:2] - here[:2])):
                best = p
    return np.array(best, dtype=float)


class Rtl(NavigatorMode):
    mode = FlightMode.AUTO_RTL

    def __init__(self, nav) -> None:
        super().__init__(nav)
        self.stage = RtlStage.CLIMB
        self.stage_since_us = 0

    def start(self) -> None:
        """Begin with the climb (the setpoint stays where it is)."""
        self.stage = RtlStage.CLIMB

    def on_handover(self, ctx: NavContext) -> None:
        self.start()

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        if not ctx.armed or ctx.landed:
            return None
        nav, sp, params = self.nav, self.nav.sp, ctx.params
        home = ctx.home_ned()
        p = ctx.pos()
        s = self.stage
        if s == RtlStage.CLIMB:
            target = np.array([sp.pos_ned_m[0], sp.pos_ned_m[1], min(p[2], home[2] - params["RTL_RETURN_ALT"])])
            sp.pos_ned_m = target
            if ctx.reached(target):
                self.stage = RtlStage.RETURN
                dest = rtl_destination(ctx)  # home or the closest rally point
                nav.set_target(ctx, [dest[0], dest[1], target[2]], sp.yaw_rad)
        elif s == RtlStage.RETURN:
            if ctx.reached(sp.pos_ned_m):
                self.stage = RtlStage.DESCEND
        elif s == RtlStage.DESCEND:
            # A ramp at MPC_Z_VEL_MAX_DN, not a jump: a jump would restart Table I and open the
            # x/y loops (phase 1 first) for the whole descent, and the vehicle would drift off home.
            z_goal = max(sp.pos_ned_m[2], home[2] - params["RTL_DESCEND_ALT"])
            v = params["MPC_Z_VEL_MAX_DN"]
            sp.pos_ned_m[2] = min(sp.pos_ned_m[2] + v * ctx.dt_s, z_goal)
            sp.vel_ned_m_s = np.array([0.0, 0.0, v if sp.pos_ned_m[2] < z_goal else 0.0])
            if sp.pos_ned_m[2] >= z_goal and ctx.reached(sp.pos_ned_m):
                self.stage = RtlStage.WAIT
                self.stage_since_us = ctx.time_us
        elif s == RtlStage.WAIT:
            delay = params["RTL_LAND_DELAY"]
            if delay >= 0 and ctx.time_us - self.stage_since_us >= delay * 1e6:
                self.stage = RtlStage.LAND
        elif s == RtlStage.LAND:
            nav.descend(ctx)
        return None
