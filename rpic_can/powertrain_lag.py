"""The powertrain's response to a torque request, identified online (DESIGN.md §2c).

A powertrain follows the request ``c`` it was sent, after a dead time of ``δ`` ticks, with a
first-order lag::

    T(t+1) − T(t) = γ (c(t − δ) − T(t)),      γ = 1 − exp(−Δt / τ)

Both sides are measured — ``c`` is what the service sent, ``T`` what the powertrain reports —
so ``γ`` is a scalar least-squares problem, well posed whenever the request moves. A bank of
recursive least-squares estimates, one per candidate dead time, runs side by side; the one with
the smallest (exponentially forgotten) residual gives ``δ``. A prior (the estimate's starting
point, weighted like ``prior_weight_nm2`` of data) keeps the answer sensible before the request
has moved. Only ticks on which the request was active are used (the driver's torque is not a
request the service knows).

Pure and clock-free; the bank is three lists of floats, updated every tick (a numpy array of
twenty-odd values costs more in call overhead than in arithmetic there).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["MAX_DEAD_TICKS", "LagEstimate", "LagEstimator"]


@dataclass(frozen=True, slots=True)
class LagEstimate:
    """The identified powertrain response.

    Attributes:
        gain_per_tick: ``γ``, share of the gap to the (delayed) request closed per tick.
        dead_ticks: ``δ``, ticks between a request leaving and the powertrain acting on it.
        tick_s: the tick, s.
    """

    gain_per_tick: float
    dead_ticks: int
    tick_s: float

    @property
    def time_constant_s(self) -> float:
        """``τ = −Δt / ln(1 − γ)``, s (0 for an immediate response)."""
        if self.gain_per_tick >= 1.0:
            return 0.0
        return -self.tick_s / math.log1p(-self.gain_per_tick)

    @property
    def dead_time_s(self) -> float:
        return self.dead_ticks * self.tick_s


MAX_DEAD_TICKS = 200
"""Most dead-time ticks the identification considers (each is a candidate it keeps fitting)."""


class LagEstimator:
    """Recursive least squares for ``γ`` at every dead time from 0 to ``max_dead_ticks``.

    Args:
        tick_s: the service tick, s.
        max_dead_ticks: largest dead time considered, ticks (the bus adds one by itself).
        prior_lag_s: time constant assumed before data, s.
        forgetting: per-tick forgetting factor of the sums, in (0, 1].
        prior_weight_nm2: weight of the prior, in squared N·m of request movement.
        consistency_nm: a tick whose applied torque moved beyond what any considered lag could
            do — past the delayed request or away from it — by more than this (N·m) is not a
            response to the request (the driver's pedal, an intervention) and is not learnt
            from; counted in :attr:`rejected`.
    """

    def __init__(
        self,
        tick_s: float,
        max_dead_ticks: int = 20,
        prior_lag_s: float = 0.3,
        forgetting: float = 0.999,
        prior_weight_nm2: float = 1e4,
        consistency_nm: float = 20.0,
    ) -> None:
        if not (math.isfinite(tick_s) and tick_s > 0.0):
            raise ValueError(f"tick_s: must be finite and > 0, got {tick_s}")
        if not (isinstance(max_dead_ticks, int) and 0 <= max_dead_ticks <= MAX_DEAD_TICKS):
            raise ValueError(
                f"max_dead_ticks: must be an int in [0, {MAX_DEAD_TICKS}], got {max_dead_ticks}"
            )
        if not (math.isfinite(prior_lag_s) and prior_lag_s >= 0.0):
            raise ValueError(f"prior_lag_s: must be finite and >= 0, got {prior_lag_s}")
        if not (math.isfinite(forgetting) and 0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting: must be in (0, 1], got {forgetting}")
        if not (math.isfinite(prior_weight_nm2) and prior_weight_nm2 > 0.0):
            raise ValueError(f"prior_weight_nm2: must be finite and > 0, got {prior_weight_nm2}")
        if not (math.isfinite(consistency_nm) and consistency_nm >= 0.0):
            raise ValueError(f"consistency_nm: must be finite and >= 0, got {consistency_nm}")
        self.tick_s = float(tick_s)
        self.consistency_nm = float(consistency_nm)
        self.rejected = 0
        self.max_dead_ticks = max_dead_ticks
        self.forgetting = float(forgetting)
        self.prior_gain = 1.0 if prior_lag_s == 0.0 else -math.expm1(-tick_s / prior_lag_s)
        self.prior_weight = float(prior_weight_nm2)
        # The smallest γ believed: a 5 s lag (no passenger-car powertrain is that slow).
        self.gain_min = -math.expm1(-tick_s / 5.0)
        self.reset()

    def reset(self) -> None:
        """Forget every observation (the prior remains)."""
        n = self.max_dead_ticks + 1
        self._sxx: list[float] = [self.prior_weight] * n
        self._sxy: list[float] = [self.prior_weight * self.prior_gain] * n
        self._syy: list[float] = [self.prior_weight * self.prior_gain**2] * n
        self._sent: deque[float] = deque(maxlen=n)
        self._last_applied = math.nan
        self.samples = 0
        self._best_cached: tuple[int, float] | None = None

    def observe(self, sent_nm: float, applied_nm: float) -> None:
        """One tick: the request sent on the previous tick (NaN if none was active) and the
        torque the powertrain reports now (NaN if unknown)."""
        previous = self._last_applied
        self._last_applied = applied_nm
        if not math.isfinite(sent_nm) or not math.isfinite(applied_nm):
            self._sent.clear()  # a gap: the delay line restarts
            return
        self._sent.appendleft(sent_nm)  # _sent[j]: request sent j ticks before the latest
        if not math.isfinite(previous) or len(self._sent) < len(self._sxx):
            return
        # T(now) − T(prev) = γ (c(prev − δ) − T(prev)); c(prev − δ) is _sent[δ].
        x = [sent - previous for sent in self._sent]
        y = applied_nm - previous
        # T(now) − T(prev) lies between 0 and x[δ] for a lag with γ in (0, 1]: outside every
        # such range, the torque did not move in response to the request.
        tol = self.consistency_nm
        if y > max(0.0, max(x)) + tol or y < min(0.0, min(x)) - tol:
            self.rejected += 1
            return
        lam = self.forgetting
        # Each sum forgets and takes this tick (and the prior's share of what it forgot).
        prior = (1.0 - lam) * self.prior_weight
        prior_xy = prior * self.prior_gain
        prior_yy = prior * self.prior_gain**2
        yy = y * y
        self._sxx = [lam * s + xi * xi + prior for s, xi in zip(self._sxx, x, strict=True)]
        self._sxy = [lam * s + xi * y + prior_xy for s, xi in zip(self._sxy, x, strict=True)]
        self._syy = [lam * s + yy + prior_yy for s in self._syy]
        self.samples += 1
        self._best_cached = None

    def in_flight(self, count: int) -> list[float]:
        """The last ``count`` requests sent, oldest first (fewer if fewer are known)."""
        items = list(self._sent)[:count]
        items.reverse()
        return items

    def confidence(self, settle_ticks: int = 100) -> float:
        """How far the estimate can be trusted, 0..1: the share of the winning estimate's weight
        that comes from data rather than the prior, times the share of ``settle_ticks`` observed
        (a dead time and a lag only show once the response to a move has had time to come)."""
        best, _ = self._best()
        weight = max(0.0, 1.0 - self.prior_weight / self._sxx[best])
        return weight * min(1.0, self.samples / max(1, settle_ticks))

    def estimate(self) -> LagEstimate:
        """The dead time with the smallest residual and its ``γ`` (clipped to [γ_min, 1])."""
        best, gain = self._best()
        gain = min(max(gain, self.gain_min), 1.0)
        return LagEstimate(gain_per_tick=gain, dead_ticks=best, tick_s=self.tick_s)

    def _best(self) -> tuple[int, float]:
        """The dead time with the smallest residual (the first of equals) and its raw ``γ``
        (kept until the sums change: a control period asks three times)."""
        if self._best_cached is not None:
            return self._best_cached
        gains = [sxy / sxx for sxy, sxx in zip(self._sxy, self._sxx, strict=True)]
        residual = [syy - sxy * g for syy, sxy, g in zip(self._syy, self._sxy, gains, strict=True)]
        best = residual.index(min(residual))
        self._best_cached = (best, gains[best])
        return self._best_cached
