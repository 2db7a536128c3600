"""Choice of the convergence rate α (the paper's Proposition 3 and Corollaries 2–3).

The specification is ``E[x(k+1)²] ≤ α* x(k)²`` whenever ``x(k)² ≥ η`` (for set-point tracking:
the tracking error in place of ``x``). With the trusted subset's information ``I = c_Sᵀ c_S``
(so the estimate's variance is ``1/I``) and the process-noise variance ``σ``, a controller that
contracts the estimate by ``α`` each step meets it iff

    α ≤ sqrt((α* − (σ + 1/I) / η) / (1 / (η I) + 1)),

and such an α exists iff ``1/I ≤ α* η − σ`` (Corollary 2). Corollary 3 then bounds the
probability that the squared error does not shrink by ``α*``.

All quantities are per control step and in the state's units: ``η`` in (state units)²,
``σ`` in (state units)² per step, ``I`` in 1/(state units)².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["AlphaDesign", "alpha_bound", "controller_exists", "design_alpha"]


def _check(alpha_star: float, eta: float, sigma: float, information: float) -> None:
    for name, value in (
        ("alpha_star", alpha_star),
        ("eta", eta),
        ("sigma", sigma),
        ("information", information),
    ):
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise TypeError(f"{name}: expected a real number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise ValueError(f"{name}: must be finite, got {value}")
    if not 0.0 <= alpha_star <= 1.0:
        raise ValueError(
            f"alpha_star: desired convergence rate must be in [0, 1], got {alpha_star}"
        )
    if eta <= 0.0:
        raise ValueError(f"eta: convergence threshold must be > 0, got {eta}")
    if sigma < 0.0:
        raise ValueError(f"sigma: process-noise variance must be >= 0, got {sigma}")
    if information < 0.0:
        raise ValueError(f"information: must be >= 0, got {information}")


def _margin(alpha_star: float, eta: float, sigma: float, information: float) -> float:
    """``α* η − σ − 1/I``: non-negative exactly when a controller exists."""
    if information == 0.0:
        return -math.inf
    return alpha_star * eta - sigma - 1.0 / information


def controller_exists(alpha_star: float, eta: float, sigma: float, information: float) -> bool:
    """Corollary 2: whether any α meets the specification, i.e. ``1/I ≤ α* η − σ``."""
    _check(alpha_star, eta, sigma, information)
    return _margin(alpha_star, eta, sigma, information) >= 0.0


def alpha_bound(alpha_star: float, eta: float, sigma: float, information: float) -> float | None:
    """Largest convergence rate α that meets the specification (Proposition 3).

    Args:
        alpha_star: desired convergence rate α* in [0, 1].
        eta: convergence threshold η > 0, in (state units)².
        sigma: process-noise variance σ ≥ 0, in (state units)² per step.
        information: ``c_Sᵀ c_S`` of the trusted sensors ≥ 0, in 1/(state units)².

    Returns:
        The bound in [0, 1], or ``None`` exactly when Corollary 2 says no controller exists.
    """
    _check(alpha_star, eta, sigma, information)
    margin = _margin(alpha_star, eta, sigma, information)
    if margin < 0.0:
        return None
    return math.sqrt((margin / eta) / (1.0 / (eta * information) + 1.0))


@dataclass(frozen=True, slots=True)
class AlphaDesign:
    """The α a controller should use this step and why.

    Attributes:
        alpha: the rate to use, always in [0, 1] and finite.
        bound: Proposition 3's bound, or ``None`` when no controller exists.
        exists: Corollary 2's verdict; when False, ``alpha`` is the fallback.
    """

    alpha: float
    bound: float | None
    exists: bool


def design_alpha(
    alpha_star: float,
    eta: float,
    sigma: float,
    information: float,
    alpha_max: float = 1.0,
    fallback: float = 1.0,
) -> AlphaDesign:
    """Pick α: the Proposition 3 bound capped at ``alpha_max``, or ``fallback`` if none exists.

    Using the largest admissible α asks for the gentlest input that still meets the
    specification. ``alpha_max`` caps it further (the paper notes that bounding α reduces
    the input's variance). When Corollary 2 fails the caller still gets a defined rate —
    ``fallback`` (1.0: hold the error, do not push on untrustworthy information) — and
    ``exists=False`` to flag it.
    """
    for name, value in (("alpha_max", alpha_max), ("fallback", fallback)):
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise ValueError(f"{name}: must be in [0, 1], got {value}")
    bound = alpha_bound(alpha_star, eta, sigma, information)
    if bound is None:
        return AlphaDesign(alpha=fallback, bound=None, exists=False)
    return AlphaDesign(alpha=min(bound, alpha_max), bound=bound, exists=True)
