"""``rpic-can demo``: the command the simulator adds to the service's CLI.

Registered as the ``demo`` entry point of the ``rpic_can.commands`` group (pyproject.toml), so
the service package never imports the simulator: :mod:`rpic_can.cli` finds this module only
when ``rpic-can demo`` is asked for. Its parser is here, with the drive it runs (:mod:`sim.demo`).
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["build_parser", "main", "run"]

from rpic_can.cli import EXIT_FAILURE, EXIT_OK, EXIT_USAGE


def build_parser() -> argparse.ArgumentParser:
    demo = argparse.ArgumentParser(
        prog="rpic-can demo",
        description="The service and a simulated vehicle ECU on python-can's virtual bus, in "
        "one process. Writes OUT/demo.rrd and OUT/demo.png. Ctrl-C (SIGINT), SIGTERM or "
        "SIGHUP ends the drive early and cleanly: the summary and the figure of what was "
        "driven are still written, and the exit status is 0. Exit 1: the drive ended on an "
        "internal error (summary and figure still written), or the figure or the tick "
        "journal asked for could not be written. Exit 2: a wrong option (nothing is driven).",
        epilog="attack kinds (any case): bias: adds MAG m/s; ramp: adds MAG m/s per second "
        "since the start; freeze: repeats the reading at the start (MAG optional); gaussian: "
        "adds zero-mean Gaussian noise of standard deviation MAG m/s (>= 0; also 'noise'); "
        "scale: multiplies the reading by MAG (>= 0). MAG is finite, at most 1000 in size. "
        "Sensors (any case): FL FR RL RR (wheel speeds), GNSS.",
    )
    demo.add_argument(
        "--duration",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="real seconds to drive, finite and > 0 (default: %(default)g)",
    )
    demo.add_argument(
        "--attack",
        action="append",
        default=[],
        metavar="SENSOR:KIND:MAG[@START]",
        help="compromise SENSOR (FL FR RL RR GNSS) with KIND (bias ramp freeze gaussian "
        "scale) of magnitude MAG from START s (default: 10), e.g. FL:bias:3 or "
        "GNSS:ramp:0.5@20 (repeatable; default: none)",
    )
    demo.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the simulated noise and driver, >= 0 (default: %(default)s)",
    )
    demo.add_argument(
        "--out",
        type=str,
        default="out/demo",
        metavar="FOLDER",
        help="output folder, created if missing (default: %(default)s)",
    )
    demo.add_argument(
        "--journal",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write the drive's tick journal to PATH, which `rpic-can replay PATH "
        "--check` reproduces exactly (default: none)",
    )
    demo.add_argument("--no-rrd", action="store_true", help="do not record telemetry")
    demo.add_argument("--no-png", action="store_true", help="do not draw the figure")
    return demo


def run(args: argparse.Namespace) -> int:
    """The demo command: drive, summarise, exit status as its parser's description says."""
    # SIGINT (Ctrl-C), SIGTERM and SIGHUP end the drive cleanly: the service sends its inactive
    # request and closes the recording, and the summary and figure of what was driven follow;
    # exit 0, as for `run`. The handlers go in first: a signal during the imports is not lost.
    received: list[str] = []
    stoppers: list[Callable[[str], None]] = []

    def on_signal(signum: int, _frame: object) -> None:
        received.append(signal.Signals(signum).name)
        for stop in stoppers:
            stop(received[0])

    # A signal ignored on entry (SIGHUP under nohup, SIGINT in a background job) stays ignored.
    handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {
        sig: signal.signal(sig, on_signal)
        for sig in handled
        if signal.getsignal(sig) is not signal.SIG_IGN
    }
    try:
        from sim.demo import Demo, DemoOptionError, demo_options

        try:
            options = demo_options(
                args.duration,
                attacks=args.attack,
                seed=args.seed,
                out_dir=args.out,
                record=not args.no_rrd,
                figure=not args.no_png,
                journal=args.journal,
            )
        except DemoOptionError as error:
            print(f"rpic-can demo: {error}", file=sys.stderr)
            return EXIT_USAGE
        demo = Demo(options)
        stoppers.append(demo.stop)
        if received:
            demo.stop(received[0])
        summary = demo.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("\n".join(summary.lines()))
    if summary.failure is not None:
        print(
            f"rpic-can demo: the drive ended on an internal error (logged above; the inactive "
            f"request was sent): {summary.failure}",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    if summary.figure_error is not None:
        print(f"rpic-can demo: --out: {summary.figure_error}", file=sys.stderr)
        return EXIT_FAILURE
    if summary.journal_error is not None:
        print(f"rpic-can demo: --journal: {summary.journal_error}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """``rpic-can demo ARGS``: parse ``argv`` (the arguments after ``demo``) and drive."""
    return run(build_parser().parse_args(argv))
