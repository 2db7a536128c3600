"""A fleet of simulated cars and the drives to benchmark cruise controllers on (no controller).

:data:`FLEET` is an explicit, deterministic table of cars from a 900 kg city car to a 3000 kg
van: each a :class:`Car` with its vehicle (:class:`~sim.vehicle_model.VehicleParams`, the plant
the controller does not know) and its installation's command-gate limits (torque range and rate
limit, what :func:`fleet_config` writes into a :class:`~rpic_can.config.ServiceConfig`). Exactly
one car is ``nominal`` (the default passenger car the controller is tuned on).

Drives are functions of a car returning a :class:`Drive` (a :class:`~sim.ecu.DriverScript` on
that car's vehicle and its duration): :func:`fleet_drive`, the ~100 s benchmark drive, and the
named manoeuvres in :data:`MANOEUVRES`. Every drive starts the same way: 5 m/s, the driver drives
by hand to 9 m/s for 6 s (the controller identifies the car from that), then engages at
:data:`ENGAGE_S`. :data:`FLEET_ATTACKS` are named sensor attacks starting mid-drive.

Torque limits stay inside the DBC: TORQUE_REQUEST and APPLIED_TORQUE are ±5000 N·m signals
(:data:`DBC_TORQUE_LIMIT_NM`); a gate or a vehicle beyond that could not be encoded on the bus,
so the largest van brakes with −5000 N·m rather than a real van's ≈ −7000 N·m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

from rpic_can.config import SafetyConfig, ServiceConfig
from sim.ecu import DriverEvent, DriverScript, SensorAttack
from sim.vehicle_model import VehicleParams

__all__ = [
    "DBC_TORQUE_LIMIT_NM",
    "DRIVES",
    "ENGAGE_S",
    "FLEET",
    "FLEET_ATTACKS",
    "MANOEUVRES",
    "NOMINAL",
    "TORQUE_RESOLUTION_NM",
    "Car",
    "Drive",
    "accel_override",
    "accel_torque_nm",
    "engage_low_speed",
    "fleet_config",
    "fleet_drive",
    "get_car",
    "large_steps",
    "load_change",
    "saturation_heavy",
    "steep_hill",
]

DBC_TORQUE_LIMIT_NM = 5000.0
"""|TORQUE_REQUEST| and |APPLIED_TORQUE| the DBC can carry, N·m (both signals ±5000)."""
TORQUE_RESOLUTION_NM = 0.5
"""The DBC's torque grid, N·m: gate limits must be multiples of it."""

HAND_START_S = 0.5
"""When the driver starts driving by hand towards :data:`HAND_SPEED_MPS`, s."""
HAND_SPEED_MPS = 9.0
"""The speed the driver drives to by hand before engaging, m/s."""
IDENTIFY_S = 6.0
"""How long the driver drives by hand before engaging, s (the controller's identification)."""
ENGAGE_S = HAND_START_S + IDENTIFY_S
"""When every drive engages, s since its start."""
LOAD_FRACTION = 0.3
"""Extra load of the load changes, as a fraction of the car's mass."""
ATTACK_START_S = 50.0
"""When the :data:`FLEET_ATTACKS` start, s (mid :func:`fleet_drive`, at a steady 23 m/s)."""

_VEHICLE_MAX_FACTOR = 1.25  # the powertrain's own drive limit over the gate's
_VEHICLE_MIN_FACTOR = 4.0 / 3.0  # the brakes' own limit over the gate's


def _on_grid(value: float, step: float = TORQUE_RESOLUTION_NM) -> bool:
    return abs(value / step - round(value / step)) <= 1e-9


