"""The SITL's compiled sensor, command and battery paths by their properties, and its tick datagrams.

The IMU and magnetometer read the truth through Rᵀ, the GPS reports the truth of its delay ago, the
noise has the datasheet's σ and the biases walk, the faults add what they say; a command is flown
as the sanitiser makes it; the battery follows its closed form. (These replaced frozen copies of the
numpy code the kernels replaced: README "Design notes", one definition per formula.) The tick
datagrams are still compared byte for byte with pymavlink's encoder, the protocol's definition.
"""

from __future__ import annotations

import numpy as np
import pytest

from mav6.geo import ned_to_lla
from mav6.link.mavlink_io import pack_frame
from mav6.quat import quat_from_euler, quat_to_dcm
from mav6.vehicle import load_vehicle
from sitl.battery import Battery
from sitl.dynamics import StateLayout
from sitl.sensors import SensorFrame, SensorSuite
from sitl.simulation import SimConfig, Simulation, _sanitize_commands

SECONDS = 10.0
RATE_HZ = 250.0
START_HEIGHT_M = 50.0


def tumbling_sim(n: int, seed: int, ground: bool = False) -> Simulation:
    """N vehicles at 50 m, rotors at about hover speed, a wind with turbulence."""
    from sitl.environment import WindConfig

    sim = Simulation(load_vehicle(), SimConfig(sensor_rate_hz=RATE_HZ, seed=seed, ground=ground,
                                               wind=WindConfig(3.0, 45.0, 1.0)), n)
    layout = StateLayout(sim.model.n_rotors)
    sim.x[:, layout.pos.start + 2] = -START_HEIGHT_M
    sim.x[:, layout.rotors] = 0.6 * sim.model.omega_max_rad_s
    sim.on_ground[:] = False
    return sim


def random_commands(rng: np.random.Generator, n: int, n_rotors: int) -> np.ndarray:
    """Commands about hover that make the vehicles tumble, with the odd NaN, ±inf, −0.0 and out-of-range value."""
    cmd = 0.55 + 0.2 * rng.standard_normal((n, n_rotors))
    specials = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, 1.0, -3.0, 7.0])
    mask = rng.random((n, n_rotors)) < 0.02
    cmd[mask] = rng.choice(specials, size=int(mask.sum()))
    return cmd


def _suite(n: int, seed: int = 7, scale: float = 0.0) -> tuple[SensorSuite, np.random.Generator]:
    v = load_vehicle()
    rng = np.random.default_rng(seed)
    suite = SensorSuite(v.sensors, v.home, n, RATE_HZ, rng)
    suite.scale_noise(scale)
    return suite, rng


def _random_attitudes(rng: np.random.Generator, n: int) -> np.ndarray:
    return quat_from_euler(rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-np.pi, np.pi, n))


def test_imu_and_magnetometer_read_through_r_transpose():
    """Noise off, any attitude: accel = Rᵀ·(a − g·e3), gyro = ω, mag = Rᵀ·B (R = mav6.quat.quat_to_dcm)."""
    n = 50
    suite, rng = _suite(n)
    g = 9.80665
    q = _random_attitudes(rng, n)
    accel, omega = rng.normal(0, 3.0, (n, 3)), rng.normal(0, 2.0, (n, 3))
    z = np.zeros((n, 3))
    f = suite.sample(0, z, z, q, omega, accel, g, rng)
    rt = quat_to_dcm(q).transpose(0, 2, 1)
    np.testing.assert_allclose(f.imu.accel_frd_m_s2, np.einsum("nij,nj->ni", rt, accel - [0.0, 0.0, g]),
                               rtol=0, atol=1e-13)
    np.testing.assert_array_equal(f.imu.gyro_frd_rad_s, omega)
    np.testing.assert_allclose(f.mag_frd_gauss, rt @ suite.field_ned_gauss, rtol=0, atol=1e-15)
    # the magnitudes a rotation keeps
    np.testing.assert_allclose(np.linalg.norm(f.mag_frd_gauss, axis=1), np.linalg.norm(suite.field_ned_gauss))


