"""What the vehicle saw and decided, in Foxglove's schemas: MCAP recordings and a live view.

:class:`Recorder` (``autonomy.recording.recorder``) listens to the runtime's flight-log
records; :func:`record_flight_log` converts a ``flight.jsonl`` afterwards; frames, topics and
units: :mod:`autonomy.recording.messages` and docs/recording.md. Importing this package
loads the Foxglove SDK (``foxglove-sdk``).
"""

from autonomy.recording.recorder import (
    ESTIMATE_SCHEMA,
    SETPOINT_SCHEMA,
    Recorder,
    RecorderConfig,
    record_flight_log,
)

__all__ = ["ESTIMATE_SCHEMA", "SETPOINT_SCHEMA", "Recorder", "RecorderConfig",
           "record_flight_log"]
