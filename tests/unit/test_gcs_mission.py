"""The mission protocol of GcsLink over real UDP with a pymavlink client."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.gcs import mission_protocol
from autopilot.gcs.testing import LinkHarness
from autopilot.mission import MavCmd, MavFrame, MissionItem, MissionType, deg_to_e7

M = mavlink


@pytest.fixture
def h():
    harness = LinkHarness()
    yield harness
    harness.close()


def mission(n_wp: int = 3, alt: float = 10.0) -> list[MissionItem]:
    items = [MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT_INT, MavCmd.NAV_TAKEOFF, current=1, z=5.0,
                         param4=float("nan"))]
    for i in range(n_wp):
        items.append(MissionItem(len(items), MavFrame.GLOBAL_RELATIVE_ALT_INT, MavCmd.NAV_WAYPOINT, param2=1.0,
                                 x=deg_to_e7(47.3978 + 1e-4 * i), y=deg_to_e7(8.5456 + 1e-4 * i), z=alt))
    items.append(MissionItem(len(items), MavFrame.MISSION, MavCmd.DO_CHANGE_SPEED, param1=1, param2=4.0,
                             param3=-1))
    items.append(MissionItem(len(items), MavFrame.GLOBAL_RELATIVE_ALT_INT, MavCmd.NAV_RETURN_TO_LAUNCH))
    return items


def send_item(h: LinkHarness, it: MissionItem, as_int: bool = True) -> None:
    if as_int:
        h.mav.mission_item_int_send(1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                                    it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type)
    else:
        h.mav.mission_item_send(1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                                it.param2, it.param3, it.param4, it.lat_deg, it.lon_deg, it.z, it.mission_type)


def next_reply(h: LinkHarness, types: tuple[str, ...], timeout_s: float = 3.0):
    """The first received message of one of ``types`` (removed from the inbox), or None."""
    deadline = time.monotonic() + timeout_s
    while True:
        for i, m in enumerate(h.inbox):
            if m.get_type() in types:
                return h.inbox.pop(i)
        if time.monotonic() > deadline:
            return None
        h.pump()


def upload(h: LinkHarness, items: list[MissionItem], as_int: bool = True, stop_after: int | None = None):
    """Play the client's side of an upload; returns the MISSION_ACK (None if stopped early)."""
    h.mav.mission_count_send(1, 1, len(items), MissionType.MISSION)
    sent = 0
    while True:  # the vehicle asks with REQUEST_INT first, then as the client answers
        m = next_reply(h, ("MISSION_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST"))
        assert m is not None, "the vehicle stopped talking"
        if m.get_type() == "MISSION_ACK":
            return m
        if stop_after is not None and sent >= stop_after:
            return None
        if sent > 0:
            assert m.get_type() == ("MISSION_REQUEST_INT" if as_int else "MISSION_REQUEST")
        send_item(h, items[m.seq], as_int)
        sent += 1


def download(h: LinkHarness, as_int: bool = True, mission_type: int = MissionType.MISSION) -> list:
    h.mav.mission_request_list_send(1, 1, mission_type)
    count = h.wait("MISSION_COUNT")
    assert count is not None and count.mission_type == mission_type
    out = []
    for seq in range(count.count):
        if as_int:
            h.mav.mission_request_int_send(1, 1, seq, mission_type)
            m = h.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s)
        else:
            h.mav.mission_request_send(1, 1, seq, mission_type)
            m = h.wait("MISSION_ITEM", lambda m, s=seq: m.seq == s)
        assert m is not None
        out.append(m)
    h.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return out


def as_item(m) -> MissionItem:
    return mission_protocol.item_from_int(m)


def same(a: MissionItem, b: MissionItem) -> bool:
    def norm(it: MissionItem):
        return tuple("nan" if isinstance(v, float) and v != v else v
                     for v in (it.seq, it.frame, it.command, it.autocontinue, it.param1, it.param2, it.param3,
                               it.param4, it.x, it.y, it.z, it.mission_type))
    return norm(a) == norm(b)


