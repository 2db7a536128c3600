"""``rpic-can replay`` on bad, odd and cut-short input: one clear message, the right exit status,
never a traceback (issue 13). The recorded drive is not needed: a short run of the daemon
without a car journals an exact little journal, and the bus logs are written here."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from rpic_can.cli import main
from rpic_can.config import parse_config
from rpic_can.journal import JournalError, SentFrame, TickEntry, encode_record, read_journal
from rpic_can.loop import journal_header
from rpic_can.replay import BusLogError, read_bus_log
from rpic_can.safety import FaultCode, GateState
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService

ROOT = Path(__file__).resolve().parents[1]

# A candump -L capture of the car's inputs and the daemon's requests, the way candump writes it.
FRAMES = [
    "(1700000000.000000) can0 0A0#1000F601F8010000",
    "(1700000000.001000) can0 0A1#FF00F601ED010000",
    "(1700000000.010000) can0 100#9B00000000000000",
    "(1700000000.011000) can0 0A0#2F01F101F7010000",
    "(1700000000.020000) can0 100#A100000000000000",
    "(1700000000.021000) can0 0A0#3F01F101F7010000",
    "(1700000000.030000) can0 100#B200000000000000",
]


@pytest.fixture(scope="module")
def journal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An exact journal of about 40 ticks: the daemon on a virtual bus, no vehicle."""
    path = tmp_path_factory.mktemp("quiet") / "journal.jsonl"
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": f"rperr-{time.monotonic_ns()}"},
            "journal": {"path": str(path), "flush_interval_s": 0.05},
        }
    )
    CruiseService(config, notifier=Notifier({})).run(0.4)
    return path


def idle_tick(k: int, torque: SentFrame) -> TickEntry:
    """A tick of a daemon that received nothing, at 100 Hz from 100 s."""
    return TickEntry(
        k, 100.0 + k / 100, 0.0, 0.0, (), (), torque, None, GateState.OFF, FaultCode.NONE, 0, 0
    )


@pytest.fixture(scope="module")
def long_journal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3000 idle ticks (their requests need not match): more CSV than a pipe holds."""
    path = tmp_path_factory.mktemp("long") / "journal.jsonl"
    idle = SentFrame(0, {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}, bytes(8), True)
    with path.open("wb") as fh:
        fh.write(encode_record(journal_header(parse_config({}), 100.0)))
        for k in range(3000):
            fh.write(encode_record(idle_tick(k, idle)))
    return path


def replay(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str, str]:
    rc = main(["replay", *map(str, args)])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def edited(journal: Path, to: Path, line: int, edit: Callable[[dict], dict]) -> Path:
    lines = journal.read_text().splitlines()
    lines[line - 1] = json.dumps(edit(json.loads(lines[line - 1])))
    return write(to, "\n".join(lines) + "\n")


def test_the_quiet_journal_checks(journal: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The reference point for the rest: a good journal passes --check, silently on stderr."""
    rc, out, err = replay(capsys, journal, "--check")
    assert rc == 0 and "exact: tick for tick" in out, out + err
    assert err == ""


# ------------------------------------------------------------ 1. nothing compared is no pass
@pytest.mark.parametrize("check", [True, False])
def test_an_empty_or_header_only_log_has_nothing_to_replay(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], check: bool
) -> None:
    flags = ["--check"] if check else []
    empty = write(tmp_path / "empty.log", "")
    rc, _, err = replay(capsys, empty, *flags)
    assert rc == 2 and f"{empty}: nothing to replay: no CAN data frame in it" in err
    header_only = write(tmp_path / "header.jsonl", journal.read_text().splitlines()[0] + "\n")
    rc, out, err = replay(capsys, header_only, *flags)
    assert rc == 2 and f"{header_only}: nothing to replay: the journal holds no tick" in err
    assert out == ""  # no CSV header for zero ticks either


