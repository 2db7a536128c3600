"""The command gate: engagement state machine, torque limits and rate limit.

States (values as in the DBC's ``RPIC_STATUS.STATE``):

* ``OFF`` — no valid cruise command. A valid one moves to ``STANDBY``.
* ``STANDBY`` — ready. A *rising edge* of ENGAGE or RESUME engages when the conditions hold
  (no bus fault, applied torque known, at least ``min_valid_speed_sensors`` valid speed sensors,
  brake and cancel released, finite controller request); a refused attempt is reported with its
  reason and the state stays. Losing the cruise command returns to ``OFF``.
* ``ENGAGED`` — the only state that commands torque. Brake or cancel → ``STANDBY``; accelerator
  → ``PAUSED``; bus fault, stale cruise command, stale powertrain status, too few valid speed
  sensors or a non-finite controller request → ``FAULT``.
* ``PAUSED`` — driver override by accelerator: inactive request; releasing it re-engages
  (same fault, brake and cancel rules as ``ENGAGED``; a non-finite request on release is a
  fault).
* ``FAULT`` — latched: only a fresh ENGAGE/RESUME edge with the conditions met leaves it
  (directly to ``ENGAGED``, or ``PAUSED`` if the accelerator is pressed).

Button edges need a release first: while the cruise command is invalid the buttons count as
held, so a button held through start-up or a dropout never engages. At most one transition
happens per tick; the checks are taken in the priority order listed above (faults first).

Output: anything but ``ENGAGED`` gives exactly :data:`INACTIVE` (active bit clear, 0 N·m). When
``ENGAGED`` the request is clipped to ``[torque_min_nm, torque_max_nm]`` and moves at most
``rate_limit_nm`` per tick from the previous request; on entering ``ENGAGED`` the limiter starts
from the applied torque, so engagement causes no step. With ``resolution_nm`` set (the DBC's
0.5 N·m) every request lies on that grid and the rate limit holds for the encoded value too.

Pure and clock-free: :meth:`CommandGate.step` takes ``now_s`` (monotonic seconds) only to stamp
transitions.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum, StrEnum

from rpic_can.validity import CruiseCommand, ReceiveSnapshot

__all__ = [
    "INACTIVE",
    "CommandGate",
    "FaultCode",
    "GateConfig",
    "GateOutput",
    "GateState",
    "TorqueCommand",
    "Transition",
    "TransitionReason",
]


class GateState(IntEnum):
    """Engagement state; values are the DBC's ``RPIC_STATUS.STATE``."""

    OFF = 0
    STANDBY = 1
    ENGAGED = 2
    PAUSED = 3
    FAULT = 4


class FaultCode(IntEnum):
    """Latched fault; values are the DBC's ``RPIC_STATUS.FAULT_CODE``."""

    NONE = 0
    BUS_FAULT = 1
    CRUISE_COMMAND_STALE = 2
    POWERTRAIN_STALE = 3
    TOO_FEW_SPEED_SENSORS = 4
    INVALID_REQUEST = 5
    INTERNAL_ERROR = 6
    LOOP_OVERRUN = 7
    ESTIMATOR_DIVERGED = 8
    IMPLAUSIBLE_INPUT = 9


class TransitionReason(StrEnum):
    """Why the gate changed state, or why an engagement attempt was refused."""

    CRUISE_COMMAND_AVAILABLE = "cruise_command_available"
    CRUISE_COMMAND_LOST = "cruise_command_lost"
    ENGAGE = "engage"
    RESUME = "resume"
    ACCEL_PRESSED = "accel_pressed"
    ACCEL_RELEASED = "accel_released"
    BRAKE = "brake"
    CANCEL = "cancel"
    BUS_FAULT = "bus_fault"
    CRUISE_COMMAND_STALE = "cruise_command_stale"
    POWERTRAIN_STALE = "powertrain_stale"
    TOO_FEW_SPEED_SENSORS = "too_few_speed_sensors"
    INVALID_REQUEST = "invalid_request"
    INTERNAL_ERROR = "internal_error"
    LOOP_OVERRUN = "loop_overrun"
    ESTIMATOR_DIVERGED = "estimator_diverged"
    IMPLAUSIBLE_INPUT = "implausible_input"


