"""Honest-sensor compensation before fusion (rpic_can.sensor_compensation), unit level."""

from __future__ import annotations

import math

import pytest

from rpic_can.sensor_compensation import (
    WHEEL_POSITIONS,
    CompensationConfig,
    WheelCalibration,
    centre_speed_mps,
    slip_share,
)

WHEELS = ("FL", "FR", "RL", "RR")
TICK_S = 0.01


def _rigid_body_wheel_speed(name: str, v: float, yaw: float, track: float, base: float) -> float:
    """Forward kinematics, written independently of the code under test."""
    y = track / 2 if name.endswith("L") else -track / 2
    along = v - yaw * y
    return math.hypot(along, yaw * base) if name.startswith("F") else along


@pytest.mark.parametrize("name", WHEELS)
@pytest.mark.parametrize("yaw", [-0.5, -0.1, 0.0, 0.2, 0.4])
def test_a_wheel_in_a_turn_maps_back_to_the_centre_of_the_rear_axle(name: str, yaw: float) -> None:
    reading = _rigid_body_wheel_speed(name, 20.0, yaw, 1.6, 2.7)
    got = centre_speed_mps(WHEEL_POSITIONS[name], reading, yaw, 1.6, 2.7)
    assert got == pytest.approx(20.0, abs=1e-9)


def test_in_a_left_turn_the_left_wheels_are_the_slow_ones() -> None:
    # 50 m radius at 20 m/s: 0.4 rad/s, ±0.32 m/s across a 1.6 m track (issue 15's example).
    left = _rigid_body_wheel_speed("RL", 20.0, 0.4, 1.6, 2.7)
    right = _rigid_body_wheel_speed("RR", 20.0, 0.4, 1.6, 2.7)
    assert (left, right) == (pytest.approx(19.68), pytest.approx(20.32))
    assert centre_speed_mps(WHEEL_POSITIONS["RL"], 19.68, 0.4, 1.6, 2.7) == pytest.approx(20.0)


def test_only_the_driven_axle_slips_while_driving_and_every_wheel_while_braking() -> None:
    front = CompensationConfig(driven_axle="front")
    rear = CompensationConfig(driven_axle="rear")
    both = CompensationConfig(driven_axle="all")
    assert [slip_share(WHEEL_POSITIONS[w], front, 500.0) for w in WHEELS] == [1, 1, 0, 0]
    assert [slip_share(WHEEL_POSITIONS[w], rear, 500.0) for w in WHEELS] == [0, 0, 1, 1]
    assert [slip_share(WHEEL_POSITIONS[w], both, 500.0) for w in WHEELS] == [0.5] * 4
    # Braking acts on every wheel.
    assert [slip_share(WHEEL_POSITIONS[w], front, -500.0) for w in WHEELS] == [0.5] * 4


def _drive(
    calibration: WheelCalibration,
    seconds: float,
    *,
    tyre: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0),
    slip_per_knm: float = 0.0,
    torque_nm: float = 0.0,
    torque_every_s: float = 0.0,
    trusted: tuple[bool, ...] = (True, True, True, True),
    speed: float = 20.0,
) -> None:
    """Feed the calibration honest wheels with these tyre errors and slip, the fused speed
    being the truth; ``torque_every_s`` > 0 switches the torque between 0 and ``torque_nm``
    that often (slip and scale cannot be told apart at one torque)."""
    full = torque_nm
    for k in range(round(seconds / TICK_S)):
        if torque_every_s > 0.0:
            torque_nm = full if int(k * TICK_S / torque_every_s) % 2 else 0.0
        readings = []
        for i, w in enumerate(WHEELS):
            share = slip_share(WHEEL_POSITIONS[w], calibration.config, torque_nm)
            contact = speed * (1.0 + slip_per_knm * share * torque_nm / 1000.0)
            readings.append(contact / (1.0 + tyre[i]))
        calibration.update(readings, [0.0] * 4, speed, list(trusted), torque_nm, TICK_S)


def test_a_large_tyre_is_learnt_no_faster_than_the_rate_bound_and_then_exactly() -> None:
    config = CompensationConfig(calibration_rate_per_min=0.005)
    cal = WheelCalibration(config, WHEELS)
    _drive(cal, 60.0, tyre=(0.02, 0.0, 0.0, 0.0))
    # The FL tyre is 2 % large: its reading is 1/1.02 of the speed. After a minute the scale
    # has moved by exactly the bound (0.5 %), not to the target.
    assert 1.0 - cal.scales[0] == pytest.approx(0.005, rel=1e-6)
    assert cal.scales[1:] == [1.0, 1.0, 1.0]
    _drive(cal, 600.0, tyre=(0.02, 0.0, 0.0, 0.0))
    assert cal.scales[0] == pytest.approx(1.0 / 1.02, rel=1e-4)


