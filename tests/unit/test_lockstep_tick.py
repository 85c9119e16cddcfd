"""The SITL's one compiled tick (sitl.lockstep_tick) flies what the reference path flies, byte for byte.

The reference is Simulation.sense / Simulation.advance and HilLink.encode_tick (Python, fast_mavlink,
pymavlink's bytes): what the lockstep ran before and what a batch runs. Both fly the same commands here
through turbulence, every kind of fault, a disarm and a hard touchdown, and every datagram and the final
state must be the same bytes. The answer parser takes exactly one clean HIL_ACTUATOR_CONTROLS frame and
hands everything else to the slow path (pymavlink).
"""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from mav6.geo import GeoOrigin
from mav6.link.fast_mavlink import frame as fast_frame
from mav6.link.mavlink_io import new_codec
from mav6.link.urls import parse_udp_url
from mav6.link.wire_arrays import layout
from mav6.vehicle import DEFAULT_VEHICLE, load_vehicle
from sitl.environment import WindConfig
from sitl.faults import FaultSchedule, parse_spec
from sitl.hil_link import HilLink
from sitl.lockstep_tick import Answer, LockstepTick, reference_datagram
from sitl.simulation import SimConfig, Simulation

VEHICLE = load_vehicle(DEFAULT_VEHICLE)
HOME = GeoOrigin(VEHICLE.home.lat_deg, VEHICLE.home.lon_deg, VEHICLE.home.alt_amsl_m)
FAULTS = ["t=1.2 motor=2 thrust=0.5", "t=1.6 gps=off", "t=1.9 gps=on", "t=2.1 mag_bias_gauss=0.1,0,-0.05",
          "t=2.3 imu=freeze", "t=2.5 imu=ok", "t=2.7 baro_step_hpa=1.5", "t=2.9 gust=2,1,0", "t=3.1 motor=4 thrust=0",
          "t=3.3 battery_sag_v=1"]


@pytest.fixture
def links():
    made = []

    def make() -> HilLink:
        link = HilLink(parse_udp_url("udpout:127.0.0.1:9", default_mode="out"), HOME)
        made.append(link)
        return link

    yield make
    for link in made:
        link.close()


def schedule() -> FaultSchedule:
    events = []
    for spec in FAULTS:
        events += parse_spec(spec, 6)
    return FaultSchedule(events)


