"""The longitudinal controllers a vehicle team would pick instead of ours, as baselines.

Each class implements :class:`~rpic_can.cruise_controller.CruiseController` exactly, so the
simulator swaps it in behind the very same cruise tick (fusion, α design, reference shaping,
reference governor, command gate): ``sim.closed_loop.simulate(..., controller=...)``.

* :class:`PIFeedforwardController` — openpilot's longitudinal structure: a feedforward from
  the reference's acceleration and the *nominal* car's road load, plus PI on the speed error
  with openpilot's ``PIDController`` anti-windup; the integrator is reset on engagement.
* :class:`PIController` — plain PI on the speed error, no feedforward, the same anti-windup
  (bumpless: the integrator starts at the applied torque on engagement).
* :func:`paper_window_controller` — the paper's windowed regression
  (:class:`~rpic_can.window_cruise.WindowCruiseController`) with the configuration's window.
* :class:`DeePCController` — data-enabled predictive control (Coulson, Lygeros, Dörfler 2019,
  in PyDeePC's regularised least-squares form): the model-free peer.

Common conventions: the control period is ``tick_s × ticks_per_period`` seconds; every plan is
clipped to the gate's torque limits *and* to its rate limit around ``period.last_request_nm``
(``last ± rate_limit × period``), so a plan is always one the gate can follow within a period;
nothing returns NaN/inf (a non-finite input or result holds the last request, status
``HOLD``); :meth:`observe_tick` never reports a fault; :meth:`capability` is unknown (None).

The PI gains and the DeePC weights below were chosen once, on the nominal car, by
:mod:`sim.tune_longitudinal` (grid, criterion and scores are recorded next to each default).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rpic_can.config import ServiceConfig
from rpic_can.control import ControlStatus
from rpic_can.cruise import make_controller
from rpic_can.cruise_controller import Capability, CommandLimits, PeriodInput, Plan
from rpic_can.safety import FaultCode
from rpic_can.window_cruise import WindowCruiseController

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DEEPC_LAMBDA_G",
    "DEEPC_LAMBDA_PROJ",
    "DEEPC_LAMBDA_U",
    "NOMINAL_CAR",
    "PIFF_KI_NM_PER_MPS_S",
    "PIFF_KP_NM_PER_MPS",
    "PI_KI_NM_PER_MPS_S",
    "PI_KP_NM_PER_MPS",
    "DeePCController",
    "NominalCar",
    "PIController",
    "PIFeedforwardController",
    "paper_window_controller",
]

GRAVITY_MPS2 = 9.81

# --------------------------------------------------------------------------- tuned defaults
# Chosen by ``python -m sim.tune_longitudinal`` on the nominal car (VehicleParams(mass_kg=1500,
# wheel_radius_m=0.31, torque_lag_s=0.3)), the service's default ServiceConfig(), the demo drive
# (sim.demo.demo_script(), 70 s), seeds 0..2. Criterion (lower is better): mean over the seeds
# of [rms of (true speed − reference) over ALL engaged ticks, m/s] + 0.1 × [p99 |jerk| of the
# true speed, m/s³; jerk = derivative of the 0.1 s mean acceleration] (sim.ride.ride_metrics).
# Grid: kp ∈ {100, 200, 400, 800, 1600} N·m/(m/s) × ki ∈ {0, 25, 50, 100, 200, 400} N·m/(m/s·s),
# request stepped each period (ramp=False). Both optima lie on the grid's kp = 1600 edge, where
# the score is flat in ki. Off the grid, kp = 3200 (ki 100) scores worse for PI + FF (0.641:
# rms 0.112 m/s but p99 jerk 5.29 m/s³) and better for plain PI (0.715: rms 0.201 m/s, p99 jerk
# 5.14 m/s³): plain PI's optimum lies beyond the grid.
PIFF_KP_NM_PER_MPS = 1600.0
PIFF_KI_NM_PER_MPS_S = 100.0
"""PI + feedforward: score 0.609 (rms 0.167 m/s, peak 0.792 m/s, p99 jerk 4.42 m/s³); the same
gains with ramp=True: 0.635 (rms 0.180 m/s, peak 0.826 m/s, p99 jerk 4.55 m/s³)."""
PI_KP_NM_PER_MPS = 1600.0
PI_KI_NM_PER_MPS_S = 100.0
"""Plain PI: score 0.806 (rms 0.395 m/s, peak 1.841 m/s, p99 jerk 4.11 m/s³); the same gains with
ramp=True: 0.830 (rms 0.403 m/s, peak 1.881 m/s, p99 jerk 4.27 m/s³)."""
# DeePC: λ_u (input change, (m/s)² per (kN·m)²), λ_g (‖g‖², (m/s)²) and λ_proj (‖(I − Π)g‖²,
# (m/s)²) by a 6-point sweep on the same runs and criterion (T_ini 4, N 10, 80 periods of data,
# 30 N·m excitation): score 0.872 (rms 0.416 m/s, peak 1.763 m/s, p99 jerk 4.56 m/s³). The plain
# ‖g‖² form (λ_proj = 0; λ_u 0.1, λ_g 1e-3, the best of hand trials) scored 1.112.
DEEPC_LAMBDA_U = 0.3
DEEPC_LAMBDA_G = 1e-4
DEEPC_LAMBDA_PROJ = 1e3


@dataclass(frozen=True)
class NominalCar:
    """The car a feedforward is designed for (the catalogue figures, flat road).

    Attributes:
        mass_kg: mass, kg. wheel_radius_m: rolling radius, m. rolling_coeff: C_rr (–).
        drag_area_m2: C_d·A, m². air_density_kgpm3: ρ, kg/m³.
    """

    mass_kg: float = 1500.0
    wheel_radius_m: float = 0.31
    rolling_coeff: float = 0.012
    drag_area_m2: float = 0.65
    air_density_kgpm3: float = 1.2

    def __post_init__(self) -> None:
        for name in ("mass_kg", "wheel_radius_m", "air_density_kgpm3"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        for name in ("rolling_coeff", "drag_area_m2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")

    def road_load_nm(self, speed_mps: float) -> float:
        """Wheel torque of rolling resistance + drag at ``speed_mps`` on a flat road, N·m."""
        v = max(speed_mps, 0.0)
        rolling = self.rolling_coeff * self.mass_kg * GRAVITY_MPS2 if v > 0.0 else 0.0
        drag = 0.5 * self.air_density_kgpm3 * self.drag_area_m2 * v * v
        return (rolling + drag) * self.wheel_radius_m

    def feedforward_nm(self, accel_mps2: float, speed_mps: float) -> float:
        """``m r a + road load(v)``: the torque that gives ``accel_mps2`` at ``speed_mps``, N·m."""
        return self.mass_kg * self.wheel_radius_m * accel_mps2 + self.road_load_nm(speed_mps)


NOMINAL_CAR = NominalCar()
"""m 1500 kg, r_w 0.31 m, C_rr 0.012, C_d·A 0.65 m², ρ 1.2 kg/m³."""


# --------------------------------------------------------------------------- helpers
def _period_s(tick_s: float, ticks_per_period: int) -> float:
    """The control period (s) from the tick (s) and the ticks per period, validated."""
    if not (math.isfinite(tick_s) and tick_s > 0.0):
        raise ValueError(f"tick_s: must be finite and > 0 s, got {tick_s}")
    if isinstance(ticks_per_period, bool) or not isinstance(ticks_per_period, int):
        raise ValueError(f"ticks_per_period: must be an int, got {ticks_per_period!r}")
    if ticks_per_period < 1:
        raise ValueError(f"ticks_per_period: must be >= 1, got {ticks_per_period}")
    return tick_s * ticks_per_period


def _check_gain(name: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name}: must be finite and >= 0, got {value}")
    return float(value)


def _bounds(period: PeriodInput, period_s: float) -> tuple[float, float]:
    """The request range this period, N·m: the torque limits ∩ last request ± rate × period."""
    lim = period.limits
    lo, hi = lim.torque_min_nm, lim.torque_max_nm
    last = period.last_request_nm
    step = lim.rate_limit_nm_per_s * period_s
    if math.isfinite(last) and math.isfinite(step):
        lo, hi = max(lo, last - step), min(hi, last + step)
        if lo > hi:  # the last request lies outside the limits: go back toward them
            lo = hi = min(max(last, lim.torque_min_nm), lim.torque_max_nm)
    return lo, hi


def _hold(period: PeriodInput) -> Plan:
    """Hold the last request (clipped to the limits; 0 N·m if it is not finite)."""
    last = period.last_request_nm if math.isfinite(period.last_request_nm) else 0.0
    lim = period.limits
    return Plan(request_nm=min(max(last, lim.torque_min_nm), lim.torque_max_nm))


# --------------------------------------------------------------------------- PI family
class _AntiWindupPI:
    """PI with openpilot's ``PIDController`` anti-windup, in torque units (N·m).

    ``u = p + i + f`` with ``p = kp e``; the candidate ``i' = i + ki e T`` is kept only within
    bounds that stop it growing further into a saturation: if ``p + i' + f`` is above the
    upper bound, ``i`` may not rise above its current value (likewise below the lower bound);
    otherwise ``i`` stays within the bounds themselves (openpilot clips it to its output
    limits; here the bounds include the rate window, which moves, so a bound that has moved
    past ``i`` does not pull it along). The output is clipped to the bounds.
    """

    def __init__(self, kp: float, ki: float, period_s: float) -> None:
        self.kp, self.ki, self.period_s = kp, ki, period_s
        self.integrator_nm = 0.0

    def update(self, error: float, feedforward: float, lo: float, hi: float) -> tuple[float, int]:
        """The clipped output (N·m) and the saturation sign (±1 pushing further, else 0)."""
        p = self.kp * error
        i_new = self.integrator_nm + self.ki * error * self.period_s
        test = p + i_new + feedforward
        upper = self.integrator_nm if test > hi else max(hi, self.integrator_nm)
        lower = self.integrator_nm if test < lo else min(lo, self.integrator_nm)
        self.integrator_nm = min(max(i_new, lower), upper)
        unclipped = p + self.integrator_nm + feedforward
        out = min(max(unclipped, lo), hi)
        saturated = 0
        if unclipped > hi and error > 0.0:
            saturated = 1
        elif unclipped < lo and error < 0.0:
            saturated = -1
        return out, saturated


class PIFeedforwardController:
    """openpilot-style longitudinal control: nominal-car feedforward + PI on the speed error.

    Each design period: ``a_ref = (r(1) − r(0)) / T`` (m/s², ``T`` the period, s), feedforward
    ``m r a_ref + road load(v̂)`` of :class:`NominalCar` (flat road, at the fused estimate
    ``v̂``), error ``e = r(0) − v̂`` (m/s), and PI with anti-windup (:class:`_AntiWindupPI`).
    The integrator is reset to 0 on engagement (as openpilot does).

    ``ramp=False`` (default): the request steps to the new value at the period boundary. The
    gate's rate limit (50 N·m per tick by default) already spreads a large step over ticks, so a
    linear ramp over the period (``ramp=True``, a first-order hold) buys no smoothness that the
    p99 jerk can see and costs half a period (0.05 s) of delay in the mean torque; measured by
    :mod:`sim.tune_longitudinal` at the tuned gains, see the scores by the defaults.

    Args:
        tick_s: the cruise tick, s. ticks_per_period: ticks per control period.
        kp_nm_per_mps: proportional gain, N·m per m/s.
        ki_nm_per_mps_s: integral gain, N·m per (m/s·s).
        car: the nominal car of the feedforward.
        ramp: move to the request linearly over the period instead of stepping (see above).
    """

    def __init__(
        self,
        tick_s: float,
        ticks_per_period: int,
        kp_nm_per_mps: float = PIFF_KP_NM_PER_MPS,
        ki_nm_per_mps_s: float = PIFF_KI_NM_PER_MPS_S,
        *,
        car: NominalCar = NOMINAL_CAR,
        ramp: bool = False,
    ) -> None:
        self.period_s = _period_s(tick_s, ticks_per_period)
        self.car = car
        self.ramp = bool(ramp)
        self._pi = _AntiWindupPI(
            _check_gain("kp_nm_per_mps", kp_nm_per_mps),
            _check_gain("ki_nm_per_mps_s", ki_nm_per_mps_s),
            self.period_s,
        )
        self._status = ControlStatus.IDLE
        self.feedforward_nm = math.nan
        """The latest feedforward, N·m (NaN before the first design)."""

    @property
    def integrator_nm(self) -> float:
        """The PI's integral term, N·m."""
        return self._pi.integrator_nm

    @property
    def status(self) -> ControlStatus:
        return self._status

    @property
    def horizon(self) -> int:
        return 1

    def observe_tick(
        self, speed_mps: float, variance_mps2: float, applied_nm: float, sent_nm: float
    ) -> FaultCode | None:
        return None

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        self._pi.integrator_nm = 0.0

    def capability(self, limits: CommandLimits) -> Capability | None:
        return None

    def control_period(self, period: PeriodInput) -> Plan | None:
        if not period.design:
            return None
        ref = period.reference_mps
        v = period.estimate_mps
        if ref.size < 1 or not (math.isfinite(v) and math.isfinite(float(ref[0]))):
            self._status = ControlStatus.HOLD
            return _hold(period)
        accel = (float(ref[1]) - float(ref[0])) / self.period_s if ref.size >= 2 else 0.0
        if not math.isfinite(accel):
            accel = 0.0
        ff = self.car.feedforward_nm(accel, v)
        lo, hi = _bounds(period, self.period_s)
        saved = self._pi.integrator_nm
        out, saturated = self._pi.update(float(ref[0]) - v, ff, lo, hi)
        if not math.isfinite(out):
            self._pi.integrator_nm = saved
            self._status = ControlStatus.HOLD
            return _hold(period)
        self.feedforward_nm = ff
        self._status = ControlStatus.DESIGNED
        return Plan(request_nm=out, ramp=self.ramp, saturated=saturated)


