"""Parameter table with PX4 names, types and defaults, and the MAVLink parameter protocol.

Types: PX4 has two, INT32 and FLOAT (MAV_PARAM_TYPE_INT32 = 6, MAV_PARAM_TYPE_REAL32 = 9).
On the wire every value travels in PARAM_VALUE/PARAM_SET's float field; PX4 puts an INT32
value there *bytewise* (the four bytes of the little-endian int32 reinterpreted as a float),
not converted: 1 travels as the float 1.4e-45. :func:`encode_param_value` and
:func:`decode_param_value` do that.

The table is PX4's whole parameter set as a ground station reads it from PX4 SITL (SIH
quadrotor, default parameters; ``px4_params.csv`` beside this module says which PX4), plus
the simulator's own SIM_* parameters. The parameters the simulator honours
(:data:`PX4_PARAMS`, :data:`SIM_PARAMS`) have a range and a description and can be set; all
others are served read-only with PX4's name, type and value: a PARAM_SET to one is not
applied and is answered with the current value (and a STATUSTEXT saying the simulator ignores
it). An honoured parameter keeps the simulator's default where it differs from PX4's
(documented in its description); its type is always PX4's.

Protocol (as PX4's MavlinkParametersManager): PARAM_REQUEST_LIST -> a PARAM_VALUE
``_HASH_CHECK`` (index -1, UINT32: a CRC32 of the names and values, which QGroundControl
compares with its cache), then one PARAM_VALUE per parameter in index order (index =
position in the name-sorted table), paced like PX4 over UDP (:data:`LIST_BURST` every
:data:`LIST_PERIOD_S` of link time) so that a client's UDP receive buffer is not flooded; a
new request restarts the list (without the hash when one is running), and PARAM_SET of
``_HASH_CHECK`` (the GCS has the list cached) stops it. PARAM_REQUEST_READ by name
(param_index -1) or by index -> that PARAM_VALUE, nothing for an unknown one; PARAM_SET ->
the value is stored and PARAM_VALUE with the new value goes to every link. A PARAM_SET whose
param_type differs from the parameter's type is not applied ("param types mismatch param:
NAME", as PX4 logs it; here also as a STATUSTEXT) and gets no PARAM_VALUE; a value outside
the parameter's range or not finite is not applied either, and the current value is sent
back (PX4's "unsupported param value").
"""

from __future__ import annotations

import csv
import functools
import math
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

