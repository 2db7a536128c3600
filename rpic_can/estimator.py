"""The car's longitudinal state by its structure, not its parameters (DESIGN.md §2c).

Whatever the car, its speed integrates the wheel torque against the road load::

    v(t+1) = v(t) + Δt (g T(t) − d(t))

with ``T`` the applied wheel torque the powertrain reports (N·m), ``g = 1/(m r_w)`` the unknown
torque-to-acceleration gain (1/(kg·m): slow, bounded by physics) and ``d`` the unknown road load
per unit mass (m/s²: rolling, drag, grade; fast). A Kalman filter on ``[v, g, d, ḋ]`` at the
tick rate, fed the fused speed and the applied torque, estimates them (``ḋ``, the road load's
rate, follows a grade that changes over a vertical curve without lag). ``g`` and ``d`` follow
random walks of very different sizes, so a hill or a load change goes into ``d`` (a disturbance
observer) and ``g`` only moves where torque varies against the road load's drift — excitation is
implicit. The pole is fixed at 1: drag's own time constant (≈ 130 s) is absorbed by ``d``.

``g`` is projected onto the range that masses and wheel radii allow, and its variance is capped
so that it can always learn again. Below ``standstill_mps`` the model does not hold (brakes and
resistance only hold the car), so ``g`` and ``d`` are not updated there.

Pure and clock-free; a 4×4 filter in numpy.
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
        load_rate_drift_mps3_per_sqrt_s: random walk of the road load's rate ``ḋ`` (m/s³ per
            √s): a grade that changes over a vertical curve is a ramp of ``d``, followed
            without lag and extrapolated over the plan.
        load_rate_var0: initial variance of ``ḋ``, (m/s³)².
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
    load_rate_drift_mps3_per_sqrt_s: float = 0.1
    load_rate_var0: float = 0.01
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
            "load_rate_drift_mps3_per_sqrt_s",
            "load_rate_var0",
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


@dataclass(frozen=True, slots=True)
class VehicleEstimate:
    """The filter's belief now.

    Attributes:
        speed_mps: filtered speed.
        gain: ``g = 1/(m r_w)``, 1/(kg·m) (acceleration per N·m of wheel torque).
        load_mps2: road load per unit mass ``d``, m/s² (positive: slows the car).
        speed_var, gain_var, load_var: their variances.
        converged: the gain's relative std is below ``converged_rel_std``.
        load_rate_mps3: the road load's rate of change ``ḋ``, m/s³.
    """

    speed_mps: float
    gain: float
    load_mps2: float
    speed_var: float
    gain_var: float
    load_var: float
    converged: bool
    load_rate_mps3: float = 0.0

    @property
    def gain_rel_std(self) -> float:
        """Standard deviation of ``g`` as a share of ``g``."""
        return math.sqrt(self.gain_var) / self.gain


class VehicleEstimator:
    """Kalman filter on ``[v, g, d, ḋ]``; see the module docstring.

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
        # State and covariance as plain floats (a 4×4 in numpy costs more in call overhead than
        # in arithmetic at the tick rate).
        self._x: list[float] = [0.0] * 4
        self._p: list[list[float]] = [[float(i == j) for j in range(4)] for i in range(4)]
        self._started = False
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, keep_gain: bool = False) -> None:
        """Forget the speed and the road load (and the gain unless ``keep_gain``)."""
        started = self._started
        g, pgg = (self._x[1], self._p[1][1]) if keep_gain and started else (self._g0, self._pgg0)
        self._x = [math.nan, float(g), 0.0, 0.0]
        diagonal = (0.0, float(pgg), 1.0, float(self.settings.load_rate_var0))
        self._p = [[diagonal[i] if i == j else 0.0 for j in range(4)] for i in range(4)]
        self._started = False
        self._outliers = 0
        self.diverged = False
        self._estimate: VehicleEstimate | None = None

    @property
    def started(self) -> bool:
        """A speed has been seen since the last reset."""
        return self._started

    def estimate(self) -> VehicleEstimate:
        """The current belief (speed NaN before the first measurement); the same object
        until the next :meth:`step` or :meth:`reset` (a control period asks four times)."""
        if self._estimate is not None:
            return self._estimate
        x, p = self._x, self._p
        g, pgg = x[1], p[1][1]
        self._estimate = VehicleEstimate(
            speed_mps=float(x[0]),
            gain=g,
            load_mps2=float(x[2]),
            speed_var=p[0][0],
            gain_var=pgg,
            load_var=p[2][2],
            converged=self._started and math.sqrt(pgg) < self.settings.converged_rel_std * g,
            load_rate_mps3=float(x[3]),
        )
        return self._estimate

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
        self._estimate = None
        if not math.isfinite(applied_nm):
            self.reset(keep_gain=self._started)
            return True
        measured = math.isfinite(speed_mps) and math.isfinite(speed_var) and speed_var > 0.0
        if not self._started:
            if measured:
                self._x[0] = float(speed_mps)
                self._p[0][0] = float(speed_var)
                self._started = True
            return True
        self._predict(float(applied_nm))
        if measured and not self._update(float(speed_mps), float(speed_var)):
            self.reset(keep_gain=False)
            self.diverged = True
            return False
        return True

    def _predict(self, torque_nm: float) -> None:
        s, dt, x, p = self.settings, self.tick_s, self._x, self._p
        if not x[0] > s.standstill_mps:
            # Standing or creeping: the car moves with the torque but does not roll back; g and
            # d (and their uncertainty) are held while the model does not apply.
            x[0] = max(0.0, x[0] + dt * (x[1] * torque_nm - x[2]))
            for i in (1, 2, 3):
                p[0][i] = p[i][0] = 0.0
            p[0][0] += s.speed_noise_mps2_per_s * dt
            return
        v, g, d, rate = x
        x[0] = v + dt * (g * torque_nm - d)
        x[2] = d + dt * rate
        # P ← F P Fᵀ + Q with F = I + a e₀e₁ᵀ − dt e₀e₂ᵀ + dt e₂e₃ᵀ, a = dt·T; in scalars
        # (a 4×4 product in numpy costs more in call overhead than in arithmetic).
        a = dt * torque_nm
        (p00, p01, p02, p03), (_, p11, p12, p13), (_, _, p22, p23), (_, _, _, p33) = p
        # Rows after F (row 0 += a·row 1 − dt·row 2; row 2 += dt·row 3).
        r0 = (
            p00 + a * p01 - dt * p02,
            p01 + a * p11 - dt * p12,
            p02 + a * p12 - dt * p22,
            p03 + a * p13 - dt * p23,
        )
        r2 = (p02 + dt * p03, p12 + dt * p13, p22 + dt * p23, p23 + dt * p33)
        # Columns after Fᵀ (column 0 += a·column 1 − dt·column 2; column 2 += dt·column 3).
        n00 = r0[0] + a * r0[1] - dt * r0[2]
        n01 = r0[1]
        n02 = r0[2] + dt * r0[3]
        n03 = r0[3]
        n11 = p11
        n12 = p12 + dt * p13
        n13 = p13
        n22 = r2[2] + dt * r2[3]
        n23 = r2[3]
        n33 = p33
        n00 += s.speed_noise_mps2_per_s * dt
        n11 = min(n11 + (s.gain_drift_per_sqrt_s * g) ** 2 * dt, self._pgg_max)
        n22 += s.load_drift_mps2_per_sqrt_s**2 * dt
        n33 += s.load_rate_drift_mps3_per_sqrt_s**2 * dt
        self._p = [
            [n00, n01, n02, n03],
            [n01, n11, n12, n13],
            [n02, n12, n22, n23],
            [n03, n13, n23, n33],
        ]

    def _update(self, z: float, r: float) -> bool:
        s, x, p = self.settings, self._x, self._p
        innovation = z - x[0]
        rows = p
        column = [rows[0][0], rows[1][0], rows[2][0], rows[3][0]]
        total = column[0] + r
        if not (math.isfinite(innovation) and math.isfinite(total) and total > 0.0):
            return False
        if innovation * innovation > s.divergence_sigma**2 * total:
            self._outliers += 1
            if self._outliers >= s.divergence_ticks:
                return False
        else:
            self._outliers = 0
        gain = [c / total for c in column]
        state = [v + k * innovation for v, k in zip(x, gain, strict=True)]
        cov = [[rows[i][j] - gain[i] * column[j] for j in range(4)] for i in range(4)]
        # Project the gain onto its physical range; keep the covariance positive.
        state[1] = min(max(state[1], s.gain_min), s.gain_max)
        cov[1][1] = max(cov[1][1], (1e-4 * state[1]) ** 2)
        for i in (0, 2, 3):
            cov[i][i] = max(cov[i][i], 1e-12)
        self._x = state
        self._p = cov
        return all(math.isfinite(v) for v in state)
