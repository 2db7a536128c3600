"""The windowed parameter-invariant controller (the paper's Proposition 2, eq. 5–6).

The plant ``x(n+1) = a x(n) + b u(n) + w(n)`` with unknown ``a, b`` and unknown noise mean ``μ``
says, solved for the input,

    u(n) = θ₁ x(n+1) + θ₂ x(n) + θ₃,      θ = [1/b, −a/b, −μ/b].

Over a sliding window of past estimates ``x̂(k0..k)`` and the inputs actually applied
``u(k0..k−1)``, θ is fitted by least squares; the future inputs are the same regression
evaluated on the desired trajectory ``s(t) = r(t) + α^{t−k} (x̂(k) − r(k))``, ``t = k..k+h``.
The paper's DFT formulation (eq. 5–6) is a unitary change of basis of exactly this problem —
the future rows fit with zero residual — and is kept in the tests as an oracle.

Only the first designed input is applied (receding horizon); the design is redone each step,
with the α of that step. What the paper leaves open is decided here:

* the window grows from ``min_rows`` rows, so an unstable plant need not wait for a full window;
* the solve is guarded: columns are scaled, singular values below ``rcond`` (relative) are
  dropped, and the dropped directions keep the last good θ (the minimum change from it that
  fits the window — the limit of a ridge regularisation toward the last fit);
* until a full-rank fit exists, a small bounded excitation (a fixed ±1 pattern times
  ``excitation`` around the last applied input) is applied instead of a design;
* an unusable fit (non-finite, or ``1/b`` of the wrong sign when the sign is known) designs
  with the last good fit; a design that is still non-finite holds the last applied input;
  nothing returns NaN/inf.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.linalg import lapack

FloatArray = npt.NDArray[np.float64]
Identification = Literal["inverse", "forward"]

__all__ = [
    "ControlStatus",
    "InverseModelFit",
    "ParameterInvariantController",
    "design_inputs",
    "desired_trajectory",
    "fit_inverse_model",
    "plan_inputs",
]

N_PARAMS = 3
# A pseudo-random binary pattern (period 7): excites every frequency of a short window.
_EXCITATION_PATTERN = (1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0)


class ControlStatus(Enum):
    """What the controller did on its last step."""

    IDLE = "idle"  # no step yet
    EXCITING = "exciting"  # window too short or not yet excited: excitation applied
    DESIGNED = "designed"  # the designed input was applied
    PRIOR = "prior"  # this window's fit was unusable: designed with the last good fit
    HOLD = "hold"  # the fit was unusable: the last applied input is held
    CONSERVATIVE = "conservative"  # designed with a cautious gain: the car is not identified yet


@dataclass(frozen=True)
class InverseModelFit:
    """A least-squares fit of ``u(n) = θ₁ x(n+1) + θ₂ x(n) + θ₃``.

    Attributes:
        theta: ``[θ₁, θ₂, θ₃]`` (``1/b``, ``−a/b``, ``−μ/b``).
        rank: numerical rank of the (column-scaled) regression matrix, 0..3.
        condition: ratio of its largest to smallest singular value (inf if rank-deficient).
    """

    theta: FloatArray
    rank: int
    condition: float


def fit_inverse_model(
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    theta_prior: npt.ArrayLike | None = None,
    rcond: float = 1e-9,
) -> InverseModelFit:
    """Fit θ on past estimates ``x(k0..k)`` (length p+1) and applied inputs ``u(k0..k−1)``.

    Directions the data cannot determine (singular values below ``rcond`` times the largest,
    after scaling every column to unit norm) keep ``theta_prior`` (zero if none): the result
    is the least-squares fit closest to the prior, distances measured in the column-scaled
    coordinates.
    """
    x_arr = np.asarray(x, dtype=np.float64)
    u_arr = np.asarray(u, dtype=np.float64)
    if x_arr.ndim != 1 or u_arr.ndim != 1 or x_arr.size != u_arr.size + 1:
        raise ValueError(
            f"x, u: need x of length p+1 and u of length p, got {x_arr.shape} and {u_arr.shape}"
        )
    prior = np.zeros(N_PARAMS) if theta_prior is None else np.asarray(theta_prior, dtype=np.float64)
    if prior.shape != (N_PARAMS,):
        raise ValueError(f"theta_prior: expected {N_PARAMS} values, got shape {prior.shape}")
    if u_arr.size == 0:
        return InverseModelFit(theta=prior.copy(), rank=0, condition=math.inf)
    return _fit(x_arr, u_arr, prior, rcond)


def _fit(x: FloatArray, u: FloatArray, prior: FloatArray, rcond: float) -> InverseModelFit:
    """:func:`fit_inverse_model` on checked arrays (the controller's hot path)."""
    phi = np.empty((u.size, N_PARAMS))
    phi[:, 0] = x[1:]
    phi[:, 1] = x[:-1]
    phi[:, 2] = 1.0
    theta, rank, condition = _guarded_lstsq(phi, u, prior, rcond)
    return InverseModelFit(theta=theta, rank=rank, condition=condition)


def _fit_forward(x: FloatArray, u: FloatArray, prior: FloatArray, rcond: float) -> InverseModelFit:
    """Fit the plant ``x(n+1) = a x(n) + b u(n) + μ`` and express it as θ.

    The estimate noise then sits on the left-hand side instead of in a regressor, and a
    window in which the input is an exact function of the state (a fixed feedback law)
    leaves the unseen direction at the prior instead of fitting the law itself.
    """
    psi = np.empty((u.size, N_PARAMS))
    psi[:, 0] = x[:-1]
    psi[:, 1] = u
    psi[:, 2] = 1.0
    prior_model = _model_from_theta(prior)
    model, rank, condition = _guarded_lstsq(psi, x[1:], prior_model, rcond)
    a, b, mu = model
    if b == 0.0 or not math.isfinite(b):
        return InverseModelFit(theta=np.full(N_PARAMS, np.nan), rank=rank, condition=condition)
    return InverseModelFit(
        theta=np.array([1.0 / b, -a / b, -mu / b]), rank=rank, condition=condition
    )


def _model_from_theta(theta: FloatArray) -> FloatArray:
    """``[a, b, μ]`` from ``θ = [1/b, −a/b, −μ/b]`` (zeros when θ₁ = 0)."""
    if theta[0] == 0.0:
        return np.zeros(N_PARAMS)
    b = 1.0 / theta[0]
    return np.array([-theta[1] * b, b, -theta[2] * b])


def _guarded_lstsq(
    a: FloatArray, y: FloatArray, prior: FloatArray, rcond: float
) -> tuple[FloatArray, int, float]:
    """Least squares ``a p ≈ y`` that keeps ``prior`` in directions the data cannot see."""
    # Unit-norm columns; an all-zero column stays zero and is dropped by the cut-off below.
    scale = np.maximum(np.sqrt(np.einsum("ij,ij->j", a, a)), np.finfo(np.float64).tiny)
    # LAPACK's gesdd directly: numpy's svd wrapper costs more than the 19×3 factorisation.
    left, sv, right_t, info = lapack.dgesdd(a / scale, full_matrices=0)
    if info != 0:
        return prior.copy(), 0, math.inf
    rank = int(np.count_nonzero(sv > rcond * sv[0])) if sv[0] > 0.0 else 0
    coeff = (left[:, :rank].T @ (y - a @ prior)) / sv[:rank]
    solution = prior + (right_t[:rank].T @ coeff) / scale
    condition = float(sv[0] / sv[-1]) if rank == a.shape[1] else math.inf
    return solution, rank, condition


def desired_trajectory(estimate: float, alpha: float, reference: npt.ArrayLike) -> FloatArray:
    """``s(t) = r(t) + α^{t−k} (x̂(k) − r(k))`` for ``t = k..k+h``, given ``r(k..k+h)``."""
    ref = np.asarray(reference, dtype=np.float64)
    powers = alpha ** np.arange(ref.size, dtype=np.float64)
    result: FloatArray = ref + powers * (estimate - ref[0])
    return result


def plan_inputs(theta: npt.ArrayLike, desired: npt.ArrayLike) -> FloatArray:
    """Inputs ``u(k..k+h−1)`` that drive the fitted plant along ``desired`` = ``s(k..k+h)``."""
    th = np.asarray(theta, dtype=np.float64)
    s = np.asarray(desired, dtype=np.float64)
    result: FloatArray = th[0] * s[1:] + th[1] * s[:-1] + th[2]
    return result


def design_inputs(
    x_past: npt.ArrayLike,
    u_past: npt.ArrayLike,
    desired: npt.ArrayLike,
    theta_prior: npt.ArrayLike | None = None,
    rcond: float = 1e-9,
) -> FloatArray:
    """Proposition 2 in the time domain: future inputs from a window and a desired future.

    Args:
        x_past: estimates ``x̂(k0..k)``.
        u_past: inputs applied ``u(k0..k−1)``.
        desired: ``s(k..κ)``, starting at ``s(k) = x̂(k)``.

    Returns:
        ``u(k..κ−1)`` — what eq. (5)–(6) give when the past rows determine θ.
    """
    fit = fit_inverse_model(x_past, u_past, theta_prior, rcond)
    return plan_inputs(fit.theta, desired)


class ParameterInvariantController:
    """Receding-horizon parameter-invariant controller over a sliding window.

    Args:
        window: number of estimates in the window (the paper: 20, i.e. 19 inputs).
        horizon: steps designed ahead each step (the paper: 10); only the first is applied.
        u_min, u_max: input limits; requests are clipped to them.
        min_rows: window rows (input, next estimate pairs) needed before designing (≥ 3).
        excitation: amplitude of the start-up excitation, in input units (≥ 0).
        rcond: relative singular-value cut-off of the guarded solve.
        identification: ``"inverse"`` fits ``u(n) = θ·[x(n+1), x(n), 1]`` exactly as the
            paper's eq. (5)–(6) do; ``"forward"`` fits the plant ``x(n+1) = a x(n) + b u(n)
            + μ`` and converts it to θ. Both agree on noise-free data. On noisy closed-loop
            data the inverse fit drifts θ₁ = 1/b toward 0 (the input is an exact function of
            the noisy regressor x̂(n), so the window teaches it the controller's own law),
            and the controller degenerates to a fixed feedback; see docs/controller.md.
    """

    def __init__(
        self,
        window: int = 20,
        horizon: int = 10,
        u_min: float = -math.inf,
        u_max: float = math.inf,
        min_rows: int = N_PARAMS,
        excitation: float = 1.0,
        rcond: float = 1e-9,
        identification: Identification = "inverse",
        input_gain_sign: int | None = None,
        max_condition: float = math.inf,
    ) -> None:
        if not max_condition >= 1.0:
            raise ValueError(f"max_condition: must be >= 1, got {max_condition}")
        if input_gain_sign not in (None, 1, -1):
            raise ValueError(f"input_gain_sign: expected None, 1 or -1, got {input_gain_sign!r}")
        if identification not in ("inverse", "forward"):
            raise ValueError(
                f"identification: expected 'inverse' or 'forward', got {identification!r}"
            )
        if not isinstance(window, int) or window < N_PARAMS + 1:
            raise ValueError(f"window: need at least {N_PARAMS + 1} estimates, got {window!r}")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon: need at least one step, got {horizon!r}")
        if math.isnan(u_min) or math.isnan(u_max) or u_min > u_max:
            raise ValueError(f"u_min, u_max: need u_min <= u_max, got {u_min}, {u_max}")
        if not isinstance(min_rows, int) or not N_PARAMS <= min_rows <= window - 1:
            raise ValueError(f"min_rows: must be in [{N_PARAMS}, {window - 1}], got {min_rows!r}")
        if not (math.isfinite(excitation) and excitation >= 0.0):
            raise ValueError(f"excitation: must be a finite amplitude >= 0, got {excitation}")
        if not (math.isfinite(rcond) and 0.0 < rcond < 1.0):
            raise ValueError(f"rcond: must be in (0, 1), got {rcond}")
        self.window = window
        self.horizon = horizon
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.min_rows = min_rows
        self.excitation = float(excitation)
        self.rcond = float(rcond)
        self.identification = identification
        self.input_gain_sign = input_gain_sign
        self.max_condition = float(max_condition)
        self._x: deque[float] = deque(maxlen=window)
        self._u: deque[float] = deque(maxlen=window - 1)
        self.reset()

    def reset(self) -> None:
        """Forget the window, the fit and the last output."""
        self._x.clear()
        self._u.clear()
        self._theta: FloatArray | None = None
        self._last_output: float | None = None
        self._excite_step = 0
        self._excite_center: float | None = None
        self.status = ControlStatus.IDLE
        self.last_fit: InverseModelFit | None = None
        self.last_plan: FloatArray = np.empty(0)

    # -- window -----------------------------------------------------------------------------

    @property
    def theta(self) -> FloatArray | None:
        """The last good fit ``[1/b, −a/b, −μ/b]``, or None before the first full-rank fit."""
        return None if self._theta is None else self._theta.copy()

    @property
    def rows(self) -> int:
        """Number of (input, next estimate) pairs in the window."""
        return len(self._u)

    def observe(self, estimate: float, applied: float | None) -> None:
        """Add ``x̂(k)`` and the input applied over the previous step, ``u(k−1)``.

        Used on its own to fill the window while another party (the driver) is in control;
        ``applied`` is ignored for the very first estimate (there is no previous step).
        """
        _check_finite("estimate", estimate)
        if applied is not None:
            _check_finite("applied", applied)
        if self._x:
            if applied is None:
                raise ValueError("applied: the input of the previous step is needed here")
            self._u.append(float(applied))
        self._x.append(float(estimate))

    # -- design -----------------------------------------------------------------------------

    def step(
        self,
        estimate: float,
        alpha: float,
        setpoint: float | npt.ArrayLike = 0.0,
        applied: float | None = None,
    ) -> float:
        """One control step: record the new estimate, redesign, return the input to apply.

        Args:
            estimate: ``x̂(k)``, the fused estimate of the state now.
            alpha: convergence rate in [0, 1] for this step (from :mod:`rpic_can.design`).
            setpoint: the reference ``r``: a number (constant reference) or the planned
                reference ``r(k..k+h)`` as ``horizon + 1`` numbers.
            applied: the input actually applied over the previous step (as the actuator
                reports it); defaults to this controller's own last (clipped) output.

        Returns:
            ``u(k)``, finite and within ``[u_min, u_max]``.
        """
        if not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
            raise ValueError(f"alpha: convergence rate must be in [0, 1], got {alpha}")
        reference = self._reference(setpoint)
        if applied is None and self._x:
            applied = self._last_output if self._last_output is not None else 0.0
        self.observe(estimate, applied)
        last_applied = self._u[-1] if self._u else 0.0

        output = self._design(float(estimate), float(alpha), reference, last_applied)
        output = min(max(output, self.u_min), self.u_max)
        self._last_output = output
        return output

    def _reference(self, setpoint: float | npt.ArrayLike) -> FloatArray:
        if isinstance(setpoint, int | float):
            if not math.isfinite(setpoint):
                raise ValueError(f"setpoint: must be finite, got {setpoint}")
            return np.full(self.horizon + 1, float(setpoint))
        ref = np.asarray(setpoint, dtype=np.float64)
        if ref.ndim == 0:
            ref = np.full(self.horizon + 1, float(ref))
        elif ref.shape != (self.horizon + 1,):
            raise ValueError(
                f"setpoint: a planned reference needs horizon + 1 = {self.horizon + 1} values, "
                f"got shape {ref.shape}"
            )
        if not np.isfinite(ref).all():
            raise ValueError("setpoint: must be finite")
        return ref

    def identify(self) -> InverseModelFit | None:
        """Fit θ on the window as it stands and keep it as the last good fit if usable.

        For a window filled by :meth:`observe` while someone else drives, so that the first
        design after taking over has a fit to fall back on. None while the window is too short.
        """
        if self.rows < self.min_rows:
            return None
        fit = self._fit_window()
        if self._usable(fit):
            self._theta = fit.theta
        return fit

    def _fit_window(self) -> InverseModelFit:
        prior = self._theta if self._theta is not None else np.zeros(N_PARAMS)
        fitter = _fit if self.identification == "inverse" else _fit_forward
        fit = fitter(np.fromiter(self._x, float), np.fromiter(self._u, float), prior, self.rcond)
        self.last_fit = fit
        return fit

    def _usable(self, fit: InverseModelFit) -> bool:
        """Finite, of the known input sign, conditioned well enough, and determined."""
        if not np.isfinite(fit.theta).all():
            return False
        if self.input_gain_sign is not None and fit.theta[0] * self.input_gain_sign <= 0:
            return False
        if fit.rank == N_PARAMS:
            return fit.condition <= self.max_condition
        return self._theta is not None  # rank-deficient: the prior fills the unseen directions

    def _design(
        self, estimate: float, alpha: float, reference: FloatArray, last_applied: float
    ) -> float:
        if self.rows < self.min_rows:
            return self._excite(last_applied)
        fit = self._fit_window()
        if self._usable(fit):
            theta, status = fit.theta, ControlStatus.DESIGNED
        elif self._theta is not None:
            theta, status = self._prior_with_current_offset(), ControlStatus.PRIOR
        else:
            return self._excite(last_applied)
        plan = plan_inputs(theta, desired_trajectory(estimate, alpha, reference))
        if not np.isfinite(plan).all():
            self.last_plan = np.empty(0)
            self.status = ControlStatus.HOLD
            return last_applied
        self._theta = theta
        self._excite_center = None
        self.last_plan = plan
        self.status = status
        return float(plan[0])

    def _prior_with_current_offset(self) -> FloatArray:
        """The last good fit, its offset μ re-estimated on this window (forward fit only).

        When the window's own fit is unusable — typically a wrong-sign gain while the road load
        changes and the input barely moves — the last good ``a`` and ``b`` are kept, but ``μ``
        (the road load) is what changed. Keeping the old μ too locks the loop: the stale model
        plans almost no correction, the speed keeps falling while the input creeps up, and that
        teaches every later window the wrong sign again (seen in a HIL run: 3 m/s lost on a
        hill for 12 s). ``μ = mean(x(n+1) − a x(n) − b u(n))`` needs no gain from the window.
        """
        assert self._theta is not None
        if self.identification != "forward" or self._theta[0] == 0.0:
            return self._theta
        a, b, _ = _model_from_theta(self._theta)
        x, u = np.fromiter(self._x, float), np.fromiter(self._u, float)
        mu = float(np.mean(x[1:] - a * x[:-1] - b * u))
        return np.array([self._theta[0], self._theta[1], -mu / b])

    def _excite(self, last_applied: float) -> float:
        if self._excite_center is None:
            self._excite_center = last_applied
        sign = _EXCITATION_PATTERN[self._excite_step % len(_EXCITATION_PATTERN)]
        self._excite_step += 1
        self.last_plan = np.empty(0)
        self.status = ControlStatus.EXCITING
        return self._excite_center + sign * self.excitation


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value}")
