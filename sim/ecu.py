"""A simulated vehicle ECU on the CAN bus: the car, its sensors, its powertrain and its driver.

:class:`VehicleEcu` is clock-free: :meth:`VehicleEcu.advance` moves the vehicle by a step,
:meth:`VehicleEcu.frames_due` returns the frames whose DBC cycle time has come (with correct
alive counters and CRCs, through the project's codec), and :meth:`VehicleEcu.on_torque_request`
takes the service's torque request. :func:`run_realtime` drives it on a python-can bus at a
fixed rate; the demo runs it in a thread, the HIL tests as a process (``python -m sim vehicle``).

The driver follows a :class:`DriverScript`: a list of timed events (engage with a set speed,
set-speed changes, brake, accelerator override, cancel) and road/load changes (a hill, stepped
or ramped over a vertical curve; a bend, stepped or entered along a clothoid; a heavier load)
that the cruise service is never told about.
Before engaging, and whenever the request is inactive, the driver drives: a human-like speed
keeper with a slow wander, which is what the service's controller identifies the car from
(DESIGN.md §2b).

The speed sensors are honest but not ideal when the script's :class:`HonestSensors` says so
(:mod:`sim.sensor_model`: tyre radius errors, the wheels' paths in a bend, drive and brake
slip, GNSS latency and outages, wheel-speed quantisation). With every setting at its default
the frames are exactly those of ideal sensors plus noise, draw for draw: the new effects draw
only from a second generator seeded from the same seed, never from the one the noise uses.
"""

from __future__ import annotations

import contextlib
import csv
import math
import numbers
import threading
import time
import tomllib
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import can
import numpy as np

from rpic_can.codec import COUNTER_MODULUS, Codec
from rpic_can.secure_bus import SecureLink, fd_message
from sim.sensor_model import (
    HonestSensors,
    draw_tyre_errors,
    in_outage,
    quantise,
    sensed_wheel_speeds_mps,
)
from sim.vehicle_model import LongitudinalVehicle, VehicleParams

__all__ = [
    "REQUEST_TIMEOUT_S",
    "DriverEvent",
    "DriverScript",
    "HonestSensors",
    "SensorAttack",
    "SensorNoise",
    "VehicleEcu",
    "load_script",
    "realtime_in_background",
    "run_realtime",
]

WHEELS = ("FL", "FR", "RL", "RR")
REQUEST_TIMEOUT_S = 0.05
"""Default age after which the powertrain ignores a torque request (5 periods at 100 Hz)."""
MAX_CURVATURE_PER_M = 0.2
"""Largest |road curvature|, 1/m: a 5 m radius, a hairpin."""
WHEEL_SPEED_MAX_MPS = 150.0
"""Top of the wheel and GNSS speed signals' DBC range."""

Ramp = tuple[float, float, float, float]
"""A linear change under way: (from time s, from value, to value, over s)."""


def _ramped(ramp: Ramp | None, at_s: float, last: float) -> float:
    """The value of ``ramp`` at ``at_s`` (s), interpolated; ``last`` when there is no ramp."""
    if ramp is None:
        return last
    since_s, start, end, over_s = ramp
    fraction = min(max((at_s - since_s) / over_s, 0.0), 1.0)
    return end if fraction >= 1.0 else start + fraction * (end - start)


