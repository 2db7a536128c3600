"""Ride metrics of a drive computed tick by tick, in bounded memory.

:class:`RideAccumulator` takes one sample a tick and gives, at any time, the
:class:`~sim.ride.RideMetrics` that :func:`sim.ride.ride_metrics` gives over every sample so
far (the definitions are :mod:`sim.ride`'s; its window lengths and checks are reused, not
copied). It keeps a ring of the last 2 s of speeds, running extremes, counts and sums, the
manoeuvre under way and one entry per manoeuvre — a fixed amount of memory — plus the |jerk|
samples for the exact 99th percentile: 8 bytes per fully engaged tick, up to
``exact_jerk_samples`` of them (``2**20``: 2.9 h at 100 Hz, 8 MB). Past that they go into a
fixed log-spaced histogram and the percentile is good to 0.05 % (:attr:`jerk_p99_exact`
becomes False).

Extremes, counts, reach times and overshoot equal the batch values bit for bit; the sums
behind the RMS figures and the torque activity are taken in tick order, where numpy sums
pairwise, so those agree to rounding (≈ 1e-12 relative).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from sim.metrics import ErrorStats, Settling
from sim.ride import (
    _ACCEL_WINDOW_S,
    _BRAKE_WINDOW_S,
    _JERK_PERCENTILE,
    _JERK_WINDOW_S,
    RideMetrics,
    _check_params,
    _check_tick,
    _window_ticks,
    min_reach_time_s,
)

__all__ = ["EXACT_JERK_SAMPLES", "RideAccumulator"]

EXACT_JERK_SAMPLES = 1 << 20
"""|jerk| samples kept for the exact 99th percentile before a histogram takes over."""

_HIST_LOW_MPS3 = 1e-6
_HIST_HIGH_MPS3 = 1e6
_HIST_RATIO = 1.001  # neighbouring edges: a bin is 0.1 % wide, its middle within 0.05 %


class _LogHistogram:
    """Counts of values ≥ 0 in bins ``[edge_i, edge_i·1.001)`` from 1e-6 to 1e6 (≈ 28k bins),
    one bin below and one above."""

    def __init__(self) -> None:
        self._log_low = math.log(_HIST_LOW_MPS3)
        self._log_ratio = math.log(_HIST_RATIO)
        self._inner = math.ceil(math.log(_HIST_HIGH_MPS3 / _HIST_LOW_MPS3) / self._log_ratio)
        self.counts = np.zeros(self._inner + 2, dtype=np.int64)

    def add(self, values: np.ndarray) -> None:
        safe = np.maximum(values, _HIST_LOW_MPS3 * 0.5)
        inner = np.floor((np.log(safe) - self._log_low) / self._log_ratio).astype(np.int64) + 1
        index = np.where(values < _HIST_LOW_MPS3, 0, np.clip(inner, 1, self._inner + 1))
        np.add.at(self.counts, index, 1)

    def value_at_rank(self, rank: int, maximum: float) -> float:
        """The middle of the bin holding the ``rank``-th smallest value (0-based)."""
        cumulative = np.cumsum(self.counts)
        b = int(np.searchsorted(cumulative, rank, side="right"))
        if b == 0:
            return _HIST_LOW_MPS3 / 2.0
        if b > self._inner:
            return maximum
        low = math.exp(self._log_low + (b - 1) * self._log_ratio)
        return min(low * math.sqrt(_HIST_RATIO), maximum)


class RideAccumulator:
    """:func:`sim.ride.ride_metrics` fed one tick at a time (arguments as there).

    Call :meth:`add` once a tick, in order, then :meth:`metrics` whenever a result is wanted
    (it does not change the state; more ticks may follow).
    """

    def __init__(
        self,
        tick_s: float,
        *,
        settle_s: float = 3.0,
        accel_max_mps2: float = 2.0,
        decel_max_mps2: float = 3.5,
        envelope_tol_mps2: float = 0.1,
        reach_band_mps: float = 0.3,
        envelope_jerk_mps3: float = 2.5,
        exact_jerk_samples: int = EXACT_JERK_SAMPLES,
    ) -> None:
        self.tick_s = _check_tick(tick_s)
        _check_params(
            settle_s=settle_s,
            accel_max_mps2=accel_max_mps2,
            decel_max_mps2=decel_max_mps2,
            envelope_tol_mps2=envelope_tol_mps2,
            reach_band_mps=reach_band_mps,
            envelope_jerk_mps3=envelope_jerk_mps3,
        )
        if exact_jerk_samples < 1:
            raise ValueError(f"exact_jerk_samples: must be >= 1, got {exact_jerk_samples}")
        dt = self.tick_s
        self.accel_max_mps2 = accel_max_mps2
        self.decel_max_mps2 = decel_max_mps2
        self.envelope_tol_mps2 = envelope_tol_mps2
        self.reach_band_mps = reach_band_mps
        self.envelope_jerk_mps3 = envelope_jerk_mps3
        self.exact_jerk_samples = exact_jerk_samples
        self._settling = Settling(dt, settle_s)
        self._n05 = _window_ticks(_ACCEL_WINDOW_S, dt)
        self._n2 = _window_ticks(_BRAKE_WINDOW_S, dt)
        self._n01 = _window_ticks(_JERK_WINDOW_S, dt)
        self._ring = [math.nan] * (max(self._n05, self._n2, self._n01 + 1) + 1)
        self.ticks = 0
        self._prev_engaged = False
        self._prev_set = math.nan
        self._run = 0  # engaged ticks in a row, this one included
        self._settled = ErrorStats()
        self._engaged = ErrorStats()
        self._mean05_max = -math.inf
        self._mean05_min = math.inf
        self._mean05_n = 0
        self._outside_n = 0
        self._mean2_min = math.inf
        self._jerk_max = -math.inf
        self._jerk_n = 0
        self._jerk: array[float] | None = array("d")
        self._jerk_hist: _LogHistogram | None = None
        self._prev_request = math.nan
        self._tv = 0.0
        self._change_times: list[float] = []
        self._reach: list[float] = []
        self._reach_min: list[float] = []
        self._overshoot = 0.0
        # The manoeuvre under way: start tick, target, direction, or None.
        self._open: tuple[int, float, float] | None = None
        self._open_reach = math.nan
        self._open_reach_tick = -1  # the tick it first came within the reach band (-1: not yet)

    @property
    def jerk_p99_exact(self) -> bool:
        """False once the |jerk| samples outgrew ``exact_jerk_samples`` (a histogram since)."""
        return self._jerk_hist is None

    @property
    def stored_samples(self) -> int:
        """Per-tick values held (the |jerk| samples): at most ``exact_jerk_samples``."""
        return len(self._jerk) if self._jerk is not None else 0

    def add(
        self,
        true_speed_mps: float,
        reference_mps: float,
        set_speed_mps: float,
        engaged: bool,
        request_nm: float,
    ) -> None:
        """One tick (units as :class:`sim.ride.RideTrace`); ValueError on a value it rejects."""
        k = self.ticks
        v = float(true_speed_mps)
        ref = float(reference_mps)
        target = float(set_speed_mps)
        request = float(request_nm)
        eng = bool(engaged)
        for name, value in (("true_speed_mps", v), ("request_nm", request)):
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value} at index {k}")
        if eng and not math.isfinite(ref):
            raise ValueError(f"reference_mps: must be finite on engaged ticks, got {ref} at {k}")
        if math.isinf(target):
            raise ValueError(f"set_speed_mps: must be finite or NaN, got {target} at index {k}")
        dt = self.tick_s
        ring = self._ring
        size = len(ring)
        ring[k % size] = v
        rising, changed, settled = self._settling.step(eng, target)
        self._run = self._run + 1 if eng else 0

        if eng:
            err = abs(v - ref)
            self._engaged.add(err)
            if settled:
                self._settled.add(err)
        if self._run >= self._n05 + 1:
            mean = (v - ring[(k - self._n05) % size]) / (self._n05 * dt)
            self._mean05_max = max(self._mean05_max, mean)
            self._mean05_min = min(self._mean05_min, mean)
            self._mean05_n += 1
            tol = self.envelope_tol_mps2
            if mean > self.accel_max_mps2 + tol or mean < -self.decel_max_mps2 - tol:
                self._outside_n += 1
        if self._run >= self._n2 + 1:
            mean = (v - ring[(k - self._n2) % size]) / (self._n2 * dt)
            self._mean2_min = min(self._mean2_min, mean)
        n01 = self._n01
        if self._run >= n01 + 2:
            now = (v - ring[(k - n01) % size]) / (n01 * dt)
            before = (ring[(k - 1) % size] - ring[(k - 1 - n01) % size]) / (n01 * dt)
            self._add_jerk(abs((now - before) / dt))
        if eng and self._prev_engaged:
            self._tv += abs(request - self._prev_request)

        # Manoeuvres: an event or a disengaged tick ends the one under way; an engagement or
        # an engaged set-speed change to a finite set speed starts one.
        if self._open is not None and (rising or changed or not eng):
            self._close()
        if (rising or (changed and eng)) and not math.isnan(target):
            previous = self._prev_set if k > 0 else math.nan
            if not rising and math.isfinite(previous):
                direction = float(np.sign(target - previous))
            else:
                direction = float(np.sign(target - v))
            self._open = (k, target, direction)
            self._open_reach = math.nan
            self._open_reach_tick = -1
            self._change_times.append(k * dt)
            self._reach_min.append(
                min_reach_time_s(
                    v,
                    target,
                    accel_max_mps2=self.accel_max_mps2,
                    decel_max_mps2=self.decel_max_mps2,
                    jerk_max_mps3=self.envelope_jerk_mps3,
                    band_mps=self.reach_band_mps,
                )
            )
        if self._open is not None:
            start, goal, direction = self._open
            if self._open_reach_tick < 0 and abs(v - goal) <= self.reach_band_mps:
                self._open_reach = k * dt - start * dt
                self._open_reach_tick = k
            judged = (
                self._open_reach_tick < 0
                or k <= self._open_reach_tick + self._settling.settle_ticks
            )
            if direction != 0.0 and judged:
                self._overshoot = max(self._overshoot, direction * (v - goal))

        self._prev_engaged = eng
        self._prev_set = target
        self._prev_request = request
        self.ticks = k + 1

    def _add_jerk(self, value: float) -> None:
        self._jerk_max = max(self._jerk_max, value)
        self._jerk_n += 1
        if self._jerk is not None:
            self._jerk.append(value)
            if len(self._jerk) <= self.exact_jerk_samples:
                return
            self._jerk_hist = _LogHistogram()
            self._jerk_hist.add(np.frombuffer(self._jerk, dtype=np.float64))
            self._jerk = None
            return
        assert self._jerk_hist is not None
        self._jerk_hist.add(np.array([value]))

    def _close(self) -> None:
        self._reach.append(self._open_reach)
        self._open = None

    def _jerk_p99(self) -> float:
        if self._jerk_n == 0:
            return math.nan
        if self._jerk is not None:
            return float(
                np.percentile(np.frombuffer(self._jerk, dtype=np.float64), _JERK_PERCENTILE)
            )
        assert self._jerk_hist is not None
        rank = (self._jerk_n - 1) * _JERK_PERCENTILE / 100.0
        low = math.floor(rank)
        a = self._jerk_hist.value_at_rank(low, self._jerk_max)
        b = self._jerk_hist.value_at_rank(min(low + 1, self._jerk_n - 1), self._jerk_max)
        return a + (rank - low) * (b - a)

    def metrics(self) -> RideMetrics:
        """The metrics of the ticks so far (ValueError before 2 ticks, as a RideTrace)."""
        if self.ticks < 2:
            raise ValueError(f"time_s: need at least 2 samples, got {self.ticks}")
        dt = self.tick_s
        reach = [*self._reach, *([self._open_reach] if self._open is not None else [])]
        ratios = [
            r / m for r, m in zip(reach, self._reach_min, strict=True) if math.isfinite(r) and m > 0
        ]
        engaged_s = float(self._engaged.n) * dt
        return RideMetrics(
            settled_max_mps=self._settled.max,
            settled_rms_mps=self._settled.rms,
            settled_ticks=self._settled.n,
            peak_error_mps=self._engaged.max,
            rms_error_mps=self._engaged.rms,
            engaged_s=engaged_s,
            accel_05_max_mps2=self._mean05_max if self._mean05_n else math.nan,
            accel_05_min_mps2=self._mean05_min if self._mean05_n else math.nan,
            brake_2s_min_mps2=self._mean2_min if math.isfinite(self._mean2_min) else math.nan,
            outside_envelope_share=self._outside_n / self._mean05_n if self._mean05_n else math.nan,
            jerk_p99_mps3=self._jerk_p99(),
            jerk_max_mps3=self._jerk_max if self._jerk_n else math.nan,
            torque_tv_nm_per_s=self._tv / engaged_s if engaged_s > 0.0 else math.nan,
            change_times_s=tuple(self._change_times),
            reach_times_s=tuple(reach),
            reach_min_s=tuple(self._reach_min),
            reach_ratio_worst=max(ratios) if ratios else math.nan,
            reach_missed=sum(1 for r in reach if math.isnan(r)),
            overshoot_mps=self._overshoot,
        )
