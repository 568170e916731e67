"""``uavnav sim --view [PORT]``: the simulator's truth in the live view (Foxglove WebSocket).

Serves, for the first vehicle (instance 0), the channels of the runtime's recorder that the
simulator knows, with the same names, schemas and frames (docs/recording.md), so the same
viewer layout shows either: ``/tf`` (``map`` -> ``local_ned`` -> ``base_link`` at the TRUE
pose, in the room frame, and ``map`` -> ``vehicle_enu``, the vehicle with the map's axes), ``/scan`` (each OBSTACLE_DISTANCE the vehicle sends, as a
LaserScan in ``base_link``), ``/vehicle`` (the vehicle's disc), ``/layout`` (the room's walls
and obstacles, every 5 s) and ``/events`` (the simulator's event lines). Stamps: the
vehicle's clock (``time_boot_ms``).

Frames: ``map`` ENU (x east, y north, z up); ``local_ned`` x north, y east, z down (the
room frame; the runtime's local frame is the same for rooms whose local origin is their
corner); ``base_link`` FRD, yaw about the down axis (clockwise from north). Planar: z = 0.
Runs on the simulator's event loop: each message is logged as the scan leaves (the SDK
queues it per client and drops the oldest for a slow one).
"""

from __future__ import annotations

import math
from typing import Any

LAYOUT_PERIOD_S = 5.0
UNKNOWN_CM = 65535


class SimView:
    """The live view of one simulated vehicle (``endpoint``: a VehicleEndpoint)."""

    def __init__(self, endpoint: Any, port: int, host: str = "127.0.0.1") -> None:
        import foxglove
        from foxglove import channels as ch

        self.endpoint = endpoint
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="uavnav sim", host=host, port=int(port),
                                                 context=self._ctx)
        except Exception as exc:  # the SDK raises its own error type for a busy port
            raise ValueError(f"cannot serve the live view on {host}:{port}: {exc}; pick "
                             "another port (--view PORT)") from None
        c = self._ctx
        self._tf = ch.FrameTransformsChannel("/tf", context=c)
        self._scan = ch.LaserScanChannel("/scan", context=c)
        self._vehicle = ch.SceneUpdateChannel("/vehicle", context=c)
        self._layout = ch.SceneUpdateChannel("/layout", context=c)
        self._events = ch.LogChannel("/events", context=c)
        self._layout_sent_s = -math.inf
        self.scans = 0
        self.host = host

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self._server.port}"

    def close(self) -> None:
        self._server.stop()

    def event(self, t_s: float, line: str) -> None:
        from foxglove.messages import Log, LogLevel

        self._events.log(Log(timestamp=_stamp(t_s), level=LogLevel.Info, message=line,
                             name="uavnav sim"), log_time=_ns(t_s))

    def sent(self, msgs: list[tuple[str | None, Any]]) -> None:
        """The endpoint's outgoing messages: each OBSTACLE_DISTANCE becomes a scan and the
        vehicle's true pose at that moment."""
        for _, msg in msgs:
            if msg.get_type() == "OBSTACLE_DISTANCE":
                self._on_scan(msg)

    def _on_scan(self, msg: Any) -> None:
        from foxglove.messages import (
            Color,
            CylinderPrimitive,
            FrameTransform,
            FrameTransforms,
            LaserScan,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Vector3,
        )

        core = self.endpoint.core
        t = core.time_s
        ts, ns = _stamp(t), _ns(t)
        n, e, _ = core.position
        yaw = core.yaw_rad
        s = math.sqrt(0.5)
        self._tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id="map", child_frame_id="local_ned",
                           translation=Vector3(x=0, y=0, z=0),
                           rotation=Quaternion(x=s, y=s, z=0, w=0)),
            FrameTransform(timestamp=ts, parent_frame_id="local_ned", child_frame_id="base_link",
                           translation=Vector3(x=float(n), y=float(e), z=0.0),
                           rotation=Quaternion(x=0, y=0, z=math.sin(yaw / 2),
                                               w=math.cos(yaw / 2))),
            FrameTransform(timestamp=ts, parent_frame_id="map", child_frame_id="vehicle_enu",
                           translation=Vector3(x=float(e), y=float(n), z=0.0),
                           rotation=Quaternion(x=0, y=0, z=0, w=1))]), log_time=ns)
        inc = float(getattr(msg, "increment_f", 0.0) or msg.increment)
        ranges = []
        for d in msg.distances:
            ranges.append(math.nan if d == UNKNOWN_CM else
                          math.inf if d > msg.max_distance else d / 100.0)
        start = math.radians(float(msg.angle_offset))
        identity = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(w=1.0))
        self._scan.log(LaserScan(timestamp=ts, frame_id="base_link", pose=identity,
                                 start_angle=start,
                                 end_angle=start + math.radians(inc) * (len(ranges) - 1),
                                 ranges=ranges), log_time=ns)
        r = float(core.scenario.vehicle_radius_m)
        self._vehicle.log(SceneUpdate(entities=[SceneEntity(
            timestamp=ts, frame_id="base_link", id="vehicle",
            cylinders=[CylinderPrimitive(pose=identity, size=Vector3(x=2 * r, y=2 * r, z=0.1),
                                         bottom_scale=1, top_scale=1,
                                         color=Color(r=0.9, g=0.9, b=0.2, a=0.8))])]),
            log_time=ns)
        self.scans += 1
        if t - self._layout_sent_s >= LAYOUT_PERIOD_S:
            self._layout_sent_s = t
            self._layout.log(_layout(core.scenario, ts), log_time=ns)


def _ns(t_s: float) -> int:
    return int(round(max(t_s, 0.0) * 1e9))


def _stamp(t_s: float):
    from foxglove.messages import Timestamp

    ns = _ns(t_s)
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _layout(scenario: Any, ts: Any):
    """The room (outline, boxes, cylinders) in ``local_ned``, as the runtime's ``/layout``."""
    from foxglove.messages import (
        Color,
        CubePrimitive,
        CylinderPrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Vector3,
    )

    grey = Color(r=0.55, g=0.55, b=0.6, a=0.9)

    def pose(n: float, e: float, yaw: float = 0.0) -> Pose:
        return Pose(position=Vector3(x=float(n), y=float(e), z=0.0),
                    orientation=Quaternion(x=0, y=0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    cubes = [CubePrimitive(pose=pose(b.center_n_m, b.center_e_m, b.yaw_rad),
                           size=Vector3(x=b.size_n_m, y=b.size_e_m, z=1.0), color=grey)
             for b in scenario.boxes]
    cylinders = [CylinderPrimitive(pose=pose(c.center_n_m, c.center_e_m),
                                   size=Vector3(x=2 * c.radius_m, y=2 * c.radius_m, z=1.0),
                                   bottom_scale=1, top_scale=1, color=grey)
                 for c in scenario.cylinders]
    n, e = scenario.size_n_m, scenario.size_e_m
    outline = LinePrimitive(type=LinePrimitiveLineType.LineLoop, thickness=0.1, color=grey,
                            points=[Point3(x=a, y=b, z=0.0)
                                    for a, b in ((0, 0), (n, 0), (n, e), (0, e))])
    return SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id="local_ned", id="layout",
                                             cubes=cubes, cylinders=cylinders, lines=[outline])])
