"""One tick of the cruise-control service, without any bus, clock or I/O.

Each tick (default 100 Hz) :meth:`CruiseControl.tick` takes the receive snapshot of the
validity layer and

1. whitens the valid speed readings (GNSS noise from its frame's accuracy) and fuses them
   (Proposition 1), dropping sensors that are missing or invalid this tick;
2. hands the controller the tick's data (fused speed and variance, applied torque, the request
   sent on the previous tick) — the vehicle form runs its Kalman filter and lag identification
   on them — and accumulates the fused estimate and its variance over the control period;
3. at each control-period boundary (default 0.1 s), while engaged, designs α (Proposition 3)
   from the period's information, shapes the set speed into a reference plan within what the
   controller says the car can deliver, and asks the controller for the period's request; the
   request then ramps to it over the period's ticks (or steps, for controllers that say so),
   and the reference governor holds the reference when the controller is saturated with the
   car behind; while not engaged the controller observes the driver's driving;
4. passes the request through the command gate (limits, rate limit, state machine); a fault
   the controller reports (an implausible input, a lost estimator) latches the gate.

The controller is any :class:`~rpic_can.cruise_controller.CruiseController`; by default the one
``controller.form`` names (:func:`make_controller`). The service, the demo, the replay tool, the
simulator and the tests all drive this same class.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rpic_can.codec import Codec
from rpic_can.config import ServiceConfig
from rpic_can.control import ControlStatus, ParameterInvariantController
from rpic_can.cruise_controller import Capability, CommandLimits, CruiseController, PeriodInput
from rpic_can.design import design_alpha
from rpic_can.estimator import EstimatorSettings
from rpic_can.fusion import FusionResult, fuse, max_corrupted
from rpic_can.reference import ReferenceLimits, ReferenceShaper
from rpic_can.safety import (
    CommandGate,
    FaultCode,
    GateConfig,
    GateOutput,
    GateState,
    TorqueCommand,
    Transition,
)
from rpic_can.sensor_compensation import (
    WHEEL_POSITIONS,
    WheelCalibration,
    centre_speed_mps,
)
from rpic_can.validity import SENSOR_MESSAGES, Receiver, ReceiveSnapshot
from rpic_can.vehicle_control import VehicleControlSettings, VehicleCruiseController
from rpic_can.warm_up import synthetic_drive
from rpic_can.window_cruise import WindowCruiseController

__all__ = [
    "CruiseControl",
    "TickResult",
    "gate_config",
    "make_controller",
    "reference_limits",
    "request_signals",
    "status_signals",
    "vehicle_settings",
]


@dataclass(frozen=True, slots=True)
class TickResult:
    """What the service decided on one tick.

    Attributes:
        tick: tick number since start.
        time_s: the tick's time (monotonic s).
        command: the torque request to send.
        state, fault: the gate's state and latched fault after this tick.
        transition: the state change taken this tick, if any.
        sensors: sensor names (status-mask order).
        speeds_mps: each sensor's reading as a speed (reading / gain) as fused, i.e. after the
            honest-sensor compensation (docs/fusion.md); NaN when not valid.
        trusted: per sensor, trusted by the fusion this tick (False when not valid).
        estimate_mps: fused speed (NaN when no sensor is valid).
        information: ``c_Sᵀ c_S`` of the trusted sensors this tick, 1/(m/s)² (0 when none).
        alpha: the α of the latest design (per control period).
        alpha_bound: Proposition 3's bound at the latest design (None: no controller exists).
        reference_mps: the shaped reference speed now.
        set_speed_mps: the driver's set speed (NaN if no valid cruise command).
        requested_nm: the controller's (held) request before the gate.
        applied_nm: the powertrain's applied torque (NaN when stale).
        designed: a control period ended on this tick and the controller ran.
        controller_status: what the controller did at its latest step.
        governed: the reference was held at the latest design because the controller was
            saturated with the car behind it (the reference governor).
    """

    tick: int
    time_s: float
    command: TorqueCommand
    state: GateState
    fault: FaultCode
    transition: Transition | None
    sensors: tuple[str, ...]
    speeds_mps: tuple[float, ...]
    trusted: tuple[bool, ...]
    estimate_mps: float
    information: float
    alpha: float
    alpha_bound: float | None
    reference_mps: float
    set_speed_mps: float
    requested_nm: float
    applied_nm: float
    designed: bool
    controller_status: ControlStatus
    governed: bool = False

    @property
    def trusted_mask(self) -> int:
        """The trusted sensors as status-frame bits (bit i = ``sensors[i]``)."""
        return sum(1 << i for i, t in enumerate(self.trusted) if t)


def request_signals(command: TorqueCommand) -> dict[str, float | int]:
    """The TORQUE_REQUEST payload signals (DBC names, N·m) for ``command``."""
    return {"TORQUE_REQUEST": command.torque_nm, "REQUEST_ACTIVE": int(command.active)}


def status_signals(
    result: TickResult, overruns: int, auth_alert: bool = False
) -> dict[str, float | int]:
    """The RPIC_STATUS payload signals for a tick's result, the loop's overrun count and
    whether the secured receive path dropped a frame since the last status frame (α clipped
    to [0, 1] and rounded to the DBC's 0.0001, overruns saturated at 65535)."""
    return {
        "STATE": int(result.state),
        "TRUSTED_MASK": result.trusted_mask,
        "AUTH_ALERT": int(auth_alert),
        "ALPHA": round(min(max(result.alpha, 0.0), 1.0), 4),
        "FAULT_CODE": int(result.fault),
        "OVERRUNS": min(overruns, 65_535),
    }


def gate_config(config: ServiceConfig) -> GateConfig:
    """The command gate's limits from the service configuration (rate limit per tick)."""
    s = config.safety
    per_tick = s.rate_limit_nm_per_s * config.loop.tick_s
    return GateConfig(
        torque_min_nm=s.torque_min_nm,
        torque_max_nm=s.torque_max_nm,
        rate_limit_nm=max(0.5, round(per_tick * 2.0) / 2.0),
        min_valid_speed_sensors=s.min_valid_speed_sensors,
        resolution_nm=0.5,
    )


ACCEL_FIT_S = 0.5
"""The car's measured acceleration is the least-squares slope of the fused speed's period
means over this long, s (the readings as measured, before they are carried forward, against
the times they were measured, the tick minus their ages: see :meth:`CruiseControl._fuse`).
From two means it was the difference of two noisy samples: at 10 Hz (one tick a period)
≈ 0.4 m/s² of noise, which the reference then started with at engagement."""


def slope_per_s(times_s: Sequence[float], values: Sequence[float]) -> float:
    """Least-squares slope of ``values`` against ``times_s`` (s), per s; NaN if fewer than two
    points or the times span less than a microsecond.

    Raises:
        ValueError: ``times_s`` and ``values`` differ in length.
    """
    n = len(values)
    if len(times_s) != n:
        raise ValueError(f"times_s: {len(times_s)} times for {n} values")
    if n < 2:
        return math.nan
    t_mean = sum(times_s) / n
    v_mean = sum(values) / n
    den = sum((t - t_mean) ** 2 for t in times_s)
    if den < 1e-12:
        return math.nan
    num = sum((t - t_mean) * (v - v_mean) for t, v in zip(times_s, values, strict=True))
    return num / den


MAX_REFERENCE_DELAY_S = 1.0
"""Longest powertrain delay the reference follows through, s: beyond any car's (0.1–0.8 s in
the fleet), so an identification gone wrong cannot hold the reference back for long."""

MAX_HANDOVER_ACCEL_MPS2 = 5.0
"""Largest acceleration the reference starts with when taking over from the driver, m/s²."""


def reference_limits(config: ServiceConfig) -> ReferenceLimits:
    """The comfort limits of the set-speed shaping from the service configuration."""
    r = config.reference
    return ReferenceLimits(
        max_accel_mps2=r.max_accel_mps2,
        max_decel_mps2=r.max_decel_mps2,
        max_jerk_mps3=r.max_jerk_mps3,
        max_jerk_low_speed_mps3=r.max_jerk_low_speed_mps3,
        low_speed_mps=r.low_speed_mps,
    )


def make_controller(config: ServiceConfig) -> CruiseController:
    """The speed controller ``config.controller.form`` names, set up from the configuration."""
    c = config.controller
    if c.form == "window":
        return WindowCruiseController(
            ParameterInvariantController(
                window=c.window,
                horizon=c.horizon,
                u_min=config.safety.torque_min_nm,
                u_max=config.safety.torque_max_nm,
                excitation=c.excitation_nm,
                rcond=c.rcond,
                identification=c.identification,
                input_gain_sign=c.input_gain_sign,
                max_condition=c.max_condition,
            )
        )
    return VehicleCruiseController(
        vehicle_settings(config), config.loop.tick_s, config.loop.ticks_per_control
    )


def vehicle_settings(config: ServiceConfig) -> VehicleControlSettings:
    """The vehicle form's settings from ``config.controller`` (what :func:`make_controller`
    builds it with; a benchmark may ``dataclasses.replace`` a field of them)."""
    c = config.controller
    return VehicleControlSettings(
        horizon_s=c.plan_horizon_s,
        smoothness_s2=c.smoothness_s2,
        conservative_sigmas=c.conservative_sigmas,
        max_dead_time_s=c.max_dead_time_s,
        prior_lag_s=c.prior_lag_s,
        capability_margin=c.capability_margin,
        estimator=EstimatorSettings(
            mass_min_kg=c.mass_min_kg,
            mass_max_kg=c.mass_max_kg,
            wheel_radius_min_m=c.wheel_radius_min_m,
            wheel_radius_max_m=c.wheel_radius_max_m,
        ),
    )


class CruiseControl:
    """Fusion, α design, control and command gate, one tick at a time.

    Args:
        config: the service configuration.
        controller: the speed controller; by default the one ``config.controller.form``
            names (:func:`make_controller`). The simulator swaps in its baselines here.
    """

    def __init__(self, config: ServiceConfig, controller: CruiseController | None = None) -> None:
        self.config = config
        self._sensors = config.sensor_names
        self._gains = np.array([config.sensors.by_name(n).gain for n in self._sensors])
        self._stds = np.array([config.sensors.by_name(n).std_mps for n in self._sensors])
        # A reading is on time while it is at most two of its message's cycle times old.
        codec = Codec()
        self._on_time_s = [2.0 * codec.spec(SENSOR_MESSAGES[n]).period_s for n in self._sensors]
        self._wheels = tuple(n for n in self._sensors if n in WHEEL_POSITIONS)
        # Per sensor, as plain floats for the tick (read once here, not on every tick).
        self._gain_list = [float(g) for g in self._gains]
        self._std_list = [float(s) for s in self._stds]
        self._positions = [WHEEL_POSITIONS.get(n) for n in self._sensors]
        self._frame_accuracy_index = (
            self._sensors.index("GNSS")
            if "GNSS" in self._sensors and config.sensors.GNSS.use_frame_accuracy
            else -1
        )
        self._max_age_s = config.fusion.max_age_compensation_s
        # Per sensor: the receive stamp of the reading last fused, and for how many ticks since
        # it has been the latest (its age in ticks, counted here: see _fuse).
        self._reading_stamp: list[float | None] = [None] * len(self._sensors)
        self._reading_ticks = [0] * len(self._sensors)
        self.calibration = WheelCalibration(config.compensation, self._wheels)
        self._period_ticks = config.loop.ticks_per_control
        self._tick_s = config.loop.tick_s
        self._period_s = config.loop.control_period_s
        self.controller: CruiseController = (
            controller if controller is not None else make_controller(config)
        )
        s = config.safety
        self.limits = CommandLimits(s.torque_min_nm, s.torque_max_nm, s.rate_limit_nm_per_s)
        self._reference_limits = reference_limits(config)
        self.reference = ReferenceShaper(self._reference_limits)
        self.gate = CommandGate(gate_config(config))
        self._tick = -1
        self._acc_estimate = 0.0
        self._acc_variance = 0.0
        self._acc_fused = 0
        self._acc_applied = 0.0
        self._acc_applied_n = 0
        self._held_nm = math.nan
        self._ramp_from_nm = math.nan
        self._ramp_ticks = 0  # > 0 while a ramp to _held_nm is under way (0: hold _held_nm)
        self._ramp_done = 0  # ticks of the current ramp done
        self._last_sent_nm = math.nan
        self._governed = False
        self.governed_periods = 0
        # The last period means of the fused speed before it was carried forward, and of the
        # times its readings were measured (a gap restarts them): the car's acceleration.
        fit_points = max(2, round(ACCEL_FIT_S / config.loop.control_period_s) + 1)
        self._period_means: deque[float] = deque(maxlen=fit_points)
        self._period_times_s: deque[float] = deque(maxlen=fit_points)
        self._acc_measured = 0.0  # Σ over the period's ticks of the fused speed not carried
        self._acc_measured_at_s = 0.0  # Σ of the times that speed was measured at
        self._measured_accel_mps2 = math.nan
        # This tick's fused speed before carrying, and when its readings were measured (s).
        self._measured_mps = math.nan
        self._measured_at_s = math.nan
        self._reference_from_mps = math.nan
        self._reference_ticks = 0
        self._reference_span_ticks = self._period_ticks  # ticks from _reference_from to its end
        self._reference_lag_s = 0.0  # the powertrain delay the reference follows through, s
        self._alpha = config.design.alpha_fallback
        self._alpha_bound: float | None = None

    @property
    def sensors(self) -> tuple[str, ...]:
        return self._sensors

    def warm_up(self) -> None:
        """Run every path of a tick once on scratch objects, before the loop starts.

        Fusion over every number of valid sensors, the α design, and a made-up drive through
        :meth:`tick` on a scratch receiver and cruise control (:mod:`rpic_can.warm_up`: standby,
        engagement, saturating steps, a lying wheel, brake, resume, a stale command, cancel).
        The first run of a path costs more than later ones (paging, symbol binding, and in an
        emulator the translation of machine code): in the HIL VM the slowest tick of a cruise
        drive took 74 ms on its first pass and 17 ms on a second. This instance is not touched:
        its ticks are the same with or without.
        """
        f = self.config.fusion
        rng = np.random.default_rng(0)
        for count in range(len(self._sensors), 0, -1):
            gains, stds = self._gains[:count], self._stds[:count]
            z = 10.0 * gains + rng.normal(0.0, stds)
            m_allowed = max_corrupted(count)
            m = m_allowed if f.max_corrupted is None else min(f.max_corrupted, m_allowed)
            fuse(
                z / stds,
                gains / stds,
                max_corrupted=m,
                policy=f.policy,
                significance=f.significance,
            )
        d = self.config.design
        design_alpha(d.alpha_star, d.eta_mps2, d.sigma_mps2, 1e4, d.alpha_max, d.alpha_fallback)
        scratch = CruiseControl(self.config, make_controller(self.config))
        codec = Codec()

        def step(snapshot: ReceiveSnapshot) -> tuple[float, bool]:
            command = scratch.tick(snapshot).command
            return command.torque_nm, command.active

        synthetic_drive(codec, Receiver(codec, self.config.validity), self.config.loop.tick_s, step)

    def force_fault(self, now_s: float, fault: FaultCode) -> GateOutput:
        """Latch a fault seen outside the numeric path (internal error, loop overrun)."""
        return self.gate.force_fault(now_s, fault)

    # ------------------------------------------------------------------ the tick
    def tick(self, snapshot: ReceiveSnapshot) -> TickResult:
        """Decide this tick's request from the validity layer's snapshot."""
        self._tick += 1
        speeds, fused, trusted = self._fuse(snapshot)
        applied = (
            snapshot.powertrain.value.applied_torque_nm
            if snapshot.powertrain.valid and snapshot.powertrain.value is not None
            else math.nan
        )
        cruise = snapshot.cruise.value if snapshot.cruise.valid else None
        set_speed = (
            min(cruise.set_speed_mps, self.config.safety.max_set_speed_mps)
            if cruise is not None
            else math.nan
        )
        # While the driver presses a pedal (or the command that says so is not valid) the
        # applied torque is the driver's, not the powertrain's response to the request: the
        # response is not learnt from it (one such tick once made a 0.1 s powertrain a 5 s one).
        followed_nm = self._last_sent_nm
        if cruise is None or cruise.accel_pressed or cruise.brake_pressed:
            followed_nm = math.nan
        controller_fault = self.controller.observe_tick(
            fused.estimate if fused is not None else math.nan,
            fused.variance if fused is not None else math.inf,
            applied,
            followed_nm,
        )
        if fused is not None:
            self._acc_estimate += fused.estimate
            self._acc_variance += fused.variance
            self._acc_fused += 1
            self._acc_measured += self._measured_mps
            self._acc_measured_at_s += self._measured_at_s
        if math.isfinite(applied):
            self._acc_applied += applied
            self._acc_applied_n += 1

        designed = False
        if (self._tick + 1) % self._period_ticks == 0:
            designed = self._control_period(
                set_speed, fused.estimate if fused is not None else math.nan
            )

        state_before = self.gate.state
        if state_before is GateState.ENGAGED:
            request = self._request_now()  # non-finite: the gate's INVALID_REQUEST fault
        else:
            request = applied if math.isfinite(applied) else 0.0
        if controller_fault is not None and state_before in (GateState.ENGAGED, GateState.PAUSED):
            gate = self.gate.force_fault(snapshot.time_s, controller_fault)
        else:
            gate = self.gate.step_snapshot(snapshot, request)
        if gate.state is not state_before and gate.state is GateState.ENGAGED:
            # Entering control: the reference starts at the measured speed and the request
            # continues from the applied torque until the next design.
            # It starts with the car's acceleration (the slope of the last ACCEL_FIT_S of period
            # means), so that taking over from a driver who is accelerating or braking is
            # jerk-limited too.
            start = fused.estimate if fused is not None else self.reference.speed_mps
            accel = self._measured_accel_mps2
            if not math.isfinite(accel):
                accel = 0.0
            # Not clipped to the comfort limits: a driver who releases the accelerator at
            # 4 m/s² is brought down to them at the jerk limit, not by a step of acceleration.
            self._reference_lag_s = self._powertrain_delay_s(
                self.controller.capability(self.limits)
            )
            self.reference.reset(
                start,
                min(max(accel, -MAX_HANDOVER_ACCEL_MPS2), MAX_HANDOVER_ACCEL_MPS2),
                self._reference_lag_s,
            )
            self._reference_from_mps = math.nan
            if math.isfinite(set_speed):
                # Engaged between two period ends: the reference moves from now to the next
                # one, tick by tick, so that the first plan starts from where it is then.
                # (Held at the engagement speed until then, it fell up to a period behind a
                # car handed over at the driver's acceleration, 0.24 m/s at 2.4 m/s², and
                # stayed that far behind: the plan saturated to catch up, the governor held
                # the reference, and it ran 1.1 m/s behind the car after an override.)
                span = self._period_ticks - (self._tick + 1) % self._period_ticks
                self._reference_from_mps = self.reference.speed_mps
                self.reference.advance(
                    set_speed, span * self._tick_s, self._reference_limits, self._reference_lag_s
                )
                self._reference_ticks = 0
                self._reference_span_ticks = span
            self._held_nm = applied if math.isfinite(applied) else 0.0
            self._ramp_ticks = 0
            self.controller.engage(start, self._held_nm)
        self._last_sent_nm = gate.command.torque_nm if gate.command.active else math.nan

        return TickResult(
            tick=self._tick,
            time_s=snapshot.time_s,
            command=gate.command,
            state=gate.state,
            fault=gate.fault,
            transition=gate.transition,
            sensors=self._sensors,
            speeds_mps=tuple(speeds),
            trusted=trusted,
            estimate_mps=fused.estimate if fused is not None else math.nan,
            information=fused.information if fused is not None else 0.0,
            alpha=self._alpha,
            alpha_bound=self._alpha_bound,
            reference_mps=self._reference_now(),
            set_speed_mps=set_speed,
            requested_nm=self._held_nm,
            applied_nm=applied,
            designed=designed,
            controller_status=self.controller.status,
            governed=self._governed,
        )

    def _request_now(self) -> float:
        """The request this tick: the held value, or the next point of the current ramp."""
        if self._ramp_ticks > 0:
            self._ramp_done += 1
            share = self._ramp_done / self._period_ticks
            if self._ramp_done >= self._period_ticks:
                self._ramp_ticks = 0
                return self._held_nm
            return self._ramp_from_nm + share * (self._held_nm - self._ramp_from_nm)
        return self._held_nm

    # ------------------------------------------------------------------ pieces
    def _fuse(
        self, snapshot: ReceiveSnapshot
    ) -> tuple[list[float], FusionResult | None, tuple[bool, ...]]:
        """Speeds per sensor (NaN when invalid), the fusion over the valid ones, and which of
        all the sensors it trusted.

        Each speed is carried forward to the tick by its age (at most
        ``fusion.max_age_compensation_s``) times the car's measured acceleration. That
        acceleration is fitted to what was measured, not to what was carried: the fused speed
        with every carry taken out again, against the tick minus its readings' ages (their
        fusion weights' mean). Fitted to the carried speed it fed on itself — the carry raises
        the slope that sets the carry — and with frames that waited 0.25 s in the socket (the
        HIL VM under load) it rang at ±1 m/s² and pulled the fused speed 1.7 m/s off the car.

        The age is counted in ticks: how many ticks this reading has been the latest of its
        sensor (ticks run: deadlines an overrun skipped are not counted), so that a decision
        does not depend on receive times to the microsecond (a replay from a bus log has the
        bus's times, not the daemon's). A frame that arrived late — older than two of its
        message's cycle times when drained — is carried by that excess if it is larger. A
        sensor's lie is not changed by it; delaying frames moves a reading by at most the cap
        times the acceleration. What each rule was measured to cost or fix is in
        docs/controller.md ("Held and late readings carried forward").

        Then the honest-sensor compensation (:mod:`rpic_can.sensor_compensation`, unless
        ``compensation.enabled`` is false): the GNSS speed is carried forward by its latency;
        each wheel is mapped to the centre of the rear axle with the yaw rate, divided by its
        learnt scale and slip, and its standard deviation widened by its honest tolerance.
        After the fusion the calibration learns from the tick. The speeds
        returned are those fused (compensated)."""
        speeds: list[float] = []
        y, c = [], []  # whitened readings and gains of the valid sensors
        carried, lags = [], []  # per valid sensor: m/s carried forward; its age, s
        accel = self._measured_accel_mps2 if math.isfinite(self._measured_accel_mps2) else 0.0
        max_age = self._max_age_s
        tick_s = self._tick_s
        comp = self.config.compensation
        compensate = comp.enabled
        yaw = 0.0
        if compensate and snapshot.yaw_rate.valid and snapshot.yaw_rate.value is not None:
            yaw = snapshot.yaw_rate.value
        torque = 0.0
        if snapshot.powertrain.valid and snapshot.powertrain.value is not None:
            torque = snapshot.powertrain.value.applied_torque_nm
        corrections = self.calibration.corrections(torque) if compensate else []
        wheel_speeds: list[float] = []  # centre speeds before correction, for the calibration
        wheel_noise: list[float] = []
        now_s = snapshot.time_s
        readings = snapshot.speeds
        for i, name in enumerate(self._sensors):
            reading = readings[name]
            received = reading.received_s
            if received != self._reading_stamp[i]:  # a new reading: age 0 ticks
                self._reading_stamp[i] = received
                self._reading_ticks[i] = 0
            else:
                self._reading_ticks[i] += 1
            position = self._positions[i]
            if not reading.valid or reading.speed_mps is None:
                speeds.append(math.nan)
                if position is not None:
                    wheel_speeds.append(math.nan)
                    wheel_noise.append(0.0)
                continue
            std = self._std_list[i]
            if i == self._frame_accuracy_index:
                std = max(std, reading.accuracy_mps or std)
            gain = self._gain_list[i]
            measured = reading.speed_mps
            lag_s = self._reading_ticks[i] * tick_s  # the reading's age, s
            if received is not None:
                lag_s = max(lag_s, now_s - received - self._on_time_s[i])
            carry_s = min(lag_s, max_age)  # how long it is carried forward, s
            if compensate and position is None and comp.gnss_latency_s > 0.0:
                carry_s += comp.gnss_latency_s
                lag_s += comp.gnss_latency_s
            measured += gain * accel * carry_s
            carry = accel * carry_s
            if compensate and position is not None:
                w = len(wheel_speeds)
                centre = centre_speed_mps(
                    position, measured / gain, yaw, comp.track_width_m, comp.wheelbase_m
                )
                speed = centre / corrections[w]
                carry /= corrections[w]
                noise = std / gain
                tolerance = self.calibration.tolerance(w) * abs(speed)
                wheel_speeds.append(centre)
                wheel_noise.append(noise)
                measured = speed * gain
                std = gain * math.sqrt(noise * noise + tolerance * tolerance)
            speeds.append(measured / gain)
            y.append(measured / std)
            c.append(gain / std)
            carried.append(carry)
            lags.append(lag_s)
        if not y:
            self._measured_mps = self._measured_at_s = math.nan
            return speeds, None, (False,) * len(speeds)
        m_allowed = max_corrupted(len(y))
        m_config = self.config.fusion.max_corrupted
        m = m_allowed if m_config is None else min(m_config, m_allowed)
        fused = fuse(
            y,
            c,
            max_corrupted=m,
            policy=self.config.fusion.policy,
            significance=self.config.fusion.significance,
        )
        mask: list[bool] = fused.mask.tolist()  # Python bools: cheaper to walk than numpy's
        trusted = self._expand(tuple(mask), speeds)
        # The estimate is Σ c²·speed / Σ c² over the trusted sensors: without the carries and
        # at the tick minus the weights' mean age, it is what the sensors measured, and when.
        weight = weighted_carry = weighted_lag = 0.0
        for ci, carry, lag_s, t in zip(c, carried, lags, mask, strict=True):
            if t:
                ci2 = ci * ci
                weight += ci2
                weighted_carry += ci2 * carry
                weighted_lag += ci2 * lag_s
        if weight > 0.0:
            self._measured_mps = fused.estimate - weighted_carry / weight
            # On the clock of ticks run, as the ages are: a replay from a bus log, with other
            # tick times, fits the same slope.
            self._measured_at_s = self._tick * tick_s - weighted_lag / weight
        else:
            self._measured_mps = self._measured_at_s = math.nan
        if compensate and self._wheels:
            wheel_trusted = [t for t, wheel in zip(trusted, self._positions, strict=True) if wheel]
            self.calibration.update(
                wheel_speeds,
                wheel_noise,
                fused.estimate,
                wheel_trusted,
                torque,
                self.config.loop.tick_s,
                accel,
            )
        return speeds, fused, trusted

    @staticmethod
    def _expand(trusted_valid: tuple[bool, ...], speeds: list[float]) -> tuple[bool, ...]:
        """Map the fusion mask (over valid sensors only) back onto all sensors."""
        out, j = [], 0
        for speed in speeds:
            if math.isnan(speed):
                out.append(False)
            else:
                out.append(trusted_valid[j] if j < len(trusted_valid) else False)
                j += 1
        return tuple(out)

    def _control_period(self, set_speed: float, speed_now: float) -> bool:
        """End of a control period: the controller observes or designs; the reference moves.

        ``speed_now`` is this tick's fused speed (the governor compares it with the reference
        now; the period's mean lags by half a period, 0.15 m/s at 3 m/s²). Returns whether
        the controller designed.
        """
        n = self._acc_fused
        estimate = self._acc_estimate / n if n else math.nan
        measured = self._acc_measured / n if n else math.nan
        measured_at_s = self._acc_measured_at_s / n if n else math.nan
        # Variance of a mean of n estimates with independent noise: Σ var / n².
        information = n * n / self._acc_variance if n and self._acc_variance > 0 else 0.0
        applied_mean = self._acc_applied / self._acc_applied_n if self._acc_applied_n else math.nan
        self._acc_estimate = self._acc_variance = self._acc_applied = 0.0
        self._acc_measured = self._acc_measured_at_s = 0.0
        self._acc_fused = self._acc_applied_n = 0
        if math.isfinite(measured) and math.isfinite(measured_at_s):
            self._period_means.append(measured)
            self._period_times_s.append(measured_at_s)
        else:
            self._period_means.clear()
            self._period_times_s.clear()
        self._measured_accel_mps2 = slope_per_s(self._period_times_s, self._period_means)
        engaged = self.gate.state is GateState.ENGAGED
        if not engaged and math.isfinite(estimate):
            self.reference.reset(estimate)
        design = engaged and math.isfinite(set_speed) and math.isfinite(estimate)
        limits = self._reference_limits
        reference = np.empty(0)
        alpha = self._alpha
        if design:
            d = self.config.design
            result = design_alpha(
                d.alpha_star, d.eta_mps2, d.sigma_mps2, information, d.alpha_max, d.alpha_fallback
            )
            alpha = result.alpha
            self._alpha, self._alpha_bound = result.alpha, result.bound
            capability = self.controller.capability(self.limits)
            if capability is not None:
                limits = limits.within(
                    capability.accel_max_mps2, capability.decel_max_mps2, capability.jerk_max_mps3
                )
            self._reference_lag_s = self._powertrain_delay_s(capability)
            reference = self.reference.plan(
                set_speed, self.controller.horizon, self._period_s, limits, self._reference_lag_s
            )
        last_request = self._last_sent_nm
        if not math.isfinite(last_request):
            last_request = self._held_nm if math.isfinite(self._held_nm) else 0.0
        plan = self.controller.control_period(
            PeriodInput(
                estimate_mps=estimate,
                information=information,
                applied_mean_nm=applied_mean,
                design=design,
                alpha=alpha,
                reference_mps=reference,
                last_request_nm=last_request,
                limits=self.limits,
                accel_max_mps2=self.config.reference.envelope_accel_mps2,
                decel_max_mps2=self.config.reference.envelope_decel_mps2,
            )
        )
        if plan is None:
            return False
        if plan.ramp:
            self._ramp_from_nm = last_request
            self._ramp_ticks = self._period_ticks
            self._ramp_done = 0
        else:
            self._ramp_ticks = 0
        self._held_nm = plan.request_nm
        # The reference governor: a saturated controller with the car behind the reference by
        # more than governor_gap_mps (in the direction the reference is heading) holds the
        # reference where it is until the car has caught up.
        now = speed_now if math.isfinite(speed_now) else estimate
        behind = self.reference.speed_mps - now
        heading = set_speed - self.reference.speed_mps
        gap = self.config.controller.governor_gap_mps
        self._governed = (
            plan.saturated != 0
            and plan.saturated * behind > gap
            and (plan.saturated * heading > 0.0 or plan.saturated * self.reference.accel_mps2 > 0.0)
        )
        self._reference_from_mps = self.reference.speed_mps
        self._reference_span_ticks = self._period_ticks
        if self._governed:
            self.governed_periods += 1
        else:
            self.reference.advance(set_speed, self._period_s, limits, self._reference_lag_s)
        self._reference_ticks = 0
        return True

    def _powertrain_delay_s(self, capability: Capability | None) -> float:
        """The delay the reference follows through (s): the identified powertrain's, when the
        configuration asks for it and the controller knows one."""
        if capability is None or not self.config.reference.follow_powertrain_lag:
            return 0.0
        delay = capability.delay_s
        return min(delay, MAX_REFERENCE_DELAY_S) if math.isfinite(delay) and delay > 0.0 else 0.0

    def _reference_now(self) -> float:
        """The reference at this tick: between the period's start and end value, on a line.

        The controller aims at the reference at each period's end; between ends the car should
        be on the straight line between them (what the ride is judged against, tick by tick).
        """
        if not math.isfinite(self._reference_from_mps) or self.gate.state is not GateState.ENGAGED:
            return self.reference.speed_mps
        share = min(self._reference_ticks / self._reference_span_ticks, 1.0)
        self._reference_ticks += 1
        end = self.reference.speed_mps
        return self._reference_from_mps + share * (end - self._reference_from_mps)
