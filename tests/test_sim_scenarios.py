"""The paper's Section 5 claims, measured on seeded runs of the simulator."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from sim.attacks import AttackSpec
from sim.metrics import RunMetrics, compute_metrics
from sim.runner import Trajectory, simulate
from sim.scenarios import SCENARIOS, get_scenario

SECTION_5_1 = (
    "disturbance-stable",
    "disturbance-stable-attack",
    "disturbance-unstable",
    "disturbance-unstable-attack",
)
SEEDS = tuple(range(50))


@cache
def _runs(name: str, method: str = "rpic", n_seeds: int = 50) -> tuple[Trajectory, ...]:
    sc = get_scenario(name)
    return tuple(simulate(sc, method, seed) for seed in SEEDS[:n_seeds])


@cache
def _metrics(name: str, method: str = "rpic", n_seeds: int = 50) -> tuple[RunMetrics, ...]:
    return tuple(compute_metrics(t) for t in _runs(name, method, n_seeds))


def test_scenarios_carry_the_papers_settings() -> None:
    for name in SECTION_5_1:
        sc = get_scenario(name)
        assert sc.sensors.gains == (2.0, 3.0, 4.0, 5.0, 10.0)
        assert (sc.plant.b, sc.plant.mu, sc.plant.sigma, sc.x0) == (1.0, -1.0, 0.01, 5.0)
        assert (sc.alpha_star, sc.eta, sc.window, sc.horizon) == (0.1, 1.0, 20, 10)
        assert sc.plant.a == (1.8 if "unstable" in name else 0.8)
        assert sc.attack.kind == ("gaussian" if name.endswith("-attack") else "none")
        if sc.attack.kind == "gaussian":
            assert sc.attack.sensors == (0, 4) and sc.attack.gaussian_variance == 10.0
    cruise = get_scenario("cruise-attack")
    assert cruise.sensors.gains == (2.0, 3.0, 4.0)
    assert (cruise.plant.a, cruise.plant.u_min, cruise.plant.u_max) == (0.95, -1.0, 5.0)
    assert cruise.setpoint_at(49) == 5.0 and cruise.setpoint_at(50) == 15.0
    assert cruise.attack.sensors == (2,)
    assert set(SCENARIOS) == {*SECTION_5_1, "cruise", "cruise-attack"}


@pytest.mark.parametrize("name", SECTION_5_1)
def test_divergence_rate_within_alpha_star_and_state_bounded(name: str) -> None:
    metrics = _metrics(name)
    steps = sum(m.divergence_steps for m in metrics)
    count = sum(m.divergence_count for m in metrics)
    assert steps >= 200, f"too few steps with e² ≥ η to judge: {steps}"
    assert count / steps <= get_scenario(name).alpha_star, f"{count}/{steps} diverging steps"
    assert not any(m.diverged for m in metrics)
    # bounded after the warm-up: never far beyond one injected disturbance (+5)
    assert max(m.max_abs_error for m in metrics) < 8.0
    # the start-up (excitation, then a first fit from 3 rows) lets the unstable plant grow
    # for ~3 steps: typically to 5·1.8³ ≈ 24–30; a bad first fit can throw it further
    # (seen: 235, 846), always caught within the warm-up
    peaks = [float(np.max(np.abs(t.x[: get_scenario(name).warmup]))) for t in _runs(name)]
    assert np.median(peaks) < (30.0 if "unstable" in name else 6.0)


def test_unstable_plant_is_stabilised_with_the_same_settings() -> None:
    stable, unstable = get_scenario("disturbance-stable"), get_scenario("disturbance-unstable")
    same = {"name": "x", "family": "x"}
    assert replace(stable, **same).with_plant(a=1.8) == replace(unstable, **same)  # only a differs
    rms_stable = np.median([m.rms_error for m in _metrics("disturbance-stable")])
    rms_unstable = np.median([m.rms_error for m in _metrics("disturbance-unstable")])
    assert rms_unstable < 1.25 * rms_stable
    finals = [abs(t.x[-1]) for t in _runs("disturbance-unstable")]
    assert np.median(finals) < 0.5


def _trusted_share(name: str) -> np.ndarray:
    runs = _runs(name)
    warm = get_scenario(name).warmup
    result: np.ndarray = np.mean([t.trusted[warm:].mean(axis=0) for t in runs], axis=0)
    return result


@pytest.mark.parametrize("family", ["disturbance-stable", "disturbance-unstable"])
def test_attacked_sensor_1_is_trusted_clearly_less_sensor_5_only_marginally(family: str) -> None:
    clean, attacked = _trusted_share(family), _trusted_share(f"{family}-attack")
    drop_1, drop_5 = clean[0] - attacked[0], clean[4] - attacked[4]
    assert drop_1 >= 0.2, (clean, attacked)
    assert 0.0 < drop_5 < 0.15, (clean, attacked)
    assert drop_5 < 0.5 * drop_1


def test_cruise_reaches_15_and_stays_there_with_requests_in_limits() -> None:
    for traj in _runs("cruise", n_seeds=30):
        error = np.abs(traj.x - traj.setpoint)
        outside = np.flatnonzero(error[50:] > 1.0)
        settled_at = 50 + (int(outside[-1]) + 1 if outside.size else 0)
        assert settled_at <= 120, f"seed {traj.seed}: not within 15 ± 1 to stay before 120"
        assert np.all(np.abs(traj.x[settled_at:] - 15.0) <= 1.0)
        assert np.all((traj.u >= -1.0) & (traj.u <= 5.0))
        assert np.all(traj.u_applied == traj.u)


def test_constant_bias_rejected_by_rpic_but_biases_mean_fusion() -> None:
    base = get_scenario("disturbance-stable")
    sc = replace(base, attack=AttackSpec("bias", (0,), bias=20.0))
    rpic = [compute_metrics(simulate(sc, "rpic", s)) for s in range(20)]
    mean = [compute_metrics(simulate(sc, "mean", s)) for s in range(20)]
    c = np.asarray(base.sensors.gains)
    expected_mean_bias = 20.0 * c[0] ** 2 / float(c @ c)  # 0.52 state units
    rpic_bias = np.mean([m.estimate_bias for m in rpic])
    assert abs(rpic_bias) < 0.03
    assert np.mean([m.estimate_rms for m in rpic]) < 0.15  # the healthy sensors' noise level
    assert all(m.acceptance_attacked == 0.0 for m in rpic)
    assert np.mean([m.estimate_bias for m in mean]) == pytest.approx(expected_mean_bias, abs=0.03)


def test_pi_tuned_on_stable_plant_does_visibly_worse_on_unstable_than_rpic() -> None:
    pi_stable = np.median([m.rms_error for m in _metrics("disturbance-stable", "pi", 20)])
    rpic_stable = np.median([m.rms_error for m in _metrics("disturbance-stable", "rpic", 20)])
    pi_unstable = np.median([m.rms_error for m in _metrics("disturbance-unstable", "pi", 20)])
    rpic_unstable = np.median([m.rms_error for m in _metrics("disturbance-unstable", "rpic", 20)])
    assert pi_stable < 1.2 * rpic_stable  # where it was tuned, PI is as good
    assert pi_unstable > 3.0 * rpic_unstable
    assert pi_unstable > 3.0 * pi_stable


def test_same_seed_same_run_and_methods_share_the_noise() -> None:
    sc = get_scenario("disturbance-unstable-attack")
    a, b = simulate(sc, "rpic", 7), simulate(sc, "rpic", 7)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)
    c = simulate(sc, "mean", 7)
    # the first reading is taken before any control acts: identical for every method
    np.testing.assert_array_equal(a.y[0], c.y[0])


def test_forward_fit_variant_removes_most_of_the_cruise_lag() -> None:
    # not the paper's controller: the core's forward identification with the sign of b known
    rpic = np.median([m.rms_error for m in _metrics("cruise", "rpic", 10)])
    forward = _metrics("cruise", "rpic-fwd", 10)
    assert np.median([m.rms_error for m in forward]) < 0.6 * rpic
    steps = sum(m.divergence_steps for m in forward)
    assert sum(m.divergence_count for m in forward) / steps <= 0.1


def test_the_daemons_vehicle_form_tracks_the_section_5_2_cruise() -> None:
    """The vehicle form (the daemon's controller, one step a tick and a period) on the paper's
    §5.2 cruise plant, with and without the attack: finite, no divergence, and a smaller rms
    error than the paper's literal regression on the same seeds (measured 1.27 vs 3.32 and
    1.37 vs 5.47 over 10 seeds)."""
    for name in ("cruise", "cruise-attack"):
        sc = get_scenario(name)
        veh = [compute_metrics(simulate(sc, "rpic-veh", s)) for s in range(6)]
        paper = [compute_metrics(simulate(sc, "rpic", s)) for s in range(6)]
        assert not any(m.diverged for m in veh), name
        veh_rms = float(np.mean([m.rms_error for m in veh]))
        assert veh_rms < 2.0, (name, veh_rms)
        assert veh_rms < float(np.mean([m.rms_error for m in paper])), name