def test_gps_reports_the_truth_of_its_delay_ago():
    """Noise off, a vehicle moving at a known speed: each fix is the position and velocity of
    gps_delay_s before its time, converted exactly by mav6.geo (and the GPS rate is the spec's)."""
    suite, rng = _suite(1)
    spec = load_vehicle().sensors
    q, z = np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 3))
    fixes = 0
    for k in range(int(2.0 * RATE_HZ)):
        t = k / RATE_HZ
        pos = np.array([[3.0 * t, -2.0 * t * t, -10.0]])
        vel = np.array([[3.0, -4.0 * t, 0.0]])
        f = suite.sample(int(k * 1e6 / RATE_HZ), pos, vel, q, z, z, 9.80665, rng)
        if f.gps is None:
            continue
        fixes += 1
        td = max(t - suite.gps_delay_ticks / RATE_HZ, 0.0)
        lat, lon, alt = ned_to_lla(suite.origin, np.array([3.0 * td, -2.0 * td * td, -10.0]))
        np.testing.assert_allclose([f.gps.lat_deg[0], f.gps.lon_deg[0], f.gps.alt_amsl_m[0]], [lat, lon, alt],
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.gps.vel_ned_m_s[0], [3.0, -4.0 * td, 0.0], rtol=0, atol=1e-12)
    assert suite.gps_delay_ticks == round(spec.gps_delay_s * RATE_HZ) > 0
    assert fixes == int(2.0 * spec.gps_rate_hz)


def test_white_noise_has_the_datasheet_sigma_and_the_biases_walk():
    """At rest, nominal noise: over 4000 ticks the tick-to-tick accel and gyro noise has σ = density·√rate
    (within 5 %), and the biases have moved from their turn-on values as a random walk would."""
    n, ticks = 1, 4000
    suite, rng = _suite(n, scale=1.0)
    spec = load_vehicle().sensors
    g = 9.80665
    q, z = np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((n, 3))
    bias0 = suite.gyro_bias.copy(), suite.accel_bias.copy()
    acc, gyr = np.empty((ticks, 3)), np.empty((ticks, 3))
    for k in range(ticks):
        f = suite.sample(k * 4000, z, z, q, z, z, g, rng)
        acc[k], gyr[k] = f.imu.accel_frd_m_s2[0], f.imu.gyro_frd_rad_s[0]
    # differences remove the slowly walking bias: var(Δ) = 2σ²
    sig_a = np.std(np.diff(acc, axis=0)) / np.sqrt(2.0)
    sig_g = np.std(np.diff(gyr, axis=0)) / np.sqrt(2.0)
    assert sig_a == pytest.approx(spec.accel_noise_density_m_s2_sqrt_hz * np.sqrt(RATE_HZ), rel=0.05)
    assert sig_g == pytest.approx(spec.gyro_noise_density_rad_s_sqrt_hz * np.sqrt(RATE_HZ), rel=0.05)
    walk_g = np.abs(suite.gyro_bias - bias0[0]).max()
    walk_a = np.abs(suite.accel_bias - bias0[1]).max()
    # after T = 16 s the walk's σ is density·√T: moved, and not by more than 5σ
    t_s = ticks / RATE_HZ
    assert 0.0 < walk_g < 5.0 * spec.gyro_bias_random_walk_rad_s2_sqrt_hz * np.sqrt(t_s)
    assert 0.0 < walk_a < 5.0 * spec.accel_bias_random_walk_m_s3_sqrt_hz * np.sqrt(t_s)


