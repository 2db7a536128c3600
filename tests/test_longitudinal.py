"""The longitudinal baselines (:mod:`sim.longitudinal`): protocol, limits, anti-windup,
feedforward, and DeePC's data handling and closed-loop tracking."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest

from rpic_can.config import ServiceConfig
from rpic_can.control import ControlStatus
from rpic_can.cruise_controller import CommandLimits, CruiseController, PeriodInput, Plan
from rpic_can.safety import GateState
from sim.closed_loop import SimulatedTick, simulate
from sim.ecu import DriverEvent, DriverScript
from sim.longitudinal import (
    NOMINAL_CAR,
    DeePCController,
    NominalCar,
    PIController,
    PIFeedforwardController,
    paper_window_controller,
)
from sim.tune_longitudinal import drive_figures, nominal_script
from sim.vehicle_model import LongitudinalVehicle, VehicleParams

CONFIG = ServiceConfig()
TICK = CONFIG.loop.tick_s
PER = CONFIG.loop.ticks_per_control
PERIOD = TICK * PER
LIMITS = CommandLimits(
    CONFIG.safety.torque_min_nm, CONFIG.safety.torque_max_nm, CONFIG.safety.rate_limit_nm_per_s
)
STEP_NM = LIMITS.rate_limit_nm_per_s * PERIOD  # largest change per period, N·m


def period(
    estimate: float,
    reference: npt.ArrayLike,
    *,
    last: float = 0.0,
    design: bool = True,
    alpha: float = 0.63,
    applied: float = 0.0,
    limits: CommandLimits = LIMITS,
) -> PeriodInput:
    return PeriodInput(
        estimate_mps=estimate,
        information=1e4,
        applied_mean_nm=applied,
        design=design,
        alpha=alpha,
        reference_mps=np.asarray(reference, dtype=np.float64),
        last_request_nm=last,
        limits=limits,
        accel_max_mps2=2.0,
        decel_max_mps2=3.5,
    )


def _piff() -> CruiseController:
    return PIFeedforwardController(TICK, PER)


def _pi() -> CruiseController:
    return PIController(TICK, PER)


def _deepc() -> CruiseController:
    return DeePCController(TICK, PER)


def _window() -> CruiseController:
    return paper_window_controller(CONFIG)


FACTORIES: dict[str, Callable[[], CruiseController]] = {
    "piff": _piff,
    "pi": _pi,
    "deepc": _deepc,
    "window": _window,
}


def design(
    controller: CruiseController, p: PeriodInput, applied: float | None = None
) -> Plan | None:
    """One design period: its ticks observed (speed ``p.estimate_mps``), then the plan."""
    u = p.last_request_nm if applied is None else applied
    for _ in range(PER):
        controller.observe_tick(p.estimate_mps, 1e-3, u, p.last_request_nm)
    return controller.control_period(p)


def feed(
    controller: CruiseController, speed: float, applied: float, periods: int
) -> tuple[float, float]:
    """Periods of hand driving (no design) of the nominal car from ``speed`` (m/s): a torque
    request wandering around ``applied`` (N·m). Returns the last speed and applied torque."""
    car = LongitudinalVehicle(VehicleParams(), speed)
    rng = np.random.default_rng(1)
    for k in range(periods):
        request = applied + 200.0 * math.sin(0.4 * k) + float(rng.normal(0.0, 20.0))
        for _ in range(PER):
            car.advance(TICK, request)
            assert controller.observe_tick(car.speed_mps, 1e-3, car.torque_nm, math.nan) is None
        p = period(car.speed_mps, [], design=False, applied=car.torque_nm)
        assert controller.control_period(p) is None
    return car.speed_mps, car.torque_nm


# ----------------------------------------------------------------------------- protocol
@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_each_controller_satisfies_the_protocol(name: str) -> None:
    controller: CruiseController = FACTORIES[name]()
    assert isinstance(controller.status, ControlStatus)
    assert isinstance(controller.horizon, int) and controller.horizon >= 1
    assert controller.observe_tick(10.0, 1e-3, 100.0, math.nan) is None
    assert controller.capability(LIMITS) is None
    assert controller.control_period(period(10.0, [], design=False)) is None
    controller.engage(10.0, 100.0)
    assert isinstance(controller.status, ControlStatus)


def test_horizons() -> None:
    assert _piff().horizon == 1
    assert _pi().horizon == 1
    assert DeePCController(TICK, PER, horizon=7).horizon == 7


def test_paper_window_controller_takes_the_configured_window() -> None:
    config = CONFIG.model_copy(
        update={"controller": CONFIG.controller.model_copy(update={"window": 30, "horizon": 5})}
    )
    controller = paper_window_controller(config)
    assert controller.controller.window == 30
    assert controller.horizon == 5


# ----------------------------------------------------------------------------- robustness
@pytest.mark.parametrize("name", ["piff", "pi", "deepc"])
def test_never_returns_non_finite(name: str) -> None:
    """Hostile inputs hold the last request (the paper's window controller, not new here,
    raises on a non-finite reference instead; the cruise tick never hands it one)."""
    controller = FACTORIES[name]()
    feed(controller, 15.0, 300.0, 40)
    controller.engage(15.0, 300.0)
    bad = (math.nan, math.inf, -math.inf)
    cases: list[PeriodInput] = []
    for x in bad:
        cases += [
            period(x, [15.0] * 11, last=300.0),
            period(15.0, [x] * 11, last=300.0),
            period(15.0, [15.0] + [x] * 10, last=300.0),
            period(15.0, [16.0] * 11, last=x),
            period(15.0, [16.0] * 11, last=300.0, alpha=x),
            period(15.0, [16.0] * 11, last=300.0, applied=x),
        ]
    cases.append(period(15.0, [], last=300.0))
    for p in cases:
        controller.observe_tick(p.estimate_mps, 1e-3, p.applied_mean_nm, p.last_request_nm)
        plan = controller.control_period(p)
        assert plan is not None, p
        assert math.isfinite(plan.request_nm), p
        assert LIMITS.torque_min_nm <= plan.request_nm <= LIMITS.torque_max_nm


@pytest.mark.parametrize("name", ["piff", "pi", "deepc"])
def test_respects_limits_and_rate(name: str) -> None:
    """A random walk of set points and speeds: each plan within the limits and within
    rate × period of the last request."""
    controller = FACTORIES[name]()
    feed(controller, 15.0, 300.0, 60)
    controller.engage(15.0, 300.0)
    rng = np.random.default_rng(7)
    last = 300.0
    hit_top = hit_bottom = False
    for _ in range(400):
        v = float(rng.uniform(0.0, 40.0))
        r0 = float(rng.uniform(0.0, 40.0))
        ref = r0 + float(rng.normal(0.0, 0.5)) * np.arange(controller.horizon + 1)
        plan = design(controller, period(v, ref, last=last))
        assert plan is not None
        assert LIMITS.torque_min_nm <= plan.request_nm <= LIMITS.torque_max_nm
        assert abs(plan.request_nm - last) <= STEP_NM + 1e-9
        hit_top |= plan.request_nm == LIMITS.torque_max_nm
        hit_bottom |= plan.request_nm == LIMITS.torque_min_nm
        last = plan.request_nm
    if name != "deepc":  # the PI types are driven to both limits by errors up to 40 m/s
        assert hit_top and hit_bottom


def test_invalid_settings_name_the_input() -> None:
    with pytest.raises(ValueError, match="tick_s"):
        PIFeedforwardController(0.0, PER)
    with pytest.raises(ValueError, match="ticks_per_period"):
        PIController(TICK, 0)
    with pytest.raises(ValueError, match="kp_nm_per_mps"):
        PIFeedforwardController(TICK, PER, -1.0)
    with pytest.raises(ValueError, match="ki_nm_per_mps_s"):
        PIController(TICK, PER, 100.0, math.nan)
    with pytest.raises(ValueError, match="data_length"):
        DeePCController(TICK, PER, t_ini=4, horizon=10, data_length=14)
    with pytest.raises(ValueError, match="lambda_g"):
        DeePCController(TICK, PER, lambda_g=0.0)
    with pytest.raises(ValueError, match="min_data"):
        DeePCController(TICK, PER, data_length=60, min_data=61)
    with pytest.raises(ValueError, match="mass_kg"):
        NominalCar(mass_kg=0.0)


# ----------------------------------------------------------------------------- PI + FF
def test_feedforward_is_the_nominal_cars_torque() -> None:
    car = NOMINAL_CAR
    plant = VehicleParams()  # the simulator's default car is the nominal car
    for v in (1.0, 10.0, 20.0, 33.0):
        assert car.road_load_nm(v) == pytest.approx(plant.steady_torque_nm(v))
    assert car.feedforward_nm(1.0, 20.0) == pytest.approx(1500 * 0.31 + plant.steady_torque_nm(20))


def test_piff_first_plan_is_feedforward_plus_proportional() -> None:
    c = PIFeedforwardController(TICK, PER, 800.0, 200.0)
    c.engage(20.0, 0.0)
    ref = [20.5, 20.5 + 0.1 * 1.0]  # 1 m/s² ahead
    plan = c.control_period(period(20.0, ref, last=800.0))
    assert plan is not None
    ff = NOMINAL_CAR.feedforward_nm(1.0, 20.0)
    expected = ff + 800.0 * 0.5 + 200.0 * 0.5 * PERIOD
    assert plan.request_nm == pytest.approx(expected)
    assert plan.ramp is False and plan.saturated == 0
    assert c.integrator_nm == pytest.approx(200.0 * 0.5 * PERIOD)


def test_piff_integrator_does_not_wind_up_when_saturated() -> None:
    """Far below the reference for 10 s: the request sits at the limit, the integrator stops
    growing; when the error reverses the request leaves the limit within two periods."""
    kp, ki = 400.0, 200.0
    c = PIFeedforwardController(TICK, PER, kp, ki)
    c.engage(10.0, 0.0)
    last = 0.0
    integrators = []
    plans: list[Plan] = []
    for _ in range(100):  # error +5 m/s: wants ff + 2000 + I > torque max
        plan = c.control_period(period(10.0, [15.0, 15.0], last=last))
        assert plan is not None
        plans.append(plan)
        integrators.append(c.integrator_nm)
        last = plan.request_nm
    assert last == LIMITS.torque_max_nm
    assert all(p.saturated == 1 for p in plans[-90:])
    # An integrator without anti-windup would hold ki·e·t = 200·5·10 = 10 000 N·m by now.
    assert max(integrators) < 200.0 * 5.0 * 1.0  # at most ~1 s worth
    assert integrators[-1] == integrators[-50]  # frozen while saturated
    # The error reverses (the car is now 0.5 m/s above the reference).
    left = None
    for k in range(5):
        plan = c.control_period(period(15.5, [15.0, 15.0], last=last))
        assert plan is not None
        last = plan.request_nm
        if plan.request_nm < LIMITS.torque_max_nm and left is None:
            left = k
    assert left is not None and left <= 1


def test_piff_integrator_resets_on_engage() -> None:
    c = PIFeedforwardController(TICK, PER)
    last = 250.0
    for _ in range(20):
        plan = c.control_period(period(10.0, [10.1, 10.1], last=last))
        assert plan is not None and plan.saturated == 0
        last = plan.request_nm
    assert c.integrator_nm > 0.0
    c.engage(10.0, 500.0)
    assert c.integrator_nm == 0.0


def test_pi_engages_bumplessly() -> None:
    c = PIController(TICK, PER, 800.0, 100.0)
    c.engage(20.0, 180.0)
    assert c.integrator_nm == 180.0
    plan = c.control_period(period(20.0, [20.0, 20.0], last=180.0))
    assert plan is not None and plan.request_nm == pytest.approx(180.0)


def _hold_20_script() -> DriverScript:
    return DriverScript(
        initial_speed_mps=20.0,
        events=(
            DriverEvent(0.0, driver_speed_mps=20.0),
            DriverEvent(1.0, engage=True, set_speed_mps=20.0),
        ),
    )


def test_piff_feedforward_holds_20_mps_on_the_nominal_car() -> None:
    """On a flat road the nominal feedforward is the car's road load: the speed holds and the
    integrator stays near zero against the ≈ 103 N·m the feedforward supplies. Measured on
    seeds 0–2: |error| ≤ 0.024 m/s, |integrator| ≤ 0.6 N·m after 8 s."""
    c = PIFeedforwardController(TICK, PER)
    ticks = simulate(CONFIG, _hold_20_script(), 20.0, seed=0, controller=c)
    late = [t for t in ticks if t.result.time_s >= 8.0]
    assert all(t.result.state is GateState.ENGAGED for t in late)
    error = np.array([t.true_speed_mps - 20.0 for t in late])
    assert np.max(np.abs(error)) < 0.1
    assert abs(c.feedforward_nm - VehicleParams().steady_torque_nm(20.0)) < 2.0
    assert abs(c.integrator_nm) < 5.0


# ----------------------------------------------------------------------------- DeePC
def test_deepc_holds_without_data() -> None:
    c = DeePCController(TICK, PER)
    c.engage(10.0, 250.0)
    plan = c.control_period(period(10.0, [12.0] * 11, last=250.0))
    assert plan is not None and plan.request_nm == 250.0
    assert c.status is ControlStatus.HOLD


def test_deepc_data_gap_restarts_the_data() -> None:
    c = DeePCController(TICK, PER)
    feed(c, 15.0, 300.0, 40)
    assert c.data_periods == 40
    plan = design(c, period(15.0, [16.0] * 11, last=300.0))
    statuses = [c.status]
    assert c.data_periods == 41
    for _ in range(PER):  # a period without any valid speed
        c.observe_tick(math.nan, math.inf, 300.0, 300.0)
    plan = c.control_period(period(15.0, [16.0] * 11, last=300.0))
    assert c.data_periods == 0
    assert plan is not None and plan.request_nm == 300.0
    statuses.append(c.status)
    assert statuses == [ControlStatus.DESIGNED, ControlStatus.HOLD]


def test_deepc_pushes_toward_the_reference() -> None:
    """With excited data from hand driving: a reference above the speed asks for more torque
    than the recent input, one below for less (excitation off: a deterministic answer)."""
    up, down = (DeePCController(TICK, PER, excitation_nm=0.0) for _ in range(2))
    for c in (up, down):
        v, last = feed(c, 15.0, 300.0, 40)
    above = design(up, period(v, [v + 2.0] * 11, last=last), applied=last)
    below = design(down, period(v, [v - 2.0] * 11, last=last), applied=last)
    assert above is not None and below is not None
    assert above.request_nm > last + 50.0
    assert below.request_nm < last - 50.0


@pytest.fixture(scope="module")
def deepc_demo() -> tuple[list[SimulatedTick], DeePCController]:
    c = DeePCController(TICK, PER)
    script = nominal_script()
    ticks = simulate(CONFIG, script, 25.0, seed=0, controller=c)
    return ticks, c


def test_deepc_tracks_the_engagement_step(
    deepc_demo: tuple[list[SimulatedTick], DeePCController],
) -> None:
    """The demo on the nominal car: engaged at ≈ 9 m/s, set speed 20 m/s (reached by the
    reference at ≈ 12.5 s). Measured over 18–25 s: max |error| 0.062 m/s, rms 0.035 m/s on
    seed 0 (≤ 0.093 / 0.051 on seeds 0–3); the bounds below leave ≈ 3× margin. The same
    controller returning a constant 300 N·m misses by 5.5 m/s (rms 4.0)."""
    ticks, _ = deepc_demo
    rows = [t for t in ticks if 18.0 <= t.result.time_s < 25.0]
    assert all(t.result.state is GateState.ENGAGED for t in rows)
    error = np.array([t.true_speed_mps - t.result.reference_mps for t in rows])
    assert np.all(np.array([t.result.reference_mps for t in rows]) == 20.0)
    assert np.max(np.abs(error)) < 0.25
    assert float(np.sqrt(np.mean(error**2))) < 0.12
    statuses = [t.result.controller_status for t in ticks if t.result.designed]
    assert statuses.count(ControlStatus.DESIGNED) > 0.9 * len(statuses)
    requests = np.array([t.result.requested_nm for t in ticks if t.result.time_s >= 6.5])
    assert np.ptp(requests) > 500.0  # it actually moved the torque


def test_deepc_figures_on_the_engagement_step(
    deepc_demo: tuple[list[SimulatedTick], DeePCController],
) -> None:
    ticks, _ = deepc_demo
    figures = drive_figures(ticks, TICK)
    assert not figures.faulted
    assert math.isfinite(figures.score)
    assert figures.engaged_s > 15.0


def test_nominal_script_is_the_demo_on_the_nominal_car() -> None:
    script = nominal_script()
    assert script.vehicle == VehicleParams(mass_kg=1500.0, wheel_radius_m=0.31, torque_lag_s=0.3)
    assert replace(script, vehicle=VehicleParams()) == script
