"""The paper's first-order plant and its whitened sensor array (eq. 1).

``x(k+1) = a x(k) + b u(k) + w(k)`` with ``w ~ N(μ, σ)`` (σ is a variance) and input
saturation to ``[u_min, u_max]``; sensors ``y = c x + v (+ d)`` with ``v ~ N(0, I)``: the
readings are already whitened, as the paper states them, so ``c`` are the whitened gains.
The state is in "state units" (the paper's §5.2 uses km/h; the daemon uses m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = ["FirstOrderPlant", "SensorArray"]


@dataclass(frozen=True)
class FirstOrderPlant:
    """``x(k+1) = a x(k) + b sat(u(k)) + w(k)``, ``w ~ N(mu, sigma)``.

    Attributes:
        a: state pole (dimensionless; > 1 is unstable).
        b: input gain, state units per input unit.
        mu: process-noise mean, state units per step.
        sigma: process-noise variance, (state units)² per step (≥ 0).
        u_min, u_max: actuator limits in input units (±inf: none).
    """

    a: float
    b: float
    mu: float
    sigma: float
    u_min: float = -math.inf
    u_max: float = math.inf

    def __post_init__(self) -> None:
        for name in ("a", "b", "mu", "sigma"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value}")
        if self.sigma < 0.0:
            raise ValueError(f"sigma: process-noise variance must be >= 0, got {self.sigma}")
        if math.isnan(self.u_min) or math.isnan(self.u_max) or self.u_min > self.u_max:
            raise ValueError(f"u_min, u_max: need u_min <= u_max, got {self.u_min}, {self.u_max}")

    def saturate(self, u: float) -> float:
        """The input the actuator actually applies for a request ``u`` (input units)."""
        return min(max(u, self.u_min), self.u_max)

    def step(self, x: float, u_applied: float, noise: float) -> float:
        """Next state from state ``x``, applied input and a standard-normal draw ``noise``."""
        return self.a * x + self.b * u_applied + self.mu + math.sqrt(self.sigma) * noise


@dataclass(frozen=True)
class SensorArray:
    """Whitened sensors ``y_i = c_i x + v_i`` with unit-variance noise.

    Attributes:
        gains: ``c_i``, whitened measurement gains (1 / state unit), one per sensor.
    """

    gains: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.gains) < 1:
            raise ValueError("gains: need at least one sensor")
        if not all(math.isfinite(g) and g != 0.0 for g in self.gains):
            raise ValueError(f"gains: every gain must be finite and non-zero, got {self.gains}")

    @property
    def n(self) -> int:
        """Number of sensors."""
        return len(self.gains)

    @property
    def c(self) -> FloatArray:
        """The gains as an array (a fresh copy)."""
        return np.asarray(self.gains, dtype=np.float64)

    def measure(self, x: float, noise: FloatArray) -> FloatArray:
        """Clean readings ``c x + v`` for the state ``x`` and standard-normal draws ``noise``."""
        if noise.shape != (self.n,):
            raise ValueError(f"noise: need {self.n} draws, got shape {noise.shape}")
        result: FloatArray = self.c * x + noise
        return result
