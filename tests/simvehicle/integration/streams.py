"""Async-stream helpers shared by the MAVSDK client tests (native and gRPC bindings)."""

from __future__ import annotations

import asyncio


async def first_match(agen, pred, timeout_s: float, what: str):
    """The first item of the async iterator ``agen`` for which ``pred`` holds, within
    ``timeout_s`` wall seconds; TimeoutError / AssertionError naming ``what`` otherwise."""

    async def scan():
        async for item in agen:
            if pred(item):
                return item
        raise AssertionError(f"stream ended before {what}")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        raise TimeoutError(f"timed out waiting for {what}") from None
