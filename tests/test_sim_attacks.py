"""Attack models: what each one does to the readings, seeding, switching, validation."""

from __future__ import annotations

import numpy as np
import pytest

from rpic_can.fusion import fuse
from sim.attacks import AttackSpec, make_attack
from sim.plant import SensorArray

C = np.array([2.0, 3.0, 4.0, 5.0, 10.0])


def _readings(rng: np.random.Generator, x: float) -> np.ndarray:
    return SensorArray(tuple(C)).measure(x, rng.standard_normal(C.size))


def test_gaussian_attack_has_the_papers_variance_and_only_on_its_sensors() -> None:
    attack = make_attack(AttackSpec("gaussian", (0, 4)), 5, 1)
    rng = np.random.default_rng(0)
    d = np.array([attack.corruption(k, 1.0, _readings(rng, 1.0), C) for k in range(4000)])
    assert np.all(d[:, 1:4] == 0.0)
    assert np.var(d[:, 0]) == pytest.approx(10.0, rel=0.08)
    assert np.var(d[:, 4]) == pytest.approx(10.0, rel=0.08)
    assert abs(np.mean(d[:, 0])) < 0.2


def test_bias_ramp_scale_freeze_in_state_units() -> None:
    rng = np.random.default_rng(1)
    y0 = _readings(rng, 3.0)
    bias = make_attack(AttackSpec("bias", (1,), bias=20.0), 5, 0)
    np.testing.assert_allclose(bias.corruption(0, 3.0, y0, C)[1] / C[1], 20.0)
    ramp = make_attack(AttackSpec("ramp", (1,), ramp_rate=0.5, start_step=10), 5, 0)
    assert not ramp.corruption(5, 3.0, y0, C).any()  # before the start
    np.testing.assert_allclose(ramp.corruption(14, 3.0, y0, C)[1] / C[1], 2.0)
    scale = make_attack(AttackSpec("scale", (2,), scale=1.5), 5, 0)
    y = y0 + scale.corruption(0, 3.0, y0, C)
    np.testing.assert_allclose(y[2], y0[2] + 0.5 * 3.0 * C[2])
    freeze = make_attack(AttackSpec("freeze", (3,), start_step=2), 5, 0)
    history = [_readings(rng, x) for x in (1.0, 2.0, 3.0, 4.0, 5.0)]
    seen = [h + freeze.corruption(k, 1.0 + k, h, C) for k, h in enumerate(history)]
    # taken over at step 2: replays the last true reading, the one of step 1
    assert seen[2][3] == seen[3][3] == seen[4][3] == history[1][3]
    assert seen[4][2] == history[4][2]


def test_attacks_are_reproducible_from_the_seed() -> None:
    rng = np.random.default_rng(3)
    ys = [_readings(rng, 0.0) for _ in range(50)]
    spec = AttackSpec("gaussian", (0, 1), switch_every=3)
    runs = []
    for seed in (5, 5, 6):
        attack = make_attack(spec, 5, seed)
        runs.append(np.array([attack.corruption(k, 0.0, y, C) for k, y in enumerate(ys)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_switching_attack_moves_between_sensors_keeping_its_size() -> None:
    attack = make_attack(AttackSpec("bias", (0, 4), switch_every=1), 5, 2)
    rng = np.random.default_rng(0)
    sets = []
    for k in range(200):
        d = attack.corruption(k, 0.0, _readings(rng, 0.0), C)
        sets.append(frozenset(np.flatnonzero(d).tolist()))
    assert all(len(s) == 2 for s in sets)
    assert sets[0] == {0, 4}
    assert len(set(sets)) == 10  # every pair of 5 sensors was used


@pytest.mark.parametrize("test", ["paper", "chi2"])
def test_stealthy_attack_sits_just_inside_the_test_and_biases_the_estimate(test: str) -> None:
    attack = make_attack(AttackSpec("stealthy", (0, 4)), 5, 0, test=test)
    rng = np.random.default_rng(4)
    accepted, shifts, stats = [], [], []
    for k in range(300):
        y = _readings(rng, 2.0)
        d = attack.corruption(k, 2.0, y, C)
        assert np.all(d[1:4] == 0.0)
        result = fuse(y + d, C, policy=test)
        accepted.append(bool(result.mask.all()))
        shifts.append(result.estimate - 2.0)
        cc = float(C @ C)
        r = (y + d) - C * float(C @ (y + d)) / cc
        stats.append(float(r @ r))
    stats_arr, accepted_arr = np.array(stats), np.array(accepted)
    if test == "paper":
        # the full set's statistic is set to its mean, N − 1 = 4, where the healthy readings
        # allow it (not when their own residual already exceeds 4); then it scores 0 and all
        # five sensors are trusted
        reached = np.abs(stats_arr - 4.0) < 1e-9
        assert reached.mean() > 0.6
        assert accepted_arr[reached].all()
    else:  # just below the 1 % chi-square threshold for 4 degrees of freedom (13.28)
        assert np.all(stats_arr <= 13.28) and np.median(stats_arr) > 12.0
        assert accepted_arr.mean() > 0.95
    assert np.mean(shifts) > 0.1  # the estimate is pushed up


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kind": "laser"}, "kind"),
        ({"kind": "bias", "sensors": ()}, "sensors"),
        ({"kind": "bias", "sensors": (1, 1)}, "sensors"),
        ({"kind": "bias", "sensors": (0,), "switch_every": 0}, "switch_every"),
        ({"kind": "gaussian", "sensors": (0,), "gaussian_variance": -1.0}, "gaussian_variance"),
        ({"kind": "bias", "sensors": (0,), "start_step": -1}, "start_step"),
    ],
)
def test_bad_attack_specs_name_the_argument(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name}:"):
        AttackSpec(**kwargs)  # type: ignore[arg-type]


def test_attack_on_a_missing_sensor_is_rejected() -> None:
    with pytest.raises(ValueError, match="^sensors:"):
        make_attack(AttackSpec("bias", (5,)), 5, 0)