def _check_number(
    name: str, value: object, *, optional: bool = False, at_least: float | None = None
) -> None:
    """``value`` a finite real number (a bool or a string is refused: never coerced), at least
    ``at_least`` when given; None allowed when ``optional``. ValueError naming ``name``."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: must be a finite number, got {value!r}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # an integer beyond any float
        finite = False
    if not finite:
        raise ValueError(f"{name}: must be a finite number, got {value!r:.40}")
    if at_least is not None and value < at_least:
        raise ValueError(f"{name}: must be >= {at_least:g}, got {value!r}")


def _check_ramp_s(name: str, ramp: object, target_name: str, target: float | None) -> None:
    """A ramp duration ``name`` checked: a finite number of s, >= 0, > 0 only with a target."""
    if isinstance(ramp, bool) or not isinstance(ramp, int | float) or not math.isfinite(ramp):
        raise ValueError(f"{name}: must be a finite number of seconds, got {ramp!r}")
    if ramp < 0.0:
        raise ValueError(f"{name}: must be >= 0 s, got {ramp}")
    if ramp > 0.0 and target is None:
        what = target_name.split("_")[0]  # grade_percent -> grade
        raise ValueError(
            f"{name}: {ramp} s given without {target_name} (a ramp needs a target {what})"
        )


@dataclass(frozen=True)
class DriverEvent:
    """Something that happens at ``time_s`` (s since start).

    Attributes:
        set_speed_mps: new set speed on the cruise command.
        engage, resume, cancel: press that button (held ``press_s``).
        brake_s, accel_s: press the pedal for that many seconds.
        grade_percent: the road's grade from now on, % (rise per run × 100).
        grade_ramp_s: 0 (default): the grade steps to ``grade_percent`` at ``time_s``. > 0: it
            moves linearly, in percent, from its value at ``time_s`` to ``grade_percent`` over
            this many seconds (a vertical curve: tens of metres of road at cruising speed).
            Needs ``grade_percent``.
        extra_load_kg: load added to the vehicle from now on (total, not incremental).
        driver_speed_mps: the speed the driver aims for when driving by hand.
        curvature_per_m: the road's curvature from now on, 1/m (1/radius; positive: a left
            bend; 0: straight), |κ| <= 0.2 (a radius of 5 m or more). The car follows the
            road: its yaw rate is the true speed times κ.
        curvature_ramp_s: like ``grade_ramp_s``: 0 (default) steps to ``curvature_per_m``;
            > 0 moves linearly from the curvature at ``time_s`` to it over this many seconds
            (a clothoid, as roads enter a bend). Needs ``curvature_per_m``.
    """

    time_s: float
    set_speed_mps: float | None = None
    engage: bool = False
    resume: bool = False
    cancel: bool = False
    brake_s: float = 0.0
    accel_s: float = 0.0
    grade_percent: float | None = None
    grade_ramp_s: float = 0.0
    extra_load_kg: float | None = None
    driver_speed_mps: float | None = None
    curvature_per_m: float | None = None
    curvature_ramp_s: float = 0.0

    def __post_init__(self) -> None:
        # A script is typed by hand: a NaN time once held every later event back, a string
        # set speed failed deep in the drive.
        _check_number("time_s", self.time_s, at_least=0.0)
        _check_number("set_speed_mps", self.set_speed_mps, optional=True, at_least=0.0)
        for flag in ("engage", "resume", "cancel"):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(f"{flag}: must be true or false, got {getattr(self, flag)!r}")
        _check_number("brake_s", self.brake_s, at_least=0.0)
        _check_number("accel_s", self.accel_s, at_least=0.0)
        _check_number("grade_percent", self.grade_percent, optional=True)
        _check_number("extra_load_kg", self.extra_load_kg, optional=True)  # < 0: unloaded
        _check_number("driver_speed_mps", self.driver_speed_mps, optional=True, at_least=0.0)
        _check_ramp_s("grade_ramp_s", self.grade_ramp_s, "grade_percent", self.grade_percent)
        k = self.curvature_per_m
        if k is not None:
            if isinstance(k, bool) or not isinstance(k, int | float) or not math.isfinite(k):
                raise ValueError(f"curvature_per_m: must be a finite number (1/m), got {k!r}")
            if abs(k) > MAX_CURVATURE_PER_M:
                raise ValueError(
                    f"curvature_per_m: {k:g} 1/m is beyond ±{MAX_CURVATURE_PER_M:g} (a radius "
                    f"under {1.0 / MAX_CURVATURE_PER_M:g} m)"
                )
        _check_ramp_s("curvature_ramp_s", self.curvature_ramp_s, "curvature_per_m", k)


@dataclass(frozen=True)
class DriverScript:
    """The run: initial speed, the vehicle, the timed events, and the car's honest sensors
    (``sensors``: ideal, the default, unless told otherwise; see :class:`HonestSensors`)."""

    initial_speed_mps: float = 5.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    events: tuple[DriverEvent, ...] = ()
    press_s: float = 0.3
    sensors: HonestSensors = field(default_factory=HonestSensors)

    def __post_init__(self) -> None:
        _check_number("initial_speed_mps", self.initial_speed_mps, at_least=0.0)
        _check_number("press_s", self.press_s, at_least=0.0)
        for event in self.events:
            load = event.extra_load_kg
            if load is not None and not self.vehicle.mass_kg + load > 0.0:
                raise ValueError(
                    f"extra_load_kg: {load:g} kg at {event.time_s:g} s would leave the "
                    f"{self.vehicle.mass_kg:g} kg vehicle no mass"
                )
        times = [e.time_s for e in self.events]
        if times != sorted(times):
            raise ValueError("events: must be in time order")
        if not isinstance(self.sensors, HonestSensors):
            raise ValueError(f"sensors: must be a HonestSensors, got {self.sensors!r}")


@dataclass(frozen=True)
class SensorNoise:
    """Measurement noise of the simulated sensors (1-sigma): wheel and GNSS speed in m/s, the
    yaw-rate gyro in rad/s; and the GNSS fix quality reported when there is a fix."""

    wheel_std_mps: float = 0.05
    gnss_std_mps: float = 0.1
    gnss_fix_quality: int = 3
    yaw_std_rps: float = 0.002


MAX_ATTACK_MAGNITUDE = 1000.0
"""Largest |magnitude| of a sensor attack: the speed frames carry 0..150 m/s."""


@dataclass(frozen=True)
class SensorAttack:
    """A compromised sensor: well-formed frames, false values.

    ``kind``: ``bias`` (adds ``magnitude`` m/s), ``ramp`` (adds ``magnitude`` m/s per second
    since ``start_s``), ``freeze`` (repeats the value at ``start_s``), ``gaussian`` (adds
    zero-mean noise of std ``magnitude``; ``noise`` is accepted for it), ``scale`` (multiplies
    by ``magnitude``). The names are those of :mod:`sim.attacks` and ``rpic-can demo``.
    """

    sensor: str
    kind: str
    magnitude: float
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if self.sensor not in (*WHEELS, "GNSS"):
            raise ValueError(f"sensor: expected one of FL FR RL RR GNSS, got {self.sensor!r}")
        if self.kind == "noise":
            object.__setattr__(self, "kind", "gaussian")  # the older name, kept as an alias
        if self.kind not in ("bias", "ramp", "freeze", "gaussian", "scale"):
            raise ValueError(f"kind: expected bias|ramp|freeze|gaussian|scale, got {self.kind!r}")
        m = self.magnitude
        if isinstance(m, bool) or not isinstance(m, int | float) or not math.isfinite(m):
            raise ValueError(f"magnitude: must be a finite number, got {m!r}")
        if abs(m) > MAX_ATTACK_MAGNITUDE:
            raise ValueError(
                f"magnitude: {m:g} is beyond ±{MAX_ATTACK_MAGNITUDE:g} (m/s, m/s per s, or a "
                "factor): no speed frame can carry what it would make"
            )
        if self.kind == "gaussian" and m < 0:
            raise ValueError(f"magnitude: a noise std must be >= 0, got {m:g}")
        if isinstance(self.start_s, bool) or not math.isfinite(self.start_s) or self.start_s < 0:
            raise ValueError(f"start_s: must be a finite time >= 0 s, got {self.start_s!r}")


class VehicleEcu:
    """The simulated car and everything on its side of the bus."""

    def __init__(
        self,
        script: DriverScript,
        *,
        codec: Codec | None = None,
        noise: SensorNoise | None = None,
        attacks: tuple[SensorAttack, ...] = (),
        seed: int = 0,
        request_timeout_s: float = REQUEST_TIMEOUT_S,
        silence: tuple[tuple[str, float], ...] = (),
        link: SecureLink | None = None,
    ) -> None:
        """``silence``: (message name, from time s) pairs: that message is not sent any more.
        ``link``: the secured profile (the ECU signs what it sends and verifies the torque
        request; :mod:`rpic_can.secure_bus`), None for the classic one."""
        if not request_timeout_s > 0:
            raise ValueError(f"request_timeout_s: must be > 0, got {request_timeout_s}")
        self.request_timeout_s = request_timeout_s
        for name, _ in silence:
            if name not in self.OUTPUTS:
                raise ValueError(f"silence: {name!r} is not one of {self.OUTPUTS}")
        self.silence = silence
        self.script = script
        self.codec = codec if codec is not None else Codec()
        self.noise = noise if noise is not None else SensorNoise()
        self.attacks = attacks
        self.rng = np.random.default_rng(seed)
        # Every draw the honest-sensor effects and the yaw gyro need comes from this second
        # generator, so that with them off the noise draws (and frames) are those of before.
        self._effects_rng = np.random.default_rng([seed, 1])
        self.sensors = script.sensors
        # each tyre's effective-radius error: sensors.tyre_error plus its drawn spread
        self.tyre_error = draw_tyre_errors(self.sensors, self._effects_rng)
        self._ideal_wheels = (
            all(e == 0.0 for e in self.tyre_error) and self.sensors.slip_per_knm == 0.0
        )
        self._yaw_low_rps, self._yaw_high_rps, _ = self.codec.signal_range("YAW_RATE", "YAW_RATE")
        self.vehicle = LongitudinalVehicle(script.vehicle, script.initial_speed_mps)
        self.time_s = 0.0
        self.set_speed_mps = script.initial_speed_mps
        self.driver_speed_mps = script.initial_speed_mps
        self._next_event = 0
        self._presses: dict[str, float] = {}  # button/pedal -> released at (s)
        self._counters: dict[str, int] = {}
        self._next_due: dict[str, float] = {}
        self._request: tuple[bool, float, float] = (False, 0.0, -math.inf)  # active, nm, at
        self._frozen: dict[str, float] = {}
        self._wander = 0.0
        self._grade_percent = 100.0 * math.tan(script.vehicle.grade_rad)  # the road's, %
        # (from s, from %, to %, over s) while a grade ramp is under way
        self._grade_ramp: Ramp | None = None
        self._curvature_per_m = 0.0  # the road's, 1/m, at the last event or ramp step
        self._curvature_ramp: Ramp | None = None  # (from s, from 1/m, to 1/m, over s)
        # (time s, true speed m/s) back to gnss_latency_s ago, for the lagging GNSS
        self._speed_history: deque[tuple[float, float]] = deque([(0.0, self.vehicle.speed_mps)])
        self.applied_request = False
        self.link = link
        self.rejected_requests: dict[str, int] = {}
        """Torque-request frames dropped by the secured profile, by reason (a powertrain
        ignores a request it cannot authenticate, and counts it)."""

    # ---------------------------------------------------------------- inputs
    def on_torque_request(self, active: bool, torque_nm: float, now_s: float) -> None:
        """The service's TORQUE_REQUEST, as received at ``now_s``."""
        self._request = (bool(active), float(torque_nm), float(now_s))

    def on_frame(self, arbitration_id: int, data: bytes, now_s: float) -> None:
        """Take a frame off the bus; only TORQUE_REQUEST matters to the vehicle."""
        if self.link is not None:
            verdict = self.link.receive(arbitration_id, data, now_s)
            if verdict is None:
                return  # a genuine sync
            if not isinstance(verdict, bytes):
                self.rejected_requests[verdict.value] = (
                    self.rejected_requests.get(verdict.value, 0) + 1
                )
                return
            data = verdict
        if arbitration_id != self.codec.spec("TORQUE_REQUEST").frame_id:
            return
        try:
            frame = self.codec.decode(arbitration_id, data)
        except ValueError:
            return  # a corrupted request is ignored, as a powertrain would
        self.on_torque_request(
            bool(frame.signals["REQUEST_ACTIVE"]), float(frame.signals["TORQUE_REQUEST"]), now_s
        )

    # ---------------------------------------------------------------- the world
    def pressed(self, what: str) -> bool:
        return self._presses.get(what, -math.inf) > self.time_s

    def _apply_events(self) -> None:
        events = self.script.events
        while self._next_event < len(events) and events[self._next_event].time_s <= self.time_s:
            e = events[self._next_event]
            self._next_event += 1
            if e.set_speed_mps is not None:
                self.set_speed_mps = e.set_speed_mps
            for button in ("engage", "resume", "cancel"):
                if getattr(e, button):
                    self._presses[button] = self.time_s + self.script.press_s
            if e.brake_s > 0:
                self._presses["brake"] = self.time_s + e.brake_s
            if e.accel_s > 0:
                self._presses["accel"] = self.time_s + e.accel_s
            if e.driver_speed_mps is not None:
                self.driver_speed_mps = e.driver_speed_mps
            params = self.vehicle.params
            if e.grade_percent is not None and e.grade_ramp_s > 0.0:
                start = self._ramped_grade_percent(e.time_s)
                self._grade_ramp = (e.time_s, start, e.grade_percent, e.grade_ramp_s)
            elif e.grade_percent is not None:
                self._grade_ramp = None  # a step ends any ramp under way
                self._grade_percent = e.grade_percent
                params = params.on_grade(e.grade_percent)
            if e.extra_load_kg is not None:
                params = replace(params, mass_kg=self.script.vehicle.mass_kg + e.extra_load_kg)
            self.vehicle.params = params
            if e.curvature_per_m is not None and e.curvature_ramp_s > 0.0:
                start = _ramped(self._curvature_ramp, e.time_s, self._curvature_per_m)
                target = float(e.curvature_per_m)
                self._curvature_ramp = (e.time_s, start, target, float(e.curvature_ramp_s))
            elif e.curvature_per_m is not None:
                self._curvature_ramp = None  # a step ends any ramp under way
                self._curvature_per_m = float(e.curvature_per_m)
        self._follow_grade_ramp()
        self._follow_curvature_ramp()

    def _ramped_grade_percent(self, at_s: float) -> float:
        """The road's grade at ``at_s`` (s), %: the ramp under way interpolated, else the last."""
        return _ramped(self._grade_ramp, at_s, self._grade_percent)

    def _follow_grade_ramp(self) -> None:
        """Set the vehicle's grade to the ramp's value now (held over the coming step)."""
        if self._grade_ramp is None:
            return
        self._grade_percent = self._ramped_grade_percent(self.time_s)
        self.vehicle.params = self.vehicle.params.on_grade(self._grade_percent)
        if self._grade_percent == self._grade_ramp[2]:
            self._grade_ramp = None

    def _follow_curvature_ramp(self) -> None:
        """Move the road's curvature along the clothoid under way, to its value now."""
        if self._curvature_ramp is None:
            return
        self._curvature_per_m = _ramped(self._curvature_ramp, self.time_s, self._curvature_per_m)
        if self._curvature_per_m == self._curvature_ramp[2]:
            self._curvature_ramp = None

    @property
    def curvature_per_m(self) -> float:
        """The road's curvature under the car now, 1/m (positive: bending left)."""
        return _ramped(self._curvature_ramp, self.time_s, self._curvature_per_m)

    @property
    def yaw_rate_rps(self) -> float:
        """The car's true yaw rate now, rad/s (positive: turning left): speed × curvature."""
        return self.vehicle.speed_mps * self.curvature_per_m

    def _driver_torque_nm(self) -> float:
        """A driver keeping ``driver_speed_mps`` by hand, with a slow human wander."""
        if self.pressed("brake"):
            return -1500.0
        self._wander = 0.995 * self._wander + self.rng.normal(0.0, 8.0)
        target = self.driver_speed_mps
        if self.pressed("accel"):
            target = self.vehicle.speed_mps + 3.0
        p = self.vehicle.params
        feedforward = p.steady_torque_nm(target)
        return feedforward + 400.0 * (target - self.vehicle.speed_mps) + self._wander

    def advance(self, dt_s: float) -> None:
        """Move the world ``dt_s`` seconds: events, driver, powertrain, vehicle."""
        self._apply_events()
        active, torque, at = self._request
        fresh = self.time_s - at <= self.request_timeout_s
        override = self.pressed("brake") or self.pressed("accel")
        self.applied_request = active and fresh and not override
        if self.applied_request:
            self.driver_speed_mps = self.vehicle.speed_mps  # on disengagement: hold this speed
        demand = torque if self.applied_request else self._driver_torque_nm()
        self.vehicle.advance(dt_s, demand)
        self.time_s += dt_s
        latency_s = self.sensors.gnss_latency_s
        if latency_s > 0.0:
            history = self._speed_history
            history.append((self.time_s, self.vehicle.speed_mps))
            # keep one sample at or before (now - latency), to interpolate from
            while len(history) >= 2 and history[1][0] <= self.time_s - latency_s:
                history.popleft()

    # ---------------------------------------------------------------- sensors
    def _attacked(self, sensor: str, value: float) -> float:
        for a in self.attacks:
            if a.sensor != sensor or self.time_s < a.start_s:
                continue
            if a.kind == "bias":
                value += a.magnitude
            elif a.kind == "ramp":
                value += a.magnitude * (self.time_s - a.start_s)
            elif a.kind == "freeze":
                value = self._frozen.setdefault(sensor, value)
            elif a.kind == "gaussian":
                value += float(self.rng.normal(0.0, a.magnitude))
            elif a.kind == "scale":
                value *= a.magnitude
        return min(max(value, 0.0), WHEEL_SPEED_MAX_MPS)

    def _sensed_wheel_mps(self, sensor: str) -> float:
        """What the wheel-speed sensor ``sensor`` reads before noise, m/s."""
        speed = self.vehicle.speed_mps
        curvature = self.curvature_per_m
        if self._ideal_wheels and curvature == 0.0:
            return speed  # ideal wheels, straight road: exactly the true speed, as ever
        readings = sensed_wheel_speeds_mps(
            speed, speed * curvature, self.vehicle.torque_nm, self.tyre_error, self.sensors
        )
        return readings[WHEELS.index(sensor)]

    def _wheel(self, sensor: str) -> float:
        v = self._sensed_wheel_mps(sensor) + float(self.rng.normal(0.0, self.noise.wheel_std_mps))
        value = self._attacked(sensor, max(v, 0.0))
        quantum = self.sensors.wheel_quantum_mps
        if quantum > 0.0:
            value = quantise(value, quantum, WHEEL_SPEED_MAX_MPS)
        return round(value, 2)

    def _gnss_truth_mps(self) -> float:
        """The true speed ``sensors.gnss_latency_s`` ago, m/s (interpolated between ticks; the
        oldest known before there is that much history)."""
        if self.sensors.gnss_latency_s == 0.0:
            return self.vehicle.speed_mps
        at_s = self.time_s - self.sensors.gnss_latency_s
        history = self._speed_history
        t0, v0 = history[0]
        if at_s <= t0 or len(history) == 1:
            return v0
        t1, v1 = history[1]
        return v0 + (v1 - v0) * min((at_s - t0) / (t1 - t0), 1.0)

    def _gnss(self) -> dict[str, float | int]:
        """The GNSS frame's signals. In an outage (``sensors.gnss_outages``) the frame says
        NO_FIX with speed 0, but the noise (and any attack's noise) is drawn all the same: the
        random sequence, hence every other frame, does not depend on the outages."""
        v = self._gnss_truth_mps() + float(self.rng.normal(0.0, self.noise.gnss_std_mps))
        speed: float = round(self._attacked("GNSS", max(v, 0.0)), 2)
        fix = self.noise.gnss_fix_quality
        if in_outage(self.time_s, self.sensors.gnss_outages):
            speed, fix = 0.0, 0  # NO_FIX: the speed is no measurement
        return {
            "GNSS_SPEED": speed,
            "GNSS_SPEED_ACCURACY": round(self.noise.gnss_std_mps, 3),
            "GNSS_FIX_QUALITY": fix,
        }

    def _yaw_rate(self) -> float:
        """The gyro's reading, rad/s: true yaw rate plus noise (from the effects' generator),
        rounded to the signal's 0.0001 rad/s and clipped to its range."""
        w = self.yaw_rate_rps + float(self._effects_rng.normal(0.0, self.noise.yaw_std_rps))
        return min(max(round(w, 4), self._yaw_low_rps), self._yaw_high_rps)

    def _signals(self, name: str) -> dict[str, float | int]:
        if name == "WHEEL_SPEEDS_FRONT":
            return {"SPEED_FL": self._wheel("FL"), "SPEED_FR": self._wheel("FR")}
        if name == "WHEEL_SPEEDS_REAR":
            return {"SPEED_RL": self._wheel("RL"), "SPEED_RR": self._wheel("RR")}
        if name == "GNSS_SPEED":
            return self._gnss()
        if name == "YAW_RATE":
            return {"YAW_RATE": self._yaw_rate()}
        if name == "CRUISE_COMMAND":
            return {
                "SET_SPEED": round(min(max(self.set_speed_mps, 0.0), 70.0), 2),
                "ENGAGE": int(self.pressed("engage")),
                "CANCEL": int(self.pressed("cancel")),
                "RESUME": int(self.pressed("resume")),
                "BRAKE_PRESSED": int(self.pressed("brake")),
                "ACCEL_PRESSED": int(self.pressed("accel")),
            }
        if name == "POWERTRAIN_STATUS":
            return {"APPLIED_TORQUE": round(self.vehicle.torque_nm * 2.0) / 2.0}
        raise KeyError(name)

    OUTPUTS = (
        "WHEEL_SPEEDS_FRONT",
        "WHEEL_SPEEDS_REAR",
        "GNSS_SPEED",
        "CRUISE_COMMAND",
        "POWERTRAIN_STATUS",
        "YAW_RATE",  # last: the frames before it keep their order (and their noise draws)
    )

    def frames_due(self, skip: frozenset[str] = frozenset()) -> Iterator[can.Message]:
        """Frames whose cycle time has come at the current time (counters and CRCs set)."""
        skip = skip | {name for name, since in self.silence if self.time_s >= since}
        if self.link is not None:
            for arbitration_id, data in self.link.syncs_due(self.time_s):
                yield fd_message(arbitration_id, data)
        for name in self.OUTPUTS:
            spec = self.codec.spec(name)
            period = spec.period_s
            due = self._next_due.get(name, 0.0)
            if self.time_s + 1e-9 < due:
                continue
            self._next_due[name] = max(due + period, self.time_s)
            if name in skip:
                continue
            counter = self._counters.get(name, 0)
            self._counters[name] = (counter + 1) % COUNTER_MODULUS
            message = self.codec.encode_message(name, self._signals(name), counter)
            if self.link is not None:
                data = self.link.secure(message.arbitration_id, bytes(message.data))
                message = fd_message(message.arbitration_id, data)
            yield message

    def truth(self) -> dict[str, float]:
        """Ground truth now, for logs and tests."""
        p = self.vehicle.params
        active, torque, _ = self._request
        return {
            "time_s": self.time_s,
            "speed_mps": self.vehicle.speed_mps,
            "applied_nm": self.vehicle.torque_nm,
            "request_active": float(active),
            "request_nm": torque,
            "request_applied": float(self.applied_request),
            "set_speed_mps": self.set_speed_mps,
            "grade_percent": 100.0 * math.tan(p.grade_rad),
            "mass_kg": p.mass_kg,
            "yaw_rate_rps": self.yaw_rate_rps,
            "curvature_per_m": self.curvature_per_m,
        }


