"""MAVSDK 3.x: refused orbits (radius 0, beyond the fence), then half a lap of a good one, with the yaw
behaviour asked (--face centre: the heading is sampled against the bearing to the centre all the way)."""

import argparse
import asyncio
import json
import math

from common import R, armable, connected, first  # this folder
from mavsdk.action import OrbitYawBehavior


async def main(a):
    drone = await connected(a)
    tel, act = drone.telemetry, drone.action
    await armable(tel)
    home = await first(tel.home(), lambda h: True)
    k = math.cos(math.radians(home.latitude_deg))

    def ne(p):
        return (math.radians(p.latitude_deg - home.latitude_deg) * R,
                math.radians(p.longitude_deg - home.longitude_deg) * R * k)

    await drone.param.set_param_float("GF_MAX_HOR_DIST", a.fence)
    await act.set_takeoff_altitude(a.alt)
    await act.arm()
    await act.takeoff()
    await first(tel.flight_mode(), lambda m: m.name == "HOLD")
    lat = home.latitude_deg + math.degrees(a.radius / R)
    face = OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER if a.face == "centre" else OrbitYawBehavior.HOLD_INITIAL_HEADING
    facing, orbiting = [], {"on": False}

    async def track_facing():
        # (heading, bearing from the vehicle to the centre), degrees, both from ONE message (ODOMETRY: local
        # NED position and attitude): a heading taken from one stream beside a position from another is
        # as stale as the slower stream's delivery, and at max speed that is several degrees of the turn
        async for o in tel.odometry():
            if not orbiting["on"]:
                continue
            facing.append(heading_and_bearing(o))

    def heading_and_bearing(o):
        q = o.q
        yaw = math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))) % 360.0
        n, e = o.position_body.x_m - a.radius, o.position_body.y_m  # local NED: origin = home (it armed there)
        return yaw, math.degrees(math.atan2(-e, -n)) % 360.0

    # 50 Hz of wall time: the test wants more than ten samples of the last three quarters of half a lap
    # (~25 simulated seconds), at 10 Hz a flight faster than ~18x real time would not give them
    await tel.set_rate_odometry(50.0)
    tracker = asyncio.ensure_future(track_facing())
    out = {"refused": []}
    for name, radius in (("radius 0", 0.0), ("beyond the fence", a.fence)):
        try:
            await act.do_orbit(radius, a.speed, face, lat, home.longitude_deg, home.absolute_altitude_m + a.alt)
        except Exception as e:  # MAVSDK's ActionError: the test judges it
            out["refused"].append((name, str(e)))
    out["mode_after_refusals"] = (await first(tel.flight_mode(), lambda m: True)).name
    await act.do_orbit(a.radius, a.speed, face, lat, home.longitude_deg, home.absolute_altitude_m + a.alt)
    swept, last, radii = 0.0, None, []
    orbiting["on"] = True
    async for p in tel.position():
        n, e = ne(p)
        n -= a.radius
        ang = math.atan2(e, n)
        if last is not None:
            swept += (ang - last + math.pi) % (2 * math.pi) - math.pi
        last = ang
        radii.append(math.hypot(n, e))
        if abs(swept) > math.pi:
            break
    tracker.cancel()
    # the final heading and bearing from one ODOMETRY too (a heading stream beside a position stream put
    # them up to 16° of the turn apart in a CI-like run)
    heading, to_centre = heading_and_bearing(await first(tel.odometry(), lambda o: True))
    out.update(swept=swept, radii=radii[len(radii) // 2:], heading_deg=heading, facing=facing[len(facing) // 4:],
               to_centre_deg=to_centre)
    print(json.dumps(out))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--radius", type=float, required=True)
p.add_argument("--speed", type=float, required=True)
p.add_argument("--alt", type=float, required=True)
p.add_argument("--fence", type=float, required=True)
p.add_argument("--face", choices=("initial", "centre"), default="initial")
asyncio.run(asyncio.wait_for(main(p.parse_args()), 140))
