"""The compiled sensor, command and battery paths give bit-identical outputs (issue: SITL physics).

Each check runs the fast code beside a straightforward numpy reference (the
code it replaced, kept here verbatim) on a 10 s seeded flight with a
tumbling attitude, and compares every output bit for bit (``tobytes``, so
even the sign of a zero counts). The reference runs on the same machine,
so the check holds whatever numpy's vectorised maths does on this CPU.
"""

from __future__ import annotations

import numpy as np
import pytest

from mav6 import atmosphere
from mav6.geo import ned_to_lla
from mav6.link.mavlink_io import pack_frame
from mav6.quat import quat_to_dcm
from mav6.vehicle import load_vehicle
from sitl.battery import Battery
from sitl.dynamics import StateLayout, step_period
from sitl.sensors import SensorFrame, SensorSuite
from sitl.simulation import SimConfig, Simulation, _sanitize_commands

SECONDS = 10.0
RATE_HZ = 250.0
START_HEIGHT_M = 50.0


class ReferenceSensors(SensorSuite):
    """The numpy implementation of ``SensorSuite.sample`` before the kernel."""

    def sample(self, time_us, pos_ned_m, vel_ned_m_s, q_ned_frd, omega_frd_rad_s, accel_ned_m_s2, gravity_m_s2,
               rng) -> SensorFrame:
        from sitl.sensors import GpsReading, ImuReading

        s, n, k = self.spec, self.n, self._tick
        rot = quat_to_dcm(q_ned_frd)
        specific_ned = accel_ned_m_s2.copy()
        specific_ned[:, 2] -= gravity_m_s2
        f_frd = np.einsum("nji,nj->ni", rot, specific_ned)
        noise = rng.standard_normal((n, 16))
        self.gyro_bias += self._rw_gyro * noise[:, 0:3]
        self.accel_bias += self._rw_accel * noise[:, 3:6]
        imu = ImuReading(
            accel_frd_m_s2=f_frd + self.accel_bias + self._sig_accel * noise[:, 6:9],
            gyro_frd_rad_s=omega_frd_rad_s + self.gyro_bias + self._sig_gyro * noise[:, 9:12],
        )
        if self.faults.freeze_imu and self._last_imu is not None:
            imu = self._last_imu
        self._last_imu = imu
        mag_updated = k % self.mag_every == 0
        if mag_updated:
            mag = np.einsum("nji,j->ni", rot, self.field_ned_gauss) + s.mag_noise_gauss * noise[:, 12:15]
            if self.faults.mag_bias_gauss is not None:
                mag = mag + self.faults.mag_bias_gauss
            self._mag = mag
        baro_updated = k % self.baro_every == 0
        if baro_updated:
            alt = self.origin.alt_m - pos_ned_m[:, 2]
            p = atmosphere.pressure_hpa(alt) + s.baro_noise_hpa * noise[:, 15] + self.faults.baro_offset_hpa
            self._baro = (p, atmosphere.altitude_m(p), atmosphere.temperature_k(alt) - 273.15)
        self._hist[k % len(self._hist), :, 0:3] = pos_ned_m
        self._hist[k % len(self._hist), :, 3:6] = vel_ned_m_s
        gps = None
        if k % self.gps_every == 0 and not self.faults.gps_silent:
            old = self._hist[max(k - self.gps_delay_ticks, 0) % len(self._hist)]
            gnoise = rng.standard_normal((n, 6))
            pos = old[:, 0:3] + gnoise[:, 0:3] * (s.gps_noise_horizontal_m, s.gps_noise_horizontal_m,
                                                  s.gps_noise_vertical_m)
            lat, lon, alt = ned_to_lla(self.origin, pos)
            gps = GpsReading(lat_deg=lat, lon_deg=lon, alt_amsl_m=alt,
                             vel_ned_m_s=old[:, 3:6] + s.gps_noise_velocity_m_s * gnoise[:, 3:6],
                             eph_m=max(s.gps_noise_horizontal_m, 0.01), epv_m=max(s.gps_noise_vertical_m, 0.01),
                             satellites=s.gps_satellites)
        self._tick += 1
        p, alt, temp = self._baro
        return SensorFrame(time_us=time_us, imu=imu, mag_frd_gauss=self._mag, mag_updated=mag_updated,
                           pressure_hpa=p, pressure_alt_m=alt, temperature_c=temp, baro_updated=baro_updated,
                           gps=gps)


