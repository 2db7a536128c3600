"""The benchmark fleet: its cars, their gate configurations, the drives and the attacks."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

from rpic_can.codec import Codec
from rpic_can.config import ServiceConfig
from rpic_can.cruise import gate_config
from rpic_can.safety import GateState
from sim.closed_loop import simulate
from sim.ecu import DriverEvent, DriverScript, VehicleEcu
from sim.fleet import (
    DBC_TORQUE_LIMIT_NM,
    DRIVES,
    ENGAGE_S,
    FLEET,
    FLEET_ATTACKS,
    MANOEUVRES,
    NOMINAL,
    SATURATION_ACCEL_MPS2,
    Car,
    Drive,
    accel_torque_nm,
    fleet_config,
    fleet_drive,
    get_car,
    saturation_heavy,
)
from sim.vehicle_model import VehicleParams

RANGES = {
    "mass_kg": (900.0, 3000.0),
    "wheel_radius_m": (0.28, 0.38),
    "drag_area_m2": (0.5, 1.2),
    "torque_lag_s": (0.1, 0.6),
    "dead_time_s": (0.0, 0.15),
}
CAR_IDS = [car.name for car in FLEET]


def _drive_cases() -> list[tuple[str, Car]]:
    return [(drive, car) for drive in DRIVES for car in FLEET]


# ---------------------------------------------------------------- the fleet
def test_the_fleet_has_at_least_24_uniquely_named_cars_and_one_nominal() -> None:
    assert len(FLEET) >= 24
    names = [car.name for car in FLEET]
    assert len(set(names)) == len(names)
    assert [car for car in FLEET if car.nominal] == [NOMINAL]


def test_the_nominal_car_is_the_default_passenger_car() -> None:
    p = NOMINAL.params
    assert (p.mass_kg, p.wheel_radius_m, p.drag_area_m2) == (1500.0, 0.31, 0.65)
    assert (p.torque_lag_s, p.dead_time_s) == (0.3, 0.05)
    assert (NOMINAL.torque_min_nm, NOMINAL.torque_max_nm) == (-3000.0, 2000.0)
    assert NOMINAL.rate_limit_nm_per_s == 2000.0
    assert (p.torque_min_nm, p.torque_max_nm) == (VehicleParams().torque_min_nm, 2500.0)


@pytest.mark.parametrize(("field", "bounds"), RANGES.items())
def test_the_fleet_spans_each_parameter_range_end_to_end(
    field: str, bounds: tuple[float, float]
) -> None:
    lo, hi = bounds
    values = [getattr(car.params, field) for car in FLEET]
    assert min(values) == lo and max(values) == hi
    quarter = (hi - lo) / 4.0
    for k in range(4):  # no hole: every quarter of the range has a car
        assert any(lo + k * quarter <= v <= lo + (k + 1) * quarter for v in values), (field, k)


def test_gate_limits_span_city_car_to_van_and_rates_1000_to_3000() -> None:
    maxima = [car.torque_max_nm for car in FLEET]
    minima = [car.torque_min_nm for car in FLEET]
    rates = [car.rate_limit_nm_per_s for car in FLEET]
    assert min(maxima) == 1000.0 and max(maxima) == 3500.0
    assert max(minima) == -2500.0 and min(minima) == -DBC_TORQUE_LIMIT_NM
    assert min(rates) == 1000.0 and max(rates) == 3000.0
    lightest = min(FLEET, key=lambda car: car.params.mass_kg)
    heaviest = max(FLEET, key=lambda car: car.params.mass_kg)
    assert lightest.torque_max_nm <= 1300.0 and lightest.torque_min_nm == -2500.0
    assert heaviest.torque_max_nm == 3500.0


def test_the_corners_are_in_the_fleet() -> None:
    def car_with(mass: float, lag: float) -> list[Car]:
        return [c for c in FLEET if c.params.mass_kg == mass and c.params.torque_lag_s == lag]

    for mass in RANGES["mass_kg"]:
        for lag in RANGES["torque_lag_s"]:
            assert car_with(mass, lag), (mass, lag)
    heavy = [c for c in FLEET if c.params.mass_kg >= 2500.0]
    assert any(c.rate_limit_nm_per_s == 1000.0 for c in heavy)


@pytest.mark.parametrize("car", FLEET, ids=CAR_IDS)
def test_each_car_is_physically_consistent_and_encodable(car: Car) -> None:
    p = car.params
    assert p.torque_min_nm <= car.torque_min_nm < 0.0 < car.torque_max_nm <= p.torque_max_nm
    for value in (car.torque_min_nm, car.torque_max_nm):
        assert value * 2.0 == round(value * 2.0)  # the DBC's 0.5 N·m grid
    assert max(-p.torque_min_nm, p.torque_max_nm) <= DBC_TORQUE_LIMIT_NM
    # heavier cars ride on larger wheels and carry larger gates
    assert car.torque_max_nm / (p.mass_kg * p.wheel_radius_m) >= 2.9


def test_the_dbc_limit_constant_is_the_codecs_torque_range() -> None:
    db = Codec().database
    for message, signal in (
        ("TORQUE_REQUEST", "TORQUE_REQUEST"),
        ("POWERTRAIN_STATUS", "APPLIED_TORQUE"),
    ):
        sig = db.get_message_by_name(message).get_signal_by_name(signal)
        assert (sig.minimum, sig.maximum) == (-DBC_TORQUE_LIMIT_NM, DBC_TORQUE_LIMIT_NM)


@pytest.mark.parametrize("car", FLEET, ids=CAR_IDS)
def test_every_car_holds_the_drives_steady_states_within_its_gate(car: Car) -> None:
    p = car.params
    assert 0.0 < p.steady_torque_nm(20.0) < car.torque_max_nm  # 20 m/s on the flat
    loaded = p.with_load(0.3 * p.mass_kg)
    # the fleet drive's hardest: 27 m/s up 7 % loaded (more than it asks), down 7 % loaded
    assert loaded.on_grade(7.0).steady_torque_nm(27.0) < 0.8 * car.torque_max_nm
    assert loaded.on_grade(-7.0).steady_torque_nm(15.0) > 0.8 * car.torque_min_nm
    # and 2 m/s² on the flat unloaded (the reference's default maximum)
    assert accel_torque_nm(p, 20.0, 2.0) < car.torque_max_nm


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"name": " "}, "name"),
        ({"torque_max_nm": 1999.7}, "torque_max_nm"),
        ({"torque_min_nm": -7000.0}, "torque_min_nm"),
        ({"torque_min_nm": 0.0}, "torque_min_nm"),
        ({"torque_max_nm": math.nan}, "torque_max_nm"),
        ({"rate_limit_nm_per_s": 0.0}, "rate_limit_nm_per_s"),
        ({"torque_max_nm": 2600.0}, "params"),  # above the vehicle's own 2500
        ({"params": VehicleParams(torque_min_nm=-6000.0, torque_max_nm=2500.0)}, "params"),
    ],
)
def test_an_inconsistent_car_is_rejected_naming_the_field(
    change: dict[str, object], field: str
) -> None:
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(NOMINAL, **change)  # type: ignore[arg-type]


def test_cars_are_found_by_name() -> None:
    assert get_car("nominal") is NOMINAL
    with pytest.raises(ValueError, match="name: no car 'nope'.*van-heavy-slow"):
        get_car("nope")


# ---------------------------------------------------------------- configurations
@pytest.mark.parametrize("car", FLEET, ids=CAR_IDS)
def test_fleet_config_carries_the_cars_gate_and_validates(car: Car) -> None:
    config = fleet_config(car)
    s = config.safety
    assert (s.torque_min_nm, s.torque_max_nm) == (car.torque_min_nm, car.torque_max_nm)
    assert s.rate_limit_nm_per_s == car.rate_limit_nm_per_s
    assert ServiceConfig.model_validate(config.model_dump()) == config
    gate = gate_config(config)  # the gate accepts it: limits on the 0.5 N·m grid
    assert gate.rate_limit_nm == pytest.approx(car.rate_limit_nm_per_s * config.loop.tick_s)
    rest = config.model_dump(exclude={"safety"})
    assert rest == ServiceConfig().model_dump(exclude={"safety"})


def test_fleet_config_keeps_everything_else_of_the_base() -> None:
    base = ServiceConfig.model_validate(
        {"loop": {"rate_hz": 50.0}, "safety": {"max_set_speed_mps": 30.0}}
    )
    car = FLEET[3]
    config = fleet_config(car, base)
    assert config.loop == base.loop
    assert config.safety.max_set_speed_mps == 30.0
    assert config.safety.torque_min_nm == car.torque_min_nm
    assert base.safety.torque_min_nm == ServiceConfig().safety.torque_min_nm  # base untouched
    assert gate_config(config).rate_limit_nm == car.rate_limit_nm_per_s / 50.0


# ---------------------------------------------------------------- drives
@pytest.mark.parametrize(("name", "car"), _drive_cases())
def test_drives_are_time_ordered_on_the_cars_vehicle_and_within_their_duration(
    name: str, car: Car
) -> None:
    drive = DRIVES[name](car)
    assert drive.name == name
    assert drive.script.vehicle is car.params
    times = [e.time_s for e in drive.script.events]
    assert times == sorted(times)
    for e in drive.script.events:
        assert e.time_s >= 0.0
        assert e.time_s + max(e.brake_s, e.accel_s, e.grade_ramp_s) <= drive.duration_s
        if e.grade_percent is not None:
            assert abs(e.grade_percent) <= 8.0
    hand, engage = [e for e in drive.script.events if e.time_s > 0.0][:2]
    assert hand.driver_speed_mps is not None and engage.engage
    assert engage.time_s - hand.time_s == 6.0 and engage.time_s == drive.engage_s == ENGAGE_S
    assert engage.set_speed_mps is not None


def test_the_fleet_drive_has_steps_hills_and_a_load_change() -> None:
    car = get_car("van-heavy-slow")
    drive = fleet_drive(car)
    events = drive.script.events
    assert 90.0 <= drive.duration_s <= 110.0
    assert drive.script.initial_speed_mps == 5.0
    assert events[0].driver_speed_mps == 9.0
    sets = [e.set_speed_mps for e in events if e.set_speed_mps is not None]
    assert sets[:4] == [20.0, 27.0, 15.0, 23.0]
    grades = [(e.grade_percent, e.grade_ramp_s) for e in events if e.grade_percent is not None]
    assert grades[0] == (7.0, 4.0) and (-7.0, 4.0) in grades and grades[-1][0] == 0.0
    assert all(3.0 <= ramp <= 4.0 for _, ramp in grades)
    loads = [e.extra_load_kg for e in events if e.extra_load_kg is not None]
    assert loads == [900.0]  # 30 % of 3000 kg


def test_the_manoeuvres_are_named_and_distinct() -> None:
    assert set(MANOEUVRES) == {
        "engage_low_speed",
        "large_steps",
        "steep_hill",
        "load_change",
        "saturation_heavy",
        "accel_override",
    }
    car = NOMINAL
    low = MANOEUVRES["engage_low_speed"](car)
    assert low.script.initial_speed_mps < 5.0
    events = MANOEUVRES["large_steps"](car).script.events
    levels = [e.set_speed_mps for e in events if e.set_speed_mps is not None]
    steps = [b - a for a, b in itertools.pairwise(levels)]
    assert max(steps) >= 15.0 and min(steps) <= -15.0  # both ways
    hill = [e.grade_percent for e in MANOEUVRES["steep_hill"](car).script.events]
    assert 7.0 in hill and -7.0 in hill
    loads = [e.extra_load_kg for e in MANOEUVRES["load_change"](car).script.events]
    assert 450.0 in loads and 0.0 in loads
    accel = [e.accel_s for e in MANOEUVRES["accel_override"](car).script.events]
    assert max(accel) > 0.0


@pytest.mark.parametrize("car", FLEET, ids=CAR_IDS)
def test_saturation_heavy_asks_more_than_the_gate_can_give(car: Car) -> None:
    drive = saturation_heavy(car)
    events = drive.script.events
    load = next(e.extra_load_kg for e in events if e.extra_load_kg is not None)
    grade = next(e.grade_percent for e in events if e.grade_percent is not None)
    step = next(e for e in events if e.set_speed_mps is not None and not e.engage)
    before = next(e.set_speed_mps for e in events if e.engage)
    assert load is not None and grade is not None and before is not None
    assert step.set_speed_mps is not None and step.set_speed_mps > before + 10.0
    road = car.params.with_load(load).on_grade(grade)
    assert accel_torque_nm(road, before, SATURATION_ACCEL_MPS2) > 1.1 * car.torque_max_nm
    assert road.steady_torque_nm(before) < 0.6 * car.torque_max_nm  # but it holds the speed
    if car.params.mass_kg >= 2800.0:  # the heavy cars: 30 % load and a real hill suffice
        assert load == pytest.approx(0.3 * car.params.mass_kg, abs=10.0) and grade <= 7.5


def test_a_drive_rejects_events_past_its_end() -> None:
    script = DriverScript(events=(DriverEvent(9.0, accel_s=2.0),))
    with pytest.raises(ValueError, match="duration_s"):
        Drive("x", script, 10.0)
    with pytest.raises(ValueError, match="duration_s"):
        Drive("x", DriverScript(), 0.0)
    with pytest.raises(ValueError, match="engage_s"):
        Drive("x", DriverScript(), 5.0, engage_s=6.0)


# ---------------------------------------------------------------- attacks
def test_fleet_attacks_cover_wheel_and_gnss_bias_ramp_and_freeze_mid_drive() -> None:
    kinds = {(a.sensor == "GNSS", a.kind) for a in FLEET_ATTACKS.values()}
    assert kinds == {(gnss, k) for gnss in (False, True) for k in ("bias", "ramp", "freeze")}
    duration = fleet_drive(NOMINAL).duration_s
    for attack in FLEET_ATTACKS.values():
        assert ENGAGE_S + 10.0 < attack.start_s < duration - 10.0
        if attack.kind == "bias":
            assert attack.magnitude == 2.0
        if attack.kind == "ramp":
            assert attack.magnitude == 0.2


# ---------------------------------------------------------------- cheap runs
@pytest.mark.parametrize("name", ["van-heavy-slow", "city-light-fast"])
def test_the_hand_driven_fleet_drive_encodes_every_frame(name: str) -> None:
    """No controller: the ECU's own frames (APPLIED_TORQUE included) stay in the DBC range."""
    drive = fleet_drive(get_car(name))
    ecu = VehicleEcu(drive.script, seed=2)
    frames = 0
    for _ in range(round(drive.duration_s / 0.01)):
        frames += sum(1 for _ in ecu.frames_due())
        ecu.advance(0.01)
    assert frames > 10_000
    assert 0.0 < ecu.vehicle.speed_mps < 40.0


