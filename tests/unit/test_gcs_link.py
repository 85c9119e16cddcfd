"""GcsLink over real UDP with pymavlink clients: identity, modes, commands, robustness, streams."""

from __future__ import annotations

import math
import random
import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs import px4_modes
from autopilot.gcs.fake import FakeVehicle
from autopilot.gcs.interface import (
    FailureType,
    FailureUnit,
    FlightMode,
    LandedState,
    MavResult,
    Severity,
    VehicleInterface,
)
from autopilot.gcs.link import GcsLink, GcsLinkSet, LinkError, decode_rc_override, split_statustext
from autopilot.gcs.testing import LinkHarness, client_port, point_client_at, udp_client
from mav6.link.ports import Ports

M = mavlink
TEST_INSTANCE = 47  # an unusual -i offset, so a running stack on instance 0 is not disturbed


@pytest.fixture
def h():
    harness = LinkHarness()
    yield harness
    harness.close()


def command_long(h: LinkHarness, cmd: int, *params: float, target_system: int = 1, target_component: int = 1):
    p = list(params) + [0.0] * (7 - len(params))
    h.mav.command_long_send(target_system, target_component, cmd, 0, *p)


def ack_for(h: LinkHarness, cmd: int, timeout_s: float = 3.0):
    return h.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s)


# --- identity -------------------------------------------------------------------


def test_fake_vehicle_implements_the_protocol():
    assert isinstance(FakeVehicle(), VehicleInterface)


def test_heartbeat_identity(h):
    hb = h.wait("HEARTBEAT")
    assert hb is not None
    assert hb.type == M.MAV_TYPE_HEXAROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert mavutil.mode_string_v10(hb) == "POSCTL"


def test_heartbeat_armed_bit_and_active(h):
    h.vehicle.armed = True
    hb = h.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE


@pytest.mark.parametrize("mode", list(FlightMode))
def test_mavutil_decodes_every_mode_name(mode):
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_HEXAROTOR, M.MAV_AUTOPILOT_PX4, px4_modes.encode_base_mode(False),
                                     px4_modes.encode_custom_mode(mode), M.MAV_STATE_STANDBY, 3)
    name = mavutil.mode_string_v10(hb)
    assert name == px4_modes.mode_name(mode)
    # and set_mode(name) in pymavlink sends exactly our numbers, which decode back
    base, main, sub = mavutil.px4_map[name]
    assert px4_modes.decode_set_mode(base, main, sub) == mode
    assert px4_modes.decode_custom_mode(px4_modes.encode_custom_mode(mode)) == mode


def test_unavailable_modes_decode_to_none():
    assert px4_modes.decode_main_sub(px4_modes.Px4MainMode.ACRO, 0) is None
    assert px4_modes.decode_main_sub(px4_modes.Px4MainMode.AUTO, 0) is None
    assert px4_modes.decode_main_sub(px4_modes.Px4MainMode.AUTO, px4_modes.Px4AutoSubMode.PRECLAND) is None
    assert px4_modes.decode_main_sub(px4_modes.Px4MainMode.POSCTL, 1) is None  # orbit


@pytest.mark.parametrize("name,mode", [("LOITER", FlightMode.AUTO_LOITER), ("MISSION", FlightMode.AUTO_MISSION),
                                       ("OFFBOARD", FlightMode.OFFBOARD), ("ALTCTL", FlightMode.ALTCTL)])
def test_pymavlink_set_mode_reaches_vehicle(h, name, mode):
    assert h.wait("HEARTBEAT") is not None  # set_mode needs to have seen a PX4 heartbeat
    h.client.set_mode(name)
    ack = ack_for(h, M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    assert h.vehicle.mode == mode
    hb = h.wait("HEARTBEAT", lambda m: mavutil.mode_string_v10(m) == name, 2.0)
    assert hb is not None


def test_set_mode_message(h):
    h.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_modes.encode_custom_mode(FlightMode.AUTO_RTL))
    assert h.wait("HEARTBEAT", lambda m: mavutil.mode_string_v10(m) == "RTL") is not None
    assert h.vehicle.mode == FlightMode.AUTO_RTL


