"""Proposition 1: the vectorised fusion against a brute-force enumeration, and its statistics."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rpic_can.fusion import (
    MAX_CANDIDATES,
    candidate_count,
    candidate_subsets,
    fuse,
    max_corrupted,
    whiten,
)


def brute_force(y: np.ndarray, c: np.ndarray, m: int) -> tuple[tuple[int, ...], float, float]:
    """Literal Proposition 1: project every admissible subset, keep the best-fitting one."""
    n = y.size
    best: tuple[float, int, tuple[int, ...]] | None = None
    results = {}
    for size in range(n - m, n + 1):
        for subset in itertools.combinations(range(n), size):
            ys, cs = y[list(subset)], c[list(subset)]
            if not np.any(cs):
                continue
            proj = np.eye(size) - np.outer(cs, cs) / (cs @ cs)
            stat = float(np.sum((proj @ ys) ** 2))
            dof = size - 1
            score = (stat - dof) ** 2 / (2 * dof) if dof > 0 else 0.0
            results[subset] = score
            key = (score, -size, subset)
            if best is None or key < (best[0], best[1], best[2]):
                best = (score, -size, subset)
    assert best is not None
    subset = best[2]
    cs, ys = c[list(subset)], y[list(subset)]
    return subset, best[0], float(cs @ ys / (cs @ cs))


@st.composite
def measurement_cases(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, int]:
    n = draw(st.integers(1, 8))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.5, 10.0, n) * rng.choice([-1.0, 1.0], n)
    x = rng.uniform(-50.0, 50.0)
    y = c * x + rng.standard_normal(n)
    m_allowed = max_corrupted(n)
    m = draw(st.integers(0, m_allowed))
    n_bad = draw(st.integers(0, m))
    bad = rng.choice(n, n_bad, replace=False)
    y[bad] += rng.choice([-1.0, 1.0], n_bad) * rng.uniform(3.0, 1e4, n_bad)
    return y, c, m


@settings(max_examples=3000, deadline=None)
@given(measurement_cases())
def test_fusion_equals_brute_force(case: tuple[np.ndarray, np.ndarray, int]) -> None:
    y, c, m = case
    result = fuse(y, c, max_corrupted=m)
    subset, score, estimate = brute_force(y, c, m)
    assert result.score == pytest.approx(score, rel=1e-7, abs=1e-9)
    # The chosen subset must be the brute-force one unless two scores tie to rounding.
    chosen = tuple(np.flatnonzero(result.mask))
    if chosen != subset:
        other = fuse(y[list(chosen)], c[list(chosen)], max_corrupted=0).score
        assert other == pytest.approx(score, rel=1e-7, abs=1e-9)
    else:
        assert result.estimate == pytest.approx(estimate, rel=1e-9, abs=1e-9)


def test_gross_corruption_on_m_sensors_is_excluded() -> None:
    rng = np.random.default_rng(7)
    c = np.array([2.0, 3.0, 4.0, 5.0, 10.0])
    for _ in range(500):
        x = rng.uniform(-20, 20)
        y = c * x + rng.standard_normal(5)
        bad = rng.choice(5, 2, replace=False)
        y[bad] += rng.choice([-1, 1], 2) * rng.uniform(1e3, 1e6, 2)
        result = fuse(y, c)
        assert not result.mask[bad].any()
        assert abs(result.estimate - x) < 6.0 * np.sqrt(result.variance)


def test_a_results_mask_cannot_be_changed_and_leaves_the_next_result_alone() -> None:
    """The mask is a read-only view of the cached candidate table: writing to it is refused,
    so one result can never change another's (or the table every later fusion reads)."""
    y, c = np.array([10.0, 10.1, 9.9, 50.0, 10.0]), np.ones(5)
    first = fuse(y, c, max_corrupted=2)
    with pytest.raises(ValueError, match="read-only"):
        first.mask[0] = not first.mask[0]
    with pytest.raises(ValueError):
        first.mask.setflags(write=True)
    again = fuse(y, c, max_corrupted=2)
    assert again.mask.tolist() == first.mask.tolist()
    assert not first.mask[3]  # the 50 m/s liar


