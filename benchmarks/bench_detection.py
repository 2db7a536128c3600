"""Detection benchmark: honest sensors kept, lies caught, and what calibration hands an attacker.

Three parts, every run the daemon's own CruiseControl path on the simulated car
(sim/closed_loop.py) with the honest sensors of sim/honest_drives.py, once with the
honest-sensor compensation (rpic_can/sensor_compensation.py) and once without ("before"):

1. **False exclusion per cause** (ideal, tyres, curves, slip, gnss-latency, tunnel, all) on the
   fleet drive of three cars: the share of ticks each honest sensor is trusted (of those on
   which it is valid; the lowest sensor is reported), and the fused speed's error p99.
   Targets (issue 15): every honest sensor trusted ≥ 60 %, fused error ≤ 0.2 m/s at p99.
2. **Detection delay** against attack kind and magnitude (bias, ramp, freeze, scale; on FL —
   the wheel whose tyre is 2 % large — on RL and on GNSS) with every honest imperfection on
   (cause ``all``), starting at 30 s (braking from 27 m/s): the detection delay (until the
   sensor was excluded on 90 % of the ticks of a 0.5 s window: the paper's rule leaves honest
   sensors out of a third of the ticks, so "first tick excluded" is ≈ 0 for anything), the share
   of ticks it is excluded after the start, and the fused error p99 after the start (what the
   liar gained). Target: a 1 m/s bias detected within 1 s.
3. **Calibration against a slow ramp**: a 600 s steady drive at 20 m/s with one wheel (RL)
   ramping at rates from a quarter of the calibration's bound (``calibration_rate_per_min`` ×
   speed) to eight times it, and two wheels (RL, RR: within M = 2) ramping together at the
   bound: how much of the ramp the calibration absorbed (the wheel's scale at the end), and the
   largest fused error.
4. **The largest honest error tolerated**: the same 600 s drive, honest, with the FL tyre's
   radius error swept from 0 to 6 %: the share of the last 300 s on which FL is trusted, its
   learnt scale at the end, and the largest fused error.

Prints the tables, writes ``docs/figures/detection.md``, ``docs/figures/detection.png`` (part
2) and ``docs/figures/calibration.png`` (parts 3 and 4: the security trade-off as two curves).
Usage: ``python benchmarks/bench_detection.py [--jobs 2] [--out DIR]``.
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

from rpic_can.loop import ControlLoop  # noqa: E402
from rpic_can.sensor_compensation import CompensationConfig  # noqa: E402
from sim.closed_loop import SimulatedTick, simulate  # noqa: E402
from sim.ecu import DriverEvent, DriverScript, SensorAttack  # noqa: E402
from sim.fleet import get_car  # noqa: E402
from sim.honest_drives import (  # noqa: E402
    HONEST_CAUSES,
    detection_delay_s,
    honest_config,
    honest_drive,
)
from sim.sensor_model import HonestSensors  # noqa: E402

CARS = ("nominal", "city-light-fast", "van-heavy-slow")
ATTACK_START_S = 30.0
ATTACKS: tuple[tuple[str, float], ...] = (
    ("bias", 0.25),
    ("bias", 0.5),
    ("bias", 1.0),
    ("bias", 2.0),
    ("ramp", 0.05),
    ("ramp", 0.2),
    ("ramp", 1.0),
    ("freeze", 0.0),
    ("scale", 0.98),
    ("scale", 0.95),
    ("scale", 0.9),
)
ATTACKED = ("FL", "RL", "GNSS")
LONG_S = 600.0
LONG_SPEED_MPS = 20.0
RAMP_FACTORS = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
"""Part 3's ramp rates, as multiples of the calibration's rate bound."""
TYRE_ERRORS = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)
"""Part 4's FL tyre radius errors (relative; the simulator takes up to ±5 %)."""


