"""The paper's five-panel figure of a run (Figs. 1–6).

Top to bottom: the state ``x(k)`` (with the reference); the norm of the tracking error
``‖x − r‖`` as a line, the estimate's ``‖x̂ − r‖`` as crosses and the threshold ``√η`` dashed
(for §5.1, ``r = 0``, so this is the paper's ``‖x‖``); the input ``u``; the sensor selection
(a cross where the sensor was trusted; attacked readings in red); the convergence rate ``α``.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from sim.runner import Trajectory

__all__ = ["plot_trajectory"]


def plot_trajectory(traj: Trajectory, path: Path, title: str | None = None, dpi: int = 90) -> None:
    """Draw ``traj`` in the paper's layout and save it as a PNG at ``path``."""
    k = traj.k
    sc = traj.scenario
    fig, axes = plt.subplots(5, 1, figsize=(7.0, 9.0), sharex=True)
    fig.suptitle(title or f"{sc.name} — {traj.method}, seed {traj.seed}", fontsize=10)

    ax = axes[0]
    ax.plot(k, traj.x, color="tab:blue", lw=1.2, label="x")
    if np.any(traj.setpoint != 0.0):
        ax.plot(k, traj.setpoint, color="0.4", lw=0.8, ls="--", label="r")
        ax.legend(loc="lower right", fontsize=7)
    ax.set_ylabel("x")

    ax = axes[1]
    ax.plot(k, np.abs(traj.x - traj.setpoint), color="tab:blue", lw=1.0)
    ax.plot(k, np.abs(traj.estimate - traj.setpoint), "x", color="k", ms=3, mew=0.6)
    ax.axhline(math.sqrt(sc.eta), color="tab:red", ls="--", lw=0.8)
    ax.set_ylabel("‖x − r‖" if np.any(traj.setpoint != 0.0) else "‖x‖")

    ax = axes[2]
    ax.plot(k, traj.u, color="tab:green", lw=1.0)
    ax.set_ylabel("u")

    ax = axes[3]
    n = sc.sensors.n
    for i in range(n):
        ok = traj.trusted[:, i]
        bad = ok & traj.attacked[:, i]
        ax.plot(k[ok & ~bad], np.full(int((ok & ~bad).sum()), i + 1), "x", color="k", ms=3)
        ax.plot(k[bad], np.full(int(bad.sum()), i + 1), "x", color="tab:red", ms=3)
    ax.set_ylim(0.5, n + 0.5)
    ax.set_yticks(range(1, n + 1))
    ax.set_ylabel("sensor")

    ax = axes[4]
    if np.any(np.isfinite(traj.alpha)):
        ax.plot(k, traj.alpha, ".", color="tab:purple", ms=3)
    else:
        ax.text(0.5, 0.5, "no α (PI controller)", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("α")
    ax.set_xlabel("step k")
    for a in axes:
        a.grid(True, lw=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
