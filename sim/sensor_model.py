"""Honest speed sensors: how a car's own, uncompromised sensors disagree with the true speed.

An ideal sensor reads the true speed plus white noise. Real ones do not, and none of this is
an attack: tyres of different effective radius (wear, pressure, a spare), wheels on different
paths in a turn (the outer ones travel further), driven wheels that slip under torque, a GNSS
speed that lags and drops out (a tunnel), and wheel speed quantised by a low tooth count.
:class:`HonestSensors` holds those settings for one drive (all off by default);
:func:`wheel_speeds_mps`, :func:`slip_factors` and :func:`sensed_wheel_speeds_mps` are the pure
kinematics that :class:`sim.ecu.VehicleEcu` applies before adding its noise.

Wheel order is always (FL, FR, RL, RR). Yaw rate is in rad/s, positive turning left
(counter-clockwise seen from above), so in a left turn the left wheels are the slower ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DRIVEN_AXLES",
    "MAX_SLIP_PER_KNM",
    "MAX_TYRE_ERROR",
    "HonestSensors",
    "WheelQuad",
    "draw_tyre_errors",
    "in_outage",
    "quantise",
    "sensed_wheel_speeds_mps",
    "slip_factors",
    "wheel_speeds_mps",
]

WheelQuad = tuple[float, float, float, float]
"""One value per wheel: (FL, FR, RL, RR)."""

DRIVEN_AXLES = ("front", "rear", "all")
MAX_TYRE_ERROR = 0.05
"""Largest |relative effective-radius error| of a tyre (5 %: a worn tyre against a new one,
or a badly under-inflated one), and the largest ``tyre_spread``."""
MAX_SLIP_PER_KNM = 0.2
"""Largest slip ratio per kN·m of wheel torque (ice-like: 2 kN·m gives 40 % slip)."""


def _number(name: str, value: object, low: float, high: float, *, open_low: bool = False) -> float:
    """``value`` as a float, checked to be a finite number within [low, high] (or (low, high])."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: must be a number, got {type(value).__name__} {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {x!r}")
    below = x <= low if open_low else x < low
    if below or x > high:
        bracket = "(" if open_low else "["
        raise ValueError(f"{name}: must be within {bracket}{low:g}, {high:g}], got {x:g}")
    return x


def _pairs(value: object) -> tuple[tuple[float, float], ...]:
    """``gnss_outages`` checked: (start_s, end_s) pairs, finite, start < end, ordered, disjoint."""
    name = "gnss_outages"
    if not isinstance(value, list | tuple):
        raise ValueError(f"{name}: must be a sequence of (start_s, end_s) pairs, got {value!r}")
    out: list[tuple[float, float]] = []
    for i, pair in enumerate(value):
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            raise ValueError(f"{name}[{i}]: must be a (start_s, end_s) pair, got {pair!r}")
        start = _number(f"{name}[{i}] start_s", pair[0], -math.inf, math.inf)
        end = _number(f"{name}[{i}] end_s", pair[1], -math.inf, math.inf)
        if not start < end:
            raise ValueError(f"{name}[{i}]: start_s must be < end_s, got ({start:g}, {end:g})")
        if out and start < out[-1][1]:
            raise ValueError(
                f"{name}[{i}]: ({start:g}, {end:g}) starts before the previous outage ends at "
                f"{out[-1][1]:g} s (outages must be in time order and must not overlap)"
            )
        out.append((start, end))
    return tuple(out)


