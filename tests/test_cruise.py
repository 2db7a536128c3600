"""The service's decision logic closed around the simulated car (simulated time, real frames).

Every tick the vehicle ECU's frames go through the codec and the validity layer as bytes, the
daemon's CruiseControl decides, and its TORQUE_REQUEST frame goes back to the car.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from rpic_can.config import ServiceConfig
from rpic_can.control import ControlStatus
from rpic_can.cruise import gate_config, make_controller, vehicle_settings
from rpic_can.safety import FaultCode, GateState
from rpic_can.vehicle_control import VehicleCruiseController
from sim.closed_loop import SimulatedTick, simulate
from sim.ecu import DriverEvent, DriverScript, SensorAttack
from sim.metrics import settled_mask

CONFIG = ServiceConfig()
TICK = CONFIG.loop.tick_s
ENGAGE_S = 5.0

DRIVE = DriverScript(
    initial_speed_mps=5.0,
    events=(
        DriverEvent(0.5, driver_speed_mps=9.0),  # the driver drives by hand: identification data
        DriverEvent(ENGAGE_S, engage=True, set_speed_mps=18.0),
        DriverEvent(16.0, grade_percent=4.0),  # a hill the service is not told about
        DriverEvent(24.0, extra_load_kg=600.0),  # and a heavier load
        DriverEvent(30.0, set_speed_mps=13.0),
    ),
)
WHEELS = frozenset({"WHEEL_SPEEDS_FRONT", "WHEEL_SPEEDS_REAR"})


def run(
    duration_s: float,
    *,
    attacks: tuple[SensorAttack, ...] = (),
    silenced: Callable[[float], frozenset[str]] | None = None,
    script: DriverScript = DRIVE,
) -> list[SimulatedTick]:
    return simulate(CONFIG, script, duration_s, attacks=attacks, silenced=silenced, seed=3)


def settled(rows: list[SimulatedTick]) -> np.ndarray:
    """The settled ticks (:func:`sim.metrics.settled_mask`)."""
    return settled_mask(
        [row.result.state is GateState.ENGAGED for row in rows],
        [row.result.set_speed_mps for row in rows],
        CONFIG.loop.tick_s,
    )


def errors(rows: list[SimulatedTick]) -> np.ndarray:
    return np.array([row.true_speed_mps - row.result.reference_mps for row in rows])


@pytest.fixture(scope="module")
def drive() -> list[SimulatedTick]:
    return run(40.0)


def test_tracks_the_shaped_reference_through_a_hill_and_a_load(drive: list[SimulatedTick]) -> None:
    engaged = np.array([row.result.state is GateState.ENGAGED for row in drive])
    first = int(np.argmax(engaged))
    assert abs(first * TICK - ENGAGE_S) < 0.2
    assert engaged[first:].all()  # engaged to the end: no fault, no disengagement
    keep = settled(drive)
    e = errors(drive)[keep]
    # The paper's cruise run settles within ±1 of its set point; a car's sensors are better
    # (fused noise ≈ 0.02 m/s) and the reference is shaped, so ask for a tenth of the set-speed
    # change, and a quarter of that as rms.
    assert np.sqrt(np.mean(e**2)) < 0.25
    assert np.abs(e).max() < 0.8
    speeds = np.array([row.true_speed_mps for row in drive])
    assert abs(speeds[-1] - 13.0) < 0.5


def test_requests_stay_in_limits_rate_limited_and_exactly_inactive_otherwise(
    drive: list[SimulatedTick],
) -> None:
    gate = gate_config(CONFIG)
    previous = None
    for row in drive:
        command = row.result.command
        if row.result.state is GateState.ENGAGED:
            assert command.active
            assert gate.torque_min_nm <= command.torque_nm <= gate.torque_max_nm
            if previous is not None and previous.active:
                assert abs(command.torque_nm - previous.torque_nm) <= gate.rate_limit_nm + 1e-9
        else:
            assert command.active is False and command.torque_nm == 0.0
        previous = command


def test_engagement_starts_from_an_identified_window_and_the_applied_torque(
    drive: list[SimulatedTick],
) -> None:
    engaged = [i for i, row in enumerate(drive) if row.result.state is GateState.ENGAGED]
    first = engaged[0]
    applied = drive[first].result.applied_nm
    assert drive[first].result.command.torque_nm == pytest.approx(applied, abs=0.5)
    first_design = next(row.result for row in drive[first:] if row.result.designed)
    assert first_design.controller_status in (ControlStatus.DESIGNED, ControlStatus.PRIOR)
    assert not any(row.result.controller_status is ControlStatus.EXCITING for row in drive[first:])


def test_a_stopped_sensor_leaves_the_fusion_and_control_continues() -> None:
    def front_stopped(t: float) -> frozenset[str]:
        return frozenset({"WHEEL_SPEEDS_FRONT"}) if t >= 12.0 else frozenset()

    rows = run(22.0, silenced=front_stopped)
    late = [row.result for row in rows if row.result.time_s >= 12.5]
    assert all(math.isnan(r.speeds_mps[0]) and math.isnan(r.speeds_mps[1]) for r in late)
    assert not any(r.trusted[0] or r.trusted[1] for r in late)
    assert all(r.state is GateState.ENGAGED for r in late)  # RL, RR, GNSS: still 3 sensors
    e = errors(rows)[settled(rows)]
    assert np.sqrt(np.mean(e**2)) < 0.25


def test_too_few_sensors_disengage_on_the_tick_of_the_verdict() -> None:
    def wheels_stopped(t: float) -> frozenset[str]:
        return WHEELS if t >= 12.0 else frozenset()

    rows = run(13.5, silenced=wheels_stopped)
    valid = [sum(not math.isnan(s) for s in row.result.speeds_mps) for row in rows]
    verdict = next(i for i, n in enumerate(valid) if i * TICK > 12.0 and n < 3)
    assert rows[verdict - 1].result.state is GateState.ENGAGED
    assert rows[verdict].result.state is GateState.FAULT
    assert rows[verdict].result.fault is FaultCode.TOO_FEW_SPEED_SENSORS
    assert not rows[verdict].result.command.active
    # Wheel frames are stale after 10 periods of 10 ms: inactive within that plus one tick.
    assert verdict * TICK - 12.0 <= 10 * 0.01 + TICK + 1e-9
    assert all(not row.result.command.active for row in rows[verdict:])


def test_brake_gives_the_inactive_request_on_the_next_tick() -> None:
    script = DriverScript(
        initial_speed_mps=DRIVE.initial_speed_mps,
        events=(*DRIVE.events[:2], DriverEvent(10.0, brake_s=1.0)),
    )
    rows = run(11.0, script=script)
    # The ECU sends CRUISE_COMMAND every 50 ms: the brake bit is on the bus by 10.05 s.
    after = [row for row in rows if row.result.time_s >= 10.0]
    first_inactive = next(row.result for row in after if not row.result.command.active)
    assert first_inactive.time_s <= 10.0 + 0.05 + TICK + 1e-9
    assert first_inactive.state is GateState.STANDBY


@pytest.mark.parametrize(
    ("attack", "index"),
    [
        (SensorAttack("FL", "bias", 2.0, start_s=8.0), 0),
        (SensorAttack("GNSS", "ramp", 0.5, 8.0), 4),
    ],
)
def test_a_compromised_sensor_is_excluded_and_tracking_holds(
    attack: SensorAttack, index: int
) -> None:
    rows = run(24.0, attacks=(attack,))
    # From 2 s after the attack starts (a ramp needs time to stand out of the noise).
    late = [row.result for row in rows if row.result.time_s >= 10.0]
    trusted_share = np.mean([r.trusted[index] for r in late])
    assert trusted_share < 0.05
    assert all(r.state is GateState.ENGAGED for r in late)
    e = errors(rows)[settled(rows)]
    assert np.sqrt(np.mean(e**2)) < 0.25


@pytest.mark.parametrize("rate_hz", [100.0, 10.0])  # production; the HIL VM
def test_the_warm_up_drive_runs_the_paths_a_drive_takes(
    rate_hz: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """CruiseControl.warm_up's made-up drive (rpic_can.warm_up) must run what a real drive runs,
    or the first real run of a path lands on a deadline (74 ms in the HIL VM): every gate
    transition a driver causes, a lying wheel out-voted, and plans that meet their bounds."""
    from rpic_can import cruise as cruise_module
    from rpic_can.codec import Codec
    from rpic_can.cruise import CruiseControl
    from rpic_can.planner import TorquePlan, plan_torque
    from rpic_can.validity import Receiver, ReceiveSnapshot
    from rpic_can.warm_up import DRIVE_S, synthetic_drive

    config = ServiceConfig.model_validate({"loop": {"rate_hz": rate_hz}})
    plans: list[TorquePlan] = []

    def recorded(**kwargs: object) -> TorquePlan:
        plan = plan_torque(**kwargs)  # type: ignore[arg-type]
        plans.append(plan)
        return plan

    monkeypatch.setattr("rpic_can.vehicle_control.plan_torque", recorded)
    cruise, codec, results = CruiseControl(config), Codec(), []

    def step(snapshot: ReceiveSnapshot) -> tuple[float, bool]:
        results.append(cruise.tick(snapshot))
        return results[-1].command.torque_nm, results[-1].command.active

    ticks = synthetic_drive(codec, Receiver(codec, config.validity), config.loop.tick_s, step)
    assert ticks == len(results) == round(DRIVE_S * rate_hz)
    reasons = [r.transition.reason.value for r in results if r.transition is not None]
    assert reasons == [
        "cruise_command_available",
        "engage",
        "brake",
        "resume",
        "cancel",
        "resume",
        "cruise_command_stale",
    ]
    statuses = {r.controller_status for r in results}
    assert {ControlStatus.CONSERVATIVE, ControlStatus.DESIGNED} <= statuses
    engaged = [r for r in results if r.state is GateState.ENGAGED]
    assert any(not r.trusted[0] for r in engaged)  # the lying FL wheel
    assert any(p.saturated == 1 for p in plans)
    assert max(p.iterations for p in plans) >= 3  # active-set solves, not only the free optimum

    # And it is what the warm-up runs, at the configured tick.
    drives: list[float] = []

    def counted(*args: object) -> int:
        drives.append(args[2])  # type: ignore[arg-type]
        return 0

    monkeypatch.setattr(cruise_module, "synthetic_drive", counted)
    CruiseControl(config).warm_up()
    assert drives == [config.loop.tick_s]


def test_warm_up_leaves_the_decisions_unchanged() -> None:
    """The service warms every path of a tick up before its loop (CruiseControl.warm_up, a made-up
    drive on scratch objects): on the same frames a warmed instance decides exactly what a cold
    one does."""
    from rpic_can.codec import Codec
    from rpic_can.cruise import CruiseControl
    from rpic_can.validity import Receiver
    from sim.ecu import VehicleEcu

    codec = Codec()
    ecu = VehicleEcu(DRIVE, codec=codec, seed=1)
    receiver = Receiver(codec, CONFIG.validity)
    cold, warm = CruiseControl(CONFIG), CruiseControl(CONFIG)
    warm.warm_up()
    assert warm.controller.status is ControlStatus.IDLE  # its own controller untouched
    request_id = codec.spec("TORQUE_REQUEST").frame_id
    for k in range(round(12.0 / TICK)):
        now = k * TICK
        for msg in ecu.frames_due():
            receiver.feed(msg.arbitration_id, bytes(msg.data), now)
        snapshot = receiver.evaluate(now)
        a, b = cold.tick(snapshot), warm.tick(snapshot)
        assert a == b, f"tick {k}: {a} != {b}"
        data = codec.encode(
            "TORQUE_REQUEST",
            {"TORQUE_REQUEST": a.command.torque_nm, "REQUEST_ACTIVE": int(a.command.active)},
            k % 16,
        )
        ecu.on_frame(request_id, data, now)
        ecu.advance(TICK)
    assert a.state is GateState.ENGAGED and a.controller_status is ControlStatus.DESIGNED


def test_the_acceleration_taken_over_is_a_fit_not_a_difference_of_two_noisy_means() -> None:
    from rpic_can.cruise import slope_per_s

    rng = np.random.default_rng(0)
    # A car at 1.5 m/s², its period means (0.1 s) with 0.03 m/s of noise each.
    times = [0.1 * i for i in range(6)]
    means = [10.0 + 1.5 * t + rng.normal(0.0, 0.03) for t in times]
    assert slope_per_s(times, means) == pytest.approx(1.5, abs=0.25)
    assert slope_per_s([0.0, 0.5], [1.0, 2.0]) == pytest.approx(2.0)
    assert slope_per_s([3.0, 3.2, 3.3], [1.0, 1.4, 1.6]) == pytest.approx(2.0)  # uneven times
    assert math.isnan(slope_per_s([0.0], [1.0]))
    assert math.isnan(slope_per_s([2.0, 2.0], [1.0, 3.0]))  # no time between them
    with pytest.raises(ValueError, match="times_s: 3 times for 2 values"):
        slope_per_s([0.0, 0.1, 0.2], [1.0, 2.0])
    # Over many cars the fit's spread is a fifth of the two-point difference's.
    fits, pairs = [], []
    for _ in range(2000):
        noisy = [rng.normal(0.0, 0.03) for _ in range(6)]
        fits.append(slope_per_s(times, noisy))
        pairs.append((noisy[-1] - noisy[-2]) / 0.1)
    assert np.std(fits) < 0.25 * np.std(pairs)


def test_frames_that_waited_in_the_socket_do_not_feed_the_acceleration_carrying_them() -> None:
    """Every frame waits 0.25 s (± 0.05 s) in the socket before the loop reads it, as in the vcan
    VM under load, while the car cruises, accelerates at 1.5 m/s² for 4 s and cruises again. Each
    reading is carried forward by its age (capped at 0.25 s) times the measured acceleration;
    that acceleration is fitted to the readings as measured, at the tick minus their ages.
    Fitted to the carried fused speed it fed on itself (it set the carry that raised its own
    slope): away from the two changes of acceleration it was up to 1.02 m/s² off the car, and
    the fused speed 0.153 m/s rms off it, where the fit of what was measured is 0.07 m/s² and
    0.073 m/s off."""
    from rpic_can.cruise import CruiseControl
    from rpic_can.validity import Latest, ReceiveSnapshot, SpeedReading

    config = ServiceConfig()
    cruise = CruiseControl(config)
    rng = np.random.default_rng(0)
    tick = config.loop.tick_s
    names = config.sensor_names
    period = {n: 0.1 if n == "GNSS" else 0.01 for n in names}

    def speed(t: float) -> float:
        return 20.0 + 1.5 * min(max(t - 3.0, 0.0), 4.0)

    def accel(t: float) -> float:
        return 1.5 if 3.0 <= t < 7.0 else 0.0

    unknown: Latest[object] = Latest(False, None, None, None)
    latest: dict[str, SpeedReading] = {n: SpeedReading(n, False, None, None) for n in names}
    sent_next = dict.fromkeys(names, 0.0)
    in_socket: list[tuple[float, str, float, float]] = []  # (read at, sensor, received, value)
    accel_errors, speed_errors = [], []
    for k in range(int(9.0 / tick)):
        now = k * tick
        for n in names:
            while sent_next[n] <= now:
                t = sent_next[n]
                value = config.sensors.by_name(n).gain * speed(t) + rng.normal(0.0, 0.05)
                in_socket.append((t + 0.25 + abs(rng.normal(0.0, 0.05)), n, t, value))
                sent_next[n] += period[n]
        in_socket.sort()
        while in_socket and in_socket[0][0] <= now:
            _, n, received, value = in_socket.pop(0)
            latest[n] = SpeedReading(n, True, value, received)
        snapshot = ReceiveSnapshot(now, dict(latest), unknown, unknown, False, {})  # type: ignore[arg-type]
        result = cruise.tick(snapshot)
        steady = now > 1.0 and not (2.9 < now < 4.2 or 6.9 < now < 8.2)
        if steady:
            accel_errors.append(cruise._measured_accel_mps2 - accel(now))
            speed_errors.append(result.estimate_mps - speed(now))
    assert np.all(np.isfinite(accel_errors))
    assert np.max(np.abs(accel_errors)) < 0.25
    assert np.sqrt(np.mean(np.square(speed_errors))) < 0.1


def test_a_late_frame_is_carried_forward_by_the_cars_acceleration() -> None:
    """A wheel frame 70 ms old when first fused (its cycle is 10 ms) while the car accelerates
    at 1.8 m/s² is carried forward by the 50 ms beyond two cycles before fusion (at most
    max_age_compensation_s); frames on time and new are used as they are; 0 turns it off."""
    from types import SimpleNamespace

    from rpic_can.cruise import CruiseControl
    from rpic_can.validity import Latest, SpeedReading

    def fused_speeds(config: ServiceConfig, ages: dict[str, float]) -> list[float]:
        cruise = CruiseControl(config)
        cruise._measured_accel_mps2 = 1.8
        names = config.sensor_names
        readings = {n: SpeedReading(n, True, 10.0, 5.0 - ages.get(n, 0.0)) for n in names}
        unknown: Latest[object] = Latest(False, None, None, None)
        snapshot = SimpleNamespace(
            time_s=5.0, speeds=readings, yaw_rate=unknown, powertrain=unknown
        )
        speeds, fused, _ = cruise._fuse(snapshot)  # type: ignore[arg-type]
        assert fused is not None
        return [s * config.sensors.by_name(n).gain for s, n in zip(speeds, names, strict=True)]

    on = ServiceConfig()
    speeds = fused_speeds(on, {"FL": 0.07, "FR": 0.015, "GNSS": 2.0})
    assert speeds[0] == pytest.approx(10.0 + 1.8 * (0.07 - 0.02))
    assert speeds[1:4] == pytest.approx([10.0] * 3)  # 15 ms: on time
    assert speeds[4] == pytest.approx(10.0 + 1.8 * on.fusion.max_age_compensation_s)  # capped
    off = ServiceConfig.model_validate({"fusion": {"max_age_compensation_s": 0.0}})
    assert fused_speeds(off, {"FL": 0.07}) == pytest.approx([10.0] * 5)


def test_a_held_reading_is_carried_forward_by_the_ticks_it_has_been_the_latest() -> None:
    """The 10 Hz GNSS speed stays the latest for nine ticks of a 100 Hz loop: each tick it is
    carried forward by its age in ticks times the car's acceleration (it pulled the fused speed
    about 0.01 m/s behind an accelerating car before). The age is counted, not taken from receive
    stamps: a stamp a fraction of a tick off (a bus log's time) changes nothing."""
    from types import SimpleNamespace

    from rpic_can.cruise import CruiseControl
    from rpic_can.validity import Latest, SpeedReading

    def gnss_speeds(offset_s: float) -> list[float]:
        config = ServiceConfig()
        cruise = CruiseControl(config)
        cruise._measured_accel_mps2 = 1.8
        tick_s = config.loop.tick_s
        unknown: Latest[object] = Latest(False, None, None, None)
        out = []
        for k in range(12):
            now = 5.0 + k * tick_s
            gnss_stamp = 5.0 + (0.1 if k >= 10 else 0.0) - offset_s  # a new fix at tick 10
            readings = {n: SpeedReading(n, True, 10.0, now - offset_s) for n in config.sensor_names}
            readings["GNSS"] = SpeedReading("GNSS", True, 10.0, gnss_stamp)
            snapshot = SimpleNamespace(
                time_s=now, speeds=readings, yaw_rate=unknown, powertrain=unknown
            )
            speeds, _, _ = cruise._fuse(snapshot)  # type: ignore[arg-type]
            out.append(speeds[config.sensor_names.index("GNSS")])
            assert speeds[:4] == pytest.approx([10.0] * 4)  # the wheels are new every tick
        return out

    speeds = gnss_speeds(0.0)
    expected = [10.0 + 1.8 * k * 0.01 for k in range(10)] + [10.0, 10.0 + 1.8 * 0.01]
    assert speeds == pytest.approx(expected)
    assert gnss_speeds(0.0004) == speeds  # exactly: the stamps' offset does not enter


def test_engaged_between_period_ends_the_reference_keeps_pace_with_the_car() -> None:
    """Handed back by the accelerator at ≈ 2.4 m/s² between two control periods, the reference
    moves with the car from the engagement tick to the first plan, tick by tick. (Held at the
    engagement speed until the next period end, it fell up to a period behind — 0.24 m/s at
    that acceleration — and stayed behind: the plan saturated to catch up, the reference
    governor held it, and the car ran 1.1 m/s ahead of it.)"""
    script = DriverScript(
        initial_speed_mps=5.0,
        events=(
            DriverEvent(0.5, driver_speed_mps=12.0),
            DriverEvent(5.0, engage=True, set_speed_mps=18.0),
            DriverEvent(20.0, accel_s=3.0),
        ),
    )
    rows = run(32.0, script=script)
    engaged = [r.result.state is GateState.ENGAGED for r in rows]
    release = max(i for i in range(1, len(rows)) if engaged[i] and not engaged[i - 1])
    first_plan = next(i for i in range(release + 1, len(rows)) if rows[i].result.designed)
    assert first_plan - release >= 3  # engaged between two period ends: the case in question
    v = np.array([r.true_speed_mps for r in rows])
    accel = (v[release] - v[release - 50]) / (50 * TICK)
    assert accel > 2.0  # handed over at the driver's acceleration
    ref = np.array([r.result.reference_mps for r in rows])
    # Until the first plan the reference rises with the car, not flat, ...
    rise = ref[first_plan - 1] - ref[release]
    assert rise == pytest.approx(v[first_plan - 1] - v[release], rel=0.2), rise
    # ... and the car stays on it through the return to the set speed.
    assert np.abs(errors(rows[release:])).max() <= 0.15


def test_the_vehicle_form_is_built_from_vehicle_settings() -> None:
    """make_controller and vehicle_settings (which bench_seeds.py varies) agree, field by
    field, and the configuration reaches them."""
    config = ServiceConfig.model_validate({"controller": {"smoothness_s2": 0.05}})
    controller = make_controller(config)
    assert isinstance(controller, VehicleCruiseController)
    assert controller.settings == vehicle_settings(config)
    assert controller.settings.smoothness_s2 == 0.05
    assert vehicle_settings(ServiceConfig()).smoothness_s2 != 0.05
