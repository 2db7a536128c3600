"""issue 13: the daemon on a bad day — stop signals, a full disk, a port in use, a broken
start, and a log that journald files at the right priority."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from rpic_can import cli
from rpic_can.codec import Codec
from rpic_can.config import parse_config
from rpic_can.safety import FaultCode
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from test_service import virtual_config  # noqa: E402


def _channel(name: str) -> str:
    return f"{name}-{os.getpid()}-{time.monotonic_ns()}"


def test_a_fault_forced_by_the_loop_is_logged_and_sent_to_telemetry(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """LOOP_OVERRUN (forced by the loop, not the gate) had no log line: only 'FAULT -> ...'."""
    config = parse_config({"bus": {"interface": "virtual", "channel": _channel("forced")}})
    service = CruiseService(config, notifier=Notifier({}))
    events: list[tuple[str, str]] = []
    monkeypatch.setattr(
        service.telemetry,
        "event",
        lambda tick, time_s, text, level="info": events.append((text, level)),
    )
    original = service.cruise.tick

    def stalling(snapshot: object) -> object:
        result = original(snapshot)  # type: ignore[arg-type]
        if result.tick == 20:
            time.sleep(0.25)  # longer than loop.overrun_fault_s (0.1 s)
        return result

    monkeypatch.setattr(service.cruise, "tick", stalling)
    with caplog.at_level(logging.INFO, logger="rpic_can.service"):
        service.run(0.6)
    assert service.cruise.gate.fault is FaultCode.LOOP_OVERRUN
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert any("-> FAULT: loop_overrun" in m and "ms late" in m for m in errors), errors
    assert any("loop_overrun" in text and level == "error" for text, level in events), events


def test_a_telemetry_port_in_use_never_keeps_the_controller_from_starting(
    tmp_path: Path,
) -> None:
    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        port = busy.getsockname()[1]
        config = parse_config(
            {
                "bus": {"interface": "virtual", "channel": _channel("port")},
                "telemetry": {
                    "serve_web": True,
                    "grpc_port": port,
                    "save_path": str(tmp_path / "t.rrd"),
                },
            }
        )
        service = CruiseService(config, notifier=Notifier({}))
        service.run(0.3)
    assert "serve_web" in service.telemetry.disabled_sinks
    assert service.stats.ticks + service.stats.overruns >= 25
    assert (tmp_path / "t.rrd").stat().st_size > 0, "the other sink went on"


def test_a_failing_start_is_logged_and_ends_on_the_inactive_request(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """`run` exited 1 printing nothing (systemd would restart it in a silent loop)."""
    channel = _channel("start")
    config = parse_config({"bus": {"interface": "virtual", "channel": channel}})
    observer = can.Bus(interface="virtual", channel=channel)
    try:
        service = CruiseService(config, notifier=Notifier({}))

        def broken() -> None:
            raise FloatingPointError("made-up start-up failure")

        monkeypatch.setattr(service.cruise, "warm_up", broken)
        with (
            caplog.at_level(logging.ERROR, logger="rpic_can.service"),
            pytest.raises(FloatingPointError),
        ):
            service.run(1.0)
        messages = [r.getMessage() for r in caplog.records]
        assert any("cannot start the control loop" in m for m in messages), messages
        torque_id = Codec().spec("TORQUE_REQUEST").frame_id
        sent = []
        while (msg := observer.recv(timeout=0.2)) is not None:
            if msg.arbitration_id == torque_id:
                sent.append(Codec().decode(torque_id, bytes(msg.data)).signals)
        assert sent and sent[-1] == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    finally:
        observer.shutdown()


_FULL_DISK = textwrap.dedent(
    """
    import json, logging, resource, signal, sys
    from rpic_can.config import parse_config
    from rpic_can.sdnotify import Notifier
    from rpic_can.service import CruiseService

    logging.basicConfig(level=logging.INFO)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write beyond the limit fails (EFBIG)
    limit = int(sys.argv[2])
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    out = sys.argv[1]
    config = parse_config({
        "bus": {"interface": "virtual", "channel": "fulldisk"},
        "telemetry": {"save_path": out + "/t.rrd"},
        "journal": {"path": out + "/journal.jsonl", "flush_interval_s": 0.1},
    })
    service = CruiseService(config, notifier=Notifier({}))
    service.run(3.0)
    print(json.dumps({"ticks": service.stats.ticks, "overruns": service.stats.overruns}))
    """
)


def test_a_full_disk_never_stops_the_loop(tmp_path: Path) -> None:
    """Both file sinks (the .rrd and the journal) hit a 50 kB file-size limit — a full disk as
    the process sees it — within the drive; the loop keeps its 100 Hz to the end."""
    limit = 50_000
    proc = subprocess.run(
        [sys.executable, "-c", _FULL_DISK, str(tmp_path), str(limit)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    # every deadline of the 3 s drive was either run or counted as overrun: nothing stopped it
    assert figures["ticks"] + figures["overruns"] >= 295, figures
    assert "stopped after" in proc.stderr
    sizes = {p.name: p.stat().st_size for p in tmp_path.iterdir()}
    assert sizes["journal.jsonl"] <= limit, sizes
    assert sizes["t.rrd"] <= limit, sizes
    assert min(sizes["journal.jsonl"], sizes["t.rrd"]) >= limit * 0.9, (
        f"the test needs both sinks to reach the limit: {sizes}"
    )
    assert "journal off, the service goes on" in proc.stderr


def test_under_journald_every_line_carries_its_syslog_priority(tmp_path: Path) -> None:
    """journald filed the daemon's errors as info: no <N> prefixes."""
    config = virtual_config(tmp_path, "journald")
    log = tmp_path / "stderr.log"
    with log.open("w") as err:
        info = os.fstat(err.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{info.st_dev}:{info.st_ino}"}
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "rpic_can.cli",
                "run",
                "--config",
                str(config),
                "--duration",
                "0.3",
            ],
            stderr=err,
            env=env,
            timeout=60,
            cwd=ROOT,
        )
    assert proc.returncode == 0
    lines = log.read_text().splitlines()
    assert lines and all(
        line.startswith(("<6>INFO", "<7>DEBUG", "<4>WARNING")) for line in lines
    ), lines
    # nothing was received: the verdict line says so instead of ending in nothing
    assert "<6>INFO rpic_can.service: received frames by verdict: none received" in lines


