"""Service-loop benchmark: the daemon at 100 Hz on the virtual bus with the simulated car.

Runs the real CruiseService for ``--duration`` seconds (default 60) against the vehicle ECU
(a thread in the same process: python-can's virtual bus does not cross processes, so the ECU
competes with the loop for the GIL — a harder setting than a vehicle, where the other ECUs are
other computers). Prints tick jitter p50/p99/max, overruns, and CPU time per tick (the loop
thread's own, and the whole process's). Targets: zero overruns, p99 jitter < 1 ms. Also the
pause of one full garbage collection over the service's heap, with the start-up heap thawed
and frozen (the loop runs frozen: CruiseService.run). Then a second run of the same length
with stage timers (benchmarks/loop_stages.py) gives the loop thread's CPU per tick by stage:
decode, validity, fusion, estimator, design + plan, gate, encode, send, status, journal,
telemetry, and the loop's own bookkeeping. Last, the loop's step alone on a reference drive's
journal, back to back and with the 9 ms of idle a 100 Hz tick leaves: on these virtual machines
the idle alone makes the same step cost about 2.5x as much (caches and the core given to others
while the loop sleeps), which is why the loop's figure is well above the hot one.

    .venv/bin/python benchmarks/bench_service.py [--duration 60] [--telemetry FILE.rrd]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from rpic_can.config import ServiceConfig, TelemetryConfig
from rpic_can.journal import read_journal
from rpic_can.loop import ControlLoop, TickInput, TickOutput
from rpic_can.replay import replay_journal
from rpic_can.safety import GateState
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService
from sim.demo import demo_script
from sim.ecu import VehicleEcu, realtime_in_background
from sim.reference_drives import REFERENCE_DRIVES, write_reference

sys.path.insert(0, str(Path(__file__).resolve().parent))
from loop_stages import StageTimer, instrument


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="s, each of the two runs")
    parser.add_argument("--telemetry", type=Path, default=None, help="also save an .rrd")
    args = parser.parse_args()

    service, engaged, cpu, wall = run_service(args.duration, args.telemetry, stages=False)
    stats = service.stats
    jitter = np.array(stats.jitter_s) * 1e3
    tick_cpu = np.array(stats.tick_cpu_s) * 1e6
    rate_hz = service.config.loop.rate_hz
    print(f"service loop, {args.duration:g} s at {rate_hz:g} Hz on the virtual bus")
    print(
        f"  ticks {stats.ticks}, engaged {engaged / max(stats.ticks, 1):.0%}, "
        f"overruns {stats.overruns} (target 0)"
    )
    p50, p99 = np.percentile(jitter, [50, 99])
    print(
        f"  tick jitter: p50 {p50:.3f} ms, p99 {p99:.3f} ms (target < 1 ms), "
        f"max {jitter.max():.3f} ms"
    )
    print(
        f"  loop-thread CPU per tick: p50 {np.percentile(tick_cpu, 50):.0f} µs, "
        f"p99 {np.percentile(tick_cpu, 99):.0f} µs (issue 12's target: p50 <= 200 µs)"
    )
    print(
        f"  process CPU (service + simulated car + receive threads): "
        f"{1e3 * cpu / max(stats.ticks, 1):.2f} ms per tick, {100 * cpu / wall:.0f} % of one core"
    )
    print(
        f"  frames: {stats.rx_frames} received, {stats.tx_frames} sent, "
        f"{stats.tx_errors} send errors"
    )
    pause_thawed, pause_frozen = gc_pauses_ms(service)
    print(
        f"  one full garbage collection over the service's heap: {pause_thawed:.1f} ms thawed, "
        f"{pause_frozen:.2f} ms with the start-up heap frozen as the loop runs "
        f"({pause_thawed / max(pause_frozen, 1e-3):.0f}x)"
    )

    staged, _, _, _ = run_service(args.duration, None, stages=True)
    timer = staged.stage_timer  # type: ignore[attr-defined]
    total = np.array(staged.stats.tick_cpu_s) * 1e6
    print(
        f"loop-thread CPU per tick by stage, a second {args.duration:g} s run with stage timers "
        f"(p50 {np.percentile(total, 50):.0f} µs per tick with them; mean, p50, p99 µs):"
    )
    rows = timer.breakdown_us(list(staged.stats.tick_cpu_s))
    whole = sum(mean for mean, _, _ in rows.values())
    for stage, (mean, q50, q99) in rows.items():
        print(f"  {stage:15s} {mean:7.1f} {q50:7.1f} {q99:8.1f}   {100 * mean / whole:4.1f} %")

    back_to_back, with_gap = step_cpu_us(gap_s=0.0), step_cpu_us(gap_s=0.009)
    print(
        f"the loop's step alone (ControlLoop.step over the {REFERENCE} reference drive, "
        f"{len(back_to_back)} ticks; p50 / p99 µs):\n"
        f"  back to back (caches warm)        {np.percentile(back_to_back, 50):6.0f} / "
        f"{np.percentile(back_to_back, 99):6.0f}\n"
        f"  with 9 ms idle before each tick   {np.percentile(with_gap, 50):6.0f} / "
        f"{np.percentile(with_gap, 99):6.0f}   "
        f"({np.percentile(with_gap, 50) / np.percentile(back_to_back, 50):.1f}x: what a "
        "100 Hz loop's idle costs it on this machine)"
    )
    return 0


REFERENCE = "no_attack"
"""The reference drive (sim.reference_drives, pinned under tests/refs/) the step-alone figures
replay, recorded afresh here."""


def step_cpu_us(gap_s: float) -> list[float]:
    """The loop thread's CPU per :meth:`ControlLoop.step` (µs) replaying the :data:`REFERENCE`
    drive's journal, with ``gap_s`` of sleep before each tick (0: back to back)."""
    original = ControlLoop.step
    cpu_us: list[float] = []

    def timed(self: ControlLoop, tick: TickInput) -> TickOutput:
        if gap_s > 0.0:
            time.sleep(gap_s)
        start = time.thread_time_ns()
        try:
            return original(self, tick)
        finally:
            cpu_us.append((time.thread_time_ns() - start) / 1e3)

    with tempfile.TemporaryDirectory(prefix="bench-step-") as tmp:
        journal = read_journal(write_reference(REFERENCE_DRIVES[REFERENCE], Path(tmp)))
        ControlLoop.step = timed  # type: ignore[method-assign]
        try:
            replay_journal(journal).run()
        finally:
            ControlLoop.step = original  # type: ignore[method-assign]
    return cpu_us


