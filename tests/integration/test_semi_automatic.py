"""Semi-automatic flying over RC_CHANNELS_OVERRIDE (PROTOCOL.md "RC"), end to end:
the real SITL and autopilot in lockstep, overrides sent with pymavlink.

Each flight takes off with ``--goto`` to a hold point, then a stick script
runs on the simulated clock (time_boot_ms of the vehicle's own messages):
the overrides are sent at a steady wall-clock rate (the SITL paced at 4x
real time), and every assertion is made on the logs, which share the
simulated clock.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from sitl.log import read_log
from tests.integration.harness import FlightRecord, Stack

HOLD = np.array([0.0, 0.0, -10.0])
CENTRE = 1500
AUTO, SEMI, MANUAL = 1000, 1500, 2000


def channels(roll=CENTRE, pitch=CENTRE, throttle=CENTRE, yaw=CENTRE, sw=(AUTO, AUTO, AUTO, AUTO)):
    """Channels 1-8: sticks, then the switches of altitude, yaw, roll/y, pitch/x."""
    return [roll, pitch, throttle, yaw, *sw]


def fly_script(tmp_path, script, settle_s=14.0, duration_s=None, rate_hz=25.0, garbage=None, px4_main_mode=None,
               main_modes=None):
    """Take off to HOLD, then send ``script``: a list of (duration_s, channels or None). None
    sends nothing (overrides stopped). ``px4_main_mode``: switch to that flight mode (DO_SET_MODE)
    as the script starts, and record PX4's main mode of each vehicle HEARTBEAT into ``main_modes``
    (a list) when given. Returns (record, statustexts, starts): ``starts[k]`` is the simulated
    time at which the vehicle's own RC_CHANNELS (asked for at 50 Hz) first showed step k's
    channels, None for a step that sends nothing or garbage.

    Judge a step from ``starts``, not from ``settle_s`` plus the script's durations: the script
    advances on the simulated clock as this process reads it, and on a loaded machine this
    process reads the vehicle's messages late, so a step can reach the vehicle tenths of a
    second after its nominal time. The vehicle's timestamp of what it follows has no such lag."""
    total = sum(d for d, _ in script)
    # The overrides go out at a wall-clock rate while the script runs on the simulated clock, so
    # the speed bounds how much simulated time one send interval spans: at 4x, 40 ms of wall is
    # 0.16 s of flight, as a pilot's stick would be sampled. Flat out (~16x) one interval would be
    # 0.6 s, and a 1.5 s stick phase would start and end anywhere within it.
    stack = Stack(tmp_path, autopilot_args=("--goto", f"{HOLD[0]},{HOLD[1]},{-HOLD[2]}"),
                  duration_s=duration_s or settle_s + total + 2.0, speed="4")
    texts: list[tuple[float, str]] = []
    starts: list[float | None] = [None] * len(script)
    # the channels to look for in RC_CHANNELS: only those the step sets to a stick value (0 and
    # 65535 release a channel, and the vehicle then shows its own value)
    expected = [None if ch is None or garbage else {i: v for i, v in enumerate(ch) if 800 <= v <= 2200}
                for _, ch in script]
    matched = 0  # the steps whose start has been seen
    t_sim = 0.0
    origin = None
    try:
        stack.wait("HEARTBEAT", timeout_s=30)
        stack.master.mav.command_long_send(1, 1, 511, 0, 65, 20_000, 0, 0, 0, 0, 0)  # RC_CHANNELS at 50 Hz
        origin = None
        step, t_step0, next_send = 0, None, 0.0
        mode_acked, next_mode = False, 0.0
        packets = 0
        while stack.sitl.poll() is None:
            m = stack.pump(0.01)
            if m is None:
                continue
            if hasattr(m, "time_boot_ms"):
                t_sim = max(t_sim, m.time_boot_ms * 1e-3)
            if m.get_type() == "STATUSTEXT":
                texts.append((t_sim, m.text))
            if m.get_type() == "RC_CHANNELS" and t_step0 is not None and matched <= min(step, len(script) - 1):
                want = expected[matched]
                if want is None:
                    matched += 1
                elif all(getattr(m, f"chan{i + 1}_raw") == v for i, v in want.items()):
                    starts[matched] = m.time_boot_ms * 1e-3
                    matched += 1
            if main_modes is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 \
                    and m.get_srcComponent() == 1:
                main_modes.append((t_sim, (m.custom_mode >> 16) & 0xFF))  # PX4's main mode
            if m.get_type() == "COMMAND_ACK" and m.command == 176:
                mode_acked = True
            if t_sim < settle_s or step >= len(script):
                continue
            if t_step0 is None:
                t_step0 = t_sim
            # the flight mode as the script starts: DO_SET_MODE, sent again (as a ground station does) until
            # it is acknowledged, so one lost datagram cannot leave the vehicle in its old mode
            if px4_main_mode is not None and not mode_acked and time.monotonic() >= next_mode:
                stack.master.mav.command_long_send(1, 1, 176, 0, 1, px4_main_mode, 0, 0, 0, 0, 0)
                next_mode = time.monotonic() + 0.5
            dur, ch = script[step]
            if t_sim - t_step0 >= dur:
                step, t_step0 = step + 1, t_sim
                continue
            now = time.monotonic()
            if ch is not None and now >= next_send:
                values = garbage(packets, ch) if garbage else ch
                stack.master.mav.rc_channels_override_send(1, 1, *values, *([65535] * (18 - len(values))))
                packets += 1
                next_send = now + 1.0 / rate_hz
            if origin is None:
                origin = stack.origin()
    finally:
        sitl_err, _ = stack.close()
    assert stack.sitl.returncode == 0, sitl_err
    return FlightRecord.load(stack.truth_log, stack.ap_log, origin), texts, starts