_FAULT_OF_REASON: dict[TransitionReason, FaultCode] = {
    TransitionReason.BUS_FAULT: FaultCode.BUS_FAULT,
    TransitionReason.CRUISE_COMMAND_STALE: FaultCode.CRUISE_COMMAND_STALE,
    TransitionReason.POWERTRAIN_STALE: FaultCode.POWERTRAIN_STALE,
    TransitionReason.TOO_FEW_SPEED_SENSORS: FaultCode.TOO_FEW_SPEED_SENSORS,
    TransitionReason.INVALID_REQUEST: FaultCode.INVALID_REQUEST,
    TransitionReason.INTERNAL_ERROR: FaultCode.INTERNAL_ERROR,
    TransitionReason.LOOP_OVERRUN: FaultCode.LOOP_OVERRUN,
    TransitionReason.ESTIMATOR_DIVERGED: FaultCode.ESTIMATOR_DIVERGED,
    TransitionReason.IMPLAUSIBLE_INPUT: FaultCode.IMPLAUSIBLE_INPUT,
}
_REASON_OF_FAULT = {code: reason for reason, code in _FAULT_OF_REASON.items()}


@dataclass(frozen=True, slots=True)
class TorqueCommand:
    """The torque request to send: ``active`` bit and ``torque_nm`` (N·m)."""

    active: bool
    torque_nm: float


INACTIVE = TorqueCommand(active=False, torque_nm=0.0)
"""The exact inactive request: active bit clear, zero torque."""


@dataclass(frozen=True, slots=True)
class Transition:
    """One state change: at ``time_s`` (s) from ``from_state`` to ``to_state`` for ``reason``."""

    time_s: float
    from_state: GateState
    to_state: GateState
    reason: TransitionReason


@dataclass(frozen=True, slots=True)
class GateOutput:
    """Result of one tick.

    Attributes:
        command: the request to send.
        state: state after this tick.
        fault: latched fault code (``NONE`` unless ``state`` is ``FAULT``).
        transition: the transition taken this tick, if any.
        refusal: if an engagement attempt this tick was refused, why.
    """

    command: TorqueCommand
    state: GateState
    fault: FaultCode
    transition: Transition | None
    refusal: TransitionReason | None


def _require_finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name}: must be a finite number, got {value!r}")


@dataclass(frozen=True)
class GateConfig:
    """Limits of the command gate, per tick.

    Built from a validated configuration by :func:`rpic_can.cruise.gate_config`; it checks
    nothing itself: the rules (limits finite, ordered and on the DBC's grid, a rate limit of at
    least one step per tick, at least one valid sensor) live once, in
    :class:`rpic_can.config.SafetyConfig` and :class:`rpic_can.config.ServiceConfig`.

    Attributes:
        torque_min_nm: lowest torque request, N·m (< ``torque_max_nm``).
        torque_max_nm: highest torque request, N·m.
        rate_limit_nm: largest change of the request per tick, N·m (> 0).
        min_valid_speed_sensors: fewer valid speed sensors than this disengages (≥ 1).
        resolution_nm: grid of the request (the DBC's 0.5 N·m), or ``None`` for none. The
            limits must lie on it and ``rate_limit_nm`` must be at least one step.
        history: how many transitions :attr:`CommandGate.transitions` keeps (≥ 1).
    """

    torque_min_nm: float = -2000.0
    torque_max_nm: float = 2000.0
    rate_limit_nm: float = 20.0
    min_valid_speed_sensors: int = 3
    resolution_nm: float | None = 0.5
    history: int = 256