def reference_battery_step(b: Battery, motor_cmd: np.ndarray, dt_s: float) -> None:
    """``Battery.step`` before the kernel."""
    s = b.spec
    b.current_a = s.avionics_current_a + s.motor_current_max_a * np.sum(motor_cmd**3, axis=1)
    b.consumed_mah = b.consumed_mah + b.current_a * dt_s / 3.6
    ocv_cell = s.cell_empty_v + (s.cell_full_v - s.cell_empty_v) * b.remaining
    b.voltage_v = np.maximum(s.cells * ocv_cell - b.sag_v - s.internal_resistance_ohm * b.current_a, 0.0)


def reference_advance(sim: Simulation, motor_cmd: np.ndarray) -> None:
    """``Simulation.advance`` before the sanitising kernel, with the reference battery."""
    cmd = np.clip(np.nan_to_num(np.asarray(motor_cmd, dtype=float).reshape(sim.motor_cmd.shape)), 0.0, 1.0)
    cmd = np.ascontiguousarray(cmd)
    sim.motor_cmd = cmd
    period_s = sim.period_us * 1e-6
    sim.wind_ned_m_s = np.ascontiguousarray(np.broadcast_to(sim.wind.step(period_s, sim.rng), (sim.n, 3)))
    step_period(sim.model, sim.x, cmd, sim.wind_ned_m_s, sim.thrust_scale, sim.dt_s, sim.substeps,
                sim.config.ground, sim.on_ground, sim.accel_ned_m_s2)
    reference_battery_step(sim.battery, cmd, period_s)
    sim.tick += 1


def frame_bytes(frame: SensorFrame) -> list[bytes]:
    """Every number of a frame as raw bytes (bit-identity, zero signs included)."""
    out = [np.int64(frame.time_us).tobytes(), frame.imu.accel_frd_m_s2.tobytes(), frame.imu.gyro_frd_rad_s.tobytes(),
           frame.mag_frd_gauss.tobytes(), bytes([frame.mag_updated, frame.baro_updated]),
           frame.pressure_hpa.tobytes(), frame.pressure_alt_m.tobytes(), frame.temperature_c.tobytes()]
    if frame.gps is not None:
        g = frame.gps
        out += [g.lat_deg.tobytes(), g.lon_deg.tobytes(), g.alt_amsl_m.tobytes(), g.vel_ned_m_s.tobytes()]
    return out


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