def _trusted_min(rows: list[SimulatedTick]) -> float:
    sensors = rows[0].result.sensors
    shares = []
    for i in range(len(sensors)):
        valid = [r.result.trusted[i] for r in rows if math.isfinite(r.result.speeds_mps[i])]
        shares.append(float(np.mean(valid)) if valid else math.nan)
    return min(shares)


def _fused_p99(rows: list[SimulatedTick]) -> float:
    return float(np.percentile([abs(r.result.estimate_mps - r.true_speed_mps) for r in rows], 99))


def honest_job(job: tuple[str, str, bool]) -> tuple[str, str, bool, float, float]:
    cause, car_name, compensation = job
    car = get_car(car_name)
    config = honest_config(cause, car, compensation=compensation)
    drive = honest_drive(cause, car)
    rows = simulate(config, drive.script, drive.duration_s, seed=7)
    rows = [r for r in rows if r.result.time_s >= 2.0]
    return cause, car_name, compensation, _trusted_min(rows), _fused_p99(rows)


def attack_job(
    job: tuple[str, str, float, bool],
) -> tuple[str, str, float, bool, float, float, float]:
    sensor, kind, magnitude, compensation = job
    car = get_car("nominal")
    config = honest_config("all", car, compensation=compensation)
    drive = honest_drive("all", car)
    attack = SensorAttack(sensor, kind, magnitude, ATTACK_START_S)
    rows = simulate(config, drive.script, drive.duration_s, seed=7, attacks=(attack,))
    index = rows[0].result.sensors.index(sensor)
    after = [r for r in rows if r.result.time_s >= ATTACK_START_S]
    valid = [r for r in after if math.isfinite(r.result.speeds_mps[index])]
    delay = detection_delay_s(
        [r.result.time_s for r in rows],
        [not r.result.trusted[index] for r in rows],
        ATTACK_START_S,
    )
    excluded = float(np.mean([not r.result.trusted[index] for r in valid])) if valid else 0.0
    return sensor, kind, magnitude, compensation, delay, excluded, _fused_p99(after)


def _long_script(sensors: HonestSensors = HONEST_CAUSES["tyres"]) -> DriverScript:
    car = get_car("nominal")
    return DriverScript(
        initial_speed_mps=5.0,
        vehicle=car.params,
        events=(
            DriverEvent(0.5, driver_speed_mps=9.0),
            DriverEvent(6.5, engage=True, set_speed_mps=LONG_SPEED_MPS),
        ),
        sensors=sensors,
    )


def tolerance_job(error: float) -> tuple[float, float, float, float]:
    """FL tyre error → (error, FL trusted share of the last 300 s, FL's scale change, largest
    fused error after 60 s)."""
    car = get_car("nominal")
    config = honest_config("tyres", car)
    loops: list[ControlLoop] = []
    sensors = HonestSensors(tyre_error=(error, 0.0, 0.0, 0.0))
    rows = simulate(config, _long_script(sensors), LONG_S, seed=7, on_loop=loops.append)
    calibration = loops[0].cruise.calibration
    late = [r.result.trusted[0] for r in rows if r.result.time_s > LONG_S - 300.0]
    errors = [abs(r.result.estimate_mps - r.true_speed_mps) for r in rows if r.result.time_s > 60]
    scale = calibration.scales[calibration.wheels.index("FL")] - 1.0
    return error, float(np.mean(late)), scale, max(errors)


def ramp_job(job: tuple[tuple[str, ...], float]) -> tuple[tuple[str, ...], float, float, float]:
    """(wheels, ramp m/s per s) → (wheels, rate, RL's scale change, largest fused error)."""
    wheels, rate = job
    car = get_car("nominal")
    config = honest_config("tyres", car)
    loops: list[ControlLoop] = []
    attacks = tuple(SensorAttack(w, "ramp", rate, 60.0) for w in wheels)
    rows = simulate(config, _long_script(), LONG_S, seed=7, attacks=attacks, on_loop=loops.append)
    calibration = loops[0].cruise.calibration
    index = calibration.wheels.index("RL")
    errors = [abs(r.result.estimate_mps - r.true_speed_mps) for r in rows if r.result.time_s > 60]
    return wheels, rate, calibration.scales[index] - 1.0, max(errors)


