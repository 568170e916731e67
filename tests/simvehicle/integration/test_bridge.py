"""Bridge mode over real UDP: a virtual room around another autopilot.

The "other autopilot" is the simulator itself flying an empty room; the bridge follows it
and publishes paper-room's range data (component 196) to a pymavlink runtime, and reports a
virtual collision with paper-room's central block that the followed vehicle never sees.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle import lidar
from simvehicle.bridge import MAV_COMP_ID_OBSTACLE_AVOIDANCE, parse_udp_url
from simvehicle.sim_cli import SimSettings
from simvehicle.world import load_scenario

from .conftest import free_udp_base, make_settings
from .mavclient import Client

pytestmark = pytest.mark.timeout(90)

ORIGIN = (10.0, 12.0)  # the followed vehicle's (3, 3) start lies at (13, 15) in the room


def _bridge(sim_factory, vehicle, *, proxy: bool):
    runtime_port = free_udp_base(1)
    follow = f"udpin://127.0.0.1:{vehicle.api_port()}"
    settings = make_settings(
        scenario="paper-room",
        bridge_url=follow,
        bridge_publish_url=f"udpout://127.0.0.1:{runtime_port}",
        bridge_origin=(ORIGIN[0], ORIGIN[1], 0.0),
        bridge_proxy=proxy,
    )
    return sim_factory(settings=settings), runtime_port


def test_bridge_publishes_the_virtual_room_and_reports_virtual_collisions(sim_factory):
    vehicle = sim_factory(speed_factor=2.0)  # empty-room
    bridge, port = _bridge(sim_factory, vehicle, proxy=True)
    c = Client(port)
    try:
        c.connect()  # the autopilot's heartbeat, forwarded by the proxy
        c.wait("HEARTBEAT", lambda m: m.get_srcComponent() == MAV_COMP_ID_OBSTACLE_AVOIDANCE
               and m.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)

        def from_bridge(m):
            return (m.get_srcSystem(), m.get_srcComponent()) == (1, MAV_COMP_ID_OBSTACLE_AVOIDANCE)

        od = c.wait("OBSTACLE_DISTANCE", from_bridge)
        pos = c.local_position()
        att = c.attitude()
        cfg = lidar.LidarConfig(rays_per_beam=SimSettings().lidar_rays_per_beam)
        room = load_scenario("paper-room")
        ranges = lidar.cast(room.geometry, np.array([[pos.x + ORIGIN[0], pos.y + ORIGIN[1]]]),
                            np.array([att.yaw]), cfg)
        want = lidar.to_obstacle_distance(ranges, cfg).distances_cm[0].astype(int)
        got = np.array(od.distances)
        assert np.max(np.abs(got - want)) <= 1, (got, want)
        assert got[0] < 100  # the block is 0.5 m ahead of the nose
        ds = c.wait("DISTANCE_SENSOR", lambda m: from_bridge(m) and m.orientation == 0)
        assert ds.current_distance == pytest.approx(got[0], abs=1)

        # Fly north into the (virtual) central block.
        c.take_off()
        c.start_offboard(forward_m_s=1.0)
        c.wait("STATUSTEXT", lambda m: from_bridge(m) and "Virtual collision" in m.text,
               timeout_s=5.0)
        assert bridge.call(lambda: bridge.endpoint.collision_count) == 1
        assert any("virtual collision 1" in line for line in bridge.event_lines())
        # The followed vehicle itself flies on in its empty room.
        assert vehicle.call(lambda: vehicle.endpoint.core.crash_count) == 0
        assert vehicle.call(lambda: vehicle.endpoint.core.armed) is True
        assert bridge.call(lambda: bridge.endpoint.stats.relayed_to_autopilot) > 10
    finally:
        c.close()


def test_without_proxy_the_bridge_relays_runtime_datagrams_to_the_autopilot(sim_factory):
    vehicle = sim_factory(speed_factor=2.0)
    bridge, port = _bridge(sim_factory, vehicle, proxy=False)
    c = Client(port)
    try:
        hb = c.wait("HEARTBEAT", timeout_s=5.0)
        assert hb.get_srcComponent() == MAV_COMP_ID_OBSTACLE_AVOIDANCE
        c.target_system = 1
        c.mav.command_long_send(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                1, 0, 0, 0, 0, 0, 0)
        c.pump(1.0, until=lambda: vehicle.call(lambda: vehicle.endpoint.core.armed))
        assert vehicle.call(lambda: vehicle.endpoint.core.armed) is True
        # Only the bridge's own messages reach the runtime in this mode.
        assert {comp for _sys, comp in c.by_component} == {MAV_COMP_ID_OBSTACLE_AVOIDANCE}
        assert c.counts["OBSTACLE_DISTANCE"] > 0
    finally:
        c.close()


@pytest.mark.parametrize("url", ["udp://:14540", "udpin://0.0.0.0", "tcp://1.2.3.4:5",
                                 "udpout://:14540", "udpin://0.0.0.0:99999"])
def test_bad_bridge_urls_are_refused_with_an_example(url):
    with pytest.raises(ValueError, match=r"bridge URL .*(udpin|udpout)://\S+:\d+"):
        parse_udp_url(url)


def test_bridge_urls_parse():
    assert parse_udp_url("udpin://0.0.0.0:14030") == ("in", "0.0.0.0", 14030)
    assert parse_udp_url("udpout:127.0.0.1:14540") == ("out", "127.0.0.1", 14540)
