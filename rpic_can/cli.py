"""The ``rpic-can`` command line: ``run``, ``check-config``, ``demo``, ``replay``.

Exit codes: 0 success (including a clean stop on SIGTERM/SIGINT), 1 runtime failure (an
internal error in the loop, after the inactive request was sent; ``replay --check``: a tick
differs), 2 usage or configuration error, or a missing or malformed log (nothing was started).

``replay`` in particular: 0 done (with ``--check``: every compared tick equal); 1 ``--check``
found a tick that differs, or the ``--out`` file could not be written to the end; 2 a bad
option, a missing, empty, directory or malformed log (journal timestamps going back, a plain
``candump`` log without ``-L``, …), a log with no tick in it, or ``--check`` with nothing to
compare (a bus log without the daemon's requests): one line on stderr names the file or option
and why. A last line cut short is a warning (stderr, and counted in the summary), not an error.
When the reader of stdout goes away (``rpic-can replay J | head``) the CSV stops quietly with
exit 141 (128 + SIGPIPE, what a shell reports for ``cat`` or ``seq`` in its place); with
``--check`` or ``--out`` the exit status stays the verdict. Ctrl-C: 130.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import logging
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from collections.abc import Iterable

    from rpic_can.replay import BusLog, BusTicks, Replay, ReplaySummary, ReplayTick

__all__ = ["main"]

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


_SYSLOG_PRIORITY = {
    logging.DEBUG: 7,
    logging.INFO: 6,
    logging.WARNING: 4,
    logging.ERROR: 3,
    logging.CRITICAL: 2,
}
"""sd-daemon(3) priority of each logging level (journald reads a ``<N>`` line prefix)."""


class _JournaldFormatter(logging.Formatter):
    """Prefixes each line with its syslog priority ``<N>``, so that journald files an error as
    an error (``journalctl -p err``), not as the stream's default level (info)."""

    def format(self, record: logging.LogRecord) -> str:
        priority = _SYSLOG_PRIORITY.get(record.levelno, 6 if record.levelno < 30 else 3)
        return "\n".join(f"<{priority}>{line}" for line in super().format(record).splitlines())


def under_journald() -> bool:
    """True when stderr is a journald stream (systemd sets ``JOURNAL_STREAM`` to its
    ``device:inode``; a redirected stderr no longer matches it)."""
    stream = os.environ.get("JOURNAL_STREAM", "")
    try:
        device, inode = (int(part) for part in stream.split(":"))
        info = os.fstat(sys.stderr.fileno())
    except (ValueError, OSError):
        return False
    return (info.st_dev, info.st_ino) == (device, inode)


def _setup_logging(verbose: bool) -> None:
    # One line per state change or fault; no timestamps: journald adds its own.
    fmt = "%(levelname)s %(name)s: %(message)s"
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_JournaldFormatter(fmt) if under_journald() else logging.Formatter(fmt))
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, handlers=[handler])
    # The rerun SDK's own log lines (its Rust logger) are coloured even into a pipe: into the
    # systemd journal or a log file they would carry escape codes. It honours NO_COLOR, read
    # when it starts (after this); a user's own setting stays.
    if not _is_terminal(sys.stderr):
        os.environ.setdefault("NO_COLOR", "1")


def _is_terminal(stream: object) -> bool:
    try:
        return bool(stream.isatty())  # type: ignore[attr-defined]
    except (AttributeError, ValueError, OSError):
        return False


