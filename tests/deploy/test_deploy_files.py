"""The deploy/ files agree with each other and with the runtime."""

from __future__ import annotations

import re
import subprocess
import sys

from autonomy.config_file import load_fly_config
from tests.deploy.conftest import REPO

DEPLOY = REPO / "deploy"


def _router_sections() -> dict[str, dict[str, str]]:
    """deploy/mavlink-router.conf as {section: {key: value}} (keys lower-cased)."""
    sections: dict[str, dict[str, str]] = {}
    current = None
    for n, line in enumerate((DEPLOY / "mavlink-router.conf").read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith("["):
            assert re.fullmatch(r"\[[A-Za-z]+( [A-Za-z0-9_-]+)?\]", s), f"line {n}: {s}"
            current = s[1:-1]
            sections[current] = {}
            continue
        key, sep, value = s.partition("=")
        assert sep and current is not None, f"line {n}: not key = value: {s}"
        assert "#" not in value, f"line {n}: mavlink-router allows no end-of-line comments"
        sections[current][key.strip().lower()] = value.strip()
    return sections


def test_router_feeds_the_port_the_example_config_listens_on():
    router = _router_sections()
    cfg = load_fly_config(DEPLOY / "runtime.example.toml")
    host, port = re.fullmatch(r"udpin://([\d.]+):(\d+)", cfg.connect).groups()
    uavnav = router["UdpEndpoint uavnav"]
    assert uavnav["mode"].lower() == "normal"  # the router sends, the runtime binds
    assert (uavnav["address"], uavnav["port"]) == (host, port)
    uart = router["UartEndpoint fcu"]
    assert uart["device"].startswith("/dev/") and uart["baud"] == "921600"
    assert router["UdpEndpoint gcs"]["mode"].lower() == "server"


def test_install_script_parses_and_explains_itself(tmp_path):
    script = DEPLOY / "install.sh"
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
    r = subprocess.run(["bash", str(script), "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--bundle DIR" in r.stdout and "--root DIR" in r.stdout
    r = subprocess.run(["bash", str(script), "--frobnicate"], capture_output=True, text=True)
    assert r.returncode == 1 and "unknown option --frobnicate" in r.stderr
    # a bundle that is not an export is refused before anything is installed
    r = subprocess.run(["bash", str(script), "--root", str(tmp_path / "root"), "--no-user",
                        "--no-systemd", "--python", sys.executable,
                        "--bundle", str(REPO / "training" / "bundled" / "default")],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "has no SHA256SUMS" in r.stderr
    assert not (tmp_path / "root" / "opt").exists()


def test_install_script_refuses_a_corrupted_bundle(tmp_path, exported_default):
    import shutil

    bundle = tmp_path / "b"
    shutil.copytree(exported_default, bundle)
    with (bundle / "model.onnx").open("ab") as f:
        f.write(b"\0")
    r = subprocess.run(["bash", str(DEPLOY / "install.sh"), "--root", str(tmp_path / "root"),
                        "--no-user", "--no-systemd", "--python", sys.executable,
                        "--bundle", str(bundle)], capture_output=True, text=True)
    assert r.returncode == 1 and "do not match SHA256SUMS" in r.stderr
    assert "model.onnx: FAILED" in r.stdout + r.stderr
