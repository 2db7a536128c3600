"""Set-speed shaping: the driver's set speed becomes a comfortable reference trajectory.

A step of the set speed is turned into a jerk-limited ramp: the reference accelerates at
most ``max_accel_mps2``, brakes at most ``max_decel_mps2``, and changes its acceleration
at most ``max_jerk_mps3``. Approaching the target, the acceleration is bounded by the
discrete form of ``sqrt(2 j |Δv|)`` so that it falls to zero, at the jerk limit, just as the
reference arrives: the arrival is within the jerk limit too. The ramp then goes through the
powertrain's identified delay (:class:`ReferenceShaper`), and the controller tracks
``s(t) = r(t) + α^{t−k} (x̂(k) − r(k))`` over the planned ``r``, so a set-speed step never
demands the impossible (DESIGN.md §2b).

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


def _landing_accel(gap: float, jerk_dv: float, dt: float) -> float:
    """The largest acceleration (m/s², ≥ 0) toward a target ``gap`` m/s away from which the
    reference, lowering it by ``jerk_dv`` every step of ``dt`` s, still arrives without
    passing the target.

    With ``a = (n + f)·jerk_dv`` (``n`` whole, ``0 ≤ f < 1``) the steps ``a, a − jerk_dv, …,
    f·jerk_dv`` cover ``dt·((n + 1)·a − jerk_dv·n(n + 1)/2)``; ``n`` is the largest with
    ``jerk_dv·dt·n(n + 1)/2 ≤ gap``. The discrete form of ``sqrt(2 j gap)``: the continuous one,
    stepped, arrives with a leftover acceleration that a snap to zero turns into a jerk spike.
    """
    unit = jerk_dv * dt  # m/s: what the last step before arrival covers, at one jerk step
    n = math.floor((math.sqrt(1.0 + 8.0 * gap / unit) - 1.0) / 2.0)
    while n > 0 and unit * n * (n + 1) / 2.0 > gap:  # floating-point guard
        n -= 1
    return (gap / dt + jerk_dv * n * (n + 1) / 2.0) / (n + 1)


def _step(
    speed: float, accel: float, target: float, dt: float, limits: ReferenceLimits
) -> tuple[float, float]:
    gap = target - speed
    if gap == 0.0:  # arrived: nothing moves (the common case at cruise, 20 times a plan)
        return target, 0.0
    jerk = limits.jerk_at(speed)
    jerk_dv = jerk * dt
    # The acceleration wanted now: toward the target, bounded so it can still ramp to zero at
    # the jerk limit by the time the reference arrives.
    wanted = math.copysign(min(_landing_accel(abs(gap), jerk_dv, dt), 1e9), gap)
    wanted = min(max(wanted, -limits.max_decel_mps2), limits.max_accel_mps2)
    accel = min(max(wanted, accel - jerk_dv), accel + jerk_dv)
    new_speed = speed + accel * dt
    # Never pass the target: arriving ends the manoeuvre (with at most one jerk step left).
    if (gap > 0.0 and new_speed >= target) or (gap < 0.0 and new_speed <= target):
        return target, 0.0
    return new_speed, accel


def _follow(filtered: float, start: float, end: float, dt: float, lag_s: float) -> float:
    """``filtered`` after ``dt`` s of a first-order lag (time constant ``lag_s``, s) whose input
    moves on a straight line from ``start`` to ``end`` (the exact solution, so the lag is
    ``lag_s`` whatever the step); ``lag_s = 0`` follows at once."""
    if lag_s <= 0.0:
        return end
    slope_lag = (end - start) / dt * lag_s
    return end - slope_lag + (filtered - start + slope_lag) * math.exp(-dt / lag_s)


def _check_lag(lag_s: float) -> None:
    if not (math.isfinite(lag_s) and lag_s >= 0.0):
        raise ValueError(f"lag_s: must be finite and >= 0 s, got {lag_s}")


class ReferenceShaper:
    """The reference speed and acceleration, moved toward the set speed within the limits.

    Two speeds: the *shaped* one (:attr:`shaped_mps`, accelerating at :attr:`accel_mps2`), the
    jerk-limited ramp to the set speed; and the one the car is asked to follow
    (:attr:`speed_mps`), the shaped one through a first-order lag of ``lag_s``: the
    powertrain's own delay, when it is known. A car whose acceleration follows its torque
    request through that lag follows it exactly with a request that moves like the shaped
    acceleration — within the jerk limit — so the plan has no delay to catch up on (catching up
    is what jolts). With ``lag_s = 0`` both speeds are the same.
    """

    def __init__(self, limits: ReferenceLimits, speed_mps: float = 0.0) -> None:
        self.limits = limits
        self.reset(speed_mps)

    def reset(self, speed_mps: float, accel_mps2: float = 0.0, lag_s: float = 0.0) -> None:
        """Restart the reference at ``speed_mps`` (e.g. the measured speed on engagement),
        moving at ``accel_mps2``: the shaped speed starts ``accel_mps2 · lag_s`` ahead, so that
        the followed one starts with that acceleration."""
        if not (math.isfinite(speed_mps) and math.isfinite(accel_mps2)):
            raise ValueError(
                f"speed_mps, accel_mps2: must be finite, got {speed_mps}, {accel_mps2}"
            )
        _check_lag(lag_s)
        self.speed_mps = float(speed_mps)
        self.accel_mps2 = float(accel_mps2)
        self.shaped_mps = float(speed_mps) + float(accel_mps2) * lag_s

    def advance(
        self,
        target_mps: float,
        dt_s: float,
        limits: ReferenceLimits | None = None,
        lag_s: float = 0.0,
    ) -> float:
        """Move the reference ``dt_s`` seconds toward ``target_mps``; return the followed speed.

        ``limits`` replaces :attr:`limits` for this step (a reference governor tightens them to
        what the car can deliver); ``lag_s`` is the powertrain's delay, s.
        """
        self._check(target_mps, dt_s)
        _check_lag(lag_s)
        before = self.shaped_mps
        self.shaped_mps, self.accel_mps2 = _step(
            before, self.accel_mps2, target_mps, dt_s, limits or self.limits
        )
        self.speed_mps = _follow(self.speed_mps, before, self.shaped_mps, dt_s, lag_s)
        return self.speed_mps

    def plan(
        self,
        target_mps: float,
        steps: int,
        dt_s: float,
        limits: ReferenceLimits | None = None,
        lag_s: float = 0.0,
    ) -> npt.NDArray[np.float64]:
        """The followed reference now and ``steps`` periods ahead (``steps + 1`` values),
        unchanged state."""
        self._check(target_mps, dt_s)
        _check_lag(lag_s)
        use = limits or self.limits
        out = np.empty(steps + 1)
        shaped, accel, speed = self.shaped_mps, self.accel_mps2, self.speed_mps
        out[0] = speed
        for i in range(1, steps + 1):
            before = shaped
            shaped, accel = _step(shaped, accel, target_mps, dt_s, use)
            speed = _follow(speed, before, shaped, dt_s, lag_s)
            out[i] = speed
        return out

    @staticmethod
    def _check(target_mps: float, dt_s: float) -> None:
        if not math.isfinite(target_mps):
            raise ValueError(f"target_mps: must be finite, got {target_mps}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s: must be > 0, got {dt_s}")
