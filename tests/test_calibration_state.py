"""The learnt wheel calibration kept across restarts: document, file, daemon, journal, replay."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import pytest

from rpic_can.calibration_store import load_state, move_aside, save_state
from rpic_can.config import parse_config
from rpic_can.journal import read_journal
from rpic_can.replay import replay_journal
from rpic_can.sdnotify import Notifier
from rpic_can.sensor_compensation import CompensationConfig, WheelCalibration
from rpic_can.service import CruiseService, preflight
from sim.closed_loop import simulate
from sim.fleet import get_car
from sim.honest_drives import honest_config, honest_drive

WHEELS = ("FL", "FR", "RL", "RR")


def _learnt() -> WheelCalibration:
    cal = WheelCalibration(CompensationConfig(), WHEELS)
    cal.scales = [0.98, 1.0, 1.001, 1.02]
    cal.slip_per_knm = [0.02, 0.019, 0.0, 0.0]
    return cal


def test_a_calibration_survives_its_document() -> None:
    state = json.loads(json.dumps(_learnt().state()))
    again = WheelCalibration(CompensationConfig(), WHEELS)
    again.restore(state)
    assert again.scales == [0.98, 1.0, 1.001, 1.02]
    assert again.slip_per_knm == [0.02, 0.019, 0.0, 0.0]
    assert again.state() == state


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"version": 2}, "version"),
        ({"wheels": ["FL", "FR", "RL"]}, "wheels"),
        ({"scales": [1.0, 1.0, 1.0]}, "scales"),
        ({"scales": [1.0, "x", 1.0, 1.0]}, "scales"),
        ({"slip_per_knm": [0.0, math.nan, 0.0, 0.0]}, "slip_per_knm"),
        ({"learnt_s": None}, "learnt_s"),
    ],
)
def test_a_bad_document_is_refused_naming_the_field_and_nothing_changes(
    change: dict[str, object], field: str
) -> None:
    state = {**_learnt().state(), **change}
    cal = _learnt()
    before = cal.state()
    with pytest.raises(ValueError, match=field):
        cal.restore(state)
    assert cal.state() == before


def test_restored_values_obey_this_configurations_bounds() -> None:
    state = {**_learnt().state(), "scales": [0.5, 1.0, 1.0, 1.5], "slip_per_knm": [1, 0, 0, 0]}
    cal = WheelCalibration(CompensationConfig(calibration_range=0.03, slip_per_knm=0.03), WHEELS)
    cal.restore(state)
    assert cal.scales == [0.97, 1.0, 1.0, 1.03]
    assert cal.slip_per_knm == [0.03, 0.0, 0.0, 0.0]


def test_the_file_is_written_whole_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / "calibration.json"
    assert load_state(path) is None
    save_state(path, _learnt().state())
    assert load_state(path) == _learnt().state()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]  # no temp left


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", ""])
def test_an_unreadable_file_is_an_error_naming_it(tmp_path: Path, text: str) -> None:
    path = tmp_path / "calibration.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="calibration.json"):
        load_state(path)
    bad = move_aside(path)
    assert bad is not None and bad.read_text() == text and not path.exists()


def _service(tmp_path: Path, name: str) -> CruiseService:
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": f"{name}-{time.monotonic_ns()}"},
            "compensation": {"state_path": str(tmp_path / "calibration.json")},
            "journal": {"path": str(tmp_path / "journal.jsonl")},
        }
    )
    return CruiseService(config, notifier=Notifier({}))


def test_the_daemon_restores_at_start_saves_at_stop_and_journals_what_it_started_from(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "calibration.json"
    save_state(path, _learnt().state())
    caplog.set_level(logging.INFO, logger="rpic_can.service")
    service = _service(tmp_path, "cal")
    assert service.cruise.calibration.scales == [0.98, 1.0, 1.001, 1.02]
    assert "wheel calibration: restored from" in caplog.text
    service.run(0.3)
    assert load_state(path) == service.cruise.calibration.state()
    header = read_journal([tmp_path / "journal.jsonl"]).header
    assert header.calibration is not None and header.calibration["scales"] == [
        0.98,
        1.0,
        1.001,
        1.02,
    ]


def test_a_broken_file_is_moved_aside_and_the_car_starts_uncalibrated(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "calibration.json"
    path.write_text('{"version": 1, "wheels": ["FL"]}')
    caplog.set_level(logging.INFO, logger="rpic_can.service")
    service = _service(tmp_path, "calbad")
    assert service.cruise.calibration.scales == [1.0] * 4
    assert (tmp_path / "calibration.json.bad").read_text() == '{"version": 1, "wheels": ["FL"]}'
    assert "wheels" in caplog.text and "learning from scratch" in caplog.text
    service.run(0.2)
    assert load_state(path) is not None  # a fresh document replaces it; the bad one is kept
    assert (tmp_path / "calibration.json.bad").exists()


def test_a_state_path_that_is_a_directory_is_never_moved(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``state_path`` naming the state directory itself (``/var/lib/rpic-can``) is a slip that
    must not cost the directory: check-config warns, the daemon runs uncalibrated and says the
    state cannot be kept, and the directory stays where it is with everything in it."""
    folder = tmp_path / "state"
    folder.mkdir()
    (folder / "journal.jsonl").write_text("{}\n")
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": f"caldir-{time.monotonic_ns()}"},
            "compensation": {"state_path": str(folder)},
        }
    )
    [warning] = preflight(config)
    assert f"compensation.state_path: {folder} is a directory" in warning, warning
    assert move_aside(folder) is None
    caplog.set_level(logging.INFO, logger="rpic_can.service")
    service = CruiseService(config, notifier=Notifier({}))
    service.run(0.2)
    assert folder.is_dir() and (folder / "journal.jsonl").read_text() == "{}\n"
    assert not (tmp_path / "state.bad").exists()
    assert "is a directory, not a state file" in caplog.text and "left in place" in caplog.text
    assert "cannot be saved" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state"]  # no .state.tmp left behind


def test_a_journal_replays_from_the_calibration_it_started_with(tmp_path: Path) -> None:
    """A run that starts from a learnt calibration replays identically, and would not from an
    uncalibrated start (the replay must take the header's calibration)."""
    car = get_car("nominal")
    config = honest_config("tyres", car)
    drive = honest_drive("tyres", car)
    learnt = _learnt().state()
    journal = tmp_path / "run.jsonl"
    simulate(config, drive.script, 20.0, seed=1, journal=journal, calibration=learnt)
    replayed = list(replay_journal(read_journal([journal])))
    assert replayed and all(t.decision_match for t in replayed)
    assert read_journal([journal]).header.calibration == learnt
    fresh = simulate(config, drive.script, 20.0, seed=1)
    warm = simulate(config, drive.script, 20.0, seed=1, calibration=learnt)
    assert [t.result.speeds_mps for t in fresh] != [t.result.speeds_mps for t in warm]
