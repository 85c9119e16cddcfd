"""Error-state (multiplicative) extended Kalman filter for N vehicles at once.

Design (Solà 2017, "Quaternion kinematics for the error-state Kalman
filter"; PX4 EKF2 in spirit)
--------------------------------------------------------------------------
- **Nominal state** per vehicle: ``pos_ned_m`` (3), ``vel_ned_m_s`` (3),
  ``q_ned_frd`` (4, Hamilton ``[w, x, y, z]``, body FRD → NED), gyro bias
  (3, rad/s, FRD) and accel bias (3, m/s², FRD).
- **Error state** (15): ``dp, dv`` (NED), ``dθ`` a *global* (NED-frame)
  rotation vector with ``q_true = Exp(dθ) ⊗ q``, ``dbg, dba`` (FRD). Named
  slices :data:`POS`, :data:`VEL`, :data:`ATT`, :data:`GYRO_BIAS`,
  :data:`ACCEL_BIAS`. With a global attitude error the process noise is
  diagonal and constant and ``dθ_z`` is exactly the yaw error.
- **IMU is the input** (not a measurement): ``v̇ = R(f − ba) + g``,
  ``q̇ = ½ q ⊗ (ω − bg)``. Tilt is therefore observed only through GPS
  velocity/position (and the fake position when nothing aids), never through
  the accelerometer, so manoeuvre accelerations cannot corrupt it.
  Error dynamics (first order, ``F = I + A·dt``): ``dṗ = dv``,
  ``dv̇ = −[R(f − ba)]ₓ dθ − R dba``, ``dθ̇ = −R dbg``; process noise per
  step: accel density²·dt on ``dv``, gyro density²·dt on ``dθ``, the bias
  random-walk densities²·dt on the biases. ``P ← F P Fᵀ + Q`` with two batched
  15×15 matmuls into preallocated buffers.
- **Fusion**: every measurement here has a unit row ``H`` (it picks one error
  state), so a fix is fused as sequential scalar updates (exact for the
  diagonal ``R`` used), each a few numpy calls over the whole batch. Before
  the updates each group (GPS velocity 3-D, GPS horizontal position 2-D, GPS
  height, baro height, heading) passes a chi-square gate on its normalised
  innovation squared, with the threshold that has the tail probability of an
  ``EKF_*_GATE``-sigma scalar test. After a call the accumulated error is
  injected into the nominal state and reset to zero (the reset Jacobian
  ``G ≈ I`` is neglected, as usual for small corrections).

GPS delay
---------
A fix arriving at ``time_us`` describes the vehicle at
``time_us − EKF_GPS_DELAY``. The filter keeps a ring buffer of past nominal
positions and velocities (one entry per predict). The innovation is computed
against the buffered state nearest the measurement time, so it is unbiased;
the correction is computed with the *current* covariance and applied to the
*current* state. The approximation: the error state is taken as constant
over the delay (its own dynamics are much slower than 0.1 s, and the
delayed-fix correlations dp(t−τ) ≈ dp(t), dv(t−τ) ≈ dv(t) are used). The
buffer stores ``state − C`` where ``C`` is the running sum of all
corrections and resets, so every past entry reads as if later corrections
had been applied to it too, at zero cost per fusion (otherwise the next fix
would see the uncorrected past and correct twice).

Heading
-------
Heading-only magnetometer fusion: the measured field is rotated into NED with
the current attitude and its horizontal azimuth is compared with the
declination ``EKF_MAG_DECL`` (innovation ``wrap(decl − atan2(m_E, m_N))``,
``H`` = ``dθ_z``), so the magnetometer never moves roll or pitch. The error
that a tilt error puts into that azimuth (about ``tan(inclination)`` ×
tilt) is added to the measurement variance from the current tilt covariance
(a "consider" term). Yaw is aligned to the magnetometer (a reset) once the
tilt 1-sigma is below ``EKF_TILT_ALIGN``, and again if heading innovations
are rejected for ``EKF_RESET_TOUT``.

Initialisation and origin
-------------------------
The first :meth:`Estimator.fuse_mag` after an IMU sample levels each vehicle
from that accel sample (roll, pitch from gravity) and takes yaw from the
tilt-compensated field and the declination; position and velocity start at
zero. :meth:`Estimator.reset_attitude` sets any attitude with a stated
(large by default) uncertainty, from which the filter converges through GPS
velocity (tilt) and then the magnetometer (yaw). GPS velocity is fused from
the first good fix (fix_type ≥ 3, satellites ≥ ``EKF_REQ_NSATS``, eph ≤
``EKF_REQ_EPH``); the NED origin per vehicle is the mean lat/lon/alt of the
first ``EKF_ORIGIN_FIX`` good fixes and the baro reference the mean baro
altitude over the same window; then the position is reset to the fix and GPS
position and baro are fused. While position is not aided for
``EKF_AID_TOUT`` a fake position (the last aided one) is fused at 10 Hz with
``EKF_NOAID_NOISE`` (PX4's trick to keep tilt and velocity bounded). GPS
position or velocity rejected for ``EKF_RESET_TOUT`` resets that state to the
fix. Until the tilt is aligned the accel-bias states, and until the yaw is
aligned the yaw error state, are decorrelated before every aiding update so
that GPS cannot move them (a large tilt error would otherwise be learnt as
accel bias, and yaw would look observable through the wrong specific force).

Limitations: no baro-offset state, so a GPS-vs-baro height offset (e.g. the
0.18 m 1-sigma error of the averaged origin altitude) stays in the vertical
(the baro, much the stronger, wins); no lever arm; the reset Jacobian is
neglected; the delayed-fix correction uses the current covariance.

Health flags: ``attitude_ok`` = aligned and tilt 1-sigma < ``EKF_OK_TILT``;
``heading_ok`` = yaw aligned, yaw 1-sigma < ``EKF_OK_YAW`` and heading fused
within ``EKF_AID_TOUT``; ``velocity_ok`` / ``position_ok`` = horizontal
1-sigma below ``EKF_OK_VEL`` / ``EKF_OK_POS`` and GPS velocity / position
fused within ``EKF_AID_TOUT`` (position also needs the origin).

The filter is pure: time comes from the samples' ``time_us``, parameters
from the injected :class:`~autopilot.estimation.config.EstimatorConfig`.
Callers pass each magnetometer/baro/GPS sample once (when HIL_SENSOR's
``fields_updated`` says it is new); a repeated ``time_us`` is ignored.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.estimation import kernels
from autopilot.estimation.config import EstimatorConfig, chi2_gate
from autopilot.messages import BaroSample, EstimatedState, GpsSample, ImuSample, MagSample
from mav6 import atmosphere
from mav6.geo import GeoOrigin
from mav6.quat import dcm_from_euler, quat_from_euler, quat_to_euler, wrap_pi

__all__ = [
    "Estimator",
    "ERROR_STATE_DIM",
    "POS",
    "VEL",
    "ATT",
    "GYRO_BIAS",
    "ACCEL_BIAS",
]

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


class Estimator:
    """Error-state EKF over a batch of ``n`` vehicles (see the module docstring).

    Parameters
    ----------
    n : int
        Number of vehicles (leading batch axis of every sample and output).
    config : EstimatorConfig
        Noise model, gates, timeouts (SI units).
    """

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

        rot = kernels.dcm(self._q)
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

        m_ned = np.matmul(kernels.dcm(self._q), m_frd[:, :, None])[:, :, 0]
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
        m_ned = np.einsum("nij,nj->ni", kernels.dcm(self._q), m_frd)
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
