"""TOML runtime config: typed result, errors that name the field, flags override the file."""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from pathlib import Path

import pytest

from autonomy import fly_cli
from autonomy.config_file import (
    ConfigError,
    FlyConfig,
    load_fly_config,
    merge_fly_args,
    parse_fly_config,
)
from autonomy.safety import SafetyConfig
from tests.deploy.conftest import REPO

EXAMPLE = REPO / "deploy" / "runtime.example.toml"


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    fly_cli.add_arguments(parser)
    return parser.parse_args(argv)


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "runtime.toml"
    p.write_text(text)
    return p


def test_example_config_reads_as_documented():
    cfg = load_fly_config(EXAMPLE)
    assert cfg.connect == "udpin://127.0.0.1:14540"
    assert cfg.connect_timeout_s == 30.0
    assert cfg.bundle == Path("/var/lib/uavnav/policy")
    assert cfg.inference == "auto" and cfg.decision_period_s == 0.5
    assert cfg.goals == ((9.0, 9.0), (3.0, 15.0))
    assert cfg.takeoff and cfg.land_at_end and cfg.max_flight_s == 300.0
    assert cfg.safety == SafetyConfig(min_distance_m=0.35, link_loss_action="land",
                                      north_min_m=0.0, north_max_m=30.0, east_min_m=0.0,
                                      east_max_m=30.0)
    assert cfg.log_dir == Path("/var/log/uavnav") and cfg.log_per_flight
    assert cfg.signing_key_file is None


def test_empty_config_is_the_defaults():
    cfg = parse_fly_config({}, source="empty")
    assert cfg == FlyConfig(source="empty")


def test_relative_paths_are_relative_to_the_config_file(tmp_path):
    p = _write(tmp_path, '[policy]\nbundle = "policy"\n[mission]\nfile = "m/goals.toml"\n'
                         '[log]\ndir = "/abs/logs"\n')
    cfg = load_fly_config(p)
    assert cfg.bundle == tmp_path / "policy"
    assert cfg.mission_file == tmp_path / "m" / "goals.toml"
    assert cfg.log_dir == Path("/abs/logs")


@pytest.mark.parametrize("text, where, problem", [
    ("[safety]\nmin_distance_m = -1\n", "[safety] min_distance_m", "positive"),
    ("[safety]\ngo_no_data = 1\n", "[safety] go_no_data", "true or false"),
    ("[safety]\nstop_distance_m = 0.7\n", "[safety] stop_distance_m", "min_distance_m"),
    ("[safety]\nstop_distanse_m = 1\n", "[safety] stop_distanse_m", "unknown key"),
    ("[safety]\nlink_loss_action = \"rtl\"\n", "[safety] link_loss_action", "\"hold\" or \"land\""),
    ("[safety]\nnorth_min_m = 0\n", "[safety] north_min_m", "needs all of north/east"),
    ("[safety]\nnorth_min_m = 10\nnorth_max_m = 5\neast_min_m = 0\neast_max_m = 5\n",
     "[safety]", "empty once the margin"),
    ("[safety]\nmin_distance_m = \"far\"\n", "[safety] min_distance_m", "expected a number"),
    ("[mission]\ngoals = [[1, 2], [3]]\n", "[mission] goals", "goal 1 is [3]"),
    ("[mission]\ngoals = [[1, \"x\"]]\n", "[mission] goals", "two finite numbers"),
    ("[mission]\ntakeoff = \"yes\"\n", "[mission] takeoff", "true or false"),
    ("[mission]\nmax_flight_s = 0\n", "[mission] max_flight_s", "positive number"),
    ("[policy]\ninference = \"tensorrt\"\n", "[policy] inference", "not one of auto, onnx"),
    ("[policy]\nbundle = 3\n", "[policy] bundle", "path string"),
    ("[connection]\nurl = \"127.0.0.1:14540\"\n", "[connection] url", "not a MAVLink URL"),
    ("[connection]\ntimeout_s = true\n", "[connection] timeout_s", "positive number"),
    ("[log]\nper_flight = 1\n", "[log] per_flight", "true or false"),
    ("[navigation]\nplanner = \"yes\"\n", "[navigation] planner", "true or false"),
    ("[navigation]\nresolution_m = 3.0\n", "[navigation] resolution_m", "too coarse"),
    ("[navigation]\nlookahead_m = -1\n", "[navigation] lookahead_m", "positive number"),
    ("[navigation]\nmap_m = 1\n", "[navigation] map_m", "unknown key"),
    ("policy = 3\n", "[policy]", "must be a table"),
    ("[vehicle]\nx = 1\n", "unknown table or key 'vehicle'", "known tables"),
])
def test_broken_config_names_field_and_problem(tmp_path, text, where, problem):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_fly_config(p)
    msg = str(exc.value)
    assert msg.startswith(f"config {p}: ") and where in msg and problem in msg, msg


def test_navigation_table_sets_the_planner(tmp_path):
    p = _write(tmp_path, "[navigation]\nplanner = false\nlookahead_m = 3.0\n"
                         "resolution_m = 0.1\n")
    cfg = load_fly_config(p)
    assert cfg.planner is False and cfg.navigation.lookahead_m == 3.0
    assert cfg.navigation.grid.resolution_m == 0.1
    assert merge_fly_args(_parse(["--config", str(p), "default"])).planner == "off"
    assert merge_fly_args(_parse(["--config", str(p), "default", "--planner", "on"])
                          ).planner == "on"  # the flag wins
    assert FlyConfig().planner is True  # on by default


