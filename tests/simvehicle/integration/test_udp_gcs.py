"""A ground station on the GCS link (udp 14550 on PX4 SITL), over real UDP.

First pymavlink doing what MAVProxy does when it connects (``udpin`` on the GCS port, wait
for a heartbeat, try MAVLink FTP for ``@PARAM/param.pck``, fall back to
PARAM_REQUEST_LIST, fetch what is missing by index), then MAVProxy itself, headless, driven
through its own commands. What is expected is what PX4 SITL (SIH, PX4-Autopilot
2b79738a84) gave the same clients: 904 parameters with PX4's types (plus the simulator's
three SIM_* ones), the list preceded by _HASH_CHECK, FTP answering FILE_NOT_FOUND for
param.pck and @ROMFS and a directory list of "/" that ends with EOF.
"""

from __future__ import annotations

import os
import queue
import struct
import subprocess
import sys
import threading
import time
from importlib.util import find_spec

import pytest
from pymavlink import mavutil

from simvehicle.autopilot.ftp import Err, Op, Payload
from simvehicle.autopilot.params import default_specs, params_file_text

pytestmark = pytest.mark.timeout(120)

GCS_SYSID, GCS_COMPID = 255, 190


@pytest.fixture
def gcs_sim(sim_factory):
    sim = sim_factory(scenario="open", spawn=("safe",), gcs=True)
    return sim, sim.settings.endpoint.ports.gcs_remote_port


def _connect(port: int):
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSID,
                                   source_component=GCS_COMPID, dialect="common")
    hb = m.wait_heartbeat(timeout=10)
    assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    m.target_system, m.target_component = 1, 1
    return m


class Ftp:
    """A MAVLink FTP client on a mavutil connection (session 0, as PX4 gives)."""

    def __init__(self, m) -> None:
        self.m = m
        self.seq = 0

    def request(self, op: int, data: bytes = b"", offset: int = 0, size: int | None = None,
                until_nak: bool = False, timeout_s: float = 3.0) -> list[Payload]:
        n = len(data) if size is None else size
        raw = Payload(self.seq, 0, op, n, 0, 0, offset, data).encode()
        self.m.mav.file_transfer_protocol_send(0, 1, 1, raw)
        self.seq += 1
        out: list[Payload] = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.m.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.2)
            if msg is None:
                continue
            assert (msg.target_system, msg.target_component) == (GCS_SYSID, GCS_COMPID)
            p = Payload.decode(msg.payload)
            out.append(p)
            if not until_nak or p.opcode == Op.NAK:
                break
        self.seq = (out[-1].seq + 1) if out else self.seq
        return out


def test_pymavlink_gcs_reads_every_parameter_with_px4s_types_and_ftp_answers(gcs_sim):
    sim, port = gcs_sim
    m = _connect(port)
    ftp = Ftp(m)

    # MAVProxy tries FTP first: PX4 has no @PARAM/param.pck, so it is a quick NAK
    t0 = time.monotonic()
    (r,) = ftp.request(Op.OPEN_FILE_RO, b"@PARAM/param.pck?withdefaults=1")
    assert (r.opcode, r.req_opcode, r.data) == (Op.NAK, Op.OPEN_FILE_RO,
                                                 bytes([Err.FILE_NOT_FOUND]))
    assert time.monotonic() - t0 < 1.0

    # then the parameter protocol: every index once, PX4's types and values
    specs = {s.name: s for s in default_specs()}
    t0 = time.monotonic()
    m.param_fetch_all()
    got, first, count = {}, None, None
    while count is None or len(got) < count:
        msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
        assert msg is not None, f"PARAM_VALUE stopped after {len(got)} of {count}"
        if first is None:
            first = msg
            continue
        assert msg.param_index not in got, msg.param_index
        got[msg.param_index] = msg
        count = msg.param_count
    elapsed = time.monotonic() - t0
    assert (first.param_id, first.param_index) == ("_HASH_CHECK", 65535)
    assert count == len(specs) == 907
    assert sorted(got) == list(range(count))  # nothing dropped, no re-request needed
    names = sorted(specs)
    for i, msg in got.items():
        spec = specs[msg.param_id]
        assert names[i] == msg.param_id and msg.param_type == spec.param_type
        if spec.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32:
            assert struct.unpack("<i", struct.pack("<f", msg.param_value))[0] == spec.default
    assert elapsed < 3.0, elapsed

    # FTP as PX4 answers it: a directory list ending in EOF, NAKs for what is missing
    (r,) = ftp.request(Op.LIST_DIRECTORY, b"/")
    assert r.opcode == Op.ACK
    entries = r.data.split(b"\0")[:-1]
    assert entries[:2] == [b"S", b"S"] and entries[2].startswith(b"Fparams.txt\t")
    (r,) = ftp.request(Op.LIST_DIRECTORY, b"/", offset=len(entries))
    assert (r.opcode, r.data) == (Op.NAK, bytes([Err.EOF]))
    (r,) = ftp.request(Op.LIST_DIRECTORY, b"@ROMFS")
    assert (r.opcode, r.data) == (Op.NAK, bytes([Err.FILE_NOT_FOUND]))
    # and a whole file by burst read
    (r,) = ftp.request(Op.OPEN_FILE_RO, b"/params.txt")
    assert r.opcode == Op.ACK and r.session == 0
    size = struct.unpack("<I", r.data)[0]
    burst = ftp.request(Op.BURST_READ_FILE, size=239, until_nak=True)
    assert burst[-1].data == bytes([Err.EOF])
    data = b"".join(p.data for p in burst[:-1])
    assert len(data) == size
    want = sim.call(lambda: params_file_text(sim.endpoint.core.params, 1, 1))
    assert data == want
    (r,) = ftp.request(Op.TERMINATE_SESSION)
    assert r.opcode == Op.ACK
    m.close()


