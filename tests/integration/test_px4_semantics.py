"""PX4 flight-mode semantics on the real stack, driven by pymavlink as a ground station.

Two flights in lockstep, ``hover_flight`` at ``--speed max``, ``mission_flight``
at ``--speed 4`` (its events are timed by telemetry sent at wall-clock rates: at
4x, 10 Hz of wall time samples the flight every 0.4 s; flat out, every ~1.6 s):

* ``hover_flight``: NAV_TAKEOFF while disarmed waits, arming climbs to
  MIS_TAKEOFF_ALT, AUTO.LOITER holds, DO_REPOSITION (COMMAND_INT, AMSL) flies
  there, a saturation level changed by PARAM_SET in flight slows the next
  leg, RTL climbs to RTL_RETURN_ALT, returns, lands and disarms. The
  parameter file is written at start (it was missing), kept up to date, and
  loaded by the next start. Battery telemetry is checked against the
  simulated pack.
* ``mission_flight``: bad input first (unknown command, another system id, an
  unflyable mission, an interrupted upload), then a mission flown by arming
  in AUTO.MISSION: every item reached in order, DO items included, item
  acceptance radius, DO_CHANGE_SPEED, NAV_DELAY, NaN yaw keeps the heading, a
  mission ending on a waypoint holds there; a second mission ending with
  LAND lands and disarms.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mav6.vehicle import load_vehicle
from tests.integration.harness import M, Stack, do_item, waypoint

PX4_AUTO = 4
PX4_AUTO_MISSION = 4
TAKEOFF_ALT_M = 4.0
RTL_ALT_M = 7.0
LEG_M = 10.0


def _speed(m) -> float:
    return math.hypot(m.vx, m.vy)


def _until(stack: Stack, cond, timeout_s: float, what: str, each=None):
    """Pump until ``cond(message)`` is true; returns that message."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if each is not None:
            each()
        m = stack.pump()
        if m is not None and cond(m):
            return m
        assert stack.sitl.poll() is None, f"the SITL ended before {what}"
    raise AssertionError(f"timed out waiting for {what}")


def _fly_to_and_measure(stack: Stack, target_ned, timeout_s: float = 60.0) -> float:
    """Wait until the estimate is within 0.4 m of ``target_ned`` and still; the top horizontal speed on the way."""
    top = 0.0

    def arrived(m) -> bool:
        nonlocal top
        if m.get_type() != "LOCAL_POSITION_NED":
            return False
        top = max(top, _speed(m))
        d = math.dist((m.x, m.y, m.z), target_ned)
        return d < 0.4 and _speed(m) < 0.15
    _until(stack, arrived, timeout_s, f"arrival at {target_ned}")
    return top


def _reposition(stack: Stack, home, north_m: float, east_m: float, alt_rel_m: float) -> int:
    """DO_REPOSITION as QGroundControl and MAVSDK send it: COMMAND_INT, frame GLOBAL, altitude AMSL."""
    from mav6.geo import ned_to_lla
    lat, lon, _ = ned_to_lla(home, np.array([north_m, east_m, 0.0]))
    stack.master.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0,
                                      M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan,
                                      int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                                      home.alt_m + alt_rel_m)
    return stack.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION).result


# --- flight 1: takeoff, hold, reposition, in-flight gain change, RTL --------------------------------------


