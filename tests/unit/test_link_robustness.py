"""Bad input on each link, in process (issue 7): the simulator links on both sides, the
ground-station link with every handled message type at absurd values, and MAVLink 2 signing."""

from __future__ import annotations

import math
import select
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs.fake import FakeVehicle
from autopilot.gcs.link import GcsLink
from autopilot.gcs.testing import LinkHarness
from autopilot.gcs.transport import LinkError, load_signing_key
from autopilot.hil_link import SimLink
from mav6.geo import GeoOrigin
from mav6.link.mavlink_io import MAX_ITEMS_PER_DATAGRAM, new_codec, parse_datagram, parse_frames
from mav6.link.urls import UdpAddress, parse_udp_url
from sitl.hil_link import HilLink
from tests.fuzz_inputs import ALL_CLASSES, Fuzzer, any_message

M = mavlink
KEY = bytes(range(100, 132))


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def settle(sock_fileno: int, timeout_s: float = 0.2) -> None:
    select.select([sock_fileno], [], [], timeout_s)


# --- parsing ---------------------------------------------------------------------------------


@pytest.mark.parametrize("data", [
    bytes([0xFE, 0, 0, 0, 0, 0, 0, 0]) * 8000,  # 64 KiB of minimal v1 frames
    bytes([0xFD, 0, 0]) * 21000,
    bytes([0xFD]) * 65507,
])
def test_a_crafted_64k_datagram_costs_a_bounded_parse(data):
    mav = new_codec(1, 1)
    t0 = time.perf_counter()
    items = parse_frames(mav, data)
    assert time.perf_counter() - t0 < 0.05  # unbounded, the first takes ~0.2 s
    assert len(items) <= MAX_ITEMS_PER_DATAGRAM
    assert parse_datagram(mav, data) == []


def test_an_unknown_id_with_a_plausible_crc_is_not_a_message():
    fz = Fuzzer(3)
    mav = new_codec(1, 1)
    for _ in range(200):
        assert parse_datagram(mav, fz.unknown_id()) == []


def test_parsing_never_raises_and_a_good_datagram_after_garbage_still_parses():
    fz = Fuzzer(11)
    mav = new_codec(1, 1)
    good = new_codec(1, 200).heartbeat_encode(2, 0, 0, 0, 0).pack(new_codec(1, 200))
    for _ in range(3000):
        parse_datagram(mav, fz.datagram())
        if fz.rng.random() < 0.05:
            assert [m.get_type() for m in parse_datagram(mav, good)] == ["HEARTBEAT"]


# --- autopilot side of the simulator link ----------------------------------------------------


def hil_sensor(mav, t_us: int, acc=(0.0, 0.0, -9.81), mag=(0.2, 0.0, 0.4), pressure=955.0) -> bytes:
    return mav.hil_sensor_encode(t_us, *acc, 0.0, 0.0, 0.0, *mag, pressure, 0.0, 480.0, 15.0,
                                 0b111 | 0b111 << 3 | 0b111 << 6 | 1 << 9 | 1 << 11 | 1 << 12, 0).pack(mav)


def hil_gps(mav, t_us: int, lat: int = 473977420, lon: int = 85455940) -> bytes:
    return mav.hil_gps_encode(t_us, 3, lat, lon, 488000, 100, 100, 0, 0, 0, 0, 65535, 10, 0, 0).pack(mav)


@pytest.fixture
def sim_link():
    link = SimLink(UdpAddress("in", "127.0.0.1", 0))  # any free port
    yield link
    link.close()


def receive(link: SimLink) -> list:
    settle(link.fileno())
    time.sleep(0.01)
    return link.receive()


