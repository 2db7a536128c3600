"""A longitudinal vehicle: the plant the cruise controller drives (DESIGN.md §2b).

Point-mass longitudinal dynamics with a first-order powertrain lag::

    m dv/dt = T / r_w − C_rr m g · sgn(v) − ½ ρ C_d A v² − m g sin(grade)
    τ dT/dt = T_req − T,      T_req clipped to [T_min, T_max]

``T`` is the wheel torque actually applied (what the powertrain reports), ``T_req`` the
request (zero when the cruise request is inactive and the driver does nothing). Speed is
kept ≥ 0 (the car does not roll backwards under braking). Parameters can change during a
run — a hill, a heavier load — without the controller being told: that is the point.

Pure and clock-free: :meth:`LongitudinalVehicle.advance` integrates by a given step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

__all__ = ["LongitudinalVehicle", "VehicleParams"]

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the vehicle and its road.

    Attributes:
        mass_kg: vehicle mass including load.
        wheel_radius_m: effective rolling radius.
        rolling_coeff: rolling-resistance coefficient C_rr (dimensionless).
        drag_area_m2: C_d · A, drag coefficient times frontal area.
        air_density_kgpm3: ρ.
        grade_rad: road grade angle (positive uphill).
        torque_lag_s: time constant τ of the powertrain's response to a request.
        torque_min_nm, torque_max_nm: limits of the wheel torque (braking is negative).
    """

    mass_kg: float = 1500.0
    wheel_radius_m: float = 0.31
    rolling_coeff: float = 0.012
    drag_area_m2: float = 0.65
    air_density_kgpm3: float = 1.2
    grade_rad: float = 0.0
    torque_lag_s: float = 0.3
    torque_min_nm: float = -4000.0
    torque_max_nm: float = 2500.0

    def __post_init__(self) -> None:
        positive = ("mass_kg", "wheel_radius_m", "air_density_kgpm3")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be > 0, got {value}")
        for name in ("rolling_coeff", "drag_area_m2", "torque_lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be >= 0, got {value}")
        if not abs(self.grade_rad) < math.pi / 4:
            raise ValueError(f"grade_rad: must be within ±45°, got {self.grade_rad}")
        if not self.torque_min_nm <= 0.0 <= self.torque_max_nm:
            raise ValueError(
                "torque_min_nm, torque_max_nm: need min <= 0 <= max, got "
                f"{self.torque_min_nm}, {self.torque_max_nm}"
            )

    def with_load(self, extra_kg: float) -> VehicleParams:
        """The same vehicle carrying ``extra_kg`` more (negative: unloaded)."""
        return replace(self, mass_kg=self.mass_kg + extra_kg)

    def on_grade(self, percent: float) -> VehicleParams:
        """The same vehicle on a road of ``percent`` grade (rise per run × 100)."""
        return replace(self, grade_rad=math.atan(percent / 100.0))

    def resistance_n(self, speed_mps: float) -> float:
        """Force opposing motion at ``speed_mps`` (rolling + aerodynamic + grade), in N."""
        rolling = self.rolling_coeff * self.mass_kg * GRAVITY_MPS2 if speed_mps > 0.0 else 0.0
        aero = 0.5 * self.air_density_kgpm3 * self.drag_area_m2 * speed_mps * speed_mps
        grade = self.mass_kg * GRAVITY_MPS2 * math.sin(self.grade_rad)
        return rolling + aero + grade

    def steady_torque_nm(self, speed_mps: float) -> float:
        """Wheel torque that holds ``speed_mps`` constant, in N·m."""
        return self.resistance_n(speed_mps) * self.wheel_radius_m


class LongitudinalVehicle:
    """The vehicle's state (speed, applied torque) and its integration in time."""

    def __init__(self, params: VehicleParams, speed_mps: float = 0.0) -> None:
        if not (math.isfinite(speed_mps) and speed_mps >= 0.0):
            raise ValueError(f"speed_mps: must be finite and >= 0, got {speed_mps}")
        self.params = params
        self.speed_mps = float(speed_mps)
        self.torque_nm = 0.0  # applied wheel torque
        self.distance_m = 0.0

    def advance(self, dt_s: float, request_nm: float, substeps: int = 4) -> None:
        """Integrate ``dt_s`` seconds with the torque request held at ``request_nm``."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s: must be > 0, got {dt_s}")
        if not math.isfinite(request_nm):
            raise ValueError(f"request_nm: must be finite, got {request_nm}")
        p = self.params
        target = min(max(request_nm, p.torque_min_nm), p.torque_max_nm)
        h = dt_s / substeps
        for _ in range(substeps):
            if p.torque_lag_s > 0.0:
                self.torque_nm += (target - self.torque_nm) * (1.0 - math.exp(-h / p.torque_lag_s))
            else:
                self.torque_nm = target
            force = self.torque_nm / p.wheel_radius_m - p.resistance_n(self.speed_mps)
            if self.speed_mps <= 0.0 and force < 0.0:
                force = 0.0  # standing still: brakes and resistance only hold it
            self.speed_mps = max(0.0, self.speed_mps + h * force / p.mass_kg)
            self.distance_m += h * self.speed_mps
