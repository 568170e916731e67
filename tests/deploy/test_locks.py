"""The dependency locks (deploy/locks): they agree with pyproject.toml, carry hashes and no
local paths, the checker catches a lock that drifted, and this environment is exactly the
lock (skipped only under `make test-latest`, which tests the unlocked newest releases)."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.deploy.conftest import REPO

LOCKS = REPO / "deploy" / "locks"


def _load_check():
    spec = importlib.util.spec_from_file_location("uavnav_lock_check", LOCKS / "check.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look the module up
    spec.loader.exec_module(mod)
    return mod


check = _load_check()


def test_committed_locks_agree_with_pyproject():
    assert check.check_pyproject() == []
    r = subprocess.run([sys.executable, str(LOCKS / "check.py"), "pyproject"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "locks agree" in r.stdout, r.stdout + r.stderr


def test_locks_pin_the_tested_stack():
    full = {p.name: p for p in check.read_lock(LOCKS / "uavnav.txt")}
    # The CPU build of torch, and a Ray whose local start-up is tested (test_rllib.py).
    assert full["torch"].version == "2.13.0+cpu"
    assert full["ray"].version.startswith("2.")
    for heavy in ("torch", "ray", "stable-baselines3", "gymnasium", "mavsdk"):
        assert heavy in full
    assert not any(name.startswith("nvidia-") for name in full)  # no CUDA wheels
    demo = {p.name for p in check.read_lock(LOCKS / "demo.txt")}
    assert {"numpy", "pymavlink", "filterpy", "matplotlib"} <= demo
    assert not demo & {"torch", "ray", "stable-baselines3", "gymnasium", "onnxruntime"}
    comp = check.read_lock(LOCKS / "companion.txt")
    names = {p.name for p in comp}
    assert {"onnxruntime", "pyserial", "numpy", "pymavlink"} <= names
    assert "torch" not in names
    # Resolved for every platform and Python >= 3.11: on a Raspberry Pi (aarch64) with the
    # Python of Debian 12 or 13, each package the companion needs has exactly one pin.
    for python in ("3.11.2", "3.13.5"):
        env = {"python_full_version": python, "python_version": python[:4],
               "platform_machine": "aarch64", "sys_platform": "linux",
               "platform_system": "Linux", "implementation_name": "cpython",
               "platform_python_implementation": "CPython", "os_name": "posix"}
        for name in ("onnxruntime", "numpy", "scipy", "pymavlink", "pyserial", "filterpy"):
            assert sum(p.name == name and p.applies(env) for p in comp) == 1, (name, python)


def _copy_locks(tmp_path: Path) -> tuple[Path, Path]:
    locks = tmp_path / "locks"
    shutil.copytree(LOCKS, locks, ignore=shutil.ignore_patterns("__pycache__"))
    pyproject = tmp_path / "pyproject.toml"
    shutil.copy2(REPO / "pyproject.toml", pyproject)
    return locks, pyproject


def test_checker_catches_a_pyproject_change_without_relock(tmp_path):
    locks, pyproject = _copy_locks(tmp_path)
    text = pyproject.read_text()
    assert '"pymavlink>=2.4.40,<3"' in text
    pyproject.write_text(text.replace('"pymavlink>=2.4.40,<3"', '"pymavlink>=2.4.60,<3"')
                         .replace('"pytest>=8",', '"pytest>=8",\n    "tomli-w>=1",'))
    problems = check.check_pyproject(pyproject, locks)
    assert any("pymavlink==2.4.50" in p and "make lock" in p for p in problems), problems
    assert any("tomli-w" in p and "does not pin it" in p for p in problems), problems


def test_checker_catches_missing_hashes_paths_and_a_demo_lock_that_drifted(tmp_path):
    locks, pyproject = _copy_locks(tmp_path)
    demo = (locks / "demo.txt").read_text()
    version = next(p.version for p in check.read_lock(locks / "demo.txt") if p.name == "numpy")
    (locks / "demo.txt").write_text("--find-links file:///somewhere\n"
                                    + demo.replace(f"numpy=={version}", "numpy==1.26.4"))
    lines = (locks / "companion.txt").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if "--hash=" in line)
    end = next(i for i in range(first, len(lines)) if "--hash=" not in lines[i])
    pin = lines[first - 1].split("==")[0]
    lines[first - 1] = lines[first - 1].rstrip(" \\")
    del lines[first:end]  # the first pin has lost its hashes
    (locks / "companion.txt").write_text("\n".join(lines) + "\n")
    problems = check.check_pyproject(pyproject, locks)
    joined = "\n".join(problems)
    assert "demo.txt" in joined and "--find-links" in joined
    assert "numpy==1.26.4 but uavnav.txt has numpy==" in joined
    assert f"{pin}==" in joined and "has no --hash" in joined


def test_unreadable_lock_is_refused_with_file_and_line(tmp_path):
    bad = tmp_path / "x.txt"
    bad.write_text("numpy==2.0 \\\n    --hash=sha256:00\nnumpy>=2\n")
    with pytest.raises(check.LockError, match=r"x.txt:3: not a 'name==version' pin"):
        check.read_lock(bad)


@pytest.mark.skipif(os.environ.get("UAVNAV_UNLOCKED") == "1",
                    reason="make test-latest runs the newest allowed releases, not the lock")
def test_this_environment_is_exactly_the_lock():
    # The Makefile leaves torch-fallback.txt in the venv when no index had torch's CPU build
    # and it installed the index's build of the same version instead (it says so).
    fallback = (Path(sys.prefix) / "torch-fallback.txt").exists()
    ok = frozenset({"torch"}) if fallback else frozenset()
    assert check.installed_differences(LOCKS / "uavnav.txt", local_label_ok=ok) == []


def test_a_different_build_or_version_is_a_difference(tmp_path):
    from importlib import metadata

    numpy = metadata.version("numpy")
    lock = tmp_path / "lock.txt"
    lock.write_text(f"numpy=={numpy}+cpu \\\n    --hash=sha256:00\n"
                    "pytest==1.0.0 \\\n    --hash=sha256:00\n"
                    "no-such-package-uavnav==1.0 \\\n    --hash=sha256:00\n")
    got = check.installed_differences(lock)
    assert got == ["no-such-package-uavnav: locked 1.0, not installed",
                   f"numpy: locked {numpy}+cpu, installed {numpy}",
                   f"pytest: locked 1.0.0, installed {metadata.version('pytest')}"]
    assert len(check.installed_differences(lock, frozenset({"numpy"}))) == 2