# --------------------------------------------------------------------------- MAVProxy


class MavProxy:
    """MAVProxy headless on the GCS port: commands on stdin, lines from stdout."""

    def __init__(self, port: int) -> None:
        env = dict(os.environ, MAVLINK20="1")
        self.p = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
             "--no-state"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1, env=env)
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self._q.put(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float = 20.0) -> str:
        """The first line from now on that contains ``text``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; it printed:\n"
                             + "\n".join(self.lines[-40:]))

    def send(self, command: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()

    def close(self) -> None:
        if self.p.poll() is None:
            assert self.p.stdin is not None
            self.p.stdin.close()  # end of input: MAVProxy exits
            try:
                self.p.wait(5.0)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5.0)


@pytest.mark.skipif(find_spec("MAVProxy") is None,
                    reason="MAVProxy (test extra) is not installed")
def test_mavproxy_loads_every_parameter_sets_them_and_shows_mode_changes(gcs_sim):
    sim, port = gcs_sim
    mp = MavProxy(port)
    try:
        mp.wait_for("Detected vehicle 1:1")
        mp.wait_for("Mode LOITER")  # PX4's Hold, as MAVProxy names it
        # its param module tries FTP (param.pck: FILE_NOT_FOUND), then PARAM_REQUEST_LIST
        mp.wait_for("Received 907 parameters")
        mp.send("param status")
        assert mp.wait_for("params").split()[-2] == "907/907"
        mp.send("param show MPC_XY_VEL_MAX")
        assert mp.wait_for("MPC_XY_VEL_MAX").split()[-1] == "12.0"
        mp.send("param show SYS_AUTOSTART")  # a read-only PX4 parameter, PX4's INT32 value
        assert mp.wait_for("SYS_AUTOSTART").split()[-1] == "10040"
        # an INT32 set (MAVProxy sends it bytewise with PX4's type), applied by the vehicle
        mp.send("param set COM_OBL_RC_ACT 4")
        deadline = time.monotonic() + 5.0
        while sim.call(lambda: sim.endpoint.core.params.get("COM_OBL_RC_ACT")) != 4:
            assert time.monotonic() < deadline, "COM_OBL_RC_ACT was not set"
            time.sleep(0.05)
        # a read-only one: answered with the unchanged value, and MAVProxy says so
        mp.send("param set SYS_AUTOSTART 1")
        mp.wait_for("SYS_AUTOSTART is not simulated")
        mp.wait_for("Failed to set SYS_AUTOSTART")
        # mode changes: MAVProxy 1.8.75's `mode NAME` passes pymavlink's PX4 mode tuple as
        # a float and fails before sending anything (against PX4 SITL too), so the mode is
        # set with its COMMAND_LONG command; MAVProxy shows the vehicle's new mode
        mp.send("long DO_SET_MODE 1 3 0")
        mp.wait_for("DO_SET_MODE: ACCEPTED")
        mp.wait_for("Mode POSCTL")
        mp.send("long DO_SET_MODE 1 4 3")
        mp.wait_for("Mode LOITER")
        mp.send("ftp list /")
        assert mp.wait_for("params.txt").split()[0] == "params.txt"
        mp.wait_for("Total size")
    finally:
        mp.close()
    assert not any("Traceback" in line for line in mp.lines), "\n".join(mp.lines)
