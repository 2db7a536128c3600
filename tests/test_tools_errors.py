"""issue 13: the scripts under tools/ end a bad input with one line and exit 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RENDER = ROOT / "tools" / "render_rrd.py"
BUSY = ROOT / "tools" / "busy.py"


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["render", "{tmp}/missing.rrd", "{tmp}/x.png"], "does not exist"),
        (["render", "{tmp}", "{tmp}/x.png"], "is a directory"),
        (["render", "{tmp}/garbage.rrd", "{tmp}/x.png"], "Failed to read RRD"),
        (["record", "{tmp}/r.rrd", "--steps", "0"], "must be >= 1"),
        (["record", "{tmp}/r.rrd", "--seed", "-1"], "must be >= 0"),
        (["record", "{tmp}", "--steps", "5"], "is a directory"),
    ],
)
def test_render_rrd_bad_input(tmp_path: Path, args: list[str], says: str) -> None:
    (tmp_path / "garbage.rrd").write_text("not an rrd\n")
    argv = [a.format(tmp=tmp_path) for a in args]
    proc = subprocess.run(
        [sys.executable, str(RENDER), *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert says in proc.stderr


@pytest.mark.parametrize(
    "args", [["--burners", "-1", "--", "true"], ["--burners", "x", "--", "true"], []]
)
def test_busy_bad_input(args: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, str(BUSY), *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_busy_runs_the_command_beside_burners_and_returns_its_exit_code() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            str(BUSY),
            "--burners",
            "1",
            "--",
            sys.executable,
            "-c",
            "import sys; sys.exit(3)",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 3
    assert "1 burner(s)" in proc.stderr and "exit 3" in proc.stderr


def test_python_m_sim_has_a_version() -> None:
    from rpic_can import __version__

    proc = subprocess.run(
        [sys.executable, "-m", "sim", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"python -m sim {__version__}"
