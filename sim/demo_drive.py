"""The demo's drive and the ``--attack`` spec: what the simulated car is asked to do.

Apart from :mod:`sim.demo` (which runs the service beside the car) so that a process that only
drives the car — ``python -m sim vehicle`` — does not import the service, its controller and
SciPy to read its options: in the emulated HIL VM every import costs about forty times what it
costs here, and the car's start was most of a drive's set-up.
"""

from __future__ import annotations

import math

from sim.ecu import DriverEvent, DriverScript, SensorAttack

__all__ = [
    "ATTACK_KINDS",
    "ATTACK_START_S",
    "KIND_ALIASES",
    "SENSORS",
    "DemoOptionError",
    "attack_kind",
    "demo_script",
    "describe_attack",
    "parse_attack",
]

ATTACK_START_S = 10.0
"""When an ``--attack`` starts unless it says ``@START``, s on the simulator's clock."""

SENSORS = ("FL", "FR", "RL", "RR", "GNSS")
"""The sensors an attack can take over (the four wheel-speed sensors and the GNSS)."""

ATTACK_KINDS: dict[str, str] = {
    "bias": "adds MAG m/s",
    "ramp": "adds MAG m/s per second since the start",
    "freeze": "repeats the reading it had at the start (MAG optional, ignored)",
    "gaussian": "adds zero-mean Gaussian noise of standard deviation MAG m/s (>= 0)",
    "scale": "multiplies the reading by MAG (>= 0)",
}
"""Attack kinds → what the attacked sensor then reports (the names of ``python -m sim``)."""

KIND_ALIASES = {"noise": "gaussian"}
"""Other names accepted for a kind."""

_NON_NEGATIVE = {"gaussian": "a standard deviation (m/s)", "scale": "a factor"}


class DemoOptionError(ValueError):
    """A demo option is wrong; the message names the option (as on the command line) and why."""


def demo_script() -> DriverScript:
    """The demo's drive (times in s)."""
    return DriverScript(
        initial_speed_mps=5.0,
        events=(
            DriverEvent(1.0, driver_speed_mps=9.0),
            DriverEvent(6.0, engage=True, set_speed_mps=20.0),
            DriverEvent(25.0, grade_percent=4.0),
            DriverEvent(35.0, extra_load_kg=600.0),
            DriverEvent(42.0, set_speed_mps=14.0),
            DriverEvent(50.0, accel_s=2.0),
            DriverEvent(55.0, set_speed_mps=22.0),
        ),
    )


def _kinds_text() -> str:
    return " ".join(ATTACK_KINDS)


def _finite(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DemoOptionError(f"--attack: {what} {text!r} in {spec!r} is not a number") from None
    if not math.isfinite(value):
        raise DemoOptionError(f"--attack: {what} in {spec!r} must be finite, got {text!r}")
    return value


def parse_attack(text: str, start_s: float = ATTACK_START_S) -> SensorAttack:
    """``SENSOR:KIND[:MAG][@START]``, e.g. ``FL:bias:3``, ``gnss:ramp:0.5@20``, ``RR:freeze``.

    Sensor and kind in any case (:data:`SENSORS`, :data:`ATTACK_KINDS`; ``noise`` is taken for
    ``gaussian``); MAG in the kind's unit, finite; START (s, default ``start_s``) >= 0.
    Raises :class:`DemoOptionError` (a ValueError) naming ``--attack`` and what is wrong.
    """
    body, at, start_text = text.partition("@")
    parts = body.split(":")
    if len(parts) not in (2, 3) or not all(p.strip() for p in parts):
        raise DemoOptionError(f"--attack: expected SENSOR:KIND:MAG (e.g. FL:bias:3), got {text!r}")
    sensor = parts[0].strip().upper()
    if sensor not in SENSORS:
        raise DemoOptionError(
            f"--attack: unknown sensor {parts[0]!r} in {text!r}; "
            f"sensors: {' '.join(SENSORS)} (any case)"
        )
    kind = parts[1].strip().lower()
    kind = KIND_ALIASES.get(kind, kind)
    if kind not in ATTACK_KINDS:
        raise DemoOptionError(
            f"--attack: unknown kind {parts[1]!r} in {text!r}; kinds: {_kinds_text()} (any case)"
        )
    if len(parts) == 2 and kind != "freeze":
        raise DemoOptionError(
            f"--attack: {text!r} needs a magnitude: SENSOR:KIND:MAG, e.g. {sensor}:{kind}:3"
        )
    magnitude = _finite(parts[2], "magnitude", text) if len(parts) == 3 else 0.0
    if kind in _NON_NEGATIVE and magnitude < 0.0:
        raise DemoOptionError(
            f"--attack: the magnitude of a {kind} attack is {_NON_NEGATIVE[kind]} and must be "
            f">= 0, got {parts[2]!r} in {text!r}"
        )
    if at:
        start_s = _finite(start_text, "start", text)
    if not (math.isfinite(start_s) and start_s >= 0.0):
        raise DemoOptionError(f"--attack: the start in {text!r} must be >= 0 s, got {start_s:g}")
    try:
        return SensorAttack(sensor, kind, magnitude, start_s)
    except ValueError as error:  # what the simulated ECU refuses (e.g. |MAG| > 1000)
        raise DemoOptionError(f"--attack: {text!r}: {error}") from None


def attack_kind(attack: SensorAttack) -> str:
    """The kind's name as the demo (and ``python -m sim``) calls it."""
    return attack.kind


def describe_attack(attack: SensorAttack) -> str:
    """E.g. ``FL bias +3 m/s from 10 s``."""
    kind = attack_kind(attack)
    m = attack.magnitude
    what = {
        "bias": f"bias {m:+g} m/s",
        "ramp": f"ramp {m:+g} m/s per s",
        "freeze": "freeze",
        "gaussian": f"gaussian noise σ {m:g} m/s",
        "scale": f"scale ×{m:g}",
    }.get(kind, f"{kind} {m:g}")
    return f"{attack.sensor} {what} from {attack.start_s:g} s"
