"""The autopilot's compiled HIL codec (autopilot.hil_frames) reads and writes what pymavlink does.

Each datagram is decoded twice, by the compiled parser (SimLink._from_arrays) and by the reference
(fast_mavlink/pymavlink messages through SimLink._decode), into two SimLinks, and the two ticks must
hold the same numbers, bit for bit, and the same absent samples: over a real SITL flight's datagrams,
and over arbitrary field values (NaN, infinities, no fix, off the globe, the battery's unknown markers).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot import hil_frames
from autopilot.hil_link import SimLink, SimTick
from mav6.geo import GeoOrigin
from mav6.link.fast_mavlink import parse as fast_parse
from mav6.link.mavlink_io import new_codec
from mav6.link.urls import UdpAddress, parse_udp_url
from mav6.vehicle import DEFAULT_VEHICLE, load_vehicle
from sitl.hil_link import HilLink
from sitl.lockstep_tick import Answer, LockstepTick
from sitl.simulation import SimConfig, Simulation

ADDR = ("127.0.0.1", 5555)


@pytest.fixture(scope="module")
def pair():
    """(compiled, reference): two SimLinks that never send (their peer is a port nobody reads)."""
    links = [SimLink(UdpAddress("in", "127.0.0.1", 0), want_truth=True) for _ in range(2)]
    yield links
    for link in links:
        link.close()


def compiled(link: SimLink, data: bytes) -> SimTick | None | str:
    link._rx[:len(data)] = data
    flags = hil_frames.parse_tick(link._rx_array, len(data), link._payload, link._values, link._ints)
    if flags == hil_frames.NOT_FAST:
        return "not fast"
    return link._from_arrays(flags, ADDR)


def reference(link: SimLink, data: bytes) -> SimTick | None:
    msgs = fast_parse(link.mav, data)
    return link._decode(msgs, ADDR) if msgs else None


def values(x):
    """A tick as nested plain values (arrays as lists), NaN as a string so that NaN == NaN."""
    if x is None or isinstance(x, (bool, int, str)):
        return x
    if isinstance(x, float):
        return "nan" if math.isnan(x) else x
    if isinstance(x, np.ndarray):
        return [values(v) for v in x.ravel().tolist()] + [str(x.dtype.kind), x.shape]
    if hasattr(x, "__dataclass_fields__"):
        return {k: values(getattr(x, k)) for k in x.__dataclass_fields__}
    return {k: values(getattr(x, k)) for k in x.__slots__} if hasattr(x, "__slots__") else repr(x)


def same(pair, data: bytes) -> None:
    fast, ref = pair
    a = compiled(fast, data)
    assert a != "not fast"
    b = reference(ref, data)
    assert values(a) == values(b)
    assert (fast.last_time_us, fast.bad_datagrams, fast._last_gps_time_us) == \
        (ref.last_time_us, ref.bad_datagrams, ref._last_gps_time_us)


def test_a_sitl_flights_datagrams_decode_as_the_reference(pair):
    v = load_vehicle(DEFAULT_VEHICLE)
    sim = Simulation(v, SimConfig(seed=4))
    sitl = HilLink(parse_udp_url("udpout:127.0.0.1:9", default_mode="out"),
                   GeoOrigin(v.home.lat_deg, v.home.lon_deg, v.home.alt_amsl_m))
    try:
        tick = LockstepTick(sim, sitl)
        tick.sense()
        kinds = set()
        for k in range(300):
            data = bytes(tick.datagram)
            kinds.update(m.get_type() for m in fast_parse(new_codec(0, 0), data))
            same(pair, data)
            tick.controls[:] = 0.7 if k < 200 else 0.4
            tick.step(Answer(True))
        assert kinds == {"HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "BATTERY_STATUS"}
    finally:
        sitl.close()


floats = st.floats(width=32) | st.sampled_from([0.0, math.nan, math.inf, -math.inf, 1013.25])
T = st.integers(1, 2**40)


@settings(max_examples=150, deadline=None)
@given(t=T, imu=st.lists(floats, min_size=13, max_size=13), updated=st.integers(0, 2**13 - 1),
       gps=st.none() | st.tuples(T, st.integers(0, 6), st.integers(-(2**31), 2**31 - 1),
                                 st.integers(-(2**31), 2**31 - 1), st.integers(-32767, 32767)),
       truth=st.none() | st.lists(floats, min_size=7, max_size=7),
       battery=st.none() | st.tuples(st.lists(st.sampled_from([65535, 0, 4100, 3700]), min_size=10, max_size=10),
                                     st.integers(-1, 32767), st.integers(-1, 5000), st.integers(-1, 100)))
def test_any_fields_decode_as_the_reference(pair, t, imu, updated, gps, truth, battery):
    mav = new_codec(1, 200)
    for link in pair:  # each datagram is a new tick of a new run
        link.last_time_us, link._last_gps_time_us, link.peer = -1, -1, None
    frames = mav.hil_sensor_encode(t, *imu, updated, 0).pack(mav)
    if gps is not None:
        gt, fix, lat, lon, vel = gps
        frames += mav.hil_gps_encode(gt, fix, lat, lon, 500_000, 80, 120, abs(vel), vel, -vel, 7, 65535, 9).pack(mav)
    if truth is not None:
        frames += mav.hil_state_quaternion_encode(t, truth[:4], *truth[4:], 473_977_000, 85_455_000, 488_000, 1, -2,
                                                  3, 0, 0, 10, 20, -1000).pack(mav)
    if battery is not None:
        volts, current, consumed, remaining = battery
        frames += mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                                            volts, current, consumed, -1, remaining).pack(mav)
    same(pair, frames)


def test_anything_else_goes_to_the_slow_path(pair):
    fast, _ = pair
    mav = new_codec(1, 200)
    sensor = mav.hil_sensor_encode(4000, *([0.0] * 13), 0, 0).pack(mav)
    other = mav.attitude_encode(0, 0, 0, 0, 0, 0, 0).pack(mav)
    bad_crc = bytearray(sensor)
    bad_crc[-2] ^= 0xFF
    for data in (b"", sensor + other, sensor + sensor, bytes(bad_crc), sensor[:-1], sensor + b"\x00", b"junk"):
        assert compiled(fast, data) == "not fast", data


@settings(max_examples=60, deadline=None)
@given(time_us=st.integers(0, 2**63 - 1), cmd=st.lists(st.floats(0, 1), min_size=6, max_size=16),
       armed=st.booleans())
def test_the_answer_is_pymavlinks(pair, time_us, cmd, armed):
    fast, _ = pair
    fast.peer = None  # (nothing is sent; the stored answer is what would be)
    seq = fast.mav.seq
    fast.answer(time_us, np.array(cmd), armed)
    mav = new_codec(fast.mav.srcSystem, fast.mav.srcComponent)
    mav.seq = seq
    controls = ([float(c) for c in cmd] + [0.0] * 16)[:16] if armed else [0.0] * 16
    mode = 1 | (128 if armed else 0)
    assert fast._answers[time_us] == mav.hil_actuator_controls_encode(time_us, controls, mode, 1).pack(mav)
    assert fast.mav.seq == (seq + 1) % 256
