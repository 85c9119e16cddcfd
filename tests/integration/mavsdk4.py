"""MAVSDK-Python 4.x (the API our own tests use) against a Stack: one way to connect and fly.

``fly_mavsdk4(stack, fly)`` connects a MAVSDK ground station to the stack's API
port, awaits ``fly(system)`` (a coroutine function returning a dict of what the
test judges), closes the stack and fails on a traceback in the autopilot's
stderr. ``first`` waits for the first item of a MAVSDK stream that passes a test.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

from tests.integration.harness import Stack


async def first(gen, cond, timeout_s: float, what: str):
    """The first item of the async stream ``gen`` with ``cond(item)``; AssertionError after ``timeout_s``."""
    async def scan():
        async for v in gen:
            if cond(v):
                return v
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"MAVSDK: no {what} within {timeout_s} s") from None


def fly_mavsdk4(stack: Stack, fly: Callable[[object], Awaitable[dict]], timeout_s: float = 150.0) -> dict:
    """Run ``await fly(system)`` with MAVSDK 4.x on ``stack``'s API port, then close the stack."""
    result: dict = {}

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://0.0.0.0:{stack.ports.api_remote}")
            system = await m.first_autopilot(30.0)
            assert system is not None
            result.update(await fly(system))

    try:
        asyncio.run(asyncio.wait_for(main(), timeout_s))
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    return result
