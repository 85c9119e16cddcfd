"""The navigator's modes on invented contexts (autopilot/navigator/): no sockets, no clocks.

Mission item sequencing (DO items, MISSION_ITEM_REACHED, MISSION_CURRENT, hold times,
acceptance radius, NAV_LAND, NAV_RETURN_TO_LAUNCH), take-off, RTL stages and rally
points, land, the cruise-speed approach and the orbit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.gcs.interface import FlightMode, MissionCurrentChangedEvent, MissionItemReachedEvent
from autopilot.mission import MavCmd
from autopilot.navigator import Navigator, NavSetpoint, RtlStage
from autopilot.navigator.rtl import rtl_destination
from autopilot.registry import build_registry
from tests.unit.autopilot_support import context, item, texts


@pytest.fixture
def params():
    return build_registry()


@pytest.fixture
def nav():
    events: list = []
    n = Navigator(events.append)
    n.events = events  # for the tests
    return n


def _mission_events(events):
    return [(type(e).__name__, e.seq) for e in events
            if isinstance(e, (MissionItemReachedEvent, MissionCurrentChangedEvent))]


# --- the mission executor ------------------------------------------------------------------

def test_replace_announces_item_0_and_restart_announces_only_a_change(nav):
    nav.mission.replace([item(0, MavCmd.NAV_WAYPOINT, (5, 0), 10.0), item(1, MavCmd.NAV_WAYPOINT, (0, 5), 10.0)])
    nav.mission.restart(0)  # unchanged: no event
    nav.mission.restart(1)
    assert _mission_events(nav.events) == [("MissionCurrentChangedEvent", 0), ("MissionCurrentChangedEvent", 1)]
    assert nav.goal is None and not nav.mission.finished


def test_waypoint_sequence_reports_each_item_once_in_order(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_WAYPOINT, (5, 0), 10.0), item(1, MavCmd.NAV_WAYPOINT, (0, 5), 12.0)])
    nav.events.clear()
    # far from item 0: its goal is set (law speed: the setpoint jumps there), nothing reached
    nav.mission.on_active(context(pos=(0, 0, -10), params=params))
    np.testing.assert_allclose(nav.sp.pos_ned_m, [5, 0, -10], atol=0.02)  # degE7: ≈ 1 cm
    assert _mission_events(nav.events) == []
    # at item 0 and stopped: reached, item 1 current, its goal set in the next tick
    nav.mission.on_active(context(pos=(5, 0, -10), params=params, time_us=20_000))
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0), ("MissionCurrentChangedEvent", 1)]
    nav.mission.on_active(context(pos=(5, 0, -10), params=params, time_us=40_000))
    np.testing.assert_allclose(nav.sp.pos_ned_m, [0, 5, -12], atol=0.02)
    nav.mission.on_active(context(pos=(0, 5, -12), params=params, time_us=60_000))
    assert _mission_events(nav.events)[-1] == ("MissionItemReachedEvent", 1)
    assert nav.mission.finished and texts(nav.events)[-1] == "Mission finished"
    n = len(nav.events)
    nav.mission.on_active(context(pos=(0, 5, -12), params=params, time_us=80_000))
    assert len(nav.events) == n  # a finished mission reports nothing more


def test_waypoint_hold_time_param1_is_waited_where_the_vehicle_is(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_WAYPOINT, (5, 0), 10.0, param1=2.0),
                         item(1, MavCmd.NAV_WAYPOINT, (0, 0), 10.0)])
    nav.events.clear()
    t = 0
    for _ in range(100):  # 0 to 1.98 s at the waypoint
        nav.mission.on_active(context(pos=(5, 0, -10), params=params, time_us=t))
        t += 20_000
    assert _mission_events(nav.events) == []
    nav.mission.on_active(context(pos=(5, 0, -10), params=params, time_us=t))
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0), ("MissionCurrentChangedEvent", 1)]


def test_leaving_the_waypoint_during_its_hold_does_not_complete_it(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_WAYPOINT, (5, 0), 10.0, param1=1.0)])
    nav.events.clear()
    nav.mission.on_active(context(pos=(5, 0, -10), params=params, time_us=0))  # arrived: the hold starts
    nav.mission.on_active(context(pos=(15, 0, -10), params=params, time_us=2_000_000))  # blown away
    assert _mission_events(nav.events) == []
    nav.mission.on_active(context(pos=(5, 0, -10), params=params, time_us=2_020_000))  # back, hold long done
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0)]


def test_waypoint_acceptance_radius_param2_overrides_nav_acc_rad(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_WAYPOINT, (10, 0), 10.0, param2=5.0)])
    nav.events.clear()
    nav.mission.on_active(context(pos=(6, 0, -10), params=params))  # 4 m off: inside 5 m, outside NAV_ACC_RAD 2
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0)]


def test_do_change_speed_acts_and_is_reached_in_the_same_tick(nav, params):
    nav.mission.replace([item(0, MavCmd.DO_CHANGE_SPEED, param2=1.5), item(1, MavCmd.DO_CHANGE_SPEED, param2=-1)])
    nav.events.clear()
    nav.mission.on_active(context(params=params))
    assert nav.cruise_speed_m_s == 1.5
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0), ("MissionCurrentChangedEvent", 1)]
    nav.mission.on_active(context(params=params))
    assert math.isnan(nav.cruise_speed_m_s)  # -1: back to MPC_XY_CRUISE


def test_a_slow_cruise_speed_moves_the_setpoint_along_the_leg_with_feed_forward(nav, params):
    nav.mission.replace([item(0, MavCmd.DO_CHANGE_SPEED, param2=1.0), item(1, MavCmd.NAV_WAYPOINT, (20, 0), 10.0)])
    nav.sp = NavSetpoint(np.array([0.0, 0.0, -10.0]), 0.0, np.zeros(3))
    for k in range(300):  # 6 s, the vehicle exactly on the setpoint
        nav.mission.on_active(context(pos=tuple(nav.sp.pos_ned_m), params=params, time_us=k * 20_000))
    # ramped up at NAV_SP_ACC, then 1 m/s: ≈ 6 s − 1 s of ramp
    assert 4.5 < nav.sp.pos_ned_m[0] < 6.0
    assert nav.sp.vel_ned_m_s[0] == pytest.approx(1.0)
    assert nav.sp.pos_ned_m[1] == 0.0 and nav.sp.pos_ned_m[2] == -10.0


def test_the_setpoint_waits_for_a_vehicle_that_lags_a_metre_behind(nav, params):
    nav.cruise_speed_m_s = 1.0
    nav.goal = (np.array([20.0, 0.0, -10.0]), 0.0)
    nav.sp = NavSetpoint(np.array([3.0, 0.0, -10.0]), 0.0, np.array([1.0, 0.0, 0.0]))
    nav.approach_step(context(pos=(1.0, 0.0, -10.0), params=params))  # 2 m behind the setpoint
    assert nav.sp.pos_ned_m[0] == 3.0 and nav.sp.vel_ned_m_s[0] == 0.0


def test_takeoff_item_flown_in_the_air_is_reached_at_once(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_TAKEOFF, (0, 0), 30.0), item(1, MavCmd.NAV_WAYPOINT, (5, 0), 10.0)])
    nav.events.clear()
    nav.mission.on_active(context(pos=(1, 1, -10), params=params))
    assert _mission_events(nav.events)[0] == ("MissionItemReachedEvent", 0)


def test_takeoff_item_from_the_ground_climbs_over_here(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_TAKEOFF, (9, 9), 15.0, param4=90.0)])
    nav.mission.on_active(context(pos=(1, 2, 0), landed=True, params=params))
    target, yaw = nav.goal
    np.testing.assert_allclose(target, [1, 2, -15], atol=0.02)
    assert yaw == pytest.approx(math.pi / 2)


def test_nav_delay_waits_where_the_vehicle_is_going(nav, params):
    nav.sp = NavSetpoint(np.array([3.0, 4.0, -10.0]), 0.3, np.zeros(3))
    nav.mission.replace([item(0, MavCmd.NAV_DELAY, param1=1.0), item(1, MavCmd.NAV_WAYPOINT, (0, 0), 10.0)])
    nav.events.clear()
    nav.mission.on_active(context(pos=(3, 4, -10), params=params, time_us=0))
    np.testing.assert_allclose(nav.goal[0], [3, 4, -10])
    nav.mission.on_active(context(pos=(3, 4, -10), params=params, time_us=980_000))
    assert _mission_events(nav.events) == []
    nav.mission.on_active(context(pos=(3, 4, -10), params=params, time_us=1_000_000))
    assert _mission_events(nav.events)[0] == ("MissionItemReachedEvent", 0)


def test_land_item_flies_over_its_point_then_descends_and_is_reached_at_touchdown(nav, params):
    nav.mission.replace([item(0, MavCmd.NAV_LAND, (10, 0), 0.0)])
    nav.events.clear()
    nav.mission.on_active(context(pos=(0, 0, -8), params=params))
    np.testing.assert_allclose(nav.sp.pos_ned_m, [10, 0, -8], atol=0.02)  # at this height first
    assert not nav.landing
    z0 = nav.sp.pos_ned_m[2]
    nav.mission.on_active(context(pos=(10, 0, -8), params=params, time_us=20_000))  # over it: descend
    assert nav.landing and nav.sp.pos_ned_m[2] == pytest.approx(z0 + params["MPC_LAND_SPEED"] * 0.02)
    assert _mission_events(nav.events) == []
    nav.mission.on_active(context(pos=(10, 0, 0), params=params, time_us=40_000, landed=True))
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0)]
    assert nav.mission.finished


def test_rtl_item_is_reached_at_once_and_hands_over_to_rtl_from_its_climb(nav, params):
    nav.rtl.stage = RtlStage.WAIT  # left over from an earlier return
    nav.mission.replace([item(0, MavCmd.NAV_RETURN_TO_LAUNCH)])
    nav.events.clear()
    handover = nav.on_active(FlightMode.AUTO_MISSION, context(params=params))
    assert handover == FlightMode.AUTO_RTL
    assert nav.rtl.stage == RtlStage.CLIMB
    assert _mission_events(nav.events) == [("MissionItemReachedEvent", 0)]


def test_mission_does_nothing_disarmed_or_without_origin(nav, params):
    nav.mission.replace([item(0, MavCmd.DO_CHANGE_SPEED, param2=2.0)])
    nav.events.clear()
    nav.mission.on_active(context(armed=False, params=params))
    assert nav.events == [] and math.isnan(nav.cruise_speed_m_s)


# --- take-off, land --------------------------------------------------------------------------

def test_takeoff_aims_above_home_and_hands_over_to_hold_once_there(nav, params):
    nav.takeoff.alt_rel_m = 7.0
    nav.takeoff.start(context(pos=(2, 3, 0), landed=True, params=params))
    np.testing.assert_allclose(nav.sp.pos_ned_m, [2, 3, -7])
    assert nav.on_active(FlightMode.AUTO_TAKEOFF, context(pos=(2, 3, -3), params=params)) is None
    assert nav.on_active(FlightMode.AUTO_TAKEOFF, context(pos=(2, 3, -3), params=params, armed=False)) is None
    assert nav.on_active(FlightMode.AUTO_TAKEOFF, context(pos=(9, 9, -7), params=params)) == FlightMode.AUTO_LOITER
    assert texts(nav.events) == ["Takeoff complete"]


def test_takeoff_without_an_altitude_climbs_mis_takeoff_alt(nav, params):
    nav.takeoff.start(context(pos=(0, 0, 0), landed=True, params=params))
    assert nav.sp.pos_ned_m[2] == -params["MIS_TAKEOFF_ALT"]


def test_land_descends_at_mpc_land_speed_never_more_than_a_metre_below_the_vehicle(nav, params):
    nav.sp = NavSetpoint(np.array([1.0, 2.0, -10.0]), 0.0, np.zeros(3))
    for k in range(100):  # 2 s with the vehicle not moving
        nav.on_active(FlightMode.AUTO_LAND, context(pos=(1, 2, -10), params=params, time_us=k * 20_000))
    assert nav.landing
    assert nav.sp.pos_ned_m[2] == pytest.approx(-9.0)  # the 1 m leash (0.7 m/s · 2 s would be 1.4 m)
    assert nav.sp.vel_ned_m_s[2] == params["MPC_LAND_SPEED"]
    np.testing.assert_array_equal(nav.sp.pos_ned_m[:2], [1, 2])


def test_land_does_nothing_once_landed(nav, params):
    nav.sp = NavSetpoint(np.array([0.0, 0.0, 0.0]), 0.0, np.zeros(3))
    nav.on_active(FlightMode.AUTO_LAND, context(pos=(0, 0, 0), landed=True, params=params))
    assert not nav.landing and nav.sp.pos_ned_m[2] == 0.0


# --- RTL -------------------------------------------------------------------------------------

def test_rtl_climbs_returns_descends_waits_and_lands(nav, params):
    params.set("RTL_RETURN_ALT", 20.0)
    params.set("RTL_DESCEND_ALT", 5.0)
    params.set("RTL_LAND_DELAY", 1.0)
    nav.sp = NavSetpoint(np.array([30.0, 40.0, -10.0]), 0.5, np.zeros(3))
    nav.rtl.start()

    def tick(pos, t_us):
        nav.on_active(FlightMode.AUTO_RTL, context(pos=pos, params=params, time_us=t_us))

    tick((30, 40, -10), 0)
    np.testing.assert_allclose(nav.sp.pos_ned_m, [30, 40, -20])  # climb over here first
    assert nav.rtl.stage == RtlStage.CLIMB
    tick((30, 40, -20), 20_000)
    assert nav.rtl.stage == RtlStage.RETURN
    np.testing.assert_allclose(nav.sp.pos_ned_m, [0, 0, -20])  # home, at the return altitude
    assert nav.sp.yaw_rad == 0.5
    tick((0, 0, -20), 40_000)
    assert nav.rtl.stage == RtlStage.DESCEND
    t, z = 60_000, -20.0
    tick((0, 0, z), t)  # a ramp at MPC_Z_VEL_MAX_DN, not a jump
    assert nav.sp.pos_ned_m[2] == pytest.approx(-20 + params["MPC_Z_VEL_MAX_DN"] * 0.02)
    while nav.rtl.stage == RtlStage.DESCEND and t < 20_000_000:
        t += 20_000
        tick((0, 0, nav.sp.pos_ned_m[2]), t)
    assert nav.rtl.stage == RtlStage.WAIT and nav.sp.pos_ned_m[2] == pytest.approx(-5.0)
    t_wait = t
    t += 980_000
    tick((0, 0, -5), t)
    assert nav.rtl.stage == RtlStage.WAIT
    tick((0, 0, -5), t_wait + 1_000_000)
    assert nav.rtl.stage == RtlStage.LAND
    tick((0, 0, -5), t_wait + 1_020_000)
    assert nav.landing


def test_rtl_already_above_the_return_altitude_does_not_descend_first(nav, params):
    params.set("RTL_RETURN_ALT", 20.0)
    nav.sp = NavSetpoint(np.array([5.0, 0.0, -50.0]), 0.0, np.zeros(3))
    nav.rtl.start()
    nav.on_active(FlightMode.AUTO_RTL, context(pos=(5, 0, -50), params=params))
    assert nav.rtl.stage == RtlStage.RETURN and nav.sp.pos_ned_m[2] == -50.0


def test_rtl_land_delay_minus_one_hovers_for_ever(nav, params):
    params.set("RTL_LAND_DELAY", -1.0)
    nav.rtl.stage = RtlStage.WAIT
    nav.sp = NavSetpoint(np.array([0.0, 0.0, -10.0]), 0.0, np.zeros(3))
    nav.on_active(FlightMode.AUTO_RTL, context(pos=(0, 0, -10), params=params, time_us=10**9))
    assert nav.rtl.stage == RtlStage.WAIT


def test_rtl_goes_to_the_closest_of_home_and_the_rally_points(params):
    near, far = item(0, 5100, (30, 0)), item(1, 5100, (-80, 0))
    dest = rtl_destination(context(pos=(40, 0, -10), params=params, rally=[near, far]))
    np.testing.assert_allclose(dest, [30, 0, 0], atol=0.05)
    dest = rtl_destination(context(pos=(5, 0, -10), params=params, rally=[near, far]))
    np.testing.assert_array_equal(dest, [0, 0, 0])  # home is closer


# --- hold, reposition, orbit -------------------------------------------------------------------

def test_hold_here_forgets_the_goal_and_holds_the_estimate(nav, params):
    nav.goal = (np.array([9.0, 9.0, -9.0]), 1.0)
    nav.hold_here(context(pos=(1, 2, -3), yaw_rad=0.7, params=params))
    assert nav.goal is None
    np.testing.assert_array_equal(nav.sp.pos_ned_m, [1, 2, -3])
    assert nav.sp.yaw_rad == pytest.approx(0.7)


def test_reposition_goal_keeps_the_heading_when_yaw_is_nan(nav, params):
    nav.sp = NavSetpoint(np.zeros(3), 1.2, np.zeros(3))
    nav.loiter.set_goal(np.array([10.0, 0.0, -5.0]), math.nan, 2.0)
    assert nav.goal[1] == 1.2 and nav.cruise_speed_m_s == 2.0
    nav.loiter.set_goal(np.array([10.0, 0.0, -5.0]), 0.3, math.nan)
    assert nav.goal[1] == 0.3 and nav.cruise_speed_m_s == 2.0  # NaN keeps the speed


def test_orbit_flies_the_circle_clockwise_facing_the_centre(nav, params):
    centre = np.array([0.0, 0.0, -10.0])
    ctx = context(pos=(5, 0, -10), params=params, dt_s=0.1)
    nav.orbit.start(ctx, centre, 5.0, 1.0, 0)
    for _ in range(10):  # 1 s at 1 m/s on a 5 m circle: 0.2 rad
        nav.on_active(FlightMode.AUTO_LOITER, ctx)
    p = nav.sp.pos_ned_m
    assert np.hypot(p[0], p[1]) == pytest.approx(5.0)
    assert math.atan2(p[1], p[0]) == pytest.approx(0.2)  # north → east: clockwise from above
    assert nav.sp.yaw_rad == pytest.approx(math.atan2(-p[1], -p[0]))  # facing the centre
    np.testing.assert_allclose(np.linalg.norm(nav.sp.vel_ned_m_s), 1.0)
    nav.on_mode_change()
    assert not nav.orbit.active


def test_orbit_counter_clockwise_with_a_negative_radius_and_tangent_yaw(nav, params):
    ctx = context(pos=(5, 0, -10), params=params, dt_s=0.1)
    nav.orbit.start(ctx, np.array([0.0, 0.0, -10.0]), -5.0, 1.0, 3)
    nav.on_active(FlightMode.AUTO_LOITER, ctx)
    p, v = nav.sp.pos_ned_m, nav.sp.vel_ned_m_s
    assert math.atan2(p[1], p[0]) == pytest.approx(-0.02)
    assert nav.sp.yaw_rad == pytest.approx(math.atan2(v[1], v[0]))


# --- follow-me (the mode; its law is tests/unit/test_follow_target.py's) -------------------------

def test_follow_me_refuses_bad_fixes_follows_fresh_ones_and_holds_when_they_stop(nav, params):
    from autopilot.follow_target import TARGET_TIMEOUT_S
    from autopilot.vehicle_status import FollowTargetFix
    from mav6.geo import ned_to_lla
    from tests.unit.autopilot_support import ORIGIN

    lat, lon, alt = (float(x) for x in ned_to_lla(ORIGIN, np.array([20.0, 0.0, 0.0])))
    far = ned_to_lla(ORIGIN, np.array([20_000.0, 0.0, 0.0]))
    assert nav.follow.add_fix(context(params=params), FollowTargetFix(float(far[0]), float(far[1]), alt, None, 0.0)) \
        == "Follow target: 20 km from home, over 10 km"
    params.set("FLW_TGT_ALT_M", 2)
    assert nav.follow.add_fix(context(params=params), FollowTargetFix(lat, lon, math.nan, None, 0.0)) == \
        "Follow target: no altitude for FLW_TGT_ALT_M 2"
    params.set("FLW_TGT_ALT_M", 0)
    assert nav.follow.add_fix(context(params=params, time_us=0), FollowTargetFix(lat, lon, alt, None, 0.0)) == ""
    nav.on_active(FlightMode.AUTO_FOLLOW_TARGET, context(pos=(0, 0, -10), params=params, now_wall_s=0.1))
    assert texts(nav.events) == ["Follow me: following the target"]
    # behind the target (FLW_TGT_FA 180 with no course yet keeps the vehicle's side), FLW_TGT_DST away
    d = nav.sp.pos_ned_m[:2] - np.array([20.0, 0.0])
    assert np.hypot(*d) == pytest.approx(params["FLW_TGT_DST"], rel=0.05)
    assert nav.sp.pos_ned_m[2] == pytest.approx(-params["FLW_TGT_HT"])
    nav.on_active(FlightMode.AUTO_FOLLOW_TARGET,
                  context(pos=(5, 1, -9), params=params, now_wall_s=0.1 + TARGET_TIMEOUT_S + 0.1))
    assert texts(nav.events)[-1] == "Follow me: target lost, holding"
    np.testing.assert_array_equal(nav.sp.pos_ned_m, [5, 1, -9])  # holds where it is
