"""MAVSDK-Python 4.x (the API our own tests use) against a Stack: one way to connect and fly.

``fly_mavsdk4(stack, fly)`` connects a MAVSDK ground station to the stack's API
port, awaits ``fly(system)`` (a coroutine function returning a dict of what the
test judges) in a child process, closes the stack and fails on a traceback in the
autopilot's stderr. ``first`` waits for the first item of a MAVSDK stream that passes a test.
"""

from __future__ import annotations

import asyncio
import os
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


def fly_mavsdk4(stack: Stack, fly: Callable[[object], Awaitable[dict]], timeout_s: float = 150.0,
                isolate: bool = True) -> dict:
    """Run ``await fly(system)`` with MAVSDK 4.x on ``stack``'s API port, then close the stack.

    With ``isolate`` the client runs in a forked child process and hands its result back as soon
    as ``fly`` returns: MAVSDK 4.x carries its C++ core in-process, and a native crash of it (seen
    twice in test_orbit, after the flight) would otherwise kill the pytest worker and every test
    queued on it. A crash before the result is a failure that says so. A ``fly`` that also uses
    the stack's own pymavlink link (whose reader thread stays in this process) needs
    ``isolate=False``."""
    import multiprocessing as mp
    import traceback

    if not isolate:
        return _fly_here(stack, fly, timeout_s)

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def handed_over(result: dict) -> None:
        # The result is the parent's now; the child leaves without MAVSDK's teardown, where its C++
        # core has aborted now and then (a "Fatal Python error: Aborted" in the output, the test passing).
        send.send(("ok", result))
        send.close()
        os._exit(0)

    def child() -> None:
        try:
            asyncio.run(asyncio.wait_for(_session(stack, fly, handed_over), timeout_s))
        except BaseException:  # noqa: BLE001 - reported to the parent, which fails the test with it
            send.send(("error", traceback.format_exc()))
        finally:
            send.close()

    proc = ctx.Process(target=child, daemon=True)
    try:
        proc.start()
        send.close()
        got = recv.recv() if recv.poll(timeout_s + 30.0) else ("error", f"MAVSDK client silent for {timeout_s} s")
    except EOFError:
        proc.join(10)
        got = ("error", f"MAVSDK client process died (exit {proc.exitcode}) before its result")
    finally:
        proc.join(20)
        if proc.is_alive():
            proc.kill()
        _, err = stack.close()
    status, value = got
    assert status == "ok", value
    assert "Traceback" not in err, err[-3000:]
    return value


async def _session(stack: Stack, fly: Callable[[object], Awaitable[dict]], done: Callable[[dict], None]) -> None:
    """Connect MAVSDK to the stack's API port, fly, and hand the result to ``done`` before MAVSDK closes."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://0.0.0.0:{stack.ports.api_remote}")
        system = await m.first_autopilot(30.0)
        assert system is not None, "MAVSDK: no autopilot within 30 s"
        done(await fly(system))


def _fly_here(stack: Stack, fly: Callable[[object], Awaitable[dict]], timeout_s: float) -> dict:
    result: dict = {}
    try:
        asyncio.run(asyncio.wait_for(_session(stack, fly, result.update), timeout_s))
    finally:
        _, err = stack.close()
    assert "Traceback" not in err, err[-3000:]
    return result
