"""The bundled default policy (``uavnav eval default``, ``uavnav demo``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def default_bundle_path() -> Path:
    """Directory of the bundled default policy bundle."""
    return Path(str(resources.files("training.bundled").joinpath("default")))
