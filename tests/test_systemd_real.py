"""service/rpic-can.service under the real systemd (DESIGN.md §10), not a model of it.

One systemd sandbox (tests/systemd_sandbox.py) for the module; the daemon runs as installed
(Type=notify, WatchdogSec, Restart=on-failure, the start limit, every hardening directive) on
a python-can virtual bus, with its tick journal in its StateDirectory, which is where these
tests read what the daemon sent. Under CI=true they must run; elsewhere they skip only where
a sandbox cannot start (not root, no systemd), saying why.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from systemd_sandbox import (
    Sandbox,
    interpreter_paths,
    problem,
    render_unit,
    systemd_sandbox,
)

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "service" / "rpic-can.service"
RPIC_CAN = ROOT / ".venv" / "bin" / "rpic-can"
SERVICE = "rpic-can.service"
WHY_NOT = problem()
pytestmark = pytest.mark.skipif(
    WHY_NOT is not None and os.environ.get("CI") != "true",
    reason=f"no systemd sandbox here: {WHY_NOT} (under CI=true this fails instead)",
)

CONFIG = """\
[bus]
interface = "virtual"
channel = "rpic-systemd-test"

[journal]
path = "{journal}"
flush_interval_s = 0.1
"""


def unit(directory: Path, name: str, config: str, exec_start: str | None = None) -> tuple[str, str]:
    """The installed unit, rendered for the sandbox, running ``config`` (or ``exec_start``)."""
    path = directory / f"{name}.toml"
    path.write_text(config)
    path.chmod(0o644)
    text = render_unit(
        UNIT.read_text(),
        exec_start=exec_start or f"{RPIC_CAN} run --config {path}",
        visible=[ROOT, *interpreter_paths(), directory],
        log=directory / f"{name}.log",
        results=directory / "results" / f"{name}.results",
    )
    return f"{name}.service", text


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sandbox]:
    assert WHY_NOT is None, f"a systemd sandbox is required under CI=true: {WHY_NOT}"
    # Not under pytest's tmp folders (mode 0700): the unit's user reads its config here.
    base = tmp_path_factory.getbasetemp()
    directory = Path(
        os.environ.get("RPIC_CAN_SYSTEMD_TEST_DIR", f"/var/tmp/rpic-systemd-{base.name}")
    )
    (directory / "results").mkdir(parents=True, exist_ok=True)
    journal = "/var/lib/rpic-can/journal.jsonl"
    units = dict(
        [
            unit(directory, "rpic-can", CONFIG.format(journal=journal)),
            # Outside StateDirectory= with ProtectSystem=strict: the journal cannot be written.
            unit(directory, "rpic-can-bite", CONFIG.format(journal="/opt/rpic-can-bite.jsonl")),
            # A config that does not parse: the daemon exits 2 at each start.
            unit(directory, "rpic-can-broken", "[loop]\nrate_hz = -1\n"),
            # The unit's start limit, counted on a start that fails at once: how fast Python
            # starts on a busy machine cannot spread 20 starts beyond the 60 s it counts in.
            unit(directory, "rpic-can-limit", "", exec_start="/bin/false"),
        ]
    )
    try:
        with systemd_sandbox(directory, units, keep=(ROOT, *interpreter_paths())) as box:
            yield box
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def show(box: Sandbox, *props: str, unit: str = SERVICE) -> dict[str, str]:
    return box.show(unit, *props)


def wait_for_restart(sandbox: Sandbox, before: dict[str, str], what: str) -> float:
    """Wait until systemd has restarted the service once more (``before``: its ``MainPID`` and
    ``NRestarts`` then) and the new process runs; returns the seconds it took."""
    took = sandbox.wait_for(
        what,
        lambda: (
            show(sandbox, "NRestarts", "SubState")
            == {"NRestarts": str(int(before["NRestarts"]) + 1), "SubState": "running"}
        ),
        60,
    )
    assert show(sandbox, "MainPID")["MainPID"] != before["MainPID"]
    return took


def journal_records(box: Sandbox, name: str = "journal.jsonl") -> list[dict[str, Any]]:
    path = box.varlib / "rpic-can" / name
    if not path.exists():
        return []
    complete = path.read_text().rpartition("\n")[0]
    return [json.loads(line) for line in complete.splitlines() if line]


def ticks(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r["type"] == "tick"]


def test_type_notify_start_returns_when_the_daemon_is_ready(sandbox: Sandbox) -> None:
    started = time.monotonic()
    done = sandbox.systemctl("start", SERVICE)
    assert done.returncode == 0, done.stderr + sandbox.console()[-3000:]
    took = time.monotonic() - started
    state = show(sandbox, "ActiveState", "SubState", "StatusText", "MainPID", "NRestarts")
    assert (state["ActiveState"], state["SubState"]) == ("active", "running"), state
    assert state["StatusText"].startswith("state="), state  # the daemon's own STATUS=
    assert state["NRestarts"] == "0"
    # READY=1 comes after the journal is open: ticks follow within a few seconds.
    sandbox.wait_for(
        "the first journaled ticks", lambda: len(ticks(journal_records(sandbox))) > 20, 30
    )
    print(f"systemctl start returned after {took:.2f} s (READY=1)")


def test_the_watchdog_kills_a_stalled_daemon_and_it_is_restarted(sandbox: Sandbox) -> None:
    before = show(sandbox, "MainPID", "NRestarts")
    assert sandbox.systemctl("kill", "--signal=SIGSTOP", SERVICE).returncode == 0
    took = wait_for_restart(sandbox, before, "a restart after the watchdog timeout")
    # systemd's watchdog result, SIGABRT (WatchdogSignal=); "dumped" where cores are allowed
    assert sandbox.results(SERVICE)[-1] in ("watchdog killed ABRT", "watchdog dumped ABRT")
    print(f"stalled (SIGSTOP) daemon restarted after {took:.1f} s (WatchdogSec=1s)")


def test_a_sigkilled_daemon_is_restarted_and_the_new_process_sends_inactive_requests(
    sandbox: Sandbox,
) -> None:
    before = show(sandbox, "MainPID", "NRestarts")
    # The running process's journal (its header is written within a flush interval of READY).
    sandbox.wait_for("the running daemon's journal", lambda: bool(journal_records(sandbox)), 30)
    killed_run = journal_records(sandbox)[0]["run_id"]
    assert sandbox.systemctl("kill", "--signal=SIGKILL", SERVICE).returncode == 0
    took = wait_for_restart(sandbox, before, "a restart after SIGKILL")

    def new_run() -> bool:
        records = journal_records(sandbox)
        return bool(records) and records[0]["run_id"] != killed_run and len(ticks(records)) > 20

    sandbox.wait_for("the new process's journaled ticks", new_run, 30)
    assert sandbox.results(SERVICE)[-1] == "signal killed KILL", sandbox.results(SERVICE)
    old, new = journal_records(sandbox, "journal.jsonl.1"), journal_records(sandbox)
    # The killed run's journal was kept (moved aside), without an end: SIGKILL allows none.
    assert old[0]["run_id"] == killed_run and all(r["type"] != "end" for r in old)
    requests = [t["torque"]["signals"] for t in ticks(new)]
    assert requests and all(r["REQUEST_ACTIVE"] == 0 for r in requests)
    assert ticks(new)[0]["torque"]["counter"] == 0  # a new process, counting from 0
    print(f"SIGKILLed daemon back (Restart=on-failure, RestartSec=200ms) after {took:.1f} s")


def test_systemctl_stop_ends_on_the_inactive_request(sandbox: Sandbox) -> None:
    started = time.monotonic()
    done = sandbox.systemctl("stop", SERVICE)
    took = time.monotonic() - started
    assert done.returncode == 0, done.stderr
    state = show(sandbox, "ActiveState", "Result", "ExecMainStatus")
    assert state == {"ActiveState": "inactive", "Result": "success", "ExecMainStatus": "0"}
    assert sandbox.results(SERVICE)[-1] == "success exited 0", sandbox.results(SERVICE)
    records = journal_records(sandbox)
    final, end = records[-2], records[-1]
    assert final["type"] == "final" and final["reason"] == "stopped", final
    assert final["torque"]["signals"] == {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    assert end["type"] == "end" and end["reason"] == "stopped"
    # Result=success: SIGTERM ended it, not the SIGKILL TimeoutStopSec=5s would have sent
    print(f"systemctl stop took {took:.2f} s")


def test_hardening_is_applied_a_write_outside_the_state_directory_is_refused(
    sandbox: Sandbox,
) -> None:
    done = sandbox.systemctl("start", "rpic-can-bite.service")
    assert done.returncode == 0, done.stderr
    log = sandbox.directory / "rpic-can-bite.log"
    refusal = "/opt/rpic-can-bite.jsonl: Read-only file system; journal off, the service goes on"
    sandbox.wait_for("the journal's refusal in the log", lambda: refusal in log.read_text(), 30)
    assert not Path("/opt/rpic-can-bite.jsonl").exists()
    assert show(sandbox, "ActiveState", unit="rpic-can-bite.service")["ActiveState"] == "active"
    security = sandbox.run("systemd-analyze", "security", "rpic-can-bite.service")
    overall = [line for line in security.stdout.splitlines() if "Overall exposure" in line]
    assert overall, security.stdout + security.stderr
    level = float(overall[0].split("level for rpic-can-bite.service:")[1].split()[0])
    assert level <= 2.5, overall
    print(f"systemd-analyze security (running unit): {overall[0].strip()}")
    assert sandbox.systemctl("stop", "rpic-can-bite.service").returncode == 0


def test_a_daemon_with_a_bad_config_fails_its_start_saying_why(sandbox: Sandbox) -> None:
    """Under systemd a daemon that cannot start exits 2 (not a silent restart loop): its log
    names the field. (Restart=on-failure then tries again; the start limit below ends that.)"""
    unit = "rpic-can-broken.service"
    failed = sandbox.systemctl("start", unit)
    assert failed.returncode != 0
    sandbox.wait_for("the failed run's result", lambda: bool(sandbox.results(unit)), 60)
    assert sandbox.results(unit)[0] == "exit-code exited 2"
    assert "loop.rate_hz" in (sandbox.directory / "rpic-can-broken.log").read_text()
    assert sandbox.systemctl("stop", unit).returncode == 0  # no more restarts
    sandbox.systemctl("reset-failed", unit)


def test_a_unit_that_keeps_failing_hits_the_start_limit(sandbox: Sandbox) -> None:
    """Restart=on-failure would restart a service that cannot start forever; the unit's
    StartLimitBurst=20 in StartLimitIntervalSec=60 stops that: 20 runs, then the unit stays
    failed and a further start is refused without running it, until ``systemctl
    reset-failed`` (the documented recovery). The unit as installed, with ExecStart=/bin/false."""
    unit = "rpic-can-limit.service"
    sandbox.systemctl("start", unit)  # fails at once, and again after each RestartSec
    took = sandbox.wait_for(
        "the unit failed for good",
        lambda: show(sandbox, "ActiveState", unit=unit)["ActiveState"] == "failed",
        120,
        poll_s=0.5,
    )
    runs = sandbox.results(unit)
    assert runs == ["exit-code exited 1"] * 20, runs  # StartLimitBurst=20 runs, no more
    time.sleep(1.0)  # RestartSec is 200 ms: no restart comes any more
    assert show(sandbox, "ActiveState", unit=unit)["ActiveState"] == "failed"
    refused = sandbox.systemctl("start", unit)
    assert refused.returncode != 0 and len(sandbox.results(unit)) == 20, refused.stderr
    assert sandbox.systemctl("reset-failed", unit).returncode == 0
    sandbox.systemctl("start", unit)
    sandbox.wait_for("a run after reset-failed", lambda: len(sandbox.results(unit)) > 20, 30)
    assert sandbox.systemctl("stop", unit).returncode == 0
    print(f"start limit: failed for good after {took:.1f} s and 20 runs")
