"""The vehicle model's powertrain dead time and the ECU's grade ramps (host tests, no bus)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sim.ecu import DriverEvent, DriverScript, VehicleEcu, script_from_dict
from sim.vehicle_model import LongitudinalVehicle, VehicleParams

STEP_NM = 1000.0


def _advance_without_dead_time(
    vehicle: LongitudinalVehicle, dt_s: float, request_nm: float, substeps: int = 4
) -> None:
    """The integration as it was before the dead time existed (the bit-identity reference)."""
    p = vehicle.params
    target = min(max(request_nm, p.torque_min_nm), p.torque_max_nm)
    h = dt_s / substeps
    for _ in range(substeps):
        if p.torque_lag_s > 0.0:
            vehicle.torque_nm += (target - vehicle.torque_nm) * (
                1.0 - math.exp(-h / p.torque_lag_s)
            )
        else:
            vehicle.torque_nm = target
        force = vehicle.torque_nm / p.wheel_radius_m - p.resistance_n(vehicle.speed_mps)
        if vehicle.speed_mps <= 0.0 and force < 0.0:
            force = 0.0
        vehicle.speed_mps = max(0.0, vehicle.speed_mps + h * force / p.mass_kg)
        vehicle.distance_m += h * vehicle.speed_mps


def _requests(n: int) -> list[float]:
    """A deterministic request sequence with steps, ramps, braking and clipping, N·m."""
    out = []
    for k in range(n):
        phase = k % 300
        if phase < 60:
            out.append(1500.0)
        elif phase < 120:
            out.append(-2500.0 + 10.0 * (phase - 60))
        elif phase < 150:
            out.append(9000.0)  # clipped at torque_max_nm
        else:
            out.append(300.0 * math.sin(0.05 * k))
    return out


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize("value", [-0.01, 0.51, math.nan, math.inf, -math.inf])
def test_dead_time_outside_0_to_half_a_second_is_rejected_by_name(value: float) -> None:
    with pytest.raises(ValueError, match="dead_time_s"):
        VehicleParams(dead_time_s=value)


def test_dead_time_bounds_are_accepted_and_default_is_zero() -> None:
    assert VehicleParams().dead_time_s == 0.0
    assert VehicleParams(dead_time_s=0.5).dead_time_s == 0.5
    assert VehicleParams(dead_time_s=0.0).dead_time_s == 0.0


# ---------------------------------------------------------------- dead time 0: unchanged
@pytest.mark.parametrize("lag_s", [0.3, 0.0])
@pytest.mark.parametrize("substeps", [4, 1])
def test_zero_dead_time_is_bit_identical_to_the_model_without_it(
    lag_s: float, substeps: int
) -> None:
    params = VehicleParams(torque_lag_s=lag_s)
    new, old = LongitudinalVehicle(params, 10.0), LongitudinalVehicle(params, 10.0)
    for k, request in enumerate(_requests(900)):
        if k == 450:  # parameters changing mid-run (a hill), as the ECU does
            new.params = old.params = params.on_grade(5.0).with_load(400.0)
        new.advance(0.01, request, substeps)
        _advance_without_dead_time(old, 0.01, request, substeps)
        assert (new.speed_mps, new.torque_nm, new.distance_m) == (
            old.speed_mps,
            old.torque_nm,
            old.distance_m,
        )


# ---------------------------------------------------------------- dead time > 0
def _step_response(
    dead_s: float, lag_s: float, dt_s: float, n: int, substeps: int = 4
) -> list[float]:
    """Applied torque after each of ``n`` steps of a 1000 N·m step request from 0, N·m."""
    vehicle = LongitudinalVehicle(VehicleParams(dead_time_s=dead_s, torque_lag_s=lag_s), 15.0)
    torques = []
    for _ in range(n):
        vehicle.advance(dt_s, STEP_NM, substeps)
        torques.append(vehicle.torque_nm)
    return torques


def _first_order(t_s: float, effective_dead_s: float, lag_s: float) -> float:
    if t_s <= effective_dead_s:
        return 0.0
    return STEP_NM * (1.0 - math.exp(-(t_s - effective_dead_s) / lag_s))


def test_a_step_shows_no_torque_for_the_dead_time_then_the_first_order_lag() -> None:
    dt, dead, lag = 0.01, 0.05, 0.3
    torques = _step_response(dead, lag, dt, 100)
    assert torques[:5] == [0.0] * 5  # steps ending at 0.01 … 0.05 s: nothing yet
    assert torques[5] > 0.0
    for k, torque in enumerate(torques):
        assert torque == pytest.approx(_first_order((k + 1) * dt, dead, lag), rel=1e-9, abs=1e-9)


def test_the_dead_time_shifts_the_response_of_the_undelayed_model_exactly() -> None:
    dt, dead, lag = 0.01, 0.12, 0.25
    delayed = _step_response(dead, lag, dt, 80)
    undelayed = _step_response(0.0, lag, dt, 80)
    shift = round(dead / dt)
    assert delayed[:shift] == [0.0] * shift
    assert delayed[shift:] == pytest.approx(undelayed[: 80 - shift], rel=1e-12)


@pytest.mark.parametrize(
    ("dt_s", "substeps", "effective_s"),
    [
        (0.03, 4, 0.0525),  # sub-steps of 7.5 ms: 0.05 s rounds up to 7 of them
        (0.03, 1, 0.06),  # whole steps of 30 ms: 0.05 s rounds up to 2 of them
        (0.02, 3, 0.02 / 3 * 8),  # 0.05 s rounds up to 8 sub-steps of 6.67 ms
    ],
)
def test_a_step_that_does_not_divide_the_dead_time_rounds_it_up_to_a_substep(
    dt_s: float, substeps: int, effective_s: float
) -> None:
    lag = 0.2
    torques = _step_response(0.05, lag, dt_s, 40, substeps)
    for k, torque in enumerate(torques):
        expected = _first_order((k + 1) * dt_s, effective_s, lag)
        assert torque == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_with_no_lag_the_applied_torque_is_the_request_dead_time_ago() -> None:
    dt, dead = 0.01, 0.05
    vehicle = LongitudinalVehicle(VehicleParams(dead_time_s=dead, torque_lag_s=0.0), 20.0)
    requests = [10.0 * k for k in range(200)]
    for k, request in enumerate(requests):
        vehicle.advance(dt, request)
        expected = requests[k - 5] if k >= 5 else 0.0  # the one given 5 steps (0.05 s) earlier
        assert vehicle.torque_nm == expected


def test_before_any_request_is_old_enough_the_powertrain_holds_its_torque() -> None:
    vehicle = LongitudinalVehicle(VehicleParams(dead_time_s=0.1, torque_lag_s=0.2), 20.0)
    vehicle.torque_nm = 400.0  # e.g. a run started in steady state
    for _ in range(10):  # 0.1 s
        vehicle.advance(0.01, -2000.0)
        assert vehicle.torque_nm == 400.0
    vehicle.advance(0.01, -2000.0)
    assert vehicle.torque_nm < 400.0


def test_the_delayed_request_is_clipped_to_the_vehicle_limits_when_it_acts() -> None:
    params = VehicleParams(dead_time_s=0.02, torque_lag_s=0.0)
    vehicle = LongitudinalVehicle(params, 20.0)
    for _ in range(3):
        vehicle.advance(0.01, 1e6)
    assert vehicle.torque_nm == params.torque_max_nm
    for _ in range(3):
        vehicle.advance(0.01, -1e6)
    assert vehicle.torque_nm == params.torque_min_nm


def test_the_delay_line_stays_as_short_as_the_dead_time_needs() -> None:
    vehicle = LongitudinalVehicle(VehicleParams(dead_time_s=0.15), 20.0)
    for request in _requests(2000):
        vehicle.advance(0.01, request)
    assert len(vehicle._requests) <= round(0.15 / 0.01) + 2


def test_dead_time_delays_the_speed_response_by_about_the_dead_time() -> None:
    def speed_after(dead_s: float, n: int) -> float:
        vehicle = LongitudinalVehicle(VehicleParams(dead_time_s=dead_s), 15.0)
        for _ in range(n):
            vehicle.advance(0.01, 1500.0)
        return vehicle.speed_mps

    # 1500 N·m on 1500 kg at 0.31 m: at most ≈ 3.2 m/s², so 0.1 s late costs < 0.35 m/s
    for n in (50, 500):
        late = speed_after(0.0, n) - speed_after(0.1, n)
        assert 0.0 < late < 0.35


# ---------------------------------------------------------------- grade ramps (ECU)
@pytest.mark.parametrize("ramp", [-1.0, math.nan, math.inf])
def test_a_negative_or_non_finite_grade_ramp_is_rejected_by_name(ramp: float) -> None:
    with pytest.raises(ValueError, match="grade_ramp_s"):
        DriverEvent(1.0, grade_percent=5.0, grade_ramp_s=ramp)


def test_a_grade_ramp_needs_a_target_grade() -> None:
    with pytest.raises(ValueError, match="grade_ramp_s.*grade_percent"):
        DriverEvent(1.0, grade_ramp_s=3.0)


def _grades(
    script: DriverScript, duration_s: float, dt_s: float = 0.01
) -> list[tuple[float, float]]:
    """(time at the start of each step, the grade % the step was integrated on)."""
    ecu = VehicleEcu(script)
    out = []
    for _ in range(round(duration_s / dt_s)):
        start = ecu.time_s
        ecu.advance(dt_s)
        out.append((start, 100.0 * math.tan(ecu.vehicle.params.grade_rad)))
    return out


def test_a_grade_ramp_moves_linearly_from_the_current_grade_to_the_target() -> None:
    script = DriverScript(
        initial_speed_mps=15.0,
        events=(
            DriverEvent(0.5, grade_percent=2.0),  # a step, as before
            DriverEvent(1.0, grade_percent=6.0, grade_ramp_s=4.0),
        ),
    )
    for t, grade in _grades(script, 7.0):
        if t < 0.5 - 1e-9:
            expected = 0.0
        elif t < 1.0 - 1e-9:
            expected = 2.0
        else:
            expected = 2.0 + 4.0 * min((t - 1.0) / 4.0, 1.0)
        assert grade == pytest.approx(expected, abs=1e-9), t


def test_a_ramp_interrupted_by_another_starts_from_the_grade_reached() -> None:
    script = DriverScript(
        initial_speed_mps=15.0,
        events=(
            DriverEvent(1.0, grade_percent=8.0, grade_ramp_s=4.0),
            DriverEvent(3.0, grade_percent=-4.0, grade_ramp_s=2.0),  # at 4 % when it starts
        ),
    )
    grades = dict(_grades(script, 6.0))
    at = {round(t, 6): g for t, g in grades.items()}
    assert at[2.0] == pytest.approx(2.0, abs=1e-9)
    assert at[3.0] == pytest.approx(4.0, abs=1e-9)
    assert at[4.0] == pytest.approx(0.0, abs=1e-9)
    assert at[5.5] == pytest.approx(-4.0, abs=1e-9)


def test_a_step_during_a_ramp_ends_the_ramp_and_zero_ramp_is_a_step() -> None:
    script = DriverScript(
        initial_speed_mps=15.0,
        events=(
            DriverEvent(1.0, grade_percent=8.0, grade_ramp_s=4.0),
            DriverEvent(2.0, grade_percent=-3.0, grade_ramp_s=0.0),
        ),
    )
    at = {round(t, 6): g for t, g in _grades(script, 4.0)}
    assert at[1.99] == pytest.approx(2.0 * 0.99, abs=1e-9)
    assert at[2.0] == pytest.approx(-3.0, abs=1e-9)
    assert at[3.5] == pytest.approx(-3.0, abs=1e-9)


def test_a_grade_ramp_keeps_a_load_change_and_the_truth_reports_it() -> None:
    script = DriverScript(
        initial_speed_mps=15.0,
        events=(
            DriverEvent(0.5, grade_percent=5.0, grade_ramp_s=2.0),
            DriverEvent(1.0, extra_load_kg=300.0),
        ),
    )
    ecu = VehicleEcu(script)
    for _ in range(300):  # the ramp ends at 2.5 s
        ecu.advance(0.01)
    truth = ecu.truth()
    assert truth["mass_kg"] == script.vehicle.mass_kg + 300.0
    assert truth["grade_percent"] == pytest.approx(5.0, abs=1e-9)


def test_a_ramped_hill_slows_the_hand_driven_car_less_abruptly_than_a_step() -> None:
    def min_accel(ramp_s: float) -> float:
        script = DriverScript(
            initial_speed_mps=15.0,
            events=(
                DriverEvent(0.0, driver_speed_mps=15.0),
                DriverEvent(2.0, grade_percent=7.0, grade_ramp_s=ramp_s),
            ),
        )
        ecu = VehicleEcu(script, seed=1)
        speeds = []
        for _ in range(600):
            ecu.advance(0.01)
            speeds.append(ecu.vehicle.speed_mps)
        return min((b - a) / 0.01 for a, b in itertools.pairwise(speeds))

    assert min_accel(4.0) > min_accel(0.0)


def test_scripts_from_toml_take_the_grade_ramp() -> None:
    script = script_from_dict({"event": [{"time_s": 2.0, "grade_percent": 4.0, "grade_ramp_s": 3}]})
    assert script.events[0].grade_ramp_s == 3
    with pytest.raises(ValueError, match="grade_ramp_s"):
        script_from_dict({"event": [{"time_s": 2.0, "grade_percent": 4.0, "grade_ramp_s": -3}]})


@pytest.mark.parametrize(
    ("document", "says"),
    [
        ({"initial_speed_mps": float("nan")}, "initial_speed_mps: must be a finite number"),
        ({"initial_speed_mps": "10"}, "initial_speed_mps: must be a finite number, got '10'"),
        ({"initial_speed_mps": True}, "initial_speed_mps: must be a finite number"),
        ({"press_s": -1}, "press_s: must be >= 0"),
        ({"evnt": [{"time_s": 1}]}, "unknown keys ['evnt']"),
        ({"event": [{"time_s": float("nan")}]}, "event 1 (time_s nan): time_s: must be a finite"),
        ({"event": [{"time_s": "1"}]}, "time_s: must be a finite number, got '1'"),
        ({"event": [{"time_s": 1, "engage": "yes"}]}, "engage: must be true or false"),
        ({"event": [{"time_s": 1, "set_speed_mps": "fast"}]}, "set_speed_mps: must be a finite"),
        ({"event": [{"time_s": 1, "set_speed_mps": float("nan")}]}, "set_speed_mps: must be a"),
        ({"event": [{"time_s": 1, "brake_s": float("nan")}]}, "brake_s: must be a finite"),
        ({"event": [{"time_s": 1, "extra_load_kg": -1e9}]}, "would leave the 1500 kg vehicle"),
        ({"event": {"time_s": 1}}, "event: write each event as [[event]]"),
        ({"initial_speed_mps": 10**400}, "initial_speed_mps: must be a finite number"),
        ({"event": [{"time_s": 1, "speed": 3}]}, "event 1: "),
        ({"event": [1.0]}, "event 1: must be a table"),
        ({"vehicle": {"mass_kg": "heavy"}}, "vehicle: mass_kg: must be a number, got 'heavy'"),
    ],
)
def test_a_driver_script_refuses_what_it_would_have_misread(
    document: dict[str, object], says: str
) -> None:
    """A hand-typed script is checked as strictly as the daemon's configuration: before, a NaN
    time held back every later event, '10' became 10 and an unknown key was ignored."""
    with pytest.raises(ValueError) as info:
        script_from_dict(document, "s.toml")
    assert str(info.value).startswith("s.toml: invalid driver script: "), info.value
    assert says in str(info.value), info.value


def test_a_driver_script_still_takes_an_unloading_and_numpy_numbers() -> None:
    script = script_from_dict({"event": [{"time_s": 1, "extra_load_kg": -200}]})
    assert script.events[0].extra_load_kg == -200  # cargo dropped below the base mass
    assert DriverEvent(np.int64(3), set_speed_mps=np.float32(20.0)).time_s == 3
