"""Tests of the error-state EKF (autopilot.estimation) against synthetic truth.

The truth is analytic: a vehicle sits at home, then flies a minimum-jerk move
of about 22 m (peak 2.1 m/s, 0.33 m/s², tilt < 2°) while yawing 90°, with the
attitude that a multirotor needs for that acceleration (body z against the
specific force). Body rates come from a central difference of the analytic
rotation (error ~1e-9 rad/s), specific force is exact. Sensors are seeded:
white noise with the datasheet figures the estimator's defaults assume,
random constant biases, GPS delayed by 0.1 s.

Position errors are measured in the estimator's own NED frame (truth about
the origin the estimator chose); the origin's own error (the mean of 20
fixes) is tested separately against its exact expected value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from autopilot.estimation import ESTIMATOR_PARAMS, Estimator, EstimatorConfig
from autopilot.messages import BaroSample, GpsSample, ImuSample, MagSample
from autopilot.params import ParamRegistry
from mav6 import atmosphere
from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla, wgs84_radii_m
from mav6.quat import (
    quat_conjugate,
    quat_from_euler,
    quat_multiply,
    quat_to_dcm,
    quat_to_euler,
)

HOME = GeoOrigin(47.3977, 8.5456, 488.0)
FIELD_NED_GAUSS = np.array([0.2147, 0.0113, 0.4296])
DECL_RAD = math.atan2(FIELD_NED_GAUSS[1], FIELD_NED_GAUSS[0])  # 3.01°: the field's own declination
G = atmosphere.GRAVITY_M_S2
IMU_HZ, MAG_HZ, BARO_HZ, GPS_HZ = 250, 50, 50, 10
GYRO_DENSITY, ACCEL_DENSITY = 8.7e-5, 3.9e-3
MAG_SIGMA_GAUSS, BARO_SIGMA_HPA = 0.005, 0.012
GPS_SIGMA_H_M, GPS_SIGMA_V_M, GPS_SIGMA_VEL_M_S = 0.5, 0.8, 0.1
GPS_DELAY_S = 0.1
GYRO_BIAS_MAX, ACCEL_BIAS_MAX = 0.01, 0.05

MOVE_START_S, MOVE_DURATION_S = 12.0, 20.0
MOVE_NED_M = np.array([20.0, 10.0, -3.0])
MOVE_YAW_RAD = math.pi / 2


# --------------------------------------------------------------------------- truth
def _min_jerk(t: np.ndarray, t0: float, duration: float) -> tuple[np.ndarray, ...]:
    """s, ṡ, s̈ of the minimum-jerk profile 0 → 1 over [t0, t0 + duration]."""
    tau = np.clip((t - t0) / duration, 0.0, 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return s, ds, dds


def _attitude(acc_ned: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Rotation (…, 3, 3) with body z against the specific force and the given yaw."""
    z_b = np.array([0.0, 0.0, G]) - acc_ned
    z_b /= np.linalg.norm(z_b, axis=-1, keepdims=True)
    x_c = np.stack((np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)), axis=-1)
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b, axis=-1, keepdims=True)
    x_b = np.cross(y_b, z_b)
    return np.stack((x_b, y_b, z_b), axis=-1)


def truth_at(t: np.ndarray, move: bool = True):
    """Truth (pos, vel, acc NED; R body→NED; omega FRD) at times ``t`` (s)."""
    t = np.asarray(t, dtype=float)
    scale = 1.0 if move else 0.0

    def kin(tt):
        s, ds, dds = _min_jerk(tt, MOVE_START_S, MOVE_DURATION_S)
        pos = scale * s[:, None] * MOVE_NED_M
        vel = scale * ds[:, None] * MOVE_NED_M
        acc = scale * dds[:, None] * MOVE_NED_M
        yaw = 0.3 + scale * s * MOVE_YAW_RAD
        return pos, vel, acc, _attitude(acc, yaw)

    pos, vel, acc, rot = kin(t)
    h = 1e-4
    rot_dot = (kin(t + h)[3] - kin(t - h)[3]) / (2 * h)
    w = np.einsum("nji,njk->nik", rot, rot_dot)  # Rᵀ Ṙ = [ω]ₓ
    omega = 0.5 * np.stack((w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0], w[:, 1, 0] - w[:, 0, 1]), axis=-1)
    return pos, vel, acc, rot, omega


