"""issue 13: `python3 dev.py test` on a fresh machine, and the tools it calls, never end in a
traceback for a missing system program."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import dev  # noqa: E402


def test_the_package_list_is_the_ci_scripts_own() -> None:
    packages = dev.system_packages()
    assert {"qemu-system-x86", "busybox-static", "can-utils", "systemd"} <= set(packages)
    assert len(packages) == len(set(packages))


def test_without_root_missing_packages_give_the_exact_apt_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(dev, "missing_packages", lambda packages: ["kmod", "busybox-static"])
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    monkeypatch.setattr(dev.shutil, "which", lambda name: f"/usr/bin/{name}")
    assert dev.ensure_system_packages() is False
    err = capsys.readouterr().err
    assert "sudo apt-get install -y --no-install-recommends kmod busybox-static" in err
    assert dev.test([]) == 1, "the run stops before anything else, with that message"


def test_as_root_the_ci_scripts_install_them(monkeypatch: pytest.MonkeyPatch) -> None:
    state = {"installed": False}
    ran: list[tuple[str, ...]] = []

    def missing(packages: list[str]) -> list[str]:
        return [] if state["installed"] else ["kmod"]

    def run(*cmd: object) -> int:
        ran.append(tuple(str(c) for c in cmd))
        state["installed"] = True
        return 0

    monkeypatch.setattr(dev, "missing_packages", missing)
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(dev.shutil, "which", lambda name: f"/usr/bin/{name}")
    monkeypatch.setattr(dev, "_run", run)
    assert dev.ensure_system_packages() is True
    assert [Path(cmd[1]).name for cmd in ran] == ["install-system-deps", "install-vm-deps"]


def test_all_installed_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dev, "missing_packages", lambda packages: [])
    monkeypatch.setattr(dev, "_run", lambda *cmd: pytest.fail(f"ran {cmd}"))
    assert dev.ensure_system_packages() is True


def test_vcan_check_without_modprobe_or_ip_says_so_without_a_traceback(tmp_path: Path) -> None:
    """`tools/vcan_vm.py check --setup` died with FileNotFoundError for modprobe."""
    bare = tmp_path / "bin"
    bare.mkdir()
    (bare / "ip").symlink_to("/bin/false")  # an `ip` that fails, and no modprobe at all
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "vcan_vm.py"),
            "check",
            "--setup",
            "--channel",
            "rpicnone0",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": str(bare)},
        timeout=60,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 1
    assert "host has no up rpicnone0" in proc.stdout


def test_hil_in_the_vm_writes_the_projects_byte_code_first(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The guest mounts the work tree read-only, so it cannot cache what it compiles."""
    ran: list[tuple[str, ...]] = []

    def run(*cmd: object) -> int:
        ran.append(tuple(str(c) for c in cmd))
        return 1 if "check" in ran[-1] else 0  # no vcan here: the VM path

    monkeypatch.setattr(dev, "setup", lambda: None)
    monkeypatch.setattr(dev, "_run", run)
    monkeypatch.setattr(dev, "HIL_ARTIFACTS", tmp_path / "hil")
    assert dev.hil([]) == 0
    steps = [next((c for c in cmd if c in ("compileall", "run")), "") for cmd in ran]
    assert steps.index("compileall") < steps.index("run"), ran
    compiled = ran[steps.index("compileall")]
    assert {str(ROOT / d) for d in ("rpic_can", "sim", "tests")} <= set(compiled)
    vm = ran[steps.index("run")]
    assert vm[vm.index("--timeout") + 1] == dev.HIL_VM_S
    monkeypatch.setenv("RPIC_CAN_HIL_VM_TIMEOUT_S", "5400")
    ran.clear()
    assert dev.hil([]) == 0
    vm = next(cmd for cmd in ran if "run" in cmd)
    assert vm[vm.index("--timeout") + 1] == "5400"
