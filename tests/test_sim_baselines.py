"""The alternatives: mean and median fusion, the PI controller, the plant and metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.baselines import PIController, PIGains, fuse_mean, fuse_median
from sim.metrics import compute_metrics
from sim.plant import FirstOrderPlant, SensorArray
from sim.runner import simulate
from sim.scenarios import get_scenario


def test_mean_fusion_is_least_squares() -> None:
    c = np.array([2.0, 3.0, 4.0])
    y = np.array([4.2, 5.7, 8.4])
    fused = fuse_mean(y, c)
    assert fused.estimate == pytest.approx(float(np.linalg.lstsq(c[:, None], y)[0][0]))
    assert fused.information == pytest.approx(29.0)
    assert fused.mask.all()


def test_weighted_median_ignores_one_wild_sensor() -> None:
    c = np.array([2.0, 3.0, 4.0, 5.0, 10.0])
    y = c * 1.0
    y[0] += 1000.0
    assert fuse_median(y, c).estimate == pytest.approx(1.0)
    # weights c²: sensor 5 (100 of 154) alone holds more than half the weight
    y2 = c * 1.0
    y2[4] = 10.0 * 7.0
    assert fuse_median(y2, c).estimate == pytest.approx(7.0)
    assert fuse_median(c * 2.0, c).information == pytest.approx(2.0 / math.pi * 154.0)


def test_pi_controller_law_and_anti_windup() -> None:
    pi = PIController(PIGains(kp=0.5, ki=0.1))
    assert pi.step(estimate=1.0, setpoint=3.0) == pytest.approx(0.5 * 2 + 0.1 * 2)
    assert pi.step(estimate=2.0, setpoint=3.0) == pytest.approx(0.5 * 1 + 0.1 * 3)
    limited = PIController(PIGains(kp=0.5, ki=0.5), u_min=-1.0, u_max=1.0)
    for _ in range(100):  # a long saturated error must not wind the integral up
        assert limited.step(estimate=0.0, setpoint=10.0) == 1.0
    assert limited.integral <= 2.0
    # as soon as the error reverses, the output leaves saturation
    assert limited.step(estimate=3.0, setpoint=0.0) < 1.0


def test_plant_saturates_and_validates() -> None:
    plant = FirstOrderPlant(a=0.95, b=1.0, mu=-1.0, sigma=0.01, u_min=-1.0, u_max=5.0)
    assert plant.saturate(9.0) == 5.0 and plant.saturate(-3.0) == -1.0
    assert plant.step(10.0, 2.0, 0.0) == pytest.approx(9.5 + 2.0 - 1.0)
    assert plant.step(10.0, 2.0, 1.0) == pytest.approx(10.5 + 0.1)
    with pytest.raises(ValueError, match="^sigma:"):
        FirstOrderPlant(a=1.0, b=1.0, mu=0.0, sigma=-1.0)
    with pytest.raises(ValueError, match="^gains:"):
        SensorArray((1.0, 0.0))


def test_divergence_rate_metric_counts_by_hand() -> None:
    traj = simulate(get_scenario("disturbance-stable"), "rpic", seed=3)
    m = compute_metrics(traj)
    e = traj.x - traj.setpoint
    count = steps = 0
    for k in range(traj.scenario.warmup, traj.n_steps - 1):
        if traj.disturbance[k + 1] == 0.0 and e[k] ** 2 >= 1.0:
            steps += 1
            count += e[k + 1] ** 2 >= e[k] ** 2
    assert (m.divergence_count, m.divergence_steps) == (count, steps)
    assert steps > 0
    assert m.rms_error == pytest.approx(float(np.sqrt(np.mean(e[20:] ** 2))))


def test_unstable_pi_run_is_stopped_and_flagged_not_nan() -> None:
    sc = get_scenario("disturbance-unstable")
    traj = simulate(sc, "pi", seed=0, steps=3000, pi_gains=PIGains(kp=0.0, ki=0.0))
    assert traj.diverged and traj.n_steps < 3000
    assert np.all(np.isfinite(traj.x))
    assert compute_metrics(traj).rms_error == math.inf
