"""The parameter-invariant controller in vehicle form: the daemon's default (DESIGN.md §2c).

The paper's idea — identify online from the data, plan the inputs that drive the identified
plant along the α-trajectory, apply the first, redo it every period — with the identification
done by the car's structure instead of a 3-parameter window regression:

* :mod:`rpic_can.estimator` — a Kalman filter on speed, torque gain ``g = 1/(m r_w)`` and road
  load ``d`` at the tick rate, fed the fused speed and the applied torque;
* :mod:`rpic_can.powertrain_lag` — the powertrain's lag and dead time from command sent vs
  torque applied;
* :mod:`rpic_can.planner` — the request over the horizon by bounded least squares through the
  lag, within the gate's torque and rate limits, on the desired trajectory
  ``s(m) = r(m) + α^max(m − D, 0) (v̂ − r(0))``, ``D`` a share of the identified powertrain
  delay (:data:`CONVERGENCE_DELAY_SHARE`), its steps clipped to the comfort envelope.

While the gain has not converged (a cold start with no driving to learn from), the plan uses a
conservative gain — the estimate plus ``conservative_sigmas`` standard deviations, i.e. a car
more responsive than believed — so that the requests are smaller than they would otherwise be
(status ``CONSERVATIVE``); the margin fades out continuously as the gain is identified.
Implausible inputs (a fused speed or an applied torque outside physical ranges) and a filter
that has lost the car are faults, reported to the gate.
Nothing returns NaN: a plan that cannot be made holds the last request (status ``HOLD``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from rpic_can.control import ControlStatus
from rpic_can.cruise_controller import Capability, CommandLimits, PeriodInput, Plan
from rpic_can.estimator import EstimatorSettings, VehicleEstimator
from rpic_can.planner import TorquePlan, plan_torque
from rpic_can.powertrain_lag import LagEstimator
from rpic_can.safety import FaultCode

__all__ = [
    "CONVERGENCE_DELAY_SHARE",
    "ENVELOPE_MARGIN_MPS2",
    "LEAD_TIME_S",
    "VehicleControlSettings",
    "VehicleCruiseController",
    "desired_speeds",
]

ENVELOPE_MARGIN_MPS2 = 0.1
"""How far inside the acceleration envelope the desired trajectory's steps stay, m/s²."""

CONVERGENCE_DELAY_SHARE = 0.5
"""The share of the identified powertrain delay (lag + dead time) over which the desired
trajectory leaves the speed error as it is before closing it at α. Asked to close it from the
next period, the plan pushes hard on steps the car cannot reach through its delay: a noise of
0.05 m/s at a crest's onset became 400 N·m more torque on a van with 0.75 s of delay and
1000 N·m/s, and a 0.49 m/s overshoot of the crest. Measured on the fleet benchmark's 52 runs
(shares 0, 0.3, 0.5, 0.7, 1.0): worst settled error 0.505, 0.438, 0.342, 0.366, 0.624 m/s;
on 52 runs with other seeds 0.446 → 0.327 at 0.5 (docs/controller.md)."""

LEAD_TIME_S = 0.5
"""Time scale against which the powertrain's delay (lag + dead time) shares the rate limit, s:
with a delay of ``LEAD_TIME_S`` half the rate limit is left for the reference's jerk."""