def test_the_sitl_is_the_first_sender_of_a_valid_hil_sensor_and_nobody_else(sim_link):
    mav = new_codec(1, 200)
    addr = sim_link.sock.getsockname()
    sitl, intruder = udp_socket(), udp_socket()
    intruder.sendto(hil_sensor(mav, 4000, acc=(math.nan, 0.0, -9.8)), addr)  # not valid: does not latch
    assert receive(sim_link) == [] and sim_link.peer is None
    sitl.sendto(hil_sensor(mav, 4000), addr)
    assert [t.imu.time_us for t in receive(sim_link)] == [4000]
    assert sim_link.peer == sitl.getsockname()
    sim_link.answer(4000, np.full(6, 0.5), True)
    settle(sitl.fileno())
    assert parse_datagram(mav, sitl.recv(4096))[0].time_usec == 4000
    # another sender: neither its ticks nor its resends count, nor does it get an answer
    intruder.setblocking(False)
    for t in (8000, 4000, 2**63):
        intruder.sendto(hil_sensor(mav, t), addr)
    assert receive(sim_link) == [] and sim_link.foreign_datagrams == 3
    with pytest.raises(BlockingIOError):
        intruder.recv(4096)
    sitl.sendto(hil_sensor(mav, 8000), addr)
    assert [t.imu.time_us for t in receive(sim_link)] == [8000]
    sitl.close()
    intruder.close()


def test_non_finite_or_absurd_fields_from_the_sitl_drop_only_their_sample(sim_link):
    mav = new_codec(1, 200)
    addr = sim_link.sock.getsockname()
    sitl = udp_socket()
    sitl.sendto(hil_sensor(mav, 4000) + hil_gps(mav, 4000), addr)
    (t,) = receive(sim_link)
    assert t.mag is not None and t.baro is not None and t.gps is not None
    sitl.sendto(hil_sensor(mav, 8000, mag=(math.nan, 0, 0), pressure=math.inf) + hil_gps(mav, 8000, lat=-2**31),
                addr)
    (t,) = receive(sim_link)
    assert t.mag is None and t.baro is None and t.gps is None
    sitl.sendto(hil_sensor(mav, 12000, acc=(0.0, math.inf, 0.0)), addr)  # no IMU, no tick
    assert receive(sim_link) == [] and sim_link.last_time_us == 8000
    sitl.close()


def test_fuzz_from_the_sitl_itself_never_raises_and_every_tick_is_finite(sim_link):
    mav = new_codec(1, 200)
    addr = sim_link.sock.getsockname()
    sitl = udp_socket()
    sitl.sendto(hil_sensor(mav, 1), addr)
    receive(sim_link)
    fz = Fuzzer(21, any_message)
    ticks = []
    for i in range(3000):
        sitl.sendto(fz.datagram(), addr)
        if i % 50 == 0:
            ticks += sim_link.receive()
    ticks += receive(sim_link)
    for t in ticks:
        assert np.all(np.isfinite(t.imu.accel_frd_m_s2)) and np.all(np.isfinite(t.imu.gyro_frd_rad_s))
        for s in (t.mag, t.baro):
            assert s is None or all(np.all(np.isfinite(v)) for v in vars(s).values() if isinstance(v, np.ndarray))
    sitl.close()


# --- SITL side of the simulator link ---------------------------------------------------------


def test_the_sitl_takes_answers_only_from_the_autopilot_and_only_finite_ones():
    autopilot, intruder = udp_socket(), udp_socket()
    ap_addr = parse_udp_url(f"udpout:127.0.0.1:{autopilot.getsockname()[1]}")
    link = HilLink(ap_addr, GeoOrigin(47.4, 8.5, 488.0))
    here = ("127.0.0.1", link.sock.getsockname()[1])
    mav = new_codec(1, 1)

    def answer(t_us: int, value: float) -> bytes:
        return mav.hil_actuator_controls_encode(t_us, [value] * 16, 129, 1).pack(mav)

    intruder.sendto(answer(4000, 1.0), here)  # the right time, the wrong sender
    autopilot.sendto(answer(4000, math.nan), here)
    autopilot.sendto(answer(4000, 0.25), here)
    settle(link.sock.fileno())
    time.sleep(0.02)
    cmds = link.receive()
    assert [(c.time_us, float(c.motor_cmd[0])) for c in cmds] == [(4000, 0.25)]
    assert link.foreign_datagrams == 1 and link.bad_datagrams == 1
    fz = Fuzzer(5, any_message)
    for _ in range(2000):
        autopilot.sendto(fz.datagram(), here)
    time.sleep(0.05)
    for _ in range(5):
        for c in link.receive():
            assert np.all(np.isfinite(c.motor_cmd))
    link.close()
    autopilot.close()
    intruder.close()


