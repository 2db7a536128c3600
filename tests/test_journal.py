"""The tick journal: what the daemon writes, that it never hurts the loop, and how it reads back."""

from __future__ import annotations

import errno
import gzip
import json
import logging
import math
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st
from recorded_drive import MAX_BYTES, Drive, recorded_drive

from rpic_can.codec import Codec
from rpic_can.config import ConfigError, load_config, parse_config
from rpic_can.journal import (
    FORMAT,
    EndEntry,
    FinalEntry,
    ForcedFault,
    JournalError,
    JournalHeader,
    JournalWriter,
    SentFrame,
    TickEntry,
    encode_record,
    journal_path_problem,
    read_journal,
    rotated_path,
)
from rpic_can.loop import journal_header
from rpic_can.replay import header_config
from rpic_can.safety import FaultCode, GateState
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def drive() -> Drive:
    return recorded_drive()


def header(**changes: Any) -> JournalHeader:
    base = journal_header(parse_config({}), 100.0)
    return JournalHeader(**{**base.__dict__, **changes})


def tick_entry(k: int, *, frames: int = 3) -> TickEntry:
    data = bytes(range(8))
    return TickEntry(
        k=k,
        now_s=100.0 + k * 0.01,
        late_s=1e-4,
        lateness_s=1e-4,
        frames=tuple((0x0A0 + i, data, 100.0 + k * 0.01 - 0.005) for i in range(frames)),
        forced=(),
        torque=SentFrame(k % 16, {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}, data, True),
        status=None,
        state=GateState.OFF,
        fault=FaultCode.NONE,
        trusted_mask=0,
        overruns=0,
    )


def lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


# ---------------------------------------------------------------------------------- config
def test_journal_is_off_by_default_and_in_the_example_config() -> None:
    assert parse_config({}).journal.path is None
    example = (ROOT / "service" / "rpic-can.toml").read_text()
    assert "[journal]" in example and "max_bytes" in example
    assert load_config(ROOT / "service" / "rpic-can.toml").journal == parse_config({}).journal


@pytest.mark.parametrize(
    ("section", "path", "reason"),
    [
        ({"path": ""}, "journal.path", "must name a file"),
        ({"path": "logs/.."}, "journal.path", "must name a file"),
        ({"max_bytes": 1000}, "journal.max_bytes", "greater than or equal to 65536"),
        ({"flush_interval_s": 0}, "journal.flush_interval_s", "greater than 0"),
        ({"flush_interval_s": 60}, "journal.flush_interval_s", "less than or equal to 10"),
        ({"paht": "x.jsonl"}, "journal.paht", "Extra inputs"),
    ],
)
def test_bad_journal_values_are_named(section: dict[str, Any], path: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"journal": section}, "test.toml")
    assert any(p == path and reason in r for p, r in info.value.errors), info.value.errors


# ---------------------------------------------------------------------------------- records
finite = st.floats(allow_nan=False, allow_infinity=False)


@given(
    k=st.integers(0, 2**40),
    now=finite,
    late=finite,
    stamps=st.lists(finite, max_size=6),
    payload=st.binary(max_size=8),
    torque=st.floats(-5000, 5000),
)
def test_a_tick_record_reads_back_identical(
    tmp_path_factory: pytest.TempPathFactory,
    k: int,
    now: float,
    late: float,
    stamps: list[float],
    payload: bytes,
    torque: float,
) -> None:
    entry = TickEntry(
        k=k,
        now_s=now,
        late_s=late + 0.02,
        lateness_s=late,
        frames=tuple((0x0A0 + i, payload, s) for i, s in enumerate(stamps)),
        forced=(
            ForcedFault("before", FaultCode.LOOP_OVERRUN),
            ForcedFault("after", FaultCode.BUS_FAULT),
        ),
        torque=SentFrame(3, {"TORQUE_REQUEST": torque, "REQUEST_ACTIVE": 1}, payload, False),
        status=SentFrame(15, {"STATE": 2, "ALPHA": 0.6303}, payload, True),
        state=GateState.FAULT,
        fault=FaultCode.LOOP_OVERRUN,
        trusted_mask=0b10110,
        overruns=k,
    )
    path = tmp_path_factory.mktemp("rec") / "j.jsonl"
    path.write_bytes(encode_record(header()) + encode_record(entry))
    journal = read_journal(path)
    assert list(journal) == [entry]  # floats, bytes and faults exactly as written


