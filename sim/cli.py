"""The ``python -m sim`` command line.

Each subcommand lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func`` (called with the parsed arguments, returning the exit status).
Adding a subcommand is one line in :func:`commands`.

The argument types shared by the subcommands live here too. A user error — a bad value, a
missing file, a bus that cannot be opened — ends the command with exit status 2 and one line
on stderr naming the option and what was wrong with it, never a traceback: argparse reports
what the ``type=`` functions below refuse, and a subcommand raises :class:`UsageError` for
what it can only check once it runs (``main`` prints it).
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import can

__all__ = [
    "HelpFormatter",
    "UsageError",
    "build_parser",
    "commands",
    "float_above",
    "float_at_least",
    "folder_path",
    "int_at_least",
    "main",
    "open_bus",
    "output_dir",
]

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]


class UsageError(Exception):
    """A bad input found after parsing; the message starts with the option it concerns."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default, except where there is none to show.

    An option whose default is None or False (a flag) has its meaning in its help text
    ("default: the scenario's length"), so "(default: None)" is left out.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default == []:
            return action.help
        return super()._get_help_string(action)


COMMAND_MODULES: dict[str, str] = {
    "run": "sim.cmd_run",
    "monte-carlo": "sim.cmd_monte_carlo",
    "vehicle": "sim.cmd_vehicle",
    "attack": "sim.cmd_attack",
}
"""Each subcommand's name → the module that registers it, in the order ``--help`` lists them."""


def commands(only: str | None = None) -> tuple[Register, ...]:
    """The subcommands' registration functions, in the order ``--help`` lists them; ``only``:
    just that subcommand's (a name of :data:`COMMAND_MODULES`), so that running one imports
    only its module — ``vehicle`` and ``attack`` start in the HIL VM, where the simulations'
    imports (SciPy, the service) would cost tens of seconds each."""
    # Imported here, not at the top: the subcommands import this module's argument types.
    names = [only] if only is not None else list(COMMAND_MODULES)
    return tuple(importlib.import_module(COMMAND_MODULES[n]).register for n in names)


def int_at_least(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse ``type=``: an integer in ``[minimum, maximum]`` (no upper bound if None)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum}, got {value}")
        return value

    return parse


def _float(text: str, allow_inf: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if math.isnan(value):
        raise argparse.ArgumentTypeError(f"must be a number, not NaN (got {text!r})")
    if math.isinf(value) and not allow_inf:
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def float_above(minimum: float, *, allow_inf: bool = False) -> Callable[[str], float]:
    """An argparse ``type=``: a number ``> minimum``, finite unless ``allow_inf`` (never NaN)."""

    def parse(text: str) -> float:
        value = _float(text, allow_inf)
        if not value > minimum:
            raise argparse.ArgumentTypeError(f"must be > {minimum:g}, got {text}")
        return value

    return parse


def float_at_least(minimum: float) -> Callable[[str], float]:
    """An argparse ``type=``: a finite number ``>= minimum``."""

    def parse(text: str) -> float:
        value = _float(text, allow_inf=False)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum:g}, got {text}")
        return value

    return parse


def folder_path(text: str) -> Path:
    """An argparse ``type=`` for an output folder: a path, not an empty text (which would
    silently be the current directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must name a folder, got {text!r}")
    return Path(text)


def output_dir(path: Path, option: str = "--out") -> Path:
    """Create the output directory ``path`` (and its parents) and check it takes files.

    Called before the work starts, so that a bad ``--out`` is reported at once rather than
    after the run. Raises :class:`UsageError` naming ``option`` when ``path`` is an existing
    file, cannot be created or is not writable.
    """
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option}: {str(path)!r} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as error:
        reason = error.strerror or str(error)
        raise UsageError(f"{option}: cannot write into {str(path)!r}: {reason}") from None
    return path


def open_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus; a bus that cannot be opened raises :class:`UsageError`.

    The message names ``--interface`` and ``--channel`` and says why (an unknown interface, a
    kernel without SocketCAN, a missing network interface, ...).
    """
    import can

    from rpic_can.bus_errors import bus_open_reason

    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError) as error:
        raise UsageError(
            f"--interface {interface} --channel {channel}: cannot open the CAN bus: "
            f"{bus_open_reason(error, channel)}"
        ) from None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every registered subcommand, or with ``only`` that one
    (:func:`commands`)."""
    parser = argparse.ArgumentParser(
        prog="python -m sim",
        description="Simulate the paper's Section 5, compare methods, run the vehicle ECU.",
    )
    from rpic_can import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for register in commands(only):
        register(sub)
    return parser


def _named_command(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names when its first argument is one (else None: ``--help``,
    ``--version``, a typo — the full parser answers those)."""
    return argv[0] if argv and argv[0] in COMMAND_MODULES else None


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; return its exit status.

    A bad argument exits with status 2 (argparse's ``SystemExit``); a :class:`UsageError`
    raised by the subcommand is printed as ``python -m sim CMD: error: ...`` and returns 2.
    """
    given = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(_named_command(given)).parse_args(given)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UsageError as error:
        print(f"python -m sim {args.command}: error: {error}", file=sys.stderr)
        return 2
