"""Tune the longitudinal baselines of :mod:`sim.longitudinal` once, on the nominal car.

``python -m sim.tune_longitudinal`` runs a grid search and prints its tables and the chosen
settings (which are then written, by hand, as the classes' defaults in :mod:`sim.longitudinal`).

**Runs.** The nominal car ``VehicleParams(mass_kg=1500, wheel_radius_m=0.31,
torque_lag_s=0.3)`` driven by :func:`sim.demo.demo_script` (hand driving, engagement at 6 s to
a 20 m/s set speed, a 4 % hill, a 600 kg load, set-speed changes and an accelerator override)
for 70 s, with the service's default configuration (``rpic_can.config.ServiceConfig()``),
through :func:`sim.closed_loop.simulate` with only the controller swapped, seeds 0, 1, 2.

**Criterion** (lower is better)::

    score = mean over seeds of [ rms_engaged + 0.1 × jerk_p99 ]

``rms_engaged`` = rms of (true speed − shaped reference) over ALL engaged ticks, transitions
included, m/s; ``jerk_p99`` = 99th percentile of |jerk| of the true speed over engaged ticks,
m/s³, jerk being the per-tick derivative of the trailing 0.1 s mean acceleration (both as
:func:`sim.ride.ride_metrics` defines them). The weight 0.1 s trades 1 m/s³ of p99 jerk for
0.1 m/s of rms error.

**Grids.** PI + feedforward and plain PI: ``kp ∈ {100, 200, 400, 800, 1600}`` N·m per m/s ×
``ki ∈ {0, 25, 50, 100, 200, 400}`` N·m per (m/s·s) (30 points each), with the request stepped
at each period (``ramp=False``, the classes' default); the chosen gains are then also run
with ``ramp=True`` and both scores printed. DeePC: the 6 points of :data:`DEEPC_SWEEP` in
(λ_u, λ_g, λ_proj) around a hand-chosen start (the last one the plain ‖g‖² form), the other
settings fixed at the class defaults (T_ini 4, N 10, 80 periods of data, 30 N·m excitation).
A controller that leaves the car faulted or never engaged scores ``inf``.

Cost: one run is ≈ 1.5 s of CPU (the codec and the bus model dominate, not the controller);
the whole of :func:`main` is 204 runs, 319 s of CPU when last run (PI grids and ramp checks
≈ 285 s, DeePC sweep ≈ 35 s). ``--only`` runs a part; ``--jobs 2`` halves the wall time, not
the CPU time.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from rpic_can.config import ServiceConfig
from rpic_can.cruise_controller import CruiseController
from rpic_can.safety import GateState
from sim.closed_loop import SimulatedTick, simulate
from sim.demo import demo_script
from sim.ecu import DriverScript
from sim.longitudinal import DeePCController, PIController, PIFeedforwardController
from sim.ride import RideTrace, ride_metrics
from sim.vehicle_model import VehicleParams

__all__ = [
    "DEEPC_SWEEP",
    "DURATION_S",
    "JERK_WEIGHT_S",
    "KI_GRID",
    "KP_GRID",
    "SEEDS",
    "DriveFigures",
    "drive_figures",
    "evaluate",
    "main",
    "make_controller",
    "nominal_script",
]

KP_GRID = (100.0, 200.0, 400.0, 800.0, 1600.0)
"""Proportional gains tried, N·m per m/s."""
KI_GRID = (0.0, 25.0, 50.0, 100.0, 200.0, 400.0)
"""Integral gains tried, N·m per (m/s·s)."""
DEEPC_SWEEP = (
    (0.3, 1e-4, 1e3),
    (0.1, 1e-4, 1e3),
    (1.0, 1e-4, 1e3),
    (0.3, 1e-2, 1e3),
    (0.3, 1e-4, 10.0),
    (0.1, 1e-3, 0.0),
)
"""(λ_u, λ_g, λ_proj) points of the DeePC sweep: (m/s)² per (kN·m)², (m/s)², (m/s)². The
last point is the plain ‖g‖² regularisation (no projection term)."""
SEEDS = (0, 1, 2)
DURATION_S = 70.0
"""Length of each run, s."""
JERK_WEIGHT_S = 0.1
"""Weight of the p99 jerk (m/s³) in the score (m/s): s."""
NOMINAL = VehicleParams(mass_kg=1500.0, wheel_radius_m=0.31, torque_lag_s=0.3)


def nominal_script() -> DriverScript:
    """The demo drive on the nominal car."""
    return replace(demo_script(), vehicle=NOMINAL)


@dataclass(frozen=True)
class DriveFigures:
    """One closed-loop run, judged.

    Attributes:
        rms_mps, peak_mps: rms / largest |true speed − reference| over all engaged ticks, m/s.
        jerk_p99_mps3: p99 |jerk| of the true speed over engaged ticks, m/s³.
        engaged_s: time engaged, s. faulted: the gate ended in FAULT.
        score: ``rms_mps + JERK_WEIGHT_S × jerk_p99_mps3`` (inf if faulted or never engaged).
    """

    rms_mps: float
    peak_mps: float
    jerk_p99_mps3: float
    engaged_s: float
    faulted: bool

    @property
    def score(self) -> float:
        if self.faulted or not self.engaged_s > 0.0:
            return math.inf
        value = self.rms_mps + JERK_WEIGHT_S * self.jerk_p99_mps3
        return value if math.isfinite(value) else math.inf


def drive_figures(ticks: Sequence[SimulatedTick], tick_s: float) -> DriveFigures:
    """Judge a run of :func:`sim.closed_loop.simulate` (tick ``tick_s``, s)."""
    if len(ticks) < 2:
        raise ValueError(f"ticks: need at least 2 ticks, got {len(ticks)}")
    engaged = np.array([t.result.state is GateState.ENGAGED for t in ticks])
    reference = np.array([t.result.reference_mps for t in ticks])
    trace = RideTrace.from_columns(
        tick_s=tick_s,
        true_speed_mps=[t.true_speed_mps for t in ticks],
        reference_mps=np.where(engaged, reference, 0.0),
        set_speed_mps=[t.result.set_speed_mps for t in ticks],
        engaged=engaged,
        request_nm=[t.result.command.torque_nm for t in ticks],
    )
    m = ride_metrics(trace)
    return DriveFigures(
        rms_mps=m.rms_error_mps,
        peak_mps=m.peak_error_mps,
        jerk_p99_mps3=m.jerk_p99_mps3,
        engaged_s=m.engaged_s,
        faulted=ticks[-1].result.state is GateState.FAULT,
    )


Point = tuple[str, tuple[float, ...]]
"""A kind and its settings: ("piff" | "pi", (kp, ki)) or ("deepc", (λ_u, λ_g, λ_proj))."""


def make_controller(kind: str, config: ServiceConfig, params: Sequence[float]) -> CruiseController:
    """``kind`` ∈ piff | pi (``params`` = kp, ki; the request stepped each period), piff_ramp |
    pi_ramp (the same, ramped over the period) | deepc (``params`` = λ_u, λ_g, λ_proj)."""
    tick, per = config.loop.tick_s, config.loop.ticks_per_control
    if kind in ("piff", "pi", "piff_ramp", "pi_ramp"):
        if len(params) != 2:
            raise ValueError(f"params: {kind} takes (kp, ki), got {tuple(params)}")
        kp, ki = params
        ramp = kind.endswith("_ramp")
        if kind.startswith("piff"):
            return PIFeedforwardController(tick, per, kp, ki, ramp=ramp)
        return PIController(tick, per, kp, ki, ramp=ramp)
    if kind == "deepc":
        if len(params) != 3:
            raise ValueError(f"params: deepc takes (λ_u, λ_g, λ_proj), got {tuple(params)}")
        lu, lg, lp = params
        return DeePCController(tick, per, lambda_u=lu, lambda_g=lg, lambda_proj=lp)
    raise ValueError(f"kind: expected piff | pi | piff_ramp | pi_ramp | deepc, got {kind!r}")


def _run(args: tuple[str, tuple[float, ...], int]) -> DriveFigures:
    kind, params, seed = args
    config = ServiceConfig()
    ticks = simulate(
        config,
        nominal_script(),
        DURATION_S,
        seed=seed,
        controller=make_controller(kind, config, params),
    )
    return drive_figures(ticks, config.loop.tick_s)


def evaluate(
    points: Sequence[Point], seeds: Sequence[int] = SEEDS, jobs: int = 1
) -> list[list[DriveFigures]]:
    """Every point on every seed: ``result[i][j]`` is point ``i`` on ``seeds[j]``."""
    tasks = [(kind, tuple(params), seed) for kind, params in points for seed in seeds]
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            flat = list(pool.map(_run, tasks))
    else:
        flat = [_run(t) for t in tasks]
    k = len(seeds)
    return [flat[i * k : (i + 1) * k] for i in range(len(points))]


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if all(math.isfinite(v) for v in values) else math.inf


def _summary(runs: Sequence[DriveFigures]) -> tuple[float, float, float, float]:
    """Mean score, rms (m/s), peak (m/s) and p99 jerk (m/s³) over the seeds."""
    return (
        _mean([r.score for r in runs]),
        _mean([r.rms_mps for r in runs]),
        _mean([r.peak_mps for r in runs]),
        _mean([r.jerk_p99_mps3 for r in runs]),
    )


def _grid(kind: str, title: str, jobs: int) -> tuple[float, float, float]:
    """Run and print one PI grid; return the chosen (kp, ki, score)."""
    points: list[Point] = [(kind, (kp, ki)) for kp in KP_GRID for ki in KI_GRID]
    results = evaluate(points, jobs=jobs)
    print(f"\n{title}: score = mean over seeds {SEEDS} of rms + {JERK_WEIGHT_S} × p99 jerk")
    print("  score table (rows kp N·m/(m/s), columns ki N·m/(m/s·s)):")
    print("  " + "kp \\ ki".rjust(8) + "".join(f"{ki:>9g}" for ki in KI_GRID))
    scores = {}
    for kp in KP_GRID:
        row = []
        for ki in KI_GRID:
            runs = results[points.index((kind, (kp, ki)))]
            scores[kp, ki] = _summary(runs)
            row.append(f"{scores[kp, ki][0]:9.3f}")
        print("  " + f"{kp:>8g}" + "".join(row))
    best = min(scores, key=lambda key: scores[key][0])
    score, rms, peak, jerk = scores[best]
    print(
        f"  chosen: kp = {best[0]:g} N·m per m/s, ki = {best[1]:g} N·m per m/s·s; score "
        f"{score:.4f} (rms {rms:.3f} m/s, peak {peak:.3f} m/s, p99 jerk {jerk:.2f} m/s³)"
    )
    ramped = _summary(evaluate([(f"{kind}_ramp", best)], jobs=jobs)[0])
    print(
        f"  the same gains with the request ramped over each period (ramp=True): score "
        f"{ramped[0]:.4f} (rms {ramped[1]:.3f} m/s, peak {ramped[2]:.3f} m/s, "
        f"p99 jerk {ramped[3]:.2f} m/s³)"
    )
    return best[0], best[1], score


def _deepc(jobs: int) -> tuple[tuple[float, ...], float]:
    """Run and print the DeePC sweep; return the chosen (λ_u, λ_g, λ_proj) and its score."""
    points: list[Point] = [("deepc", p) for p in DEEPC_SWEEP]
    results = evaluate(points, jobs=jobs)
    print("\nDeePC (T_ini 4, N 10, 80 periods, 30 N·m excitation): same runs and criterion")
    print(
        f"  {'λ_u':>6} {'λ_g':>7} {'λ_proj':>7} {'score':>7} {'rms':>7} {'peak':>7} {'jerk99':>7}"
    )
    best: tuple[tuple[float, ...], float] = ((), math.inf)
    for (_, params), runs in zip(points, results, strict=True):
        score, rms, peak, jerk = _summary(runs)
        lu, lg, lp = params
        print(f"  {lu:6g} {lg:7g} {lp:7g} {score:7.3f} {rms:7.3f} {peak:7.3f} {jerk:7.2f}")
        if score < best[1]:
            best = (params, score)
    lu, lg, lp = best[0]
    print(f"  chosen: λ_u = {lu:g}, λ_g = {lg:g}, λ_proj = {lp:g}; score {best[1]:.3f}")
    return best


def main(argv: Sequence[str] | None = None) -> int:
    """Run the grids (``--only piff|pi|deepc`` for one part) and print tables and choices."""
    parser = argparse.ArgumentParser(prog="python -m sim.tune_longitudinal", description=__doc__)
    parser.add_argument("--only", choices=("piff", "pi", "deepc"), default=None)
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs: must be >= 1, got {args.jobs}")
    start = time.process_time()
    if args.only in (None, "piff"):
        _grid("piff", "PI + feedforward (openpilot structure)", args.jobs)
    if args.only in (None, "pi"):
        _grid("pi", "plain PI", args.jobs)
    if args.only in (None, "deepc"):
        _deepc(args.jobs)
    print(f"\nCPU time of this process: {time.process_time() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
