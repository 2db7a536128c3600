"""What an engineer would otherwise use: plain fusion rules and a PI speed controller.

* :func:`fuse_mean` — least squares over all sensors (the MMSE estimate when nobody lies);
* :func:`fuse_median` — the weighted median of the sensors' state readings ``y_i / c_i``
  with weights ``c_i²`` (robust, but with no test and no notion of which sensors to drop);
* :class:`PIController` — a PI controller on the fused state with conditional-integration
  anti-windup, with one fixed set of gains (:data:`PI_GAINS`) tuned once on the stable §5.1
  plant (``a = 0.8``) and used everywhere (see :mod:`sim.tuning` for how).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

__all__ = ["PI_GAINS", "FusedState", "PIController", "PIGains", "fuse_mean", "fuse_median"]

# Asymptotic efficiency of the median relative to the mean under Gaussian noise.
_MEDIAN_EFFICIENCY = 2.0 / math.pi


@dataclass(frozen=True)
class FusedState:
    """An estimate from a fusion rule that trusts the sensors in ``mask``.

    Attributes:
        estimate: state estimate, state units.
        information: the estimate's inverse variance, 1 / (state units)².
        mask: True for the sensors the rule used.
    """

    estimate: float
    information: float
    mask: BoolArray


def fuse_mean(y: FloatArray, c: FloatArray) -> FusedState:
    """Least squares over every sensor: ``x̂ = cᵀy / cᵀc``, information ``cᵀc``."""
    info = float(c @ c)
    if info <= 0.0:
        raise ValueError("c: all gains are zero, the measurements carry no information")
    return FusedState(float(c @ y) / info, info, np.ones(c.size, dtype=bool))


def fuse_median(y: FloatArray, c: FloatArray) -> FusedState:
    """Weighted median of ``y_i / c_i`` (weights ``c_i²``); information ``(2/π) cᵀc``.

    The information is the large-sample value for Gaussian noise; the rule uses every sensor.
    """
    if y.shape != c.shape or y.ndim != 1:
        raise ValueError(f"y, c: need two 1-D arrays of one length, got {y.shape}, {c.shape}")
    if np.any(c == 0.0):
        raise ValueError("c: the median needs every gain non-zero")
    readings = y / c
    weights = c * c
    order = np.argsort(readings)
    cum = np.cumsum(weights[order])
    half = 0.5 * cum[-1]
    i = int(np.searchsorted(cum, half))
    if math.isclose(float(cum[i]), half) and i + 1 < order.size:
        estimate = 0.5 * float(readings[order[i]] + readings[order[i + 1]])
    else:
        estimate = float(readings[order[i]])
    info = _MEDIAN_EFFICIENCY * float(weights.sum())
    return FusedState(estimate, info, np.ones(c.size, dtype=bool))


@dataclass(frozen=True)
class PIGains:
    """Gains of ``u = kp e + ki Σe`` with ``e = r − x̂`` (input units per state unit)."""

    kp: float
    ki: float


# Tuned once by sim.tuning.tune_pi (default grid, seeds 1000..1019) on disturbance-stable
# (a = 0.8, paper fusion, no attack): mean RMS error 0.896. The grid point with the smallest
# mean RMS error after the warm-up; see docs/paper-reproduction.md.
PI_GAINS = PIGains(kp=0.8, ki=0.05)


class PIController:
    """Discrete PI on the fused state, clipped to ``[u_min, u_max]``, with anti-windup.

    Anti-windup by conditional integration: the error is integrated only when the output is
    not saturated, or when integrating moves it back out of saturation.
    """

    def __init__(
        self, gains: PIGains = PI_GAINS, u_min: float = -math.inf, u_max: float = math.inf
    ) -> None:
        if not (math.isfinite(gains.kp) and math.isfinite(gains.ki)):
            raise ValueError(f"gains: must be finite, got {gains}")
        if math.isnan(u_min) or math.isnan(u_max) or u_min > u_max:
            raise ValueError(f"u_min, u_max: need u_min <= u_max, got {u_min}, {u_max}")
        self.gains = gains
        self.u_min = u_min
        self.u_max = u_max
        self.integral = 0.0

    def reset(self) -> None:
        """Forget the integral."""
        self.integral = 0.0

    def step(self, estimate: float, setpoint: float) -> float:
        """The input for the estimate ``x̂(k)`` and reference ``r(k)`` (state units)."""
        error = setpoint - estimate
        candidate = self.integral + error
        raw = self.gains.kp * error + self.gains.ki * candidate
        clipped = min(max(raw, self.u_min), self.u_max)
        unwinding = (raw > self.u_max and error < 0.0) or (raw < self.u_min and error > 0.0)
        if raw == clipped or unwinding:
            self.integral = candidate
        out = self.gains.kp * error + self.gains.ki * self.integral
        return min(max(out, self.u_min), self.u_max)
