"""The HIL harness's starvation verdict (issue 13): a loaded VM fails a drive with a message
that says it was starved, from the daemon's own loop records, not with a tracking error."""

from __future__ import annotations

import pytest
from hil.harness import assert_not_starved, starvation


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
