"""The methods a run can use: a fusion rule paired with a controller.

============  ======================  ==========================================
name          fusion                  controller
============  ======================  ==========================================
``rpic``      paper rule (Prop. 1)    parameter-invariant, α from Prop. 3
``rpic-chi2`` chi-square test policy  parameter-invariant, α from Prop. 3
``mean``      least squares, all      parameter-invariant, α from Prop. 3
``median``    weighted median         parameter-invariant, α from Prop. 3
``pi``        paper rule (Prop. 1)    PI with anti-windup, fixed gains
``rpic-fwd``  paper rule (Prop. 1)    parameter-invariant, forward fit, sign of b
``rpic-veh``  paper rule (Prop. 1)    the daemon's vehicle form (Kalman filter on
                                      x, b and μ, bounded plan), per step
============  ======================  ==========================================

``rpic-veh`` runs the daemon's controller (:mod:`rpic_can.vehicle_control`) on the paper's
plant: one step is one tick and one control period, no powertrain lag, the input gain b allowed
in [0.1, 10] and the input limits the plant's; its model ``x(k+1) = x(k) + b u(k) − d`` has its
pole at 1, the paper's ``a`` and ``μ`` go into ``d``.

``rpic-fwd`` is not the paper's: the controller fits the plant ``x(n+1) = a x(n) + b u(n) + μ``
instead of the inverse regression and rejects fits with ``b < 0`` (the core's
``identification="forward"``, ``input_gain_sign=+1``) — against the inverse fit's drift of
``θ₁`` to 0 on closed-loop data.

So resilience (fusion) and parameter invariance (controller) can each be seen on their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from rpic_can.control import ControlStatus, ParameterInvariantController
from rpic_can.cruise_controller import CommandLimits, PeriodInput
from rpic_can.design import design_alpha
from rpic_can.estimator import EstimatorSettings
from rpic_can.fusion import fuse
from rpic_can.vehicle_control import VehicleControlSettings, VehicleCruiseController
from sim.baselines import (
    PI_GAINS,
    FloatArray,
    FusedState,
    PIController,
    PIGains,
    fuse_mean,
    fuse_median,
)
from sim.scenarios import Scenario

MethodName = Literal["rpic", "rpic-chi2", "mean", "median", "pi", "rpic-fwd", "rpic-veh"]
FusionRule = Literal["paper", "chi2", "mean", "median"]
METHOD_NAMES: tuple[str, ...] = get_args(MethodName)

__all__ = ["METHOD_NAMES", "ControlOutput", "Method", "MethodName", "make_method"]


@dataclass(frozen=True)
class ControlOutput:
    """What the method decided this step.

    Attributes:
        u: requested input (already within the controller's limits), input units.
        alpha: the α used (NaN for the PI controller, which has none).
        alpha_bound: Proposition 3's bound for this step's information (None: no controller
            meets the specification — Corollary 2).
        status: the controller's status name (``pi`` for the PI controller).
        theta: the controller's current fit ``[1/b, −a/b, −μ/b]`` (NaN before the first fit).
    """

    u: float
    alpha: float
    alpha_bound: float | None
    status: str
    theta: tuple[float, float, float]


_NO_THETA = (math.nan, math.nan, math.nan)


class Method:
    """A fusion rule and a controller for one run of one scenario (stateful)."""

    def __init__(self, name: MethodName, scenario: Scenario, pi_gains: PIGains = PI_GAINS) -> None:
        if name not in METHOD_NAMES:
            raise ValueError(f"method: unknown {name!r}, expected one of {METHOD_NAMES}")
        self.name = name
        self.scenario = scenario
        self.fusion_rule: FusionRule = {
            "rpic": "paper",
            "rpic-chi2": "chi2",
            "mean": "mean",
            "median": "median",
            "pi": "paper",
            "rpic-fwd": "paper",
            "rpic-veh": "paper",
        }[name]  # type: ignore[assignment]
        plant = scenario.plant
        self._pic: ParameterInvariantController | None = None
        self._pi: PIController | None = None
        self._veh: VehicleCruiseController | None = None
        if name == "pi":
            self._pi = PIController(pi_gains, u_min=plant.u_min, u_max=plant.u_max)
        elif name == "rpic-veh":
            self._veh = VehicleCruiseController(
                VehicleControlSettings(
                    horizon_s=float(scenario.horizon),
                    max_dead_time_s=0.0,
                    prior_lag_s=0.0,
                    max_speed_mps=1e9,
                    max_abs_torque_nm=1e9,
                    estimator=EstimatorSettings(  # b = 1/(m r) in [0.1, 10]
                        mass_min_kg=0.1,
                        mass_max_kg=10.0,
                        wheel_radius_min_m=1.0 - 1e-9,
                        wheel_radius_max_m=1.0,
                        standstill_mps=-math.inf,
                    ),
                ),
                tick_s=1.0,
                ticks_per_period=1,
            )
            self._limits = CommandLimits(
                max(plant.u_min, -_VEH_LIMIT), min(plant.u_max, _VEH_LIMIT), _VEH_LIMIT
            )
        else:
            forward = name == "rpic-fwd"
            self._pic = ParameterInvariantController(
                window=scenario.window,
                horizon=scenario.horizon,
                u_min=plant.u_min,
                u_max=plant.u_max,
                identification="forward" if forward else "inverse",
                input_gain_sign=1 if forward else None,
            )

    def fuse(self, y: FloatArray, c: FloatArray) -> FusedState:
        """The fused estimate of the whitened readings ``y`` with gains ``c``."""
        rule = self.fusion_rule
        if rule == "mean":
            return fuse_mean(y, c)
        if rule == "median":
            return fuse_median(y, c)
        result = fuse(y, c, policy=rule)
        return FusedState(result.estimate, result.information, np.asarray(result.mask))

    def control(self, fused: FusedState, setpoint: float, applied: float | None) -> ControlOutput:
        """The input for this step, given the fused estimate and the previous applied input."""
        s = self.scenario
        design = design_alpha(s.alpha_star, s.eta, s.plant.sigma, fused.information)
        if self._pi is not None:
            u = self._pi.step(fused.estimate, setpoint)
            return ControlOutput(u, math.nan, design.bound, "pi", _NO_THETA)
        if self._veh is not None:
            return self._control_vehicle(fused, setpoint, applied, design.alpha, design.bound)
        assert self._pic is not None
        u = self._pic.step(fused.estimate, design.alpha, setpoint, applied)
        theta = self._pic.theta
        th = _NO_THETA if theta is None else (float(theta[0]), float(theta[1]), float(theta[2]))
        status = self._pic.status
        return ControlOutput(u, design.alpha, design.bound, _status_name(status), th)

    def _control_vehicle(
        self,
        fused: FusedState,
        setpoint: float,
        applied: float | None,
        alpha: float,
        bound: float | None,
    ) -> ControlOutput:
        veh = self._veh
        assert veh is not None
        last = 0.0 if applied is None else applied
        veh.observe_tick(fused.estimate, 1.0 / fused.information, last, last)
        plan = veh.control_period(
            PeriodInput(
                estimate_mps=fused.estimate,
                information=fused.information,
                applied_mean_nm=last,
                design=True,
                alpha=alpha,
                reference_mps=np.full(veh.horizon + 1, setpoint),
                last_request_nm=last,
                limits=self._limits,
                accel_max_mps2=_VEH_LIMIT,
                decel_max_mps2=_VEH_LIMIT,
            )
        )
        assert plan is not None
        est = veh.estimator.estimate()
        # θ as the paper writes it, for the model x(k+1) = x(k) + b u − d: [1/b, −1/b, d/b].
        theta = (1.0 / est.gain, -1.0 / est.gain, est.load_mps2 / est.gain)
        return ControlOutput(plan.request_nm, alpha, bound, _status_name(veh.status), theta)


_VEH_LIMIT = 1e6
"""Stand-in for "unbounded" in the vehicle form's plan (input units, per step)."""


def _status_name(status: ControlStatus) -> str:
    return str(status.value)


def make_method(name: str, scenario: Scenario, pi_gains: PIGains = PI_GAINS) -> Method:
    """A fresh :class:`Method` called ``name`` for ``scenario`` (``pi_gains``: for ``pi``)."""
    if name not in METHOD_NAMES:
        raise ValueError(f"method: unknown {name!r}, expected one of {METHOD_NAMES}")
    return Method(name, scenario, pi_gains)  # type: ignore[arg-type]
