"""The MAVSDK-Python examples' flows on MAVSDK's gRPC API (the ``mavsdk-grpc`` package,
``import mavsdk_grpc``) against ``uavnav sim --scenario open`` over real UDP.

Each test is one example as a PX4 user runs it against PX4 SITL: a ``System`` that starts
the wheel's own ``mavsdk_server`` (on a free gRPC port of its own), ``connect`` on
``udpin://0.0.0.0:PORT`` (the vehicle's own free UDP port), then the example's calls in
the example's order: takeoff_and_land, offboard_velocity_ned, offboard_velocity_body,
offboard_position_ned, goto (``Action.goto_location``), mission (three waypoints,
``set_return_to_launch_after_mission(True)``) and all_params. What changed from the
examples: the import, the connection address, the sleeps (the example's seconds are
simulated seconds here, slept as seconds / speed factor) and waits with timeouts where
an example prints or loops forever; goto flies to the example's own point (about 190 m
west of home, well inside the open scenario's 4 km x 4 km). The path flown is asserted from the client's own
telemetry (``position_velocity_ned`` and ``attitude_euler``, asked for at 20 / 10 Hz
simulated) and from the simulator's true position; the estimate error is off, so
telemetry is exact. The bounds follow the vehicle's response (the PX4 SIH fit of
docs/simulation.md), as measured and listed in docs/mavlink.md "Clients tested".

Speed: the offboard flows at 4x (MAVSDK streams setpoints at 20 Hz wall = 5 Hz simulated,
above PX4's 2 Hz proof of life), the others at 8x (no setpoint stream; MAVSDK's 0.5 s
command retries fall inside the vehicle's 2 F s retry window and the mission protocol's
timers scale with F).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Iterator

import pytest

mavsdk_grpc = pytest.importorskip(
    "mavsdk_grpc", reason="the mavsdk-grpc package (test extra) is not installed")

from mavsdk_grpc import System  # noqa: E402
from mavsdk_grpc.mission import MissionItem, MissionPlan  # noqa: E402
from mavsdk_grpc.offboard import (  # noqa: E402
    OffboardError,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk_grpc.telemetry import FlightMode  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simvehicle.autopilot import EstimateErrorConfig  # noqa: E402
from simvehicle.autopilot.geo import FlatEarth  # noqa: E402
from simvehicle.sim_cli import PX4_SITL_HOME  # noqa: E402

from .streams import first_match  # noqa: E402

pytestmark = [
    pytest.mark.timeout(120), pytest.mark.mavsdk,
    # mavsdk_grpc 4.0.5 finds its mavsdk_server with importlib.resources.path
    pytest.mark.filterwarnings("ignore:path is deprecated:DeprecationWarning"),
]

OFFBOARD_SPEED = 4.0
AUTO_SPEED = 8.0
GEO = FlatEarth(*PX4_SITL_HOME)
SPAWN_ROOM_NE = (2000.0, 2000.0)  # the open scenario's centre: local (0, 0)
NAN = float("nan")


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _unwrap(yaws: list[float]) -> list[float]:
    """Headings (deg) made continuous: the angle turned from the first."""
    out = yaws[:1]
    for y in yaws[1:]:
        out.append(out[-1] + _wrap_deg(y - out[-1]))
    return out


class Flight:
    """One example's run: the simulator, the ``System`` (its own mavsdk_server) and what
    the client's telemetry showed: ``track`` = (wall s, north m, east m, down m, yaw deg,
    v north, v east, v down m/s)."""

    def __init__(self, sim, speed: float) -> None:
        self.sim, self.speed = sim, speed
        self.drone = System(mavsdk_server_address=None, port=_free_tcp_port())
        self.track: list[tuple[float, ...]] = []
        self.marks: dict[str, tuple] = {}
        self.texts: list[str] = []
        self._yaw = NAN
        self._tasks: list[asyncio.Task] = []

    async def sleep(self, sim_s: float) -> None:
        """The example's ``asyncio.sleep(sim_s)``, in the vehicle's time."""
        await asyncio.sleep(sim_s / self.speed)

    async def connect(self) -> None:
        """``connect``, then the examples' wait for the connection state."""
        await asyncio.wait_for(
            self.drone.connect(system_address=f"udpin://0.0.0.0:{self.sim.api_port()}"), 20.0)

        async def connected():
            async for state in self.drone.core.connection_state():
                if state.is_connected:
                    return

        await asyncio.wait_for(connected(), 15.0)
        # The observer's streams at simulated 20 / 10 Hz (PX4's onboard defaults are 30 /
        # 100 Hz, x 8 in wall time at 8x): they are decoded in this process, beside the
        # simulator, on a 2-core machine.
        await self.drone.telemetry.set_rate_position_velocity_ned(20.0)
        await self.drone.telemetry.set_rate_attitude_euler(10.0)
        self._tasks += [asyncio.create_task(self._follow_position()),
                        asyncio.create_task(self._follow_yaw()),
                        asyncio.create_task(self._follow_texts())]
        await _until(lambda: self.track and not math.isnan(self.track[-1][4]), 10.0,
                     "the first LOCAL_POSITION_NED and ATTITUDE")

    async def wait_health(self, home_too: bool = True) -> None:
        """The examples' wait for a global position estimate (and home)."""

        async def ok():
            async for health in self.drone.telemetry.health():
                if health.is_global_position_ok and (health.is_home_position_ok or not home_too):
                    return

        await asyncio.wait_for(ok(), 15.0)

    async def _follow_position(self) -> None:
        async for pv in self.drone.telemetry.position_velocity_ned():
            p, v = pv.position, pv.velocity
            self.track.append((time.monotonic(), p.north_m, p.east_m, p.down_m, self._yaw,
                               v.north_m_s, v.east_m_s, v.down_m_s))

    async def _follow_yaw(self) -> None:
        async for att in self.drone.telemetry.attitude_euler():
            self._yaw = att.yaw_deg

    async def _follow_texts(self) -> None:
        async for st in self.drone.telemetry.status_text():
            self.texts.append(st.text)

    def mark(self, name: str) -> tuple[float, ...]:
        """The newest telemetry sample, kept under ``name``."""
        self.marks[name] = self.track[-1]
        return self.track[-1]

    def since(self, name: str) -> list[tuple[float, ...]]:
        t0 = self.marks[name][0]
        return [s for s in self.track if s[0] >= t0]

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    def stop_server(self) -> None:
        proc = self.drone._server_process  # the mavsdk_server this System started
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        self.drone = None  # System.__del__ now, not at interpreter exit

    def truth(self) -> tuple[float, float, float]:
        """The simulator's true position, local NED (the open scenario's origin: spawn)."""
        n, e, d = self.sim.call(lambda: self.sim.endpoint.core.position)
        return n - SPAWN_ROOM_NE[0], e - SPAWN_ROOM_NE[1], d


