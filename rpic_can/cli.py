"""The ``rpic-can`` command line: ``run``, ``check-config``, ``demo``, ``replay``.

Exit codes: 0 success (including a clean stop on SIGTERM/SIGINT), 1 runtime failure (an
internal error in the loop, after the inactive request was sent; ``replay --check``: a tick
differs), 2 usage or configuration error, or a missing or malformed log (nothing was started).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from rpic_can.replay import Replay, ReplaySummary, ReplayTick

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


def _is_journal(path: Path) -> bool:
    from rpic_can.journal import looks_like_journal

    name = path.name.removesuffix(".1")
    return looks_like_journal(path) or name.endswith((".jsonl", ".json"))


def _cmd_replay(args: argparse.Namespace) -> int:
    from rpic_can.config import ConfigError, ServiceConfig, load_config
    from rpic_can.journal import JournalError, read_journal
    from rpic_can.replay import (
        BusLogError,
        has_torque_requests,
        read_bus_log,
        replay_bus_log,
        replay_journal,
    )

    out: Path | None = args.out
    if out is not None and out.suffix not in (".csv", ".jsonl"):
        print(f"--out: expected a .csv or .jsonl file, got {out}", file=sys.stderr)
        return EXIT_USAGE
    logs: list[Path] = args.log
    config: ServiceConfig | None = None
    try:
        if args.config is not None:
            config = load_config(args.config)
        if all(_is_journal(p) for p in logs):
            replay = replay_journal(read_journal(logs), config)
        elif len(logs) == 1:
            notes = []
            if config is None:
                config = ServiceConfig()
                notes.append("default configuration (give the daemon's with --config)")
            ticks = args.bus_ticks
            if ticks == "auto":
                ticks = "markers" if has_torque_requests(read_bus_log(logs[0])) else "rate"
            replay = replay_bus_log(read_bus_log(logs[0]), config, ticks, source_name=str(logs[0]))
            replay.summary.notes[:0] = notes
        else:
            print(
                "replay: give one bus log, or the files of one journal oldest first (PATH.1 PATH)",
                file=sys.stderr,
            )
            return EXIT_USAGE
    except (ConfigError, JournalError, BusLogError) as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE

    to_stdout = out is None and not args.check
    try:
        if out is not None:
            with out.open("w", encoding="utf-8", newline="") as fh:
                _write_ticks(replay, fh, "jsonl" if out.suffix == ".jsonl" else "csv")
        elif to_stdout:
            _write_ticks(replay, sys.stdout, "csv")
        else:
            for _ in replay:
                pass
    except (JournalError, BusLogError) as error:
        print(error, file=sys.stderr)
        if out is not None:
            print(f"{out}: incomplete", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        print(f"--out: cannot write {out}: {error.strerror}", file=sys.stderr)
        return EXIT_FAILURE
    summary = replay.summary
    report = sys.stderr if to_stdout else sys.stdout
    print("\n".join(_summary_lines(replay, out)), file=report)
    if args.check and summary.differs:
        first = summary.first_difference
        where = f"tick k={first.k} (t={first.t_s:.3f} s)" if first is not None else "final request"
        print(f"check failed: the first tick that differs is {where}", file=report)
        return EXIT_FAILURE
    return EXIT_OK


def _write_ticks(replay: Replay, fh: TextIO, fmt: str) -> None:
    from rpic_can.replay import TICK_COLUMNS, tick_row

    summary = replay.summary
    title = (
        f"rpic-can replay of {replay.source_name} ({summary.source}, "
        + ("exact: tick for tick" if summary.exact else "APPROXIMATE")
        + ")"
    )
    if fmt == "csv":
        for line in (title, *summary.notes):
            fh.write(f"# {line}\n")
        writer = csv.DictWriter(fh, fieldnames=TICK_COLUMNS, lineterminator="\n")
        writer.writeheader()
        for tick in replay:
            writer.writerow(tick_row(tick))
        return
    head = {"type": "replay", "title": title, "source": summary.source, "exact": summary.exact}
    fh.write(json.dumps({**head, "notes": list(summary.notes)}) + "\n")
    for tick in replay:
        fh.write(json.dumps({"type": "tick", **tick_row(tick)}) + "\n")
    fh.write(json.dumps({"type": "summary", **_summary_dict(summary)}) + "\n")


def _summary_dict(summary: ReplaySummary) -> dict[str, Any]:
    first = summary.first_difference
    return {
        "ticks": summary.ticks,
        "compared": summary.compared,
        "equal": summary.equal,
        "equal_fraction": None if math.isnan(summary.equal_fraction) else summary.equal_fraction,
        "status_compared": summary.status_compared,
        "status_equal": summary.status_equal,
        "active_equal": summary.active_equal,
        "torque_diff_max_nm": summary.torque_diff_max_nm,
        "torque_diff_rms_nm": None
        if math.isnan(summary.torque_diff_rms_nm)
        else summary.torque_diff_rms_nm,
        "final_match": summary.final_match,
        "first_difference_k": None if first is None else first.k,
        "notes": list(summary.notes),
    }


def _describe_tick(t: ReplayTick) -> str:
    replayed = f"{t.state.name.lower()}, {t.torque_nm:g} N·m active {int(t.active)}"
    logged = (
        "none"
        if t.logged_torque_nm is None
        else f"{t.logged_torque_nm:g} N·m active {int(bool(t.logged_active))}"
    )
    text = f"k={t.k} t={t.t_s:.3f} s: replayed {replayed} [{t.data.hex()}], logged {logged}"
    if t.logged_data is not None:
        text += f" [{t.logged_data.hex()}]"
    if t.request_match is not False and t.status_match is False:
        text += " (the status frame differs)"
    return text


def _summary_lines(replay: Replay, out: Path | None) -> list[str]:
    s = replay.summary
    kind = "exact: tick for tick" if s.exact else "APPROXIMATE"
    lines = [f"replay of {replay.source_name} ({s.source}, {kind}): {s.ticks} ticks"]
    lines += [f"  {note}" for note in s.notes]
    if s.compared:
        what = "bytes" if s.source == "journal" else "torque and active bit"
        lines.append(
            f"  requests equal to the record ({what}): {s.equal} of {s.compared} "
            f"({100.0 * s.equal_fraction:.1f} %)"
        )
        if s.equal < s.compared:
            lines.append(
                f"  active bit equal on {s.active_equal} of {s.compared} ticks; torque differs by "
                f"at most {s.torque_diff_max_nm:g} N·m (rms {s.torque_diff_rms_nm:.2f} N·m)"
            )
    else:
        lines.append("  no request in the record to compare with")
    if s.status_compared:
        lines.append(f"  status frames equal: {s.status_equal} of {s.status_compared}")
    if s.final_match is not None:
        lines.append(f"  final inactive request: {'equal' if s.final_match else 'DIFFERS'}")
    if s.first_difference is not None:
        lines.append(f"  first differing tick: {_describe_tick(s.first_difference)}")
    if out is not None:
        lines.append(f"  ticks written to {out}")
    return lines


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

    replay = sub.add_parser(
        "replay",
        help="re-run fusion, design and control offline over a tick journal or a bus log",
        description="Re-run the service's decisions tick by tick over a tick journal (exact; "
        "the daemon writes one with [journal] path) or a bus log that python-can reads "
        "(candump -L .log, .asc, .blf: approximate) and compare them with what was sent. "
        "See docs/replay.md.",
    )
    replay.add_argument(
        "log",
        type=Path,
        nargs="+",
        metavar="LOG",
        help="a journal (a rotated one as PATH.1 PATH, oldest first) or one bus log",
    )
    replay.add_argument(
        "--config",
        type=Path,
        default=None,
        help="TOML configuration (default: the journal's own; for a bus log: the defaults)",
    )
    replay.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the ticks to FILE.csv or FILE.jsonl (default: CSV on stdout)",
    )
    replay.add_argument(
        "--check",
        action="store_true",
        help="exit 1 if any tick differs from the record, naming the first",
    )
    replay.add_argument(
        "--bus-ticks",
        choices=("auto", "markers", "rate"),
        default="auto",
        help="bus log only: ticks from the daemon's TORQUE_REQUEST frames (markers) or at "
        "the configured rate; auto: markers when the log has any",
    )
    replay.set_defaults(func=_cmd_replay)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
