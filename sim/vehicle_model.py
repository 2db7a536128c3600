"""A longitudinal vehicle: the plant the cruise controller drives (DESIGN.md §2b).

Point-mass longitudinal dynamics with a powertrain dead time and a first-order lag::

    m dv/dt = T / r_w − C_rr m g · sgn(v) − ½ ρ C_d A v² − m g sin(grade)
    τ dT/dt = T_req(t − θ) − T,      T_req clipped to [T_min, T_max]

``T`` is the wheel torque actually applied (what the powertrain reports), ``T_req`` the
request (zero when the cruise request is inactive and the driver does nothing), ``θ`` the
dead time (:attr:`VehicleParams.dead_time_s`, 0 by default) after which a request starts to
act; the lag ``τ`` follows it. Speed is kept ≥ 0 (the car does not roll backwards under
braking). Parameters can change during a run — a hill, a heavier load — without the
controller being told: that is the point.

Pure and clock-free: :meth:`LongitudinalVehicle.advance` integrates by a given step.
"""

from __future__ import annotations

import math
import numbers
from collections import deque
from dataclasses import dataclass, fields, replace

__all__ = ["LongitudinalVehicle", "VehicleParams"]

GRAVITY_MPS2 = 9.81
MAX_DEAD_TIME_S = 0.5
"""Largest powertrain dead time :class:`VehicleParams` accepts, s."""
_TIME_TOLERANCE_S = 1e-9
"""Slack when comparing delay-line times (sums of steps are not exact in binary)."""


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
        dead_time_s: powertrain dead time θ, s, in [0, 0.5]: a request starts to act this
            long after it is given (then the lag ``torque_lag_s`` applies). 0: none.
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
    dead_time_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):  # every field is a number: a string or a bool is never coerced
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
        positive = ("mass_kg", "wheel_radius_m", "air_density_kgpm3")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be > 0, got {value}")
        for name in ("rolling_coeff", "drag_area_m2", "torque_lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be >= 0, got {value}")
        if not (math.isfinite(self.dead_time_s) and 0.0 <= self.dead_time_s <= MAX_DEAD_TIME_S):
            raise ValueError(
                f"dead_time_s: must be finite and within [0, {MAX_DEAD_TIME_S}] s, "
                f"got {self.dead_time_s}"
            )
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
    """The vehicle's state (speed, applied torque) and its integration in time.

    Dead time: every :meth:`advance` call stores its request, stamped with the vehicle's own
    clock (the sum of the steps so far), in a delay line. A sub-step of the integration that
    starts at time ``s`` acts on the *latest request given at a time ≤ s − dead_time_s*
    (1 ns tolerance), held over the sub-step; so the effective dead time is ``dead_time_s``
    rounded up to the next sub-step boundary (``dt_s / substeps``), exact when it divides
    ``dead_time_s``. Before any request is that old, the powertrain *holds its applied
    torque* (the lag target is the current ``torque_nm``: 0 N·m for a new vehicle), as a
    powertrain that has not yet received anything keeps doing what it did. With
    ``dead_time_s == 0`` the request acts at once, exactly as without a delay line. The
    history is pruned to what the current ``dead_time_s`` needs; raising ``dead_time_s``
    mid-run acts on the oldest request kept (or holds if there is none that old).
    """

    def __init__(self, params: VehicleParams, speed_mps: float = 0.0) -> None:
        if not (math.isfinite(speed_mps) and speed_mps >= 0.0):
            raise ValueError(f"speed_mps: must be finite and >= 0, got {speed_mps}")
        self.params = params
        self.speed_mps = float(speed_mps)
        self.torque_nm = 0.0  # applied wheel torque
        self.distance_m = 0.0
        self._clock_s = 0.0  # sum of the steps so far, s
        self._requests: deque[tuple[float, float]] = deque()  # (given at s, request N·m)

    def _delayed_request(self, at_s: float, dead_time_s: float) -> float | None:
        """The request acting at ``at_s`` (s), or ``None`` if none is ``dead_time_s`` old."""
        cutoff = at_s - dead_time_s + _TIME_TOLERANCE_S
        requests = self._requests
        while len(requests) >= 2 and requests[1][0] <= cutoff:
            requests.popleft()
        if requests and requests[0][0] <= cutoff:
            return requests[0][1]
        return None

    def advance(self, dt_s: float, request_nm: float, substeps: int = 4) -> None:
        """Integrate ``dt_s`` seconds (s) with the torque request (N·m) held at ``request_nm``.

        The request acts after ``params.dead_time_s`` (see the class docstring), clipped to
        ``[params.torque_min_nm, params.torque_max_nm]`` when it acts.
        """
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s: must be > 0, got {dt_s}")
        if not math.isfinite(request_nm):
            raise ValueError(f"request_nm: must be finite, got {request_nm}")
        p = self.params
        start_s = self._clock_s
        self._requests.append((start_s, float(request_nm)))
        self._clock_s = start_s + dt_s
        target = min(max(request_nm, p.torque_min_nm), p.torque_max_nm)
        delayed = p.dead_time_s > 0.0
        h = dt_s / substeps
        for i in range(substeps):
            if delayed:
                acting = self._delayed_request(start_s + i * h, p.dead_time_s)
                target = (
                    self.torque_nm
                    if acting is None
                    else min(max(acting, p.torque_min_nm), p.torque_max_nm)
                )
            if p.torque_lag_s > 0.0:
                self.torque_nm += (target - self.torque_nm) * (1.0 - math.exp(-h / p.torque_lag_s))
            else:
                self.torque_nm = target
            force = self.torque_nm / p.wheel_radius_m - p.resistance_n(self.speed_mps)
            if self.speed_mps <= 0.0 and force < 0.0:
                force = 0.0  # standing still: brakes and resistance only hold it
            self.speed_mps = max(0.0, self.speed_mps + h * force / p.mass_kg)
            self.distance_m += h * self.speed_mps
        if not delayed:
            while len(self._requests) > 1:  # only the newest can matter if a dead time appears
                self._requests.popleft()