def test_upload_download_roundtrip(h):
    items = mission()
    ack = upload(h, items)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == MissionType.MISSION
    assert all(same(a, b) for a, b in zip(h.vehicle.mission_items(), items, strict=True))
    got = [as_item(m) for m in download(h)]
    assert all(same(a, b) for a, b in zip(got, items, strict=True))
    mc = h.wait("MISSION_CURRENT", lambda m: m.total == len(items))
    assert mc is not None and mc.seq == 0


def test_float_mission_item_accepted(h):
    items = mission(2)
    ack = upload(h, items, as_int=False)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    stored = h.vehicle.mission_items()
    assert [it.x for it in stored] == pytest.approx([it.x for it in items], abs=40)  # float32 degrees: ~4e-6 deg
    floats = download(h, as_int=False)
    assert floats[1].x == pytest.approx(items[1].lat_deg, abs=1e-5)


def test_bad_item_refused_old_mission_kept(h):
    old = mission(2)
    assert upload(h, old).type == M.MAV_MISSION_ACCEPTED
    bad = mission(3)
    bad[2] = MissionItem(2, MavFrame.GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_SET_SERVO, param1=1, param2=1500)
    ack = upload(h, bad)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    st = h.wait("STATUSTEXT")
    assert st is not None and "mission item 2" in st.text
    bad[2] = MissionItem(2, MavFrame.GLOBAL_RELATIVE_ALT_INT, MavCmd.NAV_WAYPOINT, x=deg_to_e7(91.0), y=0, z=10)
    assert upload(h, bad).type == M.MAV_MISSION_INVALID_PARAM5_X
    assert all(same(a, b) for a, b in zip(h.vehicle.mission_items(), old, strict=True))
    assert len(download(h)) == len(old)


def test_vehicle_refusal_keeps_old_mission(h):
    old = mission(1)
    assert upload(h, old).type == M.MAV_MISSION_ACCEPTED
    h.vehicle.refuse_mission = True
    assert upload(h, mission(3)).type == M.MAV_MISSION_DENIED
    assert len(h.vehicle.mission_items()) == len(old)


def test_interrupted_upload_by_new_count_keeps_old_mission(h):
    old = mission(1)
    assert upload(h, old).type == M.MAV_MISSION_ACCEPTED
    assert upload(h, mission(4), stop_after=2) is None
    assert len(h.vehicle.mission_items()) == len(old)
    new = mission(2)
    assert upload(h, new).type == M.MAV_MISSION_ACCEPTED  # a new COUNT restarts cleanly
    assert len(h.vehicle.mission_items()) == len(new)


def test_interrupted_upload_by_timeout_keeps_old_mission(h, monkeypatch):
    monkeypatch.setattr(mission_protocol, "ITEM_TIMEOUT_S", 0.02)
    old = mission(1)
    assert upload(h, old).type == M.MAV_MISSION_ACCEPTED
    h.drop()
    assert upload(h, mission(4), stop_after=1) is None
    # the vehicle re-requests the missing item, then gives up
    rerequests = 0
    ack = None
    deadline = time.monotonic() + 3
    while ack is None and time.monotonic() < deadline:
        h.pump()
        for m in list(h.inbox):
            if m.get_type() == "MISSION_REQUEST_INT":
                assert m.seq == 1
                rerequests += 1
            elif m.get_type() == "MISSION_ACK":
                ack = m
        h.drop("MISSION_REQUEST_INT")
    assert ack is not None and ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert rerequests == mission_protocol.MAX_RETRIES
    assert len(h.vehicle.mission_items()) == len(old)


def test_duplicate_item_is_re_requested(h):
    items = mission(1)
    h.mav.mission_count_send(1, 1, len(items), MissionType.MISSION)
    assert h.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
    send_item(h, items[0])
    assert h.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1) is not None
    send_item(h, items[0])  # a retransmission of an item already received
    assert h.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1) is not None
    for it in items[1:]:
        send_item(h, it)
    assert h.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


def test_clear_all_and_empty_upload(h):
    assert upload(h, mission(1)).type == M.MAV_MISSION_ACCEPTED
    h.mav.mission_clear_all_send(1, 1, MissionType.MISSION)
    assert h.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert h.vehicle.mission_items() == []
    assert upload(h, mission(1)).type == M.MAV_MISSION_ACCEPTED
    assert upload(h, []).type == M.MAV_MISSION_ACCEPTED
    assert h.vehicle.mission_items() == []


