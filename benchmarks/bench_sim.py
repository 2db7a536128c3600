"""Monte-Carlo throughput of the simulator: simulated ticks per second, 1 process vs all cores.

Runs the same small Monte-Carlo (every scenario family, no attack and the Gaussian attack,
methods rpic and pi) once on one process and once on every core, and prints both rates and
their ratio, measured in this one run. Usage: ``python benchmarks/bench_sim.py [--runs R]``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.montecarlo import run_monte_carlo


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=12, help="seeds per cell")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    kwargs = {"attacks": ("none", "gaussian"), "methods": ("rpic", "pi"), "chunk": 3}
    single = run_monte_carlo(args.runs, workers=1, **kwargs)  # type: ignore[arg-type]
    multi = run_monte_carlo(args.runs, workers=cores, **kwargs)  # type: ignore[arg-type]
    rate_1 = single["ticks"] / single["elapsed_s"]
    rate_n = multi["ticks"] / multi["elapsed_s"]
    print(f"simulated ticks: {single['ticks']} per pass ({len(single['cells'])} cells)")
    print(f"1 process:       {rate_1:8.0f} ticks/s ({single['elapsed_s']:.2f} s)")
    print(f"{cores} processes:     {rate_n:8.0f} ticks/s ({multi['elapsed_s']:.2f} s)")
    print(f"speed-up:        {rate_n / rate_1:8.2f}x on {cores} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