@pytest.mark.parametrize("n", [1, 4])
def test_sensor_stream_is_bit_identical_to_the_numpy_reference(n):
    sim = tumbling_sim(n, seed=7)
    fast = sim.sensors
    ref_rng = np.random.default_rng(7)
    ref = ReferenceSensors(sim.vehicle.sensors, sim.vehicle.home, n, RATE_HZ, np.random.default_rng(7))
    # The reference suite drew its turn-on biases from its own generator; give it the fast one's
    # generator state after construction so both streams start from the same numbers.
    ref_rng.bit_generator.state = sim.rng.bit_generator.state
    np.testing.assert_array_equal(ref.gyro_bias, fast.gyro_bias)
    cmd_rng = np.random.default_rng(99)
    ticks = int(SECONDS * RATE_HZ)
    gps_fixes = 0
    max_tilt_rad = 0.0
    for k in range(ticks):
        if k == ticks // 2:  # faults on for the second half
            for suite in (fast, ref):
                suite.faults.mag_bias_gauss = np.array([0.01, -0.02, 0.03])
                suite.faults.baro_offset_hpa = 0.5
        if k == 3 * ticks // 4:
            fast.faults.freeze_imu = ref.faults.freeze_imu = True
        state = (sim.time_us, sim.pos_ned_m, sim.vel_ned_m_s, sim.q_ned_frd, sim.omega_frd_rad_s,
                 sim.accel_ned_m_s2, sim.model.gravity_m_s2)
        a = fast.sample(*state, sim.rng)
        b = ref.sample(*state, ref_rng)
        assert frame_bytes(a) == frame_bytes(b), f"tick {k}"
        assert (a.gps is None) == (b.gps is None)
        gps_fixes += a.gps is not None
        max_tilt_rad = max(max_tilt_rad, float(np.max(np.arccos(np.clip(quat_to_dcm(sim.q_ned_frd)[:, 2, 2], -1, 1)))))
        reference_advance(sim, random_commands(cmd_rng, n, sim.model.n_rotors))
        ref_rng.bit_generator.state = sim.rng.bit_generator.state  # the wind's draws, shared
    assert gps_fixes == int(SECONDS * sim.vehicle.sensors.gps_rate_hz)
    assert max_tilt_rad > np.radians(60.0)  # it did tumble: every rotation term was exercised
    assert fast.gyro_bias.tobytes() == ref.gyro_bias.tobytes()
    assert fast.accel_bias.tobytes() == ref.accel_bias.tobytes()


@pytest.mark.parametrize("n,ground", [(1, True), (3, False)])
def test_advance_is_bit_identical_to_the_numpy_reference(n, ground):
    fast, ref = tumbling_sim(n, seed=3, ground=ground), tumbling_sim(n, seed=3, ground=ground)
    fast.battery.sag_v[:] = ref.battery.sag_v[:] = 0.3
    cmd_rng = np.random.default_rng(5)
    for k in range(int(SECONDS * RATE_HZ)):
        cmd = random_commands(cmd_rng, n, fast.model.n_rotors)
        if k % 500 == 0:
            cmd[:] = 0.0  # idle stretches, so the ground contact is exercised too
        fast.sense()
        ref.sense()
        fast.advance(cmd)
        reference_advance(ref, cmd)
        for got, want in ((fast.x, ref.x), (fast.motor_cmd, ref.motor_cmd), (fast.accel_ned_m_s2, ref.accel_ned_m_s2),
                          (fast.wind_ned_m_s, ref.wind_ned_m_s), (fast.battery.current_a, ref.battery.current_a),
                          (fast.battery.consumed_mah, ref.battery.consumed_mah),
                          (fast.battery.voltage_v, ref.battery.voltage_v), (fast.on_ground, ref.on_ground)):
            assert got.tobytes() == want.tobytes(), f"tick {k}"


def test_command_sanitiser_matches_numpy_on_special_values():
    values = np.array([-0.0, 0.0, np.nan, -np.nan, np.inf, -np.inf, 1.0, np.nextafter(1.0, 2.0), -1e-300, 1e-300,
                       0.5, 2.0, -2.0])
    out = np.empty_like(values)
    _sanitize_commands(values, out)
    assert out.tobytes() == np.clip(np.nan_to_num(values), 0.0, 1.0).tobytes()


def test_battery_kernel_matches_numpy_when_flat_and_empty():
    spec = load_vehicle().battery
    fast, ref = Battery(spec, 2), Battery(spec, 2)
    for b in (fast, ref):
        b.consumed_mah[:] = (spec.capacity_mah * 1.2, -10.0)  # past empty, and above full
        b.sag_v[:] = (100.0, 0.0)  # a voltage that would go negative
    cmd = np.array([[1.0] * 6, [0.0] * 6])
    fast.step(cmd, 0.004)
    reference_battery_step(ref, cmd, 0.004)
    for got, want in ((fast.current_a, ref.current_a), (fast.consumed_mah, ref.consumed_mah),
                      (fast.voltage_v, ref.voltage_v)):
        assert got.tobytes() == want.tobytes()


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
