#!/usr/bin/env python3
"""Project tasks that need nothing but Python 3.11+.

    python3 dev.py demo    set up .venv/ and run the main job
    python3 dev.py test    set up .venv/ and run ruff, mypy and the whole pytest suite
                           (the vcan tests in a VM when the host kernel has no vcan0)
    python3 dev.py hil     only the vcan tests (tests/hil), in a VM if need be (docs/vcan-vm.md)
    python3 dev.py setup   only create/refresh .venv/
    python3 dev.py bench   run every benchmark script in benchmarks/
    python3 dev.py update-refs
                           regenerate the pinned reference journals in tests/refs/ (on
                           purpose: the commit that does so says why the behaviour changed)

The virtualenv lives at .venv/ in the repository root. It is (re)installed whenever
pyproject.toml changes (a stamp file holds the hash of the file it was built from).
Extra arguments after the task are passed on (to pytest for ``test``, to the demo for ``demo``).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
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


SYSTEM_DEPS_SCRIPTS = (ROOT / ".ci" / "install-system-deps", ROOT / ".ci" / "install-vm-deps")
"""The scripts that install the Debian packages the tests need; their ``packages=(...)`` lines
are the one list of them."""


def system_packages() -> list[str]:
    """The Debian packages the test suite needs, read from :data:`SYSTEM_DEPS_SCRIPTS`."""
    wanted: list[str] = []
    for script in SYSTEM_DEPS_SCRIPTS:
        match = re.search(r"^packages=\(([^)]*)\)", script.read_text(), re.MULTILINE)
        if match is None:
            sys.exit(f"{script}: no packages=(...) line")
        wanted += [p for p in match.group(1).split() if p not in wanted]
    return wanted


def missing_packages(packages: list[str]) -> list[str]:
    """Those of ``packages`` dpkg does not list as installed (all of them without dpkg)."""
    if shutil.which("dpkg-query") is None:
        return list(packages)
    missing = []
    for package in packages:
        proc = subprocess.run(
            ["dpkg-query", "-W", "-f=${Status}", package], capture_output=True, text=True
        )
        if "install ok installed" not in proc.stdout:
            missing.append(package)
    return missing


def ensure_system_packages() -> bool:
    """Install the missing system packages as root with apt (the .ci scripts), else say the
    exact command that does; True when everything the tests need is installed."""
    missing = missing_packages(system_packages())
    if not missing:
        return True
    can_install = os.geteuid() == 0 and shutil.which("apt-get") is not None
    if can_install:
        print(f"installing the system packages the tests need: {' '.join(missing)}", flush=True)
        for script in SYSTEM_DEPS_SCRIPTS:
            if _run("bash", script) != 0:
                name = script.relative_to(ROOT)
                print(f"{name} failed: see apt's message above", file=sys.stderr)
                return False
        return not missing_packages(missing)
    line = f"sudo apt-get install -y --no-install-recommends {' '.join(missing)}"
    if shutil.which("apt-get") is None:
        print(
            f"the tests need these Debian/Ubuntu packages (or your system's equivalents), "
            f"which are not installed: {' '.join(missing)}",
            file=sys.stderr,
        )
    else:
        print(
            f"the tests need system packages that are not installed; install them with:\n"
            f"    {line}\nthen run python3 dev.py test again",
            file=sys.stderr,
        )
    return False


def test(args: list[str]) -> int:
    """ruff, mypy, the host pytest suite, then the vcan suite (in a VM if the host has no vcan0).

    With vcan0 up on the host everything runs in one pytest. Otherwise the host part runs with
    ``-m "not vcan"`` and the vcan part through tools/vcan_vm.py; under CI=true the vcan part
    must run and pass. pytest's "no tests collected" (5) fails either part. Extra arguments go
    to the host pytest only.
    """
    if not ensure_system_packages():
        return 1
    setup()
    for check in (
        (BIN / "ruff", "check", "."),
        (BIN / "mypy",),
    ):
        if _run(*check) != 0:
            return 1
    vcan_here = _run(sys.executable, VCAN_VM, "check", "--setup") == 0
    rc = _pytest_rc(_run(PY, "-m", "pytest", *(() if vcan_here else ("-m", "not vcan")), *args))
    if vcan_here:
        return rc
    # Run the vcan part even when the host part failed: both verdicts are worth having.
    hil_rc = hil([])
    return rc or hil_rc


# tools/vcan_vm.py's code for "assets or host tools unavailable, nothing booted".
VCAN_VM = ROOT / "tools" / "vcan_vm.py"
VM_UNAVAILABLE = 120
HIL_ARTIFACTS = ROOT / "out" / "hil"
"""Each HIL test's logs (daemon, vehicle, attacker, candump, truth) after ``dev.py hil``."""
HIL_VM_S = "3600"
"""The VM's limit for the whole vcan suite (s after boot): about 800 s on a quiet 2-core host,
1766 s on the loaded landing host of 2026-12-23; a test that failed on a starved VM runs again
(tests/hil/harness.py's RERUNS, only until its RERUN_UNTIL_S, so that the last one ends before
this limit). ``$RPIC_CAN_HIL_VM_TIMEOUT_S`` sets another. Each test's own budget says which one
a starved VM could not finish."""
COMPILED_FOR_THE_VM = ("rpic_can", "sim", "tests", "tools")
HIL_PYTEST = (
    "-m",
    "pytest",
    "-m",
    "vcan",
    "tests/hil",
    "-p",
    "no:cacheprovider",
    # pytest-timeout's 600 s covers the test's own body only. On a loaded host the emulated VM
    # took minutes to format one starved test's failure (pytest reads the source of every
    # frame); with the alarm still armed it fired in the middle of that report, pytest ended
    # in an INTERNALERROR, and the rest of the suite never ran.
    "-o",
    "timeout_func_only=true",
)


