"""MAVSDK 3.x: bad fences, a fence and a rally point uploaded, a breach, RTL to the rally point."""

import argparse
import asyncio
import json
import math

from common import R, armable, connected, first  # this folder
from mavsdk.geofence import FenceType, GeofenceData, Point, Polygon
from mavsdk.mission_raw import MissionItem


def latlon(home, n, e):
    lat = home.latitude_deg + math.degrees(n / R)
    return lat, home.longitude_deg + math.degrees(e / (R * math.cos(math.radians(home.latitude_deg))))


def ne(home, p):
    return [math.radians(p.latitude_deg - home.latitude_deg) * R,
            math.radians(p.longitude_deg - home.longitude_deg) * R * math.cos(math.radians(home.latitude_deg))]


async def main(a):
    drone = await connected(a)
    tel, act, geo, raw, par = drone.telemetry, drone.action, drone.geofence, drone.mission_raw, drone.param
    await armable(tel)
    home = await first(tel.home(), lambda h: True)

    def poly(corners):
        return Polygon([Point(*latlon(home, n, e)) for n, e in corners], FenceType.INCLUSION)

    out = {"refused": []}
    for name, bad in (("2 vertices", poly([(0, 0), (10, 0)])),
                      ("crossing", poly([(-10, -10), (10, 10), (10, -10), (-10, 10)]))):
        try:
            await geo.upload_geofence(GeofenceData([bad], []))
        except Exception as e:  # the script reports MAVSDK's error, the test judges it
            out["refused"].append((name, str(e)))
    f = a.fence
    await geo.upload_geofence(GeofenceData([poly([(-f, -f), (f, -f), (f, f), (-f, f)])], []))
    rn, re_ = (float(v) for v in a.rally.split(","))
    lat, lon = latlon(home, rn, re_)
    await raw.upload_rally_points([MissionItem(0, 6, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                                               int(round(lon * 1e7)), a.alt, 2)])
    await par.set_param_int("GF_ACTION", 3)
    await par.set_param_float("RTL_RETURN_ALT", a.alt)
    await par.set_param_float("RTL_DESCEND_ALT", a.alt)
    await act.set_takeoff_altitude(a.alt)
    await act.arm()
    await act.takeoff()
    await first(tel.flight_mode(), lambda m: m.name == "HOLD")
    gn, ge = (float(v) for v in a.goto.split(","))
    lat, lon = latlon(home, gn, ge)
    peak = [-math.inf, 0.0]  # the farthest north it got, and east there (see the test's _judge)

    async def track():
        async for p in tel.position():
            n, e = ne(home, p)
            if n > peak[0]:
                peak[:] = [n, e]

    tracker = asyncio.ensure_future(track())
    await act.goto_location(lat, lon, home.absolute_altitude_m + a.alt, 0.0)
    await first(tel.flight_mode(), lambda m: m.name == "RETURN_TO_LAUNCH")
    await first(tel.landed_state(), lambda s: s.name == "ON_GROUND")
    tracker.cancel()
    out["breach_ne"] = peak
    out["landed_ne"] = ne(home, await first(tel.position(), lambda p: True))
    print(json.dumps(out))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--fence", type=float, required=True)
p.add_argument("--rally", required=True)
p.add_argument("--goto", required=True)
p.add_argument("--alt", type=float, required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 140))
