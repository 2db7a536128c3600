"""HIL cruise: the daemon and the vehicle ECU as separate processes on a real vcan bus.

Engage at about 5 m/s, set-speed steps up and down, a hill and a heavier load; judged from the
vehicle's ground truth, the candump log and ``rpic-can replay`` of the daemon's journal.
"""

from __future__ import annotations

import itertools
import math
import signal
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.harness import (
    START_TIMEOUT_S,
    STARVED,
    TICK_S,
    TRACK_MAX_MPS,
    TRACK_RMS_MPS,
    Process,
    Witness,
    kill_leftovers,
    read_truth,
    replay_journal,
    start_daemon,
    start_vehicle,
)
from rpic_can.codec import Codec
from sim.hil_drive import CRUISE_S, CRUISE_SCRIPT
from sim.metrics import settled_mask


def tracking_errors(ticks: list[dict[str, str]], truth: list[dict[str, float]]) -> list[float]:
    """True speed minus the shaped reference on the settled ticks (sim.metrics's rule, the one
    the simulator's judges use); the truth (every 0.2 s) interpolated at the tick times (both
    on CLOCK_MONOTONIC)."""
    import numpy as np

    truth_t = np.array([r["monotonic_s"] for r in truth])
    truth_v = np.array([r["speed_mps"] for r in truth])
    times = np.array([float(t["time_s"]) for t in ticks])
    reference = np.array([float(t["reference_mps"] or "nan") for t in ticks])
    engaged = [t["state"] == "engaged" for t in ticks]
    set_speed = [float(t["set_speed_mps"] or "nan") for t in ticks]
    keep = settled_mask(engaged, set_speed, TICK_S) & (truth_t[0] <= times) & (times <= truth_t[-1])
    return list(np.interp(times[keep], truth_t, truth_v) - reference[keep])