def run_realtime(
    ecu: VehicleEcu,
    bus: can.BusABC,
    duration_s: float,
    *,
    stop: threading.Event | None = None,
    tick_s: float = 0.01,
    truth_out: TextIO | None = None,
    on_truth: Callable[[dict[str, float]], None] | None = None,
    truth_every: int = 10,
) -> None:
    """Drive ``ecu`` on ``bus`` in real time for ``duration_s`` (absolute deadlines)."""
    stop = stop if stop is not None else threading.Event()
    listener = _EcuListener(ecu)
    notifier = can.Notifier(bus, [listener], timeout=0.05)
    writer: Any = None
    if truth_out is not None:
        writer = csv.DictWriter(truth_out, fieldnames=[*ecu.truth(), "monotonic_s"])
        writer.writeheader()
    start = time.monotonic()
    k = 0
    try:
        while not stop.is_set() and k * tick_s < duration_s:
            deadline = start + k * tick_s
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            listener.drain(ecu.time_s)
            for msg in ecu.frames_due():
                with contextlib.suppress(can.CanError):
                    bus.send(msg, timeout=0.01)
            ecu.advance(tick_s)
            if k % truth_every == 0:
                # The wall clock beside simulated time: other processes on this machine (the
                # daemon's journal) stamp with the same CLOCK_MONOTONIC.
                row = {**ecu.truth(), "monotonic_s": time.monotonic()}
                if writer is not None and truth_out is not None:
                    writer.writerow(row)
                    truth_out.flush()  # a killed ECU (a HIL test does that) keeps its truth
                if on_truth is not None:
                    on_truth(row)
            k += 1
    finally:
        notifier.stop()