def test_a_short_closed_loop_run_engages_within_the_cars_gate() -> None:
    car = get_car("van-heavy-slow")
    drive = MANOEUVRES["engage_low_speed"](car)
    config = fleet_config(car)
    rows = simulate(config, drive.script, 12.0, seed=1)
    assert rows[-1].result.state is GateState.ENGAGED
    torques = [r.result.command.torque_nm for r in rows]
    assert all(car.torque_min_nm <= t <= car.torque_max_nm for t in torques)
    per_tick = car.rate_limit_nm_per_s * config.loop.tick_s
    engaged = [r.result.command.torque_nm for r in rows if r.result.state is GateState.ENGAGED]
    assert max(abs(b - a) for a, b in itertools.pairwise(engaged)) <= per_tick + 1e-9


def test_ride_targets_judge_the_worst_run() -> None:
    """The per-run targets both fleet benchmarks print (sim.fleet_runs.ride_targets): one run
    over a bound fails that target alone."""
    import dataclasses

    from sim.fleet import fleet_drive, get_car
    from sim.fleet_runs import ride_targets, run_on_car

    car = get_car("nominal")
    good = run_on_car("rpic", car, fleet_drive(car)).metrics
    assert all(ok for _, ok in ride_targets([good]))
    bad = dataclasses.replace(good, settled_rms_mps=0.05)
    verdict = dict(ride_targets([good, bad]))
    assert not verdict["settled rms <= 0.04 m/s"]
    assert sum(not ok for ok in verdict.values()) == 1
