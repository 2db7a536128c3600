"""Tick-journal benchmark: what ``[journal] path`` costs the service loop, and its size.

Runs the real CruiseService at 100 Hz on the virtual bus with the simulated car (the demo's
drive, as ``bench_service.py`` does) twice, journal off and journal on, for ``--duration``
seconds each, and prints, all from these runs:

* the journal's cost per tick as a ratio to the loop's own CPU per tick: the loop-side part
  (building the tick's record and queueing it; timed again over the run's own records, since
  it is too small to see in the noise of two real-time runs), the writer thread's part
  (encoding and writing, measured by that thread), and the loop-thread CPU per tick with the
  journal off and on, as a check;
* tick jitter p99 and overruns, off and on;
* the journal's bytes per tick, per second and per hour at the configured rate.

    .venv/bin/python benchmarks/bench_journal.py [--duration 30]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from rpic_can.config import JournalConfig, ServiceConfig
from rpic_can.journal import JournalWriter, TickEntry, read_journal
from rpic_can.loop import journal_header
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService
from sim.demo import demo_script
from sim.ecu import VehicleEcu, realtime_in_background


def run_service(duration_s: float, journal: Path | None) -> tuple[CruiseService, float]:
    """One real-time run; returns the service and its wall time (s)."""
    channel = f"bench-journal-{os.getpid()}-{time.monotonic_ns()}"
    config = ServiceConfig.model_validate(
        {"bus": {"interface": "virtual", "channel": channel}}
    ).model_copy(update={"journal": JournalConfig(path=journal)})
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    service = CruiseService(config, service_bus, notifier=Notifier({}))
    try:
        with realtime_in_background(VehicleEcu(demo_script()), ecu_bus, duration_s + 1.0):
            wall0 = time.monotonic()
            service.run(duration_s)
            wall = time.monotonic() - wall0
    finally:
        service_bus.shutdown()
        ecu_bus.shutdown()
    return service, wall


def loop_side_cost_s(entries: list[TickEntry], directory: Path) -> float:
    """Seconds per tick the loop spends on the journal: build the record, queue it."""
    writer = JournalWriter(
        directory / "timing.jsonl",
        journal_header(ServiceConfig(), 0.0),
        max_bytes=1 << 30,
        max_pending=len(entries) + 10,
        flush_interval_s=3600.0,  # the writer thread stays asleep: queueing alone is timed
    )
    assert writer.open()
    t0 = time.thread_time()
    for e in entries:
        # What CruiseService._tick does per tick with the journal on.
        writer.tick(e)
    elapsed = time.thread_time() - t0
    writer.close(reason="stopped", ticks=len(entries), overruns=0, timeout_s=60.0)
    return elapsed / len(entries)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per run")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-journal-") as tmp:
        directory = Path(tmp)
        path = directory / "journal.jsonl"
        off, _ = run_service(args.duration, None)
        on, wall = run_service(args.duration, path)
        assert on.journal is not None and not on.journal.failed
        entries = list(read_journal(path))
        loop_side = loop_side_cost_s(entries, directory)
        size = path.stat().st_size

    ticks = on.stats.ticks
    writer_side = on.journal.cpu_s / ticks
    cpu_off = float(np.mean(off.stats.tick_cpu_s))
    cpu_on = float(np.mean(on.stats.tick_cpu_s))
    rate = on.config.loop.rate_hz
    per_tick = size / len(entries)
    print(f"tick journal, {args.duration:g} s at {rate:g} Hz on the virtual bus, off vs on")
    print(
        f"  loop-thread CPU per tick: {cpu_off * 1e6:.0f} µs off, {cpu_on * 1e6:.0f} µs on "
        f"(mean; the difference is run-to-run noise as much as the journal)"
    )
    print(
        f"  journal cost per tick: loop side {loop_side * 1e6:.1f} µs = "
        f"{100 * loop_side / cpu_off:.1f} % of the loop's tick CPU; writer thread "
        f"{writer_side * 1e6:.1f} µs = {100 * writer_side / cpu_off:.1f} % (off the loop, "
        "in its sleep)"
    )
    for name, service in (("off", off), ("on", on)):
        jitter = np.array(service.stats.jitter_s) * 1e3
        print(
            f"  journal {name}: {service.stats.ticks} ticks, {service.stats.overruns} overruns, "
            f"jitter p99 {np.percentile(jitter, 99):.3f} ms"
        )
    print(
        f"  size: {per_tick:.0f} B per tick, {per_tick * rate / 1e3:.1f} kB/s, "
        f"{per_tick * rate * 3600 / 1e6:.0f} MB per hour "
        f"({size} B for {len(entries)} ticks in {wall:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
