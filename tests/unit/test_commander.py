"""The commander (autopilot/commander.py) flown with a kinematic vehicle in simulated time:
arming and its refusals, mode transitions, failsafe dispatch, the auto-disarms and a mission
end to end (tests/unit/autopilot_support.PointMass). No sockets, no clocks."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.gcs.interface import (
    BatteryState,
    FlightMode,
    LandedState,
    MissionItemReachedEvent,
    OffboardSetpoint,
)
from autopilot.mission import MavCmd
from autopilot.registry import build_registry
from tests.unit.autopilot_support import N_ROTORS, ORIGIN, PointMass, estimate, item, texts


def _ready(**kw) -> PointMass:
    """A vehicle on the ground whose estimate is ready (a few ticks in)."""
    v = PointMass(**kw)
    v.run(0.1)
    return v


def _airborne(alt_m: float = 10.0, **kw) -> PointMass:
    v = _ready(**kw)
    assert v.commander.takeoff(alt_m).accepted and v.commander.arm(True, False).accepted
    assert v.run(30.0, until=lambda: v.commander.mode == FlightMode.AUTO_LOITER)
    return v


# --- arming ------------------------------------------------------------------------------------

def test_arming_is_refused_before_any_estimate():
    r = Commander(build_registry(), N_ROTORS).arm(True, False)
    assert not r.accepted and r.reason == "Arming denied: no sensor data yet"


@pytest.mark.parametrize("flags, why", [(dict(attitude_ok=False), "attitude estimate not ready"),
                                        (dict(heading_ok=False), "heading estimate not ready"),
                                        (dict(position_ok=False), "no position estimate (waiting for GPS)")])
def test_arming_is_refused_until_the_estimator_is_ready(flags, why):
    c = Commander(build_registry(), N_ROTORS)
    c.on_estimate(estimate(time_us=4000, **flags), None, 4000, 0.0)
    r = c.arm(True, False)
    assert not r.accepted and r.reason == f"Arming denied: {why}"
    assert not c.armed


def test_com_arm_wo_gps_allows_arming_without_a_position():
    p = build_registry()
    p.set("COM_ARM_WO_GPS", 1)
    c = Commander(p, N_ROTORS)
    c.on_estimate(estimate(time_us=4000, position_ok=False), None, 4000, 0.0)
    assert c.arm(True, False).accepted


@pytest.mark.parametrize("mode", [FlightMode.AUTO_LAND, FlightMode.AUTO_RTL])
def test_arming_is_refused_in_land_and_rtl(mode):
    v = _ready()
    assert v.commander.set_mode(mode).accepted
    r = v.commander.arm(True, False)
    assert not r.accepted and r.reason == f"Arming denied: not in {mode.value}"
    assert v.commander.arm(True, True).accepted  # force skips the checks


def test_arming_is_refused_with_a_critical_battery():
    v = _ready()
    v.battery = BatteryState(remaining_pct=5.0)
    v.tick()
    r = v.commander.arm(True, False)
    assert not r.accepted and r.reason == "Arming denied: battery critical"


def test_offboard_and_mission_need_their_setpoint_and_mission():
    v = _ready()
    c = v.commander
    assert c.set_mode(FlightMode.OFFBOARD).reason == "Offboard refused: no setpoint stream"
    assert c.set_mode(FlightMode.AUTO_MISSION).reason == "Mission refused: no mission uploaded"
    assert c.start_mission(0, 0).reason == "Mission refused: no mission uploaded"
    assert c.mode == FlightMode.AUTO_LOITER
    c.set_offboard_target(OffboardSetpoint((0.0, 0.0, -5.0), math.nan, None, v.now_s))
    assert c.set_mode(FlightMode.OFFBOARD).accepted


def test_home_is_where_it_armed():
    v = _ready()
    v.pos = np.array([3.0, -4.0, 0.0])
    v.tick()
    v.commander.arm(True, False)
    assert v.commander.home.pos_ned_m == pytest.approx((3.0, -4.0, 0.0))
    assert "Armed" in texts(v.commander.drain_events())


def test_disarm_in_the_air_needs_force():
    v = _airborne()
    r = v.commander.arm(False, False)
    assert not r.accepted and r.reason == "Disarm refused: not landed"
    assert v.commander.arm(False, True).accepted and not v.commander.armed


def test_armed_on_the_ground_without_a_takeoff_disarms_after_com_disarm_prflt():
    v = _ready()
    v.commander.arm(True, False)  # in Hold on the ground: nothing asks to fly
    v.run(v.commander.params["COM_DISARM_PRFLT"] - 0.2)
    assert v.commander.armed
    v.run(0.4)
    assert not v.commander.armed and "Disarmed: no takeoff" in v.texts()


# --- modes -----------------------------------------------------------------------------------

def test_takeoff_climbs_to_its_altitude_then_holds():
    v = _ready()
    c = v.commander
    assert c.takeoff(6.0).accepted and c.mode == FlightMode.AUTO_TAKEOFF
    assert not c.armed  # PX4: the takeoff command does not arm
    c.arm(True, False)
    assert v.run(20.0, until=lambda: c.mode == FlightMode.AUTO_LOITER)
    assert v.pos[2] == pytest.approx(-6.0, abs=c.params["NAV_ALT_TOL"])
    assert v.texts()[-2:] == ["Takeoff complete", "Mode Hold"]
    assert c.telemetry().landed_state == LandedState.IN_AIR
    assert c.takeoff(3.0).reason == "Takeoff refused: already flying"


def test_takeoff_altitude_out_of_range_is_refused():
    v = _ready()
    assert v.commander.takeoff(0.1).reason == "Takeoff refused: altitude 0.1 m out of range"


def test_land_touches_down_disarms_and_goes_back_to_hold():
    v = _airborne()
    c = v.commander
    assert c.land().accepted and c.mode == FlightMode.AUTO_LAND
    v.run(0.2)
    assert c.telemetry().landed_state == LandedState.LANDING
    assert v.run(60.0, until=lambda: not c.armed)
    t = v.texts()
    assert t.index("Landing detected") < t.index("Disarmed after landing")
    assert c.mode == FlightMode.AUTO_LOITER and c.landed
    assert c.telemetry().landed_state == LandedState.ON_GROUND
    assert c.land().reason == "Land refused: not flying"


def test_rtl_returns_home_and_lands():
    p = build_registry()
    p.set("RTL_RETURN_ALT", 15.0)
    p.set("RTL_DESCEND_ALT", 5.0)
    v = _airborne(params=p)
    c = v.commander
    c.reposition(*(float(x) for x in _lla(20.0, 10.0, -10.0)), math.nan, math.nan)
    assert v.run(30.0, until=lambda: np.hypot(v.pos[0] - 20, v.pos[1] - 10) < 0.5)
    assert c.return_to_launch().accepted and c.mode == FlightMode.AUTO_RTL
    tops = []
    ok = v.run(120.0, until=lambda: tops.append(v.pos[2]) or not c.armed)
    assert min(tops) == pytest.approx(-15.0, abs=0.6)  # climbed to RTL_RETURN_ALT first
    assert ok and np.hypot(v.pos[0], v.pos[1]) < c.params["NAV_ACC_RAD"]
    assert c.mode == FlightMode.AUTO_LOITER  # after the landing disarm


def test_rtl_is_refused_without_home():
    c = Commander(build_registry(), N_ROTORS)
    assert c.return_to_launch().reason == "RTL refused: no home position"


def test_reposition_and_orbit_are_refused_on_the_ground():
    v = _ready()
    assert v.commander.reposition(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m, 0.0, 1.0).reason == \
        "Reposition refused: not flying"
    assert v.commander.orbit(5.0, 1.0, 0, math.nan, math.nan, math.nan).reason == "Orbit refused: not flying"


def test_orbit_refusals_and_the_circle_in_hold():
    v = _airborne()
    c = v.commander
    assert c.orbit(0.0, 1.0, 0, math.nan, math.nan, math.nan).reason == "Orbit refused: radius must be non-zero"
    assert c.orbit(5.0, 1.0, 9, math.nan, math.nan, math.nan).reason == "Orbit refused: yaw behaviour 9 unknown"
    c.params.set("GF_MAX_HOR_DIST", 8.0)
    assert c.orbit(10.0, 1.0, 0, math.nan, math.nan, math.nan).reason == \
        "Orbit refused: the circle leaves the geofence"
    c.params.set("GF_MAX_HOR_DIST", 0.0)
    assert c.orbit(5.0, 1.0, 0, math.nan, math.nan, math.nan).accepted
    assert c.mode == FlightMode.AUTO_LOITER and "Orbit: radius 5 m at 1.0 m/s" in texts(c.drain_events())
    v.tick()
    assert v.decision.force_loops is not None and v.decision.force_loops.all()
    c.land()
    v.tick()
    assert v.decision.force_loops is None  # a mode change ends the orbit


def test_mission_flies_its_items_and_its_rtl_item_hands_over_to_rtl():
    v = _airborne(alt_m=5.0)
    c = v.commander
    c.replace_mission([item(0, MavCmd.NAV_WAYPOINT, (10, 0), 5.0), item(1, MavCmd.DO_CHANGE_SPEED, param2=2.0),
                       item(2, MavCmd.NAV_WAYPOINT, (10, 10), 6.0), item(3, MavCmd.NAV_RETURN_TO_LAUNCH)])
    assert c.start_mission(0, 0).accepted and c.mode == FlightMode.AUTO_MISSION
    assert v.run(90.0, until=lambda: c.mode == FlightMode.AUTO_RTL)
    reached = [e.seq for e in v.events if isinstance(e, MissionItemReachedEvent)]
    assert reached == [0, 1, 2, 3]
    assert c.cruise_speed_m_s == 2.0
    assert c.mission_current() == 3
    assert v.run(120.0, until=lambda: not c.armed)


def test_mission_land_item_is_reached_at_touchdown_in_the_same_tick():
    v = _airborne(alt_m=5.0)
    c = v.commander
    c.replace_mission([item(0, MavCmd.NAV_LAND, (5, 0), 0.0)])
    c.start_mission(0, 0)
    assert v.run(90.0, until=lambda: c.landed)
    touchdown = v.last_events  # the tick the landing was detected
    assert [type(e).__name__ for e in touchdown if not hasattr(e, "phase")][-3:] == [
        "StatusTextEvent", "MissionItemReachedEvent", "StatusTextEvent"]  # detected, reached, finished
    assert [e.text for e in touchdown if hasattr(e, "text")][-2:] == ["Landing detected", "Mission finished"]
    assert c.telemetry().mission_finished


def test_set_mission_current_refuses_a_missing_item():
    v = _ready()
    v.commander.replace_mission([item(0, MavCmd.NAV_WAYPOINT, (1, 0), 5.0)])
    assert v.commander.set_mission_current(3).reason == "Mission item 3 does not exist"
    assert v.commander.set_mission_current(0).accepted


# --- failsafe dispatch -----------------------------------------------------------------------

def test_critical_battery_with_com_low_bat_act_3_returns():
    p = build_registry()
    p.set("COM_LOW_BAT_ACT", 3)
    v = _airborne(params=p)
    v.battery = BatteryState(remaining_pct=6.0)
    v.tick()
    assert v.commander.mode == FlightMode.AUTO_RTL
    assert "Critical battery: 6% left" in v.texts()


def test_gcs_link_loss_holds_with_nav_dll_act_1():
    p = build_registry()
    p.set("NAV_DLL_ACT", 1)
    v = _airborne(params=p)
    c = v.commander
    c.set_mode(FlightMode.AUTO_LAND)
    c.gcs_heartbeat(v.now_s)
    v.run(p["COM_DL_LOSS_T"] + 0.1)
    assert c.mode == FlightMode.AUTO_LOITER and "Failsafe: ground station link lost" in v.texts()


def test_position_loss_lands_with_the_lateral_loops_open():
    v = _airborne()
    v.position_ok = False
    v.tick()
    c = v.commander
    assert c.mode == FlightMode.AUTO_LAND and "Failsafe: position lost, landing" in v.texts()
    v.tick()
    assert v.decision.no_position is not None and v.decision.no_position.all()
    assert c.return_to_launch().accepted  # a pilot may still ask; the dispatch never chose it


def test_geofence_terminate_disarms_in_the_air():
    p = build_registry()
    p.set("GF_ACTION", 4)
    p.set("GF_MAX_VER_DIST", 5.0)
    v = _ready(params=p)
    v.commander.takeoff(8.0)
    v.commander.arm(True, False)
    assert v.run(20.0, until=lambda: not v.commander.armed)  # the take-off itself breaches
    assert -v.pos[2] == pytest.approx(5.0, abs=0.2)
    t = v.texts()
    assert t[t.index("Geofence breached"):][:3] == ["Geofence breached", "Flight terminated: motors off",
                                                   "Disarmed (terminated)"]


def test_motor_failure_takes_com_act_fail_act():
    v = _airborne()
    c = v.commander
    health = SimpleNamespace(failed=np.array([[False, True, False, False, False, False]]),
                             effectiveness=np.array([[1.0, 0.4, 1.0, 1.0, 1.0, 1.0]]))
    c.on_output(SimpleNamespace(phase=np.array([4]), law=SimpleNamespace(thrust_n=np.array([20.0]),
                                                                        dist_limited=np.array([False])),
                                motor_health=health, motor_cmd=np.zeros((1, N_ROTORS))))
    t = [e.text for e in c.drain_events() if hasattr(e, "text")]
    assert "Motor 2 failure detected: 40% thrust left" in t and "Motor failure: land" in t
    assert c.mode == FlightMode.AUTO_LAND


def test_a_motor_failure_is_told_once_from_the_latched_set():
    """The commander hears the detector's latched set at each decision (every few ticks, COM_RATE_HZ): a
    rotor is told when it enters the set, not again while it stays; a set that empties (disarmed) and
    fills again is a new failure."""
    c = Commander(build_registry(), N_ROTORS)

    def output(*failed_rotors):
        failed = np.zeros((1, N_ROTORS), bool)
        failed[0, list(failed_rotors)] = True
        c.on_output(SimpleNamespace(phase=np.array([0]), law=SimpleNamespace(thrust_n=np.array([0.0]),
                                                                            dist_limited=np.array([False])),
                                    motor_health=SimpleNamespace(failed=failed, effectiveness=np.ones((1, N_ROTORS))),
                                    motor_cmd=np.zeros((1, N_ROTORS))))
        return [e.text for e in c.drain_events() if hasattr(e, "text") and "failure detected" in e.text]

    assert output() == []
    assert output(1) == ["Motor 2 failure detected: 100% thrust left"]
    assert output(1) == []
    assert output(1, 4) == ["Motor 5 failure detected: 100% thrust left"]  # only the new one
    assert output() == []
    assert output(4) == ["Motor 5 failure detected: 100% thrust left"]


def _lla(north: float, east: float, down: float):
    from mav6.geo import ned_to_lla
    return ned_to_lla(ORIGIN, np.array([north, east, down]))


# --- the links' telemetry snapshot --------------------------------------------------------------

def test_the_telemetry_snapshot_is_built_once_a_tick_and_never_stale():
    """The links ask for telemetry at every service; between two ticks it is the same snapshot, and
    whatever a command changes between ticks (arming, mode, the sticks, a parameter) is in it at once."""
    v = _ready()
    c = v.commander
    first = c.telemetry()
    assert c.telemetry() is first  # no tick, no change: not built again
    assert c.arm(True, False).accepted
    armed = c.telemetry()
    assert armed is not first and armed.armed and not first.armed
    c.set_mode(FlightMode.AUTO_RTL)
    assert c.telemetry().mode == FlightMode.AUTO_RTL
    c.params.set("GF_ACTION", 1)
    assert c.telemetry() is not armed
    before_tick = c.telemetry()
    v.tick()  # one tick: the estimate moved on
    assert c.telemetry() is not before_tick and c.telemetry().time_boot_ms > before_tick.time_boot_ms
