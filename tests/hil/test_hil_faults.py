"""HIL faults: lying sensors, transport faults, a dead vehicle ECU and a bus flood, each with
the daemon, the vehicle ECU and the attacker as separate processes on a real vcan bus."""

from __future__ import annotations

import itertools
import json
import re
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.harness import (
    START_TIMEOUT_S,
    STARVED,
    STEADY_SCRIPT,
    TICK_S,
    Process,
    Witness,
    assert_holds,
    kill_leftovers,
    read_truth,
    replay_journal,
    start_attacker,
    start_daemon,
    start_vehicle,
    timeline,
)
from rpic_can.codec import Codec
from rpic_can.journal import read_journal
from sim.hil_drive import BUS_SILENCE_S, STALE_PERIODS

# The steady drive with a 3 % hill at 22 s and a set-speed step down at 30 s.
DRIVER_SCRIPT = (
    STEADY_SCRIPT
    + """
[[event]]
time_s = 22.0
grade_percent = 3.0

[[event]]
time_s = 30.0
set_speed_mps = 11.0
"""
)

ATTACK_DRIVE_S = 32.0
KILL_VEHICLE_AT_S = 28.0
CRC_FROM_S, CRC_FOR_S, CRC_RATE_HZ = 12.0, 10.0, 20.0


@pytest.mark.vcan
def test_compromised_wheel_bad_crc_frames_and_a_killed_vehicle_ecu(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object], witness: Witness
) -> None:
    """A biased FL wheel is excluded and tracking holds; bad-CRC frames are dropped and counted;
    when the vehicle ECU dies the service disengages and keeps sending the inactive request."""
    recorder = candump_recorder()
    daemon = start_daemon(tmp_path, channel)
    attacker: Process | None = None
    vehicle: Process | None = None
    try:
        # Started first so that its start-up is over when it is needed; SIGUSR1 starts it.
        attack_args = f"--message WHEEL_SPEEDS_REAR --rate-hz {CRC_RATE_HZ} --start 3600"
        attacker = start_attacker(
            tmp_path, channel, "bad-crc", f"{attack_args} --duration {CRC_FOR_S}"
        )
        vehicle, truth_csv = start_vehicle(
            tmp_path, channel, DRIVER_SCRIPT, ATTACK_DRIVE_S, "--attack", "FL:bias:2"
        )
        t0 = time.time()
        time.sleep(CRC_FROM_S)
        attacker.proc.send_signal(signal.SIGUSR1)
        attacker.wait_for("attack: injecting", 60.0)
        attack_start = time.time() - t0
        time.sleep(max(0.0, KILL_VEHICLE_AT_S - (time.time() - t0)))
        vehicle.proc.kill()  # the vehicle ECU dies mid-drive
        killed_at = time.time() - t0
        time.sleep(4.0)
        assert daemon.proc.poll() is None, "the service must keep running without the vehicle"
        assert attacker.finish(120) == 0
        daemon_rc = daemon.stop(signal.SIGTERM)
    finally:
        kill_leftovers(daemon, attacker, vehicle)
    frames = recorder.stop()  # type: ignore[attr-defined]
    log = "".join(daemon.lines)
    witness.saw(log, truth_csv)
    assert daemon_rc == 0, log

    codec = Codec()
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    status_id = codec.spec("RPIC_STATUS").frame_id
    status = [
        (f.timestamp_s - t0, codec.decode(status_id, f.data).signals)
        for f in frames
        if f.arbitration_id == status_id
    ]
    torque = [
        (f.timestamp_s - t0, codec.decode(torque_id, f.data).signals)
        for f in frames
        if f.arbitration_id == torque_id
    ]
    truth = read_truth(truth_csv)
    why = timeline(status, truth, daemon.lines)
    assert "STANDBY -> ENGAGED (engage)" in log, why

    # Engaged without a break from settling to the kill: neither the bias nor the bad frames
    # may disengage it.
    window = [s for t, s in status if 13.0 <= t <= KILL_VEHICLE_AT_S - 1]
    assert len(window) > 20 and all(s["STATE"] == 2 for s in window), why
    # The biased wheel: out of the fusion in nearly every engaged status frame.
    fl_trusted = sum(int(s["TRUSTED_MASK"]) & 1 for s in window) / len(window)
    assert fl_trusted < 0.05, f"FL trusted in {fl_trusted:.0%} of ticks\n{why}"
    hold = [r["speed_mps"] for r in truth if 18.0 <= r["time_s"] <= KILL_VEHICLE_AT_S - 1]
    assert_holds(hold, 14.0, why)  # through the hill at 22 s

    # Bad-CRC frames: dropped (the service stayed engaged through them, above) and counted.
    injected = CRC_RATE_HZ * CRC_FOR_S
    counted = [line for line in daemon.lines if "received frames by verdict" in line]
    assert counted, why
    crc = int(counted[-1].split("crc=")[1].split(",")[0])
    assert 0.8 * injected <= crc <= injected + 2, counted[-1]
    assert attack_start + CRC_FOR_S < KILL_VEHICLE_AT_S - 1

    # The dead vehicle ECU: the service disengages and keeps sending the inactive request.
    assert "ENGAGED -> FAULT" in log, why
    after = [s for t, s in torque if t >= killed_at + BUS_SILENCE_S + 0.5]
    assert len(after) >= 0.8 * 2.5 / TICK_S, why
    assert all(s == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0} for s in after), why