@dataclass(frozen=True)
class Car:
    """One car of the fleet: the vehicle and its installation's command-gate limits.

    Attributes:
        name: unique, e.g. ``"van-heavy-slow"``.
        params: the vehicle (mass, wheel radius, drag, powertrain lag and dead time, and its own
            torque limits, which contain the gate's).
        torque_min_nm: the gate's lowest request, N·m (< 0, on the 0.5 N·m grid).
        torque_max_nm: the gate's highest request, N·m (> 0, on the 0.5 N·m grid).
        rate_limit_nm_per_s: the gate's rate limit, N·m/s (> 0).
        nominal: the default passenger car (exactly one in :data:`FLEET`).

    Raises:
        ValueError: naming the field: an empty name, a limit off the grid, outside the DBC's
            ±5000 N·m, outside the vehicle's own limits, or a non-positive rate limit.
    """

    name: str
    params: VehicleParams
    torque_min_nm: float
    torque_max_nm: float
    rate_limit_nm_per_s: float
    nominal: bool = False

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ValueError("name: must not be empty")
        for field in ("torque_min_nm", "torque_max_nm", "rate_limit_nm_per_s"):
            value = getattr(self, field)
            if not math.isfinite(value):
                raise ValueError(f"{field}: must be finite, got {value} (car {self.name!r})")
        for field in ("torque_min_nm", "torque_max_nm"):
            value = getattr(self, field)
            if not _on_grid(value):
                raise ValueError(
                    f"{field}: {value} N·m is not on the {TORQUE_RESOLUTION_NM} N·m grid "
                    f"(car {self.name!r})"
                )
            if abs(value) > DBC_TORQUE_LIMIT_NM:
                raise ValueError(
                    f"{field}: {value} N·m is outside the DBC's ±{DBC_TORQUE_LIMIT_NM:g} N·m "
                    f"TORQUE_REQUEST range (car {self.name!r})"
                )
        if not self.torque_min_nm < 0.0 < self.torque_max_nm:
            raise ValueError(
                f"torque_min_nm, torque_max_nm: need min < 0 < max, got {self.torque_min_nm}, "
                f"{self.torque_max_nm} (car {self.name!r})"
            )
        if self.rate_limit_nm_per_s <= 0.0:
            raise ValueError(
                f"rate_limit_nm_per_s: must be > 0, got {self.rate_limit_nm_per_s} "
                f"(car {self.name!r})"
            )
        p = self.params
        if p.torque_min_nm > self.torque_min_nm or p.torque_max_nm < self.torque_max_nm:
            raise ValueError(
                f"params: the vehicle's torque limits [{p.torque_min_nm}, {p.torque_max_nm}] "
                f"N·m do not contain the gate's [{self.torque_min_nm}, {self.torque_max_nm}] "
                f"(car {self.name!r})"
            )
        if max(-p.torque_min_nm, p.torque_max_nm) > DBC_TORQUE_LIMIT_NM:
            raise ValueError(
                f"params: the vehicle's torque limits [{p.torque_min_nm}, {p.torque_max_nm}] "
                f"N·m exceed the DBC's ±{DBC_TORQUE_LIMIT_NM:g} N·m APPLIED_TORQUE range "
                f"(car {self.name!r})"
            )


def _car(
    name: str,
    mass_kg: float,
    wheel_radius_m: float,
    drag_area_m2: float,
    torque_lag_s: float,
    dead_time_s: float,
    gate_min_nm: float,
    gate_max_nm: float,
    rate_limit_nm_per_s: float,
    *,
    nominal: bool = False,
) -> Car:
    """A car whose own torque limits are the gate's × 1.25 (drive) and × 4/3 (brakes),
    rounded to 50 N·m and capped at the DBC's ±5000 N·m (the nominal car gets the
    :class:`VehicleParams` defaults −4000/2500 N·m that way)."""
    vehicle_max = min(round(gate_max_nm * _VEHICLE_MAX_FACTOR / 50.0) * 50.0, DBC_TORQUE_LIMIT_NM)
    vehicle_min = max(round(gate_min_nm * _VEHICLE_MIN_FACTOR / 50.0) * 50.0, -DBC_TORQUE_LIMIT_NM)
    params = VehicleParams(
        mass_kg=mass_kg,
        wheel_radius_m=wheel_radius_m,
        drag_area_m2=drag_area_m2,
        torque_lag_s=torque_lag_s,
        dead_time_s=dead_time_s,
        torque_min_nm=vehicle_min,
        torque_max_nm=vehicle_max,
    )
    return Car(name, params, gate_min_nm, gate_max_nm, rate_limit_nm_per_s, nominal)


