"""One real drive with the tick journal on, shared by test_journal.py and test_replay.py.

The unmodified :class:`~rpic_can.service.CruiseService` runs its real-time loop on python-can's
virtual bus against the simulated car (:mod:`sim.ecu`, a thread), with a python-can
``can.Logger`` recording the bus as a candump ``-L`` log beside it. The drive: the driver
drives by hand, engages at 12 m/s, the FL wheel sensor starts lying (+3 m/s), a tick stalls
for 0.2 s (LOOP_OVERRUN forced before the next tick), the driver re-engages, ten-odd sends fail
(BUS_FAULT forced after a tick), the driver re-engages and finally brakes. The journal's
``max_bytes`` is set so that it rotates once: ``journal.jsonl.1`` (segment 0) and
``journal.jsonl`` (segment 1).

Run once per test session (:func:`recorded_drive` is cached) in a temporary directory that
lives until the interpreter exits.
"""

from __future__ import annotations

import functools
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from rpic_can.config import ServiceConfig, parse_config
from rpic_can.cruise import TickResult
from rpic_can.safety import GateState
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService
from sim.ecu import DriverEvent, DriverScript, SensorAttack, VehicleEcu, realtime_in_background

DURATION_S = 9.5
# The injected faults are placed by time on the simulated car's clock, as its driver events are
# (a busy machine skips deadlines, so a tick number drifts against the script); the ticks they
# fell on are in the Drive.
STALL_AT_S = 5.0  # engaged, FL attacked
STALL_S = 0.2
FAIL_SENDS_FROM_S = 7.2  # re-engaged after the overrun fault
FAIL_SENDS = 22  # ticks in a row whose sends fail
ENGAGED_BEFORE_FAILING = 60
"""The sends fail no sooner than this many ticks after the loop's own record of the
re-engagement (besides FAIL_SENDS_FROM_S): the replay tests judge a window after it. Placed by
the clock alone, a fresh clone's CI run left only 37 ticks between the two (112-113 on a quiet
run), and two replay tests that judge that window failed."""
MAX_BYTES = 320 * 1024  # the drive writes ~420 kB: exactly one rotation

SCRIPT = DriverScript(
    initial_speed_mps=5.0,
    events=(
        DriverEvent(0.3, driver_speed_mps=9.0),
        DriverEvent(2.5, engage=True, set_speed_mps=12.0),
        DriverEvent(6.0, engage=True),
        DriverEvent(8.0, engage=True),
        DriverEvent(8.8, brake_s=0.5),
    ),
)
ATTACKS = (SensorAttack("FL", "bias", 3.0, start_s=4.0),)


@dataclass(frozen=True)
class Drive:
    """What the drive left behind.

    Attributes:
        directory: where its files are.
        journal: the current journal file (segment 1); ``rotated`` holds segment 0.
        bus_log: the candump -L log python-can's ``can.Logger`` wrote of the whole bus.
        config: the service's configuration.
        results: every tick's :class:`TickResult`, as the daemon's ``on_tick`` saw them.
        ticks, overruns, tx_errors: the loop's counters at the end.
        stall_tick: the tick (index in ticks run) that stalled for ``STALL_S``.
        fail_sends_ticks: the ticks whose sends failed.
        before_start: the car's frames the daemon dropped because they arrived before its
            first deadline (they lead the bus log and are not in the journal).
    """

    directory: Path
    journal: Path
    rotated: Path
    bus_log: Path
    config: ServiceConfig
    results: tuple[TickResult, ...]
    ticks: int
    overruns: int
    tx_errors: int
    stall_tick: int
    fail_sends_ticks: range
    before_start: int

    @property
    def journal_files(self) -> list[Path]:
        """The whole run, oldest segment first."""
        return [self.rotated, self.journal]


