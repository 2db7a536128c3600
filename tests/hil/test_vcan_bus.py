"""The vcan bus is real: python-can and can-utils see each other's frames through the kernel.

The ``vcan`` tests run where ``vcan0`` exists (in the VM of tools/vcan_vm.py on kernels without
CAN). The two policy tests at the end run on the host: they check that a missing bus fails the
vcan tests under CI=true and skips them otherwise.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from .conftest import CandumpFrame, CandumpRecorder

# Emulated VMs are ~40x slower than the host: receive timeouts are generous, never tight.
RECV_TIMEOUT_S = 20.0


@pytest.mark.vcan
def test_python_can_frame_crosses_between_two_buses(channel: str) -> None:
    import can

    with (
        can.Bus(interface="socketcan", channel=channel) as tx,
        can.Bus(interface="socketcan", channel=channel) as rx,
    ):
        sent = can.Message(
            arbitration_id=0x1A5, data=bytes([1, 2, 3, 4, 5, 6, 7, 8]), is_extended_id=False
        )
        tx.send(sent)
        got = rx.recv(timeout=RECV_TIMEOUT_S)
        assert got is not None, "nothing arrived on the second bus"
        assert got.arbitration_id == 0x1A5
        assert not got.is_extended_id
        assert bytes(got.data) == bytes([1, 2, 3, 4, 5, 6, 7, 8])
        assert got.channel == channel
        # An extended (29-bit) id too, so the bus is not merely echoing one fixed frame.
        tx.send(can.Message(arbitration_id=0x18FEF100, data=b"\xaa\x55", is_extended_id=True))
        got = rx.recv(timeout=RECV_TIMEOUT_S)
        assert got is not None
        assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == (
            0x18FEF100,
            True,
            b"\xaa\x55",
        )
        # The sender does not hear its own frame unless it asks to (SocketCAN default).
        assert tx.recv(timeout=0.5) is None


@pytest.mark.vcan
def test_kernel_filter_drops_other_ids(channel: str) -> None:
    import can

    with (
        can.Bus(interface="socketcan", channel=channel) as tx,
        can.Bus(
            interface="socketcan",
            channel=channel,
            can_filters=[{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}],
        ) as rx,
    ):
        tx.send(can.Message(arbitration_id=0x201, data=b"\x01", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x200, data=b"\x02", is_extended_id=False))
        got = rx.recv(timeout=RECV_TIMEOUT_S)
        assert got is not None
        assert (got.arbitration_id, bytes(got.data)) == (0x200, b"\x02")
        assert rx.recv(timeout=0.5) is None


@pytest.mark.vcan
def test_cansend_frame_is_received_by_python_can(channel: str) -> None:
    import can

    with can.Bus(interface="socketcan", channel=channel) as rx:
        subprocess.run(["cansend", channel, "123#DEADBEEF"], check=True, timeout=60)
        got = rx.recv(timeout=RECV_TIMEOUT_S)
        assert got is not None, "python-can received nothing after cansend"
        assert got.arbitration_id == 0x123
        assert not got.is_extended_id
        assert bytes(got.data) == bytes.fromhex("DEADBEEF")
        assert got.dlc == 4


@pytest.mark.vcan
def test_python_can_frame_is_recorded_by_candump(
    channel: str, candump_recorder: Callable[[], CandumpRecorder]
) -> None:
    import can

    recorder = candump_recorder()
    with can.Bus(interface="socketcan", channel=channel) as tx:
        tx.send(can.Message(arbitration_id=0x321, data=b"\x10\x20\x30", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x1ABCDE0, data=b"", is_extended_id=True))
    frames = _wait_for_frames(recorder, 2)
    recorder.stop()
    assert [(f.arbitration_id, f.is_extended_id, f.data) for f in frames] == [
        (0x321, False, b"\x10\x20\x30"),
        (0x1ABCDE0, True, b""),
    ]
    assert all(f.channel == channel for f in frames)
    assert frames[0].timestamp_s <= frames[1].timestamp_s
    assert "321#102030" in recorder.log_path.read_text()


@pytest.mark.vcan
def test_recorder_keeps_every_frame_of_a_cangen_burst(
    channel: str, candump_recorder: Callable[[], CandumpRecorder]
) -> None:
    recorder = candump_recorder()
    # 50 frames, id 0x2AA, 4 bytes of incrementing payload, 2 ms apart.
    subprocess.run(
        ["cangen", channel, "-n", "50", "-g", "2", "-I", "2AA", "-L", "4", "-D", "i"],
        check=True,
        timeout=120,
    )
    frames = _wait_for_frames(recorder, 50)
    recorder.stop()
    assert len(frames) == 50
    assert {f.arbitration_id for f in frames} == {0x2AA}
    # cangen's incrementing payload: byte 0 counts 0, 1, 2, ... — nothing lost or reordered.
    assert [f.data[0] for f in frames] == list(range(50))


def _wait_for_frames(recorder: CandumpRecorder, count: int) -> list[CandumpFrame]:
    import time

    deadline = time.monotonic() + RECV_TIMEOUT_S
    frames = recorder.frames()
    while len(frames) < count and time.monotonic() < deadline:
        time.sleep(0.05)
        frames = recorder.frames()
    return frames


def test_candump_line_parser() -> None:
    frame = CandumpFrame.parse("(1700000000.250000) vcan0 123#DEADBEEF")
    assert frame == CandumpFrame(
        1700000000.25, "vcan0", 0x123, b"\xde\xad\xbe\xef", False, False, False
    )
    ext = CandumpFrame.parse("(1.000000) vcan0 18FEF100#")
    assert (ext.arbitration_id, ext.is_extended_id, ext.data) == (0x18FEF100, True, b"")
    assert CandumpFrame.parse("(1.0) vcan0 7FF#R").is_remote_frame
    fd = CandumpFrame.parse("(1.0) vcan0 100##1AABB")
    assert (fd.is_fd, fd.data) == (True, b"\xaa\xbb")
    with pytest.raises(ValueError, match="line"):
        CandumpFrame.parse("garbage")


def _run_bus_tests_without_bus(ci: str | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci is not None:
        env["CI"] = ci
    env["RPIC_CAN_VCAN_CHANNEL"] = "vcannope9"  # an interface no machine has
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "-m",
            "vcan",
            "-k",
            "cansend",
            str(Path(__file__)),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )


def test_missing_bus_fails_under_ci() -> None:
    proc = _run_bus_tests_without_bus("true")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "1 error" in proc.stdout, proc.stdout
    assert "CI=true and the vcan bus is unavailable" in proc.stdout
    assert "vcannope9" in proc.stdout


def test_missing_bus_skips_outside_ci() -> None:
    proc = _run_bus_tests_without_bus(None)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 skipped" in proc.stdout, proc.stdout
    assert "vcannope9" in proc.stdout
