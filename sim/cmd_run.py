"""``python -m sim run SCENARIO``: one seeded run, its CSV, figure and (optionally) recording."""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys

from sim.attacks import ATTACK_KINDS, AttackKind
from sim.cli import HelpFormatter, UsageError, folder_path, int_at_least, output_dir
from sim.methods import METHOD_NAMES
from sim.metrics import compute_metrics
from sim.runner import MAX_STEPS, simulate, write_csv
from sim.scenarios import SCENARIO_NAMES, get_scenario

__all__ = ["metrics_json", "register", "run"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser(
        "run",
        help="simulate one scenario with one method and seed",
        description="Simulate one scenario with one method and seed; write DIR/trajectory.csv, "
        "DIR/figure.png and DIR/metrics.json (and DIR/recording.rrd with --rrd).",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "scenario",
        choices=SCENARIO_NAMES,
        metavar="SCENARIO",
        help=f"one of: {', '.join(SCENARIO_NAMES)}",
    )
    p.add_argument(
        "--method",
        choices=METHOD_NAMES,
        default="rpic",
        help=f"fusion and control method, one of: {', '.join(METHOD_NAMES)}",
    )
    p.add_argument(
        "--attack",
        choices=ATTACK_KINDS,
        default=None,
        help="replace the scenario's attack (on its attack sensors), one of: "
        f"{', '.join(ATTACK_KINDS)}; default: the scenario's",
    )
    p.add_argument(
        "--switch-every",
        type=int_at_least(1),
        default=None,
        metavar="N",
        help="redraw the attacked sensors every N >= 1 steps (with --attack); default: never",
    )
    p.add_argument(
        "--seed", type=int_at_least(0), default=0, help="seed of the noise and the attack, >= 0"
    )
    p.add_argument(
        "--steps",
        type=int_at_least(1, MAX_STEPS),
        default=None,
        help=f"steps to simulate, 1..{MAX_STEPS}; default: the scenario's length",
    )
    p.add_argument(
        "--out", type=folder_path, required=True, metavar="DIR", help="output directory (created)"
    )
    p.add_argument("--rrd", action="store_true", help="also write DIR/recording.rrd (rerun)")
    p.set_defaults(func=run)


def metrics_json(metrics: dict[str, float | int | bool]) -> str:
    """The metrics as strict JSON text: non-finite values (NaN, ±inf) become ``null``."""
    clean = {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v)
        for k, v in metrics.items()
    }
    return json.dumps(clean, indent=1, allow_nan=False) + "\n"


def run(args: argparse.Namespace) -> int:
    """Run, write ``trajectory.csv``, ``figure.png``, ``metrics.json`` (and the recording)."""
    scenario = get_scenario(args.scenario)
    if args.switch_every is not None and args.attack is None:
        raise UsageError("--switch-every: needs --attack (the attack whose sensors it redraws)")
    if args.attack is not None:
        kind: AttackKind = args.attack
        scenario = scenario.with_attack(kind, switch_every=args.switch_every)
    if args.rrd and importlib.util.find_spec("rerun") is None:
        raise UsageError("--rrd: needs the rerun SDK (pip install 'rpic_can[telemetry]')")
    out = output_dir(args.out)
    traj = simulate(scenario, args.method, args.seed, args.steps)
    if not traj.diverged and traj.n_steps <= scenario.warmup:
        print(
            f"warning: the run ends within the scenario's warm-up ({scenario.warmup} steps): "
            "its metrics are undefined (null in metrics.json)",
            file=sys.stderr,
        )
    metrics = compute_metrics(traj).as_dict()
    try:
        write_csv(traj, out / "trajectory.csv")
        from sim.figures import plot_trajectory  # matplotlib: only the commands that draw

        plot_trajectory(traj, out / "figure.png")
        (out / "metrics.json").write_text(metrics_json(metrics))
        if args.rrd:
            from sim.recording import write_rrd

            dropped = write_rrd(traj, out / "recording.rrd")
            if dropped:
                print(f"warning: {dropped} records dropped from the recording")
    except OSError as error:  # e.g. DIR/figure.png is a directory, or the disk is full
        raise UsageError(
            f"--out: cannot write {error.filename or out}: {error.strerror or error}"
        ) from None
    print(
        f"{scenario.name} / {args.method} / seed {args.seed}: {traj.n_steps} steps, "
        f"divergence {metrics['divergence_count']}/{metrics['divergence_steps']}, "
        f"RMS error {metrics['rms_error']:.3f}, max |u| {metrics['max_abs_u']:.2f}"
        + (" (state left the bounds)" if traj.diverged else "")
    )
    print(f"wrote {out}")
    return 0