def test_unreadable_or_invalid_toml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_fly_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="not valid TOML.*line 2"):
        load_fly_config(_write(tmp_path, "[policy]\nbundle = \n"))


def test_flags_override_the_file(tmp_path):
    p = _write(tmp_path, EXAMPLE.read_text())
    args = merge_fly_args(_parse([
        "--config", str(p), "/some/bundle", "--connect", "udpin://127.0.0.1:5555",
        "--goal", "1,2", "--min-distance", "0.6", "--no-takeoff", "--geofence", "0,10,0,10",
        "--log", str(tmp_path / "log"), "--inference", "numpy"]))
    assert args.bundle == "/some/bundle" and args.connect == "udpin://127.0.0.1:5555"
    assert args.goal == [(1.0, 2.0)] and args.mission is None  # CLI goals replace the file's
    assert args.takeoff is False and args.land_at_end is True  # the file's, not overridden
    assert args.inference == "numpy" and args.decision_period == 0.5
    assert args.log == tmp_path / "log"  # exactly --log, no per-flight subdirectory
    s = args.safety
    assert (s.min_distance_m, s.north_max_m, s.link_loss_action) == (0.6, 10.0, "land")
    assert s.geofence_margin_m == 0.3


def test_file_values_fill_unset_flags(tmp_path):
    p = _write(tmp_path, EXAMPLE.read_text())
    now = datetime(2025, 3, 4, 5, 6, 7, tzinfo=UTC)
    args = merge_fly_args(_parse(["--config", str(p)]), now=now)
    assert args.bundle == "/var/lib/uavnav/policy" and args.connect_timeout == 30.0
    assert args.goal == [(9.0, 9.0), (3.0, 15.0)] and args.takeoff is True
    assert args.log == Path("/var/log/uavnav/20250304T050607Z")
    assert args.max_flight == 300.0 and args.goal_radius == 1.0


def test_no_config_gives_the_documented_defaults():
    args = merge_fly_args(_parse(["default", "--goal", "5,5"]))
    d = FlyConfig()
    assert (args.connect, args.connect_timeout, args.inference) == (
        "udpin://0.0.0.0:14540", 10.0, "auto")
    assert (args.takeoff, args.land_at_end, args.goal_radius, args.max_flight) == (
        False, False, d.goal_radius_m, d.max_flight_s)
    assert args.safety == SafetyConfig() and args.log is None and args.signing_key is None


def test_signing_key_file(tmp_path):
    key = tmp_path / "signing.key"
    key.write_text("ab" * 32 + "\n")
    p = _write(tmp_path, '[connection]\nsigning_key_file = "signing.key"\n')
    args = merge_fly_args(_parse(["--config", str(p), "default", "--goal", "1,1"]))
    assert args.signing_key == "ab" * 32
    key.write_text("abcd")
    with pytest.raises(ConfigError, match=r"signing key file .*signing.key: must hold 64 hex"):
        merge_fly_args(_parse(["--config", str(p), "default", "--goal", "1,1"]))
    # a key on the command line wins over the file (which is then not read)
    args = merge_fly_args(_parse(["--config", str(p), "default", "--goal", "1,1",
                                  "--signing-key", "cd" * 32]))
    assert args.signing_key == "cd" * 32


def test_fly_without_bundle_anywhere_is_bad_input(capsys):
    assert fly_cli.run(_parse(["--goal", "1,1"])) == 2
    assert "no policy bundle" in capsys.readouterr().err


def test_fly_with_broken_config_exits_2_naming_the_field(tmp_path, capsys):
    p = _write(tmp_path, "[safety]\ngeofence_margin_m = -2\n")
    assert fly_cli.run(_parse(["--config", str(p), "default", "--goal", "1,1"])) == 2
    err = capsys.readouterr().err
    assert "[safety] geofence_margin_m" in err and ">= 0" in err


def test_the_geofence_bounds_the_planner_too():
    from autonomy.fly_cli import make_navigator

    nav = make_navigator(merge_fly_args(_parse(["default", "--geofence", "0,30,-5,25"])))
    assert nav is not None and nav.fence_ne_m == (0.0, 30.0, -5.0, 25.0)
    assert make_navigator(merge_fly_args(_parse(["default"]))).fence_ne_m is None
    assert make_navigator(merge_fly_args(_parse(["default", "--planner", "off"]))) is None


def test_the_recording_table_sets_the_mcap_file_and_the_live_view(tmp_path):
    cfg = _write(tmp_path, """
[log]
dir = "logs"
per_flight = false
[recording]
mcap = false
view_port = 8790
view_host = "0.0.0.0"
""")
    args = merge_fly_args(_parse(["--config", str(cfg), "default", "--goal", "1,1"]))
    assert fly_cli.mcap_path(args) is None and args.view == 8790 and args.view_host == "0.0.0.0"
    # flags override the file; without the table the MCAP file goes beside the logs
    args = merge_fly_args(_parse(["--config", str(cfg), "default", "--goal", "1,1", "--mcap",
                                  "x.mcap", "--view-host", "127.0.0.1"]))
    assert fly_cli.mcap_path(args) == Path("x.mcap") and args.view_host == "127.0.0.1"
    plain = _write(tmp_path, '[log]\ndir = "logs"\nper_flight = false\n')
    args = merge_fly_args(_parse(["--config", str(plain), "default", "--goal", "1,1"]))
    assert fly_cli.mcap_path(args) == tmp_path / "logs" / "flight.mcap" and args.view is None
    bad = _write(tmp_path, "[recording]\nview_port = 70000\n")
    with pytest.raises(ConfigError, match=r"\[recording\] view_port: expected a TCP port"):
        load_fly_config(bad)
