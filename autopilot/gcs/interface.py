"""The seam between the ground-station link and the vehicle (the commander).

The link (``autopilot.gcs.link``) speaks MAVLink; the commander implements
:class:`VehicleInterface` and never sees a MAVLink message. Everything that
crosses is a frozen dataclass or a plain enum, defined here or (the vehicle's own
status types: flight mode, landed state, severity, home, events)
in ``autopilot.vehicle_status`` and re-exported here, with units and frames in
the names:

* NED: local north-east-down about home (the NED origin), metres.
* FRD: body forward-right-down.
* Quaternions ``[w, x, y, z]``, ``q_ned_frd`` rotates FRD vectors into NED
  (``mav6.quat``).
* Altitudes: ``_amsl_m`` above mean sea level, ``_rel_m`` above home.
* Times: ``time_boot_ms`` counts *simulated* time since the autopilot
  started; ``*_wall_s`` is the wall-clock time the runner passes to the link.

Integers that MAVLink defines (MAV_RESULT, MAV_LANDED_STATE, MAV_SEVERITY,
FAILURE_UNIT, FAILURE_TYPE) are mirrored by small ``IntEnum``s so the
commander does not import pymavlink (STYLE.md §7).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from autopilot.mission import MissionItem
from autopilot.params import ParamRegistry
from autopilot.vehicle_status import (  # the vehicle's own types, re-exported for the link and its clients
    BatteryState,
    FlightMode,
    FollowTargetFix,
    GpsRaw,
    HomePosition,
    LandedState,
    OffboardSetpoint,
    Severity,
    StickSource,
    VehicleEvent,
)
from autopilot.vehicle_status import MissionCurrentChangedEvent as MissionCurrentChangedEvent
from autopilot.vehicle_status import MissionItemReachedEvent as MissionItemReachedEvent
from autopilot.vehicle_status import PhaseBeganEvent as PhaseBeganEvent
from autopilot.vehicle_status import StatusTextEvent as StatusTextEvent

RC_CHANNEL_COUNT = 18  # RC_CHANNELS_OVERRIDE / RC_CHANNELS carry 18 channels


class MavResult(enum.IntEnum):
    """MAV_RESULT: the answer to a command (COMMAND_ACK.result)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class FailureUnit(enum.IntEnum):
    """FAILURE_UNIT of MAV_CMD_INJECT_FAILURE (param1)."""

    SENSOR_GYRO = 0
    SENSOR_ACCEL = 1
    SENSOR_MAG = 2
    SENSOR_BARO = 3
    SENSOR_GPS = 4
    SENSOR_OPTICAL_FLOW = 5
    SENSOR_VIO = 6
    SENSOR_DISTANCE_SENSOR = 7
    SENSOR_AIRSPEED = 8
    SYSTEM_BATTERY = 100
    SYSTEM_MOTOR = 101
    SYSTEM_SERVO = 102
    SYSTEM_AVOIDANCE = 103
    SYSTEM_RC_SIGNAL = 104
    SYSTEM_MAVLINK_SIGNAL = 105


class FailureType(enum.IntEnum):
    """FAILURE_TYPE of MAV_CMD_INJECT_FAILURE (param2)."""

    OK = 0
    OFF = 1
    STUCK = 2
    GARBAGE = 3
    WRONG = 4
    SLOW = 5
    DELAYED = 6
    INTERMITTENT = 7


# --- what the vehicle reports ------------------------------------------------


@dataclass(frozen=True)
class SensorHealth:
    """Presence and health of each sensor and of the estimator (SYS_STATUS bits)."""

    gyro_present: bool = True
    gyro_healthy: bool = True
    accel_present: bool = True
    accel_healthy: bool = True
    mag_present: bool = True
    mag_healthy: bool = True
    baro_present: bool = True
    baro_healthy: bool = True
    gps_present: bool = True
    gps_healthy: bool = True
    estimator_ok: bool = True  # attitude and position estimate usable (AHRS bit)
    fence_enabled: bool = False  # a geofence limit is set (GF_MAX_* > 0 and GF_ACTION != 0)
    fence_ok: bool = True  # not breached (the health bit says so even with no fence, as clients read it)


@dataclass(frozen=True)
class ImuReport:
    """The latest raw sensor samples as the SITL gave them (HIGHRES_IMU, SCALED_IMU, SCALED_PRESSURE).

    Simulated sensors need no calibration: these are the calibrated values."""

    time_us: int  # simulated time since the autopilot started
    accel_frd_m_s2: tuple[float, float, float]  # specific force: (0, 0, -9.81) level at rest
    gyro_frd_rad_s: tuple[float, float, float]
    mag_frd_gauss: tuple[float, float, float]  # NaN until the first magnetometer sample
    pressure_hpa: float  # NaN until the first barometer sample
    temperature_c: float


