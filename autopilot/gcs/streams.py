"""Telemetry messages built from a :class:`Telemetry` snapshot, and their schedule.

Rates are wall-clock (PROTOCOL.md "Streams"); each link keeps its own
schedule, changed by SET_MESSAGE_INTERVAL (-1 off, 0 default).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs import px4_modes
from autopilot.gcs.interface import FlightMode, Telemetry, VehicleInterface
from mav6.atmosphere import GRAVITY_M_S2
from mav6.quat import dcm_from_euler

M = mavlink
UINT16_MAX = 0xFFFF
INT16_MAX = 0x7FFF
MOTOR_PWM_MIN_US = 1000  # SERVO_OUTPUT_RAW: command 0 → 1000 µs, 1 → 2000 µs
MOTOR_PWM_RANGE_US = 1000

# PROTOCOL.md "Streams": message id → default rate (Hz).
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_RC_CHANNELS: 5.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 5.0,
    M.MAVLINK_MSG_ID_NAMED_VALUE_INT: 2.0,  # PHASE and AXMODE
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 4.0,  # the law's setpoint (PX4 streams it too); the cockpit shows it
}

# Streams MAVSDK's telemetry plugin and QGroundControl ask for by SET_MESSAGE_INTERVAL (set_rate_imu,
# set_rate_scaled_imu, set_rate_raw_imu, set_rate_odometry, set_rate_actuator_output_status, ...): off until
# asked, at the rate asked. SYSTEM_TIME and ALTITUDE also stream by default, as PX4's.
ON_REQUEST_STREAMS: tuple[int, ...] = (
    M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_IMU, M.MAVLINK_MSG_ID_RAW_IMU,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE, M.MAVLINK_MSG_ID_ODOMETRY, M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
)
DEFAULT_RATES_HZ.update({M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0, M.MAVLINK_MSG_ID_ALTITUDE: 1.0})
HIGHRES_IMU_ALL_FIELDS = 0x1FFF  # acc, gyro, mag (bits 0-8), abs/diff pressure, pressure alt, temperature
HIGHRES_IMU_NO_MAG_BARO = 0x3F  # acc and gyro only (before the first magnetometer/barometer sample)

PHASE_NAME = b"PHASE"
AXMODE_NAME = b"AXMODE"


def message_id_of(key: int | str) -> int:
    """A message id from an id or a MAVLink message name ('ATTITUDE')."""
    if isinstance(key, int):
        return key
    mid = getattr(M, f"MAVLINK_MSG_ID_{key.strip().upper()}", None)
    if mid is None:
        raise ValueError(f"{key!r} is not a MAVLink common message name")
    return int(mid)


@dataclass
class _Stream:
    interval_s: float | None  # None = off
    next_due_wall_s: float = 0.0


class StreamSchedule:
    """Per-link intervals and due times of the streamed messages."""

    def __init__(self, rates_hz: Mapping[int | str, float] | None = None) -> None:
        self._defaults: dict[int, float | None] = {
            mid: 1.0 / hz for mid, hz in DEFAULT_RATES_HZ.items()
        }
        self._defaults.update({mid: None for mid in ON_REQUEST_STREAMS})
        for key, hz in (rates_hz or {}).items():
            mid = message_id_of(key)
            if mid not in self._defaults:
                raise ValueError(f"message {key} is not a stream this link can send")
            if not (hz >= 0 and math.isfinite(hz)):
                raise ValueError(f"stream rate of {key} must be a finite number >= 0 Hz, not {hz}")
            self._defaults[mid] = 1.0 / hz if hz > 0 else None
        self._streams = {mid: _Stream(iv) for mid, iv in self._defaults.items()}
        self._earliest_due_wall_s = -math.inf  # no stream is due before this (a lower bound)
        self.shortest_interval_s = self._shortest()  # of the streams on (inf: none)

    def _shortest(self) -> float:
        return min((s.interval_s for s in self._streams.values() if s.interval_s is not None), default=math.inf)

    def streamable(self, msg_id: int) -> bool:
        return msg_id in self._streams

    def interval_s(self, msg_id: int) -> float | None:
        return self._streams[msg_id].interval_s

    def set_interval_us(self, msg_id: int, interval_us: float, now_wall_s: float) -> None:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 the interval in µs."""
        s = self._streams[msg_id]
        if interval_us < 0:
            s.interval_s = None
        elif interval_us == 0:
            s.interval_s = self._defaults[msg_id]
        else:
            s.interval_s = interval_us * 1e-6
        s.next_due_wall_s = now_wall_s
        self.shortest_interval_s = self._shortest()
        self._earliest_due_wall_s = min(self._earliest_due_wall_s, now_wall_s)

    @property
    def earliest_due_wall_s(self) -> float:
        """No stream is due before this (wall)."""
        return self._earliest_due_wall_s

    def next_due_wall_s(self, msg_id: int) -> float:
        """When stream ``msg_id`` is due next (inf: it does not stream)."""
        s = self._streams[msg_id]
        return math.inf if s.interval_s is None else s.next_due_wall_s

    def due(self, now_wall_s: float) -> list[int]:
        """Ids due now; each is rescheduled one interval later (no catch-up bursts)."""
        if now_wall_s < self._earliest_due_wall_s:  # the links ask every millisecond: most often, nothing
            return []
        out = []
        earliest = math.inf
        for mid, s in self._streams.items():
            if s.interval_s is None:
                continue
            if now_wall_s >= s.next_due_wall_s:
                out.append(mid)
                s.next_due_wall_s += s.interval_s
                if s.next_due_wall_s <= now_wall_s:
                    s.next_due_wall_s = now_wall_s + s.interval_s
            earliest = min(earliest, s.next_due_wall_s)
        self._earliest_due_wall_s = earliest
        return out

    def postpone(self, msg_id: int, now_wall_s: float) -> None:
        """A message was just sent out of schedule: the next one is an interval later."""
        s = self._streams.get(msg_id)
        if s is not None and s.interval_s is not None:
            s.next_due_wall_s = now_wall_s + s.interval_s


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA altitude of a static pressure (troposphere), m; NaN for NaN."""
    if not (math.isfinite(pressure_hpa) and pressure_hpa > 0):
        return math.nan
    return 44330.77 * (1.0 - (pressure_hpa / 1013.25) ** 0.190263)


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7)) if math.isfinite(deg) else 0


def _clip_int(v: float, lo: int, hi: int, unknown: int) -> int:
    if not math.isfinite(v):
        return unknown
    return int(min(max(round(v), lo), hi))


def _heading_deg(yaw_rad: float) -> float:
    return math.degrees(yaw_rad) % 360.0


class MessageBuilder:
    """Builds each telemetry message from a snapshot (plus vehicle params / mission)."""

    def __init__(self, mav: mavlink.MAVLink, vehicle: VehicleInterface) -> None:
        self.mav = mav
        self.vehicle = vehicle
        self._builders: dict[int, Callable[[Telemetry], list[mavlink.MAVLink_message]]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: lambda t: [self.heartbeat(t)],
            M.MAVLINK_MSG_ID_SYS_STATUS: lambda t: [self.sys_status(t)],
            M.MAVLINK_MSG_ID_ATTITUDE: lambda t: [self.attitude(t)],
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: lambda t: [self.attitude_quaternion(t)],
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda t: [self.local_position_ned(t)],
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: lambda t: [self.gps_raw_int(t)],
            M.MAVLINK_MSG_ID_VFR_HUD: lambda t: [self.vfr_hud(t)],
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda t: [self.extended_sys_state(t)],
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: lambda t: [self.battery_status(t)],
            M.MAVLINK_MSG_ID_MISSION_CURRENT: lambda t: [self.mission_current(t)],
            M.MAVLINK_MSG_ID_RC_CHANNELS: lambda t: [self.rc_channels(t)],
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: lambda t: [self.servo_output_raw(t)],
            M.MAVLINK_MSG_ID_NAMED_VALUE_INT: lambda t: [self.phase(t), self.axmode(t)],
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda t: [self.autopilot_version()],
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self.gps_global_origin,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            M.MAVLINK_MSG_ID_SCALED_IMU: self.scaled_imu,
            M.MAVLINK_MSG_ID_RAW_IMU: self.raw_imu,
            M.MAVLINK_MSG_ID_SCALED_PRESSURE: self.scaled_pressure,
            M.MAVLINK_MSG_ID_ODOMETRY: lambda t: [self.odometry(t)],
            M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: lambda t: [self.actuator_output_status(t)],
            M.MAVLINK_MSG_ID_SYSTEM_TIME: lambda t: [self.system_time(t)],
            M.MAVLINK_MSG_ID_ALTITUDE: lambda t: [self.altitude(t)],
        }

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def build(self, msg_id: int, tel: Telemetry) -> list[mavlink.MAVLink_message]:
        return self._builders[msg_id](tel)

    # --- identity -----------------------------------------------------------
    def heartbeat(self, t: Telemetry) -> mavlink.MAVLink_message:
        return self.mav.heartbeat_encode(
            M.MAV_TYPE_HEXAROTOR, M.MAV_AUTOPILOT_PX4,
            px4_modes.encode_base_mode(t.armed), px4_modes.encode_custom_mode(t.mode),
            M.MAV_STATE_ACTIVE if t.armed else M.MAV_STATE_STANDBY, 3,
        )

    def autopilot_version(self) -> mavlink.MAVLink_message:
        v = self.vehicle.autopilot_version
        major, minor, patch = v.flight_sw
        sw = (major << 24) | (minor << 16) | (patch << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
        custom = list(v.flight_custom_version[:8].ljust(8, b"\0"))
        return self.mav.autopilot_version_encode(
            caps, sw, sw, 0, v.board_version, custom, [0] * 8, [0] * 8, v.vendor_id, v.product_id, v.uid)

    # --- status -------------------------------------------------------------
    def sys_status(self, t: Telemetry) -> mavlink.MAVLink_message:
        s = t.sensors
        present = enabled = health = 0

        def bit(mask: int, is_present: bool, is_enabled: bool, is_healthy: bool) -> None:
            nonlocal present, enabled, health
            if is_present:
                present |= mask
            if is_enabled:
                enabled |= mask
            if is_healthy:
                health |= mask

        bit(M.MAV_SYS_STATUS_SENSOR_3D_GYRO, s.gyro_present, s.gyro_present, s.gyro_healthy)
        bit(M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, s.accel_present, s.accel_present, s.accel_healthy)
        bit(M.MAV_SYS_STATUS_SENSOR_3D_MAG, s.mag_present, s.mag_present, s.mag_healthy)
        bit(M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, s.baro_present, s.baro_present, s.baro_healthy)
        bit(M.MAV_SYS_STATUS_SENSOR_GPS, s.gps_present, s.gps_present, s.gps_healthy)
        bit(M.MAV_SYS_STATUS_AHRS, True, True, s.estimator_ok)
        bit(M.MAV_SYS_STATUS_GEOFENCE, s.fence_enabled, s.fence_enabled, s.fence_ok)
        for mask in (M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL, M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION,
                     M.MAV_SYS_STATUS_SENSOR_YAW_POSITION, M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL,
                     M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL, M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS):
            bit(mask, True, t.armed, True)
        rc_seen = any(c for c in t.rc_channels_us)
        bit(M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER, rc_seen, rc_seen, rc_seen)
        b = t.battery
        bit(M.MAV_SYS_STATUS_SENSOR_BATTERY, math.isfinite(b.voltage_v), True, self._charge_state(t) <= 2)
        bit(M.MAV_SYS_STATUS_PREARM_CHECK, True, not t.armed, t.prearm_ok)
        return self.mav.sys_status_encode(
            present, enabled, health, 0,
            _clip_int(b.voltage_v * 1000.0, 0, UINT16_MAX - 1, UINT16_MAX),
            _clip_int(b.current_a * 100.0, -1, INT16_MAX, -1),
            _clip_int(b.remaining_pct, 0, 100, -1),
            0, 0, 0, 0, 0, 0,
        )

    def extended_sys_state(self, t: Telemetry) -> mavlink.MAVLink_message:
        return self.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, int(t.landed_state))

    # --- attitude and position ------------------------------------------------
    def attitude(self, t: Telemetry) -> mavlink.MAVLink_message:
        r, p, y = t.euler_rad
        wx, wy, wz = t.omega_frd_rad_s
        return self.mav.attitude_encode(t.time_boot_ms, r, p, y, wx, wy, wz)

    def attitude_quaternion(self, t: Telemetry) -> mavlink.MAVLink_message:
        qw, qx, qy, qz = t.q_ned_frd
        wx, wy, wz = t.omega_frd_rad_s
        return self.mav.attitude_quaternion_encode(t.time_boot_ms, qw, qx, qy, qz, wx, wy, wz)

    def local_position_ned(self, t: Telemetry) -> mavlink.MAVLink_message:
        x, y, z = t.pos_ned_m
        vx, vy, vz = t.vel_ned_m_s
        return self.mav.local_position_ned_encode(t.time_boot_ms, x, y, z, vx, vy, vz)

    def position_target_local_ned(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        """The position, feed-forward velocity and yaw the law is flying to (nothing until the first tick
        made one). PX4 streams its velocity setpoint here too: an acceleration-only offboard script sees the
        velocity its setpoints integrated to."""
        if not all(math.isfinite(v) for v in (*t.setpoint_pos_ned_m, t.setpoint_yaw_rad)):
            return []
        x, y, z = t.setpoint_pos_ned_m
        vx, vy, vz = (v if math.isfinite(v) else 0.0 for v in t.setpoint_vel_ned_m_s)
        mask = 0b0000_1001_1100_0000  # position, velocity and yaw used; acceleration, yaw rate (bit 11) ignored
        return [self.mav.position_target_local_ned_encode(t.time_boot_ms, M.MAV_FRAME_LOCAL_NED, mask, x, y, z,
                                                          vx, vy, vz, 0, 0, 0, t.setpoint_yaw_rad, 0)]

    def global_position_int(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        """Only while the global position is valid, as PX4 (else QGroundControl puts the vehicle at 0°N 0°E)."""
        if not (math.isfinite(t.lat_deg) and math.isfinite(t.lon_deg) and t.sensors.estimator_ok):
            return []
        vx, vy, vz = t.vel_ned_m_s
        return [self.mav.global_position_int_encode(
            t.time_boot_ms, _deg_e7(t.lat_deg), _deg_e7(t.lon_deg),
            _clip_int(t.alt_amsl_m * 1000.0, -(2**31), 2**31 - 1, 0),
            _clip_int(t.alt_rel_m * 1000.0, -(2**31), 2**31 - 1, 0),
            _clip_int(vx * 100.0, -32768, 32767, 0), _clip_int(vy * 100.0, -32768, 32767, 0),
            _clip_int(vz * 100.0, -32768, 32767, 0),
            _clip_int(_heading_deg(t.euler_rad[2]) * 100.0, 0, 35999, UINT16_MAX),
        )]

    def gps_raw_int(self, t: Telemetry) -> mavlink.MAVLink_message:
        g = t.gps
        vn, ve, _ = g.vel_ned_m_s
        speed = math.hypot(vn, ve)
        cog = _clip_int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0, 0, 35999, UINT16_MAX) \
            if speed > 0.2 else UINT16_MAX
        # eph/epv are dilutions (×100) on the wire; h_acc/v_acc (mm) are the accuracies we know.
        return self.mav.gps_raw_int_encode(
            t.time_boot_ms * 1000, int(g.fix_type), _deg_e7(g.lat_deg), _deg_e7(g.lon_deg),
            _clip_int(g.alt_amsl_m * 1000.0, -(2**31), 2**31 - 1, 0),
            _clip_int(g.eph_m * 100.0, 0, UINT16_MAX - 1, UINT16_MAX),
            _clip_int(g.epv_m * 100.0, 0, UINT16_MAX - 1, UINT16_MAX),
            _clip_int(speed * 100.0, 0, UINT16_MAX - 1, UINT16_MAX), cog,
            _clip_int(g.satellites, 0, 254, 255), 0,
            _clip_int(g.eph_m * 1000.0, 0, 2**32 - 1, 0), _clip_int(g.epv_m * 1000.0, 0, 2**32 - 1, 0),
        )

    def vfr_hud(self, t: Telemetry) -> mavlink.MAVLink_message:
        vn, ve, vd = t.vel_ned_m_s
        gs = math.hypot(vn, ve)
        return self.mav.vfr_hud_encode(
            gs, gs, int(_heading_deg(t.euler_rad[2])) % 360, _clip_int(t.throttle_pct, 0, 100, 0),
            # 0 until the altitude is known: a NaN here crashes MAVProxy ("GPS lock at %u meters").
            t.alt_amsl_m if math.isfinite(t.alt_amsl_m) else 0.0, -vd)

    def home_position(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        h = t.home
        if h is None:
            return []
        x, y, z = h.pos_ned_m
        return [self.mav.home_position_encode(
            _deg_e7(h.lat_deg), _deg_e7(h.lon_deg), _clip_int(h.alt_amsl_m * 1000.0, -(2**31), 2**31 - 1, 0),
            x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t.time_boot_ms * 1000)]

    def gps_global_origin(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        """The local NED frame's origin (on request, as PX4): LOCAL_POSITION_NED is about it."""
        o = t.origin
        if o is None:
            return []
        return [self.mav.gps_global_origin_encode(
            _deg_e7(o.lat_deg), _deg_e7(o.lon_deg), _clip_int(o.alt_amsl_m * 1000.0, -(2**31), 2**31 - 1, 0),
            t.time_boot_ms * 1000)]

    # --- sensors (simulated: already calibrated) ------------------------------
    def highres_imu(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        r = self.vehicle.imu_report()
        if r is None:
            return []
        have_mag_baro = math.isfinite(r.pressure_hpa) and math.isfinite(r.mag_frd_gauss[0])
        alt = pressure_altitude_m(r.pressure_hpa)
        return [self.mav.highres_imu_encode(
            r.time_us, *r.accel_frd_m_s2, *r.gyro_frd_rad_s, *(0.0 if not math.isfinite(v) else v
                                                              for v in r.mag_frd_gauss),
            r.pressure_hpa if math.isfinite(r.pressure_hpa) else 0.0, 0.0, alt if math.isfinite(alt) else 0.0,
            r.temperature_c if math.isfinite(r.temperature_c) else 0.0,
            HIGHRES_IMU_ALL_FIELDS & ~(1 << 10) if have_mag_baro else HIGHRES_IMU_NO_MAG_BARO, 0)]

    def _scaled(self, r) -> tuple[list[int], list[int], list[int], int]:
        acc = [_clip_int(a / GRAVITY_M_S2 * 1000.0, -32768, 32767, 0) for a in r.accel_frd_m_s2]  # mG
        gyro = [_clip_int(w * 1000.0, -32768, 32767, 0) for w in r.gyro_frd_rad_s]  # mrad/s
        mag = [_clip_int(b * 1000.0, -32768, 32767, 0) for b in r.mag_frd_gauss]  # mgauss
        return acc, gyro, mag, _clip_int(r.temperature_c * 100.0, -32768, 32767, 0)

    def scaled_imu(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        r = self.vehicle.imu_report()
        if r is None:
            return []
        acc, gyro, mag, temp = self._scaled(r)
        return [self.mav.scaled_imu_encode(t.time_boot_ms, *acc, *gyro, *mag, temp)]

    def raw_imu(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        """The simulated sensors have no ADC: RAW_IMU carries SCALED_IMU's units (mG, mrad/s, mgauss)."""
        r = self.vehicle.imu_report()
        if r is None:
            return []
        acc, gyro, mag, temp = self._scaled(r)
        return [self.mav.raw_imu_encode(r.time_us, *acc, *gyro, *mag, 0, temp)]

    def scaled_pressure(self, t: Telemetry) -> list[mavlink.MAVLink_message]:
        r = self.vehicle.imu_report()
        if r is None or not math.isfinite(r.pressure_hpa):
            return []
        return [self.mav.scaled_pressure_encode(t.time_boot_ms, r.pressure_hpa, 0.0,
                                                _clip_int(r.temperature_c * 100.0, -32768, 32767, 0))]

    def odometry(self, t: Telemetry) -> mavlink.MAVLink_message:
        """Pose in local NED, velocity and rates in body FRD (PX4's child frame)."""
        r_ned_frd = dcm_from_euler(*t.euler_rad)
        v_frd = [float(x) for x in r_ned_frd.T @ t.vel_ned_m_s]
        nan21 = [math.nan] * 21
        return self.mav.odometry_encode(
            t.time_boot_ms * 1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *t.pos_ned_m, list(t.q_ned_frd),
            *v_frd, *t.omega_frd_rad_s, nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 0)

    def actuator_output_status(self, t: Telemetry) -> mavlink.MAVLink_message:
        outs = list(t.motor_outputs)[:32]
        return self.mav.actuator_output_status_encode(t.time_boot_ms * 1000, (1 << len(outs)) - 1,
                                                      outs + [0.0] * (32 - len(outs)))

    def system_time(self, t: Telemetry) -> mavlink.MAVLink_message:
        return self.mav.system_time_encode(int(time.time() * 1e6), t.time_boot_ms)

    def altitude(self, t: Telemetry) -> mavlink.MAVLink_message:
        local = -t.pos_ned_m[2]
        amsl = t.alt_amsl_m if math.isfinite(t.alt_amsl_m) else math.nan
        return self.mav.altitude_encode(t.time_boot_ms * 1000, local, amsl, local, t.alt_rel_m, math.nan, math.nan)

    # --- battery ------------------------------------------------------------
    def _charge_state(self, t: Telemetry) -> int:
        frac = t.battery.remaining_pct / 100.0
        if not math.isfinite(frac):
            return M.MAV_BATTERY_CHARGE_STATE_UNDEFINED
        p = self.vehicle.params

        def thr(name: str, default: float) -> float:
            return p[name] if name in p else default

        if frac <= thr("BAT_EMERGEN_THR", 0.05):
            return M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        if frac <= thr("BAT_CRIT_THR", 0.07):
            return M.MAV_BATTERY_CHARGE_STATE_CRITICAL
        if frac <= thr("BAT_LOW_THR", 0.15):
            return M.MAV_BATTERY_CHARGE_STATE_LOW
        return M.MAV_BATTERY_CHARGE_STATE_OK

    def battery_status(self, t: Telemetry) -> mavlink.MAVLink_message:
        b = t.battery
        # Cell voltages are not measured: the total goes in voltages[0], the rest "unused" (common.xml).
        voltages = [UINT16_MAX] * 10
        voltages[0] = _clip_int(b.voltage_v * 1000.0, 0, UINT16_MAX - 1, UINT16_MAX)
        return self.mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, INT16_MAX, voltages,
            _clip_int(b.current_a * 100.0, -1, INT16_MAX, -1),
            _clip_int(b.consumed_mah, -1, 2**31 - 1, -1), -1,
            _clip_int(b.remaining_pct, 0, 100, -1), 0, self._charge_state(t))

    # --- mission ------------------------------------------------------------
    def mission_current(self, t: Telemetry) -> mavlink.MAVLink_message:
        total = len(self.vehicle.mission_items())
        seq = t.mission_seq
        in_mission = t.mode == FlightMode.AUTO_MISSION
        if total == 0:
            state = M.MISSION_STATE_NO_MISSION
        elif seq >= total or t.mission_finished:
            state = M.MISSION_STATE_COMPLETE
        elif in_mission and t.armed:
            state = M.MISSION_STATE_ACTIVE
        elif t.armed and seq > 0:
            state = M.MISSION_STATE_PAUSED
        else:
            state = M.MISSION_STATE_NOT_STARTED
        return self.mav.mission_current_encode(
            min(max(seq, 0), UINT16_MAX), total if total else UINT16_MAX, state, 1 if in_mission else 0)

    # --- RC, outputs, paper-specific values ------------------------------------
    def rc_channels(self, t: Telemetry) -> mavlink.MAVLink_message:
        ch = [int(c) if c else UINT16_MAX for c in list(t.rc_channels_us)[:18]]
        ch += [UINT16_MAX] * (18 - len(ch))
        count = max((i + 1 for i, c in enumerate(t.rc_channels_us[:18]) if c), default=0)
        return self.mav.rc_channels_encode(t.time_boot_ms, count, *ch, 255)

    def servo_output_raw(self, t: Telemetry) -> mavlink.MAVLink_message:
        out = [_clip_int(MOTOR_PWM_MIN_US + MOTOR_PWM_RANGE_US * u, MOTOR_PWM_MIN_US,
                         MOTOR_PWM_MIN_US + MOTOR_PWM_RANGE_US, MOTOR_PWM_MIN_US)
               for u in t.motor_outputs[:16]]
        out += [0] * (16 - len(out))
        return self.mav.servo_output_raw_encode((t.time_boot_ms * 1000) & 0xFFFFFFFF, 0, *out)

    def phase(self, t: Telemetry) -> mavlink.MAVLink_message:
        return self.phase_value(t.time_boot_ms, t.phase)

    def phase_value(self, time_boot_ms: int, phase: int) -> mavlink.MAVLink_message:
        return self.mav.named_value_int_encode(time_boot_ms, PHASE_NAME, int(phase))

    def axmode(self, t: Telemetry) -> mavlink.MAVLink_message:
        return self.mav.named_value_int_encode(t.time_boot_ms, AXMODE_NAME, int(t.axmode))