@pytest.fixture(scope="module")
def hover_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hover")
    stack = Stack(tmp, logs=False, duration_s=900.0)  # a bound (the flight ends it): see test_signing.py
    out: dict = {"params_file": stack.params_file}
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        out["file_at_start"] = stack.params_file.read_text() if stack.params_file.exists() else None
        out["takeoff_alt_echo"] = stack.set_param("MIS_TAKEOFF_ALT", TAKEOFF_ALT_M)
        out["out_of_range_echo"] = stack.set_param("MIS_TAKEOFF_ALT", 1000.0)  # refused: old value echoed
        out["rtl_alt_echo"] = stack.set_param("RTL_RETURN_ALT", RTL_ALT_M)
        home = stack.home()
        out["takeoff_ack"] = stack.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        stack.wait_mode("TAKEOFF", armed=False)
        # Disarmed in AUTO.TAKEOFF: it waits on the ground (two simulated seconds of LOCAL_POSITION_NED).
        m = stack.wait("LOCAL_POSITION_NED")
        t0, top_z = m.time_boot_ms, m.z
        while m.time_boot_ms < t0 + 2000:
            m = stack.wait("LOCAL_POSITION_NED")
            top_z = min(top_z, m.z)
        out["ground_z_while_waiting"] = top_z
        out["landed_while_waiting"] = stack.wait("EXTENDED_SYS_STATE").landed_state
        stack.arm_when_ready()
        stack.wait_mode("LOITER", armed=True, timeout_s=60.0)  # "Takeoff complete": AUTO.LOITER
        out["alt_after_takeoff"] = stack.wait("GLOBAL_POSITION_INT").relative_alt * 1e-3
        # AUTO.LOITER holds: 4 simulated seconds of positions.
        first = stack.wait("LOCAL_POSITION_NED")
        held = [first]
        while held[-1].time_boot_ms < first.time_boot_ms + 4000:
            held.append(stack.wait("LOCAL_POSITION_NED"))
        # (from where it holds, the positions' mean: from the first of them, itself an estimate with the GPS's
        # noise in it, the bound of 0.5 m was that noise's, and a CI run saw 0.58)
        cx, cy = sum(m.x for m in held) / len(held), sum(m.y for m in held) / len(held)
        out["hold_drift_m"] = max(math.hypot(m.x - cx, m.y - cy) for m in held)
        out["hold_drift_from_first_m"] = max(math.hypot(m.x - first.x, m.y - first.y) for m in held)
        out["hold_alt_error_m"] = max(abs(-m.z - TAKEOFF_ALT_M) for m in held)
        # the pair from one service of the link: both stream at 1 Hz and go out together, SYS_STATUS first;
        # the next SYS_STATUS after a BATTERY_STATUS is a wall second later, which flat out is over ten
        # simulated seconds of discharge (a CI-like run saw 97 against 99 %)
        out["battery"] = stack.wait("BATTERY_STATUS")
        out["sys_status"] = stack.last["SYS_STATUS"]
        # Reposition north at the nominal saturation, then back with the inner saturation halved and more.
        # Each leg's top speed is judged on LOCAL_POSITION_NED: asked for at 100 Hz of wall time, not its
        # default 10 Hz, which flat out samples a leg of a few seconds about once a simulated second.
        assert stack.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                             10_000) == M.MAV_RESULT_ACCEPTED
        out["repo1_ack"] = _reposition(stack, home, LEG_M, 0.0, TAKEOFF_ALT_M)
        out["speed_nominal"] = _fly_to_and_measure(stack, (LEG_M, 0.0, -TAKEOFF_ALT_M))
        out["mode_after_reposition"] = stack.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
        for name in ("CTL_PITCH_SAT4", "CTL_ROLL_SAT4"):
            out[name] = stack.set_param(name, 0.1)
        out["repo2_ack"] = _reposition(stack, home, 0.0, 0.0, TAKEOFF_ALT_M)
        out["speed_reduced"] = _fly_to_and_measure(stack, (0.0, 0.0, -TAKEOFF_ALT_M), timeout_s=90.0)
        # the RTL's top is judged on GLOBAL_POSITION_INT: asked for at 100 Hz of wall time, not its default 10
        # Hz, which flat out samples the flight about once a simulated second (a CI run saw the top at 6.46 m
        # of the 7 m climb: the samples straddled the top)
        assert stack.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                             10_000) == M.MAV_RESULT_ACCEPTED
        out["rtl_ack"] = stack.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        stack.wait_mode("RTL", armed=True)
        top = 0.0

        def track(m) -> bool:
            nonlocal top
            if m.get_type() == "GLOBAL_POSITION_INT":
                top = max(top, m.relative_alt * 1e-3)
            return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and \
                not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        _until(stack, track, 90.0, "disarm after RTL")
        out["rtl_top_alt"] = top
        out["landed_after_rtl"] = stack.wait("EXTENDED_SYS_STATE").landed_state
        last = stack.wait("LOCAL_POSITION_NED")
        out["rtl_end_ned"] = (last.x, last.y, last.z)
    finally:
        _, ap_err = stack.close()
    out["ap_err"] = ap_err
    out["file_at_end"] = stack.params_file.read_text()
    return out