def ride_accel_and_jerk(truth: list[dict[str, float]]) -> tuple[list[float], list[float]]:
    """Trailing 0.5 s mean accelerations (m/s²) and the jerk of the 0.1 s mean (m/s³) of the
    true speed, on the vehicle's own simulated clock (its ``time_s``)."""
    dt = truth[1]["time_s"] - truth[0]["time_s"]
    v = [r["speed_mps"] for r in truth]
    n05, n01 = round(0.5 / dt), round(0.1 / dt)
    accel_05 = [(v[k] - v[k - n05]) / (n05 * dt) for k in range(n05, len(v))]
    accel_01 = [(v[k] - v[k - n01]) / (n01 * dt) for k in range(n01, len(v))]
    jerk = [(b - a) / dt for a, b in itertools.pairwise(accel_01)]
    return accel_05, jerk


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile of |values| (linear interpolation)."""
    import numpy as np

    return float(np.percentile(np.abs(values), q))


@pytest.mark.vcan
def test_cruise_on_a_real_bus_with_separate_processes(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object], witness: Witness
) -> None:
    """Engage at about 5 m/s; set-speed steps up and down, a hill and a heavier load the service
    is not told about; the car tracks the shaped reference, torque frames come at the
    configured rate, SIGTERM ends with the inactive request, and replaying the daemon's journal
    reproduces every request it put on the bus."""
    journal = tmp_path / "journal.jsonl"
    recorder = candump_recorder()
    daemon = start_daemon(tmp_path, channel, journal)
    vehicle: Process | None = None
    try:
        vehicle, truth_csv = start_vehicle(tmp_path, channel, CRUISE_SCRIPT, CRUISE_S)
        assert vehicle.finish(CRUISE_S + START_TIMEOUT_S) == 0
        daemon_rc = daemon.stop(signal.SIGTERM)
    finally:
        kill_leftovers(daemon, vehicle)
    frames = recorder.stop()  # type: ignore[attr-defined]
    log = "".join(daemon.lines)
    witness.saw(log, truth_csv)
    assert daemon_rc == 0, log
    assert "STANDBY -> ENGAGED (engage)" in log, log

    codec = Codec()
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    status_id = codec.spec("RPIC_STATUS").frame_id
    torque = [
        (f.timestamp_s, codec.decode(torque_id, f.data), f.data)
        for f in frames
        if f.arbitration_id == torque_id
    ]
    status = [codec.decode(status_id, f.data) for f in frames if f.arbitration_id == status_id]

    # SIGTERM: the daemon's last torque frame is the inactive request.
    assert torque[-1][1].signals == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    active = [d for _, d, _ in torque if d.signals["REQUEST_ACTIVE"]]
    assert len(active) > 30 / TICK_S  # engaged for most of the drive

    # Replay: every tick's request and status frame reproduced byte for byte (--check), and the
    # requests the journal says were sent are exactly the frames candump saw, in order.
    ticks = replay_journal(tmp_path, journal)
    logged = [t["logged_hex"] for t in ticks]
    on_bus = [data.hex() for _, _, data in torque]
    assert on_bus[: len(logged)] == logged and len(on_bus) == len(logged) + 1  # + the final one

    # Torque frames at the configured rate with counters in sequence (candump's clock), and no
    # deadline skipped by the daemon (the journal's tick numbers are consecutive).
    stamps = [t for t, _, _ in torque]
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    counters = [d.counter for _, d, _ in torque]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    assert rate == pytest.approx(1 / TICK_S, rel=0.05)
    ks = [int(t["k"]) for t in ticks]
    skipped = sum(b - a - 1 for a, b in itertools.pairwise(ks))
    over = sorted(gaps)[-5:]
    print(f"cruise: {len(gaps)} gaps, largest {[round(g, 3) for g in over]} s; skipped {skipped}")
    assert skipped == 0, f"{STARVED}: the daemon skipped {skipped} deadlines"
    # With no deadline skipped every tick started within its period, so a frame more than a
    # period after the one before is a tick that did not get to its send in time: in the
    # emulated VM the host's scheduler decides that (DESIGN.md section 6: timing is judged
    # natively, by benchmarks/bench_service.py).
    assert max(gaps) < 2 * TICK_S, (
        f"{STARVED}, or the daemon stalled within a tick: no deadline skipped, but gaps over "
        f"two periods on the bus: {[g for g in gaps if g >= 2 * TICK_S]}"
    )

    # The status frame reports engaged with all five sensors trusted at times.
    assert any(s.signals["STATE"] == 2 for s in status)
    assert any(s.signals["TRUSTED_MASK"] == 0b11111 for s in status)

    # Ground truth against the shaped reference the daemon used (from the replay).
    truth = read_truth(truth_csv)
    assert {r["mass_kg"] for r in truth} == {1500.0, 2000.0}  # the load change happened
    assert max(r["grade_percent"] for r in truth) == pytest.approx(3.0)
    engaged_at = next(float(t["time_s"]) for t in ticks if t["state"] == "engaged")
    speed_at_engage = float(next(r["speed_mps"] for r in truth if r["monotonic_s"] >= engaged_at))
    assert 4.5 <= speed_at_engage <= 6.5
    # Engaged from then until the vehicle ECU stopped: no fault, no disengagement.
    drive_end = truth[-1]["monotonic_s"]
    assert all(
        t["state"] == "engaged" for t in ticks if engaged_at <= float(t["time_s"]) <= drive_end
    ), log
    e = tracking_errors(ticks, truth)
    rms = math.sqrt(sum(x * x for x in e) / len(e))
    worst = max(map(abs, e))
    print(f"cruise: tracking over {len(e)} settled ticks: max {worst:.2f}, rms {rms:.3f} m/s")
    assert len(e) > 25 / TICK_S
    assert worst < TRACK_MAX_MPS and rms < TRACK_RMS_MPS

    # The ride the occupants feel, from the car's own truth at every vehicle tick: ISO 15622's
    # envelope (+2.0 / -3.5 m/s² as 0.5 s means, 0.1 m/s² tolerance) and comfort jerk (p99).
    ride = [r for r in truth if engaged_at <= r["monotonic_s"] <= drive_end]
    accel_05, jerk = ride_accel_and_jerk(ride)
    print(
        f"cruise: 0.5 s accel {min(accel_05):+.2f} .. {max(accel_05):+.2f} m/s², "
        f"p99 jerk {percentile(jerk, 99):.2f} m/s³"
    )
    assert min(accel_05) >= -3.6 and max(accel_05) <= 2.1
    assert percentile(jerk, 99) <= 4.5
    assert all(r["request_applied"] == 1.0 for r in truth if 8.0 <= r["time_s"] <= 44.0)
