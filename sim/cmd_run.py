"""``python -m sim run SCENARIO``: one seeded run, its CSV, figure and (optionally) recording."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from sim.attacks import ATTACK_KINDS, AttackKind
from sim.figures import plot_trajectory
from sim.methods import METHOD_NAMES
from sim.metrics import compute_metrics
from sim.runner import simulate, write_csv
from sim.scenarios import SCENARIO_NAMES, get_scenario

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser("run", help="simulate one scenario with one method and seed")
    p.add_argument("scenario", choices=SCENARIO_NAMES)
    p.add_argument("--method", choices=METHOD_NAMES, default="rpic")
    p.add_argument(
        "--attack",
        choices=ATTACK_KINDS,
        default=None,
        help="replace the scenario's attack (on its attack sensors); default: the scenario's",
    )
    p.add_argument(
        "--switch-every",
        type=int,
        default=None,
        metavar="N",
        help="redraw the attacked sensors every N steps (with --attack)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="default: the scenario's length")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--rrd", action="store_true", help="also write DIR/recording.rrd (rerun)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run, write ``trajectory.csv``, ``figure.png``, ``metrics.json`` (and the recording)."""
    scenario = get_scenario(args.scenario)
    if args.switch_every is not None and args.attack is None:
        raise SystemExit("--switch-every: needs --attack")
    if args.attack is not None:
        kind: AttackKind = args.attack
        scenario = scenario.with_attack(kind, switch_every=args.switch_every)
    traj = simulate(scenario, args.method, args.seed, args.steps)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_csv(traj, out / "trajectory.csv")
    plot_trajectory(traj, out / "figure.png")
    metrics = compute_metrics(traj).as_dict()
    (out / "metrics.json").write_text(
        json.dumps(
            {
                k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in metrics.items()
            },
            indent=1,
        )
        + "\n"
    )
    if args.rrd:
        from sim.recording import write_rrd

        dropped = write_rrd(traj, out / "recording.rrd")
        if dropped:
            print(f"warning: {dropped} records dropped from the recording")
    print(
        f"{scenario.name} / {args.method} / seed {args.seed}: {traj.n_steps} steps, "
        f"divergence {metrics['divergence_count']}/{metrics['divergence_steps']}, "
        f"RMS error {metrics['rms_error']:.3f}, max |u| {metrics['max_abs_u']:.2f}"
        + (" (state left the bounds)" if traj.diverged else "")
    )
    print(f"wrote {out}")
    return 0
