"""Typed messages at the autopilot's seams (STYLE.md §2).

Every array carries a leading batch axis N (N = 1 in the flight process, N
vehicles in a batch run), so the same pure functions serve both. Every
message carries the time its data was sampled, in microseconds of simulated
time (the HIL_SENSOR ``time_usec``). Frames and units are in the names:
NED inertial, FRD body, quaternions ``[w, x, y, z]`` as ``q_ned_frd``
(see ``mav6.quat``).
"""

from __future__ import annotations

import numpy as np

from mav6.records import record


@record
class ImuSample:
    """One IMU sample (HIL_SENSOR): specific force and angular rate, body FRD."""

    time_us: int
    accel_frd_m_s2: np.ndarray  # (N, 3) specific force: (0, 0, -9.81) level at rest
    gyro_frd_rad_s: np.ndarray  # (N, 3)


@record
class MagSample:
    time_us: int
    field_frd_gauss: np.ndarray  # (N, 3)


@record
class BaroSample:
    time_us: int
    pressure_hpa: np.ndarray  # (N,) static pressure
    temperature_c: np.ndarray  # (N,)


@record
class GpsSample:
    """One GPS fix (HIL_GPS). ``time_us`` is when it arrived; the receiver's
    delay (a parameter of the estimator) says when it was measured."""

    time_us: int
    lat_deg: np.ndarray  # (N,)
    lon_deg: np.ndarray  # (N,)
    alt_amsl_m: np.ndarray  # (N,)
    vel_ned_m_s: np.ndarray  # (N, 3)
    fix_type: np.ndarray  # (N,) int, 3 = 3D fix
    satellites: np.ndarray  # (N,) int
    eph_m: np.ndarray  # (N,) horizontal accuracy (1-sigma-like), m
    epv_m: np.ndarray  # (N,) vertical accuracy, m


@record
class EstimatedState:
    """What the autopilot believes. The controller sees only this (STYLE.md §6)."""

    time_us: int
    pos_ned_m: np.ndarray  # (N, 3) relative to home (the NED origin)
    vel_ned_m_s: np.ndarray  # (N, 3)
    q_ned_frd: np.ndarray  # (N, 4)
    euler_rad: np.ndarray  # (N, 3) roll, pitch, yaw (ZYX)
    omega_frd_rad_s: np.ndarray  # (N, 3) bias-corrected body rate
    accel_ned_m_s2: np.ndarray  # (N, 3) estimated kinematic acceleration (gravity removed)
    gyro_bias_frd_rad_s: np.ndarray  # (N, 3)
    attitude_ok: np.ndarray  # (N,) bool: health flag per output
    velocity_ok: np.ndarray  # (N,) bool
    position_ok: np.ndarray  # (N,) bool
    heading_ok: np.ndarray  # (N,) bool
