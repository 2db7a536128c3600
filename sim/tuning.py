"""How the PI baseline's gains were chosen: once, on the stable §5.1 plant.

:func:`tune_pi` runs the ``pi`` method on ``disturbance-stable`` (``a = 0.8``, paper fusion,
no attack) for every ``(kp, ki)`` of a grid over a fixed set of seeds and returns the pair with
the smallest mean RMS tracking error after the warm-up. The result is frozen as
:data:`sim.baselines.PI_GAINS` and used unchanged in every scenario — the conventional
design, tuned for the plant one believes one has.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim.baselines import PIGains
from sim.metrics import compute_metrics
from sim.runner import simulate
from sim.scenarios import get_scenario

__all__ = ["DEFAULT_KI_GRID", "DEFAULT_KP_GRID", "tune_pi"]

DEFAULT_KP_GRID: tuple[float, ...] = tuple(np.round(np.arange(0.1, 1.51, 0.1), 2))
DEFAULT_KI_GRID: tuple[float, ...] = (
    0.0, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0,
)  # fmt: skip


def tune_pi(
    kp_grid: Sequence[float] = DEFAULT_KP_GRID,
    ki_grid: Sequence[float] = DEFAULT_KI_GRID,
    seeds: Sequence[int] = tuple(range(1000, 1020)),
    scenario: str = "disturbance-stable",
) -> tuple[PIGains, float]:
    """The grid's best gains and their mean RMS error (state units) on ``scenario``."""
    if not kp_grid or not ki_grid or not seeds:
        raise ValueError("kp_grid, ki_grid, seeds: each needs at least one value")
    sc = get_scenario(scenario)
    best: tuple[PIGains, float] | None = None
    for kp in kp_grid:
        for ki in ki_grid:
            gains = PIGains(float(kp), float(ki))
            rms = float(
                np.mean(
                    [
                        compute_metrics(simulate(sc, "pi", s, pi_gains=gains)).rms_error
                        for s in seeds
                    ]
                )
            )
            if best is None or rms < best[1]:
                best = (gains, rms)
    assert best is not None
    return best