def test_sensor_faults_add_their_offsets_and_freeze():
    """A magnetometer bias is added to the field, a baro offset to the pressure, and a frozen IMU repeats
    its last reading while the truth moves."""
    suite, rng = _suite(1)
    q, z = np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 3))
    before = suite.sample(0, z, z, q, z, z, 9.80665, rng)
    p0 = before.pressure_hpa.copy()
    suite.faults.mag_bias_gauss = np.array([0.01, -0.02, 0.03])
    suite.faults.baro_offset_hpa = 0.5
    suite.faults.freeze_imu = True
    k = 0
    while True:  # the next tick at which both the magnetometer and the barometer are due
        k += 1
        if k % suite.mag_every == 0 and k % suite.baro_every == 0:
            break
        suite.sample(k * 4000, z, z, q, z, z, 9.80665, rng)
    f = suite.sample(k * 4000, z, z, q, np.ones((1, 3)), np.ones((1, 3)), 9.80665, rng)
    np.testing.assert_allclose(f.mag_frd_gauss[0], suite.field_ned_gauss + [0.01, -0.02, 0.03], atol=1e-15)
    np.testing.assert_allclose(f.pressure_hpa, p0 + 0.5, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(f.imu.gyro_frd_rad_s, before.imu.gyro_frd_rad_s)
    np.testing.assert_array_equal(f.imu.accel_frd_m_s2, before.imu.accel_frd_m_s2)


@pytest.mark.parametrize("n,ground", [(1, True), (3, False)])
def test_advance_flies_what_the_sanitiser_makes_of_a_command(n, ground):
    """Commands with NaN, ±inf and out-of-range values fly, bit for bit, as their sanitised values
    (clip(nan_to_num(c), 0, 1)) do, through the physics, the wind and the battery."""
    raw, clean = tumbling_sim(n, seed=3, ground=ground), tumbling_sim(n, seed=3, ground=ground)
    cmd_rng = np.random.default_rng(5)
    for k in range(int(2.0 * RATE_HZ)):
        cmd = random_commands(cmd_rng, n, raw.model.n_rotors)
        if k % 100 == 0:
            cmd[:] = 0.0  # idle stretches, so the ground contact is exercised too
        raw.advance(cmd)
        clean.advance(np.clip(np.nan_to_num(cmd), 0.0, 1.0))
        for got, want in ((raw.x, clean.x), (raw.motor_cmd, clean.motor_cmd), (raw.battery.voltage_v,
                                                                              clean.battery.voltage_v)):
            assert got.tobytes() == want.tobytes(), f"tick {k}"


def test_battery_draws_current_and_floors_at_empty():
    """I = avionics + I_max·Σc³; consumed += I·dt/3.6 (mAh); V = cells·OCV(remaining) − sag − R·I,
    floored at 0; remaining clipped to [0, 1] past empty and above full."""
    spec = load_vehicle().battery
    b = Battery(spec, 3)
    b.consumed_mah[:] = (spec.capacity_mah * 1.2, -10.0, 0.25 * spec.capacity_mah)  # past empty, above full
    b.sag_v[:] = (100.0, 0.0, 0.2)  # the first would go negative
    cmd = np.array([[1.0] * 6, [0.0] * 6, [0.5] * 6])
    consumed0 = b.consumed_mah.copy()
    b.step(cmd, 0.004)
    current = spec.avionics_current_a + spec.motor_current_max_a * np.array([6.0, 0.0, 6 * 0.125])
    np.testing.assert_allclose(b.current_a, current, rtol=1e-15)
    np.testing.assert_allclose(b.consumed_mah, consumed0 + current * 0.004 / 3.6, rtol=1e-15)
    remaining = np.clip(1.0 - b.consumed_mah / spec.capacity_mah, 0.0, 1.0)
    np.testing.assert_array_equal(b.remaining, remaining)
    assert remaining[0] == 0.0 and remaining[1] == 1.0
    ocv = spec.cells * (spec.cell_empty_v + (spec.cell_full_v - spec.cell_empty_v) * remaining)
    np.testing.assert_allclose(b.voltage_v, np.maximum(ocv - b.sag_v - spec.internal_resistance_ohm * current, 0.0),
                               rtol=1e-12)
    assert b.voltage_v[0] == 0.0


def test_command_sanitiser_matches_numpy_on_special_values():
    values = np.array([-0.0, 0.0, np.nan, -np.nan, np.inf, -np.inf, 1.0, np.nextafter(1.0, 2.0), -1e-300, 1e-300,
                       0.5, 2.0, -2.0])
    out = np.empty_like(values)
    _sanitize_commands(values, np.zeros(values.shape, dtype=bool), out)
    assert out.tobytes() == np.clip(np.nan_to_num(values), 0.0, 1.0).tobytes()
    stopped = np.arange(values.size) % 3 == 0  # stopped motors: +0 whatever they were told
    _sanitize_commands(values, stopped, out)
    assert out.tobytes() == np.where(stopped, 0.0, np.clip(np.nan_to_num(values), 0.0, 1.0)).tobytes()


def reference_encode_tick(link, frame: SensorFrame, truth, heartbeat: bool, battery) -> bytes:
    """``HilLink.encode_tick`` before it left numpy (numpy scalars, ``ned_to_lla``) and pymavlink."""
    import math

    from pymavlink.dialects.v20 import common as mavlink

    from sitl import hil_link as h

    mav = link.mav

    def packed(msg) -> bytes:  # one frame of the link: pack, then the next sequence number (as send does)
        return pack_frame(mav, msg)
    t = frame.time_us
    a = frame.imu.accel_frd_m_s2[0]
    g = frame.imu.gyro_frd_rad_s[0]
    m = frame.mag_frd_gauss[0]
    updated = h.ACCEL_BITS | h.GYRO_BITS
    if frame.mag_updated:
        updated |= h.MAG_BITS
    if frame.baro_updated:
        updated |= h.ABS_PRESSURE_BIT | h.PRESSURE_ALT_BIT | h.TEMPERATURE_BIT
    out = bytearray()
    if heartbeat:
        out += packed(mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mavlink.MAV_STATE_ACTIVE))
    out += packed(mav.hil_sensor_encode(
        t, float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]), float(g[2]),
        float(m[0]), float(m[1]), float(m[2]), float(frame.pressure_hpa[0]), 0.0,
        float(frame.pressure_alt_m[0]), float(frame.temperature_c[0]), updated, 0,
    ))
    gps = frame.gps
    if gps is not None:
        vn, ve, vd = (float(v) for v in gps.vel_ned_m_s[0])
        ground_speed = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100 if ground_speed > 0.2 else 65535
        out += packed(mav.hil_gps_encode(
            h.UNIX_EPOCH_START_US + t, gps.fix_type,
            int(round(float(gps.lat_deg[0]) * 1e7)), int(round(float(gps.lon_deg[0]) * 1e7)),
            int(round(float(gps.alt_amsl_m[0]) * 1000)),
            int(round(gps.eph_m * 100)), int(round(gps.epv_m * 100)),
            int(round(ground_speed * 100)), h._i16(vn * 100), h._i16(ve * 100), h._i16(vd * 100),
            int(cog) % 65536 if cog != 65535 else 65535, gps.satellites, 0, 0,
        ))
    lat, lon, alt = ned_to_lla(link.origin, truth.pos_ned_m)
    w = truth.omega_frd_rad_s
    v = truth.vel_ned_m_s
    acc_mg = (truth.accel_ned_m_s2 - (0.0, 0.0, 9.80665)) / 9.80665e-3
    out += packed(mav.hil_state_quaternion_encode(
        t, [float(c) for c in truth.q_ned_frd], float(w[0]), float(w[1]), float(w[2]),
        int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), int(round(float(alt) * 1000)),
        h._i16(v[0] * 100), h._i16(v[1] * 100), h._i16(v[2] * 100), 0, 0,
        h._i16(acc_mg[0]), h._i16(acc_mg[1]), h._i16(acc_mg[2]),
    ))
    if battery is not None:
        volts = [65535] * 10
        cell_mv = int(min(65534, battery.voltage_v * 1000 / max(battery.cells, 1)))
        for i in range(min(battery.cells, 10)):
            volts[i] = cell_mv
        out += packed(mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
            int(min(32767, battery.current_a * 100)), int(battery.consumed_mah), -1,
            int(round(battery.remaining * 100)),
        ))
    return bytes(out)


