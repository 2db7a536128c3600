"""Fleet benchmark: every controller, unchanged, on every car of sim/fleet.py.

Each controller runs the 100 s fleet drive (engage at 9 m/s, set speeds 20 → 27 → 15 → 23 → 20,
±7 % hills, +30 % load) on all cars with their own gate limits (torque range, 1000–3000 N·m/s
rate limits), and, on four cars (nominal and the three corners), once more with each sensor
attack (bias, ramp, freeze on a wheel and on GNSS). Every run is the daemon's own CruiseControl
path with only the controller swapped (sim/fleet_runs.py), judged on the ground truth by
sim/ride.py. Prints one table per controller and the targets of issue 11 for ``rpic``; writes
``docs/figures/fleet.png`` (error per car and controller) and ``docs/figures/fleet.md``.

Usage: ``python benchmarks/bench_fleet.py [--controllers rpic,pi-ff,...] [--jobs 2]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.fleet import FLEET, FLEET_ATTACKS, fleet_drive, get_car  # noqa: E402
from sim.fleet_runs import (  # noqa: E402
    CONTROLLERS,
    FleetRun,
    median,
    ride_targets,
    run_on_car,
    worst,
)

ATTACK_CARS = ("nominal", "city-light-fast", "van-heavy-fast", "van-heavy-slow")


def one(job: tuple[str, str, str, int]) -> FleetRun:
    controller, car_name, attack, seed = job
    car = get_car(car_name)
    chosen = (attack, FLEET_ATTACKS[attack]) if attack else None
    return run_on_car(controller, car, fleet_drive(car), attack=chosen, seed=seed)


def table(runs: list[FleetRun]) -> list[str]:
    m = [r.metrics for r in runs]
    nominal = [r.metrics for r in runs if r.car == "nominal" and not r.attack]
    return [
        f"  settled |v-r| max: worst {worst([x.settled_max_mps for x in m]):.3f}, "
        f"median {median([x.settled_max_mps for x in m]):.3f} m/s; "
        f"settled rms worst {worst([x.settled_rms_mps for x in m]):.3f} m/s",
        f"  true peak (transitions included): worst {worst([x.peak_error_mps for x in m]):.3f}, "
        f"nominal car {worst([x.peak_error_mps for x in nominal]):.3f} m/s; "
        f"rms worst {worst([x.rms_error_mps for x in m]):.3f} m/s",
        f"  outside +2.0/-3.5 m/s² (0.5 s mean, +0.1): worst "
        f"{worst([x.outside_envelope_share for x in m]):.2%} of engaged time; 0.5 s accel "
        f"{min(x.accel_05_min_mps2 for x in m):.2f} .. {max(x.accel_05_max_mps2 for x in m):.2f}"
        f"; 2 s braking min {min(x.brake_2s_min_mps2 for x in m):.2f} m/s²",
        f"  p99 jerk: worst {worst([x.jerk_p99_mps3 for x in m]):.2f}, "
        f"median {median([x.jerk_p99_mps3 for x in m]):.2f} m/s³; torque TV median "
        f"{median([x.torque_tv_nm_per_s for x in m]):.0f} N·m/s",
        f"  time to each set speed vs the envelope-limited minimum: worst "
        f"{worst([x.reach_ratio_worst for x in m]):.2f}×, median "
        f"{median([x.reach_ratio_worst for x in m]):.2f}×; missed {sum(x.reach_missed for x in m)}"
        f"; overshoot worst {worst([x.overshoot_mps for x in m]):.2f} m/s (to 3 s after the"
        " band is reached; later excursions are settled error)",
        f"  governed (reference held) worst {worst([r.governed_share for r in runs]):.1%} of "
        f"periods; runs with a latched fault: {sum(1 for r in runs if r.faults)}",
    ]


def targets(runs: list[FleetRun], baseline: list[FleetRun]) -> list[str]:
    m = [r.metrics for r in runs]
    nominal = [r.metrics.peak_error_mps for r in runs if r.car == "nominal" and not r.attack]
    base = {(r.car, r.attack): r.metrics.settled_max_mps for r in baseline}
    beaten = [
        r.metrics.settled_max_mps < base[(r.car, r.attack)]
        for r in runs
        if (r.car, r.attack) in base
    ]
    per_run = dict(ride_targets(m))
    checks = [
        ("settled error <= 0.25 m/s on every car", per_run["settled error <= 0.25 m/s"]),
        ("settled rms <= 0.04 m/s on every car", per_run["settled rms <= 0.04 m/s"]),
        ("true peak <= 0.5 m/s on the nominal car", worst(nominal) <= 0.5),
        ("0 % of time outside the envelope", per_run["0 % of time outside the envelope"]),
        ("p99 jerk <= 4.5 m/s³", per_run["p99 jerk <= 4.5 m/s³"]),
        ("overshoot <= 0.3 m/s", per_run["overshoot <= 0.3 m/s"]),
        (
            f"better than pi-ff on worst settled error on every run ({sum(beaten)}/{len(beaten)})",
            bool(beaten) and all(beaten),
        ),
    ]
    return [f"  [{'met' if ok else 'NOT MET'}] {text}" for text, ok in checks]


def figure(by_controller: dict[str, list[FleetRun]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cars = [c.name for c in FLEET]
    fig, ax = plt.subplots(2, 1, figsize=(12, 8), sharex=True)
    for name, runs in by_controller.items():
        clean = {r.car: r.metrics for r in runs if not r.attack}
        ax[0].plot(cars, [clean[c].settled_max_mps for c in cars], "o-", label=name, ms=4)
        ax[1].plot(cars, [clean[c].peak_error_mps for c in cars], "o-", label=name, ms=4)
    ax[0].set_ylabel("settled max |v − r| [m/s]")
    ax[1].set_ylabel("true peak |v − r| [m/s]")
    for a in ax:
        a.set_yscale("log")
        a.grid(True, which="both", alpha=0.3)
    ax[0].axhline(0.25, color="k", ls=":", lw=1)
    ax[1].axhline(0.5, color="k", ls=":", lw=1)
    ax[0].legend(fontsize=8, ncol=len(by_controller))
    ax[1].tick_params(axis="x", rotation=70)
    ax[0].set_title("Fleet drive, one setting per controller, every car (sim/fleet.py)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    names = [n for n in args.controllers.split(",") if n]
    jobs = []
    for name in names:
        for i, car in enumerate(FLEET):
            jobs.append((name, car.name, "", i))
        for i, car in enumerate(ATTACK_CARS):
            for attack in FLEET_ATTACKS:
                jobs.append((name, car, attack, 100 + i))
    started = time.perf_counter()
    with Pool(args.jobs) as pool:
        results = pool.map(one, jobs, chunksize=1)
    by_controller = {n: [r for r in results if r.controller == n] for n in names}
    lines = [
        f"{len(results)} runs ({len(FLEET)} cars + {len(ATTACK_CARS)} cars × "
        f"{len(FLEET_ATTACKS)} attacks, per controller) in {time.perf_counter() - started:.0f} s",
    ]
    for name, runs in by_controller.items():
        lines.append(f"{name}:")
        lines.extend(table(runs))
    if "rpic" in by_controller and "pi-ff" in by_controller:
        lines.append("targets (issue 11), rpic on the same runs:")
        lines.extend(targets(by_controller["rpic"], by_controller["pi-ff"]))
    lines.append("per car, no attack: settled max / true peak (m/s)")
    header = "  " + f"{'car':18s}" + "".join(f"{n:>16s}" for n in names)
    lines.append(header)
    for car in FLEET:
        row = f"  {car.name:18s}"
        for name in names:
            r = next(x for x in by_controller[name] if x.car == car.name and not x.attack)
            row += f"{r.metrics.settled_max_mps:8.3f}/{r.metrics.peak_error_mps:<7.3f}"
        lines.append(row)
    attacked = [r for r in by_controller.get("rpic", []) if r.attack]
    if attacked:
        lines.append("rpic under attack: worst settled / peak per attack (m/s)")
        for attack in FLEET_ATTACKS:
            rs = [r.metrics for r in attacked if r.attack == attack]
            lines.append(
                f"  {attack:14s} {worst([x.settled_max_mps for x in rs]):.3f} / "
                f"{worst([x.peak_error_mps for x in rs]):.3f}"
            )
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fleet.md").write_text("```\n" + text + "\n```\n", encoding="utf-8")
    figure(by_controller, args.out / "fleet.png")
    print(f"wrote {args.out / 'fleet.png'} and {args.out / 'fleet.md'}")
    return 0 if not any(math.isnan(r.metrics.peak_error_mps) for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
