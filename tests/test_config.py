"""Configuration: the example passes, every bad value is rejected with its field path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rpic_can.config import ConfigError, load_config, parse_config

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
        ({"sensors": {"FL": {"std_mps": 0}}}, "sensors.FL.std_mps", "greater than 0"),
        ({"sensors": {"XX": {}}}, "sensors.XX", "Extra inputs"),
        ({"bus": {"chanel": "can0"}}, "bus.chanel", "Extra inputs"),
        ({"fusion": {"policy": "vote"}}, "fusion.policy", "'paper' or 'chi2'"),
        ({"design": {"alpha_star": 1.5}}, "design.alpha_star", "less than or equal to 1"),
        ({"design": {"eta_mps2": "big"}}, "design.eta_mps2", "valid number"),
        ({"controller": {"window": 2}}, "controller.window", "greater than or equal to 4"),
        ({"safety": {"torque_min_nm": 10}}, "safety.torque_min_nm", "less than or equal to 0"),
        (
            {"safety": {"min_valid_speed_sensors": 5}, "sensors": {"GNSS": {"enabled": False}}},
            "(file)",
            "exceeds the 4 enabled sensors",
        ),
        ({"validity": {"invalid_after": 0}}, "validity.invalid_after", "greater than or equal"),
        ({"telemetry": {"web_port": 70000}}, "telemetry.web_port", "less than 65536"),
        ({"telemetry": {"entity_decimate": {"speeds": 2}}}, "telemetry.entity_decimate", "unknown"),
    ],
)
def test_bad_values_are_named(document: dict[str, object], path: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(document, "test.toml")
    paths = [p for p, _ in info.value.errors]
    assert path in paths, info.value.errors
    assert any(reason in r for p, r in info.value.errors if p == path), info.value.errors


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