INT32 = mavlink2.MAV_PARAM_TYPE_INT32
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
UINT32 = mavlink2.MAV_PARAM_TYPE_UINT32
_TYPE_NAMES = {INT32: "INT32", REAL32: "REAL32"}
PX4_TABLE = Path(__file__).with_name("px4_params.csv")
HASH_PARAM = "_HASH_CHECK"
LIST_BURST = 20
LIST_PERIOD_S = 0.01
"""PARAM_REQUEST_LIST pacing: this many PARAM_VALUEs per period (2000/s; PX4 SITL sends its
904 in about 0.9 s over UDP, at most 20 per MAVLink loop)."""
READ_ONLY_DOC = "PX4 parameter the simulator does not simulate (read-only, PX4's value)"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name (<= 16 chars), MAV_PARAM_TYPE, default, allowed range
    (inclusive) and what it does here."""

    name: str
    param_type: int
    default: float
    minimum: float
    maximum: float
    description: str
    read_only: bool = False

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r} must be 1..16 characters")
        if self.param_type not in _TYPE_NAMES:
            raise ValueError(f"{self.name}: param_type must be INT32 (6) or REAL32 (9)")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"{self.name}: default {self.default} outside its range")


def _f(name: str, default: float, lo: float, hi: float, doc: str) -> ParamSpec:
    return ParamSpec(name, REAL32, float(default), float(lo), float(hi), doc)


def _i(name: str, default: int, lo: int, hi: int, doc: str) -> ParamSpec:
    return ParamSpec(name, INT32, int(default), int(lo), int(hi), doc)


# PX4 parameters (names, types, defaults as in PX4's parameter definitions) that change the
# simulated vehicle's behaviour, plus the ones clients read at connect, plus SIM_* ones.
PX4_PARAMS: tuple[ParamSpec, ...] = (
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0,
       "offboard loss timeout (s): no valid setpoint for this long = offboard signal lost"),
    _i("COM_OBL_RC_ACT", 0, 0, 7,
       "offboard loss action: 0 Position, 1 Altitude, 2 Stabilized (1 and 2 hold like "
       "Position here), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0,
       "auto-disarm this long (s) after landing; <= 0 disables"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0,
       "auto-disarm this long (s) after arming without taking off; <= 0 disables"),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "takeoff altitude above home (m)"),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0,
       "mission waypoint acceptance radius (m) when the item gives none (PX4's default is "
       "10 m; its multicopter airframes set 2 m)"),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0,
       "mission altitude acceptance radius (m), multicopter"),
    _f("MIS_YAW_ERR", 12.0, 0.0, 90.0,
       "heading a mission item with a yaw must reach before it counts as reached (deg)"),
    _f("RTL_RETURN_ALT", 2.5, 0.0, 1000.0,
       "Return climbs to this altitude above home before flying home (m; PX4's default is "
       "60 m, outdoors; here MIS_TAKEOFF_ALT's default, so a Return stays low indoors)"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0,
       "horizontal speed limit (m/s) of every setpoint (offboard included)"),
    _f("MPC_XY_CRUISE", 5.0, 0.0, 20.0, "horizontal speed limit (m/s) of auto modes"),
    _f("MPC_ACC_HOR", 3.0, 0.5, 15.0,
       "horizontal acceleration limit (m/s^2) of the auto-mode velocity commands"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "climb rate limit (m/s)"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "descent rate limit (m/s)"),
    _f("MPC_TKO_SPEED", 1.5, 0.5, 5.0, "takeoff climb rate (m/s)"),
    _f("MPC_LAND_SPEED", 0.7, 0.1, 4.0, "landing descent rate (m/s)"),
    _f("MPC_XY_P", 0.95, 0.0, 2.0, "horizontal position gain (1/s)"),
    _f("MPC_Z_P", 1.0, 0.0, 1.5, "vertical position gain (1/s)"),
    _f("MC_YAW_P", 2.8, 0.0, 5.0, "yaw angle gain (1/s)"),
    _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "yaw rate limit (deg/s) of every setpoint"),
    _f("MPC_YAWRAUTO_MAX", 45.0, 0.0, 360.0, "yaw rate limit (deg/s) of auto modes"),
    _i("CAL_GYRO0_ID", 1310988, 0, 2**31 - 1, "gyro calibration id (non-zero: calibrated)"),
    _i("CAL_ACC0_ID", 1310988, 0, 2**31 - 1, "accel calibration id (non-zero: calibrated)"),
    _i("CAL_MAG0_ID", 197388, 0, 2**31 - 1, "mag calibration id (non-zero: calibrated)"),
    _i("SYS_HITL", 0, -1, 2, "hardware in the loop (read by MAVSDK; no effect here)"),
    _f("SIM_BAT_DRAIN", 60.0, 1.0, 86400.0,
       "simulated battery: drains 100 % per this many seconds while armed, down to "
       "SIM_BAT_MIN_PCT; full again when disarmed"),
    _f("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0,
       "simulated battery: the charge (%) it drains down to and stays at"),
)

SIM_PARAMS: tuple[ParamSpec, ...] = (
    _i("SIM_COLLIDE", 1, 0, 1,
       "1: touching a wall/obstacle is a crash (disarm, landed, counted); 0: the vehicle "
       "is only stopped at the contact point"),
    _f("SIM_LIDAR_NOISE", 0.0, 0.0, 5.0, "lidar range noise standard deviation (m)"),
    _f("SIM_LIDAR_DROP", 0.0, 0.0, 1.0, "lidar beam dropout probability"),
)


@functools.cache
def px4_table() -> tuple[ParamSpec, ...]:
    """PX4's parameters from ``px4_params.csv``, each read-only (see the module doc)."""
    out = []
    with PX4_TABLE.open(newline="") as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        for row in rows:
            ptype = {"INT32": INT32, "REAL32": REAL32}[row["type"]]
            value = int(row["default"]) if ptype == INT32 else _f32(float(row["default"]))
            out.append(ParamSpec(row["name"], ptype, value, -math.inf, math.inf,
                                 READ_ONLY_DOC, read_only=True))
    return tuple(out)


