"""A run as a rerun recording, through the project's telemetry interface.

The simulator feeds the same :class:`rpic_can.telemetry.TickRecord` the daemon does, one per
step (time = step number × 1 s of simulated time; the paper's plant has no physical period),
with the true state filled in. rerun is imported only here, only when a recording is asked for.
"""

from __future__ import annotations

import math
from pathlib import Path

from sim.runner import Trajectory

__all__ = ["write_rrd"]


def write_rrd(traj: Trajectory, path: Path) -> int:
    """Write ``traj`` to the ``.rrd`` file ``path``; return the number of records dropped."""
    from rpic_can.telemetry import Telemetry, TelemetryConfig, TickRecord

    sc = traj.scenario
    n = sc.sensors.n
    limits = (sc.plant.u_min, sc.plant.u_max)
    u_limits = limits if all(math.isfinite(v) for v in limits) else None
    config = TelemetryConfig(save_path=path, queue_size=max(4096, traj.n_steps + 16))
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [f"sensor_{i + 1}" for i in range(n)]
    with Telemetry(
        config,
        names,
        u_limits=u_limits,
        eta=sc.eta,
        state_unit="state",
        input_unit="input",
        recording_id=f"{sc.name}-{traj.method}-{traj.seed}",
    ) as telemetry:
        for j in range(traj.n_steps):
            bound = float(traj.alpha_bound[j])
            alpha = float(traj.alpha[j])
            telemetry.log(
                TickRecord(
                    tick=int(traj.k[j]),
                    time_s=float(traj.k[j]),
                    raw_speeds=tuple(float(v) for v in traj.raw[j]),
                    trusted=tuple(bool(v) for v in traj.trusted[j]),
                    estimate=float(traj.estimate[j]),
                    alpha=alpha if math.isfinite(alpha) else math.nan,
                    alpha_bound=bound if math.isfinite(bound) else None,
                    setpoint=float(traj.setpoint[j]),
                    u_requested=float(traj.u[j]),
                    u_applied=float(traj.u_applied[j]),
                    truth=float(traj.x[j]),
                    state=traj.method,
                )
            )
        dropped = telemetry.dropped
    return dropped
