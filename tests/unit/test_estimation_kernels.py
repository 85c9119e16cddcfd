"""The compiled estimator (autopilot/estimation/eskf_kernels.py) by its properties, on seeded flights.

A still vehicle's covariance stays symmetric positive definite and its state at rest; a GPS fix
shrinks the position and velocity variances; a prediction with no rotation and the specific force
of gravity keeps the state; non-finite samples and a fix with too few satellites change nothing.
(These replaced a frozen copy of the numpy estimator the kernels replaced: README "Design notes",
one definition per formula. The behaviour in flight, alignment, convergence, the GPS delay and
outliers are tests/unit/test_estimation.py's.) ``_samples`` is also bench/autopilot_math.py's flight.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation import POS, VEL, Estimator, EstimatorConfig
from autopilot.messages import BaroSample, GpsSample, ImuSample, MagSample
from mav6 import atmosphere
from mav6.geo import ned_to_lla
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

TIME_SHIFT_S = 8.0  # the synthetic move (test_estimation: starts at 12 s) starts at 4 s here
MAG_HZ, BARO_HZ, GPS_HZ = 50, 50, 10
STILL_S = 3.9  # _samples' vehicle sits still until the move starts (4 s)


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


def _run(est: Estimator, samples, on_step=None) -> None:
    for k, (_, imu, mag, baro, gps) in enumerate(samples):
        est.predict(imu)
        if mag is not None:
            est.fuse_mag(mag)
        if baro is not None:
            est.fuse_baro(baro)
        if on_step is not None and gps is not None:
            on_step(k, est, gps, "before")
        if gps is not None:
            est.fuse_gps(gps)
        if on_step is not None:
            on_step(k, est, gps, "after")


def _check_spd(P: np.ndarray, what: str) -> None:
    scale = np.abs(P).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(P, P.transpose(0, 2, 1), rtol=0, atol=1e-12 * float(scale.max()), err_msg=what)
    eig = np.linalg.eigvalsh(0.5 * (P + P.transpose(0, 2, 1)))
    assert (eig > 0.0).all(), (what, eig.min())


@pytest.mark.parametrize("seeds", [(3,), (5, 6, 7, 8)], ids=["N=1", "N=4"])
def test_a_still_vehicle_keeps_a_symmetric_positive_definite_covariance_and_its_place(seeds):
    """The first STILL_S of _samples' flight: at rest at home, noisy sensors. After every GPS fix P is
    symmetric (to rounding) and positive definite; the estimate stays within a few sigma of rest."""
    est = Estimator(len(seeds), EstimatorConfig(mag_decl_rad=DECL_RAD))
    checked = []

    def check(k, e, gps, when):
        if when == "after" and gps is not None:
            _check_spd(e.covariance, f"step {k}")
            checked.append(k)

    _run(est, _samples(STILL_S, seeds), check)
    assert len(checked) >= int(STILL_S * GPS_HZ)
    s = est.state()
    assert s.attitude_ok.all() and s.heading_ok.all() and s.velocity_ok.all() and s.position_ok.all()
    np.testing.assert_allclose(s.vel_ned_m_s, 0.0, atol=0.2)
    np.testing.assert_allclose(s.pos_ned_m[:, :2], 0.0, atol=1.0)  # the origin is the mean of the fixes
    np.testing.assert_allclose(s.euler_rad[:, 2], 0.3, atol=math.radians(3.0))  # truth_at's heading


def test_a_gps_fix_shrinks_the_position_and_velocity_variances():
    """Every accepted fix after the origin is set lowers each horizontal position and velocity variance."""
    est = Estimator(2, EstimatorConfig(mag_decl_rad=DECL_RAD))
    before = {}
    seen = []

    def check(k, e, gps, when):
        if gps is None:
            return
        d = np.diagonal(e.covariance, axis1=1, axis2=2)
        if when == "before":
            before["d"] = d
            return
        if not (e.origin_set.all() and e.gps_accepted.all()):
            return
        for sl, name in ((POS, "position"), (VEL, "velocity")):
            assert (d[:, sl][:, :2] < before["d"][:, sl][:, :2]).all(), (k, name)
        assert (d[:, POS.start + 2] < before["d"][:, POS.start + 2]).all(), k  # height, from GPS too
        seen.append(k)

    _run(est, _samples(6.0, (11, 12)), check)
    assert len(seen) > 20


def test_predict_with_no_rotation_and_gravity_alone_keeps_the_state():
    """Level, facing north, no biases: an IMU reading ω = 0, f = (0, 0, −g) leaves position, velocity and
    attitude exactly as they were (the fake position, fused while nothing aids, has no innovation), while
    the position and horizontal velocity variances grow and the covariance stays symmetric positive definite."""
    n = 3
    est = Estimator(n, EstimatorConfig(mag_decl_rad=DECL_RAD))
    est.reset_attitude(np.array([1.0, 0.0, 0.0, 0.0]), tilt_sigma_rad=0.01, yaw_sigma_rad=0.05)
    imu = np.tile([0.0, 0.0, -G], (n, 1))
    p0 = est.covariance
    s0 = est.state()
    for k in range(1, 501):
        est.predict(ImuSample(k * 4000, imu, np.zeros((n, 3))))
    s = est.state()
    np.testing.assert_array_equal(s.pos_ned_m, s0.pos_ned_m)
    np.testing.assert_array_equal(s.vel_ned_m_s, s0.vel_ned_m_s)
    np.testing.assert_array_equal(s.q_ned_frd, s0.q_ned_frd)
    np.testing.assert_array_equal(s.accel_ned_m_s2, 0.0)
    p = est.covariance
    d, d0 = np.diagonal(p, axis1=1, axis2=2), np.diagonal(p0, axis1=1, axis2=2)
    assert (d[:, POS] > d0[:, POS]).all() and (d[:, VEL][:, :2] > d0[:, VEL][:, :2]).all()  # unaided: grow
    _check_spd(p, "after 2 s of prediction")


def test_non_finite_samples_and_a_poor_fix_change_nothing():
    """A NaN magnetometer or barometer sample, and a GPS fix with too few satellites, leave the filter
    as if they had not come (to the rounding of the zero correction's renormalisation)."""
    n = 2
    a, b = (Estimator(n, EstimatorConfig(mag_decl_rad=DECL_RAD)) for _ in range(2))
    for k, (t_us, imu, mag, baro, gps) in enumerate(_samples(5.0, (21, 22))):
        bad = k > 400 and k % 7 == 0  # b gets a bad sample where a gets none
        for est in (a, b):
            est.predict(imu)
        if mag is not None:
            if bad:
                b.fuse_mag(MagSample(t_us, np.full((n, 3), np.nan)))
            else:
                a.fuse_mag(mag)
                b.fuse_mag(mag)
        if baro is not None:
            if bad:
                b.fuse_baro(BaroSample(t_us, np.full(n, np.nan), baro.temperature_c))
            else:
                a.fuse_baro(baro)
                b.fuse_baro(baro)
        if gps is not None:
            if bad:
                b.fuse_gps(GpsSample(gps.time_us, gps.lat_deg, gps.lon_deg, gps.alt_amsl_m, gps.vel_ned_m_s,
                                     gps.fix_type, np.full(n, 4), gps.eph_m, gps.epv_m))
            else:
                a.fuse_gps(gps)
                b.fuse_gps(gps)
    sa, sb = a.state(), b.state()
    for f in ("pos_ned_m", "vel_ned_m_s", "q_ned_frd"):
        np.testing.assert_allclose(getattr(sb, f), getattr(sa, f), rtol=0, atol=1e-9, err_msg=f)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-9, atol=1e-15)
