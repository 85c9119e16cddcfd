"""The compiled estimator agrees with the numpy one it replaced (issue 8, "Faster than real time").

``ReferenceEstimator`` below is the numpy ``Estimator`` of
``autopilot/estimation/eskf.py`` before the numba kernels, kept verbatim (only
renamed). Both filters are fed the same seeded synthetic flights (sensor
models of tests/unit/test_estimation.py: alignment, origin window, fake
position, a move with yaw, a wrong initial attitude, a GPS outage long
enough for a position reset, an outlier, non-finite samples) at N = 1 and
N = 4, and every output is compared: the covariance P, the nominal state,
every field of ``state()`` and the fusion diagnostics. The kernels sum the
covariance propagation and a few small products in a different order, so
agreement is to rounding (relative ≤ 1e-9, measured ~1e-13), not bit for bit;
the boolean health flags and acceptance decisions must be equal.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation import Estimator, EstimatorConfig, kernels
from autopilot.estimation.config import chi2_gate
from autopilot.messages import BaroSample, EstimatedState, GpsSample, ImuSample, MagSample
from mav6 import atmosphere
from mav6.geo import GeoOrigin, ned_to_lla
from mav6.quat import dcm_from_euler, quat_from_euler, quat_to_dcm, quat_to_euler, wrap_pi
from tests.unit.test_estimation import (
    ACCEL_BIAS_MAX,
    ACCEL_DENSITY,
    BARO_SIGMA_HPA,
    DECL_RAD,
    FIELD_NED_GAUSS,
    GPS_SIGMA_H_M,
    GPS_SIGMA_V_M,
    GPS_SIGMA_VEL_M_S,
    GYRO_BIAS_MAX,
    GYRO_DENSITY,
    HOME,
    IMU_HZ,
    G,
    truth_at,
)

RTOL = 1e-9

# --- error-state layout -------------------------------------------------------------
ERROR_STATE_DIM = 15
POS = slice(0, 3)  # dp, NED, m
VEL = slice(3, 6)  # dv, NED, m/s
ATT = slice(6, 9)  # dθ, global (NED) rotation vector, rad
GYRO_BIAS = slice(9, 12)  # dbg, FRD, rad/s
ACCEL_BIAS = slice(12, 15)  # dba, FRD, m/s²
POS_N, POS_E, POS_D = range(POS.start, POS.stop)
VEL_N, VEL_E, VEL_D = range(VEL.start, VEL.stop)
ATT_N, ATT_E, ATT_D = range(ATT.start, ATT.stop)  # ATT_D: rotation about down = yaw error

NED_N, NED_E, NED_D = range(3)  # components of an NED vector

_US = 1_000_000  # µs per s
_NEVER_US = -(2**62)  # "not yet" time stamp
_BUFFER_RATE_MAX_HZ = 1000.0  # the delay buffer covers EKF_GPS_DELAY at IMU rates up to this
_BUFFER_MARGIN = 4  # extra buffer entries beyond the delay
_DT_MAX_S = 0.1  # a longer IMU gap is propagated as this (the filter does not extrapolate blind)
_FAKE_POS_PERIOD_US = 100_000  # fake-position fusion at 10 Hz (PX4's rate)
_I3 = np.eye(3)

_GRAVITY_NED_M_S2 = np.array([0.0, 0.0, atmosphere.GRAVITY_M_S2])


class ReferenceEstimator:
    """The numpy Estimator before the numba kernels (autopilot/estimation/eskf.py at 842507f), verbatim."""

    def __init__(self, n: int, config: EstimatorConfig) -> None:
        if n < 1:
            raise ValueError(f"Estimator needs n >= 1 vehicles, not {n}")
        self.n = n
        # nominal state
        self._pos = np.zeros((n, 3))
        self._vel = np.zeros((n, 3))
        self._q = np.zeros((n, 4))
        self._q[:, 0] = 1.0
        self._bg = np.zeros((n, 3))
        self._ba = np.zeros((n, 3))
        # covariance and propagation work buffers (P is updated in place, never rebound)
        self._P = np.zeros((n, ERROR_STATE_DIM, ERROR_STATE_DIM))
        self._P_diag = self._P.reshape(n, ERROR_STATE_DIM**2)[:, :: ERROR_STATE_DIM + 1]
        assert np.shares_memory(self._P_diag, self._P)
        self._F = np.tile(np.eye(ERROR_STATE_DIM), (n, 1, 1))
        self._FT = self._F.transpose(0, 2, 1)
        self._tmp = np.empty_like(self._P)
        self._dt_in_F = math.nan
        self._buf_t = np.zeros(0, np.int64)  # sized by the config setter
        self._buf_pos = self._buf_vel = np.zeros((0, n, 3))
        self._buf_head = 0
        self.config = config  # derives the constants below (and again on every later assignment)
        self._P_diag[:] = self._p0_diag
        # time and last inputs
        self._t_us: int | None = None
        self._accel_frd = np.zeros((n, 3))
        self._gyro_frd = np.zeros((n, 3))
        self._have_imu = False
        self._acc_ned = np.zeros((n, 3))
        # alignment
        self._aligned = np.zeros(n, bool)
        self._yaw_aligned = np.zeros(n, bool)
        self._t_aligned = np.full(n, _NEVER_US, np.int64)
        # delay buffer holds (state − cumulative correction): see the module docstring
        self._corr_pos = np.zeros((n, 3))
        self._corr_vel = np.zeros((n, 3))
        # origin and baro reference
        self._origin_set = np.zeros(n, bool)
        self._origin_lat = np.full(n, np.nan)
        self._origin_lon = np.full(n, np.nan)
        self._origin_alt = np.full(n, np.nan)
        self._r_north = np.full(n, np.nan)
        self._r_east = np.full(n, np.nan)
        self._sum_lat = np.zeros(n)
        self._sum_lon = np.zeros(n)
        self._sum_alt = np.zeros(n)
        self._n_fixes = np.zeros(n, np.int64)
        self._sum_baro = np.zeros(n)
        self._n_baro = np.zeros(n, np.int64)
        self._baro_ref_m = np.full(n, np.nan)
        # aiding bookkeeping (µs)
        self._t_pos_fused = np.full(n, _NEVER_US, np.int64)
        self._t_vel_fused = np.full(n, _NEVER_US, np.int64)
        self._t_hdg_fused = np.full(n, _NEVER_US, np.int64)
        self._t_baro_fused = np.full(n, _NEVER_US, np.int64)
        self._t_fake_us = _NEVER_US
        self._pos_last_aided = np.zeros((n, 3))
        self._last_gps_us: int | None = None
        self._last_mag_us: int | None = None
        self._last_baro_us: int | None = None
        # diagnostics of the last fusion of each kind (NaN where not fused)
        self.gps_vel_innov_m_s = np.full((n, 3), np.nan)
        self.gps_pos_innov_m = np.full((n, 3), np.nan)
        self.gps_vel_nis = np.full(n, np.nan)
        self.gps_pos_h_nis = np.full(n, np.nan)
        self.gps_accepted = np.zeros(n, bool)
        self.hdg_innov_rad = np.full(n, np.nan)
        self.baro_innov_m = np.full(n, np.nan)

    # ------------------------------------------------------------------ configuration
    @property
    def config(self) -> EstimatorConfig:
        """The configuration; assigning a new one (e.g. after PARAM_SET) takes effect at once."""
        return self._config

    @config.setter
    def config(self, c: EstimatorConfig) -> None:
        self._config = c
        q_rate = np.zeros(ERROR_STATE_DIM)
        q_rate[VEL] = c.accel_noise_m_s2_rthz**2
        q_rate[ATT] = c.gyro_noise_rad_s_rthz**2
        q_rate[GYRO_BIAS] = c.gyro_bias_rw_rad_s2_rthz**2
        q_rate[ACCEL_BIAS] = c.accel_bias_rw_m_s3_rthz**2
        self._q_rate = q_rate  # variance per second of each error state
        self._p0_diag = np.zeros(ERROR_STATE_DIM)
        self._p0_diag[POS] = c.init_pos_m**2
        self._p0_diag[VEL] = c.init_vel_m_s**2
        self._p0_diag[ATT] = c.init_tilt_rad**2
        self._p0_diag[GYRO_BIAS] = c.gyro_bias_init_rad_s**2
        self._p0_diag[ACCEL_BIAS] = c.accel_bias_init_m_s2**2
        self._delay_us = int(round(c.gps_delay_s * _US))
        length = int(math.ceil(c.gps_delay_s * _BUFFER_RATE_MAX_HZ)) + _BUFFER_MARGIN
        if length > self._buf_t.shape[0]:  # grow (history lost: fixes wait until it refills)
            self._buf_t = np.full(length, _NEVER_US, np.int64)
            self._buf_pos = np.zeros((length, self.n, 3))
            self._buf_vel = np.zeros((length, self.n, 3))
            self._buf_head = 0
        self._aid_tout_us = int(round(c.aid_timeout_s * _US))
        self._reset_tout_us = int(round(c.reset_timeout_s * _US))
        # gates (chi-square thresholds on the normalised innovation squared)
        self._gate_vel = chi2_gate(c.gps_vel_gate_sd, 3)
        self._gate_pos_h = chi2_gate(c.gps_pos_gate_sd, 2)
        self._gate_pos_v = c.gps_pos_gate_sd**2
        self._gate_baro = c.baro_gate_sd**2
        self._gate_hdg = c.hdg_gate_sd**2

    # ------------------------------------------------------------------ properties
    @property
    def origin_set(self) -> np.ndarray:
        """``(N,)`` bool: the NED origin (and baro reference) has been set from GPS."""
        return self._origin_set.copy()

    @property
    def origin_lat_deg(self) -> np.ndarray:
        """``(N,)`` origin latitude in deg (NaN until set)."""
        return self._origin_lat.copy()

    @property
    def origin_lon_deg(self) -> np.ndarray:
        """``(N,)`` origin longitude in deg (NaN until set)."""
        return self._origin_lon.copy()

    @property
    def origin_alt_m(self) -> np.ndarray:
        """``(N,)`` origin altitude AMSL in m (NaN until set)."""
        return self._origin_alt.copy()

    @property
    def baro_ref_alt_m(self) -> np.ndarray:
        """``(N,)`` baro pressure altitude (m AMSL, ISA) that reads as height 0 (NaN until set)."""
        return self._baro_ref_m.copy()

    @property
    def covariance(self) -> np.ndarray:
        """``(N, 15, 15)`` error-state covariance (a copy); layout :data:`POS` … :data:`ACCEL_BIAS`."""
        return self._P.copy()

    @property
    def accel_bias_frd_m_s2(self) -> np.ndarray:
        """``(N, 3)`` estimated accelerometer bias, FRD, m/s²."""
        return self._ba.copy()

    def geo_origin(self, i: int = 0) -> GeoOrigin | None:
        """Vehicle ``i``'s NED origin as a :class:`mav6.geo.GeoOrigin`, or None before it is set."""
        if not self._origin_set[i]:
            return None
        return GeoOrigin(float(self._origin_lat[i]), float(self._origin_lon[i]), float(self._origin_alt[i]))

    # ------------------------------------------------------------------ predict
    def predict(self, imu: ImuSample) -> None:
        """Propagate nominal state and covariance to ``imu.time_us`` with the IMU as input.

        ``dt`` is the difference of successive ``time_us`` (the first sample only
        sets the clock; a non-increasing time is ignored; a gap is capped at 0.1 s).
        """
        np.copyto(self._accel_frd, imu.accel_frd_m_s2)
        np.copyto(self._gyro_frd, imu.gyro_frd_rad_s)
        self._have_imu = True
        t = int(imu.time_us)
        if self._t_us is None:
            self._t_us = t
            return
        dt = (t - self._t_us) * 1e-6
        if dt <= 0.0:
            return
        dt = min(dt, _DT_MAX_S)
        self._t_us = t

        rot = quat_to_dcm(self._q)
        accel_b = self._accel_frd - self._ba
        f_ned = np.matmul(rot, accel_b[:, :, None])[:, :, 0]
        acc = np.add(f_ned, _GRAVITY_NED_M_S2, out=self._acc_ned)
        # nominal state
        self._pos += dt * (self._vel + (0.5 * dt) * acc)
        self._vel += dt * acc
        q = kernels.quat_mul(self._q, kernels.quat_exp(dt * (self._gyro_frd - self._bg)))
        q /= np.sqrt(np.einsum("ni,ni->n", q, q))[:, None]
        self._q = q
        # error-state transition F = I + G dt, G: dp/dv = I, dv/dθ = −[f]ₓ, dv/dba = dθ/dbg = −R
        # (two dense batched 15×15 products: a block-sparse product needs more numpy calls
        # and measured slower at N = 1 and at N = 1000)
        F = self._F
        if dt != self._dt_in_F:
            F[:, POS, VEL] = dt * _I3
            self._dt_in_F = dt
        kernels.skew_scaled(f_ned, -dt, out=F[:, VEL, ATT])
        np.multiply(rot, -dt, out=F[:, VEL, ACCEL_BIAS])
        F[:, ATT, GYRO_BIAS] = F[:, VEL, ACCEL_BIAS]
        np.matmul(F, self._P, out=self._tmp)
        np.matmul(self._tmp, self._FT, out=self._P)
        self._P_diag += self._q_rate * dt
        # delay buffer
        h = self._buf_head
        self._buf_t[h] = t
        np.subtract(self._pos, self._corr_pos, out=self._buf_pos[h])
        np.subtract(self._vel, self._corr_vel, out=self._buf_vel[h])
        self._buf_head = (h + 1) % self._buf_t.shape[0]

        if t - self._t_fake_us >= _FAKE_POS_PERIOD_US:
            self._t_fake_us = t
            self._fuse_fake_position(t)

    # ------------------------------------------------------------------ magnetometer
    def fuse_mag(self, mag: MagSample) -> None:
        """Align (first call after an IMU sample) or fuse magnetic heading (see module docstring)."""
        t = int(mag.time_us)
        if t == self._last_mag_us:
            return
        self._last_mag_us = t
        c = self.config
        m_frd = np.asarray(mag.field_frd_gauss, dtype=float)
        finite = np.all(np.isfinite(m_frd), axis=1)
        m_frd = np.where(finite[:, None], m_frd, 0.0)

        new = ~self._aligned & finite
        if new.any() and self._have_imu:
            self._align(new, m_frd)

        m_ned = np.matmul(quat_to_dcm(self._q), m_frd[:, :, None])[:, :, 0]
        h2 = m_ned[:, NED_N] ** 2 + m_ned[:, NED_E] ** 2
        usable = finite & self._aligned & (h2 > (10.0 * c.mag_noise_gauss) ** 2)
        h2 = np.where(usable, h2, 1.0)
        innov = np.where(usable, wrap_pi(c.mag_decl_rad - np.arctan2(m_ned[:, NED_E], m_ned[:, NED_N])), 0.0)
        r_var = self._heading_variance(m_ned, h2)

        P = self._P
        tilt_var = P[:, ATT_N, ATT_N] + P[:, ATT_E, ATT_E]
        tilt_ok = tilt_var <= c.tilt_align_rad**2
        nis = innov**2 / (P[:, ATT_D, ATT_D] + r_var)
        accept = usable & self._yaw_aligned & (nis <= self._gate_hdg)
        stale = (t - self._t_hdg_fused) > self._reset_tout_us
        reset = usable & tilt_ok & (~self._yaw_aligned | (stale & ~accept))

        dx = np.zeros((self.n, ERROR_STATE_DIM))
        self._scalar_update(ATT_D, innov, r_var, accept, dx)
        if reset.any():
            dx[:, ATT_D] = np.where(reset, innov, dx[:, ATT_D])
            self._reset_block(slice(ATT_D, ATT_D + 1), reset, r_var[:, None])
            self._yaw_aligned |= reset
        self._inject(dx)
        self._t_hdg_fused = np.where(accept | reset, t, self._t_hdg_fused)
        self.hdg_innov_rad = np.where(usable, innov, np.nan)

    def _heading_variance(self, m_ned: np.ndarray, h2: np.ndarray) -> np.ndarray:
        """Variance (rad²) of the measured azimuth: field noise across the horizontal field,
        plus what the tilt uncertainty puts into it (d azimuth / d dθ_N,E = −m_N,E·m_D / h²)."""
        P = self._P
        k = -m_ned[:, NED_D] / h2
        hn, he = k * m_ned[:, NED_N], k * m_ned[:, NED_E]
        tilt_part = hn * hn * P[:, ATT_N, ATT_N] + 2 * hn * he * P[:, ATT_N, ATT_E] + he * he * P[:, ATT_E, ATT_E]
        return self.config.mag_noise_gauss**2 / h2 + tilt_part

    def _align(self, mask: np.ndarray, m_frd: np.ndarray) -> None:
        """Level from the last accel sample and take yaw from the field, for vehicles in ``mask``."""
        c = self.config
        f = self._accel_frd
        roll = np.arctan2(-f[:, 1], -f[:, 2])
        pitch = np.arctan2(f[:, 0], np.hypot(f[:, 1], f[:, 2]))
        h = np.einsum("nij,nj->ni", dcm_from_euler(roll, pitch, np.zeros(self.n)), m_frd)
        yaw = c.mag_decl_rad - np.arctan2(h[:, 1], h[:, 0])
        q = quat_from_euler(roll, pitch, yaw)
        self._start(mask, q, np.full(self.n, c.init_tilt_rad), None)
        # yaw from the field: its variance is the heading-measurement variance
        m_ned = np.einsum("nij,nj->ni", quat_to_dcm(self._q), m_frd)
        h2 = np.maximum(m_ned[:, NED_N] ** 2 + m_ned[:, NED_E] ** 2, 1e-12)
        yaw_var = self._heading_variance(m_ned, h2)
        self._P[:, ATT_D, ATT_D] = np.where(mask, yaw_var, self._P[:, ATT_D, ATT_D])
        self._yaw_aligned |= mask & (c.init_tilt_rad <= c.tilt_align_rad)

    def reset_attitude(self, q_ned_frd, tilt_sigma_rad: float = 0.5, yaw_sigma_rad: float = math.pi) -> None:
        """Set the attitude of every vehicle (e.g. a deliberately wrong one, for tests).

        Parameters
        ----------
        q_ned_frd : array_like, (4,) or (N, 4)
            New attitude, body FRD → NED.
        tilt_sigma_rad, yaw_sigma_rad : float
            1-sigma uncertainty given to roll/pitch and to yaw (defaults: unknown).
            If the tilt sigma exceeds ``EKF_TILT_ALIGN`` the yaw is re-aligned to the
            magnetometer once the tilt has converged.
        """
        q = np.broadcast_to(np.asarray(q_ned_frd, dtype=float), (self.n, 4))
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        mask = np.ones(self.n, bool)
        self._start(mask, q, np.full(self.n, tilt_sigma_rad), np.full(self.n, yaw_sigma_rad))
        self._yaw_aligned[:] = tilt_sigma_rad <= self.config.tilt_align_rad

    def _start(self, mask: np.ndarray, q: np.ndarray, tilt_sigma: np.ndarray, yaw_sigma) -> None:
        """Set the attitude of vehicles in ``mask``; a vehicle not yet aligned also gets its
        position, velocity and covariance (re)initialised."""
        fresh = mask & ~self._aligned
        self._q = np.where(mask[:, None], q, self._q)
        p0 = np.where(fresh[:, None, None], np.diag(self._p0_diag), self._P)
        p0[:, ATT, :] = np.where(mask[:, None, None], 0.0, p0[:, ATT, :])
        p0[:, :, ATT] = np.where(mask[:, None, None], 0.0, p0[:, :, ATT])
        p0[:, ATT_N, ATT_N] = np.where(mask, tilt_sigma**2, p0[:, ATT_N, ATT_N])
        p0[:, ATT_E, ATT_E] = np.where(mask, tilt_sigma**2, p0[:, ATT_E, ATT_E])
        if yaw_sigma is not None:
            p0[:, ATT_D, ATT_D] = np.where(mask, yaw_sigma**2, p0[:, ATT_D, ATT_D])
        self._P[:] = p0
        for arr in (self._pos, self._vel, self._pos_last_aided):
            arr[fresh] = 0.0
        t = self._t_us if self._t_us is not None else _NEVER_US + 1
        self._t_aligned = np.where(fresh, t, self._t_aligned)
        self._aligned |= mask

    # ------------------------------------------------------------------ barometer
    def fuse_baro(self, baro: BaroSample) -> None:
        """Fuse baro height ``−pos_d = alt(p) − ref`` (ISA pressure altitude; not delayed)."""
        t = int(baro.time_us)
        if t == self._last_baro_us:
            return
        self._last_baro_us = t
        alt = atmosphere.altitude_m(np.asarray(baro.pressure_hpa, dtype=float))
        finite = np.isfinite(alt)
        alt = np.where(finite, alt, 0.0)
        # reference window: the baro samples while the GPS origin window is open
        window = finite & ~self._origin_set & (self._n_fixes > 0)
        self._sum_baro += np.where(window, alt, 0.0)
        self._n_baro += window
        late = self._origin_set & np.isnan(self._baro_ref_m) & finite  # no baro during the window
        self._baro_ref_m = np.where(late, alt + self._pos[:, NED_D], self._baro_ref_m)

        usable = finite & self._aligned & self._origin_set & np.isfinite(self._baro_ref_m)
        z_down = -(alt - np.where(usable, self._baro_ref_m, 0.0))
        innov = np.where(usable, z_down - self._pos[:, NED_D], 0.0)
        r_var = self.config.baro_noise_m**2
        accept = usable & (innov**2 <= self._gate_baro * (self._P[:, POS_D, POS_D] + r_var))
        dx = np.zeros((self.n, ERROR_STATE_DIM))
        self._scalar_update(POS_D, innov, r_var, accept, dx)
        self._inject(dx)
        self._t_baro_fused = np.where(accept, t, self._t_baro_fused)
        self.baro_innov_m = np.where(usable, innov, np.nan)

    # ------------------------------------------------------------------ GPS
    def fuse_gps(self, gps: GpsSample) -> None:
        """Fuse a (delayed) GPS fix: velocity always when good, position once the origin is set."""
        t = int(gps.time_us)
        if t == self._last_gps_us:
            return
        self._last_gps_us = t
        c = self.config
        lat = np.asarray(gps.lat_deg, dtype=float)
        lon = np.asarray(gps.lon_deg, dtype=float)
        alt = np.asarray(gps.alt_amsl_m, dtype=float)
        vel = np.asarray(gps.vel_ned_m_s, dtype=float)
        eph = np.asarray(gps.eph_m, dtype=float)
        epv = np.asarray(gps.epv_m, dtype=float)
        good = (
            (np.asarray(gps.fix_type) >= 3)
            & (np.asarray(gps.satellites) >= c.gps_req_nsats)
            & ~(eph > c.gps_req_eph_m)  # NaN eph (unknown) passes
            & np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
            & np.all(np.isfinite(vel), axis=1)
        )
        new_origin = self._accumulate_origin(good, lat, lon, alt)

        t_meas = t - self._delay_us
        slot = int(np.argmin(np.abs(self._buf_t - t_meas)))
        slot_t = int(self._buf_t[slot])
        valid = good & self._aligned & (slot_t >= self._t_aligned) & (t_meas >= self._t_aligned)
        pos_then = self._buf_pos[slot] + self._corr_pos
        vel_then = self._buf_vel[slot] + self._corr_vel

        # velocity
        y_vel = np.where(valid[:, None], vel - vel_then, 0.0)
        r_vel = np.full((self.n, 3), c.gps_vel_noise_m_s**2)
        reset_vel = valid & ((t - self._t_vel_fused) > self._reset_tout_us)
        fuse_vel = valid & ~reset_vel
        nis_vel = self._nis(VEL, y_vel, r_vel)
        acc_vel = fuse_vel & (nis_vel <= self._gate_vel)
        # position
        has_pos = valid & self._origin_set
        p_meas = kernels.lla_to_ned(self._origin_lat, self._origin_lon, self._origin_alt,
                                    self._r_north, self._r_east, lat, lon, alt)
        y_pos = np.where(has_pos[:, None], p_meas - pos_then, 0.0)
        sig_h = np.fmax(c.gps_pos_noise_m, eph)
        sig_v = np.fmax(c.gps_alt_noise_m, epv)
        r_pos = np.stack((sig_h**2, sig_h**2, sig_v**2), axis=1)
        reset_pos = has_pos & (new_origin | ((t - self._t_pos_fused) > self._reset_tout_us))
        fuse_pos = has_pos & ~reset_pos
        nis_pos_h = self._nis(slice(POS_N, POS_E + 1), y_pos[:, NED_N:NED_E + 1], r_pos[:, NED_N:NED_E + 1])
        acc_pos_h = fuse_pos & (nis_pos_h <= self._gate_pos_h)
        acc_pos_v = fuse_pos & (y_pos[:, NED_D] ** 2 <= self._gate_pos_v * (self._P[:, POS_D, POS_D] + r_pos[:, NED_D]))

        self._inhibit_unaligned()
        dx = np.zeros((self.n, ERROR_STATE_DIM))
        for axis in range(3):
            self._scalar_update(VEL.start + axis, y_vel[:, axis], r_vel[:, axis], acc_vel, dx)
        for axis, accept in ((NED_N, acc_pos_h), (NED_E, acc_pos_h), (NED_D, acc_pos_v)):
            self._scalar_update(POS.start + axis, y_pos[:, axis], r_pos[:, axis], accept, dx)
        if reset_vel.any():
            dx[:, VEL] = np.where(reset_vel[:, None], y_vel, dx[:, VEL])
            self._reset_block(VEL, reset_vel, r_vel)
        if reset_pos.any():
            dx[:, POS] = np.where(reset_pos[:, None], y_pos, dx[:, POS])
            self._reset_block(POS, reset_pos, r_pos)
        self._inject(dx)
        self._symmetrize()

        vel_aided = acc_vel | reset_vel
        pos_aided = acc_pos_h | reset_pos
        self._t_vel_fused = np.where(vel_aided, t, self._t_vel_fused)
        self._t_pos_fused = np.where(pos_aided, t, self._t_pos_fused)
        self._pos_last_aided = np.where(pos_aided[:, None], self._pos, self._pos_last_aided)
        self.gps_vel_innov_m_s = np.where(valid[:, None], y_vel, np.nan)
        self.gps_pos_innov_m = np.where(has_pos[:, None], y_pos, np.nan)
        self.gps_vel_nis = np.where(fuse_vel, nis_vel, np.nan)
        self.gps_pos_h_nis = np.where(fuse_pos, nis_pos_h, np.nan)
        self.gps_accepted = acc_vel & (acc_pos_h | ~fuse_pos)

    def _accumulate_origin(self, good, lat, lon, alt) -> np.ndarray:
        """Average good fixes into the origin; return the ``(N,)`` mask of origins set now."""
        take = good & ~self._origin_set
        if not take.any():
            return np.zeros(self.n, bool)
        self._sum_lat += np.where(take, lat, 0.0)
        self._sum_lon += np.where(take, lon, 0.0)
        self._sum_alt += np.where(take, alt, 0.0)
        self._n_fixes += take
        done = take & (self._n_fixes >= self.config.origin_fixes)
        if done.any():
            k = np.maximum(self._n_fixes, 1)
            self._origin_lat = np.where(done, self._sum_lat / k, self._origin_lat)
            self._origin_lon = np.where(done, self._sum_lon / k, self._origin_lon)
            self._origin_alt = np.where(done, self._sum_alt / k, self._origin_alt)
            r_n, r_e = kernels.geo_radii_m(np.where(done, self._origin_lat, 0.0))
            self._r_north = np.where(done, r_n, self._r_north)
            self._r_east = np.where(done, r_e, self._r_east)
            have_baro = done & (self._n_baro > 0)
            self._baro_ref_m = np.where(have_baro, self._sum_baro / np.maximum(self._n_baro, 1), self._baro_ref_m)
            self._origin_set |= done
        return done

    # ------------------------------------------------------------------ fake position
    def _fuse_fake_position(self, t: int) -> None:
        """Hold the last aided position with ``EKF_NOAID_NOISE`` where nothing aids position."""
        c = self.config
        no_h = self._aligned & ((t - self._t_pos_fused) > self._aid_tout_us)
        if not no_h.any():
            return
        no_v = no_h & ((t - self._t_baro_fused) > self._aid_tout_us)
        innov = self._pos_last_aided - self._pos
        r_var = c.noaid_noise_m**2
        self._inhibit_unaligned()
        dx = np.zeros((self.n, ERROR_STATE_DIM))
        for axis, mask in ((NED_N, no_h), (NED_E, no_h), (NED_D, no_v)):
            self._scalar_update(POS.start + axis, innov[:, axis], r_var, mask, dx)
        self._inject(dx)

    # ------------------------------------------------------------------ update kernels
    def _inhibit_unaligned(self) -> None:
        """Keep aiding updates off states that are not yet aligned, by decorrelating them
        (their variance stays): yaw (``dθ_D``) until it is aligned to the magnetometer,
        and the accel bias until the tilt is aligned. With a large tilt error the wrong
        horizontal specific force would otherwise make yaw look observable from GPS
        velocity, and in hover a tilt error would be learnt partly as accel bias (the two
        look alike); PX4 inhibits the same states."""
        P = self._P
        tilt_var = P[:, ATT_N, ATT_N] + P[:, ATT_E, ATT_E]
        self._decorrelate(ACCEL_BIAS, self._aligned & (tilt_var > self.config.tilt_align_rad**2))
        self._decorrelate(slice(ATT_D, ATT_D + 1), self._aligned & ~self._yaw_aligned)

    def _decorrelate(self, block: slice, mask: np.ndarray) -> None:
        """Zero the covariances of error states ``block`` with all others (variances kept)."""
        if not mask.any():
            return
        P = self._P
        var = P[:, block, block].copy()
        keep = (~mask).astype(float)[:, None, None]
        P[:, block, :] *= keep
        P[:, :, block] *= keep
        P[:, block, block] = np.where(mask[:, None, None], var, P[:, block, block])

    def _nis(self, block: slice, innov: np.ndarray, r_var: np.ndarray) -> np.ndarray:
        """Normalised innovation squared ``yᵀ S⁻¹ y`` of a unit-``H`` block; ``(N,)``."""
        s = self._P[:, block, block].copy()
        s += r_var[:, :, None] * np.eye(r_var.shape[1])
        return np.einsum("ni,ni->n", innov, np.linalg.solve(s, innov[:, :, None])[:, :, 0])

    def _scalar_update(self, idx: int, innov, r_var, mask: np.ndarray, dx: np.ndarray) -> None:
        """Sequential scalar Kalman update with ``H = e_idx`` for vehicles in ``mask``.

        ``innov`` ``(N,)`` is ``z − h(nominal)``; ``dx`` ``(N, 15)`` is the error
        accumulated by earlier updates of the same call (updated in place).
        """
        P = self._P
        resid = innov - dx[:, idx]
        col = P[:, :, idx].copy()  # P Hᵀ
        w = mask / (col[:, idx] + r_var)  # 1/S, 0 where not fused
        dx += col * (w * resid)[:, None]
        # P −= K S Kᵀ = c cᵀ / S: symmetric to the last bit when P is
        P -= (col * w[:, None])[:, :, None] * col[:, None, :]

    def _reset_block(self, block: slice, mask: np.ndarray, var: np.ndarray) -> None:
        """Decorrelate error states ``block`` of vehicles in ``mask`` and set their variance ``var``."""
        P = self._P
        keep = (~mask).astype(float)[:, None, None]
        P[:, block, :] *= keep
        P[:, :, block] *= keep
        width = block.stop - block.start
        P[:, block, block] += (mask[:, None] * var)[:, :, None] * np.eye(width)

    def _inject(self, dx: np.ndarray) -> None:
        """Add the error-state estimate ``dx`` ``(N, 15)`` to the nominal state."""
        self._pos += dx[:, POS]
        self._vel += dx[:, VEL]
        self._corr_pos += dx[:, POS]
        self._corr_vel += dx[:, VEL]
        q = kernels.quat_mul(kernels.quat_exp(dx[:, ATT]), self._q)
        q /= np.sqrt(np.einsum("ni,ni->n", q, q))[:, None]
        self._q = q
        self._bg += dx[:, GYRO_BIAS]
        self._ba += dx[:, ACCEL_BIAS]

    def _symmetrize(self) -> None:
        """Remove the rounding asymmetry that propagation accumulates (called at the GPS rate)."""
        np.add(self._P, self._P.transpose(0, 2, 1), out=self._tmp)
        np.multiply(self._tmp, 0.5, out=self._P)

    # ------------------------------------------------------------------ output
    def state(self) -> EstimatedState:
        """Current estimate (copies) with health flags; see :class:`autopilot.messages.EstimatedState`."""
        c = self.config
        P_diag = self._P_diag
        t = self._t_us if self._t_us is not None else 0
        aligned = self._aligned
        tilt_sd = np.sqrt(P_diag[:, ATT_N] + P_diag[:, ATT_E])
        yaw_sd = np.sqrt(P_diag[:, ATT_D])
        vel_sd = np.sqrt(P_diag[:, VEL_N] + P_diag[:, VEL_E])
        pos_sd = np.sqrt(P_diag[:, POS_N] + P_diag[:, POS_E])
        vel_recent = (t - self._t_vel_fused) <= self._aid_tout_us
        pos_recent = (t - self._t_pos_fused) <= self._aid_tout_us
        hdg_recent = (t - self._t_hdg_fused) <= self._aid_tout_us
        q = self._q.copy()
        return EstimatedState(
            time_us=t,
            pos_ned_m=self._pos.copy(),
            vel_ned_m_s=self._vel.copy(),
            q_ned_frd=q,
            euler_rad=quat_to_euler(q),
            omega_frd_rad_s=self._gyro_frd - self._bg,
            accel_ned_m_s2=self._acc_ned.copy(),
            gyro_bias_frd_rad_s=self._bg.copy(),
            attitude_ok=aligned & (tilt_sd < c.ok_tilt_rad),
            velocity_ok=aligned & vel_recent & (vel_sd < c.ok_vel_m_s),
            position_ok=aligned & self._origin_set & pos_recent & (pos_sd < c.ok_pos_m),
            heading_ok=aligned & self._yaw_aligned & hdg_recent & (yaw_sd < c.ok_yaw_rad),
        )


