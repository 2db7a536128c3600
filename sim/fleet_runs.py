"""Run cruise controllers on the fleet and judge each run (shared by the benchmark and the tests).

Every run is :func:`sim.closed_loop.simulate` — the daemon's own
:class:`~rpic_can.cruise.CruiseControl`, codec, validity layer and gate, only the controller
swapped — on one car of :mod:`sim.fleet`
with its gate limits (:func:`sim.fleet.fleet_config`), then :func:`sim.ride.ride_metrics` on the
ground truth. Controllers are named: ``rpic`` (the daemon's default, the vehicle form),
``paper-window`` (the paper's literal window regression), and the baselines of
:mod:`sim.longitudinal` (``pi-ff``, ``pi``, ``deepc``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rpic_can.config import ServiceConfig
from rpic_can.cruise import make_controller
from rpic_can.cruise_controller import CruiseController
from rpic_can.safety import GateState
from sim.closed_loop import SimulatedTick, simulate
from sim.ecu import SensorAttack
from sim.fleet import Car, Drive
from sim.ride import RideMetrics, RideTrace, ride_metrics

__all__ = [
    "CONTROLLERS",
    "FleetRun",
    "controller_factory",
    "median",
    "ride_targets",
    "ride_trace",
    "run_on_car",
    "simulate_on_car",
    "worst",
]

CONTROLLERS = ("rpic", "pi-ff", "pi", "paper-window", "deepc")
"""Every controller the fleet benchmark compares, the daemon's first."""


def controller_factory(name: str) -> Callable[[ServiceConfig], CruiseController]:
    """The constructor of the named controller, given the run's service configuration."""
    if name == "rpic":
        return make_controller
    from sim import longitudinal  # the baselines; imported only when asked for

    def pi_ff(config: ServiceConfig) -> CruiseController:
        return longitudinal.PIFeedforwardController(
            config.loop.tick_s, config.loop.ticks_per_control
        )

    def pi(config: ServiceConfig) -> CruiseController:
        return longitudinal.PIController(config.loop.tick_s, config.loop.ticks_per_control)

    def deepc(config: ServiceConfig) -> CruiseController:
        return longitudinal.DeePCController(config.loop.tick_s, config.loop.ticks_per_control)

    factories: dict[str, Callable[[ServiceConfig], CruiseController]] = {
        "paper-window": longitudinal.paper_window_controller,
        "pi-ff": pi_ff,
        "pi": pi,
        "deepc": deepc,
    }
    if name not in factories:
        raise ValueError(f"controller: expected one of {CONTROLLERS}, got {name!r}")
    return factories[name]


def ride_trace(rows: list[SimulatedTick], tick_s: float) -> RideTrace:
    """The ride judged from a simulated run's ground truth and the service's own record."""
    return RideTrace.from_columns(
        tick_s=tick_s,
        true_speed_mps=[r.true_speed_mps for r in rows],
        reference_mps=[r.result.reference_mps for r in rows],
        set_speed_mps=[r.result.set_speed_mps for r in rows],
        engaged=[r.result.state is GateState.ENGAGED for r in rows],
        request_nm=[r.result.command.torque_nm for r in rows],
        t0_s=rows[0].result.time_s,
    )


@dataclass(frozen=True)
class FleetRun:
    """One controller on one car and drive.

    Attributes:
        controller, car, drive, attack: what ran (attack ``""`` for none).
        metrics: the ride's figures.
        governed_share: share of engaged control periods in which the reference governor held
            the reference (the car could not deliver what the reference asked).
        faults: faults the gate latched during the run (their names).
    """

    controller: str
    car: str
    drive: str
    attack: str
    metrics: RideMetrics
    governed_share: float
    faults: tuple[str, ...]


def run_on_car(
    controller: str,
    car: Car,
    drive: Drive,
    *,
    attack: tuple[str, SensorAttack] | None = None,
    seed: int = 0,
    base: ServiceConfig | None = None,
) -> FleetRun:
    """Simulate ``drive`` on ``car`` with the named controller and judge it."""
    return simulate_on_car(controller, car, drive, attack=attack, seed=seed, base=base)[0]


def simulate_on_car(
    controller: str,
    car: Car,
    drive: Drive,
    *,
    attack: tuple[str, SensorAttack] | None = None,
    seed: int = 0,
    base: ServiceConfig | None = None,
    factory: Callable[[ServiceConfig], CruiseController] | None = None,
) -> tuple[FleetRun, list[SimulatedTick], ServiceConfig]:
    """:func:`run_on_car`, with the simulated ticks and the run's configuration. ``factory``
    builds the controller instead of the named one's (the name then labels the run)."""
    from sim.fleet import fleet_config

    config = fleet_config(car, base)
    ctrl = (factory or controller_factory(controller))(config)
    attacks = (attack[1],) if attack is not None else ()
    rows = simulate(
        config, drive.script, drive.duration_s, attacks=attacks, seed=seed, controller=ctrl
    )
    trace = ride_trace(rows, config.loop.tick_s)
    designed = [r.result for r in rows if r.result.designed]
    governed = sum(1 for r in designed if r.governed)
    faults = tuple(sorted({r.result.fault.name for r in rows if r.result.fault.name != "NONE"}))
    run = FleetRun(
        controller=controller,
        car=car.name,
        drive=drive.name,
        attack=attack[0] if attack is not None else "",
        metrics=ride_metrics(trace),
        governed_share=governed / len(designed) if designed else math.nan,
        faults=faults,
    )
    return run, rows, config


def worst(values: list[float]) -> float:
    """The largest finite value (NaN if none)."""
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def median(values: list[float]) -> float:
    """The median of the finite values (NaN if none)."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def ride_targets(metrics: list[RideMetrics]) -> list[tuple[str, bool]]:
    """Issue 11's targets that hold run by run, judged on the worst of ``metrics`` (finite
    values; none at all is not met): settled error, settled rms, envelope, p99 jerk,
    overshoot. The fleet benchmark adds the nominal car's peak and the baseline comparison."""

    def holds(values: list[float], limit: float) -> bool:
        w = worst(values)
        return math.isfinite(w) and w <= limit

    return [
        ("settled error <= 0.25 m/s", holds([m.settled_max_mps for m in metrics], 0.25)),
        ("settled rms <= 0.04 m/s", holds([m.settled_rms_mps for m in metrics], 0.04)),
        (
            "0 % of time outside the envelope",
            holds([m.outside_envelope_share for m in metrics], 0.0),
        ),
        ("p99 jerk <= 4.5 m/s³", holds([m.jerk_p99_mps3 for m in metrics], 4.5)),
        ("overshoot <= 0.3 m/s", holds([m.overshoot_mps for m in metrics], 0.3)),
    ]
