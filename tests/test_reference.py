"""Set-speed shaping respects its comfort limits and arrives exactly."""

from __future__ import annotations

import numpy as np
import pytest

from rpic_can.reference import ReferenceLimits, ReferenceShaper

LIMITS = ReferenceLimits(max_accel_mps2=2.0, max_decel_mps2=3.5, max_jerk_mps3=2.5)


@pytest.mark.parametrize(("start", "target"), [(5.0, 20.0), (25.0, 12.0), (10.0, 10.4)])
def test_limits_hold_and_target_is_reached(start: float, target: float) -> None:
    dt = 0.1
    shaper = ReferenceShaper(LIMITS, start)
    speeds, accels = [start], [0.0]
    for _ in range(400):
        speeds.append(shaper.advance(target, dt))
        accels.append(shaper.accel_mps2)
    v, a = np.array(speeds), np.array(accels)
    assert v[-1] == target
    dv = np.diff(v) / dt
    assert dv.max() <= LIMITS.max_accel_mps2 + 1e-9
    assert dv.min() >= -LIMITS.max_decel_mps2 - 1e-9
    # The jerk limit holds on every step of the speed itself, the arrival included (the last
    # steps come down to zero acceleration at the limit, with no snap on arriving).
    assert np.abs(np.diff(dv)).max() <= LIMITS.max_jerk_mps3 * dt + 1e-9
    assert np.abs(np.diff(a[: np.argmax(v == target)])).max() <= LIMITS.max_jerk_mps3 * dt + 1e-9
    assert np.all(np.sign(target - start) * np.diff(v) >= 0)  # never overshoots


def test_plan_looks_ahead_without_moving_the_reference() -> None:
    shaper = ReferenceShaper(LIMITS, 5.0)
    plan = shaper.plan(20.0, 10, 0.1)
    assert plan.shape == (11,) and plan[0] == 5.0
    assert shaper.speed_mps == 5.0
    stepped = [shaper.advance(20.0, 0.1) for _ in range(10)]
    assert stepped == pytest.approx(plan[1:])


def test_bad_limits_and_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="max_jerk_mps3"):
        ReferenceLimits(max_jerk_mps3=0.0)
    shaper = ReferenceShaper(LIMITS, 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        shaper.advance(10.0, 0.0)
    with pytest.raises(ValueError, match="target_mps"):
        shaper.plan(float("nan"), 3, 0.1)


@pytest.mark.parametrize("lag_s", [0.1, 0.4, 0.8])
def test_through_the_powertrain_delay_the_reference_stays_within_the_jerk_limit(
    lag_s: float,
) -> None:
    """The followed reference is the shaped ramp through a first-order lag: it keeps the jerk
    limit (a lag cannot raise it), never passes the target and ends on it."""
    dt = 0.1
    shaper = ReferenceShaper(LIMITS, 5.0)
    speeds, shaped = [5.0], [5.0]
    for _ in range(300):
        speeds.append(shaper.advance(20.0, dt, lag_s=lag_s))
        shaped.append(shaper.shaped_mps)
    v = np.array(speeds)
    dv = np.diff(v) / dt
    assert np.abs(np.diff(dv)).max() <= LIMITS.max_jerk_mps3 * dt + 1e-9
    assert dv.max() <= LIMITS.max_accel_mps2 + 1e-9 and np.all(dv >= 0.0)
    assert v.max() <= 20.0 and v[-1] == pytest.approx(20.0, abs=1e-6)
    # It trails the shaped ramp by about the delay (its speed then, at 1.8 m/s²).
    assert np.max(np.array(shaped) - v) == pytest.approx(LIMITS.max_accel_mps2 * lag_s, rel=0.2)


def test_taking_over_at_an_acceleration_the_delayed_reference_starts_with_it() -> None:
    shaper = ReferenceShaper(LIMITS, 10.0)
    shaper.reset(10.0, 1.5, lag_s=0.4)
    assert shaper.speed_mps == 10.0 and shaper.shaped_mps == pytest.approx(10.6)
    first = shaper.advance(10.0, 0.01, lag_s=0.4)
    assert (first - 10.0) / 0.01 == pytest.approx(1.5, rel=0.05)
    plan = shaper.plan(10.0, 5, 0.1, lag_s=0.4)
    assert plan[0] == first
    with pytest.raises(ValueError, match="lag_s"):
        shaper.advance(10.0, 0.1, lag_s=-0.1)
