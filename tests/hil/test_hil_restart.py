"""HIL restart: the daemon under a model of systemd's supervision (tools/supervise.py, driven
by service/rpic-can.service) is SIGKILLed mid-drive and comes back."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hil.harness import (
    ROOT,
    RPIC_CAN,
    START_TIMEOUT_S,
    STEADY_SCRIPT,
    TICK_S,
    Process,
    budget,
    hil_config,
    kill_leftovers,
    read_truth,
    start_vehicle,
)
from rpic_can.codec import Codec

KILL_DAEMON_AT_S = 16.0
UNIT = ROOT / "service" / "rpic-can.service"


def read_events(path: Path) -> list[dict[str, object]]:
    """The supervisor's events so far (a last line still being written is left for later)."""
    if not path.exists():
        return []
    complete = path.read_text().rpartition("\n")[0]
    return [json.loads(line) for line in complete.splitlines() if line.strip()]


def wait_for_event(path: Path, name: str, count: int, timeout_s: float) -> list[dict[str, object]]:
    start = time.monotonic()
    deadline = start + budget().timeout_s(timeout_s)
    while time.monotonic() < deadline:
        events = [e for e in read_events(path) if e["event"] == name]
        if len(events) >= count:
            budget().note(f"supervisor {name} #{count}", time.monotonic() - start)
            return events
        time.sleep(0.2)
    if budget().spent():
        budget().starved(f"the supervisor's {name!r} event #{count}", time.monotonic() - start)
    pytest.fail(f"supervisor: no {count} {name!r} events within {timeout_s} s: {read_events(path)}")


@pytest.mark.vcan
def test_sigkilled_daemon_is_restarted_by_a_model_of_systemd_restart(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object]
) -> None:
    """SIGKILL mid-drive (no inactive request can be sent): the powertrain drops the stale
    request by its own timeout, the supervisor restarts the service after the unit's RestartSec
    (Restart=on-failure), and the new process is back on the bus at its rate, disengaged."""
    config = tmp_path / "hil.toml"
    config.write_text(hil_config(channel))
    events = tmp_path / "supervisor.jsonl"
    recorder = candump_recorder()
    # The unit as installed, with two settings scaled for the emulated VM (Python starts ~40x
    # slower there): start-up within 600 s instead of 60, a 5 s watchdog instead of 1 s.
    supervisor = Process(
        [
            sys.executable,
            str(ROOT / "tools" / "supervise.py"),
            "--unit",
            str(UNIT),
            "--set",
            f"TimeoutStartSec={START_TIMEOUT_S:g}",
            "--set",
            "WatchdogSec=5s",
            "--events",
            str(events),
            "--",
            str(RPIC_CAN),
            "run",
            "--config",
            str(config),
        ],
        tmp_path / "supervisor.log",
    )
    vehicle: Process | None = None
    try:
        wait_for_event(events, "ready", 1, START_TIMEOUT_S)
        # Driven for as long as the test needs it: stopped with SIGTERM below.
        vehicle, truth_csv = start_vehicle(tmp_path, channel, STEADY_SCRIPT, START_TIMEOUT_S)
        t0 = time.monotonic()
        time.sleep(KILL_DAEMON_AT_S)
        first = wait_for_event(events, "started", 1, 1.0)[0]
        os.kill(int(str(first["pid"])), signal.SIGKILL)
        killed_at = time.monotonic()
        ready = wait_for_event(events, "ready", 2, START_TIMEOUT_S)
        time.sleep(5.0)  # the restarted service on the bus for a while
        stopped_at = time.monotonic()
        assert supervisor.stop(signal.SIGTERM) == 0, "".join(supervisor.lines)
        vehicle.stop(signal.SIGTERM)
    finally:
        kill_leftovers(supervisor, vehicle)
    frames = recorder.stop()  # type: ignore[attr-defined]
    log = "".join(supervisor.lines)
    all_events = read_events(events)
    why = f"supervisor and daemon output:\n{log}\nevents: {all_events}"

    # The supervisor saw the kill for what it is and restarted after RestartSec (0.2 s).
    exited = [e for e in all_events if e["event"] == "exited"]
    assert exited[0]["signal"] == "SIGKILL" and exited[0]["result"] == "signal", why
    restarting = [e for e in all_events if e["event"] == "restarting"]
    assert restarting and restarting[0]["delay_s"] == pytest.approx(0.2), why
    started = [e for e in all_events if e["event"] == "started"]
    assert len(started) == 2, why
    latency = float(str(started[1]["t_s"])) - float(str(exited[0]["t_s"]))
    assert 0.2 <= latency < 0.2 + 2.0, f"restart {latency:.3f} s after the exit\n{why}"
    assert float(str(exited[0]["t_s"])) - killed_at < 2.0, why
    assert float(str(ready[1]["t_s"])) < stopped_at

    codec = Codec()
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    # candump stamps with the epoch; line it up with the monotonic clock once.
    offset = time.time() - time.monotonic()
    torque = [
        (f.timestamp_s - offset, codec.decode(torque_id, f.data))
        for f in frames
        if f.arbitration_id == torque_id
    ]
    before = [(t, d) for t, d in torque if t0 + 12.0 <= t < killed_at - 0.5]
    assert before and all(d.signals["REQUEST_ACTIVE"] for _, d in before), why
    # Killed: no inactive request could be sent; the bus is silent until the new process runs.
    last_old = max(t for t, _ in torque if t < killed_at + 0.5)
    after = [(t, d) for t, d in torque if t > last_old + 0.5]
    assert after, why
    restart_gap = after[0][0] - last_old
    # Back at the configured rate, disengaged (the driver has to engage again), counters
    # starting over; the restarted process's last frame after SIGTERM is the inactive request.
    steady = [(t, d) for t, d in after if t >= after[0][0] + 1.0]
    rate = (len(steady) - 1) / (steady[-1][0] - steady[0][0])
    assert rate == pytest.approx(1 / TICK_S, rel=0.05), (rate, why)
    assert all(not d.signals["REQUEST_ACTIVE"] for _, d in after), why
    assert after[0][1].counter == 0
    assert after[-1][1].signals == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}

    # The powertrain: the request went stale with the dead process and was dropped by its own
    # timeout (0.25 s), so the car did not keep the last torque through the restart gap.
    truth = read_truth(truth_csv)
    dropped = [r for r in truth if killed_at + 1.0 <= r["monotonic_s"] <= after[0][0]]
    assert dropped and all(r["request_applied"] == 0.0 for r in dropped), why
    print(f"restart: supervisor latency {latency:.3f} s, bus gap {restart_gap:.1f} s")
