"""Batched multicopter dynamics under body velocity / yaw-rate setpoints, with collisions.

Pure step functions over arrays (``step_dynamics``, ``step_with_collisions``) and the
stateful ``BatchedMulticopter`` that wraps them. Frames and units: see ``state``.
Never imports gymnasium, torch, ``autonomy`` or ``training``.
"""

from simvehicle.disturbance import DisturbanceConfig

from .collision import StepResult, contact_point, step_with_collisions
from .config import DynamicsConfig, DynamicsParams
from .dynamics import step_dynamics, substep_count
from .state import SETPOINT_FIELDS, VehicleState, body_to_ned, ned_to_body, wrap_angle
from .vehicle import BatchedMulticopter

__all__ = [
    "SETPOINT_FIELDS",
    "BatchedMulticopter",
    "DisturbanceConfig",
    "DynamicsConfig",
    "DynamicsParams",
    "StepResult",
    "VehicleState",
    "body_to_ned",
    "contact_point",
    "ned_to_body",
    "step_dynamics",
    "step_with_collisions",
    "substep_count",
    "wrap_angle",
]
