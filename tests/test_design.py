"""Proposition 3 and Corollary 2: the α bound, its boundary and its validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rpic_can.design import alpha_bound, controller_exists, design_alpha


def test_reproduces_the_papers_numbers() -> None:
    info_51 = float(np.sum(np.array([2.0, 3.0, 4.0, 5.0, 10.0]) ** 2))
    info_52 = float(np.sum(np.array([2.0, 3.0, 4.0]) ** 2))
    assert alpha_bound(0.1, 1.0, 0.01, info_51) == pytest.approx(0.288, abs=5e-4)
    assert alpha_bound(0.1, 1.0, 0.01, info_52) == pytest.approx(0.232, abs=5e-4)


@pytest.mark.parametrize(("alpha_star", "eta", "sigma"), [(0.1, 1.0, 0.01), (0.5, 2.0, 0.25)])
def test_bound_meets_the_specification_with_equality(
    alpha_star: float, eta: float, sigma: float
) -> None:
    """At the bound the proof's inequality α²(1/I + η) + 1/I + σ ≤ α* η is tight."""
    for info in [30.0, 100.0, 1e4]:
        alpha = alpha_bound(alpha_star, eta, sigma, info)
        assert alpha is not None
        lhs = alpha**2 * (1.0 / info + eta) + 1.0 / info + sigma
        assert lhs == pytest.approx(alpha_star * eta, rel=1e-12)


def test_none_exactly_at_the_corollary_2_boundary() -> None:
    # 1/I == α* η − σ exactly (all binary fractions): a controller exists, with α = 0.
    assert controller_exists(0.5, 1.0, 0.25, 4.0)
    assert alpha_bound(0.5, 1.0, 0.25, 4.0) == 0.0
    below = math.nextafter(4.0, 0.0)
    assert not controller_exists(0.5, 1.0, 0.25, below)
    assert alpha_bound(0.5, 1.0, 0.25, below) is None
    assert alpha_bound(0.5, 1.0, 0.25, 0.0) is None


def test_bound_grows_with_information_and_stays_in_unit_interval() -> None:
    infos = np.geomspace(12.0, 1e8, 200)
    bounds = [alpha_bound(0.1, 1.0, 0.01, float(i)) for i in infos]
    assert all(b is not None for b in bounds)
    values = np.array(bounds, dtype=float)
    assert np.all(np.diff(values) > 0)
    assert values.max() < math.sqrt(0.1 - 0.01) + 1e-12
    assert alpha_bound(1.0, 1.0, 0.0, 1e300) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((1.5, 1.0, 0.01, 10.0), "alpha_star"),
        ((-0.1, 1.0, 0.01, 10.0), "alpha_star"),
        ((0.1, 0.0, 0.01, 10.0), "eta"),
        ((0.1, 1.0, -0.01, 10.0), "sigma"),
        ((0.1, 1.0, 0.01, -1.0), "information"),
        ((0.1, 1.0, 0.01, math.nan), "information"),
        ((0.1, math.inf, 0.01, 1.0), "eta"),
    ],
)
def test_bad_arguments_are_named(args: tuple[float, float, float, float], name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name}"):
        alpha_bound(*args)
    with pytest.raises(ValueError, match=f"^{name}"):
        controller_exists(*args)


def test_design_alpha_caps_and_falls_back() -> None:
    d = design_alpha(0.1, 1.0, 0.01, 154.0, alpha_max=0.2)
    assert d.exists and d.alpha == 0.2 and d.bound == pytest.approx(0.288, abs=5e-4)
    d = design_alpha(0.1, 1.0, 0.01, 5.0, fallback=0.9)
    assert not d.exists and d.bound is None and d.alpha == 0.9
    with pytest.raises(ValueError, match="^alpha_max"):
        design_alpha(0.1, 1.0, 0.01, 154.0, alpha_max=1.5)
