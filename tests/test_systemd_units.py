"""The systemd units: verified by systemd itself where it is installed."""

from __future__ import annotations

import configparser
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "service" / "rpic-can.service"
ANALYZE = shutil.which("systemd-analyze")
needs_systemd = pytest.mark.skipif(
    ANALYZE is None and os.environ.get("CI") != "true",
    reason="systemd-analyze is not installed (under CI=true this fails instead)",
)


def unit_for_this_machine(tmp_path: Path) -> Path:
    """The unit with ExecStart pointed at this checkout's venv (verify checks the binary)."""
    text = UNIT.read_text().replace(
        "/opt/rpic-can/.venv/bin/rpic-can", str(ROOT / ".venv/bin/rpic-can")
    )
    path = tmp_path / "rpic-can.service"
    path.write_text(text)
    return path


def read_unit(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(path)
    return parser


def test_unit_has_the_required_settings() -> None:
    unit = read_unit(UNIT)
    service = unit["Service"]
    assert service["Type"] == "notify"
    assert service["Restart"] == "on-failure"
    assert float(service["WatchdogSec"].rstrip("s")) > 0
    assert service["User"] == "rpic-can"
    assert service["ProtectSystem"] == "strict" and service["NoNewPrivileges"] == "yes"
    assert "AF_CAN" in service["RestrictAddressFamilies"].split()
    assert "PrivateNetwork" not in service  # it would hide can0
    # Priority over the computer's other work, but no real-time policy that could lock it up.
    assert int(service["Nice"]) < 0 and service["RestrictRealtime"] == "yes"
    assert "can0" in unit["Unit"]["After"]


def test_network_units_set_up_the_links() -> None:
    can0 = read_unit(ROOT / "service" / "80-can0.network")
    assert can0["Match"]["Name"] == "can0" and can0["CAN"]["BitRate"] == "500K"
    vcan = read_unit(ROOT / "service" / "80-vcan0.netdev")
    assert vcan["NetDev"]["Kind"] == "vcan" and vcan["NetDev"]["Name"] == "vcan0"


@needs_systemd
def test_systemd_analyze_verify_is_clean(tmp_path: Path) -> None:
    assert ANALYZE is not None, "systemd-analyze is required under CI=true"
    unit = unit_for_this_machine(tmp_path)
    run = subprocess.run(
        [ANALYZE, "verify", str(unit)], capture_output=True, text=True, check=False
    )
    assert run.returncode == 0, run.stderr
    complaints = [line for line in run.stderr.splitlines() if unit.name in line]
    assert complaints == [], complaints  # unknown keys only warn: treat any warning as failure


@needs_systemd
def test_hardening_exposure_is_low(tmp_path: Path) -> None:
    assert ANALYZE is not None, "systemd-analyze is required under CI=true"
    unit = unit_for_this_machine(tmp_path)
    run = subprocess.run(
        [ANALYZE, "security", "--offline=true", str(unit)],
        capture_output=True,
        text=True,
        check=False,
    )
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", run.stdout + run.stderr)
    assert match is not None, run.stdout + run.stderr
    assert float(match.group(1)) <= 2.5  # systemd rates ≤ 4.9 as OK; this unit measured 1.9
