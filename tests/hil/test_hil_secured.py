"""HIL, authenticated frames (issue 14), with the car engaged on a 3 % hill. The daemon, the
vehicle ECU and the attacker (``sim attack``) are separate processes on the VM's vcan, which
carries CAN FD.

* ``spoof``: a bus node without keys impersonates all four wheels, the GNSS and the powertrain
  (its applied-torque frames, to the daemon) and the daemon itself (torque requests, to the
  powertrain), three frames behind each genuine one. On the classic profile the lie reaches the
  car: it runs away from its set speed, or the cruise faults out (both are an attack that
  worked). On the secured profile (``[security] mode = "secoc"``, the vehicle with
  ``--secoc-key``) every spoofed frame the daemon hears is dropped as ``mac``, the powertrain
  ignores every spoofed request (``mac``), and the car holds its set speed as without the
  attack.
* ``replay``: a recorder sends 10 s of genuine secured frames (every message and its syncs)
  again: every one is dropped as ``freshness``, by the daemon and by the powertrain, and the car
  holds.

The journals replay exactly without the key.
"""

from __future__ import annotations

import re
import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from hil.harness import (
    STEADY_SCRIPT,
    TICK_S,
    Process,
    Witness,
    assert_holds,
    hold_timeline,
    kill_leftovers,
    read_truth,
    replay_journal,
    start_attacker,
    start_daemon,
    start_vehicle,
)
from rpic_can.codec import Codec
from rpic_can.journal import TickEntry, read_journal
from rpic_can.keys import write_key_file
from rpic_can.safety import GateState
from rpic_can.secure_bus import sync_id
from rpic_can.service import OWN_MESSAGES
from sim.spoofer import TARGETS

HILL_SCRIPT = (
    STEADY_SCRIPT
    + """
[[event]]
time_s = 10.0
grade_percent = 3.0
"""
)
"""The steady drive (engaged at 14 m/s at 8 s) onto a 3 % hill at 10 s."""

DRIVE_S = 42.0  # the car outlives the attack (14 + 18 s) and the daemon, with room
ATTACK_AT_S = 14.0  # engaged at 8 s, on the hill from 10 s, settled by then
SPOOF_FOR_S = 18.0
LIE_MPS, LIE_RAMP_S, LIE_NM = -3.0, 3.0, 1500.0
RECORD_S = 10.0  # replay: records 10 s, then sends the recording again
SET_SPEED = 14.0
CODEC = Codec()


def attacked_drive(
    tmp_path: Path, channel: str, kind: str, attack: str, secured: bool, witness: Witness
) -> tuple[list[TickEntry], list[dict[str, float]], Process, Process, Process, float]:
    """The hill drive with ``sim attack --kind KIND ATTACK`` from ATTACK_AT_S; the daemon's
    journal, the truth, the three processes (stopped) and the attack's start on
    CLOCK_MONOTONIC (the clock of the journal's ``now_s`` and the truth's ``monotonic_s``), s.
    ``witness`` is handed the daemon's log and the truth before anything is judged."""
    journal = tmp_path / "journal.jsonl"
    extra = ""
    vehicle_args: tuple[str, ...] = ()
    if secured:
        key = tmp_path / "secoc.key"
        write_key_file(key)
        extra = f'\n[security]\nmode = "secoc"\nkey_file = "{key}"\n'
        vehicle_args = ("--secoc-key", str(key))
    daemon = start_daemon(tmp_path, channel, journal, extra)
    attacker: Process | None = None
    vehicle: Process | None = None
    try:
        attacker = start_attacker(tmp_path, channel, kind, f"{attack} --start 3600")
        vehicle, truth_csv = start_vehicle(tmp_path, channel, HILL_SCRIPT, DRIVE_S, *vehicle_args)
        time.sleep(ATTACK_AT_S)
        attacker.proc.send_signal(signal.SIGUSR1)
        attacker.wait_for("attack: injecting", 60.0)
        attack_at = time.monotonic()
        assert attacker.finish(SPOOF_FOR_S + 120) == 0
        time.sleep(2.0)
        # Stopped while the car still drives (a car that stops sending faults the daemon,
        # which is not what these drives judge).
        daemon_rc = daemon.stop(signal.SIGTERM)
        assert vehicle.finish(DRIVE_S + 120) == 0
    finally:
        kill_leftovers(daemon, attacker, vehicle)
    # Forged and replayed frames are dropped before their counters are looked at (mac,
    # freshness); on the classic bus the spoofer breaks the genuine frames' counters on purpose.
    witness.saw("".join(daemon.lines), truth_csv, counters_are_the_cars=secured)
    assert daemon_rc == 0, "".join(daemon.lines)
    entries = [e for e in read_journal(journal) if isinstance(e, TickEntry)]
    return entries, read_truth(truth_csv), daemon, vehicle, attacker, attack_at


