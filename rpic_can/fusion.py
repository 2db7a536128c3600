"""Resilient sensor fusion (the paper's Proposition 1).

All functions work on *whitened* measurements: sensor ``i`` reports ``y_i = c_i x + v_i + d_i``
with unit-variance noise ``v_i`` and an unknown corruption ``d_i`` that is non-zero on at most
``M`` sensors. :func:`whiten` turns raw speeds with per-sensor noise into that form.

For every candidate subset ``S`` of at least ``N - M`` sensors the fusion computes the
statistic ``t(S) = Σ y_i² − (Σ c_i y_i)² / Σ c_i²`` (the squared norm of the part of ``y_S``
orthogonal to ``c_S``; chi-square with ``|S| − 1`` degrees of freedom when ``S`` is clean) and
its goodness-of-fit score ``(t − (|S| − 1))² / (2 (|S| − 1))``. The paper's rule trusts the
subset with the smallest score (ties go to the larger subset) and estimates
``x̂ = c_Sᵀ y_S / c_Sᵀ c_S`` with variance ``1 / c_Sᵀ c_S``.

Every subset is evaluated at once through a fixed 0/1 subset matrix ``B`` (one row per
candidate), cached per ``(N, M)``: ``B @ [y², c·y, c²]`` gives all sums in one product.
The number of candidates grows exponentially with ``N`` (about ``2^(N−1)`` for the largest
``M``), so the functions refuse more than :data:`MAX_CANDIDATES` of them (with the largest
``M``: up to 17 sensors; the project uses 5) before allocating anything.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Policy = Literal["paper", "chi2"]

#: Most candidate subsets the fusion enumerates (``2**16``: 17 sensors with the largest ``M``;
#: the subset tables then take about 10 MB). More would cost memory and time exponentially.
MAX_CANDIDATES = 65_536

__all__ = [
    "MAX_CANDIDATES",
    "FusionResult",
    "candidate_count",
    "candidate_subsets",
    "fuse",
    "max_corrupted",
    "whiten",
]


@dataclass(frozen=True, slots=True)
class FusionResult:
    """What the fusion decided for one set of measurements.

    Attributes:
        estimate: the state estimate ``x̂`` (in the state's units, e.g. m/s).
        variance: ``1 / information``, the estimate's variance (state units squared).
        information: ``c_Sᵀ c_S`` of the trusted subset (1 / state units squared).
        mask: boolean array of length N, True where the sensor is trusted.
        statistic: ``t(S)`` of the trusted subset (dimensionless).
        score: goodness-of-fit score of the trusted subset (dimensionless).
        dof: degrees of freedom ``|S| − 1`` of the trusted subset's statistic.
        max_corrupted: the ``M`` the candidates were built for.
    """

    estimate: float
    variance: float
    information: float
    mask: BoolArray
    statistic: float
    score: float
    dof: int
    max_corrupted: int

    @property
    def n_trusted(self) -> int:
        """Number of trusted sensors."""
        return int(self.mask.sum())


def max_corrupted(n: int) -> int:
    """Largest number of corrupted sensors the fusion tolerates among ``n`` (Assumption 3).

    ``n/2 − 1`` for even ``n``, ``(n − 1)/2`` for odd ``n``; so at least ``M + 1`` sensors
    are always healthy and a healthy majority of every candidate subset is guaranteed.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise TypeError(f"n: expected an int number of sensors, got {type(n).__name__}")
    if n < 1:
        raise ValueError(f"n: need at least one sensor, got {n}")
    return n // 2 - 1 if n % 2 == 0 else (n - 1) // 2


def _check_count(name: str, value: object) -> int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name}: expected an int, got {value!r} ({type(value).__name__})")
    return int(value)


def candidate_count(n: int, m: int) -> int:
    """Number of subsets of ``n`` sensors with at least ``n − m`` members: ``Σ_{j≤m} C(n, j)``.

    Raises:
        TypeError: if ``n`` or ``m`` is not an int (a bool is refused).
        ValueError: if ``n < 1`` or ``m`` is outside ``[0, n − 1]``.
    """
    n = _check_count("n", n)
    m = _check_count("m", m)
    if n < 1:
        raise ValueError(f"n: need at least one sensor, got {n}")
    if not 0 <= m < n:
        raise ValueError(f"m: must be in [0, {n - 1}] for n={n}, got {m}")
    return sum(math.comb(n, j) for j in range(m + 1))


