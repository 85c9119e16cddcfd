"""RC input (autopilot/rc.py) from RC_CHANNELS_OVERRIDE: channels, switches and their debounce,
the flight modes' presets, the sticks, and the per-axis manual / semi-automatic control.
Wall-clock times are passed in (no clock is read). MANUAL_CONTROL and the source selector are
in test_manual_control.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.gcs.interface import FlightMode
from autopilot.rc import (
    ALT,
    NED_INDEX,
    PITCH_X,
    ROLL_Y,
    YAW,
    AxisMode,
    ManualControl,
    RcInput,
    describe,
    manual_thrust_n,
    pack_axmode,
    preset,
    switch_position,
)
from autopilot.registry import build_registry

DEBOUNCE_S = 0.2
HOVER_N, MAX_N = 20.0, 60.0


def _ch(roll=1500, pitch=1500, thr=1500, yaw=1500, sw=(0, 0, 0, 0)):
    return (roll, pitch, thr, yaw, *sw) + (None,) * 10


def test_garbage_pulses_are_ignored_and_none_leaves_a_channel():
    rc = RcInput()
    rc.update(_ch(roll=1600), 0.0, DEBOUNCE_S)
    rc.update((700, None, 2300) + (None,) * 15, 0.1, DEBOUNCE_S)  # 700 and 2300 µs: garbage
    assert rc.channels_us[:4] == [1600, 1500, 1500, 1500]
    rc.update((0,) + (None,) * 17, 0.2, DEBOUNCE_S)  # 0 releases
    assert rc.channels_us[0] == 0


@pytest.mark.parametrize("us, mode", [(0, None), (1000, AxisMode.AUTO), (1299, AxisMode.AUTO),
                                      (1300, AxisMode.SEMI), (1700, AxisMode.SEMI), (1701, AxisMode.MANUAL)])
def test_switch_thresholds(us, mode):
    assert switch_position(us) == mode


def test_a_switch_changes_the_axis_only_after_holding_for_the_debounce():
    rc = RcInput()
    rc.update(_ch(sw=(2000, 0, 0, 0)), 0.0, DEBOUNCE_S)
    assert rc.axis_modes(FlightMode.AUTO_LOITER)[ALT] == AxisMode.AUTO
    rc.settle(0.19, DEBOUNCE_S)
    assert rc.axis_modes(FlightMode.AUTO_LOITER)[ALT] == AxisMode.AUTO
    rc.settle(0.2, DEBOUNCE_S)
    assert rc.axis_modes(FlightMode.AUTO_LOITER) == (AxisMode.MANUAL, AxisMode.AUTO, AxisMode.AUTO, AxisMode.AUTO)


def test_a_flickering_switch_changes_nothing():
    rc = RcInput()
    for k in range(20):  # auto ↔ manual every 0.1 s, never held 0.2 s
        rc.update(_ch(sw=(2000 if k % 2 == 0 else 1000, 0, 0, 0)), 0.1 * k, DEBOUNCE_S)
    assert rc.axis_modes(FlightMode.AUTO_LOITER)[ALT] == AxisMode.AUTO


def test_released_switches_take_the_flight_modes_preset():
    rc = RcInput()
    assert rc.axis_modes(FlightMode.POSCTL) == (AxisMode.SEMI,) * 4
    assert rc.axis_modes(FlightMode.ALTCTL) == (AxisMode.SEMI, AxisMode.SEMI, AxisMode.MANUAL, AxisMode.MANUAL)
    assert rc.axis_modes(FlightMode.STABILIZED) == (AxisMode.MANUAL,) * 4
    assert rc.axis_modes(FlightMode.AUTO_MISSION) == preset(FlightMode.AUTO_RTL) == (AxisMode.AUTO,) * 4


def test_sticks_dead_zone_and_a_released_throttle_reads_centred():
    rc = RcInput()
    rc.update(_ch(roll=1520, pitch=2000, thr=0, yaw=1000), 0.0, DEBOUNCE_S)
    s = rc.sticks(deadzone=0.05)
    assert s.roll == 0.0  # 0.04 of half travel: inside the dead zone
    assert s.pitch == 1.0 and s.yaw == -1.0
    assert s.throttle == 0.5 and s.throttle_centred == 0.0
    rc.update(_ch(roll=1750), 0.1, DEBOUNCE_S)
    assert rc.sticks(deadzone=0.0).roll == pytest.approx(0.5)


def test_manual_thrust_is_hover_at_mid_stick():
    assert manual_thrust_n(0.0, HOVER_N, MAX_N) == 0.0
    assert manual_thrust_n(0.5, HOVER_N, MAX_N) == HOVER_N
    assert manual_thrust_n(1.0, HOVER_N, MAX_N) == MAX_N
    assert manual_thrust_n(0.25, HOVER_N, MAX_N) == pytest.approx(HOVER_N / 2)


def test_pack_axmode_and_describe():
    modes = (AxisMode.MANUAL, AxisMode.SEMI, AxisMode.AUTO, AxisMode.SEMI)
    assert pack_axmode(modes) == 2 | 1 << 2 | 0 << 4 | 1 << 6
    assert describe(modes) == "Axes alt manual, yaw semi, roll/y auto, pitch/x semi"


def test_ned_index_pairs_each_axis_with_its_coordinate():
    assert (NED_INDEX[ALT], NED_INDEX[ROLL_Y], NED_INDEX[PITCH_X]) == (2, 1, 0)  # down, east, north
    assert YAW not in NED_INDEX


# --- ManualControl: the per-axis modes ---------------------------------------------------------

def _step(mc, rc, mode, est_pos=(0.0, 0.0, -10.0), nav_pos=(0.0, 0.0, -10.0), dt_s=0.1, est_yaw=0.0, nav_yaw=0.0):
    return mc.step(rc, mode, build_registry(), np.array(est_pos), est_yaw, np.array(nav_pos), np.zeros(3), nav_yaw,
                   dt_s, HOVER_N, MAX_N)


def test_all_auto_passes_the_navigators_setpoint_through():
    out = _step(ManualControl(), RcInput(), FlightMode.AUTO_LOITER, nav_pos=(1.0, 2.0, -3.0), nav_yaw=0.4)
    np.testing.assert_array_equal(out.pos_ned_m, [1, 2, -3])
    assert out.yaw_rad == 0.4 and out.thrust_n is None and out.tilt_sp_rad == (None, None) and not out.hold_updates


def test_semi_sticks_move_the_coordinates_at_man_semi_speeds_in_ned():
    p = build_registry()
    rc, mc = RcInput(), ManualControl()
    rc.update(_ch(roll=2000, pitch=2000, thr=2000), 0.0, DEBOUNCE_S)  # full right, forward, up
    out = _step(mc, rc, FlightMode.POSCTL, dt_s=0.1)
    assert out.modes == (AxisMode.SEMI,) * 4
    v_xy, v_z = p["MAN_SEMI_VXY"], p["MAN_SEMI_VZ"]
    np.testing.assert_allclose(out.pos_ned_m, [0.1 * v_xy, 0.1 * v_xy, -10.0 - 0.1 * v_z])
    np.testing.assert_allclose(out.vel_ned_m_s, [v_xy, v_xy, -v_z])
    assert out.thrust_n is None  # semi: the law still flies every axis


def test_a_held_semi_stick_cannot_run_the_setpoint_beyond_the_leash():
    rc, mc = RcInput(), ManualControl()
    rc.update(_ch(pitch=2000), 0.0, DEBOUNCE_S)
    for _ in range(100):  # 10 s of full stick with the vehicle not moving
        out = _step(mc, rc, FlightMode.POSCTL)
    assert out.pos_ned_m[0] == pytest.approx(ManualControl.LEASH_M)


def test_manual_axes_override_the_law_and_hold_where_the_vehicle_is():
    p = build_registry()
    rc, mc = RcInput(), ManualControl()
    rc.update(_ch(roll=2000, pitch=1000, thr=1500, yaw=2000), 0.0, DEBOUNCE_S)
    out = _step(mc, rc, FlightMode.STABILIZED, est_pos=(4.0, 5.0, -6.0), est_yaw=0.3)
    tilt = math.radians(p["MAN_TILT_MAX"])
    assert out.thrust_n == pytest.approx(HOVER_N)
    assert out.tilt_sp_rad == pytest.approx((tilt, tilt))  # roll right; stick back: pitch up (+)
    assert out.yaw_rate_sp_rad_s == pytest.approx(math.radians(p["MAN_YAW_RATE"]))
    np.testing.assert_array_equal(out.pos_ned_m, [4, 5, -6])
    assert out.hold_updates == {ALT: -6.0, ROLL_Y: 5.0, PITCH_X: 4.0, YAW: 0.3}


def test_leaving_semi_for_auto_leaves_the_hold_where_the_pilot_put_it():
    rc, mc = RcInput(), ManualControl()
    rc.update(_ch(pitch=2000), 0.0, DEBOUNCE_S)
    for _ in range(5):
        out = _step(mc, rc, FlightMode.POSCTL, dt_s=0.1)
    x_left = out.pos_ned_m[0]
    out = _step(mc, rc, FlightMode.AUTO_LOITER)  # the mode's preset is auto again
    assert out.hold_updates[PITCH_X] == pytest.approx(x_left)
    assert out.pos_ned_m[0] == pytest.approx(x_left)
