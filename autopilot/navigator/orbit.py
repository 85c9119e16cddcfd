"""MAV_CMD_DO_ORBIT: a circle about a centre, flown in Hold (AUTO_LOITER, as PX4 reports it here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.navigator.base import NavContext, NavigatorMode, NavSetpoint
from autopilot.vehicle_status import FlightMode

ORBIT_RADIUS_MAX_M = 1000.0  # PX4's MC_ORBIT_RAD_MAX default
ORBIT_SPEED_DEFAULT_M_S = 1.0  # PX4's orbit default tangential speed
ORBIT_ACCEL_MAX_M_S2 = 2.0  # centripetal limit: the speed is lowered to sqrt(a·r), as PX4 limits it

# ORBIT_YAW_BEHAVIOUR (common.xml)
YAW_FACE_CENTRE, YAW_INITIAL_HEADING, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC = 0, 1, 2, 3, 4
YAW_BEHAVIOURS = (YAW_FACE_CENTRE, YAW_INITIAL_HEADING, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC)


@dataclass
class Circle:
    """The orbit in progress: about ``centre_ned_m`` (its z is the height), direction sign(radius)."""

    centre_ned_m: np.ndarray
    radius_m: float  # > 0 clockwise seen from above, < 0 counter-clockwise (MAVLink)
    speed_m_s: float
    yaw_behaviour: int  # ORBIT_YAW_BEHAVIOUR
    angle_rad: float  # where on the circle the setpoint is, from north toward east
    initial_yaw_rad: float


def orbit_speed(asked_m_s: float, radius_m: float, speed_max_m_s: float) -> float:
    """The tangential speed flown: asked (NaN or ≤ 0: the default), at most sqrt(a·r) and the speed limit."""
    v = asked_m_s if math.isfinite(asked_m_s) and asked_m_s > 0 else ORBIT_SPEED_DEFAULT_M_S
    return min(v, math.sqrt(ORBIT_ACCEL_MAX_M_S2 * abs(radius_m)), speed_max_m_s)


class Orbit(NavigatorMode):
    """Not a mode of its own: Hold flies it while :attr:`active` (any mode change ends it)."""

    mode = FlightMode.AUTO_LOITER

    def __init__(self, nav) -> None:
        super().__init__(nav)
        self.circle: Circle | None = None

    @property
    def active(self) -> bool:
        return self.circle is not None

    def start(self, ctx: NavContext, centre_ned_m: np.ndarray, radius_m: float, speed_m_s: float,
              yaw_behaviour: int) -> None:
        """Begin on the circle at the angle of the vehicle seen from the centre."""
        here = ctx.pos()
        d = here[:2] - centre_ned_m[:2]
        angle = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-3 else 0.0
        self.circle = Circle(centre_ned_m, float(radius_m), speed_m_s, int(yaw_behaviour), angle, ctx.yaw())

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        o = self.circle
        r = abs(o.radius_m)
        sign = 1.0 if o.radius_m > 0 else -1.0  # clockwise seen from above: north → east
        o.angle_rad = (o.angle_rad + sign * o.speed_m_s / r * ctx.dt_s) % (2.0 * math.pi)
        c, s_ = math.cos(o.angle_rad), math.sin(o.angle_rad)
        pos = o.centre_ned_m + np.array([r * c, r * s_, 0.0])
        vel = sign * o.speed_m_s * np.array([-s_, c, 0.0])
        if o.yaw_behaviour == YAW_FACE_CENTRE:
            yaw = math.atan2(-s_, -c)
        elif o.yaw_behaviour == YAW_INITIAL_HEADING:
            yaw = o.initial_yaw_rad
        elif o.yaw_behaviour == YAW_TANGENT:
            yaw = math.atan2(vel[1], vel[0])
        else:  # uncontrolled, RC: keep the heading
            yaw = self.nav.sp.yaw_rad
        self.nav.sp = NavSetpoint(pos, yaw, vel)
        return None

    def on_inactive(self) -> None:
        self.circle = None