def _check_enumerable(name: str, n: int, m: int) -> None:
    """Refuse (ValueError naming ``name``) more than :data:`MAX_CANDIDATES` candidates."""
    # Counted term by term so that a huge n does not cost a huge sum before the refusal.
    total, term = 0, 1
    for j in range(m + 1):
        if j:
            term = term * (n - j + 1) // j  # C(n, j)
        total += term
        if total > MAX_CANDIDATES:
            # The exact count is cheap for any n a caller plausibly meant.
            count = f"{candidate_count(n, m)} candidate subsets, more" if n <= 64 else "more"
            raise ValueError(
                f"{name}: {n} sensors with up to {m} corrupted give {count} than the limit of "
                f"{MAX_CANDIDATES} candidate subsets (MAX_CANDIDATES); use fewer sensors or a "
                "smaller max_corrupted"
            )


def candidate_subsets(n: int, m: int) -> BoolArray:
    """All subsets of ``range(n)`` with at least ``n − m`` members, as a read-only bool matrix.

    One row per subset; rows are ordered from the largest subset to the smallest, and
    lexicographically within a size, so that ``argmin`` over the rows resolves exact ties
    in favour of the larger subset (the paper's rule) and deterministically otherwise.

    Raises:
        TypeError: if ``n`` or ``m`` is not an int (a bool is refused).
        ValueError: if ``n < 1``, ``m`` is outside ``[0, n − 1]``, or there would be more than
            :data:`MAX_CANDIDATES` rows (checked before anything is allocated).
    """
    n = _check_count("n", n)
    m = _check_count("m", m)
    if n < 1:
        raise ValueError(f"n: need at least one sensor, got {n}")
    if not 0 <= m < n:
        raise ValueError(f"m: must be in [0, {n - 1}] for n={n}, got {m}")
    _check_enumerable("n", n, m)
    return _candidate_subsets(n, m)


@lru_cache(maxsize=128)
def _candidate_subsets(n: int, m: int) -> BoolArray:
    rows: list[list[bool]] = []
    for size in range(n, n - m - 1, -1):
        for members in itertools.combinations(range(n), size):
            row = [False] * n
            for i in members:
                row[i] = True
            rows.append(row)
    matrix = np.array(rows, dtype=bool)
    matrix.setflags(write=False)
    return matrix


