"""Offboard in every PX4 form, as users' MAVSDK scripts fly it (issue 18).

One paced flight (``--speed 4``: MAVSDK streams its setpoints at 20 Hz of
wall clock and the loss timeout counts wall time) per client:

* MAVSDK 4.x: take off, then ``offboard.start()`` with a velocity NED
  setpoint, a body-frame velocity, a moving position + velocity
  feed-forward, an attitude + thrust, then ``offboard.stop()`` (Hold) and
  land. Each form is judged on the vehicle's own telemetry over its window.
* MAVSDK 3.x: the same forms from the 3.x API (a subprocess script).
* pymavlink (what MAVSDK cannot send): every senseless type_mask answered as
  PX4's rules say, with its reason in a STATUSTEXT, while the flight in
  progress goes on untouched; a SET_POSITION_TARGET_GLOBAL_INT position
  (relative altitude) flown to; acceleration-only setpoints (the velocity
  integrates them); body rates.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import time

import numpy as np
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    Attitude,
    OffboardAsync,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync  # noqa: E402

from mav6.geo import GeoOrigin, ned_to_lla  # noqa: E402
from tests.integration.harness import M, Stack  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402
from tests.integration.mavsdk4 import first, fly_mavsdk4  # noqa: E402

SPEED = "4"
WINDOW_S = 2.0  # each form flies WINDOW_S x SPEED simulated seconds (8: the law's poles at -1 rad/s settle in ~6)
V = 1.0  # m/s
ROLL_DEG = 8.0
HOVER_THRUST = 0.5  # MPC_THR_HOVER's default: what a PX4 script's hover thrust means here


SIM = {"t": 0.0}  # the vehicle's simulated clock (s), from ATTITUDE's time (run_clock)


async def run_clock(tel) -> None:
    async for att in tel.subscribe_attitude_euler():
        SIM["t"] = att.timestamp_us * 1e-6


async def collect(gen, seconds: float, each=None) -> list:
    """Samples of ``gen`` over ``seconds`` of *simulated* time (SPEED x wall only on an idle machine)."""
    out, t_end = [], SIM["t"] + seconds * float(SPEED)
    async for v in gen:
        out.append(v)
        if each is not None:
            await each()
        if SIM["t"] >= t_end:
            return out
    return out


def late_median(samples: list[float]) -> float:
    """The median of the last quarter of a window (once the vehicle has answered the new form)."""
    return statistics.median(samples[3 * len(samples) // 4:])


async def fly_forms(system) -> dict:
    tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    clock = asyncio.ensure_future(run_clock(tel))
    try:
        return await _fly_forms(tel, act, off)
    finally:
        clock.cancel()


async def _fly_forms(tel, act, off) -> dict:
    out: dict = {}
    await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
                60.0, "health")
    await act.set_takeoff_altitude(5.0)
    await act.arm()
    await act.takeoff()
    await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 60.0, "hold after takeoff")

    await off.set_velocity_ned(VelocityNedYaw(V, 0.0, 0.0, 0.0))
    await off.start()
    out["mode"] = (await first(tel.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", 10.0,
                               "OFFBOARD after offboard.start")).name
    pv = await collect(tel.subscribe_position_velocity_ned(), WINDOW_S)
    out["ned"] = [late_median([getattr(p.velocity, a) for p in pv]) for a in ("north_m_s", "east_m_s", "down_m_s")]

    await off.set_velocity_body(VelocityBodyYawspeed(0.0, V, 0.0, 0.0))  # heading north: right is east
    pv = await collect(tel.subscribe_position_velocity_ned(), WINDOW_S)
    out["body"] = [late_median([getattr(p.velocity, a) for p in pv]) for a in ("north_m_s", "east_m_s", "down_m_s")]

    # stop first: the moving point starts where the vehicle is, not where a telemetry sample saw it moving
    # (a setpoint step beyond PH_Y_TOL would restart Table I, by design)
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await collect(tel.subscribe_position_velocity_ned(), 1.5)
    start = (await tel.position_velocity_ned()).position
    p0 = (start.north_m, start.east_m, start.down_m)
    clock: dict = {}  # the moving point runs on the vehicle's simulated clock (ATTITUDE's time), not the wall

    def target() -> tuple[float, float, float]:
        return (p0[0] + V * (clock["t"] - clock["t0"]), p0[1], p0[2])

    async def stream_pv(att=None):
        if att is not None:
            clock.setdefault("t0", att.timestamp_us * 1e-6)
            clock["t"] = att.timestamp_us * 1e-6
        if "t" not in clock:
            return
        n, e, d = target()
        await off.set_position_velocity_ned(PositionNedYaw(n, e, d, 0.0), VelocityNedYaw(V, 0.0, 0.0, 0.0))

    vn: list[float] = []
    t_end = SIM["t"] + WINDOW_S * float(SPEED)
    async for att in tel.subscribe_attitude_euler():
        await stream_pv(att)
        vn.append((await tel.position_velocity_ned()).velocity.north_m_s)  # the latest, as each attitude comes
        if att.timestamp_us * 1e-6 >= t_end:
            break
    last = (await tel.position_velocity_ned()).position
    out["pv_vn"] = late_median(vn)
    out["pv_lag_m"] = target()[0] - last.north_m

    await off.set_attitude(Attitude(ROLL_DEG, 0.0, 0.0, HOVER_THRUST))
    att = await collect(tel.subscribe_attitude_euler(), 1.5)
    out["roll_deg"] = late_median([a.roll_deg for a in att])
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))  # stop the drift before leaving
    await collect(tel.subscribe_position_velocity_ned(), 1.0)
    await off.stop()
    out["mode_after"] = (await first(tel.subscribe_flight_mode(), lambda m: m.name != "OFFBOARD", 10.0,
                                     "mode after offboard.stop")).name
    await act.land()
    await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 60.0, "landing")
    return out


def _judge(out: dict) -> None:
    assert out["mode"] == "OFFBOARD"
    vn, ve, vd = out["ned"]
    assert abs(vn - V) < 0.25 and abs(ve) < 0.25 and abs(vd) < 0.25, out["ned"]
    vn, ve, vd = out["body"]
    assert abs(ve - V) < 0.25 and abs(vn) < 0.25 and abs(vd) < 0.25, out["body"]
    assert abs(out["pv_vn"] - V) < 0.25, out["pv_vn"]
    assert abs(out["pv_lag_m"]) < 1.0, out["pv_lag_m"]  # the feed-forward keeps it on the moving point
    assert abs(out["roll_deg"] - ROLL_DEG) < 2.0, out["roll_deg"]
    assert out["mode_after"] == "HOLD", out["mode_after"]


def test_offboard_forms_mavsdk4(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=200.0, connect=False, speed=SPEED)
    _judge(fly_mavsdk4(stack, fly_forms))


def test_offboard_forms_mavsdk3(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=200.0, connect=False, speed=SPEED)
    try:
        result = run_mavsdk3("offboard_forms.py", "--udp-port", str(stack.ports.api_remote), "--speed", SPEED,
                             "--window", str(WINDOW_S), "--v", str(V), "--roll", str(ROLL_DEG),
                             "--thrust", str(HOVER_THRUST), timeout_s=170.0)
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    _judge(result)


# --- what MAVSDK cannot send: senseless setpoints, body rates (pymavlink) ---------------------------------

IGNORE_ALL_PVA = 0b0000_0001_1111_1111  # x..z, vx..vz, ax..az ignored
FORCE = 1 << 9
ATT_IGNORE_RATES = 0b0000_0111
POS_YAW = 0b1001_1111_1000  # x, y, z and yaw
ACC_YAW = 0b1000_0011_1111  # ax, ay, az and yaw: position and velocity ignored
GLOBAL_OFFSET = (4.0, -1.0, 7.0)  # the global setpoint: m north and east of home, m above it
ACC_M_S2 = 0.5
ACC_S = 2.0  # so the velocity it integrates is 1 m/s
CRUISE_S = 6.0  # the law's chain follows a velocity ramp seconds behind: judged once settled


def _bad_inputs(stack: Stack, each) -> list[tuple[str, str]]:
    """Each senseless setpoint, and the STATUSTEXT that answers it."""
    mav = stack.master.mav
    cases = [
        ("all ignored", lambda: mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, IGNORE_ALL_PVA, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), "gives x no setpoint"),
        ("force", lambda: mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b1101_1111_1000 | FORCE, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0),
         "force setpoints"),
        ("NaN position", lambda: mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b1101_1111_1000, math.nan, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0),
         "x is not a number"),
        ("terrain frame", lambda: mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_GLOBAL_TERRAIN_ALT, 0b1101_1111_1000, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0),
         "not a local frame"),
        ("no attitude, no rates", lambda: mav.set_attitude_target_send(
            0, 1, 1, 0b1000_0111, [1, 0, 0, 0], 0, 0, 0, 0.5), "ignores attitude and rates"),
        ("some rates", lambda: mav.set_attitude_target_send(
            0, 1, 1, 0b1000_0001, [1, 0, 0, 0], 0, 0, 0, 0.5), "only some body rates"),
        ("not a unit quaternion", lambda: mav.set_attitude_target_send(
            0, 1, 1, ATT_IGNORE_RATES, [2, 0, 0, 0], 0, 0, 0, 0.5), "not a unit quaternion"),
        ("thrust > 1", lambda: mav.set_attitude_target_send(
            0, 1, 1, ATT_IGNORE_RATES, [1, 0, 0, 0], 0, 0, 0, 1.5), "outside 0..1"),
    ]
    answers = []
    for name, send, expect in cases:
        send()
        answers.append((name, stack.wait("STATUSTEXT", lambda m, e=expect: e in m.text, 5.0, each).text))
    return answers


def test_senseless_setpoints_refused_with_reason_flight_untouched_and_body_rates(tmp_path):
    hold = (3.0, -2.0, -6.0)
    stack = Stack(tmp_path, logs=False, duration_s=200.0, speed=SPEED)
    try:
        stack.wait("HEARTBEAT", timeout_s=30.0)
        state = {"next": 0.0, "send": lambda: stack.send_position_target(*hold)}

        def stream():
            now = time.monotonic()
            if now >= state["next"]:
                state["send"]()
                state["next"] = now + 0.05

        for _ in range(5):
            stream()
            stack.wait("HEARTBEAT", each=stream)
        assert stack.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, each=stream) == 0
        stack.arm_when_ready(each=stream)
        stack.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), hold) < 0.5, 60.0, each=stream)
        answers = []
        answers = _bad_inputs(stack, stream)
        # untouched: still in OFFBOARD, still at the hold point a few simulated seconds later
        stack.wait("HEARTBEAT", each=stream)
        here = stack.wait("LOCAL_POSITION_NED", each=stream)
        mode = stack.wait_mode("OFFBOARD", each=stream)
        # SET_POSITION_TARGET_GLOBAL_INT: a point given by lat/lon and height above home
        h = stack.wait("HOME_POSITION", each=stream)
        n, e, up = GLOBAL_OFFSET
        lat, lon, _ = ned_to_lla(GeoOrigin(h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3),
                                 np.array([n, e, 0.0]))
        goal = (h.x + n, h.y + e, h.z - up)  # where that is in LOCAL_POSITION_NED's frame
        state["send"] = lambda: stack.master.mav.set_position_target_global_int_send(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_YAW, int(round(float(lat) * 1e7)),
            int(round(float(lon) * 1e7)), up, 0, 0, 0, 0, 0, 0, 0, 0)
        at_global = stack.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), goal) < 0.5, 60.0,
                               each=stream)
        # acceleration only (simulated seconds): ACC_M_S2 north for ACC_S, none for CRUISE_S (the velocity it
        # integrated is kept), as much south for ACC_S, none for CRUISE_S (stopped)
        acc = {"a": 0.0}
        state["send"] = lambda: stack.master.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, ACC_YAW, 0, 0, 0, 0, 0, 0, acc["a"], 0, 0, 0, 0)
        legs, targets = [], []
        for a, seconds in ((ACC_M_S2, ACC_S), (0.0, CRUISE_S), (-ACC_M_S2, ACC_S), (0.0, CRUISE_S)):
            acc["a"] = a
            state["next"] = 0.0  # sent at once
            t = stack.wait("LOCAL_POSITION_NED", each=stream)
            legs.append(t)
            t_end = t.time_boot_ms + 1000 * seconds
            legs.append(stack.wait("LOCAL_POSITION_NED", lambda m, t_end=t_end: m.time_boot_ms >= t_end, 30.0,
                                   each=stream))
            # the vehicle's own setpoint (POSITION_TARGET_LOCAL_NED) at the leg's end
            targets.append(stack.wait("POSITION_TARGET_LOCAL_NED", lambda m, t_end=t_end: m.time_boot_ms >= t_end,
                                      10.0, each=stream))
        t_acc, cruise, stopped = legs[0], legs[3], legs[7]
        state["send"] = lambda: stack.send_position_target(stopped.x, stopped.y, stopped.z)
        # body rates: roll right at 0.1 rad/s for two simulated seconds (ATTITUDE's clock), with hover thrust
        # (t0 may be older than the first command's arrival by this client's lag: the ramp is judged by its
        # slope over the second of the two seconds, which the lag does not shorten)
        t0 = stack.wait("ATTITUDE", each=stream).time_boot_ms
        att = mid = None
        while att is None:
            stack.master.mav.set_attitude_target_send(0, 1, 1, 0b1000_0000, [1, 0, 0, 0], 0.1, 0, 0, HOVER_THRUST)
            m = stack.pump(0.02)
            if m is not None and m.get_type() == "ATTITUDE" and m.time_boot_ms >= t0 + 1000 and mid is None:
                mid = m
            elif m is not None and m.get_type() == "ATTITUDE" and m.time_boot_ms >= t0 + 2000:
                att = m
        roll, roll_rate = att.roll, att.rollspeed
        roll_slope = (att.roll - mid.roll) / max((att.time_boot_ms - mid.time_boot_ms) * 1e-3, 1e-3)
        for _ in range(10):  # level again, then back to the position form
            stack.master.mav.set_attitude_target_send(0, 1, 1, ATT_IGNORE_RATES, [1, 0, 0, 0], 0, 0, 0, HOVER_THRUST)
            stack.pump(0.02)
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    assert len(answers) == 8, answers
    assert at_global.time_boot_ms > here.time_boot_ms  # reached (the wait's condition: within 0.5 m)
    # the velocity setpoint integrates the acceleration: ACC_M_S2 x (how long it acted) kept, then less again.
    # How long each acceleration acted is the test's wall-clock streaming (a leg changes when this process
    # sees a LOCAL_POSITION_NED past its time, the vehicle runs SPEED x faster): so the vehicle is judged
    # against its own setpoint (POSITION_TARGET_LOCAL_NED, position and velocity), and the streaming only
    # within wide bounds
    kept, residual = targets[1], targets[3]
    assert 0.8 * ACC_M_S2 * ACC_S < kept.vx < ACC_M_S2 * (ACC_S + 2.0), kept
    assert abs(residual.vx) < 0.5 * kept.vx, residual  # the south acceleration took most of it back
    assert abs(cruise.vx - kept.vx) < 0.15, (cruise, kept)  # the law follows the integrated velocity
    assert abs(stopped.vx - residual.vx) < 0.15, (stopped, residual)
    assert stopped.x - t_acc.x > 5.0, (t_acc, stopped)  # about 8 m north when nothing is late
    # ay = az = 0: the east and down velocity setpoints stay 0 and the vehicle holds them. With PX4's default
    # (OFB_LEASH_* = 0: the position setpoint rides on the estimate) velocity control has no position memory,
    # so what the north manoeuvre's transients pushed it east stays: bounded loosely (0.5-1 m seen under load)
    assert all(abs(t.vy) < 1e-6 and abs(t.vz) < 1e-6 for t in targets), targets
    assert abs(stopped.vy) < 0.1 and abs(stopped.vz) < 0.1, stopped
    assert abs(stopped.z - t_acc.z) < 0.5 and abs(stopped.y - t_acc.y) < 1.5, (t_acc, stopped)
    assert math.dist((here.x, here.y, here.z), hold) < 0.5, here
    assert mode is not None
    assert 0.07 < roll_rate < 0.13, roll_rate  # the commanded body rate
    # the angle setpoint ramps at 0.1 rad/s; the law's angle chain (φ̈ = -4φ̇ - 6(φ - φ_d)) follows a ramp
    # 4/6 s behind (its transient decays with a 0.5 s time constant): the roll grows at the ramp's rate in
    # the second second, and is ≈ 0.2 - 0.067 rad after two (less by what the client's lag took off)
    print(f"\nbody-rate form: rate {roll_rate:.3f} rad/s, roll {roll:.3f} rad, growing {roll_slope:.3f} rad/s")
    assert 0.07 < roll_slope < 0.13, (roll_slope, mid, att)
    assert 0.05 < roll < 0.2, roll
