"""Fixtures: simulated vehicles on real loopback UDP, on free ports, in a background thread.

``sim_factory(**overrides)`` starts ``uavnav sim`` (the same ``serve`` the command runs) in a
thread with its own event loop and returns a :class:`SimHandle`; every sim is stopped at the
end of the test. Port bases are drawn at random and checked free, so tests (and other
processes on the machine) do not collide.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported anywhere

import asyncio  # noqa: E402
import dataclasses  # noqa: E402
import random  # noqa: E402
import socket  # noqa: E402
import threading  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from typing import Any  # noqa: E402

import pytest  # noqa: E402

from simvehicle.endpoint import EndpointConfig, PortPlan  # noqa: E402
from simvehicle.sim_cli import SimSettings, serve  # noqa: E402

_rng = random.Random()  # port choice only; never affects simulated behaviour


def _bindable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_udp_base(count: int = 1) -> int:
    """A port p with p .. p + count - 1 free for UDP right now."""
    for _ in range(200):
        base = _rng.randrange(20000, 60000 - count)
        if all(_bindable(base + k) for k in range(count)):
            return base
    raise RuntimeError("no free UDP port range found on this machine")


class SimHandle:
    """A running simulator: its settings, endpoints (or bridge) and its event loop thread."""

    def __init__(self, settings: SimSettings) -> None:
        self.settings = settings
        self.runners: list[Any] = []
        self.events: list[tuple[int, float, str]] = []
        self.log: list[str] = []
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="sim", daemon=True)

    # lifecycle
    def start(self, timeout_s: float = 20.0) -> SimHandle:
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("simulator did not start")
        if self._error is not None:
            raise self._error
        return self

    def _main(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()

            def ready(runners: list[Any]) -> None:
                self.runners = runners
                self._ready.set()

            await serve(self.settings, self._stop, on_event=self._on_event,
                        on_ready=ready, log=self.log.append)

        try:
            asyncio.run(main())
        except BaseException as e:  # noqa: BLE001 - reported to the test thread
            self._error = e
        finally:
            self._ready.set()

    def _on_event(self, instance: int, t: float, line: str) -> None:
        self.events.append((instance, t, line))

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)
        assert not self._thread.is_alive(), "simulator thread did not stop"
        if self._error is not None:
            raise self._error

    # access from the test thread
    def call(self, fn: Callable[[], Any], timeout_s: float = 5.0) -> Any:
        """Run ``fn()`` on the simulator's loop thread and return its result."""
        assert self._loop is not None

        async def wrapped() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(wrapped(), self._loop).result(timeout_s)

    @property
    def endpoint(self) -> Any:
        return self.runners[0]

    def api_port(self, instance: int = 0) -> int:
        """Where the client listens for instance ``instance`` (udpin)."""
        return self.settings.endpoint.ports.api_remote_base + instance

    def vehicle_port(self, instance: int = 0) -> int:
        """The vehicle's own API port (where datagrams to it go)."""
        return self.settings.endpoint.ports.api_local_base + instance

    def event_lines(self, instance: int = 0) -> list[str]:
        return [line for i, _t, line in list(self.events) if i == instance]


def make_settings(instances: int = 1, *, speed_factor: float = 1.0, gcs: bool = False,
                  endpoint: dict[str, Any] | None = None, **kw: Any) -> SimSettings:
    """Settings on random free ports (instance i on base + i)."""
    ports = PortPlan(
        api_local_base=free_udp_base(instances),
        api_remote_base=free_udp_base(instances),
        gcs_local_base=free_udp_base(instances),
        gcs_remote_port=free_udp_base(1),
        bind_host="127.0.0.1",
        gcs_enabled=gcs,
    )
    ep = EndpointConfig(ports=ports, speed_factor=speed_factor)
    if endpoint:
        ep = dataclasses.replace(ep, **endpoint)
    kw.setdefault("scenario", "empty-room")
    # The tests below were written for the boot point before --spawn existed (the room's
    # first candidate point, N 3 E 3 in empty-room); pass spawn=... to test others.
    kw.setdefault("spawn", ("first",))
    return SimSettings(instances=instances, endpoint=ep, **kw)


@pytest.fixture
def sim_factory() -> Iterator[Callable[..., SimHandle]]:
    handles: list[SimHandle] = []

    def factory(instances: int = 1, **kw: Any) -> SimHandle:
        settings = kw.pop("settings", None) or make_settings(instances, **kw)
        h = SimHandle(settings)
        handles.append(h)
        return h.start()

    yield factory
    errors = []
    for h in handles:
        try:
            h.stop()
        except BaseException as e:  # noqa: BLE001
            errors.append(e)
    if errors:
        raise errors[0]