@pytest.mark.parametrize("text", ["hello\n", "hello world\nfoo bar\n", "# a comment\n\n"])
def test_a_text_file_named_log_is_not_a_bus_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str
) -> None:
    path = write(tmp_path / "notes.log", text)
    rc, _, err = replay(capsys, path, "--check")
    assert rc == 2 and f"{path} line 1: not a candump -L line" in err, err


def test_check_with_nothing_to_compare_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    inputs = write(tmp_path / "inputs.log", "\n".join([*FRAMES[:2], FRAMES[3]]) + "\n")
    rc, out, err = replay(capsys, inputs, "--check")
    assert rc == 2 and "check failed: nothing to compare" in err and str(inputs) in err
    assert "no request in the record" in out
    rc, _, _ = replay(capsys, inputs, "--out", tmp_path / "x.csv")  # without --check: a replay
    assert rc == 0


def test_a_journal_whose_ticks_go_back_in_time_is_malformed(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def back(obj: dict) -> dict:
        return {**obj, "now_s": obj["now_s"] - 5.0}

    bad = edited(journal, tmp_path / "back.jsonl", 8, back)
    with pytest.raises(JournalError, match=r"line 8 \(k=\d+\): now_s=.* goes back in time"):
        list(read_journal(bad))
    rc, _, err = replay(capsys, bad, "--check")
    assert rc == 2 and f"{bad} line 8 (k=" in err and "goes back in time" in err, err
    rc, _, err = replay(capsys, bad, "--out", tmp_path / "back.csv")
    assert rc == 2 and f"{tmp_path / 'back.csv'}: not written" in err, err


def test_a_replay_that_fails_half_way_leaves_the_previous_out_as_it_was(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--out is written beside itself and renamed over the old one only when whole: a replay
    that fails half-way costs neither the previous output nor what it had replayed."""
    out = tmp_path / "ticks.csv"
    rc, _, err = replay(capsys, journal, "--out", out)
    assert rc == 0, err
    good = out.read_text()
    assert not out.with_name("ticks.csv.partial").exists()

    def back(obj: dict) -> dict:
        return {**obj, "now_s": obj["now_s"] - 5.0}

    bad = edited(journal, tmp_path / "back.jsonl", 8, back)
    rc, _, err = replay(capsys, bad, "--out", out)
    partial = out.with_name("ticks.csv.partial")
    assert rc == 2 and f"{out}: not written (a previous ticks.csv is unchanged)" in err, err
    assert f"the ticks replayed before it are in {partial}" in err, err
    assert out.read_text() == good
    rows = [line for line in partial.read_text().splitlines() if not line.startswith("#")]
    assert 1 < len(rows) < len(good.splitlines())  # the header and the ticks before line 8


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda o: {**o, "now_s": float("nan")}, "now_s: expected a finite number"),
        (lambda o: {**o, "k": -1}, "k: a tick index is >= 0"),
        (lambda o: {**o, "frames": [[160, "00", float("inf")]]}, "stamp: expected a finite"),
    ],
)
def test_non_finite_times_and_negative_ticks_are_malformed(
    journal: Path, tmp_path: Path, edit: Callable[[dict], dict], message: str
) -> None:
    bad = edited(journal, tmp_path / "bad.jsonl", 2, edit)
    with pytest.raises(JournalError, match="line 2") as info:
        list(read_journal(bad))
    assert message in str(info.value)


# ------------------------------------------------------------ 2. a closed pipe on stdout
def run_piped(args: list[str], lines: int) -> tuple[int, str, list[str]]:
    """``rpic-can ARGS | head -LINES``: the exit status, stderr, and what head saw."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rpic_can.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    seen = [proc.stdout.readline() for _ in range(lines)]
    proc.stdout.close()  # head exits
    err = proc.stderr.read()
    return proc.wait(timeout=120), err, seen


def test_csv_into_a_closed_pipe_stops_quietly_with_141(long_journal: Path) -> None:
    rc, err, seen = run_piped(["replay", str(long_journal)], 2)
    assert seen[0].startswith("# rpic-can replay of ")
    assert rc == 141, err
    assert err == ""  # no "Broken pipe", no "Exception ignored", no traceback


def test_a_closed_pipe_does_not_change_the_verdict(journal: Path) -> None:
    rc, err, seen = run_piped(["replay", str(journal), "--check"], 1)
    assert seen[0].startswith("replay of ") and rc == 0 and err == ""


# ------------------------------------------------------------ 3. candump without -L
@pytest.mark.parametrize(
    "line",
    [
        "  can0  0A0   [8]  10 00 F6 01 F8 01 00 00",
        " (1700000000.000000)  can0  0A0   [8]  10 00 F6 01 F8 01 00 00",
        " (000.000000)  can0  RX - -  0A0   [8]  10 00 F6 01 F8 01 00 00",
        "  vcan0  12345678   [2]  10 00",
    ],
)
def test_plain_candump_output_is_refused_saying_to_record_with_minus_l(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str
) -> None:
    path = write(tmp_path / "plain.log", line + "\n" + line + "\n")
    rc, _, err = replay(capsys, path)
    assert rc == 2 and f"{path} line 1: candump's plain output" in err
    assert "record the bus with `candump -L`" in err and "unpack" not in err


# ------------------------------------------------------------ 4. a directory as LOG
@pytest.mark.parametrize("name", ["captures", "captures.log", "journal.jsonl"])
def test_a_directory_is_said_to_be_a_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    (tmp_path / name).mkdir()
    rc, _, err = replay(capsys, tmp_path / name)
    assert rc == 2 and f"{tmp_path / name}: is a directory" in err and "no such" not in err


# ------------------------------------------------------------ 5. a last line cut short
def test_a_bus_log_cut_mid_line_warns_and_counts_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = write(tmp_path / "cut.log", "\n".join(FRAMES) + "\n" + FRAMES[0][:24])
    log = read_bus_log(cut)
    assert len(list(log)) == len(FRAMES) and len(log.warnings) == 1
    out = tmp_path / "cut.jsonl"
    rc, stdout, err = replay(capsys, cut, "--out", out)
    assert rc == 0
    warning = f"warning: {cut} line {len(FRAMES) + 1}: the last line is cut short"
    assert warning in err  # on stderr, whatever stdout is
    assert "1 warning about the input" in stdout and warning in stdout  # and in the summary
    summary = json.loads(out.read_text().splitlines()[-1])
    assert summary["type"] == "summary" and len(summary["warnings"]) == 1
    # A whole last line is no warning, even if it has no newline of its own to spare.
    whole = write(tmp_path / "whole.log", "\n".join(FRAMES) + "\n")
    rc, _, err = replay(capsys, whole, "--out", tmp_path / "whole.csv")
    assert rc == 0 and "warning" not in err


def test_a_journal_cut_mid_line_warns_on_stderr(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = journal.read_bytes()
    cut = write(tmp_path / "cut.jsonl", data[: len(data) - 20])
    rc, out, err = replay(capsys, cut, "--out", tmp_path / "cut.csv")
    assert rc == 0
    assert "warning: " in err and "truncated last line ignored" in err
    assert "warnings about the input" in out  # cut line and the missing end record
    # A last line that is whole (it ends in a newline) but corrupt is an error, not a cut.
    lines = journal.read_text().splitlines()
    corrupt = write(tmp_path / "corrupt.jsonl", "\n".join([*lines[:-1], lines[-1][:30]]) + "\n")
    rc, _, err = replay(capsys, corrupt)
    assert rc == 2 and f"line {len(lines)}: not a JSON object" in err


# ------------------------------------------------------------ 6. --bus-ticks with a journal
@pytest.mark.parametrize("ticks", ["markers", "rate", "auto"])
def test_bus_ticks_is_refused_with_a_journal(
    journal: Path, capsys: pytest.CaptureFixture[str], ticks: str
) -> None:
    rc, out, err = replay(capsys, journal, "--bus-ticks", ticks)
    assert rc == 2 and out == "" and "--bus-ticks: for a bus log only" in err


# ------------------------------------------------------------ 8. progress on a terminal
class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_and_only_there(
    journal: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rc, _, err = replay(capsys, journal, "--out", tmp_path / "a.csv")
    assert rc == 0 and "\r" not in err and "ticks/s" not in err  # stderr is no terminal here
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    monkeypatch.setenv("COLUMNS", "100")
    assert main(["replay", str(journal), "--out", str(tmp_path / "b.csv")]) == 0
    assert "replay:" in terminal.getvalue() and "ticks" in terminal.getvalue()
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


# ------------------------------------------------------------ the other inputs
def test_out_that_fails_while_writing_is_a_runtime_failure(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    full = tmp_path / "full.csv"
    full.symlink_to("/dev/full")
    rc, _, err = replay(capsys, journal, "--out", full)
    assert rc == 1 and f"--out: cannot write {full}: No space left on device" in err


def bad_inputs(d: Path, journal: Path) -> list[tuple[list[str | Path], str]]:
    """(arguments, what stderr must say) for every bad input of the replay path."""
    lines = journal.read_text().splitlines()
    header = json.loads(lines[0])
    later = [f.replace("(1700000000.", "(1700000005.") for f in FRAMES]  # a second capture
    os.makedirs(d / "folder.csv", exist_ok=True)
    return [
        ([d / "missing.log"], "missing.log: no such file"),
        ([d / "missing.jsonl"], "missing.jsonl: no such file"),
        ([d], "is a directory, not a bus log"),
        ([write(d / "empty.log", "")], "no CAN data frame"),
        ([write(d / "empty.jsonl", "")], "line 1: empty, not a journal"),
        ([write(d / "text.txt", "hello\n")], "not a bus log python-can reads"),
        ([write(d / "binary.log", bytes(range(128, 256)) * 4)], "line 1: not ASCII text"),
        ([write(d / "latin1.log", "(1.0) can0 0A0#00 é\n".encode("latin-1"))], "ASCII"),
        ([write(d / "binary.jsonl", b"\x89PNG\r\n\x1a\n" + bytes(300))], "line 1: not a journal"),
        ([write(d / "binary.blf", bytes(range(256)))], "not a .blf bus log"),
        ([write(d / "binary.db", bytes(range(256)))], "cannot be read"),
        ([write(d / "nul.log", b"\0" * 100 + b"\n")], "NUL"),
        ([write(d / "nan.log", "(nan) can0 0A0#00\n")], "line 1: timestamp nan is not a finite"),
        ([write(d / "inf.log", FRAMES[0] + "\n(inf) can0 0A0#00\n")], "line 2: timestamp inf"),
        (
            [write(d / "pieced.log", "\n".join([*later, *FRAMES]) + "\n")],
            f"line {len(later) + 1}: timestamp 1700000000.000000 is 5.030000 s before",
        ),
        (
            [write(d / "jump.log", FRAMES[0] + "\n(1800000000.0) can0 0A0#00\n")],
            "line 2: timestamp 1800000000.000000 is 100000000 s after",
        ),
        (
            [write(d / "v3.jsonl", json.dumps({**header, "version": 3}) + "\n")],
            "line 1: version: this rpic_can reads journal version 2, got 3",
        ),
        (
            [write(d / "v1.jsonl", json.dumps({**header, "version": 1}) + "\n")],
            "line 1: version: a version-1 journal (written by rpic_can",
        ),
        ([journal, journal], "given twice"),
        ([journal, write(d / "x.log", FRAMES[0] + "\n")], "give one bus log"),
        ([journal, "--config", d / "missing.toml"], "--config: invalid configuration"),
        ([journal, "--config", d], "is a directory, not a TOML file"),
        ([journal, "--config", write(d / "bad.toml", b"\xff\xfe[bus]\n")], "not UTF-8"),
        ([journal, "--config", write(d / "neg.toml", "[loop]\nrate_hz = -1\n")], "rate_hz"),
        ([journal, "--out", d / "folder.csv"], "--out: " + str(d / "folder.csv") + " is a dir"),
        ([journal, "--out", d / "nowhere" / "x.csv"], "nowhere: no such directory"),
        ([journal, "--out", d / "text.txt" / "x.csv"], "text.txt: not a directory"),
        ([journal, "--out", d / "x.txt"], "--out: expected a .csv or .jsonl"),
        ([journal, "--out", journal], "is the log being replayed"),
        ([journal, "--bus-ticks", "rate"], "--bus-ticks: for a bus log only"),
    ]


def test_bad_inputs_exit_2_with_one_message_and_no_traceback(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = journal.read_bytes()
    cases = bad_inputs(tmp_path, journal)
    failures = []
    for args, message in cases:
        for check in ([], ["--check"]):
            try:
                rc, out, err = replay(capsys, *args, *check)
            except Exception as error:  # collected, reported below
                failures.append((args, check, f"raised {error!r}"))
                continue
            if rc != 2 or message not in err or "Traceback" in out + err:
                failures.append((args, check, rc, err))
    assert failures == [], failures
    assert journal.read_bytes() == before  # --out never overwrote the log


def test_bad_inputs_in_a_subprocess_show_no_traceback(journal: Path, tmp_path: Path) -> None:
    """The same through ``python -m rpic_can.cli`` (the interpreter's own error output too)."""
    for args, message in bad_inputs(tmp_path, journal)[::5]:
        proc = subprocess.run(
            [sys.executable, "-m", "rpic_can.cli", "replay", *map(str, args), "--check"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
            check=False,
        )
        assert proc.returncode == 2 and message in proc.stderr, (args, proc.stderr)
        assert "Traceback" not in proc.stdout + proc.stderr
        assert len(proc.stderr.strip().splitlines()) <= 3, proc.stderr  # one message


def test_read_bus_log_names_the_line_of_a_bad_frame(tmp_path: Path) -> None:
    path = write(tmp_path / "x.log", FRAMES[0] + "\nnonsense here\n" + FRAMES[1] + "\n")
    with pytest.raises(BusLogError, match=r"x.log line 2: not a candump -L line"):
        list(read_bus_log(path))


def test_out_through_a_symbolic_link_writes_its_target_and_keeps_the_link(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "kept" / "ticks.csv"
    target.parent.mkdir()
    target.write_text("old\n")
    link = tmp_path / "latest.csv"
    link.symlink_to(target)
    rc, _, err = replay(capsys, journal, "--out", link)
    assert rc == 0, err
    assert link.is_symlink() and link.resolve() == target
    assert target.read_text() != "old\n" and target.read_text().count("\n") > 10
    assert not (target.parent / "ticks.csv.partial").exists()


def test_a_tick_whose_decision_differs_says_so_beside_equal_request_bytes(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The first differing tick once showed two equal payloads and no word of what differed
    (the trusted sensors): a difference in the decision alone is named."""

    def trusted(obj: dict) -> dict:
        return {**obj, "trusted_mask": 0b10101}

    bad = edited(journal, tmp_path / "decision.jsonl", 9, trusted)
    rc, out, _ = replay(capsys, bad, "--check")
    assert rc == 1
    [line] = [x for x in out.splitlines() if "first differing tick" in x]
    replayed, logged = line.split("replayed ")[1].split("[")[1][:16], line.split("logged ")[1]
    assert replayed in logged  # the request bytes are equal
    assert "(the decision differs from the journal's" in line and "trusted mask 00000" in line


def test_a_journal_with_a_tick_line_deleted_is_named_corrupt_not_a_mismatch(
    journal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """k counts every deadline (ticks run + overruns): a jump the overrun count does not
    account for is a missing line, said at that line (it was 'the first tick that differs')."""
    lines = journal.read_text().splitlines()
    cut = write(tmp_path / "cut.jsonl", "\n".join(lines[:10] + lines[11:]) + "\n")
    k_before = json.loads(lines[9])["k"]
    rc, _, err = replay(capsys, cut, "--check")
    assert rc == 2, err
    assert f"{cut} line 11: k={k_before + 2} follows k={k_before} with 0 overruns" in err, err
    assert "1 tick record(s) missing" in err and "first tick that differs" not in err
