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

import pytest

from sim.fleet import FLEET_ATTACKS, MANOEUVRES, get_car
from sim.fleet_runs import FleetRun, run_on_car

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


def check(r: FleetRun) -> list[str]:
    m = r.metrics
    failures = []
    if not m.peak_error_mps <= 0.5:
        failures.append(f"true peak error {m.peak_error_mps:.3f} m/s > 0.5")
    if not m.settled_max_mps <= 0.25:
        failures.append(f"settled error {m.settled_max_mps:.3f} m/s > 0.25")
    if m.outside_envelope_share != 0.0:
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


@pytest.mark.xfail(
    strict=True,
    reason="known shortfall: handed back at ≈ 3–4 m/s² by the driver's accelerator, a light car "
    "leaves the +2.1 m/s² envelope for a moment and peaks at 0.56–0.95 m/s after the release "
    "(the 900 kg car with a 3000 N·m/s rate limit also shows p99 jerk ≈ 7.7 m/s³)",
)
@pytest.mark.parametrize("car", OVERRIDE_SHORTFALL)
def test_accel_override_on_light_cars(car: str) -> None:
    assert not check(run("accel_override", car, None))
