"""MAVSDK's ``manual_control`` (MANUAL_CONTROL) in Position mode against the real stack, with
MAVSDK 4.x (the native binding, in this interpreter) and 3.x (the gRPC wrapper, run as a
subprocess under an interpreter that has it). The same flight (``mavsdk_manual_flight.fly``):
pitch forward, roll right, throttle up, yaw right, one at a time, each must move the vehicle
that way while the other three coordinates hold; then the sticks stop and Position mode must
fail safe to Hold.

The SITL is paced at 4x: the sticks go out at a wall-clock rate, and the segments end on what
the vehicle did, so the speed only sets how finely they are sampled.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess

# Plain imports: without MAVSDK these tests must fail, never skip.
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.manual_control import ManualControlAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from tests.integration.harness import Stack  # noqa: E402
from tests.integration.mavsdk_manual_flight import SEGMENTS, State, fly, until  # noqa: E402
from tests.support import ROOT, mavsdk3_python  # noqa: E402

FLIGHT_TIMEOUT_S = 150.0  # wall clock, the whole client script
DURATION_S = 120.0  # simulated; the client ends the flight long before
# The coordinates not flown stay this close (heading: OTHERS_HOLD_DEG). The yaw segment's turn of ~100°
# at the full yaw rate strays most: 0.47-0.48 m on a quiet machine, 0.61 m in a fresh-clone CI beside
# the other tests' stacks (2026-12-24, AMD EPYC), where the segment's start and end are judged on telemetry
# that arrives late.
OTHERS_HOLD_M = 0.75
OTHERS_HOLD_DEG = 5.0
# MANUAL_CONTROL's loss timeout counts wall-clock time: on a loaded machine (two cores shared by several
# flights) a process descheduled for over PX4's 0.5 s would end Position mode; that is not this test's subject
PARAMS = {"COM_RC_LOSS_T": 1.5}


class Mavsdk4Client:
    """The flight's adapter for MAVSDK 4.x."""

    def __init__(self, system) -> None:
        self.tel, self.act, self.mc = TelemetryAsync(system), ActionAsync(system), ManualControlAsync(system)
        self.state = State()
        self.tasks: list[asyncio.Future] = []

    async def ready(self) -> None:
        st = self.state
        async for h in self.tel.subscribe_health():
            if h.is_global_position_ok and h.is_home_position_ok and h.is_armable:
                break

        async def pos():
            async for p in self.tel.subscribe_position_velocity_ned():
                st.ned_m = (p.position.north_m, p.position.east_m, p.position.down_m)
                st.speed_m_s = math.dist((p.velocity.north_m_s, p.velocity.east_m_s, p.velocity.down_m_s), (0, 0, 0))

        async def heading():
            async for h in self.tel.subscribe_heading():
                st.heading_deg = h.heading_deg

        async def mode():
            async for m in self.tel.subscribe_flight_mode():
                st.mode = m.name

        self.tasks = [asyncio.ensure_future(c()) for c in (pos, heading, mode)]
        await until(lambda: not math.isnan(st.heading_deg) and st.mode != "", 20.0, "telemetry")

    async def send(self, x, y, z, r) -> None:
        await self.mc.set_manual_control_input(float(x), float(y), float(z), float(r))

    async def arm(self) -> None:
        await self.act.arm()

    async def takeoff(self) -> None:
        await self.act.takeoff()

    async def start_position_control(self) -> None:
        await self.mc.start_position_control()


def check_segments(out: dict) -> None:
    assert out["mode"] == "POSCTL" and out["mode_after_loss"] == "HOLD"
    for name, _, idx, amount in SEGMENTS:
        seg = out["segments"][name]
        start, end, dev = seg["start"], seg["end"], seg["deviation"]
        moved = end[idx] - start[idx] if idx != 3 else (end[3] - start[3] + 180.0) % 360.0 - 180.0
        print(f"  {name}: moved {moved:+.2f}{'°' if idx == 3 else ' m'}, others within "
              f"{max(d for k, d in enumerate(dev) if k != 3 and k != idx):.2f} m / {dev[3]:.1f}°")
        assert moved >= amount, (name, moved)  # the way the stick says, and as far as it was held
        for k in range(3):
            if k != idx:
                assert dev[k] < OTHERS_HOLD_M, (name, "coordinate", k, dev[k])
        if idx != 3:
            assert dev[3] < OTHERS_HOLD_DEG, (name, "heading", dev[3])


def test_mavsdk4_manual_control_position_mode_flies_each_axis(tmp_path):
    stack = Stack(tmp_path, logs=False, duration_s=DURATION_S, connect=False, speed="4", params=PARAMS)
    holder: dict = {}

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{stack.ports.api_remote}")
            system = await m.first_autopilot(30.0)
            assert system is not None, "MAVSDK found no autopilot"
            client = Mavsdk4Client(system)
            try:
                holder["out"] = await fly(client)
            finally:
                for t in client.tasks:
                    t.cancel()

    try:
        asyncio.run(asyncio.wait_for(main(), FLIGHT_TIMEOUT_S))
    finally:
        stack.close()
    print("\nMAVSDK 4.x manual_control, Position mode:")
    check_segments(holder["out"])


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavsdk3_manual_control_position_mode_flies_each_axis(tmp_path):
    py = mavsdk3_python()  # the test session made it (tests/conftest.py); a missing one fails below
    stack = Stack(tmp_path, logs=False, duration_s=DURATION_S, connect=False, speed="4", params=PARAMS)
    try:
        proc = subprocess.run([str(py), str(ROOT / "tests" / "integration" / "mavsdk_manual_flight.py"),
                               "--udp-port", str(stack.ports.api_remote), "--grpc-port", str(_free_tcp_port()),
                               "--timeout", str(FLIGHT_TIMEOUT_S)],
                              capture_output=True, text=True, timeout=FLIGHT_TIMEOUT_S + 30.0, cwd=ROOT)
    finally:
        stack.close()
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["mavsdk_version"].startswith("3."), out["mavsdk_version"]
    print(f"\nMAVSDK {out['mavsdk_version']} manual_control, Position mode:")
    check_segments(out)

