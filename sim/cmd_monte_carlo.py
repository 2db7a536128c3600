"""``python -m sim monte-carlo``: every scenario × method × attack over many seeds."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from sim.methods import METHOD_NAMES
from sim.montecarlo import FAMILIES, MC_ATTACKS, run_monte_carlo, write_results

__all__ = ["register", "run"]


def _names(allowed: tuple[str, ...]) -> Callable[[str], list[str]]:
    def parse(text: str) -> list[str]:
        names = [t for t in text.split(",") if t]
        for name in names:
            if name not in allowed:
                raise argparse.ArgumentTypeError(f"unknown {name!r}, expected some of {allowed}")
        return names

    return parse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``monte-carlo`` subcommand."""
    p = sub.add_parser("monte-carlo", help="run every scenario × method × attack over R seeds")
    p.add_argument("--runs", type=int, default=200, help="seeds per cell (0..R-1)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--steps", type=int, default=None, help="default: each scenario's length")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--scenarios", type=_names(FAMILIES), default=list(FAMILIES))
    p.add_argument("--attacks", type=_names(MC_ATTACKS), default=list(MC_ATTACKS))
    p.add_argument("--methods", type=_names(METHOD_NAMES), default=list(METHOD_NAMES))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the Monte-Carlo and write ``results.json`` and ``results.md`` into ``--out``."""
    results = run_monte_carlo(
        args.runs, args.scenarios, args.attacks, args.methods, args.steps, args.workers
    )
    json_path, md_path = write_results(results, args.out)
    rate = results["ticks"] / results["elapsed_s"]
    print(
        f"{len(results['cells'])} cells × {args.runs} seeds: {results['ticks']} ticks in "
        f"{results['elapsed_s']:.1f} s ({rate:.0f} ticks/s on {results['config']['workers']} "
        f"processes); wrote {json_path} and {md_path}"
    )
    return 0