class CommandGate:
    """Engagement state machine and torque limiter; see the module docstring for the rules.

    Args:
        config: limits (defaults if omitted).
    """

    def __init__(self, config: GateConfig | None = None) -> None:
        self._config = config if config is not None else GateConfig()
        self._transitions: deque[Transition] = deque(maxlen=self._config.history)
        self._state = GateState.OFF
        self._fault = FaultCode.NONE
        self._last_torque_nm = 0.0
        self._prev_engage = True
        self._prev_resume = True

    @property
    def config(self) -> GateConfig:
        """The limits in use."""
        return self._config

    @property
    def state(self) -> GateState:
        """Current state."""
        return self._state

    @property
    def fault(self) -> FaultCode:
        """Latched fault (``NONE`` unless in ``FAULT``)."""
        return self._fault

    @property
    def transitions(self) -> tuple[Transition, ...]:
        """The most recent transitions, oldest first (at most ``config.history``)."""
        return tuple(self._transitions)

    def reset(self) -> None:
        """Back to ``OFF`` with no fault (the transition history is kept)."""
        self._state = GateState.OFF
        self._fault = FaultCode.NONE
        self._last_torque_nm = 0.0
        self._prev_engage = True
        self._prev_resume = True

    def force_fault(self, now_s: float, fault: FaultCode) -> GateOutput:
        """Latch ``fault`` from outside (internal error, loop overrun); returns the output to send.

        Raises:
            ValueError: if ``fault`` is ``NONE``.
        """
        fault = FaultCode(fault)
        if fault is FaultCode.NONE:
            raise ValueError("fault: NONE is not a fault")
        transition = None
        if self._state is not GateState.FAULT:
            transition = self._enter(now_s, GateState.FAULT, _REASON_OF_FAULT[fault])
        return GateOutput(INACTIVE, self._state, self._fault, transition, None)

    def step_snapshot(
        self, snapshot: ReceiveSnapshot, requested_torque_nm: float, bus_fault: bool = False
    ) -> GateOutput:
        """:meth:`step` fed from a receive snapshot (its time, valid values, bus silence).

        ``bus_fault`` adds a fault the receiver cannot see (e.g. the bus reports error-passive).
        """
        return self.step(
            snapshot.time_s,
            cruise=snapshot.cruise.value if snapshot.cruise.valid else None,
            valid_speed_sensors=snapshot.n_valid_speeds,
            bus_fault=bus_fault or snapshot.bus_silent,
            applied_torque_nm=(
                snapshot.powertrain.value.applied_torque_nm
                if snapshot.powertrain.valid and snapshot.powertrain.value is not None
                else None
            ),
            requested_torque_nm=requested_torque_nm,
        )

    def step(
        self,
        now_s: float,
        *,
        cruise: CruiseCommand | None,
        valid_speed_sensors: int,
        bus_fault: bool,
        applied_torque_nm: float | None,
        requested_torque_nm: float,
    ) -> GateOutput:
        """Advance one tick and return the request to send.

        Args:
            now_s: monotonic time of the tick (s); stamps transitions.
            cruise: the latest valid cruise command, or ``None`` when it is invalid or stale.
            valid_speed_sensors: how many speed sensors are valid now.
            bus_fault: the bus is silent or otherwise faulty.
            applied_torque_nm: the powertrain's applied torque (N·m), or ``None`` when stale.
            requested_torque_nm: the controller's request (N·m); used only when engaged, where
                a non-finite value is a fault.

        Raises:
            ValueError: a malformed argument (named in the message).
        """
        _require_finite("now_s", now_s)
        if (
            isinstance(valid_speed_sensors, bool)
            or not isinstance(valid_speed_sensors, int)
            or valid_speed_sensors < 0
        ):
            raise ValueError(
                f"valid_speed_sensors: must be an int ≥ 0, got {valid_speed_sensors!r}"
            )
        if applied_torque_nm is not None:
            _require_finite("applied_torque_nm", applied_torque_nm)
        if cruise is not None and not isinstance(cruise, CruiseCommand):
            raise ValueError(f"cruise: expected a CruiseCommand or None, got {cruise!r}")
        if not isinstance(requested_torque_nm, int | float) or isinstance(
            requested_torque_nm, bool
        ):
            raise ValueError(f"requested_torque_nm: expected a number, got {requested_torque_nm!r}")

        engage_edge = resume_edge = False
        if cruise is not None:
            engage_edge = cruise.engage and not self._prev_engage
            resume_edge = cruise.resume and not self._prev_resume
            self._prev_engage = cruise.engage
            self._prev_resume = cruise.resume
        else:
            self._prev_engage = self._prev_resume = True

        transition: Transition | None = None
        refusal: TransitionReason | None = None
        state = self._state
        if state in (GateState.ENGAGED, GateState.PAUSED):
            reason = self._engaged_exit(
                cruise,
                valid_speed_sensors,
                bus_fault,
                applied_torque_nm,
                requested_torque_nm,
                paused=state is GateState.PAUSED,
            )
            if reason is not None:
                target = self._exit_target(reason, state)
                transition = self._enter(now_s, target, reason, applied_torque_nm)
        elif state is GateState.OFF:
            if cruise is not None:
                transition = self._enter(
                    now_s, GateState.STANDBY, TransitionReason.CRUISE_COMMAND_AVAILABLE
                )
        else:  # STANDBY or FAULT
            if state is GateState.STANDBY and cruise is None:
                transition = self._enter(now_s, GateState.OFF, TransitionReason.CRUISE_COMMAND_LOST)
            elif cruise is not None and (engage_edge or resume_edge):
                refusal = self._engage_refusal(
                    cruise, valid_speed_sensors, bus_fault, applied_torque_nm, requested_torque_nm
                )
                if refusal is None:
                    target = GateState.PAUSED if cruise.accel_pressed else GateState.ENGAGED
                    reason = TransitionReason.ENGAGE if engage_edge else TransitionReason.RESUME
                    transition = self._enter(now_s, target, reason, applied_torque_nm)

        if self._state is not GateState.ENGAGED:
            command = INACTIVE
        else:
            command = TorqueCommand(True, self._limit(requested_torque_nm))
        return GateOutput(command, self._state, self._fault, transition, refusal)

    # ----------------------------------------------------------------- rules
    def _engaged_exit(
        self,
        cruise: CruiseCommand | None,
        valid_speed_sensors: int,
        bus_fault: bool,
        applied_torque_nm: float | None,
        requested_torque_nm: float,
        *,
        paused: bool,
    ) -> TransitionReason | None:
        if bus_fault:
            return TransitionReason.BUS_FAULT
        if cruise is None:
            return TransitionReason.CRUISE_COMMAND_STALE
        if applied_torque_nm is None:
            return TransitionReason.POWERTRAIN_STALE
        if valid_speed_sensors < self._config.min_valid_speed_sensors:
            return TransitionReason.TOO_FEW_SPEED_SENSORS
        if cruise.brake_pressed:
            return TransitionReason.BRAKE
        if cruise.cancel:
            return TransitionReason.CANCEL
        if cruise.accel_pressed:
            return None if paused else TransitionReason.ACCEL_PRESSED
        if not math.isfinite(requested_torque_nm):
            return TransitionReason.INVALID_REQUEST
        return TransitionReason.ACCEL_RELEASED if paused else None

    def _engage_refusal(
        self,
        cruise: CruiseCommand,
        valid_speed_sensors: int,
        bus_fault: bool,
        applied_torque_nm: float | None,
        requested_torque_nm: float,
    ) -> TransitionReason | None:
        if bus_fault:
            return TransitionReason.BUS_FAULT
        if applied_torque_nm is None:
            return TransitionReason.POWERTRAIN_STALE
        if valid_speed_sensors < self._config.min_valid_speed_sensors:
            return TransitionReason.TOO_FEW_SPEED_SENSORS
        if cruise.brake_pressed:
            return TransitionReason.BRAKE
        if cruise.cancel:
            return TransitionReason.CANCEL
        if not cruise.accel_pressed and not math.isfinite(requested_torque_nm):
            return TransitionReason.INVALID_REQUEST
        return None

    @staticmethod
    def _exit_target(reason: TransitionReason, state: GateState) -> GateState:
        if reason in _FAULT_OF_REASON:
            return GateState.FAULT
        if reason in (TransitionReason.BRAKE, TransitionReason.CANCEL):
            return GateState.STANDBY
        if reason is TransitionReason.ACCEL_PRESSED:
            return GateState.PAUSED
        assert reason is TransitionReason.ACCEL_RELEASED, reason
        return GateState.ENGAGED

    def _enter(
        self,
        now_s: float,
        target: GateState,
        reason: TransitionReason,
        applied_torque_nm: float | None = None,
    ) -> Transition:
        transition = Transition(now_s, self._state, target, reason)
        self._transitions.append(transition)
        self._state = target
        self._fault = _FAULT_OF_REASON.get(reason, FaultCode.NONE)
        if target is GateState.ENGAGED and applied_torque_nm is not None:
            self._last_torque_nm = self._clip(self._snap(applied_torque_nm))
        return transition

    # -------------------------------------------------------------- limiter
    def _snap(self, torque_nm: float) -> float:
        step = self._config.resolution_nm
        return torque_nm if step is None else round(torque_nm / step) * step

    def _clip(self, torque_nm: float) -> float:
        return min(max(torque_nm, self._config.torque_min_nm), self._config.torque_max_nm)

    def _limit(self, requested_torque_nm: float) -> float:
        config = self._config
        last = self._last_torque_nm
        delta = self._clip(requested_torque_nm) - last
        delta = min(max(delta, -config.rate_limit_nm), config.rate_limit_nm)
        if config.resolution_nm is not None:
            # Round the step toward zero so neither the limit nor the rate is exceeded.
            delta = math.trunc(delta / config.resolution_nm) * config.resolution_nm
        torque = self._clip(last + delta)
        self._last_torque_nm = torque
        return torque