# name, mass kg, wheel radius m, drag area m², lag s, dead time s, gate min/max N·m, rate N·m/s
FLEET: tuple[Car, ...] = (
    _car("nominal", 1500, 0.31, 0.65, 0.30, 0.05, -3000, 2000, 2000, nominal=True),
    # the corners: lightest / heaviest × fastest / slowest powertrain
    _car("city-light-fast", 900, 0.28, 0.50, 0.10, 0.00, -2500, 1000, 3000),
    _car("city-light-slow", 900, 0.28, 0.55, 0.60, 0.15, -2500, 1100, 1500),
    _car("van-heavy-fast", 3000, 0.38, 1.20, 0.10, 0.00, -5000, 3500, 3000),
    _car("van-heavy-slow", 3000, 0.38, 1.15, 0.60, 0.15, -5000, 3500, 1000),
    # city cars
    _car("city-ev", 1000, 0.29, 0.52, 0.12, 0.00, -2500, 1200, 3000),
    _car("city-petrol", 1050, 0.29, 0.58, 0.45, 0.10, -2500, 1300, 1500),
    _car("supermini", 1150, 0.30, 0.60, 0.35, 0.08, -2500, 1300, 2000),
    _car("city-microvan", 1250, 0.29, 0.85, 0.30, 0.06, -2500, 1500, 2000),
    # compacts and saloons
    _car("compact-hatch", 1300, 0.30, 0.62, 0.25, 0.04, -3000, 1700, 2500),
    _car("compact-diesel", 1400, 0.31, 0.64, 0.50, 0.12, -3000, 1800, 1500),
    _car("sports-coupe", 1450, 0.32, 0.55, 0.15, 0.02, -3000, 2200, 3000),
    _car("sedan-hybrid", 1550, 0.31, 0.60, 0.20, 0.03, -3000, 2000, 2500),
    _car("sedan-petrol", 1600, 0.32, 0.63, 0.40, 0.08, -3000, 2100, 2000),
    _car("sedan-slow", 1600, 0.31, 0.65, 0.60, 0.15, -3000, 2000, 1000),
    _car("estate-diesel", 1700, 0.32, 0.70, 0.45, 0.10, -3500, 2200, 1500),
    _car("sedan-ev", 1900, 0.32, 0.58, 0.10, 0.01, -3500, 2500, 3000),
    _car("luxury-sedan", 2100, 0.34, 0.68, 0.25, 0.05, -4000, 2800, 2500),
    # crossovers, SUVs, pickups
    _car("crossover", 1750, 0.33, 0.80, 0.30, 0.06, -3500, 2300, 2000),
    _car("suv-midsize", 2000, 0.34, 0.90, 0.35, 0.07, -4000, 2600, 2000),
    _car("suv-diesel", 2200, 0.35, 0.95, 0.50, 0.12, -4000, 2800, 1500),
    _car("suv-ev", 2400, 0.35, 0.85, 0.12, 0.01, -4500, 3000, 3000),
    _car("pickup", 2300, 0.36, 1.05, 0.55, 0.14, -4500, 3000, 1200),
    # people carriers and vans
    _car("minivan", 2100, 0.33, 0.95, 0.40, 0.09, -4000, 2600, 1800),
    _car("van-compact", 1800, 0.32, 1.00, 0.45, 0.10, -3500, 2300, 1500),
    _car("van-medium", 2500, 0.35, 1.10, 0.50, 0.12, -4500, 3000, 1200),
    _car("van-ev", 2700, 0.36, 1.10, 0.15, 0.02, -5000, 3300, 2500),
    _car("van-large", 2800, 0.37, 1.15, 0.40, 0.10, -5000, 3300, 1500),
)
"""The fleet, in a fixed order (nominal first, then the four corners)."""

NOMINAL: Car = next(car for car in FLEET if car.nominal)
"""The fleet's nominal car (1500 kg, 0.31 m, gate −3000/2000 N·m, 2000 N·m/s)."""


def get_car(name: str) -> Car:
    """The fleet's car called ``name``; a ValueError lists the known names otherwise."""
    for car in FLEET:
        if car.name == name:
            return car
    known = ", ".join(car.name for car in FLEET)
    raise ValueError(f"name: no car {name!r} in the fleet; known: {known}")


