"""HIL, honest sensors as on a real car (issue 15), with a real attack: the daemon and the
vehicle ECU as separate processes on the VM's vcan, the vehicle's sensors honest but not ideal
(``sim.hil_drive.HONEST_SCRIPT``: the FL tyre 2 % large and the RR 2 % small, front-wheel drive
that slips, the GNSS 0.2 s late and without a fix in a 5 s tunnel, two 50 m bends) and its RL
wheel compromised from 32 s (+1 m/s, in the second bend).

Judged as the other drives are — the daemon's own records (journal, log) beside the car's truth:
no fault (the tunnel is an outage, not an attack), engaged throughout, the set speed held; the
honest sensors kept in the fusion, the GNSS left out while it has no fix and taken back after;
the liar excluded within 1 s and kept out; the fused speed close to the truth. The bounds are
set from the same drive in simulated time (12 seeds, at this configuration): each honest wheel
trusted on 58–82 % of the engaged ticks before the attack, the GNSS on 62–76 % outside the
tunnel, the liar excluded on its first tick, the fused speed's error p99 0.16–0.22 m/s; with
``[compensation] enabled = false`` (the fusion without tyre, curve and latency compensation) the
FL and RR wheels are trusted on only 26–41 % of the ticks and the error's p99 is 0.44–0.49 m/s,
so both bounds fail the uncompensated fusion.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from hil.harness import (
    Process,
    Witness,
    assert_holds,
    kill_leftovers,
    read_truth,
    replay_journal,
    start_daemon,
    start_vehicle,
)
from rpic_can.journal import TickEntry, read_journal
from rpic_can.safety import GateState
from rpic_can.validity import SPEED_SENSORS
from sim.hil_drive import HONEST_ATTACK, HONEST_GNSS_LATENCY_S, HONEST_S, HONEST_SCRIPT

SET_SPEED = 14.0
ENGAGED_FROM_S = 9.0  # the driver presses ENGAGE at 8 s (vehicle time)
HOLD_FROM_S = 12.0  # at the set speed from about 11 s
ATTACK_FROM_S = float(HONEST_ATTACK.rpartition("@")[2])
TUNNEL_S = (22.0, 27.0)
STOP_AT_S = HONEST_S - 2.0  # the daemon is stopped while the car still drives

HONEST_SHARE = 0.5
"""Least share of the engaged ticks before the attack on which each honest sensor is trusted
(the GNSS: outside the tunnel). Simulated: 0.58 at the least; uncompensated: FL, RR <= 0.41."""
ESTIMATE_P99_MPS = 0.3
"""Largest p99 of |fused speed - true speed| over the engaged ticks, m/s. Simulated: <= 0.22;
uncompensated: >= 0.44. The margin is the HIL's: the truth is the car's speed when the tick
runs, the frames it fused left the car up to a step (20 ms) and a bus hop earlier."""


def _trusted(entries: list[TickEntry], sensor: str) -> np.ndarray:
    bit = 1 << SPEED_SENSORS.index(sensor)
    return np.array([bool(e.trusted_mask & bit) for e in entries])


@pytest.mark.vcan
def test_honest_miscalibrated_sensors_curves_a_tunnel_and_a_lying_wheel(
    tmp_path: Path, channel: str, witness: Witness
) -> None:
    journal = tmp_path / "journal.jsonl"
    extra = f"\n[compensation]\ngnss_latency_s = {HONEST_GNSS_LATENCY_S}\n"
    daemon = start_daemon(tmp_path, channel, journal, extra)
    vehicle: Process | None = None
    try:
        vehicle, truth_csv = start_vehicle(
            tmp_path, channel, HONEST_SCRIPT, HONEST_S, "--attack", HONEST_ATTACK
        )
        time.sleep(STOP_AT_S)
        daemon_rc = daemon.stop(signal.SIGTERM)
        assert vehicle.finish(HONEST_S + 120) == 0
    finally:
        kill_leftovers(daemon, vehicle)
    log = "".join(daemon.lines)
    witness.saw(log, truth_csv)
    assert daemon_rc == 0, log
    assert "FAULT" not in log and "STANDBY -> ENGAGED (engage)" in log, log
    entries = [e for e in read_journal(journal) if isinstance(e, TickEntry)]
    truth = read_truth(truth_csv)

    # Vehicle time (the script's) of each tick, from the truth's two clocks.
    mono = np.array([r["monotonic_s"] for r in truth])
    drive = np.array([r["time_s"] for r in truth])
    speed = np.array([r["speed_mps"] for r in truth])
    now = np.array([e.now_s for e in entries])
    t = np.interp(now, mono, drive)
    in_drive = (now >= mono[0]) & (now <= mono[-1])
    engaged = np.array([e.state is GateState.ENGAGED for e in entries])
    window = in_drive & (t >= ENGAGED_FROM_S)
    assert window.sum() > 300 and engaged[window].all(), log

    # The honest sensors stay in the fusion; the GNSS leaves it while it has no fix.
    before = window & (t < ATTACK_FROM_S)
    tunnel = (t >= TUNNEL_S[0] + HONEST_GNSS_LATENCY_S) & (t < TUNNEL_S[1])
    shares = {}
    for sensor in SPEED_SENSORS:
        ticks = before & ~tunnel if sensor == "GNSS" else before
        shares[sensor] = float(_trusted(entries, sensor)[ticks].mean())
    gnss = _trusted(entries, "GNSS")
    back = window & (t >= TUNNEL_S[1] + 1.0) & (t < TUNNEL_S[1] + 4.0)
    print(f"trusted before the attack: {shares}; GNSS after the tunnel {gnss[back].mean():.2f}")
    assert min(shares.values()) >= HONEST_SHARE, shares
    assert not gnss[window & tunnel].any(), "the GNSS was trusted without a fix"
    assert gnss[back].any(), "the GNSS was not taken back after the tunnel"

    # The lying wheel is out within 1 s of its first lie, and stays out.
    rl = _trusted(entries, "RL")
    lying = window & (t >= ATTACK_FROM_S + 1.0)
    assert lying.sum() > 50 and not rl[lying].any(), f"RL trusted on {rl[lying].sum()} ticks"

    # The car holds its set speed through the bends, the tunnel and the attack.
    hold = [r["speed_mps"] for r in truth if HOLD_FROM_S <= r["time_s"] <= STOP_AT_S - 1.0]
    assert_holds(hold, SET_SPEED, log)

    # The fused speed stays close to the truth (journal ticks in order = replayed rows).
    rows = replay_journal(tmp_path, journal)
    assert [int(r["k"]) for r in rows] == [e.k for e in entries]
    estimate = np.array([float(r["estimate_mps"] or "nan") for r in rows])  # "": no sensor
    error = np.abs(estimate - np.interp(now, mono, speed))[window]
    assert np.isfinite(error).all(), "no fused speed on an engaged tick"
    p99 = float(np.percentile(error, 99))
    print(f"fused speed - truth: p99 {p99:.3f}, max {error.max():.3f} m/s")
    assert p99 <= ESTIMATE_P99_MPS, (p99, float(error.max()))
