"""Who is who on a MAVLink link: the autopilot, the other components of its system, the
other systems — and which of them owns each piece of state the runtime reads.

A real vehicle's link carries more than its autopilot. mavlink-router or PX4's own
forwarding puts a ground station (system 255), a camera (component 100), a gimbal (154),
other onboard computers (191-197) and obstacle-distance sources on the same link, and two
routes to the same component deliver every frame twice. The rules (one place, used by both
backends):

* **The autopilot** is the component of the target system that sends HEARTBEAT with
  ``autopilot != MAV_AUTOPILOT_INVALID`` (component 1 on PX4, ``MAV_COMP_ID_AUTOPILOT1``).
  The first such heartbeat picks the system (``target_system = 0``) and the component.
* **Autopilot state** — every message the runtime reads as the vehicle's (HEARTBEAT mode,
  armed flag and system status, EXTENDED_SYS_STATE, LOCAL_POSITION_NED, ATTITUDE,
  COMMAND_ACK, PARAM_VALUE, STATUSTEXT, ...) and the vehicle clock (``time_boot_ms``) — comes
  from the autopilot component alone (:data:`ROLE_AUTOPILOT`).
* **Range data** (OBSTACLE_DISTANCE, DISTANCE_SENSOR) comes from any component of the target
  system, the autopilot included (:data:`ROLE_RANGE`); each source is kept apart and merged
  by :class:`autonomy.link.ranges.RangeMerger`.
* Everything else from the target system's other components is counted per component and
  not delivered (:data:`ROLE_COMPONENT`); messages from other systems likewise
  (:data:`ROLE_FOREIGN`), except that the first heartbeat of a ground station (MAV_TYPE_GCS)
  and every change of its type are reported as a link event, so a flight log says that a
  GCS was there.
* **Duplicates**: a frame whose system, component, sequence number and checksum equal
  those of a frame of the same component received within :data:`DUPLICATE_WINDOW_S` is a
  second copy (two routes, a duplicating radio) and is dropped (:data:`ROLE_DUPLICATE`).
  MAVLink 2 counts the sequence per component from 0 to 255; the checksum covers the
  payload, so a legitimately new frame that wraps to the same sequence number differs.

The autopilot's *address* (the UDP peer its frames came from) is where commands go: a
component that speaks from another address (a bridge, a camera behind mavlink-router) never
receives the runtime's commands in the autopilot's stead.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
RANGE_MESSAGES = frozenset({"OBSTACLE_DISTANCE", "DISTANCE_SENSOR"})
DUPLICATE_WINDOW_S = 0.5
"""Wall seconds within which an identical frame of the same component is a duplicate (at
PX4's ~400 frames/s the sequence number of one component wraps in ~0.6 s; a copy over a
second route arrives within milliseconds)."""

ROLE_AUTOPILOT = "autopilot"
ROLE_RANGE = "range"
ROLE_COMPONENT = "component"
ROLE_FOREIGN = "foreign"
ROLE_DUPLICATE = "duplicate"
ROLE_UNKNOWN = "unknown"
"""Before the autopilot's first heartbeat: nothing is delivered yet."""

# MAV_COMPONENT ids a user meets on a vehicle (names as in MAVLink's common.xml)
COMPONENT_NAMES = {
    1: "autopilot", 100: "camera", 154: "gimbal", 190: "mission planner",
    191: "onboard computer", 192: "onboard computer 2", 193: "onboard computer 3",
    194: "onboard computer 4", 195: "path planner", 196: "obstacle avoidance",
    197: "visual-inertial odometry", 240: "UDP bridge", 242: "telemetry radio",
}


def component_name(component_id: int) -> str:
    """``"camera (100)"`` for a known MAV_COMPONENT id, ``"component 42"`` otherwise."""
    name = COMPONENT_NAMES.get(int(component_id))
    return f"{name} ({component_id})" if name else f"component {component_id}"


@dataclass
class ComponentInfo:
    """What the link has seen of one (system, component): its heartbeat's MAV_TYPE and
    MAV_AUTOPILOT (None before a heartbeat), frames received and dropped as duplicates, the
    UDP addresses it spoke from, and the wall time (time.monotonic) it was last heard."""

    system_id: int
    component_id: int
    mav_type: int | None = None
    autopilot: int | None = None
    frames: int = 0
    duplicates: int = 0
    addresses: set[Any] = field(default_factory=set)
    last_seen_s: float = 0.0
    announced: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"system_id": self.system_id, "component_id": self.component_id,
                "name": component_name(self.component_id), "mav_type": self.mav_type,
                "autopilot": self.autopilot, "frames": self.frames,
                "duplicates": self.duplicates, "addresses": sorted(map(str, self.addresses))}


class _Recent:
    """The (sequence, checksum) of a component's frames in the last DUPLICATE_WINDOW_S."""

    __slots__ = ("seen",)

    def __init__(self) -> None:
        self.seen: dict[tuple[int, int], float] = {}

    def is_duplicate(self, key: tuple[int, int], now_s: float) -> bool:
        t = self.seen.get(key)
        if t is not None and now_s - t <= DUPLICATE_WINDOW_S:
            return True
        self.seen[key] = now_s
        if len(self.seen) > 512:  # keep only the window
            cutoff = now_s - DUPLICATE_WINDOW_S
            self.seen = {k: v for k, v in self.seen.items() if v >= cutoff}
        return False


