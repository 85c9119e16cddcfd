"""The telemetry snapshot the ground-station link streams (:class:`Telemetry`), built from the state.

Pure: the commander hands in what it holds; nothing here decides anything.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.gcs.interface import ImuReport, SensorHealth, Telemetry
from autopilot.messages import EstimatedState
from autopilot.vehicle_status import BatteryState, FlightMode, GpsRaw, HomePosition, LandedState
from mav6.geo import GeoOrigin, ned_to_lla

TAKEOFF_BELOW_M = 1.0  # below this height, climbing toward the setpoint reads as TAKEOFF


def landed_state(landed: bool, landing: bool, z_m: float, z_sp_m: float) -> LandedState:
    """MAV_LANDED_STATE from the land detector, the navigator's landing and the height."""
    if landed:
        return LandedState.ON_GROUND
    if landing:
        return LandedState.LANDING
    if -z_m < TAKEOFF_BELOW_M and z_sp_m < z_m:
        return LandedState.TAKEOFF
    return LandedState.IN_AIR


def build_telemetry(*, time_boot_ms: int, est: EstimatedState | None, origin: GeoOrigin | None,
                    home: HomePosition | None, armed: bool, mode: FlightMode, landed: LandedState,
                    motor_cmd, n_rotors: int, phase: int, params, prearm_ok: bool, gps: GpsRaw,
                    battery: BatteryState, fence_ok: bool, axmode: int, mission_seq: int,
                    mission_finished: bool, thrust_n: float, rc_channels_us, setpoint=None) -> Telemetry:
    """One snapshot. ``motor_cmd`` (n,) or None before the first output; ``setpoint`` the manual step's
    output (its ``pos_ned_m``, ``vel_ned_m_s``, ``yaw_rad``: the setpoint the law flies) or None before the
    first tick."""
    e = est
    if e is None:
        pos = vel = eul = om = (0.0, 0.0, 0.0)
        q = (1.0, 0.0, 0.0, 0.0)
    else:
        pos, vel, eul, om = (tuple(float(x) for x in a[0]) for a in
                             (e.pos_ned_m, e.vel_ned_m_s, e.euler_rad, e.omega_frd_rad_s))
        q = tuple(float(x) for x in e.q_ned_frd[0])
    lat = lon = alt = math.nan
    if origin is not None:
        la, lo, al = ned_to_lla(origin, np.array(pos))
        lat, lon, alt = float(la), float(lo), float(al)
    alt_rel = -pos[2] + (home.pos_ned_m[2] if home is not None else 0.0)
    motors = tuple(float(c) for c in motor_cmd) if motor_cmd is not None else (0.0,) * n_rotors
    thrust_max = params["MDL_K"] * params["MDL_OMEGA_MAX"] ** 2 * n_rotors
    fence = params["GF_ACTION"] != 0 and (params["GF_MAX_HOR_DIST"] > 0 or params["GF_MAX_VER_DIST"] > 0)
    health = SensorHealth(estimator_ok=bool(e is not None and e.attitude_ok[0] and e.position_ok[0]),
                          gps_healthy=gps.fix_type >= 3, mag_healthy=bool(e is not None and e.heading_ok[0]),
                          fence_enabled=bool(fence), fence_ok=fence_ok)
    sp = {} if setpoint is None else {"setpoint_pos_ned_m": tuple(float(v) for v in setpoint.pos_ned_m),
                                      "setpoint_vel_ned_m_s": tuple(float(v) for v in setpoint.vel_ned_m_s),
                                      "setpoint_yaw_rad": float(setpoint.yaw_rad)}
    return Telemetry(
        time_boot_ms=time_boot_ms, armed=armed, mode=mode,
        landed_state=landed, pos_ned_m=pos, vel_ned_m_s=vel, euler_rad=eul,
        omega_frd_rad_s=om, q_ned_frd=q, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, alt_rel_m=alt_rel,
        home=home, gps=gps, battery=battery, motor_outputs=motors, phase=phase,
        axmode=axmode, mission_seq=mission_seq, mission_finished=mission_finished,
        sensors=health,
        throttle_pct=100.0 * thrust_n / thrust_max if armed else 0.0,
        rc_channels_us=tuple(rc_channels_us), prearm_ok=prearm_ok,
        origin=None if origin is None else HomePosition(origin.lat_deg, origin.lon_deg, origin.alt_m),
        **sp,
    )


def imu_report(imu, mag, baro, t0_us: int | None) -> ImuReport | None:
    """HIGHRES_IMU and its kin from the latest raw samples (None before the first IMU sample)."""
    if imu is None:
        return None
    nan3 = (math.nan,) * 3
    return ImuReport(
        imu.time_us - (t0_us or imu.time_us), tuple(float(v) for v in imu.accel_frd_m_s2[0]),
        tuple(float(v) for v in imu.gyro_frd_rad_s[0]),
        tuple(float(v) for v in mag.field_frd_gauss[0]) if mag is not None else nan3,
        float(baro.pressure_hpa[0]) if baro is not None else math.nan,
        float(baro.temperature_c[0]) if baro is not None else math.nan)


__all__ = ["build_telemetry", "imu_report", "landed_state"]
