"""``python -m sim``: a bad input ends in exit status 2 and one clear line, never a traceback.

Most cases run in-process through :func:`sim.cli.main` (a stray exception fails the test as
surely as a traceback would); a few go through ``python -m sim`` to check stderr for real.
Each case fails before any work starts, so the whole file stays fast.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from sim.cli import main
from sim.cmd_run import metrics_json

ROOT = Path(__file__).resolve().parents[1]


def _exit_status(argv: list[str]) -> int:
    """``main(argv)``'s status, whether argparse exits (SystemExit) or ``run`` returns it."""
    try:
        return main(argv)
    except SystemExit as stop:
        return stop.code if isinstance(stop.code, int) else 1


def _strict_json(text: str) -> object:
    def refuse(constant: str) -> object:
        raise AssertionError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    path = tmp_path / "a-file"
    path.write_text("not a directory\n")
    return path


RUN = ["run", "cruise", "--steps", "5"]
MC = ["monte-carlo", "--runs", "1", "--steps", "5", "--scenarios", "cruise", "--attacks", "none"]
VEHICLE = ["vehicle", "--interface", "virtual", "--channel", "cli-errors", "--duration", "0.05"]
ATTACK = ["attack", "--interface", "virtual", "--channel", "cli-errors", "--kind", "bad-crc"]