def test_invariant_to_sensor_order() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(3, 9))
        c = rng.uniform(0.5, 5, n)
        y = c * rng.uniform(-10, 10) + rng.standard_normal(n)
        y[0] += 50.0
        perm = rng.permutation(n)
        a, b = fuse(y, c), fuse(y[perm], c[perm])
        assert b.score == pytest.approx(a.score, rel=1e-9, abs=1e-12)
        if np.array_equal(a.mask[perm], b.mask):
            assert b.estimate == pytest.approx(a.estimate, rel=1e-12, abs=1e-12)


def test_estimate_and_variance_are_weighted_least_squares_of_trusted_subset() -> None:
    rng = np.random.default_rng(11)
    gain = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    std = np.array([0.05, 0.05, 0.08, 0.08, 0.3])
    for _ in range(200):
        speed = rng.uniform(0, 40)
        z = gain * speed + std * rng.standard_normal(5)
        z[1] += 3.0
        y, c = whiten(z, gain, std)
        result = fuse(y, c)
        w = (gain**2 / std**2)[result.mask]
        wls = np.sum(w * (z / gain)[result.mask]) / np.sum(w)
        assert result.estimate == pytest.approx(wls, rel=1e-12)
        assert result.variance == pytest.approx(1.0 / np.sum(w), rel=1e-12)
        assert result.information == pytest.approx(np.sum(w), rel=1e-12)


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_clean_full_set_statistic_is_chi_square(n: int) -> None:
    rng = np.random.default_rng(n)
    c = rng.uniform(1, 10, n)
    draws = 20000
    stats = np.array(
        [fuse(c * 3.7 + rng.standard_normal(n), c, max_corrupted=0).statistic for _ in range(draws)]
    )
    dof = n - 1
    assert abs(stats.mean() - dof) < 4 * np.sqrt(2 * dof / draws)
    assert stats.var() == pytest.approx(2 * dof, rel=0.06)


def test_paper_rule_drops_healthy_sensors_chi2_rule_keeps_them() -> None:
    """The paper's own observation, and the point of the chi-square policy."""
    rng = np.random.default_rng(5)
    c = np.array([2.0, 3.0, 4.0, 5.0, 10.0])
    paper_full = chi2_full = 0
    runs = 2000
    for _ in range(runs):
        y = c * 5.0 + rng.standard_normal(5)
        paper_full += fuse(y, c).mask.all()
        chi2_full += fuse(y, c, policy="chi2", significance=0.01).mask.all()
    assert paper_full / runs < 0.5
    assert chi2_full / runs > 0.95


def test_chi2_policy_prefers_largest_passing_subset_and_falls_back_to_paper() -> None:
    c = np.ones(5)
    y = np.array([1.0, 1.2, 0.9, 1.1, 1.0])  # tiny statistic: every subset passes
    assert fuse(y, c, policy="chi2").mask.all()
    # Three wildly different liars beyond M=2: no candidate passes, the paper rule decides.
    y = np.array([0.0, 0.1, 500.0, -900.0, 2000.0])
    paper = fuse(y, c)
    chi = fuse(y, c, policy="chi2")
    assert np.array_equal(paper.mask, chi.mask)
    assert chi.score == paper.score


def test_single_sensor_is_trusted_with_zero_score() -> None:
    result = fuse([6.0], [2.0])
    assert result.mask.tolist() == [True]
    assert result.estimate == 3.0
    assert result.score == 0.0
    assert result.variance == 0.25


def test_max_corrupted_follows_assumption_3() -> None:
    assert [max_corrupted(n) for n in range(1, 9)] == [0, 0, 1, 1, 2, 2, 3, 3]
    with pytest.raises(ValueError, match="n:"):
        max_corrupted(0)


