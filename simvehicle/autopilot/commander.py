"""Arming, modes, landed state, failsafes and crashes: PX4 commander's rules for one vehicle.

No physics and no I/O here: the core tells the commander what happened (takeoff,
touchdown, collision, offboard signal present or not) and asks it for permission (arm,
disarm, mode change); the commander keeps the state and reports every change through a
:class:`Sink` (event-log lines and STATUSTEXTs with PX4's wording).

Rules (PX4 Commander / UserModeIntention / failsafe framework):

* Boot: disarmed, landed, mode Hold (AUTO.LOITER).
* Mode changes are always allowed while disarmed; armed, Offboard needs the offboard signal
  ("Switching to Offboard is currently not available", TEMPORARILY_REJECTED). Nothing
  leaves Termination.
* Arming needs the checks the core reports to pass ("Preflight Fail: ..." then "Arming
  denied: Resolve system health failures first"), unless forced (param2 21196).
  Land, Return and Termination prevent arming; so does Offboard without the signal.
* Disarming in the air needs force ("Disarming denied: not landed").
* After disarming, the mode returns to the last mode that does not prevent arming.
* Auto-disarm: COM_DISARM_LAND s after touchdown (if it took off since arming),
  COM_DISARM_PRFLT s after arming if it never took off.
* Offboard loss: armed, user mode Offboard and no signal -> failsafe (system_status
  CRITICAL, "Failsafe activated") with COM_OBL_RC_ACT's action. It clears when the signal
  returns (the vehicle resumes Offboard, as PX4's mode fallback does) or the user picks
  another mode. Disarm and Terminate stop the motors; Termination never clears.
* Collision (crash): motors stop at once (forced disarm), the vehicle lies on the ground,
  the crash is counted, STATUSTEXT critical.

``epoch`` increases on every state change (used to tell a retried command from a new one).
``mode_serial`` increases whenever the effective mode is (re)entered, so the navigator
captures new targets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.commands import ACCEPTED, TEMPORARILY_REJECTED
from simvehicle.autopilot.modes import FlightMode, LandedState

SEV_CRITICAL = mavlink2.MAV_SEVERITY_CRITICAL
SEV_WARNING = mavlink2.MAV_SEVERITY_WARNING
SEV_INFO = mavlink2.MAV_SEVERITY_INFO


class FailsafeAction(Enum):
    """What offboard loss does (COM_OBL_RC_ACT value -> action)."""

    POSITION = "Position"
    RETURN = "Return"
    LAND = "Land"
    HOLD = "Hold"
    TERMINATE = "Terminate"
    DISARM = "Disarm"

    @staticmethod
    def from_param(value: int) -> FailsafeAction:
        # 1 Altitude and 2 Stabilized need sticks; without RC they hold like Position.
        return {
            3: FailsafeAction.RETURN,
            4: FailsafeAction.LAND,
            5: FailsafeAction.HOLD,
            6: FailsafeAction.TERMINATE,
            7: FailsafeAction.DISARM,
        }.get(int(value), FailsafeAction.POSITION)

    @property
    def mode(self) -> FlightMode | None:
        return {
            FailsafeAction.POSITION: FlightMode.POSCTL,
            FailsafeAction.RETURN: FlightMode.AUTO_RTL,
            FailsafeAction.LAND: FlightMode.AUTO_LAND,
            FailsafeAction.HOLD: FlightMode.AUTO_LOITER,
            FailsafeAction.TERMINATE: FlightMode.TERMINATION,
        }.get(self)


class Sink:
    """Collects event-log lines and STATUSTEXTs (severity, text) until taken."""

    def __init__(self) -> None:
        self.events: list[str] = []
        self.texts: list[tuple[int, str]] = []

    def event(self, line: str) -> None:
        self.events.append(line)

    def text(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))


@dataclass
class Commander:
    """State of arming, modes, landing and failsafes (see module doc)."""

    sink: Sink
    armed: bool = False
    user_mode: FlightMode = FlightMode.AUTO_LOITER
    mode_after_disarm: FlightMode = FlightMode.AUTO_LOITER
    failsafe: FailsafeAction | None = None
    landed: bool = True
    taken_off_since_arming: bool = False
    armed_at_s: float = 0.0
    landed_at_s: float = 0.0
    crash_count: int = 0
    epoch: int = 0
    mode_serial: int = 0
    _last_reject_text_s: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ derived state
    @property
    def mode(self) -> FlightMode:
        """The effective mode (the failsafe's mode while one is active)."""
        if self.failsafe is not None and self.failsafe.mode is not None:
            return self.failsafe.mode
        return self.user_mode

    def landed_state(self, descending: bool) -> LandedState:
        """EXTENDED_SYS_STATE.landed_state; ``descending``: the navigator is landing."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.armed and self.mode is FlightMode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self.armed and descending:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def _changed(self, mode_before: FlightMode) -> None:
        self.epoch += 1
        if self.mode is not mode_before:
            self.mode_serial += 1
            self.sink.event(f"mode {self.mode.dotted}")

    def _reject_text(self, now_s: float, text: str) -> None:
        """PX4 prints mode rejections at most once a second."""
        last = self._last_reject_text_s.get(text)
        if last is None or now_s - last >= 1.0:
            self._last_reject_text_s[text] = now_s
            self.sink.text(SEV_CRITICAL, text)

    # ------------------------------------------------------------------ requests
    def arm(self, now_s: float, forced: bool, failures: list[str], reason: str) -> int:
        """Arm; ``failures``: failed pre-arm checks (ignored when forced)."""
        if self.armed:
            return ACCEPTED
        if self.mode is FlightMode.TERMINATION:
            self.sink.text(SEV_CRITICAL, "Arming denied: flight terminated")
            return TEMPORARILY_REJECTED
        if failures and not forced:
            for failure in failures:
                self.sink.text(SEV_CRITICAL, f"Preflight Fail: {failure}")
            self.sink.text(SEV_CRITICAL, "Arming denied: Resolve system health failures first")
            return TEMPORARILY_REJECTED
        before = self.mode
        self.armed = True
        self.armed_at_s = now_s
        self.taken_off_since_arming = False
        self.mode_serial += 1  # re-enter the mode: capture targets where we stand
        self.sink.event(f"armed by {reason}")
        self.sink.text(SEV_INFO, f"Armed by {reason}")
        self._changed(before)
        return ACCEPTED

    def disarm(self, now_s: float, forced: bool, reason: str) -> int:
        """Disarm; in the air only when ``forced``."""
        if not self.armed:
            return ACCEPTED
        if not forced and not self.landed:
            self.sink.text(SEV_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        before = self.mode
        self.armed = False
        if self.failsafe is not FailsafeAction.TERMINATE:
            self.failsafe = None
        if self.user_mode is not FlightMode.TERMINATION:
            self.user_mode = self.mode_after_disarm
        self.sink.event(f"disarmed by {reason}")
        self.sink.text(SEV_INFO, f"Disarmed by {reason}")
        self._changed(before)
        return ACCEPTED

    def set_mode(self, mode: FlightMode, now_s: float, offboard_signal: bool) -> int:
        """A mode change asked for by a command (PX4 user intention)."""
        if self.mode is FlightMode.TERMINATION:
            self._reject_text(now_s, f"Switching to {mode.label} is currently not available")
            return TEMPORARILY_REJECTED
        if self.armed and mode is FlightMode.OFFBOARD and not offboard_signal:
            self._reject_text(now_s, f"Switching to {mode.label} is currently not available")
            return TEMPORARILY_REJECTED
        before = self.mode
        self.user_mode = mode
        if not mode.prevents_arming:
            self.mode_after_disarm = mode
        if self.failsafe is not None and not (
            mode is FlightMode.OFFBOARD and not offboard_signal
        ):
            self.failsafe = None
            self.sink.event("failsafe cleared (mode change)")
        if mode is before:
            self.mode_serial += 1  # asked again: start the mode over (e.g. a new takeoff)
        self._changed(before)
        return ACCEPTED

    # ------------------------------------------------------------------ happenings
    def on_takeoff(self, now_s: float) -> None:
        self.landed = False
        self.taken_off_since_arming = True
        self.sink.event("takeoff")
        self.sink.text(SEV_INFO, "Takeoff detected")
        self._changed(self.mode)

    def on_touchdown(self, now_s: float) -> None:
        self.landed = True
        self.landed_at_s = now_s
        self.sink.event("landed")
        self.sink.text(SEV_INFO, "Landing detected")
        self._changed(self.mode)

    def on_takeoff_complete(self, now_s: float) -> None:
        """Takeoff altitude reached: Hold there (PX4's navigator sets Hold)."""
        before = self.mode
        self.user_mode = FlightMode.AUTO_LOITER
        self.mode_after_disarm = FlightMode.AUTO_LOITER
        self._changed(before)

    def on_crash(self, now_s: float, where_ne: tuple[float, float]) -> None:
        """A collision: stop the motors, lie on the ground, count it."""
        self.crash_count += 1
        n, e = where_ne
        self.sink.event(f"crash #{self.crash_count} at N {n:.2f} m E {e:.2f} m")
        self.sink.text(
            SEV_CRITICAL,
            f"Crash: collision at N {n:.2f} E {e:.2f} m, motors stopped",
        )
        if self.armed:
            self.disarm(now_s, forced=True, reason="crash")
        self.sink.text(SEV_INFO, "Crash: vehicle landed and disarmed; arm to fly on")
        if not self.landed:
            self.landed = True
            self.landed_at_s = now_s
            self.sink.event("landed (crashed)")
        self._changed(self.mode)

    def on_fall_impact(self, now_s: float, speed_m_s: float) -> None:
        """An unpowered vehicle hit the floor."""
        self.landed = True
        self.landed_at_s = now_s
        if speed_m_s > 1.0:
            self.crash_count += 1
            self.sink.event(f"crash #{self.crash_count}: fell to the ground at {speed_m_s:.1f} m/s")
            self.sink.text(SEV_CRITICAL, f"Crash: fell to the ground at {speed_m_s:.1f} m/s")
        else:
            self.sink.event("landed (motors off)")
        self._changed(self.mode)

    def reset_flight(self, armed: bool, landed: bool, mode: FlightMode, now_s: float) -> None:
        """Sim control placed the vehicle: set the state outright (no checks)."""
        before = self.mode
        self.armed = armed
        self.landed = landed
        self.failsafe = None
        self.user_mode = mode
        if not mode.prevents_arming:
            self.mode_after_disarm = mode
        self.armed_at_s = now_s
        self.landed_at_s = now_s
        self.taken_off_since_arming = not landed
        self.mode_serial += 1
        self._changed(before)

    # ------------------------------------------------------------------ periodic checks
    def update(self, now_s: float, offboard_signal: bool, obl_action: int,
               disarm_land_s: float, disarm_preflight_s: float) -> None:
        """Failsafe and auto-disarm timers; call every step."""
        if not self.armed:
            return
        if self.user_mode is FlightMode.OFFBOARD:
            if not offboard_signal and self.failsafe is None:
                self._enter_failsafe(now_s, FailsafeAction.from_param(obl_action))
                if not self.armed:
                    return
            elif offboard_signal and self.failsafe is not None \
                    and self.failsafe is not FailsafeAction.TERMINATE:
                before = self.mode
                self.failsafe = None
                self.sink.event("failsafe cleared: offboard signal back")
                self.sink.text(SEV_INFO, "Failsafe cleared: offboard signal regained")
                self._changed(before)
        if self.taken_off_since_arming:
            if self.landed and disarm_land_s > 0 and now_s >= self.landed_at_s + disarm_land_s:
                self.disarm(now_s, forced=False, reason="landing")
        elif disarm_preflight_s > 0 and now_s >= self.armed_at_s + disarm_preflight_s:
            self.disarm(now_s, forced=True, reason="auto preflight disarming")

    def next_deadline_s(self, disarm_land_s: float, disarm_preflight_s: float) -> float:
        """The next time an auto-disarm timer expires (inf if none runs)."""
        if not self.armed:
            return float("inf")
        if self.taken_off_since_arming:
            if self.landed and disarm_land_s > 0:
                return self.landed_at_s + disarm_land_s
            return float("inf")
        if disarm_preflight_s > 0:
            return self.armed_at_s + disarm_preflight_s
        return float("inf")

    def _enter_failsafe(self, now_s: float, action: FailsafeAction) -> None:
        before = self.mode
        target = action.mode.label if action.mode is not None else action.value
        self.sink.event(f"failsafe: offboard signal lost -> {action.value}")
        self.sink.text(SEV_CRITICAL, f"Failsafe activated: no offboard signal, {target}")
        if action is FailsafeAction.DISARM:
            self.disarm(now_s, forced=True, reason="failsafe")
            return
        self.failsafe = action
        if action is FailsafeAction.TERMINATE:
            self.user_mode = FlightMode.TERMINATION
            self.armed = False
            self.sink.event("flight terminated: motors off")
        self._changed(before)
