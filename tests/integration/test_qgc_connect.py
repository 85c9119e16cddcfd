"""QGroundControl's connect sequence, replayed with pymavlink as QGC's source does it
(InitialConnectStateMachine, ParameterManager, PlanManager), against the real stack at
``--speed max``; then every stream of PROTOCOL.md measured at its wall-clock rate.

The whole sequence (AUTOPILOT_VERSION, PROTOCOL_VERSION, AVAILABLE_MODES and component
metadata requests, the full parameter list with lost indices re-requested, mission, fence
and rally downloads) must finish within 5 s of wall time, as QGC's user expects.
"""

from __future__ import annotations

import time

import pytest

from tests.integration.harness import M, Stack, waypoint

CONNECT_BUDGET_S = 5.0
RATE_WINDOW_S = 4.0
STREAMS_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0, "VFR_HUD": 4.0,
    "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.5, "BATTERY_STATUS": 1.0, "MISSION_CURRENT": 1.0,
    "RC_CHANNELS": 5.0, "SERVO_OUTPUT_RAW": 5.0, "PHASE": 2.0, "AXMODE": 2.0,
}
LOST_INDICES = {3, 40, 77}  # PARAM_VALUEs QGC "loses" and re-requests by index


def _request_message(stack: Stack, msg_id: int) -> int:
    stack.master.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
    return stack.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE, 2.0).result


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    stack = Stack(tmp_path_factory.mktemp("qgc"), logs=False, duration_s=300.0)
    out: dict = {}
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        home = stack.home()
        mission = [waypoint(home, 5.0, 0.0, 5.0), waypoint(home, 5.0, 5.0, 5.0), waypoint(home, 0.0, 0.0, 5.0)]
        assert stack.upload_mission(mission).type == M.MAV_MISSION_ACCEPTED
        stack.last.clear()
        # --- QGC's sequence, as on a (re)connect ---
        t0 = time.monotonic()
        out["version_ack"] = _request_message(stack, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        out["version"] = stack.wait("AUTOPILOT_VERSION", timeout_s=2.0)
        out["protocol_ack"] = _request_message(stack, 300)  # PROTOCOL_VERSION
        out["modes_ack"] = _request_message(stack, 435)  # AVAILABLE_MODES (development dialect)
        out["metadata_ack"] = _request_message(stack, 397)  # COMPONENT_METADATA
        out["information_ack"] = _request_message(stack, 395)  # COMPONENT_INFORMATION (older QGC)
        stack.master.mav.param_request_list_send(1, 1)
        params: dict[int, object] = {}
        count = None
        idle_since = time.monotonic()
        while count is None or len(params) < count - len(LOST_INDICES):
            m = stack.pump()
            if m is not None and m.get_type() == "PARAM_VALUE":
                count = m.param_count
                idle_since = time.monotonic()
                if m.param_index not in LOST_INDICES:
                    params[m.param_index] = m
            assert time.monotonic() - idle_since < 2.0, "the parameter stream stalled"
        for i in sorted(set(range(count)) - set(params)):
            stack.master.mav.param_request_read_send(1, 1, b"", i)
            params[i] = stack.wait("PARAM_VALUE", lambda m, i=i: m.param_index == i, 2.0)
        out["param_count"], out["params"] = count, params
        out["mission"] = stack.download_mission(M.MAV_MISSION_TYPE_MISSION)
        out["fence"] = stack.download_mission(M.MAV_MISSION_TYPE_FENCE)
        out["rally"] = stack.download_mission(M.MAV_MISSION_TYPE_RALLY)
        out["connect_s"] = time.monotonic() - t0
        out["mission_sent"] = mission
        # --- streams, counted over a few seconds of wall time ---
        counts = dict.fromkeys(STREAMS_HZ, 0)
        t1 = time.monotonic()
        while time.monotonic() - t1 < RATE_WINDOW_S:
            m = stack.pump()
            if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
                continue
            key = m.name if m.get_type() == "NAMED_VALUE_INT" else m.get_type()
            if key in counts:
                counts[key] += 1
        out["rates"] = {k: v / (time.monotonic() - t1) for k, v in counts.items()}
    finally:
        stack.close()
    return out


def test_connect_sequence_within_five_seconds(session):
    print(f"\nQGC connect sequence: {session['connect_s']:.2f} s wall, {session['param_count']} parameters")
    assert session["connect_s"] < CONNECT_BUDGET_S


def test_autopilot_version_and_prompt_unsupported(session):
    assert session["version_ack"] == M.MAV_RESULT_ACCEPTED
    v = session["version"]
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert (v.flight_sw_version >> 24, (v.flight_sw_version >> 16) & 0xFF) >= (1, 15)
    for key in ("protocol_ack", "modes_ack", "metadata_ack", "information_ack"):
        assert session[key] == M.MAV_RESULT_UNSUPPORTED, key


def test_every_parameter_index_arrives(session):
    params, count = session["params"], session["param_count"]
    assert sorted(params) == list(range(count))
    names = [params[i].param_id for i in range(count)]
    assert len(set(names)) == count
    assert {"SYS_AUTOSTART", "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "MPC_XY_CRUISE"} <= set(names)


def test_mission_fence_rally_downloads(session):
    got = [(m.command, m.x, m.y) for m in session["mission"]]
    assert got == [(it[1], it[8], it[9]) for it in session["mission_sent"]]
    assert session["fence"] == [] and session["rally"] == []


def test_every_stream_at_its_rate(session):
    rates = session["rates"]
    print("\n" + ", ".join(f"{k} {v:.1f}" for k, v in rates.items()))
    for name, hz in STREAMS_HZ.items():
        # ±25 % (a message either side for the slow ones); MISSION_CURRENT may come more often on changes.
        tol = max(0.25 * hz, 1.25 / RATE_WINDOW_S)
        assert rates[name] >= hz - tol, f"{name}: {rates[name]:.2f} Hz, want {hz}"
        assert rates[name] <= hz + tol, f"{name}: {rates[name]:.2f} Hz, want {hz}"
