"""Honest sensors on a real car (issue 15): the daemon's whole path on the simulated car.

Each cause of honest disagreement (sim.honest_drives) is driven through the daemon's own
CruiseControl (sim.closed_loop), once with the honest-sensor compensation and once without
(the fusion as it was): with it, every honest sensor is trusted on at least 60 % of the ticks on
which it is valid and the fused speed stays within 0.2 m/s of the truth at p99 (issue 15's
targets); without it, the same drive fails, so these tests can fail.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from rpic_can.cruise import make_controller
from rpic_can.loop import ControlLoop
from rpic_can.safety import GateState
from sim.closed_loop import SimulatedTick, simulate
from sim.ecu import SensorAttack
from sim.fleet import get_car
from sim.honest_drives import TUNNEL_S, detection_delay_s, honest_config, honest_drive

TRUSTED_MIN = 0.60
FUSED_P99_MAX_MPS = 0.2
FROM_S = 2.0  # the first ticks: the messages debounce, nothing is fused yet


@functools.cache
def _run(
    cause: str, compensation: bool, attack: SensorAttack | None = None, seed: int = 3
) -> tuple[SimulatedTick, ...]:
    car = get_car("nominal")
    config = honest_config(cause, car, compensation=compensation)
    drive = honest_drive(cause, car)
    return tuple(
        simulate(
            config,
            drive.script,
            drive.duration_s,
            seed=seed,
            controller=make_controller(config),
            attacks=(attack,) if attack is not None else (),
        )
    )


def _trusted_share(rows: tuple[SimulatedTick, ...]) -> dict[str, float]:
    """Per sensor: trusted ticks over the ticks on which it was valid (from ``FROM_S``)."""
    sensors = rows[0].result.sensors
    trusted = np.zeros(len(sensors))
    valid = np.zeros(len(sensors))
    for r in rows:
        if r.result.time_s < FROM_S:
            continue
        for i, (speed, ok) in enumerate(zip(r.result.speeds_mps, r.result.trusted, strict=True)):
            valid[i] += math.isfinite(speed)
            trusted[i] += ok
    pairs = zip(sensors, trusted, valid, strict=True)
    return {s: float(t / v) if v else math.nan for s, t, v in pairs}


def _detected_s(rows: tuple[SimulatedTick, ...], index: int, start_s: float) -> float:
    """Detection delay (sim.honest_drives.detection_delay_s): excluded on 90 % of 0.5 s."""
    return detection_delay_s(
        [r.result.time_s for r in rows], [not r.result.trusted[index] for r in rows], start_s
    )


def _fused_p99(rows: tuple[SimulatedTick, ...]) -> float:
    errors = [
        abs(r.result.estimate_mps - r.true_speed_mps) for r in rows if r.result.time_s >= FROM_S
    ]
    return float(np.percentile(errors, 99))


CAUSES = ["tyres", "curves", "slip", "gnss-latency", "tunnel", "all"]


@pytest.mark.parametrize("cause", CAUSES)
def test_with_honest_sensors_the_fused_speed_stays_true(cause: str) -> None:
    assert _fused_p99(_run(cause, True)) <= FUSED_P99_MAX_MPS


@pytest.mark.parametrize("cause", CAUSES)
def test_honest_sensors_stay_trusted(cause: str) -> None:
    shares = _trusted_share(_run(cause, True))
    assert min(shares.values()) >= TRUSTED_MIN, shares


@pytest.mark.parametrize("cause", ["tyres", "curves", "slip"])
def test_without_the_compensation_the_same_drive_fails(cause: str) -> None:
    """The check above is not vacuous: the fusion without compensation fails it on the same
    drive (a 2 % tyre is trusted on a few % of ticks; a bend or slip moves the fused speed)."""
    rows = _run(cause, False)
    shares = _trusted_share(rows)
    assert min(shares.values()) < TRUSTED_MIN or _fused_p99(rows) > FUSED_P99_MAX_MPS


def test_a_bend_does_not_make_an_honest_wheel_look_corrupted() -> None:
    """In the 50 m bends alone, the inner and outer wheels stay trusted as often as on a
    straight road (within 10 points), compensated by the yaw rate."""
    bends = [(12.0, 19.0), (40.0, 48.0), (85.0, 94.0)]

    def in_bend(t: float) -> bool:
        return any(a <= t < b for a, b in bends)

    rows = [r for r in _run("curves", True) if in_bend(r.result.time_s)]
    straight = [r for r in _run("ideal", True) if in_bend(r.result.time_s)]
    for i, name in enumerate(rows[0].result.sensors[:4]):
        share = np.mean([r.result.trusted[i] for r in rows])
        reference = np.mean([r.result.trusted[i] for r in straight])
        assert share >= reference - 0.10, (name, share, reference)


def test_detection_means_excluded_on_most_ticks_of_a_window() -> None:
    times = [k * 0.01 for k in range(300)]
    # Left out on every third tick before 1.0 s (as the paper's rule does to honest sensors),
    # then on 19 ticks of 20.
    excluded = [k % 3 == 0 if t < 1.0 else k % 20 != 0 for k, t in enumerate(times)]
    # the window is 90 % excluded once at most 8 % of it lies before 1.0 s: at 1.46 s
    assert detection_delay_s(times, excluded, 0.0) == pytest.approx(1.46, abs=0.011)
    assert detection_delay_s(times, [k % 3 == 0 for k in range(300)], 0.0) == math.inf


def test_a_gnss_outage_does_not_fault_the_car() -> None:
    rows = _run("tunnel", True)
    engaged_from = next(r.result.time_s for r in rows if r.result.state is GateState.ENGAGED)
    assert engaged_from < TUNNEL_S[0]
    in_tunnel = [r for r in rows if TUNNEL_S[0] + 0.5 <= r.result.time_s < TUNNEL_S[1]]
    assert in_tunnel and all(not math.isfinite(r.result.speeds_mps[4]) for r in in_tunnel)
    assert all(r.result.state is GateState.ENGAGED for r in rows if r.result.time_s > engaged_from)
    assert {r.result.fault.name for r in rows} == {"NONE"}


ATTACK_SEEDS = (1, 2, 3, 4)
"""The cold-start attack is judged on several seeds: on one, a p99 near its bound passes or
fails by the noise's luck."""
LIE_FROM_S = 30.0
"""When the 1 m/s liar starts: braking from 27 to 15 m/s, slip and latency at their largest."""