@contextlib.contextmanager
def realtime_in_background(
    ecu: VehicleEcu, bus: can.BusABC, duration_s: float, *, name: str = "vehicle-ecu"
) -> Iterator[threading.Thread]:
    """:func:`run_realtime` on a daemon thread for the ``with`` block (the simulated car beside
    an in-process service on python-can's virtual bus): started on entry, told to stop and
    joined (at most 5 s) on exit, whatever ended the block."""
    stop = threading.Event()
    thread = threading.Thread(
        target=run_realtime,
        args=(ecu, bus, duration_s),
        kwargs={"stop": stop},
        name=name,
        daemon=True,
    )
    thread.start()
    try:
        yield thread
    finally:
        stop.set()
        thread.join(5.0)


class _EcuListener(can.Listener):
    def __init__(self, ecu: VehicleEcu) -> None:
        self.ecu = ecu
        self._lock = threading.Lock()
        self._frames: list[tuple[int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._frames.append((msg.arbitration_id, bytes(msg.data)))

    def drain(self, now_s: float) -> None:
        with self._lock:
            frames, self._frames = self._frames, []
        for arbitration_id, data in frames:
            self.ecu.on_frame(arbitration_id, data, now_s)


def load_script(path: str | Path) -> DriverScript:
    """Read a driver script from TOML: ``initial_speed_mps``, ``[vehicle]``, ``[[event]]``,
    ``[sensors]`` (the fields of :class:`HonestSensors`; arrays for its tuples)."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(
            f"{file}: is not UTF-8 text (byte {error.start}): not a TOML driver script"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{file}: is not valid TOML: {error}") from None
    return script_from_dict(data, str(file))


SCRIPT_KEYS = ("initial_speed_mps", "press_s", "vehicle", "event", "sensors")
"""What a driver script may hold at its top level (anything else is a typo: refused)."""


def _tuples(value: Any) -> Any:
    """TOML arrays (lists), nested ones too, as tuples; anything else as it is."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def script_from_dict(data: dict[str, Any], source: str = "<dict>") -> DriverScript:
    """A :class:`DriverScript` from a parsed TOML table (``source`` names it in errors)."""
    try:
        unknown = sorted(set(data) - set(SCRIPT_KEYS))
        if unknown:
            raise ValueError(f"unknown keys {unknown}; a script holds {', '.join(SCRIPT_KEYS)}")
        try:
            vehicle = VehicleParams(**data.get("vehicle", {}))
        except (TypeError, ValueError) as error:
            raise ValueError(f"vehicle: {error}") from None
        tables = data.get("event", [])
        if isinstance(tables, dict):
            raise ValueError("event: write each event as [[event]] (an array of tables)")
        events = tuple(_event(n, e) for n, e in enumerate(tables, start=1))
        table = data.get("sensors", {})
        if not isinstance(table, dict):
            raise ValueError(f"sensors: must be a table, got {table!r}")
        sensors = HonestSensors(**{k: _tuples(v) for k, v in table.items()})
        return DriverScript(
            initial_speed_mps=data.get("initial_speed_mps", 5.0),
            vehicle=vehicle,
            events=events,
            press_s=data.get("press_s", 0.3),
            sensors=sensors,
        )
    except (TypeError, ValueError) as error:
        raise ValueError(f"{source}: invalid driver script: {error}") from None


def _event(number: int, table: object) -> DriverEvent:
    """The ``number``-th ``[[event]]`` table (1-based), errors prefixed with where it is."""
    if not isinstance(table, dict):
        raise ValueError(f"event {number}: must be a table, got {table!r}")
    try:
        return DriverEvent(**table)
    except TypeError as error:  # an unknown key
        raise ValueError(f"event {number}: {error}") from None
    except ValueError as error:
        raise ValueError(f"event {number} (time_s {table.get('time_s')!r}): {error}") from None