def test_candidate_subsets_sizes_and_order() -> None:
    b = candidate_subsets(5, 2)
    sizes = b.sum(axis=1)
    assert sizes.min() == 3 and sizes[0] == 5
    assert np.all(np.diff(sizes) <= 0)
    assert len(b) == 1 + 5 + 10
    assert not b.flags.writeable


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"y": [1.0, 2.0], "c": [1.0]}, "c"),
        ({"y": [1.0, np.nan, 2.0], "c": [1.0, 1.0, 1.0]}, "y"),
        ({"y": [1.0, 2.0, 3.0], "c": [1.0, np.inf, 1.0]}, "c"),
        ({"y": [1.0, 2.0, 3.0], "c": [0.0, 0.0, 0.0]}, "c"),
        ({"y": [], "c": []}, "y"),
        ({"y": [[1.0, 2.0]], "c": [[1.0, 2.0]]}, "y"),
        ({"y": [1.0, 2.0, 3.0, 4.0], "c": [1.0] * 4, "max_corrupted": 2}, "max_corrupted"),
        ({"y": [1.0, 2.0, 3.0], "c": [1.0] * 3, "max_corrupted": -1}, "max_corrupted"),
        ({"y": [1.0, 2.0, 3.0], "c": [1.0] * 3, "policy": "vote"}, "policy"),
        ({"y": [1.0, 2.0, 3.0], "c": [1.0] * 3, "policy": "chi2", "significance": 0}, "signif"),
    ],
)
def test_bad_input_names_the_argument(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name}"):
        fuse(**kwargs)  # type: ignore[arg-type]


def test_whiten_rejects_bad_std_and_lengths() -> None:
    with pytest.raises(ValueError, match="^std"):
        whiten([1.0, 2.0], 1.0, [0.1, 0.0])
    with pytest.raises(ValueError, match="^std"):
        whiten([1.0, 2.0], 1.0, [0.1, -1.0])
    with pytest.raises(ValueError, match="^z"):
        whiten([1.0, np.nan], 1.0, 0.1)
    with pytest.raises(ValueError, match=r"^gain: shape \(3,\) does not match z's shape \(2,\)"):
        whiten([1.0, 2.0], [1.0, 1.0, 1.0], 0.1)
    with pytest.raises(ValueError, match=r"^std: shape \(1, 2\) does not match z's shape \(2,\)"):
        whiten([1.0, 2.0], 1.0, [[0.1, 0.1]])
    with pytest.raises(ValueError, match="^std: too small"):
        whiten([1e300, 1.0], 1.0, 1e-300)
    with pytest.raises(ValueError, match="^gain"):
        whiten([1.0, 2.0], "1", 0.1)
    y, c = whiten([10.0, 20.0], [1.0, 2.0], [0.5, 2.0])
    assert y.tolist() == [20.0, 10.0] and c.tolist() == [2.0, 1.0]