SENSOR_FAULT_SCRIPT = """
initial_speed_mps = 5.0

[[event]]
time_s = 0.5
driver_speed_mps = 9.0

[[event]]
time_s = 8.0
engage = true
set_speed_mps = 14.0

[[event]]
time_s = 22.0
brake_s = 1.0

[[event]]
time_s = 26.0
resume = true
"""
FRONT_SILENT_AT_S, ALL_SILENT_AT_S, FAULTS_DRIVE_S = 16.0, 32.0, 36.0
BRAKE_AT_S = 22.0
WHEEL_STALE_S = STALE_PERIODS * 0.01  # hil_config: stale_periods × the wheel frames' 10 ms


@pytest.mark.vcan
def test_gnss_ramp_stopped_sensors_and_brake_on_a_real_bus(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object], witness: Witness
) -> None:
    """A ramping GNSS is excluded; a stopped wheel message leaves the fusion and control goes on;
    the brake gives the inactive request on the next tick; all speed frames stopped give it
    on the first tick past the staleness threshold (the daemon's own clock, from its journal),
    and that frame is on the bus."""
    recorder = candump_recorder()
    journal = tmp_path / "journal.jsonl"
    daemon = start_daemon(tmp_path, channel, journal)
    vehicle: Process | None = None
    try:
        faults = (
            f"--attack GNSS:ramp:0.5 --silence WHEEL_SPEEDS_FRONT@{FRONT_SILENT_AT_S} "
            f"--silence WHEEL_SPEEDS_REAR@{ALL_SILENT_AT_S} --silence GNSS_SPEED@{ALL_SILENT_AT_S}"
        )
        vehicle, truth_csv = start_vehicle(
            tmp_path, channel, SENSOR_FAULT_SCRIPT, FAULTS_DRIVE_S, *faults.split()
        )
        t0 = time.time()
        assert vehicle.finish(FAULTS_DRIVE_S + START_TIMEOUT_S) == 0
        daemon_rc = daemon.stop(signal.SIGTERM)
    finally:
        kill_leftovers(daemon, vehicle)
    frames = recorder.stop()  # type: ignore[attr-defined]
    log = "".join(daemon.lines)
    witness.saw(log, truth_csv, counters_are_the_cars=True)
    assert daemon_rc == 0, log

    codec = Codec()
    ids = {name: codec.spec(name).frame_id for name in codec_names()}

    def decoded(name: str) -> list[tuple[float, dict[str, float]]]:
        return [
            (f.timestamp_s - t0, codec.decode(ids[name], f.data).signals)
            for f in frames
            if f.arbitration_id == ids[name]
        ]

    status, torque = decoded("RPIC_STATUS"), decoded("TORQUE_REQUEST")
    cruise, rear = decoded("CRUISE_COMMAND"), decoded("WHEEL_SPEEDS_REAR")

    # GNSS ramping away at 0.5 m/s per s: out of the fusion in nearly every engaged tick.
    engaged = [s for t, s in status if 12.0 <= t <= BRAKE_AT_S - 0.5 and s["STATE"] == 2]
    assert len(engaged) > 20
    assert sum(int(s["TRUSTED_MASK"]) >> 4 & 1 for s in engaged) / len(engaged) < 0.05
    truth = read_truth(truth_csv)
    hold = [r["speed_mps"] for r in truth if 13.0 <= r["time_s"] <= BRAKE_AT_S - 0.5]
    assert_holds(hold, 14.0, "")

    # Front wheel frames stopped: FL and FR leave the fusion; RL, RR (and GNSS) keep it engaged.
    gone_from = FRONT_SILENT_AT_S + WHEEL_STALE_S + 0.5  # stale, and a status frame later
    front_gone = [s for t, s in status if gone_from <= t <= BRAKE_AT_S - 0.5]
    assert front_gone and all(
        s["STATE"] == 2 and int(s["TRUSTED_MASK"]) & 0b11 == 0 for s in front_gone
    )

    # Brake: the inactive request on the next tick after the first frame that carries it.
    brake_t = next(t for t, s in cruise if s["BRAKE_PRESSED"])
    after_brake = [s for t, s in torque if t > brake_t]
    first_inactive = next(i for i, s in enumerate(after_brake) if not s["REQUEST_ACTIVE"])
    assert first_inactive <= 1, f"{first_inactive} active requests after the brake frame"
    assert "ENGAGED -> STANDBY (brake)" in log and "STANDBY -> ENGAGED (resume)" in log, log

    # All speed frames stopped: the inactive request on the first tick whose time is past the
    # last rear-wheel frame's receive time plus the staleness threshold — both on the daemon's
    # clock, from its journal, so a slow or busy VM cannot move the verdict (a late tick is late
    # for both). The bus, recorded independently, carries that very frame after the last one.
    last_rear = max(t for t, _ in rear)
    assert any(s["REQUEST_ACTIVE"] for t, s in torque if BRAKE_AT_S + 5 < t < last_rear)
    rear_id = ids["WHEEL_SPEEDS_REAR"]
    ticks = list(read_journal(journal))
    rear_stamp = max(stamp for tick in ticks for i, _, stamp in tick.frames if i == rear_id)
    after = [tick for tick in ticks if tick.now_s > rear_stamp]
    stale_tick = next(tick for tick in after if tick.now_s - rear_stamp > WHEEL_STALE_S)
    inactive_tick = next(tick for tick in after if not tick.torque.signals["REQUEST_ACTIVE"])
    assert inactive_tick.k <= stale_tick.k, (
        f"the wheels went stale at k={stale_tick.k} ({stale_tick.now_s - rear_stamp:.3f} s after "
        f"the last rear frame), the request went inactive at k={inactive_tick.k}"
    )
    requests_after = [
        bytes(f.data)
        for f in frames
        if f.arbitration_id == ids["TORQUE_REQUEST"] and f.timestamp_s - t0 > last_rear
    ]
    assert inactive_tick.torque.data in requests_after
    assert "ENGAGED -> FAULT (too_few_speed_sensors)" in log, log