def default_specs(
    lidar_noise_std_m: float = 0.0, lidar_dropout_prob: float = 0.0
) -> tuple[ParamSpec, ...]:
    """The full table sorted by name (PX4 orders its parameter indices by name): PX4's
    parameters, the honoured ones replaced by their :data:`PX4_PARAMS` entry, plus
    :data:`SIM_PARAMS` with the SIM_LIDAR_* defaults taken from the lidar configuration."""
    table = {spec.name: spec for spec in px4_table()}
    for spec in PX4_PARAMS:
        px4 = table.get(spec.name)
        if px4 is not None and px4.param_type != spec.param_type:
            raise ValueError(f"{spec.name}: PX4's type is {_TYPE_NAMES[px4.param_type]}, "
                             f"the simulator's {_TYPE_NAMES[spec.param_type]}")
        table[spec.name] = spec
    sim = []
    for spec in SIM_PARAMS:
        if spec.name == "SIM_LIDAR_NOISE":
            spec = _f(spec.name, lidar_noise_std_m, spec.minimum, max(spec.maximum,
                      lidar_noise_std_m), spec.description)
        elif spec.name == "SIM_LIDAR_DROP":
            spec = _f(spec.name, lidar_dropout_prob, spec.minimum, spec.maximum,
                      spec.description)
        sim.append(spec)
    table.update((spec.name, spec) for spec in sim)
    return tuple(sorted(table.values(), key=lambda s: s.name))


# ------------------------------------------------------------------------ wire encoding


def encode_param_value(value: float, param_type: int) -> float:
    """The float that carries ``value`` in PARAM_VALUE/PARAM_SET (PX4 bytewise for INT32).

    INT32 values in [-8388607, -4194305] and near 2**31 map to signalling-NaN bit patterns
    that a float round trip may not keep; no parameter here allows them.
    """
    if param_type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])


def decode_param_value(wire_value: float, param_type: int) -> float:
    """Inverse of :func:`encode_param_value`: an int for INT32, the float32 otherwise."""
    if param_type == INT32:
        return struct.unpack("<i", struct.pack("<f", wire_value))[0]
    return float(wire_value)


def param_id_str(raw: bytes | str) -> str:
    """PARAM_*.param_id as text: up to 16 chars, NUL-terminated only when shorter."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


# ------------------------------------------------------------------------------- store


class ParamStore:
    """Current values by name; the table's order gives the indices."""

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
        self.specs: tuple[ParamSpec, ...] = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        if len(self._index) != len(self.specs):
            raise ValueError("duplicate parameter names")
        self._values: dict[str, float] = {s.name: s.default for s in self.specs}

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def spec(self, name: str) -> ParamSpec:
        try:
            return self.specs[self._index[name]]
        except KeyError:
            raise KeyError(f"no parameter {name!r}") from None

    def index(self, name: str) -> int:
        return self._index[name]

    def get(self, name: str) -> float:
        """The value (int-valued float for INT32 parameters)."""
        return self._values[name]

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def set(self, name: str, value: float) -> None:
        """Set from Python (tests, sim control); raises ValueError with the allowed range."""
        problem = self.check(name, value)
        if problem:
            raise ValueError(problem)
        spec = self.spec(name)
        self._values[name] = int(value) if spec.param_type == INT32 else _f32(value)

    def check(self, name: str, value: float) -> str:
        """Why ``value`` cannot be stored in ``name`` ('' when it can)."""
        if name not in self._index:
            return f"unknown param: {name}"
        spec = self.spec(name)
        if spec.read_only:
            return (f"param {name} is not simulated: the simulator ignores it "
                    f"(stays {self.get(name):g})")
        if not isinstance(value, int | float) or not math.isfinite(value):
            return f"unsupported param value: {name} = {value!r} (must be a finite number)"
        if spec.param_type == INT32 and value != int(value):
            return f"unsupported param value: {name} = {value!r} (must be an integer)"
        if not spec.minimum <= value <= spec.maximum:
            return (
                f"unsupported param value: {name} = {value:g} "
                f"(allowed {spec.minimum:g} .. {spec.maximum:g})"
            )
        return ""


def _f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])


# ---------------------------------------------------------------------------- protocol


@dataclass
class ParamReply:
    """What a parameter request produced: messages for the requesting link, messages for
    every link, a STATUSTEXT-worthy problem ('' if none) and the name that changed."""

    to_sender: list
    to_all: list
    problem: str = ""
    changed: str = ""


@dataclass
class _ListRun:
    """A PARAM_REQUEST_LIST in progress on one link."""

    next_index: int  # -1: the _HASH_CHECK comes first
    next_s: float