def test_the_compiled_tick_sends_the_reference_datagrams(links):
    config = SimConfig(seed=7, wind=WindConfig(speed_m_s=5.0, from_deg=135.0, turbulence_m_s=1.0))
    fast, ref = Simulation(VEHICLE, config), Simulation(VEHICLE, config)
    fast_faults, ref_faults = schedule(), schedule()
    tick = LockstepTick(fast, links())
    ref_link = links()
    fast_faults.apply_due(fast)
    tick.sense()
    ref_faults.apply_due(ref)
    expected = reference_datagram(ref, ref_link)
    commands = np.random.default_rng(1)
    landed_hard = kinds = 0
    seen = set()
    for k in range(1250):  # 5 s: climb, hover through the faults, cut the motors (disarmed), fall, land
        got = bytes(tick.datagram)
        assert got == expected, f"tick {k}: the datagrams differ"
        seen.update(m.get_type() for m in new_codec(0, 0).parse_buffer(got) or [])
        t = k / 250
        base = 0.8 if t < 1.0 else 0.56 if t < 3.8 else 0.3
        cmd = np.clip(base + 0.05 * commands.standard_normal(16), 0.0, 1.0)
        armed = not 4.0 <= t < 4.2
        tick.controls[:] = cmd
        answer = Answer(armed)
        if fast_faults.events and fast_faults.events[0].t_us <= fast.time_us + fast.period_us:
            tick.advance(answer)
            fast_faults.apply_due(fast)
            tick.sense()
        else:
            tick.step(answer)
        ref.advance((cmd[:6] if armed else np.zeros(6))[None, :])
        ref_faults.apply_due(ref)
        expected = reference_datagram(ref, ref_link)
        landed_hard += bool(ref._levelled)
        kinds = len(ref_faults.applied)
    assert kinds == len(FAULTS)
    assert seen == {"HEARTBEAT", "HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "BATTERY_STATUS"}
    assert landed_hard >= 1, "the flight must end in a touchdown the gear levels (the gyro's extra rate)"
    assert np.array_equal(fast.x, ref.x) and fast.tick == ref.tick
    assert np.array_equal(fast.battery.consumed_mah, ref.battery.consumed_mah)
    assert np.array_equal(fast.sensors.gyro_bias, ref.sensors.gyro_bias)
    assert fast.rng.standard_normal() == ref.rng.standard_normal()  # the same draws, in the same order


def answer_frame(time_us: int, controls, mode: int = 128, signing_key: bytes | None = None) -> bytes:
    mav = new_codec(1, 1)
    if signing_key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = signing_key, True, 0
    return mav.hil_actuator_controls_encode(time_us, controls, mode, 1).pack(mav)


def parsed(tick: LockstepTick, data: bytes):
    tick.rx[:len(data)] = data
    return tick.parse(len(data))


@settings(max_examples=60, deadline=None)
@given(time_us=st.integers(0, 2**63 - 1), controls=st.lists(st.floats(-2, 2, width=32), min_size=16, max_size=16),
       mode=st.integers(0, 255))
def test_the_parser_reads_what_pymavlink_packs(time_us, controls, mode):
    sim = Simulation(VEHICLE, SimConfig())
    link = HilLink(parse_udp_url("udpout:127.0.0.1:9", default_mode="out"), HOME)
    try:
        tick = LockstepTick(sim, link)
        # trailing zero controls are trimmed from the payload (MAVLink 2): zero-extended back
        assert parsed(tick, answer_frame(time_us, controls, mode)) == (1, time_us, mode)
        assert tick.controls.tolist() == [float(np.float32(c)) for c in controls]
    finally:
        link.close()


def test_the_parser_hands_anything_else_to_the_slow_path(links):
    tick = LockstepTick(Simulation(VEHICLE, SimConfig()), links())
    good = answer_frame(4000, [0.5] * 16)
    assert parsed(tick, good)[0] == 1
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 1
    nan = answer_frame(4000, [math.nan] + [0.5] * 15)
    inject = fast_frame(new_codec(1, 1), "HIL_SENSOR", 0, *([0.0] * 13), 0, 0)
    for data in (bytes(bad_crc), good[:-1], good + b"\x00", good + good, nan, inject, b"", b"\xfd",
                 answer_frame(4000, [0.5] * 16, signing_key=b"k" * 32)):
        assert parsed(tick, data) == (0, 0, 0), data


def test_a_datagram_the_parser_refuses_still_answers_through_pymavlink(links):
    """An answer with an INJECT_FAILURE beside it (the autopilot forwards a ground station's) is read by
    the slow path: the answer's controls and the injection both arrive."""
    sitl_side = links()
    tick = LockstepTick(Simulation(VEHICLE, SimConfig()), sitl_side)
    port = sitl_side.sock.getsockname()[1]
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        autopilot.bind(("127.0.0.1", 0))
        sitl_side.autopilot = parse_udp_url(f"udpout:127.0.0.1:{autopilot.getsockname()[1]}", default_mode="out")
        mav = new_codec(1, 1)
        inject = mav.command_long_encode(1, 200, mavlink.MAV_CMD_INJECT_FAILURE, 0, 1, 0, 2, 0, 0, 0, 0).pack(mav)
        autopilot.sendto(answer_frame(8000, [0.25] * 16) + inject, ("127.0.0.1", port))
        assert sitl_side.wait(5.0)
        answer = tick.receive(8000)
        assert answer is not None and answer.armed and answer.injections == ((1, 0, 2),)
        assert tick.controls.tolist() == [0.25] * 16
    finally:
        autopilot.close()


def test_every_field_the_kernel_writes_is_pymavlinks():
    """The layout is read from pymavlink: an unknown field or another type is refused at import."""
    hs = layout("HIL_SENSOR")
    assert hs.at("xacc", "f") == 8 and hs.size == 65
    with pytest.raises(TypeError):
        hs.at("xacc", "i")
    with pytest.raises(KeyError):
        hs.at("no_such_field", "f")
    with pytest.raises(TypeError, match="aligned"):
        layout("HIL_GPS").at("yaw", "H")  # an extension field at an odd byte
