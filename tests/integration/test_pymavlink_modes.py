"""pymavlink's view of the real stack: ``master.flightmode`` names every mode we can enter,
and ``master.set_mode(name)`` (PX4's ``px4_map``) enters it, on the ground, disarmed."""

from __future__ import annotations

import time

import pytest

from tests.integration.harness import M, Stack, waypoint

# pymavlink's PX4 names, in an order each can be entered from the one before.
MODES = ["MANUAL", "STABILIZED", "ALTCTL", "POSCTL", "LOITER", "TAKEOFF", "LAND", "RTL", "MISSION", "OFFBOARD"]


@pytest.fixture(scope="module")
def ground_stack(tmp_path_factory):
    stack = Stack(tmp_path_factory.mktemp("modes"), logs=False, duration_s=600.0)  # a bound: see test_signing.py
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        home = stack.home()  # RTL needs a home; MISSION needs a mission
        assert stack.upload_mission([waypoint(home, 5.0, 0.0, 5.0)]).type == M.MAV_MISSION_ACCEPTED
        yield stack
    finally:
        stack.close()


def test_set_mode_and_flightmode_for_every_mode(ground_stack):
    s = ground_stack
    seen = {}
    state = {"next": 0.0}

    def stream():  # OFFBOARD wants a setpoint stream before it is entered
        if time.monotonic() >= state["next"]:
            s.send_position_target(0.0, 0.0, 0.0)
            state["next"] = time.monotonic() + 0.1

    for name in MODES:
        s.master.set_mode(name)
        s.wait_mode(name, armed=False, timeout_s=10.0, each=stream)
        seen[name] = s.master.flightmode  # pymavlink's own decoding of the last HEARTBEAT
    assert seen == {n: n for n in MODES}


def test_set_mode_message_and_mode_mapping(ground_stack):
    s = ground_stack
    mapping = s.master.mode_mapping()
    assert mapping is not None and "POSCTL" in mapping  # pymavlink sees a PX4
    # The legacy SET_MODE message (base_mode CUSTOM_MODE_ENABLED, PX4 custom_mode) works too.
    s.master.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16)
    s.wait_mode("POSCTL", timeout_s=10.0)
    s.master.set_mode("LOITER")
    s.wait_mode("LOITER", timeout_s=10.0)
    assert s.master.flightmode == "LOITER"
