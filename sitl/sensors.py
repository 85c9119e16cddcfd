"""Sensor models: IMU, magnetometer, barometer, GPS, vectorised over N.

Every random number comes from the one generator the runner owns
(``numpy.random.Generator``), drawn in a fixed order each step, so the same
seed gives the same numbers. Noise figures come from the vehicle file
(``[sensors]``, with their sources there).

- IMU at the lockstep rate: specific force f = Rᵀ·(a − g·e3) in FRD (so
  (0, 0, −9.81) m/s² level at rest) and body rate, each plus white noise of
  the datasheet density (σ = density·√rate) and a bias that starts at a
  seeded turn-on value and random-walks.
- Magnetometer: the home field (NED, gauss) rotated into FRD, plus noise.
- Barometer: ISA static pressure (hPa) of the AMSL altitude, plus noise.
- GPS: position and NED velocity of the vehicle ``gps_delay_s`` ago (the
  receiver latency), plus white noise, as lat/lon/alt about home.

Each sensor runs at its own rate, which must divide the lockstep rate
(checked at construction, so a bad combination fails at start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mav6 import atmosphere
from mav6.geo import GeoOrigin, ned_to_lla
from mav6.quat import quat_to_dcm
from mav6.vehicle import HomeSpec, SensorSpec


class SensorRateError(ValueError):
    pass


@dataclass(frozen=True)
class ImuReading:
    accel_frd_m_s2: np.ndarray  # (N, 3)
    gyro_frd_rad_s: np.ndarray  # (N, 3)


@dataclass(frozen=True)
class GpsReading:
    lat_deg: np.ndarray  # (N,)
    lon_deg: np.ndarray
    alt_amsl_m: np.ndarray
    vel_ned_m_s: np.ndarray  # (N, 3)
    eph_m: float
    epv_m: float
    satellites: int
    fix_type: int = 3


@dataclass(frozen=True)
class SensorFrame:
    """What the sensors report at one lockstep tick (``None`` = no new sample)."""

    time_us: int
    imu: ImuReading
    mag_frd_gauss: np.ndarray  # (N, 3), last value when not updated
    mag_updated: bool
    pressure_hpa: np.ndarray  # (N,)
    pressure_alt_m: np.ndarray  # (N,)
    temperature_c: np.ndarray  # (N,)
    baro_updated: bool
    gps: GpsReading | None


@dataclass
class SensorFaults:
    """Per-sensor fault state, set by :mod:`sitl.faults` (all off by default)."""

    gps_silent: bool = False
    mag_bias_gauss: np.ndarray | None = None  # (3,) added to the field
    baro_offset_hpa: float = 0.0
    freeze_imu: bool = False


def _divider(rate_hz: float, sensor_rate_hz: float, what: str) -> int:
    ratio = sensor_rate_hz / rate_hz
    if rate_hz > sensor_rate_hz or abs(ratio - round(ratio)) > 1e-9:
        raise SensorRateError(
            f"the {what} rate {rate_hz:g} Hz must divide the sensor rate {sensor_rate_hz:g} Hz"
        )
    return int(round(ratio))


class SensorSuite:
    """All sensors of N vehicles."""

    def __init__(self, spec: SensorSpec, home: HomeSpec, n: int, sensor_rate_hz: float,
                 rng: np.random.Generator) -> None:
        self.spec, self.n, self.rate_hz = spec, n, sensor_rate_hz
        self.origin = GeoOrigin(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        self.field_ned_gauss = np.array(home.mag_field_ned_gauss, dtype=float)
        self.mag_every = _divider(spec.mag_rate_hz, sensor_rate_hz, "magnetometer")
        self.baro_every = _divider(spec.baro_rate_hz, sensor_rate_hz, "barometer")
        self.gps_every = _divider(spec.gps_rate_hz, sensor_rate_hz, "GPS")
        self.gps_delay_ticks = int(round(spec.gps_delay_s * sensor_rate_hz))
        dt = 1.0 / sensor_rate_hz
        self._sig_gyro = spec.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(sensor_rate_hz)
        self._sig_accel = spec.accel_noise_density_m_s2_sqrt_hz * math.sqrt(sensor_rate_hz)
        self._rw_gyro = spec.gyro_bias_random_walk_rad_s2_sqrt_hz * math.sqrt(dt)
        self._rw_accel = spec.accel_bias_random_walk_m_s3_sqrt_hz * math.sqrt(dt)
        self.gyro_bias = spec.gyro_bias_initial_rad_s * rng.standard_normal((n, 3))
        self.accel_bias = spec.accel_bias_initial_m_s2 * rng.standard_normal((n, 3))
        self.faults = SensorFaults()
        # Truth history for the GPS delay: a ring of (pos, vel) at the sensor rate.
        self._hist = np.zeros((self.gps_delay_ticks + 1, n, 6))
        self._tick = 0
        self._mag = np.zeros((n, 3))
        self._baro = (np.zeros(n), np.zeros(n), np.zeros(n))
        self._last_imu: ImuReading | None = None

    def sample(self, time_us: int, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray, q_ned_frd: np.ndarray,
               omega_frd_rad_s: np.ndarray, accel_ned_m_s2: np.ndarray, gravity_m_s2: float,
               rng: np.random.Generator) -> SensorFrame:
        """Sensor outputs for the truth at ``time_us`` (all arrays (N, ·))."""
        s, n, k = self.spec, self.n, self._tick
        rot = quat_to_dcm(q_ned_frd)
        specific_ned = accel_ned_m_s2.copy()
        specific_ned[:, 2] -= gravity_m_s2
        f_frd = np.einsum("nji,nj->ni", rot, specific_ned)

        # One draw of every noise term every tick, in a fixed order, whether
        # or not a slow sensor reports: the stream of numbers never depends
        # on which sensors are due.
        noise = rng.standard_normal((n, 16))
        self.gyro_bias += self._rw_gyro * noise[:, 0:3]
        self.accel_bias += self._rw_accel * noise[:, 3:6]
        imu = ImuReading(
            accel_frd_m_s2=f_frd + self.accel_bias + self._sig_accel * noise[:, 6:9],
            gyro_frd_rad_s=omega_frd_rad_s + self.gyro_bias + self._sig_gyro * noise[:, 9:12],
        )
        if self.faults.freeze_imu and self._last_imu is not None:
            imu = self._last_imu
        self._last_imu = imu

        mag_updated = k % self.mag_every == 0
        if mag_updated:
            mag = np.einsum("nji,j->ni", rot, self.field_ned_gauss) + s.mag_noise_gauss * noise[:, 12:15]
            if self.faults.mag_bias_gauss is not None:
                mag = mag + self.faults.mag_bias_gauss
            self._mag = mag

        baro_updated = k % self.baro_every == 0
        if baro_updated:
            alt = self.origin.alt_m - pos_ned_m[:, 2]
            p = atmosphere.pressure_hpa(alt) + s.baro_noise_hpa * noise[:, 15] + self.faults.baro_offset_hpa
            self._baro = (p, atmosphere.altitude_m(p), atmosphere.temperature_k(alt) - 273.15)

        self._hist[k % len(self._hist), :, 0:3] = pos_ned_m
        self._hist[k % len(self._hist), :, 3:6] = vel_ned_m_s
        gps = None
        if k % self.gps_every == 0 and not self.faults.gps_silent:
            old = self._hist[max(k - self.gps_delay_ticks, 0) % len(self._hist)]
            gnoise = rng.standard_normal((n, 6))
            pos = old[:, 0:3] + gnoise[:, 0:3] * (s.gps_noise_horizontal_m, s.gps_noise_horizontal_m,
                                                  s.gps_noise_vertical_m)
            lat, lon, alt = ned_to_lla(self.origin, pos)
            gps = GpsReading(lat_deg=lat, lon_deg=lon, alt_amsl_m=alt,
                             vel_ned_m_s=old[:, 3:6] + s.gps_noise_velocity_m_s * gnoise[:, 3:6],
                             eph_m=max(s.gps_noise_horizontal_m, 0.01), epv_m=max(s.gps_noise_vertical_m, 0.01),
                             satellites=s.gps_satellites)
        self._tick += 1
        p, alt, temp = self._baro
        return SensorFrame(time_us=time_us, imu=imu, mag_frd_gauss=self._mag, mag_updated=mag_updated,
                           pressure_hpa=p, pressure_alt_m=alt, temperature_c=temp, baro_updated=baro_updated,
                           gps=gps)