@lru_cache(maxsize=128)
def _subset_tables(n: int, m: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Float subset matrix, degrees of freedom per row, and the score denominators."""
    _check_enumerable("y", n, m)  # (a refusal is not cached: it is raised on every call)
    b = _candidate_subsets(n, m).astype(np.float64)
    dof = b.sum(axis=1) - 1.0
    # A single sensor (dof 0) fits trivially: its statistic is exactly 0, and its score is
    # defined as 0 (nothing is left to test), avoiding 0/0.
    denom = np.where(dof > 0, 2.0 * dof, 1.0)
    for arr in (b, dof, denom):
        arr.setflags(write=False)
    return b, dof, denom


@lru_cache(maxsize=512)
def _chi2_threshold(dof: int, significance: float) -> float:
    """The chi-square quantile a statistic with ``dof`` degrees of freedom exceeds with
    probability ``significance`` (``scipy.stats.chi2.isf``). ``scipy.special`` is imported
    here, on the first call, not with the module: only the ``chi2`` policy needs it, and the
    import is 0.3 s of every process that imports the fusion (the daemon, the simulated car);
    ``scipy.stats`` would add 0.4 s more."""
    from scipy.special import chdtri

    return float(chdtri(dof, significance)) if dof > 0 else 0.0


@lru_cache(maxsize=128)
def _chi2_thresholds(n: int, m: int, significance: float) -> FloatArray:
    _, dof, _ = _subset_tables(n, m)
    out = np.array([_chi2_threshold(int(d), significance) for d in dof])
    out.setflags(write=False)
    return out


def _as_floats(name: str, value: npt.ArrayLike) -> FloatArray:
    """``value`` as a float64 array; ValueError naming ``name`` unless it holds real numbers."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as error:  # e.g. a ragged nested sequence
        raise ValueError(
            f"{name}: expected real numbers, got {type(value).__name__} ({error})"
        ) from None
    if raw.dtype.kind in "iuf":
        return raw.astype(np.float64, copy=False)
    if raw.dtype.kind == "O":  # e.g. Decimal or Fraction objects
        try:
            return raw.astype(np.float64)
        except (TypeError, ValueError):
            pass
    raise ValueError(f"{name}: expected real numbers, got an array of dtype {raw.dtype}")


def _vector_and_peak(name: str, value: npt.ArrayLike) -> tuple[FloatArray, float]:
    """A non-empty, finite 1-D float64 vector and its largest magnitude."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr: FloatArray = value  # the common case, kept cheap: the fusion runs every tick
    else:
        arr = _as_floats(name, value)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name}: expected at least one sensor, got an empty array")
    peak = float(np.abs(arr).max())  # NaN if any is NaN
    if not math.isfinite(peak):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"{name}: must be finite, got NaN/inf at index {bad}")
    return arr, peak


def _sensor_values(name: str, value: npt.ArrayLike | list[float]) -> tuple[list[float], float]:
    """:func:`_vector_and_peak` as a list of floats, cheap for what the loop passes every tick
    (a 1-D float64 array or a list of floats); the same checks and messages."""
    values: list[float]
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1:
        values = value.tolist()
    elif isinstance(value, list) and all(type(v) is float for v in value):
        values = value
    else:
        arr, peak = _vector_and_peak(name, value)
        return arr.tolist(), peak
    if not values:
        raise ValueError(f"{name}: expected at least one sensor, got an empty array")
    if not all(map(math.isfinite, values)):
        bad = [i for i, v in enumerate(values) if not math.isfinite(v)]
        raise ValueError(f"{name}: must be finite, got NaN/inf at index {bad}")
    return values, max(map(abs, values))


def _as_vector(name: str, value: npt.ArrayLike) -> FloatArray:
    return _vector_and_peak(name, value)[0]


def _per_sensor(name: str, value: npt.ArrayLike, n: int) -> FloatArray:
    """A scalar or one value per sensor, as a length-``n`` vector (ValueError naming shapes)."""
    arr = _as_floats(name, value)
    if arr.shape not in ((), (1,), (n,)):
        raise ValueError(
            f"{name}: shape {arr.shape} does not match z's shape ({n},); expected a scalar "
            "or one value per sensor"
        )
    return _as_vector(name, np.broadcast_to(arr, (n,)).astype(np.float64))


def whiten(
    z: npt.ArrayLike, gain: npt.ArrayLike, std: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Pre-whiten raw readings ``z_i = g_i x + n_i`` with noise standard deviations ``std_i``.

    Args:
        z: raw readings, one per sensor (e.g. m/s).
        gain: ``g_i``, the reading per unit of state (dimensionless for speed sensors);
            a scalar applies to every sensor.
        std: noise standard deviation of each reading, in the readings' units (> 0);
            a scalar applies to every sensor.

    Returns:
        ``(y, c)`` with ``y_i = z_i / std_i`` and ``c_i = g_i / std_i`` (unit noise).

    Raises:
        ValueError: naming the argument: not real numbers, NaN/inf, ``z`` not a non-empty 1-D
            array, ``gain``/``std`` neither a scalar nor of ``z``'s shape, ``std <= 0``, or
            ``std`` so small that a quotient overflows.
    """
    z_arr = _as_vector("z", z)
    n = z_arr.size
    gain_arr = _per_sensor("gain", gain, n)
    std_arr = _per_sensor("std", std, n)
    if np.any(std_arr <= 0):
        bad = np.flatnonzero(std_arr <= 0).tolist()
        raise ValueError(f"std: noise standard deviation must be > 0, got {std_arr[bad]} at {bad}")
    with np.errstate(over="ignore"):
        y, c = z_arr / std_arr, gain_arr / std_arr
    if not (np.isfinite(y).all() and np.isfinite(c).all()):
        bad = np.flatnonzero(~(np.isfinite(y) & np.isfinite(c))).tolist()
        raise ValueError(f"std: too small at index {bad}, z/std or gain/std overflows float64")
    return y, c


def fuse(
    y: npt.ArrayLike,
    c: npt.ArrayLike,
    max_corrupted: int | None = None,
    policy: Policy = "paper",
    significance: float = 0.01,
) -> FusionResult:
    """Choose the sensors to trust and estimate the state from them (Proposition 1).

    Args:
        y: whitened measurements, one per sensor (length N ≥ 1).
        c: whitened gains ``c_i`` (same length; not all zero).
        max_corrupted: ``M``, the number of sensors that may lie. ``None`` takes the largest
            the paper allows (:func:`max_corrupted`); a smaller value is allowed.
        policy: ``"paper"`` — the subset whose statistic best fits its chi-square law;
            ``"chi2"`` — the largest subset whose statistic passes a chi-square test at
            ``significance`` (ties broken by score), falling back to the paper rule when
            none passes.
        significance: false-rejection probability of the ``"chi2"`` test, in (0, 1).

    Returns:
        The :class:`FusionResult` for the trusted subset.

    Raises:
        TypeError: if ``max_corrupted`` is neither None nor an int (a bool is refused), or
            ``significance`` is not a real number.
        ValueError: if an argument is malformed (the message names it): ``y``/``c`` not real,
            finite, non-empty 1-D arrays of one length, all gains zero, values so large that
            their sums of squares would overflow, ``max_corrupted`` outside
            ``[0, max_corrupted(N)]``, more than :data:`MAX_CANDIDATES` candidate subsets, an
            unknown ``policy`` or ``significance`` outside (0, 1).
    """
    y_list, y_peak = _sensor_values("y", y)
    c_list, c_peak = _sensor_values("c", c)
    n = len(y_list)
    if len(c_list) != n:
        raise ValueError(f"c: length {len(c_list)} does not match y's length {n}")
    # Every sum below is at most n·peak² (and (Σ c y)² at most n²·y_peak²·c_peak²): keep them
    # finite, or the statistic silently turns into NaN or 0.
    y_bound, c_bound = n * y_peak * y_peak, n * c_peak * c_peak
    if not math.isfinite(y_bound * c_bound):
        name = "y" if not math.isfinite(y_bound) or y_peak >= c_peak else "c"
        raise ValueError(
            f"{name}: values too large, the sums of squares would overflow float64 "
            f"(max |y| {y_peak:.3g}, max |c| {c_peak:.3g}, {n} sensors)"
        )
    limit = _max_corrupted(n)
    if max_corrupted is None:
        m = limit
    else:
        if isinstance(max_corrupted, bool | np.bool_) or not isinstance(
            max_corrupted, int | np.integer
        ):
            raise TypeError(
                "max_corrupted: expected None or an int number of sensors, got "
                f"{max_corrupted!r} ({type(max_corrupted).__name__})"
            )
        m = int(max_corrupted)
        if m < 0:
            raise ValueError(f"max_corrupted: must be a non-negative int, got {m}")
        if m > limit:
            raise ValueError(
                f"max_corrupted: {n} sensors tolerate at most {limit} corrupted, asked for {m}"
            )
    if policy not in ("paper", "chi2"):
        raise ValueError(f"policy: expected 'paper' or 'chi2', got {policy!r}")
    if isinstance(significance, bool | np.bool_) or not isinstance(
        significance, int | float | np.integer | np.floating
    ):
        raise TypeError(
            f"significance: expected a number, got {significance!r} ({type(significance).__name__})"
        )
    if not 0.0 < significance < 1.0:
        raise ValueError(f"significance: must be in (0, 1), got {significance}")

    if n <= SMALL_N:
        best, stat_best, score_best, sum_cy_best, information = _best_small(
            y_list, c_list, m, policy, float(significance)
        )
        dof_best = _members(n, m)[best].__len__() - 1
    else:
        best, stat_best, score_best, sum_cy_best, information, dof_best = _best_matrix(
            np.array(y_list), np.array(c_list), m, policy, float(significance)
        )
    mask = _candidate_subsets(n, m)[best]  # a view of the cached matrix: read-only too
    return FusionResult(
        estimate=sum_cy_best / information,
        variance=1.0 / information,
        information=information,
        mask=mask,
        statistic=stat_best,
        score=score_best,
        dof=dof_best,
        max_corrupted=m,
    )


#: Up to this many sensors the candidates are scored by a plain loop over each subset's members
#: (the project's five: 16 candidates, a third of the matrix form's cost on a 100 Hz tick); more
#: go through the subset matrix. They differ only in the order a subset's terms are added (the
#: loop adds in sensor order; the matrix product as BLAS does), a few units in the last place,
#: and choose the same subset (tests/test_fusion.py compares them).
SMALL_N = 8


@lru_cache(maxsize=128)
def _members(n: int, m: int) -> tuple[tuple[int, ...], ...]:
    """The sensors of each candidate subset, in :func:`candidate_subsets`' row order."""
    _check_enumerable("y", n, m)
    return tuple(tuple(int(i) for i in np.flatnonzero(row)) for row in _candidate_subsets(n, m))


def _best_small(
    y: list[float], c: list[float], m: int, policy: Policy, significance: float
) -> tuple[int, float, float, float, float]:
    """(row, statistic, score, Σ c·y, information) of the trusted candidate, by a loop."""
    y2 = [v * v for v in y]
    cy = [a * b for a, b in zip(c, y, strict=True)]
    c2 = [v * v for v in c]
    members = _members(len(y), m)
    if c2 and sum(c2[i] for i in members[0]) <= 0.0:  # row 0 is the full set
        raise ValueError("c: all gains are zero, the measurements carry no information")
    thresholds = _chi2_thresholds(len(y), m, significance) if policy == "chi2" else None
    rows: list[tuple[float, float, float, float]] = []
    best, best_score = 0, math.inf
    passing_best, passing_size, passing_score = -1, -1, math.inf
    for row, subset in enumerate(members):
        s_y2 = s_cy = info = 0.0
        for i in subset:
            s_y2 += y2[i]
            s_cy += cy[i]
            info += c2[i]
        dof = len(subset) - 1
        if info > 0.0:
            stat = s_y2 - s_cy * s_cy / info
            if stat < 0.0:  # rounding; it is a squared norm
                stat = 0.0
            gap = stat - dof
            score = gap * gap / (2.0 * dof if dof > 0 else 1.0)
        else:  # only zero-gain sensors: it cannot estimate anything
            stat = s_y2 - s_cy * s_cy
            if stat < 0.0:
                stat = 0.0
            score = math.inf
        rows.append((stat, score, s_cy, info))
        if score < best_score:
            best, best_score = row, score
        if (
            thresholds is not None
            and info > 0.0
            and stat <= thresholds[row]
            and (dof > passing_size or (dof == passing_size and score < passing_score))
        ):
            passing_best, passing_size, passing_score = row, dof, score
    if passing_best >= 0:
        best = passing_best
    stat, score, s_cy, info = rows[best]
    return best, stat, score, s_cy, info


def _best_matrix(
    y_arr: FloatArray, c_arr: FloatArray, m: int, policy: Policy, significance: float
) -> tuple[int, float, float, float, float, int]:
    """(row, statistic, score, Σ c·y, information, dof) of the trusted candidate, all
    candidates at once through the subset matrix."""
    n = y_arr.size
    b, dof, denom = _subset_tables(n, m)  # refuses more than MAX_CANDIDATES, naming y
    terms = np.empty((n, 3))
    np.multiply(y_arr, y_arr, out=terms[:, 0])
    np.multiply(c_arr, y_arr, out=terms[:, 1])
    np.multiply(c_arr, c_arr, out=terms[:, 2])
    sums = b @ terms
    sum_y2, sum_cy, info = sums[:, 0], sums[:, 1], sums[:, 2]
    if info[0] <= 0.0:  # row 0 is the full set
        raise ValueError("c: all gains are zero, the measurements carry no information")
    # Rounding can push a statistic a hair below zero; it is a squared norm.
    if info.min() > 0.0:
        usable = None
        stat = np.maximum(sum_y2 - sum_cy * sum_cy / info, 0.0)
        score = (stat - dof) ** 2 / denom
    else:  # some candidate holds only zero-gain sensors: it cannot estimate anything
        usable = info > 0.0
        stat = np.maximum(sum_y2 - sum_cy * sum_cy / np.where(usable, info, 1.0), 0.0)
        score = np.where(usable, (stat - dof) ** 2 / denom, np.inf)

    best = int(np.argmin(score))
    if policy == "chi2":
        passing = stat <= _chi2_thresholds(n, m, significance)
        if usable is not None:
            passing &= usable
        if passing.any():
            largest = dof[passing].max()
            eligible = passing & (dof == largest)
            best = int(np.argmin(np.where(eligible, score, np.inf)))
    return (
        best,
        float(stat[best]),
        float(score[best]),
        float(sum_cy[best]),
        float(info[best]),
        int(dof[best]),
    )


# ``fuse`` has a parameter named like the public function; keep a private alias to call.
_max_corrupted = max_corrupted
