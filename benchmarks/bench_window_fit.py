"""Why the paper's 3-parameter window fit fails on a car: its conditioning and what it fits.

Runs the nominal car's fleet drive (sim/fleet.py) with ``controller.form = "window"`` through
the daemon's own CruiseControl and records every window fit: the condition number of the
column-scaled regression and the plant ``x(n+1) = a x(n) + b u(n) + μ`` it stands for, against
the true pole (≈ 0.999 per 0.1 s) and gain ``b = Δt / (m r_w)``. Usage:
``python benchmarks/bench_window_fit.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rpic_can.control import InverseModelFit, _model_from_theta
from rpic_can.window_cruise import WindowCruiseController
from sim.closed_loop import simulate
from sim.fleet import fleet_config, fleet_drive, get_car
from sim.fleet_runs import controller_factory


def main() -> int:
    car = get_car("nominal")
    drive, config = fleet_drive(car), fleet_config(car)
    adapter = controller_factory("paper-window")(config)
    assert isinstance(adapter, WindowCruiseController)
    inner = adapter.controller
    fits: list[tuple[float, float, float]] = []
    fit_window = inner._fit_window

    def recording() -> InverseModelFit:
        fit = fit_window()
        if np.isfinite(fit.theta).all() and fit.theta[0] != 0.0:
            a, b, _ = _model_from_theta(fit.theta)
            fits.append((fit.condition, float(a), float(b)))
        return fit

    inner._fit_window = recording  # type: ignore[method-assign]
    simulate(config, drive.script, drive.duration_s, seed=0, controller=adapter)
    cond, a, b = (np.array(col) for col in zip(*fits, strict=True))
    b_true = config.loop.control_period_s / (car.params.mass_kg * car.params.wheel_radius_m)
    finite = np.isfinite(cond)
    print(f"{len(fits)} window fits on the nominal car's fleet drive")
    print(
        f"  condition (column-scaled): median {np.median(cond[finite]):.0f}, "
        f"p90 {np.percentile(cond[finite], 90):.0f}, rank-deficient {int((~finite).sum())}"
    )
    print(f"  fitted a: {a.min():.2f} .. {a.max():.2f} (true ≈ 0.999 per period)")
    ratio = b / b_true
    print(
        f"  fitted b / true b: {ratio.min():.2f} .. {ratio.max():.2f}, "
        f"median {np.median(ratio):.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
