"""The daemon's loop for real: virtual bus, real time, real signals, real notify socket."""

from __future__ import annotations

import itertools
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from rpic_can.codec import Codec
from rpic_can.config import parse_config
from rpic_can.safety import FaultCode
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService

ROOT = Path(__file__).resolve().parents[1]
HARNESS = ROOT / "tests" / "service_harness.py"


def virtual_config(tmp_path: Path, name: str) -> Path:
    path = tmp_path / "rpic-can.toml"
    path.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{name}-{time.monotonic_ns()}"\n')
    return path


def start_harness(config: Path, record: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(HARNESS), str(config), str(record), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def end(proc: subprocess.Popen[str]) -> None:
    """Kill ``proc`` if it still runs (every test that starts one calls this in a finally)."""
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def wait_for_line(proc: subprocess.Popen[str], text: str, timeout_s: float) -> None:
    assert proc.stdout is not None
    found = threading.Event()

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if text in line:
                found.set()
                return

    threading.Thread(target=reader, daemon=True).start()
    if not found.wait(timeout_s):
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"harness never printed {text!r}; stderr:\n{err}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT])
def test_signal_sends_the_inactive_request_last_and_exits_zero(
    tmp_path: Path, sig: signal.Signals
) -> None:
    record = tmp_path / "frames.json"
    proc = start_harness(virtual_config(tmp_path, "sig"), record)
    try:
        wait_for_line(proc, "engaged", timeout_s=60)
        time.sleep(0.5)  # engaged and sending active requests
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        end(proc)
    assert proc.returncode == 0, err
    frames = json.loads(record.read_text())
    assert sum(f["active"] for f in frames) > 20
    assert frames[-1] == {"active": 0, "torque": 0.0}


def test_an_exception_inside_a_tick_sends_the_inactive_request_and_exits_non_zero(
    tmp_path: Path,
) -> None:
    record = tmp_path / "frames.json"
    proc = start_harness(virtual_config(tmp_path, "err"), record, "raise-at-tick", "400")
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        end(proc)
    assert proc.returncode == 1, err
    assert "injected fault inside a tick" in err
    frames = json.loads(record.read_text())
    assert any(f["active"] for f in frames)  # it was engaged when the fault hit (tick 400 = 4 s)
    assert frames[-1] == {"active": 0, "torque": 0.0}


def test_notify_messages_on_a_real_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.2)
    monkeypatch.setenv("WATCHDOG_USEC", "200000")  # watchdog every 0.1 s
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    config = parse_config(
        {"bus": {"interface": "virtual", "channel": f"notify-{time.monotonic_ns()}"}}
    )
    service = CruiseService(config, notifier=Notifier({"NOTIFY_SOCKET": path}))
    runner = threading.Thread(target=service.run, args=(1.5,))
    runner.start()
    messages: list[tuple[float, str]] = []
    t0 = time.monotonic()
    while runner.is_alive() or time.monotonic() - t0 < 2.0:
        try:
            messages.append((time.monotonic(), sock.recv(4096).decode()))
        except TimeoutError:
            if not runner.is_alive():
                break
    runner.join()
    sock.close()
    texts = [m for _, m in messages]
    assert texts[0].startswith("READY=1\nSTATUS=state=off")
    assert texts[-1].startswith("STOPPING=1")
    watchdogs = [t for t, m in messages if m == "WATCHDOG=1"]
    assert 10 <= len(watchdogs) <= 17  # 1.5 s at 0.1 s
    gaps = [b - a for a, b in itertools.pairwise(watchdogs)]
    assert max(gaps) < 0.25
    # No vehicle on this bus: the gate stays off; its state is reported through STATUS=.
    assert any(m.startswith("STATUS=state=off") for m in texts)


