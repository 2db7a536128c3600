"""The car's longitudinal state by its structure, not its parameters (DESIGN.md §2c).

Whatever the car, its speed integrates the wheel torque against the road load::

    v(t+1) = v(t) + Δt (g T(t) − d(t))

with ``T`` the applied wheel torque the powertrain reports (N·m), ``g = 1/(m r_w)`` the unknown
torque-to-acceleration gain (1/(kg·m): slow, bounded by physics) and ``d`` the unknown road load
per unit mass (m/s²: rolling, drag, grade; fast). A Kalman filter on ``[v, g, d]`` at the tick
rate, fed the fused speed and the applied torque, estimates all three. ``g`` and ``d`` follow
random walks of very different sizes, so a hill or a load change goes into ``d`` (a disturbance
observer) and ``g`` only moves where torque varies against the road load's drift — excitation is
implicit. The pole is fixed at 1: drag's own time constant (≈ 130 s) is absorbed by ``d``.

``g`` is projected onto the range that masses and wheel radii allow, and its variance is capped
so that it can always learn again. Below ``standstill_mps`` the model does not hold (brakes and
resistance only hold the car), so ``g`` and ``d`` are not updated there.

Pure and clock-free; plain floats (a 3×3 filter costs less in scalars than in numpy calls).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["EstimatorSettings", "VehicleEstimate", "VehicleEstimator"]


@dataclass(frozen=True)
class EstimatorSettings:
    """Physical bounds and noise levels of the vehicle estimator (one set for every car).

    Attributes:
        mass_min_kg, mass_max_kg: vehicle masses the gain may stand for.
        wheel_radius_min_m, wheel_radius_max_m: wheel radii the gain may stand for.
        speed_noise_mps2_per_s: process noise of ``v`` ((m/s)² per s): what the model misses.
        gain_drift_per_sqrt_s: relative random walk of ``g`` (per √s).
        load_drift_mps2_per_sqrt_s: random walk of ``d`` (m/s² per √s): how fast a hill or a
            load can appear in the road load.
        standstill_mps: below this speed ``g`` and ``d`` are held (−inf: never, for a plant
            whose state may be negative, such as the paper's §5 plants).
        converged_rel_std: ``g`` counts as identified once its std is below this share of it.
        divergence_sigma: an innovation beyond this many standard deviations counts as an outlier.
        divergence_ticks: this many outliers in a row mean the filter has lost the car.
    """

    mass_min_kg: float = 800.0
    mass_max_kg: float = 4000.0
    wheel_radius_min_m: float = 0.25
    wheel_radius_max_m: float = 0.40
    speed_noise_mps2_per_s: float = 1e-4
    gain_drift_per_sqrt_s: float = 0.03
    load_drift_mps2_per_sqrt_s: float = 0.3
    standstill_mps: float = 0.5
    converged_rel_std: float = 0.15
    divergence_sigma: float = 12.0
    divergence_ticks: int = 20

    def __post_init__(self) -> None:
        for name in (
            "mass_min_kg",
            "mass_max_kg",
            "wheel_radius_min_m",
            "wheel_radius_max_m",
            "speed_noise_mps2_per_s",
            "gain_drift_per_sqrt_s",
            "load_drift_mps2_per_sqrt_s",
            "converged_rel_std",
            "divergence_sigma",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        if not self.mass_min_kg < self.mass_max_kg:
            raise ValueError(
                f"mass_min_kg: {self.mass_min_kg} must be below mass_max_kg {self.mass_max_kg}"
            )
        if not self.wheel_radius_min_m < self.wheel_radius_max_m:
            raise ValueError(
                f"wheel_radius_min_m: {self.wheel_radius_min_m} must be below "
                f"wheel_radius_max_m {self.wheel_radius_max_m}"
            )
        if not (self.standstill_mps == -math.inf or 0.0 <= self.standstill_mps < math.inf):
            raise ValueError(f"standstill_mps: must be >= 0 or -inf, got {self.standstill_mps}")
        if not (isinstance(self.divergence_ticks, int) and self.divergence_ticks >= 1):
            raise ValueError(f"divergence_ticks: must be an int >= 1, got {self.divergence_ticks}")

    @property
    def gain_min(self) -> float:
        """Smallest physical ``g = 1/(m r_w)``, 1/(kg·m)."""
        return 1.0 / (self.mass_max_kg * self.wheel_radius_max_m)

    @property
    def gain_max(self) -> float:
        """Largest physical ``g``, 1/(kg·m)."""
        return 1.0 / (self.mass_min_kg * self.wheel_radius_min_m)


@dataclass(frozen=True)
class VehicleEstimate:
    """The filter's belief now.

    Attributes:
        speed_mps: filtered speed.
        gain: ``g = 1/(m r_w)``, 1/(kg·m) (acceleration per N·m of wheel torque).
        load_mps2: road load per unit mass ``d``, m/s² (positive: slows the car).
        speed_var, gain_var, load_var: their variances.
        converged: the gain's relative std is below ``converged_rel_std``.
    """

    speed_mps: float
    gain: float
    load_mps2: float
    speed_var: float
    gain_var: float
    load_var: float
    converged: bool

    @property
    def gain_rel_std(self) -> float:
        """Standard deviation of ``g`` as a share of ``g``."""
        return math.sqrt(self.gain_var) / self.gain


class VehicleEstimator:
    """Kalman filter on ``[v, g, d]``; see the module docstring.

    Args:
        settings: bounds and noise levels.
        tick_s: the filter's step (the service tick), s.
    """

    def __init__(self, settings: EstimatorSettings, tick_s: float) -> None:
        if not (math.isfinite(tick_s) and tick_s > 0.0):
            raise ValueError(f"tick_s: must be finite and > 0, got {tick_s}")
        self.settings = settings
        self.tick_s = float(tick_s)
        s = settings
        # Geometric middle of the range; its std covers the range.
        self._g0 = math.sqrt(s.gain_min * s.gain_max)
        self._pgg0 = (0.5 * (s.gain_max - s.gain_min)) ** 2
        self._pgg_max = self._pgg0
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, keep_gain: bool = False) -> None:
        """Forget the speed and the road load (and the gain unless ``keep_gain``)."""
        if not keep_gain or not getattr(self, "_started", False):
            self._g = self._g0
            self._pgg = self._pgg0
        self._v = math.nan
        self._d = 0.0
        self._pvv = self._pvg = self._pvd = self._pgd = 0.0
        self._pdd = 1.0
        self._started = False
        self._outliers = 0
        self.diverged = False

    @property
    def started(self) -> bool:
        """A speed has been seen since the last reset."""
        return self._started

    def estimate(self) -> VehicleEstimate:
        """The current belief (speed NaN before the first measurement)."""
        return VehicleEstimate(
            speed_mps=self._v,
            gain=self._g,
            load_mps2=self._d,
            speed_var=self._pvv,
            gain_var=self._pgg,
            load_var=self._pdd,
            converged=self._started
            and math.sqrt(self._pgg) < self.settings.converged_rel_std * self._g,
        )

    # ------------------------------------------------------------------ one tick
    def step(self, speed_mps: float, speed_var: float, applied_nm: float) -> bool:
        """Predict over the last tick with ``applied_nm``, then update with the fused speed.

        Args:
            speed_mps: the fused speed now (NaN: no measurement this tick, predict only).
            speed_var: its variance, (m/s)² (> 0).
            applied_nm: wheel torque the powertrain applied over the last tick (NaN: unknown,
                the filter restarts from the next measurement).

        Returns:
            False when the filter has lost the car this tick (non-finite, or
            ``divergence_ticks`` outliers in a row); it has then restarted itself and
            :attr:`diverged` is set until the next :meth:`reset`.
        """
        if not math.isfinite(applied_nm):
            keep = self._started
            self.reset(keep_gain=keep)
            return True
        measured = math.isfinite(speed_mps) and math.isfinite(speed_var) and speed_var > 0.0
        if not self._started:
            if measured:
                self._v = float(speed_mps)
                self._pvv = float(speed_var)
                self._started = True
            return True
        self._predict(float(applied_nm))
        if measured and not self._update(float(speed_mps), float(speed_var)):
            self.reset(keep_gain=False)
            self.diverged = True
            return False
        return True

    def _predict(self, torque_nm: float) -> None:
        s, dt = self.settings, self.tick_s
        moving = self._v > s.standstill_mps
        a = dt * torque_nm if moving else 0.0  # ∂v'/∂g
        b = -dt if moving else 0.0  # ∂v'/∂d
        if moving:
            self._v += dt * (self._g * torque_nm - self._d)
        else:
            # Standing or creeping: the car moves with the torque but does not roll back.
            self._v = max(0.0, self._v + dt * (self._g * torque_nm - self._d))
        pvv, pvg, pvd, pgg, pgd, pdd = (
            self._pvv,
            self._pvg,
            self._pvd,
            self._pgg,
            self._pgd,
            self._pdd,
        )
        fvv = pvv + a * pvg + b * pvd
        fvg = pvg + a * pgg + b * pgd
        fvd = pvd + a * pgd + b * pdd
        self._pvv = fvv + a * fvg + b * fvd + s.speed_noise_mps2_per_s * dt
        self._pvg = fvg
        self._pvd = fvd
        if moving:
            self._pgg = min(pgg + (s.gain_drift_per_sqrt_s * self._g) ** 2 * dt, self._pgg_max)
            self._pdd = pdd + s.load_drift_mps2_per_sqrt_s**2 * dt
        else:  # hold g and d (and keep their uncertainty) while the model does not apply
            self._pvg = self._pvd = 0.0

    def _update(self, z: float, r: float) -> bool:
        s = self.settings
        innovation = z - self._v
        pvv, pvg, pvd = self._pvv, self._pvg, self._pvd
        total = pvv + r
        if not (math.isfinite(innovation) and math.isfinite(total) and total > 0.0):
            return False
        if innovation * innovation > s.divergence_sigma**2 * total:
            self._outliers += 1
            if self._outliers >= s.divergence_ticks:
                return False
        else:
            self._outliers = 0
        kv, kg, kd = pvv / total, pvg / total, pvd / total
        self._v += kv * innovation
        self._g += kg * innovation
        self._d += kd * innovation
        self._pvv -= kv * pvv
        self._pvg -= kv * pvg
        self._pvd -= kv * pvd
        self._pgg -= kg * pvg
        self._pgd -= kg * pvd
        self._pdd -= kd * pvd
        # Project the gain onto its physical range; keep the covariance positive.
        self._g = min(max(self._g, s.gain_min), s.gain_max)
        self._pgg = max(self._pgg, (1e-4 * self._g) ** 2)
        self._pvv = max(self._pvv, 1e-12)
        self._pdd = max(self._pdd, 1e-12)
        return math.isfinite(self._v) and math.isfinite(self._d) and math.isfinite(self._g)