def _vertex(seq: int, n: int, north_e7: int, east_e7: int, cmd: int = 5001) -> MissionItem:
    return MissionItem(seq, MavFrame.GLOBAL_INT, cmd, param1=float(n), x=deg_to_e7(47.3978) + north_e7,
                       y=deg_to_e7(8.5456) + east_e7, mission_type=MissionType.FENCE)


def _upload_plan(h: LinkHarness, items: list[MissionItem], mtype: int):
    h.mav.mission_count_send(1, 1, len(items), mtype)
    while True:
        m = next_reply(h, ("MISSION_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST"))
        assert m is not None, "the vehicle stopped talking"
        if m.get_type() == "MISSION_ACK":
            return m
        it = items[m.seq]
        h.mav.mission_item_int_send(1, 1, it.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
                                    it.param4, it.x, it.y, it.z, mtype)


def test_fence_and_rally_upload_validated_download_clear(h):
    square = [_vertex(i, 4, dn, de) for i, (dn, de) in enumerate([(0, 0), (900, 0), (900, 900), (0, 900)])]
    assert _upload_plan(h, square, MissionType.FENCE).type == M.MAV_MISSION_ACCEPTED
    assert [(m.command, m.x, m.y) for m in download(h, mission_type=MissionType.FENCE)] == \
        [(it.command, it.x, it.y) for it in square]
    two = [_vertex(i, 2, dn, de) for i, (dn, de) in enumerate([(0, 0), (900, 0)])]
    ack = _upload_plan(h, two, MissionType.FENCE)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM1 and ack.mission_type == MissionType.FENCE
    bowtie = [_vertex(i, 4, dn, de) for i, (dn, de) in enumerate([(0, 0), (900, 900), (900, 0), (0, 900)])]
    assert _upload_plan(h, bowtie, MissionType.FENCE).type == M.MAV_MISSION_INVALID
    zero_circle = [MissionItem(0, MavFrame.GLOBAL_INT, 5003, param1=0.0, x=deg_to_e7(47.3978), y=deg_to_e7(8.5456),
                               mission_type=MissionType.FENCE)]
    assert _upload_plan(h, zero_circle, MissionType.FENCE).type == M.MAV_MISSION_INVALID_PARAM1
    assert len(download(h, mission_type=MissionType.FENCE)) == 4  # the refusals kept the square
    rally = [MissionItem(0, MavFrame.GLOBAL_RELATIVE_ALT_INT, 5100, x=deg_to_e7(47.3979), y=deg_to_e7(8.5457),
                         z=10.0, mission_type=MissionType.RALLY)]
    assert _upload_plan(h, rally, MissionType.RALLY).type == M.MAV_MISSION_ACCEPTED
    assert _upload_plan(h, square[:1], MissionType.RALLY).type == M.MAV_MISSION_UNSUPPORTED  # not a rally point
    assert len(download(h, mission_type=MissionType.RALLY)) == 1
    h.mav.mission_clear_all_send(1, 1, MissionType.ALL)
    assert h.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert download(h, mission_type=MissionType.FENCE) == [] and download(h, mission_type=MissionType.RALLY) == []


def test_set_current_and_request_out_of_range(h):
    items = mission(3)
    assert upload(h, items).type == M.MAV_MISSION_ACCEPTED
    h.mav.mission_set_current_send(1, 1, 2)
    assert h.wait("MISSION_CURRENT", lambda m: m.seq == 2) is not None
    h.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 3, 0, 0, 0, 0, 0, 0)
    assert h.wait("COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    assert h.wait("MISSION_CURRENT", lambda m: m.seq == 3) is not None
    h.mav.mission_request_int_send(1, 1, 99, MissionType.MISSION)
    assert h.wait("MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE


def test_mission_item_reached_event(h):
    from autopilot.gcs.interface import MissionItemReachedEvent

    h.vehicle._events.append(MissionItemReachedEvent(4))
    m = h.wait("MISSION_ITEM_REACHED")
    assert m is not None and m.seq == 4
