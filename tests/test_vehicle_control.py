"""The vehicle form of the controller: estimator, powertrain lag, bounded plan, governor, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from rpic_can import planner
from rpic_can.config import ServiceConfig
from rpic_can.control import ControlStatus
from rpic_can.cruise_controller import Capability, CommandLimits, PeriodInput, Plan
from rpic_can.estimator import EstimatorSettings, VehicleEstimator
from rpic_can.planner import plan_torque, solve_box_qp
from rpic_can.powertrain_lag import LagEstimator
from rpic_can.safety import FaultCode, GateState
from rpic_can.vehicle_control import (
    VehicleControlSettings,
    VehicleCruiseController,
    desired_speeds,
)
from sim.closed_loop import simulate
from sim.fleet import fleet_config, get_car, saturation_heavy
from sim.vehicle_model import GRAVITY_MPS2, LongitudinalVehicle, VehicleParams

TICK_S = 0.01


def drive_estimator(
    params: VehicleParams,
    torque: np.ndarray,
    grade_from: int | None = None,
    grade_percent: float = 0.0,
    seed: int = 0,
) -> tuple[VehicleEstimator, list[tuple[float, float]]]:
    """The vehicle driven by a given request sequence; the filter fed noisy speed and the
    applied torque. Returns the filter and its (gain, load) per tick."""
    rng = np.random.default_rng(seed)
    car = LongitudinalVehicle(params, 15.0)
    est = VehicleEstimator(EstimatorSettings(), TICK_S)
    history, previous = [], math.nan
    for k, request in enumerate(torque):
        if grade_from is not None and k == grade_from:
            car.params = car.params.on_grade(grade_percent)
        applied = car.torque_nm
        mean = applied if math.isnan(previous) else 0.5 * (previous + applied)
        est.step(car.speed_mps + rng.normal(0.0, 0.025), 0.025**2, mean)
        previous = applied
        car.advance(TICK_S, float(request))
        e = est.estimate()
        history.append((e.gain, e.load_mps2))
    return est, history


def wandering_torque(ticks: int, seed: int = 1) -> np.ndarray:
    """A driver's torque: a steady level with a slow random wander of ±100 N·m."""
    rng = np.random.default_rng(seed)
    wander = np.cumsum(rng.normal(0.0, 8.0, ticks))
    wander -= np.convolve(wander, np.ones(200) / 200, mode="same")
    return 350.0 + np.clip(wander, -150.0, 150.0)


def test_estimator_learns_the_gain_of_cars_it_was_not_told_about() -> None:
    for mass, radius in ((1000.0, 0.29), (1500.0, 0.31), (2800.0, 0.37)):
        params = VehicleParams(mass_kg=mass, wheel_radius_m=radius, torque_lag_s=0.2)
        est, _ = drive_estimator(params, wandering_torque(3000) * mass / 1500.0)
        truth = 1.0 / (mass * radius)
        assert est.estimate().gain == pytest.approx(truth, rel=0.12), (mass, radius)


def test_a_hill_goes_into_the_road_load_not_into_the_gain() -> None:
    """A 6 % grade from tick 2000 on: d rises by g·sin(grade), g stays where it was."""
    params = VehicleParams(torque_lag_s=0.2)
    torque = wandering_torque(4000)
    _, history = drive_estimator(params, torque, grade_from=2000, grade_percent=6.0)
    gain_before, load_before = np.mean(np.array(history[1500:2000]), axis=0)
    gain_after, load_after = np.mean(np.array(history[3500:4000]), axis=0)
    grade_load = GRAVITY_MPS2 * math.sin(math.atan(0.06))
    assert load_after - load_before == pytest.approx(grade_load, rel=0.15)
    assert gain_after == pytest.approx(gain_before, rel=0.05)
    assert gain_after == pytest.approx(1.0 / (1500.0 * 0.31), rel=0.12)


