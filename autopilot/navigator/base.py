"""What every navigator mode shares: the setpoint, the context of one instant, the mode base class.

Pure: no sockets, no clocks. The commander builds a :class:`NavContext` (the
estimate, the time, armed/landed, home) whenever it asks the navigator
something, so every mode runs in a unit test with an invented context.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.messages import EstimatedState
from autopilot.mission import MissionItem
from autopilot.params import ParamDef
from autopilot.vehicle_status import FlightMode, HomePosition
from mav6.geo import GeoOrigin
from mav6.records import record

NAVIGATOR_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("NAV_ALT_TOL", 0.5, 0.05, 10.0, "m", "Altitude error at which a climb or descent target is reached"),
    ParamDef("NAV_SP_ACC", 0.5, 0.05, 5.0, "m/s²",
             "Acceleration of the setpoint on a leg flown below the law's own speed: it starts and stops on "
             "ramps, so the vehicle does not lag and then catch up faster than asked"),
)

# PX4's speed limits and acceptance radius, read here (the approach, the landing descent, RTL) and by
# the offboard forms and the orbit; ground stations read them too (autopilot.gcs.px4_params lists them).
SPEED_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MPC_XY_CRUISE", 5.0, 0.5, 20.0, "m/s", "Default horizontal speed in missions, RTL and repositions"),
    ParamDef("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "Maximum horizontal speed",
             honoured=(0.5, 20.0), why="below 0.5 m/s the vehicle could not move"),
    ParamDef("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Maximum climb rate"),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Maximum descent rate"),
    ParamDef("MPC_LAND_SPEED", 0.7, 0.2, 4.0, "m/s", "Descent rate of the last metres of a landing"),
)
NAV_ACC_RAD = ParamDef("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", "Default acceptance radius of a mission waypoint")

REACHED_SPEED_M_S = 0.5  # a target is reached only when the vehicle has (almost) stopped there


@dataclass
class NavSetpoint:
    """Where the navigator wants the vehicle: NED position, heading, feed-forward velocity."""

    pos_ned_m: np.ndarray  # (3,)
    yaw_rad: float
    vel_ned_m_s: np.ndarray  # (3,)


@record
class NavContext:
    """The vehicle as the navigator sees it at one instant (built by the commander).

    ``time_us`` is simulated time; ``dt_s`` the step since the previous tick
    (0 on the first). ``rally`` are the rally points (MISSION_TYPE_RALLY);
    ``now_wall_s`` the wall clock (follow-me's target timeout)."""

    time_us: int
    dt_s: float
    est: EstimatedState | None
    params: object  # the ParamRegistry (anything with ``[name]``)
    armed: bool
    landed: bool
    origin: GeoOrigin | None
    home: HomePosition | None
    rally: Sequence[MissionItem] = ()
    now_wall_s: float = 0.0  # wall-clock time, for timeouts of things that arrive on the wall clock

    def pos(self) -> np.ndarray:
        """The estimated NED position (a copy; zeros before the first estimate)."""
        return self.est.pos_ned_m[0].copy() if self.est is not None else np.zeros(3)

    def yaw(self) -> float:
        return float(self.est.euler_rad[0, 2]) if self.est is not None else 0.0

    def home_ned(self) -> np.ndarray:
        return np.array(self.home.pos_ned_m) if self.home is not None else np.zeros(3)

    def reached(self, target: np.ndarray, xy_tol: float | None = None) -> bool:
        """Within NAV_ACC_RAD (or ``xy_tol``) horizontally, NAV_ALT_TOL vertically, and nearly stopped."""
        p = self.pos()
        v = self.est.vel_ned_m_s[0] if self.est is not None else np.zeros(3)
        xy = self.params["NAV_ACC_RAD"] if xy_tol is None else xy_tol
        return bool(np.hypot(*(p[:2] - target[:2])) < xy and abs(p[2] - target[2]) < self.params["NAV_ALT_TOL"]
                    and np.linalg.norm(v) < REACHED_SPEED_M_S)


class NavigatorMode:
    """One flight mode's navigation, as PX4's NavigatorMode: ``on_active`` runs every tick the mode is
    active and may hand over to another mode (its return value, which the commander switches to, after
    that mode's ``on_handover``); ``on_inactive`` when it ends.

    A mode writes the shared setpoint of its :class:`~autopilot.navigator.Navigator` (``self.nav``)."""

    mode: FlightMode

    def __init__(self, nav) -> None:
        self.nav = nav

    def on_active(self, ctx: NavContext) -> FlightMode | None:
        return None

    def on_handover(self, ctx: NavContext) -> None:
        """Another mode handed over to this one (a mission's RTL item, a finished take-off)."""

    def on_inactive(self) -> None:
        """The mode ended."""


__all__ = ["NAVIGATOR_PARAMS", "NAV_ACC_RAD", "SPEED_PARAMS", "NavContext", "NavSetpoint", "NavigatorMode"]
