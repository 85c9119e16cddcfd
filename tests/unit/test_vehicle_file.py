"""Vehicle files: the default loads; a missing or nonsensical field is one clear sentence."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mav6.vehicle import DEFAULT_VEHICLE, VehicleFileError, load_vehicle
from sitl.sensors import SensorRateError
from sitl.simulation import SimConfig, Simulation


def test_default_vehicle_is_the_y6_of_model_md():
    v = load_vehicle()
    pos = v.rotor_positions_frd_m()
    r = v.body.arm_length_m
    l1, l2, l3 = r * np.sqrt(3) / 2, r, r / 2
    np.testing.assert_allclose(pos[[0, 2, 4], :2], [[l3, l1], [-l2, 0], [l3, -l1]], atol=1e-12)
    assert [x.spin for x in v.rotors] == [1, -1, 1, -1, 1, -1]  # tops CW, bottoms CCW
    assert [x.layer for x in v.rotors] == ["top", "bottom"] * 3
    assert (v.home.lat_deg, v.home.lon_deg, v.home.alt_amsl_m) == (47.397742, 8.545594, 488.0)


def test_every_line_of_the_default_file_carries_a_unit_or_is_text():
    for line in DEFAULT_VEHICLE.read_text().splitlines():
        key = line.split("=")[0].strip() if "=" in line and not line.lstrip().startswith("#") else None
        if key and key not in ("name", "spin", "layer", "cells", "lower_efficiency", "gps_satellites"):
            assert re.search(r"_(kg|m|kg_m2|n_s_m|n_m_s_rad|n_s2|n_m_s2|rad_s|s|mah|v|ohm|a|hz|gauss|hpa|deg|"
                             r"sqrt_hz|m_s|m_s2|m_s3)$|_m_s2_sqrt_hz$|_rad_s2_sqrt_hz$|_m_s3_sqrt_hz$", key), key


def write_variant(tmp_path, old: str, new: str):
    text = DEFAULT_VEHICLE.read_text()
    assert old in text
    p = tmp_path / "v.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,field", [
    ("mass_kg = 1.6", "", "body.mass_kg is missing"),
    ("mass_kg = 1.6", "mass_kg = -1.6", "body.mass_kg must be positive"),
    ("[[0.030, 0.0, 0.0], [0.0, 0.030, 0.0], [0.0, 0.0, 0.055]]",
     "[[0.030, 0.0, 0.0], [0.0, -0.030, 0.0], [0.0, 0.0, 0.055]]", "body.inertia_kg_m2 must be symmetric positive"),
    ("[[0.030, 0.0, 0.0], [0.0, 0.030, 0.0], [0.0, 0.0, 0.055]]", "[0.03, 0.03]",
     "body.inertia_kg_m2 must be an array"),
    ("thrust_coeff_n_s2 = 6.0e-6", "thrust_coeff_n_s2 = \"big\"", "rotor.thrust_coeff_n_s2 must be a finite number"),
    ("spin = \"ccw\"", "spin = \"sideways\"", "rotors[1].spin must be"),
    ("lower_efficiency = 1.0", "lower_efficiency = 3.0", "rotor.lower_efficiency must be within"),
    ("[home]", "[hom]", "home is missing"),
])
def test_bad_field_is_one_sentence_naming_it(tmp_path, old, new, field):
    p = write_variant(tmp_path, old, new)
    with pytest.raises(VehicleFileError) as e:
        load_vehicle(p)
    msg = str(e.value)
    assert field in msg and str(p) in msg and "\n" not in msg


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(VehicleFileError, match="does not exist"):
        load_vehicle(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("mass_kg = = 3")
    with pytest.raises(VehicleFileError, match="not valid TOML"):
        load_vehicle(bad)


def test_rates_must_divide_at_start_up():
    v = load_vehicle()
    with pytest.raises(SensorRateError, match="whole multiple"):
        Simulation(v, SimConfig(sensor_rate_hz=250, physics_rate_hz=600))
    with pytest.raises(SensorRateError, match="magnetometer rate 50 Hz must divide the sensor rate 125 Hz"):
        Simulation(v, SimConfig(sensor_rate_hz=125, physics_rate_hz=500))


def test_same_seed_same_numbers_other_seed_other_numbers():
    v = load_vehicle()

    def first_readings(seed):
        sim = Simulation(v, SimConfig(seed=seed))
        out = []
        for _ in range(30):
            f = sim.sense()
            out.append(np.concatenate((f.imu.accel_frd_m_s2[0], f.imu.gyro_frd_rad_s[0], f.pressure_hpa)))
            sim.advance(np.zeros((1, 6)))
        return np.array(out)

    np.testing.assert_array_equal(first_readings(5), first_readings(5))
    assert not np.array_equal(first_readings(5), first_readings(6))


def test_imu_noise_matches_the_datasheet_density():
    v = load_vehicle()
    sim = Simulation(v, SimConfig(seed=2))
    acc = []
    for _ in range(2000):
        acc.append(sim.sense().imu.accel_frd_m_s2[0])
        sim.advance(np.zeros((1, 6)))
    acc = np.array(acc)
    sigma = v.sensors.accel_noise_density_m_s2_sqrt_hz * np.sqrt(250.0)
    # white noise over a slowly walking bias: the spread of successive differences is √2·σ
    np.testing.assert_allclose(np.std(np.diff(acc, axis=0), axis=0), np.sqrt(2) * sigma, rtol=0.1)
    np.testing.assert_allclose(acc.mean(axis=0)[2], -9.80665, atol=0.15)