def _file_value(text: str, name: str) -> float:
    for line in text.splitlines():
        f = line.split("\t")
        if len(f) >= 4 and f[2] == name:
            return float(f[3])
    raise AssertionError(f"{name} not in the parameter file")


def test_missing_params_file_is_written_with_defaults_at_start(hover_flight):
    text = hover_flight["file_at_start"]
    assert text is not None, "the autopilot did not write the missing --params file"
    assert _file_value(text, "MIS_TAKEOFF_ALT") == 2.5 and _file_value(text, "CTL_PITCH_SAT4") == 0.25


def test_param_set_echoes_and_refuses_out_of_range(hover_flight):
    assert hover_flight["takeoff_alt_echo"] == pytest.approx(TAKEOFF_ALT_M)
    assert hover_flight["out_of_range_echo"] == pytest.approx(TAKEOFF_ALT_M)  # the old value, not 1000
    assert hover_flight["rtl_alt_echo"] == pytest.approx(RTL_ALT_M)


def test_takeoff_while_disarmed_waits_then_climbs_to_mis_takeoff_alt(hover_flight):
    f = hover_flight
    assert f["takeoff_ack"] == M.MAV_RESULT_ACCEPTED
    assert f["ground_z_while_waiting"] > -0.5, "it left the ground before arming"
    assert f["landed_while_waiting"] == M.MAV_LANDED_STATE_ON_GROUND
    assert f["alt_after_takeoff"] == pytest.approx(TAKEOFF_ALT_M, abs=0.5)


def test_loiter_holds(hover_flight):
    print(f"\nhold: {hover_flight['hold_drift_m']:.2f} m horizontal drift from its mean "
          f"({hover_flight['hold_drift_from_first_m']:.2f} m from the first position), "
          f"{hover_flight['hold_alt_error_m']:.2f} m worst altitude error over 4 s")
    assert hover_flight["hold_drift_m"] < 0.5
    assert hover_flight["hold_alt_error_m"] < 0.6


def test_reposition_command_int_amsl_then_holds(hover_flight):
    f = hover_flight
    assert f["repo1_ack"] == M.MAV_RESULT_ACCEPTED and f["repo2_ack"] == M.MAV_RESULT_ACCEPTED
    hb = f["mode_after_reposition"]
    assert (hb.custom_mode >> 16) & 0xFF == PX4_AUTO and hb.custom_mode >> 24 == 3  # AUTO.LOITER


def test_saturation_changed_in_flight_slows_the_next_leg(hover_flight):
    f = hover_flight
    print(f"\ntop speed: {f['speed_nominal']:.2f} m/s at SAT4 0.25, {f['speed_reduced']:.2f} m/s at SAT4 0.1")
    assert f["CTL_PITCH_SAT4"] == pytest.approx(0.1) and f["CTL_ROLL_SAT4"] == pytest.approx(0.1)
    assert f["speed_nominal"] > 1.5
    assert f["speed_reduced"] < 0.7 * f["speed_nominal"]


def test_rtl_climbs_returns_lands_and_disarms(hover_flight):
    f = hover_flight
    assert f["rtl_ack"] == M.MAV_RESULT_ACCEPTED
    assert f["rtl_top_alt"] >= RTL_ALT_M - 0.5
    assert f["landed_after_rtl"] == M.MAV_LANDED_STATE_ON_GROUND
    assert math.hypot(*f["rtl_end_ned"][:2]) < 1.0


