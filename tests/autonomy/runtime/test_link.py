"""pymavlink link: URL parsing, parameters and command results against the simulator."""

from __future__ import annotations

import asyncio

import pytest

from autonomy.link import CommandError, ConnectionTimeoutError, LinkError, open_link
from autonomy.link.pymavlink_link import LinkUrl, PymavlinkLink, parse_url

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("url, word", [
    ("localhost:14540", "SCHEME://ADDRESS"),
    ("tcp://127.0.0.1:5760", "not supported"),
    ("udpin://0.0.0.0", "HOST:PORT"),
    ("udpout://1.2.3.4:99999", "outside 1..65535"),
    ("udpout://1.2.3.4:0", "outside 1..65535"),
    ("serial:///dev/ttyACM0:fast", "not a number"),
])
def test_bad_urls_are_refused_with_a_clear_message(url, word):
    with pytest.raises(ValueError, match=word):
        parse_url(url)


def test_url_forms():
    assert parse_url("udpin://0.0.0.0:14540") == LinkUrl("udpin", "0.0.0.0", 14540)
    assert parse_url("serial:///dev/ttyACM0:921600") == LinkUrl("serial", "/dev/ttyACM0", 921600)
    with pytest.raises(ValueError, match="backend"):
        open_link("udpin://0.0.0.0:14540", backend="nope")


def test_connect_times_out_without_vehicle():
    async def main():
        link = PymavlinkLink("udpin://127.0.0.1:0")
        await link.connect(0.3)

    with pytest.raises(ConnectionTimeoutError, match="no autopilot heartbeat"):
        asyncio.run(main())


def test_serial_without_pyserial_or_device_is_a_link_error():
    async def main():
        await PymavlinkLink("serial:///dev/does-not-exist:57600").connect(0.3)

    with pytest.raises(LinkError, match="serial"):
        asyncio.run(main())


def test_params_and_command_results(sim_vehicle):
    async def main():
        link = PymavlinkLink(sim_vehicle.url)
        await link.connect(15.0)
        try:
            before = await link.get_param("MIS_TAKEOFF_ALT")
            after = await link.set_param("MIS_TAKEOFF_ALT", 3.0)
            again = await link.get_param("MIS_TAKEOFF_ALT")
            with pytest.raises(CommandError) as err:
                await link.command_long(31999, what="unknown command")
            return before, after, again, err.value
        finally:
            await link.close()

    before, after, again, err = asyncio.run(main())
    assert before == pytest.approx(2.5) and after == again == pytest.approx(3.0)
    assert err.result == 3 and "UNSUPPORTED" in str(err)