class ParamProtocol:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET over a :class:`ParamStore`.

    ``codec`` is a pymavlink MAVLink instance used only to build messages. A list request
    starts a paced run on its link: :meth:`poll` returns the PARAM_VALUEs due (link, msg),
    :meth:`next_timer_s` when the next ones are due (the link's time, as given to
    :meth:`request_list` and :meth:`poll`).
    """

    def __init__(self, store: ParamStore, codec) -> None:
        self.store = store
        self.codec = codec
        self._runs: dict[str, _ListRun] = {}

    def value_message(self, name: str):
        s = self.store
        spec = s.spec(name)
        return self.codec.param_value_encode(
            name.encode("ascii"),
            encode_param_value(s.get(name), spec.param_type),
            spec.param_type,
            len(s),
            s.index(name),
        )

    def hash_message(self):
        """PX4's _HASH_CHECK PARAM_VALUE: CRC32 (PX4's crc32part) over every parameter's
        name and 4-byte value in index order, the UINT32 carried bytewise, index -1."""
        s = self.store
        crc = 0
        for spec in s.specs:
            raw = struct.pack("<i" if spec.param_type == INT32 else "<f", s.get(spec.name))
            crc = _crc32part(spec.name.encode("ascii") + raw, crc)
        wire = struct.unpack("<f", struct.pack("<I", crc))[0]
        return self.codec.param_value_encode(HASH_PARAM.encode("ascii"), wire, UINT32,
                                             len(s), 0xFFFF)  # -1 as the uint16 field

    def request_list(self, link: str = "", now_s: float = 0.0) -> ParamReply:
        """Start (or restart) the list on ``link``; the messages come from :meth:`poll`."""
        run = self._runs.get(link)
        if run is None:
            self._runs[link] = _ListRun(-1, now_s)
        else:  # PX4: a restart skips the hash
            run.next_index, run.next_s = 0, min(run.next_s, now_s)
        return ParamReply([], [])

    def list_running(self, link: str) -> bool:
        return link in self._runs

    def poll(self, now_s: float) -> list:
        """(link, PARAM_VALUE) due by ``now_s``: LIST_BURST per LIST_PERIOD_S and link."""
        out = []
        count = len(self.store)
        for link, run in list(self._runs.items()):
            while run.next_s <= now_s and link in self._runs:
                for _ in range(LIST_BURST):
                    i = run.next_index
                    run.next_index += 1
                    if i < 0:
                        out.append((link, self.hash_message()))
                    else:
                        out.append((link, self.value_message(self.store.specs[i].name)))
                    if run.next_index >= count:
                        del self._runs[link]
                        break
                run.next_s += LIST_PERIOD_S
        return out

    def next_timer_s(self) -> float:
        return min((run.next_s for run in self._runs.values()), default=math.inf)

    def request_read(self, msg) -> ParamReply:
        s = self.store
        index = int(msg.param_index)
        if index >= 0:
            if index >= len(s):
                return ParamReply([], [], f"param index {index} out of range 0..{len(s) - 1}")
            return ParamReply([self.value_message(s.specs[index].name)], [])
        name = param_id_str(msg.param_id)
        if name == HASH_PARAM:
            return ParamReply([self.hash_message()], [])
        if name not in s:
            return ParamReply([], [], f"unknown param: {name}")
        return ParamReply([self.value_message(name)], [])

    def set(self, msg, link: str = "") -> ParamReply:
        s = self.store
        name = param_id_str(msg.param_id)
        if name == HASH_PARAM:  # the GCS has the list cached: stop sending it (PX4)
            self._runs.pop(link, None)
            return ParamReply([], [])
        if name not in s:
            return ParamReply([], [], f"unknown param: {name}")
        spec = s.spec(name)
        if int(msg.param_type) != spec.param_type:
            got = _TYPE_NAMES.get(int(msg.param_type), f"type {int(msg.param_type)}")
            return ParamReply(
                [], [],
                f"param types mismatch param: {name} is {_TYPE_NAMES[spec.param_type]}, "
                f"PARAM_SET sent {got}",
            )
        if spec.read_only:
            return ParamReply([self.value_message(name)], [], s.check(name, spec.default))
        value = decode_param_value(float(msg.param_value), spec.param_type)
        problem = s.check(name, value)
        if problem:
            return ParamReply([self.value_message(name)], [], problem)
        s.set(name, value)
        return ParamReply([], [self.value_message(name)], changed=name)


def _crc32part(data: bytes, crc: int) -> int:
    """PX4's crc32part (reflected CRC-32, no inversions)."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


def params_file_text(store: ParamStore, system_id: int, component_id: int) -> bytes:
    """The current values in QGroundControl's parameter-file format (tab separated:
    vehicle id, component id, name, value, MAV_PARAM_TYPE), in index order."""
    lines = [f"# Onboard parameters for Vehicle {system_id}", "#",
             "# Vehicle-Id Component-Id Name Value Type"]
    for spec in store.specs:
        v = store.get(spec.name)
        text = str(int(v)) if spec.param_type == INT32 else str(np.float32(v))
        lines.append(f"{system_id}\t{component_id}\t{spec.name}\t{text}\t{spec.param_type}")
    return ("\n".join(lines) + "\n").encode("ascii")