def test_the_rate_bound_holds_over_the_time_driven_not_over_the_ticks_that_learn() -> None:
    """A wheel trusted on every other second (the paper's rule leaves honest sensors out of
    a third of the ticks; a hill or a hard acceleration stops the learning) still learns at
    the rate bound of the time driven: the allowance of the ticks it learns nothing on
    carries over, but no more than RATE_CARRY_S of it."""
    config = CompensationConfig(calibration_rate_per_min=0.005)
    cal = WheelCalibration(config, WHEELS)
    tyre = (0.02, 0.0, 0.0, 0.0)
    for _ in range(60):  # 2 minutes driven, 1 minute of it learning
        _drive(cal, 1.0, tyre=tyre)
        _drive(cal, 1.0, tyre=tyre, trusted=(False, True, True, True))
    assert cal.learnt_s[0] == pytest.approx(60.0)
    # The bound of every second driven but the last (its allowance is still carried): not
    # the 0.5 % of one minute learnt.
    assert 1.0 - cal.scales[0] == pytest.approx(0.005 / 60.0 * 119.0, rel=1e-6)
    # The carry is bounded: after 2 minutes of learning nothing, one second of learning
    # moves the scale by RATE_CARRY_S + 1 s of the bound (less the first tick's, which the
    # full carry had no room for).
    cal = WheelCalibration(config, WHEELS)
    _drive(cal, 120.0, tyre=tyre, trusted=(False, True, True, True))
    _drive(cal, 1.0, tyre=tyre)
    carried = 0.005 / 60.0 * (WheelCalibration.RATE_CARRY_S + 1.0 - TICK_S)
    assert 1.0 - cal.scales[0] == pytest.approx(carried, rel=1e-6)


def test_a_wheels_tolerance_shrinks_faster_than_it_grows() -> None:
    """Once a wheel agrees again (its tyre learnt), its widening goes within seconds rather
    than a minute; it grows back only over disagreement_time_s (a liar's slack)."""
    config = CompensationConfig(disagreement_time_s=30.0)
    cal = WheelCalibration(config, WHEELS)
    untrusted = (False, True, True, True)
    _drive(cal, 300.0, tyre=(0.01, 0.0, 0.0, 0.0), trusted=untrusted)
    assert cal.tolerance(0) == pytest.approx(0.01 / 1.01, rel=1e-3)
    _drive(cal, 30.0, trusted=untrusted)  # agrees again: 30 s is 3 of its time constants
    assert cal.tolerance(0) < 0.01 * math.exp(-1.5) * 1.05  # not the ≈ e^-0.5 of 30 s
    _drive(cal, 300.0, trusted=untrusted)
    _drive(cal, 10.0, tyre=(0.01, 0.0, 0.0, 0.0), trusted=untrusted)  # grows over 30 s
    assert cal.tolerance(0) == pytest.approx(0.0099 * math.sqrt(1 - math.exp(-1 / 3)), rel=0.02)


def test_the_scale_never_leaves_its_range_whatever_the_wheel_says() -> None:
    cal = WheelCalibration(CompensationConfig(calibration_range=0.03), WHEELS)
    _drive(cal, 1200.0, tyre=(0.2, -0.2, 0.0, 0.0))  # a liar 20 % off, trusted all along
    assert cal.scales[0] == pytest.approx(0.97)
    assert cal.scales[1] == pytest.approx(1.03)


def test_a_wheel_the_fusion_does_not_trust_learns_no_scale() -> None:
    cal = WheelCalibration(CompensationConfig(), WHEELS)
    _drive(cal, 120.0, tyre=(0.02, 0.0, 0.0, 0.0), trusted=(False, True, True, True))
    assert cal.scales[0] == 1.0
    assert cal.learnt_s[0] == 0.0


def test_a_liar_widens_its_own_tolerance_only_to_the_cap_and_only_slowly() -> None:
    config = CompensationConfig(tyre_tolerance=0.02, disagreement_time_s=30.0)
    cal = WheelCalibration(config, WHEELS)
    _drive(cal, 1.0, tyre=(0.5, 0.0, 0.0, 0.0), trusted=(False, True, True, True))
    # One second of a lie of a third of the speed: the tolerance has grown by 1/30 of it.
    assert cal.tolerance(0) < 0.07
    _drive(cal, 300.0, tyre=(0.5, 0.0, 0.0, 0.0), trusted=(False, True, True, True))
    assert cal.tolerance(0) == 0.02
    assert cal.tolerance(1) == 0.0