def test_the_header_carries_the_config_and_reads_back(tmp_path: Path) -> None:
    config = parse_config({"controller": {"window": 30}, "bus": {"channel": "vcan0"}})
    h = journal_header(config, 12.5)
    path = tmp_path / "j.jsonl"
    path.write_bytes(encode_record(h))
    obj = lines(path)[0]
    assert obj["type"] == "header" and obj["format"] == FORMAT and obj["version"] == 2
    assert obj["config"]["controller"]["max_condition"] == "Infinity"  # strict JSON
    journal = read_journal(path)
    assert header_config(journal.header) == config
    assert journal.header.environment["numpy"] and len(journal.header.dbc_sha256) == 64
    assert list(journal) == [] and journal.end is None
    assert any("no end record" in w for w in journal.warnings)


# ---------------------------------------------------------------------------------- the drive
def test_the_drive_journals_every_tick_its_faults_and_what_it_sent(drive: Drive) -> None:
    journal = read_journal(drive.journal_files)
    ticks = list(journal)
    assert journal.header.segment == 0 and journal.header.first_k == 0
    assert header_config(journal.header) == drive.config
    assert len(ticks) == drive.ticks == len(drive.results)
    # k skips the deadlines missed during the stall, and only there.
    ks = [t.k for t in ticks]
    assert ks[0] == 0 and ks[-1] == drive.ticks - 1 + drive.overruns
    assert drive.overruns >= 15  # 0.2 s stall at 100 Hz
    # Forced faults: the overrun before the tick after the stall, send failures after a tick.
    forced = [(i, f) for i, t in enumerate(ticks) for f in t.forced]
    assert (drive.stall_tick + 1, ForcedFault("before", FaultCode.LOOP_OVERRUN)) in forced
    after = [i for i, f in forced if f == ForcedFault("after", FaultCode.BUS_FAULT)]
    assert after and all(i in drive.fail_sends_ticks for i in after)
    failed = [i for i, t in enumerate(ticks) if not t.torque.sent]
    assert failed == list(drive.fail_sends_ticks)
    # Counters advance per request, sent or not; a status frame on every tenth k.
    assert all(t.torque.counter == i % 16 for i, t in enumerate(ticks))
    assert all((t.status is not None) == (t.k % 10 == 0) for t in ticks)
    assert sum(len(t.frames) for t in ticks) > 3 * len(ticks)
    codec = Codec()
    for t, r in zip(ticks, drive.results, strict=True):
        assert codec.decode(0x100, t.torque.data).signals == {
            "TORQUE_REQUEST": r.command.torque_nm,
            "REQUEST_ACTIVE": int(r.command.active),
        }
        assert t.now_s == r.time_s
    # The run's end: the final inactive request, then a clean close.
    assert journal.final is not None and journal.final.reason == "stopped"
    assert journal.final.torque.signals == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    assert journal.final.torque.counter == drive.ticks % 16
    assert journal.end == EndEntry("stopped", drive.ticks, drive.overruns)
    assert journal.warnings == []


def test_the_journal_says_what_the_bus_saw(drive: Drive) -> None:
    """An independent witness: python-can's logger on the same bus."""
    journal = read_journal(drive.journal_files)
    sent = [t.torque.data for t in journal if t.torque.sent]
    assert journal.final is not None
    sent.append(journal.final.torque.data)
    on_bus = [bytes(m.data) for m in can.LogReader(str(drive.bus_log)) if m.arbitration_id == 0x100]
    assert on_bus == sent
    logged = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(drive.bus_log))]
    ecu_frames = [f for f in logged if f[0] not in (0x100, 0x300)]
    drained = [(i, d) for t in read_journal(drive.journal_files) for i, d, _ in t.frames]
    # The car drove while the service started: what came before its first deadline was
    # dropped (and counted); from there every frame, in order, none invented.
    assert drive.before_start > 0
    assert drained == ecu_frames[drive.before_start : drive.before_start + len(drained)]
    # Left over: what the car sent after the last tick (while the service shut down), and at
    # most a tick's worth that arrived during the last tick, before the final request.
    final_at = max(n for n, f in enumerate(logged) if f[0] == 0x100)
    before_final = sum(f[0] not in (0x100, 0x300) for f in logged[:final_at])
    left = before_final - drive.before_start - len(drained)
    assert 0 <= left <= 5, (before_final, drive.before_start, len(drained), len(ecu_frames))