@dataclass(frozen=True)
class HonestSensors:
    """What makes one car's honest speed sensors disagree (every default: ideal sensors).

    Attributes:
        tyre_error: (FL, FR, RL, RR) relative effective-radius error of each tyre, each within
            ±0.05. A tyre of radius r_nom·(1 + e) turns slower than the nominal one, so its
            wheel-speed sensor (which assumes r_nom) reports contact speed / (1 + e): +0.02
            reads 1/1.02 of the truth, about 2 % slow. A list is accepted and stored as a tuple.
        tyre_spread: within [0, 0.05]. If > 0, each tyre gets a further error drawn uniformly
            in ±tyre_spread, once, when the ECU is built, from the ECU's seeded generator for
            the new sensor effects (so a seed gives the same tyres every run); see
            :func:`draw_tyre_errors`.
        track_width_m: lateral distance between the left and right wheels, m, in (0.5, 3].
        wheelbase_m: distance between the front and the rear axle, m, in (1, 6].
        driven_axle: ``"front"``, ``"rear"`` or ``"all"`` wheels take the drive torque.
        slip_per_knm: longitudinal slip ratio per kN·m of wheel torque, within [0, 0.2]; 0: no
            slip. See :func:`slip_factors`.
        gnss_latency_s: within [0, 1] s: the GNSS speed is the true speed this long ago.
        gnss_outages: (start_s, end_s) pairs, s since the start of the drive: during
            [start_s, end_s) the GNSS frame is still sent but with fix quality 0 (NO_FIX) and
            speed 0 (a tunnel). Finite, start_s < end_s, in time order, not overlapping. Lists
            are accepted and stored as tuples.
        wheel_quantum_mps: within [0, 1] m/s: each wheel reading is rounded to a multiple of
            this after noise (a low tooth count); 0: off.
    """

    tyre_error: WheelQuad = (0.0, 0.0, 0.0, 0.0)
    tyre_spread: float = 0.0
    track_width_m: float = 1.6
    wheelbase_m: float = 2.7
    driven_axle: str = "front"
    slip_per_knm: float = 0.0
    gnss_latency_s: float = 0.0
    gnss_outages: tuple[tuple[float, float], ...] = ()
    wheel_quantum_mps: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise the checked values in place
        errors: object = self.tyre_error
        if not isinstance(errors, list | tuple) or len(errors) != 4:
            raise ValueError(f"tyre_error: must be 4 numbers (FL, FR, RL, RR), got {errors!r}")
        quad = tuple(
            _number(f"tyre_error[{w}]", e, -MAX_TYRE_ERROR, MAX_TYRE_ERROR)
            for w, e in zip(("FL", "FR", "RL", "RR"), errors, strict=True)
        )
        set_(self, "tyre_error", quad)
        set_(self, "tyre_spread", _number("tyre_spread", self.tyre_spread, 0.0, MAX_TYRE_ERROR))
        set_(
            self,
            "track_width_m",
            _number("track_width_m", self.track_width_m, 0.5, 3.0, open_low=True),
        )
        set_(self, "wheelbase_m", _number("wheelbase_m", self.wheelbase_m, 1.0, 6.0, open_low=True))
        if not isinstance(self.driven_axle, str) or self.driven_axle not in DRIVEN_AXLES:
            raise ValueError(
                f"driven_axle: expected one of {'|'.join(DRIVEN_AXLES)}, got {self.driven_axle!r}"
            )
        set_(
            self,
            "slip_per_knm",
            _number("slip_per_knm", self.slip_per_knm, 0.0, MAX_SLIP_PER_KNM),
        )
        set_(self, "gnss_latency_s", _number("gnss_latency_s", self.gnss_latency_s, 0.0, 1.0))
        set_(self, "gnss_outages", _pairs(self.gnss_outages))
        set_(
            self,
            "wheel_quantum_mps",
            _number("wheel_quantum_mps", self.wheel_quantum_mps, 0.0, 1.0),
        )


def draw_tyre_errors(sensors: HonestSensors, rng: np.random.Generator) -> WheelQuad:
    """Each tyre's effective-radius error: ``tyre_error`` plus, if ``tyre_spread`` > 0, a
    uniform draw in ±tyre_spread per tyre (four draws from ``rng``, FL FR RL RR; none when the
    spread is 0, so ``rng`` is untouched)."""
    if sensors.tyre_spread == 0.0:
        return sensors.tyre_error
    extra = rng.uniform(-sensors.tyre_spread, sensors.tyre_spread, size=4)
    fl, fr, rl, rr = (e + float(x) for e, x in zip(sensors.tyre_error, extra, strict=True))
    return (fl, fr, rl, rr)


