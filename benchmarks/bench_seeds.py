"""The daemon's controller over many noise seeds on the fleet's hardest cars.

``bench_fleet.py`` runs each car once, on one seed of the sensors' noise. On a slow car the
worst error of one run is a draw: on the slowest van the crest's peak has a spread (std) of about
0.05 m/s from seed to seed, as large as the differences a tuning change makes, so one run per
car can neither judge a target nor rank two settings. This runs ``rpic`` (the vehicle form, as
the daemon builds it) on the fleet drive of ten cars (the nominal car, two fast ones and the
seven slowest) and three attacked cases, each on ``--seeds`` noise seeds, and judges issue 11's
targets on *every* run. Prints per case the mean and worst settled error and the mean settled
rms; writes ``docs/figures/seeds.md``.

``--estimator KEY=VALUE`` (repeatable) replaces a field of the estimator's settings
(``rpic_can.estimator.EstimatorSettings``) for every run, e.g.
``--estimator load_drift_mps2_per_sqrt_s=0.15`` (the road load's drift halved: better means,
a wider tail under attack; docs/controller.md, "The road load's drift, over many noise
seeds"). Only a run without overrides writes ``docs/figures/seeds.md``.

Usage: ``python benchmarks/bench_seeds.py [--seeds 6] [--jobs 2] [--estimator KEY=VALUE ...]``
(about 3 min with 2 jobs and 6 seeds on a quiet machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rpic_can.config import ServiceConfig  # noqa: E402
from rpic_can.cruise import vehicle_settings  # noqa: E402
from rpic_can.cruise_controller import CruiseController  # noqa: E402
from rpic_can.estimator import EstimatorSettings  # noqa: E402
from rpic_can.vehicle_control import VehicleCruiseController  # noqa: E402
from sim.fleet import FLEET_ATTACKS, fleet_drive, get_car  # noqa: E402
from sim.fleet_runs import ride_targets, simulate_on_car  # noqa: E402
from sim.ride import RideMetrics  # noqa: E402

CARS = (
    "nominal",
    "city-light-fast",
    "sports-coupe",
    "city-light-slow",
    "compact-diesel",
    "sedan-slow",
    "suv-diesel",
    "pickup",
    "van-medium",
    "van-heavy-slow",
)
"""The nominal car, two fast ones and the seven with the largest settled errors in the fleet
benchmark of 2026-12-22."""
ATTACKED = (
    ("van-heavy-slow", "wheel-ramp"),
    ("van-heavy-slow", "gnss-freeze"),
    ("nominal", "wheel-bias"),
)
"""(car, attack of sim.fleet.FLEET_ATTACKS): the worst attacked cases of that benchmark and
the nominal car under attack."""
FIRST_SEED = 300
"""Seeds ``FIRST_SEED ..``: none of them is a seed bench_fleet.py uses (0–27, 100–103)."""


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs as estimator-setting overrides, each of its field's type (ValueError
    naming a bad one)."""
    fields = {f.name: f.type for f in dataclasses.fields(EstimatorSettings)}
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in fields:
            raise ValueError(
                f"--estimator {pair!r}: expected KEY=VALUE with KEY one of {sorted(fields)}"
            )
        try:
            out[key] = int(value) if fields[key] in (int, "int") else float(value)
        except ValueError:
            raise ValueError(f"--estimator {pair!r}: {value!r} is not a number") from None
    return out


def _factory(overrides: dict[str, Any]) -> Callable[[ServiceConfig], CruiseController]:
    """The daemon's vehicle-form controller with ``overrides`` in its estimator's settings."""

    def build(config: ServiceConfig) -> CruiseController:
        settings = vehicle_settings(config)
        estimator = dataclasses.replace(settings.estimator, **overrides)
        return VehicleCruiseController(
            dataclasses.replace(settings, estimator=estimator),
            config.loop.tick_s,
            config.loop.ticks_per_control,
        )

    return build


def one(job: tuple[str, str, int, dict[str, Any]]) -> tuple[str, RideMetrics]:
    car_name, attack, seed, overrides = job
    car = get_car(car_name)
    chosen = (attack, FLEET_ATTACKS[attack]) if attack else None
    run, _, _ = simulate_on_car(
        "rpic", car, fleet_drive(car), attack=chosen, seed=seed, factory=_factory(overrides)
    )
    return (f"{car_name} / {attack}" if attack else car_name), run.metrics


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6, help="noise seeds per case (>= 1)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--estimator", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error(f"--seeds: must be >= 1, got {args.seeds}")
    try:
        overrides = parse_overrides(args.estimator)
    except ValueError as error:
        parser.error(str(error))
    seeds = range(FIRST_SEED, FIRST_SEED + args.seeds)
    cases = [(c, "") for c in CARS] + list(ATTACKED)
    jobs = [(c, a, s, overrides) for c, a in cases for s in seeds]
    started = time.perf_counter()
    with Pool(args.jobs) as pool:
        results = pool.map(one, jobs, chunksize=1)
    by_case: dict[str, list[RideMetrics]] = {}
    for name, metrics in results:
        by_case.setdefault(name, []).append(metrics)
    every = [m for _, m in results]
    settled = np.array([m.settled_max_mps for m in every])
    srms = np.array([m.settled_rms_mps for m in every])
    case_mean = {k: float(np.mean([m.settled_max_mps for m in v])) for k, v in by_case.items()}
    hardest = max(case_mean, key=lambda k: case_mean[k])
    lines = [
        f"rpic, {len(results)} runs ({len(cases)} cases × {args.seeds} seeds from {FIRST_SEED})"
        f" in {time.perf_counter() - started:.0f} s; estimator overrides: {overrides or 'none'}",
        f"  settled |v-r| max: mean {settled.mean():.3f}, hardest case's mean "
        f"{case_mean[hardest]:.3f} ({hardest}), worst run {settled.max():.3f} m/s",
        f"  settled rms: mean {srms.mean():.4f}, worst run {srms.max():.3f} m/s; runs above "
        f"0.04: {int((srms > 0.04).sum())} of {len(srms)}",
        f"  p99 jerk worst {max(m.jerk_p99_mps3 for m in every):.2f} m/s³; overshoot worst "
        f"{max(m.overshoot_mps for m in every):.3f} m/s; outside the envelope worst "
        f"{max(m.outside_envelope_share for m in every):.2%}",
        "targets (issue 11) on every run:",
    ]
    checks = ride_targets(every)
    lines += [f"  [{'met' if ok else 'NOT MET'}] {label}" for label, ok in checks]
    lines.append("per case: settled max mean / worst, settled rms mean (m/s)")
    for name, ms in by_case.items():
        values = [m.settled_max_mps for m in ms]
        lines.append(
            f"  {name:28s} {np.mean(values):.3f} / {np.max(values):.3f}   "
            f"{np.mean([m.settled_rms_mps for m in ms]):.4f}"
        )
    text = "\n".join(lines)
    print(text)
    if not overrides:  # the figures of the daemon's own settings
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "seeds.md").write_text("```\n" + text + "\n```\n", encoding="utf-8")
        print(f"wrote {args.out / 'seeds.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
