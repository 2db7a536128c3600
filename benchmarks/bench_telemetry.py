"""Loop cost of telemetry at 100 Hz: off vs saving an .rrd vs an unreachable viewer.

A paced 100 Hz loop runs the numeric core on five sensors (fusion, α design, controller), builds
a :class:`~rpic_can.telemetry.TickRecord` and hands it to :class:`~rpic_can.telemetry.Telemetry`.
Modes are interleaved in rounds in one process, so the ratios compare like with like:

* ``body``: time of the loop body measured in the loop thread (includes any wait for the GIL
  held by the telemetry thread) — median and p99 per tick;
* ``cpu``: process CPU time per tick (loop thread + telemetry thread + rerun's own threads);
* ``late``: tick start lateness against the absolute deadline — median and p99.

The target is under 10 % overhead at 100 Hz: ``cpu`` per tick over the 10 ms tick period and
``body`` ratio. A second phase logs for ``--rss-seconds`` to an unreachable viewer and prints
the resident memory over time (it must stay flat).

Run: ``.venv/bin/python benchmarks/bench_telemetry.py [--seconds 1] [--rounds 10]
[--rss-seconds 60]``.
"""

from __future__ import annotations

import argparse
import math
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rpic_can.control import ParameterInvariantController
from rpic_can.design import design_alpha
from rpic_can.fusion import fuse, whiten
from rpic_can.telemetry import Telemetry, TelemetryConfig, TickRecord

PERIOD_S = 0.01
SENSORS = ("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr", "gnss")
STD = np.array([0.3, 0.3, 0.3, 0.3, 0.5])


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def run(telemetry: Telemetry, seconds: float, seed: int) -> dict[str, float]:
    """Run the paced loop; return per-tick figures in microseconds."""
    rng = np.random.default_rng(seed)
    controller = ParameterInvariantController(u_min=-1.0, u_max=5.0)
    x = 5.0
    n = max(1, int(seconds / PERIOD_S))
    body = np.empty(n)
    late = np.empty(n)
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    for k in range(n):
        deadline = t0 + k * PERIOD_S
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        start = time.perf_counter()
        late[k] = start - deadline
        r = 5.0 if k < 50 else 15.0
        z = x + rng.normal(0.0, STD)
        z[4] += rng.normal(0.0, 3.0)  # GNSS attacked with noise
        y, c = whiten(z, 1.0, STD)
        fused = fuse(y, c)
        design = design_alpha(0.1, 1.0, 0.01, fused.information)
        u = controller.step(fused.estimate, design.alpha, setpoint=r)
        telemetry.log(
            TickRecord(
                tick=k,
                time_s=k * PERIOD_S,
                raw_speeds=tuple(z.tolist()),
                trusted=tuple(fused.mask.tolist()),
                estimate=fused.estimate,
                alpha=design.alpha,
                alpha_bound=design.bound,
                setpoint=r,
                u_requested=u,
                u_applied=u,
                truth=x,
                state="engaged",
                jitter_s=late[k],
                overruns=0,
            )
        )
        x = 0.95 * x + u - 1.0 + rng.normal(0.0, 0.1)
        body[k] = time.perf_counter() - start
    cpu = time.process_time() - cpu0
    return {
        "body_median_us": 1e6 * float(np.median(body)),
        "body_p99_us": 1e6 * float(np.percentile(body, 99)),
        "cpu_per_tick_us": 1e6 * cpu / n,
        "late_median_us": 1e6 * float(np.median(late)),
        "late_p99_us": 1e6 * float(np.percentile(late, 99)),
        "late_max_us": 1e6 * float(late.max()),
        "dropped": float(telemetry.dropped),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="per mode and round (s)")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--rss-seconds", type=float, default=60.0, help="0 to skip (s)")
    args = parser.parse_args(argv)

    import rerun  # noqa: F401  - import once up front so no mode pays for it

    tmp = Path(tempfile.mkdtemp(prefix="bench_telemetry_"))
    unreachable = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    modes = {
        "off": lambda: TelemetryConfig(),
        "file": lambda: TelemetryConfig(save_path=tmp / "bench.rrd"),
        "unreachable viewer": lambda: TelemetryConfig(connect_url=unreachable),
    }
    results: dict[str, list[dict[str, float]]] = {m: [] for m in modes}
    for rnd in range(args.rounds):
        for mode, make in modes.items():
            with Telemetry(make(), SENSORS, u_limits=(-1.0, 5.0), eta=1.0) as telemetry:
                results[mode].append(run(telemetry, args.seconds, seed=rnd))

    def med(mode: str, key: str) -> float:
        return statistics.median(r[key] for r in results[mode])

    print(
        f"telemetry loop cost at {1 / PERIOD_S:.0f} Hz, {len(SENSORS)} sensors, "
        f"{args.rounds} rounds × {args.seconds:.0f} s per mode (medians)"
    )
    header = (
        f"{'mode':<20}{'body p50':>10}{'body p99':>10}{'cpu/tick':>10}"
        f"{'late p50':>10}{'late p99':>10}{'body ×':>8}{'cpu ×':>7}{'cpu % of 10 ms':>16}"
    )
    print(header)
    base_body, base_cpu = med("off", "body_median_us"), med("off", "cpu_per_tick_us")
    for mode in modes:
        body, cpu = med(mode, "body_median_us"), med(mode, "cpu_per_tick_us")
        print(
            f"{mode:<20}{body:>8.0f}µs{med(mode, 'body_p99_us'):>8.0f}µs{cpu:>8.0f}µs"
            f"{med(mode, 'late_median_us'):>8.0f}µs{med(mode, 'late_p99_us'):>8.0f}µs"
            f"{body / base_body:>8.2f}{cpu / base_cpu:>7.2f}"
            f"{100 * (cpu - base_cpu) / (1e6 * PERIOD_S):>15.1f}%"
        )
        if any(r["dropped"] for r in results[mode]):
            print(f"  {mode}: dropped {sum(r['dropped'] for r in results[mode]):.0f} records")
    print("'cpu % of 10 ms': extra CPU (all threads) per tick over the off mode, as a share of the")
    print("tick period; target < 10 %. 'body ×': median loop-thread time per tick relative to off.")
    print("'late': tick start lateness; on a shared machine it is dominated by other processes.")

    if args.rss_seconds > 0:
        print(f"\nRSS with an unreachable viewer, {args.rss_seconds:.0f} s of 100 Hz records:")
        cfg = TelemetryConfig(connect_url=f"rerun+http://127.0.0.1:{free_port()}/proxy")
        samples: list[tuple[float, float]] = []
        with Telemetry(cfg, SENSORS, u_limits=(-1.0, 5.0), eta=1.0) as telemetry:
            start = time.monotonic()
            for i in range(max(1, round(args.rss_seconds / 10.0))):
                run(telemetry, 10.0, seed=i)
                samples.append((time.monotonic() - start, rss_mib()))
            written = telemetry.written
        for t, rss in samples:
            print(f"  t = {t:5.1f} s  RSS = {rss:6.1f} MiB")
        first, last = samples[0][1], samples[-1][1]
        print(
            f"  growth after the first sample: {last - first:+.1f} MiB over "
            f"{samples[-1][0] - samples[0][0]:.0f} s ({written} records handled)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
