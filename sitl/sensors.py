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

Speed: the per-tick arithmetic of the IMU and magnetometer (rotation,
bias walk, noise) and the GPS delay line run in one numba kernel that loops
over the N vehicles, as :mod:`sitl.dynamics` does. The random numbers are
still drawn here in Python from the one generator, in the same order, and
the kernel evaluates the same IEEE expressions in the same order as the
numpy code it replaced (R from :func:`mav6.kernel_math.quat_to_dcm`), so the
outputs were bit-identical when it replaced it; tests/unit/test_sensors_speed.py
checks it by its properties (Rᵀ, the GPS delay, the noise's σ, the faults).
The barometer (the ISA formula's powers) and the GPS fix are compiled scalar code
too (``_baro_kernel``, ``_gps_kernel``), shared with the lockstep's one compiled
tick (:mod:`sitl.lockstep_tick`), so that a batch and a lockstep flight compute the
same numbers: numpy's vectorised ``pow`` does not round like libm's, which the
compiled code calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from mav6 import atmosphere
from mav6.geo import GeoOrigin
from mav6.kernel_math import quat_to_dcm
from mav6.records import record
from mav6.vehicle import HomeSpec, SensorSpec

# Columns of the per-tick noise draw (N, NOISE_COLUMNS) of standard normals:
# each term owns a fixed column range, drawn every tick whatever is due.
NOISE_GYRO_WALK = 0  # 3: gyro bias random walk
NOISE_ACCEL_WALK = 3  # 3: accelerometer bias random walk
NOISE_ACCEL = 6  # 3: accelerometer white noise
NOISE_GYRO = 9  # 3: gyro white noise
NOISE_MAG = 12  # 3: magnetometer white noise
NOISE_BARO = 15  # 1: barometer white noise
NOISE_COLUMNS = 16
# Columns of the GPS delay line's rows and of the GPS noise draw: position then velocity, NED.
HIST_POS, HIST_VEL, HIST_COLUMNS = 0, 3, 6
# mav6.atmosphere's constants, as globals numba freezes into the barometer's kernel
_ISA_P0_HPA = atmosphere.SEA_LEVEL_PRESSURE_HPA
_ISA_T0_K = atmosphere.SEA_LEVEL_TEMPERATURE_K
_ISA_LAPSE_K_M = atmosphere.LAPSE_RATE_K_M
_ISA_EXPONENT = atmosphere.GRAVITY_M_S2 / (atmosphere.GAS_CONSTANT_J_KG_K * atmosphere.LAPSE_RATE_K_M)
_ISA_INV_EXPONENT = 1.0 / _ISA_EXPONENT
_ISA_ALT_SCALE_M = atmosphere.SEA_LEVEL_TEMPERATURE_K / atmosphere.LAPSE_RATE_K_M
_RAD_TO_DEG = 180.0 / math.pi


class SensorRateError(ValueError):
    pass


@record
class ImuReading:
    accel_frd_m_s2: np.ndarray  # (N, 3)
    gyro_frd_rad_s: np.ndarray  # (N, 3)


@record
class GpsReading:
    lat_deg: np.ndarray  # (N,)
    lon_deg: np.ndarray
    alt_amsl_m: np.ndarray
    vel_ned_m_s: np.ndarray  # (N, 3)
    eph_m: float
    epv_m: float
    satellites: int
    fix_type: int = 3


@record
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


@numba.njit(cache=True)
def _imu_mag_kernel(q_ned_frd, accel_ned_m_s2, gravity_m_s2, omega_frd_rad_s, pos_ned_m, vel_ned_m_s, noise,
                    gyro_bias, accel_bias, rw_gyro_1, rw_accel_1, sig_accel_1, sig_gyro_1, field_ned_gauss,
                    mag_noise_1, noise_scale, mag_updated, accel_out, gyro_out, mag_out, hist_row):
    """IMU (+ magnetometer when ``mag_updated``) of N vehicles into the ``*_out`` arrays.

    Walks the biases in place and stores (pos, vel) in the GPS delay line
    row ``hist_row``. Same expressions, same evaluation order as
    ``mav6.quat.quat_to_dcm`` and ``einsum`` (sums over j in order 0, 1, 2). Each
    vehicle's noise figures are the nominal ones (``*_1``) times its
    ``noise_scale`` (1 exactly: the nominal numbers, bit for bit).
    """
    n = q_ned_frd.shape[0]
    for v in range(n):
        k = noise_scale[v]
        rw_gyro, rw_accel, sig_accel, sig_gyro = rw_gyro_1 * k, rw_accel_1 * k, sig_accel_1 * k, sig_gyro_1 * k
        mag_noise_gauss = mag_noise_1 * k
        # R (body FRD → NED), row-major
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_dcm(
            q_ned_frd[v, 0], q_ned_frd[v, 1], q_ned_frd[v, 2], q_ned_frd[v, 3])
        # specific force in NED, then Rᵀ· into FRD
        s0 = accel_ned_m_s2[v, 0]
        s1 = accel_ned_m_s2[v, 1]
        s2 = accel_ned_m_s2[v, 2] - gravity_m_s2
        f0 = r00 * s0 + r10 * s1 + r20 * s2
        f1 = r01 * s0 + r11 * s1 + r21 * s2
        f2 = r02 * s0 + r12 * s1 + r22 * s2
        for j in range(3):
            gyro_bias[v, j] += rw_gyro * noise[v, NOISE_GYRO_WALK + j]
        for j in range(3):
            accel_bias[v, j] += rw_accel * noise[v, NOISE_ACCEL_WALK + j]
        accel_out[v, 0] = f0 + accel_bias[v, 0] + sig_accel * noise[v, NOISE_ACCEL]
        accel_out[v, 1] = f1 + accel_bias[v, 1] + sig_accel * noise[v, NOISE_ACCEL + 1]
        accel_out[v, 2] = f2 + accel_bias[v, 2] + sig_accel * noise[v, NOISE_ACCEL + 2]
        for j in range(3):
            gyro_out[v, j] = omega_frd_rad_s[v, j] + gyro_bias[v, j] + sig_gyro * noise[v, NOISE_GYRO + j]
        if mag_updated:
            b0, b1, b2 = field_ned_gauss[0], field_ned_gauss[1], field_ned_gauss[2]
            mag_out[v, 0] = (r00 * b0 + r10 * b1 + r20 * b2) + mag_noise_gauss * noise[v, NOISE_MAG]
            mag_out[v, 1] = (r01 * b0 + r11 * b1 + r21 * b2) + mag_noise_gauss * noise[v, NOISE_MAG + 1]
            mag_out[v, 2] = (r02 * b0 + r12 * b1 + r22 * b2) + mag_noise_gauss * noise[v, NOISE_MAG + 2]
        for j in range(3):
            hist_row[v, HIST_POS + j] = pos_ned_m[v, j]
            hist_row[v, HIST_VEL + j] = vel_ned_m_s[v, j]


@numba.njit(cache=True)
def _baro_kernel(alt0_amsl_m, pos_ned_m, noise, baro_noise_hpa, noise_scale, offset_hpa, p_out, alt_out, temp_out):
    """The barometer of N vehicles: ISA static pressure of the AMSL altitude plus noise and the fault's
    offset, its pressure altitude and the air temperature (``mav6.atmosphere``'s formulas, as scalars:
    the lockstep's one compiled tick and a batch then compute the very same numbers)."""
    for v in range(pos_ned_m.shape[0]):
        alt = alt0_amsl_m - pos_ned_m[v, 2]
        temp_k = _ISA_T0_K - _ISA_LAPSE_K_M * alt
        p = _ISA_P0_HPA * (temp_k / _ISA_T0_K) ** _ISA_EXPONENT \
            + (baro_noise_hpa * noise_scale[v]) * noise[v, NOISE_BARO] + offset_hpa
        p_out[v] = p
        alt_out[v] = _ISA_ALT_SCALE_M * (1.0 - (p / _ISA_P0_HPA) ** _ISA_INV_EXPONENT)
        temp_out[v] = temp_k - 273.15


@numba.njit(cache=True)
def _gps_kernel(old, gnoise, noise_h_m, noise_v_m, noise_vel_m_s, noise_scale, lat0_deg, lon0_deg, alt0_m,
                r_north_m, r_east_m, lat_out, lon_out, alt_out, vel_out):
    """The GPS fix of N vehicles from the delay line's row ``old`` (N, 6) and the draw ``gnoise`` (N, 6):
    position (``mav6.geo.ned_to_lla``'s flat-Earth formula) and NED velocity, each plus noise."""
    for v in range(old.shape[0]):
        k = noise_scale[v]
        north = old[v, HIST_POS] + (gnoise[v, HIST_POS] * noise_h_m) * k
        east = old[v, HIST_POS + 1] + (gnoise[v, HIST_POS + 1] * noise_h_m) * k
        down = old[v, HIST_POS + 2] + (gnoise[v, HIST_POS + 2] * noise_v_m) * k
        sig_vel = noise_vel_m_s * k
        for j in range(3):
            vel_out[v, j] = old[v, HIST_VEL + j] + sig_vel * gnoise[v, HIST_VEL + j]
        lat_out[v] = lat0_deg + (north / r_north_m) * _RAD_TO_DEG  # np.degrees(x) is x·(180/π)
        lon_out[v] = lon0_deg + (east / r_east_m) * _RAD_TO_DEG
        alt_out[v] = alt0_m - down


class SensorSuite:
    """All sensors of N vehicles."""

    def __init__(self, spec: SensorSpec, home: HomeSpec, n: int, sensor_rate_hz: float,
                 rng: np.random.Generator) -> None:
        self.spec, self.n, self.rate_hz = spec, n, sensor_rate_hz
        self.origin = GeoOrigin(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        self.radii_m = self.origin.radii_m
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
        self.noise_scale = np.ones(n)  # per vehicle: every noise figure times this (scale_noise)
        # Truth history for the GPS delay: a ring of (pos, vel) at the sensor rate.
        self._hist = np.zeros((self.gps_delay_ticks + 1, n, HIST_COLUMNS))
        self._tick = 0
        self._mag = np.zeros((n, 3))
        self._baro = (np.zeros(n), np.zeros(n), np.zeros(n))
        self._last_imu: ImuReading | None = None

    def scale_noise(self, scale) -> None:
        """Each vehicle's sensor noise (white noise, bias walk and turn-on bias, of every sensor) times
        ``scale`` (N,), before the first sample (a batch disperses it; 0 gives perfect sensors)."""
        k = np.broadcast_to(np.asarray(scale, dtype=float), (self.n,))
        if self._tick or np.any(k < 0) or not np.all(np.isfinite(k)):
            raise ValueError("a sensor noise scale is a finite number >= 0, set before the first sample")
        self.gyro_bias = self.gyro_bias * k[:, None]
        self.accel_bias = self.accel_bias * k[:, None]
        self.noise_scale = k.copy()

    def sample(self, time_us: int, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray, q_ned_frd: np.ndarray,
               omega_frd_rad_s: np.ndarray, accel_ned_m_s2: np.ndarray, gravity_m_s2: float,
               rng: np.random.Generator) -> SensorFrame:
        """Sensor outputs for the truth at ``time_us`` (all arrays (N, ·))."""
        s, n, k = self.spec, self.n, self._tick
        # One draw of every noise term every tick, in a fixed order, whether
        # or not a slow sensor reports: the stream of numbers never depends
        # on which sensors are due.
        noise = rng.standard_normal((n, NOISE_COLUMNS))
        mag_updated = k % self.mag_every == 0
        accel = np.empty((n, 3))
        gyro = np.empty((n, 3))
        mag = np.empty((n, 3)) if mag_updated else self._mag
        _imu_mag_kernel(q_ned_frd, accel_ned_m_s2, gravity_m_s2, omega_frd_rad_s, pos_ned_m, vel_ned_m_s, noise,
                        self.gyro_bias, self.accel_bias, self._rw_gyro, self._rw_accel, self._sig_accel,
                        self._sig_gyro, self.field_ned_gauss, s.mag_noise_gauss, self.noise_scale, mag_updated,
                        accel, gyro, mag,
                        self._hist[k % len(self._hist)])
        imu = ImuReading(accel_frd_m_s2=accel, gyro_frd_rad_s=gyro)
        if self.faults.freeze_imu and self._last_imu is not None:
            imu = self._last_imu
        self._last_imu = imu

        if mag_updated:
            if self.faults.mag_bias_gauss is not None:
                mag = mag + self.faults.mag_bias_gauss
            self._mag = mag

        baro_updated = k % self.baro_every == 0
        if baro_updated:
            p, alt, temp = np.empty(n), np.empty(n), np.empty(n)
            _baro_kernel(self.origin.alt_m, pos_ned_m, noise, s.baro_noise_hpa, self.noise_scale,
                         self.faults.baro_offset_hpa, p, alt, temp)
            self._baro = (p, alt, temp)

        gps = None
        if k % self.gps_every == 0 and not self.faults.gps_silent:
            old = self._hist[max(k - self.gps_delay_ticks, 0) % len(self._hist)]
            gnoise = rng.standard_normal((n, HIST_COLUMNS))
            lat, lon, alt, vel = np.empty(n), np.empty(n), np.empty(n), np.empty((n, 3))
            r_north, r_east = self.radii_m
            _gps_kernel(old, gnoise, s.gps_noise_horizontal_m, s.gps_noise_vertical_m, s.gps_noise_velocity_m_s,
                        self.noise_scale, self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m, r_north,
                        r_east, lat, lon, alt, vel)
            gps = GpsReading(lat_deg=lat, lon_deg=lon, alt_amsl_m=alt, vel_ned_m_s=vel,
                             eph_m=max(s.gps_noise_horizontal_m, 0.01), epv_m=max(s.gps_noise_vertical_m, 0.01),
                             satellites=s.gps_satellites)
        self._tick += 1
        p, alt, temp = self._baro
        return SensorFrame(time_us=time_us, imu=imu, mag_frd_gauss=self._mag, mag_updated=mag_updated,
                           pressure_hpa=p, pressure_alt_m=alt, temperature_c=temp, baro_updated=baro_updated,
                           gps=gps)
