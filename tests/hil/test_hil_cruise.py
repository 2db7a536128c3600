"""Hardware-in-the-loop on a real vcan bus: the daemon and the vehicle ECU as separate processes.

``rpic-can run`` (the real CLI, the real SocketCAN bus) and ``python -m sim vehicle`` run as
subprocesses on vcan0; Debian's ``candump -L`` records the bus as an independent witness. The
rates are the HIL configuration's (DESIGN.md §6: in the emulated VM Python runs ~40× slower
than on the host, so the service ticks at 20 Hz and designs every 0.2 s; the vehicle steps its
world every 20 ms). Judged from the vehicle's ground truth and from the candump log.
"""

from __future__ import annotations

import csv
import itertools
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from rpic_can.codec import Codec

ROOT = Path(__file__).resolve().parents[2]
RPIC_CAN = Path(sys.executable).parent / "rpic-can"
SIM = (sys.executable, "-m", "sim")
TICK_S = 0.05
START_TIMEOUT_S = 600.0  # Python start-up in the emulated VM takes tens of seconds

DRIVER_SCRIPT = """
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
grade_percent = 3.0

[[event]]
time_s = 30.0
set_speed_mps = 11.0
"""
DRIVE_S = 42.0


def hil_config(channel: str) -> str:
    return f"""
[bus]
interface = "socketcan"
channel = "{channel}"

[loop]
rate_hz = {1 / TICK_S:g}
control_period_s = 0.2
status_rate_hz = 5.0
overrun_fault_s = 0.5

[validity]
stale_periods = 30.0
bus_silence_s = 0.5
"""


