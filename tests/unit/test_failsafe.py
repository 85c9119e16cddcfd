"""Every failsafe's trigger and action (autopilot/failsafe.py): pure, time injected.

Each condition fires once when it starts and re-arms when it clears; the action
numbering is PX4's (NAV_DLL_ACT, COM_OBL_RC_ACT, COM_LOW_BAT_ACT, GF_ACTION)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from autopilot.failsafe import Action, FailsafeInputs, Failsafes
from autopilot.gcs.interface import FlightMode, Severity
from autopilot.registry import build_registry


@pytest.fixture
def params():
    return build_registry()


def _x(**kw) -> FailsafeInputs:
    base = dict(armed=True, flying=True, mode=FlightMode.AUTO_LOITER, now_wall_s=100.0, gcs_heartbeat_wall_s=99.0,
                offboard_setpoint_wall_s=-math.inf, position_ok=True, battery_remaining=math.nan,
                dist_from_home_m=0.0, alt_above_home_m=10.0)
    base.update(kw)
    return FailsafeInputs(**base)


def _fired(f: Failsafes, x: FailsafeInputs, params) -> list[tuple[str, Action]]:
    return [(t.name, t.action) for t in f.update(x, params)]


def test_nothing_fires_in_a_healthy_flight(params):
    assert _fired(Failsafes(), _x(), params) == []


# --- ground-station link -----------------------------------------------------------------

@pytest.mark.parametrize("act, action", [(1, Action.HOLD), (2, Action.RETURN), (3, Action.LAND),
                                         (5, Action.TERMINATE), (6, Action.TERMINATE)])
def test_gcs_link_loss_takes_nav_dll_act(params, act, action):
    params.set("NAV_DLL_ACT", act)
    f = Failsafes()
    loss_t = params["COM_DL_LOSS_T"]
    assert _fired(f, _x(now_wall_s=99.0 + loss_t), params) == []  # exactly the timeout: not yet
    assert _fired(f, _x(now_wall_s=99.0 + loss_t + 0.01), params) == [("gcs", action)]
    assert _fired(f, _x(now_wall_s=99.0 + loss_t + 5), params) == []  # once
    assert f.active("gcs")


def test_gcs_link_loss_with_nav_dll_act_0_does_nothing_and_never_heard_is_no_loss(params):
    params.set("NAV_DLL_ACT", 0)
    assert _fired(Failsafes(), _x(now_wall_s=1000.0), params) == []
    params.set("NAV_DLL_ACT", 3)
    assert _fired(Failsafes(), _x(now_wall_s=1000.0, gcs_heartbeat_wall_s=-math.inf), params) == []


def test_gcs_link_loss_re_arms_once_the_link_is_back(params):
    params.set("NAV_DLL_ACT", 1)
    f = Failsafes()
    assert _fired(f, _x(now_wall_s=200.0), params) == [("gcs", Action.HOLD)]
    assert _fired(f, _x(now_wall_s=200.0, gcs_heartbeat_wall_s=199.5), params) == []
    assert not f.active("gcs")
    assert _fired(f, _x(now_wall_s=300.0, gcs_heartbeat_wall_s=199.5), params) == [("gcs", Action.HOLD)]


def test_no_failsafe_acts_on_the_ground(params):
    params.set("NAV_DLL_ACT", 2)
    params.set("GF_MAX_HOR_DIST", 5.0)
    x = _x(flying=False, now_wall_s=1000.0, position_ok=False, dist_from_home_m=50.0,
           mode=FlightMode.OFFBOARD)
    assert _fired(Failsafes(), x, params) == []


# --- offboard ----------------------------------------------------------------------------------

@pytest.mark.parametrize("act, action", [(0, Action.HOLD), (1, Action.HOLD), (2, Action.HOLD), (3, Action.RETURN),
                                         (4, Action.LAND), (5, Action.HOLD), (6, Action.TERMINATE),
                                         (7, Action.TERMINATE)])
def test_offboard_loss_takes_com_obl_rc_act(params, act, action):
    params.set("COM_OBL_RC_ACT", act)
    t_lost = 100.0 - params["COM_OF_LOSS_T"] - 0.01
    x = _x(mode=FlightMode.OFFBOARD, offboard_setpoint_wall_s=t_lost)
    assert _fired(Failsafes(), x, params) == [("offboard", action)]


def test_offboard_loss_only_in_offboard(params):
    assert _fired(Failsafes(), _x(mode=FlightMode.AUTO_LOITER, offboard_setpoint_wall_s=0.0), params) == []
    assert _fired(Failsafes(), _x(mode=FlightMode.OFFBOARD, offboard_setpoint_wall_s=99.5), params) == []


# --- position ------------------------------------------------------------------------------------

def test_position_loss_lands_without_position(params):
    f = Failsafes()
    trig = f.update(_x(position_ok=False), params)
    assert [(t.name, t.action) for t in trig] == [("position", Action.LAND_BLIND)]
    assert trig[0].severity == Severity.CRITICAL


# --- battery ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("act, crit, emerg", [(0, Action.WARN, Action.WARN), (2, Action.LAND, Action.LAND),
                                              (3, Action.RETURN, Action.LAND)])
def test_battery_levels_take_com_low_bat_act(params, act, crit, emerg):
    params.set("COM_LOW_BAT_ACT", act)
    f = Failsafes()
    assert _fired(f, _x(battery_remaining=0.5), params) == []
    low = f.update(_x(battery_remaining=0.14), params)
    assert [(t.name, t.action) for t in low] == [("bat_low", Action.WARN)]
    assert low[0].severity == Severity.WARNING and low[0].text == "Low battery: 14% left"
    assert _fired(f, _x(battery_remaining=0.06), params) == [("bat_crit", crit)]
    em = f.update(_x(battery_remaining=0.04), params)
    assert [(t.name, t.action) for t in em] == [("bat_emerg", emerg)]
    assert em[0].severity == Severity.EMERGENCY


def test_battery_at_once_below_every_threshold_fires_all_three_in_order(params):
    params.set("COM_LOW_BAT_ACT", 3)
    assert [n for n, _ in _fired(Failsafes(), _x(battery_remaining=0.01), params)] == [
        "bat_low", "bat_crit", "bat_emerg"]


def test_battery_on_the_ground_only_warns_and_unknown_is_silent(params):
    params.set("COM_LOW_BAT_ACT", 2)
    assert _fired(Failsafes(), _x(flying=False, battery_remaining=0.01), params) == [
        ("bat_low", Action.WARN), ("bat_crit", Action.WARN), ("bat_emerg", Action.WARN)]
    assert _fired(Failsafes(), _x(armed=False, battery_remaining=0.01), params) == []
    assert _fired(Failsafes(), _x(battery_remaining=math.nan), params) == []


# --- geofence -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("act, action", [(1, Action.WARN), (2, Action.HOLD), (3, Action.RETURN),
                                         (4, Action.TERMINATE), (5, Action.LAND)])
def test_geofence_breach_takes_gf_action(params, act, action):
    params.set("GF_ACTION", act)
    params.set("GF_MAX_HOR_DIST", 50.0)
    f = Failsafes()
    assert _fired(f, _x(dist_from_home_m=49.0), params) == []
    assert _fired(f, _x(dist_from_home_m=51.0), params) == [("geofence", action)]


def test_geofence_height_limit_and_fence_plan(params):
    params.set("GF_ACTION", 2)
    params.set("GF_MAX_VER_DIST", 30.0)
    assert _fired(Failsafes(), _x(alt_above_home_m=31.0), params) == [("geofence", Action.HOLD)]
    params.set("GF_MAX_VER_DIST", 0.0)  # 0: no limit
    assert _fired(Failsafes(), _x(alt_above_home_m=5000.0), params) == []
    assert _fired(Failsafes(), _x(fence_breached=True), params) == [("geofence", Action.HOLD)]


def test_geofence_action_0_disables_it_and_clear_re_judges(params):
    params.set("GF_MAX_HOR_DIST", 10.0)
    params.set("GF_ACTION", 0)
    assert _fired(Failsafes(), _x(dist_from_home_m=100.0), params) == []
    params.set("GF_ACTION", 3)
    f = Failsafes()
    assert _fired(f, _x(dist_from_home_m=100.0), params) == [("geofence", Action.RETURN)]
    assert _fired(f, _x(dist_from_home_m=100.0), params) == []
    f.clear("geofence")
    assert _fired(f, _x(dist_from_home_m=100.0), params) == [("geofence", Action.RETURN)]


def test_inputs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        _x().armed = False