def test_changed_params_are_saved_and_loaded_at_the_next_start(hover_flight, tmp_path):
    text = hover_flight["file_at_end"]
    assert _file_value(text, "MIS_TAKEOFF_ALT") == pytest.approx(TAKEOFF_ALT_M)
    assert _file_value(text, "CTL_PITCH_SAT4") == pytest.approx(0.1)
    stack = Stack(tmp_path, logs=False, duration_s=20.0, params_file=hover_flight["params_file"])
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        stack.master.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        m = stack.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    finally:
        stack.close()
    assert m.param_value == pytest.approx(TAKEOFF_ALT_M)


def test_battery_status_and_sys_status_report_the_simulated_pack(hover_flight):
    b, s = hover_flight["battery"], hover_flight["sys_status"]
    pack = load_vehicle().battery
    volts = b.voltages[0] * 1e-3
    amps = b.current_battery * 1e-2
    rem = b.battery_remaining
    print(f"\nbattery in hover: {volts:.3f} V, {amps:.2f} A, {rem} %, {b.current_consumed} mAh")
    assert amps > 3.0  # six motors in hover, far above the avionics' draw
    assert 90 <= rem <= 100
    # The pack model: cells · (empty + span · remaining) − R·I (remaining known to ±1 %).
    ocv = pack.cells * (pack.cell_empty_v + (pack.cell_full_v - pack.cell_empty_v) * rem / 100.0)
    assert volts == pytest.approx(ocv - pack.internal_resistance_ohm * amps, abs=0.05)
    assert s.voltage_battery * 1e-3 == pytest.approx(volts, abs=0.05)
    assert s.current_battery * 1e-2 == pytest.approx(amps, rel=0.3)
    assert abs(s.battery_remaining - rem) <= 1
    assert s.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY


# --- flight 2: bad input, then missions ------------------------------------------------------------------


@pytest.fixture(scope="module")
def mission_flight(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mission")
    stack = Stack(tmp, logs=False, duration_s=200.0, speed="4")  # see the module docstring
    out: dict = {}
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        home = stack.home()
        out["unknown_cmd"] = stack.command(M.MAV_CMD_DO_SET_RELAY, 0, 1)
        # A command for system 2 is ignored: the first answer is to the command sent after it.
        stack.master.mav.command_long_send(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
        stack.master.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_RELAY, 0, 0, 1, 0, 0, 0, 0, 0)
        out["first_ack_after_other_sysid"] = stack.wait("COMMAND_ACK").command
        out["armed_after_other_sysid"] = bool(stack.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1).base_mode
                                              & M.MAV_MODE_FLAG_SAFETY_ARMED)
        mission = [
            waypoint(home, LEG_M, 0.0, 5.0, p2=4.0),  # 0: acceptance radius 4 m (NAV_ACC_RAD is 2 m)
            do_item(M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.0, -1, 0),  # 1: 1 m/s from here on
            waypoint(home, LEG_M, 6.0, 5.0),  # 2
            do_item(M.MAV_CMD_NAV_DELAY, 2.0, -1, -1, -1),  # 3: wait 2 s (MAVSDK's loiter_time_s)
            waypoint(home, 4.0, 6.0, 5.0),  # 4: the last item is a waypoint: hold there
        ]
        out["upload_ack"] = stack.upload_mission(mission).type
        bad = [waypoint(home, 5.0, 0.0, 5.0), waypoint(home, 5.0, 5.0, 5.0, command=M.MAV_CMD_NAV_LOITER_UNLIM)]
        out["bad_upload_ack"] = stack.upload_mission(bad).type
        out["after_bad_upload"] = stack.download_mission()
        # An upload that stops after its first item: the vehicle gives up, the old mission stays.
        stack.master.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_MISSION)
        answered = False

        def interrupted(m) -> bool:
            nonlocal answered
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.seq == 0 and not answered:
                stack.master.mav.mission_item_int_send(1, 1, 0, *bad[0], M.MAV_MISSION_TYPE_MISSION)
                answered = True
            return m.get_type() == "MISSION_ACK"
        out["interrupted_ack"] = _until(stack, interrupted, 15.0, "the interrupted upload's MISSION_ACK").type
        out["after_interrupted"] = stack.download_mission()
        out["mission"] = mission

        # Arming in AUTO.MISSION starts the mission.
        assert stack.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_AUTO,
                             PX4_AUTO_MISSION) == M.MAV_RESULT_ACCEPTED
        stack.wait_mode("MISSION", armed=False)
        stack.record = {"MISSION_ITEM_REACHED", "MISSION_CURRENT", "LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT"}
        stack.arm_when_ready()
        _until(stack, lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == len(mission) - 1, 120.0,
               "the last item of the first mission")
        t_done = stack.wait("LOCAL_POSITION_NED").time_boot_ms
        _until(stack, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > t_done + 10000, 40.0,
               "ten seconds of hold after the mission")
        out["t_done_ms"] = t_done
        out["mission_current_after"] = stack.wait("MISSION_CURRENT")
        out["first"] = list(stack.records)
        stack.records.clear()
        # A second mission, ending with LAND, uploaded in flight and started: lands and disarms.
        second = [waypoint(home, 0.0, 0.0, 5.0), waypoint(home, 0.0, 0.0, 0.0, command=M.MAV_CMD_NAV_LAND)]
        out["second_upload_ack"] = stack.upload_mission(second).type
        out["mission_start_ack"] = stack.command(M.MAV_CMD_MISSION_START, 0, 0)
        _until(stack, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
               and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 120.0, "disarm after the LAND item")
        out["landed_after_second"] = stack.wait("EXTENDED_SYS_STATE").landed_state
        out["second"] = list(stack.records)
    finally:
        stack.close()
    return out