def codec_names() -> tuple[str, ...]:
    return ("RPIC_STATUS", "TORQUE_REQUEST", "CRUISE_COMMAND", "WHEEL_SPEEDS_REAR")


FLOOD_FROM_S, FLOOD_FOR_S, FLOOD_RATE_HZ, FLOOD_DRIVE_S = 14.0, 10.0, 4000.0, 30.0


@pytest.mark.vcan
def test_a_bus_flood_leaves_the_service_on_its_deadlines(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object], witness: Witness
) -> None:
    """10 s of id 0x000 asked at 4000 frames/s (what a 500 kbit/s bus carries) while engaged:
    the service keeps its deadlines — it reports its overruns in the status frame, the journal
    and the log — stays engaged, and the car holds its speed. (On a real bus the flood would
    win arbitration and starve the sensors instead; vcan has no arbitration.)"""
    journal = tmp_path / "journal.jsonl"
    recorder = candump_recorder()
    daemon = start_daemon(tmp_path, channel, journal)
    attacker: Process | None = None
    vehicle: Process | None = None
    try:
        attack_args = f"--rate-hz {FLOOD_RATE_HZ:g} --start 3600 --duration {FLOOD_FOR_S}"
        attacker = start_attacker(tmp_path, channel, "flood", attack_args)
        vehicle, truth_csv = start_vehicle(tmp_path, channel, STEADY_SCRIPT, FLOOD_DRIVE_S)
        t0 = time.monotonic()
        time.sleep(FLOOD_FROM_S)
        attacker.proc.send_signal(signal.SIGUSR1)
        attacker.wait_for("attack: injecting", 60.0)
        flood_start = time.monotonic()
        assert attacker.finish(FLOOD_FOR_S + 120) == 0
        flood_end = time.monotonic()
        assert vehicle.finish(FLOOD_DRIVE_S + START_TIMEOUT_S) == 0
        daemon_rc = daemon.stop(signal.SIGTERM)
    finally:
        kill_leftovers(daemon, attacker, vehicle)
    frames = recorder.stop()  # type: ignore[attr-defined]
    log = "".join(daemon.lines)
    witness.saw(log, truth_csv)
    assert daemon_rc == 0, log
    # The attacker floods for FLOOD_FOR_S of its own clock; what it takes beyond that to start
    # injecting and to exit is the VM's scheduling (quiet: well under a second).
    assert flood_end - t0 < FLOOD_DRIVE_S - 2, (
        f"{STARVED}: the attacker's {FLOOD_FOR_S:g} s flood took "
        f"{flood_end - flood_start:.1f} s and ended {flood_end - t0:.1f} s into the "
        f"{FLOOD_DRIVE_S:g} s drive; the flood must end 2 s before the drive does"
    )

    # The flood happened: the attacker's count, and candump saw them on the bus.
    sent_line = next(line for line in attacker.lines if "attack: sent" in line)
    sent = int(sent_line.split("sent ")[1].split()[0])
    flooded = sum(1 for f in frames if f.arbitration_id == 0)
    print(f"flood: {sent} frames sent in {flood_end - flood_start:.1f} s, candump saw {flooded}")
    assert sent >= 0.95 * FLOOD_RATE_HZ * FLOOD_FOR_S, sent_line
    # The emulated VM's kernel sends (or candump keeps) about 1650 of the 4000 frames/s asked
    # for; that is still six times the bus's normal traffic. Ask for a quarter of the rate.
    # candump does nothing but write what it receives: when it cannot keep a quarter, the VM
    # did not give its receivers the CPU (on a loaded host it kept 6213 of 40048, and the
    # daemon lost cruise-command frames with them), and nothing after this can be judged.
    assert flooded >= 0.25 * FLOOD_RATE_HZ * FLOOD_FOR_S, (
        f"{STARVED}: candump, which only writes what it receives, kept {flooded} of "
        f"the {sent} flood frames (a quiet VM keeps about 1650 a second)"
    )

    # Deadlines through the flood, from the daemon's own journal: ticks skipped and lateness.
    ticks = replay_journal(tmp_path, journal)
    during = [t for t in ticks if flood_start <= float(t["time_s"]) <= flood_end]
    ks = [int(t["k"]) for t in during]
    skipped = sum(b - a - 1 for a, b in itertools.pairwise(ks))
    records = [json.loads(line) for line in journal.read_text().splitlines() if line.strip()]
    lateness = sorted(
        r["lateness_s"]
        for r in records
        if r["type"] == "tick" and flood_start <= r["now_s"] <= flood_end
    )
    late_max, late_p99 = lateness[-1] * 1e3, lateness[int(0.99 * len(lateness))] * 1e3
    print(
        f"flood: {len(during)} ticks, {skipped} deadlines skipped, "
        f"lateness max {late_max:.1f} ms, p99 {late_p99:.1f} ms"
    )
    assert len(during) + skipped >= 0.95 * (flood_end - flood_start) / TICK_S
    # The attacker that cannot hold its own rate (it sends on absolute deadlines) is the VM's
    # two vCPUs saturated by the flood itself: the kernel's work for every frame, candump and
    # the attacker. Deadlines the daemon misses then are the VM's share of CPU, not the flood's
    # path into the daemon (its kernel filter keeps id 0x000 out of its socket).
    saturated = flood_end - flood_start > FLOOD_FOR_S + 1.0
    why_skipped = (
        f"{STARVED}: the attacker needed {flood_end - flood_start:.1f} s for its "
        f"{FLOOD_FOR_S:g} s flood, and "
        if saturated
        else ""
    )
    assert skipped <= 0.01 * len(during), (
        f"{why_skipped}{skipped} deadlines skipped during the flood ({len(during)} ticks)"
    )
    assert all(t["state"] == "engaged" for t in during), log
    assert "LOOP_OVERRUN" not in log.upper(), log

    # Overruns are reported: the last status frame's count is the one the log gives at shutdown.
    codec = Codec()
    status_id = codec.spec("RPIC_STATUS").frame_id
    status = [
        codec.decode(status_id, f.data).signals for f in frames if f.arbitration_id == status_id
    ]
    counted = re.search(r"after \d+ ticks, (\d+) overruns", log)
    assert counted, log
    total = int(counted.group(1))
    assert int(status[-1]["OVERRUNS"]) == total, (status[-1], log)

    truth = read_truth(truth_csv)
    hold = [r["speed_mps"] for r in truth if flood_start <= r["monotonic_s"] <= flood_end + 1.0]
    assert_holds(hold, 14.0, log)
