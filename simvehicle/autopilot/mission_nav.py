"""Flying the stored mission in AUTO.MISSION: the current item, when it is reached, and the
targets it gives the navigator. Multicopter rules of PX4's navigator (src/modules/navigator:
``Mission``, ``MissionBlock::is_mission_item_reached_or_completed``):

* NAV_TAKEOFF: climb vertically over the point where the item started to its altitude;
  reached once the altitude is within NAV_MC_ALT_RAD (or half the takeoff altitude if that
  is smaller) of it.
* NAV_WAYPOINT / NAV_LOITER_TIME / NAV_LOITER_UNLIM: fly straight to the point at
  MPC_XY_CRUISE (or the speed of the last DO_CHANGE_SPEED); the position is reached within
  the acceptance radius (param2 of a waypoint if > 0, else NAV_ACC_RAD) horizontally and
  NAV_MC_ALT_RAD vertically; with a finite yaw (param4, deg) the heading must then be within
  MIS_YAW_ERR; then the hold time runs (waypoint param1, loiter-time param1 s; loiter
  unlimited never ends). A NaN yaw turns the vehicle towards the point it flies to
  (PX4's MPC_YAW_MODE 0). On the ground the first position item is preceded by a vertical
  climb to the higher of its altitude and MIS_TAKEOFF_ALT (PX4 takes off before the
  mission's first waypoint).
* NAV_LAND: fly to the point at the current altitude, then descend at MPC_LAND_SPEED;
  reached at touchdown (the commander then auto-disarms after COM_DISARM_LAND).
* NAV_RETURN_TO_LAUNCH: reached at once; the vehicle switches to Return (PX4's navigator
  hands the RTL item to the Return mode).
* DO_CHANGE_SPEED: param2 m/s (> 0) is the horizontal speed of the following items; -1
  or 0 go back to MPC_XY_CRUISE. NAV_DELAY / CONDITION_DELAY: hold param1 s. Payload items
  (camera, gimbal): reached at once.

Every reached item is reported (``events``: ("reached", seq)), every change of the current
item too (("current", seq)). After the last item the mission is finished and the vehicle
holds where it is (in Mission mode, as PX4). An item with autocontinue 0 holds after it is
reached until the client sets a new current item. Re-entering Mission on the ground after a
finished mission starts it again from item 0.

Frames: targets are local NED (m), converted from the items' global coordinates with the
autopilot's :class:`~simvehicle.autopilot.geo.FlatEarth`; relative altitudes are above
home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.control import wrap_pi
from simvehicle.autopilot.geo import FlatEarth
from simvehicle.autopilot.mission import IGNORED_DO_COMMANDS, MissionItem
from simvehicle.autopilot.navigator import Navigator

M = mavlink2
YAW_FROM_TRACK_MIN_M = 1.0
"""Closer than this to the target a NaN-yaw item keeps the heading (no spinning on top)."""


@dataclass(frozen=True)
class MissionParams:
    """Parameter values the mission uses (m, rad)."""

    acceptance_radius_m: float
    altitude_radius_m: float
    yaw_error_rad: float
    takeoff_alt_m: float


class MissionRunner:
    """Progress through one stored mission (see module doc)."""

    def __init__(self) -> None:
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.finished = False
        self.reached_seq = -1
        self.speed_m_s: float | None = None
        self.events: list[tuple[str, int]] = []
        self._active = -1  # the item whose targets are set
        self._phase = ""  # per item: "climb", "goto", "land", "hold", "wait"
        self._reached_at_s: float | None = None
        self._start_ned = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ changes
    @property
    def valid(self) -> bool:
        return bool(self.items)

    @property
    def started(self) -> bool:
        return self.reached_seq >= 0

    def load(self, items: tuple[MissionItem, ...], current: int) -> None:
        """A new plan was stored: start over at ``current``."""
        self.items = items
        self.finished = False
        self.reached_seq = -1
        self.speed_m_s = None
        self._set_current(current if 0 <= current < len(items) else 0)

    def set_current(self, seq: int) -> None:
        """The client picked the next item (MISSION_SET_CURRENT)."""
        self.finished = False
        self._set_current(seq)

    def _set_current(self, seq: int) -> None:
        self.current = seq
        self._active = -1
        self.events.append(("current", seq))

    def enter(self, landed: bool) -> None:
        """Mission mode (re)entered: a finished mission starts again when on the ground."""
        if self.finished and landed and self.items:
            self.finished = False
            self.reached_seq = -1
            self.speed_m_s = None
            self._set_current(0)
        self._active = -1

    def drain(self) -> list[tuple[str, int]]:
        out, self.events = self.events, []
        return out

    # ------------------------------------------------------------------ flying
    def step(self, nav: Navigator, pos: tuple[float, float, float], yaw: float,
             landed: bool, t_s: float, geo: FlatEarth, home_ned: tuple[float, float, float],
             p: MissionParams) -> bool:
        """Set the navigator's targets for this step; True when the mission hands over to
        Return (an RTL item was reached)."""
        for _ in range(len(self.items) + 1):  # items reached at once follow immediately
            if not self.items or self.finished:
                if nav.phase != "land":
                    nav.phase = "hold"
                return False
            item = self.items[self.current]
            if self._active != self.current:
                self._start(item, nav, pos, landed, geo, home_ned, p)
            done, rtl = self._update(item, nav, pos, yaw, landed, t_s, geo, home_ned, p)
            if not done:
                return False
            self._advance(item, nav, pos)
            if rtl:
                return True
        return False

    def _target(self, item: MissionItem, geo: FlatEarth,
                home_ned: tuple[float, float, float]) -> tuple[float, float, float]:
        n, e = geo.to_room_ne(item.lat_deg, item.lon_deg)
        return n, e, geo.down_of(item.z, item.frame, home_ned[2])

    def _start(self, item: MissionItem, nav: Navigator, pos, landed: bool, geo: FlatEarth,
               home_ned, p: MissionParams) -> None:
        self._active = self.current
        self._reached_at_s = None
        self._start_ned = pos
        cmd = item.command
        if not item.has_position:
            self._phase = "hold"
            return
        n, e, d = self._target(item, geo, home_ned)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            self._phase = "climb"
            nav.target_ned = (pos[0], pos[1], min(d, pos[2]))
        elif landed and cmd != M.MAV_CMD_NAV_LAND:
            self._phase = "climb"  # take off before the first waypoint
            nav.target_ned = (pos[0], pos[1], min(d, home_ned[2] - p.takeoff_alt_m))
        else:
            self._phase = "goto"
            alt = pos[2] if cmd == M.MAV_CMD_NAV_LAND else d
            nav.target_ned = (n, e, alt)
        nav.speed_m_s = self.speed_m_s
        if math.isfinite(item.param4) and cmd in (M.MAV_CMD_NAV_WAYPOINT,
                                                  M.MAV_CMD_NAV_LOITER_UNLIM,
                                                  M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND):
            nav.yaw_target = math.radians(item.param4)

    def _update(self, item: MissionItem, nav: Navigator, pos, yaw: float, landed: bool,
                t_s: float, geo: FlatEarth, home_ned, p: MissionParams) -> tuple[bool, bool]:
        """(item done, hand over to Return)."""
        cmd = item.command
        if not item.has_position:
            nav.phase = "hold"
            if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
                speed = item.param2
                self.speed_m_s = speed if speed > 0.0 else None
                return True, False
            if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                return True, True
            if cmd in IGNORED_DO_COMMANDS:
                return True, False
            if self._reached_at_s is None:  # NAV_DELAY / CONDITION_DELAY
                self._reached_at_s = t_s
            return t_s - self._reached_at_s >= item.param1, False
        n, e, d = self._target(item, geo, home_ned)
        if self._phase == "wait":
            nav.phase = "hold"
            return False, False
        if self._phase == "climb":
            nav.phase = "takeoff"
            alt_rad = p.altitude_radius_m
            climb = home_ned[2] - nav.target_ned[2]
            if 0.0 < climb < 2.0 * alt_rad:
                alt_rad = climb / 2.0
            if pos[2] > nav.target_ned[2] + alt_rad:
                return False, False
            if cmd == M.MAV_CMD_NAV_TAKEOFF:
                return True, False
            self._phase = "goto"
            nav.target_ned = (n, e, d)
        if self._phase == "land":
            nav.phase = "land"
            return landed, False
        nav.phase = "goto"
        dist_xy = math.hypot(n - pos[0], e - pos[1])
        if not math.isfinite(item.param4) and dist_xy > YAW_FROM_TRACK_MIN_M:
            nav.yaw_target = math.atan2(e - pos[1], n - pos[0])
        radius = p.acceptance_radius_m
        if cmd == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 1e-6:
            radius = item.param2
        if cmd == M.MAV_CMD_NAV_LAND:
            if dist_xy <= radius:
                self._phase = "land"
                nav.target_ned = (n, e, nav.target_ned[2])
                nav.phase = "land"
            return False, False
        if self._reached_at_s is None:
            if dist_xy > radius or abs(d - pos[2]) > p.altitude_radius_m:
                return False, False
            if math.isfinite(item.param4) and abs(wrap_pi(nav.yaw_target - yaw)) >= p.yaw_error_rad:
                return False, False
            self._reached_at_s = t_s
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return False, False
        hold = item.param1 if math.isfinite(item.param1) and item.param1 > 0.0 else 0.0
        return t_s - self._reached_at_s >= hold, False

    def _advance(self, item: MissionItem, nav: Navigator, pos) -> None:
        self.reached_seq = item.seq
        self.events.append(("reached", item.seq))
        if item.has_position and not item.autocontinue and self.current + 1 < len(self.items):
            self._phase = "wait"  # hold here until the client sets a new current item
            self._set_current(self.current + 1)
            self._active = self.current  # do not start it by itself
            self._phase = "wait"
            nav.target_ned = pos
            return
        if self.current + 1 < len(self.items):
            self._set_current(self.current + 1)
            return
        self.finished = True
        self.events.append(("finished", item.seq))
        if item.command == M.MAV_CMD_NAV_LAND:
            nav.phase = "land"  # stay down until the commander disarms
        else:
            nav.phase = "hold"
            if not item.has_position:
                nav.target_ned = pos