class PIController:
    """Plain PI on the speed error ``e = r(0) − v̂`` (m/s), no feedforward.

    The same anti-windup as :class:`PIFeedforwardController`. On engagement the integrator
    starts at the applied torque (bumpless transfer: the textbook initialisation of a PI with
    no feedforward; starting at 0 would drop the torque on every engagement).

    Args:
        tick_s: the cruise tick, s. ticks_per_period: ticks per control period.
        kp_nm_per_mps: proportional gain, N·m per m/s.
        ki_nm_per_mps_s: integral gain, N·m per (m/s·s).
        ramp: move to the request linearly over the period instead of stepping (default: step,
            as :class:`PIFeedforwardController` and for the same reason).
    """

    def __init__(
        self,
        tick_s: float,
        ticks_per_period: int,
        kp_nm_per_mps: float = PI_KP_NM_PER_MPS,
        ki_nm_per_mps_s: float = PI_KI_NM_PER_MPS_S,
        *,
        ramp: bool = False,
    ) -> None:
        self.period_s = _period_s(tick_s, ticks_per_period)
        self.ramp = bool(ramp)
        self._pi = _AntiWindupPI(
            _check_gain("kp_nm_per_mps", kp_nm_per_mps),
            _check_gain("ki_nm_per_mps_s", ki_nm_per_mps_s),
            self.period_s,
        )
        self._status = ControlStatus.IDLE

    @property
    def integrator_nm(self) -> float:
        """The PI's integral term, N·m."""
        return self._pi.integrator_nm

    @property
    def status(self) -> ControlStatus:
        return self._status

    @property
    def horizon(self) -> int:
        return 1

    def observe_tick(
        self, speed_mps: float, variance_mps2: float, applied_nm: float, sent_nm: float
    ) -> FaultCode | None:
        return None

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        self._pi.integrator_nm = applied_nm if math.isfinite(applied_nm) else 0.0

    def capability(self, limits: CommandLimits) -> Capability | None:
        return None

    def control_period(self, period: PeriodInput) -> Plan | None:
        if not period.design:
            return None
        ref = period.reference_mps
        v = period.estimate_mps
        if ref.size < 1 or not (math.isfinite(v) and math.isfinite(float(ref[0]))):
            self._status = ControlStatus.HOLD
            return _hold(period)
        lo, hi = _bounds(period, self.period_s)
        saved = self._pi.integrator_nm
        out, saturated = self._pi.update(float(ref[0]) - v, 0.0, lo, hi)
        if not math.isfinite(out):
            self._pi.integrator_nm = saved
            self._status = ControlStatus.HOLD
            return _hold(period)
        self._status = ControlStatus.DESIGNED
        return Plan(request_nm=out, ramp=self.ramp, saturated=saturated)


