"""MAVSDK helpers shared by the endpoint tests: run a coroutine, connect, await a condition."""
from __future__ import annotations

import asyncio
import time


def run(coro, timeout_s: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def connect(port: int):
    """A MAVSDK ground station listening on ``port``; returns (mavsdk, system)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    m = Mavsdk(cfg)
    await m.__aenter__()
    await m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await m.first_autopilot(10.0)
    assert system is not None, "MAVSDK did not discover the autopilot"
    return m, system


async def until(fn, timeout_s: float, what: str, period_s: float = 0.2):
    """Await ``fn()`` until it is truthy (a telemetry condition, not a fixed sleep)."""
    t0 = time.monotonic()
    while True:
        v = await fn()
        if v:
            return v
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(period_s)
