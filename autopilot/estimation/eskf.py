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
  random-walk densities²·dt on the biases. ``P ← F P Fᵀ + Q``, done blockwise
  (``F`` is identity plus three 3×3 blocks).
- **Fusion**: every measurement here has a unit row ``H`` (it picks one error
  state), so a fix is fused as sequential scalar updates (exact for the
  diagonal ``R`` used), each a column of ``P`` and a rank-1 downdate. Before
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
Speed: each public method is one compiled kernel of
:mod:`autopilot.estimation.eskf_kernels` that loops over the N vehicles (numpy's
per-call overhead dominated at N = 1, the dense batched products at N = 1000);
alignment, origin averaging and configuration stay in numpy here. :meth:`Estimator.step`
runs a tick's prediction and read-out as one call, on the state's arenas (:mod:`mav6.arena`).

Callers pass each magnetometer/baro/GPS sample once (when HIL_SENSOR's
``fields_updated`` says it is new); a repeated ``time_us`` is ignored.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.estimation import eskf_kernels
from autopilot.estimation.config import EstimatorConfig, chi2_gate
from autopilot.estimation.eskf_kernels import (  # the error-state layout (declared there, for the kernels)
    ACCEL_BIAS,
    ATT,
    ATT_D,
    ATT_E,
    ATT_N,
    ERROR_STATE_DIM,
    GYRO_BIAS,
    NED_D,
    POS,
    VEL,
)
from autopilot.messages import BaroSample, EstimatedState, GpsSample, ImuSample, MagSample
from mav6 import atmosphere
from mav6.arena import Arena
from mav6.geo import GeoOrigin, wgs84_radii_m
from mav6.quat import dcm_from_euler, quat_from_euler, quat_to_dcm

__all__ = [
    "Estimator",
    "ERROR_STATE_DIM",
    "POS",
    "VEL",
    "ATT",
    "GYRO_BIAS",
    "ACCEL_BIAS",
]

_US = 1_000_000  # µs per s
_NEVER_US = -(2**62)  # "not yet" time stamp
_BUFFER_RATE_MAX_HZ = 1000.0  # the delay buffer covers EKF_GPS_DELAY at IMU rates up to this
_BUFFER_MARGIN = 4  # extra buffer entries beyond the delay
_DT_MAX_S = 0.1  # a longer IMU gap is propagated as this (the filter does not extrapolate blind)
_FAKE_POS_PERIOD_US = 100_000  # fake-position fusion at 10 Hz (PX4's rate)

_GRAVITY_NED_M_S2 = np.array([0.0, 0.0, atmosphere.GRAVITY_M_S2])

# The estimator's clock and the scalars its tick kernel takes, in two small arrays (``Estimator.clock``,
# ``Estimator.constants``), so that a compiled caller reads and writes them as the Python methods do: the
# flight process's one call a tick (autopilot.wire_tick). The Python attributes of the same names (_t_us,
# _buf_head, ...) are properties over them; "none yet" is _NEVER_US.
(CLK_T_US, CLK_BUF_HEAD, CLK_T_FAKE_US, CLK_LAST_MAG_US, CLK_LAST_BARO_US, CLK_HAVE_IMU, CLK_AID_TOUT_US,
 CLK_RESET_TOUT_US, CLOCK_SIZE) = range(9)
CON_GRAVITY_D, CON_NOAID_VAR, CON_TILT_ALIGN_VAR, CONSTANTS_SIZE = range(4)
STATE_FLOATS = 22  # an estimate's float fields but its time (_state_arrays), per vehicle
STATE_BOOLS = 4