def window(rec: FlightRecord, t0: float, t1: float) -> slice:
    return slice(int(np.searchsorted(rec.t_s, t0)), int(np.searchsorted(rec.t_s, t1)))


def test_semi_roll_axis_moves_y_by_the_semi_speed_and_holds(tmp_path):
    settle = 14.0
    script = [(1.0, channels(sw=(AUTO, AUTO, SEMI, AUTO))),  # switch roll/y to semi, stick centred
              (2.0, channels(roll=2000, sw=(AUTO, AUTO, SEMI, AUTO))),  # full right for 2 s
              (6.0, channels(sw=(AUTO, AUTO, SEMI, AUTO)))]  # centred: hold
    rec, texts, starts = fly_script(tmp_path, script, settle_s=settle)
    assert None not in starts, starts
    before = window(rec, settle - 0.5, settle)
    y0 = rec.truth_pos[before, 1].mean()
    during = window(rec, starts[1], starts[2] + 6.0)
    y_end = rec.truth_pos[window(rec, starts[2] + 5.0, starts[2] + 6.0), 1]
    moved = float(y_end.mean() - y0)
    print(f"\nsemi roll/y: moved {moved:.2f} m east for a 2 s full stick (semi speed 2 m/s)")
    assert 3.0 < moved < 5.0  # about MAN_SEMI_VXY × 2 s = 4 m
    assert np.ptp(y_end) < 0.3  # then holds
    x, h = rec.truth_pos[during, 0], -rec.truth_pos[during, 2]
    yaw = np.degrees(rec.truth_euler[during, 2])
    assert np.max(np.abs(x - HOLD[0])) < 0.3 and np.max(np.abs(h - 10.0)) < 0.3
    assert np.max(np.abs(yaw)) < 2.0
    assert any("roll/y semi" in t for _, t in texts)


PX4_POSCTL = 3  # PX4's main mode number of Position


