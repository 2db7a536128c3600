"""The grade changes of a fleet drive, as the peak-error floor (sim/bounds.py) needs them.

Every grade ramp of a :class:`sim.fleet.Drive` on a :class:`sim.fleet.Car`: the change of road
load per unit mass from the ramp's start, and the car's powertrain limits then (its mass with
any load the drive added, the gate's rate limit, and the torque headroom left around the torque
that held the set speed on the grade before the ramp). Used by ``benchmarks/bench_floor.py`` and
by the tests of the floor, so both judge the same crest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.bounds import PowertrainLimits
from sim.fleet import Car, Drive
from sim.vehicle_model import GRAVITY_MPS2

__all__ = ["AFTER_S", "STEP_S", "GradeChange", "grade_changes", "grade_load_mps2"]

STEP_S = 0.01
"""The floor's step (the service tick), s."""
AFTER_S = 6.0
"""How long after a grade ramp ends the floor's horizon runs, s (ten lags of the slowest car)."""


@dataclass(frozen=True)
class GradeChange:
    """One grade ramp of a drive, as the floor needs it.

    Attributes:
        start_s, end_s: when the ramp starts, and when the next event of the drive comes (the
            window rpic's peak error is measured over), s.
        load_mps2: the change of road load per floor step from the ramp's start, m/s².
        car: the car's gain and limits then (its mass with any load; headroom from the torque
            that holds the set speed on the grade before the ramp).
    """

    start_s: float
    end_s: float
    load_mps2: np.ndarray
    car: PowertrainLimits


def grade_load_mps2(percent: np.ndarray | float) -> np.ndarray:
    """Road load per unit mass of a grade (%), m/s² (as sim/vehicle_model's resistance)."""
    return np.asarray(GRAVITY_MPS2 * np.sin(np.arctan(np.asarray(percent) / 100.0)), dtype=float)


def grade_changes(car: Car, drive: Drive) -> list[GradeChange]:
    """Every grade ramp of ``drive`` on ``car``, with the car's state when it begins."""
    script = drive.script
    vehicle = script.vehicle
    grade = 100.0 * math.tan(vehicle.grade_rad)
    mass = vehicle.mass_kg
    set_speed = math.nan
    changes: list[GradeChange] = []
    events = script.events
    for n, event in enumerate(events):
        if event.set_speed_mps is not None:
            set_speed = event.set_speed_mps
        if event.extra_load_kg is not None:
            mass = vehicle.mass_kg + event.extra_load_kg
        if event.grade_percent is None:
            continue
        if event.grade_ramp_s > 0.0 and math.isfinite(set_speed):
            t = np.arange(round((event.grade_ramp_s + AFTER_S) / STEP_S)) * STEP_S
            fraction = np.clip(t / event.grade_ramp_s, 0.0, 1.0)
            percent = grade + fraction * (event.grade_percent - grade)
            load = grade_load_mps2(percent) - grade_load_mps2(grade)
            params = replace(vehicle, mass_kg=mass).on_grade(grade)
            held = params.steady_torque_nm(set_speed)
            end = events[n + 1].time_s if n + 1 < len(events) else drive.duration_s
            changes.append(
                GradeChange(
                    start_s=event.time_s,
                    end_s=end,
                    load_mps2=load,
                    car=PowertrainLimits(
                        gain_per_nm_kg_m=1.0 / (mass * vehicle.wheel_radius_m),
                        lag_s=vehicle.torque_lag_s,
                        dead_time_s=vehicle.dead_time_s,
                        rate_limit_nm_per_s=car.rate_limit_nm_per_s,
                        torque_down_nm=max(0.0, held - car.torque_min_nm),
                        torque_up_nm=max(0.0, car.torque_max_nm - held),
                    ),
                )
            )
        grade = event.grade_percent
    return changes