async def _until(pred, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise TimeoutError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


async def _settled(f: Flight, ned, tol_m: float, timeout_s: float) -> float:
    """Wait until every sample of the last simulated second is within ``tol_m`` of
    ``ned``; return the wall seconds that took."""
    t0 = time.monotonic()

    def ok() -> bool:
        recent = [s for s in f.track if s[0] >= f.track[-1][0] - 1.0 / f.speed]
        return (f.track[-1][0] - t0 > 1.0 / f.speed
                and all(math.dist(s[1:4], ned) < tol_m for s in recent))

    await _until(ok, timeout_s, f"settled within {tol_m} m of {ned}")
    return time.monotonic() - t0


@pytest.fixture
def flight(sim_factory) -> Iterator:
    """``flight(speed)``: the open scenario at that speed factor and a Flight on it; its
    mavsdk_server is killed at the end of the test."""
    flights: list[Flight] = []

    def make(speed: float) -> Flight:
        sim = sim_factory(scenario="open", spawn=("safe",), speed_factor=speed,
                          estimate_error=EstimateErrorConfig.preset("off"))
        flights.append(Flight(sim, speed))
        return flights[-1]

    yield make
    for f in flights:
        f.stop_server()


def _run(f: Flight, script, timeout_s: float = 60.0) -> None:
    async def main():
        try:
            await asyncio.wait_for(script(f), timeout_s)
        finally:
            await f.close()

    asyncio.run(main())


def _assert_ned(got, want, tol: float, what: str) -> None:
    assert got[1:4] == pytest.approx(want, abs=tol), (what, got[1:4], want)


def _assert_yaw(got, want_deg: float, tol_deg: float, what: str) -> None:
    assert abs(_wrap_deg(got[4] - want_deg)) <= tol_deg, (what, got[4], want_deg)


def _assert_no_crash(f: Flight) -> None:
    assert f.sim.call(lambda: f.sim.endpoint.core.crash_count) == 0


# ------------------------------------------------------------------ takeoff_and_land


def test_takeoff_and_land(flight):
    f = flight(AUTO_SPEED)

    async def script(f: Flight):
        drone = f.drone
        await f.connect()
        await f.wait_health()
        f.mark("start")
        await drone.action.arm()
        await drone.action.takeoff()
        await f.sleep(10.0)
        f.mark("before land")
        f.marks["mode before land"] = (await first_match(drone.telemetry.flight_mode(),
                                                     lambda m: True, 5.0, "flight mode"),)
        await drone.action.land()
        # the example ends here; wait for what PX4 does next: touchdown and auto-disarm
        await first_match(drone.telemetry.in_air(), lambda v: not v, 20.0, "landed")
        await first_match(drone.telemetry.armed(), lambda v: not v, 10.0, "disarmed")
        f.mark("end")

    _run(f, script)
    _assert_ned(f.marks["start"], (0.0, 0.0, 0.0), 0.01, "boot at the local origin")
    # climbed straight up to MIS_TAKEOFF_ALT (2.5 m) and held there in Hold
    flown = f.since("start")
    assert min(s[3] for s in flown) == pytest.approx(-2.5, abs=0.1)
    assert max(math.hypot(s[1], s[2]) for s in flown) < 0.1
    _assert_ned(f.marks["before land"], (0.0, 0.0, -2.5), 0.1, "hovering after takeoff")
    assert f.marks["mode before land"][0] == FlightMode.HOLD
    _assert_ned(f.marks["end"], (0.0, 0.0, 0.0), 0.05, "landed where it took off")
    assert f.truth() == pytest.approx((0.0, 0.0, 0.0), abs=0.05)
    for text in ("Armed by external command", "Takeoff detected", "Landing detected"):
        assert any(text in t for t in f.texts), (text, f.texts)
    assert any("Disarmed by landing" in t for t in f.texts), f.texts
    _assert_no_crash(f)


# ------------------------------------------------------------- offboard_velocity_ned

# (name, setpoint north, east, down m/s, yaw deg, seconds): the example's sequence
VELOCITY_NED_STEPS = [
    ("up", (0.0, 0.0, -2.0, 0.0), 4.0),
    ("north facing east", (2.0, 0.0, 0.0, 90.0), 4.0),
    ("south facing west", (-2.0, 0.0, 0.0, 270.0), 4.0),
    ("west facing east", (0.0, -2.0, 0.0, 90.0), 4.0),
    ("east", (0.0, 2.0, 0.0, 90.0), 4.0),
    # held 4 s so that the turn back north starts from rest at 180 deg: after 2 s it was
    # still turning (130 deg), and a slow run saw it 140 deg 4 s after the reversal
    ("face south", (0.0, 0.0, 0.0, 180.0), 4.0),
    ("down facing north", (0.0, 0.0, 1.0, 0.0), 4.0),
]


def test_offboard_velocity_ned(flight):
    f = flight(OFFBOARD_SPEED)

    async def script(f: Flight):
        drone = f.drone
        await f.connect()
        await f.wait_health()
        await drone.action.arm()
        await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        f.mark("start")
        for name, sp, seconds in VELOCITY_NED_STEPS:
            await drone.offboard.set_velocity_ned(VelocityNedYaw(*sp))
            await f.sleep(seconds)
            f.mark(name)
        await drone.offboard.stop()
        f.marks["mode after stop"] = (await first_match(
            drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, 5.0, "Hold"),)

    _run(f, script)
    m = f.marks
    _assert_ned(m["start"], (0.0, 0.0, 0.0), 0.01, "on the ground at the origin")

    # After each step the vehicle flies (nearly) the commanded velocity and has moved the
    # commanded way. The horizontal response and the yaw's acceleration are the PX4 SIH
    # fit (docs/simulation.md): 2 m/s level is 1.6-1.7 m/s after 4 s, a reversal from
    # 2 m/s to -2 m/s takes about 2 s, a 180 deg turn more than 4 s.
    setpoints = {n: sp for n, sp, _ in VELOCITY_NED_STEPS}
    prev = "start"
    for name, (vn, ve, vd, yaw), _ in VELOCITY_NED_STEPS:
        end = m[name]
        for axis, v in enumerate((vn, ve, vd)):
            got = end[5 + axis]
            ok = 0.75 * v <= got <= 1.1 * v if v > 0 else 1.1 * v <= got <= 0.75 * v
            assert ok if v else abs(got) < 0.4, (name, axis, got, v)
        moved = [end[k] - m[prev][k] for k in (1, 2, 3)]
        before = setpoints.get(prev, (0.0, 0.0, 0.0))
        for axis, v in enumerate((vn, ve, vd)):
            if v:
                # a reversal (2 m/s one way, then the other) nets about 2.3 m in its 4 s;
                # the marks' telemetry lags by a wall-clock jitter that is 4x in vehicle
                # time here (a clean run once saw 1.87 m), so it needs 1.5 m
                need = 1.5 if before[axis] * v < 0 else 2.0
                assert moved[axis] * v > 0 and abs(moved[axis]) > need, (name, moved)
        err0, err1 = _wrap_deg(yaw - m[prev][4]), _wrap_deg(yaw - end[4])
        assert abs(err1) < max(5.0, abs(err0) - 10.0), (name, err0, err1)  # turning to yaw
        prev = name
    for name in ("north facing east", "east"):  # 4 s after a 90 deg turn began / 8 s
        _assert_yaw(m[name], 90.0, 5.0, name)
    up = m["up"]
    assert -8.5 < up[3] < -6.0 and math.hypot(up[1], up[2]) < 0.1, up  # 4 s at 2 m/s
    flown = f.since("up")
    # level legs at down = 0: the altitude wanders with the PX4-like velocity error (a
    # random walk, tests/autonomy/test_altitude.py), not by more than 1.5 m in these 18 s
    # (a clean-clone run saw 1.01 m)
    assert max(abs(s[3] - up[3]) for s in flown if s[0] <= m["face south"][0]) < 1.5
    # level legs north and back, west and back: it returns to within 1.5 m of the column
    # it climbed in, 4.2-7 m up
    end = m["down facing north"]
    assert math.hypot(end[1], end[2]) < 1.5 and -7.0 < end[3] < -4.2, end
    assert m["mode after stop"][0] == FlightMode.HOLD
    _assert_no_crash(f)


# ------------------------------------------------------------ offboard_velocity_body

# (name, forward, right, down m/s, yaw rate deg/s, seconds): the example's sequence
VELOCITY_BODY_STEPS = [
    ("turn clockwise and climb", (0.0, 0.0, -1.0, 60.0), 5.0),
    ("turn back anticlockwise", (0.0, 0.0, 0.0, -60.0), 5.0),
    ("wait 1", (0.0, 0.0, 0.0, 0.0), 2.0),
    ("circle", (5.0, 0.0, 0.0, 30.0), 15.0),
    ("wait 2", (0.0, 0.0, 0.0, 0.0), 5.0),
    ("circle sideways", (0.0, -5.0, 0.0, 30.0), 15.0),
    ("wait 3", (0.0, 0.0, 0.0, 0.0), 8.0),
]


def _diameter(samples) -> float:
    pts = [(s[1], s[2]) for s in samples]
    return max(math.dist(a, b) for a in pts[::3] for b in pts[::3])


def test_offboard_velocity_body(flight):
    f = flight(OFFBOARD_SPEED)

    async def script(f: Flight):
        drone = f.drone
        await f.connect()
        await f.wait_health()
        await drone.action.arm()
        await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        f.mark("start")
        for name, sp, seconds in VELOCITY_BODY_STEPS:
            await drone.offboard.set_velocity_body(VelocityBodyYawspeed(*sp))
            f.mark(f"{name} begins")
            await f.sleep(seconds)
            f.mark(name)
        await drone.offboard.stop()

    _run(f, script, 90.0)
    m = f.marks
    _assert_ned(m["start"], (0.0, 0.0, 0.0), 0.01, "on the ground at the origin")

    def leg(name):
        return [s for s in f.track if m[f"{name} begins"][0] <= s[0] <= m[name][0]]

    # The yaw rate follows its setpoint with the yaw acceleration of the PX4 SIH fit
    # (0.38 rad/s^2, docs/simulation.md): 60 deg/s is reached after 2.8 s, so 5 s turn
    # about 210 deg, not 300, and the turn back first slows the clockwise turn.
    climb = leg("turn clockwise and climb")
    yaw = _unwrap([s[4] for s in climb])
    assert all(b >= a - 0.5 for a, b in zip(yaw, yaw[1:], strict=False))  # clockwise
    assert 150.0 < yaw[-1] - yaw[0] < 300.0, yaw[-1] - yaw[0]
    assert -5.3 < climb[-1][3] < -4.0 and max(math.hypot(s[1], s[2]) for s in climb) < 0.1
    back = _unwrap([s[4] for s in leg("turn back anticlockwise")])
    assert max(back) - back[-1] > 30.0  # turning anticlockwise by its end
    hover = m["wait 1"][3]
    # Each circle: 5 m/s at up to 30 deg/s for 15 s, about 1.2 turns (450 deg less the
    # yaw-rate ramp) of diameter <= 2 x 5 / (pi / 6) = 19.1 m, flown level. Forward
    # flight turning clockwise circles to the right of the starting heading; flight to
    # the left turning clockwise circles ahead of it.
    for name, side in (("circle", (0.0, 1.0)), ("circle sideways", (1.0, 0.0))):
        flown = leg(name)
        turned = _unwrap([s[4] for s in flown])
        assert 360.0 < turned[-1] - turned[0] < 470.0, (name, turned[-1] - turned[0])
        assert 12.0 < _diameter(flown) < 19.5, (name, _diameter(flown))
        assert max(abs(s[3] - hover) for s in flown) < 0.2, name
        n0, e0, yaw0 = flown[0][1], flown[0][2], math.radians(flown[0][4])
        cn = sum(s[1] for s in flown) / len(flown) - n0
        ce = sum(s[2] for s in flown) / len(flown) - e0
        fwd = cn * math.cos(yaw0) + ce * math.sin(yaw0)
        right = -cn * math.sin(yaw0) + ce * math.cos(yaw0)
        want_fwd, want_right = side
        assert (fwd if want_fwd else right) > 4.0, (name, fwd, right)
        assert abs(right if want_fwd else fwd) < (fwd if want_fwd else right), (name, fwd, right)
    # zero setpoints: it brakes from 5 m/s (< 5.5 m) and the yaw rate decays (< 35 deg)
    for name in ("wait 2", "wait 3"):
        flown = leg(name)
        assert math.dist(flown[0][1:3], flown[-1][1:3]) < 5.5, name
        assert math.dist(flown[-2][1:3], flown[-1][1:3]) < 0.05, name  # stopped
        turned = _unwrap([s[4] for s in flown])
        assert abs(turned[-1] - turned[0]) < 35.0, (name, turned[-1] - turned[0])
    _assert_no_crash(f)


# ------------------------------------------------------------- offboard_position_ned

# (setpoint north, east, down m, yaw deg, seconds): the example's sequence
POSITION_NED_STEPS = [
    ((0.0, 0.0, -5.0, 0.0), 10.0),
    ((5.0, 0.0, -5.0, 90.0), 10.0),
    ((5.0, 10.0, -5.0, 90.0), 15.0),
    ((0.0, 10.0, 0.0, 180.0), 10.0),
]


def test_offboard_position_ned(flight):
    f = flight(OFFBOARD_SPEED)

    async def script(f: Flight):
        drone = f.drone
        await f.connect()  # the example arms straight after connect
        f.mark("start")
        await drone.action.arm()
        await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        for k, (sp, seconds) in enumerate(POSITION_NED_STEPS):
            await drone.offboard.set_position_ned(PositionNedYaw(*sp))
            await f.sleep(seconds)
            f.mark(f"point {k}")
        try:
            await drone.offboard.stop()
            f.marks["stop"] = ("ok",)
        except OffboardError as error:  # the example prints it and ends
            f.marks["stop"] = (error._result.result,)

    _run(f, script, 90.0)
    m = f.marks
    _assert_ned(m["start"], (0.0, 0.0, 0.0), 0.01, "on the ground at the origin")
    for k, ((n, e, d, yaw), _) in enumerate(POSITION_NED_STEPS):
        _assert_ned(m[f"point {k}"], (n, e, d), 0.25 if k < 3 else 1.0, f"point {k}")
        _assert_yaw(m[f"point {k}"], yaw, 3.0, f"point {k}")
    # straight legs: the 10 m leg east stays within 0.3 m of the line N 5, at 5 m up
    leg = [s for s in f.track if m["point 1"][0] <= s[0] <= m["point 2"][0]]
    assert max(abs(s[1] - 5.0) for s in leg) < 0.3 and max(abs(s[3] + 5.0) for s in leg) < 0.3
    assert min(s[3] for s in f.track) > -5.3  # no overshoot upwards
    # the last setpoint is on the ground: it landed there (and PX4's land detector
    # disarmed it), so stopping offboard switches a landed vehicle to Hold
    assert m["stop"] == ("ok",)
    # it touches down 0.7 m past N 0 (measured): the descent is faster than the braking
    # towards the point, and a vehicle on the floor stays put
    assert f.truth() == pytest.approx((0.0, 10.0, 0.0), abs=1.0)
    lines = f.sim.event_lines()
    assert "mode OFFBOARD" in lines and "landed" in lines, lines
    _assert_no_crash(f)


# -------------------------------------------------------------------------------- goto

GOTO_LAT_LON = (47.397606, 8.543060)  # the example's point: about 190 m west of home
GOTO_NE_M = GEO.room_to_local(*GEO.to_room_ne(*GOTO_LAT_LON))
GOTO_UP_M = 20.0  # the example flies 20 m above home


def test_goto_location(flight):
    f = flight(AUTO_SPEED)
    lat, lon = GOTO_LAT_LON
    assert GOTO_NE_M == pytest.approx((-15.1, -190.8), abs=0.5)

    async def script(f: Flight):
        drone = f.drone
        await f.connect()
        await f.wait_health(home_too=False)
        async for terrain_info in drone.telemetry.home():
            absolute_altitude = terrain_info.absolute_altitude_m
            break
        f.marks["home alt"] = (absolute_altitude,)
        await drone.action.arm()
        await drone.action.takeoff()
        await f.sleep(1.0)
        f.mark("goto")
        await drone.action.goto_location(lat, lon, absolute_altitude + GOTO_UP_M, 0.0)
        # the example stays connected forever; wait until the vehicle holds at the point
        f.marks["arrived"] = (await _settled(f, (*GOTO_NE_M, -GOTO_UP_M), 0.1, 90.0),)
        f.mark("there")
        f.marks["mode"] = (await first_match(drone.telemetry.flight_mode(), lambda x: True, 5.0,
                                         "flight mode"),)

    _run(f, script)
    m = f.marks
    assert m["home alt"][0] == pytest.approx(PX4_SITL_HOME[2], abs=0.01)
    _assert_ned(m["there"], (*GOTO_NE_M, -GOTO_UP_M), 0.1, "holding at the goto point")
    _assert_yaw(m["there"], 0.0, 1.0, "facing north (the example's yaw 0)")
    assert m["mode"][0] == FlightMode.HOLD
    # a straight line over the ground from where the goto started
    g = m["goto"]
    dn, de = GOTO_NE_M[0] - g[1], GOTO_NE_M[1] - g[2]
    length = math.hypot(dn, de)
    flown = f.since("goto")
    off = [abs((s[1] - g[1]) * de - (s[2] - g[2]) * dn) / length for s in flown]
    assert max(off) < 0.3, max(off)
    # it brakes late: 1.4 m past the point at the 5 m/s cruise (measured), then back
    along = [((s[1] - g[1]) * dn + (s[2] - g[2]) * de) / length for s in flown]
    assert 0.0 <= max(along) - length < 2.0, max(along) - length
    assert min(s[3] for s in flown) > -GOTO_UP_M - 0.2  # no overshoot upwards
    assert f.truth() == pytest.approx((*GOTO_NE_M, -GOTO_UP_M), abs=0.1)
    _assert_no_crash(f)


# ----------------------------------------------------------------------------- mission

# The example's three waypoints (lat, lon), 25 m above home at 10 m/s, fly-through
MISSION_POINTS = [(47.39803986, 8.54557254), (47.398036222362471, 8.5450146439425509),
                  (47.397825620791885, 8.5450092830163271)]
MISSION_ALT_M = 25.0


def test_mission_with_return_to_launch(flight):
    f = flight(AUTO_SPEED)
    local = [GEO.to_room_ne(lat, lon) for lat, lon in MISSION_POINTS]  # origin (0, 0): local

    async def script(f: Flight):
        drone = f.drone
        await f.connect()
        progress: list[tuple[int, int]] = []

        async def print_mission_progress():
            async for mission_progress in drone.mission.mission_progress():
                progress.append((mission_progress.current, mission_progress.total))

        async def observe_is_in_air():
            was_in_air = False
            async for is_in_air in drone.telemetry.in_air():
                was_in_air = was_in_air or is_in_air
                if was_in_air and not is_in_air:
                    return

        f._tasks.append(asyncio.create_task(print_mission_progress()))
        termination_task = asyncio.create_task(observe_is_in_air())
        mission_items = [
            MissionItem(lat, lon, MISSION_ALT_M, 10.0, True, NAN, NAN,
                        MissionItem.CameraAction.NONE, NAN, NAN, NAN, NAN, NAN,
                        MissionItem.VehicleAction.NONE)
            for lat, lon in MISSION_POINTS]
        await drone.mission.set_return_to_launch_after_mission(True)
        await drone.mission.upload_mission(MissionPlan(mission_items))
        await f.wait_health()
        f.mark("start")
        await drone.action.arm()
        await drone.mission.start_mission()
        await asyncio.wait_for(termination_task, 40.0)
        f.mark("landed")
        f.marks["finished"] = (await drone.mission.is_mission_finished(),)
        f.marks["progress"] = tuple(progress)
        await first_match(drone.telemetry.armed(), lambda v: not v, 10.0, "disarmed")

    _run(f, script)
    m = f.marks
    # MAVSDK sent each waypoint with a DO_CHANGE_SPEED (10 m/s) and appended the RTL item
    # client side; the vehicle stored them all
    items = f.sim.call(lambda: f.sim.endpoint.core.flight.mission.items)
    assert [i.command for i in items] == [mavlink2.MAV_CMD_NAV_WAYPOINT,
                                          mavlink2.MAV_CMD_DO_CHANGE_SPEED] * 3 + [
        mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH]
    assert [i.param2 for i in items[1::2][:3]] == [10.0] * 3
    assert m["finished"][0] is True
    progress = m["progress"]
    assert progress[-1] == (3, 3)
    currents = [c for c, _ in progress]
    assert currents == sorted(currents) and {1, 2, 3} <= set(currents)
    flown = f.since("start")
    for (n, e) in local:  # each waypoint passed within NAV_ACC_RAD (2 m), at 25 m up
        near = min(flown, key=lambda s, n=n, e=e: math.hypot(s[1] - n, s[2] - e))
        assert math.hypot(near[1] - n, near[2] - e) <= 2.1, (n, e, near)
        assert near[3] == pytest.approx(-MISSION_ALT_M, abs=0.5), (n, e, near)
    # between waypoints and home the path keeps to the polygon home-1-2-3-home
    corners = [(0.0, 0.0), *local, (0.0, 0.0)]

    def off_path(s) -> float:
        best = math.inf
        for (an, ae), (bn, be) in zip(corners, corners[1:], strict=False):
            ln = math.hypot(bn - an, be - ae)
            u = max(0.0, min(1.0, ((s[1] - an) * (bn - an) + (s[2] - ae) * (be - ae)) / ln**2))
            best = min(best, math.hypot(s[1] - an - u * (bn - an), s[2] - ae - u * (be - ae)))
        return best

    # Fly-through waypoints at 10 m/s: the vehicle switches to the next item within the
    # acceptance radius and swings out past the corner (5.0 m off the polygon measured at
    # the first corner; PX4 cuts inside the corner instead), then flies straight on.
    assert max(off_path(s) for s in flown) < 6.0
    # DO_CHANGE_SPEED 10 m/s took effect over MPC_XY_CRUISE (5 m/s); no leg is long enough
    # to reach 10 m/s
    assert 6.0 < max(math.hypot(s[5], s[6]) for s in flown) <= 10.2
    assert min(s[3] for s in flown) > -MISSION_ALT_M - 0.5
    _assert_ned(m["landed"], (0.0, 0.0, 0.0), 0.3, "Return landed at home")
    lines = f.sim.event_lines()
    for k in range(len(items)):
        assert f"mission item {k} reached" in lines, lines
    assert "mode AUTO.RTL" in lines
    _assert_no_crash(f)


# -------------------------------------------------------------------------- all_params


def test_all_params(flight):
    f = flight(AUTO_SPEED)

    async def script(f: Flight):
        await f.connect()
        all_params = await f.drone.param.get_all_params()
        f.marks["int"] = tuple((p.name, p.value) for p in all_params.int_params)
        f.marks["float"] = tuple((p.name, p.value) for p in all_params.float_params)

    _run(f, script)
    store = f.sim.call(lambda: f.sim.endpoint.core.params)
    want_int = {s.name: store.get_int(s.name) for s in store.specs
                if s.param_type == mavlink2.MAV_PARAM_TYPE_INT32}
    want_float = {s.name: store.get(s.name) for s in store.specs
                  if s.param_type == mavlink2.MAV_PARAM_TYPE_REAL32}
    got_int, got_float = dict(f.marks["int"]), dict(f.marks["float"])
    assert len(got_int) == len(f.marks["int"]) and len(got_float) == len(f.marks["float"])
    assert got_int == want_int  # every parameter, with its type and value
    assert got_float == pytest.approx(want_float, rel=1e-6)
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "COM_OF_LOSS_T"} <= set(got_float)
    assert {"COM_OBL_RC_ACT", "SYS_HITL"} <= set(got_int)