@dataclass(frozen=True)
class Telemetry:
    """One snapshot of everything the link's streams need (single vehicle).

    Positions and velocities are the autopilot's *estimate* (STYLE.md §6).
    ``euler_rad`` is (roll, pitch, yaw) ZYX; yaw in [-pi, pi].
    """

    time_boot_ms: int  # simulated time since autopilot start
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    omega_frd_rad_s: tuple[float, float, float]
    q_ned_frd: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float  # above home
    home: HomePosition | None  # None until home is set
    gps: GpsRaw = field(default_factory=GpsRaw)
    battery: BatteryState = field(default_factory=BatteryState)
    motor_outputs: tuple[float, ...] = ()  # one per motor, in [0, 1] (0 when disarmed)
    phase: int = 0  # active Table I phase: 0 before take-off, 1..4
    axmode: int = 0  # 2 bits an axis: 0-1 altitude, 2-3 yaw, 4-5 roll/y, 6-7 pitch/x; 0 auto 1 semi 2 manual
    mission_seq: int = 0  # current mission item
    mission_finished: bool = False  # the last item is done (MISSION_CURRENT says COMPLETE)
    sensors: SensorHealth = field(default_factory=SensorHealth)
    throttle_pct: float = 0.0  # collective thrust, 0..100
    rc_channels_us: tuple[int, ...] = (0,) * RC_CHANNEL_COUNT  # 18 values, 0 = none (the chosen stick source's)
    prearm_ok: bool = False  # arming would be accepted now
    origin: HomePosition | None = None  # the local NED frame's origin (GPS_GLOBAL_ORIGIN); None until set
    # what the law is flying to this tick (after the pilot's semi axes moved it); NaN until known
    setpoint_pos_ned_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    setpoint_vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # its feed-forward velocity
    setpoint_yaw_rad: float = math.nan


# --- what crosses from the link to the vehicle ---------------------------------


@dataclass(frozen=True)
class CommandOutcome:
    """The vehicle's answer to a command. ``reason`` (one sentence) is sent as a
    STATUSTEXT of ``severity`` when the command is refused."""

    result: MavResult
    reason: str = ""
    severity: Severity = Severity.WARNING

    @property
    def accepted(self) -> bool:
        return self.result in (MavResult.ACCEPTED, MavResult.IN_PROGRESS)

    @classmethod
    def ok(cls) -> CommandOutcome:
        return cls(MavResult.ACCEPTED)

    @classmethod
    def denied(cls, reason: str, severity: Severity = Severity.WARNING) -> CommandOutcome:
        return cls(MavResult.DENIED, reason, severity)

    @classmethod
    def unsupported(cls, reason: str = "") -> CommandOutcome:
        return cls(MavResult.UNSUPPORTED, reason)


@dataclass(frozen=True)
class RcOverride:
    """Pilot input decoded into RC channels (PROTOCOL.md "RC"): RC_CHANNELS_OVERRIDE, or a
    checked MANUAL_CONTROL mapped onto the same channels (``autopilot.rc.manual_control_channels``).

    ``channels_us`` has 18 entries: None = leave that channel unchanged,
    0 = released (back to the flight mode), else a pulse width in µs.
    ``received_wall_s`` is when it arrived (wall clock), for the RC timeout.
    ``source`` says which input it is, for COM_RC_IN_MODE; ``buttons`` is
    MANUAL_CONTROL's button bitmask (kept, as PX4 keeps it; no button acts).
    """

    channels_us: tuple[int | None, ...]
    received_wall_s: float
    source: StickSource = StickSource.RC
    buttons: int = 0


@dataclass(frozen=True)
class AutopilotVersion:
    """What AUTOPILOT_VERSION reports. ``flight_sw`` is (major, minor, patch)."""

    flight_sw: tuple[int, int, int] = (1, 15, 0)
    vendor_id: int = 0
    product_id: int = 0
    uid: int = 0
    board_version: int = 0
    flight_custom_version: bytes = b"\0" * 8  # first 8 bytes of the git hash


# --- events from the vehicle to the link ---------------------------------------