# (argv, the option the message must name); "{out}" is a fresh directory, "{file}" a file.
BAD_INPUTS = [
    ([*RUN, "--steps", "0", "--out", "{out}"], "--steps"),
    ([*RUN, "--steps", "-5", "--out", "{out}"], "--steps"),
    ([*RUN, "--steps", "1.5", "--out", "{out}"], "--steps"),
    ([*RUN, "--steps", "100000000", "--out", "{out}"], "--steps"),
    ([*RUN, "--seed", "-1", "--out", "{out}"], "--seed"),
    ([*RUN, "--attack", "bias", "--switch-every", "0", "--out", "{out}"], "--switch-every"),
    ([*RUN, "--switch-every", "3", "--out", "{out}"], "--switch-every"),
    ([*RUN, "--out", "{file}"], "--out"),
    ([*RUN, "--out", "{file}/below"], "--out"),
    ([*RUN, "--method", "nope", "--out", "{out}"], "--method"),
    (["run", "nope", "--out", "{out}"], "SCENARIO"),
    ([*MC, "--runs", "0", "--out", "{out}"], "--runs"),
    ([*MC, "--workers", "-1", "--out", "{out}"], "--workers"),
    ([*MC, "--workers", "0", "--out", "{out}"], "--workers"),
    ([*MC, "--steps", "0", "--out", "{out}"], "--steps"),
    ([*MC, "--scenarios", "", "--out", "{out}"], "--scenarios"),
    ([*MC, "--scenarios", " , ", "--out", "{out}"], "--scenarios"),
    ([*MC, "--scenarios", "cruise,cruise", "--out", "{out}"], "--scenarios"),
    ([*MC, "--scenarios", "cruise-attack", "--out", "{out}"], "--scenarios"),
    ([*MC, "--attacks", "", "--out", "{out}"], "--attacks"),
    ([*MC, "--methods", "rpic,nope", "--out", "{out}"], "--methods"),
    ([*MC, "--out", "{file}"], "--out"),
    (["vehicle", "--interface", "socketcan", "--channel", "nosuch0"], "--channel nosuch0"),
    (["vehicle", "--interface", "nosuch", "--duration", "0.05"], "--interface nosuch"),
    ([*VEHICLE, "--silence", "GNSS_SPEED"], "--silence"),
    ([*VEHICLE, "--silence", "GNSS_SPEED@soon"], "--silence"),
    ([*VEHICLE, "--silence", "NOPE@1"], "--silence"),
    ([*VEHICLE, "--silence", "GNSS_SPEED@nan"], "--silence"),
    ([*VEHICLE, "--silence", "GNSS_SPEED@-1"], "--silence"),
    ([*VEHICLE, "--duration", "nan"], "--duration"),
    ([*VEHICLE, "--duration", "inf"], "--duration"),
    ([*VEHICLE, "--duration", "-1"], "--duration"),
    ([*VEHICLE, "--tick", "0"], "--tick"),
    ([*VEHICLE, "--tick", "1e-9"], "--tick"),
    ([*VEHICLE, "--request-timeout", "nan"], "--request-timeout"),
    ([*VEHICLE, "--request-timeout", "0"], "--request-timeout"),
    ([*VEHICLE, "--truth-every", "0"], "--truth-every"),
    ([*VEHICLE, "--seed", "-1"], "--seed"),
    ([*VEHICLE, "--attack", "FL:bias"], "--attack"),
    ([*VEHICLE, "--attack", "XX:bias:1"], "--attack"),
    ([*VEHICLE, "--attack", "FL:bias:nan"], "--attack"),
    ([*VEHICLE, "--attack", "GNSS:ramp:1e308"], "magnitude"),
    ([*VEHICLE, "--attack", "FL:noise:-1"], "--attack"),
    ([*VEHICLE, "--script", "{out}/missing.toml"], "--script"),
    ([*VEHICLE, "--script", "{file}"], "--script"),
    ([*VEHICLE, "--truth", "{file}/below.csv"], "--truth"),
    (["attack", "--interface", "socketcan", "--channel", "nosuch0", "--kind", "flood"], "nosuch0"),
    (["attack", "--interface", "nosuch", "--kind", "flood"], "--interface nosuch"),
    ([*ATTACK, "--message", "NOPE"], "--message"),
    (["attack", "--kind", "nope"], "--kind"),
    ([*ATTACK, "--rate-hz", "0"], "--rate-hz"),
    ([*ATTACK, "--rate-hz", "nan"], "--rate-hz"),
    ([*ATTACK, "--rate-hz", "-inf"], "--rate-hz"),
    ([*ATTACK, "--start", "nan"], "--start"),
    ([*ATTACK, "--start", "inf"], "--start"),
    ([*ATTACK, "--start", "-1"], "--start"),
    ([*ATTACK, "--duration", "nan"], "--duration"),
    ([*ATTACK, "--duration", "0"], "--duration"),
    (["run", "cruise-attack", "--out", ""], "--out"),
    (["monte-carlo", "--out", " "], "--out"),
    ([*ATTACK, "--delay-s", "inf"], "--delay-s"),
    ([*ATTACK, "--delay-s", "0"], "--delay-s"),
    # an option the kind does not act on would be ignored: refused, naming it
    ([*ATTACK, "--delay-s", "2"], "--delay-s: acts on --kind delay only, not on --kind bad-crc"),
    ([*ATTACK, "--targets", "GNSS_SPEED"], "--targets: acts on --kind spoof / replay only"),
    ([*ATTACK, "--secured"], "--secured: acts on --kind spoof / delay only"),
    ([*ATTACK, "--offset", "-3"], "--offset: acts on --kind spoof only"),
    ([*ATTACK, "--ramp-s", "0"], "--ramp-s: acts on --kind spoof only"),  # 0.0 is given too
    (["attack", "--kind", "flood", "--message", "GNSS_SPEED"], "--message: acts on --kind"),
    (["attack", "--kind", "spoof", "--rate-hz", "5"], "--rate-hz: acts on --kind bad-crc"),
    (["attack", "--kind", "replay", "--copies", "2"], "--copies: acts on --kind spoof only"),
]


def _case_id(value: object) -> str:
    return " ".join(value) if isinstance(value, list) else str(value)