def dcm_to_quat(rot: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] of rotations (…, 3, 3) with small-to-moderate angles (w > 0)."""
    w = 0.5 * np.sqrt(np.maximum(1.0 + np.trace(rot, axis1=-2, axis2=-1), 1e-12))
    x = (rot[..., 2, 1] - rot[..., 1, 2]) / (4 * w)
    y = (rot[..., 0, 2] - rot[..., 2, 0]) / (4 * w)
    z = (rot[..., 1, 0] - rot[..., 0, 1]) / (4 * w)
    return np.stack((w, x, y, z), axis=-1)


# --------------------------------------------------------------------------- sensors + run
@dataclass
class Run:
    t_s: np.ndarray  # (K,) output times
    pos_err_m: np.ndarray  # (K, N, 3) estimate − truth
    vel_err_m_s: np.ndarray  # (K, N, 3)
    att_err_rad: np.ndarray  # (K, N) rotation angle between estimate and truth
    gyro_bias_err: np.ndarray  # (K, N, 3)
    pos_ok: np.ndarray  # (K, N)
    vel_ok: np.ndarray
    att_ok: np.ndarray
    hdg_ok: np.ndarray
    est: Estimator
    gps_t_s: np.ndarray  # (M,) arrival times of the fixes
    gps_pos_innov_m: np.ndarray  # (M, N, 3) position innovation of each fix (NaN if not formed)
    gps_vel_innov_m_s: np.ndarray  # (M, N, 3)
    gps_lla: np.ndarray  # (M, N, 3) lat deg, lon deg, alt m of each fix as sent

    def rms_pos_m(self, t_from: float) -> float:
        sel = self.t_s >= t_from
        return float(np.sqrt(np.mean(np.sum(self.pos_err_m[sel] ** 2, axis=-1))))

    def rms_att_deg(self, t_from: float) -> float:
        sel = self.t_s >= t_from
        return float(np.degrees(np.sqrt(np.mean(self.att_err_rad[sel] ** 2))))


def fly(
    duration_s: float = 40.0,
    n: int = 1,
    seeds: tuple[int, ...] | None = None,
    config: EstimatorConfig | None = None,
    move: bool = True,
    gps_delay_s: float = GPS_DELAY_S,
    gps_outage_s: tuple[float, float] | None = None,
    gps_outlier_at_s: float | None = None,
    gps_outlier_m: float = 20.0,
    wrong_attitude_q: np.ndarray | None = None,
    out_hz: int = 25,
) -> Run:
    """Fly the truth with seeded noisy sensors through an Estimator of ``n`` vehicles.

    Vehicle ``i`` uses ``seeds[i]`` (its own biases and noise), so a batch run
    and single runs with the same seeds see identical sensor data.
    """
    seeds = seeds if seeds is not None else tuple(range(n))
    assert len(seeds) == n
    config = config if config is not None else EstimatorConfig(mag_decl_rad=DECL_RAD)
    steps = int(round(duration_s * IMU_HZ))
    delay_steps = int(round(gps_delay_s * IMU_HZ))
    t_all = np.arange(-delay_steps, steps + 1) / IMU_HZ
    pos, vel, acc, rot, omega = truth_at(t_all, move)
    f_frd = np.einsum("kji,kj->ki", rot, acc - np.array([0.0, 0.0, G]))
    mag_frd = np.einsum("kji,j->ki", rot, FIELD_NED_GAUSS)
    lat, lon, alt = ned_to_lla(HOME, pos)
    k0 = delay_steps  # index of t = 0

    # per-vehicle noise, drawn per vehicle from its own seed (identical in batch and single runs)
    sig_g, sig_a = GYRO_DENSITY * math.sqrt(IMU_HZ), ACCEL_DENSITY * math.sqrt(IMU_HZ)
    gyro_b, accel_b = np.empty((n, 3)), np.empty((n, 3))
    noise_imu = np.empty((steps + 1, n, 6))
    noise_mag = np.empty((steps + 1, n, 3))
    noise_baro = np.empty((steps + 1, n))
    noise_gps = np.empty((steps + 1, n, 6))
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng(seed)
        gyro_b[i] = rng.uniform(-GYRO_BIAS_MAX, GYRO_BIAS_MAX, 3)
        accel_b[i] = rng.uniform(-ACCEL_BIAS_MAX, ACCEL_BIAS_MAX, 3)
        noise_imu[:, i] = rng.standard_normal((steps + 1, 6))
        noise_mag[:, i] = rng.standard_normal((steps + 1, 3))
        noise_baro[:, i] = rng.standard_normal(steps + 1)
        noise_gps[:, i] = rng.standard_normal((steps + 1, 6))

    est = Estimator(n, config)
    out_every = IMU_HZ // out_hz
    keys = ("t", "p", "v", "a", "bg", "pok", "vok", "aok", "hok", "gt", "gp", "gv", "gl")
    rec: dict[str, list] = {k: [] for k in keys}
    mag_every, baro_every, gps_every = IMU_HZ // MAG_HZ, IMU_HZ // BARO_HZ, IMU_HZ // GPS_HZ
    sig_gps = np.array([GPS_SIGMA_H_M, GPS_SIGMA_H_M, GPS_SIGMA_V_M] + [GPS_SIGMA_VEL_M_S] * 3)
    ones = np.ones(n)
    for k in range(steps + 1):
        kt = k0 + k
        t_us = k * 1_000_000 // IMU_HZ
        ni = noise_imu[k]
        est.predict(ImuSample(t_us, f_frd[kt] + accel_b + sig_a * ni[:, :3], omega[kt] + gyro_b + sig_g * ni[:, 3:]))
        if k % mag_every == 0:
            est.fuse_mag(MagSample(t_us, mag_frd[kt] + MAG_SIGMA_GAUSS * noise_mag[k]))
            if k == 0 and wrong_attitude_q is not None:
                est.reset_attitude(wrong_attitude_q)
        if k % baro_every == 0:
            p_hpa = atmosphere.pressure_hpa(alt[kt]) + BARO_SIGMA_HPA * noise_baro[k]
            est.fuse_baro(BaroSample(t_us, p_hpa, 15.0 * ones))
        t_s = k / IMU_HZ
        in_outage = gps_outage_s is not None and gps_outage_s[0] <= t_s < gps_outage_s[1]
        if k % gps_every == 0 and not in_outage:
            kd = kt - delay_steps
            ng = noise_gps[k] * sig_gps
            p_fix = pos[kd] + ng[:, :3]
            if gps_outlier_at_s is not None and k == int(round(gps_outlier_at_s * IMU_HZ)):
                p_fix = p_fix + np.array([gps_outlier_m, -gps_outlier_m, 0.0])
            flat, flon, falt = ned_to_lla(HOME, p_fix)
            est.fuse_gps(GpsSample(t_us, flat, flon, falt, vel[kd] + ng[:, 3:], 3 * ones.astype(int),
                                   10 * ones.astype(int), GPS_SIGMA_H_M * ones, GPS_SIGMA_V_M * ones))
            rec["gt"].append(t_s)
            rec["gl"].append(np.stack((flat, flon, falt), axis=-1))
            rec["gp"].append(est.gps_pos_innov_m.copy())
            rec["gv"].append(est.gps_vel_innov_m_s.copy())
        if k % out_every == 0:
            s = est.state()
            # the estimator's origin is its own (the mean of its first fixes): compare in home NED
            if est.origin_set.all():
                origin_home = np.stack([lla_to_ned(HOME, la, lo, al) for la, lo, al in
                                        zip(est.origin_lat_deg, est.origin_lon_deg, est.origin_alt_m, strict=True)])
            else:
                origin_home = np.zeros((n, 3))
            q_true = dcm_to_quat(rot[kt])
            dq = quat_multiply(s.q_ned_frd, quat_conjugate(q_true))
            ang = 2 * np.arctan2(np.linalg.norm(dq[:, 1:], axis=1), np.abs(dq[:, 0]))
            rec["t"].append(t_s)
            rec["p"].append(s.pos_ned_m + origin_home - pos[kt])
            rec["v"].append(s.vel_ned_m_s - vel[kt])
            rec["a"].append(ang)
            rec["bg"].append(s.gyro_bias_frd_rad_s - gyro_b)
            rec["pok"].append(s.position_ok)
            rec["vok"].append(s.velocity_ok)
            rec["aok"].append(s.attitude_ok)
            rec["hok"].append(s.heading_ok)
    arr = {k: np.array(v) for k, v in rec.items()}
    return Run(arr["t"], arr["p"], arr["v"], arr["a"], arr["bg"], arr["pok"], arr["vok"], arr["aok"],
               arr["hok"], est, arr["gt"], arr["gp"], arr["gv"],
               arr["gl"])


# --------------------------------------------------------------------------- geodesy
def test_a_batch_of_origins_has_the_radii_of_each():
    """The estimator's radii (one call for N origins) are GeoOrigin's, which the SITL uses, bit for bit."""
    lat = np.array([HOME.lat_deg, -33.9, 0.0, 71.2])
    r_n, r_e = wgs84_radii_m(lat)
    for i, la in enumerate(lat):
        assert (r_n[i], r_e[i]) == GeoOrigin(float(la), 0.0, 0.0).radii_m


def test_params_registry_and_config():
    reg = ParamRegistry(ESTIMATOR_PARAMS)
    assert all(n.startswith("EKF_") and len(n) <= 16 for n in reg)
    assert EstimatorConfig.from_params(reg.values()) == EstimatorConfig()
    reg.set("EKF_MAG_DECL", -2.0)
    reg.set("EKF_GPS_DELAY", 0.2)
    cfg = EstimatorConfig.from_params(reg.values())
    assert cfg.mag_decl_rad == pytest.approx(math.radians(-2.0)) and cfg.gps_delay_s == 0.2


# --------------------------------------------------------------------------- alignment
def test_initial_alignment_from_accel_and_mag():
    est = Estimator(1, EstimatorConfig(mag_decl_rad=DECL_RAD))
    assert not est.state().attitude_ok[0]
    q_true = quat_from_euler(0.05, -0.03, 1.2)[None]
    rot = quat_to_dcm(q_true)[0]
    est.predict(ImuSample(0, (rot.T @ [0, 0, -G])[None], np.zeros((1, 3))))
    est.fuse_mag(MagSample(0, (rot.T @ FIELD_NED_GAUSS)[None]))
    s = est.state()
    np.testing.assert_allclose(s.euler_rad, quat_to_euler(q_true), atol=1e-9)
    assert s.attitude_ok[0] and s.heading_ok[0]
    assert not s.position_ok[0] and not s.velocity_ok[0] and not est.origin_set[0]


# --------------------------------------------------------------------------- flights
@pytest.fixture(scope="module")
def nominal_flight() -> Run:
    return fly(duration_s=40.0, n=1, seeds=(7,))


def test_origin_is_where_the_vehicle_sat(nominal_flight):
    run, est = nominal_flight, nominal_flight.est
    assert est.origin_set[0]
    first = run.gps_lla[: EstimatorConfig().origin_fixes, 0]
    expected = first.mean(axis=0)
    got = (est.origin_lat_deg[0], est.origin_lon_deg[0], est.origin_alt_m[0])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    home_err = lla_to_ned(HOME, *got)
    # mean of 20 fixes: σ = 0.5/√20 = 0.11 m horizontally, 0.8/√20 = 0.18 m vertically
    assert np.hypot(home_err[0], home_err[1]) < 0.35
    assert abs(home_err[2]) < 0.55
    assert est.geo_origin(0) == GeoOrigin(*got)


def test_position_and_attitude_rms_in_the_manoeuvre(nominal_flight):
    run = nominal_flight
    t_from = MOVE_START_S - 2.0
    assert run.rms_pos_m(t_from) < 0.3
    assert run.rms_att_deg(t_from) < 1.0
    sel = run.t_s >= t_from
    assert np.sqrt(np.mean(np.sum(run.vel_err_m_s[sel] ** 2, axis=-1))) < 0.1
    assert run.pos_ok[sel].all() and run.vel_ok[sel].all() and run.att_ok[sel].all() and run.hdg_ok[sel].all()


def test_gyro_bias_is_estimated(nominal_flight):
    run = nominal_flight
    sel = run.t_s >= run.t_s[-1] - 5.0
    err = np.abs(run.gyro_bias_err[sel]).max()
    assert err < 1.5e-3, f"gyro bias error {err:.2e} rad/s (biases up to {GYRO_BIAS_MAX})"


def test_health_flags_before_origin(nominal_flight):
    run = nominal_flight
    early = run.t_s < 1.5  # the origin window is 20 fixes = 2 s
    assert not run.pos_ok[early].any()
    assert run.att_ok[early].all()


def test_converges_from_wrong_initial_attitude():
    wrong = quat_from_euler(math.radians(20.0), 0.0, 0.3 + math.radians(60.0))
    run = fly(duration_s=25.0, move=False, seeds=(3,), wrong_attitude_q=wrong)
    assert run.att_err_rad[0, 0] > math.radians(50.0)
    late = run.t_s >= 15.0
    assert np.degrees(run.att_err_rad[late]).max() < 1.0
    assert run.hdg_ok[late].all() and run.att_ok[late].all()


def _along_track_error_m(run: Run) -> np.ndarray:
    """(N,) mean along-track position error over the fast part of the move."""
    sel = (run.t_s > MOVE_START_S + 4.0) & (run.t_s < MOVE_START_S + MOVE_DURATION_S - 4.0)
    _, vel, *_ = truth_at(run.t_s[sel])
    along = vel / np.linalg.norm(vel, axis=1, keepdims=True)
    return np.einsum("kni,ki->n", run.pos_err_m[sel], along) / sel.sum()


def test_gps_delay_compensation_matters():
    seeds = tuple(range(100, 108))  # 8 vehicles in one batch: averages out the GPS noise
    with_delay = fly(duration_s=34.0, n=len(seeds), seeds=seeds)
    no_delay = fly(duration_s=34.0, n=len(seeds), seeds=seeds,
                   config=EstimatorConfig(mag_decl_rad=DECL_RAD, gps_delay_s=0.0))
    # ignoring the 0.1 s latency at ~2 m/s leaves the estimate behind the vehicle
    lag_with = _along_track_error_m(with_delay).mean()
    lag_without = _along_track_error_m(no_delay).mean()
    assert abs(lag_with) < 0.06, lag_with
    assert lag_without < -0.12, lag_without
    assert no_delay.rms_pos_m(MOVE_START_S) > 1.1 * with_delay.rms_pos_m(MOVE_START_S)


def test_health_flags_drop_when_gps_stops_and_recover():
    run = fly(duration_s=24.0, move=False, seeds=(5,), gps_outage_s=(10.0, 16.0))
    before = (run.t_s > 5.0) & (run.t_s < 10.0)
    assert run.pos_ok[before].all() and run.vel_ok[before].all()
    lost = (run.t_s > 11.2) & (run.t_s < 16.0)
    assert not run.pos_ok[lost].any() and not run.vel_ok[lost].any()
    back = run.t_s > 17.5
    assert run.pos_ok[back].all() and run.vel_ok[back].all()
    assert run.rms_pos_m(18.0) < 0.4


def test_outlier_gps_fix_is_rejected():
    clean = fly(duration_s=13.0, move=False, seeds=(9,))
    bad = fly(duration_s=13.0, move=False, seeds=(9,), gps_outlier_at_s=10.0, gps_outlier_m=10.0)
    # the 14 m jump is gated out (its velocity part is still fused, so the runs differ a little)
    assert np.abs(bad.pos_err_m - clean.pos_err_m).max() < 0.03
    assert bad.pos_ok[bad.t_s > 5.0].all()
    # the gate is what did it: with the gate wide open the same fix drags the estimate
    open_gate = EstimatorConfig(mag_decl_rad=DECL_RAD, gps_pos_gate_sd=100.0)
    dragged = fly(duration_s=13.0, move=False, seeds=(9,), config=open_gate, gps_outlier_at_s=10.0,
                    gps_outlier_m=10.0)
    assert np.abs(dragged.pos_err_m - clean.pos_err_m).max() > 0.1


def test_batch_equals_single_runs():
    seeds = (21, 22, 23)
    batch = fly(duration_s=16.0, n=3, seeds=seeds)
    for i, seed in enumerate(seeds):
        single = fly(duration_s=16.0, n=1, seeds=(seed,))
        np.testing.assert_allclose(batch.pos_err_m[:, i], single.pos_err_m[:, 0], atol=1e-9)
        np.testing.assert_allclose(batch.att_err_rad[:, i], single.att_err_rad[:, 0], atol=1e-9)
        np.testing.assert_array_equal(batch.pos_ok[:, i], single.pos_ok[:, 0])


def test_assigning_config_takes_effect():
    est = Estimator(1, EstimatorConfig())
    assert est._delay_us == 100_000
    est.config = EstimatorConfig(gps_delay_s=0.4, gps_pos_gate_sd=3.0)
    assert est._delay_us == 400_000 and est._buf_t.shape[0] >= 400
    assert est._gate_pos_v == pytest.approx(9.0)


def test_chi2_gates_equal_scipy():
    """The estimator's gates are computed without scipy.stats (start-up memory); same numbers."""
    import math

    from scipy import special, stats

    from autopilot.estimation.config import chi2_gate

    for sd in (1.0, 2.5, 3.0, 5.0, 8.0):
        for dof in (1, 2, 3):
            ref = float(stats.chi2.isf(float(special.erfc(sd / math.sqrt(2.0))), dof))
            assert abs(chi2_gate(sd, dof) - ref) <= 1e-12 * ref


