"""`systemd-analyze verify` accepts deploy/uavnav-runtime.service, with no diagnostics.

The unit is verified inside a scratch root (``--root``) holding the distribution's unit
files and an executable at the unit's ExecStart path, as on a companion after install.sh:
verify checks that ExecStart exists. systemd-analyze exits 0 even for unknown keys or
unparsable values (it only warns), so any output mentioning the unit fails the test; a
broken copy of the unit shows the check can fail.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from tests.deploy.conftest import REPO

UNIT = REPO / "deploy" / "uavnav-runtime.service"
SYSTEM_UNITS = Path("/usr/lib/systemd/system")


def _exec_start(text: str) -> str:
    line = next(x for x in text.splitlines() if x.startswith("ExecStart="))
    return line.split("=", 1)[1].split()[0]


@pytest.fixture()
def scratch_root(tmp_path: Path) -> Path:
    if shutil.which("systemd-analyze") is None:
        pytest.fail("systemd-analyze is missing: apt-get install systemd (`make test` does as root)")
    root = tmp_path / "root"
    shutil.copytree(SYSTEM_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    exe = root / _exec_start(UNIT.read_text()).lstrip("/")
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    (root / "etc/systemd/system").mkdir(parents=True)
    return root


def _verify(root: Path, text: str, name: str = "uavnav-runtime.service") -> tuple[int, str]:
    path = root / "etc/systemd/system" / name
    path.write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", f"--root={root}", str(path)],
                       capture_output=True, text=True, timeout=60)
    return r.returncode, r.stdout + r.stderr


def test_unit_verifies_cleanly(scratch_root):
    rc, out = _verify(scratch_root, UNIT.read_text())
    assert rc == 0, out
    assert out.strip() == "", out


@pytest.mark.parametrize("mutate, expect", [
    (lambda t: t.replace("Restart=on-failure", "Restart=sometimes"), "restart specifier"),
    (lambda t: t.replace("NoNewPrivileges=yes", "NoNewPrivileges=yes\nNoNewPrivilege=yes"),
     "Unknown key"),
    (lambda t: t.replace("/opt/uavnav/venv/bin/uavnav", "/opt/uavnav/missing"),
     "not executable"),
])
def test_broken_unit_is_reported(scratch_root, mutate, expect):
    rc, out = _verify(scratch_root, mutate(UNIT.read_text()), "broken.service")
    assert expect in out, out


def test_unit_policy():
    """What the issue asks of the unit, read from the file itself."""
    keys: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            keys.setdefault(k, []).append(v)
    assert keys["Restart"] == ["on-failure"] and keys["RestartSec"] == ["5s"]
    assert keys["StartLimitBurst"] == ["5"]
    assert keys["User"] == ["uavnav"] and keys["User"] != ["root"]
    assert keys["NoNewPrivileges"] == ["yes"] and keys["ProtectSystem"] == ["strict"]
    assert keys["CapabilityBoundingSet"] == [""]
    assert keys["StandardOutput"] == ["journal"] and keys["StandardError"] == ["journal"]
    # a stop is Ctrl-C for the runtime (Hold, then Land); a refused bundle is not retried
    assert keys["KillSignal"] == ["SIGINT"]
    assert set(keys["RestartPreventExitStatus"][0].split()) == {"1", "2", "130"}
    assert "--config /etc/uavnav/runtime.toml" in keys["ExecStart"][0]
