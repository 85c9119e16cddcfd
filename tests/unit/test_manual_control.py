"""MANUAL_CONTROL as a stick source (autopilot.rc): PX4's scaling, the aux switches, the
COM_RC_IN_MODE selector, the loss, and the gate that ignores bad input (pure, no network)."""

from __future__ import annotations

import pytest

from autopilot.gcs.interface import FlightMode, StickSource
from autopilot.rc import (
    IN_DISABLED,
    IN_EITHER,
    IN_KEEP_FIRST,
    IN_MAVLINK,
    IN_MAVLINK_FIRST,
    IN_RC,
    IN_RC_FIRST,
    INT16_MAX,
    MC_RATE_MAX_HZ,
    AxisMode,
    ManualControlGate,
    RcInput,
    manual_control_channels,
)

RC, MAV0, MAV1 = StickSource.RC, StickSource.MAVLINK_0, StickSource.MAVLINK_1
AUX_ALL = 0b0011_1100  # enabled_extensions: aux1..aux4 valid
TIMEOUT_S = 0.5


def mc(x=0, y=0, z=500, r=0, ext=0, aux=(0, 0, 0, 0, 0, 0)):
    return manual_control_channels(x, y, z, r, ext, aux)


def test_px4_scaling_of_the_sticks():
    rc = RcInput()
    rc.update(mc(x=1000, y=-500, z=1000, r=250), 0.0, 0.0, MAV0)
    s = rc.sticks(deadzone=0.0)
    assert s.pitch == pytest.approx(1.0)  # x: pitch, + forward
    assert s.roll == pytest.approx(-0.5)  # y: roll
    assert s.yaw == pytest.approx(0.25)  # r: yaw
    assert s.throttle == pytest.approx(1.0) and s.throttle_centred == pytest.approx(1.0)  # z 0..1000
    rc.update(mc(z=500), 0.1, 0.0, MAV0)
    assert rc.sticks(0.0).throttle_centred == 0.0  # z = 500 is the centred throttle (hold / hover)
    rc.update(mc(z=-200), 0.2, 0.0, MAV0)
    assert rc.sticks(0.0).throttle == 0.0  # PX4 reads z as 0..1000: below 0 is idle


def test_int16_max_marks_an_axis_invalid_and_it_reads_centred():
    ch = mc(x=INT16_MAX, y=INT16_MAX, z=INT16_MAX, r=INT16_MAX)
    assert ch[:4] == (1500, 1500, 1500, 1500)


def test_aux1_to_aux4_are_the_axis_switches_and_a_clear_bit_releases():
    rc = RcInput()
    aux = (-1000, 0, 1000, -401, 0, 0)  # alt auto, yaw semi, roll/y manual, pitch/x auto (just below -400)
    rc.update(mc(ext=AUX_ALL, aux=aux), 0.0, 0.0, MAV0)
    assert rc.axis_modes(FlightMode.AUTO_LOITER) == (AxisMode.AUTO, AxisMode.SEMI, AxisMode.MANUAL, AxisMode.AUTO)
    rc.update(mc(ext=AUX_ALL & ~(1 << 4), aux=aux), 0.1, 0.0, MAV0)  # aux3 (roll/y) no longer valid
    assert rc.axis_modes(FlightMode.POSCTL)[2] == AxisMode.SEMI  # released: POSCTL's preset
    rc.update(mc(ext=0), 0.2, 0.0, MAV0)  # no extension at all (MAVSDK): every axis the flight mode's
    assert rc.axis_modes(FlightMode.POSCTL) == (AxisMode.SEMI,) * 4


def test_thresholds_of_the_aux_switches():
    rc = RcInput()
    for aux_v, want in ((-400, AxisMode.SEMI), (400, AxisMode.SEMI), (401, AxisMode.MANUAL), (-402, AxisMode.AUTO)):
        rc.update(mc(ext=1 << 2, aux=(aux_v, 0, 0, 0, 0, 0)), 0.0, 0.0, MAV0)
        assert rc.axis_modes(FlightMode.AUTO_LOITER)[0] == want, aux_v


@pytest.mark.parametrize("in_mode, first, second, chosen", [
    (IN_RC, MAV0, RC, RC),  # MAVLink is never used
    (IN_MAVLINK, RC, MAV0, MAV0),
    (IN_KEEP_FIRST, RC, MAV0, RC),  # the first one stays
    (IN_KEEP_FIRST, MAV0, RC, MAV0),
    (IN_EITHER, MAV0, RC, MAV0),  # no priority: the chosen one stays while valid
    (IN_RC_FIRST, MAV0, RC, RC),  # RC takes over at once
    (IN_MAVLINK_FIRST, RC, MAV1, MAV1),
    (IN_DISABLED, RC, MAV0, None),
])
def test_com_rc_in_mode_chooses_as_px4(in_mode, first, second, chosen):
    rc = RcInput()
    for k in range(5):
        t = 0.04 * k
        rc.update(mc(y=100) if first.is_mavlink else (1600,) + (None,) * 17, t, 0.0, first, in_mode, TIMEOUT_S)
        rc.update(mc(y=-100) if second.is_mavlink else (1400,) + (None,) * 17, t + 0.02, 0.0, second, in_mode,
                  TIMEOUT_S)
    assert rc.chosen == chosen
    if chosen is not None:  # the sticks are the chosen source's
        assert rc.channels_us[0] == ({first: 1550, second: 1450}[chosen] if chosen.is_mavlink
                                     else {first: 1600, second: 1400}[chosen])