def _items(downloaded) -> list[tuple]:
    return [(m.command, m.x, m.y, round(m.z, 3)) for m in downloaded]


def test_bad_commands_change_nothing(mission_flight):
    f = mission_flight
    assert f["unknown_cmd"] == M.MAV_RESULT_UNSUPPORTED
    assert f["first_ack_after_other_sysid"] == M.MAV_CMD_DO_SET_RELAY
    assert not f["armed_after_other_sysid"]


def test_unflyable_or_interrupted_upload_keeps_the_old_mission(mission_flight):
    f = mission_flight
    assert f["upload_ack"] == M.MAV_MISSION_ACCEPTED
    assert f["bad_upload_ack"] != M.MAV_MISSION_ACCEPTED
    assert f["interrupted_ack"] == M.MAV_MISSION_OPERATION_CANCELLED
    want = [(it[1], it[8], it[9], round(it[10], 3)) for it in f["mission"]]
    assert _items(f["after_bad_upload"]) == want
    assert _items(f["after_interrupted"]) == want


def _of(records, type_):
    return [m for m in records if m.get_type() == type_]


def _pos_before(records, msg):
    """The last LOCAL_POSITION_NED received before ``msg``."""
    i = next(i for i, m in enumerate(records) if m is msg)
    return next(m for m in reversed(records[:i]) if m.get_type() == "LOCAL_POSITION_NED")


def _pos_after(records, msg):
    """The first LOCAL_POSITION_NED received after ``msg``."""
    i = next(i for i, m in enumerate(records) if m is msg)
    return next(m for m in records[i + 1:] if m.get_type() == "LOCAL_POSITION_NED")


def test_mission_reports_every_item_in_order(mission_flight):
    recs = mission_flight["first"]
    n = len(mission_flight["mission"])
    assert [m.seq for m in _of(recs, "MISSION_ITEM_REACHED")] == list(range(n))
    current = [m.seq for m in _of(recs, "MISSION_CURRENT")]
    assert current == sorted(current) and set(range(n)) <= set(current)


def test_item_acceptance_radius_is_used(mission_flight):
    recs = mission_flight["first"]
    reached0 = _of(recs, "MISSION_ITEM_REACHED")[0]
    p, q = _pos_before(recs, reached0), _pos_after(recs, reached0)
    d = math.hypot(p.x - LEG_M, p.y)
    # Positions arrive at 10 Hz of wall time (0.4 s of simulated time apart at --speed 4, less on a loaded
    # machine): the item was reached between p and q, so p is at most the way flown in between past 4 m.
    flown_m = math.hypot(p.vx, p.vy) * (q.time_boot_ms - p.time_boot_ms) * 1e-3
    print(f"\nitem 0 reached {d:.2f} m from it, {flown_m:.2f} m flown to the next position "
          f"(its radius 4 m, NAV_ACC_RAD 2 m)")
    assert 3.8 < d <= 4.0 + flown_m + 0.1  # (with NAV_ACC_RAD's 2 m, p would be within 2 m + flown_m)