def test_posctl_yaw_stick_full_turn_keeps_the_position(tmp_path):
    """Position mode (every axis semi, switches released): the yaw stick held full right turns the
    vehicle a whole turn (MAN_YAW_RATE 45°/s, 8 s) while the position holds within 0.5 m."""
    settle = 14.0
    released = (0, 0, 0, 0)  # channels 5-8 released: the flight mode's presets apply
    script = [(1.0, channels(sw=released)), (8.4, channels(yaw=2000, sw=released)), (2.0, channels(sw=released))]
    modes: list[tuple[float, int]] = []
    rec, texts, starts = fly_script(tmp_path, script, settle_s=settle, px4_main_mode=PX4_POSCTL, main_modes=modes)
    assert None not in starts, starts
    # in Position mode for the whole turn, as the vehicle's HEARTBEAT says (its persistent state; the
    # "Mode Position" STATUSTEXT is a one-off datagram)
    turn_modes = {mode for t, mode in modes if starts[1] <= t <= starts[2] + 2.0}
    assert turn_modes == {PX4_POSCTL}, (turn_modes, [t for t in texts if "phase" not in t[1]])
    p0 = rec.truth_pos[window(rec, settle - 0.5, settle), :].mean(axis=0)
    turn = window(rec, starts[1], starts[2] + 2.0)
    yaw = np.unwrap(rec.truth_euler[turn, 2])
    drift = np.linalg.norm(rec.truth_pos[turn] - p0, axis=1)
    print(f"\nPOSCTL yaw stick: turned {np.degrees(yaw.max() - yaw[0]):.0f}°, worst drift {drift.max():.2f} m")
    assert np.degrees(yaw.max() - yaw[0]) > 350.0
    assert drift.max() < 0.5


def test_altitude_manual_climbs_and_auto_holds_where_switched(tmp_path):
    settle = 14.0
    script = [(2.0, channels(sw=(MANUAL, AUTO, AUTO, AUTO))),  # manual thrust, throttle at hover
              (2.0, channels(throttle=1560, sw=(MANUAL, AUTO, AUTO, AUTO))),  # higher: climbs
              (12.0, channels(throttle=1560, sw=(AUTO, AUTO, AUTO, AUTO)))]  # back to auto
    rec, texts, starts = fly_script(tmp_path, script, settle_s=settle)
    ap = read_log(rec.ap_log)
    h = -rec.truth_pos[:, 2]
    alt_mode = ap["axmode"].astype(int) & 3
    manual = np.flatnonzero(alt_mode == 2)
    assert manual.size, "the altitude axis never went manual"
    i_switch = int(manual[-1]) + 1  # the first tick back in auto
    h_hover = h[manual[0]:manual[0] + 250]  # the first second at the hover throttle
    assert np.max(np.abs(h_hover - 10.0)) < 1.0  # hover point: roughly holds
    h_switch_est = -ap["z_m"][i_switch]  # the estimate of the tick that switched
    assert h[i_switch] > h_hover.mean() + 1.0  # the higher throttle climbed
    hold_sp = -ap["sp_z_m"][i_switch:]
    assert np.all(hold_sp == hold_sp[0]) and abs(hold_sp[0] - h_switch_est) < 1e-9  # the altitude it had
    # bumpless: the law takes over the pilot's thrust (integral preset), then settles on the target
    held = h[i_switch + 10 * 250:i_switch + 11 * 250]
    print(f"\naltitude manual: switched back at {h_switch_est:.2f} m, auto then holds {held.mean():.2f} m")
    assert abs(held.mean() - hold_sp[0]) < 0.3 and np.ptp(held) < 0.3


