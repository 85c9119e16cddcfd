"""mav6.hil_wire applies exactly what a real pymavlink encode (SITL) and decode
(autopilot) do to the sensor numbers, so a batch run sees what a lockstep run sees."""

from __future__ import annotations

import numpy as np

from autopilot.hil_link import SimLink
from gcs_tools.batch import wire_samples
from mav6.geo import GeoOrigin
from mav6.link.mavlink_io import parse_datagram
from mav6.link.urls import UdpAddress
from mav6.vehicle import load_vehicle
from sitl.hil_link import HilLink, Truth
from sitl.simulation import SimConfig, Simulation


def test_wire_roundings_equal_a_real_encode_decode():
    v = load_vehicle()
    sim = Simulation(v, SimConfig(seed=3))
    sitl = HilLink(UdpAddress("out", "127.0.0.1", 9), GeoOrigin(v.home.lat_deg, v.home.lon_deg, v.home.alt_amsl_m))
    ap = SimLink(UdpAddress("in", "127.0.0.1", 0))
    rng = np.random.default_rng(0)
    try:
        checked_gps = 0
        for _ in range(60):
            frame = sim.sense()
            truth = Truth(sim.pos_ned_m[0], sim.vel_ned_m_s[0], sim.q_ned_frd[0], sim.omega_frd_rad_s[0],
                          sim.accel_ned_m_s2[0])
            datagram = sitl.encode_tick(frame, truth, heartbeat=False, battery=None)
            tick = ap._decode(parse_datagram(ap.mav, datagram), ("127.0.0.1", 1))
            w = wire_samples(frame, frame.time_us)
            imu, mag, baro, gps = w.imu, w.mag, w.baro, w.gps
            np.testing.assert_array_equal(imu.accel_frd_m_s2, tick.imu.accel_frd_m_s2)
            np.testing.assert_array_equal(imu.gyro_frd_rad_s, tick.imu.gyro_frd_rad_s)
            assert (mag is None) == (tick.mag is None) and (baro is None) == (tick.baro is None)
            if mag is not None:
                np.testing.assert_array_equal(mag.field_frd_gauss, tick.mag.field_frd_gauss)
            if baro is not None:
                np.testing.assert_array_equal(baro.pressure_hpa, tick.baro.pressure_hpa)
                np.testing.assert_array_equal(baro.temperature_c, tick.baro.temperature_c)
            assert (gps is None) == (tick.gps is None)
            if gps is not None:
                checked_gps += 1
                for name in ("lat_deg", "lon_deg", "alt_amsl_m", "vel_ned_m_s", "eph_m", "epv_m"):
                    np.testing.assert_array_equal(getattr(gps, name), getattr(tick.gps, name), err_msg=name)
            sim.advance(rng.uniform(0.55, 0.75, (1, 6)))  # fly a little, so the numbers move
        assert checked_gps >= 2
    finally:
        sitl.close()
        ap.close()
