"""The HIL harness's starvation verdict (issue 13): a loaded VM fails a drive with a message
that says it was starved, from the daemon's own loop records or from the test's time budget
running out, not with a tracking error or pytest-timeout's stack dump."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hil import harness
from hil.harness import (
    TEST_BUDGET_S,
    Budget,
    Process,
    assert_not_starved,
    car_starvation,
    lost_frames,
    read_truth,
    starvation,
)

SLEEPER = [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"]


def test_a_daemon_that_kept_its_deadlines_was_not_starved() -> None:
    assert starvation("INFO rpic_can.service: stopped after 600 ticks, 0 overruns\n") is None
    assert starvation("stopped after 600 ticks, 3 overruns") is None  # 0.5 %: not starved
    assert_not_starved("stopped after 600 ticks, 0 overruns")


def test_skipped_deadlines_or_a_latched_overrun_fault_say_starved() -> None:
    why = starvation("stopped after 500 ticks, 100 overruns")
    assert why == "the daemon skipped 100 of 600 deadlines"
    # a restarted daemon: both processes' lines count
    assert starvation("after 300 ticks, 4 overruns\nafter 300 ticks, 4 overruns") is not None
    late = "ERROR rpic_can.service: state ENGAGED -> FAULT: loop_overrun (612 ms late)"
    assert "LOOP_OVERRUN latched" in (starvation(late) or "")
    with pytest.raises(pytest.fail.Exception, match="the VM was starved, not the controller"):
        assert_not_starved("stopped after 500 ticks, 100 overruns")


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
    assert_not_starved(QUIET, counters_are_the_cars=True)
    # 4 skipped deadlines of 1133 are not starvation by themselves, and a drive in which an
    # attacker breaks counters on purpose is not judged by them
    assert_not_starved(LOADED)
    with pytest.raises(pytest.fail.Exception, match="VM was starved.*out of order"):
        assert_not_starved(LOADED, counters_are_the_cars=True)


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
    truth log itself fails, saying the VM was starved."""
    why = car_starvation(_truth([0.0] * 900 + [0.3] * 100))
    assert why is not None and "100 of its 1000 steps" in why and "0.30 s" in why
    path = tmp_path / "truth.csv"
    rows = _truth([0.0] * 10 + [1.0] * 10)
    path.write_text(
        "time_s,speed_mps,monotonic_s\n"
        + "".join(f"{r['time_s']},{r['speed_mps']},{r['monotonic_s']}\n" for r in rows)
    )
    with pytest.raises(pytest.fail.Exception, match="the VM was starved.*car's own truth"):
        read_truth(path)