# --------------------------------------------------------------------------- the comparison
TIME_SHIFT_S = 8.0  # the synthetic move (test_estimation: starts at 12 s) starts at 4 s here
MAG_HZ, BARO_HZ, GPS_HZ = 50, 50, 10


def _samples(duration_s: float, seeds: tuple[int, ...], gps_outage_s=None, outlier_at_s=None, bad_at_s=None):
    """Yield (time_us, imu, mag | None, baro | None, gps | None) of a seeded synthetic flight.

    ``bad_at_s``: from then on for 0.2 s, vehicle 0 gets a non-finite magnetometer and baro sample
    and a GPS fix with too few satellites.
    """
    n = len(seeds)
    steps = int(round(duration_s * IMU_HZ))
    delay = int(round(0.1 * IMU_HZ))
    t_all = np.arange(-delay, steps + 1) / IMU_HZ
    pos, vel, acc, rot, omega = truth_at(t_all + TIME_SHIFT_S)
    f_frd = np.einsum("kji,kj->ki", rot, acc - np.array([0.0, 0.0, G]))
    mag_frd = np.einsum("kji,j->ki", rot, FIELD_NED_GAUSS)
    alt = HOME.alt_m - pos[:, 2]
    gyro_b = np.empty((n, 3))
    accel_b = np.empty((n, 3))
    noise = np.empty((steps + 1, n, 16))
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng(seed)
        gyro_b[i] = rng.uniform(-GYRO_BIAS_MAX, GYRO_BIAS_MAX, 3)
        accel_b[i] = rng.uniform(-ACCEL_BIAS_MAX, ACCEL_BIAS_MAX, 3)
        noise[:, i] = rng.standard_normal((steps + 1, 16))
    sig_g, sig_a = GYRO_DENSITY * math.sqrt(IMU_HZ), ACCEL_DENSITY * math.sqrt(IMU_HZ)
    sig_gps = np.array([GPS_SIGMA_H_M, GPS_SIGMA_H_M, GPS_SIGMA_V_M] + [GPS_SIGMA_VEL_M_S] * 3)
    ones = np.ones(n)
    for k in range(steps + 1):
        kt, t_us, t_s = delay + k, k * 1_000_000 // IMU_HZ, k / IMU_HZ
        nz = noise[k]
        bad = bad_at_s is not None and bad_at_s <= t_s < bad_at_s + 0.2
        imu = ImuSample(t_us, f_frd[kt] + accel_b + sig_a * nz[:, 0:3], omega[kt] + gyro_b + sig_g * nz[:, 3:6])
        mag = baro = gps = None
        if k % (IMU_HZ // MAG_HZ) == 0:
            m = mag_frd[kt] + 0.005 * nz[:, 6:9]
            if bad:
                m[0, 1] = np.nan
            mag = MagSample(t_us, m)
        if k % (IMU_HZ // BARO_HZ) == 0:
            p_hpa = atmosphere.pressure_hpa(alt[kt]) + BARO_SIGMA_HPA * nz[:, 9]
            if bad:
                p_hpa[0] = np.nan
            baro = BaroSample(t_us, p_hpa, 15.0 * ones)
        out = gps_outage_s is not None and gps_outage_s[0] <= t_s < gps_outage_s[1]
        if k % (IMU_HZ // GPS_HZ) == 0 and not out:
            kd = kt - delay
            ng = nz[:, 10:16] * sig_gps
            p_fix = pos[kd] + ng[:, :3]
            if outlier_at_s is not None and k == int(round(outlier_at_s * IMU_HZ)):
                p_fix = p_fix + np.array([20.0, -20.0, 0.0])
            la, lo, al = ned_to_lla(HOME, p_fix)
            sats = 10 * np.ones(n, int)
            if bad:
                sats[0] = 4
            gps = GpsSample(t_us, la, lo, al, vel[kd] + ng[:, 3:], 3 * np.ones(n, int), sats,
                            GPS_SIGMA_H_M * ones, GPS_SIGMA_V_M * ones)
        yield t_us, imu, mag, baro, gps


def _rel(a, b) -> float:
    """max |a − b| / max |b| (0 for equal arrays, NaNs must sit at the same places)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    scale = np.max(np.abs(b)) if b.size else 0.0
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a - b), initial=0.0))


_FLOAT_FIELDS = ("pos_ned_m", "vel_ned_m_s", "q_ned_frd", "euler_rad", "omega_frd_rad_s", "accel_ned_m_s2",
                 "gyro_bias_frd_rad_s")
_FLAG_FIELDS = ("attitude_ok", "velocity_ok", "position_ok", "heading_ok")
_DIAG = ("gps_vel_innov_m_s", "gps_pos_innov_m", "gps_vel_nis", "gps_pos_h_nis", "hdg_innov_rad", "baro_innov_m")


def compare_flight(seeds, duration_s=12.0, wrong_q=None, every=5, **kw) -> dict[str, float]:
    """Run both filters on one flight; assert flags equal; return the largest relative difference per output."""
    n = len(seeds)
    config = EstimatorConfig(mag_decl_rad=DECL_RAD)
    new, ref = Estimator(n, config), ReferenceEstimator(n, config)
    worst: dict[str, float] = {}

    def book(name, a, b):
        worst[name] = max(worst.get(name, 0.0), _rel(a, b))

    flag_steps = 0
    for k, (_, imu, mag, baro, gps) in enumerate(_samples(duration_s, seeds, **kw)):
        for est in (new, ref):
            est.predict(imu)
            if mag is not None:
                est.fuse_mag(mag)
                if k == 0 and wrong_q is not None:
                    est.reset_attitude(wrong_q)
            if baro is not None:
                est.fuse_baro(baro)
            if gps is not None:
                est.fuse_gps(gps)
        s_new, s_ref = new.state(), ref.state()
        for f in _FLAG_FIELDS:
            np.testing.assert_array_equal(getattr(s_new, f), getattr(s_ref, f), err_msg=f"{f} at step {k}")
        flag_steps += int(s_ref.position_ok.any())
        np.testing.assert_array_equal(new.gps_accepted, ref.gps_accepted, err_msg=f"gps_accepted at step {k}")
        if k % every == 0 or gps is not None:
            assert s_new.time_us == s_ref.time_us
            for f in _FLOAT_FIELDS:
                book(f, getattr(s_new, f), getattr(s_ref, f))
            book("P", new.covariance, ref.covariance)
            for f in _DIAG:
                book(f, getattr(new, f), getattr(ref, f))
            for f in ("origin_lat_deg", "origin_lon_deg", "origin_alt_m", "baro_ref_alt_m", "accel_bias_frd_m_s2"):
                book(f, getattr(new, f), getattr(ref, f))
    np.testing.assert_array_equal(new._yaw_aligned, ref._yaw_aligned)
    np.testing.assert_array_equal(new._t_pos_fused, ref._t_pos_fused)
    np.testing.assert_array_equal(new._t_vel_fused, ref._t_vel_fused)
    np.testing.assert_array_equal(new._t_hdg_fused, ref._t_hdg_fused)
    np.testing.assert_array_equal(new._t_baro_fused, ref._t_baro_fused)
    assert flag_steps > 0  # the flight got far enough for position_ok
    return worst


SCENARIOS = {
    "nominal": dict(),
    "wrong_attitude": dict(wrong_q=quat_from_euler(np.array(0.4), np.array(-0.3), np.array(2.0))),
    "outage_outlier_bad": dict(gps_outage_s=(3.0, 9.0), outlier_at_s=10.5, bad_at_s=2.6),
}


@pytest.mark.parametrize("seeds", [(3,), (5, 6, 7, 8)], ids=["N=1", "N=4"])
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_compiled_estimator_matches_numpy_reference(scenario, seeds):
    worst = compare_flight(seeds, **SCENARIOS[scenario])
    print(scenario, len(seeds), {k: f"{v:.1e}" for k, v in worst.items()})
    bad = {k: v for k, v in worst.items() if not v <= RTOL}
    assert not bad, bad