def _state_arrays(n: int) -> tuple[np.ndarray, ...]:
    """New arrays for the fields of one :class:`EstimatedState` but its time, in their order: views of two
    new buffers, one float (``STATE_FLOATS * n``: pos, vel, q, euler, omega, accel, gyro bias, field after
    field) and one bool (``STATE_BOOLS * n``), each view's ``base``, which a compiled caller takes instead
    of the eleven arrays (autopilot.wire_tick)."""
    f, b = np.empty(STATE_FLOATS * n), np.empty(STATE_BOOLS * n, bool)
    return (f[:3 * n].reshape(n, 3), f[3 * n:6 * n].reshape(n, 3), f[6 * n:10 * n].reshape(n, 4),
            f[10 * n:13 * n].reshape(n, 3), f[13 * n:16 * n].reshape(n, 3), f[16 * n:19 * n].reshape(n, 3),
            f[19 * n:].reshape(n, 3), b[:n], b[n:2 * n], b[2 * n:3 * n], b[3 * n:])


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
        self._next_state: tuple[np.ndarray, ...] | None = None  # the next state()'s arrays (prepare_state)
        self._no_state = _state_arrays(n)  # what a call without the read-out passes for its arrays (never written)
        self._scratch_state = _state_arrays(n)  # the arrays of every estimate nobody keeps (prepare_state)
        # The state the tick's kernel reads and writes lives in three arenas (mav6.arena; the fields:
        # eskf_kernels.FLOAT_FIELDS, INT_FIELDS, BOOL_FIELDS): the attributes below are views into them,
        # so they are written in place and never rebound. The float arena holds the delay buffer, whose
        # length is configuration: the config setter builds it (and again when the buffer must grow).
        self._f: Arena | None = None
        self._buf_t = np.zeros(0, np.int64)  # sized by the config setter
        self.clock = np.full(CLOCK_SIZE, _NEVER_US, np.int64)  # (see CLK_*; the properties below)
        self.constants = np.zeros(CONSTANTS_SIZE)
        self._buf_head = 0
        ints = Arena(np.int64, {name: (n,) for name in eskf_kernels.INT_FIELDS})
        bools = Arena(np.bool_, {name: (n,) for name in eskf_kernels.BOOL_FIELDS})
        self._i, self._b = ints, bools
        self.config = config  # derives the constants below (and again on every later assignment)
        # nominal state (pos, vel, q, gyro and accel biases; zero but the unit quaternion)
        self._q[:, 0] = 1.0
        self._P_diag[:] = self._p0_diag  # (P is updated in place, never rebound)
        # time and last inputs (in self.clock: properties)
        self._t_us = None
        self._have_imu = False
        # alignment (self._aligned, self._yaw_aligned: the bool arena)
        self._all_aligned = False  # Python copy of _aligned.all(): the alignment path is skipped once True
        self._t_aligned = np.full(n, _NEVER_US, np.int64)
        # origin and baro reference (self._origin_set: the bool arena)
        self._all_origins_set = False  # Python copy of _origin_set.all()
        self._none_mask = np.zeros(n, bool)  # read-only "no vehicle"
        self._origin_lat = np.full(n, np.nan)
        self._origin_lon = np.full(n, np.nan)
        self._origin_alt = np.full(n, np.nan)
        self._r_north = np.full(n, np.nan)
        self._r_east = np.full(n, np.nan)
        self._sum_lat = np.zeros(n)
        self._sum_lon = np.zeros(n)
        self._sum_alt = np.zeros(n)
        # (self._n_fixes, self._n_baro: the int arena; self._sum_baro, self._baro_ref_m: the float arena)
        self._baro_ref_m[:] = np.nan
        # aiding bookkeeping (µs; self._t_*_fused: the int arena)
        ints.buffer[:] = _NEVER_US
        self._n_fixes[:] = 0
        self._n_baro[:] = 0
        self._t_fake_us = _NEVER_US
        self._last_gps_us: int | None = None
        self._last_mag_us = None
        self._last_baro_us = None
        # diagnostics of the last fusion of each kind (NaN where not fused)
        self.gps_vel_innov_m_s = np.full((n, 3), np.nan)
        self.gps_pos_innov_m = np.full((n, 3), np.nan)
        self.gps_vel_nis = np.full(n, np.nan)
        self.gps_pos_h_nis = np.full(n, np.nan)
        self.gps_accepted = np.zeros(n, bool)
        self._hdg_innov[:] = np.nan  # (the last heading and baro innovations: the float arena)
        self._baro_innov[:] = np.nan

    # ------------------------------------------------------------------ the clock (self.clock)
    def _clock_get(k: int, optional: bool = True):  # noqa: N805 - a property factory, called in the class body
        def get(self):
            v = int(self.clock[k])
            return None if optional and v == _NEVER_US else v

        def put(self, v) -> None:
            self.clock[k] = _NEVER_US if v is None else v

        return property(get, put)

    _t_us = _clock_get(CLK_T_US)  # the last IMU sample's time (None before the first)
    _buf_head = _clock_get(CLK_BUF_HEAD, optional=False)  # the delay buffer's next row
    _t_fake_us = _clock_get(CLK_T_FAKE_US, optional=False)  # the last fake-position fusion
    _last_mag_us = _clock_get(CLK_LAST_MAG_US)  # the last magnetometer / barometer sample taken
    _last_baro_us = _clock_get(CLK_LAST_BARO_US)
    _have_imu = property(lambda self: bool(self.clock[CLK_HAVE_IMU] == 1),
                         lambda self, v: self.clock.__setitem__(CLK_HAVE_IMU, 1 if v else 0))
    del _clock_get

    # ------------------------------------------------------------------ configuration
    @property
    def config(self) -> EstimatorConfig:
        """The configuration; assigning a new one (e.g. after PARAM_SET) takes effect at once."""
        return self._config

    @config.setter
    def config(self, c: EstimatorConfig) -> None:
        self._config = c
        length = int(math.ceil(c.gps_delay_s * _BUFFER_RATE_MAX_HZ)) + _BUFFER_MARGIN
        if length > self._buf_t.shape[0]:  # grow (history lost: fixes wait until it refills)
            self._buf_t = np.full(length, _NEVER_US, np.int64)
            self._float_arena(length)
            self._buf_head = 0
        q_rate = np.zeros(ERROR_STATE_DIM)
        q_rate[VEL] = c.accel_noise_m_s2_rthz**2
        q_rate[ATT] = c.gyro_noise_rad_s_rthz**2
        q_rate[GYRO_BIAS] = c.gyro_bias_rw_rad_s2_rthz**2
        q_rate[ACCEL_BIAS] = c.accel_bias_rw_m_s3_rthz**2
        self._q_rate[:] = q_rate  # variance per second of each error state
        self._p0_diag = np.zeros(ERROR_STATE_DIM)
        self._p0_diag[POS] = c.init_pos_m**2
        self._p0_diag[VEL] = c.init_vel_m_s**2
        self._p0_diag[ATT] = c.init_tilt_rad**2
        self._p0_diag[GYRO_BIAS] = c.gyro_bias_init_rad_s**2
        self._p0_diag[ACCEL_BIAS] = c.accel_bias_init_m_s2**2
        self._delay_us = int(round(c.gps_delay_s * _US))
        self._aid_tout_us = int(round(c.aid_timeout_s * _US))
        self._reset_tout_us = int(round(c.reset_timeout_s * _US))
        self.clock[CLK_AID_TOUT_US], self.clock[CLK_RESET_TOUT_US] = self._aid_tout_us, self._reset_tout_us
        # gates (chi-square thresholds on the normalised innovation squared)
        self._gate_vel = chi2_gate(c.gps_vel_gate_sd, 3)
        self._gate_pos_h = chi2_gate(c.gps_pos_gate_sd, 2)
        self._gate_pos_v = c.gps_pos_gate_sd**2
        self._gate_baro = c.baro_gate_sd**2
        self._gate_hdg = c.hdg_gate_sd**2
        # scalars and packed arrays for the kernels
        self._mag_var = c.mag_noise_gauss**2
        self._min_h2 = (10.0 * c.mag_noise_gauss) ** 2
        self._tilt_align_var = c.tilt_align_rad**2
        self._baro_var = c.baro_noise_m**2
        self._noaid_var = c.noaid_noise_m**2
        self.constants[:] = (_GRAVITY_NED_M_S2[NED_D], self._noaid_var, self._tilt_align_var)  # (CON_*)
        self._gps_cfg = np.array([c.gps_vel_noise_m_s**2, c.gps_pos_noise_m, c.gps_alt_noise_m, c.gps_req_eph_m,
                                  self._gate_vel, self._gate_pos_h, self._gate_pos_v, self._tilt_align_var])
        assert len(self._gps_cfg) == len(eskf_kernels.GPS_CFG_COLUMNS)
        self._fuse_cfg[:] = (self._mag_var, self._min_h2, c.mag_decl_rad, self._gate_hdg, self._baro_var,
                             self._gate_baro)  # (eskf_kernels.FUSE_CFG_COLUMNS)
        self._ok[:] = (c.ok_tilt_rad, c.ok_yaw_rad, c.ok_vel_m_s, c.ok_pos_m)

    def _float_arena(self, buffer_rows: int) -> None:
        """(Re)build the float arena with a delay buffer of ``buffer_rows`` rows (zero), keeping every other
        field's values; point the attributes at its views."""
        n = self.n
        shapes = {"pos": (n, 3), "vel": (n, 3), "q": (n, 4), "bg": (n, 3), "ba": (n, 3), "accel": (n, 3),
                  "gyro": (n, 3), "P": (n, ERROR_STATE_DIM, ERROR_STATE_DIM), "q_rate": (ERROR_STATE_DIM,),
                  "acc_ned": (n, 3), "corr_pos": (n, 3), "corr_vel": (n, 3), "buf_pos": (buffer_rows, n, 3),
                  "buf_vel": (buffer_rows, n, 3), "pos_last_aided": (n, 3), "ok": (4,), "mag_in": (n, 3),
                  "alt_in": (n,), "sum_baro": (n,), "baro_ref": (n,), "hdg_innov": (n,), "baro_innov": (n,),
                  "fuse_cfg": (len(eskf_kernels.FUSE_CFG_COLUMNS),)}
        arena = Arena(np.float64, {name: shapes[name] for name in eskf_kernels.FLOAT_FIELDS})
        if self._f is not None:
            for name in arena.names:
                if not name.startswith("buf_"):
                    arena[name][...] = self._f[name]
        self._f = arena
        f, i, b = arena.views, self._i.views, self._b.views
        self._pos, self._vel, self._q, self._bg, self._ba = f["pos"], f["vel"], f["q"], f["bg"], f["ba"]
        self._accel_frd, self._gyro_frd, self._P, self._q_rate = f["accel"], f["gyro"], f["P"], f["q_rate"]
        # (the delay buffer holds state − cumulative correction, corr_pos/corr_vel: see the module docstring)
        self._acc_ned, self._corr_pos, self._corr_vel = f["acc_ned"], f["corr_pos"], f["corr_vel"]
        self._buf_pos, self._buf_vel, self._pos_last_aided, self._ok = f["buf_pos"], f["buf_vel"], \
            f["pos_last_aided"], f["ok"]
        self._P_diag = self._P.reshape(n, ERROR_STATE_DIM**2)[:, :: ERROR_STATE_DIM + 1]
        assert np.shares_memory(self._P_diag, self._P)
        self._t_pos_fused, self._t_vel_fused = i["t_pos_fused"], i["t_vel_fused"]
        self._t_hdg_fused, self._t_baro_fused = i["t_hdg_fused"], i["t_baro_fused"]
        self._aligned, self._yaw_aligned, self._origin_set = b["aligned"], b["yaw_aligned"], b["origin_set"]
        self._mag_in, self._alt_in, self._fuse_cfg = f["mag_in"], f["alt_in"], f["fuse_cfg"]
        self._sum_baro, self._baro_ref_m, self._n_fixes, self._n_baro = f["sum_baro"], f["baro_ref"], \
            i["n_fixes"], i["n_baro"]
        self._hdg_innov, self._baro_innov = f["hdg_innov"], f["baro_innov"]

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
    def hdg_innov_rad(self) -> np.ndarray:
        """``(N,)`` the last magnetic heading fusion's innovation, rad (NaN where not fused)."""
        return self._hdg_innov.copy()

    @property
    def baro_innov_m(self) -> np.ndarray:
        """``(N,)`` the last baro fusion's innovation, m (NaN where not fused)."""
        return self._baro_innov.copy()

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
        self._tick(imu, eskf_kernels.PREDICT)

    def step(self, imu: ImuSample, mag: MagSample | None = None, baro: BaroSample | None = None,
             gps: GpsSample | None = None) -> EstimatedState:
        """One tick: :meth:`predict`, the fusions of the samples that came, then :meth:`state`, in one compiled
        call (``eskf_kernels.tick``) but on the ticks with a GPS fix (one in 25 at 250 Hz: its fusion is a call
        of its own) and until the heading is aligned (the alignment is Python)."""
        k = eskf_kernels
        if mag is None and baro is None and gps is None:
            return self._tick(imu, k.PREDICT | k.STATE)
        if not self._all_aligned:  # (the alignment, Python, runs before the heading's first fusion)
            self.predict(imu)
            if mag is not None:
                self.fuse_mag(mag)
            if baro is not None:
                self.fuse_baro(baro)
            if gps is not None:
                self.fuse_gps(gps)
            return self.state()
        # the magnetometer and the barometer fuse in the tick's call (the GPS, one tick in 25, apart)
        stages = k.PREDICT | (k.MAG if mag is not None and self._take_mag(mag) else 0) \
            | (k.BARO if baro is not None and self._take_baro(baro) else 0)
        if gps is None:
            return self._tick(imu, stages | k.STATE)
        self._tick(imu, stages)
        self.fuse_gps(gps)
        return self.state()

    def _take_mag(self, mag: MagSample) -> bool:
        """A new magnetometer sample into the arena ("mag_in"), for the tick's MAG stage or :meth:`fuse_mag`
        (False: already fused)."""
        t = int(mag.time_us)
        if t == self._last_mag_us:
            return False
        self._last_mag_us = t
        self._mag_in[...] = mag.field_frd_gauss  # (np.copyto is a Python-level wrapper: a call more a tick)
        return True

    def _take_baro(self, baro: BaroSample) -> bool:
        """A new barometer sample's altitude into the arena ("alt_in"), for the tick's BARO stage or
        :meth:`fuse_baro` (False: already fused)."""
        t = int(baro.time_us)
        if t == self._last_baro_us:
            return False
        self._last_baro_us = t
        # (the kernel takes the altitude; one vehicle's in Python floats: the same number, atmosphere.altitude_m_float)
        if self.n == 1:
            self._alt_in[0] = atmosphere.altitude_m_float(float(baro.pressure_hpa[0]))
        else:
            self._alt_in[...] = atmosphere.altitude_m(np.asarray(baro.pressure_hpa, dtype=float))
        return True

    def _tick(self, imu: ImuSample | None, stages: int) -> EstimatedState | None:
        """The prediction to ``imu`` (``stages & PREDICT``), the fusions of the samples :meth:`_take_mag` and
        :meth:`_take_baro` put in the arena (``& MAG``, ``& BARO``) and/or the read-out (``& STATE``), in one
        call of :func:`eskf_kernels.tick`; the read-out's estimate, or None."""
        dt, h, fake_due = 0.0, 0, False
        if imu is not None:
            self._accel_frd[...] = imu.accel_frd_m_s2
            self._gyro_frd[...] = imu.gyro_frd_rad_s
            self._have_imu = True
            t = int(imu.time_us)
            if self._t_us is None:  # the first sample only sets the clock
                self._t_us = t
                stages &= ~eskf_kernels.PREDICT
            elif t <= self._t_us:  # a non-increasing time is ignored
                stages &= ~eskf_kernels.PREDICT
            else:
                dt = min((t - self._t_us) * 1e-6, _DT_MAX_S)
                self._t_us = t
                h = self._buf_head
                self._buf_t[h] = t
                self._buf_head = (h + 1) % self._buf_t.shape[0]
                fake_due = t - self._t_fake_us >= _FAKE_POS_PERIOD_US
                if fake_due:
                    self._t_fake_us = t
        t_us = self._t_us if self._t_us is not None else 0
        out = None
        if stages & eskf_kernels.STATE:
            if self._next_state is None:
                self.prepare_state()
            arrays, self._next_state = self._next_state, None
            out = EstimatedState(t_us, *arrays)  # the field order of EstimatedState
        else:
            arrays = self._no_state
        if stages:
            # nominal state, F P Fᵀ + Q blockwise, the delay-buffer row, the fake position when due; the read-out
            f, i, b = self._f, self._i, self._b
            eskf_kernels.tick(f.buffer, f.offsets, i.buffer, i.offsets, b.buffer, b.offsets, self.n,
                              self._buf_t.shape[0], stages, _GRAVITY_NED_M_S2[NED_D], dt, h, fake_due, t_us,
                              self._aid_tout_us, self._noaid_var, self._tilt_align_var, self._last_mag_us or 0,
                              self._last_baro_us or 0, self._reset_tout_us, *arrays)
        return out

    # ------------------------------------------------------------------ magnetometer
    def fuse_mag(self, mag: MagSample) -> None:
        """Align (first call after an IMU sample) or fuse magnetic heading (see module docstring)."""
        if not self._take_mag(mag):
            return
        c = self.config
        m_frd = self._mag_in
        if not self._all_aligned:
            finite = np.all(np.isfinite(m_frd), axis=1)
            new = ~self._aligned & finite
            if new.any() and self._have_imu:
                self._align(new, np.where(finite[:, None], m_frd, 0.0))
        eskf_kernels.fuse_mag(
            m_frd, self._last_mag_us, self._P, self._pos, self._vel, self._corr_pos, self._corr_vel, self._q,
            self._bg, self._ba,
            self._aligned, self._yaw_aligned, self._t_hdg_fused, self._mag_var, self._min_h2, c.mag_decl_rad,
            self._tilt_align_var, self._gate_hdg, self._reset_tout_us, self._hdg_innov)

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
        # (once a flight: plain Python on the kernels' own definitions, register_jitable, not a kernel to compile)
        for v in np.flatnonzero(mask):
            mn, me, md = eskf_kernels.rotate(quat_to_dcm(self._q[v]), *(float(a) for a in m_frd[v]))
            h2 = max(mn * mn + me * me, 1e-12)
            self._P[v, ATT_D, ATT_D] = eskf_kernels.heading_variance(self._P[v], mn, me, md, h2, self._mag_var)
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
        self._q[:] = np.where(mask[:, None], q, self._q)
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
        self._all_aligned = bool(self._aligned.all())

    # ------------------------------------------------------------------ barometer
    def fuse_baro(self, baro: BaroSample) -> None:
        """Fuse baro height ``−pos_d = alt(p) − ref`` (ISA pressure altitude; not delayed)."""
        if not self._take_baro(baro):
            return
        # reference window: the baro samples while the GPS origin window is open
        eskf_kernels.fuse_baro(
            self._alt_in, self._last_baro_us, self._P, self._pos, self._vel, self._corr_pos, self._corr_vel,
            self._q, self._bg, self._ba,
            self._aligned, self._origin_set, self._n_fixes, self._sum_baro, self._n_baro, self._baro_ref_m,
            self._t_baro_fused, self._baro_var, self._gate_baro, self._baro_innov)

    # ------------------------------------------------------------------ GPS
    def fuse_gps(self, gps: GpsSample) -> None:
        """Fuse a (delayed) GPS fix: velocity always when good, position once the origin is set."""
        t = int(gps.time_us)
        if t == self._last_gps_us:
            return
        self._last_gps_us = t
        c = self.config
        lat = np.ascontiguousarray(gps.lat_deg, dtype=np.float64)
        lon = np.ascontiguousarray(gps.lon_deg, dtype=np.float64)
        alt = np.ascontiguousarray(gps.alt_amsl_m, dtype=np.float64)
        vel = np.ascontiguousarray(gps.vel_ned_m_s, dtype=np.float64)
        eph = np.ascontiguousarray(gps.eph_m, dtype=np.float64)
        epv = np.ascontiguousarray(gps.epv_m, dtype=np.float64)
        fix_type = np.ascontiguousarray(gps.fix_type, dtype=np.int64)
        satellites = np.ascontiguousarray(gps.satellites, dtype=np.int64)
        if self._all_origins_set:
            new_origin = self._none_mask
        else:
            good = (
                (fix_type >= 3)
                & (satellites >= c.gps_req_nsats)
                & ~(eph > c.gps_req_eph_m)  # NaN eph (unknown) passes
                & np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
                & np.all(np.isfinite(vel), axis=1)
            )  # the kernel tests the same per vehicle
            new_origin = self._accumulate_origin(good, lat, lon, alt)
            self._all_origins_set = bool(self._origin_set.all())
        n = self.n
        self.gps_vel_innov_m_s = np.empty((n, 3))
        self.gps_pos_innov_m = np.empty((n, 3))
        self.gps_vel_nis = np.empty(n)
        self.gps_pos_h_nis = np.empty(n)
        self.gps_accepted = np.empty(n, bool)
        eskf_kernels.fuse_gps(
            lat, lon, alt, vel, eph, epv, fix_type, satellites, new_origin, t, t - self._delay_us, self._buf_t,
            self._buf_pos, self._buf_vel, self._P, self._pos, self._vel, self._corr_pos, self._corr_vel, self._q,
            self._bg, self._ba, self._aligned, self._yaw_aligned, self._t_aligned, self._origin_set,
            self._origin_lat, self._origin_lon, self._origin_alt, self._r_north, self._r_east, self._t_vel_fused,
            self._t_pos_fused, self._pos_last_aided, self._gps_cfg, c.gps_req_nsats, self._reset_tout_us,
            self.gps_vel_innov_m_s, self.gps_pos_innov_m, self.gps_vel_nis, self.gps_pos_h_nis, self.gps_accepted)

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
            r_n, r_e = wgs84_radii_m(np.where(done, self._origin_lat, 0.0))
            self._r_north = np.where(done, r_n, self._r_north)
            self._r_east = np.where(done, r_e, self._r_east)
            have_baro = done & (self._n_baro > 0)
            self._baro_ref_m[:] = np.where(have_baro, self._sum_baro / np.maximum(self._n_baro, 1), self._baro_ref_m)
            self._origin_set |= done
        return done

    # ------------------------------------------------------------------ output
    def prepare_state(self, kept: bool = True) -> None:
        """Allocate the next :meth:`state`'s arrays now (the flight process: once a tick's answer is out),
        so that the tick's critical path does not. Each state() gets arrays of its own, but one prepared
        with ``kept=False``: its estimate is read in its tick and not kept past it (the pipeline's ticks
        between two decisions, whose estimates no commander sees), and it is written in the arrays of the
        last such estimate."""
        self._next_state = _state_arrays(self.n) if kept else self._scratch_state

    def state(self) -> EstimatedState:
        """Current estimate (copies) with health flags; see :class:`autopilot.messages.EstimatedState`."""
        return self._tick(None, eskf_kernels.STATE)
