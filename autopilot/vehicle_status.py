"""The vehicle's own status types: flight mode, landed state, severity, stick source, home, GPS
and battery, the offboard setpoint, and the events the vehicle raises.

They belong to the autopilot, not to its ground-station link: the commander,
the navigator, the failsafes and the RC input use them, and
``autopilot.gcs.interface`` (the seam the link speaks through) re-exports them
under the same names, so the imports point downhill: ``gcs`` → here, never the
other way. The integers MAVLink defines (MAV_LANDED_STATE, MAV_SEVERITY) are
mirrored by small ``IntEnum``s so nothing here imports pymavlink (STYLE.md §7).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from mav6.records import record


class StickSource(enum.IntEnum):
    """Where pilot input comes from (PX4's manual_control_input data_source, for COM_RC_IN_MODE).

    PX4 counts RC_CHANNELS_OVERRIDE as the RC input and MANUAL_CONTROL as the
    MAVLink input of the link it arrived on (SOURCE_MAVLINK_0 + link instance)."""

    RC = 0  # RC_CHANNELS_OVERRIDE, on any link
    MAVLINK_0 = 1  # MANUAL_CONTROL on the ground-station link (QGroundControl's joystick)
    MAVLINK_1 = 2  # MANUAL_CONTROL on the API link (MAVSDK's manual_control)

    @property
    def is_mavlink(self) -> bool:
        return self != StickSource.RC

    @property
    def label(self) -> str:
        return "RC" if self == StickSource.RC else "Manual control"

    @property
    def where(self) -> str:
        """The label with the link, where there are two ('Manual control (API link)')."""
        return {StickSource.RC: "RC", StickSource.MAVLINK_0: "Manual control (GCS link)",
                StickSource.MAVLINK_1: "Manual control (API link)"}[self]


class FlightMode(enum.Enum):
    """The flight modes, named after PX4's (``px4_modes`` maps them to the wire)."""

    MANUAL = "MANUAL"
    STABILIZED = "STABILIZED"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    AUTO_TAKEOFF = "AUTO_TAKEOFF"
    AUTO_LOITER = "AUTO_LOITER"
    AUTO_MISSION = "AUTO_MISSION"
    AUTO_RTL = "AUTO_RTL"
    AUTO_LAND = "AUTO_LAND"
    OFFBOARD = "OFFBOARD"
    AUTO_FOLLOW_TARGET = "AUTO_FOLLOW_TARGET"

    # Members are singletons, so a hash by identity is a true one, and it is C (Enum's own, of the name, is a
    # Python call, ~0.25 µs: the commander looks modes up in dicts and sets several times a tick)
    __hash__ = object.__hash__


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(enum.IntEnum):
    """MAV_SEVERITY (RFC-5424) of a STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class HomePosition:
    """Home: the NED origin the vehicle returns to. ``pos_ned_m`` is home in the
    local frame (normally (0, 0, 0), since NED is centred on home)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@record
class GpsRaw:
    """The last raw GPS fix, as the receiver gave it (not the estimate)."""

    fix_type: int = 0  # GPS_FIX_TYPE: 0 no GPS, 1 no fix, 2 2D, 3 3D
    satellites: int = 0
    eph_m: float = math.nan  # horizontal accuracy
    epv_m: float = math.nan  # vertical accuracy
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_amsl_m: float = 0.0
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


@record
class BatteryState:
    """Battery as measured / estimated. NaN means unknown."""

    voltage_v: float = math.nan
    current_a: float = math.nan  # positive when discharging
    remaining_pct: float = math.nan  # 0..100
    consumed_mah: float = math.nan
    cells: int = 0  # number of cells in series (0 = unknown)


@dataclass(frozen=True)
class OffboardSetpoint:
    """An offboard setpoint in any PX4 form (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT,
    SET_ATTITUDE_TARGET), decoded and validated by the link (``autopilot.gcs.offboard_decode``).

    Local NED about home, body frames already rotated by the heading. NaN in a
    component (or None for a whole vector) means "not given" (type_mask
    ignore): each axis has at least one of position, velocity, acceleration,
    unless the attitude form (``q_ned_frd`` or ``body_rates_frd_rad_s``) is
    used. ``yaw_rad`` NaN keeps the heading (or ``yaw_rate_rad_s`` moves it);
    ``thrust`` is PX4's normalised collective thrust 0..1 (NaN: hold the
    altitude). ``received_wall_s`` is when it arrived (wall clock), for the
    setpoint timeout. See ``autopilot.offboard`` for which law each form flies.
    """

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float
    vel_ned_m_s: tuple[float, float, float] | None
    received_wall_s: float
    acc_ned_m_s2: tuple[float, float, float] | None = None
    yaw_rate_rad_s: float = math.nan
    q_ned_frd: tuple[float, float, float, float] | None = None
    body_rates_frd_rad_s: tuple[float, float, float] | None = None
    thrust: float = math.nan


@dataclass(frozen=True)
class FollowTargetFix:
    """A FOLLOW_TARGET fix (follow-me), decoded and range-checked by the link.

    ``alt_amsl_m`` NaN: no altitude given; ``vel_ned_m_s`` None: the sender
    does not estimate the target's velocity (est_capabilities without VEL).
    ``received_wall_s`` is when it arrived (wall clock), for the target timeout.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    vel_ned_m_s: tuple[float, float, float] | None
    received_wall_s: float


@dataclass(frozen=True)
class StatusTextEvent:
    """A message for the user (sent as STATUSTEXT on every link)."""

    severity: Severity
    text: str


@dataclass(frozen=True)
class MissionItemReachedEvent:
    """The vehicle reached mission item ``seq`` (MISSION_ITEM_REACHED)."""

    seq: int


@dataclass(frozen=True)
class MissionCurrentChangedEvent:
    """The current mission item changed (MISSION_CURRENT at once)."""

    seq: int


@dataclass(frozen=True)
class PhaseBeganEvent:
    """Table I phase ``phase`` (1-4) began. Every phase of a step is one event, in order: when
    an axis has already settled as its phase begins, several phases begin in the same tick."""

    phase: int


VehicleEvent = StatusTextEvent | MissionItemReachedEvent | MissionCurrentChangedEvent | PhaseBeganEvent


__all__ = ["BatteryState", "FlightMode", "FollowTargetFix", "GpsRaw", "HomePosition", "LandedState",
           "MissionCurrentChangedEvent", "MissionItemReachedEvent", "OffboardSetpoint", "PhaseBeganEvent", "Severity",
           "StatusTextEvent", "StickSource", "VehicleEvent"]