def wheel_speeds_mps(speed_mps: float, yaw_rate_rps: float, sensors: HonestSensors) -> WheelQuad:
    """Ground speed at each wheel's contact patch, m/s, of a rigid body in a steady turn.

    The reference point is the centre of the rear axle, moving at ``speed_mps`` straight ahead
    (no side slip), turning at ``yaw_rate_rps`` (ω, rad/s, positive left). A rear wheel at
    lateral offset y (left +track/2, right −track/2) moves at v − ω·y; a front wheel, a
    wheelbase L ahead, at sqrt((v − ω·y)² + (ω·L)²). Each is clamped at >= 0.
    """
    v, w = speed_mps, yaw_rate_rps
    half = 0.5 * sensors.track_width_m
    left, right = v - w * half, v + w * half
    lateral = w * sensors.wheelbase_m
    return (
        max(math.hypot(left, lateral), 0.0),
        max(math.hypot(right, lateral), 0.0),
        max(left, 0.0),
        max(right, 0.0),
    )


def slip_factors(torque_nm: float, sensors: HonestSensors) -> WheelQuad:
    """How much faster (> 1) or slower (< 1) than its contact patch each wheel turns.

    Positive ``torque_nm`` (drive, N·m at the wheels) acts on the driven axle only: each driven
    wheel turns at 1 + slip_per_knm · T/1000 · share, share 1 for a two-wheel driven axle and
    0.5 for ``"all"``; the others are 1. Negative torque (braking) acts on all four wheels:
    1 + slip_per_knm · T/1000 · 0.5 each (T < 0: they turn slow). Clamped at >= 0.
    """
    k = sensors.slip_per_knm * torque_nm / 1000.0
    if torque_nm < 0.0:
        braked = max(1.0 + 0.5 * k, 0.0)
        return (braked, braked, braked, braked)
    axle = sensors.driven_axle
    driven = 1.0 + k * (0.5 if axle == "all" else 1.0)
    front = driven if axle in ("front", "all") else 1.0
    rear = driven if axle in ("rear", "all") else 1.0
    return (front, front, rear, rear)


def sensed_wheel_speeds_mps(
    speed_mps: float,
    yaw_rate_rps: float,
    torque_nm: float,
    tyre_error: WheelQuad,
    sensors: HonestSensors,
) -> WheelQuad:
    """What each wheel-speed sensor reads before noise, m/s: contact speed
    (:func:`wheel_speeds_mps`) × slip factor (:func:`slip_factors`) / (1 + tyre error)."""
    contact = wheel_speeds_mps(speed_mps, yaw_rate_rps, sensors)
    slip = slip_factors(torque_nm, sensors)
    fl, fr, rl, rr = (c * s / (1.0 + e) for c, s, e in zip(contact, slip, tyre_error, strict=True))
    return (fl, fr, rl, rr)


def quantise(value: float, quantum: float, ceiling: float = math.inf) -> float:
    """``value`` rounded to the nearest multiple of ``quantum`` (> 0), but not above the largest
    multiple that is <= ``ceiling`` (so a capped reading stays a multiple)."""
    if not quantum > 0.0:
        raise ValueError(f"quantum: must be > 0, got {quantum!r}")
    steps = round(value / quantum)
    if math.isfinite(ceiling):
        steps = min(steps, math.floor(ceiling / quantum))
    return steps * quantum


def in_outage(time_s: float, outages: Sequence[tuple[float, float]]) -> bool:
    """Whether ``time_s`` (s) is inside one of the [start_s, end_s) ``outages``."""
    return any(start <= time_s < end for start, end in outages)
