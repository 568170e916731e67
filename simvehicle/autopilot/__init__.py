"""PX4-like autopilot core for the simulated multicopter (sans-I/O, explicit time).

:class:`Autopilot` takes decoded MAVLink messages and returns the messages to send; the
UDP transport lives in :mod:`simvehicle.endpoint`. Protocol reference: docs/mavlink.md.

Modules: ``modes`` (PX4 mode encoding), ``params`` (parameter table and protocol),
``commands`` (command normalisation, retries, acks), ``offboard`` (setpoints, proof of
life), ``control`` / ``navigator`` (what each mode flies), ``commander`` (arming, modes,
failsafes), ``flight`` (physics stepping, landing and crash detection), ``estimate``
(the reported estimate's PX4-like error), ``streams``
(rates), ``telemetry`` (message builders), ``reports`` (snapshots -> stream messages),
``simcontrol`` (MAV_CMD_USER_1..5), ``config`` (AutopilotConfig), ``core`` (Autopilot).
"""

from simvehicle.autopilot.core import LINK_API, LINK_GCS, Autopilot, AutopilotConfig, Counters
from simvehicle.autopilot.estimate import EstimateErrorConfig
from simvehicle.autopilot.modes import FlightMode, LandedState

__all__ = [
    "LINK_API",
    "LINK_GCS",
    "Autopilot",
    "AutopilotConfig",
    "Counters",
    "EstimateErrorConfig",
    "FlightMode",
    "LandedState",
]
