"""Tracking error over many seeds: the distribution behind the HIL suite's tracking tolerance.

Runs the HIL cruise drive (:mod:`sim.hil_drive`, which ``tests/hil/test_hil_cruise.py`` runs on
the bus: engage at about 5 m/s, 12 -> 15 m/s, a 3 % hill, +500 kg, 15 -> 11 m/s) in simulated
time with :func:`sim.closed_loop.simulate` — the daemon's own CruiseControl, ideal timing — for
every seed, with no attack and with the FL wheel biased by +2 m/s, in two configurations: the HIL
one (10 Hz ticks, 0.1 s control) and the production default (100 Hz, 0.1 s). Per run: the
largest and the rms |true speed − shaped reference| on the settled ticks (:mod:`sim.metrics`:
engaged, 3 s after an engagement or a set-speed change), the true peak over all engaged ticks
(transitions included), the 0.5 s mean acceleration range and the p99 jerk (sim/ride.py). Prints
the median and worst of each over the runs, and the runs beyond 0.6 m/s with the time of their
worst error. Usage: ``python benchmarks/bench_tracking.py [--seeds N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]

from rpic_can.config import ServiceConfig, parse_config  # noqa: E402
from sim.closed_loop import simulate  # noqa: E402
from sim.ecu import SensorAttack, script_from_dict  # noqa: E402
from sim.fleet_runs import ride_trace  # noqa: E402
from sim.hil_drive import CRUISE_S, CRUISE_SCRIPT, hil_config  # noqa: E402
from sim.metrics import settled_mask  # noqa: E402
from sim.ride import ride_metrics  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=30, help="seeds per attack case")
    args = parser.parse_args()
    script = script_from_dict(tomllib.loads(CRUISE_SCRIPT))
    configs = {
        "HIL (10 Hz, 0.1 s control)": parse_config(tomllib.loads(hil_config("vcan0"))),
        "production (100 Hz, 0.1 s control)": ServiceConfig(),
    }
    cases = {"no attack": (), "FL bias +2 m/s": (SensorAttack("FL", "bias", 2.0, 0.0),)}
    for name, config in configs.items():
        started = time.perf_counter()
        worst, rms, beyond, peak, accel_hi, accel_lo, jerk = [], [], [], [], [], [], []
        for label, attacks in cases.items():
            for seed in range(args.seeds):
                rows = simulate(config, script, CRUISE_S, attacks=attacks, seed=seed)
                trace = ride_trace(rows, config.loop.tick_s)
                settled = settled_mask(trace.engaged, trace.set_speed_mps, trace.tick_s)
                t = trace.time_s[settled]
                e = (trace.true_speed_mps - trace.reference_mps)[settled]
                i = int(np.argmax(np.abs(e)))
                worst.append(abs(e[i]))
                rms.append(float(np.sqrt(np.mean(e**2))))
                ride = ride_metrics(trace)
                peak.append(ride.peak_error_mps)
                accel_hi.append(ride.accel_05_max_mps2)
                accel_lo.append(ride.accel_05_min_mps2)
                jerk.append(ride.jerk_p99_mps3)
                if abs(e[i]) > 0.6:
                    beyond.append(f"seed {seed} {label}: {abs(e[i]):.2f} m/s at {t[i]:.1f} s")
        w, r = np.array(worst), np.array(rms)
        print(f"{name}: {w.size} runs in {time.perf_counter() - started:.0f} s")
        print(f"  largest |v - r| per run: median {np.median(w):.2f}, worst {w.max():.2f} m/s")
        print(f"  rms per run:             median {np.median(r):.3f}, worst {r.max():.3f} m/s")
        print(
            f"  true peak per run (transitions included): median {np.median(peak):.2f}, "
            f"worst {max(peak):.2f} m/s"
        )
        print(
            f"  0.5 s mean accel: {min(accel_lo):+.2f} .. {max(accel_hi):+.2f} m/s²; "
            f"p99 jerk median {np.median(jerk):.2f}, worst {max(jerk):.2f} m/s³"
        )
        print(f"  runs beyond 0.6 m/s: {len(beyond)}")
        for line in beyond:
            print(f"    {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