def test_the_drive_rotated_once_into_two_segments(drive: Drive) -> None:
    old, new = lines(drive.rotated), lines(drive.journal)
    assert drive.rotated.stat().st_size <= MAX_BYTES
    assert old[0]["segment"] == 0 and new[0]["segment"] == 1
    assert old[0]["run_id"] == new[0]["run_id"]
    first_new = next(r for r in new if r["type"] == "tick")
    last_old = [r for r in old if r["type"] == "tick"][-1]
    assert new[0]["first_k"] == first_new["k"] > last_old["k"]
    assert new[0]["config"] == old[0]["config"]
    assert old[-1]["type"] == "tick" and [r["type"] for r in new[-2:]] == ["final", "end"]
    # Bytes per tick, for docs/replay.md's size estimate.
    ticks = sum(r["type"] == "tick" for r in old + new)
    size = drive.rotated.stat().st_size + drive.journal.stat().st_size
    assert 150 < size / ticks < 700


# ---------------------------------------------------------------------------------- writer
def test_an_existing_journal_is_kept_as_path_1(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    path.write_text(PREVIOUS_RUN)
    writer = JournalWriter(path, header(), max_bytes=1 << 20)
    assert writer.open()
    writer.tick(tick_entry(0))
    writer.close(reason="stopped", ticks=1, overruns=0)
    assert rotated_path(path).read_text() == PREVIOUS_RUN
    assert [r["type"] for r in lines(path)] == ["header", "tick", "end"]


PREVIOUS_RUN = '{"type": "header", "format": "rpic_can-tick-journal"}\n{"type": "tick"}\n'
"""What an earlier run's journal starts like (a JSON object), as far as the writer looks."""


@pytest.mark.parametrize("which", ["path", "rotated"])
def test_a_file_that_is_not_a_journal_is_never_renamed_nor_replaced(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, which: str
) -> None:
    """A journal path given by mistake (someone's notes, a calibration document's path) turns
    the journal off; the file it names and the PATH.1 beside it stay as they were."""
    path = tmp_path / "notes.txt"
    other = path if which == "path" else rotated_path(path)
    other.write_text("someone's notes\n")
    if which == "rotated":
        path.write_text(PREVIOUS_RUN)
    writer = JournalWriter(path, header(), max_bytes=1 << 20)
    with caplog.at_level(logging.ERROR, logger="rpic_can.journal"):
        assert not writer.open()
    assert writer.failed and not writer.active
    writer.close(reason="stopped", ticks=0, overruns=0)
    assert other.read_text() == "someone's notes\n"
    if which == "path":
        assert not rotated_path(path).exists()
    else:
        assert path.read_text() == PREVIOUS_RUN
    [error] = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert f"{other} exists and is not a journal" in error and "journal off" in error, error
    assert journal_path_problem(path) is not None


def test_an_empty_file_or_nothing_at_the_journal_path_is_fine(tmp_path: Path) -> None:
    assert journal_path_problem(tmp_path / "new.jsonl") is None
    (tmp_path / "empty.jsonl").touch()
    assert journal_path_problem(tmp_path / "empty.jsonl") is None
    (tmp_path / "old.jsonl").write_text(PREVIOUS_RUN)
    assert journal_path_problem(tmp_path / "old.jsonl") is None
    # what a power cut can leave of a journal whose data was not on disk yet: still its own
    (tmp_path / "zeros.jsonl").write_bytes(bytes(4096))
    assert journal_path_problem(tmp_path / "zeros.jsonl") is None


def test_a_pipe_or_a_device_at_the_journal_path_is_never_renamed(tmp_path: Path) -> None:
    fifo = tmp_path / "j.jsonl"
    os.mkfifo(fifo)
    why = journal_path_problem(fifo)
    assert why == f"{fifo} is not a regular file (a device, a pipe, a socket)", why
    writer = JournalWriter(fifo, header(), max_bytes=1 << 20)
    assert not writer.open() and writer.failed and not writer.whole
    writer.close(reason="stopped", ticks=0, overruns=0)
    assert stat.S_ISFIFO(fifo.stat().st_mode) and not rotated_path(fifo).exists()
    assert journal_path_problem(Path("/dev/null")) is not None


def test_a_killed_runs_file_beside_a_new_run_is_not_called_rotated(tmp_path: Path) -> None:
    """PATH.1 without an end record beside a PATH of another run: the daemon was killed and
    restarted (docs/systemd.md), so the warning says a crash, not a rotation."""
    path = tmp_path / "j.jsonl"
    killed = JournalWriter(path, header(), max_bytes=1 << 20, flush_interval_s=0.01)
    assert killed.open()
    killed.tick(tick_entry(0))
    time.sleep(0.2)  # written, never closed: SIGKILL
    killed._worker.discard()
    restarted = JournalWriter(path, header(run_id="another-run"), max_bytes=1 << 20)
    assert restarted.open()  # the killed run's file goes to PATH.1
    restarted.close(reason="stopped", ticks=0, overruns=0)
    journal = read_journal(rotated_path(path))
    list(journal)
    [warning] = [w for w in journal.warnings if "no end record" in w]
    assert "the daemon did not close the journal" in warning and "rotated" not in warning


def test_rotation_keeps_one_older_segment_and_each_file_has_a_header(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    writer = JournalWriter(path, header(), max_bytes=64 * 1024, flush_interval_s=0.01)
    assert writer.open()
    for k in range(1500):  # ~500 kB: several rotations
        writer.tick(tick_entry(k))
        if k % 50 == 0:
            time.sleep(0.02)
    writer.close(reason="stopped", ticks=1500, overruns=0)
    old, new = lines(rotated_path(path)), lines(path)
    assert path.stat().st_size <= 64 * 1024 and rotated_path(path).stat().st_size <= 64 * 1024
    assert new[0]["segment"] == old[0]["segment"] + 1 >= 2
    assert new[-1] == {"type": "end", "reason": "stopped", "ticks": 1500, "overruns": 0}
    ks = [r["k"] for r in old + new if r["type"] == "tick"]
    assert ks == list(range(ks[0], 1500)) and new[0]["first_k"] == new[1]["k"]
    both = read_journal([rotated_path(path), path])
    assert [t.k for t in both] == ks and not both.from_start
    with pytest.raises(JournalError, match="oldest first"):
        read_journal([path, rotated_path(path)])
    with pytest.raises(JournalError, match=r"given twice \(as .*j\.jsonl too\); give each"):
        read_journal([path, tmp_path / "." / "j.jsonl"])


def test_a_write_error_is_logged_once_and_turns_the_journal_off(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    writer = JournalWriter(tmp_path / "j.jsonl", header(), max_bytes=1 << 20, flush_interval_s=0.01)
    assert writer.open()
    writer._file.close()

    class Full:
        def write(self, data: bytes) -> int:
            raise OSError(errno.ENOSPC, "No space left on device")

        def flush(self) -> None:
            raise OSError(errno.ENOSPC, "No space left on device")

        def fileno(self) -> int:
            raise OSError(errno.EBADF, "closed")

        def close(self) -> None:
            pass

    writer._file = Full()
    with caplog.at_level(logging.ERROR, logger="rpic_can.journal"):
        for k in range(200):
            writer.tick(tick_entry(k))  # never raises
            time.sleep(0.001)
        writer.close(reason="stopped", ticks=200, overruns=0)
    assert writer.failed and not writer.active
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "No space left on device" in errors[0].getMessage()


def test_the_loop_never_waits_for_a_stalled_disk(tmp_path: Path) -> None:
    """The disk stalls (a write blocks until released); all 299 further tick() calls return
    while it is still blocked: behaviour, not a time budget that a busy machine may not keep."""
    writer = JournalWriter(tmp_path / "j.jsonl", header(), max_bytes=1 << 20, flush_interval_s=0.01)
    assert writer.open()
    real = writer._file
    stalled, release = threading.Event(), threading.Event()

    class Slow:
        def write(self, data: bytes) -> int:
            stalled.set()
            release.wait(60.0)  # an SD card in trouble, until the test lets it go
            return int(real.write(data))

        def __getattr__(self, name: str) -> Any:
            return getattr(real, name)

    writer._file = Slow()
    writer.tick(tick_entry(0))
    assert stalled.wait(30.0)

    def loop() -> None:
        for k in range(1, 300):
            writer.tick(tick_entry(k))

    ticker = threading.Thread(target=loop)
    ticker.start()
    ticker.join(30.0)
    done_while_stalled = not ticker.is_alive() and not release.is_set()
    release.set()
    ticker.join()
    assert done_while_stalled, "tick() waited for the stalled disk"
    writer.close(reason="stopped", ticks=300, overruns=0, timeout_s=5.0)
    assert [t.k for t in read_journal(tmp_path / "j.jsonl")] == list(range(300))


def test_a_writer_that_falls_behind_stops_the_journal_with_an_end_record(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    writer = JournalWriter(path, header(), max_bytes=1 << 20, flush_interval_s=5.0, max_pending=50)
    assert writer.open()
    for k in range(80):
        writer.tick(tick_entry(k))
    assert not writer.active and not writer.failed
    writer.close(reason="stopped", ticks=80, overruns=0)
    journal = read_journal(path)
    assert [t.k for t in journal] == list(range(50))
    assert journal.end is not None and "fell behind" in journal.end.reason
    assert journal.end.ticks == 50


def test_a_journal_that_cannot_be_opened_does_not_stop_the_service(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": f"jfail-{time.monotonic_ns()}"},
            "journal": {"path": str(blocker / "journal.jsonl")},
        }
    )
    service = CruiseService(config, notifier=Notifier({}))
    with caplog.at_level(logging.ERROR, logger="rpic_can.journal"):
        service.run(0.5)
    assert service.stats.ticks >= 40
    assert service.journal is not None and service.journal.failed
    assert sum(r.name == "rpic_can.journal" for r in caplog.records) == 1


@pytest.mark.parametrize("which", ["path", "rotated"])
def test_a_journal_path_that_is_a_directory_is_refused_and_never_renamed(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, which: str
) -> None:
    path = tmp_path / "journal.jsonl"
    directory = path if which == "path" else rotated_path(path)
    directory.mkdir()
    (directory / "keep.txt").write_text("someone's files\n")
    if which == "rotated":
        path.write_text(PREVIOUS_RUN)
    writer = JournalWriter(path, header(), max_bytes=1 << 20)
    with caplog.at_level(logging.ERROR, logger="rpic_can.journal"):
        assert not writer.open()
    assert writer.failed and not writer.active
    writer.tick(tick_entry(0))  # the loop goes on; nothing is queued
    writer.close(reason="stopped", ticks=1, overruns=0)
    # The directory is where it was, with its contents; nothing was moved onto or over it.
    assert (directory / "keep.txt").read_text() == "someone's files\n"
    if which == "path":
        assert not rotated_path(path).exists()
    else:
        assert path.read_text() == PREVIOUS_RUN
    [error] = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert f"{directory} is a directory, not a journal file" in error and "journal off" in error


def test_the_service_runs_on_when_the_journal_path_is_a_directory(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "journal.jsonl"
    path.mkdir()
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": f"jdir-{time.monotonic_ns()}"},
            "journal": {"path": str(path)},
        }
    )
    service = CruiseService(config, notifier=Notifier({}))
    with caplog.at_level(logging.ERROR, logger="rpic_can.journal"):
        service.run(0.3)
    assert service.stats.ticks >= 20
    assert service.journal is not None and service.journal.failed
    assert path.is_dir() and not rotated_path(path).exists()
    assert sum(r.name == "rpic_can.journal" for r in caplog.records) == 1


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_rotation_never_renames_a_directory(tmp_path: Path) -> None:
    """A directory put at PATH.1 while the journal runs stops the journal at the next rotation
    (an I/O error, logged; the writer thread does not die of it) instead of being replaced."""
    path = tmp_path / "j.jsonl"
    writer = JournalWriter(path, header(), max_bytes=64 * 1024, flush_interval_s=0.01)
    assert writer.open()
    rotated_path(path).mkdir()
    for k in range(600):  # ~200 kB: a rotation is due
        writer.tick(tick_entry(k))
        if k % 50 == 0:
            time.sleep(0.02)
    writer.close(reason="stopped", ticks=600, overruns=0)
    assert writer.failed and rotated_path(path).is_dir()
    assert list(rotated_path(path).iterdir()) == []
    assert read_journal(path).header.segment == 0  # the file in use was not moved


def test_the_service_writes_header_ticks_final_and_end_without_a_vehicle(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": f"jquiet-{time.monotonic_ns()}"},
            "journal": {"path": str(path)},
        }
    )
    service = CruiseService(config, notifier=Notifier({}))
    service.run(0.5)
    records = lines(path)
    assert [r["type"] for r in records[:2]] == ["header", "tick"]
    assert [r["type"] for r in records[-2:]] == ["final", "end"]
    assert sum(r["type"] == "tick" for r in records) == service.stats.ticks
    assert records[-2]["torque"]["counter"] == service.stats.ticks % 16
    assert service.journal is not None and service.journal.records == len(records)


# ---------------------------------------------------------------------------------- reading
def test_a_truncated_last_line_is_skipped_with_a_warning(drive: Drive, tmp_path: Path) -> None:
    data = drive.rotated.read_bytes()  # segment 0 ends in the middle of the run: no end record
    cut = tmp_path / "cut.jsonl"
    cut.write_bytes(data[: len(data) - 40])  # SIGKILL mid-write
    journal = read_journal(cut)
    ticks = list(journal)
    full = list(read_journal(drive.rotated))
    assert ticks == full[:-1]
    assert any(
        "truncated last line" in w and f"line {len(full) + 1}" in w for w in journal.warnings
    )
    assert any("no end record" in w for w in journal.warnings)


def test_a_gzipped_journal_reads_as_the_plain_one_and_cut_short_keeps_its_lines(
    drive: Drive, tmp_path: Path
) -> None:
    """A journal compressed for keeping (``gzip journal.jsonl.1``) reads the same; one whose
    copy was cut short reads its complete lines with a warning, as a plain one cut short does
    (it was refused whole before)."""
    whole = tmp_path / "j.jsonl.gz"
    whole.write_bytes(gzip.compress(drive.rotated.read_bytes()))
    full = list(read_journal(drive.rotated))
    assert list(read_journal(whole)) == full
    cut = tmp_path / "cut.jsonl.gz"
    cut.write_bytes(whole.read_bytes()[: len(whole.read_bytes()) // 2])
    journal = read_journal(cut)
    ticks = list(journal)
    assert 10 < len(ticks) < len(full) and ticks == full[: len(ticks)]
    assert any("the compressed file ends early" in w for w in journal.warnings), journal.warnings


def test_a_rotated_segment_read_alone_says_where_its_run_goes_on(drive: Drive) -> None:
    """PATH.1 alone has no end record because it was rotated, not because the daemon died: the
    warning says so while the next segment of its run is beside it (a killed run's file beside
    a new run's: the next test)."""
    journal = read_journal(drive.rotated)
    list(journal)
    [warning] = [w for w in journal.warnings if "no end record" in w]
    assert f"a rotated segment, and its run may continue in {drive.journal}" in warning
    assert "crashed" not in warning


def bad_journal(tmp_path: Path, drive: Drive, line: int, edit: Any) -> Path:
    records = drive.rotated.read_text().splitlines()
    records[line - 1] = edit(records[line - 1])
    path = tmp_path / "bad.jsonl"
    path.write_text("\n".join(records) + "\n")
    return path


def retype(text: str, key: str, value: Any) -> str:
    obj = json.loads(text)
    obj[key] = value
    return json.dumps(obj)


@pytest.mark.parametrize(
    ("line", "edit", "message"),
    [
        (40, lambda s: s[:30], "line 40: not a JSON object"),
        (40, lambda s: "[1, 2]", "line 40: expected a JSON object, got list"),
        (40, lambda s: retype(s, "type", "tock"), "line 40: unknown record type 'tock'"),
        (40, lambda s: retype(s, "k", "x"), "line 40: k: expected int"),
        (40, lambda s: retype(s, "now_s", None), "now_s: expected a number"),
        (40, lambda s: retype(s, "frames", [[160, "zz", 1.0]]), "frames[0]: data: not hex"),
        (40, lambda s: retype(s, "frames", [[160, "00"]]), "frames[0]: expected [id, data hex"),
        (
            40,
            lambda s: retype(s, "forced", [{"at": "before", "fault": "gremlins"}]),
            "forced[0]: fault: unknown 'gremlins'",
        ),
        (40, lambda s: retype(s, "k", 3), "k=3 does not follow"),
        (1, lambda s: retype(s, "version", 99), "line 1: version: this rpic_can reads"),
        (1, lambda s: retype(s, "version", 1), "Replay it with the rpic_can that wrote it"),
        (40, lambda s: retype(s, "late_s", "x"), "line 40 (k=38): late_s: expected a number"),
        (40, lambda s: retype(s, "state", "cruising"), "state: unknown 'cruising'"),
        (40, lambda s: retype(s, "fault", "gremlins"), "fault: unknown 'gremlins'"),
        (40, lambda s: retype(s, "trusted_mask", -1), "trusted_mask and overruns are >= 0"),
        (1, lambda s: retype(s, "format", "csv"), "line 1: format: expected"),
        (1, lambda s: retype(s, "type", "tick"), "line 1: the first line must be a journal header"),
        (1, lambda s: "not json", "line 1: not a journal header"),
        (3, lambda s: retype(s, "type", "header"), "line 3: a second header"),
    ],
)
def test_malformed_journals_are_rejected_naming_line_and_field(
    drive: Drive, tmp_path: Path, line: int, edit: Any, message: str
) -> None:
    path = bad_journal(tmp_path, drive, line, edit)
    with pytest.raises(JournalError, match=r".*") as info:
        list(read_journal(path))
    assert str(path) in str(info.value) and message in str(info.value), str(info.value)


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(JournalError, match="no such file"):
        read_journal(tmp_path / "missing.jsonl")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(JournalError, match="empty, not a journal"):
        read_journal(empty)
    with pytest.raises(JournalError, match="is a directory"):
        read_journal(tmp_path)


def test_segments_of_different_runs_are_not_joined(drive: Drive, tmp_path: Path) -> None:
    other = tmp_path / "other.jsonl"
    other.write_bytes(encode_record(header(segment=1)) + encode_record(tick_entry(10_000)))
    with pytest.raises(JournalError, match="is not the run of"):
        read_journal([drive.rotated, other])


def test_nothing_after_the_run_ended(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    final = FinalEntry("stopped", 1.0, tick_entry(0).torque)
    path.write_bytes(encode_record(header()) + encode_record(final) + encode_record(tick_entry(1)))
    with pytest.raises(JournalError, match="a tick after the run ended"):
        list(read_journal(path))


def test_non_finite_config_values_survive_the_header(tmp_path: Path) -> None:
    config = parse_config({"controller": {"max_condition": 1e12}})
    h = journal_header(config, 1.0)
    assert math.isinf(parse_config({}).controller.max_condition)
    path = tmp_path / "j.jsonl"
    path.write_bytes(encode_record(h))
    assert header_config(read_journal(path).header).controller.max_condition == 1e12


def test_only_numbers_are_read_back_from_their_non_finite_spelling(tmp_path: Path) -> None:
    """A string setting that happens to read "Infinity" stays a string; inf is a number again."""
    config = parse_config({"bus": {"interface": "virtual", "channel": "Infinity"}})
    path = tmp_path / "j.jsonl"
    path.write_bytes(encode_record(journal_header(config, 1.0)))
    header = read_journal(path).header
    assert header.config["controller"]["max_condition"] == "Infinity"  # strict JSON on disk
    restored = header_config(header)
    assert restored == config and restored.bus.channel == "Infinity"
    assert math.isinf(restored.controller.max_condition)


# ---------------------------------------------------------------------------------- shutdown
HARNESS = ROOT / "tests" / "service_harness.py"


def harness_config(tmp_path: Path, journal: Path) -> Path:
    path = tmp_path / "rpic-can.toml"
    path.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "jsig-{time.monotonic_ns()}"\n'
        f'[journal]\npath = "{journal}"\n'
    )
    return path


def journaled_requests(journal: Any) -> list[tuple[int, float]]:
    sent = [t.torque for t in journal if t.torque.sent]
    assert journal.final is not None
    sent.append(journal.final.torque)
    return [(int(s.signals["REQUEST_ACTIVE"]), float(s.signals["TORQUE_REQUEST"])) for s in sent]


def test_sigterm_flushes_the_journal_ending_with_the_final_inactive_request(
    tmp_path: Path,
) -> None:
    path, record = tmp_path / "journal.jsonl", tmp_path / "frames.json"
    proc = subprocess.Popen(
        [sys.executable, str(HARNESS), str(harness_config(tmp_path, path)), str(record)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert proc.stdout is not None
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(60)  # "engaged", once the first active request is on the bus
    if lines != ["engaged\n"]:
        proc.kill()
        pytest.fail(f"the harness never engaged: {proc.communicate(timeout=30)}")
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    journal = read_journal(path)
    on_bus = [(f["active"], f["torque"]) for f in json.loads(record.read_text())]
    assert journaled_requests(journal) == on_bus  # every request on the bus, the last one too
    assert on_bus[-1] == (0, 0.0) and sum(a for a, _ in on_bus) > 20
    assert journal.final is not None and journal.final.reason == "stopped"
    assert journal.end is not None and journal.end.reason == "stopped"
    assert journal.warnings == []


def test_an_internal_error_still_journals_the_final_request(tmp_path: Path) -> None:
    path, record = tmp_path / "journal.jsonl", tmp_path / "frames.json"
    proc = subprocess.run(
        [sys.executable, str(HARNESS), str(harness_config(tmp_path, path)), str(record),
         "raise-at-tick", "400"],
        capture_output=True, text=True, cwd=ROOT, timeout=90, check=False,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    journal = read_journal(path)
    ticks = list(journal)
    assert len(ticks) == 400  # the tick that raised sent nothing and is not in the journal
    assert journal.final is not None and journal.final.reason == "internal error"
    assert journal.final.torque.counter == 400 % 16
    assert journal.end is not None and journal.end.reason == "internal error"
    on_bus = [(f["active"], f["torque"]) for f in json.loads(record.read_text())]
    assert [(int(t.torque.signals["REQUEST_ACTIVE"]), float(t.torque.signals["TORQUE_REQUEST"]))
            for t in ticks] + [(0, 0.0)] == on_bus  # fmt: skip


# ---------------------------------------------------------------------------- the shared worker
def test_the_background_worker_refuses_or_drops_when_full_and_hands_over_in_order() -> None:
    """rpic_can.background.BatchWorker, which the journal (refuse) and telemetry (drop the
    oldest) share: batches keep the order, a full queue does what the sink chose, close hands
    over the rest."""
    from rpic_can.background import BatchWorker

    batches: list[list[int]] = []
    refuse: BatchWorker[int] = BatchWorker(
        "t-refuse", batches.append, period_s=60.0, capacity=3, overflow="refuse"
    )
    assert [refuse.put(i) for i in range(5)] == [True, True, True, False, False]
    assert refuse.put(99, force=True) and refuse.dropped == 2 and refuse.pending == 4
    refuse.start()
    assert refuse.close(timeout_s=10.0)
    assert [x for b in batches for x in b] == [0, 1, 2, 99]
    batches.clear()
    drop: BatchWorker[int] = BatchWorker(
        "t-drop", batches.append, period_s=60.0, capacity=3, overflow="drop_oldest"
    )
    assert all(drop.put(i) for i in range(5)) and drop.dropped == 2
    drop.start()
    drop.wake()
    assert drop.close(timeout_s=10.0)
    assert [x for b in batches for x in b] == [2, 3, 4]