def _pytest_rc(rc: int) -> int:
    if rc == PYTEST_NO_TESTS:
        print("pytest collected no tests: treating that as a failure", file=sys.stderr)
        return 1
    return rc


def hil(args: list[str]) -> int:
    """Only the vcan suite: directly when the host has vcan0, else in one VM (tools/vcan_vm.py).

    Extra arguments go to pytest. Outside CI a VM that cannot be prepared is a loud warning and
    success; under CI=true it is a failure, as is any failing or empty vcan run.
    """
    setup()
    shutil.rmtree(HIL_ARTIFACTS, ignore_errors=True)
    if _run(sys.executable, VCAN_VM, "check", "--setup") == 0:
        os.environ["RPIC_CAN_HIL_ARTIFACTS"] = str(HIL_ARTIFACTS)
        return _pytest_rc(_run(PY, *HIL_PYTEST, *args))
    # The guest sees the work tree read-only: without byte code written here first, every
    # Python process in it compiles the project's modules again in the emulated CPU (about 10 s
    # a process; PYTHONDONTWRITEBYTECODE, set on some machines, means pytest left none).
    _run(PY, "-m", "compileall", "-q", *(str(ROOT / d) for d in COMPILED_FOR_THE_VM))
    rel_py = PY.relative_to(ROOT)
    vm_run = (
        sys.executable,
        VCAN_VM,
        "run",
        "--artifacts",
        HIL_ARTIFACTS,
        "--timeout",
        os.environ.get("RPIC_CAN_HIL_VM_TIMEOUT_S", HIL_VM_S),
    )
    rc = _run(*vm_run, "--", rel_py, *HIL_PYTEST, *args)
    if rc == VM_UNAVAILABLE and os.environ.get("CI") != "true":
        banner = "!" * 78
        print(
            f"{banner}\nWARNING: the vcan tests did NOT run: the VM could not be prepared (see\n"
            "tools/vcan_vm.py's message above; .ci/install-vm-deps installs what it needs).\n"
            f"Under CI=true this is a failure.\n{banner}",
            file=sys.stderr,
        )
        return 0
    return _pytest_rc(rc)


def demo(args: list[str]) -> int:
    setup()
    return _run(BIN / "rpic-can", "demo", *args)


def bench(args: list[str]) -> int:
    setup()
    rc = 0
    for script in sorted((ROOT / "benchmarks").glob("bench_*.py")):
        rc |= _run(PY, script, *args)
    return rc


def update_refs(args: list[str]) -> int:
    setup()
    refs = ROOT / "tests" / "refs"
    refs.mkdir(exist_ok=True)
    for old in refs.glob("*.jsonl.gz"):
        old.unlink()  # a drive that was dropped must not linger
    rc = _run(PY, "-m", "sim.reference_drives", refs, *args)
    if rc == 0:
        print("tests/refs/ regenerated: commit them with a message saying why behaviour changed")
    return rc


def main() -> int:
    task, *rest = sys.argv[1:] or ["--help"]
    if task == "setup":
        setup()
        return 0
    tasks = {"test": test, "hil": hil, "demo": demo, "bench": bench, "update-refs": update_refs}
    if task not in tasks:
        print(__doc__)
        return 0 if task in ("-h", "--help") else 2
    return tasks[task](rest)


if __name__ == "__main__":
    sys.exit(main())
