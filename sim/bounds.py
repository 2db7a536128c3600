"""How well any controller could reject a road-load change on a given car: a lower bound.

A car holding its speed meets a change of road load ``Δd(t)`` (m/s², e.g. a grade changing over
a crest). Its acceleration is ``g ΔT(t) − Δd(t)`` with ``g = 1/(m r_w)`` (1/(kg·m)) and ``ΔT``
the change of applied wheel torque, which follows the request through the powertrain's dead
time and first-order lag; the request is bounded by the gate's torque range and moves at most
at the gate's rate limit. :func:`peak_error_floor` gives the smallest peak speed error that any
request could achieve, even one that knows ``Δd`` exactly and in advance, provided it does not
move before ``detect_s`` after the change begins (no controller can react to a change before it
has seen it in the speed). It is a linear programme, solved exactly (scipy's HiGHS).

What the bound leaves out only lowers it: sensor noise, the control period, the estimator's
learning, the comfort limits on jerk. So a controller's measured peak error on the same change
is at least this floor, and how close it comes to the floor at a realistic ``detect_s`` says how
much any controller could still gain on that car.

Pure numerics: no simulator, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linprog
from scipy.sparse import coo_matrix

__all__ = ["PowertrainLimits", "RejectionFloor", "peak_error_floor"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PowertrainLimits:
    """The car as the bound sees it.

    Attributes:
        gain_per_nm_kg_m: ``g = 1/(m r_w)``, acceleration per N·m of wheel torque, 1/(kg·m).
        lag_s: the powertrain's first-order time constant, s (0: none).
        dead_time_s: its dead time, s (rounded to whole steps of the bound's ``dt_s``).
        rate_limit_nm_per_s: the gate's rate limit on the request, N·m/s (inf: none).
        torque_down_nm: how far the request may go below the torque applied before the change,
            N·m (>= 0; inf: no bound).
        torque_up_nm: how far above it, N·m (>= 0; inf: no bound).
    """

    gain_per_nm_kg_m: float
    lag_s: float
    dead_time_s: float
    rate_limit_nm_per_s: float = math.inf
    torque_down_nm: float = math.inf
    torque_up_nm: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain_per_nm_kg_m) and self.gain_per_nm_kg_m > 0.0):
            raise ValueError(
                f"gain_per_nm_kg_m: must be finite and > 0, got {self.gain_per_nm_kg_m}"
            )
        for name in ("lag_s", "dead_time_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0 s, got {value}")
        if not self.rate_limit_nm_per_s > 0.0:
            raise ValueError(f"rate_limit_nm_per_s: must be > 0, got {self.rate_limit_nm_per_s}")
        for name in ("torque_down_nm", "torque_up_nm"):
            value = getattr(self, name)
            if not value >= 0.0:
                raise ValueError(f"{name}: must be >= 0 N·m, got {value}")


@dataclass(frozen=True)
class RejectionFloor:
    """The bound and the request that reaches it.

    Attributes:
        peak_error_mps: the smallest achievable peak |speed error|, m/s.
        request_nm: the optimal change of request per step, N·m (0 before ``detect_s``).
        applied_nm: the change of applied torque it gives, N·m.
        error_mps: the speed error it gives, per step, m/s.
    """

    peak_error_mps: float
    request_nm: FloatArray
    applied_nm: FloatArray
    error_mps: FloatArray


def peak_error_floor(
    load_change_mps2: Sequence[float] | FloatArray,
    dt_s: float,
    car: PowertrainLimits,
    detect_s: float,
) -> RejectionFloor:
    """The smallest peak speed error any request could give against ``load_change_mps2``.

    Args:
        load_change_mps2: ``Δd`` per step of ``dt_s`` from the change's start (m/s², positive
            slows the car; element 0 is the first step of the change, 0 before it). Make it
            long enough after the change for the error to be brought back (a few lags).
        dt_s: the step, s (> 0).
        car: the car's gain, powertrain and gate limits.
        detect_s: the request stays at its value before the change until this long after the
            change began, s (>= 0).

    Returns:
        The floor and the request that reaches it. The model: ``ΔT_{i+1} = ΔT_i + a (c_{i−k} −
        ΔT_i)`` with ``a = 1 − exp(−dt/lag)`` (1 without a lag) and ``k`` the dead time in
        steps; ``e_{i+1} = e_i + dt (g ΔT_i − Δd_i)``; ``|c_i − c_{i−1}| ≤ rate·dt``.

    Raises:
        ValueError: naming the argument, for a non-finite or empty load, a bad step or a
            negative detection time.
        RuntimeError: if the solver reports no optimum (its message is kept).
    """
    load = np.asarray(load_change_mps2, dtype=np.float64)
    if load.ndim != 1 or load.size < 2 or not np.all(np.isfinite(load)):
        raise ValueError(
            f"load_change_mps2: must be a finite 1-D sequence of >= 2 steps, got shape {load.shape}"
        )
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s: must be finite and > 0 s, got {dt_s}")
    if not (math.isfinite(detect_s) and detect_s >= 0.0):
        raise ValueError(f"detect_s: must be finite and >= 0 s, got {detect_s}")
    n = load.size
    a = 1.0 if car.lag_s == 0.0 else 1.0 - math.exp(-dt_s / car.lag_s)
    k = round(car.dead_time_s / dt_s)
    hold_steps = min(n, math.ceil(detect_s / dt_s - 1e-9))
    g = car.gain_per_nm_kg_m
    # Variables: c (n requests), u (n applied), e (n errors), peak; u_0 = e_0 = 0. Torques are
    # in acceleration units (g·N·m, m/s²) so that every coefficient is of order 1.
    c0, u0, e0, peak = 0, n, 2 * n, 3 * n
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    rhs: list[float] = []

    def equation(terms: Sequence[tuple[int, float]], value: float) -> None:
        row = len(rhs)
        for col, coef in terms:
            rows.append(row)
            cols.append(col)
            vals.append(coef)
        rhs.append(value)

    equation([(u0, 1.0)], 0.0)
    equation([(e0, 1.0)], 0.0)
    for i in range(n - 1):
        lagged = [(c0 + i - k, -a)] if i - k >= 0 else []
        equation([(u0 + i + 1, 1.0), (u0 + i, -(1.0 - a)), *lagged], 0.0)
        equation([(e0 + i + 1, 1.0), (e0 + i, -1.0), (u0 + i, -dt_s)], -dt_s * load[i])
    n_vars = 3 * n + 1
    a_eq = coo_matrix((vals, (rows, cols)), shape=(len(rhs), n_vars)).tocsr()
    b_eq = np.array(rhs)

    rows, cols, vals, rhs = [], [], [], []
    step = g * car.rate_limit_nm_per_s * dt_s
    if math.isfinite(step):
        for i in range(n):
            for sign in (1.0, -1.0):
                terms = [(c0 + i, sign)] + ([(c0 + i - 1, -sign)] if i > 0 else [])
                equation(terms, step)
    for i in range(n):
        for sign in (1.0, -1.0):
            equation([(e0 + i, sign), (peak, -1.0)], 0.0)
    a_ub = coo_matrix((vals, (rows, cols)), shape=(len(rhs), n_vars)).tocsr()
    b_ub = np.array(rhs)

    down = None if math.isinf(car.torque_down_nm) else -g * car.torque_down_nm
    up = None if math.isinf(car.torque_up_nm) else g * car.torque_up_nm
    bounds = [(0.0, 0.0) if i < hold_steps else (down, up) for i in range(n)]
    bounds += [(None, None)] * (2 * n) + [(0.0, None)]
    cost = np.zeros(n_vars)
    cost[peak] = 1.0
    result = linprog(
        cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs"
    )
    if not result.success:
        raise RuntimeError(f"the rejection floor's linear programme failed: {result.message}")
    x = result.x
    return RejectionFloor(
        peak_error_mps=float(x[peak]),
        request_nm=x[c0 : c0 + n] / g,
        applied_nm=x[u0 : u0 + n] / g,
        error_mps=x[e0 : e0 + n].copy(),
    )
