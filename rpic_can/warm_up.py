"""A short made-up drive that runs every path of a tick once, before the loop's first deadline.

The first run of a code path costs more than later ones: library code is paged in, symbols are
bound, and an emulator (the HIL VM, QEMU's software CPU) translates machine code the first time it
runs it. LAPACK takes a different path for each size of the planner's free set, so a plan that
first meets a new set of active bounds is such a first run. Measured in the HIL VM by replaying a
recorded cruise drive twice in one process: the slowest tick took 74 ms on the first pass and
17 ms on the second; on the host, 1.1 ms and 0.6 ms. A tick of 0.1 s then started late enough to
skip a deadline. Fusing made-up readings and running made-up control periods, which is what the
warm-up did before, left the whole tick, the command gate, the planner's active-set solve and
the reference's limits unrun.

:func:`synthetic_drive` encodes the input frames of a made-up drive with the codec, feeds them to
a receiver and hands each tick's snapshot to ``step``, closing the loop through a point-mass car
with a lagging powertrain. The drive covers standby, engagement, a step up (a hill, a powertrain
that cannot deliver at first) and a step down that saturate the plan, a lying wheel, the brake
and a resume, a set speed above the limit, a cancel and a resume, and the cruise command going
stale (a fault). ``step`` is run on scratch objects
(:meth:`CruiseControl.warm_up`), so the service's own state is untouched.

Pure: no clock, no bus, no I/O; frames carry the drive's own times.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rpic_can.codec import COUNTER_MODULUS, Codec, SignalValue
from rpic_can.validity import CruiseCommand, Receiver, ReceiveSnapshot

__all__ = ["DRIVE_S", "synthetic_drive"]

DRIVE_S = 14.0
"""Length of the made-up drive, s of its own time (1400 ticks at 100 Hz)."""

_GAIN = 1.0 / (2500.0 * 0.38)  # a 2500 kg car on 0.38 m wheels: m/s² per N·m
_LAG_S = 0.3  # the powertrain's time constant
_LIAR_BIAS_MPS = 3.0
# For the first part of the step up the powertrain applies at most this: the car falls behind
# the reference; catching up on the hill then asks for more than the torque limit, and the plan
# meets its upper bounds (a car that delivers what the plan expects rarely makes it).
_WEAK_POWERTRAIN_NM = 500.0
_HILL = 0.8  # m/s²: an 8 % grade


@dataclass(frozen=True)
class _Driver:
    """What the driver does at one instant of the drive."""

    command: CruiseCommand
    wheel_lies: bool = False
    cruise_silent: bool = False
    torque_cap_nm: float = math.inf  # the powertrain delivers no more than this
    hill_mps2: float = 0.0  # road load of a hill, m/s²


def _driver(t_s: float) -> _Driver:
    if t_s < 0.5:
        return _Driver(CruiseCommand(10.0))
    if t_s < 1.0:
        return _Driver(CruiseCommand(10.0, engage=True))
    if t_s < 3.5:
        return _Driver(CruiseCommand(10.0))
    if t_s < 5.0:  # a step up a hill on a powertrain that cannot deliver: the car falls behind
        return _Driver(CruiseCommand(16.0), torque_cap_nm=_WEAK_POWERTRAIN_NM, hill_mps2=_HILL)
    if t_s < 6.5:  # then it can, and catching up takes more than the torque limit
        return _Driver(CruiseCommand(16.0), hill_mps2=_HILL)
    if t_s < 9.0:  # a step down, then a wheel that lies
        return _Driver(CruiseCommand(4.0), wheel_lies=t_s >= 8.0)
    if t_s < 9.5:
        return _Driver(CruiseCommand(7.0, brake_pressed=True))
    if t_s < 10.0:
        return _Driver(CruiseCommand(7.0, resume=True))
    if t_s < 11.0:  # the frame's largest value: above any configured maximum
        return _Driver(CruiseCommand(math.inf))
    if t_s < 11.5:
        return _Driver(CruiseCommand(12.0, cancel=True))
    if t_s < 12.0:
        return _Driver(CruiseCommand(12.0, resume=True))
    if t_s < 13.0:  # the cruise command goes stale: a fault
        return _Driver(CruiseCommand(12.0), cruise_silent=True)
    return _Driver(CruiseCommand(12.0))


def _signals(
    name: str, speed_mps: float, applied_nm: float, d: _Driver, max_set_mps: float
) -> dict[str, SignalValue]:
    wheel = speed_mps + (_LIAR_BIAS_MPS if d.wheel_lies else 0.0)
    if name == "WHEEL_SPEEDS_FRONT":
        return {"SPEED_FL": wheel, "SPEED_FR": speed_mps}
    if name == "WHEEL_SPEEDS_REAR":
        return {"SPEED_RL": speed_mps, "SPEED_RR": speed_mps}
    if name == "GNSS_SPEED":
        return {"GNSS_SPEED": speed_mps, "GNSS_SPEED_ACCURACY": 0.1, "GNSS_FIX_QUALITY": 1}
    if name == "CRUISE_COMMAND":
        c = d.command
        return {
            "SET_SPEED": min(c.set_speed_mps, max_set_mps),
            "ENGAGE": int(c.engage),
            "CANCEL": int(c.cancel),
            "RESUME": int(c.resume),
            "BRAKE_PRESSED": int(c.brake_pressed),
            "ACCEL_PRESSED": int(c.accel_pressed),
        }
    return {"APPLIED_TORQUE": applied_nm}


_INPUTS = (
    "WHEEL_SPEEDS_FRONT",
    "WHEEL_SPEEDS_REAR",
    "GNSS_SPEED",
    "CRUISE_COMMAND",
    "POWERTRAIN_STATUS",
)


def synthetic_drive(
    codec: Codec,
    receiver: Receiver,
    tick_s: float,
    step: Callable[[ReceiveSnapshot], tuple[float, bool]],
) -> int:
    """Run the made-up drive; returns the number of ticks run.

    Args:
        codec: encodes the input frames (the receiver's own codec).
        receiver: a scratch receiver the frames are fed to.
        tick_s: the loop's tick, s.
        step: one tick of the loop on a scratch cruise control: the snapshot in, the request
            out as ``(torque_nm, active)``.
    """
    if not (math.isfinite(tick_s) and tick_s > 0.0):
        raise ValueError(f"tick_s: must be a finite time > 0 s, got {tick_s!r}")
    limit = codec.signal_range("TORQUE_REQUEST", "TORQUE_REQUEST")
    max_set_mps = codec.signal_range("CRUISE_COMMAND", "SET_SPEED")[1]
    ids = {name: codec.spec(name).frame_id for name in _INPUTS}
    periods = {name: codec.spec(name).period_s for name in _INPUTS}
    due = dict.fromkeys(_INPUTS, 0.0)
    counters = dict.fromkeys(_INPUTS, 0)
    speed, applied, driver_nm = 10.0, 150.0, 150.0
    ticks = round(DRIVE_S / tick_s)
    lag = min(1.0, tick_s / _LAG_S)
    for k in range(ticks):
        now = k * tick_s
        d = _driver(now)
        for name in _INPUTS:
            while due[name] <= now + 1e-9:  # every frame at its DBC cycle time
                stamp, due[name] = due[name], due[name] + periods[name]
                if name == "CRUISE_COMMAND" and d.cruise_silent:
                    continue
                signals = _signals(name, speed, applied, d, max_set_mps)
                receiver.feed(ids[name], codec.encode(name, signals, counters[name]), stamp)
                counters[name] = (counters[name] + 1) % COUNTER_MODULUS
        torque_nm, active = step(receiver.evaluate(now))
        target = torque_nm if active else driver_nm
        target = min(max(target, limit[0]), limit[1], d.torque_cap_nm)
        applied += lag * (target - applied)
        load = 0.15 + 4e-4 * speed * speed + d.hill_mps2
        speed = max(0.0, speed + tick_s * (_GAIN * applied - load))
    return ticks
