"""The ``python -m sim`` command line.

Each subcommand lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func`` (called with the parsed arguments, returning the exit status).
Adding a subcommand is one line in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

from sim import cmd_attack, cmd_monte_carlo, cmd_run, cmd_vehicle

__all__ = ["COMMANDS", "build_parser", "main"]


#: The subcommands' registration functions, in the order ``--help`` lists them.
COMMANDS: tuple[Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None], ...] = (
    cmd_run.register,
    cmd_monte_carlo.register,
    cmd_vehicle.register,
    cmd_attack.register,
)


def build_parser() -> argparse.ArgumentParser:
    """The parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="python -m sim",
        description="Simulate the paper's Section 5, compare methods, run the vehicle ECU.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for register in COMMANDS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; return its exit status."""
    args = build_parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    return func(args)