# --------------------------------------------------------------------------- the paper's window
def paper_window_controller(config: ServiceConfig) -> WindowCruiseController:
    """The paper's windowed regression with ``config``'s window settings (as
    :func:`rpic_can.cruise.make_controller` builds it for ``controller.form = "window"``)."""
    window = config.controller.model_copy(update={"form": "window"})
    controller = make_controller(config.model_copy(update={"controller": window}))
    assert isinstance(controller, WindowCruiseController)
    return controller


# --------------------------------------------------------------------------- DeePC
class DeePCController:
    """Regularised DeePC on control-period means (Coulson, Lygeros & Dörfler 2019; PyDeePC).

    **Data.** ``u`` = mean applied torque, ``y`` = mean fused speed over each control period,
    accumulated from :meth:`observe_tick` — while the driver drives and while engaged (so the
    data of the hand driving before engagement are there on engagement). The last
    ``data_length`` periods are kept; a period with no valid speed or no applied torque breaks
    the sequence and the data restart (Hankel columns must be contiguous).

    **Problem**, each design period, with ``T_ini = t_ini`` past and ``N = horizon`` future
    periods and the block-Hankel matrices ``U_p, Y_p`` (``T_ini`` rows), ``U_f, Y_f`` (``N``
    rows) of the data (``u`` in kN·m inside the solver)::

        min_g  ‖Y_f g − s‖² + λ_u ‖Δ(U_f g)‖² + λ_g ‖g‖² + λ_proj ‖(I − Π) g‖²
               + λ_y ‖Y_p g − y_ini‖²
        s.t.   U_p g = u_ini,  1ᵀ g = 1

    * ``s(m) = r(m) + α^m (y_now − r(0))``, ``m = 1..N``: the reference with the α-decay of
      the current error (the cruise tick's design, so the comparison is on the same desired
      convergence);
    * ``Δ``: the first difference with ``u(−1)`` = the latest applied mean (input-change cost);
    * ``1ᵀg = 1``: the combination of data trajectories is affine — the road load is an offset,
      and a linear combination of trajectories of an affine system is not one of its
      trajectories;
    * ``λ_g ‖g‖²``: PyDeePC's regulariser; alone (``lambda_proj = 0``) it shrinks ``g`` toward
      the data's average trajectory, which in closed loop biases the prediction toward the
      recent past (a steady error after a hill, an overshoot after a ramp: scored 1.112 against
      0.872 in the tuning sweep). ``λ_proj ‖(I − Π) g‖²``, ``Π`` the projector on the row space
      of ``[U_p; Y_p; U_f; 1ᵀ]``, is the projection regulariser of Dörfler, Coulson & Markovsky
      (IEEE TAC 2023, "Bridging direct and indirect data-driven control formulations via
      regularizations and relaxations"): it penalises only the part of ``g`` that no initial
      condition or input asks for, and for large ``λ_proj`` DeePC becomes the least-squares
      (SPC) multi-step predictor; ``λ_g`` then only keeps the solve well posed;
    * ``y_ini`` enters softly (``λ_y``, PyDeePC's slack on past outputs: speed means carry
      sensor noise); the equality constraints are rows weighted by ``constraint_weight``: one
      dense positive-definite solve (``cols × cols``, 67 by default), never singular.

    **Excitation.** Closed-loop cruising data are not persistently exciting (constant torque,
    constant speed): Willems' lemma then gives the solver nothing to predict a torque change
    from, and with ``excitation_nm = 0`` the tuned controller drifts (demo drive, seeds 0–2:
    rms 0.738 m/s and score 1.240 against 0.416 and 0.872). A random ±``excitation_nm``
    telegraph signal (switching with probability 1/3 per period, seeded: deterministic) is
    added to each designed request.

    **Plan.** The first input ``U_f[0] g`` (plus the dither) is the request, clipped to the
    gate's torque limits and rate limit; ``saturated`` = ±1 when it was clipped in the direction
    of the error. ``ramp=False``: the data are period means of period-wise inputs. The data's
    input is the *applied* torque, so the powertrain's lag from request to applied torque
    (0.3 s on the nominal car) is not in the data: DeePC plans the applied torque and sends it
    as the request; the receding horizon corrects what the lag leaves, at the price of some
    overshoot after ramps.

    **Not enough data** (fewer than ``min_data`` contiguous periods: right after start, after a
    sensor gap or a stale powertrain status): the last request is held, status ``HOLD``. A
    non-finite solution also holds.

    Cost on the defaults (CPU time per period over the demo drive): median 0.36 ms, p99
    0.7 ms, largest < 1 ms (a rare 30 ms outlier is Python's cyclic garbage collector, which
    the simulator's growing trace triggers, not the solve).

    Args:
        tick_s: the cruise tick, s. ticks_per_period: ticks per control period.
        t_ini: past periods that fix the initial condition (≥ 1).
        horizon: prediction horizon N, periods (≥ 1).
        data_length: periods of data kept (≥ t_ini + horizon + 1).
        min_data: periods needed before designing (t_ini + horizon + 1 .. data_length);
            default ``max(t_ini + horizon + 1, data_length // 2)``.
        lambda_u: weight of the input change, (m/s)² per (kN·m)² (≥ 0).
        lambda_g: weight of ‖g‖², (m/s)² (> 0).
        lambda_y: weight of the past-output fit, dimensionless (> 0).
        lambda_proj: weight of ‖(I − Π) g‖², (m/s)² (≥ 0; 0: PyDeePC's plain form).
        constraint_weight: weight of the equality rows (≫ 1; > 0).
        excitation_nm: amplitude of the dither added to each designed request, N·m (≥ 0).
        excitation_seed: seed of the dither's switching.
        ramp: move to the request linearly over the period instead of stepping.
    """

    PROJECTION_RCOND = 1e-8
    """Singular values of the data below this share of the largest do not span the row space."""
    U_SCALE_NM = 1000.0
    """Torque unit inside the solver, N·m (1 kN·m): keeps u and y of comparable size."""

    def __init__(
        self,
        tick_s: float,
        ticks_per_period: int,
        *,
        t_ini: int = 4,
        horizon: int = 10,
        data_length: int = 80,
        min_data: int | None = None,
        lambda_u: float = DEEPC_LAMBDA_U,
        lambda_g: float = DEEPC_LAMBDA_G,
        lambda_y: float = 1e3,
        lambda_proj: float = DEEPC_LAMBDA_PROJ,
        constraint_weight: float = 1e3,
        excitation_nm: float = 30.0,
        excitation_seed: int = 0,
        ramp: bool = False,
    ) -> None:
        self.period_s = _period_s(tick_s, ticks_per_period)
        for name, value in (("t_ini", t_ini), ("horizon", horizon), ("data_length", data_length)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: must be an int >= 1, got {value!r}")
        if data_length < t_ini + horizon + 1:
            raise ValueError(
                f"data_length: must be >= t_ini + horizon + 1 = {t_ini + horizon + 1} "
                f"(two Hankel columns at least), got {data_length}"
            )
        least = t_ini + horizon + 1
        if min_data is None:
            min_data = max(least, data_length // 2)
        if isinstance(min_data, bool) or not isinstance(min_data, int):
            raise ValueError(f"min_data: must be an int, got {min_data!r}")
        if not least <= min_data <= data_length:
            raise ValueError(f"min_data: must be within [{least}, {data_length}], got {min_data}")
        self.lambda_u = _check_gain("lambda_u", lambda_u)
        self.lambda_g = _check_gain("lambda_g", lambda_g)
        self.lambda_y = _check_gain("lambda_y", lambda_y)
        self.lambda_proj = _check_gain("lambda_proj", lambda_proj)
        self.constraint_weight = _check_gain("constraint_weight", constraint_weight)
        if self.lambda_g <= 0.0:
            raise ValueError(
                f"lambda_g: must be > 0 (keeps the problem well posed), got {lambda_g}"
            )
        if self.lambda_y <= 0.0 or self.constraint_weight <= 0.0:
            raise ValueError(
                f"lambda_y, constraint_weight: must be > 0, got {lambda_y}, {constraint_weight}"
            )
        self.t_ini, self.n_horizon = t_ini, horizon
        self.data_length, self.min_data = data_length, min_data
        self.ramp = bool(ramp)
        self.excitation_nm = _check_gain("excitation_nm", excitation_nm)
        self._rng = np.random.default_rng(excitation_seed)
        self._dither = 1.0
        self._u: deque[float] = deque(maxlen=data_length)  # kN·m
        self._y: deque[float] = deque(maxlen=data_length)  # m/s
        self._sum_u = self._sum_y = 0.0
        self._n_u = self._n_y = 0
        self._status = ControlStatus.IDLE
        self.last_prediction_mps: FloatArray = np.empty(0)
        """The speeds ``Y_f g`` of the latest design, m/s (empty before one)."""
        # The input-change operator: (Δu)(m) = u(m) − u(m−1), u(−1) supplied separately.
        n = horizon
        self._diff = np.eye(n) - np.eye(n, k=-1)
        # The first SVD of a process costs 15–30 ms (LAPACK's set-up); pay it here, not in
        # the first control period.
        np.linalg.svd(np.eye(2) + 0.5, full_matrices=False)
        np.linalg.solve(np.eye(2) + 0.5, np.ones(2))

    @property
    def status(self) -> ControlStatus:
        return self._status

    @property
    def horizon(self) -> int:
        return self.n_horizon

    @property
    def data_periods(self) -> int:
        """Contiguous periods of data held now."""
        return len(self._y)

    def observe_tick(
        self, speed_mps: float, variance_mps2: float, applied_nm: float, sent_nm: float
    ) -> FaultCode | None:
        if math.isfinite(speed_mps):
            self._sum_y += speed_mps
            self._n_y += 1
        if math.isfinite(applied_nm):
            self._sum_u += applied_nm
            self._n_u += 1
        return None

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        return None  # the data of the driver's driving carry over into control

    def capability(self, limits: CommandLimits) -> Capability | None:
        return None

    def _close_period(self) -> None:
        """Turn this period's tick sums into one data sample (or break the sequence)."""
        if self._n_u and self._n_y:
            self._u.append(self._sum_u / self._n_u / self.U_SCALE_NM)
            self._y.append(self._sum_y / self._n_y)
        else:
            self._u.clear()
            self._y.clear()
        self._sum_u = self._sum_y = 0.0
        self._n_u = self._n_y = 0

    def control_period(self, period: PeriodInput) -> Plan | None:
        self._close_period()
        if not period.design:
            return None
        if len(self._y) < self.min_data or not math.isfinite(period.estimate_mps):
            self._status = ControlStatus.HOLD
            return _hold(period)
        request = self._solve(period)
        if request is None:
            self._status = ControlStatus.HOLD
            return _hold(period)
        if self.excitation_nm > 0.0:
            if self._rng.random() < 1.0 / 3.0:
                self._dither = -self._dither
            request += self.excitation_nm * self._dither
        lo, hi = _bounds(period, self.period_s)
        out = min(max(request, lo), hi)
        error = float(period.reference_mps[0]) - period.estimate_mps
        saturated = 0
        if request > hi and error > 0.0:
            saturated = 1
        elif request < lo and error < 0.0:
            saturated = -1
        self._status = ControlStatus.DESIGNED
        return Plan(request_nm=out, ramp=self.ramp, saturated=saturated)

    def _target(self, period: PeriodInput) -> FloatArray | None:
        """``s(1..N)``, m/s: the reference plus the α-decay of the current error."""
        ref = np.asarray(period.reference_mps, dtype=np.float64)
        n = self.n_horizon
        if ref.size < 1 or not np.all(np.isfinite(ref)):
            return None
        if ref.size < n + 1:  # a shorter plan than asked: hold its last value
            ref = np.concatenate((ref, np.full(n + 1 - ref.size, ref[-1])))
        alpha = period.alpha if math.isfinite(period.alpha) else 1.0
        alpha = min(max(alpha, 0.0), 1.0)
        m = np.arange(1, n + 1, dtype=np.float64)
        target: FloatArray = ref[1 : n + 1] + alpha**m * (period.estimate_mps - ref[0])
        return target

    def _solve(self, period: PeriodInput) -> float | None:
        """The first planned input, N·m, or None when the problem has no finite solution."""
        s = self._target(period)
        if s is None:
            return None
        t_ini, n = self.t_ini, self.n_horizon
        depth = t_ini + n
        u = np.fromiter(self._u, dtype=np.float64, count=len(self._u))
        y = np.fromiter(self._y, dtype=np.float64, count=len(self._y))
        # Hankel columns: every window of depth samples, oldest first (shape depth × cols).
        hu = np.lib.stride_tricks.sliding_window_view(u, depth).T
        hy = np.lib.stride_tricks.sliding_window_view(y, depth).T
        up, uf = hu[:t_ini], hu[t_ini:]
        yp, yf = hy[:t_ini], hy[t_ini:]
        cols = hu.shape[1]
        w = self.constraint_weight
        su = math.sqrt(self.lambda_u)
        sy = math.sqrt(self.lambda_y)
        u_last = u[-1]
        d_rhs = np.zeros(n)
        d_rhs[0] = u_last
        a = np.vstack(
            (
                w * up,
                w * np.ones((1, cols)),
                sy * yp,
                yf,
                su * (self._diff @ uf),
            )
        )
        b = np.concatenate((w * u[-t_ini:], [w], sy * y[-t_ini:], s, su * d_rhs))
        normal = a.T @ a
        normal[np.diag_indices(cols)] += self.lambda_g
        if self.lambda_proj > 0.0:
            # ‖(I − Π) g‖², Π the projector on the row space of [U_p; Y_p; U_f; 1ᵀ]: it
            # penalises only the part of g no input/initial condition asks for (I − Π is a
            # symmetric projector, so its Gram matrix is itself).
            z = np.vstack((up, yp, uf, np.ones((1, cols))))
            _, sv, vt = np.linalg.svd(z, full_matrices=False)
            keep = vt[sv > self.PROJECTION_RCOND * sv[0]]
            normal += self.lambda_proj * (np.eye(cols) - keep.T @ keep)
        try:
            g = np.linalg.solve(normal, a.T @ b)
        except np.linalg.LinAlgError:
            return None
        first = float(uf[0] @ g) * self.U_SCALE_NM
        if not math.isfinite(first):
            return None
        self.last_prediction_mps = yf @ g
        return first
