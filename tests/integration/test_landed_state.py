"""Landed state and GLOBAL_POSITION_INT as PX4 reports them (issue 18), pymavlink over real UDP.

* After ``land()`` and then Hold in the air, EXTENDED_SYS_STATE says IN_AIR
  (it said LANDING for ever), and the vehicle stays up.
* GLOBAL_POSITION_INT is not sent before the position is valid: QGroundControl
  would put the vehicle at 0°N 0°E. The link streams from before the SITL
  starts, so every message of the run is checked.

Paced at --speed 2: EXTENDED_SYS_STATE is a 1 Hz wall-clock stream.
"""

from __future__ import annotations

import math

from tests.integration.harness import M, Stack

PX4_MAIN_AUTO, PX4_SUB_LOITER = 4, 3


def test_hold_after_land_is_in_air_and_no_position_before_valid(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=120.0, speed="2", params={"MIS_TAKEOFF_ALT": 8.0})
    stack.record = {"GLOBAL_POSITION_INT", "GPS_RAW_INT"}
    states: list[int] = []
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        assert stack.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
        stack.arm_when_ready()
        stack.wait_mode("LOITER", armed=True, timeout_s=60.0)  # take-off complete
        assert stack.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
        stack.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING)
        stack.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt < 6000)  # on the way down, still in the air
        assert stack.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_AUTO,
                             PX4_SUB_LOITER) == M.MAV_RESULT_ACCEPTED
        first = stack.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state != M.MAV_LANDED_STATE_LANDING,
                           timeout_s=5.0)
        states.append(first.landed_state)
        for _ in range(3):  # and it stays so, in the air
            states.append(stack.wait("EXTENDED_SYS_STATE").landed_state)
        alt = stack.last["GLOBAL_POSITION_INT"].relative_alt * 1e-3
    finally:
        stack.close()
    assert states == [M.MAV_LANDED_STATE_IN_AIR] * 4, states
    assert alt > 3.0, alt
    gpi = stack.recorded("GLOBAL_POSITION_INT")
    fixes = [i for i, m in enumerate(stack.records) if m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3]
    assert gpi and fixes
    assert stack.records.index(gpi[0]) > fixes[0], "GLOBAL_POSITION_INT before the first GPS fix"
    home = stack.last["HOME_POSITION"] if "HOME_POSITION" in stack.last else None
    for m in gpi:
        assert m.lat != 0 and m.lon != 0
        if home is not None:
            assert abs(m.lat - home.latitude) < 10_000 and abs(m.lon - home.longitude) < 10_000  # within ~1 km
