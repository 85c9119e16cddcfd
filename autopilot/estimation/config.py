"""Parameters and configuration of the error-state Kalman filter.

Every tunable number of :mod:`autopilot.estimation.eskf` is declared here once
as a :class:`~autopilot.params.ParamDef` (name ``EKF_*``, unit, range) and
carried into the math as a frozen :class:`EstimatorConfig` in SI units
(angles in rad, times in s). The filter itself never reads a parameter.

Noise defaults are the datasheet figures the SITL uses (``sitl/vehicles``):
MPU-6000 gyro 0.005 °/s/√Hz and accel 400 µg/√Hz, MS5611 baro 0.012 hPa
(≈ 0.1 m at the home altitude), GPS 0.5 m horizontal, 0.8 m vertical,
0.1 m/s velocity. Densities are continuous-time: a sample at rate f carries
white noise of σ = density·√f, and the filter's process noise per step of
length dt is density²·dt.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

from autopilot.params import ParamDef

__all__ = ["ESTIMATOR_PARAMS", "EstimatorConfig", "chi2_gate"]

ESTIMATOR_PARAMS: tuple[ParamDef, ...] = (
    # --- process noise (IMU is the filter's input) ----------------------------------
    ParamDef("EKF_GYR_NOISE", 8.7e-5, 1e-6, 1e-1, "rad/s/√Hz", "Gyro white-noise density (MPU-6000: 0.005 °/s/√Hz)."),
    ParamDef("EKF_GYR_B_NOISE", 4e-5, 0.0, 1e-1, "rad/s²/√Hz", "Gyro bias random-walk density."),
    ParamDef("EKF_ACC_NOISE", 3.9e-3, 1e-5, 1.0, "m/s²/√Hz", "Accel white-noise density (MPU-6000: 400 µg/√Hz)."),
    ParamDef("EKF_ACC_B_NOISE", 1e-3, 0.0, 1.0, "m/s³/√Hz", "Accel bias random-walk density."),
    ParamDef("EKF_GYR_B_INIT", 0.01, 1e-5, 1.0, "rad/s", "Initial 1-sigma gyro bias uncertainty per axis."),
    ParamDef("EKF_ACC_B_INIT", 0.05, 1e-5, 5.0, "m/s²", "Initial 1-sigma accel bias uncertainty per axis."),
    # --- measurement noise -----------------------------------------------------------
    ParamDef("EKF_MAG_NOISE", 0.005, 1e-5, 1.0, "gauss", "Magnetometer white noise per axis (1-sigma)."),
    ParamDef("EKF_MAG_DECL", 3.0, -180.0, 180.0, "deg", "Magnetic declination at the flying site, east positive."),
    ParamDef("EKF_BARO_NOISE", 0.1, 1e-3, 20.0, "m", "Baro height noise (1-sigma); 0.012 hPa ≈ 0.1 m."),
    ParamDef("EKF_GPS_P_NOISE", 0.5, 0.01, 20.0, "m",
             "GPS horizontal position noise floor (1-sigma); the fix's eph is used when larger."),
    ParamDef("EKF_GPS_Z_NOISE", 0.8, 0.01, 20.0, "m",
             "GPS vertical position noise floor (1-sigma); the fix's epv is used when larger."),
    ParamDef("EKF_GPS_V_NOISE", 0.1, 0.01, 5.0, "m/s", "GPS velocity noise per axis (1-sigma)."),
    ParamDef("EKF_GPS_DELAY", 0.1, 0.0, 0.5, "s",
             "GPS receiver latency: a fix describes the vehicle this long before it arrives."),
    # --- innovation gates (in standard deviations, PX4 style) ----------------------------
    ParamDef("EKF_GPS_P_GATE", 5.0, 1.0, 100.0, "SD", "GPS position innovation gate."),
    ParamDef("EKF_GPS_V_GATE", 5.0, 1.0, 100.0, "SD", "GPS velocity innovation gate."),
    ParamDef("EKF_BARO_GATE", 5.0, 1.0, 100.0, "SD", "Baro height innovation gate."),
    ParamDef("EKF_HDG_GATE", 5.0, 1.0, 100.0, "SD", "Magnetic heading innovation gate."),
    # --- GPS quality and origin ---------------------------------------------------------
    ParamDef("EKF_REQ_EPH", 3.0, 0.1, 100.0, "m", "Largest eph of a fix the filter uses."),
    ParamDef("EKF_REQ_NSATS", 6, 4, 50, "", "Fewest satellites of a fix the filter uses.", kind="int"),
    ParamDef("EKF_ORIGIN_FIX", 20, 1, 1000, "", "Good fixes averaged to set the NED origin and baro reference.",
             kind="int"),
    # --- initial uncertainty and alignment ----------------------------------------------------
    ParamDef("EKF_INIT_TILT", 2.0, 0.01, 90.0, "deg", "1-sigma tilt uncertainty after levelling from the accel."),
    ParamDef("EKF_INIT_VEL", 0.5, 0.01, 100.0, "m/s", "1-sigma velocity uncertainty at start."),
    ParamDef("EKF_INIT_POS", 1.0, 0.01, 1000.0, "m", "1-sigma position uncertainty at start (before the origin)."),
    ParamDef("EKF_TILT_ALIGN", 3.0, 0.1, 45.0, "deg",
             "Tilt 1-sigma below which the yaw is aligned to the magnetometer and heading fusion starts."),
    ParamDef("EKF_NOAID_NOISE", 10.0, 0.5, 1000.0, "m",
             "1-sigma of the fake position fused at 10 Hz when nothing aids position (keeps tilt bounded)."),
    # --- timeouts ------------------------------------------------------------------------
    ParamDef("EKF_AID_TOUT", 1.0, 0.05, 60.0, "s",
             "A sensor not fused for this long no longer aids (health flag false)."),
    ParamDef("EKF_RESET_TOUT", 5.0, 0.1, 600.0, "s",
             "GPS position/velocity or mag heading rejected continuously this long: reset that state to the sensor."),
    # --- health thresholds --------------------------------------------------------------
    ParamDef("EKF_OK_TILT", 5.0, 0.1, 90.0, "deg", "attitude_ok needs the tilt 1-sigma below this."),
    ParamDef("EKF_OK_YAW", 10.0, 0.1, 180.0, "deg", "heading_ok needs the yaw 1-sigma below this."),
    ParamDef("EKF_OK_VEL", 1.0, 0.01, 100.0, "m/s", "velocity_ok needs the horizontal velocity 1-sigma below this."),
    ParamDef("EKF_OK_POS", 3.0, 0.01, 1000.0, "m", "position_ok needs the horizontal position 1-sigma below this."),
)


def chi2_gate(gate_sd: float, dof: int) -> float:
    """Chi-square threshold on the normalised innovation squared of ``dof`` components that
    has the same tail probability as a ``gate_sd``-sigma test of one Gaussian scalar."""
    tail = math.erfc(gate_sd / math.sqrt(2.0))
    return chi2_isf(tail, dof)


def chi2_survival(x: float, dof: int) -> float:
    """P(χ²_dof > x) for dof 1, 2, 3, in closed form with the standard library.

    (scipy.stats would do, but importing it costs the flight process ~40 MB and
    a second of start-up for three numbers.)"""
    if x <= 0.0:
        return 1.0
    if dof == 1:
        return math.erfc(math.sqrt(x / 2.0))
    if dof == 2:
        return math.exp(-x / 2.0)
    if dof == 3:
        return math.erfc(math.sqrt(x / 2.0)) + math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)
    raise ValueError(f"chi-square survival implemented for 1-3 degrees of freedom, not {dof}")


def chi2_isf(tail: float, dof: int) -> float:
    """The x with P(χ²_dof > x) = ``tail`` (bisection to double precision)."""
    lo, hi = 0.0, 1.0
    while chi2_survival(hi, dof) > tail:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_survival(mid, dof) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class EstimatorConfig:
    """Filter configuration in SI units (rad, s, m, gauss). Defaults = :data:`ESTIMATOR_PARAMS`."""

    gyro_noise_rad_s_rthz: float = 8.7e-5
    gyro_bias_rw_rad_s2_rthz: float = 4e-5
    accel_noise_m_s2_rthz: float = 3.9e-3
    accel_bias_rw_m_s3_rthz: float = 1e-3
    gyro_bias_init_rad_s: float = 0.01
    accel_bias_init_m_s2: float = 0.05
    mag_noise_gauss: float = 0.005
    mag_decl_rad: float = math.radians(3.0)
    baro_noise_m: float = 0.1
    gps_pos_noise_m: float = 0.5
    gps_alt_noise_m: float = 0.8
    gps_vel_noise_m_s: float = 0.1
    gps_delay_s: float = 0.1
    gps_pos_gate_sd: float = 5.0
    gps_vel_gate_sd: float = 5.0
    baro_gate_sd: float = 5.0
    hdg_gate_sd: float = 5.0
    gps_req_eph_m: float = 3.0
    gps_req_nsats: int = 6
    origin_fixes: int = 20
    init_tilt_rad: float = math.radians(2.0)
    init_vel_m_s: float = 0.5
    init_pos_m: float = 1.0
    tilt_align_rad: float = math.radians(3.0)
    noaid_noise_m: float = 10.0
    aid_timeout_s: float = 1.0
    reset_timeout_s: float = 5.0
    ok_tilt_rad: float = math.radians(5.0)
    ok_yaw_rad: float = math.radians(10.0)
    ok_vel_m_s: float = 1.0
    ok_pos_m: float = 3.0

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> EstimatorConfig:
        """Build from a name → value mapping (e.g. a ``ParamRegistry``); missing names take defaults."""
        defaults = {d.name: d.default for d in ESTIMATOR_PARAMS}

        def p(name: str) -> float:
            return float(params[name]) if name in params else float(defaults[name])

        return cls(
            gyro_noise_rad_s_rthz=p("EKF_GYR_NOISE"),
            gyro_bias_rw_rad_s2_rthz=p("EKF_GYR_B_NOISE"),
            accel_noise_m_s2_rthz=p("EKF_ACC_NOISE"),
            accel_bias_rw_m_s3_rthz=p("EKF_ACC_B_NOISE"),
            gyro_bias_init_rad_s=p("EKF_GYR_B_INIT"),
            accel_bias_init_m_s2=p("EKF_ACC_B_INIT"),
            mag_noise_gauss=p("EKF_MAG_NOISE"),
            mag_decl_rad=math.radians(p("EKF_MAG_DECL")),
            baro_noise_m=p("EKF_BARO_NOISE"),
            gps_pos_noise_m=p("EKF_GPS_P_NOISE"),
            gps_alt_noise_m=p("EKF_GPS_Z_NOISE"),
            gps_vel_noise_m_s=p("EKF_GPS_V_NOISE"),
            gps_delay_s=p("EKF_GPS_DELAY"),
            gps_pos_gate_sd=p("EKF_GPS_P_GATE"),
            gps_vel_gate_sd=p("EKF_GPS_V_GATE"),
            baro_gate_sd=p("EKF_BARO_GATE"),
            hdg_gate_sd=p("EKF_HDG_GATE"),
            gps_req_eph_m=p("EKF_REQ_EPH"),
            gps_req_nsats=int(p("EKF_REQ_NSATS")),
            origin_fixes=int(p("EKF_ORIGIN_FIX")),
            init_tilt_rad=math.radians(p("EKF_INIT_TILT")),
            init_vel_m_s=p("EKF_INIT_VEL"),
            init_pos_m=p("EKF_INIT_POS"),
            tilt_align_rad=math.radians(p("EKF_TILT_ALIGN")),
            noaid_noise_m=p("EKF_NOAID_NOISE"),
            aid_timeout_s=p("EKF_AID_TOUT"),
            reset_timeout_s=p("EKF_RESET_TOUT"),
            ok_tilt_rad=math.radians(p("EKF_OK_TILT")),
            ok_yaw_rad=math.radians(p("EKF_OK_YAW")),
            ok_vel_m_s=p("EKF_OK_VEL"),
            ok_pos_m=p("EKF_OK_POS"),
        )

    def replace(self, **changes: float) -> EstimatorConfig:
        """A copy with some fields changed (``dataclasses.replace`` with a field-name check)."""
        names = {f.name for f in fields(self)}
        unknown = set(changes) - names
        if unknown:
            raise TypeError(f"EstimatorConfig has no field(s) {sorted(unknown)}")
        values = {n: getattr(self, n) for n in names}
        values.update(changes)
        return EstimatorConfig(**values)