class Process:
    """A subprocess whose output lines are collected (and waited for) in the background."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self.lines: list[str] = []
        self._seen = threading.Condition()
        self.proc = subprocess.Popen(
            args,
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with self.log.open("w", encoding="utf-8") as out:
            for line in self.proc.stdout:
                out.write(line)
                out.flush()
                with self._seen:
                    self.lines.append(line)
                    self._seen.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with self._seen:
            while not any(text in line for line in self.lines):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.proc.poll() is not None:
                    pytest.fail(f"{self.log.name}: never printed {text!r}:\n{''.join(self.lines)}")
                self._seen.wait(min(remaining, 1.0))

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 120.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout_s)


@pytest.mark.vcan
def test_cruise_on_a_real_bus_with_separate_processes(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object]
) -> None:
    config = tmp_path / "hil.toml"
    config.write_text(hil_config(channel))
    script = tmp_path / "drive.toml"
    script.write_text(DRIVER_SCRIPT)
    truth_csv = tmp_path / "truth.csv"
    recorder = candump_recorder()

    daemon = Process([str(RPIC_CAN), "run", "--config", str(config)], tmp_path / "daemon.log")
    try:
        daemon.wait_for("running on socketcan", START_TIMEOUT_S)
        vehicle = Process(
            [
                sys.executable,
                "-m",
                "sim",
                "vehicle",
                "--channel",
                channel,
                "--script",
                str(script),
                "--duration",
                str(DRIVE_S),
                "--tick",
                "0.02",
                "--truth",
                str(truth_csv),
            ],
            tmp_path / "vehicle.log",
        )
        vehicle.wait_for("vehicle: running", START_TIMEOUT_S)
        assert vehicle.proc.wait(DRIVE_S + START_TIMEOUT_S) == 0
        daemon_rc = daemon.stop(signal.SIGTERM)
    finally:
        if daemon.proc.poll() is None:
            daemon.proc.kill()
    frames = recorder.stop()  # type: ignore[attr-defined]
    assert daemon_rc == 0, "".join(daemon.lines)
    log = "".join(daemon.lines)
    assert "STANDBY -> ENGAGED (engage)" in log, log

    codec = Codec()
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    status_id = codec.spec("RPIC_STATUS").frame_id
    torque = [
        (f.timestamp_s, codec.decode(torque_id, f.data))
        for f in frames
        if f.arbitration_id == torque_id
    ]
    status = [codec.decode(status_id, f.data) for f in frames if f.arbitration_id == status_id]

    # SIGTERM: the daemon's last torque frame is the inactive request.
    assert torque[-1][1].signals == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    active = [(t, d) for t, d in torque if d.signals["REQUEST_ACTIVE"]]
    assert len(active) > 10 / TICK_S  # engaged for most of the drive

    # Torque frames at the configured rate, counters in sequence, judged on candump's clock.
    stamps = [t for t, _ in torque]
    span = stamps[-1] - stamps[0]
    rate = (len(stamps) - 1) / span
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    counters = [d.counter for _, d in torque]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    assert rate == pytest.approx(1 / TICK_S, rel=0.05)
    late = sum(g > 2 * TICK_S for g in gaps)
    assert late <= 0.01 * len(gaps), f"{late} gaps over two periods, longest {max(gaps):.3f} s"

    # The status frame reports engaged with all five sensors trusted at times.
    assert any(s.signals["STATE"] == 2 for s in status)
    assert any(s.signals["TRUSTED_MASK"] == 0b11111 for s in status)

    # Ground truth: held the set speeds once settled (the paper's cruise run settles within ±1).
    with truth_csv.open(encoding="utf-8") as src:
        truth = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(src)]
    hold_14 = [r["speed_mps"] for r in truth if 18.0 <= r["time_s"] <= 29.5]
    hold_11 = [r["speed_mps"] for r in truth if 36.0 <= r["time_s"] <= DRIVE_S - 0.5]
    assert hold_14 and hold_11
    assert max(abs(v - 14.0) for v in hold_14) < 0.6  # through the 3 % hill at 22 s
    assert max(abs(v - 11.0) for v in hold_11) < 0.6
    assert all(r["request_applied"] == 1.0 for r in truth if 18.0 <= r["time_s"] <= 40.0)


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
WHEEL_STALE_S = 30 * 0.01  # hil_config: stale_periods 30 × the wheel frames' 10 ms


@pytest.mark.vcan
def test_gnss_ramp_stopped_sensors_and_brake_on_a_real_bus(
    tmp_path: Path, channel: str, candump_recorder: Callable[[], object]
) -> None:
    """A ramping GNSS is excluded; a stopped wheel message leaves the fusion and control goes on;
    the brake gives the inactive request on the next tick; all speed frames stopped give it
    within the staleness threshold plus one tick."""
    config = tmp_path / "hil.toml"
    config.write_text(hil_config(channel))
    script = tmp_path / "drive.toml"
    script.write_text(SENSOR_FAULT_SCRIPT)
    truth_csv = tmp_path / "truth.csv"
    recorder = candump_recorder()
    daemon = Process([str(RPIC_CAN), "run", "--config", str(config)], tmp_path / "daemon.log")
    vehicle: Process | None = None
    try:
        daemon.wait_for("running on socketcan", START_TIMEOUT_S)
        vehicle_args = (
            f"--duration {FAULTS_DRIVE_S} --tick 0.02 --request-timeout {5 * TICK_S} "
            f"--script {script} --truth {truth_csv} --attack GNSS:ramp:0.5 "
            f"--silence WHEEL_SPEEDS_FRONT@{FRONT_SILENT_AT_S} "
            f"--silence WHEEL_SPEEDS_REAR@{ALL_SILENT_AT_S} --silence GNSS_SPEED@{ALL_SILENT_AT_S}"
        )
        vehicle = Process(
            [*SIM, "vehicle", "--channel", channel, *vehicle_args.split()],
            tmp_path / "vehicle.log",
        )
        vehicle.wait_for("vehicle: running", START_TIMEOUT_S)
        t0 = time.time()
        assert vehicle.proc.wait(FAULTS_DRIVE_S + START_TIMEOUT_S) == 0
        daemon_rc = daemon.stop(signal.SIGTERM)
    finally:
        for p in (daemon, vehicle):
            if p is not None and p.proc.poll() is None:
                p.proc.kill()
    frames = recorder.stop()  # type: ignore[attr-defined]
    log = "".join(daemon.lines)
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
    assert sum(s["TRUSTED_MASK"] >> 4 & 1 for s in engaged) / len(engaged) < 0.05
    with truth_csv.open(encoding="utf-8") as src:
        truth = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(src)]
    hold = [r["speed_mps"] for r in truth if 13.0 <= r["time_s"] <= BRAKE_AT_S - 0.5]
    assert hold and max(abs(v - 14.0) for v in hold) < 0.6

    # Front wheel frames stopped: FL and FR leave the fusion; RL, RR (and GNSS) keep it engaged.
    front_gone = [s for t, s in status if FRONT_SILENT_AT_S + 1 <= t <= BRAKE_AT_S - 0.5]
    assert front_gone and all(s["STATE"] == 2 and s["TRUSTED_MASK"] & 0b11 == 0 for s in front_gone)

    # Brake: the inactive request on the next tick after the first frame that carries it.
    brake_t = next(t for t, s in cruise if s["BRAKE_PRESSED"])
    after_brake = [s for t, s in torque if t > brake_t]
    first_inactive = next(i for i, s in enumerate(after_brake) if not s["REQUEST_ACTIVE"])
    assert first_inactive <= 1, f"{first_inactive} active requests after the brake frame"
    assert "ENGAGED -> STANDBY (brake)" in log and "STANDBY -> ENGAGED (resume)" in log, log

    # All speed frames stopped: inactive within the staleness threshold plus one tick (plus one
    # tick of scheduling slack in the emulated VM).
    last_rear = max(t for t, _ in rear)
    later = [(t, s) for t, s in torque if t > last_rear]
    t_inactive = next(t for t, s in later if not s["REQUEST_ACTIVE"])
    assert any(s["REQUEST_ACTIVE"] for t, s in torque if BRAKE_AT_S + 5 < t < last_rear)
    assert t_inactive - last_rear <= WHEEL_STALE_S + 2 * TICK_S, t_inactive - last_rear
    assert "ENGAGED -> FAULT (too_few_speed_sensors)" in log, log


def codec_names() -> tuple[str, ...]:
    return ("RPIC_STATUS", "TORQUE_REQUEST", "CRUISE_COMMAND", "WHEEL_SPEEDS_REAR")
