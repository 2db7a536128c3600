"""issue 13: every user error of `rpic-can run` / `check-config` / the top level is one clear
message and exit 2 — never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rpic_can import cli

ROOT = Path(__file__).resolve().parents[1]


def _files(tmp: Path) -> dict[str, Path]:
    binary = tmp / "binary.toml"
    binary.write_bytes(bytes(range(256)))
    latin = tmp / "latin1.toml"
    latin.write_bytes('[bus]\nchannel = "can\xe9"\n'.encode("latin-1"))
    broken = tmp / "broken.toml"
    broken.write_text("[bus\n")
    wrong = tmp / "wrong.toml"
    wrong.write_text('[loop]\nrate_hz = "100"\n')
    return {
        "missing": tmp / "nope.toml",
        "dir": tmp,
        "binary": binary,
        "latin1": latin,
        "broken": broken,
        "wrong": wrong,
    }


BAD = [
    ("check-config", "{missing}"),
    ("check-config", "{dir}"),
    ("check-config", "{binary}"),
    ("check-config", "{latin1}"),
    ("check-config", "{broken}"),
    ("check-config", "{wrong}"),
    ("run", "--config", "{missing}"),
    ("run", "--config", "{dir}"),
    ("run", "--config", "{binary}"),
    ("run", "--config", "{wrong}"),
    ("run", "--config", "{broken}", "--duration", "nan"),
    ("run", "--config", "{broken}", "--duration", "inf"),
    ("run", "--config", "{broken}", "--duration", "-1"),
    ("run", "--config", "{broken}", "--duration", "soon"),
    ("run",),
    ("frobnicate",),
    (),
]


@pytest.mark.parametrize("argv", BAD, ids=[" ".join(a) or "(none)" for a in BAD])
def test_bad_input_is_exit_2_without_a_traceback(
    tmp_path: Path, argv: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """In process: an exception escaping main() (a traceback for the user) fails the test."""
    files = {k: str(v) for k, v in _files(tmp_path).items()}
    args = [a.format(**files) for a in argv]
    try:
        rc = cli.main(args)
    except SystemExit as stop:  # argparse's usage errors
        rc = stop.code
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in out + err, err
    assert err.strip(), "the error says something"


def test_the_entry_point_itself_exits_2_without_a_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "check-config", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "is a directory" in proc.stderr


def test_a_bus_that_cannot_be_opened_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text('[bus]\ninterface = "socketcan"\nchannel = "rpicnone0"\n')
    proc = subprocess.run(
        [sys.executable, "-m", "rpic_can.cli", "run", "--config", str(config), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 1  # runtime failure: the configuration is fine, the bus is not
    assert "Traceback" not in proc.stderr, proc.stderr
    assert "cannot open the CAN bus (interface 'socketcan', channel 'rpicnone0')" in proc.stderr
    # and what the kernel's refusal means, whichever kernel this is
    assert (
        "(this kernel has no SocketCAN support)" in proc.stderr
        or "(no network interface 'rpicnone0'; for a virtual one: ip link add" in proc.stderr
    ), proc.stderr


def run_for(
    config: Path, duration: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``rpic-can run --config CONFIG --duration DURATION`` in a subprocess, its output kept."""
    command = [sys.executable, "-m", "rpic_can.cli", "run", "--config", str(config)]
    return subprocess.run(
        [*command, "--duration", duration],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=env,
        check=False,
    )


def test_a_run_shorter_than_one_tick_is_refused(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text('[bus]\ninterface = "virtual"\nchannel = "short"\n')
    proc = run_for(config, "1e-300")
    assert proc.returncode == 2, proc.stderr
    assert "--duration: 1e-300 s is shorter than one tick (0.01 s at loop.rate_hz 100)" in (
        proc.stderr
    )


def test_the_rerun_sdks_log_lines_carry_no_colour_codes_into_a_pipe(tmp_path: Path) -> None:
    """Under systemd stderr is the journal: the rerun SDK's warnings (here: a recording without
    its footer) must be plain text there, as the daemon's own lines are."""
    config = tmp_path / "c.toml"
    config.write_text(
        '[bus]\ninterface = "virtual"\nchannel = "nocolour"\n'
        f'[telemetry]\nsave_path = "{tmp_path / "x.rrd"}"\nfile_footer = false\n'
    )
    proc = run_for(config, "0.5", env={k: v for k, v in os.environ.items() if k != "NO_COLOR"})
    assert proc.returncode == 0, proc.stderr
    assert "write_footer=false" in proc.stderr  # the SDK's warning is there ...
    assert "\x1b[" not in proc.stderr, proc.stderr  # ... without escape codes
