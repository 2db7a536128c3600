"""What the demo keeps of a drive, in memory that does not grow with its length.

:class:`DemoRecorder` takes every tick the service runs. The summary's figures are
accumulated as the ticks come (exact: counts, extremes, sums; the ride metrics through
:class:`sim.ride_stream.RideAccumulator`), and the figure's series go into a
:class:`DecimatedSeries`: at most ``max_bins`` bins per column, each bin the minimum, maximum
and mean of ``width`` consecutive ticks; when the bins are full, neighbours merge and
``width`` doubles. A one-tick excursion — a sensor excluded for one tick, a fault — survives
in the bins' minimum or maximum however long the drive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rpic_can.cruise import TickResult
from rpic_can.safety import FaultCode, GateState
from sim.metrics import ErrorStats, Settling
from sim.ride import RideMetrics
from sim.ride_stream import RideAccumulator

__all__ = ["DEFAULT_MAX_BINS", "DecimatedSeries", "DemoRecorder", "SeriesView"]

FloatArray = npt.NDArray[np.float64]

DEFAULT_MAX_BINS = 2048
"""Bins per column of the figure's series: more than the figure's width in pixels."""


@dataclass(frozen=True)
class SeriesView:
    """The bins of a :class:`DecimatedSeries`, the one being filled last.

    Attributes:
        time_s: time of each bin's first sample, s.
        low, high, mean: per bin and column (shape ``(bins, columns)``) the minimum, maximum
            and mean of the samples; NaN samples are left out (all NaN: NaN).
        width: samples per bin (a power of two).
        columns: the column names.
    """

    time_s: FloatArray
    low: FloatArray
    high: FloatArray
    mean: FloatArray
    width: int
    columns: tuple[str, ...]

    def column(self, name: str) -> int:
        """The index of column ``name``."""
        return self.columns.index(name)


class DecimatedSeries:
    """Samples of a few columns reduced to at most ``max_bins`` bins (see the module doc)."""

    def __init__(self, columns: Sequence[str], max_bins: int = DEFAULT_MAX_BINS) -> None:
        if max_bins < 2 or max_bins % 2:
            raise ValueError(f"max_bins: must be an even number >= 2, got {max_bins}")
        self.columns = tuple(columns)
        self.max_bins = max_bins
        shape = (max_bins, len(self.columns))
        self._time = np.zeros(max_bins)
        self._low = np.full(shape, np.nan)
        self._high = np.full(shape, np.nan)
        self._sum = np.zeros(shape)
        self._finite = np.zeros(shape, dtype=np.int64)
        self.width = 1
        self._bins = 0  # complete bins
        self._fill = 0  # samples in the bin being filled (index ``_bins``)

    @property
    def samples(self) -> int:
        """Samples added so far."""
        return self._bins * self.width + self._fill

    @property
    def stored_bins(self) -> int:
        """Bins holding data (at most ``max_bins``)."""
        return self._bins + (1 if self._fill else 0)

    def add(self, time_s: float, values: Sequence[float]) -> None:
        """One sample: its time (s) and one value per column."""
        row = np.asarray(values, dtype=np.float64)
        if row.shape != (len(self.columns),):
            raise ValueError(f"values: expected {len(self.columns)} columns, got {row.shape}")
        finite = np.isfinite(row)
        i = self._bins
        if self._fill == 0:
            self._time[i] = time_s
            self._low[i] = row
            self._high[i] = row
            self._sum[i] = np.where(finite, row, 0.0)
            self._finite[i] = finite
        else:
            np.fmin(self._low[i], row, out=self._low[i])
            np.fmax(self._high[i], row, out=self._high[i])
            self._sum[i] += np.where(finite, row, 0.0)
            self._finite[i] += finite
        self._fill += 1
        if self._fill == self.width:
            self._fill = 0
            self._bins += 1
            if self._bins == self.max_bins:
                self._halve()

    def _halve(self) -> None:
        half = self.max_bins // 2
        self._time[:half] = self._time[0::2]
        self._low[:half] = np.fmin(self._low[0::2], self._low[1::2])
        self._high[:half] = np.fmax(self._high[0::2], self._high[1::2])
        self._sum[:half] = self._sum[0::2] + self._sum[1::2]
        self._finite[:half] = self._finite[0::2] + self._finite[1::2]
        self._low[half:] = np.nan
        self._high[half:] = np.nan
        self._sum[half:] = 0.0
        self._finite[half:] = 0
        self._bins = half
        self.width *= 2

    def view(self) -> SeriesView:
        """A copy of the bins so far."""
        n = self.stored_bins
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(self._finite[:n] > 0, self._sum[:n] / self._finite[:n], np.nan)
        return SeriesView(
            time_s=self._time[:n].copy(),
            low=self._low[:n].copy(),
            high=self._high[:n].copy(),
            mean=mean,
            width=self.width,
            columns=self.columns,
        )


SPEED_COLUMNS = ("true", "estimate", "reference", "set")
"""Speed columns of the demo series, m/s (true: the simulated car's)."""


class DemoRecorder:
    """The demo's record of a drive: exact summary figures and a bounded figure series.

    Args:
        tick_s: the service's tick, s.
        accel_max_mps2, decel_max_mps2: the comfort envelope the ride is judged by, m/s².
        settle_s: time after an engagement or set-speed change excluded from the settled
            tracking error, s.
        max_bins: bins of the figure series (see :class:`DecimatedSeries`).
        exact_jerk_samples: see :class:`sim.ride_stream.RideAccumulator`.
    """

    def __init__(
        self,
        tick_s: float,
        *,
        accel_max_mps2: float = 2.0,
        decel_max_mps2: float = 3.5,
        settle_s: float = 3.0,
        max_bins: int = DEFAULT_MAX_BINS,
        exact_jerk_samples: int | None = None,
    ) -> None:
        self.tick_s = tick_s
        self.settle_s = settle_s
        self.max_bins = max_bins
        extra = {} if exact_jerk_samples is None else {"exact_jerk_samples": exact_jerk_samples}
        self.ride = RideAccumulator(
            tick_s,
            settle_s=settle_s,
            accel_max_mps2=accel_max_mps2,
            decel_max_mps2=decel_max_mps2,
            **extra,
        )
        self.ride_problem: str | None = None
        self.sensors: tuple[str, ...] = ()
        self.series: DecimatedSeries | None = None
        self.ticks = 0
        self.engaged_ticks = 0
        self.first_time_s = math.nan
        self.last_time_s = math.nan
        self._time_offset_s = 0.0
        self._trusted_ticks: list[int] = []
        self.faults_seen: set[FaultCode] = set()
        # The settled error by sim.metrics's rule, kept apart from the ride judge so that it
        # survives a value the judge rejects.
        self._settling = Settling(tick_s, settle_s)
        self._settled = ErrorStats()

    @property
    def driven_s(self) -> float:
        """Time from the first tick to the end of the last, s (0 before any tick)."""
        return self.last_time_s - self.first_time_s + self.tick_s if self.ticks else 0.0

    @property
    def end_vehicle_s(self) -> float:
        """The end of the last tick on the simulator's clock, s (the figure's time axis)."""
        return self.last_time_s + self._time_offset_s + self.tick_s if self.ticks else 0.0

    @property
    def engaged_share(self) -> float:
        return self.engaged_ticks / self.ticks if self.ticks else math.nan

    @property
    def settled_ticks(self) -> int:
        """Settled ticks so far (:mod:`sim.metrics`)."""
        return self._settled.n

    @property
    def settled_rms_mps(self) -> float:
        """RMS of truth − reference over the demo's settled ticks, m/s (NaN when none)."""
        return self._settled.rms

    @property
    def settled_max_mps(self) -> float:
        """Largest |truth − reference| over the demo's settled ticks, m/s (NaN when none)."""
        return self._settled.max

    @property
    def trusted_share(self) -> dict[str, float]:
        """Per sensor, the share of ticks the fusion trusted it."""
        return {s: n / self.ticks for s, n in zip(self.sensors, self._trusted_ticks, strict=True)}

    def ride_metrics(self) -> RideMetrics | None:
        """The ride so far; None before 2 ticks or after a value the metrics reject."""
        if self.ride_problem is not None or self.ride.ticks < 2:
            return None
        return self.ride.metrics()

    def columns(self) -> tuple[str, ...]:
        return (
            *SPEED_COLUMNS,
            *(f"raw {s}" for s in self.sensors),
            *(f"trusted {s}" for s in self.sensors),
            "request",
            "applied",
            "alpha",
            "alpha bound",
            "state",
            "fault",
        )

    def add(self, result: TickResult, true_speed_mps: float, vehicle_time_s: float) -> None:
        """One tick: the service's result, the car's true speed (m/s) and the simulator's
        clock at that tick (s; the figure's time axis is the simulator's, the script's)."""
        r = result
        if self.ticks == 0:
            self.sensors = r.sensors
            self._trusted_ticks = [0] * len(r.sensors)
            self.series = DecimatedSeries(self.columns(), self.max_bins)
            self.first_time_s = r.time_s
            self._time_offset_s = vehicle_time_s - r.time_s
        assert self.series is not None
        self.ticks += 1
        self.last_time_s = r.time_s
        engaged = r.state is GateState.ENGAGED
        self.engaged_ticks += engaged
        for i, trusted in enumerate(r.trusted):
            self._trusted_ticks[i] += trusted
        if r.fault is not FaultCode.NONE:
            self.faults_seen.add(r.fault)
        if self._settling.step(engaged, r.set_speed_mps)[2]:
            self._settled.add(abs(true_speed_mps - r.reference_mps))
        if self.ride_problem is None:
            try:
                self.ride.add(
                    true_speed_mps, r.reference_mps, r.set_speed_mps, engaged, r.command.torque_nm
                )
            except ValueError as error:
                self.ride_problem = str(error)
        self.series.add(
            r.time_s + self._time_offset_s,
            (
                true_speed_mps,
                r.estimate_mps,
                r.reference_mps,
                r.set_speed_mps,
                *r.speeds_mps,
                *(float(t) for t in r.trusted),
                r.command.torque_nm,
                r.applied_nm,
                r.alpha,
                r.alpha_bound if r.alpha_bound is not None else math.nan,
                float(r.state),
                float(r.fault),
            ),
        )
