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
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Policy = Literal["paper", "chi2"]

__all__ = [
    "FusionResult",
    "candidate_subsets",
    "fuse",
    "max_corrupted",
    "whiten",
]


@dataclass(frozen=True)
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


@lru_cache(maxsize=128)
def candidate_subsets(n: int, m: int) -> BoolArray:
    """All subsets of ``range(n)`` with at least ``n − m`` members, as a read-only bool matrix.

    One row per subset; rows are ordered from the largest subset to the smallest, and
    lexicographically within a size, so that ``argmin`` over the rows resolves exact ties
    in favour of the larger subset (the paper's rule) and deterministically otherwise.
    """
    if n < 1:
        raise ValueError(f"n: need at least one sensor, got {n}")
    if not 0 <= m < n:
        raise ValueError(f"m: must be in [0, {n - 1}] for n={n}, got {m}")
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
    b = candidate_subsets(n, m).astype(np.float64)
    dof = b.sum(axis=1) - 1.0
    # A single sensor (dof 0) fits trivially: its statistic is exactly 0, and its score is
    # defined as 0 (nothing is left to test), avoiding 0/0.
    denom = np.where(dof > 0, 2.0 * dof, 1.0)
    for arr in (b, dof, denom):
        arr.setflags(write=False)
    return b, dof, denom


@lru_cache(maxsize=512)
def _chi2_threshold(dof: int, significance: float) -> float:
    return float(chi2.ppf(1.0 - significance, dof)) if dof > 0 else 0.0


@lru_cache(maxsize=128)
def _chi2_thresholds(n: int, m: int, significance: float) -> FloatArray:
    _, dof, _ = _subset_tables(n, m)
    out = np.array([_chi2_threshold(int(d), significance) for d in dof])
    out.setflags(write=False)
    return out


def _as_vector(name: str, value: npt.ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name}: expected at least one sensor, got an empty array")
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"{name}: must be finite, got NaN/inf at index {bad}")
    return arr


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
    """
    z_arr = _as_vector("z", z)
    n = z_arr.size
    gain_arr = np.broadcast_to(np.asarray(gain, dtype=np.float64), (n,)).astype(np.float64)
    std_arr = np.broadcast_to(np.asarray(std, dtype=np.float64), (n,)).astype(np.float64)
    _as_vector("gain", gain_arr)
    _as_vector("std", std_arr)
    if np.any(std_arr <= 0):
        bad = np.flatnonzero(std_arr <= 0).tolist()
        raise ValueError(f"std: noise standard deviation must be > 0, got {std_arr[bad]} at {bad}")
    return z_arr / std_arr, gain_arr / std_arr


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
        ValueError: if an argument is malformed; the message names it.
    """
    y_arr = _as_vector("y", y)
    c_arr = _as_vector("c", c)
    n = y_arr.size
    if c_arr.size != n:
        raise ValueError(f"c: length {c_arr.size} does not match y's length {n}")
    limit = _max_corrupted(n)
    if max_corrupted is None:
        m = limit
    else:
        m = int(max_corrupted)
        if m != max_corrupted or m < 0:
            raise ValueError(f"max_corrupted: must be a non-negative int, got {max_corrupted!r}")
        if m > limit:
            raise ValueError(
                f"max_corrupted: {n} sensors tolerate at most {limit} corrupted, asked for {m}"
            )
    if policy not in ("paper", "chi2"):
        raise ValueError(f"policy: expected 'paper' or 'chi2', got {policy!r}")
    if policy == "chi2" and not 0.0 < significance < 1.0:
        raise ValueError(f"significance: must be in (0, 1), got {significance}")

    b, dof, denom = _subset_tables(n, m)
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
        passing = stat <= _chi2_thresholds(n, m, float(significance))
        if usable is not None:
            passing &= usable
        if passing.any():
            largest = dof[passing].max()
            eligible = passing & (dof == largest)
            best = int(np.argmin(np.where(eligible, score, np.inf)))

    mask = candidate_subsets(n, m)[best].copy()
    mask.setflags(write=False)
    information = float(info[best])
    return FusionResult(
        estimate=float(sum_cy[best] / information),
        variance=1.0 / information,
        information=information,
        mask=mask,
        statistic=float(stat[best]),
        score=float(score[best]),
        dof=int(dof[best]),
        max_corrupted=m,
    )


# ``fuse`` has a parameter named like the public function; keep a private alias to call.
_max_corrupted = max_corrupted