def _cmd_check_config(args: argparse.Namespace) -> int:
    """Validate the file, then make every start-up check of ``run`` that needs no bus."""
    from rpic_can.config import ConfigError, load_config
    from rpic_can.service import preflight

    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE
    try:
        warnings = preflight(config)
    except (ValueError, RuntimeError, OSError) as error:
        print(f"{args.config}: run would not start: {error}", file=sys.stderr)
        return EXIT_USAGE
    for warning in warnings:
        print(f"{args.config}: warning: {warning}", file=sys.stderr)
    security = "classic frames (no authentication)"
    if config.security.mode == "secoc":
        from rpic_can.keys import key_check_value, key_file_path, load_key_file

        slots = load_key_file(key_file_path(config.security.key_file))  # preflight read it
        security = (
            f"secoc, {config.security.mac_bits}-bit authenticator, key kcv "
            f"{key_check_value(slots.current)}"
            + ("" if slots.previous is None else f" + previous {key_check_value(slots.previous)}")
        )
    print(
        f"{args.config}: ok ({config.bus.interface} {config.bus.channel}, "
        f"{config.loop.rate_hz:g} Hz, control every {config.loop.control_period_s:g} s, "
        f"sensors {' '.join(config.sensor_names)}, {security})"
        + (f", {len(warnings)} warning(s)" if warnings else "")
    )
    return EXIT_OK


def _cmd_keygen(args: argparse.Namespace) -> int:
    """Write a new key file, rotate one, or export a message's derived key; never print a key."""
    from rpic_can.keys import KeyFileError, key_check_value, load_key_file, write_key_file

    if args.out is not None and args.derive is None:
        print("keygen: --out is for --derive MESSAGE (the message's key file)", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.derive is not None:
            if args.out is None:
                print("keygen: --derive needs --out FILE for the message's key", file=sys.stderr)
                return EXIT_USAGE
            from rpic_can.codec import Codec

            names = [spec.name for spec in Codec().specs]
            if args.derive not in names:
                print(
                    f"keygen: --derive {args.derive!r} is not a message of the DBC "
                    f"({', '.join(names)})",
                    file=sys.stderr,
                )
                return EXIT_USAGE
            slots = load_key_file(args.path)
            derived = slots.derived(args.derive)
            write_key_file(args.out, key=derived[0])
            print(
                f"{args.out}: the key of {args.derive} (kcv {key_check_value(derived[0])}), "
                f"derived from {args.path}'s current key; give it to that message's sender only"
            )
            return EXIT_OK
        slots = write_key_file(args.path, rotate=args.rotate)
    except KeyFileError as error:
        print(f"keygen: {error}", file=sys.stderr)
        return EXIT_USAGE
    what = "rotated: new current key" if args.rotate else "new key"
    previous = (
        f", previous kcv {key_check_value(slots.previous)} kept in slot 2"
        if slots.previous is not None
        else ""
    )
    print(f"{args.path}: {what}, kcv {key_check_value(slots.current)}{previous} (mode 0600)")
    return EXIT_OK


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT)
"""Signals that end ``run`` cleanly: the loop stops after its tick and sends the inactive
request. (SIGHUP usually means "reload": this daemon has nothing to reload and stops, so that
a hang-up never leaves an active request behind.)"""


def _cmd_run(args: argparse.Namespace) -> int:
    from rpic_can.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE
    if args.duration is not None and args.duration < config.loop.tick_s:
        print(
            f"--duration: {args.duration:g} s is shorter than one tick ({config.loop.tick_s:g} s "
            f"at loop.rate_hz {config.loop.rate_hz:g})",
            file=sys.stderr,
        )
        return EXIT_USAGE
    from rpic_can.service import CruiseService

    try:
        service = CruiseService(config)
    except (OSError, ValueError, RuntimeError) as error:
        print(f"cannot start: {error}", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as error:  # never a silent exit (systemd would restart it in a loop)
        logging.getLogger("rpic_can").exception("cannot start: %s", error)
        return EXIT_FAILURE
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: service.stop())
    try:
        service.run(args.duration)
    except Exception:
        return EXIT_FAILURE  # already logged; the inactive request was sent
    return EXIT_OK


EXTENSION_GROUP = "rpic_can.commands"
"""Entry-point group of commands other packages add to ``rpic-can`` (``demo``: the simulator's,
``sim.demo_cli:main``). The service package never imports them: ``rpic-can run`` works where
only ``rpic_can`` is installed."""


