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
============  ======================  ==========================================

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
from rpic_can.design import design_alpha
from rpic_can.fusion import fuse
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

MethodName = Literal["rpic", "rpic-chi2", "mean", "median", "pi", "rpic-fwd"]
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
        }[name]  # type: ignore[assignment]
        plant = scenario.plant
        self._pic: ParameterInvariantController | None = None
        self._pi: PIController | None = None
        if name == "pi":
            self._pi = PIController(pi_gains, u_min=plant.u_min, u_max=plant.u_max)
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
        assert self._pic is not None
        u = self._pic.step(fused.estimate, design.alpha, setpoint, applied)
        theta = self._pic.theta
        th = _NO_THETA if theta is None else (float(theta[0]), float(theta[1]), float(theta[2]))
        status = self._pic.status
        return ControlOutput(u, design.alpha, design.bound, _status_name(status), th)


def _status_name(status: ControlStatus) -> str:
    return str(status.value)


def make_method(name: str, scenario: Scenario, pi_gains: PIGains = PI_GAINS) -> Method:
    """A fresh :class:`Method` called ``name`` for ``scenario`` (``pi_gains``: for ``pi``)."""
    if name not in METHOD_NAMES:
        raise ValueError(f"method: unknown {name!r}, expected one of {METHOD_NAMES}")
    return Method(name, scenario, pi_gains)  # type: ignore[arg-type]
