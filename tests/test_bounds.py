"""sim/bounds.py: the lower bound on the peak error of rejecting a road-load change."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.bounds import PowertrainLimits, peak_error_floor
from sim.fleet import fleet_drive, get_car
from sim.grade_changes import AFTER_S, STEP_S, grade_changes
from sim.vehicle_model import GRAVITY_MPS2, LongitudinalVehicle, VehicleParams

DT = STEP_S
SLOWEST = "van-heavy-slow"


def _crest() -> np.ndarray:
    """The fleet drive's crest, +7 % → −7 % over 4 s at 64 s, as a change of road load (m/s²
    per floor step, with the horizon after it that the floor benchmark uses)."""
    changes = grade_changes(get_car(SLOWEST), fleet_drive(get_car(SLOWEST)))
    (crest,) = (change for change in changes if change.start_s == 64.0)
    return crest.load_mps2


def test_the_fleet_drives_grade_changes_are_its_hill_crest_and_valley() -> None:
    car = get_car(SLOWEST)
    changes = grade_changes(car, fleet_drive(car))
    assert [change.start_s for change in changes] == [54.0, 64.0, 80.0]
    hill, crest, valley = changes
    seven = GRAVITY_MPS2 * math.sin(math.atan(0.07))
    for change, ramp_s, total in (
        (hill, 4.0, seven),
        (crest, 4.0, -2 * seven),
        (valley, 3.0, seven),
    ):
        assert change.load_mps2.size == round((ramp_s + AFTER_S) / STEP_S)
        assert change.load_mps2[0] == 0.0
        assert change.load_mps2[-1] == pytest.approx(total, rel=1e-9)
    # The load of 30 % of the mass from 74 s is in the valley's car, not in the crest's.
    mass = car.params.mass_kg
    radius = car.params.wheel_radius_m
    assert crest.car.gain_per_nm_kg_m == pytest.approx(1.0 / (mass * radius))
    assert valley.car.gain_per_nm_kg_m == pytest.approx(1.0 / ((mass + 900.0) * radius))
    assert crest.car.rate_limit_nm_per_s == car.rate_limit_nm_per_s


def test_without_lag_or_limits_the_floor_is_what_builds_up_before_the_request_acts() -> None:
    # With an unbounded request acting at once, the only error is the one accumulated before
    # the request may move (and, with a dead time, before it arrives): exactly, step by step.
    load = 0.3 * np.arange(600) * DT  # a ramp of 0.3 m/s³
    for dead_steps, held in ((0, 30), (15, 30), (15, 0)):
        car = PowertrainLimits(1.0 / 600.0, lag_s=0.0, dead_time_s=dead_steps * DT)
        floor = peak_error_floor(load, DT, car, detect_s=held * DT)
        expected = DT * load[: held + dead_steps + 1].sum()
        assert floor.peak_error_mps == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_the_floors_request_is_feasible_and_its_error_is_the_peak() -> None:
    car = PowertrainLimits(1.0 / 1140.0, 0.6, 0.15, 1000.0, torque_down_nm=1500.0)
    floor = peak_error_floor(_crest(), DT, car, detect_s=0.3)
    request = floor.request_nm
    assert np.all(request[:30] == 0.0)
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], request])))) <= 1000.0 * DT * (1 + 1e-6)
    assert request.min() >= -1500.0 * (1 + 1e-6)
    assert np.max(np.abs(floor.error_mps)) == pytest.approx(floor.peak_error_mps, rel=1e-6)


def test_the_floors_plant_is_the_simulators() -> None:
    # The optimal request, driven into sim/vehicle_model's own vehicle over the same crest,
    # gives the floor's error: the bound is about the car the fleet benchmark drives.
    params = VehicleParams(
        mass_kg=3000.0,
        wheel_radius_m=0.38,
        drag_area_m2=1.15,
        torque_lag_s=0.6,
        dead_time_s=0.15,
        torque_min_nm=-6000.0,
        torque_max_nm=4500.0,
    ).on_grade(7.0)
    speed = 23.0
    held = params.steady_torque_nm(speed)
    car = PowertrainLimits(1.0 / (params.mass_kg * params.wheel_radius_m), 0.6, 0.15, 1000.0)
    load = _crest()
    floor = peak_error_floor(load, DT, car, detect_s=0.3)
    vehicle = LongitudinalVehicle(params, speed)
    vehicle.torque_nm = held
    for _ in range(100):  # settle the delay line on the held torque
        vehicle.advance(DT, held)
    start = vehicle.speed_mps
    t = np.arange(load.size) * DT
    percent = 7.0 - 14.0 * np.clip(t / 4.0, 0.0, 1.0)
    errors = []
    for i in range(load.size):
        vehicle.params = vehicle.params.on_grade(float(percent[i]))
        vehicle.advance(DT, held + float(floor.request_nm[i]))
        errors.append(vehicle.speed_mps - start)
    peak = float(np.max(np.abs(errors)))
    assert peak == pytest.approx(floor.peak_error_mps, rel=0.05)


def test_the_floor_grows_with_the_detection_delay_and_the_rate_limit() -> None:
    load = _crest()
    limited = PowertrainLimits(1.0 / 1140.0, 0.6, 0.15, 1000.0)
    free = PowertrainLimits(1.0 / 1140.0, 0.6, 0.15)
    floors = [peak_error_floor(load, DT, limited, d).peak_error_mps for d in (0.1, 0.2, 0.3, 0.4)]
    assert floors == sorted(floors) and floors[0] < floors[-1]
    # On the slowest van the gate's rate limit, not the lag, is what the crest costs.
    assert floors[2] > 4.0 * peak_error_floor(load, DT, free, 0.3).peak_error_mps


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"gain_per_nm_kg_m": 0.0}, "gain_per_nm_kg_m"),
        ({"lag_s": -0.1}, "lag_s"),
        ({"dead_time_s": math.nan}, "dead_time_s"),
        ({"rate_limit_nm_per_s": 0.0}, "rate_limit_nm_per_s"),
        ({"torque_down_nm": -1.0}, "torque_down_nm"),
    ],
)
def test_bad_limits_name_the_field(kwargs: dict[str, float], name: str) -> None:
    base = {"gain_per_nm_kg_m": 1e-3, "lag_s": 0.3, "dead_time_s": 0.05}
    with pytest.raises(ValueError, match=name):
        PowertrainLimits(**{**base, **kwargs})


def test_bad_arguments_name_the_argument() -> None:
    car = PowertrainLimits(1e-3, 0.3, 0.05)
    with pytest.raises(ValueError, match="load_change_mps2"):
        peak_error_floor([0.0, math.nan, 1.0], DT, car, 0.2)
    with pytest.raises(ValueError, match="load_change_mps2"):
        peak_error_floor([0.0], DT, car, 0.2)
    with pytest.raises(ValueError, match="dt_s"):
        peak_error_floor([0.0, 1.0], 0.0, car, 0.2)
    with pytest.raises(ValueError, match="detect_s"):
        peak_error_floor([0.0, 1.0], DT, car, -0.1)
