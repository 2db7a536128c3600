"""Figures of merit of one run, computed after the scenario's warm-up.

With the tracking error ``e(k) = x(k) − r(k)``:

* ``divergence_rate`` — the empirical ``Pr[e(k+1)² ≥ e(k)² | e(k)² ≥ η]`` that Corollary 3
  bounds by α*. The step ``k → k+1`` is judged against the reference the step aimed at,
  ``r(k)`` (so a set-point change is not counted as a divergence), and steps into which a
  state disturbance was injected are left out (the disturbance is not the controller's doing).
  ``divergence_count``/``divergence_steps`` give the pooled counts;
* ``contraction_median`` — the median of ``e(k+1)² / e(k)²`` over the same steps
  (the specification asks ``E[·] ≤ α*``);
* ``rms_error`` and ``max_abs_error`` of ``e``; ``max_abs_u`` of the requested input;
* ``acceptance_attacked``/``acceptance_healthy`` — the share of (step, sensor) pairs trusted
  by the fusion among attacked and among healthy ones (NaN when there are none);
* ``controller_exists`` — the share of steps where Corollary 2 holds;
* ``estimate_bias`` and ``estimate_rms`` of ``x̂ − x``;
* ``theta1_final`` etc. — the controller's fit at the last step (true ``θ₁ = 1/b``) and
  ``theta1_small`` — the share of steps where ``|θ₁|`` is below 0.1 of ``1/b``.

A run that left the state bounds (``diverged``) has its errors set to infinity. A run that
ends within the warm-up has nothing to judge: its error, input, acceptance and estimate
metrics are NaN (and ``divergence_count`` = ``divergence_steps`` = 0).

The cruise drives' tracking error is defined here too, once, for the ride judge
(:mod:`sim.ride`, :mod:`sim.ride_stream`), the demo, the benchmarks and the HIL tests:

* **Events.** An *engagement* is a rising edge of ``engaged`` (an engaged first tick counts as
  one). A *set-speed change* is a tick whose set speed differs from the previous tick's (NaN →
  value and value → NaN included, NaN → NaN not).
* **Settled** ticks are engaged ticks at least ``settle_s`` (default :data:`SETTLE_S`, rounded
  up to whole ticks) after the latest event (changes while disengaged count too).
* The *settled* error is ``|v − reference|`` over the settled ticks (max and rms); the *true
  peak* and its rms are over every engaged tick, transitions included. Each is NaN when no tick
  qualifies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from sim.runner import Trajectory

__all__ = [
    "SETTLE_S",
    "ErrorStats",
    "RunMetrics",
    "Settling",
    "TrackingErrors",
    "compute_metrics",
    "settle_ticks",
    "settled_mask",
    "tracking_errors",
    "tracking_events",
]

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]

SETTLE_S = 3.0
"""Time after an engagement or a set-speed change before a tick counts as settled, s."""


@dataclass(frozen=True)
class RunMetrics:
    """Metrics of one run (see the module docstring for the definitions)."""

    diverged: bool
    divergence_rate: float
    divergence_count: int
    divergence_steps: int
    contraction_median: float
    rms_error: float
    max_abs_error: float
    final_abs_error: float
    max_abs_u: float
    acceptance_attacked: float
    acceptance_healthy: float
    controller_exists: float
    estimate_bias: float
    estimate_rms: float
    theta1_final: float
    theta2_final: float
    theta3_final: float
    theta1_small: float

    def as_dict(self) -> dict[str, float | int | bool]:
        """The metrics as a plain dict (for JSON)."""
        return asdict(self)


def _share(mask: np.ndarray, where: np.ndarray) -> float:
    count = int(where.sum())
    return float(mask[where].sum()) / count if count else math.nan


def compute_metrics(traj: Trajectory, warmup: int | None = None) -> RunMetrics:
    """Metrics of ``traj`` over the steps from ``warmup`` on (default: the scenario's)."""
    start = traj.scenario.warmup if warmup is None else warmup
    if start < 0:
        raise ValueError(f"warmup: must be >= 0 steps, got {start}")
    n = traj.n_steps
    sl = slice(min(start, n), n)
    eta = traj.scenario.eta
    x, r = traj.x, traj.setpoint

    e_now = x[:-1] - r[:-1]
    e_next = x[1:] - r[:-1]
    idx = np.arange(n - 1)
    eligible = (idx >= start) & (traj.disturbance[1:] == 0.0) & (e_now**2 >= eta)
    ratio = e_next[eligible] ** 2 / e_now[eligible] ** 2
    div_steps = int(eligible.sum())
    div_count = int((ratio >= 1.0).sum())

    err = (x - r)[sl]
    est_err = (traj.estimate - x)[sl]
    theta1 = traj.theta[sl, 0]
    b = traj.scenario.plant.b
    finite_theta = np.isfinite(theta1)
    if traj.diverged:
        rms = max_err = final_err = math.inf
    elif err.size == 0:  # the run ended within the warm-up: nothing to judge
        rms = max_err = final_err = math.nan
    else:
        rms = float(np.sqrt(np.mean(err**2)))
        max_err = float(np.max(np.abs(err)))
        final_err = float(abs(err[-1]))
    attacked = traj.attacked[sl]
    trusted = traj.trusted[sl]
    last = traj.theta[-1] if n else np.full(3, math.nan)
    return RunMetrics(
        diverged=traj.diverged,
        divergence_rate=div_count / div_steps if div_steps else math.nan,
        divergence_count=div_count,
        divergence_steps=div_steps,
        contraction_median=float(np.median(ratio)) if ratio.size else math.nan,
        rms_error=rms,
        max_abs_error=max_err,
        final_abs_error=final_err,
        max_abs_u=float(np.max(np.abs(traj.u[sl]))) if err.size else math.nan,
        acceptance_attacked=_share(trusted, attacked),
        acceptance_healthy=_share(trusted, ~attacked),
        controller_exists=float(np.mean(traj.exists[sl])) if err.size else math.nan,
        estimate_bias=float(np.mean(est_err)) if err.size else math.nan,
        estimate_rms=float(np.sqrt(np.mean(est_err**2))) if err.size else math.nan,
        theta1_final=float(last[0]),
        theta2_final=float(last[1]),
        theta3_final=float(last[2]),
        theta1_small=(
            float(np.mean(np.abs(theta1[finite_theta]) < 0.1 / b))
            if finite_theta.any()
            else math.nan
        ),
    )


def settle_ticks(tick_s: float, settle_s: float = SETTLE_S) -> int:
    """``settle_s`` in whole ticks of ``tick_s`` (rounded up); ValueError for a bad value."""
    if not (math.isfinite(tick_s) and tick_s > 0.0):
        raise ValueError(f"tick_s: must be positive and finite, got {tick_s}")
    if not (math.isfinite(settle_s) and settle_s >= 0.0):
        raise ValueError(f"settle_s: must be >= 0 and finite, got {settle_s}")
    return math.ceil(settle_s / tick_s - 1e-9)


def tracking_events(
    engaged: Sequence[bool] | BoolArray, set_speed_mps: Sequence[float] | FloatArray
) -> tuple[BoolArray, BoolArray]:
    """Per tick: (engagement, set-speed change) as defined in the module docstring."""
    eng = np.asarray(engaged, dtype=bool)
    target = np.asarray(set_speed_mps, dtype=float)
    if eng.shape != target.shape or eng.ndim != 1:
        raise ValueError(
            f"engaged, set_speed_mps: expected two 1-D series of one length, got shapes "
            f"{eng.shape} and {target.shape}"
        )
    rising = eng & ~np.concatenate(([False], eng[:-1]))
    same = (target[1:] == target[:-1]) | (np.isnan(target[1:]) & np.isnan(target[:-1]))
    return rising, np.concatenate(([False], ~same))


def settled_mask(
    engaged: Sequence[bool] | BoolArray,
    set_speed_mps: Sequence[float] | FloatArray,
    tick_s: float,
    settle_s: float = SETTLE_S,
) -> BoolArray:
    """Which ticks are settled (module docstring), one entry per tick."""
    rising, changed = tracking_events(engaged, set_speed_mps)
    idx = np.arange(rising.size)
    last_event = np.maximum.accumulate(np.where(rising | changed, idx, -1))
    eng = np.asarray(engaged, dtype=bool)
    settled: BoolArray = (
        eng & (last_event >= 0) & (idx - last_event >= settle_ticks(tick_s, settle_s))
    )
    return settled


class Settling:
    """:func:`settled_mask`'s rule one tick at a time, for drives judged as they run."""

    def __init__(self, tick_s: float, settle_s: float = SETTLE_S) -> None:
        self.settle_ticks = settle_ticks(tick_s, settle_s)
        self.ticks = 0
        self._prev_engaged = False
        self._prev_set = math.nan
        self._last_event = -1

    def step(self, engaged: bool, set_speed_mps: float) -> tuple[bool, bool, bool]:
        """The next tick: (engagement, set-speed change, settled)."""
        k = self.ticks
        target = float(set_speed_mps)
        rising = engaged and not self._prev_engaged
        changed = k > 0 and not (
            target == self._prev_set or (math.isnan(target) and math.isnan(self._prev_set))
        )
        if rising or changed:
            self._last_event = k
        self.ticks = k + 1
        self._prev_engaged = bool(engaged)
        self._prev_set = target
        settled = engaged and self._last_event >= 0 and k - self._last_event >= self.settle_ticks
        return rising, changed, bool(settled)


class ErrorStats:
    """Count, maximum and rms of values ≥ 0 added one at a time (NaN while empty)."""

    def __init__(self) -> None:
        self.n = 0
        self._max = -math.inf
        self._sum_sq = 0.0

    def add(self, value: float) -> None:
        self.n += 1
        self._max = max(self._max, value)
        self._sum_sq += value * value

    @property
    def max(self) -> float:
        return self._max if self.n else math.nan

    @property
    def rms(self) -> float:
        return math.sqrt(self._sum_sq / self.n) if self.n else math.nan


@dataclass(frozen=True)
class TrackingErrors:
    """A drive's tracking error (module docstring), m/s; NaN where no tick qualifies.

    Attributes:
        settled_max_mps, settled_rms_mps: over the settled ticks (``settled_ticks`` of them).
        peak_mps, rms_mps: over every engaged tick, transitions included (the true peak).
    """

    settled_max_mps: float
    settled_rms_mps: float
    settled_ticks: int
    peak_mps: float
    rms_mps: float


def tracking_errors(
    true_speed_mps: Sequence[float] | FloatArray,
    reference_mps: Sequence[float] | FloatArray,
    engaged: Sequence[bool] | BoolArray,
    set_speed_mps: Sequence[float] | FloatArray,
    tick_s: float,
    settle_s: float = SETTLE_S,
) -> TrackingErrors:
    """The settled and the true-peak tracking error of one drive sampled every ``tick_s``."""
    v = np.asarray(true_speed_mps, dtype=float)
    ref = np.asarray(reference_mps, dtype=float)
    eng = np.asarray(engaged, dtype=bool)
    if v.shape != eng.shape or ref.shape != eng.shape:
        raise ValueError(
            f"true_speed_mps, reference_mps, engaged: expected one length, got shapes "
            f"{v.shape}, {ref.shape} and {eng.shape}"
        )
    err = np.abs(v - np.where(eng, ref, 0.0))
    settled = err[settled_mask(eng, set_speed_mps, tick_s, settle_s)]
    engaged_err = err[eng]
    return TrackingErrors(
        settled_max_mps=float(np.max(settled)) if settled.size else math.nan,
        settled_rms_mps=float(np.sqrt(np.mean(settled**2))) if settled.size else math.nan,
        settled_ticks=int(settled.size),
        peak_mps=float(np.max(engaged_err)) if engaged_err.size else math.nan,
        rms_mps=float(np.sqrt(np.mean(engaged_err**2))) if engaged_err.size else math.nan,
    )
