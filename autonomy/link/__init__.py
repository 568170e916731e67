"""Vehicle links: one capability-shaped interface (``base``), a pymavlink backend."""

from autonomy.link.base import (
    CommandError,
    ConnectionTimeoutError,
    LinkClosedError,
    LinkError,
    ParamError,
    VehicleLink,
    VelocityBodySetpoint,
    px4_mode,
)

BACKENDS = ("pymavlink",)


def open_link(url: str, backend: str = "pymavlink", **kwargs: object) -> VehicleLink:
    """A not yet connected link for ``url`` using ``backend`` (only "pymavlink" for now)."""
    if backend == "pymavlink":
        from autonomy.link.pymavlink_link import PymavlinkLink

        return PymavlinkLink(url, **kwargs)  # type: ignore[arg-type]
    raise ValueError(f"unknown link backend {backend!r}; available: {', '.join(BACKENDS)}")


__all__ = [
    "BACKENDS", "CommandError", "ConnectionTimeoutError", "LinkClosedError", "LinkError",
    "ParamError", "VehicleLink", "VelocityBodySetpoint", "open_link", "px4_mode",
]
