"""issue 13: the scripts under tools/ end a bad input with one line and exit 2, no traceback."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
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


def _running(pid: int) -> bool:
    """The process exists and has not exited (a zombie has exited)."""
    try:
        return ") Z " not in Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_busy_leaves_no_burner_behind_when_it_is_stopped(how: signal.Signals) -> None:
    """`pkill -f tools/busy.py` left a burner spinning a core for good: SIGTERM now kills the
    burners, and a burner whose busy.py was SIGKILLed stops by itself."""
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "tools" / "busy.py"), "--burners", "1", "--", "sleep", "60"]
    )
    burners: list[int] = []
    others: list[int] = []  # the command (sleep), orphaned by a SIGKILL
    try:
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        deadline = time.monotonic() + 60
        while not (burners and others) and time.monotonic() < deadline:
            time.sleep(0.2)
            burners.clear()
            others.clear()
            for child in children.read_text().split():
                with contextlib.suppress(FileNotFoundError):
                    cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
                    (burners if b"multiprocessing" in cmdline else others).append(int(child))
        assert burners, "busy.py started no burner"
        proc.send_signal(how)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while _running(burners[0]) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _running(burners[0]), f"a burner still runs after busy.py got {how.name}"
    finally:
        proc.kill()
        proc.wait(timeout=30)
        for pid in burners + others:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