@pytest.mark.parametrize(("argv", "option"), BAD_INPUTS, ids=_case_id)
def test_bad_input_exits_2_with_a_message_naming_the_option(
    argv: list[str],
    option: str,
    tmp_path: Path,
    a_file: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = [a.format(out=tmp_path / "out", file=a_file) for a in argv]
    assert _exit_status(args) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert option in err, err
    assert "error:" in err.splitlines()[-1]  # the last line says what was wrong


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "cruise", "--steps", "0", "--out", "{out}"],
        ["run", "cruise", "--steps", "5", "--out", "{file}"],
        ["monte-carlo", "--runs", "0", "--out", "{out}"],
        ["monte-carlo", "--scenarios", "", "--out", "{out}"],
        ["vehicle", "--interface", "socketcan", "--channel", "nosuch0", "--duration", "0.1"],
        ["vehicle", "--interface", "virtual", "--silence", "NOPE@1", "--duration", "0.1"],
        ["attack", "--interface", "socketcan", "--channel", "nosuch0", "--kind", "bad-crc"],
    ],
    ids=lambda v: " ".join(v[:3]),
)
def test_python_m_sim_prints_no_traceback(argv: list[str], tmp_path: Path, a_file: Path) -> None:
    args = [a.format(out=tmp_path / "out", file=a_file) for a in argv]
    proc = subprocess.run(
        [sys.executable, "-m", "sim", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("python -m sim "), proc.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_run_shorter_than_the_warm_up_writes_strict_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "short"
    assert main(["run", "cruise", "--steps", "1", "--out", str(out)]) == 0
    metrics = _strict_json((out / "metrics.json").read_text())
    assert isinstance(metrics, dict)
    assert metrics["rms_error"] is None and metrics["divergence_steps"] == 0
    assert "warm-up" in capsys.readouterr().err


def test_metrics_json_never_writes_nan_or_infinity() -> None:
    text = metrics_json({"a": math.inf, "b": -math.inf, "c": math.nan, "d": 1.5, "e": 3})
    assert _strict_json(text) == {"a": None, "b": None, "c": None, "d": 1.5, "e": 3}


def test_monte_carlo_results_are_strict_json_without_progress_off_a_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mc"
    argv = [*MC, "--steps", "1", "--methods", "rpic,mean", "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    results = _strict_json((out / "results.json").read_text())
    assert isinstance(results, dict) and len(results["cells"]) == 2
    assert capsys.readouterr().err == ""  # stderr is not a TTY here: tqdm stays quiet


@pytest.mark.parametrize(
    ("command", "expected"),
    [
        ("run", ["cruise-attack", "disturbance-unstable", "rpic-chi2", "stealthy", "default: 0"]),
        ("monte-carlo", ["(default: 200)", "gaussian-switching", "disturbance-stable", "median"]),
        ("vehicle", ["(default: 60.0)", "(default: vcan0)", "GNSS_SPEED", "freeze"]),
        ("attack", ["bad-crc", "repeat-counter", "(default: 0.5)", "(default: 20.0)"]),
    ],
)
def test_help_shows_defaults_and_choices(
    command: str,
    expected: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("COLUMNS", "2000")  # no wrapping inside a hyphenated name
    assert _exit_status([command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for word in expected:
        assert word in text, (word, text)
    assert "(default: None)" not in text


def test_an_output_file_that_cannot_be_written_is_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    (out / "figure.png").mkdir(parents=True)  # the figure's path is taken by a directory
    assert main(["run", "cruise", "--steps", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--out: cannot write" in err and "figure.png" in err


def test_vehicle_and_attacker_still_run_on_a_virtual_bus(tmp_path: Path) -> None:
    """The valid path through the checks: both processes start, run briefly and stop (0)."""
    truth = tmp_path / "truth.csv"
    for argv in (
        ["vehicle", "--interface", "virtual", "--duration", "0.2", "--truth", str(truth),
         "--truth-every", "1", "--silence", "GNSS_SPEED@0.1", "--attack", "FL:bias:2"],
        ["attack", "--interface", "virtual", "--kind", "repeat-counter", "--duration", "0.2",
         "--rate-hz", "50"],
    ):  # fmt: skip
        proc = subprocess.run(
            [sys.executable, "-m", "sim", *argv],
            cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert "Traceback" not in proc.stderr
    assert len(truth.read_text().splitlines()) > 10


def test_ctrl_c_in_monte_carlo_is_one_line_and_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Ctrl-C printed every worker's KeyboardInterrupt traceback and ran the queued chunks."""
    import sim.cmd_monte_carlo as cmd

    def interrupted(*args: object, **kwargs: object) -> object:
        raise KeyboardInterrupt

    monkeypatch.setattr(cmd, "run_monte_carlo", interrupted)
    assert main(["monte-carlo", "--runs", "2", "--out", str(tmp_path / "mc")]) == 130
    assert "interrupted; nothing written" in capsys.readouterr().err
