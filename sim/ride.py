"""Ride quality of one cruise-control drive, judged the way a vehicle team would.

Pure numerics (numpy only, no I/O, no clock). A :class:`RideTrace` holds one drive sampled
every ``tick_s`` seconds; :func:`ride_metrics` turns it into a :class:`RideMetrics`.

Definitions (``k`` is a tick index, ``dt = tick_s``, ``v`` the true speed):

* **Events and tracking** are :mod:`sim.metrics`'s (one definition for every judge): an
  *engagement* is a rising edge of ``engaged``, a *set-speed change* a tick whose set speed
  differs from the previous one's (NaN-aware); ``e = |v − reference|``; *settled* ticks are
  engaged ticks at least ``settle_s`` (whole ticks) after the latest event;
  ``peak_error``/``rms_error`` use every engaged tick.
* **Acceleration.** ``a[k] = (v[k] − v[k−1]) / dt`` (``a[0]`` is NaN). A trailing mean over
  ``W`` seconds at tick ``k`` uses ``n = max(1, round(W / dt))`` ticks:
  ``(v[k] − v[k−n]) / (n dt)``; it is only used where every speed sample it rests on,
  ``v[k−n] … v[k]``, is engaged. 0.5 s means give ``accel_05_max/min`` and the envelope
  share; 2 s means give ``brake_2s_min`` (ISO 15622 judges braking as a 2 s average).
* **Jerk.** ``(m[k] − m[k−1]) / dt`` with ``m`` the trailing 0.1 s mean acceleration, kept
  where ``v[k−n−1] … v[k]`` are all engaged; ``jerk_p99`` is numpy's linear-interpolation
  99th percentile of its magnitude.
* **Torque activity.** ``Σ |request[k] − request[k−1]|`` over pairs of consecutive engaged
  ticks, divided by the engaged time.
* **Reach.** Every engagement, and every set-speed change on an engaged tick, with a finite
  set speed ``s`` starts a *manoeuvre* that lasts until the next engagement or set-speed
  change, the first disengaged tick or the end of the trace. Its reach time is the time from
  its start until ``|v − s| ≤ reach_band`` first holds (NaN if never within the manoeuvre);
  its minimum is :func:`min_reach_time_s` from the speed at its start. Its overshoot is the
  largest ``σ (v − s)`` from its start until ``settle_s`` (whole ticks, as the settled rule)
  after it first comes within the reach band, or to its end when it never does; ``σ`` is the
  sign of the change (of the set speed for a change from a finite set speed, else of ``s − v``
  at the start). Later in the manoeuvre every engaged tick is a settled one, so an excursion
  past the set speed there (a hill's, a load's) is judged by the settled error, not twice.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from sim.metrics import settle_ticks, tracking_errors, tracking_events

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

__all__ = ["RideMetrics", "RideTrace", "acceleration_mps2", "min_reach_time_s", "ride_metrics"]

_ACCEL_WINDOW_S = 0.5
_BRAKE_WINDOW_S = 2.0
_JERK_WINDOW_S = 0.1
_JERK_PERCENTILE = 99.0
# Allowed mismatch between the spacing of ``time_s`` and ``tick_s``, as a share of ``tick_s``.
_TICK_RTOL = 1e-3
_FLOAT_FIELDS = ("time_s", "true_speed_mps", "reference_mps", "set_speed_mps", "request_nm")


def _as_float_array(name: str, value: npt.ArrayLike) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be an array of real numbers ({exc})") from exc
    if arr.ndim != 1:
        raise ValueError(f"{name}: must be 1-D, got shape {arr.shape}")
    return arr


def _as_bool_array(name: str, value: npt.ArrayLike) -> BoolArray:
    raw = np.asarray(value)
    if raw.ndim != 1:
        raise ValueError(f"{name}: must be 1-D, got shape {raw.shape}")
    if raw.dtype != np.bool_:
        try:
            numeric = raw.astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: must be boolean (or 0/1), got dtype {raw.dtype}") from exc
        bad = ~np.isin(numeric, (0.0, 1.0))
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{name}: must be boolean (or 0/1), got {raw[first]!r} at index {first}"
            )
    return np.array(raw, dtype=np.bool_, copy=True)


def _check_tick(value: object) -> float:
    try:
        tick = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"tick_s: must be a real number, got {value!r}") from exc
    if not (math.isfinite(tick) and tick > 0.0):
        raise ValueError(f"tick_s: must be finite and > 0 s, got {value!r}")
    return tick


def _first_bad(mask: BoolArray) -> int:
    return int(np.flatnonzero(mask)[0])


@dataclass(frozen=True, eq=False)
class RideTrace:
    """One drive, every array one value per tick (arrays are copied and made read-only).

    Attributes:
        time_s: sample times, s; strictly increasing, spaced ``tick_s`` apart.
        true_speed_mps: ground-truth vehicle speed, m/s (finite).
        reference_mps: the shaped reference the controller followed, m/s (finite where
            engaged; anything, NaN included, elsewhere).
        set_speed_mps: the driver's set speed, m/s; NaN when there is none.
        engaged: True while cruise control is engaged (bool, or 0/1).
        request_nm: torque request sent, N·m (finite; 0 when inactive).
        tick_s: sampling period, s (finite, > 0).
    """

    time_s: FloatArray
    true_speed_mps: FloatArray
    reference_mps: FloatArray
    set_speed_mps: FloatArray
    engaged: BoolArray
    request_nm: FloatArray
    tick_s: float

    def __post_init__(self) -> None:
        tick = _check_tick(self.tick_s)
        object.__setattr__(self, "tick_s", tick)
        arrays: dict[str, FloatArray | BoolArray] = {
            name: _as_float_array(name, getattr(self, name)) for name in _FLOAT_FIELDS
        }
        arrays["engaged"] = _as_bool_array("engaged", self.engaged)
        n = arrays["time_s"].size
        for name, arr in arrays.items():
            if arr.size != n:
                raise ValueError(
                    f"{name}: has {arr.size} samples but time_s has {n}; all arrays must match"
                )
        if n < 2:
            raise ValueError(f"time_s: need at least 2 samples to differentiate speed, got {n}")
        engaged = arrays["engaged"]
        for name, where in (
            ("time_s", None),
            ("true_speed_mps", None),
            ("request_nm", None),
            ("reference_mps", engaged),
        ):
            bad = ~np.isfinite(arrays[name])
            if where is not None:
                bad &= where
            if bad.any():
                i = _first_bad(bad)
                scope = " on engaged ticks" if where is not None else ""
                raise ValueError(
                    f"{name}: must be finite{scope}, got {arrays[name][i]} at index {i}"
                )
        inf = np.isinf(arrays["set_speed_mps"])
        if inf.any():
            i = _first_bad(inf)
            raise ValueError(
                f"set_speed_mps: must be finite or NaN (no set speed), got "
                f"{arrays['set_speed_mps'][i]} at index {i}"
            )
        spacing = np.diff(arrays["time_s"])
        off = np.abs(spacing - tick) > _TICK_RTOL * tick
        if off.any():
            i = _first_bad(off)
            raise ValueError(
                f"time_s: samples must be tick_s = {tick} s apart, got {spacing[i]} s "
                f"between index {i} and {i + 1}"
            )
        for name, arr in arrays.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_columns(
        cls,
        *,
        tick_s: float,
        true_speed_mps: npt.ArrayLike,
        reference_mps: npt.ArrayLike,
        set_speed_mps: npt.ArrayLike,
        engaged: npt.ArrayLike,
        request_nm: npt.ArrayLike | None = None,
        t0_s: float = 0.0,
    ) -> RideTrace:
        """A trace with ``time_s = t0_s + k·tick_s`` (s) and, by default, zero requests (N·m)."""
        tick = _check_tick(tick_s)
        speed = _as_float_array("true_speed_mps", true_speed_mps)
        if not math.isfinite(t0_s):
            raise ValueError(f"t0_s: must be finite, got {t0_s}")
        request = np.zeros(speed.size) if request_nm is None else request_nm
        return cls(
            time_s=t0_s + np.arange(speed.size, dtype=np.float64) * tick,
            true_speed_mps=speed,
            reference_mps=np.asarray(reference_mps, dtype=np.float64),
            set_speed_mps=np.asarray(set_speed_mps, dtype=np.float64),
            engaged=np.asarray(engaged),
            request_nm=np.asarray(request, dtype=np.float64),
            tick_s=tick_s,
        )

    @property
    def n_ticks(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)


def _fmt(value: float, unit: str, spec: str = ".2f") -> str:
    return f"{value:{spec}} {unit}" if math.isfinite(value) else f"n/a {unit}"


@dataclass(frozen=True)
class RideMetrics:
    """Ride-quality figures of one drive (definitions: see the module docstring).

    Attributes:
        settled_max_mps, settled_rms_mps: max / RMS of |true − reference| over settled ticks,
            m/s (NaN when none).
        settled_ticks: number of settled ticks.
        peak_error_mps, rms_error_mps: the same over every engaged tick, m/s (NaN when none).
        engaged_s: engaged time, s (engaged ticks × tick_s).
        accel_05_max_mps2, accel_05_min_mps2: extremes of the trailing 0.5 s mean
            acceleration over fully engaged windows, m/s² (NaN when none).
        brake_2s_min_mps2: minimum of the trailing 2 s mean acceleration, m/s² (NaN if none).
        outside_envelope_share: share of the fully engaged 0.5 s windows whose mean is above
            ``accel_max + tol`` or below ``−decel_max − tol`` (0…1; NaN when none).
        jerk_p99_mps3, jerk_max_mps3: 99th percentile / maximum of |jerk|, m/s³ (NaN if none).
        torque_tv_nm_per_s: total variation of the torque request per engaged second, N·m/s
            (NaN when never engaged).
        change_times_s: start time of each manoeuvre (engagement or set-speed change), s.
        reach_times_s: per manoeuvre, time until within the reach band, s (NaN: never).
        reach_min_s: per manoeuvre, the envelope-limited minimum of that time, s.
        reach_ratio_worst: max of reach / minimum over manoeuvres with a finite reach time and
            a minimum > 0 (NaN when none).
        reach_missed: manoeuvres that never came within the band.
        overshoot_mps: largest excursion past the set speed in the direction of the change,
            until ``settle_s`` after the manoeuvre reached the band, m/s (0 when none).
    """

    settled_max_mps: float
    settled_rms_mps: float
    settled_ticks: int
    peak_error_mps: float
    rms_error_mps: float
    engaged_s: float
    accel_05_max_mps2: float
    accel_05_min_mps2: float
    brake_2s_min_mps2: float
    outside_envelope_share: float
    jerk_p99_mps3: float
    jerk_max_mps3: float
    torque_tv_nm_per_s: float
    change_times_s: tuple[float, ...]
    reach_times_s: tuple[float, ...]
    reach_min_s: tuple[float, ...]
    reach_ratio_worst: float
    reach_missed: int
    overshoot_mps: float

    def as_dict(self) -> dict[str, object]:
        """The metrics as a plain dict (for JSON; tuples stay tuples)."""
        return asdict(self)

    def lines(self) -> list[str]:
        """A few human-readable lines, units shown, for CLI printing."""
        share = self.outside_envelope_share
        share_txt = f"{100.0 * share:.1f} %" if math.isfinite(share) else "n/a %"
        return [
            f"tracking: settled max {_fmt(self.settled_max_mps, 'm/s')}, "
            f"rms {_fmt(self.settled_rms_mps, 'm/s')} ({self.settled_ticks} ticks); "
            f"all engaged peak {_fmt(self.peak_error_mps, 'm/s')}, "
            f"rms {_fmt(self.rms_error_mps, 'm/s')} over {self.engaged_s:.1f} s",
            f"accel: 0.5 s mean {_fmt(self.accel_05_min_mps2, 'm/s²', '+.2f')} … "
            f"{_fmt(self.accel_05_max_mps2, 'm/s²', '+.2f')}, "
            f"2 s braking min {_fmt(self.brake_2s_min_mps2, 'm/s²', '+.2f')}, "
            f"outside envelope {share_txt}",
            f"jerk: p99 {_fmt(self.jerk_p99_mps3, 'm/s³')}, "
            f"max {_fmt(self.jerk_max_mps3, 'm/s³')}; "
            f"torque activity {_fmt(self.torque_tv_nm_per_s, 'N·m/s', '.1f')}",
            f"reach: {len(self.reach_times_s)} manoeuvres, {self.reach_missed} missed, "
            f"worst {_fmt(self.reach_ratio_worst, '× envelope minimum')}, "
            f"overshoot {_fmt(self.overshoot_mps, 'm/s')}",
        ]


def acceleration_mps2(trace: RideTrace) -> FloatArray:
    """Per-tick acceleration of the true speed, m/s²: ``(v[k] − v[k−1]) / tick_s``; [0] is NaN."""
    accel = np.full(trace.n_ticks, np.nan)
    accel[1:] = np.diff(trace.true_speed_mps) / trace.tick_s
    return accel


def min_reach_time_s(
    start_mps: float,
    target_mps: float,
    *,
    accel_max_mps2: float = 2.0,
    decel_max_mps2: float = 3.5,
    jerk_max_mps3: float = 2.5,
    band_mps: float = 0.3,
) -> float:
    """Envelope-limited minimum time, s, to bring the speed within ``band_mps`` of the target.

    The fastest profile whose acceleration starts and ends at zero, never exceeds
    ``accel_max_mps2`` (``decel_max_mps2`` when slowing) in magnitude and changes at most
    ``jerk_max_mps3``, and that changes the speed by ``D = |target − start| − band``
    (arriving at the edge of the band with zero acceleration). With ``a`` the limit and
    ``j`` the jerk: ``D/a + a/j`` when ``D ≥ a²/j`` (trapezoidal acceleration), else
    ``2·sqrt(D/j)`` (triangular, peak ``sqrt(D j)``); 0 when ``D ≤ 0``.
    """
    for name, value in (
        ("start_mps", start_mps),
        ("target_mps", target_mps),
    ):
        if not math.isfinite(value):
            raise ValueError(f"{name}: must be finite, got {value}")
    for name, value in (
        ("accel_max_mps2", accel_max_mps2),
        ("decel_max_mps2", decel_max_mps2),
        ("jerk_max_mps3", jerk_max_mps3),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name}: must be finite and > 0, got {value}")
    if not (math.isfinite(band_mps) and band_mps >= 0.0):
        raise ValueError(f"band_mps: must be finite and >= 0 m/s, got {band_mps}")
    dv = target_mps - start_mps
    need = abs(dv) - band_mps
    if need <= 0.0:
        return 0.0
    a = accel_max_mps2 if dv > 0.0 else decel_max_mps2
    j = jerk_max_mps3
    if need >= a * a / j:
        return need / a + a / j
    return 2.0 * math.sqrt(need / j)


def _window_ticks(window_s: float, tick_s: float) -> int:
    return max(1, round(window_s / tick_s))


def _all_engaged(engaged: BoolArray, span: int) -> BoolArray:
    """True at ``k`` when ``engaged[k−span … k]`` (span + 1 samples) are all True."""
    n = engaged.size
    counts = np.concatenate(([0], np.cumsum(engaged, dtype=np.int64)))
    ok = np.zeros(n, dtype=bool)
    if span < n:
        k = np.arange(span, n)
        ok[span:] = (counts[k + 1] - counts[k - span]) == span + 1
    return ok


def _trailing_mean_accel(speed: FloatArray, n: int, tick_s: float) -> FloatArray:
    """``(v[k] − v[k−n]) / (n tick_s)``, NaN for ``k < n``, m/s²."""
    mean = np.full(speed.size, np.nan)
    if n < speed.size:
        mean[n:] = (speed[n:] - speed[:-n]) / (n * tick_s)
    return mean


def _max(values: FloatArray) -> float:
    return float(np.max(values)) if values.size else math.nan


def _min(values: FloatArray) -> float:
    return float(np.min(values)) if values.size else math.nan


def _check_params(**params: float) -> None:
    positive = ("accel_max_mps2", "decel_max_mps2", "envelope_jerk_mps3")
    for name, value in params.items():
        if not math.isfinite(value):
            raise ValueError(f"{name}: must be finite, got {value}")
        if name in positive and value <= 0.0:
            raise ValueError(f"{name}: must be > 0, got {value}")
        if name not in positive and value < 0.0:
            raise ValueError(f"{name}: must be >= 0, got {value}")


def ride_metrics(
    trace: RideTrace,
    *,
    settle_s: float = 3.0,
    accel_max_mps2: float = 2.0,
    decel_max_mps2: float = 3.5,
    envelope_tol_mps2: float = 0.1,
    reach_band_mps: float = 0.3,
    envelope_jerk_mps3: float = 2.5,
) -> RideMetrics:
    """Judge one drive (definitions: see the module docstring).

    Args:
        trace: the drive.
        settle_s: time after an engagement or set-speed change before a tick counts as
            settled, s (≥ 0).
        accel_max_mps2, decel_max_mps2: the comfort envelope, m/s² (> 0; decel as magnitude).
        envelope_tol_mps2: slack before a 0.5 s mean counts as outside the envelope, m/s².
        reach_band_mps: how close to the set speed counts as reached, m/s (≥ 0).
        envelope_jerk_mps3: jerk limit of the minimum-time reference profile, m/s³ (> 0).
    """
    _check_params(
        settle_s=settle_s,
        accel_max_mps2=accel_max_mps2,
        decel_max_mps2=decel_max_mps2,
        envelope_tol_mps2=envelope_tol_mps2,
        reach_band_mps=reach_band_mps,
        envelope_jerk_mps3=envelope_jerk_mps3,
    )
    dt = trace.tick_s
    n = trace.n_ticks
    v = trace.true_speed_mps
    eng = trace.engaged
    set_speed = trace.set_speed_mps

    # Events (engagements, set-speed changes) and the tracking error: sim.metrics's rule.
    rising, changed = tracking_events(eng, set_speed)
    event = rising | changed
    tracking = tracking_errors(v, trace.reference_mps, eng, set_speed, dt, settle_s)
    engaged_s = float(np.count_nonzero(eng)) * dt

    # Acceleration over trailing windows whose samples are all engaged.
    n05 = _window_ticks(_ACCEL_WINDOW_S, dt)
    mean05 = _trailing_mean_accel(v, n05, dt)[_all_engaged(eng, n05)]
    n2 = _window_ticks(_BRAKE_WINDOW_S, dt)
    mean2 = _trailing_mean_accel(v, n2, dt)[_all_engaged(eng, n2)]
    outside = (mean05 > accel_max_mps2 + envelope_tol_mps2) | (
        mean05 < -decel_max_mps2 - envelope_tol_mps2
    )
    outside_share = float(np.mean(outside)) if mean05.size else math.nan

    # Jerk: the 0.1 s mean acceleration differentiated per tick.
    n01 = _window_ticks(_JERK_WINDOW_S, dt)
    mean01 = _trailing_mean_accel(v, n01, dt)
    jerk = np.full(n, np.nan)
    jerk[1:] = np.diff(mean01) / dt
    abs_jerk = np.abs(jerk[_all_engaged(eng, n01 + 1)])
    jerk_p99 = float(np.percentile(abs_jerk, _JERK_PERCENTILE)) if abs_jerk.size else math.nan

    # Torque-request activity.
    both = eng[1:] & eng[:-1]
    tv = float(np.sum(np.abs(np.diff(trace.request_nm))[both]))
    torque_tv = tv / engaged_s if engaged_s > 0.0 else math.nan

    # Manoeuvres: reach time, its envelope minimum, overshoot.
    boundaries = np.flatnonzero(event)
    disengaged = np.flatnonzero(~eng)
    starts = np.flatnonzero(rising | (changed & eng))
    change_times: list[float] = []
    reach: list[float] = []
    reach_min: list[float] = []
    overshoot = 0.0
    settle_n = settle_ticks(dt, settle_s)
    for k in (int(s) for s in starts):
        target = float(set_speed[k])
        if math.isnan(target):
            continue
        nxt = boundaries[np.searchsorted(boundaries, k, side="right") :]
        off = disengaged[np.searchsorted(disengaged, k, side="right") :]
        end = min(int(nxt[0]) if nxt.size else n, int(off[0]) if off.size else n)
        seg = v[k:end]
        inside = np.flatnonzero(np.abs(seg - target) <= reach_band_mps)
        change_times.append(float(trace.time_s[k]))
        reach.append(
            float(trace.time_s[k + inside[0]] - trace.time_s[k]) if inside.size else math.nan
        )
        reach_min.append(
            min_reach_time_s(
                float(v[k]),
                target,
                accel_max_mps2=accel_max_mps2,
                decel_max_mps2=decel_max_mps2,
                jerk_max_mps3=envelope_jerk_mps3,
                band_mps=reach_band_mps,
            )
        )
        previous = float(set_speed[k - 1]) if k > 0 else math.nan
        if not rising[k] and math.isfinite(previous):
            direction = np.sign(target - previous)
        else:
            direction = np.sign(target - float(v[k]))
        if direction != 0.0:
            judged = seg[: int(inside[0]) + settle_n + 1] if inside.size else seg
            overshoot = max(overshoot, float(np.max(direction * (judged - target))))
    ratios = [r / m for r, m in zip(reach, reach_min, strict=True) if math.isfinite(r) and m > 0.0]

    return RideMetrics(
        settled_max_mps=tracking.settled_max_mps,
        settled_rms_mps=tracking.settled_rms_mps,
        settled_ticks=tracking.settled_ticks,
        peak_error_mps=tracking.peak_mps,
        rms_error_mps=tracking.rms_mps,
        engaged_s=engaged_s,
        accel_05_max_mps2=_max(mean05),
        accel_05_min_mps2=_min(mean05),
        brake_2s_min_mps2=_min(mean2),
        outside_envelope_share=outside_share,
        jerk_p99_mps3=jerk_p99,
        jerk_max_mps3=_max(abs_jerk),
        torque_tv_nm_per_s=torque_tv,
        change_times_s=tuple(change_times),
        reach_times_s=tuple(reach),
        reach_min_s=tuple(reach_min),
        reach_ratio_worst=max(ratios) if ratios else math.nan,
        reach_missed=sum(1 for r in reach if math.isnan(r)),
        overshoot_mps=overshoot,
    )
