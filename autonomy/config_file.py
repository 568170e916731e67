"""Runtime config file (TOML) for ``uavnav fly --config FILE`` -> a typed :class:`FlyConfig`.

Layout (every table and key optional; see ``deploy/runtime.example.toml``)::

    [connection]  url (str), timeout_s (s), signing_key_file (path to 64 hex digits)
    [policy]      bundle (path), inference ("auto" | "onnx" | "torch" | "numpy"),
                  decision_period_s (refuse a bundle trained with another period)
    [mission]     goals ([[north_m, east_m], ...] local NED), file (TOML/JSON with goals),
                  takeoff (bool), land_at_end (bool), goal_radius_m, max_flight_s
    [safety]      any field of :class:`autonomy.safety.SafetyConfig` (min_distance_m,
                  link_loss_action, north_min_m .. east_max_m geofence, ...)
    [log]         dir (path), per_flight (bool: a new UTC-stamped subdirectory per run)
    [navigation]  planner (bool: online map + global planner, the policy flies to its
                  subgoals; default true), lookahead_m, resolution_m
    [recording]   mcap (bool: flight.mcap in the log directory; default true), view_port
                  (TCP port of the live view; default none: off), view_host (bind address,
                  default "127.0.0.1"); docs/recording.md

Relative paths are resolved against the config file's directory. Unknown tables or keys
are errors (a misspelt safety setting must not be silently ignored). Every error is a
:class:`ConfigError` whose message names the file, the ``[table] key`` and the problem.

Command-line flags override the file: :func:`merge_fly_args` fills every option the
command line left unset (None) from the config, then from :class:`FlyConfig`'s defaults,
which are the one source of ``uavnav fly``'s defaults.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from autonomy.navigation import NavigatorConfig
from autonomy.policy import INFERENCE_BACKENDS as INFERENCE_CHOICES
from autonomy.runtime import RuntimeConfig
from autonomy.safety import SafetyConfig

DEFAULT_CONNECT = "udpin://0.0.0.0:14540"
_GEOFENCE_FIELDS = ("north_min_m", "north_max_m", "east_min_m", "east_max_m")
_RENAMED = {("safety", "stop_distance_m"): (
    "the forward stop distance was replaced by the braking shield's min_distance_m (vehicle "
    "centre to obstacle at rest, every direction; default 0.35 m): see docs/runtime.md")}


class ConfigError(ValueError):
    """A runtime config file cannot be used; the message names the field and the problem."""


@dataclass(frozen=True)
class FlyConfig:
    """Everything ``uavnav fly`` takes besides the link backend; paths are absolute.

    connect: MAVLink URL (udpin://HOST:PORT, udpout://HOST:PORT, serial://DEVICE:BAUD).
    connect_timeout_s: wall seconds to wait for the autopilot's heartbeat.
    signing_key_file: file holding the MAVLink 2 signing key as 64 hex digits.
    bundle: policy bundle directory (an exported one on a companion computer).
    inference: inference backend (see :func:`autonomy.policy.choose_backend`).
    decision_period_s: refuse the bundle unless trained with this period (None: any).
    goals: local NED [north, east] metres, flown in order, before those of mission_file.
    takeoff / land_at_end: arm and take off first / land after the last goal.
    goal_radius_m, max_flight_s: see :class:`autonomy.runtime.RuntimeConfig`.
    safety: the safety layer's limits.
    planner / navigation: fly with the navigation layer (:mod:`autonomy.navigation`) and its
    settings. track_people: track moving obstacles in the scan (:mod:`autonomy.perception`):
    the shield predicts them and the map leaves them out ([navigation] people).
    log_dir: flight.jsonl and telemetry.tlog go here (None: no logs); with log_per_flight
    each run writes into a new ``YYYYmmddTHHMMSSZ`` subdirectory, so a restarted service
    never overwrites the log of the flight before.
    record_mcap: write flight.mcap beside the logs; view_port / view_host: serve the live
    view there (None: off). See :mod:`autonomy.recording`.
    """

    connect: str = DEFAULT_CONNECT
    connect_timeout_s: float = 10.0
    signing_key_file: Path | None = None
    bundle: Path | None = None
    inference: str = "auto"
    decision_period_s: float | None = None
    goals: tuple[tuple[float, float], ...] = ()
    mission_file: Path | None = None
    takeoff: bool = False
    land_at_end: bool = False
    goal_radius_m: float = RuntimeConfig.goal_radius_m
    max_flight_s: float = RuntimeConfig.max_flight_s
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    log_dir: Path | None = None
    log_per_flight: bool = True
    record_mcap: bool = True
    view_port: int | None = None
    view_host: str = "127.0.0.1"
    planner: bool = True
    navigation: NavigatorConfig = field(default_factory=NavigatorConfig)
    track_people: bool = True
    source: str = "defaults"


def load_fly_config(path: str | Path) -> FlyConfig:
    """Read and check a TOML runtime config; raises :class:`ConfigError`."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"config {path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config {path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {path}: not valid TOML: {exc}") from None
    return parse_fly_config(data, source=str(path), base_dir=path.resolve().parent)


class _Table:
    """One TOML table being read; every error names file, table and key."""

    def __init__(self, data: dict[str, Any], name: str, source: str, base_dir: Path,
                 keys: tuple[str, ...]) -> None:
        raw = data.get(name, {})
        self.name, self.source, self.base_dir = name, source, base_dir
        if not isinstance(raw, dict):
            raise self.error(None, f"must be a table ([{name}]), got {type(raw).__name__}")
        unknown = sorted(set(raw) - set(keys))
        if unknown:
            hint = _RENAMED.get((name, unknown[0]))
            raise self.error(unknown[0], f"unknown key; {hint}" if hint else
                             f"unknown key; known keys of [{name}]: {', '.join(keys)}")
        self.raw = raw

    def error(self, key: str | None, problem: str) -> ConfigError:
        where = f"[{self.name}]" + (f" {key}" if key else "")
        return ConfigError(f"config {self.source}: {where}: {problem}")

    def get(self, key: str, kind: str, default: Any = None) -> Any:
        if key not in self.raw:
            return default
        v = self.raw[key]
        if kind == "str":
            if not isinstance(v, str) or not v:
                raise self.error(key, f"expected a non-empty string, got {v!r}")
            return v
        if kind == "bool":
            if not isinstance(v, bool):
                raise self.error(key, f"expected true or false, got {v!r}")
            return v
        if kind == "positive":
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v > 0):
                raise self.error(key, f"expected a positive number, got {v!r}")
            return float(v)
        if kind == "path":
            if not isinstance(v, str) or not v:
                raise self.error(key, f"expected a path string, got {v!r}")
            p = Path(v).expanduser()
            return p if p.is_absolute() else self.base_dir / p
        raise AssertionError(kind)


def parse_fly_config(data: dict[str, Any], *, source: str = "<config>",
                     base_dir: Path | None = None) -> FlyConfig:
    """Build a :class:`FlyConfig` from parsed TOML ``data`` (see the module docstring)."""
    base = base_dir if base_dir is not None else Path.cwd()
    tables = ("connection", "policy", "mission", "safety", "log", "navigation", "recording")
    unknown = sorted(set(data) - set(tables))
    if unknown:
        raise ConfigError(f"config {source}: unknown table or key {unknown[0]!r}; known "
                          f"tables: {', '.join(f'[{t}]' for t in tables)}")
    conn = _Table(data, "connection", source, base, ("url", "timeout_s", "signing_key_file"))
    pol = _Table(data, "policy", source, base, ("bundle", "inference", "decision_period_s"))
    mis = _Table(data, "mission", source, base, ("goals", "file", "takeoff", "land_at_end",
                                                 "goal_radius_m", "max_flight_s"))
    safety_keys = tuple(f.name for f in fields(SafetyConfig))
    saf = _Table(data, "safety", source, base, safety_keys)
    log = _Table(data, "log", source, base, ("dir", "per_flight"))
    nav = _Table(data, "navigation", source, base, ("planner", "lookahead_m", "resolution_m",
                                                    "people"))
    rec = _Table(data, "recording", source, base, ("mcap", "view_port", "view_host"))
    view_port = rec.raw.get("view_port")
    if view_port is not None and (isinstance(view_port, bool) or not isinstance(view_port, int)
                                  or not 0 <= view_port <= 65535):
        raise rec.error("view_port", f"expected a TCP port (0-65535), got {view_port!r}")

    d = FlyConfig()
    url = conn.get("url", "str", d.connect)
    if "://" not in url:
        raise conn.error("url", f"{url!r} is not a MAVLink URL: use udpin://HOST:PORT, "
                         "udpout://HOST:PORT or serial://DEVICE:BAUD")
    inference = pol.get("inference", "str", d.inference)
    if inference not in INFERENCE_CHOICES:
        raise pol.error("inference", f"{inference!r} is not one of "
                        f"{', '.join(INFERENCE_CHOICES)}")
    return FlyConfig(
        connect=url,
        connect_timeout_s=conn.get("timeout_s", "positive", d.connect_timeout_s),
        signing_key_file=conn.get("signing_key_file", "path"),
        bundle=pol.get("bundle", "path"),
        inference=inference,
        decision_period_s=pol.get("decision_period_s", "positive"),
        goals=_goals(mis),
        mission_file=mis.get("file", "path"),
        takeoff=mis.get("takeoff", "bool", d.takeoff),
        land_at_end=mis.get("land_at_end", "bool", d.land_at_end),
        goal_radius_m=mis.get("goal_radius_m", "positive", d.goal_radius_m),
        max_flight_s=mis.get("max_flight_s", "positive", d.max_flight_s),
        safety=_safety(saf),
        log_dir=log.get("dir", "path"),
        log_per_flight=log.get("per_flight", "bool", d.log_per_flight),
        planner=nav.get("planner", "bool", d.planner),
        navigation=_navigation(nav, d.navigation),
        track_people=nav.get("people", "bool", d.track_people),
        record_mcap=rec.get("mcap", "bool", d.record_mcap),
        view_port=view_port,
        view_host=rec.get("view_host", "str", d.view_host),
        source=source,
    )


def _goals(t: _Table) -> tuple[tuple[float, float], ...]:
    raw = t.raw.get("goals", [])
    if not isinstance(raw, list):
        raise t.error("goals", f"expected a list of [north_m, east_m] pairs, got {raw!r}")
    out = []
    for i, g in enumerate(raw):
        ok = (isinstance(g, list) and len(g) == 2
              and all(isinstance(v, int | float) and not isinstance(v, bool)
                      and math.isfinite(v) for v in g))
        if not ok:
            raise t.error("goals", f"goal {i} is {g!r}; each goal is [north_m, east_m] "
                          "(two finite numbers, local NED metres)")
        out.append((float(g[0]), float(g[1])))
    return tuple(out)


def _navigation(t: _Table, d: NavigatorConfig) -> NavigatorConfig:
    try:
        grid = replace(d.grid, resolution_m=t.get("resolution_m", "positive",
                                                  d.grid.resolution_m))
        return replace(d, grid=grid,
                       lookahead_m=t.get("lookahead_m", "positive", d.lookahead_m))
    except ValueError as exc:
        key = "resolution_m" if "resolution" in str(exc) else "lookahead_m"
        raise t.error(key, str(exc)) from None


def _safety(t: _Table) -> SafetyConfig:
    kw: dict[str, Any] = {}
    for f in fields(SafetyConfig):
        if f.name not in t.raw:
            continue
        v = t.raw[f.name]
        if f.name == "link_loss_action":
            if v not in ("hold", "land"):
                raise t.error(f.name, f"expected \"hold\" or \"land\", got {v!r}")
        elif f.name == "go_no_data":
            if not isinstance(v, bool):
                raise t.error(f.name, f"expected true or false, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise t.error(f.name, f"expected a number (metres / seconds / degrees), got {v!r}")
        kw[f.name] = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v
    try:
        return SafetyConfig(**kw)
    except ValueError as exc:
        # SafetyConfig names the field ("SafetyConfig.min_distance_m must be ...")
        key = next((k for k in kw if k in str(exc)), None)
        if key is None and any(k in kw for k in _GEOFENCE_FIELDS):
            key = "north_min_m .. east_max_m"
        raise t.error(key, str(exc).replace("SafetyConfig.", "")) from None


def read_signing_key(path: Path) -> str:
    """The signing key in ``path`` as 64 hex digits (surrounding whitespace ignored)."""
    try:
        text = path.read_text().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"signing key file {path}: cannot read: {exc}") from None
    try:
        ok = len(bytes.fromhex(text)) == 32
    except ValueError:
        ok = False
    if not ok:
        raise ConfigError(f"signing key file {path}: must hold 64 hex digits (32 bytes)")
    return text


def merge_fly_args(args: argparse.Namespace, *, now: datetime | None = None
                   ) -> argparse.Namespace:
    """Resolve ``uavnav fly`` options: command line > ``--config`` file > defaults.

    Returns a new namespace with concrete values in the attributes ``fly_cli`` reads, plus
    ``safety`` (a :class:`SafetyConfig`) and ``config`` (the :class:`FlyConfig` that was
    read). ``--goal``/``--mission`` on the command line replace the file's goals and
    mission file together. Raises :class:`ConfigError`."""
    cfg = load_fly_config(args.config) if getattr(args, "config", None) else FlyConfig()
    out = argparse.Namespace(**vars(args))

    def pick(attr: str, value: Any) -> None:
        if getattr(out, attr, None) is None:
            setattr(out, attr, value)

    if out.bundle is None:
        if cfg.bundle is None:
            raise ConfigError("no policy bundle: pass BUNDLE on the command line or set "
                              "[policy] bundle in the --config file")
        out.bundle = str(cfg.bundle)
    pick("connect", cfg.connect)
    pick("connect_timeout", cfg.connect_timeout_s)
    pick("inference", cfg.inference)
    pick("decision_period", cfg.decision_period_s)
    pick("takeoff", cfg.takeoff)
    pick("land_at_end", cfg.land_at_end)
    pick("goal_radius", cfg.goal_radius_m)
    pick("max_flight", cfg.max_flight_s)
    if getattr(out, "planner", None) is None:
        out.planner = "on" if cfg.planner else "off"
    if getattr(out, "track_people", None) is None:
        out.track_people = "on" if cfg.track_people else "off"
    if not out.goal and out.mission is None:
        out.goal = list(cfg.goals)
        out.mission = cfg.mission_file
    if out.signing_key is None:
        key_file = getattr(out, "signing_key_file", None) or cfg.signing_key_file
        out.signing_key = read_signing_key(Path(key_file)) if key_file else None
    if out.log is None and cfg.log_dir is not None:
        stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
        out.log = cfg.log_dir / stamp if cfg.log_per_flight else cfg.log_dir

    safety = cfg.safety
    over: dict[str, Any] = {}
    if out.min_distance is not None:
        over["min_distance_m"] = out.min_distance
    if out.link_loss_action is not None:
        over["link_loss_action"] = out.link_loss_action
    if out.geofence is not None:
        over.update(zip(_GEOFENCE_FIELDS, out.geofence, strict=True))
    try:
        safety = replace(safety, **over)
    except ValueError as exc:
        raise ConfigError(f"safety options: {exc}") from None
    if getattr(out, "mcap", None) is None and not cfg.record_mcap:
        out.mcap = "off"
    if getattr(out, "view", None) is None:
        out.view = cfg.view_port
    if getattr(out, "view_host", None) is None:
        out.view_host = cfg.view_host
    out.min_distance = safety.min_distance_m
    out.link_loss_action = safety.link_loss_action
    out.safety = safety
    out.config = cfg
    return out
