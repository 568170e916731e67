"""Vehicle links: one capability-shaped interface (``base``) and two backends: pymavlink
(``pymavlink_link``, the default) and MAVSDK's native binding (``mavsdk_link``)."""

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

BACKENDS = ("pymavlink", "mavsdk")


def open_link(url: str, backend: str = "pymavlink", **kwargs: object) -> VehicleLink:
    """A not yet connected link for ``url`` using ``backend`` ("pymavlink" or "mavsdk");
    ``kwargs`` go to the backend's constructor."""
    if backend == "pymavlink":
        from autonomy.link.pymavlink_link import PymavlinkLink

        return PymavlinkLink(url, **kwargs)  # type: ignore[arg-type]
    if backend == "mavsdk":
        from autonomy.link.mavsdk_link import MavsdkLink

        return MavsdkLink(url, **kwargs)  # type: ignore[arg-type]
    raise ValueError(f"unknown link backend {backend!r}; available: {', '.join(BACKENDS)}")


def check_url(url: str, backend: str = "pymavlink") -> None:
    """Raise ValueError naming the problem when ``url`` is not a connection URL ``backend``
    accepts; nothing is opened."""
    if backend == "pymavlink":
        from autonomy.link.pymavlink_link import parse_url

        parse_url(url)
    elif backend == "mavsdk":
        from autonomy.link.mavsdk_link import check_mavsdk_url

        check_mavsdk_url(url)
    else:
        raise ValueError(f"unknown link backend {backend!r}; available: {', '.join(BACKENDS)}")


__all__ = [
    "BACKENDS", "CommandError", "check_url", "ConnectionTimeoutError", "LinkClosedError", "LinkError",
    "ParamError", "VehicleLink", "VelocityBodySetpoint", "open_link", "px4_mode",
]
