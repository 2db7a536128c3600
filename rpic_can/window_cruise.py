"""The paper's windowed regression (Proposition 2) behind the cruise tick, on period means.

The controller of :mod:`rpic_can.control` as the service ran it before the vehicle form:
at each control period the mean fused speed and the mean applied torque are one row of its
window; while not engaged it observes the driver's driving, while engaged it designs on the
shaped reference and the request is held over the period (the gate rate-limits it). Kept for the
Section 5 reproduction and as a baseline (``controller.form = "window"``).
"""

from __future__ import annotations

import math

from rpic_can.control import ControlStatus, ParameterInvariantController
from rpic_can.cruise_controller import Capability, CommandLimits, PeriodInput, Plan
from rpic_can.safety import FaultCode

__all__ = ["WindowCruiseController"]


class WindowCruiseController:
    """:class:`~rpic_can.control.ParameterInvariantController` on control-period means."""

    def __init__(self, controller: ParameterInvariantController) -> None:
        self.controller = controller

    @property
    def status(self) -> ControlStatus:
        return self.controller.status

    @property
    def horizon(self) -> int:
        return self.controller.horizon

    def observe_tick(
        self, speed_mps: float, variance_mps2: float, applied_nm: float, sent_nm: float
    ) -> FaultCode | None:
        return None  # the window works on the period means the cruise tick hands over

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        return None

    def capability(self, limits: CommandLimits) -> Capability | None:
        return None

    def control_period(self, period: PeriodInput) -> Plan | None:
        c = self.controller
        # The torque applied over the period that just ended is the input that took the
        # previous period's mean speed to this one's (u(k−1) of the controller's window).
        previous = period.applied_mean_nm if math.isfinite(period.applied_mean_nm) else None
        if not math.isfinite(period.estimate_mps):
            c.reset()  # no speed this period: the window would have a hole
            return None
        if previous is None:
            c.reset()  # no applied torque last period: restart the window
        if not period.design:
            c.observe(period.estimate_mps, previous)
            c.identify()
            return None
        request = c.step(period.estimate_mps, period.alpha, period.reference_mps, applied=previous)
        return Plan(request_nm=request)
