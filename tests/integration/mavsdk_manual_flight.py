"""MAVSDK's ``manual_control`` in Position mode, one flight script for both MAVSDK APIs.

:func:`fly` is the flight; an adapter gives it one API's calls. MAVSDK 4.x (the
native binding) runs it in the test's own interpreter
(``test_manual_control_mavsdk.py``); MAVSDK 3.x (the gRPC wrapper with its
``mavsdk_server``) runs this file as a script under an interpreter that has
it, and the result comes back as one JSON line on stdout. Nothing here imports
the project, so the 3.x interpreter needs only ``mavsdk``.

The flight is what the well-known MAVSDK-Python example does, made
deterministic: a centred input, arm, take off, Position mode, then one stick at
a time (pitch forward, roll right, throttle up, yaw right), each held until
the vehicle has moved that far and then centred until it is still. What each
segment did is returned: where it started and ended, and how far the other
three coordinates strayed meanwhile. Then the sticks stop, and the vehicle must
fail safe from Position mode to Hold.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import time

CENTRE = (0.0, 0.0, 0.5, 0.0)  # MAVSDK's x pitch, y roll, z throttle (0..1, 0.5 centred), r yaw
# name, stick (x, y, z, r), coordinate index (north, east, height, heading), move to wait for (m, m, m, deg)
SEGMENTS = (
    ("north", (1.0, 0.0, 0.5, 0.0), 0, 3.0),  # x: pitch forward
    ("east", (0.0, 1.0, 0.5, 0.0), 1, 3.0),  # y: roll right
    ("up", (0.0, 0.0, 0.9, 0.0), 2, 2.0),  # z above centre: climb
    ("yaw", (0.0, 0.0, 0.5, 1.0), 3, 45.0),  # r: turn clockwise (the heading setpoint leads by up to 45°)
)
STICK_PERIOD_S = 0.05  # MANUAL_CONTROL at 20 Hz (wall clock), as QGroundControl's joystick sends it
STILL_M_S = 0.15  # "still": speed under this ...
STILL_DEG = 0.5  # ... and heading moving less than this per sample ...
STILL_FOR_S = 1.0  # ... for this long (wall clock; 4 s of flight at 4x: the law settles in about that)


class State:
    """The latest telemetry, kept by the adapter's subscriptions."""

    def __init__(self) -> None:
        self.ned_m = (math.nan, math.nan, math.nan)
        self.speed_m_s = math.nan
        self.heading_deg = math.nan
        self.mode = ""

    def coords(self) -> tuple[float, float, float, float]:
        n, e, d = self.ned_m
        return (n, e, -d, self.heading_deg)


def delta(idx: int, a: float, b: float) -> float:
    """b - a for coordinate idx (the heading wrapped to ±180°)."""
    d = b - a
    return (d + 180.0) % 360.0 - 180.0 if idx == 3 else d


async def until(cond, timeout_s: float, what: str, each=None) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"MAVSDK manual control: no {what} within {timeout_s:g} s")
        if each is not None:
            each()
        await asyncio.sleep(0.02)


def stillness(st: State):
    """A condition for :func:`until`: the vehicle has been still for STILL_FOR_S."""
    mem = {"heading": st.heading_deg, "since": None}

    def still() -> bool:
        turning = abs(delta(3, mem["heading"], st.heading_deg))
        mem["heading"] = st.heading_deg
        now = time.monotonic()
        if not (st.speed_m_s < STILL_M_S and turning < STILL_DEG):
            mem["since"] = None
            return False
        if mem["since"] is None:
            mem["since"] = now
        return now - mem["since"] >= STILL_FOR_S
    return still


