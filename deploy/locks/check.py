"""Check the dependency locks in this folder against pyproject.toml and an environment.

    python deploy/locks/check.py pyproject            # locks agree with pyproject.toml
    python deploy/locks/check.py installed [--lock F] # this environment has exactly F's pins

``pyproject``: every requirement of pyproject.toml (the base dependencies, each extra, the
build system) is pinned in ``uavnav.txt`` at a version it allows; ``demo.txt`` pins a subset
of ``uavnav.txt`` at the same versions; ``companion.txt`` pins what the companion extra asks
for; every pin carries hashes and no lock names an index or a local path. Exit 1 with one
line per problem and what to run (``make lock``).

``installed``: each package pinned in the lock is installed in the running interpreter at
that exact version. Prints the differences (``make test-latest`` uses it to show what an
upgrade would change); exit 1 when there are any.

Needs only ``packaging`` (part of every lock and of pip-tools).
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
FULL_EXTRAS = ("train", "test", "rllib")  # what uavnav.txt locks (besides the base)
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?\s*$")


@dataclass
class Pin:
    """One ``name==version [; marker]`` entry of a lock and its hashes."""

    name: str
    version: str
    marker: str | None
    line: int
    hashes: list[str] = field(default_factory=list)

    def applies(self, env: dict[str, str] | None = None) -> bool:
        return self.marker is None or Marker(self.marker).evaluate(env)


class LockError(ValueError):
    """A lock file that cannot be read (names the file and line)."""


def read_lock(path: Path) -> list[Pin]:
    """The pins of a pip-compile / uv lock (``name==version [; marker] \\`` lines followed
    by ``--hash=`` lines). Option lines (``--find-links ...``) are skipped here and reported
    by :func:`check_pyproject`; anything else that is not a comment is refused."""
    pins: list[Pin] = []
    for n, raw in enumerate(Path(path).read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("--hash="):
            if not pins:
                raise LockError(f"{path}:{n}: a hash before any pin")
            pins[-1].hashes.append(line.removeprefix("--hash=").rstrip(" \\"))
            continue
        if line.startswith("-"):
            continue
        m = _PIN.match(line)
        if m is None:
            raise LockError(f"{path}:{n}: not a 'name==version' pin: {line!r}")
        pins.append(Pin(canonicalize_name(m[1]), m[2], m[3], n))
    return pins


def pins_for_here(pins: list[Pin]) -> dict[str, Pin]:
    """{name: pin} for the pins whose marker holds on this interpreter."""
    return {p.name: p for p in pins if p.applies()}


def _requirements(pyproject: dict) -> dict[str, list[Requirement]]:
    project = pyproject["project"]
    groups = {"base": [Requirement(r) for r in project.get("dependencies", [])],
              "build-system": [Requirement(r) for r in pyproject["build-system"]["requires"]]}
    for extra, reqs in project.get("optional-dependencies", {}).items():
        groups[extra] = [Requirement(r) for r in reqs]
    return groups


def _check_pins(lock: Path, pins: list[Pin], problems: list[str]) -> None:
    for p in pins:
        if not p.hashes:
            problems.append(f"{lock.name}:{p.line}: {p.name}=={p.version} has no --hash")
    text = lock.read_text()
    options = [line.strip() for line in text.splitlines()
               if line.lstrip().startswith("-") and not line.lstrip().startswith("--hash=")]
    if options or "file://" in text:
        problems.append(f"{lock.name}: names {(options or ['file://'])[0]!r}; locks must not "
                        "carry index options or local paths (pip-compile --no-emit-index-url "
                        "--no-emit-find-links)")


def _allowed(req: Requirement, pin: Pin) -> bool:
    # A local version label (torch 2.13.0+cpu) satisfies a plain range, as pip treats it.
    return req.specifier.contains(Version(pin.version), prereleases=True)


def check_pyproject(pyproject_path: Path = REPO / "pyproject.toml",
                    locks: Path = HERE) -> list[str]:
    """Problems found between pyproject.toml and the three locks (empty when they agree)."""
    problems: list[str] = []
    groups = _requirements(tomllib.loads(Path(pyproject_path).read_text()))
    full_lock, demo_lock, comp_lock = (locks / "uavnav.txt", locks / "demo.txt",
                                       locks / "companion.txt")
    for lock in (full_lock, demo_lock, comp_lock):
        if not lock.exists():
            problems.append(f"{lock} is missing: run `make lock`")
    if problems:
        return problems
    full, demo, comp = read_lock(full_lock), read_lock(demo_lock), read_lock(comp_lock)
    for lock, pins in ((full_lock, full), (demo_lock, demo), (comp_lock, comp)):
        _check_pins(lock, pins, problems)
    wanted = {"uavnav.txt": (full, ["base", "build-system", *FULL_EXTRAS]),
              "demo.txt": (demo, ["base", "build-system"]),
              "companion.txt": (comp, ["base", "companion"])}
    for name, (pins, group_names) in wanted.items():
        by_name = pins_for_here(pins)
        for g in group_names:
            for req in groups.get(g, []):
                if req.marker is not None and not req.marker.evaluate({"extra": g}):
                    continue
                pin = by_name.get(canonicalize_name(req.name))
                if pin is None:
                    problems.append(f"{name}: pyproject.toml ({g}) asks for {req} but the lock "
                                    "does not pin it: run `make lock`")
                elif not _allowed(req, pin):
                    problems.append(f"{name}:{pin.line}: pins {pin.name}=={pin.version}, "
                                    f"pyproject.toml ({g}) asks for {req}: run `make lock`")
    full_by_name = pins_for_here(full)
    for p in demo:
        f = full_by_name.get(p.name)
        if f is None or f.version != p.version:
            have = f"{f.name}=={f.version}" if f else "nothing"
            problems.append(f"demo.txt:{p.line}: pins {p.name}=={p.version} but uavnav.txt has "
                            f"{have}; the demo lock must be a subset: run `make lock`")
    return problems


def installed_differences(lock: Path, local_label_ok: frozenset[str] = frozenset()) -> list[str]:
    """One line per pin of ``lock`` (for this interpreter) that the running environment does
    not have at exactly that version. For the names in ``local_label_ok`` only the public
    version must match (``torch 2.13.0`` for a pinned ``2.13.0+cpu``)."""
    out = []
    for pin in pins_for_here(read_lock(lock)).values():
        try:
            have = metadata.version(pin.name)
        except metadata.PackageNotFoundError:
            out.append(f"{pin.name}: locked {pin.version}, not installed")
            continue
        want, got = Version(pin.version), Version(have)
        if pin.name in local_label_ok and want.public == got.public:
            continue
        if got != want:
            out.append(f"{pin.name}: locked {pin.version}, installed {have}")
    return sorted(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("pyproject", help="the locks agree with pyproject.toml")
    inst = sub.add_parser("installed", help="this environment has exactly the lock's pins")
    inst.add_argument("--lock", type=Path, default=HERE / "uavnav.txt")
    args = ap.parse_args(argv)
    try:
        if args.what == "pyproject":
            problems = check_pyproject()
            ok = "locks agree with pyproject.toml"
        else:
            problems = installed_differences(args.lock)
            ok = f"this environment has exactly the pins of {args.lock}"
    except (LockError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for p in problems:
        print(p)
    if not problems:
        print(ok)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
