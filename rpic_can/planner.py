"""The torque request planned over the horizon, through the powertrain, within the gate's limits.

Given the estimated car (speed ``v``, gain ``g``, road load ``d``: :mod:`rpic_can.estimator`) and
powertrain (lag ``γ`` and dead time ``δ``: :mod:`rpic_can.powertrain_lag`), the request targets
``R_0..R_{N−1}`` at the ends of the next ``N`` control periods are chosen to minimise

    Σ_m (v(m) − s(m))²  +  w Σ_j (g (R_j − R_{j−1}))²

where ``v(m)`` is the predicted speed at the end of period ``m`` and ``s`` the desired
trajectory (the α-trajectory over the shaped reference), subject to the command gate's torque
limits ``T_min ≤ R_j ≤ T_max`` and its rate limit. Within a period the request moves on a
straight line from ``R_{j−1}`` to ``R_j`` (one step per tick), so the rate limit per tick is met
exactly when ``|R_j − R_{j−1}| ≤ ρ P Δt``. The prediction is linear in ``R``: requests in flight
(sent, not yet acted on) delay by ``δ`` ticks, then ``T(t+1) = T(t) + γ (c(t−δ) − T(t))`` and
``v(t+1) = v(t) + Δt (g (T(t) + T(t+1))/2 − d)``.

The smoothness term is weighted in acceleration units (``g ΔR`` is the change of acceleration a
request step makes), so one weight ``w`` (s²) suits every car. The problem is bounded least
squares; it is solved on its normal equations by a primal-dual active-set method, with a
projected-Newton method behind it should that not settle (the reachable torque range after
``j+1`` rate-limited steps is a box, intersected with the torque limits), checked in the tests
against ``scipy.optimize.lsq_linear``. A final forward pass clips
every step to the rate limit, so the returned plan is always feasible for the gate, and its
first step — the one applied — is exactly the constrained optimum's.

Pure; numpy and LAPACK (``scipy.linalg``) only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

FloatArray = npt.NDArray[np.float64]

__all__ = ["ACTIVE_SET_ROUNDS", "BoxQpResult", "TorquePlan", "plan_torque", "solve_box_qp"]


@dataclass(frozen=True, slots=True)
class BoxQpResult:
    """``argmin ½ xᵀHx + fᵀx`` over ``lo ≤ x ≤ hi``.

    Attributes:
        x: the minimiser found (always within the box).
        iterations: Newton iterations taken.
        converged: the KKT conditions hold at ``x`` (to a relative tolerance).
        gradient: ``H x + f`` at ``x`` (its sign at a bound tells which way it pushes).
    """

    x: FloatArray
    iterations: int
    converged: bool
    gradient: FloatArray


def solve_box_qp(
    h: FloatArray,
    f: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    x0: FloatArray | None = None,
    max_iter: int = 30,
    inverse: FloatArray | None = None,
) -> BoxQpResult:
    """Box-constrained convex QP by active sets (``h`` positive definite).

    The unconstrained minimiser is tried first (most plans touch no bound). Otherwise a
    primal-dual active-set method (:func:`_primal_dual_active_set`) starts from the bounds it
    violates; it ended in one to three Newton solves on 98 % of the plans measured (at most
    eight). If it does not settle
    within :data:`ACTIVE_SET_ROUNDS`, the projected Newton method takes over from ``x0`` (or
    the clipped unconstrained minimiser): each iteration fixes the variables that sit on a bound
    with the gradient pushing outward, solves the Newton system on the rest, and takes the
    projected step (halved until the objective does not rise). It stops when ``x`` no longer
    moves; ``converged`` then reports the KKT conditions. Both end on the same computation, the
    Newton system of the optimal active set, so they return the same bits when they find the
    same set (as on every plan of the fleet drives measured).
    ``inverse``: ``h⁻¹``, when the caller has it (the unconstrained minimiser is then a product).
    """
    # count_nonzero: a reduction without numpy's wrappers (a plan runs this at 10 Hz).
    size = f.size
    if np.count_nonzero(lo > hi):
        raise ValueError("lo, hi: every lower bound must be <= its upper bound")
    x = -(inverse @ f) if inverse is not None else _solve_spd(h, -f)
    if x is not None and np.count_nonzero(x >= lo) == size and np.count_nonzero(x <= hi) == size:
        return BoxQpResult(x, 1, True, h @ x + f)
    if x is not None:
        found = _primal_dual_active_set(h, f, lo, hi, x)
        if found is not None:
            return found
    scale = max(float(np.abs(h.diagonal()).max()), 1e-300)
    start = x if x0 is None or x is None else x0
    x = np.clip(start if start is not None else np.zeros_like(f), lo, hi)
    tol = 1e-10 * max(1.0, float(np.abs(f).max()) / scale)

    def objective(z: FloatArray) -> float:
        return float(0.5 * z @ (h @ z) + f @ z)

    grad = h @ x + f
    value = objective(x)
    for iteration in range(2, max_iter + 2):
        fixed = ((x <= lo) & (grad > 0.0)) | ((x >= hi) & (grad < 0.0))
        free = ~fixed
        if not free.any():
            return BoxQpResult(x, iteration, True, grad)
        target = x.copy()
        rhs = -f[free]
        # The free rows, then columns: compress is np.ix_'s result (C-ordered) at a third of
        # its cost.
        rows = h.compress(free, axis=0)
        if fixed.any():
            rhs -= rows.compress(fixed, axis=1) @ x[fixed]
        solved = _solve_spd(rows.compress(free, axis=1), rhs)
        if solved is None:
            break
        target[free] = solved
        n_free = solved.size
        inside = (
            np.count_nonzero(solved >= lo[free]) == n_free
            and np.count_nonzero(solved <= hi[free]) == n_free
        )
        if inside:
            # The Newton point of this active set is feasible: it is the optimum if the fixed
            # variables still push outward there (KKT); then no confirming iteration is needed.
            grad = h @ target + f
            at_lo, at_hi = fixed & (x <= lo), fixed & (x >= hi)
            pushed_lo, pushed_hi = grad[at_lo], grad[at_hi]
            if (
                np.count_nonzero(pushed_lo >= 0.0) == pushed_lo.size
                and np.count_nonzero(pushed_hi <= 0.0) == pushed_hi.size
            ):
                return BoxQpResult(target, iteration, True, grad)
        step = target - x
        t = 1.0
        while True:
            candidate = np.clip(x + t * step, lo, hi)
            new_value = objective(candidate)
            if new_value <= value + 1e-15 * abs(value) or t < 1e-6:
                break
            t *= 0.5
        moved = float(np.abs(candidate - x).max())
        x, value = candidate, new_value
        grad = h @ x + f
        if moved <= tol * (1.0 + float(np.abs(x).max())):
            free_now = ~(((x <= lo) & (grad > 0.0)) | ((x >= hi) & (grad < 0.0)))
            kkt = float(np.abs(grad[free_now]).max()) if free_now.any() else 0.0
            ok = kkt <= 1e-6 * scale * (1.0 + float(np.abs(x).max()))
            return BoxQpResult(x, iteration, ok, grad)
    return BoxQpResult(x, max_iter, False, grad)


ACTIVE_SET_ROUNDS = 12
"""Newton solves the primal-dual active-set method may take before the projected Newton method
takes over (it can cycle when ``h`` is not an M-matrix; on the fleet drives it took at most 8)."""


def _primal_dual_active_set(
    h: FloatArray, f: FloatArray, lo: FloatArray, hi: FloatArray, unconstrained: FloatArray
) -> BoxQpResult | None:
    """The box QP by the primal-dual active-set method (Hintermüller, Ito and Kunisch 2003),
    or None when it does not settle within :data:`ACTIVE_SET_ROUNDS` or a Newton system is not
    positive definite.

    It starts with the bounds the unconstrained minimiser violates. Each round holds the
    variables of the active set at their bounds and solves the Newton system on the rest (no
    line search); it stops when that point is feasible and every held variable's gradient
    pushes outward (the KKT conditions, checked as the projected Newton method checks them).
    Otherwise a free variable beyond a bound joins the set at that bound and a held one whose
    gradient pulls it inward leaves it.
    """
    size = f.size
    at_lo = unconstrained < lo
    at_hi = unconstrained > hi
    for rounds in range(2, ACTIVE_SET_ROUNDS + 2):  # round 1 was the unconstrained minimiser
        fixed = at_lo | at_hi
        free = ~fixed
        point = np.where(at_lo, lo, hi)  # the free entries are overwritten
        if np.count_nonzero(free):
            rows = h.compress(free, axis=0)
            rhs = -f[free]
            rhs -= rows.compress(fixed, axis=1) @ point[fixed]
            solved = _solve_spd(rows.compress(free, axis=1), rhs)
            if solved is None:
                return None
            point[free] = solved
        grad = h @ point + f
        # The projected Newton method's test, so a NaN never passes for converged.
        pushed_lo, pushed_hi = grad[at_lo], grad[at_hi]
        if (
            np.count_nonzero(point >= lo) == size
            and np.count_nonzero(point <= hi) == size
            and np.count_nonzero(pushed_lo >= 0.0) == pushed_lo.size
            and np.count_nonzero(pushed_hi <= 0.0) == pushed_hi.size
        ):
            return BoxQpResult(point, rounds, True, grad)
        at_lo = (at_lo & (grad >= 0.0)) | (free & (point < lo))
        at_hi = (at_hi & (grad <= 0.0)) | (free & (point > hi))
    return None


def _solve_spd(a: FloatArray, b: FloatArray) -> FloatArray | None:
    """``a⁻¹ b`` for a symmetric positive definite ``a`` (LAPACK's posv), None if it is not."""
    _, solution, info = lapack.dposv(a, b)
    if info != 0:
        return None
    result: FloatArray = solution
    return result


@dataclass(frozen=True, slots=True)
class TorquePlan:
    """A planned request.

    Attributes:
        requests_nm: ``R_0..R_{N−1}``, the request at the end of each coming period, N·m.
        predicted_mps: predicted speed at the end of each period under the plan, m/s.
        saturated: +1 when the first step sits on its upper bound (torque or rate limit) with
            the cost pushing further up, −1 likewise downward, 0 otherwise.
        iterations, converged: of the QP solve.
    """

    requests_nm: FloatArray
    predicted_mps: FloatArray
    saturated: int
    iterations: int
    converged: bool


def _lag_response(
    start_nm: float, commands_nm: Sequence[float] | FloatArray, gamma: float
) -> FloatArray:
    """The powertrain's torque ``T(0..n)`` (N·m) from ``T(0) = start_nm`` under the commands
    reaching it, ``T(t+1) = T(t) + γ (c(t) − T(t))``. A loop: it runs over the dead time (a few
    ticks) on every plan, and over the whole horizon only for the cached unit model."""
    commands = commands_nm.tolist() if isinstance(commands_nm, np.ndarray) else commands_nm
    torque = float(start_nm)
    out = [torque]
    for command in commands:  # Python floats: a quarter cheaper than numpy's elements
        torque += gamma * (float(command) - torque)
        out.append(torque)
    return np.array(out)


@dataclass(frozen=True, eq=False)
class _UnitModel:
    """What a plan needs that depends only on the powertrain, the grid and the weight."""

    decay: FloatArray  # (1 − γ)^t, t = 1..N·P
    a_unit: FloatArray  # speed at period ends per unit request step, divided by g
    a_x: FloatArray  # a_unit @ D: the same per unit of g·R
    diff: FloatArray  # D (ΔR = D R − R₋₁ e₀)
    steps: FloatArray  # 1..N
    h: FloatArray  # a_xᵀ a_x + w DᵀD
    inverse: FloatArray  # h⁻¹ (20×20: a product costs less than a triangular solve's overhead)
    mid_ticks: FloatArray  # 0.5, 1.5, …, N·P − 0.5: the middle of each tick, in ticks


@lru_cache(maxsize=64)
def _unit_model(gamma: float, delay: int, periods: int, p: int, dt: float, w: float) -> _UnitModel:
    ticks = periods * p
    u_unit = np.zeros(ticks)
    if ticks > delay:
        u_unit[delay:] = np.minimum((np.arange(ticks - delay) + 1.0) / p, 1.0)
    torque = _lag_response(0.0, u_unit, gamma)
    speed = np.zeros(ticks + 1)
    speed[1:] = dt * np.cumsum(0.5 * (torque[:-1] + torque[1:]))
    diff = np.eye(periods) - np.eye(periods, k=-1)
    m = np.arange(1, periods + 1)[:, None]
    j = np.arange(periods)[None, :]
    index = np.clip((m - j) * p, 0, None).astype(np.intp)
    a_unit = speed[index]
    a_x = a_unit @ diff
    h = a_x.T @ a_x + w * (diff.T @ diff)
    return _UnitModel(
        decay=np.power(1.0 - gamma, np.arange(1.0, ticks + 1)),
        a_unit=a_unit,
        a_x=a_x,
        diff=diff,
        steps=np.arange(1.0, periods + 1),
        h=h,
        inverse=np.asarray(np.linalg.inv(h), dtype=np.float64),
        mid_ticks=np.arange(ticks, dtype=np.float64) + 0.5,
    )


def plan_torque(
    *,
    speed_mps: float,
    gain: float,
    load_mps2: float,
    applied_nm: float,
    lag_gain_per_tick: float,
    dead_ticks: int,
    in_flight_nm: Sequence[float],
    last_request_nm: float,
    desired_mps: npt.ArrayLike,
    ticks_per_period: int,
    tick_s: float,
    torque_min_nm: float,
    torque_max_nm: float,
    rate_limit_nm_per_s: float,
    smoothness_s2: float,
    warm_start_nm: FloatArray | None = None,
    load_rate_mps3: float = 0.0,
) -> TorquePlan:
    """Plan the request targets for the coming periods; see the module docstring.

    Args:
        speed_mps, gain, load_mps2: the estimated car now (m/s, 1/(kg·m), m/s²).
        applied_nm: the torque the powertrain applies now, N·m.
        lag_gain_per_tick, dead_ticks: the identified powertrain (``γ``, ``δ``).
        in_flight_nm: the last requests sent, oldest first; the last ``dead_ticks`` of them
            reach the powertrain over the next ``dead_ticks`` ticks (padded with the oldest
            known, or ``last_request_nm``, when fewer are given).
        last_request_nm: the request sent on the last tick (the ramp's start), N·m.
        desired_mps: ``s(1..N)``, the desired speed at the end of each coming period, m/s.
        ticks_per_period: ``P``, ticks per control period.
        torque_min_nm, torque_max_nm, rate_limit_nm_per_s: the gate's limits.
        smoothness_s2: ``w``, weight of request steps in acceleration units, s².
        warm_start_nm: a previous plan to start the solver from (same length).
        load_rate_mps3: the road load's rate of change; the plan extrapolates the load with it.
    """
    s = np.asarray(desired_mps, dtype=np.float64)
    n = s.size
    p = ticks_per_period
    if n < 1 or s.ndim != 1:
        raise ValueError(f"desired_mps: need a 1-D trajectory of >= 1 values, got shape {s.shape}")
    values = (speed_mps, gain, load_mps2, applied_nm, last_request_nm, lag_gain_per_tick)
    if not all(map(math.isfinite, values)) or np.count_nonzero(np.isfinite(s)) != n:
        raise ValueError(
            "speed_mps, gain, load_mps2, applied_nm, last_request_nm, lag_gain_per_tick, "
            f"desired_mps: must be finite, got {values} and {s}"
        )
    if not gain > 0.0:
        raise ValueError(f"gain: must be > 0, got {gain}")
    if not 0.0 < lag_gain_per_tick <= 1.0:
        raise ValueError(f"lag_gain_per_tick: must be in (0, 1], got {lag_gain_per_tick}")
    if not torque_min_nm < torque_max_nm:
        raise ValueError(f"torque_min_nm: {torque_min_nm} must be below {torque_max_nm}")
    if not rate_limit_nm_per_s > 0.0:
        raise ValueError(f"rate_limit_nm_per_s: must be > 0, got {rate_limit_nm_per_s}")
    if not smoothness_s2 >= 0.0:
        raise ValueError(f"smoothness_s2: must be >= 0, got {smoothness_s2}")
    ticks = n * p
    gamma, dt = float(lag_gain_per_tick), float(tick_s)
    r_prev = min(max(float(last_request_nm), torque_min_nm), torque_max_nm)
    delay = max(0, int(dead_ticks))
    w = float(smoothness_s2)
    # The response to a unit request step depends only on the powertrain (γ, δ) and the grid;
    # it is cached on γ to 3 significant digits (γ moves slowly once identified; a 0.1 % error
    # of the lag's time constant is far below what its estimate is good for).
    model = _unit_model(float(f"{gamma:.3g}"), delay, n, p, dt, float(f"{w:.3g}"))

    # Commands reaching the powertrain over the horizon with no change of plan.
    flight = list(in_flight_nm)[-delay:] if delay else []
    if len(flight) < delay:
        flight = [flight[0] if flight else r_prev] * (delay - len(flight)) + flight
    # The torque from what is in flight, then from holding r_prev: T(t) = r_prev + (T(δ) −
    # r_prev)(1 − γ)^(t − δ) once only r_prev reaches the powertrain.
    head = min(delay, ticks)
    torque_free = np.empty(ticks + 1)
    torque_free[: head + 1] = _lag_response(applied_nm, flight[:head], gamma)
    torque_free[head + 1 :] = r_prev + (torque_free[head] - r_prev) * model.decay[: ticks - head]
    load = load_mps2 + load_rate_mps3 * dt * model.mid_ticks
    speed_free = speed_mps + dt * np.cumsum(
        gain * 0.5 * (torque_free[:-1] + torque_free[1:]) - load
    )
    ends = speed_free[p - 1 :: p][:n]
    # In acceleration units x = g R: v = v_free − R₋₁ g A₁ e₀ + (A₁ D) x, A₁ = A / g.
    target = s - ends + r_prev * gain * model.a_unit[:, 0]
    x_prev = gain * r_prev
    f = -(model.a_x.T @ target)
    f[0] -= w * x_prev
    reach = rate_limit_nm_per_s * p * dt * model.steps
    lo = gain * np.maximum(torque_min_nm, r_prev - reach)
    hi = gain * np.minimum(torque_max_nm, r_prev + reach)
    h = model.h
    x0 = None if warm_start_nm is None or warm_start_nm.shape != (n,) else gain * warm_start_nm
    solved = solve_box_qp(h, f, lo, hi, x0, inverse=model.inverse)
    requests = solved.x / gain
    saturated = 0
    if requests[0] >= hi[0] / gain - 1e-9 and solved.gradient[0] < 0.0:
        saturated = 1
    elif requests[0] <= lo[0] / gain + 1e-9 and solved.gradient[0] > 0.0:
        saturated = -1
    # Feasible for the gate step by step (the box only bounds the reachable range).
    step_max = rate_limit_nm_per_s * p * dt
    largest = max(
        abs(float(requests[0]) - r_prev),
        float(np.abs(requests[1:] - requests[:-1]).max(initial=0)),
    )
    if largest > step_max * (1.0 + 1e-12):
        previous = r_prev
        for j in range(n):
            value = min(max(float(requests[j]), previous - step_max), previous + step_max)
            requests[j] = previous = min(max(value, torque_min_nm), torque_max_nm)
    a_step = gain * model.a_unit
    predicted = ends + a_step @ (model.diff @ requests) - r_prev * a_step[:, 0]
    return TorquePlan(requests, predicted, saturated, solved.iterations, solved.converged)
