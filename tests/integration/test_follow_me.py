"""Follow-me as PX4 flies it, from MAVSDK's ``follow_me`` plugin (4.x and 3.x), lockstep at max speed (issue 18).

One flight per client: ``follow_me.set_config`` (FLW_TGT_HT, _DST, _FA, ...), take off,
``follow_me.start()`` (AUTO.FOLLOW_TARGET), then a target that walks east at
WALK_M_S for WALK_S on the vehicle's simulated clock (ATTITUDE's time) and stops.
Judged on the vehicle's own telemetry once settled: FLW_TGT_DST from the target
at FLW_TGT_FA from the target's course (east), FLW_TGT_HT above home, facing it.

In the 4.x flight, pymavlink (on the ground-station port) sends FOLLOW_TARGET
fixes whose lat/lon are what a C client's NaN becomes in degE7 (INT32_MIN) and
MAVLink's "unknown" (INT32_MAX): each refused with its reason in a STATUSTEXT,
the vehicle still following where it was. ``follow_me.stop()`` then leaves the
mode (Hold).
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.follow_me import (  # noqa: E402
    Config,
    FollowMeAsync,
    FollowMeError,
    FollowMeResult,
    TargetLocation,
)
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla  # noqa: E402
from tests.integration.harness import Stack  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402
from tests.integration.mavsdk4 import first, fly_mavsdk4  # noqa: E402

ALT_M = 6.0  # take-off height; follow-me then climbs to FLW_TGT_HT
WALK_M_S = 1.0
WALK_S = 12.0  # simulated seconds of walking
SETTLE_S = 10.0  # simulated seconds standing still before the judgement
START_NE = (-6.0, 0.0)  # the target starts 6 m south of home, where the vehicle hovers


def station(end_ne, dist_m: float, fa_deg: float) -> tuple[float, float]:
    """Where the vehicle should end: FLW_TGT_DST from the target at FLW_TGT_FA from its course (east)."""
    a = math.radians(90.0 + fa_deg)
    return end_ne[0] + dist_m * math.cos(a), end_ne[1] + dist_m * math.sin(a)


async def fly(system, stack: Stack, cfg: dict) -> dict:
    tel, act, par, fm = TelemetryAsync(system), ActionAsync(system), ParamAsync(system), FollowMeAsync(system)
    out: dict = {"texts": []}

    async def texts():  # the STATUSTEXTs, as MAVSDK shows them
        async for t in tel.subscribe_status_text():
            out["texts"].append(t.text)

    collector = asyncio.ensure_future(texts())
    try:
        return await _fly(tel, act, par, fm, stack, cfg, out)
    finally:
        collector.cancel()


async def _fly(tel, act, par, fm, stack: Stack, cfg: dict, out: dict) -> dict:
    await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
                60.0, "health")
    h = await tel.home()
    home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)
    await fm.set_config(Config(cfg["ht"], cfg["dst"], 0.1, Config.FollowAltitudeMode.CONSTANT, 5.0, cfg["fa"]))
    out["params"] = [await par.get_param_float(n) for n in ("FLW_TGT_HT", "FLW_TGT_DST", "FLW_TGT_FA")]
    await act.set_takeoff_altitude(ALT_M)
    await act.arm()
    await act.takeoff()
    await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 60.0, "hold after takeoff")
    await fm.start()
    out["mode"] = (await first(tel.subscribe_flight_mode(), lambda m: m.name == "FOLLOW_ME", 10.0,
                               "FOLLOW_ME after follow_me.start")).name
    last: dict = {}

    async def walk(t_start: float | None, seconds: float) -> float:
        """Stream the target, walking from ``t_start`` (None: now) on the vehicle's simulated clock, for
        ``seconds`` of it; returns ``t_start``."""
        t_first = None
        async for att in tel.subscribe_attitude_euler():
            t = att.timestamp_us * 1e-6
            t_start = t if t_start is None else t_start
            t_first = t if t_first is None else t_first
            walked = min(max(t - t_start, 0.0), WALK_S) * WALK_M_S
            last["end"] = (START_NE[0], START_NE[1] + walked)
            lat, lon, _ = ned_to_lla(home, np.array([*last["end"], 0.0]))
            try:
                await fm.set_target_location(TargetLocation(float(lat), float(lon), home.alt_m, 0.0, 0.0, 0.0))
            except FollowMeError as e:  # MAVSDK's plugin may see the mode a heartbeat after telemetry does
                if e.result != FollowMeResult.NOT_ACTIVE:
                    raise
            if t - t_first >= seconds:
                return t_start

    t0 = await walk(None, WALK_S + SETTLE_S)
    out["end"] = last["end"]
    out["at_rest"] = await where(tel, home)
    if stack.master is not None:  # pymavlink: fixes that cannot be a target, while following
        out["bad"] = await asyncio.get_running_loop().run_in_executor(None, lambda: send_bad_fixes(stack))
        await walk(t0, 3.0)  # the resting target, three simulated seconds more
        out["after_bad"] = await where(tel, home)
        out["mode_after_bad"] = (await tel.flight_mode()).name
    await fm.stop()
    out["mode_after"] = (await first(tel.subscribe_flight_mode(), lambda m: m.name != "FOLLOW_ME", 10.0,
                                     "mode after follow_me.stop")).name
    return out


def send_bad_fixes(stack: Stack) -> list[str]:
    """FOLLOW_TARGET with lat INT32_MIN (a C client's NaN) and lon INT32_MAX (MAVLink's unknown): the answers."""
    for _ in range(100_000):  # what queued up unread during the flight, so the answers are not dropped
        if stack.master.recv_match(blocking=False) is None:
            break
    stack.wait("HEARTBEAT")  # pymavlink sends to where the autopilot last spoke from
    answers = []
    for what, lat, lon in (("latitude", -2**31, 0), ("longitude", 0, 2**31 - 1)):
        stack.master.mav.follow_target_send(0, 1, lat, lon, math.nan, [0] * 3, [0] * 3, [1, 0, 0, 0], [0] * 3,
                                            [0] * 3, 0)
        answers.append(stack.wait("STATUSTEXT", lambda m, w=what: m.text.startswith(f"Follow target: {w}"),
                                  10.0).text)
    return answers


async def where(tel, home: GeoOrigin) -> dict:
    p = await tel.position()
    ned = lla_to_ned(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)
    return {"ne": [float(ned[0]), float(ned[1])], "alt_rel": p.relative_altitude_m,
            "heading": (await tel.heading()).heading_deg}


def _judge(out: dict, cfg: dict) -> None:
    assert out["params"] == [cfg["ht"], cfg["dst"], cfg["fa"]], out["params"]  # set_config reached the vehicle
    assert out["mode"] == "FOLLOW_ME"
    end = out["end"]
    assert abs(end[1] - START_NE[1] - WALK_M_S * WALK_S) < 1e-6, end  # the target did walk its whole way
    want = station(end, cfg["dst"], cfg["fa"])
    rest = out["at_rest"]
    assert math.dist(rest["ne"], want) < 1.0, (rest, want)
    assert abs(rest["alt_rel"] - cfg["ht"]) < 0.5, rest
    to_target = math.degrees(math.atan2(end[1] - rest["ne"][1], end[0] - rest["ne"][0]))
    assert abs((rest["heading"] - to_target + 180.0) % 360.0 - 180.0) < 10.0, (rest, to_target)
    assert out["mode_after"] == "HOLD", out["mode_after"]


def test_follow_me_mavsdk4_and_a_nan_target_from_pymavlink(tmp_path):
    cfg = {"ht": 10.0, "dst": 5.0, "fa": 90.0}  # 90: on the target's right (south, walking east)
    stack = Stack(tmp_path, logs=False, duration_s=300.0)
    out = fly_mavsdk4(stack, lambda system: fly(system, stack, cfg), isolate=False)  # it uses the stack's link too
    _judge(out, cfg)
    said = [t for t in out["texts"] if t.startswith("Follow me")]
    assert said[:2] == ["Follow me: waiting for the target, holding", "Follow me: following the target"], said
    assert out["bad"] == ["Follow target: latitude -2147483648 invalid",
                          "Follow target: longitude 2147483647 invalid"], out["bad"]
    # untouched: still following, still where it was (within the 1 m the station itself is judged to above: a fix
    # taken for a target would have sent the vehicle kilometres away; the two samples are a wall-clock interval
    # apart, which flat out is several simulated seconds of the estimate's noise, more as the lockstep gets faster)
    assert out["mode_after_bad"] == "FOLLOW_ME"
    assert math.dist(out["after_bad"]["ne"], out["at_rest"]["ne"]) < 1.0, out


def test_follow_me_mavsdk3(tmp_path):
    cfg = {"ht": 9.0, "dst": 6.0, "fa": 180.0}  # PX4's default angle: behind the target (west)
    stack = Stack(tmp_path, logs=False, duration_s=300.0, connect=False)
    try:
        out = run_mavsdk3("follow_me.py", "--udp-port", str(stack.ports.api_remote), "--alt", str(ALT_M),
                          "--ht", str(cfg["ht"]), "--dst", str(cfg["dst"]), "--fa", str(cfg["fa"]),
                          "--walk-speed", str(WALK_M_S), "--walk", str(WALK_S), "--settle", str(SETTLE_S),
                          "--start-n", str(START_NE[0]), "--start-e", str(START_NE[1]))
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    _judge(out, cfg)
