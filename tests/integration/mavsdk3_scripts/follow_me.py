"""MAVSDK 3.x: follow_me.set_config, take off, follow_me.start, a target walking east on the vehicle's
simulated clock and then resting; prints where the vehicle came to rest, for the test to judge."""

import argparse
import asyncio
import json
import math

from common import R, armable, connected, first  # this folder
from mavsdk.follow_me import Config, FollowMeError, FollowMeResult, TargetLocation


async def main(a):
    drone = await connected(a)
    tel, act, fm = drone.telemetry, drone.action, drone.follow_me
    await armable(tel)
    home = await first(tel.home(), lambda h: True)
    k = math.cos(math.radians(home.latitude_deg))

    def ne(p):
        return (math.radians(p.latitude_deg - home.latitude_deg) * R,
                math.radians(p.longitude_deg - home.longitude_deg) * R * k)

    def lla(n, e):
        return home.latitude_deg + math.degrees(n / R), home.longitude_deg + math.degrees(e / (R * k))

    await fm.set_config(Config(a.ht, a.dst, 0.1, Config.FollowAltitudeMode.CONSTANT, 5.0, a.fa))
    out = {"params": [await drone.param.get_param_float(n) for n in ("FLW_TGT_HT", "FLW_TGT_DST", "FLW_TGT_FA")]}
    await act.set_takeoff_altitude(a.alt)
    await act.arm()
    await act.takeoff()
    await first(tel.flight_mode(), lambda m: m.name == "HOLD")
    await fm.start()
    out["mode"] = (await first(tel.flight_mode(), lambda m: m.name == "FOLLOW_ME")).name
    t_start = end = None
    async for att in tel.attitude_euler():  # the target walks on the vehicle's simulated clock
        t = att.timestamp_us * 1e-6
        t_start = t if t_start is None else t_start
        end = (a.start_n, a.start_e + min(t - t_start, a.walk) * a.walk_speed)
        lat, lon = lla(*end)
        try:
            await fm.set_target_location(TargetLocation(lat, lon, home.absolute_altitude_m, 0.0, 0.0, 0.0))
        except FollowMeError as e:  # the plugin may see the mode a heartbeat after telemetry does
            if e._result.result != FollowMeResult.Result.NOT_ACTIVE:
                raise
        if t - t_start >= a.walk + a.settle:
            break
    p = await first(tel.position(), lambda p: True)
    out.update(end=end, at_rest={"ne": list(ne(p)), "alt_rel": p.relative_altitude_m,
                                 "heading": (await first(tel.heading(), lambda h: True)).heading_deg})
    await fm.stop()
    out["mode_after"] = (await first(tel.flight_mode(), lambda m: m.name != "FOLLOW_ME")).name
    print(json.dumps(out))


p = argparse.ArgumentParser()
for name in ("alt", "ht", "dst", "fa", "walk-speed", "walk", "settle", "start-n", "start-e"):
    p.add_argument(f"--{name}", type=float, required=True)
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 140))