def _cmd_extension(args: argparse.Namespace) -> int:
    """Run a command another package provides (its own parser takes the arguments)."""
    from importlib.metadata import entry_points

    found = entry_points(group=EXTENSION_GROUP, name=args.command)
    why = f"no package here provides it (entry point {EXTENSION_GROUP}:{args.command})"
    main: Callable[[list[str]], int] | None = None
    for point in found:
        try:
            main = point.load()
        except ImportError as error:
            why = f"{point.value} cannot be imported: {error}"
        break
    if main is None:
        print(
            f"rpic-can {args.command}: not available: {why}; it comes with the simulator "
            "(sim/) of the rpic_can source tree: pip install . from a checkout",
            file=sys.stderr,
        )
        return EXIT_USAGE
    return main(list(args.arguments))


def _is_journal(path: Path) -> bool:
    from rpic_can.journal import looks_like_journal

    name = path.name.removesuffix(".1")
    return looks_like_journal(path) or name.endswith((".jsonl", ".json", ".jsonl.gz"))


def _out_files(out: Path) -> tuple[Path, Path | None]:
    """The file ``--out`` names (a symbolic link's target) and the ``.partial`` file it is
    written to first, or None for a device or a pipe, which is written directly."""
    target = out.resolve() if out.is_symlink() else out
    if target.exists() and not target.is_file():
        return target, None
    return target, target.with_name(target.name + ".partial")


def _not_written(out: Path, partial: Path | None) -> str:
    """What a replay that stopped half-way left of its ``--out``."""
    if partial is None:
        return f"{out}: incomplete"
    kept = f"; the ticks replayed before it are in {partial}" if partial.exists() else ""
    return f"{out}: not written (a previous {out.name} is unchanged){kept}"


