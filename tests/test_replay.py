"""``rpic-can replay``: the recorded drive re-run offline, tick for tick, and the CLI around it."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from itertools import accumulate, pairwise, takewhile
from pathlib import Path
from typing import Any

import can
import pytest
from recorded_drive import Drive, recorded_drive

from rpic_can.cli import main
from rpic_can.codec import Codec
from rpic_can.config import parse_config
from rpic_can.journal import read_journal
from rpic_can.replay import (
    TICK_COLUMNS,
    BusFrame,
    read_bus_log,
    replay_bus_log,
    replay_journal,
    tick_row,
)
from rpic_can.safety import FaultCode, GateState

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def drive() -> Drive:
    return recorded_drive()


def journal_args(drive: Drive) -> list[str]:
    return [str(p) for p in drive.journal_files]


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = main(["replay", *args])
    out, err = capsys.readouterr()
    return rc, out, err


def comparable(row: dict[str, Any]) -> tuple[Any, ...]:
    """A row with NaN made comparable."""
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in row.values())


# ---------------------------------------------------------------------------------- exact
def test_the_replayed_drive_sends_exactly_what_the_daemon_sent(drive: Drive) -> None:
    replay = replay_journal(read_journal(drive.journal_files))
    ticks = replay.run()
    s = replay.summary
    assert s.exact and s.source == "journal"
    assert len(ticks) == drive.ticks
    mismatched = [t.k for t in ticks if not t.request_match]
    assert mismatched == [], f"ticks whose request differs: {mismatched[:10]}"
    assert s.compared == s.equal == drive.ticks
    assert s.status_compared == s.status_equal == sum(t.k % 10 == 0 for t in ticks) > 80
    assert s.final_match is True and s.clean_stop and not s.differs
    assert s.first_difference is None
    # ... and it is the same decision, not just the same bytes: state, estimate, α, reference.
    for t, r in zip(ticks, drive.results, strict=True):
        assert (t.state, t.fault, t.trusted_mask) == (r.state, r.fault, r.trusted_mask)
        assert t.time_s == r.time_s and t.alpha == r.alpha
        assert t.reference_mps == r.reference_mps
        assert t.estimate_mps == r.estimate_mps or (
            math.isnan(t.estimate_mps) and math.isnan(r.estimate_mps)
        )


def test_the_drive_covers_engagement_attack_overrun_bus_fault_and_brake(drive: Drive) -> None:
    """The exactness test above is only worth something if the drive did all of this."""
    ticks = replay_journal(read_journal(drive.journal_files)).run()
    states = [t.state for t in ticks]
    engaged = [i for i, s in enumerate(states) if s is GateState.ENGAGED]
    # What the loop recorded, for a failure to say why (it said why the drive once had only
    # 294-297 engaged ticks: its faults were placed by another clock than the car's; see
    # tests/recorded_drive.py).
    changes = [
        f"k={t.k} {t.state.name} {t.fault.name}"
        for i, t in enumerate(ticks)
        if i == 0 or (t.state, t.fault) != (ticks[i - 1].state, ticks[i - 1].fault)
    ]
    assert len(engaged) > 300, (drive.ticks, drive.overruns, changes)
    assert ticks[drive.stall_tick + 1].fault is FaultCode.LOOP_OVERRUN
    assert ticks[drive.stall_tick + 1].forced == ("loop_overrun@before",)
    bus_fault = [i for i, t in enumerate(ticks) if "bus_fault@after" in t.forced]
    assert len(bus_fault) == 1 and bus_fault[0] in drive.fail_sends_ticks
    assert ticks[bus_fault[0] + 1].fault is FaultCode.BUS_FAULT
    # The FL sensor (+3 m/s) is excluded while it lies and the car is engaged.
    attacked = [t for i, t in enumerate(ticks) if i in engaged and t.t_s > 4.5]
    assert attacked and sum(t.trusted_mask & 1 for t in attacked) / len(attacked) < 0.05
    # Re-engaged twice after the faults, then the brake ends it.
    entries = [
        i
        for i in range(1, len(states))
        if states[i] is GateState.ENGAGED and states[i - 1] is not GateState.ENGAGED
    ]
    assert len(entries) == 3
    assert states[-1] is GateState.STANDBY and engaged[-1] < len(ticks) - 1


def test_replay_is_deterministic_across_runs_and_hash_seeds(drive: Drive, tmp_path: Path) -> None:
    first = [comparable(tick_row(t)) for t in replay_journal(read_journal(drive.journal_files))]
    second = [comparable(tick_row(t)) for t in replay_journal(read_journal(drive.journal_files))]
    assert first == second
    outputs = []
    for seed in ("1", "4242"):
        out = tmp_path / f"seed{seed}.csv"
        env = {**os.environ, "PYTHONHASHSEED": seed}
        proc = subprocess.run(
            [sys.executable, "-m", "rpic_can.cli", "replay", *journal_args(drive), "--out",
             str(out), "--check"],
            capture_output=True, text=True, cwd=ROOT, env=env, timeout=180, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stdout + proc.stderr
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]


def test_a_different_configuration_is_noticed(drive: Drive) -> None:
    """The comparison can fail: replaying with other controller settings does not match."""
    config = parse_config(
        {
            **dict(read_journal(drive.journal_files).header.config),
            "controller": {"smoothness_s2": 0.5},
        }
    )
    replay = replay_journal(read_journal(drive.journal_files), config)
    ticks = replay.run()
    assert replay.summary.differs and replay.summary.equal < len(ticks)
    first = replay.summary.first_difference
    assert first is not None and first.state is GateState.ENGAGED


def altered_journal(drive: Drive, tmp_path: Path) -> tuple[list[Path], int]:
    """The journal with one CRUISE_COMMAND frame re-encoded (valid CRC) with the brake pressed,
    in the first engaged stretch. Returns the files and the k of the altered tick."""
    codec = Codec()
    cruise_id = codec.spec("CRUISE_COMMAND").frame_id
    lines = drive.rotated.read_text().splitlines()
    engaged_from = next(i for i, r in enumerate(drive.results) if r.state is GateState.ENGAGED)
    for n, line in enumerate(lines[1:], start=1):
        obj = json.loads(line)
        if obj["k"] < drive.results[engaged_from].tick + 100:
            continue
        for frame in obj["frames"]:
            if frame[0] == cruise_id:
                decoded = codec.decode(cruise_id, bytes.fromhex(frame[1]))
                signals = {**decoded.signals, "BRAKE_PRESSED": 1}
                frame[1] = codec.encode("CRUISE_COMMAND", signals, decoded.counter).hex()
                lines[n] = json.dumps(obj, separators=(",", ":"))
                altered = tmp_path / "journal.jsonl.1"
                altered.write_text("\n".join(lines) + "\n")
                current = tmp_path / "journal.jsonl"
                current.write_bytes(drive.journal.read_bytes())
                return [altered, current], obj["k"]
    raise AssertionError("no cruise command frame while engaged")


def test_check_passes_on_the_journal_and_names_the_altered_tick(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, err = run_cli(capsys, *journal_args(drive), "--check")
    assert rc == 0, out + err
    assert f"equal to the record (bytes): {drive.ticks} of {drive.ticks}" in out
    assert "exact: tick for tick" in out and "final inactive request: equal" in out

    files, k = altered_journal(drive, tmp_path)
    rc, out, err = run_cli(capsys, *map(str, files), "--check")
    assert rc == 1, out + err
    assert f"check failed: the first tick that differs is tick k={k} " in out
    assert f"first differing tick: k={k} " in out and "replayed standby" in out
    # Without --check a difference is reported but is not a failure.
    rc, out, _ = run_cli(capsys, *map(str, files), "--out", str(tmp_path / "x.csv"))
    assert rc == 0 and f"first differing tick: k={k} " in out


# ---------------------------------------------------------------------------------- outputs
def test_csv_output(drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ticks.csv"
    rc, stdout, _ = run_cli(capsys, *journal_args(drive), "--out", str(out))
    assert rc == 0 and f"ticks written to {out}" in stdout
    text = out.read_text().splitlines()
    assert text[0].startswith("# rpic-can replay of ") and "exact: tick for tick" in text[0]
    body = [line for line in text if not line.startswith("#")]
    rows = list(csv.DictReader(body))
    assert tuple(rows[0]) == TICK_COLUMNS and len(rows) == drive.ticks
    assert {r["match"] for r in rows} == {"1"}
    assert {r["state"] for r in rows} >= {"standby", "engaged", "fault"}
    assert rows[drive.stall_tick + 1]["forced"] == "loop_overrun@before"
    engaged = [r for r in rows if r["state"] == "engaged"]
    assert all(r["active"] == "1" and r["request_hex"] == r["logged_hex"] for r in engaged)
    assert float(engaged[-1]["alpha"]) < 1.0 and float(engaged[-1]["reference_mps"]) > 10


def test_jsonl_output_and_csv_on_stdout(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ticks.jsonl"
    rc, _, _ = run_cli(capsys, *journal_args(drive), "--out", str(out))
    assert rc == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert records[0]["type"] == "replay" and records[0]["exact"] is True
    assert records[-1]["type"] == "summary" and records[-1]["equal"] == drive.ticks
    ticks = [r for r in records if r["type"] == "tick"]
    assert len(ticks) == drive.ticks and set(ticks[0]) == {"type", *TICK_COLUMNS}
    rc, stdout, stderr = run_cli(capsys, *journal_args(drive))  # CSV on stdout, summary on stderr
    assert rc == 0 and stdout.count("\n") == drive.ticks + 3
    assert "replay of" in stderr and "replay of" not in stdout.split("\n", 1)[1]


def test_a_mid_run_segment_replays_approximately(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    replay = replay_journal(read_journal(drive.journal))
    ticks = replay.run()
    assert not replay.summary.exact and any("APPROXIMATE" in n for n in replay.summary.notes)
    assert ticks[0].k == read_journal(drive.journal).header.first_k
    assert replay.summary.final_match is True  # the counters are taken over from the segment
    rc, out, _ = run_cli(capsys, str(drive.journal), "--out", str(tmp_path / "mid.csv"))
    assert rc == 0 and "APPROXIMATE" in out and "segment 1 of its run" in out


# ---------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: [str(d / "missing.jsonl")], "no such file"),
        (lambda d: [str(d / "missing.log")], "no such file"),
        (lambda d: [str(_write(d / "x.jsonl", "hello\n"))], "line 1: not a journal header"),
        (lambda d: [str(_write(d / "x.txt", "hello\n"))], "not a bus log python-can reads"),
        (lambda d: [str(_write(d / "x.log", "(1.0) vcan0 0A0#00\nnonsense\n(2.0) vcan0\n"))],
         "x.log line 2: not a candump -L line"),
    ],
)  # fmt: skip
def test_bad_logs_exit_2_with_a_message_and_no_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Any, message: str
) -> None:
    rc, out, err = run_cli(capsys, *make(tmp_path))
    assert rc == 2 and message in err, err
    assert "Traceback" not in out + err


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_bad_options_exit_2(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, _, err = run_cli(capsys, str(drive.journal), "--out", str(tmp_path / "x.txt"))
    assert rc == 2 and "--out: expected a .csv or .jsonl" in err
    bad = _write(tmp_path / "bad.toml", "[loop]\nrate_hz = -1\n")
    rc, _, err = run_cli(capsys, str(drive.journal), "--config", str(bad))
    assert rc == 2 and "loop.rate_hz" in err
    rc, _, err = run_cli(capsys, str(drive.journal), str(drive.bus_log))
    assert rc == 2 and "give one bus log, or the files of one journal" in err
    header = json.loads(drive.rotated.read_text().splitlines()[0])
    header["config"]["loop"]["rate_hz"] = "fast"
    broken = _write(tmp_path / "broken.jsonl", json.dumps(header) + "\n")
    rc, _, err = run_cli(capsys, str(broken))
    assert rc == 2 and "line 1 (the header's config)" in err and "loop.rate_hz" in err
    corrupt = tmp_path / "corrupt.jsonl"
    lines = drive.rotated.read_text().splitlines()
    lines[10] = lines[10][:50]
    corrupt.write_text("\n".join(lines) + "\n")
    rc, _, err = run_cli(capsys, str(corrupt), "--check")
    assert rc == 2 and "line 11: not a JSON object" in err and "Traceback" not in err


def test_a_truncated_journal_replays_with_a_warning(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = drive.rotated.read_bytes()
    cut = tmp_path / "cut.jsonl"
    cut.write_bytes(data[:-25])
    rc, out, _ = run_cli(capsys, str(cut), "--check")
    assert rc == 0, out  # every complete tick still matches; the run was merely cut short
    assert "truncated last line ignored" in out and "no end record" in out
    assert "no final request" in out


# ---------------------------------------------------------------------------------- bus logs
# The drive ran in real time, so how its bus log differs from its journal depends on how busy
# the machine was: on a loaded one frames reach the daemon a tick later than the log shows,
# requests go out late and the loop overruns more often. The assertions below are therefore
# drawn from the records themselves (which frames each tick drained, the log's timestamps, the
# daemon's own fault episodes and status frames) and from the tick and status period, never
# from shares that a busy machine can push under a fixed threshold.
REQUEST_ID, STATUS_ID = 0x100, 0x300


def input_ticks(drive: Drive) -> list[tuple[int, int]]:
    """For every input frame, in order: the markers tick the log puts it in (it is logged
    before that tick's request) and the one whose request followed the daemon's draining it,
    by the journal (the next request sent, for a tick whose send failed). They differ where
    the daemon got the frame late (a busy machine), and by a tick either way where the virtual
    bus handed a frame to the daemon and to the logger on either side of a request."""
    journal = list(read_journal(drive.journal_files))
    drained, sent_before = [], 0
    for t in journal:
        drained += [sent_before] * len(t.frames)
        sent_before += t.torque.sent
    logged, requests = [], 0
    for m in can.LogReader(str(drive.bus_log)):
        if m.arbitration_id == REQUEST_ID:
            requests += 1
        elif m.arbitration_id != STATUS_ID:
            logged.append(requests)
    # The frames the daemon dropped as older than its first deadline lead the log.
    logged = logged[drive.before_start :]
    return list(zip(logged, drained, strict=False))  # the log goes on after the last tick


def marker_of_daemon_tick(drive: Drive) -> dict[int, int]:
    """Daemon tick (journal order) -> the markers tick of its request on the bus, for the ticks
    whose request went out (a failed send leaves no marker)."""
    sent = [n for n, t in enumerate(read_journal(drive.journal_files)) if t.torque.sent]
    return {n: k for k, n in enumerate(sent)}


def assert_engagement_follows_the_record(ticks: list[Any], late: int, early: int) -> None:
    """Where the replayed active bit differs from the one on the bus, the record's active bit
    changed at most ``late`` ticks before (a fault the replay takes from a status frame, up to
    a status period late) or ``early`` ticks after (the replay saw an input, the driver's
    engage say, that many ticks before the daemon got it)."""
    changes, last = [], None
    for i, t in enumerate(ticks):
        if t.logged_active is not None:
            if last is not None and t.logged_active != last:
                changes.append(i)
            last = t.logged_active
    unexplained = [
        t.k
        for i, t in enumerate(ticks)
        if t.request_match is not None
        and t.active != t.logged_active
        and not any(c - early <= i <= c + late for c in changes)
    ]
    assert unexplained == [], (unexplained[:20], changes, late, early)


def test_a_candump_log_replays_approximately_and_says_so(
    drive: Drive, capsys: pytest.CaptureFixture[str]
) -> None:
    replay = replay_bus_log(read_bus_log(drive.bus_log), drive.config, "markers")
    ticks = replay.run()
    s = replay.summary
    assert s.source == "bus-log" and not s.exact
    assert any(n.startswith("APPROXIMATE") for n in s.notes)
    on_bus = sum(m.arbitration_id == REQUEST_ID for m in can.LogReader(str(drive.bus_log)))
    assert len(ticks) == s.compared == on_bus  # one tick per request seen on the bus
    # Equal tick for tick while every tick is fed the frames the daemon drained on it.
    frames = input_ticks(drive)
    regrouped = min((min(g, d) for g, d in frames if d != g), default=len(ticks))
    assert s.first_difference is None or s.first_difference.k >= regrouped, (regrouped, s)
    # The engagement follows the daemon's: up to a status period late where the replay takes
    # a forced fault from the daemon's RPIC_STATUS frames, and early (late) by at most as many
    # ticks as the daemon got an input frame after (before) the log shows it.
    period = drive.config.loop.ticks_per_status
    lag = max(0, *(d - g for g, d in frames))
    lead = max(0, *(g - d for g, d in frames))
    assert_engagement_follows_the_record(ticks, late=period + lead, early=lag)
    # The daemon's forced faults (the overrun and bus faults, and any a busy machine added)
    # are followed although the log does not show the forcing: from the tick after a status
    # frame on the bus reports one, the replay is in that FAULT for as long as the daemon is
    # (but for its last `lag` ticks, when the replay may have seen the driver's engage).
    journal = list(read_journal(drive.journal_files))
    marker = marker_of_daemon_tick(drive)
    daemon, end = drive.results, len(drive.results)
    forced_codes = (FaultCode.LOOP_OVERRUN, FaultCode.BUS_FAULT)
    checked: dict[FaultCode, int] = dict.fromkeys(forced_codes, 0)
    for n, t in enumerate(journal):
        if t.status is None or not t.status.sent or t.status.signals["STATE"] != GateState.FAULT:
            continue
        code = FaultCode(int(t.status.signals["FAULT_CODE"]))
        if code not in checked:
            continue
        episode = list(takewhile(lambda m: daemon[m].state is GateState.FAULT, range(n + 1, end)))
        markers = [marker[m] for m in episode if m in marker]
        for k in markers[: max(0, len(markers) - lag)]:
            assert (ticks[k].state, ticks[k].fault) == (GateState.FAULT, code), (n, k, lag)
            checked[code] += 1
    # (Both kinds, when the drive went as scripted: test_the_drive_covers_... checks that.)
    assert any(checked.values()), checked
    rc, out, _ = run_cli(capsys, str(drive.bus_log), "--config", str(_toml(drive)), "--check")
    assert "(bus-log, APPROXIMATE)" in out and "requests equal to the record (torque" in out
    assert rc == (1 if s.differs else 0)


def _toml(drive: Drive) -> Path:
    path = drive.directory / "config.toml"
    path.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{drive.config.bus.channel}"\n')
    return path


def test_a_bus_log_at_the_configured_rate_and_without_the_daemon(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rate = replay_bus_log(read_bus_log(drive.bus_log), drive.config, "rate")
    ticks = rate.run()
    tick_s = drive.config.loop.tick_s
    stamps = [m.timestamp for m in can.LogReader(str(drive.bus_log))]
    # One tick per tick period of the log's own time span, from its first frame.
    span = max(stamps) - stamps[0]
    assert abs(len(ticks) - span / tick_s) <= 1, (len(ticks), span / tick_s)
    assert [t.k for t in ticks] == list(range(len(ticks)))
    assert all(abs(t.t_s - t.k * tick_s) < 1e-6 for t in ticks)
    # Each tick is compared with the first request logged within one tick after it: at most
    # one tick per request, and at least one per request that came a tick (plus the log's
    # worst step back in time) after the one before.
    requests = [
        m.timestamp for m in can.LogReader(str(drive.bus_log)) if m.arbitration_id == REQUEST_ID
    ]
    step_back = max(latest - t for latest, t in zip(accumulate(stamps, max), stamps, strict=True))
    spaced = sum(b - a >= tick_s + step_back for a, b in pairwise(requests))
    assert spaced <= rate.summary.compared <= len(requests), (spaced, rate.summary.compared)
    # As for the markers, a tick more either way for the rate grid's offset from the daemon's.
    frames = input_ticks(drive)
    lag = max(0, *(d - g for g, d in frames))
    lead = max(0, *(g - d for g, d in frames))
    period = drive.config.loop.ticks_per_status
    assert_engagement_follows_the_record(ticks, late=period + lead + 1, early=lag + 1)
    # A capture of the inputs only (no daemon frames): auto picks the rate, nothing to compare.
    inputs_only = tmp_path / "inputs.log"
    with can.Logger(str(inputs_only)) as logger:
        for msg in can.LogReader(str(drive.bus_log)):
            if msg.arbitration_id not in (REQUEST_ID, STATUS_ID):
                logger.on_message_received(msg)
    rc, out, err = run_cli(capsys, str(inputs_only), "--out", str(tmp_path / "in.csv"))
    assert rc == 0, err
    assert "ticks at the configured 100 Hz" in out and "no request in the record" in out
    rows = [r for r in (tmp_path / "in.csv").read_text().splitlines() if not r.startswith("#")]
    states = {r["state"] for r in csv.DictReader(rows)}
    assert "engaged" in states  # the driver's own engage button is in the inputs


def test_a_status_of_the_fault_the_replay_just_left_does_not_put_it_back(
    drive: Drive, tmp_path: Path
) -> None:
    """On a busy machine the daemon gets an input frame a tick or two later than the log shows
    it: the replay then leaves a FAULT on the driver's engage a tick before the daemon, whose
    next status frame still reports the FAULT. Made here by repeating, right after the
    request of the daemon's re-engagement, the last status frame that reported the overrun
    fault: the replay stays engaged (it once went back to FAULT until the driver's next
    engage, some 200 ticks of difference)."""
    codec = Codec()
    lines = drive.bus_log.read_text().splitlines()

    def frame(line: str) -> tuple[int, dict[str, float]]:
        arbitration_id, data = line.split()[2].split("#")
        return int(arbitration_id, 16), codec.decode(
            int(arbitration_id, 16), bytes.fromhex(data)
        ).signals

    last_fault_status, engaged_at = None, None
    for n, line in enumerate(lines):
        arbitration_id, signals = frame(line)
        if arbitration_id == STATUS_ID and signals["FAULT_CODE"] == FaultCode.LOOP_OVERRUN:
            last_fault_status = line if signals["STATE"] == GateState.FAULT else last_fault_status
        elif arbitration_id == REQUEST_ID and last_fault_status and signals["REQUEST_ACTIVE"]:
            engaged_at = n
            break
    assert last_fault_status is not None and engaged_at is not None
    stamp = lines[engaged_at].split()[0]
    late_status = " ".join([stamp, *last_fault_status.split()[1:]])
    edited = tmp_path / "late-status.log"
    edited.write_text("\n".join([*lines[: engaged_at + 1], late_status, *lines[engaged_at + 1 :]]))
    edited.write_text(edited.read_text() + "\n")
    original = replay_bus_log(read_bus_log(drive.bus_log), drive.config, "markers").run()
    replayed = replay_bus_log(read_bus_log(edited), drive.config, "markers").run()
    k = sum(frame(line)[0] == REQUEST_ID for line in lines[:engaged_at])  # its markers tick
    assert replayed[k].state is GateState.ENGAGED and replayed[k].logged_active
    # 100 ticks after the re-engagement, but not into the drive's next event: the sends it
    # fails on purpose (BUS_FAULT forced). The recording is real time, so where that falls
    # moves with the machine: from tick 650 here (112 after k), from 598 in a fresh clone's
    # CI run, whose window of 100 then reached into it and failed.
    end = min(k + 100, drive.fail_sends_ticks.start)
    assert end - k >= 50, (k, drive.fail_sends_ticks)
    assert [t.state for t in replayed[k:end]] == [t.state for t in original[k:end]]
    assert all(not t.forced for t in replayed[k:end])


def test_a_bus_log_cut_mid_line_is_read_up_to_that_line(tmp_path: Path, drive: Drive) -> None:
    lines = drive.bus_log.read_text().splitlines()
    cut = tmp_path / "cut.log"
    cut.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:15])  # "(1797146003.12"
    whole = list(read_bus_log(drive.bus_log))
    assert list(read_bus_log(cut)) == whole[:-1]


def test_bus_log_frames_the_daemon_never_sees_are_skipped(tmp_path: Path) -> None:
    path = tmp_path / "odd.log"
    path.write_text(
        "(1.000000) vcan0 0A0#0011223344556677\n"
        "(1.001000) vcan0 12345678#00\n"  # extended id
        "(1.002000) vcan0 0A1#R\n"  # remote frame
        "(1.003000) vcan0 0A1#0011223344556677\n"
    )
    assert list(read_bus_log(path)) == [
        BusFrame(0x0A0, bytes.fromhex("0011223344556677"), 1.0),
        BusFrame(0x0A1, bytes.fromhex("0011223344556677"), 1.003),
    ]
