"""What the cruise tick asks of a speed controller, so that controllers can be swapped.

:class:`~rpic_can.cruise.CruiseControl` owns fusion, the α design, the reference and the gate;
the controller behind it sees every tick's data (:meth:`CruiseController.observe_tick`) and, at
each control-period boundary, a :class:`PeriodInput` from which it returns a :class:`Plan` while
engaged. The daemon's default is the vehicle form (:mod:`rpic_can.vehicle_control`); the paper's
literal window regression (:mod:`rpic_can.window_cruise`) and the simulator's baselines
(:mod:`sim.longitudinal`) implement the same protocol and run through the very same tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from rpic_can.control import ControlStatus
from rpic_can.safety import FaultCode

__all__ = ["Capability", "CommandLimits", "CruiseController", "PeriodInput", "Plan"]


@dataclass(frozen=True)
class CommandLimits:
    """The command gate's limits, as a controller must respect them.

    Attributes:
        torque_min_nm, torque_max_nm: request range, N·m.
        rate_limit_nm_per_s: largest change of the request, N·m/s.
    """

    torque_min_nm: float
    torque_max_nm: float
    rate_limit_nm_per_s: float


@dataclass(frozen=True, slots=True)
class Capability:
    """What the car can deliver now within the gate's limits (from the identified model).

    Attributes:
        accel_max_mps2: largest acceleration at the torque limit, m/s² (≥ 0).
        decel_max_mps2: largest deceleration at the braking limit, m/s² (≥ 0).
        jerk_max_mps3: largest change of acceleration the rate limit allows, m/s³ (> 0).
        delay_s: how long the car's acceleration takes to follow the request, s (≥ 0): the
            powertrain's identified lag plus dead time. The reference the car is asked to
            follow goes through a lag of this length (:class:`rpic_can.reference.ReferenceShaper`).
    """

    accel_max_mps2: float
    decel_max_mps2: float
    jerk_max_mps3: float
    delay_s: float = 0.0


@dataclass(frozen=True, slots=True)
class PeriodInput:
    """The end of one control period.

    Attributes:
        estimate_mps: mean fused speed over the period (NaN when no sensor was valid).
        information: inverse variance of that mean, 1/(m/s)² (0 when none).
        applied_mean_nm: mean applied torque over the period (NaN when never known).
        design: True when engaged with a known set speed: a :class:`Plan` is wanted.
        alpha: convergence rate per period from Proposition 3 (meaningful when ``design``).
        reference_mps: the shaped reference ``r(0..horizon)`` at period ends (when ``design``).
        last_request_nm: the request the gate sent on the last tick, N·m.
        limits: the gate's limits.
        accel_max_mps2, decel_max_mps2: the comfort envelope (both > 0), m/s².
    """

    estimate_mps: float
    information: float
    applied_mean_nm: float
    design: bool
    alpha: float
    reference_mps: npt.NDArray[np.float64]
    last_request_nm: float
    limits: CommandLimits
    accel_max_mps2: float
    decel_max_mps2: float


@dataclass(frozen=True, slots=True)
class Plan:
    """A controller's answer for the coming period.

    Attributes:
        request_nm: the request to reach by the end of the period (finite), N·m.
        ramp: move to it on a straight line over the period's ticks (True) or step at once.
        saturated: +1 / −1 when the controller wanted more / less than the limits allow
            (the reference governor then holds the reference), 0 otherwise.
    """

    request_nm: float
    ramp: bool = False
    saturated: int = 0


class CruiseController(Protocol):
    """A speed controller behind :class:`~rpic_can.cruise.CruiseControl`."""

    @property
    def status(self) -> ControlStatus:
        """What the controller did at its latest period."""
        ...

    @property
    def horizon(self) -> int:
        """Control periods of reference the controller wants (``reference_mps`` has one more)."""
        ...

    def observe_tick(
        self, speed_mps: float, variance_mps2: float, applied_nm: float, sent_nm: float
    ) -> FaultCode | None:
        """Every tick: fused speed and its variance (NaN / inf when none), the applied torque
        (NaN when stale), the request sent on the previous tick (NaN when inactive). Returns a
        fault when an input is implausible or the controller has lost the car."""
        ...

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        """The gate has just engaged at this speed and applied torque."""
        ...

    def control_period(self, period: PeriodInput) -> Plan | None:
        """The end of a control period; a plan when ``period.design``, else None."""
        ...

    def capability(self, limits: CommandLimits) -> Capability | None:
        """What the car can deliver within ``limits`` now, or None when unknown."""
        ...