def fleet_config(car: Car, base: ServiceConfig | None = None) -> ServiceConfig:
    """``base`` (default ``ServiceConfig()``) with ``safety`` set to ``car``'s gate limits.

    ``safety.torque_min_nm``, ``torque_max_nm`` (N·m) and ``rate_limit_nm_per_s`` (N·m/s) take
    the car's values (already on the 0.5 N·m grid); everything else is ``base``'s.

    Raises:
        ValueError: if the resulting safety section does not validate (``model_copy`` does
            not validate, so it is checked here), naming the car.
    """
    base = base if base is not None else ServiceConfig()
    safety = base.safety.model_copy(
        update={
            "torque_min_nm": float(car.torque_min_nm),
            "torque_max_nm": float(car.torque_max_nm),
            "rate_limit_nm_per_s": float(car.rate_limit_nm_per_s),
        }
    )
    try:
        SafetyConfig.model_validate(safety.model_dump())
    except ValueError as error:
        raise ValueError(f"car: {car.name!r} gives an invalid safety section: {error}") from None
    return base.model_copy(update={"safety": safety})


def accel_torque_nm(params: VehicleParams, speed_mps: float, accel_mps2: float) -> float:
    """Wheel torque that accelerates ``params`` at ``accel_mps2`` (m/s²) at ``speed_mps``
    (m/s) on its road, N·m: ``(m a + resistance) r_w``."""
    return params.steady_torque_nm(speed_mps) + params.mass_kg * accel_mps2 * params.wheel_radius_m


@dataclass(frozen=True)
class Drive:
    """A driver script on one car and how long to run it.

    Attributes:
        name: the drive's name (``"fleet_drive"`` or a :data:`MANOEUVRES` key).
        script: the events, on the car's vehicle.
        duration_s: run length, s; every event, pedal press and grade ramp ends within it.
        engage_s: when the driver engages, s (the hand-driven identification phase ends).

    Raises:
        ValueError: naming the field: a non-positive duration, or an event past it.
    """

    name: str
    script: DriverScript
    duration_s: float
    engage_s: float = ENGAGE_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"duration_s: must be finite and > 0, got {self.duration_s}")
        if not 0.0 <= self.engage_s < self.duration_s:
            raise ValueError(
                f"engage_s: {self.engage_s} s is not within the {self.duration_s} s drive"
            )
        for event in self.script.events:
            end = event.time_s + max(event.brake_s, event.accel_s, event.grade_ramp_s)
            if event.time_s < 0.0 or end > self.duration_s:
                raise ValueError(
                    f"duration_s: the event at {event.time_s} s (ending {end} s) is not within "
                    f"the {self.duration_s} s drive {self.name!r}"
                )


def _load_kg(car: Car, fraction: float = LOAD_FRACTION) -> float:
    """``fraction`` of the car's mass, rounded to 10 kg."""
    return float(round(car.params.mass_kg * fraction / 10.0) * 10.0)


def _drive(
    name: str,
    car: Car,
    duration_s: float,
    set_speed_mps: float,
    events: tuple[DriverEvent, ...],
    *,
    initial_speed_mps: float = 5.0,
    hand_speed_mps: float = HAND_SPEED_MPS,
    before: tuple[DriverEvent, ...] = (),
) -> Drive:
    """Start at ``initial_speed_mps``, drive by hand to ``hand_speed_mps`` for
    :data:`IDENTIFY_S`, engage at :data:`ENGAGE_S` with ``set_speed_mps``, then ``events``.
    ``before``: events at or before :data:`HAND_START_S` (a load present from the start)."""
    script = DriverScript(
        initial_speed_mps=initial_speed_mps,
        vehicle=car.params,
        events=(
            *before,
            DriverEvent(HAND_START_S, driver_speed_mps=hand_speed_mps),
            DriverEvent(ENGAGE_S, engage=True, set_speed_mps=set_speed_mps),
            *events,
        ),
    )
    return Drive(name, script, duration_s)