def test_all_axes_manual_stay_upright_and_go_where_the_sticks_say(tmp_path):
    settle = 14.0
    m4 = (MANUAL,) * 4
    script = [(2.0, channels(sw=m4)),
              (1.5, channels(roll=1600, sw=m4)),  # gentle right
              (1.5, channels(roll=1400, sw=m4)),  # and back
              (1.5, channels(pitch=1600, sw=m4)),  # gentle forward
              (1.5, channels(pitch=1400, sw=m4)),
              (2.0, channels(yaw=1600, sw=m4))]  # turn right
    rec, _, starts = fly_script(tmp_path, script, settle_s=settle)
    assert None not in starts, starts
    w = window(rec, starts[0], starts[5] + 2.0)
    tilt = np.degrees(np.abs(rec.truth_euler[w, :2]))
    assert tilt.max() < 20.0  # under MAN_TILT_MAX
    roll_phase = window(rec, starts[1], starts[2])
    assert np.mean(rec.truth_euler[roll_phase, 0]) > 0.01  # rolled right
    pitch_phase = window(rec, starts[3], starts[4])
    assert np.mean(rec.truth_euler[pitch_phase, 1]) < -0.01  # nose down
    # rolled right, it accelerates east (ÿ = g·φ): judged on the velocity change over the roll, so a
    # drift the manual vehicle had before the stick moved cannot hide it
    y = rec.truth_pos[:, 1]

    def vy(t0):
        w = window(rec, t0, t0 + 0.1)
        return (y[w.stop] - y[w.start]) / (rec.t_s[w.stop] - rec.t_s[w.start])

    assert vy(starts[2] - 0.1) > vy(starts[1] - 0.1)
    yaw = rec.truth_euler[:, 2]
    turned = yaw[window(rec, starts[5] + 1.9, starts[5] + 2.0)].mean()
    assert turned > yaw[window(rec, starts[5] - 0.1, starts[5])].mean()
    nominal = settle + np.cumsum([0.0] + [d for d, _ in script[:-1]])
    late = ", ".join(f"{t - t0:+.2f}" for t, t0 in zip(starts, nominal, strict=True))
    print(f"\nall manual: worst tilt {tilt.max():.1f}°; the steps reached the vehicle at {late} s")


def test_overrides_stop_every_axis_auto_and_holds(tmp_path):
    settle = 14.0
    script = [(1.0, channels(sw=(SEMI, SEMI, SEMI, MANUAL))),
              (1.5, channels(roll=1700, sw=(SEMI, SEMI, SEMI, MANUAL))),
              (0.5, channels(sw=(SEMI, SEMI, SEMI, MANUAL))),
              (8.0, None)]  # overrides stop
    rec, texts, starts = fly_script(tmp_path, script, settle_s=settle)
    lost = [t for t, s in texts if "RC lost" in s]
    assert lost, texts
    assert any("alt auto, yaw auto, roll/y auto, pitch/x auto" in s for t, s in texts if t >= lost[0])
    w = window(rec, lost[0] + 3.0, lost[0] + 6.0)
    p = rec.truth_pos[w]
    assert np.max(np.linalg.norm(p - p.mean(axis=0), axis=1)) < 1.0


@pytest.mark.parametrize("kind", ["out_of_range", "flicker"])
def test_garbage_on_the_rc_channels_never_tilts_beyond_the_limits(tmp_path, kind):
    rng = np.random.default_rng(5)

    def garbage(k, ch):
        if kind == "out_of_range":
            return [int(v) for v in rng.choice([0, 100, 799, 2201, 3000, 65000], size=8)]
        sw = [AUTO, SEMI, MANUAL][k % 3]  # every switch changes every packet
        return [1500 + int(rng.integers(-300, 300)), 1500 + int(rng.integers(-300, 300)), 1500, 1500,
                sw, sw, sw, sw]

    settle = 14.0
    rec, _, starts = fly_script(tmp_path, [(8.0, channels())], settle_s=settle, garbage=garbage)
    w = window(rec, settle, settle + 8.0)
    tilt = np.degrees(np.abs(rec.truth_euler[w, :2]))
    h = -rec.truth_pos[w, 2]
    print(f"\ngarbage ({kind}): worst tilt {tilt.max():.1f}°, lowest {h.min():.1f} m")
    assert tilt.max() < 20.0 and h.min() > 5.0
