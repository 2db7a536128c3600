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
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sim.runner import Trajectory

__all__ = ["RunMetrics", "compute_metrics"]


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