def test_do_change_speed_and_nav_delay(mission_flight):
    recs = mission_flight["first"]
    reached = _of(recs, "MISSION_ITEM_REACHED")
    t = [_pos_before(recs, r).time_boot_ms for r in reached]
    pos = _of(recs, "LOCAL_POSITION_NED")
    first_leg = max(_speed(m) for m in pos if m.time_boot_ms <= t[0])
    # from two seconds after DO_CHANGE_SPEED: the vehicle first slows down from the first leg's speed, and
    # t[1] is the last position sample before the wall-clock MISSION_ITEM_REACHED, which on a loaded machine
    # can be a few samples (0.4 s of flight each at --speed 4) older than the event (a fresh-clone CI on
    # 2026-12-24 saw 1.51 m/s from one second after; 1.32 m/s on a quiet machine)
    slow_legs = max(_speed(m) for m in pos if t[1] + 2000 < m.time_boot_ms <= t[4])
    print(f"\ntop speed {first_leg:.2f} m/s before DO_CHANGE_SPEED, {slow_legs:.2f} m/s after (1 m/s asked); "
          f"NAV_DELAY held {(t[3] - t[2]) / 1000:.2f} s")
    assert first_leg > 1.5
    assert slow_legs < 1.5  # the 1 m/s setpoint ramp, plus the law's lag behind it
    # ~7 m to item 2 (less its acceptance radius) at 1 m/s; under 3 s at full speed. Events are
    # timed by 10 Hz wall-clock position samples, 0.4 s of simulated time apart at --speed 4.
    assert t[2] - t[1] >= 4000
    assert t[3] - t[2] >= 1500  # 2 s, less the sampling of the positions that time the events


def test_nan_yaw_keeps_the_heading(mission_flight):
    recs = mission_flight["first"]
    yaw = np.unwrap([m.yaw for m in _of(recs, "ATTITUDE")])
    assert np.degrees(np.ptp(yaw)) < 5.0


def test_mission_ending_on_a_waypoint_holds_there(mission_flight):
    f = mission_flight
    recs = f["first"]
    last_reached = _of(recs, "MISSION_ITEM_REACHED")[-1]
    i = next(i for i, m in enumerate(recs) if m is last_reached)
    # Reached at NAV_ACC_RAD (2 m); then it goes on to the point and stays: the last 2 s of 10 (the
    # setpoint slows to a stop at the point on a NAV_SP_ACC ramp, and the law follows it).
    settled = [m for m in recs[i:] if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > f["t_done_ms"] + 8000]
    assert settled
    # (the item is reached at its 2 m radius on a 1 m/s leg; the law closes the rest in its own time)
    assert max(math.hypot(m.x - 4.0, m.y - 6.0) for m in settled) < 1.0
    assert max(abs(m.z + 5.0) for m in settled) < 0.5
    beats = [m for m in recs[i:] if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    assert beats and all(m.custom_mode >> 24 == PX4_AUTO_MISSION and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
                         for m in beats)
    assert f["mission_current_after"].mission_state == M.MISSION_STATE_COMPLETE


def test_mission_ending_with_land_lands_and_disarms(mission_flight):
    f = mission_flight
    assert f["second_upload_ack"] == M.MAV_MISSION_ACCEPTED and f["mission_start_ack"] == M.MAV_RESULT_ACCEPTED
    assert [m.seq for m in _of(f["second"], "MISSION_ITEM_REACHED")] == [0, 1]
    assert f["landed_after_second"] == M.MAV_LANDED_STATE_ON_GROUND
    last = _of(f["second"], "LOCAL_POSITION_NED")[-1]
    assert math.hypot(last.x, last.y) < 1.0
