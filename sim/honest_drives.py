"""Drives with honest sensors as they are on a real car (issue 15), shared by tests and benchmarks.

Each *cause* is one way honest sensors disagree, put on the fleet's 100 s drive
(:func:`sim.fleet.fleet_drive`: set-speed steps 20 → 27 → 15 → 23 → 20 m/s, ±7 % hills, a
load): ``tyres`` (FL 2 % large, RR 2 % small), ``curves`` (left and right bends of 50 m radius,
entered over 2 s clothoids), ``slip`` (front-wheel drive, 0.02 slip per kN·m: ≈ 2 % at 2 m/s²
on the nominal car), ``gnss-latency`` (0.2 s), ``tunnel`` (GNSS without a fix for 5 s) and
``all`` of them at once. :func:`honest_config` is the daemon's configuration a vehicle team
would write for that car: its GNSS receiver's latency is a datasheet figure.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

from rpic_can.config import ServiceConfig
from sim.ecu import DriverEvent
from sim.fleet import Car, Drive, fleet_config, fleet_drive
from sim.sensor_model import HonestSensors

__all__ = [
    "CURVE_RADIUS_M",
    "GNSS_LATENCY_S",
    "HONEST_CAUSES",
    "TUNNEL_S",
    "detection_delay_s",
    "honest_config",
    "honest_drive",
]

CURVE_RADIUS_M = 50.0
GNSS_LATENCY_S = 0.2
TUNNEL_S = (70.0, 75.0)
"""The GNSS outage of the ``tunnel`` cause, s (during the load change on the descent)."""

_CURVES: tuple[tuple[float, float], ...] = (
    (12.0, 1.0 / CURVE_RADIUS_M),
    (17.0, 0.0),
    (40.0, -1.0 / CURVE_RADIUS_M),
    (46.0, 0.0),
    (85.0, 1.0 / CURVE_RADIUS_M),
    (92.0, 0.0),
)
"""(start s, curvature 1/m) of the bends; each is entered and left over 2 s."""

HONEST_CAUSES: dict[str, HonestSensors] = {
    "ideal": HonestSensors(),
    "tyres": HonestSensors(tyre_error=(0.02, 0.0, 0.0, -0.02)),
    "curves": HonestSensors(),
    "slip": HonestSensors(slip_per_knm=0.02, driven_axle="front"),
    "gnss-latency": HonestSensors(gnss_latency_s=GNSS_LATENCY_S),
    "tunnel": HonestSensors(gnss_outages=(TUNNEL_S,)),
    "all": HonestSensors(
        tyre_error=(0.02, 0.0, 0.0, -0.02),
        slip_per_knm=0.02,
        driven_axle="front",
        gnss_latency_s=GNSS_LATENCY_S,
        gnss_outages=(TUNNEL_S,),
    ),
}
"""Every cause by name; ``ideal`` is the simulator's default (Gaussian noise only)."""

_WITH_CURVES = ("curves", "all")


def honest_drive(cause: str, car: Car) -> Drive:
    """The fleet drive of ``car`` with the sensors of ``cause`` (and its bends)."""
    if cause not in HONEST_CAUSES:
        raise ValueError(f"cause: expected one of {sorted(HONEST_CAUSES)}, got {cause!r}")
    drive = fleet_drive(car)
    events = list(drive.script.events)
    if cause in _WITH_CURVES:
        events += [DriverEvent(t, curvature_per_m=k, curvature_ramp_s=2.0) for t, k in _CURVES]
        events.sort(key=lambda e: e.time_s)  # stable: same-time events keep their order
    script = dataclasses.replace(drive.script, sensors=HONEST_CAUSES[cause], events=tuple(events))
    return Drive(f"{drive.name}+{cause}", script, drive.duration_s)


def honest_config(
    cause: str, car: Car, *, compensation: bool = True, base: ServiceConfig | None = None
) -> ServiceConfig:
    """The daemon's configuration for ``car`` (:func:`sim.fleet.fleet_config`) with its GNSS
    receiver's latency declared when the cause has one; ``compensation=False`` turns the
    honest-sensor compensation off (the fusion of today, for comparison)."""
    config = fleet_config(car, base)
    latency = HONEST_CAUSES[cause].gnss_latency_s
    comp = config.compensation.model_copy(
        update={"enabled": compensation, "gnss_latency_s": latency}
    )
    return config.model_copy(update={"compensation": comp})


DETECTION_WINDOW_S = 0.5
DETECTION_SHARE = 0.9


def detection_delay_s(
    times_s: list[float],
    excluded: list[bool],
    start_s: float,
    *,
    window_s: float = DETECTION_WINDOW_S,
    share: float = DETECTION_SHARE,
) -> float:
    """How long after ``start_s`` (s) a sensor is *detected*: the first time at which, over
    the last ``window_s`` (all of it after the start), it was excluded on at least ``share`` of
    the ticks; inf if never.

    ("The first tick it is not trusted" means nothing under the paper's rule, which leaves an
    honest sensor out of about a third of the ticks anyway: it is ≈ 0 for any attack.)
    ``times_s`` are the ticks' times in order, ``excluded`` whether the sensor was not trusted
    on each (a tick on which it was not valid counts as excluded: it was not used).
    """
    recent: deque[tuple[float, bool]] = deque()
    count = 0
    for t, out in zip(times_s, excluded, strict=True):
        if t < start_s:
            continue
        recent.append((t, out))
        count += out
        while recent and recent[0][0] <= t - window_s:
            count -= recent.popleft()[1]
        if t - start_s + 1e-9 >= window_s and count >= share * len(recent):
            return t - start_s
    return math.inf
