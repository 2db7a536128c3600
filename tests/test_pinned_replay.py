"""Pinned behaviour: the reference journals under tests/refs/ replay identically through the loop.

openpilot's process replay, for this loop: each reference drive (:mod:`sim.reference_drives`)
was recorded once as a tick journal and committed; here every one is replayed through today's
:class:`~rpic_can.loop.ControlLoop` and must give the same request, status frame and decision
(tick index, state, fault, trusted sensors, forced faults, overruns) on every tick, and the same
final request. A failure names the first tick that differs. If the change of behaviour is
intended, regenerate the references with ``python3 dev.py update-refs`` and say why in the
commit.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from pathlib import Path

import pytest

from rpic_can.config import ServiceConfig
from rpic_can.journal import TickEntry, read_journal
from rpic_can.replay import ReplayTick, replay_journal
from rpic_can.safety import FaultCode, GateState
from sim.closed_loop import simulate
from sim.reference_drives import REFERENCE_DRIVES, reference_path

ROOT = Path(__file__).resolve().parents[1]
REFS = ROOT / "tests" / "refs"
SENSORS = ("FL", "FR", "RL", "RR", "GNSS")


def describe(tick: ReplayTick) -> str:
    what = []
    if tick.request_match is False:
        what.append(f"request {tick.data.hex()} (journal {tick.logged_data!r})")
    if tick.status_match is False:
        what.append("status frame")
    if tick.decision_match is False:
        what.append(
            f"decision state={tick.state.name} fault={tick.fault.name} "
            f"trusted={tick.trusted_mask:05b} forced={tick.forced}"
        )
    return f"k={tick.k} (t={tick.t_s:.2f} s): " + "; ".join(what)


@pytest.mark.parametrize("name", sorted(REFERENCE_DRIVES))
def test_the_reference_journal_replays_identically(name: str) -> None:
    path = reference_path(REFS, name)
    assert path.is_file(), f"{path}: missing; make it with python3 dev.py update-refs"
    replay = replay_journal(read_journal(path))
    rows = replay.run()
    summary = replay.summary
    assert summary.exact and len(rows) >= 500, (summary.exact, len(rows))
    assert summary.compared == len(rows) and summary.status_compared >= 40
    first = summary.first_difference
    assert first is None, (
        f"{path.name}: behaviour changed; first difference at {describe(first)}. If intended, "
        "run python3 dev.py update-refs and say why in the commit"
    )
    assert all(row.decision_match for row in rows)
    assert summary.final_match and summary.clean_stop, summary.notes


def entries(name: str) -> list[TickEntry]:
    return list(read_journal(reference_path(REFS, name)))


def trusted_share(ticks: list[TickEntry], sensor: str) -> float:
    bit = SENSORS.index(sensor)
    return sum((e.trusted_mask >> bit) & 1 for e in ticks) / len(ticks)


def test_each_reference_drive_shows_what_it_is_there_for() -> None:
    """A reference that no longer exercises its case pins nothing: check each one's content."""
    for name in REFERENCE_DRIVES:
        ticks = entries(name)
        assert sum(e.state is GateState.ENGAGED for e in ticks) > 300, name
        assert all(e.status is not None for e in ticks if e.k % 10 == 0), name
    late = [e for e in entries("biased_wheel") if e.now_s >= 2.5]
    assert trusted_share(late, "FL") == 0.0 and trusted_share(late, "FR") > 0.5
    late = [e for e in entries("ramping_gnss") if e.now_s >= 3.0]
    assert trusted_share(late, "GNSS") == 0.0 and trusted_share(late, "FL") > 0.5
    flood = entries("overrun_flood")
    assert flood[-1].overruns >= 30 and len(flood) < 600
    overrun = [e for e in flood if e.forced]
    assert [(f.at, f.fault) for e in overrun for f in e.forced] == [
        ("before", FaultCode.LOOP_OVERRUN)
    ]
    assert overrun[0].state is GateState.FAULT
    assert any(e.state is GateState.ENGAGED for e in flood if e.now_s > overrun[0].now_s)
    states = [e.state for e in entries("brake_disengage")]
    changes = [b for a, b in itertools.pairwise(states) if a is not b]
    assert changes == [GateState.STANDBY, GateState.ENGAGED, GateState.STANDBY, GateState.ENGAGED]


def test_a_change_of_behaviour_fails_the_replay_naming_the_first_tick() -> None:
    """The pin can fail: the same journal under a slower gate rate limit differs, and says
    where (the first engaged tick that ramps the torque)."""
    path = reference_path(REFS, "no_attack")
    changed = ServiceConfig.model_validate({"safety": {"rate_limit_nm_per_s": 500.0}})
    replay = replay_journal(read_journal(path), changed)
    replay.run()
    first = replay.summary.first_difference
    assert first is not None and first.request_match is False
    engaged = next(e for e in entries("no_attack") if e.state is GateState.ENGAGED)
    assert first.k >= engaged.k and math.isfinite(first.torque_nm)


def test_a_simulated_journal_replays_exactly_with_the_cli(tmp_path: Path) -> None:
    """``simulate(..., journal=PATH)`` writes what ``rpic-can replay --check`` reproduces."""
    drive = REFERENCE_DRIVES["overrun_flood"]
    path, csv = tmp_path / "sim.jsonl", tmp_path / "replayed.csv"
    ticks = simulate(
        ServiceConfig(),
        drive.script,
        3.0,
        stall_s=drive.stall_s,
        attacks=drive.attacks,
        journal=path,
    )
    run = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "replay", str(path), "--check", "--out", str(csv)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr
    rows = [line for line in csv.read_text().splitlines() if not line.startswith("#")]
    assert len(rows) == len(ticks) + 1  # the column names, then every tick
    assert any(t.output.skipped for t in ticks) and any(t.output.status for t in ticks)