def run_service(
    duration_s: float, telemetry: Path | None, *, stages: bool
) -> tuple[CruiseService, int, float, float]:
    """The service for ``duration_s`` against the simulated car: (service, engaged ticks,
    process CPU s, wall s). With ``stages`` its tick's stages are timed (loop_stages)."""
    channel = f"bench-{os.getpid()}-{int(stages)}"
    config = ServiceConfig.model_validate(
        {"bus": {"interface": "virtual", "channel": channel}}
    ).model_copy(update={"telemetry": TelemetryConfig(save_path=telemetry)})
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    engaged = [0]
    timer: StageTimer | None = None

    def count(result: object) -> None:
        engaged[0] += getattr(result, "state", None) is GateState.ENGAGED
        if timer is not None:
            timer.end_tick()

    service = CruiseService(config, service_bus, notifier=Notifier({}), on_tick=count)
    if stages:
        timer = instrument(service)
        service.stage_timer = timer  # type: ignore[attr-defined]
    try:
        with realtime_in_background(VehicleEcu(demo_script()), ecu_bus, duration_s + 1.0):
            cpu0, wall0 = time.process_time(), time.monotonic()
            service.run(duration_s)
            cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    finally:
        service_bus.shutdown()
        ecu_bus.shutdown()
    return service, engaged[0], cpu, wall


def gc_pauses_ms(service: CruiseService) -> tuple[float, float]:
    """Median pause of ``gc.collect()`` (ms) with everything thawed, then frozen."""
    assert service.last_result is not None  # the heap the loop had, still referenced
    pauses: dict[bool, list[float]] = {False: [], True: []}
    for frozen in (False, True):
        gc.collect()
        if frozen:
            gc.freeze()
        for _ in range(5):
            t = time.perf_counter()
            gc.collect()
            pauses[frozen].append((time.perf_counter() - t) * 1e3)
        gc.unfreeze()
    return float(np.median(pauses[False])), float(np.median(pauses[True]))


if __name__ == "__main__":
    sys.exit(main())