@functools.cache
def recorded_drive() -> Drive:
    keep: Any = tempfile.TemporaryDirectory(prefix="rpic-drive-")
    directory = Path(keep.name)
    _KEEP.append(keep)  # removed when the interpreter exits
    channel = f"drive-{os.getpid()}-{time.monotonic_ns()}"
    journal = directory / "journal.jsonl"
    config = parse_config(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "journal": {"path": str(journal), "max_bytes": MAX_BYTES, "flush_interval_s": 0.25},
        }
    )
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    log_bus = can.Bus(interface="virtual", channel=channel)
    bus_log = directory / "bus.log"
    logger = can.Logger(str(bus_log))
    log_notifier = can.Notifier(log_bus, [logger], timeout=0.05)
    results: list[TickResult] = []
    service = CruiseService(config, service_bus, notifier=Notifier({}), on_tick=results.append)

    original_tick = service.cruise.tick
    current = [0]
    stall_tick: list[int] = []
    left_engaged: list[int] = []  # the overrun fault, as the loop recorded it
    reengaged: list[int] = []
    fail_from: list[int] = []
    timeline: list[str] = []  # what a failed placement says

    def tick(snapshot: Any) -> TickResult:
        result = original_tick(snapshot)
        current[0] = result.tick
        # The car's own clock, which its driver events follow. (Time since the car's thread
        # was created is not it: in a fresh clone's CI run each engagement came 0.8-1.0 s
        # later against the stall than on a quiet run, the car's clock that far behind, and
        # the drive had 297 engaged ticks, 294 in a run beside a benchmark, where a quiet run
        # has 443-451.)
        t_s = ecu.time_s
        if not stall_tick and t_s >= STALL_AT_S:
            stall_tick.append(result.tick)
            timeline.append(f"stall at tick {result.tick}, {t_s:.2f} s")
            time.sleep(STALL_S)  # longer than loop.overrun_fault_s (0.1 s)
        if stall_tick and not left_engaged and result.state is not GateState.ENGAGED:
            left_engaged.append(result.tick)
            timeline.append(f"left engaged at tick {result.tick}, {t_s:.2f} s")
        if left_engaged and not reengaged and result.state is GateState.ENGAGED:
            reengaged.append(result.tick)
            timeline.append(f"re-engaged at tick {result.tick}, {t_s:.2f} s")
        if (
            not fail_from
            and reengaged
            and t_s >= FAIL_SENDS_FROM_S
            and result.tick >= reengaged[0] + ENGAGED_BEFORE_FAILING
        ):
            fail_from.append(result.tick)
            timeline.append(f"sends fail from tick {result.tick}, {t_s:.2f} s")
        return result

    service.cruise.tick = tick  # type: ignore[method-assign]
    original_send = service_bus.send

    def send(msg: can.Message, timeout: float | None = None) -> None:
        if fail_from and fail_from[0] <= current[0] < fail_from[0] + FAIL_SENDS:
            raise can.CanOperationError("injected send failure")
        original_send(msg, timeout)

    service_bus.send = send  # type: ignore[method-assign]

    ecu = VehicleEcu(SCRIPT, attacks=ATTACKS, seed=1)
    try:
        with realtime_in_background(ecu, ecu_bus, DURATION_S + 5.0):
            service.run(DURATION_S)
    finally:
        time.sleep(0.1)  # let the logger take the last frames
        log_notifier.stop()
        logger.stop()
        for bus in (ecu_bus, service_bus, log_bus):
            bus.shutdown()
    assert stall_tick and left_engaged and fail_from, (
        f"the drive did not run its script: {timeline}"
    )
    return Drive(
        directory=directory,
        journal=journal,
        rotated=journal.with_name(journal.name + ".1"),
        bus_log=bus_log,
        config=config,
        results=tuple(results),
        ticks=service.stats.ticks,
        overruns=service.stats.overruns,
        tx_errors=service.stats.tx_errors,
        stall_tick=stall_tick[0],
        fail_sends_ticks=range(fail_from[0], fail_from[0] + FAIL_SENDS),
        before_start=service.frames_before_start,
    )


_KEEP: list[Any] = []