async def fly(client) -> dict:
    """The flight (see the module docstring). ``client``: an adapter with ``state``, ``ready()``,
    ``send(x, y, z, r)``, ``arm()``, ``takeoff()`` and ``start_position_control()``."""
    st = client.state
    await client.ready()
    stick = list(CENTRE)

    async def stream():
        while True:
            await client.send(*stick)
            await asyncio.sleep(STICK_PERIOD_S)

    await client.send(*CENTRE)  # MAVSDK wants an input before it starts position control
    sender = asyncio.ensure_future(stream())
    try:
        await client.arm()
        await client.takeoff()
        await until(lambda: st.mode == "HOLD" and st.coords()[2] > 2.0, 60.0, "hold after takeoff")
        await client.start_position_control()
        await until(lambda: st.mode == "POSCTL", 10.0, "Position mode")
        out: dict = {"mode": st.mode, "segments": {}}
        for name, s, idx, amount in SEGMENTS:
            await until(stillness(st), 30.0, f"stillness before {name}")
            start = st.coords()
            dev = [0.0] * 4

            def track(start=start, dev=dev, idx=idx):
                now = st.coords()
                for k in range(4):
                    if k != idx:
                        dev[k] = max(dev[k], abs(delta(k, start[k], now[k])))

            stick[:] = s
            await until(lambda idx=idx, start=start, amount=amount: delta(idx, start[idx], st.coords()[idx]) >= amount,
                        30.0, f"{name} move of {amount:g}", track)
            stick[:] = CENTRE
            await until(stillness(st), 30.0, f"stillness after {name}", track)
            out["segments"][name] = {"start": start, "end": st.coords(), "deviation": dev}
        sender.cancel()  # the sticks stop: MANUAL_CONTROL loss, and Position mode fails safe to Hold
        await until(lambda: st.mode == "HOLD", 30.0, "Hold after the sticks stopped")
        out["mode_after_loss"] = st.mode
        return out
    finally:
        sender.cancel()


# --- MAVSDK 3.x (gRPC wrapper) adapter: this file run as a script ---------------------------------

class Mavsdk3Client:
    def __init__(self, drone) -> None:
        self.drone = drone
        self.state = State()
        self._tasks: list[asyncio.Future] = []

    async def ready(self) -> None:
        d, st = self.drone, self.state
        async for cs in d.core.connection_state():
            if cs.is_connected:
                break
        async for h in d.telemetry.health():
            if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                break

        async def pos():
            async for p in d.telemetry.position_velocity_ned():
                st.ned_m = (p.position.north_m, p.position.east_m, p.position.down_m)
                v = p.velocity
                st.speed_m_s = math.sqrt(v.north_m_s ** 2 + v.east_m_s ** 2 + v.down_m_s ** 2)

        async def heading():
            async for h in d.telemetry.heading():
                st.heading_deg = h.heading_deg

        async def mode():
            async for m in d.telemetry.flight_mode():
                st.mode = m.name

        self._tasks = [asyncio.ensure_future(c()) for c in (pos, heading, mode)]
        await until(lambda: not math.isnan(st.heading_deg) and st.mode != "", 20.0, "telemetry")

    async def send(self, x, y, z, r) -> None:
        await self.drone.manual_control.set_manual_control_input(float(x), float(y), float(z), float(r))

    async def arm(self) -> None:
        await self.drone.action.arm()

    async def takeoff(self) -> None:
        await self.drone.action.takeoff()

    async def start_position_control(self) -> None:
        await self.drone.manual_control.start_position_control()


async def _main3(udp_port: int, grpc_port: int, timeout_s: float) -> dict:
    from mavsdk import System  # MAVSDK 3.x: spawns its bundled mavsdk_server on grpc_port

    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://0.0.0.0:{udp_port}")
    client = Mavsdk3Client(drone)
    try:
        return await asyncio.wait_for(fly(client), timeout_s)
    finally:
        for t in client._tasks:
            t.cancel()


def main() -> None:
    import warnings
    from importlib.metadata import version

    warnings.simplefilter("ignore", FutureWarning)  # 3.x's notice that the name moves to mavsdk-grpc
    p = argparse.ArgumentParser(description="MAVSDK 3.x manual_control flight; prints one JSON line")
    p.add_argument("--udp-port", type=int, required=True, help="MAVSDK's udpin port (the API link, 14540+N)")
    p.add_argument("--grpc-port", type=int, required=True, help="a free TCP port for mavsdk_server")
    p.add_argument("--timeout", type=float, default=150.0)
    a = p.parse_args()
    out = asyncio.run(_main3(a.udp_port, a.grpc_port, a.timeout))
    out["mavsdk_version"] = version("mavsdk")
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