def test_tick_datagrams_are_byte_identical_to_the_numpy_encoder():
    from mav6.geo import GeoOrigin
    from mav6.link.urls import UdpAddress
    from sitl.hil_link import BatteryReading, HilLink, Truth

    sim = tumbling_sim(1, seed=11)
    home = sim.vehicle.home
    origin = GeoOrigin(home.lat_deg, home.lon_deg, home.alt_amsl_m)
    fast = HilLink(UdpAddress("out", "127.0.0.1", 9), origin)
    ref = HilLink(UdpAddress("out", "127.0.0.1", 9), origin)
    cmd_rng = np.random.default_rng(13)
    try:
        for k in range(int(SECONDS * RATE_HZ)):
            frame = sim.sense()
            truth = Truth(sim.pos_ned_m[0], sim.vel_ned_m_s[0], sim.q_ned_frd[0], sim.omega_frd_rad_s[0],
                          sim.accel_ned_m_s2[0])
            b = sim.battery
            battery = BatteryReading(float(b.voltage_v[0]), float(b.current_a[0]), float(b.consumed_mah[0]),
                                     float(b.remaining[0]), sim.vehicle.battery.cells)
            heartbeat = k % int(RATE_HZ) == 0
            assert (fast.encode_tick(frame, truth, heartbeat, battery)
                    == reference_encode_tick(ref, frame, truth, heartbeat, battery)), f"tick {k}"
            sim.advance(random_commands(cmd_rng, 1, sim.model.n_rotors))
    finally:
        fast.close()
        ref.close()
