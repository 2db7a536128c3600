"""The ``rpic-can`` command line: ``run``, ``check-config``, ``demo``.

Exit codes: 0 success (including a clean stop on SIGTERM/SIGINT), 1 runtime failure (an
internal error in the loop, after the inactive request was sent), 2 usage or configuration
error (nothing was started).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main"]

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


def _setup_logging(verbose: bool) -> None:
    # One line per state change or fault; no timestamps: journald adds its own.
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def _cmd_check_config(args: argparse.Namespace) -> int:
    from rpic_can.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE
    print(
        f"{args.config}: ok ({config.bus.interface} {config.bus.channel}, "
        f"{config.loop.rate_hz:g} Hz, control every {config.loop.control_period_s:g} s, "
        f"sensors {' '.join(config.sensor_names)})"
    )
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    from rpic_can.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE
    from rpic_can.service import CruiseService

    try:
        service = CruiseService(config)
    except (OSError, ValueError, RuntimeError) as error:
        print(f"cannot start: {error}", file=sys.stderr)
        return EXIT_FAILURE
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: service.stop())
    try:
        service.run(args.duration)
    except Exception:
        return EXIT_FAILURE  # already logged; the inactive request was sent
    return EXIT_OK


def _cmd_demo(args: argparse.Namespace) -> int:
    from sim.demo import parse_attack, run_demo

    try:
        attacks = tuple(parse_attack(a) for a in args.attack)
    except ValueError as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE
    if args.duration <= 0:
        print(f"--duration: must be > 0, got {args.duration}", file=sys.stderr)
        return EXIT_USAGE
    summary = run_demo(
        args.duration,
        out_dir=args.out,
        attacks=attacks,
        seed=args.seed,
        record=not args.no_rrd,
        figure=not args.no_png,
    )
    print("\n".join(summary.lines()))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rpic-can",
        description="Resilient parameter-invariant cruise control over SocketCAN.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run the service on the configured bus")
    run.add_argument("--config", type=Path, required=True, help="TOML configuration file")
    run.add_argument(
        "--duration", type=float, default=None, help="stop after this many seconds (default: never)"
    )
    run.set_defaults(func=_cmd_run)

    check = sub.add_parser("check-config", help="validate a configuration file and exit")
    check.add_argument("config", type=Path)
    check.set_defaults(func=_cmd_check_config)

    demo = sub.add_parser(
        "demo",
        help="drive a simulated car on a virtual bus (no hardware) and summarise",
        description="The service and a simulated vehicle ECU on python-can's virtual bus, in "
        "one process. Writes OUT/demo.rrd and OUT/demo.png.",
    )
    demo.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    demo.add_argument(
        "--attack",
        action="append",
        default=[],
        metavar="SENSOR:KIND:MAG",
        help="compromise a sensor from t=10 s, e.g. FL:bias:3 or GNSS:ramp:0.5 (repeatable)",
    )
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    demo.add_argument("--no-rrd", action="store_true", help="do not record telemetry")
    demo.add_argument("--no-png", action="store_true", help="do not draw the figure")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