@dataclass(frozen=True)
class VehicleControlSettings:
    """One setting for every car.

    Attributes:
        horizon_s: planning horizon, s (a whole number of control periods is used).
        smoothness_s2: weight of request steps in acceleration units, s².
        conservative_sigmas: gain margin while the estimator has not converged.
        max_dead_time_s: largest powertrain dead time considered, s.
        prior_lag_s: powertrain time constant assumed before it is identified, s.
        max_speed_mps: a fused speed above this (or below −1 m/s) is implausible.
        max_abs_torque_nm: an applied torque beyond ± this is implausible.
        capability_margin: share of the identified capability the reference may ask for.
        unidentified_smoothness_factor: the smoothness weight's multiplier while the
            powertrain's lag is not identified (≥ 1).
        estimator: the vehicle estimator's bounds and noise levels.
    """

    horizon_s: float = 2.0
    smoothness_s2: float = 0.02
    conservative_sigmas: float = 2.0
    max_dead_time_s: float = 0.25
    prior_lag_s: float = 0.3
    max_speed_mps: float = 90.0
    max_abs_torque_nm: float = 20_000.0
    capability_margin: float = 0.8
    unidentified_smoothness_factor: float = 10.0
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)

    def __post_init__(self) -> None:
        for name in ("horizon_s", "max_speed_mps", "max_abs_torque_nm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        for name in ("smoothness_s2", "conservative_sigmas", "max_dead_time_s", "prior_lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")
        if not (
            math.isfinite(self.unidentified_smoothness_factor)
            and self.unidentified_smoothness_factor >= 1.0
        ):
            raise ValueError(
                "unidentified_smoothness_factor: must be finite and >= 1, got "
                f"{self.unidentified_smoothness_factor}"
            )
        if not 0.0 < self.capability_margin <= 1.0:
            raise ValueError(f"capability_margin: must be in (0, 1], got {self.capability_margin}")


def desired_speeds(
    speed_mps: float,
    alpha: float,
    reference_mps: npt.ArrayLike,
    period_s: float,
    accel_max_mps2: float,
    decel_max_mps2: float,
    delay_periods: float = 0.0,
) -> npt.NDArray[np.float64]:
    """``s(1..N)`` with ``s(m) = r(m) + α^max(m − D, 0) (v̂ − r(0))``, each step within the
    envelope.

    ``reference_mps`` is ``r(0..N)``; ``D = delay_periods`` (≥ 0) is how many periods the
    error is left as it is before it converges at ``α`` (the car cannot answer sooner). A step
    of ``s`` never exceeds ``(accel_max − margin) · period`` up or ``(decel_max − margin) ·
    period`` down (margin: ``ENVELOPE_MARGIN_MPS2``), so a large error is closed at the comfort
    limits, not faster.
    """
    if not (math.isfinite(delay_periods) and delay_periods >= 0.0):
        raise ValueError(f"delay_periods: must be finite and >= 0, got {delay_periods}")
    ref = np.asarray(reference_mps, dtype=np.float64)
    size = ref.size
    powers = alpha ** np.maximum(_indices(size) - delay_periods, 0.0)
    raw = ref + powers * (speed_mps - ref[0])
    # The plan keeps ENVELOPE_MARGIN_MPS2 inside the envelope: the car tracks the plan with a
    # small overshoot of its acceleration (0.05–0.1 m/s² in the HIL VM), which must stay inside.
    # (Never more than half the limit itself, for a configured envelope below the margin.)
    up = max(accel_max_mps2 - ENVELOPE_MARGIN_MPS2, 0.5 * accel_max_mps2) * period_s
    down = max(decel_max_mps2 - ENVELOPE_MARGIN_MPS2, 0.5 * decel_max_mps2) * period_s
    raw_steps = raw[1:] - raw[:-1]  # raw[0] is the speed itself
    ref_steps = ref[1:] - ref[:-1]
    # Every step within both bounds (count_nonzero: a reduction without numpy's wrappers).
    if (
        np.count_nonzero(raw_steps <= np.maximum(up, ref_steps)) == size - 1
        and np.count_nonzero(raw_steps >= np.minimum(-down, ref_steps)) == size - 1
    ):
        unclipped: npt.NDArray[np.float64] = raw[1:].copy()
        return unclipped  # nothing to clip (the common case)
    out = np.empty(ref.size - 1)
    previous = float(speed_mps)
    steps = ref_steps
    for m in range(1, ref.size):
        # The reference's own step is always allowed (it starts at the driver's acceleration
        # when taking over and comes down to the comfort limits at the jerk limit).
        step = float(steps[m - 1])
        previous = min(max(float(raw[m]), previous - max(down, -step)), previous + max(up, step))
        out[m - 1] = previous
    return out


@lru_cache(maxsize=8)
def _indices(size: int) -> npt.NDArray[np.float64]:
    """``0, 1, …, size − 1`` as floats (read-only: shared between calls)."""
    out = np.arange(size, dtype=np.float64)
    out.setflags(write=False)
    return out


class VehicleCruiseController:
    """Vehicle-form parameter-invariant controller; see the module docstring.

    Args:
        settings: the one setting for every car.
        tick_s: the service tick, s.
        ticks_per_period: ticks per control period.
    """

    def __init__(
        self, settings: VehicleControlSettings, tick_s: float, ticks_per_period: int
    ) -> None:
        if not (isinstance(ticks_per_period, int) and ticks_per_period >= 1):
            raise ValueError(f"ticks_per_period: must be an int >= 1, got {ticks_per_period}")
        self.settings = settings
        self.tick_s = float(tick_s)
        self.ticks_per_period = ticks_per_period
        self.period_s = tick_s * ticks_per_period
        self._horizon = max(1, round(settings.horizon_s / self.period_s))
        self.estimator = VehicleEstimator(settings.estimator, tick_s)
        self.lag = LagEstimator(
            tick_s,
            max_dead_ticks=math.ceil(settings.max_dead_time_s / tick_s),
            prior_lag_s=settings.prior_lag_s,
        )
        self.status = ControlStatus.IDLE
        self.last_plan: TorquePlan | None = None
        self._last_applied = math.nan

    @property
    def horizon(self) -> int:
        return self._horizon

    # ------------------------------------------------------------------ every tick
    def observe_tick(
        self, speed_mps: float, variance_mps2: float, applied_nm: float, sent_nm: float
    ) -> FaultCode | None:
        s = self.settings
        if math.isfinite(speed_mps) and not -1.0 <= speed_mps <= s.max_speed_mps:
            self._last_applied = math.nan
            self.estimator.reset(keep_gain=True)
            return FaultCode.IMPLAUSIBLE_INPUT
        if math.isfinite(applied_nm) and abs(applied_nm) > s.max_abs_torque_nm:
            self._last_applied = math.nan
            self.estimator.reset(keep_gain=True)
            return FaultCode.IMPLAUSIBLE_INPUT
        self.lag.observe(sent_nm, applied_nm)
        previous, self._last_applied = self._last_applied, applied_nm
        # Over the last tick the torque moved from the previous report to this one.
        torque = 0.5 * (previous + applied_nm) if math.isfinite(previous) else applied_nm
        if not self.estimator.step(speed_mps, variance_mps2, torque):
            return FaultCode.ESTIMATOR_DIVERGED
        return None

    def _excess_gain_std(self) -> float:
        """The cautious margin on the gain, 1/(kg·m): ``conservative_sigmas`` standard
        deviations while the gain is not identified, faded out linearly as its relative std
        falls from the converged level to half of it (a step at the threshold would jolt the
        plan)."""
        est = self.estimator.estimate()
        std = math.sqrt(est.gain_var)
        level = self.settings.estimator.converged_rel_std * est.gain
        share = min(1.0, max(0.0, (std - 0.5 * level) / (0.5 * level)))
        return self.settings.conservative_sigmas * std * share

    def _smoothness(self) -> float:
        """The request-step weight: up to ``unidentified_smoothness_factor`` times larger while
        the powertrain's response is not yet identified (right after the first engagement, the
        requests have not moved yet), so that the first plans are gentle on any powertrain."""
        unknown = 1.0 - self.lag.confidence(settle_ticks=round(1.0 / self.tick_s))
        # In steps of a tenth (the plan caches its matrices per weight): exactly 1 once known.
        unknown = math.floor(unknown * 10.0) / 10.0
        factor = 1.0 + (self.settings.unidentified_smoothness_factor - 1.0) * unknown
        return self.settings.smoothness_s2 * factor

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        self.last_plan = None

    # ------------------------------------------------------------------ every period
    def capability(self, limits: CommandLimits) -> Capability | None:
        est = self.estimator.estimate()
        if not self.estimator.started:
            return None
        margin = self.settings.capability_margin
        g = est.gain
        load = est.load_mps2
        excess = self._excess_gain_std()
        if excess > 0.0:  # a cautious capability: the gain's lower bound
            g = max(self.settings.estimator.gain_min, g - excess)
            if math.isfinite(self._last_applied):  # same acceleration at today's torque
                load += (g - est.gain) * self._last_applied
        lag = self.lag.estimate()
        # To follow a change of acceleration through a lag, the request must run ahead of the
        # torque by the lag's delay, and it can only get ahead with rate to spare: the slower
        # the powertrain, the more of the rate limit is kept for that.
        delay_s = lag.time_constant_s + lag.dead_time_s
        lead_share = LEAD_TIME_S / (LEAD_TIME_S + delay_s)
        return Capability(
            accel_max_mps2=max(0.0, margin * (g * limits.torque_max_nm - load)),
            decel_max_mps2=max(0.0, margin * (load - g * limits.torque_min_nm)),
            jerk_max_mps3=margin * lead_share * g * limits.rate_limit_nm_per_s,
            delay_s=delay_s,
        )

    def control_period(self, period: PeriodInput) -> Plan | None:
        if not period.design:
            return None
        est = self.estimator.estimate()
        applied = self._last_applied
        if not (self.estimator.started and math.isfinite(applied)):
            self.status = ControlStatus.HOLD
            return Plan(request_nm=period.last_request_nm)
        gain, load = est.gain, est.load_mps2
        status = ControlStatus.DESIGNED
        excess = self._excess_gain_std()
        if excess > 0.0:
            gain = min(self.settings.estimator.gain_max, gain + excess)
            # Only the response to a change of torque is made cautious: the acceleration at
            # the torque applied now stays what the filter believes (g T − d unchanged).
            load += (gain - est.gain) * applied
        if not est.converged:
            status = ControlStatus.CONSERVATIVE
        lag = self.lag.estimate()
        delay_s = lag.time_constant_s + lag.dead_time_s
        desired = desired_speeds(
            est.speed_mps,
            period.alpha,
            period.reference_mps,
            self.period_s,
            period.accel_max_mps2,
            period.decel_max_mps2,
            CONVERGENCE_DELAY_SHARE * delay_s / self.period_s if math.isfinite(delay_s) else 0.0,
        )
        warm = None
        if self.last_plan is not None:
            previous = self.last_plan.requests_nm
            warm = np.append(previous[1:], previous[-1])
        try:
            plan = plan_torque(
                speed_mps=est.speed_mps,
                gain=gain,
                load_mps2=load,
                load_rate_mps3=est.load_rate_mps3 if math.isfinite(est.load_rate_mps3) else 0.0,
                applied_nm=applied,
                lag_gain_per_tick=lag.gain_per_tick,
                dead_ticks=lag.dead_ticks,
                in_flight_nm=self.lag.in_flight(lag.dead_ticks),
                last_request_nm=period.last_request_nm,
                desired_mps=desired,
                ticks_per_period=self.ticks_per_period,
                tick_s=self.tick_s,
                torque_min_nm=period.limits.torque_min_nm,
                torque_max_nm=period.limits.torque_max_nm,
                rate_limit_nm_per_s=period.limits.rate_limit_nm_per_s,
                smoothness_s2=self._smoothness(),
                warm_start_nm=warm if warm is not None and warm.size == desired.size else None,
            )
        except (ValueError, np.linalg.LinAlgError):
            plan = None
        if plan is None or not np.isfinite(plan.requests_nm).all():
            self.status = ControlStatus.HOLD
            self.last_plan = None
            return Plan(request_nm=period.last_request_nm)
        self.status = status
        self.last_plan = plan
        return Plan(request_nm=float(plan.requests_nm[0]), ramp=True, saturated=plan.saturated)