def test_without_journald_lines_have_no_prefix(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rpic_can.cli",
            "run",
            "--config",
            str(virtual_config(tmp_path, "plain")),
            "--duration",
            "0.2",
        ],
        capture_output=True,
        text=True,
        env={k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"},
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines()[0].startswith("INFO rpic_can.service: running on")


def test_check_config_makes_the_start_up_checks_that_need_no_bus(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """check-config said ok to files that `run` refused or ran without their telemetry."""
    import rpic_can.telemetry as telemetry_module

    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        port = busy.getsockname()[1]
        path = tmp_path / "c.toml"
        path.write_text(
            f'[telemetry]\nserve_web = true\ngrpc_port = {port}\n[journal]\npath = "{tmp_path}"\n'
        )
        assert cli.main(["check-config", str(path)]) == 0
    out, err = capsys.readouterr()
    assert "2 warning(s)" in out
    assert f"cannot serve on port {port}" in err
    assert "journal:" in err and "is a directory" in err
    monkeypatch.setattr(telemetry_module, "rerun_available", lambda: False)
    saving = tmp_path / "s.toml"
    saving.write_text(f'[telemetry]\nsave_path = "{tmp_path}/x.rrd"\n')
    assert cli.main(["check-config", str(saving)]) == 0
    _, err = capsys.readouterr()
    assert "pip install 'rpic_can[telemetry]'" in err


def test_version() -> None:
    from rpic_can import __version__

    proc = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"rpic-can {__version__}"


def test_the_stop_log_names_the_slowest_tick_and_the_collections(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A HIL drive that skipped a deadline said only "1 overruns": the stop log now names the
    slowest tick, how much of it was the loop's own CPU, and the garbage collections."""
    import gc

    channel = _channel("slowest")
    config = parse_config({"bus": {"interface": "virtual", "channel": channel}})
    service = CruiseService(config, notifier=Notifier({}))
    seen: list[int] = []

    def slow_tick(result: object) -> None:
        seen.append(service.stats.ticks)
        if len(seen) == 5:
            gc.collect()  # one collection, counted
            end = time.thread_time() + 0.25  # 250 ms of CPU in this tick: it overruns
            while time.thread_time() < end:
                pass

    service.on_tick = slow_tick
    with caplog.at_level(logging.INFO, logger="rpic_can.service"):
        service.run(0.6)
    stats = service.stats
    assert stats.slowest_tick is not None
    k, wall_s, cpu_s = stats.slowest_tick
    # The fifth tick run: k = 4 plus the deadlines skipped before it (a busy machine).
    assert 4 <= k <= 4 + stats.overruns and wall_s >= 0.25 and cpu_s >= 0.25
    assert stats.gc_runs >= 1 and stats.gc_longest_s > 0.0
    line = next(r.getMessage() for r in caplog.records if "slowest tick" in r.getMessage())
    assert line.startswith("tick CPU p50 ") and f"; slowest tick k={k}: " in line, line
    assert "garbage collections: " in line, line


def test_the_daemon_streams_its_wheel_calibration_to_telemetry(tmp_path: Path) -> None:
    """Issue 15: the learnt scales and slips are reported live, not only in the state file. A
    daemon restored from a state file streams them per wheel (calibration/scale/<wheel> as
    scale − 1 in %, calibration/slip/<wheel> in % per kN·m) from its first tick."""
    from test_telemetry import read_rrd, scalars

    state = tmp_path / "calibration.json"
    scales, slips = [1.012, 0.995, 1.0, 0.98], [0.01, 0.02, 0.0, 0.0]
    state.write_text(
        json.dumps(
            {
                "version": 1,
                "wheels": ["FL", "FR", "RL", "RR"],
                "scales": scales,
                "slip_per_knm": slips,
                "disagreement_sq": [0.0] * 4,
                "learnt_s": [60.0] * 4,
            }
        )
    )
    rrd = tmp_path / "daemon.rrd"
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": _channel("calibration")},
            "compensation": {"state_path": str(state)},
            "telemetry": {"save_path": str(rrd)},
        }
    )
    service = CruiseService(config, notifier=Notifier({}))
    service.run(0.3)
    data = read_rrd(rrd)
    ticks = data["/speed/estimate"]["tick"]
    assert len(ticks) > 5
    for wheel, scale, slip in zip(("FL", "FR", "RL", "RR"), scales, slips, strict=True):
        assert data[f"/calibration/scale/{wheel}"]["tick"] == ticks
        np.testing.assert_allclose(scalars(data[f"/calibration/scale/{wheel}"]), 100 * (scale - 1))
        np.testing.assert_allclose(scalars(data[f"/calibration/slip/{wheel}"]), 100 * slip)
    assert "/calibration/scale/GNSS" not in data


class _SocketBus:
    """A stand-in for python-can's SocketcanBus: only its kernel ``socket`` attribute."""

    def __init__(self, sock: object) -> None:
        self.socket = sock


SENT_TO_A_FULL_SOCKET = 500


@contextlib.contextmanager
def overflowed_socket() -> Iterator[socket.socket]:
    """A real socket sent more than its receive queue holds (a UDP socket: this host's kernel
    has no CAN; a CAN_RAW socket counts its drops the same way), closed afterwards."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        rx.bind(("127.0.0.1", 0))
        for _ in range(SENT_TO_A_FULL_SOCKET):
            tx.sendto(b"x" * 16, rx.getsockname())
        yield rx
    finally:
        rx.close()
        tx.close()


def test_the_frames_the_kernel_dropped_at_a_full_socket_are_counted() -> None:
    """SO_MEMINFO's drop count, read from a real socket whose receive queue overflowed."""
    from rpic_can.service import socket_drops

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fresh:
        assert socket_drops(_SocketBus(fresh)) == 0  # type: ignore[arg-type]
    with overflowed_socket() as rx:
        dropped = socket_drops(_SocketBus(rx))  # type: ignore[arg-type]
        received = 0
        rx.setblocking(False)
        while True:
            try:
                rx.recv(64)
            except BlockingIOError:
                break
            received += 1
    assert dropped is not None and dropped > 0 and received + dropped == SENT_TO_A_FULL_SOCKET
    assert socket_drops(_SocketBus(None)) is None  # type: ignore[arg-type]
    virtual = can.Bus(interface="virtual", channel=_channel("drops"))
    try:
        assert socket_drops(virtual) is None
    finally:
        virtual.shutdown()


def test_the_stop_log_says_how_many_frames_the_kernel_dropped_at_the_socket(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The daemon reads its socket's drop count before it closes the bus and warns of any."""
    channel = _channel("socket-drops")
    config = parse_config({"bus": {"interface": "virtual", "channel": channel}})
    service = CruiseService(config, notifier=Notifier({}))
    with overflowed_socket() as rx:
        service.bus.socket = rx  # type: ignore[attr-defined]  # as SocketcanBus has
        with caplog.at_level(logging.INFO, logger="rpic_can.service"):
            service.run(0.2)
    line = next(r for r in caplog.records if "dropped" in r.getMessage())
    assert line.levelno == logging.WARNING
    assert re.match(r"the kernel dropped [1-9]\d* frames at the bus socket", line.getMessage())


def _vcan_vm() -> Any:
    """tools/vcan_vm.py, imported once (tools/ is not a package)."""
    tools = str(Path(__file__).resolve().parents[1] / "tools")
    sys.path.insert(0, tools)
    try:
        import vcan_vm
    finally:
        sys.path.remove(tools)
    return vcan_vm


def _rmem_max_bytes() -> int:
    return int(Path("/proc/sys/net/core/rmem_max").read_text())


def test_the_bus_socket_gets_the_receive_queue_it_asks_for() -> None:
    """SO_RCVBUF on a real socket: what is asked (within rmem_max) is granted, doubled."""
    from rpic_can.service import size_receive_queue

    asked = min(2**16, _rmem_max_bytes())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        before = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert size_receive_queue(_SocketBus(sock), asked) == 2 * asked != before  # type: ignore[arg-type]
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) == 2 * asked
    assert size_receive_queue(_SocketBus(None), asked) is None  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="asked_bytes: must be a positive"):
        size_receive_queue(_SocketBus(None), 0)  # type: ignore[arg-type]