def _cold_liar(sensor: str, seed: int) -> tuple[SimulatedTick, ...]:
    """The all-at-once drive from a cold start, ``sensor`` lying by +1 m/s from LIE_FROM_S."""
    return _run("all", True, SensorAttack(sensor, "bias", 1.0, LIE_FROM_S), seed)


@pytest.mark.parametrize("sensor", ["FL", "RL", "GNSS"])
def test_a_1_mps_bias_is_still_excluded_within_a_second_among_honest_sensors(sensor: str) -> None:
    """With every honest imperfection on, a 1 m/s bias that starts at 30 s (while braking from
    27 to 15 m/s, slip and latency at their largest) is detected within 1 s — excluded on 90 %
    of the ticks of a 0.5 s window (the paper's rule leaves honest sensors out of a third of
    the ticks, so "the first tick it is left out" would be ≈ 0 for anything) — on each of
    ``ATTACK_SEEDS``, from a cold start."""
    for seed in ATTACK_SEEDS:
        rows = _cold_liar(sensor, seed)
        index = rows[0].result.sensors.index(sensor)
        assert _detected_s(rows, index, LIE_FROM_S) <= 1.0, seed


@pytest.mark.parametrize("sensor", ["FL", "RL", "GNSS"])
def test_a_1_mps_liar_among_honest_sensors_gains_nothing(sensor: str) -> None:
    """The same liar gains nothing: the fused speed stays within the honest bound (0.2 m/s at
    p99) after it starts, on each of ``ATTACK_SEEDS``.

    (FL is also the wheel whose tyre is 2 % large: a liar there can widen its own tolerance to
    the 2 % cap over ``disagreement_time_s`` and is then trusted on some ticks, with a small
    weight; what it can move the fused speed by is what this bounds. On FL this was a strict
    xfail, 0.18-0.25 m/s over seeds 1-8, until the 10 Hz GNSS speed, held for up to 90 ms
    while the lie starts in braking, was carried forward by its age in ticks: 0.17-0.19 m/s
    since.)"""
    for seed in ATTACK_SEEDS:
        after = tuple(r for r in _cold_liar(sensor, seed) if r.result.time_s >= LIE_FROM_S)
        assert _fused_p99(after) <= FUSED_P99_MAX_MPS, seed


@functools.lru_cache(maxsize=1)
def _learnt_on_an_earlier_drive() -> tuple[tuple[str, object], ...]:
    """The calibration the daemon keeps (``compensation.state_path``) after one cold drive
    with every honest imperfection, as it would restore it at its next start."""
    car = get_car("nominal")
    config = honest_config("all", car)
    drive = honest_drive("all", car)
    loops: list[ControlLoop] = []
    simulate(config, drive.script, drive.duration_s, seed=11, on_loop=loops.append)
    return tuple(loops[0].cruise.calibration.state().items())


@pytest.mark.parametrize("sensor", ["FL", "RL"])
def test_with_the_calibration_kept_from_an_earlier_drive_a_liar_gains_nothing(
    sensor: str,
) -> None:
    """Starting from the calibration of one earlier drive (the tyres learnt), a 1 m/s bias on
    a wheel is excluded within 1 s and the fused speed stays within 0.2 m/s at p99 after it."""
    car = get_car("nominal")
    config = honest_config("all", car)
    drive = honest_drive("all", car)
    rows = tuple(
        simulate(
            config,
            drive.script,
            drive.duration_s,
            seed=3,
            attacks=(SensorAttack(sensor, "bias", 1.0, LIE_FROM_S),),
            calibration=dict(_learnt_on_an_earlier_drive()),
        )
    )
    index = rows[0].result.sensors.index(sensor)
    assert _detected_s(rows, index, LIE_FROM_S) <= 1.0
    after = tuple(r for r in rows if r.result.time_s >= LIE_FROM_S)
    assert _fused_p99(after) <= FUSED_P99_MAX_MPS
