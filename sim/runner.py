"""One seeded closed-loop run of a scenario with a method, recorded step by step.

Each step ``k``: the (possibly disturbed) state ``x(k)`` is measured by the whitened sensors,
the attacker adds ``d(k)``, the method fuses the readings and designs ``u(k)``, the actuator
saturates it, and the plant moves to ``x(k+1)``. The seed fixes three independent streams
(process noise, sensor noise, attack), so every method sees the same noise for a given seed.

A run whose state leaves ``[−1e6, 1e6]`` (an unstable loop) is stopped there and flagged.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sim.attacks import TestPolicy, make_attack
from sim.baselines import PI_GAINS, PIGains
from sim.methods import make_method
from sim.scenarios import Scenario

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

__all__ = ["MAX_STEPS", "Trajectory", "simulate", "write_csv"]

STATE_LIMIT = 1e6
#: Longest run :func:`simulate` accepts, steps: a trajectory keeps every step in memory (about
#: 200 bytes a step with five sensors, so 200 MB at the limit, and about 100 s of computing).
MAX_STEPS = 1_000_000


@dataclass
class Trajectory:
    """A recorded run; every array has one entry per simulated step (``n_steps``).

    Per-sensor arrays have shape ``(n_steps, n_sensors)``. ``y`` is the whitened reading the
    fusion saw (attack included), ``raw = y / c`` what each sensor claims the state is.
    """

    scenario: Scenario
    method: str
    seed: int
    diverged: bool
    k: npt.NDArray[np.int64]
    x: FloatArray
    setpoint: FloatArray
    estimate: FloatArray
    u: FloatArray
    u_applied: FloatArray
    alpha: FloatArray
    alpha_bound: FloatArray  # NaN where no controller exists
    exists: BoolArray
    status: list[str]
    theta: FloatArray  # (n_steps, 3)
    disturbance: FloatArray
    y: FloatArray
    raw: FloatArray
    trusted: BoolArray
    attacked: BoolArray

    @property
    def n_steps(self) -> int:
        """Number of steps recorded."""
        return int(self.k.size)


def simulate(
    scenario: Scenario,
    method: str = "rpic",
    seed: int = 0,
    steps: int | None = None,
    pi_gains: PIGains = PI_GAINS,
) -> Trajectory:
    """Run ``scenario`` with ``method`` for ``steps`` steps (default: the scenario's).

    ``pi_gains`` replaces the PI baseline's fixed gains (used only to tune them).
    Raises ValueError for ``steps`` outside ``1..MAX_STEPS`` or a negative ``seed``.
    """
    n_steps = scenario.steps if steps is None else steps
    if n_steps < 1:
        raise ValueError(f"steps: need at least one step, got {n_steps}")
    if n_steps > MAX_STEPS:
        raise ValueError(f"steps: at most {MAX_STEPS} steps (kept in memory), got {n_steps}")
    if seed < 0:
        raise ValueError(f"seed: must be >= 0, got {seed}")
    plant_seq, sensor_seq, attack_seq = np.random.SeedSequence(seed).spawn(3)
    plant_rng = np.random.default_rng(plant_seq)
    sensor_rng = np.random.default_rng(sensor_seq)
    ctl = make_method(method, scenario, pi_gains)
    n = scenario.sensors.n
    test: TestPolicy = "chi2" if ctl.fusion_rule == "chi2" else "paper"
    attack = make_attack(scenario.attack, n, attack_seq, test=test)
    c = scenario.sensors.c
    plant = scenario.plant

    x_arr = np.full(n_steps, math.nan)
    r_arr = np.full(n_steps, math.nan)
    est = np.full(n_steps, math.nan)
    u_arr = np.full(n_steps, math.nan)
    ua_arr = np.full(n_steps, math.nan)
    alpha = np.full(n_steps, math.nan)
    bound = np.full(n_steps, math.nan)
    exists = np.zeros(n_steps, dtype=bool)
    status: list[str] = []
    theta = np.full((n_steps, 3), math.nan)
    dist = np.zeros(n_steps)
    y_arr = np.full((n_steps, n), math.nan)
    trusted = np.zeros((n_steps, n), dtype=bool)
    attacked = np.zeros((n_steps, n), dtype=bool)

    x = scenario.x0
    applied: float | None = None
    done = n_steps
    diverged = False
    for k in range(n_steps):
        dist[k] = scenario.disturbance_at(k)
        x += dist[k]
        if not (math.isfinite(x) and abs(x) <= STATE_LIMIT):
            done, diverged = k, True
            break
        r = scenario.setpoint_at(k)
        y_clean = scenario.sensors.measure(x, sensor_rng.standard_normal(n))
        d = attack.corruption(k, x, y_clean, c)
        y = y_clean + d
        fused = ctl.fuse(y, c)
        out = ctl.control(fused, r, applied)
        u_applied = plant.saturate(out.u)

        x_arr[k], r_arr[k], est[k] = x, r, fused.estimate
        u_arr[k], ua_arr[k], alpha[k] = out.u, u_applied, out.alpha
        if out.alpha_bound is not None:
            bound[k], exists[k] = out.alpha_bound, True
        status.append(out.status)
        theta[k] = out.theta
        y_arr[k] = y
        trusted[k] = fused.mask
        attacked[k] = d != 0.0

        applied = u_applied
        x = plant.step(x, u_applied, float(plant_rng.standard_normal()))

    sl = slice(0, done)
    return Trajectory(
        scenario=scenario,
        method=method,
        seed=seed,
        diverged=diverged,
        k=np.arange(done, dtype=np.int64),
        x=x_arr[sl],
        setpoint=r_arr[sl],
        estimate=est[sl],
        u=u_arr[sl],
        u_applied=ua_arr[sl],
        alpha=alpha[sl],
        alpha_bound=bound[sl],
        exists=exists[sl],
        status=status,
        theta=theta[sl],
        disturbance=dist[sl],
        y=y_arr[sl],
        raw=y_arr[sl] / c,
        trusted=trusted[sl],
        attacked=attacked[sl],
    )


def write_csv(traj: Trajectory, path: Path) -> None:
    """Write the trajectory as CSV, one row a step.

    Columns: ``k, x, setpoint, estimate, u, u_applied, alpha, alpha_bound, exists, status,
    theta1, theta2, theta3, disturbance``, then per sensor ``i = 1..N``: ``y_i`` (whitened),
    ``raw_i`` (state units), ``trusted_i`` and ``attacked_i`` (0/1). Missing values are empty.
    """
    n = traj.scenario.sensors.n
    header = [
        "k", "x", "setpoint", "estimate", "u", "u_applied", "alpha", "alpha_bound",
        "exists", "status", "theta1", "theta2", "theta3", "disturbance",
    ]  # fmt: skip
    for prefix in ("y", "raw", "trusted", "attacked"):
        header += [f"{prefix}_{i + 1}" for i in range(n)]

    def num(v: float) -> str:
        return "" if math.isnan(v) else repr(float(v))

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for j in range(traj.n_steps):
            row = [
                str(int(traj.k[j])),
                num(traj.x[j]),
                num(traj.setpoint[j]),
                num(traj.estimate[j]),
                num(traj.u[j]),
                num(traj.u_applied[j]),
                num(traj.alpha[j]),
                num(traj.alpha_bound[j]),
                str(int(traj.exists[j])),
                traj.status[j],
                *(num(v) for v in traj.theta[j]),
                num(traj.disturbance[j]),
                *(num(v) for v in traj.y[j]),
                *(num(v) for v in traj.raw[j]),
                *(str(int(v)) for v in traj.trusted[j]),
                *(str(int(v)) for v in traj.attacked[j]),
            ]
            writer.writerow(row)
