"""Flight modes, landed states and PX4's HEARTBEAT encoding of them.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (the union
``px4_custom_mode``: 16 reserved bits, then the main mode byte, then the sub mode byte).
MAV_CMD_DO_SET_MODE carries the same mode unpacked: param1 = base mode flags (with
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2 = main mode, param3 = sub mode.

base_mode always has CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, and the flags PX4 derives
from the mode's control flags (HEARTBEAT.hpp): manual modes add MANUAL_INPUT and STABILIZE,
auto modes add AUTO, GUIDED and STABILIZE, offboard adds STABILIZE once a setpoint type is
known (its attitude control is then enabled), termination adds nothing.
"""

from __future__ import annotations

from enum import Enum, IntEnum

from pymavlink.dialects.v20 import common as mavlink2

# PX4 main modes (px4_custom_mode.h).
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# PX4 AUTO sub modes.
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6
SUB_AUTO_FOLLOW_TARGET = 8
SUB_AUTO_PRECLAND = 9

_MAIN_NAMES = {
    MAIN_MANUAL: "Manual",
    MAIN_ALTCTL: "Altitude",
    MAIN_POSCTL: "Position",
    MAIN_AUTO: "Auto",
    MAIN_ACRO: "Acro",
    MAIN_OFFBOARD: "Offboard",
    MAIN_STABILIZED: "Stabilized",
}
_AUTO_SUB_NAMES = {
    SUB_AUTO_READY: "Ready",
    SUB_AUTO_TAKEOFF: "Takeoff",
    SUB_AUTO_LOITER: "Hold",
    SUB_AUTO_MISSION: "Mission",
    SUB_AUTO_RTL: "Return",
    SUB_AUTO_LAND: "Land",
    SUB_AUTO_FOLLOW_TARGET: "Follow Target",
    SUB_AUTO_PRECLAND: "Precision Land",
}


class FlightMode(Enum):
    """The modes the simulated vehicle flies. Value: (main mode, sub mode, PX4 label).

    ``label`` is the name PX4 prints ("Switching to Hold is currently not available"),
    ``dotted`` the QGroundControl-style name ("AUTO.LOITER").
    """

    POSCTL = (MAIN_POSCTL, 0, "Position")
    AUTO_TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF, "Takeoff")
    AUTO_LOITER = (MAIN_AUTO, SUB_AUTO_LOITER, "Hold")
    AUTO_MISSION = (MAIN_AUTO, SUB_AUTO_MISSION, "Mission")
    AUTO_RTL = (MAIN_AUTO, SUB_AUTO_RTL, "Return")
    AUTO_LAND = (MAIN_AUTO, SUB_AUTO_LAND, "Land")
    OFFBOARD = (MAIN_OFFBOARD, 0, "Offboard")
    TERMINATION = (MAIN_MANUAL, 0, "Termination")

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def label(self) -> str:
        return self.value[2]

    @property
    def dotted(self) -> str:
        return self.name.replace("_", ".", 1) if self.name.startswith("AUTO_") else self.name

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: ``main << 16 | sub << 24``."""
        return (self.main << 16) | (self.sub << 24)

    @property
    def is_auto(self) -> bool:
        return self.main == MAIN_AUTO

    @property
    def prevents_arming(self) -> bool:
        """PX4 refuses to arm in these modes (mode_req_prevent_arming)."""
        return self in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL, FlightMode.TERMINATION)


class LandedState(IntEnum):
    """MAV_LANDED_STATE, as EXTENDED_SYS_STATE.landed_state carries it."""

    UNDEFINED = mavlink2.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink2.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink2.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink2.MAV_LANDED_STATE_LANDING


def mode_from_set_mode(
    base_mode: int, main_mode: int, sub_mode: int
) -> tuple[FlightMode | None, str]:
    """Decode DO_SET_MODE's (param1, param2, param3) like PX4's commander.

    Returns (mode, label): mode is None when the request names a PX4 mode this simulator
    does not fly (label then says which, e.g. "Mission"), or when it is not a PX4 custom
    mode at all (label "").
    """
    if not base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        # PX4 maps a few bare base-mode requests; none of them is a mode flown here
        # except "guided manual" = Position.
        manual = base_mode & mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if manual and base_mode & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED:
            return FlightMode.POSCTL, FlightMode.POSCTL.label
        return None, ""
    if main_mode == MAIN_POSCTL:
        return FlightMode.POSCTL, FlightMode.POSCTL.label
    if main_mode == MAIN_OFFBOARD:
        return FlightMode.OFFBOARD, FlightMode.OFFBOARD.label
    if main_mode == MAIN_AUTO:
        for mode in FlightMode:
            if mode.main == MAIN_AUTO and mode.sub == sub_mode:
                return mode, mode.label
        if sub_mode == 0:  # PX4's commander: Auto without a sub mode is Mission
            return FlightMode.AUTO_MISSION, FlightMode.AUTO_MISSION.label
        return None, _AUTO_SUB_NAMES.get(sub_mode, f"auto sub mode {sub_mode}")
    if main_mode in _MAIN_NAMES:
        return None, _MAIN_NAMES[main_mode]
    return None, f"main mode {main_mode}"


def base_mode_flags(mode: FlightMode, armed: bool, offboard_setpoint_known: bool) -> int:
    """HEARTBEAT.base_mode for ``mode`` (see module doc)."""
    flags = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is FlightMode.POSCTL:
        flags |= (
            mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    elif mode.is_auto:
        flags |= (
            mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
            | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
            | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    elif mode is FlightMode.OFFBOARD and offboard_setpoint_known:
        flags |= mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    return flags


def system_status(armed: bool, failsafe: bool, mode: FlightMode) -> int:
    """HEARTBEAT.system_status: STANDBY disarmed, ACTIVE armed, CRITICAL armed in a
    failsafe, FLIGHT_TERMINATION in termination (PX4's HEARTBEAT.hpp)."""
    if mode is FlightMode.TERMINATION:
        return mavlink2.MAV_STATE_FLIGHT_TERMINATION
    if not armed:
        return mavlink2.MAV_STATE_STANDBY
    return mavlink2.MAV_STATE_CRITICAL if failsafe else mavlink2.MAV_STATE_ACTIVE
