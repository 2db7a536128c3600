"""Ride-quality metrics (:mod:`sim.ride`) on synthetic drives with hand-computed answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from sim.metrics import Settling, settle_ticks, settled_mask, tracking_errors
from sim.ride import RideTrace, acceleration_mps2, min_reach_time_s, ride_metrics
from sim.ride_stream import RideAccumulator

FloatArray = npt.NDArray[np.float64]


def _trace(
    tick_s: float,
    speed: npt.ArrayLike,
    *,
    reference: npt.ArrayLike | None = None,
    set_speed: npt.ArrayLike | float = math.nan,
    engaged: npt.ArrayLike | bool = True,
    request: npt.ArrayLike | None = None,
) -> RideTrace:
    v = np.asarray(speed, dtype=np.float64)
    n = v.size
    return RideTrace.from_columns(
        tick_s=tick_s,
        true_speed_mps=v,
        reference_mps=v if reference is None else reference,
        set_speed_mps=np.broadcast_to(np.asarray(set_speed, dtype=np.float64), (n,)),
        engaged=np.broadcast_to(np.asarray(engaged, dtype=bool), (n,)),
        request_nm=request,
    )


def _speed_from_accel(v0: float, accel: FloatArray, tick_s: float) -> FloatArray:
    """Speeds whose backward differences are exactly ``accel[1:]`` (``accel[0]`` unused)."""
    v = v0 + np.concatenate(([0.0], np.cumsum(accel[1:] * tick_s)))
    return np.asarray(v, dtype=np.float64)


# --- the envelope-limited minimum reach time -------------------------------------------------


def test_min_reach_time_long_steps_are_trapezoids() -> None:
    # Δv − band = 9.7 m/s ≥ a²/j: cruise at the limit, plus one jerk ramp's worth a/j.
    assert min_reach_time_s(10.0, 20.0) == pytest.approx(9.7 / 2.0 + 2.0 / 2.5)  # 5.65 s
    # slowing uses the deceleration limit: 9.7/3.5 + 3.5/2.5
    assert min_reach_time_s(20.0, 10.0) == pytest.approx(9.7 / 3.5 + 1.4)
    assert min_reach_time_s(
        0.0, 30.0, accel_max_mps2=1.0, jerk_max_mps3=0.5, band_mps=0.0
    ) == pytest.approx(30.0 + 2.0)


def test_min_reach_time_short_steps_are_triangles() -> None:
    # Δv − band = 0.7 m/s < a²/j = 1.6 m/s: the limit is never reached, T = 2·sqrt(D/j).
    assert min_reach_time_s(10.0, 11.0) == pytest.approx(2.0 * math.sqrt(0.7 / 2.5))
    # 4.7 m/s down < 3.5²/2.5 = 4.9 m/s: triangular too, with the decel limit irrelevant.
    assert min_reach_time_s(20.0, 15.0) == pytest.approx(2.0 * math.sqrt(4.7 / 2.5))
    # at D = a²/j both forms give 2a/j
    assert min_reach_time_s(10.0, 10.0 + 1.6 + 0.3) == pytest.approx(2.0 * 2.0 / 2.5)


def test_min_reach_time_is_zero_inside_the_band() -> None:
    assert min_reach_time_s(10.0, 10.2) == 0.0
    assert min_reach_time_s(10.0, 9.75) == 0.0
    assert min_reach_time_s(10.0, 10.0, band_mps=0.0) == 0.0


@pytest.mark.parametrize(("start", "target"), [(10.0, 20.0), (10.0, 11.0), (20.0, 12.0)])
def test_min_reach_time_is_the_shortest_feasible_duration(start: float, target: float) -> None:
    # Rest-to-rest in acceleration within time T, |a| ≤ a_max and |da/dt| ≤ j force
    # a(t) ≤ min(j t, j (T − t), a_max), a bound that is itself feasible: the largest speed
    # change in T is its integral. Bisect for the shortest T that covers |Δv| − band.
    a_max = 2.0 if target > start else 3.5
    jerk, band = 2.5, 0.3
    need = abs(target - start) - band

    def best_change(duration: float) -> float:
        t = np.linspace(0.0, duration, 20001)
        a = np.minimum(np.minimum(jerk * t, jerk * (duration - t)), a_max)
        return float(np.sum((a[1:] + a[:-1]) * np.diff(t)) / 2.0)

    lo, hi = 0.0, 20.0
    for _ in range(60):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if best_change(mid) < need else (lo, mid)
    assert min_reach_time_s(start, target) == pytest.approx(hi, abs=1e-4)


def test_min_reach_time_rejects_bad_limits() -> None:
    with pytest.raises(ValueError, match="jerk_max_mps3"):
        min_reach_time_s(0.0, 1.0, jerk_max_mps3=0.0)
    with pytest.raises(ValueError, match="band_mps"):
        min_reach_time_s(0.0, 1.0, band_mps=-0.1)
    with pytest.raises(ValueError, match="target_mps"):
        min_reach_time_s(0.0, math.nan)


# --- tracking error --------------------------------------------------------------------------


def test_settled_and_all_engaged_errors() -> None:
    # 20 s at 0.1 s; disengaged at ticks 50..59; set speed 20 → 25 at tick 120.
    n, dt = 200, 0.1
    k = np.arange(n)
    engaged = (k < 50) | (k >= 60)
    set_speed = np.where(k < 120, 20.0, 25.0)
    reference = np.where(engaged, set_speed, np.nan)  # NaN is allowed while disengaged
    # Settled (≥ 30 ticks after the engagements at 0 and 60 and the change at 120):
    settled = engaged & ~((k < 30) | ((k >= 60) & (k < 90)) | ((k >= 120) & (k < 150)))
    assert settled.sum() == 100
    error = np.where(settled, 0.1, 5.0)
    error[160] = -0.2  # the settled worst, below the reference
    speed = np.where(engaged, set_speed + error, 100.0)
    trace = _trace(dt, speed, reference=reference, set_speed=set_speed, engaged=engaged)
    m = ride_metrics(trace)
    assert m.settled_ticks == 100
    assert m.settled_max_mps == pytest.approx(0.2)
    assert m.settled_rms_mps == pytest.approx(math.sqrt((99 * 0.01 + 0.04) / 100))
    assert m.peak_error_mps == pytest.approx(5.0)
    assert m.rms_error_mps == pytest.approx(math.sqrt((90 * 25.0 + 99 * 0.01 + 0.04) / 190))
    assert m.engaged_s == pytest.approx(19.0)
    # settle_s = 0: every engaged tick is settled
    m0 = ride_metrics(trace, settle_s=0.0)
    assert m0.settled_ticks == 190
    assert m0.settled_max_mps == pytest.approx(5.0)


def test_settling_counts_from_any_set_speed_change_nan_aware() -> None:
    n, dt = 100, 0.1
    k = np.arange(n)
    # NaN → NaN is no change; NaN → 20 at tick 40 and 20 → NaN at tick 80 both are.
    set_speed = np.where((k >= 40) & (k < 80), 20.0, math.nan)
    trace = _trace(dt, np.full(n, 20.1), reference=np.full(n, 20.0), set_speed=set_speed)
    m = ride_metrics(trace)
    # settled: ticks 30..39 (after the engagement at 0), 70..79, none after 80 (< 3 s left)
    assert m.settled_ticks == 20
    assert m.settled_max_mps == pytest.approx(0.1)


def test_one_settled_rule_streamed_or_batched() -> None:
    """sim.metrics's rule is the only one: the batch mask, the streaming Settling (the demo, the
    streaming judge) and tracking_errors agree tick for tick on a drive with every kind of
    event (engagements, changes while disengaged, NaN set speeds)."""
    rng = np.random.default_rng(5)
    n, dt = 3000, 0.1
    engaged = np.repeat(rng.random(n // 100) < 0.8, 100)
    set_speed = np.repeat(rng.choice([20.0, 25.0, math.nan], n // 50), 50)
    mask = settled_mask(engaged, set_speed, dt)
    settling = Settling(dt)
    pairs = zip(engaged, set_speed, strict=True)
    streamed = [settling.step(bool(e), float(s))[2] for e, s in pairs]
    assert mask.tolist() == streamed and 0 < mask.sum() < engaged.sum()
    speed = np.where(engaged, 20.0 + rng.normal(0, 0.1, n), 0.0)
    errors = tracking_errors(speed, np.full(n, 20.0), engaged, set_speed, dt)
    assert errors.settled_ticks == mask.sum()
    assert errors.settled_max_mps == np.max(np.abs(speed - 20.0)[mask])
    assert errors.peak_mps == np.max(np.abs(speed - 20.0)[engaged])
    assert settle_ticks(0.1, 0.3) == 3 and settle_ticks(0.01) == 300


def test_the_settled_rule_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="tick_s: must be positive"):
        settled_mask([True], [20.0], 0.0)
    with pytest.raises(ValueError, match="settle_s: must be >= 0"):
        Settling(0.1, -1.0)
    with pytest.raises(ValueError, match="engaged, set_speed_mps: expected two 1-D series"):
        settled_mask([True, True], [20.0], 0.1)
    with pytest.raises(ValueError, match="expected one length"):
        tracking_errors([1.0, 2.0], [1.0], [True, True], [20.0, 20.0], 0.1)
    none = tracking_errors([], [], [], [], 0.1)
    assert none.settled_ticks == 0 and math.isnan(none.settled_max_mps)
    assert math.isnan(none.peak_mps) and math.isnan(none.rms_mps)


def test_settled_is_nan_when_no_tick_qualifies() -> None:
    trace = _trace(0.1, np.full(29, 20.5), reference=np.full(29, 20.0), set_speed=20.0)
    m = ride_metrics(trace)
    assert m.settled_ticks == 0
    assert math.isnan(m.settled_max_mps)
    assert math.isnan(m.settled_rms_mps)
    assert m.peak_error_mps == pytest.approx(0.5)


# --- acceleration ----------------------------------------------------------------------------


def test_acceleration_is_the_backward_difference() -> None:
    accel = acceleration_mps2(_trace(0.5, [10.0, 11.0, 13.0, 13.0]))
    assert math.isnan(accel[0])
    np.testing.assert_allclose(accel[1:], [2.0, 4.0, 0.0])


def test_acceleration_windows_average_a_short_hard_brake() -> None:
    # −4 m/s² for 0.4 s between two steady stretches, 0.01 s ticks.
    dt = 0.01
    accel = np.zeros(700)
    accel[301:341] = -4.0
    trace = _trace(dt, _speed_from_accel(20.0, accel, dt), set_speed=20.0)
    m = ride_metrics(trace)
    assert np.nanmin(acceleration_mps2(trace)) == pytest.approx(-4.0)
    assert m.accel_05_min_mps2 == pytest.approx(-4.0 * 0.4 / 0.5)  # −3.2
    assert m.accel_05_max_mps2 == pytest.approx(0.0, abs=1e-9)
    assert m.brake_2s_min_mps2 == pytest.approx(-4.0 * 0.4 / 2.0)  # −0.8
    assert m.outside_envelope_share == 0.0  # −3.2 is inside −3.5 − 0.1


def test_outside_envelope_share_counts_0_5s_means_past_limit_plus_tolerance() -> None:
    # +2.8 m/s² for 1 s, later −4.1 m/s² for 1 s (0.01 s ticks, 50-tick windows).
    dt, n = 0.01, 1000
    accel = np.zeros(n)
    accel[201:301] = 2.8
    accel[601:701] = -4.1
    m = ride_metrics(_trace(dt, _speed_from_accel(20.0, accel, dt)))
    # A window holding c of the 100 hard ticks has mean 2.8·c/50 > 2.1 ⇔ c ≥ 38: 75 windows;
    # −4.1·c/50 < −3.6 ⇔ c ≥ 44: 63 windows. Out of n − 50 fully engaged windows.
    assert m.outside_envelope_share == pytest.approx((75 + 63) / (n - 50))
    assert m.accel_05_max_mps2 == pytest.approx(2.8)
    assert m.accel_05_min_mps2 == pytest.approx(-4.1)
    assert m.brake_2s_min_mps2 == pytest.approx(-4.1 * 1.0 / 2.0)
    # a wider tolerance takes the acceleration side out (2.8 < 2.0 + 0.9)
    wide = ride_metrics(_trace(dt, _speed_from_accel(20.0, accel, dt)), envelope_tol_mps2=0.9)
    assert wide.outside_envelope_share == pytest.approx(0.0)


def test_windows_must_be_entirely_engaged() -> None:
    # A 5 m/s jump from the last disengaged tick (99) to the first engaged one (100).
    dt, n = 0.01, 400
    k = np.arange(n)
    engaged = k >= 100
    speed = np.where(engaged, 25.0, 20.0)
    m = ride_metrics(_trace(dt, speed, engaged=engaged, set_speed=25.0))
    assert m.accel_05_max_mps2 == pytest.approx(0.0, abs=1e-9)
    assert m.accel_05_min_mps2 == pytest.approx(0.0, abs=1e-9)
    assert m.brake_2s_min_mps2 == pytest.approx(0.0, abs=1e-9)
    assert m.jerk_max_mps3 == pytest.approx(0.0, abs=1e-9)
    # shorter than 0.5 s engaged: no 0.5 s window, but 0.1 s jerk windows exist
    short = ride_metrics(_trace(dt, np.full(30, 20.0), set_speed=20.0))
    assert math.isnan(short.accel_05_max_mps2)
    assert math.isnan(short.accel_05_min_mps2)
    assert math.isnan(short.brake_2s_min_mps2)
    assert math.isnan(short.outside_envelope_share)
    assert short.jerk_max_mps3 == pytest.approx(0.0, abs=1e-9)


# --- jerk ------------------------------------------------------------------------------------


def test_constant_jerk_is_recovered_exactly() -> None:
    dt = 0.01
    t = np.arange(600) * dt
    m = ride_metrics(_trace(dt, 10.0 + 0.5 * 1.7 * t**2))
    assert m.jerk_max_mps3 == pytest.approx(1.7, rel=1e-6)
    assert m.jerk_p99_mps3 == pytest.approx(1.7, rel=1e-6)


def test_jerk_is_taken_from_the_0_1s_mean_and_p99_ignores_rare_spikes() -> None:
    # An acceleration step of 1 m/s² ramps the 0.1 s mean over 10 ticks: |jerk| = 10 m/s³ on
    # 10 ticks (the raw per-tick difference would give 100 m/s³ on one).
    dt, n = 0.01, 2000
    accel = np.zeros(n)
    accel[1001:] = 1.0
    m = ride_metrics(_trace(dt, _speed_from_accel(20.0, accel, dt)))
    assert m.jerk_max_mps3 == pytest.approx(10.0)
    # 10 spikes among 1988 jerk ticks (< 1 %): the 99th percentile is the quiet level
    assert m.jerk_p99_mps3 == pytest.approx(0.0, abs=1e-6)
    # up and back down in a shorter drive: 20 spikes among 988 ticks (> 1 %)
    n = 1000
    accel = np.zeros(n)
    accel[401:601] = 1.0
    m2 = ride_metrics(_trace(dt, _speed_from_accel(20.0, accel, dt)))
    assert m2.jerk_p99_mps3 == pytest.approx(10.0)
    assert m2.jerk_max_mps3 == pytest.approx(10.0)


# --- torque activity -------------------------------------------------------------------------


def test_torque_total_variation_per_engaged_second() -> None:
    dt, n = 0.01, 100
    k = np.arange(n)
    engaged = k < 80
    request = np.where(engaged, 10.0 * (k % 2), 0.0)  # 0, 10, 0, 10, … then 0 when off
    m = ride_metrics(_trace(dt, np.full(n, 20.0), engaged=engaged, request=request))
    # 79 engaged pairs of 10 N·m each (the 10 → 0 step into disengagement excluded), 0.8 s
    assert m.torque_tv_nm_per_s == pytest.approx(79 * 10.0 / 0.8)


# --- reach and overshoot ---------------------------------------------------------------------


def _reach_drive() -> RideTrace:
    dt, n = 0.1, 500
    k = np.arange(n)
    t = k * dt
    set_speed = np.select(
        [k < 200, k < 300, k < 320, k < 370], [20.0, 15.0, 18.0, 19.0], default=22.0
    )
    engaged = (k < 350) | (k >= 400)
    speed = np.select(
        [k < 200, k < 300, k < 400],
        [
            np.minimum(10.0 + 0.8 * t, 20.0),  # engaged at 10 m/s, set 20
            np.maximum(20.0 - 0.9 * (t - 20.0), 15.0),  # set 15 at t = 20 s
            np.full(n, 15.0),  # set 18 at 30 s, 19 at 32 s: never reached; off at 35 s
        ],
        default=np.minimum(15.0 + 1.5 * (t - 40.0), 22.0),  # re-engaged at 40 s, set 22
    )
    # The reference is the set speed itself, so a minimum taken from it (not from the true
    # speed at the change) would differ.
    reference = np.where(engaged, set_speed, np.nan)
    return _trace(dt, speed, reference=reference, set_speed=set_speed, engaged=engaged)


def test_reach_times_minimums_and_worst_ratio() -> None:
    m = ride_metrics(_reach_drive())
    # the set-speed change at 37 s happened while disengaged: not a manoeuvre of its own
    assert m.change_times_s == pytest.approx((0.0, 20.0, 30.0, 32.0, 40.0))
    reach = np.array(m.reach_times_s)
    # 10 + 0.8 t ≥ 19.7 first at t = 12.2 s; 20 − 0.9 τ ≤ 15.3 first at τ = 5.3 s;
    # 15 + 1.5 τ ≥ 21.7 first at τ = 4.5 s
    np.testing.assert_allclose(reach[[0, 1, 4]], [12.2, 5.3, 4.5])
    assert np.isnan(reach[[2, 3]]).all()  # cut short by the next change / the disengagement
    assert m.reach_missed == 2
    expected_min = (
        9.7 / 2.0 + 0.8,  # 10 → 20, trapezoid
        2.0 * math.sqrt(4.7 / 2.5),  # 20 → 15, triangle (4.7 < 4.9)
        2.7 / 2.0 + 0.8,  # 15 → 18
        3.7 / 2.0 + 0.8,  # 15 → 19 (from the speed at the change)
        6.7 / 2.0 + 0.8,  # 15 → 22
    )
    assert m.reach_min_s == pytest.approx(expected_min)
    assert m.reach_ratio_worst == pytest.approx(12.2 / 5.65)
    assert m.overshoot_mps == 0.0


def test_missed_manoeuvres_are_left_out_of_the_worst_ratio() -> None:
    # Engaged at 10 m/s with set 20 and never reached; at 5 s set 12, reached at 0.8 m/s².
    dt, n = 0.1, 120
    k = np.arange(n)
    t = k * dt
    set_speed = np.where(k < 50, 20.0, 12.0)
    speed = np.where(k < 50, 10.0, np.minimum(10.0 + 0.8 * (t - 5.0), 12.0))
    m = ride_metrics(_trace(dt, speed, set_speed=set_speed))
    assert math.isnan(m.reach_times_s[0])
    assert m.reach_times_s[1] == pytest.approx(2.2)  # 10 + 0.8 τ ≥ 11.7 first at τ = 2.2 s
    assert m.reach_min_s[1] == pytest.approx(1.7 / 2.0 + 0.8)
    assert m.reach_ratio_worst == pytest.approx(2.2 / 1.65)
    assert m.reach_missed == 1


def test_reach_is_zero_when_engaged_inside_the_band_and_left_out_of_the_ratio() -> None:
    m = ride_metrics(_trace(0.1, np.full(50, 20.2), set_speed=20.0))
    assert m.reach_times_s == (0.0,)
    assert m.reach_min_s == (0.0,)
    assert math.isnan(m.reach_ratio_worst)


def test_overshoot_is_past_the_new_set_speed_in_the_direction_of_the_change() -> None:
    dt, n = 0.1, 400
    k = np.arange(n)
    t = k * dt
    knots = [
        (0.0, 15.0),  # engaged at 15 m/s, set 20: overshoot to 20.8
        (5.8, 20.8),
        (7.0, 20.0),
        (15.0, 20.0),  # set 25 at 15 s: overshoot to 25.3
        (20.0, 25.3),
        (21.0, 25.0),
        (25.0, 25.0),  # set 22 at 25 s (down, from 3 m/s above): undershoot to 21.1
        (28.0, 21.1),
        (29.0, 22.0),
        (30.0, 22.0),  # disengaged 30–35 s: a dip to 18 and a climb to 30 are not judged
        (31.0, 18.0),
        (32.0, 18.0),
        (33.0, 30.0),
        (35.0, 30.0),  # re-engaged at 35 s at 30 m/s, set 22: undershoot to 21.9
        (38.0, 21.9),
        (39.0, 22.0),
        (40.0, 22.0),
    ]
    knot_t, knot_v = (np.array(c) for c in zip(*knots, strict=True))
    speed = np.interp(t, knot_t, knot_v)
    set_speed = np.select([k < 150, k < 250], [20.0, 25.0], default=22.0)
    engaged = (k < 300) | (k >= 350)
    m = ride_metrics(_trace(dt, speed, set_speed=set_speed, engaged=engaged))
    assert m.change_times_s == pytest.approx((0.0, 15.0, 25.0, 35.0))
    assert m.overshoot_mps == pytest.approx(0.9)
    # without the downward undershoot, the largest is the engagement's 20.8 − 20
    speed2 = np.where((t > 25.0) & (t < 30.0), np.maximum(speed, 22.0), speed)
    m2 = ride_metrics(_trace(dt, speed2, set_speed=set_speed, engaged=engaged))
    assert m2.overshoot_mps == pytest.approx(0.8)


def test_overshoot_direction_follows_the_set_speed_change() -> None:
    # The car overshot set 20 to 20.8 when the driver raised the set speed to 20.5 (at 5 s);
    # it then settles down onto 20.5. The change is upward and the car is 0.3 m/s past it,
    # although the car itself has to slow down (the sign of set − speed would say "down").
    # Engaged exactly at set 20, the first manoeuvre has no direction: its rise is not judged.
    dt, n = 0.1, 100
    k = np.arange(n)
    t = k * dt
    set_speed = np.where(k < 50, 20.0, 20.5)
    speed = np.where(
        k < 50, np.minimum(20.0 + 0.8 * t / 5.0, 20.8), np.maximum(20.8 - 0.1 * (t - 5.0), 20.5)
    )
    m = ride_metrics(_trace(dt, speed, set_speed=set_speed))
    assert m.change_times_s == pytest.approx((0.0, 5.0))
    assert m.overshoot_mps == pytest.approx(0.3)


def test_an_excursion_after_the_step_has_settled_is_the_settled_errors_not_an_overshoot() -> None:
    # Set 20 at 0 s from 15.05 m/s: up at 1 m/s², within the band (19.7) at 4.7 s, 20.1 at
    # 5.05 s (the step's own overshoot, 0.1). A hill at 15 s pushes the car to 20.5 (at 17 s): 10 s
    # after the band was reached, so it is the settled error's (0.5), not an overshoot. The
    # overshoot window ends settle_s = 3 s after the band was reached: 20.25 at 7.7 s counts,
    # 20.26 at 7.8 s does not.
    dt, n = 0.1, 250
    t = np.arange(n) * dt
    knots = [(0.0, 15.05), (5.05, 20.1), (6.0, 20.0), (7.69, 20.0), (7.7, 20.25), (7.8, 20.26)]
    knots += [(7.9, 20.0), (15.0, 20.0), (17.0, 20.5), (19.0, 20.0), (25.0, 20.0)]
    knot_t, knot_v = (np.array(c) for c in zip(*knots, strict=True))
    speed = np.interp(t, knot_t, knot_v)
    reference = np.minimum(15.05 + t, 20.0)  # the shaped reference the car followed
    trace = _trace(dt, speed, reference=reference, set_speed=20.0)
    m = ride_metrics(trace)
    assert m.reach_times_s == pytest.approx((4.7,))
    assert m.overshoot_mps == pytest.approx(0.25)
    assert m.settled_max_mps == pytest.approx(0.5)
    assert m.peak_error_mps == pytest.approx(0.5)
    stream = RideAccumulator(dt)
    for k in range(n):
        stream.add(speed[k], reference[k], 20.0, True, 0.0)
    assert stream.metrics().overshoot_mps == m.overshoot_mps


# --- degenerate input and validation ---------------------------------------------------------


def test_never_engaged_gives_nan_figures_and_no_manoeuvres() -> None:
    n = 300
    trace = _trace(
        0.01,
        np.linspace(10.0, 30.0, n),
        reference=np.full(n, np.nan),
        set_speed=25.0,
        engaged=False,
        request=np.linspace(0.0, 50.0, n),
    )
    m = ride_metrics(trace)
    assert m.settled_ticks == 0
    assert m.engaged_s == 0.0
    for name in (
        "settled_max_mps",
        "settled_rms_mps",
        "peak_error_mps",
        "rms_error_mps",
        "accel_05_max_mps2",
        "accel_05_min_mps2",
        "brake_2s_min_mps2",
        "outside_envelope_share",
        "jerk_p99_mps3",
        "jerk_max_mps3",
        "torque_tv_nm_per_s",
        "reach_ratio_worst",
    ):
        assert math.isnan(getattr(m, name)), name
    assert m.change_times_s == m.reach_times_s == m.reach_min_s == ()
    assert m.reach_missed == 0
    assert m.overshoot_mps == 0.0


def _columns(n: int = 5) -> dict[str, Any]:
    return {
        "time_s": np.arange(n) * 0.1,
        "true_speed_mps": np.full(n, 20.0),
        "reference_mps": np.full(n, 20.0),
        "set_speed_mps": np.full(n, 20.0),
        "engaged": np.ones(n, dtype=bool),
        "request_nm": np.zeros(n),
        "tick_s": 0.1,
    }


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("reference_mps", np.full(4, 20.0), r"reference_mps: has 4 samples but time_s has 5"),
        ("true_speed_mps", np.full((5, 1), 20.0), r"true_speed_mps: must be 1-D"),
        ("tick_s", 0.0, r"tick_s: must be finite and > 0"),
        ("tick_s", math.nan, r"tick_s: must be finite and > 0"),
        ("tick_s", "fast", r"tick_s: must be a real number"),
        ("time_s", np.array([0.0, 0.1, 0.2, 0.35, 0.45]), r"time_s: samples must be tick_s"),
        ("true_speed_mps", np.array([20.0, math.nan, 20, 20, 20]), r"true_speed_mps: .*index 1"),
        ("reference_mps", np.array([20.0, 20, math.inf, 20, 20]), r"reference_mps: .*engaged"),
        ("request_nm", np.array([0.0, 0, 0, 0, math.nan]), r"request_nm: must be finite"),
        ("set_speed_mps", np.array([20.0, 20, 20, -math.inf, 20]), r"set_speed_mps: .*NaN"),
        ("engaged", np.array([1, 0, 2, 1, 1]), r"engaged: must be boolean .* index 2"),
        ("set_speed_mps", ["a"] * 5, r"set_speed_mps: must be an array of real numbers"),
    ],
)
def test_trace_validation_names_the_field(field: str, value: object, message: str) -> None:
    columns = _columns()
    columns[field] = value
    with pytest.raises(ValueError, match=message):
        RideTrace(**columns)


def test_trace_accepts_nan_reference_when_disengaged_and_copies_read_only() -> None:
    columns = _columns()
    columns["engaged"] = np.array([1, 1, 0, 1, 1])
    columns["reference_mps"] = np.array([20.0, 20.0, math.nan, 20.0, 20.0])
    speed = columns["true_speed_mps"]
    trace = RideTrace(**columns)
    assert trace.engaged.dtype == np.bool_
    speed[0] = 99.0
    assert trace.true_speed_mps[0] == 20.0
    with pytest.raises(ValueError, match="read-only"):
        trace.true_speed_mps[0] = 1.0
    with pytest.raises(ValueError, match="time_s: need at least 2 samples"):
        RideTrace(**_columns(1))


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("settle_s", -1.0),
        ("accel_max_mps2", 0.0),
        ("decel_max_mps2", math.nan),
        ("envelope_tol_mps2", -0.1),
        ("reach_band_mps", math.inf),
        ("envelope_jerk_mps3", -2.5),
    ],
)
def test_ride_metrics_rejects_bad_parameters(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"^{name}: "):
        ride_metrics(RideTrace(**_columns()), **{name: value})


def test_lines_show_values_with_units() -> None:
    m = ride_metrics(_reach_drive())
    text = "\n".join(m.lines())
    assert len(m.lines()) == 4
    for unit in ("m/s", "m/s²", "m/s³", "N·m/s", "× envelope minimum"):
        assert unit in text
    assert f"worst {12.2 / 5.65:.2f} × envelope minimum" in text
    assert "5 manoeuvres, 2 missed" in text
    assert f"over {m.engaged_s:.1f} s" in text
    assert "n/a" not in text
    never = ride_metrics(_trace(0.1, np.full(10, 20.0), engaged=False))
    assert "n/a m/s" in "\n".join(never.lines())