class LinkTopology:
    """Classifies each received message by the component it came from (see the module
    docstring). ``target_system`` 0 = the first autopilot heartbeat's system.
    ``on_event(text)`` receives link events (a GCS appeared, a component appeared, a second
    route to the autopilot was found)."""

    def __init__(self, target_system: int = 0,
                 on_event: Callable[[str], None] | None = None) -> None:
        self.target_system = int(target_system)
        self.autopilot_component: int | None = None
        self.autopilot_address: Any = None
        self.components: dict[tuple[int, int], ComponentInfo] = {}
        self.on_event = on_event
        self.events: list[str] = []
        self.dropped: dict[str, int] = {ROLE_COMPONENT: 0, ROLE_FOREIGN: 0, ROLE_DUPLICATE: 0,
                                        ROLE_UNKNOWN: 0}
        self._recent: dict[tuple[int, int], _Recent] = {}

    # ------------------------------------------------------------------ events
    def _event(self, text: str) -> None:
        self.events.append(text)
        if self.on_event is not None:
            self.on_event(text)

    @property
    def autopilot_known(self) -> bool:
        return self.autopilot_component is not None

    def is_duplicate(self, system_id: int, component_id: int, key: tuple[int, int],
                     now_s: float | None = None) -> bool:
        """True (and counted) when ``key`` (sequence, checksum) of this component was seen
        within DUPLICATE_WINDOW_S."""
        src = (int(system_id), int(component_id))
        rec = self._recent.get(src)
        if rec is None:
            rec = self._recent[src] = _Recent()
        if rec.is_duplicate(key, time.monotonic() if now_s is None else now_s):
            info = self.components.get(src)
            if info is not None:
                info.duplicates += 1
            self.dropped[ROLE_DUPLICATE] += 1
            return True
        return False

    def classify(self, name: str, system_id: int, component_id: int, *,
                 mav_type: int | None = None, autopilot: int | None = None,
                 address: Any = None, now_s: float | None = None) -> str:
        """Take note of one (non-duplicate) message and return its role: ROLE_AUTOPILOT,
        ROLE_RANGE, ROLE_COMPONENT, ROLE_FOREIGN or ROLE_UNKNOWN (before the autopilot is
        known); the last three are counted in ``dropped``. ``mav_type`` / ``autopilot``:
        the HEARTBEAT's fields when ``name`` is HEARTBEAT."""
        now = time.monotonic() if now_s is None else now_s
        src = (int(system_id), int(component_id))
        info = self.components.get(src)
        if info is None:
            info = self.components[src] = ComponentInfo(*src)
        info.frames += 1
        info.last_seen_s = now
        if address is not None and address not in info.addresses and len(info.addresses) < 8:
            info.addresses.add(address)
            if len(info.addresses) == 2 and src == self._autopilot_src():
                self._event(f"second route to the autopilot (system {src[0]}) from {address}: "
                            "duplicate frames are dropped")
        if name == "HEARTBEAT":
            self._on_heartbeat(info, mav_type, autopilot)
        role = self.role_of(name, *src)
        if role == ROLE_AUTOPILOT:
            if address is not None:
                self.autopilot_address = address
        elif role != ROLE_RANGE:
            self.dropped[role] += 1
        return role

    def role_of(self, name: str, system_id: int, component_id: int) -> str:
        """The role of a message of ``name`` from (system, component), noting nothing."""
        if self.autopilot_component is None:
            return ROLE_UNKNOWN
        if system_id != self.target_system:
            return ROLE_FOREIGN
        if component_id == self.autopilot_component:
            return ROLE_AUTOPILOT
        return ROLE_RANGE if name in RANGE_MESSAGES else ROLE_COMPONENT

    def _autopilot_src(self) -> tuple[int, int] | None:
        if self.autopilot_component is None:
            return None
        return (self.target_system, self.autopilot_component)

    def _on_heartbeat(self, info: ComponentInfo, mav_type: int | None,
                      autopilot: int | None) -> None:
        changed = info.mav_type is not None and mav_type != info.mav_type
        info.mav_type, info.autopilot = mav_type, autopilot
        is_autopilot = autopilot is not None and autopilot != MAV_AUTOPILOT_INVALID
        if self.autopilot_component is None:
            if is_autopilot and self.target_system in (0, info.system_id):
                self.target_system = info.system_id
                self.autopilot_component = info.component_id
                info.announced = True
                for other in self.components.values():  # heard before the autopilot
                    if other.mav_type is not None and not other.announced:
                        self._announce(other)
            return
        if changed or not info.announced:
            self._announce(info)

    def _announce(self, info: ComponentInfo) -> None:
        """The link event for a component's (first or changed) heartbeat; the autopilot is
        known by then, so "another system" means just that."""
        info.announced = True
        mav_type = info.mav_type
        if mav_type == MAV_TYPE_GCS:
            self._event(f"ground station on the link: system {info.system_id} component "
                        f"{info.component_id} (its messages are not read)")
        elif info.system_id == self.target_system:
            if info.component_id == self.autopilot_component:
                return
            is_autopilot = info.autopilot is not None and info.autopilot != MAV_AUTOPILOT_INVALID
            kind = "an autopilot" if is_autopilot else f"MAV_TYPE {mav_type}"
            self._event(f"{component_name(info.component_id)} of system {info.system_id} on "
                        f"the link ({kind}): only its range data are read")
        else:
            self._event(f"system {info.system_id} component {info.component_id} on the link "
                        f"(MAV_TYPE {mav_type}): another system, not read")

    def summary(self) -> dict[str, Any]:
        """Components seen and messages not delivered, for logs and tests."""
        return {"target_system": self.target_system,
                "autopilot_component": self.autopilot_component,
                "components": [c.as_dict() for c in sorted(
                    self.components.values(), key=lambda c: (c.system_id, c.component_id))],
                "dropped": dict(self.dropped)}