def test_demo_runs_twenty_seconds_and_prints_its_summary(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "demo", "--duration", "20", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=ROOT,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "demo: 20 s" in run.stdout
    assert "tracking error" in run.stdout and "trusted" in run.stdout and "overruns" in run.stdout
    # The ride the occupants feel (envelope and jerk), and the controller's status in the log.
    assert "accel: 0.5 s mean" in run.stdout and "jerk: p99" in run.stdout, run.stdout
    assert "controller: designed (planning with the identified car)" in run.stderr, run.stderr
    assert (tmp_path / "demo.rrd").stat().st_size > 10_000
    assert (tmp_path / "demo.png").stat().st_size > 10_000


def test_torque_frames_go_out_every_tick_with_counters(tmp_path: Path) -> None:
    config = parse_config(
        {"bus": {"interface": "virtual", "channel": f"rate-{time.monotonic_ns()}"}}
    )
    observer = can.Bus(interface="virtual", channel=config.bus.channel)
    service = CruiseService(config, notifier=Notifier({}))
    runner = threading.Thread(target=service.run, args=(2.0,))
    runner.start()
    codec = Codec()
    counters, stamps = [], []
    deadline = time.monotonic() + 10
    while (runner.is_alive() or len(counters) < 150) and time.monotonic() < deadline:
        msg = observer.recv(timeout=0.2)
        if msg is None:
            if not runner.is_alive():
                break
            continue
        if msg.arbitration_id == codec.spec("TORQUE_REQUEST").frame_id:
            frame = codec.decode(msg.arbitration_id, bytes(msg.data))
            counters.append(frame.counter)
            stamps.append(time.monotonic())
            assert frame.signals == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    runner.join()
    observer.shutdown()
    # one frame per tick the loop ran, plus the final inactive frame; and every deadline of the
    # 2 s at 100 Hz either ran or was counted as skipped (a busy machine skips some)
    assert len(counters) == service.stats.ticks + 1
    assert 199 <= service.stats.ticks + service.stats.overruns <= 201
    assert service.stats.ticks >= 100, "the loop ran (even a busy machine gives it half)"
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_a_stalled_tick_counts_overruns_and_latches_the_overrun_fault(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    config = parse_config(
        {"bus": {"interface": "virtual", "channel": f"stall-{time.monotonic_ns()}"}}
    )
    service = CruiseService(config, notifier=Notifier({}))
    original = service.cruise.tick

    def stalling(snapshot: object) -> object:
        result = original(snapshot)  # type: ignore[arg-type]
        if result.tick == 50:
            time.sleep(0.25)  # 25 periods: longer than loop.overrun_fault_s (0.1 s)
        return result

    monkeypatch.setattr(service.cruise, "tick", stalling)
    service.run(1.5)
    # the 0.25 s stall skips 24-25 deadlines (a busy machine may skip more elsewhere); the
    # missed ticks were skipped, not made up: ticks run + skipped = the 150 deadlines of 1.5 s
    assert service.stats.overruns >= 24
    assert 149 <= service.stats.ticks + service.stats.overruns <= 151
    assert service.cruise.gate.fault is FaultCode.LOOP_OVERRUN


def test_the_bus_it_opens_receives_only_the_input_frames() -> None:
    """A flood on an id outside the catalogue (or the service's own ids, sent by someone else)
    never reaches the service's socket; on SocketCAN the filter sits in the kernel."""
    from rpic_can.service import open_bus, receive_filters

    codec = Codec()
    filters = receive_filters(codec)
    ids = {f["can_id"] for f in filters}
    own = {codec.spec(n).frame_id for n in ("TORQUE_REQUEST", "RPIC_STATUS")}
    inputs = {s.frame_id for s in codec.specs} - own
    assert ids == inputs and len(ids) == 6  # wheels ×2, yaw rate, GNSS, cruise, powertrain
    config = parse_config(
        {"bus": {"interface": "virtual", "channel": f"filt-{time.monotonic_ns()}"}}
    )
    with open_bus(config) as bus, can.Bus(interface="virtual", channel=config.bus.channel) as tx:
        for arbitration_id in (0x000, 0x7FF, *own, *sorted(inputs)):
            tx.send(can.Message(arbitration_id=arbitration_id, data=bytes(8), is_extended_id=False))
        got = []
        while (msg := bus.recv(timeout=0.2)) is not None:
            got.append(msg.arbitration_id)
    assert got == sorted(inputs)


def test_the_loop_runs_with_the_start_up_heap_frozen_out_of_the_collector() -> None:
    """A full garbage collection over the start-up heap takes several ticks; while the loop
    runs that heap is frozen (never scanned again), and it is thawed after."""
    import gc

    config = parse_config({"bus": {"interface": "virtual", "channel": f"gc-{time.monotonic_ns()}"}})
    frozen: list[int] = []
    service = CruiseService(
        config, notifier=Notifier({}), on_tick=lambda _: frozen.append(gc.get_freeze_count())
    )
    service.run(0.2)
    assert frozen and min(frozen) > 10_000  # modules, numpy, the codec, rerun...
    assert gc.get_freeze_count() == 0
