"""The HIL harness's starvation verdict (issue 13): a drive that fails on a loaded VM is reported
as starved, from the daemon's and the car's own records or from the test's time budget running
out, not as a tracking error or pytest-timeout's stack dump; and it runs again while the
session has time. A drive that met every check on a busy VM passed."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
from hil import harness
from hil.harness import (
    RERUN_UNTIL_S,
    RERUNS,
    STARVED,
    TEST_BUDGET_S,
    Budget,
    Process,
    Witness,
    backlog_drops,
    car_starvation,
    lost_frames,
    read_truth,
    rerun_when_starved,
    starvation,
)

pytest_plugins = ("pytester",)

SLEEPER = [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"]


def test_a_daemon_that_kept_its_deadlines_was_not_starved() -> None:
    assert starvation("INFO rpic_can.service: stopped after 600 ticks, 0 overruns\n") is None
    assert starvation("stopped after 600 ticks, 3 overruns") is None  # 0.5 %: not starved
    witness = Witness()
    witness.saw("stopped after 600 ticks, 0 overruns")
    assert witness.why() is None


def test_skipped_deadlines_or_a_latched_overrun_fault_say_starved() -> None:
    why = starvation("stopped after 500 ticks, 100 overruns")
    assert why == "the daemon skipped 100 of 600 deadlines"
    # a restarted daemon: both processes' lines count
    assert starvation("after 300 ticks, 4 overruns\nafter 300 ticks, 4 overruns") is not None
    late = "ERROR rpic_can.service: state ENGAGED -> FAULT: loop_overrun (612 ms late)"
    assert "LOOP_OVERRUN latched" in (starvation(late) or "")
    witness = Witness()
    witness.saw("stopped after 500 ticks, 100 overruns")
    assert witness.why() == "the daemon skipped 100 of 600 deadlines"


QUIET = (
    "INFO rpic_can.service: stopped after 1129 ticks, 0 overruns\n"
    "INFO rpic_can.service: received frames by verdict: freshness=1717, ok=8712, stale=3\n"
)
LOADED = (  # the sensor-fault drive with one CPU burner beside the VM
    "INFO rpic_can.service: stopped after 1129 ticks, 4 overruns\n"
    "INFO rpic_can.service: received frames by verdict: bus_silent=1, counter=6, ok=7037, "
    "stale=5\n"
)


def test_frames_dropped_for_their_counters_say_the_bus_lost_or_reordered_them() -> None:
    assert lost_frames(QUIET) is None
    assert lost_frames("received frames by verdict: none received") is None
    why = lost_frames(LOADED)
    assert why is not None and "dropped 6 of the car's frames" in why
    # a restarted daemon: both processes' lines count
    assert "dropped 8 " in (lost_frames(LOADED + "received frames by verdict: counter=2\n") or "")
    witness = Witness()
    witness.saw(QUIET, counters_are_the_cars=True)
    assert witness.why() is None
    # 4 skipped deadlines of 1133 are not starvation by themselves, and a drive in which an
    # attacker breaks counters on purpose is not judged by them
    witness.saw(LOADED)
    assert witness.why() is None
    witness.saw(LOADED, counters_are_the_cars=True)
    assert "out of order" in (witness.why() or "")


def test_the_budget_is_below_pytests_own_timeout() -> None:
    text = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    pytest_timeout_s = float(text.split("\ntimeout = ")[1].split()[0])
    assert TEST_BUDGET_S / pytest_timeout_s < 0.95  # room for the teardown


def test_a_budget_cuts_every_wait_and_says_starved_with_what_took_how_long() -> None:
    now = [100.0]
    budget = Budget(300.0, clock=lambda: now[0])
    assert budget.timeout_s(600.0) == 300.0 and not budget.spent()
    now[0] += 250.0
    budget.note("daemon started", 250.0)
    assert budget.timeout_s(600.0) == pytest.approx(50.0) and budget.timeout_s(10.0) == 10.0
    now[0] += 60.0
    assert budget.spent() and budget.timeout_s(600.0) == 0.0
    with pytest.raises(pytest.fail.Exception) as failed:
        budget.starved("vehicle to print 'vehicle: running'", 60.0)
    message = str(failed.value)
    assert message.startswith("the VM was starved: still waiting for vehicle to print")
    assert "this test's 300 s were spent (before that: daemon started in 250 s)" in message
    with pytest.raises(ValueError, match="total_s"):
        Budget(0.0)


@pytest.mark.parametrize("wait", ["wait_for", "finish"])
def test_a_process_still_starting_when_the_budget_runs_out_fails_as_starved(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, wait: str
) -> None:
    budget = Budget(0.5)
    monkeypatch.setattr(harness, "_budget", budget)
    budget.note("daemon started", 0.2)
    process = Process(SLEEPER, tmp_path / "vehicle.log")
    try:
        with pytest.raises(pytest.fail.Exception, match="the VM was starved: still waiting for"):
            if wait == "wait_for":
                process.wait_for("vehicle: running", 600.0)
            else:
                process.finish(600.0)
    finally:
        process.proc.kill()
        process.proc.wait(30)


def test_a_process_that_misses_its_own_timeout_is_not_called_starved(tmp_path: Path) -> None:
    harness.begin_test()
    process = Process(SLEEPER, tmp_path / "vehicle.log")
    try:
        assert process.wait_for("up", 60.0) >= 0.0
        with pytest.raises(pytest.fail.Exception, match="never printed") as failed:
            process.wait_for("vehicle: running", 0.3)
        assert "starved" not in str(failed.value)
        with pytest.raises(pytest.fail.Exception, match="still running after"):
            process.finish(0.3)
    finally:
        process.proc.kill()
        process.proc.wait(30)


def _truth(behind_s: list[float], step_s: float = 0.02) -> list[dict[str, float]]:
    """Truth rows of a car whose world is ``behind_s[k]`` behind real time at step k."""
    return [
        {"time_s": k * step_s, "monotonic_s": 1000.0 + k * step_s + b, "speed_mps": 10.0}
        for k, b in enumerate(behind_s)
    ]


def test_a_car_that_ran_in_real_time_was_not_starved() -> None:
    """A quiet VM: up to 40 ms behind now and then (measured: 24–40 ms at worst)."""
    assert car_starvation(_truth([0.0, 0.04, -0.01, 0.02] * 500)) is None
    assert car_starvation([]) is None
    # a few late steps (at most 1 %) are jitter, not starvation
    assert car_starvation(_truth([0.0] * 990 + [0.5] * 10)) is None


def test_a_car_whose_world_fell_behind_real_time_says_starved(tmp_path: Path) -> None:
    """The loaded run's car (one CPU burner beside the VM): 0.23 s behind at the median. Its
    ride measured +2.31 m/s² against the envelope's 2.1, which blamed the controller; now the
    witness, handed the truth log, says the VM was starved."""
    why = car_starvation(_truth([0.0] * 900 + [0.3] * 100))
    assert why is not None and "100 of its 1000 steps" in why and "0.30 s" in why
    path = tmp_path / "truth.csv"
    rows = _truth([0.0] * 10 + [1.0] * 10)
    path.write_text(
        "time_s,speed_mps,monotonic_s\n"
        + "".join(f"{r['time_s']},{r['speed_mps']},{r['monotonic_s']}\n" for r in rows)
    )
    assert [r["monotonic_s"] for r in read_truth(path)] == [r["monotonic_s"] for r in rows]
    witness = Witness()
    witness.saw("stopped after 600 ticks, 0 overruns", path)
    assert "the simulated car ran more than 100 ms behind real time on 10 of its 20" in (
        witness.why() or ""
    )
    witness.saw("stopped after 600 ticks, 0 overruns", tmp_path / "never-written.csv")
    assert witness.why() is None  # a car that never started has no truth to judge


def test_frames_the_kernel_dropped_say_starved() -> None:
    """Lost before the daemon could judge them: at its full socket (its stop log's warning), or
    from the kernel's receive backlog while the drive ran (softnet_stat, before and after)."""
    full = "the kernel dropped 38 frames at the bus socket: its receive queue was full (...)"
    assert "dropped 38 frames at the daemon's socket" in (starvation(full) or "")
    counts = iter([10, 13])
    witness = Witness(backlog=lambda: next(counts))
    witness.saw("stopped after 600 ticks, 0 overruns")
    assert "dropped 3 frames from its receive backlog" in (witness.why() or "")
    quiet = Witness(backlog=lambda: 10)
    quiet.saw("stopped after 600 ticks, 0 overruns")
    assert quiet.why() is None
    unknown = Witness(backlog=lambda: None)  # no /proc/net/softnet_stat: no verdict from it
    unknown.saw("stopped after 600 ticks, 0 overruns")
    assert unknown.why() is None
    assert isinstance(backlog_drops(), int)  # this host's kernel has the file


def test_a_frame_left_in_the_daemons_socket_three_ticks_says_starved() -> None:
    """The daemon's stop log says how long frames waited in its socket (rpic_can.arrival): a
    reader thread that left one there longer than three control ticks was starved."""
    assert abs(harness.READER_BEHIND_S - 3 * harness.TICK_S) < 1e-9
    line = "frames waited in the bus socket: p50 <= 1 ms, p99 <= 20 ms, longest {} ms, over 9"
    assert starvation(line.format("290.0")) is None
    why = starvation(line.format("1250.5"))
    assert why is not None and "a frame waited 1.25 s in the daemon's socket" in why


def test_a_failure_is_run_again_only_when_the_vm_was_starved_and_the_session_has_time() -> None:
    quiet, starved = Witness(), Witness()
    starved.saw("stopped after 500 ticks, 100 overruns")
    said = pytest.fail.Exception(f"{STARVED}: still waiting for the daemon")
    plain = AssertionError("max 2.4, rms 0.5")
    assert rerun_when_starved(said, quiet, 10.0)
    assert rerun_when_starved(plain, starved, 10.0)  # the check failed on a starved drive
    assert not rerun_when_starved(plain, quiet, 10.0)  # a real failure: final at once
    assert not rerun_when_starved(None, quiet, 10.0)
    assert rerun_when_starved(said, None, 10.0) and not rerun_when_starved(plain, None, 10.0)
    assert not rerun_when_starved(said, starved, RERUN_UNTIL_S)  # no time left for one more


def test_the_last_rerun_ends_before_the_vms_own_limit() -> None:
    sys.path.insert(0, str(Path(__file__).parents[1]))
    try:
        import dev
    finally:
        sys.path.pop(0)
    assert float(dev.HIL_VM_S) >= RERUN_UNTIL_S + TEST_BUDGET_S + 60.0


CONFTEST = """
import hil.conftest as hil
from hil.conftest import (
    keep_artifacts, pytest_collection_modifyitems, pytest_runtest_makereport,
    pytest_terminal_summary, witness,
)
hil.RERUN_DELAY_S = 0.0
"""

DRIVES = """
import pytest
from pathlib import Path

def attempt(name):
    path = Path(name)
    n = int(path.read_text()) + 1 if path.exists() else 1
    path.write_text(str(n))
    return n

@pytest.mark.vcan
def test_budget_starved_once():
    if attempt("a") == 1:
        pytest.fail("the VM was starved: still waiting for the daemon", pytrace=False)

@pytest.mark.vcan
def test_check_failed_on_a_starved_drive(witness):
    n = attempt("b")
    overruns = 100 if n < 3 else 0
    witness.saw(f"stopped after 500 ticks, {overruns} overruns")
    assert n == 3, "max 2.4 m/s"

@pytest.mark.vcan
def test_a_real_failure(witness):
    attempt("c")
    witness.saw("stopped after 600 ticks, 0 overruns")
    assert False, "max 2.4 m/s"

@pytest.mark.vcan
def test_starved_every_time(witness):
    attempt("d")
    witness.saw("stopped after 500 ticks, 100 overruns")
    assert False, "max 2.4 m/s"

@pytest.mark.vcan
def test_passed_on_a_starved_drive(witness):
    witness.saw("stopped after 500 ticks, 100 overruns")
"""


def test_the_vcan_suite_runs_a_starved_test_again_and_a_failed_check_once(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The HIL conftest's own hooks in a pytest of their own (the bus check left out)."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    artifacts = pytester.path / "artifacts"
    monkeypatch.setenv("RPIC_CAN_HIL_ARTIFACTS", str(artifacts))
    pytester.makeini("[pytest]\nmarkers =\n    vcan: a drive on the bus\n")
    # Below the root, as tests/hil is: such a conftest is loaded at collection, after the
    # session started, and its hooks must not rely on pytest_sessionstart.
    drives = pytester.mkdir("drives")
    (drives / "conftest.py").write_text(textwrap.dedent(CONFTEST))
    (drives / "test_drives.py").write_text(textwrap.dedent(DRIVES))
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-rA")
    outcomes = result.parseoutcomes()
    # a: once again; b: twice (it passes on its third attempt); c: never; d: RERUNS times
    assert RERUNS >= 2
    assert {k: outcomes.get(k) for k in ("passed", "failed", "rerun")} == {
        "passed": 3,
        "failed": 2,
        "rerun": 3 + RERUNS,
    }, result.stdout.str()
    expected = ["2", "3", "1", str(1 + RERUNS)]
    assert [(pytester.path / n).read_text() for n in "abcd"] == expected
    kept = sorted(p.name for p in artifacts.iterdir())
    assert kept[:3] == [
        "test_a_real_failure",
        "test_budget_starved_once",
        "test_budget_starved_once.rerun1",
    ], kept
    result.stdout.fnmatch_lines(
        [
            "*vcan drives that passed every check on a starved VM*",
            "drives/test_drives.py::test_passed_on_a_starved_drive: the daemon skipped 100 of*",
            "FAILED drives/test_drives.py::test_a_real_failure*",
        ]
    )
    result.stdout.fnmatch_lines(
        ["*the VM was starved, not the controller at fault: the daemon skipped 100 of 600*"]
    )