def test_result_mask_is_read_only() -> None:
    result = fuse([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        result.mask[0] = False


def test_too_many_sensors_are_refused_before_allocating() -> None:
    """30 sensors used to enumerate every subset (about 21 GB); the limit refuses it at once.
    20 sensors (431910 candidates) are refused too, and cheap enough to check on old code."""
    import tracemalloc

    assert candidate_count(17, max_corrupted(17)) == MAX_CANDIDATES
    assert candidate_count(30, 14) == 459312152
    tracemalloc.start()
    try:
        for n in (20, 30):
            with pytest.raises(ValueError, match=rf"^y: {n} sensors .* limit of {MAX_CANDIDATES}"):
                fuse(np.arange(float(n)), np.ones(n))
            with pytest.raises(ValueError, match=rf"^n: {n} sensors .*MAX_CANDIDATES"):
                candidate_subsets(n, max_corrupted(n))
        with pytest.raises(ValueError, match="^n: 1000000000 sensors"):
            candidate_subsets(10**9, 3)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000
    # Many sensors with a small M stay cheap and are allowed, and so is the limit itself.
    assert fuse(np.ones(30), np.ones(30), max_corrupted=1).n_trusted >= 29
    assert fuse(np.ones(17), np.ones(17)).max_corrupted == 8


@pytest.mark.parametrize(
    ("kwargs", "error", "name"),
    [
        ({"max_corrupted": True}, TypeError, "max_corrupted"),
        ({"max_corrupted": np.True_}, TypeError, "max_corrupted"),
        ({"max_corrupted": 1.0}, TypeError, "max_corrupted"),
        ({"max_corrupted": "1"}, TypeError, "max_corrupted"),
        ({"significance": True, "policy": "chi2"}, TypeError, "significance"),
        ({"significance": "0.01", "policy": "chi2"}, TypeError, "significance"),
        ({"significance": 2.0}, ValueError, "significance"),  # checked for "paper" too
        ({"significance": np.nan}, ValueError, "significance"),
        ({"y": ["1", "2", "3"]}, ValueError, "y"),
        ({"y": [1 + 0j, 2.0, 3.0]}, ValueError, "y"),
        ({"y": [True, False, True]}, ValueError, "y"),
        ({"y": [[1.0, 2.0], [3.0]]}, ValueError, "y"),
        ({"y": [1.0, None, 3.0]}, ValueError, "y"),
        ({"c": ["a", "b", "c"]}, ValueError, "c"),
        ({"y": [1e200, 1.0, 1.0]}, ValueError, "y"),  # y² overflows: the statistic was NaN
        ({"c": [1e200, 1.0, 1.0]}, ValueError, "c"),
    ],
)
def test_wrong_types_and_overflowing_values_name_the_argument(
    kwargs: dict[str, object], error: type[Exception], name: str
) -> None:
    args: dict[str, object] = {"y": [1.0, 2.0, 3.0], "c": [1.0, 1.0, 1.0], **kwargs}
    with pytest.raises(error, match=f"^{name}: "):
        fuse(**args)  # type: ignore[arg-type]


def test_candidate_subsets_refuse_non_integers() -> None:
    for n, m in ((True, 0), (5.0, 2), (5, 2.0), (5, False)):
        with pytest.raises(TypeError, match="^[nm]: expected an int"):
            candidate_subsets(n, m)  # type: ignore[arg-type]
    assert candidate_subsets(np.int64(5), np.int64(2)).shape == (16, 5)


def test_integer_and_sequence_inputs_give_the_same_result_as_floats() -> None:
    exact = fuse(np.array([2.0, 4.0, 6.0, 100.0, 8.0]), np.array([1.0, 2.0, 3.0, 4.0, 4.0]))
    for y, c, m in (
        ([2, 4, 6, 100, 8], [1, 2, 3, 4, 4], None),
        (np.array([2, 4, 6, 100, 8]), (1, 2, 3, 4, 4), np.int64(2)),
    ):
        result = fuse(y, c, max_corrupted=m)
        assert result.estimate == exact.estimate and np.array_equal(result.mask, exact.mask)


@pytest.mark.parametrize("policy", ["paper", "chi2"])
def test_the_loop_over_few_sensors_chooses_and_rounds_as_the_subset_matrix(policy: str) -> None:
    """Up to SMALL_N sensors the fusion loops over each subset; beyond, it multiplies the subset
    matrix. On the same inputs both must choose the same subset and give the same numbers up to
    the order of a sum's additions, a few units in the last place (liars, exact ties, zero
    gains, every M)."""
    from rpic_can import fusion as fusion_module

    rng = np.random.default_rng(7)
    checked = 0
    for trial in range(3000):
        n = int(rng.integers(1, fusion_module.SMALL_N + 1))
        m = int(rng.integers(0, max_corrupted(n) + 1))
        y = rng.normal(200.0, 20.0, n)
        c = 1.0 / rng.uniform(0.03, 0.1, n)
        if trial % 4 == 0:
            y[rng.integers(n)] += rng.normal(0.0, 80.0)
        if trial % 7 == 0:
            y[:] = y[0]  # exact ties everywhere
            c[:] = c[0]
        if trial % 5 == 0 and n > 1:
            c[rng.integers(1, n)] = 0.0  # a sensor that carries nothing
        small = fusion_module._best_small(y.tolist(), c.tolist(), m, policy, 0.01)  # type: ignore[arg-type]
        matrix = fusion_module._best_matrix(y, c, m, policy, 0.01)  # type: ignore[arg-type]
        assert small[0] == matrix[0], (trial, n, m, small, matrix)
        assert small[1:] == pytest.approx(matrix[1:5], rel=1e-12, abs=1e-9), (trial, small, matrix)
        assert len(fusion_module._members(n, m)[small[0]]) - 1 == matrix[5]
        checked += 1
    assert checked == 3000