def test_estimator_keeps_the_gain_in_its_physical_range_and_reports_divergence() -> None:
    s = EstimatorSettings()
    est = VehicleEstimator(s, TICK_S)
    est.step(10.0, 1e-3, 0.0)
    for _ in range(200):  # a car that accelerates far faster than any physical one
        est.step(est.estimate().speed_mps + 0.05, 1e-4, 100.0)
    assert s.gain_min <= est.estimate().gain <= s.gain_max
    lost = [est.step(1e3, 1e-4, 0.0) for _ in range(s.divergence_ticks)]
    assert lost[-1] is False and est.diverged
    assert not any(v is False for v in lost[:-1])


def test_lag_estimator_finds_time_constant_and_dead_time() -> None:
    for lag_s, dead_s in ((0.1, 0.0), (0.3, 0.05), (0.6, 0.15)):
        params = VehicleParams(torque_lag_s=lag_s, dead_time_s=dead_s)
        car = LongitudinalVehicle(params, 15.0)
        lag = LagEstimator(TICK_S, max_dead_ticks=25)
        rng = np.random.default_rng(3)
        sent = math.nan
        for k in range(3000):
            lag.observe(sent, round(car.torque_nm * 2.0) / 2.0)  # the DBC's 0.5 N·m grid
            sent = 300.0 + (200.0 if (k // 150) % 2 else 0.0) + rng.normal(0.0, 20.0)
            car.advance(TICK_S, sent)
        estimate = lag.estimate()
        assert estimate.time_constant_s == pytest.approx(lag_s, rel=0.1), (lag_s, dead_s)
        assert estimate.dead_ticks == round(dead_s / TICK_S), (lag_s, dead_s)


def test_kept_estimates_follow_every_step_observation_and_reset() -> None:
    """The filter's estimate and the lag's best dead time are kept between changes (a control
    period asks several times); each step, observation and reset must give the fresh one, equal
    to what a filter that never kept one reports."""
    estimator, fresh = (VehicleEstimator(EstimatorSettings(), TICK_S) for _ in range(2))
    lag, lag_fresh = (LagEstimator(TICK_S, max_dead_ticks=5) for _ in range(2))
    rng = np.random.default_rng(11)
    applied = sent = 0.0
    for k in range(400):
        speed = 15.0 + 0.01 * k + rng.normal(0.0, 0.02)
        applied += 0.2 * (sent - applied)
        sent = 300.0 + 100.0 * ((k // 40) % 2)
        estimator.estimate()  # kept here ...
        lag.estimate()
        estimator.step(speed, 0.05**2, applied)  # ... and replaced here
        fresh.step(speed, 0.05**2, applied)
        lag.observe(sent, applied)
        lag_fresh.observe(sent, applied)
        if k == 200:
            estimator.reset(keep_gain=True)
            fresh.reset(keep_gain=True)
            lag.reset()
            lag_fresh.reset()
        fresh._estimate = None  # the reference never keeps one
        lag_fresh._best_cached = None
        assert estimator.estimate() == fresh.estimate(), k
        assert lag.estimate() == lag_fresh.estimate(), k
        assert lag.confidence() == lag_fresh.confidence(), k
    assert estimator.estimate().speed_mps == pytest.approx(19.0, abs=0.1)


def test_torque_the_request_did_not_ask_for_is_not_learnt() -> None:
    """The driver's accelerator adds ~100 N·m a tick for four ticks before the cruise frame
    saying so arrives, while the request moves 10 N·m a tick: no lag with γ in (0, 1] does
    that. Learnt, those ticks once made a 0.1 s powertrain a 5 s one (the override manoeuvre
    on the heavy van)."""
    params = VehicleParams(torque_lag_s=0.1)
    car = LongitudinalVehicle(params, 15.0)
    lag = LagEstimator(TICK_S, max_dead_ticks=25)
    rng = np.random.default_rng(4)
    sent = math.nan
    for k in range(1500):
        lag.observe(sent, round(car.torque_nm * 2.0) / 2.0)
        sent = 300.0 + (200.0 if (k // 150) % 2 else 0.0) + rng.normal(0.0, 20.0)
        car.advance(TICK_S, sent)
    before = lag.estimate()
    assert before.time_constant_s == pytest.approx(0.1, rel=0.1)
    applied = car.torque_nm
    for _ in range(4):  # the pedal, on the report
        lag.observe(sent, applied + 100.0)
        applied, sent = applied + 100.0, sent + 10.0
    after = lag.estimate()
    assert lag.rejected == 4
    assert after.time_constant_s == pytest.approx(before.time_constant_s)
    assert after.dead_ticks == before.dead_ticks


def random_box_problem(
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A bounded least-squares problem ``min |a x − b|²`` over ``lo <= x <= hi`` (2–24
    variables, a well-conditioned ``a``, bounds active on most draws)."""
    n = int(rng.integers(2, 25))
    a = rng.normal(size=(n + 5, n)) + np.tril(np.ones((n + 5, n)))
    b = rng.normal(scale=3.0, size=n + 5)
    lo = -rng.uniform(0.05, 1.0, n)
    hi = rng.uniform(0.05, 1.0, n)
    return a, b, lo, hi


def primal_dual_answers(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """Watches which method answers each constrained QP: True where the primal-dual method
    returned a result, False where it handed over (returned None) to the one behind it."""
    answered: list[bool] = []
    method = planner._primal_dual_active_set

    def spy(*args: np.ndarray) -> planner.BoxQpResult | None:
        found = method(*args)
        answered.append(found is not None)
        return found

    monkeypatch.setattr(planner, "_primal_dual_active_set", spy)
    return answered


@pytest.mark.parametrize("method", ["primal-dual active set", "projected Newton"])
def test_box_qp_matches_scipy_bounded_least_squares(
    method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Both of the solver's methods find the bounded least-squares optimum: the primal-dual
    active set it starts with, and the projected Newton method that takes over when that does
    not settle (forced here by allowing it no rounds)."""
    if method == "projected Newton":
        monkeypatch.setattr(planner, "ACTIVE_SET_ROUNDS", 0)
    answered = primal_dual_answers(monkeypatch)
    rng = np.random.default_rng(11)
    for trial in range(200):
        a, b, lo, hi = random_box_problem(rng)
        ours = solve_box_qp(a.T @ a, -(a.T @ b), lo, hi)
        ref = lsq_linear(a, b, bounds=(lo, hi), method="bvls", tol=1e-12)
        cost = float(np.sum((a @ ours.x - b) ** 2))
        assert ours.converged, trial
        assert np.all(ours.x >= lo) and np.all(ours.x <= hi)
        assert cost <= float(np.sum((a @ ref.x - b) ** 2)) * (1 + 1e-9) + 1e-12, trial
    assert len(answered) > 150  # the bounds were active on most problems
    if method == "projected Newton":
        assert not any(answered)  # every one was solved by the method behind
    else:
        assert sum(answered) >= len(answered) - 2  # the primal-dual method solved them


def test_box_qp_methods_return_the_same_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    """The primal-dual active-set method ends on the projected Newton method's last
    computation (the Newton system of the optimal active set), so on every random problem here
    it returns the same bits (its gain is the line search it does without: its cost is a
    benchmark's, bench_core's plan figures)."""
    rng = np.random.default_rng(5)
    constrained = by_primal_dual = 0
    answered = primal_dual_answers(monkeypatch)
    for trial in range(300):
        a, b, lo, hi = random_box_problem(rng)
        h, f = a.T @ a, -(a.T @ b)
        inverse = np.linalg.inv(h)  # as the planner passes it
        before = answered.count(True)
        primal_dual = solve_box_qp(h, f, lo, hi, inverse=inverse)
        by_primal_dual += answered.count(True) > before
        with monkeypatch.context() as patch:
            patch.setattr(planner, "ACTIVE_SET_ROUNDS", 0)
            newton = solve_box_qp(h, f, lo, hi, inverse=inverse)
        assert np.array_equal(primal_dual.x, newton.x), trial
        assert np.array_equal(primal_dual.gradient, newton.gradient), trial
        assert primal_dual.converged and newton.converged, trial
        constrained += newton.iterations > 1
    assert constrained > 250  # the bounds were active: both methods were exercised
    # ... and the first call was the primal-dual method's answer (not the one behind it, which
    # would compare a method with itself)
    assert by_primal_dual >= constrained - 2, (by_primal_dual, constrained)


def _plan(**overrides: float) -> np.ndarray:
    args: dict[str, float] = {
        "speed_mps": 15.0,
        "gain": 1.0 / (1500 * 0.31),
        "load_mps2": 0.2,
        "applied_nm": 100.0,
        "lag_gain_per_tick": 1.0 - math.exp(-TICK_S / 0.3),
        "last_request_nm": 100.0,
        "torque_min_nm": -3000.0,
        "torque_max_nm": 2000.0,
        "rate_limit_nm_per_s": 1000.0,
    }
    args.update(overrides)
    target = float(overrides.get("target", 25.0))
    args.pop("target", None)
    plan = plan_torque(
        dead_ticks=5,
        in_flight_nm=[100.0] * 5,
        desired_mps=np.linspace(args["speed_mps"], target, 21)[1:],
        ticks_per_period=10,
        tick_s=TICK_S,
        smoothness_s2=0.02,
        **args,
    )
    assert np.isfinite(plan.requests_nm).all()
    return plan.requests_nm


@pytest.mark.parametrize("target", [40.0, 25.0, 15.0, 5.0, -10.0])
@pytest.mark.parametrize("rate", [1000.0, 3000.0])
def test_plan_never_breaks_the_gates_rate_or_torque_limits(target: float, rate: float) -> None:
    for last in (-2900.0, 100.0, 1990.0):
        requests = _plan(target=target, rate_limit_nm_per_s=rate, last_request_nm=last)
        steps = np.diff(np.r_[last, requests])
        assert np.abs(steps).max() <= rate * 0.1 + 1e-9
        assert requests.min() >= -3000.0 and requests.max() <= 2000.0


def test_plan_saturates_toward_an_impossible_target_and_says_so() -> None:
    common = dict(
        speed_mps=15.0,
        gain=1.0 / (1500 * 0.31),
        load_mps2=0.2,
        applied_nm=100.0,
        lag_gain_per_tick=0.03,
        dead_ticks=0,
        in_flight_nm=[],
        last_request_nm=100.0,
        ticks_per_period=10,
        tick_s=TICK_S,
        torque_min_nm=-3000.0,
        torque_max_nm=2000.0,
        rate_limit_nm_per_s=1000.0,
        smoothness_s2=0.02,
    )
    up = plan_torque(desired_mps=np.full(20, 30.0), **common)  # type: ignore[arg-type]
    assert up.saturated == 1 and up.requests_nm[0] == pytest.approx(200.0)
    down = plan_torque(desired_mps=np.full(20, 5.0), **common)  # type: ignore[arg-type]
    assert down.saturated == -1 and down.requests_nm[0] == pytest.approx(0.0)
    hold = plan_torque(desired_mps=np.full(20, 15.0), **common)  # type: ignore[arg-type]
    assert hold.saturated == 0


def test_desired_trajectory_stays_positive_for_a_tiny_envelope() -> None:
    s = desired_speeds(10.0, 0.5, np.full(11, 20.0), 0.1, 0.08, 0.08)
    assert np.all(np.diff(np.r_[10.0, s]) > 0.0)  # still toward the target, at half the limit


def test_desired_trajectory_closes_an_error_within_the_envelope() -> None:
    s = desired_speeds(10.0, 0.5, np.full(11, 20.0), 0.1, 2.0, 3.5)
    assert np.diff(np.r_[10.0, s]).max() <= 0.2 + 1e-12
    s = desired_speeds(20.0, 0.5, np.full(11, 20.3), 0.1, 2.0, 3.5)
    assert s[-1] == pytest.approx(20.3, abs=1e-3)  # a small error: the α-trajectory itself


def test_desired_trajectory_leaves_the_error_through_the_delay_then_closes_it_at_alpha() -> None:
    """With a delay of D periods the error stays as it is for D periods (the car cannot answer
    sooner), then shrinks by α per period; D = 0 is the paper's α^m."""
    ref = np.full(11, 20.0)
    plain = desired_speeds(19.9, 0.5, ref, 0.1, 2.0, 3.5)
    assert plain == pytest.approx(20.0 - 0.1 * 0.5 ** np.arange(1, 11))
    delayed = desired_speeds(19.9, 0.5, ref, 0.1, 2.0, 3.5, delay_periods=3.0)
    assert delayed[:3] == pytest.approx([19.9] * 3)  # m = 1, 2, 3: not yet
    assert delayed[3:] == pytest.approx(20.0 - 0.1 * 0.5 ** np.arange(1, 8))
    half = desired_speeds(19.9, 0.5, ref, 0.1, 2.0, 3.5, delay_periods=1.5)
    assert half[1] == pytest.approx(20.0 - 0.1 * 0.5**0.5)  # fractional delays too
    with pytest.raises(ValueError, match="delay_periods"):
        desired_speeds(19.9, 0.5, ref, 0.1, 2.0, 3.5, delay_periods=-1.0)


@pytest.mark.parametrize("prior_lag_s", [0.3, 0.6])
def test_the_plan_answers_a_small_error_more_gently_through_a_slow_powertrain(
    prior_lag_s: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The controller hands desired_speeds a share of its powertrain delay: for a 0.1 m/s
    error the first request moves less from the applied torque than it does when the error is
    to be closed from the next period on (the high gain on noise that overshot a van's
    crest)."""
    import rpic_can.vehicle_control as vc

    def first_step(share: float) -> float:
        monkeypatch.setattr(vc, "CONVERGENCE_DELAY_SHARE", share)
        ctrl = VehicleCruiseController(VehicleControlSettings(prior_lag_s=prior_lag_s), TICK_S, 10)
        for _ in range(600):  # a car steady at 15 m/s on 100 N·m (the lag still its prior)
            ctrl.observe_tick(15.0, 1e-4, 100.0, 100.0)
        plan = ctrl.control_period(_period(reference_mps=np.full(21, 15.1)))
        assert plan is not None
        return plan.request_nm - 100.0

    share = vc.CONVERGENCE_DELAY_SHARE
    gentle, eager = first_step(share), first_step(0.0)
    assert 0.0 < gentle < 0.9 * eager, (gentle, eager)


def _period(design: bool = True, **kw: object) -> PeriodInput:
    fields: dict[str, object] = {
        "estimate_mps": 15.0,
        "information": 1e3,
        "applied_mean_nm": 100.0,
        "design": design,
        "alpha": 0.6,
        "reference_mps": np.full(21, 16.0),
        "last_request_nm": 100.0,
        "limits": CommandLimits(-3000.0, 2000.0, 2000.0),
        "accel_max_mps2": 2.0,
        "decel_max_mps2": 3.5,
    }
    fields.update(kw)
    return PeriodInput(**fields)  # type: ignore[arg-type]


def test_controller_holds_when_it_knows_no_speed_and_never_returns_nan() -> None:
    ctrl = VehicleCruiseController(VehicleControlSettings(), TICK_S, 10)
    plan = ctrl.control_period(_period())
    assert plan is not None and plan.request_nm == 100.0
    for speed, applied in ((math.nan, 100.0), (15.0, math.nan), (math.inf, 100.0)):
        ctrl.observe_tick(speed, 1e-3, applied, 100.0)
        plan = ctrl.control_period(_period())
        assert plan is not None and math.isfinite(plan.request_nm)


def test_implausible_inputs_and_a_lost_estimator_are_faults() -> None:
    ctrl = VehicleCruiseController(VehicleControlSettings(), TICK_S, 10)
    assert ctrl.observe_tick(300.0, 1e-3, 100.0, 100.0) is FaultCode.IMPLAUSIBLE_INPUT
    assert ctrl.observe_tick(15.0, 1e-3, 1e6, 100.0) is FaultCode.IMPLAUSIBLE_INPUT
    assert ctrl.observe_tick(15.0, 1e-3, 100.0, 100.0) is None
    faults = [ctrl.observe_tick(15.0 + 30.0 * (k % 2), 1e-4, 100.0, 100.0) for k in range(40)]
    assert FaultCode.ESTIMATOR_DIVERGED in faults


def test_cold_start_plans_with_a_cautious_gain() -> None:
    ctrl = VehicleCruiseController(VehicleControlSettings(), TICK_S, 10)
    ctrl.observe_tick(15.0, 1e-3, 100.0, math.nan)
    ctrl.observe_tick(15.0, 1e-3, 100.0, math.nan)
    plan = ctrl.control_period(_period())
    assert plan is not None
    assert ctrl.status.value == "conservative"
    est = ctrl.estimator.estimate()
    assert not est.converged


class FullThrottle:
    """A controller that always asks for the gate's largest torque and says it wants more."""

    status = ControlStatus.DESIGNED
    horizon = 20

    def observe_tick(self, *_: float) -> FaultCode | None:
        return None

    def engage(self, speed_mps: float, applied_nm: float) -> None:
        return None

    def capability(self, limits: CommandLimits) -> Capability | None:
        return None

    def control_period(self, period: PeriodInput) -> Plan | None:
        if not period.design:
            return None
        return Plan(period.limits.torque_max_nm, ramp=True, saturated=1)


def test_the_reference_governor_holds_the_reference_for_a_saturated_car() -> None:
    """A heavy van at full torque on a hill it cannot climb at 1.8 m/s²: the reference never
    runs ahead of the car by more than the governor's gap (plus one period of the reference)."""
    car = get_car("van-heavy-slow")
    drive = saturation_heavy(car)
    config = fleet_config(car)
    rows = simulate(config, drive.script, drive.duration_s, seed=2, controller=FullThrottle())
    engaged = [r for r in rows if r.result.state is GateState.ENGAGED]
    assert any(r.result.governed for r in engaged), "the governor never acted"
    lead = max(r.result.reference_mps - r.true_speed_mps for r in engaged)
    step = config.reference.max_accel_mps2 * config.loop.control_period_s
    assert lead <= config.controller.governor_gap_mps + step + 0.1, f"reference {lead:.2f} ahead"


def test_a_saturated_heavy_car_reaches_its_set_speed_without_overshoot() -> None:
    car = get_car("van-heavy-slow")
    drive = saturation_heavy(car)
    rows = simulate(fleet_config(car), drive.script, drive.duration_s, seed=2)
    engaged = [r for r in rows if r.result.state is GateState.ENGAGED]
    assert engaged and max(r.true_speed_mps for r in rows) <= 28.0 + 0.3
    assert max(r.result.reference_mps - r.true_speed_mps for r in engaged) <= 0.5


def test_an_implausible_fused_speed_latches_a_fault_and_the_request_goes_inactive() -> None:
    """Every speed sensor scaled ×10 mid-drive (fusion cannot vote that away): the service
    reports IMPLAUSIBLE_INPUT and sends exactly the inactive request; never a NaN."""
    from sim.demo import demo_script
    from sim.ecu import SensorAttack

    attacks = tuple(SensorAttack(s, "scale", 10.0, 15.0) for s in ("FL", "FR", "RL", "RR", "GNSS"))
    rows = simulate(ServiceConfig(), demo_script(), 18.0, attacks=attacks, seed=0)
    before = [r.result for r in rows if r.result.time_s < 15.0]
    after = [r.result for r in rows if r.result.time_s >= 15.2]
    assert before[-1].state is GateState.ENGAGED
    assert all(r.fault is FaultCode.IMPLAUSIBLE_INPUT for r in after)
    assert all(not r.command.active and r.command.torque_nm == 0.0 for r in after)
    assert all(math.isfinite(r.result.command.torque_nm) for r in rows)
