"""Configuration: the example passes, every bad value is rejected with its field path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rpic_can.config import ConfigError, load_config, parse_config
from rpic_can.service import preflight

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "service" / "rpic-can.toml"


def test_example_config_passes_and_matches_the_defaults() -> None:
    config = load_config(EXAMPLE)
    assert config == parse_config({})  # the example spells out the defaults
    assert config.sensor_names == ("FL", "FR", "RL", "RR", "GNSS")
    assert config.loop.ticks_per_control == 10


@pytest.mark.parametrize(
    ("document", "path", "reason"),
    [
        ({"loop": {"rate_hz": -5}}, "loop.rate_hz", "greater than 0"),
        ({"loop": {"rate_hz": 100, "control_period_s": 0.105}}, "loop", "whole number"),
        ({"sensors": {"FL": {"std_mps": 0}}}, "sensors.FL.std_mps", "greater than or equal"),
        ({"sensors": {"XX": {}}}, "sensors.XX", "Extra inputs"),
        ({"bus": {"chanel": "can0"}}, "bus.chanel", "Extra inputs"),
        ({"fusion": {"policy": "vote"}}, "fusion.policy", "'paper' or 'chi2'"),
        ({"design": {"alpha_star": 1.5}}, "design.alpha_star", "less than or equal to 1"),
        ({"design": {"eta_mps2": "big"}}, "design.eta_mps2", "valid number"),
        ({"controller": {"window": 2}}, "controller.window", "greater than or equal to 4"),
        ({"safety": {"torque_min_nm": 10}}, "safety.torque_min_nm", "less than or equal to 0"),
        # the gate's rules live here only (GateConfig checks nothing: validation once)
        ({"safety": {"torque_min_nm": 0, "torque_max_nm": 0}}, "safety", "must be below"),
        ({"safety": {"torque_max_nm": float("inf")}}, "safety.torque_max_nm", "finite"),
        ({"safety": {"rate_limit_nm_per_s": 0}}, "safety.rate_limit_nm_per_s", "greater than 0"),
        ({"safety": {"min_valid_speed_sensors": 0}}, "safety.min_valid_speed_sensors", "greater"),
        (
            {"safety": {"min_valid_speed_sensors": 5}, "sensors": {"GNSS": {"enabled": False}}},
            "(file)",
            "exceeds the 4 enabled sensors",
        ),
        ({"validity": {"invalid_after": 0}}, "validity.invalid_after", "greater than or equal"),
        ({"telemetry": {"web_port": 70000}}, "telemetry.web_port", "less than 65536"),
        ({"telemetry": {"entity_decimate": {"speeds": 2}}}, "telemetry.entity_decimate", "unknown"),
        # issue 13: accepted by check-config, refused or crashing in `run` before
        ({"safety": {"torque_max_nm": 2000.3}}, "safety", "0.5 N·m grid"),
        ({"safety": {"torque_max_nm": 6000}}, "safety", "DBC range [-5000, 5000]"),
        ({"safety": {"torque_min_nm": -5000.5}}, "safety", "DBC range"),
        ({"safety": {"rate_limit_nm_per_s": 20}}, "(file)", "one 0.5 N·m step"),
        ({"design": {"eta_mps2": float("inf")}}, "design.eta_mps2", "finite number"),
        ({"validity": {"stale_periods": float("inf")}}, "validity.stale_periods", "finite"),
        ({"validity": {"stale_periods": float("nan")}}, "validity.stale_periods", "finite"),
        ({"sensors": {"FL": {"gain": float("inf")}}}, "sensors.FL.gain", "finite"),
        ({"sensors": {"FL": {"gain": 5.0}}}, "sensors.FL.gain", "less than or equal to 2"),
        ({"sensors": {"FL": {"std_mps": float("inf")}}}, "sensors.FL.std_mps", "finite"),
        ({"sensors": {"FL": {"std_mps": 1e-310}}}, "sensors.FL.std_mps", "greater than or equal"),
        ({"telemetry": {"connect_url": "localhost:9876"}}, "telemetry.connect_url", "scheme"),
        (
            {"telemetry": {"connect_url": "rerun+http://127.0.0.1:99999/proxy"}},
            "telemetry.connect_url",
            "bad port",
        ),
        ({"bus": {"interface": "sockcan"}}, "bus.interface", "unknown python-can interface"),
        ({"bus": {"channel": ""}}, "bus.channel", "at least 1 character"),
        ({"bus": {"channel": "can0-of-the-trailer"}}, "bus", "not a Linux network interface"),
        ({"bus": {"channel": "can/0"}}, "bus", "not a Linux network interface"),
        ({"bus": {"channel": "can:0"}}, "bus", "not a Linux network interface"),
        ({"bus": {"channel": ".."}}, "bus", "not a Linux network interface"),
        ({"bus": {"channel": "cän0-äöü-ßß"}}, "bus", "at most 15 bytes"),  # 11 characters
        # strict types: never coerced
        ({"loop": {"rate_hz": "100"}}, "loop.rate_hz", "valid number"),
        ({"sensors": {"FL": {"enabled": "yes"}}}, "sensors.FL.enabled", "valid boolean"),
        ({"bus": {"bitrate": True}}, "bus.bitrate", "valid integer"),
        ({"fusion": {"max_corrupted": True}}, "fusion.max_corrupted", "valid integer"),
        # consistent values
        ({"fusion": {"max_corrupted": 10}}, "(file)", "fusion.max_corrupted: 10 exceeds the 2"),
        ({"loop": {"status_rate_hz": 30}}, "loop", "status_rate_hz: 30 Hz"),
        (
            {"telemetry": {"serve_web": True, "web_port": 9876, "grpc_port": 9876}},
            "telemetry",
            "two ports",
        ),
        (
            {"sensors": {n: {"enabled": False} for n in ("FL", "FR", "RL", "RR", "GNSS")}},
            "(file)",
            "every speed sensor is disabled",
        ),
        # a file setting names a file, of its own (two on one file destroyed each other)
        ({"compensation": {"state_path": ""}}, "compensation.state_path", "must name a file"),
        ({"security": {"state_path": "state/.."}}, "security.state_path", "must name a file"),
        ({"security": {"key_file": ""}}, "security.key_file", "must name a file"),
        ({"telemetry": {"save_path": ""}}, "telemetry.save_path", "must name a file"),
        ({"journal": {"path": "/var/lib/j.jsonl.gz"}}, "journal.path", "plain text, not gzip"),
        (
            {
                "journal": {"path": "/var/lib/x/a.json"},
                "compensation": {"state_path": "/var/lib/x/a.json"},
            },
            "(file)",
            "journal.path and compensation.state_path: both name /var/lib/x/a.json",
        ),
        (
            {"security": {"key_file": "/etc/k/../k.key", "state_path": "/etc/k.key"}},
            "(file)",
            "security.state_path and security.key_file: both name /etc/k.key",
        ),
        # the tick count the lag identification is built with, named by the settings that set it
        (
            {"loop": {"rate_hz": 1000, "control_period_s": 0.001, "status_rate_hz": 100}},
            "(file)",
            "controller.max_dead_time_s: 0.25 s is 250 ticks at loop.rate_hz 1000",
        ),
        # the car's believed range, in the units written (tonnes for kg overflowed the filter)
        ({"controller": {"mass_min_kg": 1e-300}}, "controller.mass_min_kg", "greater than or"),
        ({"controller": {"mass_max_kg": 4.0}}, "controller.mass_max_kg", "greater than or"),
        ({"controller": {"mass_max_kg": 1e200}}, "controller.mass_max_kg", "less than or"),
        ({"controller": {"wheel_radius_max_m": 1e200}}, "controller.wheel_radius_max_m", "less"),
        ({"controller": {"wheel_radius_min_m": 1e-200}}, "controller.wheel_radius_min_m", "great"),
    ],
)
def test_bad_values_are_named(document: dict[str, object], path: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(document, "test.toml")
    paths = [p for p, _ in info.value.errors]
    assert path in paths, info.value.errors
    assert any(reason in r for p, r in info.value.errors if p == path), info.value.errors


def test_a_gnss_table_without_std_gets_the_same_default_as_no_table() -> None:
    assert (
        parse_config({"sensors": {"GNSS": {"enabled": True}}}).sensors.GNSS.std_mps
        == parse_config({}).sensors.GNSS.std_mps
        == load_config(EXAMPLE).sensors.GNSS.std_mps
        == 0.1
    )


def test_integers_are_accepted_where_a_number_is_expected() -> None:
    config = parse_config({"loop": {"rate_hz": 50}, "safety": {"torque_max_nm": 1500}})
    assert config.loop.rate_hz == 50.0
    assert isinstance(config.loop.rate_hz, float)


def test_a_binary_or_non_utf8_file_is_a_config_error(tmp_path: Path) -> None:
    binary = tmp_path / "x.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00")
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_config(binary)
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_every_error_is_reported_at_once() -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"loop": {"rate_hz": 0}, "design": {"alpha_star": -1}})
    assert {p for p, _ in info.value.errors} == {"loop.rate_hz", "design.alpha_star"}


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop\nrate_hz = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_check_config_command(tmp_path: Path) -> None:
    ok = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "check-config", str(EXAMPLE)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert ok.returncode == 0 and "ok" in ok.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors.FR]\nstd_mps = -1\n")
    run = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "check-config", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 2
    assert "sensors.FR.std_mps" in run.stderr


@pytest.mark.parametrize(
    "car",
    [
        {
            "mass_min_kg": 100,
            "mass_max_kg": 101,
            "wheel_radius_min_m": 0.1,
            "wheel_radius_max_m": 0.11,
        },
        {
            "mass_min_kg": 99_000,
            "mass_max_kg": 100_000,
            "wheel_radius_min_m": 1.4,
            "wheel_radius_max_m": 1.5,
        },
        {
            "mass_min_kg": 100,
            "mass_max_kg": 100_000,
            "wheel_radius_min_m": 0.1,
            "wheel_radius_max_m": 1.5,
        },
    ],
)
def test_the_car_range_at_its_bounds_starts(car: dict[str, float]) -> None:
    """Each extreme the controller section accepts builds and runs the numeric path as
    ``run`` does at start (its warm-up: before these bounds, 1e-300 kg overflowed there)."""
    assert preflight(parse_config({"controller": car})) == []
