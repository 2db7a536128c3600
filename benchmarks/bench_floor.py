"""How close the daemon's controller comes to the best any controller could do on each car.

For every grade change of the fleet drive (the hill at 54 s, the ±7 % crest at 64 s, the valley
at 80 s, with the +30 % load from 74 s), on every car of sim/fleet.py: the smallest peak speed
error that *any* request could give within that car's powertrain (lag, dead time) and gate
(torque range, rate limit), knowing the grade exactly and in advance but not moving before
``detect`` seconds after the change begins (sim/bounds.py, a linear programme). Beside it, the
peak |v − r| the daemon's controller (``rpic``) reaches on that change in the fleet benchmark's
run of that car (same seed), and the *implied detection delay*: the ``detect`` at which the
floor equals what rpic reached. A controller can only be as early as its sensors' noise lets it
see the change: the crest's 0.34 m/s³ change of road load passes three standard deviations of a
matched filter on the fused speed's noise (0.025–0.033 m/s at 100 Hz) after about 0.40–0.45 s
(docs/controller.md).

The floor leaves out noise, the control period and learning, so it is a true lower bound; the
issue-11 target of 0.25 m/s is printed beside it. Also run: the slowest van under each sensor
attack of the fleet benchmark (its seed there), against the same floors.

Usage: ``python benchmarks/bench_floor.py [--jobs 2]``; writes ``docs/figures/floor.md``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.bounds import peak_error_floor  # noqa: E402
from sim.fleet import FLEET, FLEET_ATTACKS, fleet_drive, get_car  # noqa: E402
from sim.fleet_runs import simulate_on_car  # noqa: E402
from sim.grade_changes import STEP_S, GradeChange, grade_changes  # noqa: E402

DETECT_S = (0.2, 0.3, 0.4)
"""Detection delays the floor is printed for, s."""
TARGET_MPS = 0.25
"""Issue 11's worst settled error target, m/s."""
SLOWEST = "van-heavy-slow"
ATTACK_SEED = 103  # bench_fleet's seed for the slowest van's attack runs (100 + its index)


def implied_detect_s(change: GradeChange, reached_mps: float) -> float:
    """The detection delay at which the floor equals ``reached_mps`` (s, bisection to 10 ms;
    0 if rpic is below the floor of an instant detection, inf beyond 2 s)."""
    lo, hi = 0.0, 2.0
    if peak_error_floor(change.load_mps2, STEP_S, change.car, lo).peak_error_mps >= reached_mps:
        return 0.0
    if peak_error_floor(change.load_mps2, STEP_S, change.car, hi).peak_error_mps < reached_mps:
        return math.inf
    while hi - lo > 0.01:
        mid = 0.5 * (lo + hi)
        floor = peak_error_floor(change.load_mps2, STEP_S, change.car, mid).peak_error_mps
        lo, hi = (mid, hi) if floor < reached_mps else (lo, mid)
    return 0.5 * (lo + hi)


def one(
    job: tuple[str, str, int],
) -> tuple[str, str, list[tuple[float, list[float], float, float]]]:
    """rpic on one car (and attack): per grade change (start, floors, reached, implied)."""
    name, attack, seed = job
    car = get_car(name)
    drive = fleet_drive(car)
    chosen = (attack, FLEET_ATTACKS[attack]) if attack else None
    _, rows, _ = simulate_on_car("rpic", car, drive, attack=chosen, seed=seed)
    time_s = np.array([r.result.time_s for r in rows])
    error = np.array([abs(r.true_speed_mps - r.result.reference_mps) for r in rows])
    engaged = np.array([r.result.state.name == "ENGAGED" for r in rows])
    out = []
    for change in grade_changes(car, drive):
        window = engaged & (time_s >= change.start_s) & (time_s < change.end_s)
        reached = float(error[window].max()) if window.any() else math.nan
        floors = [
            peak_error_floor(change.load_mps2, STEP_S, change.car, d).peak_error_mps
            for d in DETECT_S
        ]
        implied = implied_detect_s(change, reached) if math.isfinite(reached) else math.nan
        out.append((change.start_s, floors, reached, implied))
    return name, attack, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    jobs = [(car.name, "", i) for i, car in enumerate(FLEET)]
    jobs += [(SLOWEST, attack, ATTACK_SEED) for attack in FLEET_ATTACKS]
    started = time.perf_counter()
    with Pool(args.jobs) as pool:
        results = pool.map(one, jobs, chunksize=1)
    floors_head = " ".join(f"{f'@{d:.1f}s':>6s}" for d in DETECT_S)
    lines = [
        f"{len(results)} rpic runs of the fleet drive, floors by linear programme, in "
        f"{time.perf_counter() - started:.0f} s",
        "per grade change: the floor of the peak |v − r| (m/s) for a detection delay of "
        f"{', '.join(f'{d:.1f}' for d in DETECT_S)} s; rpic's peak on it; the delay at which",
        "the floor equals rpic's (s). Changes: hill 0 → +7 % (54 s), crest +7 → −7 % (64 s), "
        "valley −7 → 0 % with +30 % load (80 s).",
        f"  {'car':28s} {'change':>6s} {floors_head}   {'rpic':>6s} {'implied':>7s}",
    ]
    implied_all: list[float] = []
    above_target_floor: list[str] = []
    for name, attack, changes in results:
        label = name + (f" + {attack}" if attack else "")
        for start, floors, reached, implied in changes:
            implied_all.append(implied)
            if floors[DETECT_S.index(0.3)] > TARGET_MPS:
                above_target_floor.append(f"{label} at {start:.0f} s")
            cells = " ".join(f"{f:6.3f}" for f in floors)
            lines.append(f"  {label:28s} {start:5.0f}s {cells}   {reached:6.3f} {implied:7.2f}")
    finite = [x for x in implied_all if math.isfinite(x)]
    lines.append(
        f"implied detection delay over every change: median {np.median(finite):.2f} s, "
        f"worst {max(implied_all):.2f} s"
    )
    lines.append(
        f"changes whose floor at 0.3 s detection is above the {TARGET_MPS} m/s target: "
        + (", ".join(above_target_floor) if above_target_floor else "none")
    )
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "floor.md").write_text("```\n" + text + "\n```\n", encoding="utf-8")
    print(f"wrote {args.out / 'floor.md'}")
    return 0 if all(not math.isnan(x) for x in implied_all) else 1


if __name__ == "__main__":
    raise SystemExit(main())