@runtime_checkable
class VehicleInterface(Protocol):
    """What the link needs from the vehicle. Implemented by the commander.

    Every method is called from the runner's single thread, between simulator
    steps, and must return at once (no blocking, no sleeping). Commands return
    a :class:`CommandOutcome`; the link turns it into a COMMAND_ACK (and a
    STATUSTEXT with ``reason`` when refused). Altitude and coordinate
    conventions have been resolved by the link: the vehicle never sees a
    MAVLink frame number.
    """

    params: ParamRegistry  # the one registry (it holds GCS_PX4_PARAMS too)
    autopilot_version: AutopilotVersion

    def telemetry(self) -> Telemetry:
        """A snapshot of the current state."""
        ...

    def change_key(self) -> tuple[object, ...]:
        """A cheap key that changes whenever the snapshot's mode, armed, phase, axmode, mission_seq,
        mission_finished or the mission's length does: what a link sends at once when it changes.
        The links compare it between streams rather than building the snapshot."""
        ...

    def arm(self, arm: bool, force: bool) -> CommandOutcome:
        """Arm (``arm`` True) or disarm. ``force`` skips the pre-arm checks
        (arming) or the in-air check (disarming), as PX4's 21196."""
        ...

    def set_mode(self, mode: FlightMode) -> CommandOutcome:
        """Change the flight mode."""
        ...

    def takeoff(
        self,
        alt_rel_m: float | None,
        lat_deg: float | None = None,
        lon_deg: float | None = None,
        yaw_rad: float | None = None,
    ) -> CommandOutcome:
        """Switch to AUTO_TAKEOFF and climb to ``alt_rel_m`` above home (None =
        MIS_TAKEOFF_ALT) over ``lat/lon`` (None = here), heading ``yaw_rad`` (None
        = keep). Like PX4 it does not arm: the client arms afterwards."""
        ...

    def land(self) -> CommandOutcome:
        """Switch to AUTO_LAND (land here)."""
        ...

    def return_to_launch(self) -> CommandOutcome:
        """Switch to AUTO_RTL."""
        ...

    def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float, speed_m_s: float
    ) -> CommandOutcome:
        """Go to a point and hold there (AUTO_LOITER), as PX4's DO_REPOSITION.
        Every argument may be NaN: lat/lon/alt NaN keep the current coordinate
        (all NaN = hold here), yaw NaN keeps the heading, speed NaN the default."""
        ...

    def change_speed(self, speed_m_s: float) -> CommandOutcome:
        """Set the horizontal cruise speed for missions and repositions."""
        ...

    def orbit(self, radius_m: float, speed_m_s: float, yaw_behaviour: int, lat_deg: float, lon_deg: float,
              alt_amsl_m: float) -> CommandOutcome:
        """MAV_CMD_DO_ORBIT: circle a centre (NaN: here) at a radius (sign: direction, + clockwise),
        speed (NaN: default) and ORBIT_YAW_BEHAVIOUR; refused with the reason when it cannot be flown."""
        ...

    def start_mission(self, first_seq: int, last_seq: int) -> CommandOutcome:
        """Switch to AUTO_MISSION starting at ``first_seq`` (0, 0 = the whole mission)."""
        ...

    def set_mission_current(self, seq: int) -> CommandOutcome:
        """Make ``seq`` the current mission item."""
        ...

    def inject_failure(self, unit: int, failure_type: int, instance: int) -> CommandOutcome:
        """Inject a failure (FAILURE_UNIT, FAILURE_TYPE, instance; 0 = all).
        The link has already checked SYS_FAILURE_EN."""
        ...

    def set_offboard_target(self, setpoint: OffboardSetpoint) -> bool:
        """Store an offboard setpoint (any form, validated by the link); False if it was not accepted."""
        ...

    def follow_target(self, fix: FollowTargetFix) -> CommandOutcome:
        """A follow-me target fix (FOLLOW_TARGET); refused with the reason when it cannot be a target."""
        ...

    def rc_override(self, override: RcOverride) -> None:
        """Apply RC_CHANNELS_OVERRIDE values (already decoded, for our system)."""
        ...

    def mission_items(self) -> list[MissionItem]:
        """The stored mission (seq 0..n-1), as it was uploaded."""
        ...

    def replace_mission(self, items: Sequence[MissionItem]) -> CommandOutcome:
        """Replace the mission by a fully received, validated one ([] clears it).
        A refusal keeps the old mission and is reported as MISSION_ACK DENIED."""
        ...

    def mission_current(self) -> int:
        """The current mission item."""
        ...

    def plan_items(self, mission_type: int) -> list[MissionItem]:
        """The stored fence (MISSION_TYPE_FENCE = 1) or rally points (2), as uploaded."""
        ...

    def replace_plan(self, mission_type: int, items: Sequence[MissionItem]) -> CommandOutcome:
        """Replace the fence or the rally points by a validated plan ([] clears it)."""
        ...

    def drain_events(self) -> list[VehicleEvent]:
        """Events since the last call (the link set calls this once per tick)."""
        ...

    def imu_report(self) -> ImuReport | None:
        """The latest raw sensor samples (None before the first): asked only by the IMU streams, so
        the per-tick snapshot does not carry them."""
        ...

    def on_param_changed(self, name: str) -> None:
        """Called after a PARAM_SET changed ``name`` in ``params``."""
        ...

    def gcs_heartbeat(self, received_wall_s: float) -> None:
        """A ground station's HEARTBEAT arrived (for the data-link-loss failsafe, NAV_DLL_ACT)."""
        ...