def test_keep_first_survives_a_loss_and_fallback_takes_over_in_either():
    rc = RcInput()
    rc.update(mc(y=100), 0.0, 0.0, MAV0, IN_KEEP_FIRST, TIMEOUT_S)
    rc.update((1400,) + (None,) * 17, 0.7, 0.0, RC, IN_KEEP_FIRST, TIMEOUT_S)
    assert rc.chosen is None  # MAV0 timed out, and RC is not the first: nothing flies
    rc2 = RcInput()
    rc2.update(mc(y=100), 0.0, 0.0, MAV0, IN_EITHER, TIMEOUT_S)
    rc2.update((1400,) + (None,) * 17, 0.3, 0.0, RC, IN_EITHER, TIMEOUT_S)
    assert rc2.chosen == MAV0
    assert rc2.check_loss(0.6, TIMEOUT_S, IN_EITHER) is None  # MAV0 lost, RC (0.3 s old) takes over
    assert rc2.chosen == RC and rc2.channels_us[0] == 1400
    assert rc2.check_loss(0.9, TIMEOUT_S, IN_EITHER) == RC  # then RC is lost too, nothing left
    assert rc2.chosen is None and rc2.channels_us == [0] * 18


def test_loss_of_a_released_source_is_no_loss():
    rc = RcInput()
    rc.update((0,) * 8 + (None,) * 10, 0.0, 0.0, RC, IN_KEEP_FIRST, TIMEOUT_S)
    assert rc.check_loss(1.0, TIMEOUT_S, IN_KEEP_FIRST) is None
    rc.update(mc(), 0.0, 0.0, MAV0, IN_MAVLINK, TIMEOUT_S)  # sticks are never "released"
    assert rc.check_loss(1.0, TIMEOUT_S, IN_MAVLINK) == MAV0


def gate_check(g: ManualControlGate, now: float, target=1, x=0, y=0, z=500, r=0, ext=0, aux=(0,) * 6):
    return g.check(target, 1, x, y, z, r, ext, aux, now)


def test_gate_ignores_bad_input_with_a_counted_reason():
    g = ManualControlGate()
    assert gate_check(g, 0.0) is None and gate_check(g, 0.01, target=0) is None  # ours, and broadcast
    assert gate_check(g, 0.02, target=7) == "system"
    assert gate_check(g, 0.03, x=1001) == "range"
    assert gate_check(g, 0.04, z=-1001) == "range"
    assert gate_check(g, 0.05, r=-30000) == "range"
    assert gate_check(g, 0.06, x=INT16_MAX) is None  # "invalid axis", not out of range
    assert gate_check(g, 0.07, ext=1 << 3, aux=(0, 5000, 0, 0, 0, 0)) == "range"
    assert gate_check(g, 0.08, ext=0, aux=(0, 5000, 0, 0, 0, 0)) is None  # aux2 not enabled: not looked at
    assert dict(g.rejected) == {"system": 1, "range": 4}
    assert g.summary() == ["4 out of range", "1 for another system"]


def test_gate_drops_a_flood_and_takes_a_steady_stream_again():
    g = ManualControlGate()
    n = 2000
    verdicts = [gate_check(g, 1.0 + k * 1e-4) for k in range(n)]  # 10 kHz for 0.2 s
    assert verdicts.count(None) == MC_RATE_MAX_HZ and g.rejected["rate"] == n - MC_RATE_MAX_HZ
    # a 50 Hz stream, starting once the flood is out of the window, is taken whole
    assert all(gate_check(g, 2.5 + k * 0.02) is None for k in range(200))


def test_a_sample_that_flies_nothing_says_why():
    rc = RcInput()
    assert rc.update(mc(), 0.0, 0.0, MAV0, IN_KEEP_FIRST, TIMEOUT_S) is None
    assert rc.update((1600,) + (None,) * 17, 0.1, 0.0, RC, IN_KEEP_FIRST, TIMEOUT_S) == \
        "RC unused: Manual control (GCS link) flies"
    assert rc.update(mc(), 0.2, 0.0, MAV1, IN_KEEP_FIRST, TIMEOUT_S) == \
        "Manual control (API link) unused: Manual control (GCS link) flies"
    rc2 = RcInput()
    assert rc2.update(mc(), 0.0, 0.0, MAV0, IN_RC, TIMEOUT_S) == "Manual control (GCS link) unused: COM_RC_IN_MODE 0"