def fleet_drive(car: Car) -> Drive:
    """The 100 s benchmark drive: set-speed steps, a hill up and down, a load change.

    Timeline (s): 0 at 5 m/s · 0.5 driver drives by hand to 9 m/s · 6.5 engage, set 20 m/s ·
    20 set 27 · 32 set 15 · 44 set 23 · 54 grade → +7 % over 4 s · 64 grade → −7 % over 4 s
    (the crest) · 74 load + 30 % of the mass (on the descent) · 80 grade → 0 % over 3 s ·
    90 set 20 · 100 end.
    """
    load = _load_kg(car)
    return _drive(
        "fleet_drive",
        car,
        100.0,
        20.0,
        (
            DriverEvent(20.0, set_speed_mps=27.0),
            DriverEvent(32.0, set_speed_mps=15.0),
            DriverEvent(44.0, set_speed_mps=23.0),
            DriverEvent(54.0, grade_percent=7.0, grade_ramp_s=4.0),
            DriverEvent(64.0, grade_percent=-7.0, grade_ramp_s=4.0),
            DriverEvent(74.0, extra_load_kg=load),
            DriverEvent(80.0, grade_percent=0.0, grade_ramp_s=3.0),
            DriverEvent(90.0, set_speed_mps=20.0),
        ),
    )


def engage_low_speed(car: Car) -> Drive:
    """Engaging slowly: 0 at 2 m/s · 0.5 by hand to 3 m/s · 6.5 engage, set 15 m/s · 30 end."""
    return _drive(
        "engage_low_speed", car, 30.0, 15.0, (), initial_speed_mps=2.0, hand_speed_mps=3.0
    )


def large_steps(car: Car) -> Drive:
    """Large set-speed steps both ways: 6.5 engage, set 12 m/s · 18 set 30 · 38 set 10 ·
    58 set 25 · 75 end (hand phase as in :func:`fleet_drive`)."""
    return _drive(
        "large_steps",
        car,
        75.0,
        12.0,
        (
            DriverEvent(18.0, set_speed_mps=30.0),
            DriverEvent(38.0, set_speed_mps=10.0),
            DriverEvent(58.0, set_speed_mps=25.0),
        ),
    )


def steep_hill(car: Car) -> Drive:
    """A steep hill at 20 m/s: 6.5 engage, set 20 · 18 grade → +7 % over 4 s · 33 → −7 % over
    4 s (the crest) · 48 → 0 % over 3 s (the valley) · 60 end."""
    return _drive(
        "steep_hill",
        car,
        60.0,
        20.0,
        (
            DriverEvent(18.0, grade_percent=7.0, grade_ramp_s=4.0),
            DriverEvent(33.0, grade_percent=-7.0, grade_ramp_s=4.0),
            DriverEvent(48.0, grade_percent=0.0, grade_ramp_s=3.0),
        ),
    )


def load_change(car: Car) -> Drive:
    """A load change at 20 m/s: 6.5 engage, set 20 · 20 load + 30 % of the mass · 38 unloaded
    · 55 end."""
    return _drive(
        "load_change",
        car,
        55.0,
        20.0,
        (
            DriverEvent(20.0, extra_load_kg=_load_kg(car)),
            DriverEvent(38.0, extra_load_kg=0.0),
        ),
    )


SATURATION_ACCEL_MPS2 = 2.0
"""The acceleration the saturating step asks for (the reference's default maximum), m/s²."""
SATURATION_MARGIN = 1.15
"""The step needs this many times the gate's torque maximum at that acceleration."""
SATURATION_MAX_GRADE_PERCENT = 8.0
"""Steepest grade :func:`saturation_heavy` uses; beyond it the load grows instead, %."""
_SATURATION_FROM_MPS = 12.0
_SATURATION_TO_MPS = 28.0


