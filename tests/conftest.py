"""Suite-wide hygiene: the tests write only inside the repository and temporary directories.

At the end of the session, new entries in the user's home directory — its top level and one
level inside each of its folders (``~/.ray/auth_token``, ``~/ray_results``,
``~/.cache/matplotlib`` ...) — fail the run, listed with where they come from.
Caches go to a temporary directory for the suite and every process it starts:
``XDG_CACHE_HOME`` (onnxruntime's device id under ``Microsoft/DeveloperTools``) and
``MPLCONFIGDIR`` (matplotlib's font cache and config). MAVSDK writes its component-metadata
cache to ``$HOME/.cache/mavsdk`` and reads no other variable, so modules marked
``mavsdk`` run with ``HOME`` set to a temporary directory (and restored after).

Property tests are deterministic: the ``uavnav`` Hypothesis profile (loaded here, before any
test module builds its ``settings``) derandomizes every example draw and keeps no example
database, so a run draws the same examples on every machine and remembers none.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("uavnav", derandomize=True, database=None)
settings.load_profile("uavnav")

REPO = Path(__file__).resolve().parents[1]
_CACHE_DIR = tempfile.TemporaryDirectory(prefix="uavnav-test-cache-")
os.environ["XDG_CACHE_HOME"] = os.path.join(_CACHE_DIR.name, "xdg")
os.environ["MPLCONFIGDIR"] = os.path.join(_CACHE_DIR.name, "matplotlib")


@pytest.fixture(scope="module", autouse=True)
def _mavsdk_home(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """HOME is a temporary directory for a module with a test marked ``mavsdk``."""
    if request.node.get_closest_marker("mavsdk") is None:  # the module's pytestmark
        yield
        return
    saved = os.environ.get("HOME")
    os.environ["HOME"] = str(tmp_path_factory.mktemp("mavsdk-home"))
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("HOME", None)
        else:
            os.environ["HOME"] = saved


def home_entries(home: Path) -> set[str]:
    """Paths (relative to ``home``) of its entries and of the entries of its folders."""
    found: set[str] = set()
    try:
        top = list(os.scandir(home))
    except OSError:
        return found
    for entry in top:
        found.add(entry.name)
        if entry.is_dir(follow_symlinks=False):
            try:
                found.update(f"{entry.name}/{c.name}" for c in os.scandir(entry.path))
            except OSError:
                pass
    return found


def _exempt(home: Path, rel: str) -> bool:
    """Inside the repository or a temporary directory (either may live under HOME)."""
    path = (home / rel).resolve()
    roots = (REPO, Path(tempfile.gettempdir()).resolve())
    return any(path == r or r in path.parents for r in roots)


def pytest_sessionstart(session: pytest.Session) -> None:
    home = Path.home()
    session.config.stash[_HOME_KEY] = (home, home_entries(home))


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    home, before = session.config.stash.get(_HOME_KEY, (None, None))
    if home is None:
        return
    new = sorted(rel for rel in home_entries(home) - before if not _exempt(home, rel))
    if not new:
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    lines = [f"the test session wrote outside the repository and temp dirs, in {home}:",
             *(f"  {rel}" for rel in new),
             "  make the code or test that writes it use a temporary directory"]
    for line in lines:
        if reporter is not None:
            reporter.write_line(line, red=True)
        else:
            print(line)
    session.exitstatus = pytest.ExitCode.TESTS_FAILED


_HOME_KEY = pytest.StashKey[tuple]()