def figure(attacks: list[tuple[str, str, float, bool, float, float, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for sensor in ATTACKED:
        for comp, style in ((True, "o-"), (False, "x:")):
            rs = [a for a in attacks if a[0] == sensor and a[1] == "bias" and a[3] is comp]
            label = f"{sensor} {'after' if comp else 'before'}"
            ax[0].plot([a[2] for a in rs], [min(a[4], 10.0) for a in rs], style, label=label)
            ax[1].plot([a[2] for a in rs], [a[6] for a in rs], style, label=label)
    ax[0].set_xlabel("bias [m/s]")
    ax[0].set_ylabel("detection delay [s] (10 = never)")
    ax[0].axhline(1.0, color="k", ls=":", lw=1)
    ax[1].set_xlabel("bias [m/s]")
    ax[1].set_ylabel("fused error p99 after the attack [m/s]")
    ax[1].axhline(0.2, color="k", ls=":", lw=1)
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("A bias among honest sensors (tyres, slip, GNSS latency, a tunnel), from 30 s")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def tradeoff_figure(
    ramps: list[tuple[tuple[str, ...], float, float, float]],
    tolerances: list[tuple[float, float, float, float]],
    bound: float,
    path: Path,
) -> None:
    """Parts 3 and 4 as curves: what a slow ramp gets calibrated in, and the largest honest
    tyre error the fusion keeps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    single = [r for r in ramps if r[0] == ("RL",)]
    x = [r[1] / bound for r in single]
    ax[0].plot(x, [100 * r[2] for r in single], "o-", label="RL scale moved [%]")
    ax[0].plot(x, [r[3] for r in single], "s--", label="largest fused error [m/s]")
    ax[0].axvline(1.0, color="k", ls=":", lw=1)
    ax[0].set_xscale("log", base=2)
    ax[0].set_xlabel("ramp rate on RL [× the calibration's bound, 0.4 m/s per minute]")
    ax[0].set_title("an attacker's slow ramp (600 s at 20 m/s)", fontsize=9)
    errors = [100 * t[0] for t in tolerances]
    ax[1].plot(errors, [100 * t[1] for t in tolerances], "o-", label="FL trusted, last 300 s [%]")
    ax[1].set_ylim(0.0, 100.0)
    ax[1].set_ylabel("trusted [%]")
    twin = ax[1].twinx()
    twin.plot(
        errors,
        [-100 * t[2] for t in tolerances],
        "s--",
        color="tab:orange",
        label="FL scale learnt, − [%]",
    )
    twin.plot(
        errors, [t[3] for t in tolerances], "^:", color="tab:red", label="largest fused error [m/s]"
    )
    twin.set_ylim(0.0, 5.0)
    twin.legend(fontsize=7, loc="lower right")
    ax[1].axhline(60.0, color="k", ls=":", lw=1)
    ax[1].set_xlabel("FL tyre radius error [%] (honest)")
    ax[1].set_title("the largest honest error kept (the same drive, no attack)", fontsize=9)
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("What the wheel calibration absorbs: a lie, and an honest error")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    started = time.perf_counter()
    causes = [c for c in HONEST_CAUSES]
    honest_jobs = [(c, car, comp) for c in causes for car in CARS for comp in (False, True)]
    attack_jobs = [
        (s, kind, mag, comp) for s in ATTACKED for kind, mag in ATTACKS for comp in (False, True)
    ]
    # the default calibration rate at 20 m/s, m/s per s
    bound = CompensationConfig().calibration_rate_per_min / 60.0 * LONG_SPEED_MPS
    ramp_jobs = [(("RL",), f * bound) for f in RAMP_FACTORS]
    ramp_jobs.append((("RL", "RR"), bound))
    with Pool(args.jobs) as pool:
        honest = pool.map(honest_job, honest_jobs, chunksize=1)
        attacks = pool.map(attack_job, attack_jobs, chunksize=1)
        ramps = pool.map(ramp_job, ramp_jobs, chunksize=1)
        tolerances = pool.map(tolerance_job, TYRE_ERRORS, chunksize=1)
    runs = len(honest) + len(attacks) + len(ramps) + len(tolerances)
    lines = [f"{runs} runs in {time.perf_counter() - started:.0f} s"]
    lines.append("1. honest sensors, fleet drive: lowest trusted share / fused error p99 (m/s)")
    lines.append(
        f"  {'cause':14s}"
        + "".join(f"{c + ' before':>24s}{c + ' after':>24s}" for c in CARS[:1])
        + "".join(f"{c:>26s}" for c in CARS[1:])
    )
    met_honest = True
    for cause in causes:
        row = f"  {cause:14s}"
        for car in CARS:
            for comp in (False, True):
                r = next(h for h in honest if h[0] == cause and h[1] == car and h[2] is comp)
                row += f"   {r[3] * 100:5.1f} % / {r[4]:.3f}"
                if comp:
                    met_honest &= r[3] >= 0.6 and r[4] <= 0.2
        lines.append(row)
    lines.append("  (per car: before | after; targets after: ≥ 60 %, ≤ 0.2 m/s)")
    lines.append(
        f"  [{'met' if met_honest else 'NOT MET'}] every honest sensor trusted >= 60 % and "
        "fused p99 <= 0.2 m/s, on every car and cause"
    )
    lines.append(
        "2. attacks among honest sensors (cause all, nominal car, from 30 s): "
        "detected after s / excluded share / fused p99 after (m/s)"
    )
    for sensor in ATTACKED:
        for kind, mag in ATTACKS:
            row = f"  {sensor:5s}{kind:7s}{mag:6.2f}"
            for comp in (False, True):
                a = next(x for x in attacks if x[:4] == (sensor, kind, mag, comp))
                delay = "never" if math.isinf(a[4]) else f"{a[4]:.2f}"
                when = "after " if comp else "before"
                row += f"   {when} {delay:>6s} / {a[5] * 100:5.1f} % / {a[6]:.3f}"
            lines.append(row)
    bias_ok = all(a[4] <= 1.0 for a in attacks if a[1] == "bias" and a[2] == 1.0 and a[3] is True)
    lines.append(f"  [{'met' if bias_ok else 'NOT MET'}] a 1 m/s bias detected within 1 s (after)")
    lines.append(
        f"3. calibration against a slow ramp ({LONG_S:.0f} s at {LONG_SPEED_MPS:.0f} m/s, ramp "
        f"from 60 s; the bound is {bound * 60:.3f} m/s per minute)"
    )
    for wheels, rate, absorbed, largest in ramps:
        lines.append(
            f"  {'+'.join(wheels):6s} ramp {rate * 60:.3f} m/s/min ({rate / bound:.2f} × bound): "
            f"RL scale moved {absorbed * 100:.2f} %, largest fused error {largest:.3f} m/s"
        )
    lines.append(
        "4. the largest honest error tolerated (the same drive, no attack, FL tyre error swept)"
    )
    for error, share, scale, largest in tolerances:
        lines.append(
            f"  FL tyre {error * 100:+.1f} %: trusted {share * 100:5.1f} % of the last 300 s, "
            f"scale learnt {scale * 100:+.2f} %, largest fused error {largest:.3f} m/s"
        )
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "detection.md").write_text("```\n" + text + "\n```\n", encoding="utf-8")
    figure(attacks, args.out / "detection.png")
    tradeoff_figure(ramps, tolerances, bound, args.out / "calibration.png")
    print(f"wrote {args.out / 'detection.png'}, {args.out / 'calibration.png'} and detection.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