@pytest.mark.parametrize("over_the_cap", [False, True])
def test_open_bus_logs_the_queue_granted_and_warns_when_rmem_max_cut_it(
    over_the_cap: bool, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The daemon asks for bus.receive_queue_bytes at open; a kernel cap is a start-up warning
    that names the setting and the sysctl, so a queue too small for its reader is not silent."""
    import rpic_can.service as service_module

    cap = _rmem_max_bytes()
    asked = 2 * cap if over_the_cap else min(2**16, cap)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        monkeypatch.setattr(service_module, "_open_bus", lambda config, link: _SocketBus(sock))
        config = parse_config({"bus": {"channel": "vcan0", "receive_queue_bytes": asked}})
        with caplog.at_level(logging.INFO, logger="rpic_can.service"):
            bus = service_module.open_bus(config)
        assert bus.socket is sock  # type: ignore[attr-defined]
        line = next(r for r in caplog.records if "receive queue" in r.getMessage())
        if over_the_cap:
            assert line.levelno == logging.WARNING
            assert line.getMessage().startswith(
                f"the bus socket's receive queue is {2 * cap} bytes, not the {2 * asked} asked"
            )
            assert "net.core.rmem_max" in line.getMessage()
        else:
            assert line.levelno == logging.INFO
            assert line.getMessage() == f"the bus socket's receive queue is {2 * asked} bytes"
    finally:
        sock.close()


def test_the_kernel_settings_shipped_grant_the_default_queue_and_the_vm_applies_them() -> None:
    """service/60-rpic-can.conf's rmem_max covers the default ask, and the HIL VM loads that
    file (so the vcan drives run on a kernel configured as the install steps say)."""
    from rpic_can.config import RECEIVE_QUEUE_BYTES, parse_config

    root = Path(__file__).resolve().parents[1]
    vcan_vm = _vcan_vm()
    settings = dict(vcan_vm.sysctl_settings(root / "service" / "60-rpic-can.conf"))
    assert int(settings["net.core.rmem_max"]) >= RECEIVE_QUEUE_BYTES
    assert parse_config({}).bus.receive_queue_bytes == RECEIVE_QUEUE_BYTES
    script = vcan_vm.guest_script(Path("/run"), root, ["true"], {}, ["vcan0"])
    line = f"echo {settings['net.core.rmem_max']} > /proc/sys/net/core/rmem_max"
    assert f"  {line}" in script.splitlines()
    assert script.index(line) < script.index("env -i")
    assert "60-rpic-can.conf" in (root / "service" / "README.md").read_text()


def test_a_sysctl_file_line_that_is_not_key_equals_value_is_named(tmp_path: Path) -> None:
    vcan_vm = _vcan_vm()
    good = tmp_path / "good.conf"
    good.write_text("# c\n\n; c\nnet.core.rmem_max = 10\n kernel.x=y \n")
    assert vcan_vm.sysctl_settings(good) == [("net.core.rmem_max", "10"), ("kernel.x", "y")]
    bad = tmp_path / "bad.conf"
    bad.write_text("net.core.rmem_max = 10\nrm -rf / = 1\n")
    with pytest.raises(ValueError, match=r"bad.conf:2: not a sysctl 'key = value' line"):
        vcan_vm.sysctl_settings(bad)