def test_the_sitl_reads_up_to_the_answer_it_waits_for_and_leaves_the_rest_queued():
    autopilot = udp_socket()
    link = HilLink(parse_udp_url(f"udpout:127.0.0.1:{autopilot.getsockname()[1]}"), GeoOrigin(47.4, 8.5, 488.0))
    here = ("127.0.0.1", link.sock.getsockname()[1])
    mav = new_codec(1, 1)
    for t_us in (4000, 8000, 12000):  # a late duplicate of the last answer, the one awaited, the next one
        autopilot.sendto(mav.hil_actuator_controls_encode(t_us, [0.5] * 16, 129, 1).pack(mav), here)
    settle(link.sock.fileno())  # (loopback queues each datagram within its sendto)
    assert [c.time_us for c in link.receive(until_time_us=8000)] == [4000, 8000]
    assert [c.time_us for c in link.receive()] == [12000]
    assert link.receive() == []
    link.close()
    autopilot.close()


def test_the_autopilot_takes_one_tick_a_turn_and_the_rest_waits_in_the_socket(sim_link):
    mav = new_codec(1, 200)
    sitl = udp_socket()
    for t_us in (4000, 8000, 12000):
        sitl.sendto(hil_sensor(mav, t_us), sim_link.sock.getsockname())
    settle(sim_link.fileno())
    assert [t.imu.time_us for t in sim_link.receive(limit=1)] == [4000]
    assert select.select([sim_link.fileno()], [], [], 0)[0]  # the next one is still there
    assert [t.imu.time_us for t in sim_link.receive(limit=1)] == [8000]
    assert [t.imu.time_us for t in sim_link.receive()] == [12000]
    assert sim_link.receive() == []
    sitl.close()


# --- ground-station link -------------------------------------------------------------------


def test_every_handled_message_with_absurd_fields_never_breaks_a_handler():
    vehicle = FakeVehicle()
    link = GcsLink(vehicle, ("127.0.0.1", 0), ("127.0.0.1", 9))
    handled = [c for c in ALL_CLASSES if c.id in link._dispatch]

    def targeted(fz: Fuzzer):
        cls = fz.rng.choice(handled)
        fixed = {f: fz.rng.choice([0, 1]) for f in ("target_system", "target_component") if f in cls.fieldnames}
        if "command" in cls.fieldnames:
            fixed["command"] = fz.rng.choice([*link.commands._handlers, fz.rng.randint(0, 65535)])
        return fz.message(cls, **fixed)

    fz = Fuzzer(8, targeted)
    s = udp_socket()
    now = 0.0
    for i in range(4000):
        s.sendto(fz.datagram(), link.local_address)
        if i % 20 == 0:
            now += 0.05
            link.poll(now)
            link.tick(now)
    link.poll(now + 1.0)
    assert link.handler_errors == 0
    assert link.udp.stats.messages_in > 1000  # the handlers really ran
    link.close()
    s.close()


# --- signing ----------------------------------------------------------------------------------


class SignedHarness(LinkHarness):
    def __init__(self, key: bytes | None) -> None:
        super().__init__(signing_key=key)


@pytest.fixture
def signed():
    h = SignedHarness(KEY)
    yield h
    h.close()