def _cmd_replay(args: argparse.Namespace) -> int:
    from itertools import chain

    from tqdm import tqdm

    from rpic_can.config import ConfigError, ServiceConfig, load_config
    from rpic_can.journal import Journal, JournalError, read_journal
    from rpic_can.replay import (
        BusLogError,
        has_torque_requests,
        read_bus_log,
        replay_bus_log,
        replay_journal,
    )

    broken_pipe = 128 + signal.SIGPIPE  # what a shell reports for a tool killed by SIGPIPE
    interrupted = 128 + signal.SIGINT
    out: Path | None = args.out
    logs: list[Path] = args.log
    problem = _replay_usage_problem(args)
    if problem is not None:
        print(problem, file=sys.stderr)
        return EXIT_USAGE
    config: ServiceConfig | None = None
    journal: Journal | None = None
    bus_log: BusLog | None = None
    bus_ticks = ""
    try:
        if args.config is not None:
            try:
                config = load_config(args.config)
            except ConfigError as error:
                print(f"--config: {error}", file=sys.stderr)
                return EXIT_USAGE
        if all(_is_journal(p) for p in logs):
            journal = read_journal(logs)
            replay = replay_journal(journal, config)
        else:
            notes = []
            if config is None:
                config = ServiceConfig()
                notes.append("default configuration (give the daemon's with --config)")
            mode: BusTicks = args.bus_ticks
            if args.bus_ticks in (None, "auto"):
                mode = "markers" if has_torque_requests(read_bus_log(logs[0])) else "rate"
            bus_log, bus_ticks = read_bus_log(logs[0]), mode
            replay = replay_bus_log(bus_log, config, mode, source_name=str(logs[0]))
            replay.summary.notes[:0] = notes
    except (ConfigError, JournalError, BusLogError) as error:
        print(error, file=sys.stderr)
        return EXIT_USAGE

    to_stdout = out is None and not args.check
    target, partial = _out_files(out) if out is not None else (Path(), None)
    # Progress on stderr, only when it is a terminal (disable=None); a journal's size in lines
    # bounds its ticks, a bus log's count is not known before it has been read.
    total = journal.line_count() if journal is not None and sys.stderr.isatty() else None
    bar = tqdm(
        replay,
        total=total or None,
        desc="replay",
        unit=" ticks",
        disable=None,
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
    )
    try:
        with bar:
            replayed = iter(bar)
            first = next(replayed, None)
            if first is None:
                _emit(sys.stderr, [f"warning: {w}" for w in replay.summary.warnings])
                print(_nothing_to_replay(replay, bus_log, bus_ticks), file=sys.stderr)
                return EXIT_USAGE
            rows = chain([first], replayed)
            if out is not None:
                # A file is written beside itself and renamed over the old one only when whole:
                # a replay that fails half-way leaves the previous --out as it was. (A device or
                # a pipe is written as it goes.)
                try:
                    fh = (partial or target).open("w", encoding="utf-8", newline="")
                except PermissionError:
                    # A file one may write in a folder one may not: written in place, as before.
                    partial = None
                    try:
                        fh = target.open("w", encoding="utf-8", newline="")
                    except OSError as error:
                        print(f"--out: cannot write {target}: {error.strerror}", file=sys.stderr)
                        return EXIT_USAGE
                except OSError as error:
                    written = partial or target
                    print(f"--out: cannot write {written}: {error.strerror}", file=sys.stderr)
                    return EXIT_USAGE
                try:
                    with fh:
                        _write_ticks(replay, rows, fh, "jsonl" if out.suffix == ".jsonl" else "csv")
                except OSError:
                    if partial is not None:  # a full disk: the partial ticks are not kept
                        with contextlib.suppress(OSError):
                            partial.unlink()
                    raise
                if partial is not None:
                    if target.exists():  # the new file takes the old one's permissions
                        with contextlib.suppress(OSError):
                            os.chmod(partial, target.stat().st_mode & 0o7777)
                    os.replace(partial, target)
            elif to_stdout:
                _write_ticks(replay, rows, sys.stdout, "csv")
                sys.stdout.flush()
            else:
                for _ in rows:
                    pass
    except (JournalError, BusLogError) as error:
        print(error, file=sys.stderr)
        if out is not None:
            print(_not_written(out, partial), file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        if not to_stdout:
            print(f"--out: cannot write {out}: the reading end of the pipe closed", file=sys.stderr)
            return EXIT_FAILURE
        # The reader stopped reading (`| head`): stop quietly, as `cat` or `seq` would.
        _silence(sys.stdout)
        return broken_pipe
    except OSError as error:
        what = f"--out: cannot write {out}" if out is not None else "replay"
        kept = f" (a previous {out.name} is unchanged)" if out and partial is not None else ""
        print(f"{what}: {error.strerror or error}{kept}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(
            "replay: interrupted" + (f"; {_not_written(out, partial)}" if out else ""),
            file=sys.stderr,
        )
        return interrupted

    summary = replay.summary
    report = sys.stderr if to_stdout else sys.stdout
    lines = _summary_lines(replay, out)
    rc, verdict = EXIT_OK, ""
    if args.check and summary.compared == 0:
        rc = EXIT_USAGE
        verdict = (
            f"check failed: nothing to compare: no tick of {replay.source_name} has a recorded "
            "request (a log of the daemon's inputs only?)"
        )
    elif args.check and summary.differs:
        rc = EXIT_FAILURE
        first_bad = summary.first_difference
        where = (
            f"tick k={first_bad.k} (t={first_bad.t_s:.3f} s)"
            if first_bad is not None
            else "final request"
        )
        verdict = f"check failed: the first tick that differs is {where}"
    # A closed stdout or stderr (`| head`) does not change the verdict: the exit status says it.
    _emit(report, lines)
    if report is not sys.stderr:
        _emit(sys.stderr, [f"warning: {w}" for w in summary.warnings])
    if rc != EXIT_OK:
        _emit(sys.stderr if rc == EXIT_USAGE else report, [verdict])
    return rc


def _replay_usage_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with ``replay``'s options, found before any file is read (None: nothing)."""
    logs: list[Path] = args.log
    out: Path | None = args.out
    journals = [_is_journal(p) for p in logs]
    if not all(journals) and len(logs) > 1:
        return "replay: give one bus log, or the files of one journal oldest first (PATH.1 PATH)"
    if all(journals) and args.bus_ticks is not None:
        return (
            f"--bus-ticks: for a bus log only; {logs[0]} is a tick journal, whose ticks are "
            "known (leave --bus-ticks out)"
        )
    if out is None:
        return None
    if out.is_dir():
        return f"--out: {out} is a directory; name a .csv or .jsonl file"
    if out.suffix not in (".csv", ".jsonl"):
        return f"--out: expected a .csv or .jsonl file, got {out}"
    if not out.parent.is_dir():
        what = "not a directory" if out.parent.exists() else "no such directory"
        return f"--out: cannot write {out}: {out.parent}: {what}"
    for log in logs:
        if log.exists() and out.resolve() == log.resolve():
            return f"--out: {out} is the log being replayed; it would be overwritten"
    return None


def _nothing_to_replay(replay: Replay, bus_log: BusLog | None, bus_ticks: str) -> str:
    """Why a replay has not a single tick (the journal's, or the bus log's and its --bus-ticks)."""
    name = replay.source_name
    if bus_log is None:
        return (
            f"{name}: nothing to replay: the journal holds no tick (a header only: the daemon "
            "ended before its first tick, or the file was copied at its start)"
        )
    if bus_log.frames_read == 0:
        return f"{name}: nothing to replay: no CAN data frame in it"
    if bus_ticks == "markers":
        return (
            f"{name}: nothing to replay: no TORQUE_REQUEST frame of the daemon to mark a tick "
            "(replay at the configured rate with --bus-ticks rate)"
        )
    return (
        f"{name}: nothing to replay: its frames span less than one tick "
        f"({replay.config.loop.tick_s:g} s)"
    )


def _emit(stream: TextIO, lines: Sequence[str]) -> None:
    """Print ``lines`` to ``stream``; a closed pipe ends the output quietly."""
    if not lines:
        return
    try:
        for line in lines:
            print(line, file=stream)
        stream.flush()
    except BrokenPipeError:
        _silence(stream)


def _silence(stream: TextIO) -> None:
    """Point a stream whose pipe has closed at /dev/null, so that the interpreter's last flush
    does not fail again (the recipe of Python's ``signal`` documentation)."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # not a real file (a test's capture): nothing to silence
        pass


def _write_ticks(replay: Replay, ticks: Iterable[ReplayTick], fh: TextIO, fmt: str) -> None:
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
        for tick in ticks:
            writer.writerow(tick_row(tick))
        return
    head = {"type": "replay", "title": title, "source": summary.source, "exact": summary.exact}
    fh.write(json.dumps({**head, "notes": list(summary.notes)}) + "\n")
    for tick in ticks:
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
        "warnings": list(summary.warnings),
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
    if t.request_match is not False and t.decision_match is False:
        text += (
            " (the decision differs from the journal's: its gate state, latched fault, trusted "
            "sensors, forced faults or overrun count; replayed: fault "
            f"{t.fault.name.lower()}, trusted mask {t.trusted_mask:05b})"
        )
    return text


def _summary_lines(replay: Replay, out: Path | None) -> list[str]:
    s = replay.summary
    kind = "exact: tick for tick" if s.exact else "APPROXIMATE"
    lines = [f"replay of {replay.source_name} ({s.source}, {kind}): {s.ticks} ticks"]
    lines += [f"  {note}" for note in s.notes]
    if s.warnings:
        count = f"{len(s.warnings)} warning" + ("s" if len(s.warnings) > 1 else "")
        lines.append(f"  {count} about the input (tolerated):")
        lines += [f"  warning: {w}" for w in s.warnings]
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


def _positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from rpic_can import __version__

    parser = argparse.ArgumentParser(
        prog="rpic-can",
        description="Resilient parameter-invariant cruise control over SocketCAN.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser(
        "run",
        help="run the service on the configured bus",
        description="Run the service on the configured bus until SIGTERM, SIGINT, SIGHUP or "
        "SIGQUIT (each ends on the inactive request) or --duration.",
    )
    run.add_argument("--config", type=Path, required=True, help="TOML configuration file")
    run.add_argument(
        "--duration",
        type=_positive_seconds,
        default=None,
        help="stop after this many seconds (default: never)",
    )
    run.set_defaults(func=_cmd_run)

    check = sub.add_parser(
        "check-config",
        help="validate a configuration file and exit",
        description="Validate a configuration file and make every start-up check of `run` that "
        "needs no bus (numeric path, DBC limits, telemetry sinks, journal path). Exit 0 when "
        "`run` would start (warnings name what it would switch off), 2 when it would not.",
    )
    check.add_argument("config", type=Path)
    check.set_defaults(func=_cmd_check_config)

    keygen = sub.add_parser(
        "keygen",
        help="make, rotate or derive the key file of authenticated frames (docs/security.md)",
        description="Write a new AES-128 master key to PATH (mode 0600, never over an existing "
        "file); --rotate puts a new current key before PATH's current one (frames signed with "
        "either verify until the old one is dropped by the next rotation); --derive MESSAGE "
        "--out FILE writes MESSAGE's own key, derived from PATH's current key, for the ECU that "
        "sends it. Keys are never printed: only their check values (kcv).",
    )
    keygen.add_argument("path", type=Path, metavar="PATH")
    mode = keygen.add_mutually_exclusive_group()
    mode.add_argument("--rotate", action="store_true", help="rotate PATH's key")
    mode.add_argument("--derive", metavar="MESSAGE", default=None, help="a DBC message name")
    keygen.add_argument("--out", type=Path, default=None, help="with --derive: the key file")
    keygen.set_defaults(func=_cmd_keygen)

    demo = sub.add_parser(
        "demo",
        help="drive a simulated car on a virtual bus (no hardware) and summarise; "
        "`rpic-can demo --help` for its options (provided by the simulator, sim/)",
        add_help=False,
    )
    demo.add_argument("arguments", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    demo.set_defaults(func=_cmd_extension)

    replay = sub.add_parser(
        "replay",
        help="re-run fusion, design and control offline over a tick journal or a bus log",
        description="Re-run the service's decisions tick by tick over a tick journal (exact; "
        "the daemon writes one with [journal] path) or a bus log that python-can reads "
        "(candump -L .log, .asc, .blf: approximate) and compare them with what was sent. "
        "See docs/replay.md.",
        epilog="Exit status: 0 done (--check: every compared tick equal); 1 --check found a "
        "tick that differs, or --out could not be written to the end; 2 a bad option or a "
        "missing, empty or malformed log, or --check with nothing to compare; 141 stdout "
        "closed while the CSV went there (| head); 130 interrupted.",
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
        help="exit 1 if any tick differs from the record, naming the first; exit 2 if "
        "nothing could be compared",
    )
    replay.add_argument(
        "--bus-ticks",
        choices=("auto", "markers", "rate"),
        default=None,
        help="bus log only (refused with a journal): ticks from the daemon's TORQUE_REQUEST "
        "frames (markers) or at the configured rate; auto (the default): markers when the log "
        "has any",
    )
    replay.set_defaults(func=_cmd_replay)
    return parser


EXTENSION_COMMANDS = ("demo",)
"""Commands whose arguments their own package's parser takes (see :data:`EXTENSION_GROUP`)."""


def main(argv: Sequence[str] | None = None) -> int:
    given = list(sys.argv[1:] if argv is None else argv)
    # `rpic-can [-v] demo ARGS...`: ARGS go to the demo's own parser untouched (argparse
    # would take an option such as --help after the command name for its own).
    head = 0
    while head < len(given) and given[head] in ("-v", "--verbose"):
        head += 1
    if head < len(given) and given[head] in EXTENSION_COMMANDS:
        _setup_logging(head > 0)
        command = argparse.Namespace(command=given[head], arguments=given[head + 1 :])
        return _cmd_extension(command)
    args = build_parser().parse_args(given)
    _setup_logging(args.verbose)
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