def test_set_unavailable_mode_is_unsupported(h):
    command_long(h, M.MAV_CMD_DO_SET_MODE, 1, px4_modes.Px4MainMode.ACRO, 0)
    ack = ack_for(h, M.MAV_CMD_DO_SET_MODE)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert h.wait("STATUSTEXT") is not None
    assert h.vehicle.log.named("set_mode") == []


def test_request_autopilot_version(h):
    command_long(h, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    ack = ack_for(h, M.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    v = h.wait("AUTOPILOT_VERSION")
    assert v is not None
    need = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
    assert v.capabilities & need == need
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE  # fence items are honoured (issue 18)
    major, minor = v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF
    assert (major, minor) >= (1, 15)
    assert v.flight_sw_version & 0xFF == M.FIRMWARE_VERSION_TYPE_OFFICIAL


@pytest.mark.parametrize("mid", [435, 436])
def test_available_modes_unsupported(h, mid):
    command_long(h, M.MAV_CMD_REQUEST_MESSAGE, mid)
    assert ack_for(h, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize(("cmd", "params"), [(M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION,)),
                                             (M.MAV_CMD_GET_HOME_POSITION, ())])  # (the deprecated form MAVProxy sends)
def test_request_home_position(h, cmd, params):
    command_long(h, cmd, *params)
    assert ack_for(h, cmd).result == M.MAV_RESULT_ACCEPTED
    hp = h.wait("HOME_POSITION")
    assert hp.latitude == round(h.vehicle.home.lat_deg * 1e7) and hp.altitude == 488000


# --- commands ---------------------------------------------------------------------


def test_unknown_command_unsupported(h):
    command_long(h, M.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack_for(h, M.MAV_CMD_DO_SET_SERVO).result == M.MAV_RESULT_UNSUPPORTED
    h.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_SET_ROI_LOCATION, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ack_for(h, M.MAV_CMD_DO_SET_ROI_LOCATION).result == M.MAV_RESULT_UNSUPPORTED


def test_a_ping_request_is_answered_to_its_sender_and_an_answer_is_not(h):
    h.mav.ping_send(123456789, 42, 0, 0)  # a request: both targets 0
    pong = h.wait("PING")
    assert pong is not None
    assert (pong.time_usec, pong.seq) == (123456789, 42)
    assert (pong.target_system, pong.target_component) == (h.mav.srcSystem, h.mav.srcComponent)
    assert pong.get_srcSystem() == 1 and pong.get_srcComponent() == 1
    h.mav.ping_send(5, 6, 1, 1)  # somebody's answer to our own ping (we send none): no reply
    assert h.wait("PING", timeout_s=0.5) is None


def test_command_for_other_system_ignored(h):
    command_long(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=2)
    command_long(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=200)
    # a later request to us is answered, and nothing before it was
    command_long(h, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack_for(h, M.MAV_CMD_REQUEST_MESSAGE) is not None
    assert ack_for(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.2) is None
    assert h.vehicle.log.named("arm") == []
    assert not h.vehicle.armed


def test_arm_disarm_and_force(h):
    h.vehicle.prearm_ok = False
    command_long(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_for(h, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_DENIED
    st = h.wait("STATUSTEXT")
    assert st.severity == Severity.CRITICAL and "pre-arm" in st.text
    command_long(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    assert ack_for(h, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    assert h.vehicle.log.named("arm")[-1] == (True, True)
    assert h.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None


def test_takeoff_altitude_is_amsl(h):
    command_long(h, M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, 488.0 + 12.5)
    assert ack_for(h, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    alt_rel, lat, lon, yaw = h.vehicle.log.named("takeoff")[-1]
    assert alt_rel == pytest.approx(12.5) and lat is None and lon is None and yaw is None
    command_long(h, M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack_for(h, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    assert h.vehicle.log.named("takeoff")[-1][0] is None  # NaN: MIS_TAKEOFF_ALT
    command_long(h, M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan, 10.0)  # below home
    assert ack_for(h, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_DENIED
    assert h.wait("STATUSTEXT", lambda m: m.text.startswith("Takeoff denied")) is not None  # first chunk


def test_reposition_command_int_frames(h):
    lat, lon = 47.3980, 8.5460
    h.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
                           int(lat * 1e7), int(lon * 1e7), 500.0)
    assert ack_for(h, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    rlat, rlon, ralt, ryaw, rspeed = h.vehicle.log.named("reposition")[-1]
    assert rlat == pytest.approx(lat, abs=1e-7) and rlon == pytest.approx(lon, abs=1e-7)
    assert ralt == 500.0 and math.isnan(ryaw) and math.isnan(rspeed)
    h.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, 3.0, 1, 0,
                           0.5, int(lat * 1e7), int(lon * 1e7), 20.0)
    assert ack_for(h, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    _, _, ralt, ryaw, rspeed = h.vehicle.log.named("reposition")[-1]
    assert ralt == pytest.approx(508.0) and ryaw == pytest.approx(0.5) and rspeed == 3.0
    # QGC's "pause": COMMAND_LONG with every coordinate NaN = hold here
    command_long(h, M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack_for(h, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    assert all(math.isnan(v) for v in h.vehicle.log.named("reposition")[-1][:4])
    h.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0,
                           int(lat * 1e7), int(lon * 1e7), 20.0)
    assert ack_for(h, M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_UNSUPPORTED


def test_inject_failure_needs_sys_failure_en(h):
    command_long(h, M.MAV_CMD_INJECT_FAILURE, 4, 1, 0)
    assert ack_for(h, M.MAV_CMD_INJECT_FAILURE).result == M.MAV_RESULT_DENIED
    assert "SYS_FAILURE_EN" in h.wait("STATUSTEXT").text
    h.vehicle.params.set("SYS_FAILURE_EN", 1)
    command_long(h, M.MAV_CMD_INJECT_FAILURE, 4, 1, 0)
    assert ack_for(h, M.MAV_CMD_INJECT_FAILURE).result == M.MAV_RESULT_ACCEPTED
    assert h.vehicle.log.named("inject_failure") == [(4, 1, 0)]


def test_simple_commands_reach_vehicle(h):
    for cmd, call in [(M.MAV_CMD_NAV_LAND, "land"), (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, "return_to_launch")]:
        command_long(h, cmd)
        assert ack_for(h, cmd).result == M.MAV_RESULT_ACCEPTED
        assert h.vehicle.log.named(call)
    command_long(h, M.MAV_CMD_DO_CHANGE_SPEED, 1, 4.5, -1)
    assert ack_for(h, M.MAV_CMD_DO_CHANGE_SPEED).result == M.MAV_RESULT_ACCEPTED
    assert h.vehicle.log.named("change_speed") == [(4.5,)]
    command_long(h, M.MAV_CMD_MISSION_START, 0, 0)
    ack = ack_for(h, M.MAV_CMD_MISSION_START)
    assert ack.result == M.MAV_RESULT_DENIED  # no mission in the fake
    assert h.wait("STATUSTEXT", lambda m: "no mission" in m.text) is not None


def test_every_command_acked_once(h):
    command_long(h, M.MAV_CMD_NAV_LAND)
    command_long(h, M.MAV_CMD_NAV_LAND)
    assert ack_for(h, M.MAV_CMD_NAV_LAND) is not None
    assert ack_for(h, M.MAV_CMD_NAV_LAND) is not None
    assert ack_for(h, M.MAV_CMD_NAV_LAND, 0.2) is None


# --- offboard and RC ----------------------------------------------------------------


def test_offboard_local_ned(h):
    mask = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    h.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, 1.0, 2.0, -3.0,
                                             0, 0, 0, 0, 0, 0, 0.25, 0)
    for _ in range(200):
        h.pump()
        if h.vehicle.offboard is not None:
            break
    sp = h.vehicle.offboard
    assert sp is not None and sp.pos_ned_m == (1.0, 2.0, -3.0) and sp.yaw_rad == 0.25 and sp.vel_ned_m_s is None


def test_offboard_global_relative(h):
    mask = 0b111111000 | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    home = h.vehicle.home
    h.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
                                              int(home.lat_deg * 1e7), int(home.lon_deg * 1e7), 5.0,
                                              0, 0, 0, 0, 0, 0, 0, 0)
    for _ in range(200):
        h.pump()
        if h.vehicle.offboard is not None:
            break
    sp = h.vehicle.offboard
    assert sp is not None and math.isnan(sp.yaw_rad)
    assert sp.pos_ned_m == pytest.approx((0.0, 0.0, -5.0), abs=0.02)


def test_rc_override_decoding():
    u = 0xFFFF
    msg = M.MAVLink_rc_channels_override_message(1, 1, 1500, 0, u, 1900, 1000, 0, 0, 0,
                                                 0, u, u - 1, 1234, 0, 0, 0, 0, 0, u - 1)
    ch = decode_rc_override(msg)
    assert len(ch) == 18
    assert ch[:4] == (1500, 0, None, 1900)  # 0 releases 1-8, UINT16_MAX leaves unchanged
    assert ch[8] is None and ch[9] is None  # 0 and UINT16_MAX ignore on 9-18
    assert ch[10] == 0 and ch[11] == 1234 and ch[17] == 0  # UINT16_MAX-1 releases on 9-18


def test_rc_override_only_for_our_system(h):
    h.mav.rc_channels_override_send(2, 1, 1600, 1500, 1500, 1500, 0, 0, 0, 0)
    h.mav.rc_channels_override_send(1, 0, 1700, 1500, 1500, 1500, 0, 0, 0, 0)
    for _ in range(200):
        h.pump()
        if h.vehicle.rc is not None:
            break
    assert [o.channels_us[0] for (o,) in h.vehicle.log.named("rc_override")] == [1700]


# --- robustness ---------------------------------------------------------------------


def test_garbage_then_normal_request(h):
    rng = random.Random(1)
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0).pack(h.client.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown_id = bytearray(good)
    unknown_id[7:10] = (60000).to_bytes(3, "little")
    datagrams = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(50)]
    datagrams += [good[:n] for n in (1, 5, 10, len(good) - 1)]  # truncated frames
    datagrams += [bytes(bad_crc), bytes(unknown_id), b"", b"\xfd", b"\xfe\xff" * 100,
                  b"\xfd\x09\x00\x00" + b"\x00" * 300]
    for d in datagrams:
        h.send_raw(d)
        h.pump(0)
    command_long(h, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack_for(h, M.MAV_CMD_REQUEST_MESSAGE) is not None
    assert h.link.udp.stats.bad_data_in > 0
    assert h.link.handler_errors == 0


def test_malformed_fields_do_not_stop_the_link(h):
    # NaN / absurd parameters in otherwise valid frames
    command_long(h, M.MAV_CMD_MISSION_START, math.nan, math.inf)
    command_long(h, M.MAV_CMD_DO_SET_MISSION_CURRENT, math.inf)
    command_long(h, M.MAV_CMD_REQUEST_MESSAGE, math.nan)
    command_long(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, math.nan)
    for cmd in (M.MAV_CMD_MISSION_START, M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_REQUEST_MESSAGE,
                M.MAV_CMD_SET_MESSAGE_INTERVAL):
        assert ack_for(h, cmd) is not None
    assert h.link.handler_errors == 0


def test_statustext_chunking():
    chunks = split_statustext("é" * 40)
    assert all(len(c) <= 50 for c in chunks) and b"".join(chunks).decode() == "é" * 40
    assert split_statustext("short") == [b"short"]


# --- streams ------------------------------------------------------------------------


def _count(msgs, msg_type: str) -> int:
    return sum(1 for m in msgs if m.get_type() == msg_type)


def test_default_streams_present(h):
    msgs = h.collect(1.2)
    for t in ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
              "GLOBAL_POSITION_INT", "GPS_RAW_INT", "VFR_HUD", "EXTENDED_SYS_STATE", "HOME_POSITION",
              "BATTERY_STATUS", "MISSION_CURRENT", "RC_CHANNELS", "SERVO_OUTPUT_RAW", "NAMED_VALUE_INT"):
        assert _count(msgs, t) >= 1, t
    assert 18 <= _count(msgs, "ATTITUDE") <= 26
    names = {m.name for m in msgs if m.get_type() == "NAMED_VALUE_INT"}
    assert names == {"PHASE", "AXMODE"}
    ss = next(m for m in msgs if m.get_type() == "SYS_STATUS")
    assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
    assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO


def test_set_message_interval_changes_rate(h):
    command_long(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 200_000)  # 5 Hz
    assert ack_for(h, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    assert 4 <= _count(h.collect(1.0), "ATTITUDE") <= 7
    command_long(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)  # off
    assert ack_for(h, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    h.collect(0.05)
    assert _count(h.collect(0.5), "ATTITUDE") == 0
    command_long(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)  # default 20 Hz
    assert ack_for(h, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    assert 8 <= _count(h.collect(0.5), "ATTITUDE") <= 13
    command_long(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 1000)  # no rangefinder
    assert ack_for(h, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_UNSUPPORTED


def test_phase_sent_at_once_on_change(h):
    h.collect(0.05)
    h.vehicle.phase = 3
    m = h.wait("NAMED_VALUE_INT", lambda m: m.name == "PHASE" and m.value == 3, 0.3)
    assert m is not None  # well before the 2 Hz stream would send it


def test_vehicle_statustext_reaches_every_link():
    v = FakeVehicle()
    c1, c2 = udp_client(), udp_client()
    links = GcsLinkSet(v, [GcsLink(v, ("127.0.0.1", 0), ("127.0.0.1", client_port(c))) for c in (c1, c2)])
    try:
        v.say(Severity.NOTICE, "hello from the vehicle")
        import time

        got = {1: None, 2: None}
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and None in got.values():
            links.poll(time.monotonic())
            links.tick(time.monotonic())
            for i, c in ((1, c1), (2, c2)):
                m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.002)
                if m is not None:
                    got[i] = m.text
        assert got == {1: "hello from the vehicle", 2: "hello from the vehicle"}
    finally:
        links.close()
        c1.close()
        c2.close()


def test_instance_ports_and_reply_to_last_sender():
    """-i N adds N to the ports; a client on another port gets replies too."""
    ports = Ports(TEST_INSTANCE)
    v = FakeVehicle()
    qgc = udp_client(ports.gcs_remote)
    links = GcsLinkSet.for_instance(v, ports)
    other = udp_client()
    try:
        import time

        gcs, api = links.links
        assert gcs.local_address == ("127.0.0.1", ports.gcs_local)
        assert api.local_address == ("127.0.0.1", ports.api_local)
        point_client_at(other, ("127.0.0.1", ports.gcs_local))
        other.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                    0, 0, 0, 0, 0, 0)
        hb_qgc = ack_other = None
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and (hb_qgc is None or ack_other is None):
            links.poll(time.monotonic())
            links.tick(time.monotonic())
            hb_qgc = hb_qgc or qgc.recv_match(type="HEARTBEAT", blocking=True, timeout=0.002)
            ack_other = ack_other or other.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.002)
        assert hb_qgc is not None and ack_other is not None
        with pytest.raises(LinkError, match="in use"):
            GcsLinkSet.for_instance(v, ports)
    finally:
        links.close()
        qgc.close()
        other.close()


def test_mav_result_mirrors_pymavlink():
    for r in MavResult:
        assert getattr(M, f"MAV_RESULT_{r.name}") == r.value
    for s in Severity:
        assert getattr(M, f"MAV_SEVERITY_{s.name}") == s.value
    for ls in LandedState:
        assert getattr(M, f"MAV_LANDED_STATE_{ls.name}") == ls.value
    for u in FailureUnit:
        assert getattr(M, f"FAILURE_UNIT_{u.name}") == u.value
    for t in FailureType:
        assert getattr(M, f"FAILURE_TYPE_{t.name}") == t.value


def test_bytewise_helpers_roundtrip():
    from autopilot.gcs.params_protocol import decode_param_value, encode_param_value

    for v in (0, 1, -1, 21196, 2**31 - 1, -(2**31)):
        wire, t = encode_param_value(v, "int")
        assert t == M.MAV_PARAM_TYPE_INT32
        assert struct.pack("<f", wire) == struct.pack("<i", v)
        assert decode_param_value(wire, t) == v


def test_every_item_made_current_is_reported_in_order_even_within_one_service(h):
    """A DO item is done within a tick: the link may be serviced only after the vehicle moved past it.
    Each MissionCurrentChangedEvent still gives its own MISSION_CURRENT, in order, then the state now."""
    from autopilot.gcs.interface import MissionCurrentChangedEvent

    h.collect(0.05)
    h.vehicle._mission_seq = 2
    h.vehicle._events.extend([MissionCurrentChangedEvent(1), MissionCurrentChangedEvent(2)])
    h.pump()
    h.pump()
    seqs = [m.seq for m in h.inbox if m.get_type() == "MISSION_CURRENT"]
    assert seqs[:2] == [1, 2] and set(seqs) == {1, 2}, seqs


def test_between_streams_a_link_compares_the_change_key_not_the_snapshot():
    """With every stream off, a service builds no snapshot until the vehicle's change key moves; a phase
    change is then sent at the next check (CHANGE_CHECK_S), with no stream due."""
    from autopilot.gcs.link import CHANGE_CHECK_S
    from autopilot.gcs.streams import DEFAULT_RATES_HZ

    v = FakeVehicle()
    snapshots = []
    real = v.telemetry
    v.telemetry = lambda: snapshots.append(1) or real()
    c = udp_client()
    link = GcsLink(v, ("127.0.0.1", 0), ("127.0.0.1", client_port(c)),
                   stream_rates_hz=dict.fromkeys(DEFAULT_RATES_HZ, 0))
    try:
        t = 100.0
        link.tick(t)  # the first service compares against nothing: one snapshot
        built = len(snapshots)
        assert built >= 1
        for k in range(1, 6):
            link.tick(t + k * CHANGE_CHECK_S)
        assert len(snapshots) == built  # nothing due, no event, the key unchanged
        v.phase = 3
        link.tick(t + 6 * CHANGE_CHECK_S)
        assert len(snapshots) > built
        m = c.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=2.0)  # loopback: already queued
        assert m is not None and m.name == "PHASE" and m.value == 3
    finally:
        link.close()
        c.close()


def test_stream_schedule_answers_nothing_due_at_once_and_still_sees_a_new_interval():
    from autopilot.gcs.streams import StreamSchedule

    s = StreamSchedule()
    first = s.due(0.0)
    assert M.MAVLINK_MSG_ID_ATTITUDE in first and M.MAVLINK_MSG_ID_HIGHRES_IMU not in first
    assert s.due(0.001) == []  # the earliest next one is ATTITUDE's, 50 ms on
    s.set_interval_us(M.MAVLINK_MSG_ID_HIGHRES_IMU, 2000, 0.002)  # asked for between two dues
    assert s.due(0.002) == [M.MAVLINK_MSG_ID_HIGHRES_IMU]
    assert s.due(0.003) == []
    assert s.due(0.004) == [M.MAVLINK_MSG_ID_HIGHRES_IMU]
    s.postpone(M.MAVLINK_MSG_ID_ATTITUDE, 0.03)  # sent out of schedule: the next is an interval later
    assert M.MAVLINK_MSG_ID_ATTITUDE not in s.due(0.05)
    assert M.MAVLINK_MSG_ID_ATTITUDE in s.due(0.08)


# --- nobody listening -------------------------------------------------------------

def _free_udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="IP_RECVERR is Linux's")
def test_streams_cost_nothing_until_somebody_binds_the_port_and_then_flow():
    """Nobody has bound the remote port: its "port unreachable" marks it refused, and a tick sends the
    HEARTBEAT (1 Hz) alone, not the ~80 stream messages a second. A passive listener that binds it later
    (one that never sends, as a pymavlink udpin script) hears the next HEARTBEAT and then every stream."""
    import socket
    import time as _time

    remote = _free_udp_port()
    link = GcsLink(FakeVehicle(), ("127.0.0.1", 0), ("127.0.0.1", remote))
    try:
        t = _time.monotonic()
        link.poll(t)
        link.tick(t)  # the first tick: every stream is due, and goes before the first refusal comes back
        first = link.udp.stats.datagrams_out
        for k in range(1, 400):  # two seconds of wall time, a tick every 5 ms (the clock passed in)
            link.poll(t + 0.005 * k)
            link.tick(t + 0.005 * k)
        assert not link.udp.listening()
        sent_quiet = link.udp.stats.datagrams_out - first
        assert 1 <= sent_quiet <= 3, (first, sent_quiet)  # a HEARTBEAT a second, nothing else
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
            listener.bind(("127.0.0.1", remote))
            listener.setblocking(False)
            got = []
            for k in range(400, 800):  # two more seconds: the next HEARTBEAT goes unrefused, the streams follow
                link.poll(t + 0.005 * k)
                link.tick(t + 0.005 * k)
                try:
                    while True:
                        got.append(listener.recv(65535))
                except BlockingIOError:
                    pass
        assert link.udp.listening()
        msgs = [m for d in got for m in mavlink.MAVLink(None).parse_buffer(d) or []]
        kinds = {m.get_type() for m in msgs}
        assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= kinds, kinds
        assert sum(m.get_type() == "ATTITUDE" for m in msgs) >= 15  # 20 Hz from the second HEARTBEAT on
    finally:
        link.close()


def test_a_service_sends_its_frames_several_to_a_datagram_in_order_and_answers_go_at_once():
    """What one service of the link sends (the first: every stream due at once) goes in few datagrams,
    none over transport.BATCH_BYTES, holding the frames in the order sent; a command's answer, sent
    outside a service, goes at once in a datagram of its own."""
    import socket

    from autopilot.gcs.transport import BATCH_BYTES

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.settimeout(2.0)
        link = GcsLink(FakeVehicle(), ("127.0.0.1", 0), listener.getsockname())
        try:
            link.tick(100.0)
            sent = link.udp.stats.datagrams_out
            got = [listener.recv(65535) for _ in range(sent)]
            msgs = [m for d in got for m in mavlink.MAVLink(None).parse_buffer(d) or []]
            assert len(msgs) >= 3 * sent  # (about fifteen streams, in one or two datagrams)
            assert max(map(len, got)) <= BATCH_BYTES
            seqs = [m.get_seq() for m in msgs]
            assert seqs == [(seqs[0] + k) % 256 for k in range(len(seqs))]  # every frame, in order
            assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS"} <= {m.get_type() for m in msgs}
            link.udp.send(link.mav.command_ack_encode(400, 0))  # an answer: alone, at once
            assert link.udp.stats.datagrams_out == sent + 1
            (ack,) = mavlink.MAVLink(None).parse_buffer(listener.recv(65535))
            assert ack.get_type() == "COMMAND_ACK"
        finally:
            link.close()