def spoofed_drive(
    tmp_path: Path, channel: str, secured: bool, witness: Witness
) -> tuple[list[TickEntry], list[dict[str, float]], Process, Process, Process, float]:
    """:func:`attacked_drive` with the spoofer on every message it can impersonate."""
    attack = (
        f"--offset {LIE_MPS} --torque-offset {LIE_NM} --ramp-s {LIE_RAMP_S} "
        f"--duration {SPOOF_FOR_S} --targets {','.join(TARGETS)}"
    )
    # Classic: one behind each genuine frame (the next counter, taken); secured: three.
    attack += " --secured --copies 3" if secured else " --copies 1"
    return attacked_drive(tmp_path, channel, "spoof", attack, secured, witness)


def sent_by(attacker: Process) -> int:
    match = re.search(r"attack: sent (\d+) frames", "".join(attacker.lines))
    assert match is not None, "".join(attacker.lines)
    return int(match.group(1))


def sent_by_message(attacker: Process, what: str) -> dict[str, int]:
    """The attacker's own count of the frames it sent, by message (``what``: "spoofed" or
    "replayed"; a replayed sync frame is "sync NAME")."""
    match = re.search(rf"attack: {what} by message: (.*)", "".join(attacker.lines))
    assert match is not None, "".join(attacker.lines)
    out = {}
    for item in match.group(1).split(", "):
        name, _, count = item.rpartition("=")
        out[name] = int(count)
    return out


def rejected_by_vehicle(vehicle: Process) -> Counter[str]:
    """The powertrain's count of the torque requests it ignored, by reason."""
    match = re.search(r"torque requests rejected: (.*)", "".join(vehicle.lines))
    assert match is not None, "".join(vehicle.lines)
    out: Counter[str] = Counter()
    if match.group(1).strip() != "none":
        for item in match.group(1).strip().split(", "):
            reason, _, count = item.partition("=")
            out[reason] = int(count)
    return out


def frame_id(name: str) -> int:
    """A message's arbitration id, or its sync id for "sync NAME"."""
    if name.startswith("sync "):
        return sync_id(CODEC.spec(name.removeprefix("sync ")).frame_id)
    return CODEC.spec(name).frame_id


SYNC_WAITS = round(1.0 / TICK_S) + 1
"""The daemon's requests the powertrain cannot take before it heard the daemon's first sync
(the car starts after the daemon). A sync is due one sync period (1 s) after the tick that sent
the last one (``SecureLink.syncs_due``, on the daemon's clock), so when that tick started a few
ms later than a tick ten periods on, the sync goes out one tick later: up to 1/TICK_S + 1
requests between two syncs. Measured: 11, in a replay drive with no deadline skipped."""


def assert_held_engaged(
    entries: list[TickEntry],
    truth: list[dict[str, float]],
    replayed: list[dict[str, str]],
    start: float,
    end: float,
    log: str,
) -> None:
    """Engaged on every tick from ``start`` to ``end`` (CLOCK_MONOTONIC s), holding its set
    speed on the hill, with no fault logged. ``replayed``: the journal's replay, for the
    timeline a failed hold prints."""
    assert "FAULT" not in log and "received frames by verdict" in log, log
    during = [e for e in entries if start <= e.now_s <= end]
    assert len(during) > 100 and all(e.state is GateState.ENGAGED for e in during), log
    hold = [r["speed_mps"] for r in truth if start + 1.0 <= r["monotonic_s"] <= end]
    assert min(r["grade_percent"] for r in truth if start <= r["monotonic_s"] <= end) == 3.0
    why = f"{log}{hold_timeline(truth, replayed, start - 2.0, end)}"
    assert_holds(hold, SET_SPEED, why)


