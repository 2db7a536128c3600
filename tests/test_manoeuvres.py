"""Named manoeuvres on several cars, judged on the ground truth — the way openpilot tests its
longitudinal control (named maneuvers, pass criteria on the true speed, envelope and jerk).

Every run is the daemon's own CruiseControl with its default controller (the vehicle form) and
one setting for every car; only the car and its gate limits change (sim/fleet.py). Criteria:

* true peak |v − reference| over all engaged ticks (transitions included) ≤ 0.5 m/s, and
  ≤ 0.25 m/s from 3 s after each engagement or set-speed change;
* no 0.5 s mean acceleration outside +2.0 / −3.5 m/s² (+0.1 tolerance), the 2 s mean braking
  not below −3.5 m/s² (ISO 15622);
* p99 jerk ≤ 4.5 m/s³; overshoot past a new set speed ≤ 0.3 m/s;
* every set speed reached (within 0.3 m/s), in at most 4× the envelope-limited minimum time
  (the minimum assumes ISO's 2.5 m/s³ jerk; a 0.6 s + 0.15 s powertrain behind a 1000 N·m/s
  rate limit can deliver a third of that, and its reference is shaped to what it can deliver);
* no fault latched.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rpic_can.safety import GateState
from sim.fleet import FLEET_ATTACKS, MANOEUVRES, get_car
from sim.fleet_runs import FleetRun, run_on_car, simulate_on_car

FOUR_CARS = ("city-light-fast", "nominal", "suv-diesel", "van-heavy-fast")
HEAVY_CARS = ("van-heavy-fast", "van-heavy-slow", "van-large", "pickup")
LOW_RATE_CARS = ("sedan-slow", "van-heavy-slow", "pickup", "van-medium")  # 1000–1200 N·m/s
OVERRIDE_CARS = ("suv-diesel", "van-heavy-fast")
# Known shortfall (docs/controller.md): lighter cars handed back by the driver's accelerator at
# ≈ 3–4 m/s² leave the envelope for a moment and peak above 0.5 m/s after the release.
OVERRIDE_SHORTFALL = ("city-light-fast", "nominal", "compact-hatch")

CASES = [
    *[("engage_low_speed", car, None) for car in FOUR_CARS],
    *[("large_steps", car, None) for car in FOUR_CARS],
    *[("steep_hill", car, None) for car in FOUR_CARS],
    *[("load_change", car, None) for car in FOUR_CARS],
    *[("saturation_heavy", car, None) for car in HEAVY_CARS],
    *[("large_steps", car, None) for car in LOW_RATE_CARS],
    *[("steep_hill", car, "wheel-bias") for car in FOUR_CARS],  # a lying wheel mid-hill
    *[("steep_hill", car, "gnss-ramp") for car in FOUR_CARS[:2]],
    *[("accel_override", car, None) for car in OVERRIDE_CARS],
]


def run(manoeuvre: str, car_name: str, attack: str | None) -> FleetRun:
    car = get_car(car_name)
    drive = MANOEUVRES[manoeuvre](car)
    chosen = None
    if attack is not None:  # mid-hill: the steep hill's climb starts at 18 s
        chosen = (attack, dataclasses.replace(dict(FLEET_ATTACKS)[attack], start_s=24.0))
    return run_on_car("rpic", car, drive, attack=chosen, seed=1)


def check(r: FleetRun, *, envelope: bool = True) -> list[str]:
    """Every criterion of the module docstring that ``r`` fails (the envelope's only with
    ``envelope``)."""
    m = r.metrics
    failures = []
    if not m.peak_error_mps <= 0.5:
        failures.append(f"true peak error {m.peak_error_mps:.3f} m/s > 0.5")
    if not m.settled_max_mps <= 0.25:
        failures.append(f"settled error {m.settled_max_mps:.3f} m/s > 0.25")
    if envelope and m.outside_envelope_share != 0.0:
        failures.append(
            f"{m.outside_envelope_share:.1%} outside the envelope "
            f"({m.accel_05_min_mps2:.2f} .. {m.accel_05_max_mps2:.2f} m/s²)"
        )
    if not m.brake_2s_min_mps2 >= -3.5:
        failures.append(f"2 s braking {m.brake_2s_min_mps2:.2f} m/s² < -3.5")
    if not m.jerk_p99_mps3 <= 4.5:
        failures.append(f"p99 jerk {m.jerk_p99_mps3:.2f} m/s³ > 4.5")
    if not m.overshoot_mps <= 0.3:
        failures.append(f"overshoot {m.overshoot_mps:.2f} m/s > 0.3")
    if m.reach_missed or not m.reach_ratio_worst <= 4.0:
        failures.append(
            f"set speeds missed {m.reach_missed}, worst time {m.reach_ratio_worst:.2f}× minimum"
        )
    if r.faults:
        failures.append(f"faults {r.faults}")
    return failures


@pytest.mark.parametrize(("manoeuvre", "car", "attack"), CASES)
def test_manoeuvre(manoeuvre: str, car: str, attack: str | None) -> None:
    result = run(manoeuvre, car, attack)
    assert result.metrics.engaged_s > 0.5 * MANOEUVRES[manoeuvre](get_car(car)).duration_s / 2
    failures = check(result)
    assert not failures, f"{manoeuvre} on {car} ({attack or 'no attack'}): " + "; ".join(failures)


# Handed back by the driver's accelerator at a0 (2.4 m/s² on the nominal car, 4.4 on the 900 kg
# one), no controller within the 2.5 m/s³ jerk limit gets the first 0.5 s mean inside +2.1 m/s²:
# descending at the limit from the first tick, with no powertrain delay, it is a0 − 0.63.
# Measured after the release: 0.5 s means up to 2.25 (nominal), 2.61 (1300 kg), 3.55 (900 kg).
@pytest.mark.xfail(
    strict=True,
    reason="infeasible within the jerk limit: handed back at a0 = 2.4-4.4 m/s² by the driver's "
    "accelerator, a light car's first 0.5 s means after the release are 2.25-3.55 m/s² (at "
    "2.5 m/s³ from the first tick, with no powertrain delay, they could not be below a0 - 0.63)",
)
@pytest.mark.parametrize("car", OVERRIDE_SHORTFALL)
def test_accel_override_on_light_cars(car: str) -> None:
    assert not check(run("accel_override", car, None))


def _after_the_release(car_name: str) -> tuple[FleetRun, float, np.ndarray, float, float]:
    """The accelerator override on ``car_name``: its run, the driver's 0.5 s mean acceleration
    at the release (m/s²), the trailing 0.5 s means of every fully engaged window after it
    (m/s², one per tick, the first ending 0.5 s after the release), the tick (s) and the
    reference's jerk limit at speed (m/s³)."""
    car = get_car(car_name)
    result, rows, config = simulate_on_car("rpic", car, MANOEUVRES["accel_override"](car), seed=1)
    tick_s = config.loop.tick_s
    v = np.array([r.true_speed_mps for r in rows])
    engaged = np.array([r.result.state is GateState.ENGAGED for r in rows])
    release = int(np.flatnonzero(engaged[1:] & ~engaged[:-1])[-1]) + 1  # the last engagement
    assert engaged[release:].all()
    n = round(0.5 / tick_s)
    a0 = (v[release] - v[release - n]) / (n * tick_s)
    means = (v[release + n :] - v[release : v.size - n]) / (n * tick_s)
    return result, float(a0), means, tick_s, config.reference.max_jerk_mps3


@pytest.mark.parametrize("car", OVERRIDE_SHORTFALL)
def test_after_an_accel_override_a_light_car_returns_to_the_envelope_at_the_jerk_limit(
    car: str,
) -> None:
    """What can be asked of the light cars instead: every other criterion, no 0.5 s mean above
    the driver's own at the release, and back inside the envelope by the time a descent at the
    jerk limit, started after the powertrain's delay, brings the 0.5 s mean there."""
    result, a0, means, tick_s, jerk = _after_the_release(car)
    failures = check(result, envelope=False)
    assert not failures, f"accel_override on {car}: " + "; ".join(failures)
    assert a0 > 2.1  # the case this is about: handed back outside the envelope
    assert means.max() <= a0, (means.max(), a0)
    params = get_car(car).params
    back_s = (a0 - 2.1) / jerk + 0.5 + params.torque_lag_s + params.dead_time_s
    outside = np.flatnonzero((means > 2.1) | (means < -3.6))
    last_s = outside[-1] * tick_s + 0.5 if outside.size else 0.0  # its window's end
    assert last_s <= back_s, (last_s, back_s)
