"""The viewer layout for the recorder's channels: a Foxglove / Lichtblick layout JSON.

``python -m autonomy.recording.layout > docs/recording-layout.json`` writes the file shipped in
docs/ (a test checks the two agree). The layout is the classic one both apps import
(``configById`` panels, ``layout`` as the split tree): a 3D panel in the ``map`` frame
following the vehicle from above (online map, scan, plan, vehicle, shield labels, layout), a
plot of the speed asked and sent and of the scan's nearest range, and the flight's events and
shield interventions as log panels.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from autonomy.recording.messages import (
    FRAME_BODY,
    FRAME_FOLLOW,
    FRAME_MAP,
    FRAME_NED,
    OCCUPANCY_FREE,
    OCCUPANCY_OCCUPIED,
)

THREE_D = "3D!uavnav"
PLOT = "Plot!uavnav-speed"
EVENTS = "RosOut!uavnav-events"
SHIELD = "RosOut!uavnav-shield"


def _series(path: str, label: str, color: str) -> dict[str, Any]:
    return {"value": path, "label": label, "enabled": True, "color": color,
            "timestampMethod": "receiveTime"}


def layout() -> dict[str, Any]:
    """The layout as a dict (see the module docstring)."""
    three_d = {
        "cameraState": {"perspective": False, "distance": 35.0, "phi": 0.0, "thetaOffset": 0.0,
                        "target": [0, 0, 0], "targetOffset": [0, 0, 0],
                        "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.5,
                        "far": 5000},
        # the display frame follows the vehicle with the map's axes (top view, north up):
        # following base_link would turn the view with the body, and FRD's z points down
        "followTf": FRAME_FOLLOW,
        "followMode": "follow-position",
        "scene": {"backgroundColor": "#1e1e24", "labelScaleFactor": 1,
                  "transforms": {"showLabel": False}},
        "transforms": {f"frame:{f}": {"visible": False}
                       for f in (FRAME_MAP, FRAME_NED, FRAME_BODY, FRAME_FOLLOW)},
        "topics": {
            "/map": {"visible": True, "colorField": "occupancy", "colorMode": "gradient",
                     "gradient": ["#ffffffff", "#000000ff"], "minValue": OCCUPANCY_FREE,
                     "maxValue": OCCUPANCY_OCCUPIED, "frameLocked": True},
            # a flat colour needs a colour field too, else the viewer picks a colour map
            "/scan": {"visible": True, "pointSize": 5, "colorField": "range",
                      "colorMode": "flat", "flatColor": "#ff3030ff", "decayTime": 0},
            "/plan": {"visible": True}, "/vehicle": {"visible": True},
            "/shield/markers": {"visible": True}, "/layout": {"visible": True},
        },
        "layers": {"grid": {"layerId": "foxglove.Grid", "visible": False}},
        "publish": {"type": "point", "poseTopic": "/move_base_simple/goal",
                    "pointTopic": "/clicked_point", "poseEstimateTopic": "/initialpose"},
    }
    plot = {
        "paths": [_series("/setpoint.speed_asked_m_s", "speed asked (m/s)", "#4e98e2"),
                  _series("/setpoint.speed_sent_m_s", "speed sent (m/s)", "#f5774d"),
                  _series("/setpoint.clearance_m", "nearest range (m)", "#61cf5d")],
        "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
        "legendDisplay": "floating", "isSynced": True, "xAxisVal": "timestamp",
        "followingViewWidth": 60, "sidebarDimension": 240,
    }
    return {
        "configById": {
            THREE_D: three_d,
            PLOT: plot,
            EVENTS: {"topicToRender": "/events", "searchTerms": [], "minLogLevel": 1},
            SHIELD: {"topicToRender": "/shield", "searchTerms": [], "minLogLevel": 1},
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "first": THREE_D,
            "second": {"first": PLOT,
                       "second": {"first": SHIELD, "second": EVENTS, "direction": "row"},
                       "direction": "column", "splitPercentage": 55},
            "direction": "row", "splitPercentage": 62,
        },
    }


def layout_json() -> str:
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())