@pytest.mark.vcan
def test_on_the_classic_bus_the_spoofers_lie_reaches_the_car(
    tmp_path: Path, channel: str, witness: Witness
) -> None:
    entries, truth, _, _, attacker, spoof_at = spoofed_drive(tmp_path, channel, False, witness)
    assert sent_by(attacker) > 0
    end = spoof_at + SPOOF_FOR_S
    # The car, fooled into believing it is slow and pushed by forged requests, runs away from
    # its set speed ...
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
    tmp_path: Path, channel: str, witness: Witness
) -> None:
    entries, truth, daemon, vehicle, attacker, spoof_at = spoofed_drive(
        tmp_path, channel, True, witness
    )
    log = "".join(daemon.lines)
    spoofed = sent_by_message(attacker, "spoofed")
    assert sum(spoofed.values()) == sent_by(attacker) and min(spoofed.values()) > 0, spoofed
    dropped = Counter((i, reason) for e in entries for i, reason, _ in e.dropped)
    print(f"secured bus: spoofed {spoofed}; the daemon dropped {dict(dropped)}")
    assert {reason for _, reason in dropped} == {"mac"}, dropped
    # Every forged frame of a message the daemon receives is dropped as mac, nothing else is.
    for name, sent in spoofed.items():
        if name not in OWN_MESSAGES:
            assert dropped[frame_id(name), "mac"] == sent, (name, sent, dropped)
    assert sum(dropped.values()) == sum(n for m, n in spoofed.items() if m not in OWN_MESSAGES)
    # Every forged torque request is ignored by the powertrain (and counted there).
    rejected = rejected_by_vehicle(vehicle)
    print(f"the powertrain ignored: {dict(rejected)}")
    assert rejected["mac"] == spoofed["TORQUE_REQUEST"], (rejected, spoofed)
    assert set(rejected) <= {"mac", "freshness"} and rejected["freshness"] <= SYNC_WAITS, rejected
    replayed = replay_journal(tmp_path, tmp_path / "journal.jsonl")
    assert len(replayed) == len(entries)
    assert_held_engaged(entries, truth, replayed, spoof_at, spoof_at + SPOOF_FOR_S, log)


@pytest.mark.vcan
def test_on_the_secured_bus_replayed_genuine_frames_are_dropped_and_the_car_holds(
    tmp_path: Path, channel: str, witness: Witness
) -> None:
    attack = f"--record-s {RECORD_S}"
    entries, truth, daemon, vehicle, attacker, replay_at = attacked_drive(
        tmp_path, channel, "replay", attack, True, witness
    )
    log = "".join(daemon.lines)
    replayed = sent_by_message(attacker, "replayed")
    print(f"replayed: {replayed}")
    assert sum(replayed.values()) == sent_by(attacker), replayed
    # 10 s of two 50 Hz wheel messages in the VM, the GNSS, the powertrain, the cruise
    # command, the daemon's requests, and the syncs: all of them, each seen and sent again.
    inputs = [n for n in TARGETS if n != "TORQUE_REQUEST"] + ["CRUISE_COMMAND"]
    for name in (*inputs, "TORQUE_REQUEST", *(f"sync {n}" for n in inputs)):
        assert replayed.get(name, 0) > 0, (name, replayed)
    dropped = Counter((i, reason) for e in entries for i, reason, _ in e.dropped)
    print(f"the daemon dropped {dict(dropped)}")
    assert {reason for _, reason in dropped} == {"freshness"}, dropped
    to_daemon = {
        name: n for name, n in replayed.items() if name.removeprefix("sync ") not in OWN_MESSAGES
    }
    for name, sent in to_daemon.items():
        assert dropped[frame_id(name), "freshness"] == sent, (name, sent, dropped)
    assert sum(dropped.values()) == sum(to_daemon.values())
    # The powertrain takes none of the daemon's old requests (nor their old syncs).
    rejected = rejected_by_vehicle(vehicle)
    old_requests = replayed["TORQUE_REQUEST"] + replayed.get("sync TORQUE_REQUEST", 0)
    print(f"the powertrain ignored: {dict(rejected)} ({old_requests} replayed requests)")
    assert set(rejected) == {"freshness"}, rejected
    assert old_requests <= rejected["freshness"] <= old_requests + SYNC_WAITS, rejected
    replayed_ticks = replay_journal(tmp_path, tmp_path / "journal.jsonl")
    assert len(replayed_ticks) == len(entries)
    assert_held_engaged(entries, truth, replayed_ticks, replay_at, replay_at + 2 * RECORD_S, log)
