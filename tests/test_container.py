"""The Dockerfile builds an image whose ``rpic-can demo`` runs (podman, DESIGN.md §8)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TAG = "localhost/rpic-can:test"
MISSING = [tool for tool in ("podman", "runc", "debootstrap") if shutil.which(tool) is None]

pytestmark = [
    pytest.mark.container,
    pytest.mark.skipif(
        bool(MISSING) and os.environ.get("CI") != "true",
        reason=f"needs {', '.join(MISSING)} (installed by .ci/install-system-deps; fails under CI)",
    ),
]

ULIMITS = ["--ulimit", "nofile=1024:1024", "--ulimit", "nproc=1024:1024"]


@pytest.fixture(scope="module")
def image() -> str:
    assert not MISSING, f"missing {MISSING}: .ci/install-system-deps installs them"
    build = subprocess.run(
        [str(ROOT / "tools" / "build_image.sh"), TAG],
        capture_output=True,
        text=True,
        timeout=1500,
        check=False,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return TAG


def podman_run(image: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["podman", "--runtime", "runc", "run", "--rm", "--network", "host", *ULIMITS, image, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_image_runs_the_demo_as_a_non_root_user(image: str) -> None:
    run = podman_run(image, "demo", "--duration", "8")
    assert run.returncode == 0, run.stderr[-3000:]
    assert "demo: 8 s" in run.stdout and "tracking error" in run.stdout
    who = subprocess.run(
        ["podman", "--runtime", "runc", "run", "--rm", *ULIMITS, "--entrypoint", "id", image, "-u"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert who.returncode == 0 and who.stdout.strip() != "0"


def test_default_command_checks_the_bundled_config_and_needs_the_can_link(image: str) -> None:
    check = podman_run(image, "check-config", "/etc/rpic-can/rpic-can.toml")
    assert check.returncode == 0, check.stderr
    assert "socketcan can0" in check.stdout
    # No can0 in this namespace: the default command must fail clearly, not hang.
    run = podman_run(image, timeout=120)
    assert run.returncode != 0
    assert "cannot open the CAN bus" in run.stderr and "'can0'" in run.stderr
