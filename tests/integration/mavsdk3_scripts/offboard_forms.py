"""MAVSDK 3.x: the offboard forms of the published examples (velocity NED and body, position + velocity,
attitude), judged by the test from the vehicle's own telemetry printed here."""

import argparse
import asyncio
import json
import statistics

from common import armable, connected, first  # this folder
from mavsdk.offboard import Attitude, PositionNedYaw, VelocityBodyYawspeed, VelocityNedYaw

SIM = {"t": 0.0, "speed": 1.0}  # the vehicle's simulated clock (s), from ATTITUDE's time


async def run_clock(tel):
    async for att in tel.attitude_euler():
        SIM["t"] = att.timestamp_us * 1e-6


async def collect(gen, seconds, each=None):
    """Samples over ``seconds`` x speed of simulated time."""
    out, t_end = [], SIM["t"] + seconds * SIM["speed"]
    async for v in gen:
        out.append(v)
        if each is not None:
            await each()
        if SIM["t"] >= t_end:
            return out


def late(samples):
    return statistics.median(samples[3 * len(samples) // 4:])


async def main(a):
    drone = await connected(a)
    tel, act, off = drone.telemetry, drone.action, drone.offboard
    SIM["speed"] = a.speed
    asyncio.ensure_future(run_clock(tel))
    await armable(tel)
    await act.set_takeoff_altitude(5.0)
    await act.arm()
    await act.takeoff()
    await first(tel.flight_mode(), lambda m: m.name == "HOLD")
    out = {}
    v = a.v
    await off.set_velocity_ned(VelocityNedYaw(v, 0.0, 0.0, 0.0))
    await off.start()
    out["mode"] = (await first(tel.flight_mode(), lambda m: m.name == "OFFBOARD")).name
    pv = await collect(tel.position_velocity_ned(), a.window)
    out["ned"] = [late([getattr(p.velocity, k) for p in pv]) for k in ("north_m_s", "east_m_s", "down_m_s")]
    await off.set_velocity_body(VelocityBodyYawspeed(0.0, v, 0.0, 0.0))
    pv = await collect(tel.position_velocity_ned(), a.window)
    out["body"] = [late([getattr(p.velocity, k) for p in pv]) for k in ("north_m_s", "east_m_s", "down_m_s")]
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))  # stop first (see the 4.x test)
    await collect(tel.position_velocity_ned(), 1.5)
    start = await first(tel.position_velocity_ned(), lambda p: True)
    p0 = start.position
    t0 = SIM["t"]  # the moving point runs on the vehicle's simulated clock, see the 4.x test

    def target():
        return p0.north_m + v * (SIM["t"] - t0)

    vn, t_end = [], t0 + a.window * a.speed
    async for pv in tel.position_velocity_ned():
        await off.set_position_velocity_ned(PositionNedYaw(target(), p0.east_m, p0.down_m, 0.0),
                                            VelocityNedYaw(v, 0.0, 0.0, 0.0))
        vn.append(pv.velocity.north_m_s)
        if SIM["t"] >= t_end:
            break
    out["pv_vn"] = late(vn)
    out["pv_lag_m"] = target() - pv.position.north_m
    await off.set_attitude(Attitude(a.roll, 0.0, 0.0, a.thrust))
    att = await collect(tel.attitude_euler(), 1.5)
    out["roll_deg"] = late([x.roll_deg for x in att])
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await collect(tel.position_velocity_ned(), 1.0)
    await off.stop()
    out["mode_after"] = (await first(tel.flight_mode(), lambda m: m.name != "OFFBOARD")).name
    await act.land()
    await first(tel.landed_state(), lambda s: s.name == "ON_GROUND")
    print(json.dumps(out))


p = argparse.ArgumentParser()
p.add_argument("--grpc-port", type=int, required=True)
p.add_argument("--udp-port", type=int, required=True)
p.add_argument("--speed", type=float, required=True)
p.add_argument("--window", type=float, required=True)
p.add_argument("--v", type=float, required=True)
p.add_argument("--roll", type=float, required=True)
p.add_argument("--thrust", type=float, required=True)
asyncio.run(asyncio.wait_for(main(p.parse_args()), 140))
