#!/usr/bin/env python3
"""Project tasks that need nothing but Python 3.11+.

    python3 dev.py demo    set up .venv/ and run the main job
    python3 dev.py test    set up .venv/ and run ruff, mypy and the whole pytest suite
    python3 dev.py setup   only create/refresh .venv/
    python3 dev.py bench   run every benchmark script in benchmarks/

The virtualenv lives at .venv/ in the repository root. It is (re)installed whenever
pyproject.toml changes (a stamp file holds the hash of the file it was built from).
Extra arguments after the task are passed on (to pytest for ``test``, to the demo for ``demo``).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
STAMP = VENV / ".rpic_can-installed"

# pytest's exit code when it collected nothing: a run that tested nothing has failed its purpose.
PYTEST_NO_TESTS = 5


def _run(*cmd: str | os.PathLike[str]) -> int:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    return subprocess.call([str(c) for c in cmd], cwd=ROOT)


def setup() -> None:
    wanted = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text().strip() == wanted and PY.exists():
        return
    if not PY.exists():
        print(f"creating virtualenv {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True, upgrade_deps=False).create(VENV)
    steps = [
        (PY, "-m", "pip", "install", "--quiet", "--upgrade", "pip"),
        (PY, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[test]"),
    ]
    for step in steps:
        if _run(*step) != 0:
            sys.exit("set-up failed: see pip's message above")
    STAMP.write_text(wanted + "\n")


def test(args: list[str]) -> int:
    setup()
    for check in (
        (BIN / "ruff", "check", "."),
        (BIN / "mypy",),
    ):
        if _run(*check) != 0:
            return 1
    rc = _run(PY, "-m", "pytest", *args)
    if rc == PYTEST_NO_TESTS:
        print("pytest collected no tests: treating that as a failure", file=sys.stderr)
        return 1
    return rc


def demo(args: list[str]) -> int:
    setup()
    return _run(BIN / "rpic-can", "demo", *args)


def bench(args: list[str]) -> int:
    setup()
    rc = 0
    for script in sorted((ROOT / "benchmarks").glob("bench_*.py")):
        rc |= _run(PY, script, *args)
    return rc


def main() -> int:
    task, *rest = sys.argv[1:] or ["--help"]
    if task == "setup":
        setup()
        return 0
    tasks = {"test": test, "demo": demo, "bench": bench}
    if task not in tasks:
        print(__doc__)
        return 0 if task in ("-h", "--help") else 2
    return tasks[task](rest)


if __name__ == "__main__":
    sys.exit(main())
