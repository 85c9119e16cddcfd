"""Sensor models (sitl.sensors): the per-vehicle noise scale a campaign disperses."""

from __future__ import annotations

import numpy as np
import pytest

from mav6.vehicle import load_vehicle
from sitl.sensors import SensorSuite

G = 9.80665


def _read(scale, ticks: int = 30, seed: int = 4):
    """Three vehicles at rest, level, 10 m up, sampled ``ticks`` times with one seed: each tick's
    (accel, gyro, mag, pressure) deviations from the noise-free vehicle's, and the last GPS."""
    v = load_vehicle()
    n = 3
    rng = np.random.default_rng(seed)
    suite = SensorSuite(v.sensors, v.home, n, 250.0, rng)
    suite.scale_noise(scale)
    pos, vel = np.tile([0.0, 0.0, -10.0], (n, 1)), np.zeros((n, 3))
    q, omega, accel = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))
    out, gps = [], None
    for k in range(ticks):
        f = suite.sample(k * 4000, pos, vel, q, omega, accel, G, rng)
        out.append((f.imu.accel_frd_m_s2.copy(), f.imu.gyro_frd_rad_s.copy(), f.mag_frd_gauss.copy(),
                     f.pressure_hpa.copy()))
        gps = f.gps or gps
    return out, gps


def test_scale_zero_gives_perfect_sensors_and_one_scales_each_vehicle_alone():
    readings, gps = _read([0.0, 1.0, 2.0])
    field = load_vehicle().home.mag_field_ned_gauss
    for accel, gyro, mag, _p in readings:
        np.testing.assert_array_equal(accel[0], [0.0, 0.0, -G])  # f = Rᵀ(a − g·e3), nothing added
        np.testing.assert_array_equal(gyro[0], 0.0)
        np.testing.assert_allclose(mag[0], field, rtol=0, atol=1e-15)
    assert np.all(readings[-1][0][1] != readings[-1][0][0])  # the nominal vehicle is noisy
    # each vehicle draws its own numbers: compare a vehicle with itself, same seed, twice the scale
    nominal, _ = _read([1.0, 1.0, 1.0])
    doubled, _ = _read([2.0, 2.0, 2.0])
    for (a1, g1, m1, _p1), (a2, g2, m2, _p2) in zip(nominal, doubled, strict=True):
        np.testing.assert_allclose(a2 - [0, 0, -G], 2 * (a1 - [0, 0, -G]), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(g2, 2 * g1, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(m2 - field, 2 * (m1 - field), rtol=1e-9, atol=1e-15)
    p_true = readings[-1][3][0]
    np.testing.assert_allclose(doubled[-1][3] - p_true, 2 * (nominal[-1][3] - p_true), rtol=1e-6)
    assert gps is not None and gps.alt_amsl_m[0] == pytest.approx(load_vehicle().home.alt_amsl_m + 10.0, abs=1e-9)


def test_a_scale_is_refused_once_sampling_has_begun_or_when_negative():
    v = load_vehicle()
    rng = np.random.default_rng(0)
    suite = SensorSuite(v.sensors, v.home, 1, 250.0, rng)
    with pytest.raises(ValueError):
        suite.scale_noise(-1.0)
    z = np.zeros((1, 3))
    suite.sample(0, z, z, np.array([[1.0, 0, 0, 0]]), z, z, G, rng)
    with pytest.raises(ValueError):
        suite.scale_noise(1.0)
