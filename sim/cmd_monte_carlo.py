"""``python -m sim monte-carlo``: every scenario × method × attack over many seeds."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from tqdm import tqdm

from sim.cli import HelpFormatter, UsageError, folder_path, int_at_least, output_dir
from sim.methods import METHOD_NAMES
from sim.montecarlo import FAMILIES, MC_ATTACKS, run_monte_carlo, write_results
from sim.runner import MAX_STEPS

__all__ = ["names", "register", "run"]


def names(allowed: tuple[str, ...]) -> Callable[[str], list[str]]:
    """An argparse ``type=``: a comma-separated, non-empty selection from ``allowed``."""

    def parse(text: str) -> list[str]:
        chosen = [t.strip() for t in text.split(",") if t.strip()]
        if not chosen:
            raise argparse.ArgumentTypeError(
                f"empty selection {text!r}, expected some of {', '.join(allowed)}"
            )
        for name in chosen:
            if name not in allowed:
                raise argparse.ArgumentTypeError(
                    f"unknown {name!r}, expected some of {', '.join(allowed)}"
                )
        twice = sorted({name for name in chosen if chosen.count(name) > 1})
        if twice:
            raise argparse.ArgumentTypeError(f"{', '.join(twice)} listed more than once")
        return chosen

    return parse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``monte-carlo`` subcommand."""
    p = sub.add_parser(
        "monte-carlo",
        help="run every scenario × method × attack over R seeds",
        description="Run every scenario × attack × method cell over the seeds 0..R-1 and write "
        "DIR/results.json and DIR/results.md. Progress goes to stderr when it is a terminal.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--runs", type=int_at_least(1), default=200, metavar="R", help="seeds per cell (0..R-1)"
    )
    p.add_argument(
        "--out", type=folder_path, required=True, metavar="DIR", help="output directory (created)"
    )
    p.add_argument(
        "--steps",
        type=int_at_least(1, MAX_STEPS),
        default=None,
        help=f"steps a run, 1..{MAX_STEPS}; default: each scenario's length",
    )
    p.add_argument(
        "--workers",
        type=int_at_least(1),
        default=None,
        metavar="N",
        help="processes; default: all cores",
    )
    # String defaults go through ``type`` too, and read well in --help.
    p.add_argument(
        "--scenarios",
        type=names(FAMILIES),
        default=",".join(FAMILIES),
        metavar="NAME[,NAME...]",
        help=f"scenario families, some of: {', '.join(FAMILIES)}",
    )
    p.add_argument(
        "--attacks",
        type=names(MC_ATTACKS),
        default=",".join(MC_ATTACKS),
        metavar="KIND[,KIND...]",
        help=f"attacks, some of: {', '.join(MC_ATTACKS)}",
    )
    p.add_argument(
        "--methods",
        type=names(METHOD_NAMES),
        default=",".join(METHOD_NAMES),
        metavar="NAME[,NAME...]",
        help=f"methods, some of: {', '.join(METHOD_NAMES)}",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the Monte-Carlo and write ``results.json`` and ``results.md`` into ``--out``."""
    out = output_dir(args.out)  # before the work: a bad --out is not found after 13 minutes
    total = len(args.scenarios) * len(args.attacks) * len(args.methods) * args.runs
    # disable=None: no bar when stderr is not a terminal (a log, a pipe, a test).
    try:
        with tqdm(total=total, unit="run", desc="monte-carlo", disable=None) as bar:
            results = run_monte_carlo(
                args.runs,
                args.scenarios,
                args.attacks,
                args.methods,
                args.steps,
                args.workers,
                progress=bar.update,
            )
    except KeyboardInterrupt:
        print("monte-carlo: interrupted; nothing written", file=sys.stderr)
        return 130
    try:
        json_path, md_path = write_results(results, out)
    except OSError as error:
        raise UsageError(
            f"--out: cannot write {error.filename or out}: {error.strerror or error}"
        ) from None
    elapsed = results["elapsed_s"]
    rate = results["ticks"] / elapsed if elapsed > 0 else float("inf")
    print(
        f"{len(results['cells'])} cells × {args.runs} seeds: {results['ticks']} ticks in "
        f"{elapsed:.1f} s ({rate:.0f} ticks/s on {results['config']['workers']} "
        f"processes); wrote {json_path} and {md_path}"
    )
    return 0