def _samples_at_rest(k: int, rng: np.random.Generator):
    """Tick ``k``'s samples of a vehicle at rest at HOME (noisy): IMU every tick, magnetometer and baro every
    5th, GPS every 25th (None when not due)."""
    t_us = (k + 1) * 4000
    imu = ImuSample(t_us, np.array([[0.0, 0.0, -G]]) + 0.02 * rng.standard_normal((1, 3)),
                    1e-3 * rng.standard_normal((1, 3)))
    mag = MagSample(t_us, FIELD_NED_GAUSS[None, :] + 0.005 * rng.standard_normal((1, 3))) if k % 5 == 0 else None
    baro = BaroSample(t_us, np.array([atmosphere.pressure_hpa(HOME.alt_m) + 0.01 * rng.standard_normal()]),
                      np.array([15.0])) if k % 5 == 0 else None
    gps = None
    if k % 25 == 0:
        lat, lon, alt = ned_to_lla(HOME, 0.3 * rng.standard_normal((1, 3)))
        gps = GpsSample(t_us, lat, lon, alt, 0.05 * rng.standard_normal((1, 3)), np.array([3]), np.array([10]),
                        np.array([0.5]), np.array([0.8]))
    return imu, mag, baro, gps


def test_a_step_is_predict_the_fusions_and_state_bit_for_bit():
    """Estimator.step (predict, the magnetometer's and the barometer's fusions once aligned, and state in one
    compiled call; the GPS apart) gives what the calls one by one give, every field and innovation of every
    tick, also across a configuration that grows the delay buffer (the state's float arena is rebuilt then,
    its values kept)."""
    one_call, by_parts = (Estimator(1, EstimatorConfig()) for _ in range(2))
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    for k in range(800):
        if k == 400:
            pos_before = one_call.state().pos_ned_m.copy()
            for est in (one_call, by_parts):
                est.config = EstimatorConfig(gps_delay_s=0.3)
            np.testing.assert_array_equal(one_call.state().pos_ned_m, pos_before)
        a = one_call.step(*_samples_at_rest(k, rng_a))
        imu, mag, baro, gps = _samples_at_rest(k, rng_b)
        by_parts.predict(imu)
        for fuse, sample in ((by_parts.fuse_mag, mag), (by_parts.fuse_baro, baro), (by_parts.fuse_gps, gps)):
            if sample is not None:
                fuse(sample)
        b = by_parts.state()
        assert a.time_us == b.time_us
        for name in ("pos_ned_m", "vel_ned_m_s", "q_ned_frd", "euler_rad", "omega_frd_rad_s", "accel_ned_m_s2",
                     "gyro_bias_frd_rad_s", "attitude_ok", "velocity_ok", "position_ok", "heading_ok"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{name} at tick {k}")
        for name in ("hdg_innov_rad", "baro_innov_m", "baro_ref_alt_m"):
            np.testing.assert_array_equal(getattr(one_call, name), getattr(by_parts, name), err_msg=f"{name} at {k}")
    assert a.position_ok[0] and a.heading_ok[0]  # (the run got as far as an aligned, aided filter)


def test_one_pressure_in_floats_is_the_arrays_altitude_bit_for_bit():
    """The estimator turns one vehicle's pressure into altitude with Python floats (atmosphere.altitude_m_float):
    the same number as numpy's altitude_m, over the whole range a flight reads."""
    from mav6 import atmosphere

    pressures = np.concatenate([np.linspace(300.0, 1100.0, 4001), 1013.25 + np.random.default_rng(1).normal(0, 5, 2000),
                                [0.0, -5.0, np.nan, np.inf, 1e-300]])  # (and what a garbled datagram may hold)
    with np.errstate(invalid="ignore"):
        ref = atmosphere.altitude_m(pressures)
    got = np.array([atmosphere.altitude_m_float(float(p)) for p in pressures])
    assert np.array_equal(got, ref, equal_nan=True)