def test_at_one_torque_slip_is_not_told_from_the_tyre() -> None:
    """A constant torque: the driven wheels' ratio is learnt as scale, no slip is invented."""
    cal = WheelCalibration(CompensationConfig(calibration_rate_per_min=0.1), WHEELS)
    _drive(cal, 120.0, slip_per_knm=0.02, torque_nm=1200.0)
    assert cal.slip_per_knm == [0.0] * 4
    assert cal.scales[0] == pytest.approx(1.024, rel=1e-4)
    assert cal.scales[2] == pytest.approx(1.0, abs=1e-9)


def test_nothing_is_learnt_while_the_car_accelerates_or_brakes_hard() -> None:
    """Above 1.5 m/s² the fused speed lagged (the GNSS's hold and latency): fitting every wheel
    against it then moved all the scales together, and the fused speed with them."""
    gate = WheelCalibration.MAX_FIT_ACCEL_MPS2
    assert gate == 1.5
    cal = WheelCalibration(CompensationConfig(calibration_rate_per_min=0.1), WHEELS)
    for accel in (1.6, -1.6, 2.5, -3.0):
        for _ in range(1500):
            cal.update([20.2] * 4, [0.0] * 4, 20.0, [True] * 4, 0.0, TICK_S, accel)
    assert cal.scales == [1.0] * 4
    assert cal.learnt_s == [0.0] * 4
    cal.update([20.2] * 4, [0.0] * 4, 20.0, [True] * 4, 0.0, TICK_S, 1.4)
    assert cal.scales[0] > 1.0


def test_the_slip_of_the_driven_wheels_is_learnt_and_bounded() -> None:
    config = CompensationConfig(driven_axle="front", slip_per_knm=0.03)
    cal = WheelCalibration(config, WHEELS)
    _drive(cal, 60.0, slip_per_knm=0.02, torque_nm=1200.0, torque_every_s=1.0)
    assert cal.slip_per_knm[:2] == [pytest.approx(0.02, rel=1e-3)] * 2
    assert cal.slip_per_knm[2:] == [0.0, 0.0]
    # Corrected, a driven wheel reads the speed again.
    assert 20.0 * 1.024 / cal.corrections(1200.0)[0] == pytest.approx(20.0, rel=1e-4)
    assert cal.corrections(1200.0)[2] == pytest.approx(1.0)  # the free-rolling rear: no slip
    # Braking: every wheel turns slow by half the coefficient per kN·m, and is corrected.
    assert cal.corrections(-1000.0)[2] == pytest.approx(1.0 - 0.5 * 0.02, rel=1e-3)
    cal.reset()
    _drive(cal, 60.0, slip_per_knm=0.1, torque_nm=1200.0, torque_every_s=1.0)
    assert cal.slip_per_knm[:2] == [0.03, 0.03]


def test_a_lying_driven_wheel_bends_only_its_own_reading() -> None:
    """A front wheel that lies in proportion to the torque fits the largest slip for itself;
    the other front wheel keeps the honest coefficient and, under braking, the free-rolling
    rear wheels take the smallest driven wheel's."""
    cal = WheelCalibration(CompensationConfig(driven_axle="front", slip_per_knm=0.03), WHEELS)
    for k in range(6000):
        torque = 1200.0 if (k // 100) % 2 else 0.0
        honest = 20.0 * (1.0 + 0.01 * torque / 1000.0)
        liar = 20.0 * (1.0 + 0.2 * torque / 1000.0)
        cal.update([liar, honest, 20.0, 20.0], [0.0] * 4, 20.0, [True] * 4, torque, TICK_S)
    assert cal.slip_per_knm[0] == 0.03
    assert cal.slip_per_knm[1] == pytest.approx(0.01, rel=1e-3)
    assert cal.corrections(-1000.0)[2] == pytest.approx(1.0 - 0.5 * 0.01, rel=1e-3)


def test_nothing_is_learnt_below_the_minimum_speed_or_without_a_fused_speed() -> None:
    cal = WheelCalibration(CompensationConfig(min_speed_mps=5.0), WHEELS)
    _drive(cal, 60.0, tyre=(0.02, 0.0, 0.0, 0.0), speed=3.0)
    cal.update([20.0] * 4, [0.0] * 4, math.nan, [True] * 4, 0.0, TICK_S)
    assert cal.scales == [1.0] * 4
    assert cal.tolerance(0) == 0.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("track_width_m", 0.0),
        ("wheelbase_m", -1.0),
        ("driven_axle", "middle"),
        ("slip_per_knm", 0.5),
        ("gnss_latency_s", -0.1),
        ("tyre_tolerance", 0.2),
        ("calibration_range", math.nan),
        ("calibration_rate_per_min", 1.0),
    ],
)
def test_a_bad_setting_is_refused_naming_it(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        CompensationConfig(**{field: value})


def test_an_unknown_wheel_is_refused() -> None:
    with pytest.raises(ValueError, match="wheels"):
        WheelCalibration(CompensationConfig(), ("FL", "GNSS"))