def arm(h: LinkHarness) -> None:
    h.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def test_signed_link_refuses_unsigned_commands_with_one_statustext_and_takes_signed_ones(signed):
    hb = signed.wait("HEARTBEAT")
    assert hb is not None and hb._header.incompat_flags & M.MAVLINK_IFLAG_SIGNED
    for _ in range(3):
        arm(signed)
        signed.mav.param_set_send(1, 1, b"TST_FLOAT", 2.5, M.MAV_PARAM_TYPE_REAL32)
    got = signed.collect(0.5)
    assert not [m for m in got if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE")]
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert texts == ["Unsigned message refused: COMMAND_LONG"]  # one, however many were refused
    assert not signed.vehicle.armed and signed.vehicle.params["TST_FLOAT"] == 1.5
    assert signed.link.udp.stats.refused_in == 6
    signed.client.setup_signing(KEY, sign_outgoing=True)
    arm(signed)
    ack = signed.wait("COMMAND_ACK")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and signed.vehicle.armed


def test_only_a_signed_gcs_heartbeat_counts_for_the_link_loss_failsafe(signed):
    signed.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    signed.collect(0.2)
    assert signed.vehicle.gcs_heartbeats == 0
    signed.client.setup_signing(KEY, sign_outgoing=True)
    signed.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    signed.collect(0.2)
    assert signed.vehicle.gcs_heartbeats == 1


def test_a_wrongly_signed_frame_with_a_future_timestamp_cannot_lock_out_the_ground_station(signed):
    forger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # the real client's identity
    forger.signing.secret_key, forger.signing.sign_outgoing = bytes(32), True
    forger.signing.link_id, forger.signing.timestamp = 0, 2**48 - 10  # far in the future
    signed.send_raw(forger.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                    .pack(forger))
    signed.collect(0.2)
    assert not signed.vehicle.armed
    signed.client.setup_signing(KEY, sign_outgoing=True, link_id=0)
    arm(signed)
    ack = signed.wait("COMMAND_ACK")
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_a_replayed_signed_command_is_refused(signed):
    signed.client.setup_signing(KEY, sign_outgoing=True)
    frame = signed.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0) \
        .pack(signed.mav)
    signed.vehicle.armed = True
    signed.send_raw(frame)
    assert signed.wait("COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED and not signed.vehicle.armed
    signed.vehicle.armed = True
    signed.send_raw(frame)  # the same bytes again
    assert signed.wait("COMMAND_ACK", timeout_s=0.5) is None and signed.vehicle.armed


def test_a_keyless_client_reads_everything_and_may_read_parameters():
    h = SignedHarness(KEY)
    try:
        h.mav.param_request_read_send(1, 1, b"TST_FLOAT", -1)
        pv = h.wait("PARAM_VALUE", lambda m: m.param_id == "TST_FLOAT")
        assert pv is not None and pv.param_value == 1.5
        assert h.wait("HEARTBEAT") is not None
    finally:
        h.close()


def test_without_a_key_nothing_changes():
    h = SignedHarness(None)
    try:
        arm(h)
        ack = h.wait("COMMAND_ACK")
        assert ack.result == M.MAV_RESULT_ACCEPTED
        hb = h.wait("HEARTBEAT")
        assert not hb._header.incompat_flags & M.MAVLINK_IFLAG_SIGNED
    finally:
        h.close()


def test_signing_key_files(tmp_path):
    hexfile, raw, bad = tmp_path / "k.hex", tmp_path / "k.bin", tmp_path / "k.bad"
    hexfile.write_text("  " + KEY.hex().upper() + "\n")
    raw.write_bytes(KEY)
    bad.write_text("abcd\n")
    assert load_signing_key(hexfile) == KEY and load_signing_key(raw) == KEY
    with pytest.raises(LinkError, match="64 hex digits or 32 raw bytes"):
        load_signing_key(bad)
    with pytest.raises(LinkError, match="cannot read"):
        load_signing_key(tmp_path / "missing")


def test_mavutil_signs_as_the_readme_says(monkeypatch):
    # MAVLink 2 from the start, as the README tells a pymavlink user (mavutil's default is MAVLink 1 until it
    # hears a MAVLink 2 frame; this test hears none): on its own this test once relied on another module
    # having set MAVLINK20 before mavutil was first imported
    before = mavutil.current_dialect
    monkeypatch.setenv("MAVLINK20", "1")
    mavutil.set_dialect("common")
    try:
        c = mavutil.mavlink_connection("udpout:127.0.0.1:9", source_system=255)
        c.setup_signing(KEY, sign_outgoing=True)
        buf = c.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(c.mav)
        assert buf[2] & M.MAVLINK_IFLAG_SIGNED and len(buf) == struct.calcsize("<BBBBBBBHB") + 9 + 2 + 13
        c.close()
    finally:
        monkeypatch.undo()
        mavutil.set_dialect(before)  # (the dialect of the environment the other tests of this worker chose)
