"""Set-speed shaping: the driver's set speed becomes a comfortable reference trajectory.

A step of the set speed is turned into a jerk-limited ramp: the reference accelerates at
most ``max_accel_mps2``, brakes at most ``max_decel_mps2``, and changes its acceleration
at most ``max_jerk_mps3``. Approaching the target, the acceleration is bounded by
``sqrt(2 j |Δv|)`` so that it can fall to zero, at the jerk limit, just as the reference
arrives. The controller then tracks ``s(t) = r(t) + α^{t−k} (x̂(k) − r(k))`` over the
planned ``r``, so a set-speed step never demands the impossible (DESIGN.md §2b).

Pure and clock-free: :meth:`ReferenceShaper.advance` moves by a given step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["ReferenceLimits", "ReferenceShaper"]


@dataclass(frozen=True)
class ReferenceLimits:
    """Comfort limits (all > 0): m/s², m/s², m/s³.

    Below ``low_speed_mps`` the jerk limit is ``max_jerk_low_speed_mps3`` (ISO 15622's comfort
    figure is 2.5 m/s³ at speed and 5 m/s³ below 5 m/s); ``low_speed_mps = 0`` disables that.
    """

    max_accel_mps2: float = 2.0
    max_decel_mps2: float = 3.5
    max_jerk_mps3: float = 2.5
    max_jerk_low_speed_mps3: float = 5.0
    low_speed_mps: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "max_accel_mps2",
            "max_decel_mps2",
            "max_jerk_mps3",
            "max_jerk_low_speed_mps3",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        if not (math.isfinite(self.low_speed_mps) and self.low_speed_mps >= 0.0):
            raise ValueError(f"low_speed_mps: must be finite and >= 0, got {self.low_speed_mps}")

    def jerk_at(self, speed_mps: float) -> float:
        """The jerk limit at ``speed_mps``, m/s³."""
        if speed_mps < self.low_speed_mps:
            return self.max_jerk_low_speed_mps3
        return self.max_jerk_mps3

    def within(self, accel_mps2: float, decel_mps2: float, jerk_mps3: float) -> ReferenceLimits:
        """These limits, tightened to at most the given ones (each floored at 0.05)."""
        floor = 0.05
        return ReferenceLimits(
            max_accel_mps2=min(self.max_accel_mps2, max(accel_mps2, floor)),
            max_decel_mps2=min(self.max_decel_mps2, max(decel_mps2, floor)),
            max_jerk_mps3=min(self.max_jerk_mps3, max(jerk_mps3, floor)),
            max_jerk_low_speed_mps3=min(self.max_jerk_low_speed_mps3, max(jerk_mps3, floor)),
            low_speed_mps=self.low_speed_mps,
        )


def _step(
    speed: float, accel: float, target: float, dt: float, limits: ReferenceLimits
) -> tuple[float, float]:
    gap = target - speed
    jerk = limits.jerk_at(speed)
    jerk_dv = jerk * dt
    # The acceleration wanted now: toward the target, bounded so it can still ramp to zero.
    wanted = math.copysign(min(math.sqrt(2.0 * jerk * abs(gap)), 1e9), gap)
    wanted = min(max(wanted, -limits.max_decel_mps2), limits.max_accel_mps2)
    accel = min(max(wanted, accel - jerk_dv), accel + jerk_dv)
    new_speed = speed + accel * dt
    # Never pass the target: arriving ends the manoeuvre.
    if (gap > 0.0 and new_speed >= target) or (gap < 0.0 and new_speed <= target) or gap == 0.0:
        return target, 0.0
    return new_speed, accel


class ReferenceShaper:
    """The reference speed and acceleration, moved toward the set speed within the limits."""

    def __init__(self, limits: ReferenceLimits, speed_mps: float = 0.0) -> None:
        self.limits = limits
        self.reset(speed_mps)

    def reset(self, speed_mps: float, accel_mps2: float = 0.0) -> None:
        """Restart the reference at ``speed_mps`` (e.g. the measured speed on engagement)."""
        if not (math.isfinite(speed_mps) and math.isfinite(accel_mps2)):
            raise ValueError(
                f"speed_mps, accel_mps2: must be finite, got {speed_mps}, {accel_mps2}"
            )
        self.speed_mps = float(speed_mps)
        self.accel_mps2 = float(accel_mps2)

    def advance(
        self, target_mps: float, dt_s: float, limits: ReferenceLimits | None = None
    ) -> float:
        """Move the reference ``dt_s`` seconds toward ``target_mps``; return the new speed.

        ``limits`` replaces :attr:`limits` for this step (a reference governor tightens them to
        what the car can deliver).
        """
        self._check(target_mps, dt_s)
        self.speed_mps, self.accel_mps2 = _step(
            self.speed_mps, self.accel_mps2, target_mps, dt_s, limits or self.limits
        )
        return self.speed_mps

    def plan(
        self,
        target_mps: float,
        steps: int,
        dt_s: float,
        limits: ReferenceLimits | None = None,
    ) -> npt.NDArray[np.float64]:
        """The reference now and ``steps`` periods ahead (``steps + 1`` values), unchanged state."""
        self._check(target_mps, dt_s)
        use = limits or self.limits
        out = np.empty(steps + 1)
        speed, accel = self.speed_mps, self.accel_mps2
        out[0] = speed
        for i in range(1, steps + 1):
            speed, accel = _step(speed, accel, target_mps, dt_s, use)
            out[i] = speed
        return out

    @staticmethod
    def _check(target_mps: float, dt_s: float) -> None:
        if not math.isfinite(target_mps):
            raise ValueError(f"target_mps: must be finite, got {target_mps}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s: must be > 0, got {dt_s}")
