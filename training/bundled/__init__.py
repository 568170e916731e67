"""The bundled policies: ``default`` (the paper-room reproduction; ``uavnav eval default``,
``uavnav demo``), ``building`` (the local controller for the navigation layer, trained by
the ``building`` preset) and ``holonomic`` (the multicopter's local controller, trained by
the ``holonomic`` preset: body-frame velocities in 16 directions up to 2 m/s)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def default_bundle_path() -> Path:
    """Directory of the bundled default policy bundle."""
    return Path(str(resources.files("training.bundled").joinpath("default")))


BUNDLED = ("default", "building", "holonomic")


def bundled_path(name: str) -> Path:
    """Directory of the bundled policy ``name`` (one of :data:`BUNDLED`)."""
    if name not in BUNDLED:
        raise ValueError(f"no bundled policy {name!r}; bundled are {BUNDLED}")
    return Path(str(resources.files("training.bundled").joinpath(name)))
