"""Command gate: transition table, torque sweep per state, random-sequence safety invariants."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rpic_can.codec import Codec
from rpic_can.safety import (
    INACTIVE,
    CommandGate,
    FaultCode,
    GateConfig,
    GateOutput,
    GateState,
    TorqueCommand,
    TransitionReason,
)
from rpic_can.validity import CruiseCommand, Receiver

S = GateState
R = TransitionReason
CONFIG = GateConfig(
    torque_min_nm=-1500.0, torque_max_nm=2500.0, rate_limit_nm=25.0, min_valid_speed_sensors=3
)
IDLE = CruiseCommand(set_speed_mps=25.0)
PRESS = replace(IDLE, engage=True)


def healthy(**overrides: Any) -> dict[str, Any]:
    inputs: dict[str, Any] = {
        "cruise": IDLE,
        "valid_speed_sensors": 5,
        "bus_fault": False,
        "applied_torque_nm": 100.0,
        "requested_torque_nm": 150.0,
    }
    inputs.update(overrides)
    return inputs


class Driver:
    """Steps a gate with a running clock (100 Hz)."""

    def __init__(self, config: GateConfig = CONFIG) -> None:
        self.gate = CommandGate(config)
        self.t_s = 0.0

    def step(self, **inputs: Any) -> GateOutput:
        self.t_s += 0.01
        return self.gate.step(self.t_s, **healthy(**inputs))

    def to(self, state: GateState) -> None:
        """Bring the gate to ``state`` with all buttons released afterwards."""
        if state is S.OFF:
            assert self.gate.state is S.OFF
            return
        self.step()  # OFF -> STANDBY
        if state is S.STANDBY:
            return
        self.step(cruise=PRESS)  # -> ENGAGED
        self.step()  # release the button
        if state is S.ENGAGED:
            return
        if state is S.PAUSED:
            self.step(cruise=replace(IDLE, accel_pressed=True))
            return
        self.step(bus_fault=True)  # -> FAULT
        self.step()
        assert self.gate.state is S.FAULT


def _assert_exactly_inactive(command: TorqueCommand) -> None:
    assert command == INACTIVE
    assert command.active is False
    assert command.torque_nm == 0.0
    assert not math.copysign(1.0, command.torque_nm) < 0  # not even -0.0


def test_state_and_fault_values_are_the_dbc_enums() -> None:
    codec = Codec()
    assert codec.choices("RPIC_STATUS", "STATE") == {s.value: s.name for s in GateState}
    assert codec.choices("RPIC_STATUS", "FAULT_CODE") == {f.value: f.name for f in FaultCode}


# (start state, inputs for one tick, expected state, transition reason, refusal reason)
TABLE: list[tuple[GateState, dict[str, Any], GateState, R | None, R | None]] = [
    (S.OFF, {"cruise": None}, S.OFF, None, None),
    (S.OFF, {}, S.STANDBY, R.CRUISE_COMMAND_AVAILABLE, None),
    (S.OFF, {"cruise": PRESS}, S.STANDBY, R.CRUISE_COMMAND_AVAILABLE, None),  # held ≠ edge
    (S.OFF, {"bus_fault": True}, S.STANDBY, R.CRUISE_COMMAND_AVAILABLE, None),
    (S.STANDBY, {}, S.STANDBY, None, None),
    (S.STANDBY, {"cruise": None}, S.OFF, R.CRUISE_COMMAND_LOST, None),
    (S.STANDBY, {"cruise": PRESS}, S.ENGAGED, R.ENGAGE, None),
    (S.STANDBY, {"cruise": replace(IDLE, resume=True)}, S.ENGAGED, R.RESUME, None),
    (S.STANDBY, {"cruise": replace(PRESS, accel_pressed=True)}, S.PAUSED, R.ENGAGE, None),
    (S.STANDBY, {"cruise": replace(PRESS, brake_pressed=True)}, S.STANDBY, None, R.BRAKE),
    (S.STANDBY, {"cruise": replace(PRESS, cancel=True)}, S.STANDBY, None, R.CANCEL),
    (
        S.STANDBY,
        {"cruise": PRESS, "valid_speed_sensors": 2},
        S.STANDBY,
        None,
        R.TOO_FEW_SPEED_SENSORS,
    ),
    (S.STANDBY, {"cruise": PRESS, "bus_fault": True}, S.STANDBY, None, R.BUS_FAULT),
    (
        S.STANDBY,
        {"cruise": PRESS, "applied_torque_nm": None},
        S.STANDBY,
        None,
        R.POWERTRAIN_STALE,
    ),
    (
        S.STANDBY,
        {"cruise": PRESS, "requested_torque_nm": math.nan},
        S.STANDBY,
        None,
        R.INVALID_REQUEST,
    ),
    (S.STANDBY, {"bus_fault": True, "valid_speed_sensors": 0}, S.STANDBY, None, None),
    (S.ENGAGED, {}, S.ENGAGED, None, None),
    (S.ENGAGED, {"cruise": PRESS}, S.ENGAGED, None, None),
    (S.ENGAGED, {"valid_speed_sensors": 3}, S.ENGAGED, None, None),
    (S.ENGAGED, {"cruise": replace(IDLE, brake_pressed=True)}, S.STANDBY, R.BRAKE, None),
    (S.ENGAGED, {"cruise": replace(IDLE, cancel=True)}, S.STANDBY, R.CANCEL, None),
    (S.ENGAGED, {"cruise": replace(IDLE, accel_pressed=True)}, S.PAUSED, R.ACCEL_PRESSED, None),
    (S.ENGAGED, {"cruise": None}, S.FAULT, R.CRUISE_COMMAND_STALE, None),
    (S.ENGAGED, {"valid_speed_sensors": 2}, S.FAULT, R.TOO_FEW_SPEED_SENSORS, None),
    (S.ENGAGED, {"bus_fault": True}, S.FAULT, R.BUS_FAULT, None),
    (S.ENGAGED, {"applied_torque_nm": None}, S.FAULT, R.POWERTRAIN_STALE, None),
    (S.ENGAGED, {"requested_torque_nm": math.nan}, S.FAULT, R.INVALID_REQUEST, None),
    (S.ENGAGED, {"requested_torque_nm": -math.inf}, S.FAULT, R.INVALID_REQUEST, None),
    # Priority: a fault wins over a driver action.
    (
        S.ENGAGED,
        {"cruise": replace(IDLE, brake_pressed=True), "bus_fault": True},
        S.FAULT,
        R.BUS_FAULT,
        None,
    ),
    (
        S.ENGAGED,
        {"cruise": replace(IDLE, brake_pressed=True, accel_pressed=True)},
        S.STANDBY,
        R.BRAKE,
        None,
    ),
    (S.PAUSED, {"cruise": replace(IDLE, accel_pressed=True)}, S.PAUSED, None, None),
    (
        S.PAUSED,
        {"cruise": replace(IDLE, accel_pressed=True), "requested_torque_nm": math.nan},
        S.PAUSED,
        None,
        None,
    ),
    (S.PAUSED, {}, S.ENGAGED, R.ACCEL_RELEASED, None),
    (S.PAUSED, {"requested_torque_nm": math.nan}, S.FAULT, R.INVALID_REQUEST, None),
    (
        S.PAUSED,
        {"cruise": replace(IDLE, accel_pressed=True, brake_pressed=True)},
        S.STANDBY,
        R.BRAKE,
        None,
    ),
    (
        S.PAUSED,
        {"cruise": replace(IDLE, accel_pressed=True, cancel=True)},
        S.STANDBY,
        R.CANCEL,
        None,
    ),
    (S.PAUSED, {"cruise": None}, S.FAULT, R.CRUISE_COMMAND_STALE, None),
    (S.PAUSED, {"bus_fault": True}, S.FAULT, R.BUS_FAULT, None),
    (
        S.PAUSED,
        {"cruise": replace(IDLE, accel_pressed=True), "valid_speed_sensors": 1},
        S.FAULT,
        R.TOO_FEW_SPEED_SENSORS,
        None,
    ),
    (
        S.PAUSED,
        {"cruise": replace(IDLE, accel_pressed=True), "applied_torque_nm": None},
        S.FAULT,
        R.POWERTRAIN_STALE,
        None,
    ),
    (S.FAULT, {}, S.FAULT, None, None),  # latched
    (S.FAULT, {"cruise": None}, S.FAULT, None, None),
    (S.FAULT, {"cruise": replace(IDLE, cancel=True)}, S.FAULT, None, None),
    (S.FAULT, {"cruise": PRESS}, S.ENGAGED, R.ENGAGE, None),  # recovery by re-engaging
    (S.FAULT, {"cruise": replace(IDLE, resume=True)}, S.ENGAGED, R.RESUME, None),
    (S.FAULT, {"cruise": replace(PRESS, accel_pressed=True)}, S.PAUSED, R.ENGAGE, None),
    (
        S.FAULT,
        {"cruise": PRESS, "valid_speed_sensors": 2},
        S.FAULT,
        None,
        R.TOO_FEW_SPEED_SENSORS,
    ),
    (S.FAULT, {"cruise": PRESS, "bus_fault": True}, S.FAULT, None, R.BUS_FAULT),
    (S.FAULT, {"cruise": replace(PRESS, brake_pressed=True)}, S.FAULT, None, R.BRAKE),
]


@pytest.mark.parametrize(
    ("start", "inputs", "expected", "reason", "refusal"),
    TABLE,
    ids=[f"{c[0].name}-{i}" for i, c in enumerate(TABLE)],
)
def test_transition_table(
    start: GateState,
    inputs: dict[str, Any],
    expected: GateState,
    reason: R | None,
    refusal: R | None,
) -> None:
    driver = Driver()
    driver.to(start)
    assert driver.gate.state is start
    before = len(driver.gate.transitions)
    fault_before = driver.gate.fault
    out = driver.step(**inputs)
    assert out.state is expected
    assert driver.gate.state is expected
    assert out.refusal == refusal
    if reason is None:
        assert out.transition is None
        assert len(driver.gate.transitions) == before
        assert out.fault is fault_before
    else:
        assert out.transition is not None
        assert out.transition.reason == reason
        assert out.transition.from_state is start
        assert out.transition.to_state is expected
        assert out.transition.time_s == pytest.approx(driver.t_s)
        assert driver.gate.transitions[-1] == out.transition
    if expected is S.FAULT:
        assert out.fault is not FaultCode.NONE
        if reason is not None:
            assert out.fault.name == reason.name
    else:
        assert out.fault is FaultCode.NONE
    if expected is S.ENGAGED:
        assert out.command.active
    else:
        _assert_exactly_inactive(out.command)


def test_every_state_and_reason_appears_in_the_table() -> None:
    assert {c[0] for c in TABLE} == set(GateState)
    assert {c[2] for c in TABLE} == set(GateState)
    covered = {c[3] for c in TABLE} | {c[4] for c in TABLE}
    external = {  # only via force_fault
        R.INTERNAL_ERROR,
        R.LOOP_OVERRUN,
        R.ESTIMATOR_DIVERGED,
        R.IMPLAUSIBLE_INPUT,
    }
    assert covered - {None} == set(TransitionReason) - external


def test_a_held_button_needs_a_release_before_it_engages() -> None:
    driver = Driver()
    driver.step(cruise=PRESS)  # OFF -> STANDBY with the button already held
    for _ in range(5):
        assert driver.step(cruise=PRESS).state is S.STANDBY
    driver.step()
    assert driver.step(cruise=PRESS).state is S.ENGAGED
    # Held through a dropout of the cruise command: no engagement when it comes back.
    assert driver.step(cruise=replace(PRESS, brake_pressed=True)).state is S.STANDBY
    assert driver.step(cruise=PRESS).state is S.STANDBY  # still held: no edge
    driver.step(cruise=None)
    assert driver.gate.state is S.OFF
    driver.step(cruise=PRESS)
    assert driver.step(cruise=PRESS).state is S.STANDBY


def test_a_button_held_through_a_fault_does_not_re_engage() -> None:
    driver = Driver()
    driver.to(S.ENGAGED)
    driver.step(cruise=PRESS)  # driver presses "set" while engaged
    assert driver.step(cruise=None).state is S.FAULT  # cruise command lost, button held
    for _ in range(3):
        out = driver.step(cruise=PRESS)  # it comes back with the button still held
        assert out.state is S.FAULT
        _assert_exactly_inactive(out.command)
    driver.step()
    assert driver.step(cruise=PRESS).state is S.ENGAGED


def test_rate_limit_holds_when_it_is_not_a_multiple_of_the_grid() -> None:
    driver = Driver(replace(CONFIG, rate_limit_nm=0.75))
    driver.to(S.STANDBY)
    out = driver.step(cruise=PRESS, applied_torque_nm=0.0, requested_torque_nm=100.0)
    previous = 0.0
    for _ in range(10):
        torque = out.command.torque_nm
        assert 0 < torque - previous <= 0.75
        assert _on_grid(torque)
        previous = torque
        out = driver.step(requested_torque_nm=100.0)
    assert previous == 5.0  # one 0.5 N·m step per tick


def test_fault_latches_until_the_driver_re_engages_and_records_reasons() -> None:
    driver = Driver()
    driver.to(S.ENGAGED)
    driver.step(valid_speed_sensors=1)
    for _ in range(20):  # the cause is gone but the fault stays
        out = driver.step()
        assert out.state is S.FAULT and out.fault is FaultCode.TOO_FEW_SPEED_SENSORS
        _assert_exactly_inactive(out.command)
    out = driver.step(cruise=PRESS)
    assert out.state is S.ENGAGED and out.fault is FaultCode.NONE
    reasons = [(t.from_state, t.to_state, t.reason) for t in driver.gate.transitions]
    assert reasons == [
        (S.OFF, S.STANDBY, R.CRUISE_COMMAND_AVAILABLE),
        (S.STANDBY, S.ENGAGED, R.ENGAGE),
        (S.ENGAGED, S.FAULT, R.TOO_FEW_SPEED_SENSORS),
        (S.FAULT, S.ENGAGED, R.ENGAGE),
    ]


def test_force_fault_from_every_state() -> None:
    for state in GateState:
        driver = Driver()
        driver.to(state)
        out = driver.gate.force_fault(driver.t_s, FaultCode.LOOP_OVERRUN)
        assert out.state is S.FAULT
        _assert_exactly_inactive(out.command)
        if state is not S.FAULT:
            assert out.fault is FaultCode.LOOP_OVERRUN
            assert out.transition is not None and out.transition.reason == R.LOOP_OVERRUN
        else:
            assert out.transition is None  # the first fault stays latched
    with pytest.raises(ValueError, match="fault"):
        CommandGate().force_fault(0.0, FaultCode.NONE)


def _sweep() -> list[float]:
    lo, hi = CONFIG.torque_min_nm - 1000.0, CONFIG.torque_max_nm + 1000.0
    n = 400
    return [lo + (hi - lo) * k / n for k in range(n + 1)] + [-1e12, 1e12, -0.0, 0.01]


def _on_grid(torque_nm: float) -> bool:
    steps = torque_nm / 0.5
    return steps == round(steps)


@pytest.mark.parametrize("state", list(GateState))
def test_torque_sweep_per_state(state: GateState) -> None:
    """Every state × a sweep of requests from below the minimum to above the maximum."""
    driver = Driver()
    driver.to(state)
    keep: dict[str, Any] = {}
    if state is S.OFF:
        keep = {"cruise": None}
    if state is S.PAUSED:
        keep = {"cruise": replace(IDLE, accel_pressed=True)}
    previous = None
    if state is S.ENGAGED:
        previous = driver.step(**keep).command.torque_nm
    # Alternate ascending and descending sweeps so the limiter is pushed both ways.
    sweep = _sweep()
    requests = sweep + sweep[::-1] + sweep[::7] + sweep[::-13]
    for requested in requests:
        out = driver.step(requested_torque_nm=requested, **keep)
        assert out.state is state
        if state is S.ENGAGED:
            assert previous is not None
            command = out.command
            assert command.active is True
            assert CONFIG.torque_min_nm <= command.torque_nm <= CONFIG.torque_max_nm
            assert abs(command.torque_nm - previous) <= CONFIG.rate_limit_nm + 1e-9
            assert _on_grid(command.torque_nm)
            # It moves toward the (clipped) request as fast as allowed.
            target = min(max(requested, CONFIG.torque_min_nm), CONFIG.torque_max_nm)
            gap = target - previous
            assert (
                abs(target - command.torque_nm) <= max(0.0, abs(gap) - CONFIG.rate_limit_nm) + 0.5
            )
            previous = command.torque_nm
        else:
            _assert_exactly_inactive(out.command)


def test_limits_are_reached_and_held() -> None:
    driver = Driver()
    driver.to(S.ENGAGED)
    ticks = math.ceil((CONFIG.torque_max_nm - 100.0) / CONFIG.rate_limit_nm) + 5
    outs = [driver.step(requested_torque_nm=1e6).command.torque_nm for _ in range(ticks)]
    assert outs[-1] == CONFIG.torque_max_nm
    assert max(outs) == CONFIG.torque_max_nm
    ticks = math.ceil((CONFIG.torque_max_nm - CONFIG.torque_min_nm) / CONFIG.rate_limit_nm) + 5
    outs = [driver.step(requested_torque_nm=-1e6).command.torque_nm for _ in range(ticks)]
    assert outs[-1] == CONFIG.torque_min_nm
    assert min(outs) == CONFIG.torque_min_nm


@pytest.mark.parametrize(
    ("applied", "requested", "first"),
    [
        (300.0, 1000.0, 325.0),  # starts from the applied torque, one rate step toward request
        (300.0, 310.0, 310.0),
        (300.0, -1000.0, 275.0),
        (9000.0, 0.0, 2475.0),  # applied above the limit: starts from the limit
        (-9000.0, 0.0, -1475.0),
        (300.2, 300.2, 300.0),  # on the 0.5 N·m grid
    ],
)
def test_engagement_starts_from_the_applied_torque(
    applied: float, requested: float, first: float
) -> None:
    driver = Driver()
    driver.to(S.STANDBY)
    out = driver.step(cruise=PRESS, applied_torque_nm=applied, requested_torque_nm=requested)
    assert out.state is S.ENGAGED
    assert out.command == TorqueCommand(True, first)


def test_re_engagement_after_pause_starts_from_the_applied_torque() -> None:
    driver = Driver()
    driver.to(S.ENGAGED)
    for _ in range(10):
        driver.step(requested_torque_nm=1000.0)
    driver.step(cruise=replace(IDLE, accel_pressed=True), applied_torque_nm=1800.0)
    out = driver.step(applied_torque_nm=1800.0, requested_torque_nm=0.0)
    assert out.transition is not None and out.transition.reason == R.ACCEL_RELEASED
    assert out.command == TorqueCommand(True, 1775.0)


def test_requests_encode_on_the_wire_within_the_rate_limit() -> None:
    codec = Codec()
    driver = Driver()
    driver.to(S.ENGAGED)
    previous = None
    for k, requested in enumerate(_sweep()):
        command = driver.step(requested_torque_nm=requested * (-1) ** k).command
        frame = codec.decode(
            0x100,
            codec.encode(
                "TORQUE_REQUEST",
                {"TORQUE_REQUEST": command.torque_nm, "REQUEST_ACTIVE": command.active},
                k % 16,
            ),
        )
        wire = frame.signals["TORQUE_REQUEST"]
        assert wire == command.torque_nm
        if previous is not None:
            assert abs(wire - previous) <= CONFIG.rate_limit_nm
        previous = wire


def test_no_resolution_grid_when_disabled() -> None:
    driver = Driver(replace(CONFIG, resolution_nm=None, rate_limit_nm=0.3))
    driver.to(S.STANDBY)
    out = driver.step(cruise=PRESS, applied_torque_nm=10.1, requested_torque_nm=20.0)
    assert out.command.torque_nm == pytest.approx(10.4)


# ---------------------------------------------------------------- random sequences
cruise_st = st.one_of(
    st.none(),
    st.builds(
        CruiseCommand,
        set_speed_mps=st.just(25.0),
        engage=st.booleans(),
        cancel=st.sampled_from([False, False, False, True]),
        resume=st.booleans(),
        brake_pressed=st.sampled_from([False, False, False, True]),
        accel_pressed=st.sampled_from([False, False, True]),
    ),
)
tick_st = st.fixed_dictionaries(
    {
        "cruise": cruise_st,
        "valid_speed_sensors": st.sampled_from([5, 5, 4, 3, 2, 0]),
        "bus_fault": st.sampled_from([False, False, False, False, True]),
        "applied_torque_nm": st.one_of(st.floats(-6000, 6000), st.floats(-6000, 6000), st.none()),
        "requested_torque_nm": st.one_of(
            st.floats(-1e5, 1e5), st.floats(-3000, 3000), st.just(math.nan)
        ),
    }
)


@settings(max_examples=150, deadline=None)
@given(ticks=st.lists(tick_st, min_size=1, max_size=120))
def test_safety_invariants_over_random_input_sequences(ticks: list[dict[str, Any]]) -> None:
    gate = CommandGate(CONFIG)
    previous: GateOutput | None = None
    for k, inputs in enumerate(ticks):
        out = gate.step(0.01 * k, **inputs)
        cruise = inputs["cruise"]
        assert (out.fault is FaultCode.NONE) == (out.state is not S.FAULT)
        engaged_before = previous is not None and previous.state is S.ENGAGED
        reference = previous.command.torque_nm if previous is not None else 0.0
        previous = out
        if out.state is not S.ENGAGED:
            _assert_exactly_inactive(out.command)
            continue
        # Engaged only when every condition holds this very tick.
        assert cruise is not None
        assert not (cruise.brake_pressed or cruise.cancel or cruise.accel_pressed)
        assert inputs["valid_speed_sensors"] >= CONFIG.min_valid_speed_sensors
        assert not inputs["bus_fault"]
        assert inputs["applied_torque_nm"] is not None
        assert math.isfinite(inputs["requested_torque_nm"])
        torque = out.command.torque_nm
        assert out.command.active
        assert CONFIG.torque_min_nm <= torque <= CONFIG.torque_max_nm
        assert _on_grid(torque)
        if not engaged_before:  # just (re-)engaged: the limiter starts from the applied torque
            applied = inputs["applied_torque_nm"]
            reference = min(max(round(applied * 2) / 2, CONFIG.torque_min_nm), CONFIG.torque_max_nm)
        assert abs(torque - reference) <= CONFIG.rate_limit_nm + 1e-9


def test_step_snapshot_maps_a_receive_snapshot() -> None:
    codec = Codec()
    rx = Receiver(codec)
    gate = CommandGate(CONFIG)
    counters = {name: 0 for name in ("WHEEL_SPEEDS_FRONT", "WHEEL_SPEEDS_REAR", "GNSS_SPEED")}

    def send_all(t_s: float, engage: bool) -> None:
        values: dict[str, dict[str, float]] = {
            "WHEEL_SPEEDS_FRONT": {"SPEED_FL": 20.0, "SPEED_FR": 20.0},
            "WHEEL_SPEEDS_REAR": {"SPEED_RL": 20.0, "SPEED_RR": 20.0},
            "GNSS_SPEED": {
                "GNSS_SPEED": 20.0,
                "GNSS_SPEED_ACCURACY": 0.2,
                "GNSS_FIX_QUALITY": 2,
            },
            "CRUISE_COMMAND": {
                "SET_SPEED": 25.0,
                "ENGAGE": int(engage),
                "CANCEL": 0,
                "RESUME": 0,
                "BRAKE_PRESSED": 0,
                "ACCEL_PRESSED": 0,
            },
            "POWERTRAIN_STATUS": {"APPLIED_TORQUE": 400.0},
        }
        for name, signals in values.items():
            counter = counters.get(name, 0)
            counters[name] = (counter + 1) % 16
            rx.feed(codec.spec(name).frame_id, codec.encode(name, signals, counter), t_s)

    t = 0.0
    for _ in range(4):
        t += 0.01
        send_all(t, engage=False)
        gate.step_snapshot(rx.evaluate(t), requested_torque_nm=0.0)
    assert gate.state is S.STANDBY
    t += 0.01
    send_all(t, engage=True)
    out = gate.step_snapshot(rx.evaluate(t), requested_torque_nm=1000.0)
    assert out.state is S.ENGAGED
    assert out.command == TorqueCommand(True, 425.0)
    # The bus goes silent: fault on the next evaluation past the silence threshold.
    out = gate.step_snapshot(rx.evaluate(t + 0.2), requested_torque_nm=1000.0)
    assert out.state is S.FAULT
    assert out.fault is FaultCode.BUS_FAULT


def test_history_is_bounded() -> None:
    driver = Driver(replace(CONFIG, history=4))
    for _ in range(10):
        driver.step(cruise=None)
        driver.step()
    assert len(driver.gate.transitions) == 4
    assert driver.gate.transitions[-1].reason == R.CRUISE_COMMAND_AVAILABLE


@pytest.mark.parametrize(
    ("inputs", "name"),
    [
        ({"valid_speed_sensors": -1}, "valid_speed_sensors"),
        ({"valid_speed_sensors": 2.0}, "valid_speed_sensors"),
        ({"applied_torque_nm": math.nan}, "applied_torque_nm"),
        ({"cruise": "engage"}, "cruise"),
        ({"requested_torque_nm": None}, "requested_torque_nm"),
    ],
)
def test_step_argument_errors_name_the_argument(inputs: dict[str, Any], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        CommandGate(CONFIG).step(0.0, **healthy(**inputs))
    with pytest.raises(ValueError, match="now_s"):
        CommandGate(CONFIG).step(math.nan, **healthy())