def _saturation_road(car: Car) -> tuple[float, float]:
    """(extra load kg, grade %) at which accelerating at :data:`SATURATION_ACCEL_MPS2` from
    12 m/s needs :data:`SATURATION_MARGIN` × the gate's maximum: 30 % load and the least grade
    (0.5 % steps, at most 8 %) that does it, else 8 % and more load (10 kg steps)."""
    p = car.params
    need_nm = SATURATION_MARGIN * car.torque_max_nm
    load = _load_kg(car)

    def torque(extra_kg: float, grade: float) -> float:
        road = p.with_load(extra_kg).on_grade(grade)
        return accel_torque_nm(road, _SATURATION_FROM_MPS, SATURATION_ACCEL_MPS2)

    steps = round(SATURATION_MAX_GRADE_PERCENT / 0.5)
    for k in range(steps + 1):
        if torque(load, 0.5 * k) >= need_nm:
            return load, 0.5 * k
    grade = SATURATION_MAX_GRADE_PERCENT
    per_kg_nm = torque(load + 1.0, grade) - torque(load, grade)  # torque is affine in the mass
    load += math.ceil((need_nm - torque(load, grade)) / per_kg_nm / 10.0) * 10.0
    while torque(load, grade) < need_nm:  # float rounding of the division
        load += 10.0
    return float(load), grade


def saturation_heavy(car: Car) -> Drive:
    """A set-speed step the gate's torque cannot deliver at 2 m/s² (meant for heavy cars).

    The car carries a load from the start and climbs a grade, chosen per car so that
    accelerating at 2 m/s² from 12 m/s needs 1.15 × the gate's ``torque_max_nm``: 30 % of the
    mass and the least grade that does it (0.5 % steps, at most 8 %); if 8 % is not enough
    (light cars with generous gates), more load. On the heavy vans that is 30 % and ≈ 7 %.

    Timeline (s): 0 load on, at 5 m/s · 0.5 by hand to 9 m/s · 6.5 engage, set 12 m/s ·
    14 grade → the chosen grade over 4 s · 24 set 28 m/s (the saturating step) · 50 end.
    """
    load, grade = _saturation_road(car)
    return _drive(
        "saturation_heavy",
        car,
        50.0,
        _SATURATION_FROM_MPS,
        (
            DriverEvent(14.0, grade_percent=grade, grade_ramp_s=4.0),
            DriverEvent(24.0, set_speed_mps=_SATURATION_TO_MPS),
        ),
        before=(DriverEvent(0.0, extra_load_kg=load),),
    )


def accel_override(car: Car) -> Drive:
    """The driver overrides with the accelerator: 6.5 engage, set 18 m/s · 20 accelerator
    pressed for 4 s (the driver speeds up; the gate pauses) · 24 released (the gate re-engages
    and the controller comes back to 18 m/s) · 40 end."""
    return _drive("accel_override", car, 40.0, 18.0, (DriverEvent(20.0, accel_s=4.0),))


MANOEUVRES: MappingProxyType[str, Callable[[Car], Drive]] = MappingProxyType(
    {
        "engage_low_speed": engage_low_speed,
        "large_steps": large_steps,
        "steep_hill": steep_hill,
        "load_change": load_change,
        "saturation_heavy": saturation_heavy,
        "accel_override": accel_override,
    }
)
"""The named manoeuvres, each a function of a car (read-only)."""

DRIVES: MappingProxyType[str, Callable[[Car], Drive]] = MappingProxyType(
    {"fleet_drive": fleet_drive, **MANOEUVRES}
)
""":func:`fleet_drive` and the manoeuvres, by name (read-only)."""

FLEET_ATTACKS: MappingProxyType[str, SensorAttack] = MappingProxyType(
    {
        "wheel-bias": SensorAttack("FL", "bias", 2.0, ATTACK_START_S),
        "wheel-ramp": SensorAttack("FL", "ramp", 0.2, ATTACK_START_S),
        "wheel-freeze": SensorAttack("FL", "freeze", 0.0, ATTACK_START_S),
        "gnss-bias": SensorAttack("GNSS", "bias", 2.0, ATTACK_START_S),
        "gnss-ramp": SensorAttack("GNSS", "ramp", 0.2, ATTACK_START_S),
        "gnss-freeze": SensorAttack("GNSS", "freeze", 0.0, ATTACK_START_S),
    }
)
"""Named sensor attacks from :data:`ATTACK_START_S`: +2 m/s bias, 0.2 m/s per s ramp, or a
frozen value, on the front-left wheel or on GNSS (read-only; ``dataclasses.replace`` one to
start it elsewhere)."""
