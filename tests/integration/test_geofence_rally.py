"""Geofence upload and breach, rally points and an RTL that uses them (issue 18), as users' scripts do.

One flight per MAVSDK API (4.x in process, 3.x as a subprocess), lockstep at
``--speed max`` (nothing here is timed by the wall clock):

* bad fences first, answered as PX4 answers them (MISSION_ACK error, the
  reason in a STATUSTEXT): a polygon of 2 vertices, a polygon crossing itself;
* an inclusion square of +-FENCE_M about home (``geofence.upload_geofence``) with
  GF_ACTION = 3 (return), and a rally point (``mission_raw.upload_rally_points``);
* take off, fly out north past the fence (``action.goto_location``): the breach
  is caught on the estimate, RTL starts, and it returns to the rally point,
  closer than home, and lands there.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, Point, Polygon  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync  # noqa: E402

from mav6.geo import GeoOrigin, lla_to_ned, ned_to_lla  # noqa: E402
from tests.integration.harness import Stack  # noqa: E402
from tests.integration.mavsdk3 import run_mavsdk3  # noqa: E402
from tests.integration.mavsdk4 import first, fly_mavsdk4  # noqa: E402

FENCE_M = 20.0
RALLY_NE = (12.0, -10.0)  # 20 m north of the fence line it is closer than home
GOTO_NE = (40.0, 0.0)
ALT_M = 6.0


def latlon(home: GeoOrigin, n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = ned_to_lla(home, np.array([n, e, 0.0]))
    return float(lat), float(lon)


async def fly(system) -> dict:
    tel, act, geo = TelemetryAsync(system), ActionAsync(system), GeofenceAsync(system)
    raw, par = MissionRawAsync(system), ParamAsync(system)
    out: dict = {"refused": []}
    await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
                60.0, "health")
    h = await tel.home()
    home = GeoOrigin(h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)

    def poly(corners):
        return Polygon([Point(*latlon(home, n, e)) for n, e in corners], FenceType.INCLUSION)

    for name, bad in (("2 vertices", poly([(0, 0), (10, 0)])),
                      ("crossing", poly([(-10, -10), (10, 10), (10, -10), (-10, 10)]))):
        try:
            await geo.upload_geofence(GeofenceData([bad], []))
        except Exception as e:  # MAVSDK's GeofenceError carries the MISSION_ACK result
            out["refused"].append((name, str(e)))
    f = FENCE_M
    await geo.upload_geofence(GeofenceData([poly([(-f, -f), (f, -f), (f, f), (-f, f)])], []))
    lat, lon = latlon(home, *RALLY_NE)
    await raw.upload_rally_points([MissionItem(0, 6, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                                               int(round(lon * 1e7)), ALT_M, 2)])
    await par.set_param_int("GF_ACTION", 3)
    await par.set_param_float("RTL_RETURN_ALT", ALT_M)
    await par.set_param_float("RTL_DESCEND_ALT", ALT_M)
    await act.set_takeoff_altitude(ALT_M)
    await act.arm()
    await act.takeoff()
    await first(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 60.0, "hold after takeoff")
    lat, lon = latlon(home, *GOTO_NE)
    peak = [-math.inf, 0.0]  # the farthest north it got, and east there (see _judge)

    async def track():
        async for p in tel.subscribe_position():
            n, e = lla_to_ned(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)[:2]
            if n > peak[0]:
                peak[:] = [float(n), float(e)]

    tracker = asyncio.ensure_future(track())
    await act.goto_location(lat, lon, home.alt_m + ALT_M, 0.0)
    await first(tel.subscribe_flight_mode(), lambda m: m.name == "RETURN_TO_LAUNCH", 60.0, "RTL on breach")
    await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 90.0, "landing")
    tracker.cancel()
    out["breach_ne"] = peak
    p = await tel.position()
    out["landed_ne"] = lla_to_ned(home, p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)[:2].tolist()
    return out


def _judge(out: dict) -> None:
    names = [n for n, _ in out["refused"]]
    assert names == ["2 vertices", "crossing"], out["refused"]
    # Caught at the fence line: the farthest north it got is just past it. (Positions come at wall-clock
    # rates, up to ~1 s of flight apart flat out on a loaded machine: one taken when RTL is seen may be
    # from before the breach, but the turn-back is where the vehicle is slowest and best sampled.)
    n, e = out["breach_ne"]
    assert FENCE_M - 1.0 < n < FENCE_M + 6.0 and abs(e) < 2.0, out["breach_ne"]
    assert math.dist(out["landed_ne"], RALLY_NE) < 1.5, out["landed_ne"]  # the rally point, not home


def test_geofence_breach_and_rtl_to_rally_mavsdk4(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=300.0, connect=False)
    _judge(fly_mavsdk4(stack, fly))


def test_geofence_breach_and_rtl_to_rally_mavsdk3(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=300.0, connect=False)
    try:
        out = run_mavsdk3("geofence_rally.py", "--udp-port", str(stack.ports.api_remote), "--fence", str(FENCE_M),
                          "--rally", f"{RALLY_NE[0]},{RALLY_NE[1]}", "--goto", f"{GOTO_NE[0]},{GOTO_NE[1]}",
                          "--alt", str(ALT_M))
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    _judge(out)
