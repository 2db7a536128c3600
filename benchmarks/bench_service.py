"""Service-loop benchmark: the daemon at 100 Hz on the virtual bus with the simulated car.

Runs the real CruiseService for ``--duration`` seconds (default 60) against the vehicle ECU
(a thread in the same process: python-can's virtual bus does not cross processes, so the ECU
competes with the loop for the GIL — a harder setting than a vehicle, where the other ECUs are
other computers). Prints tick jitter p50/p99/max, overruns, and CPU time per tick (the loop
thread's own, and the whole process's). Targets: zero overruns, p99 jitter < 1 ms. Also the
pause of one full garbage collection over the service's heap, with the start-up heap thawed
and frozen (the loop runs frozen: CruiseService.run).

    .venv/bin/python benchmarks/bench_service.py [--duration 60] [--telemetry FILE.rrd]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from rpic_can.config import ServiceConfig, TelemetrySinkConfig
from rpic_can.safety import GateState
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService
from sim.demo import demo_script
from sim.ecu import VehicleEcu, run_realtime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--telemetry", type=Path, default=None, help="also save an .rrd")
    args = parser.parse_args()

    channel = f"bench-{os.getpid()}"
    config = ServiceConfig.model_validate(
        {"bus": {"interface": "virtual", "channel": channel}}
    ).model_copy(update={"telemetry": TelemetrySinkConfig(save_path=args.telemetry)})
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    engaged = [0]

    def count(result: object) -> None:
        engaged[0] += getattr(result, "state", None) is GateState.ENGAGED

    stop = threading.Event()
    ecu = threading.Thread(
        target=run_realtime,
        args=(VehicleEcu(demo_script()), ecu_bus, args.duration + 1.0),
        kwargs={"stop": stop},
        daemon=True,
    )
    service = CruiseService(config, service_bus, notifier=Notifier({}), on_tick=count)
    ecu.start()
    cpu0, wall0 = time.process_time(), time.monotonic()
    service.run(args.duration)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    stop.set()
    ecu.join(5.0)
    service_bus.shutdown()
    ecu_bus.shutdown()

    stats = service.stats
    jitter = np.array(stats.jitter_s) * 1e3
    tick_cpu = np.array(stats.tick_cpu_s) * 1e6
    print(f"service loop, {args.duration:g} s at {config.loop.rate_hz:g} Hz on the virtual bus")
    print(
        f"  ticks {stats.ticks}, engaged {engaged[0] / max(stats.ticks, 1):.0%}, "
        f"overruns {stats.overruns} (target 0)"
    )
    p50, p99 = np.percentile(jitter, [50, 99])
    print(
        f"  tick jitter: p50 {p50:.3f} ms, p99 {p99:.3f} ms (target < 1 ms), "
        f"max {jitter.max():.3f} ms"
    )
    print(
        f"  loop-thread CPU per tick: p50 {np.percentile(tick_cpu, 50):.0f} µs, "
        f"p99 {np.percentile(tick_cpu, 99):.0f} µs"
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
    return 0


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
