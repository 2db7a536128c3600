"""HIL restart: the daemon under the real systemd (service/rpic-can.service in a systemd
sandbox, tests/systemd_sandbox.py) is SIGKILLed mid-drive on the vcan bus and comes back."""

from __future__ import annotations

import os
import shutil
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from systemd_sandbox import Sandbox, interpreter_paths, problem, render_unit, systemd_sandbox

from hil.harness import (
    ROOT,
    RPIC_CAN,
    START_TIMEOUT_S,
    STARVED,
    STEADY_SCRIPT,
    TICK_S,
    Witness,
    budget,
    hil_config,
    kill_leftovers,
    read_truth,
    start_vehicle,
)
from rpic_can.codec import Codec

KILL_DAEMON_AT_S = 16.0
WATCHDOG_S = 20.0
STARVED_SYSTEMCTL_S = 1.0
"""A ``systemctl kill`` slower than this (s) means the VM kept systemd waiting: under one
burner it took 2.9 s, and systemd restarted the unit 2.8..5.6 s after the kill."""
UNIT = ROOT / "service" / "rpic-can.service"
SERVICE = "rpic-can.service"


def wait_for(box: Sandbox, what: str, check: Callable[[], bool], timeout_s: float) -> float:
    """``box.wait_for`` within the test's budget: a starved VM fails saying so."""
    start = time.monotonic()
    limit = budget().timeout_s(timeout_s)
    try:
        took = box.wait_for(what, check, limit, poll_s=0.2)
    except AssertionError:
        if budget().spent():
            budget().starved(what, time.monotonic() - start)
        raise
    budget().note(what, took)
    return took


def main_start_s(box: Sandbox) -> float:
    """When systemd started the unit's current main process (monotonic s: the same clock)."""
    return (
        int(box.show(SERVICE, "ExecMainStartTimestampMonotonic")["ExecMainStartTimestampMonotonic"])
        / 1e6
    )


@pytest.mark.vcan
def test_sigkilled_daemon_is_restarted_by_systemd(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object], witness: Witness
) -> None:
    """SIGKILL mid-drive (no inactive request can be sent): the powertrain drops the stale
    request by its own timeout, systemd restarts the service after the unit's RestartSec
    (Restart=on-failure), and the new process is back on the bus at its rate, disengaged."""
    assert problem() is None, f"no systemd sandbox in the VM: {problem()}"
    # Readable by the unit's user (pytest's tmp folders are 0700); the guest's /var/tmp is a
    # tmpfs of its own.
    directory = Path(f"/var/tmp/rpic-systemd-hil-{os.getpid()}")
    (directory / "results").mkdir(parents=True, exist_ok=True)
    config = directory / "hil.toml"
    config.write_text(hil_config(channel))
    config.chmod(0o644)
    # The unit as installed, with two settings scaled for the emulated VM (Python runs ~40x
    # slower there): start-up within 600 s instead of 60, a 20 s watchdog instead of 1 s (the
    # watchdog itself is tested at 1 s under systemd on the host, tests/test_systemd_real.py;
    # at 5 s a loaded VM's restarted daemon missed it: run of 2026-12-18).
    unit = render_unit(
        UNIT.read_text(),
        exec_start=f"{RPIC_CAN} run --config {config}",
        visible=[ROOT, *interpreter_paths(), directory],
        log=directory / "daemon.log",
        results=directory / "results" / "rpic-can.results",
        settings={"TimeoutStartSec": f"{START_TIMEOUT_S:g}", "WatchdogSec": f"{WATCHDOG_S:g}s"},
    )
    recorder = candump_recorder()
    vehicle = None
    try:
        with systemd_sandbox(directory, {SERVICE: unit}, keep=(ROOT, *interpreter_paths())) as box:
            started = time.monotonic()
            done = box.systemctl("start", SERVICE, timeout_s=budget().timeout_s(START_TIMEOUT_S))
            assert done.returncode == 0, done.stderr + (directory / "daemon.log").read_text()
            budget().note("daemon ready (systemctl start)", time.monotonic() - started)
            # Driven for as long as the test needs it: stopped with SIGTERM below.
            vehicle, truth_csv = start_vehicle(tmp_path, channel, STEADY_SCRIPT, START_TIMEOUT_S)
            t0 = time.monotonic()
            time.sleep(KILL_DAEMON_AT_S)
            first_start = main_start_s(box)
            # The kill happens between these two times (systemctl is slow in the VM: seconds).
            kill_sent = time.monotonic()
            assert box.systemctl("kill", "--signal=SIGKILL", SERVICE).returncode == 0
            killed_at = time.monotonic()
            wait_for(
                box,
                "the restarted daemon's READY=1",
                lambda: (
                    box.show(SERVICE, "NRestarts", "SubState")
                    == {"NRestarts": "1", "SubState": "running"}
                ),
                START_TIMEOUT_S,
            )
            second_start = main_start_s(box)
            time.sleep(5.0)  # the restarted service on the bus for a while
            stopped_at = time.monotonic()
            assert box.systemctl("stop", SERVICE).returncode == 0
            results = box.results(SERVICE)
            log = (directory / "daemon.log").read_text()
        vehicle.stop(signal.SIGTERM)
    finally:
        kill_leftovers(vehicle)
        shutil.copytree(directory, tmp_path / "systemd", dirs_exist_ok=True)
        shutil.rmtree(directory, ignore_errors=True)
    frames = recorder.stop()  # type: ignore[attr-defined]
    witness.saw(log, truth_csv)
    why = f"daemon output:\n{log}\nruns: {results}"

    # systemd saw the kill for what it is and restarted after RestartSec (0.2 s).
    if any(r.startswith("watchdog ") for r in results):
        pytest.fail(
            f"{STARVED}: a daemon's loop did not run for {WATCHDOG_S:g} s (systemd's "
            f"watchdog killed it: {results}); run the vcan suite on a less loaded host\n{why}"
        )
    assert results == ["signal killed KILL", "success exited 0"], why
    assert first_start < kill_sent < second_start < stopped_at, why
    earliest, latest = second_start - killed_at, second_start - kill_sent
    assert latest >= 0.2, f"restart {earliest:.3f}..{latest:.3f} s after the kill\n{why}"
    # Late: if the one systemctl call that sent the kill took seconds itself, systemd (PID 1 of
    # the sandbox) was kept waiting by the VM, and the late restart says nothing of the unit.
    systemctl_s = killed_at - kill_sent
    if earliest >= 0.2 + 2.0 and systemctl_s > STARVED_SYSTEMCTL_S:
        pytest.fail(
            f"{STARVED}: restart {earliest:.3f}..{latest:.3f} s after the kill, and "
            f"`systemctl kill` alone took {systemctl_s:.2f} s (systemd itself was kept "
            f"waiting); run the vcan suite on a less loaded host\n{why}"
        )
    assert earliest < 0.2 + 2.0, f"restart {earliest:.3f}..{latest:.3f} s after the kill\n{why}"
    latency = latest

    codec = Codec()
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    # candump stamps with the epoch; line it up with the monotonic clock once.
    offset = time.time() - time.monotonic()
    torque = [
        (f.timestamp_s - offset, codec.decode(torque_id, f.data))
        for f in frames
        if f.arbitration_id == torque_id
    ]
    before = [(t, d) for t, d in torque if t0 + 12.0 <= t < kill_sent - 0.5]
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
    print(
        f"restart: systemd started the new process at most {latency:.3f} s after the kill "
        f"(systemctl kill took {systemctl_s:.2f} s), bus gap {restart_gap:.1f} s"
    )
