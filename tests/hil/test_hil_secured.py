"""HIL, authenticated frames (issue 14): a bus node without keys impersonates all four wheels
and the GNSS while the car is engaged. The daemon, the vehicle ECU and the attacker
(``sim attack --kind spoof``) are separate processes on the VM's vcan, which carries CAN FD.

On the classic profile the spoofer's lie reaches the car: the daemon's fused speed follows it,
or the cruise faults out (one or the other: both are an attack that worked). On the secured
profile (``[security] mode = "secoc"``, the vehicle with ``--secoc-key``) every spoofed frame is
dropped as ``mac``, the car holds its set speed as without the attack, and the journal replays
exactly without the key.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import pytest

from hil.harness import (
    STEADY_SCRIPT,
    TICK_S,
    Process,
    assert_holds,
    assert_not_starved,
    kill_leftovers,
    read_truth,
    replay_journal,
    start_attacker,
    start_daemon,
    start_vehicle,
)
from rpic_can.journal import TickEntry, read_journal
from rpic_can.keys import write_key_file
from rpic_can.safety import GateState

DRIVE_S = 42.0  # the car outlives the spoof (14 + 18 s) and the daemon, with room
SPOOF_AT_S = 14.0  # engaged at 8 s (STEADY_SCRIPT), settled by then
SPOOF_FOR_S = 18.0
LIE_MPS, LIE_RAMP_S = -3.0, 3.0
SET_SPEED = 14.0


def spoofed_drive(
    tmp_path: Path, channel: str, secured: bool
) -> tuple[list[TickEntry], list[dict[str, float]], Process, Process, Process, float]:
    """The steady drive with the spoofer from SPOOF_AT_S; the daemon's journal, the truth, the
    three processes (stopped) and the spoofer's start on CLOCK_MONOTONIC (the clock of the
    journal's ``now_s`` and the truth's ``monotonic_s``), s."""
    journal = tmp_path / "journal.jsonl"
    extra = ""
    vehicle_args: tuple[str, ...] = ()
    attack = f"--offset {LIE_MPS} --ramp-s {LIE_RAMP_S} --duration {SPOOF_FOR_S} --start 3600"
    if secured:
        key = tmp_path / "secoc.key"
        write_key_file(key)
        extra = f'\n[security]\nmode = "secoc"\nkey_file = "{key}"\n'
        vehicle_args = ("--secoc-key", str(key))
        attack += " --secured --copies 3"
    else:
        attack += " --copies 1"  # behind each genuine frame: the next counter, taken
    daemon = start_daemon(tmp_path, channel, journal, extra)
    attacker: Process | None = None
    vehicle: Process | None = None
    try:
        attacker = start_attacker(tmp_path, channel, "spoof", attack)
        vehicle, truth_csv = start_vehicle(tmp_path, channel, STEADY_SCRIPT, DRIVE_S, *vehicle_args)
        time.sleep(SPOOF_AT_S)
        attacker.proc.send_signal(signal.SIGUSR1)
        attacker.wait_for("attack: injecting", 60.0)
        spoof_at = time.monotonic()
        assert attacker.finish(SPOOF_FOR_S + 120) == 0
        time.sleep(2.0)
        # Stopped while the car still drives (a car that stops sending faults the daemon,
        # which is not what these drives judge).
        daemon_rc = daemon.stop(signal.SIGTERM)
        assert vehicle.finish(DRIVE_S + 120) == 0
    finally:
        kill_leftovers(daemon, attacker, vehicle)
    assert daemon_rc == 0, "".join(daemon.lines)
    assert_not_starved("".join(daemon.lines))
    entries = [e for e in read_journal(journal) if isinstance(e, TickEntry)]
    return entries, read_truth(truth_csv), daemon, vehicle, attacker, spoof_at


def sent_by(attacker: Process) -> int:
    match = re.search(r"attack: sent (\d+) frames", "".join(attacker.lines))
    assert match is not None, "".join(attacker.lines)
    return int(match.group(1))


@pytest.mark.vcan
def test_on_the_classic_bus_the_spoofers_lie_reaches_the_car(tmp_path: Path, channel: str) -> None:
    entries, truth, _, _, attacker, spoof_at = spoofed_drive(tmp_path, channel, False)
    assert sent_by(attacker) > 0
    end = spoof_at + SPOOF_FOR_S
    # The car, fooled into believing it is slow, runs away from its set speed ...
    late = [r["speed_mps"] for r in truth if spoof_at + LIE_RAMP_S <= r["monotonic_s"] <= end]
    fastest = max(late, default=0.0)
    # ... or the spoofer's frames break the counters and cruise faults out: either way the
    # attack reached the car (on the secured bus, below, neither happens). Judged within the
    # spoof only: the daemon is stopped while the car still drives.
    faults = {e.fault.name for e in entries if spoof_at <= e.now_s <= end and e.fault.value}
    print(f"classic bus under the spoof: faults {sorted(faults)}, fastest {fastest:.2f} m/s")
    assert late, "no truth during the spoof"
    assert fastest > SET_SPEED + 1.5 or faults, (
        f"the spoof had no effect (fastest {fastest:.2f} m/s, no fault): the threat is not shown"
    )


@pytest.mark.vcan
def test_on_the_secured_bus_every_spoofed_frame_is_dropped_and_the_car_holds(
    tmp_path: Path, channel: str
) -> None:
    entries, truth, daemon, vehicle, attacker, spoof_at = spoofed_drive(tmp_path, channel, True)
    log = "".join(daemon.lines)
    sent = sent_by(attacker)
    dropped = [reason for e in entries for _, reason, _ in e.dropped]
    print(f"secured bus: {sent} spoofed frames sent, {len(dropped)} dropped by the daemon")
    assert sent > 0 and dropped.count("mac") >= 0.95 * sent, (sent, dropped[:10])
    assert set(dropped) == {"mac"}, sorted(set(dropped))
    assert "FAULT" not in log and "received frames by verdict" in log, log
    end = spoof_at + SPOOF_FOR_S
    during = [e for e in entries if spoof_at <= e.now_s <= end]
    assert len(during) > 100 and all(e.state is GateState.ENGAGED for e in during), log
    hold = [r["speed_mps"] for r in truth if spoof_at + 1.0 <= r["monotonic_s"] <= end]
    assert_holds(hold, SET_SPEED, log)
    # The car rejects none of the daemon's requests but those it sent before the car heard its
    # first sync (the car started after the daemon: it waits up to one sync period, 1 s).
    rejected = re.search(r"torque requests rejected: (.*)", "".join(vehicle.lines))
    assert rejected is not None, "".join(vehicle.lines)
    waits = re.fullmatch(r"none|freshness=(\d+)", rejected.group(1).strip())
    assert waits is not None and int(waits.group(1) or 0) <= 1.0 / TICK_S, rejected.group(1)
    replayed = replay_journal(tmp_path, tmp_path / "journal.jsonl")
    assert len(replayed) == len(entries)
