"""Re-run the service's decisions offline, tick by tick, from a tick journal or a bus log.

From a tick journal (:mod:`rpic_can.journal`) the replay is exact: a fresh
:class:`~rpic_can.loop.ControlLoop` — the daemon's own tick — built from the configuration in
the journal's header (or one given instead) is stepped with each tick's input as journaled (its
time, how late it started, the drained frames with their receive stamps), and its sends are
answered with the journaled send results; skipped deadlines, forced faults (loop overrun before
the tick, send failures after it), counters and status frames then follow from the same code.
Nothing on that path reads a clock or draws a random number (the controller's start-up
excitation is a fixed pattern), so the replayed frames and decisions equal the journaled ones
byte for byte, and any difference means the inputs, the configuration or the code differ from
what the daemon ran. Floating-point results can
differ in the last bits across numpy/BLAS builds or CPUs; the header records the versions and
the replay says when they differ.

From a plain bus log (candump ``-L`` ``.log``, ``.asc``, ``.blf``, anything
:class:`can.LogReader` reads) the replay is approximate: the log does not say which frames each
tick drained, when exactly each tick ran, or which faults the loop forced. Ticks are then
reconstructed either from the daemon's own TORQUE_REQUEST frames as tick markers (the frames
logged before the k-th request make up tick k, evaluated at that request's timestamp; none
before the first request, as the daemon drops what arrived before its first deadline) or at the
configured rate from the first frame; frames on the daemon's own ids (TORQUE_REQUEST,
RPIC_STATUS) are not fed. The faults the loop forced (loop overrun, send failures, internal
error) are taken from the daemon's RPIC_STATUS frames when the log has them: a status frame
reporting one while the replay is not in FAULT forces it before the next tick (so up to a status
period late), unless the replay left that fault less than a status period ago (see
:func:`_forced_from_status`). The replayed request is compared with the request seen on the
bus at that tick (its signals: torque and active bit) and the share of equal ticks reported.

The replay functions are pure (no clock, no bus, no output: a caller shows progress by wrapping
the iteration); :func:`read_bus_log` is the only reader here.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import math
import re
import typing
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

from pydantic import BaseModel

from rpic_can.codec import Codec, default_dbc_path
from rpic_can.config import ServiceConfig, parse_config
from rpic_can.journal import (
    DroppedFrame,
    Frame,
    Journal,
    JournalHeader,
    TickEntry,
    current_environment,
    file_sha256,
)
from rpic_can.loop import ControlLoop, TickInput, TickOutput, skipped_deadlines
from rpic_can.safety import FaultCode, GateState
from rpic_can.validity import is_classic_data_frame

if TYPE_CHECKING:
    import can

__all__ = [
    "MAX_GAP_S",
    "MAX_STEP_BACK_S",
    "TICK_COLUMNS",
    "BusFrame",
    "BusLog",
    "BusLogError",
    "BusTicks",
    "Replay",
    "ReplaySummary",
    "ReplayTick",
    "has_torque_requests",
    "header_config",
    "read_bus_log",
    "replay_bus_log",
    "replay_journal",
    "tick_row",
]

BusTicks = Literal["markers", "rate"]
"""How a bus log's ticks are found: the daemon's TORQUE_REQUEST frames, or the configured rate."""

TICK_COLUMNS: Final = (
    "k",
    "time_s",
    "t_s",
    "frames",
    "forced",
    "state",
    "fault",
    "trusted_mask",
    "estimate_mps",
    "alpha",
    "reference_mps",
    "set_speed_mps",
    "applied_nm",
    "torque_nm",
    "active",
    "logged_torque_nm",
    "logged_active",
    "match",
    "status_match",
    "decision_match",
    "request_hex",
    "logged_hex",
)
"""The per-tick output columns (CSV header; JSON Lines keys)."""


class BusLogError(ValueError):
    """A bus log cannot be read; the message names the file and the frame."""


@dataclass(frozen=True)
class BusFrame:
    """A classic 11-bit frame from a bus log: id, payload and timestamp (s, the log's clock)."""

    arbitration_id: int
    data: bytes
    timestamp_s: float


@dataclass(frozen=True)
class ReplayTick:
    """What the service decides on one replayed tick, and how it compares with the record.

    Attributes:
        k: tick index (journal: the daemon's; bus log: counted from 0).
        time_s: the tick's time (journal: monotonic s; bus log: the log's timestamps).
        t_s: seconds since the first replayed tick.
        frames: frames fed this tick.
        forced: faults forced this tick, e.g. ``("loop_overrun@before",)``.
        state, fault, trusted_mask, estimate_mps, alpha, reference_mps, set_speed_mps,
        applied_nm: as in :class:`~rpic_can.cruise.TickResult` (trusted sensors as status bits).
        torque_nm, active: the replayed torque request.
        data: the replayed TORQUE_REQUEST payload.
        logged_torque_nm, logged_active, logged_data: the request the record holds for this
            tick (None when it holds none, or a bus frame could not be decoded).
        request_match: journal: the payloads are equal; bus log: torque and active bit are
            equal; None when there is nothing to compare.
        status_match: journal, on status ticks: the RPIC_STATUS payloads are equal (and a
            status frame is due exactly on the ticks the journal has one); else None.
        decision_match: journal: the tick index, gate state, latched fault, trusted sensors,
            forced faults and overrun count equal the journal's; else None.
    """

    k: int
    time_s: float
    t_s: float
    frames: int
    forced: tuple[str, ...]
    state: GateState
    fault: FaultCode
    trusted_mask: int
    estimate_mps: float
    alpha: float
    reference_mps: float
    set_speed_mps: float
    applied_nm: float
    torque_nm: float
    active: bool
    data: bytes
    logged_torque_nm: float | None
    logged_active: bool | None
    logged_data: bytes | None
    request_match: bool | None
    status_match: bool | None = None
    decision_match: bool | None = None

    @property
    def matches(self) -> bool | None:
        """False if anything compared differs, True if all compared is equal, None if none."""
        compared = (self.request_match, self.status_match, self.decision_match)
        verdicts = [v for v in compared if v is not None]
        return all(verdicts) if verdicts else None


@dataclass
class ReplaySummary:
    """Counts over a replay, filled in as its ticks are produced.

    Attributes:
        source: ``journal`` or ``bus-log``.
        exact: whether equality is expected tick for tick (a journal from its first segment).
        notes: what the reader should know (approximations, version differences).
        warnings: what was wrong with the input but tolerated (a last line cut short, a
            journal without its ``end`` record).
        ticks: ticks replayed; compared / equal: ticks with a record to compare / equal to it.
        status_compared / status_equal: the same for the status frames (journal only).
        active_equal: compared ticks whose active bit equals the record's.
        torque_diff_max_nm / torque_diff_rms_nm: the largest and the rms difference between
            the replayed and the recorded torque over the compared ticks (N·m).
        first_difference: the first tick that differs, if any.
        final_match: journal: the shutdown request equals the replayed one (None: not in it).
        clean_stop: journal: the run stopped cleanly (not an internal error, not killed).
    """

    source: Literal["journal", "bus-log"]
    exact: bool
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    ticks: int = 0
    compared: int = 0
    equal: int = 0
    status_compared: int = 0
    status_equal: int = 0
    active_equal: int = 0
    torque_diff_max_nm: float = 0.0
    _torque_diff_sq: float = 0.0
    first_difference: ReplayTick | None = None
    final_match: bool | None = None
    clean_stop: bool = False

    @property
    def equal_fraction(self) -> float:
        """Share of the compared ticks whose request equals the record (NaN if none)."""
        return self.equal / self.compared if self.compared else math.nan

    @property
    def torque_diff_rms_nm(self) -> float:
        """Root-mean-square torque difference over the compared ticks (N·m; NaN if none)."""
        return math.sqrt(self._torque_diff_sq / self.compared) if self.compared else math.nan

    @property
    def differs(self) -> bool:
        """Whether any compared tick (or, after a clean stop, the final request) differs."""
        final_bad = self.final_match is False and self.clean_stop
        return self.first_difference is not None or final_bad

    def count(self, tick: ReplayTick) -> None:
        self.ticks += 1
        if tick.request_match is not None:
            self.compared += 1
            self.equal += tick.request_match
            self.active_equal += tick.active == tick.logged_active
            if tick.logged_torque_nm is not None:
                diff = abs(tick.torque_nm - tick.logged_torque_nm)
                self.torque_diff_max_nm = max(self.torque_diff_max_nm, diff)
                self._torque_diff_sq += diff * diff
        if tick.status_match is not None:
            self.status_compared += 1
            self.status_equal += tick.status_match
        if tick.matches is False and self.first_difference is None:
            self.first_difference = tick


class Replay:
    """One pass over a replay: iterate it for the :class:`ReplayTick` rows, in order.

    Attributes:
        summary: counts so far; complete once the iteration has ended.
        config: the configuration replayed with.
        source_name: what was replayed (file names), for headers.
    """

    def __init__(
        self,
        ticks: Iterator[ReplayTick],
        summary: ReplaySummary,
        config: ServiceConfig,
        source_name: str,
    ) -> None:
        self._ticks = ticks
        self.summary = summary
        self.config = config
        self.source_name = source_name

    def __iter__(self) -> Iterator[ReplayTick]:
        for tick in self._ticks:
            self.summary.count(tick)
            yield tick

    def run(self) -> list[ReplayTick]:
        """Every tick, as a list (for tests and small runs; large runs should iterate)."""
        return list(self)


class _Engine:
    """The daemon's loop (:class:`~rpic_can.loop.ControlLoop`) with its sends answered from the
    record: each tick's ``sends`` say, in order, whether the bus took each frame."""

    def __init__(self, config: ServiceConfig) -> None:
        self.config = config
        self._sends: list[bool] = []
        self.loop = ControlLoop(config, self._transmit)
        self.codec = self.loop.codec
        self.ticks_per_status = config.loop.ticks_per_status
        self.last_fault: tuple[int, FaultCode] | None = None
        """The last tick run in FAULT (its index in ticks run) and the fault."""

    @property
    def ticks_run(self) -> int:
        return self.loop.counters.ticks

    def _transmit(self, arbitration_id: int, data: bytes) -> str | None:
        ok = self._sends.pop(0) if self._sends else True
        return None if ok else "the send failed in the recorded run"

    def tick(
        self,
        now_s: float,
        late_s: float,
        frames: Iterable[Frame],
        forced: tuple[FaultCode, ...] = (),
        sends: tuple[bool, ...] = (),
        dropped: tuple[DroppedFrame, ...] = (),
    ) -> TickOutput:
        """Run one tick of the loop; ``sends``: the recorded send results (default: all ok);
        ``dropped``: the frames the secured receive path dropped (from the journal)."""
        self._sends = list(sends)
        ticks_before = self.ticks_run
        out = self.loop.step(TickInput(now_s, late_s, tuple(frames), forced, dropped))
        if out.result.state is GateState.FAULT:
            self.last_fault = (ticks_before, out.result.fault)
        return out


def _row(
    t0: float,
    frames: int,
    out: TickOutput,
    logged: tuple[float | None, bool | None, bytes | None],
    request_match: bool | None,
    status_match: bool | None,
    decision_match: bool | None = None,
) -> ReplayTick:
    result = out.result
    return ReplayTick(
        k=out.k,
        time_s=result.time_s,
        t_s=result.time_s - t0,
        frames=frames,
        forced=tuple(f"{f.fault.name.lower()}@{f.at}" for f in out.forced),
        state=result.state,
        fault=result.fault,
        trusted_mask=result.trusted_mask,
        estimate_mps=result.estimate_mps,
        alpha=result.alpha,
        reference_mps=result.reference_mps,
        set_speed_mps=result.set_speed_mps,
        applied_nm=result.applied_nm,
        torque_nm=result.command.torque_nm,
        active=result.command.active,
        data=out.torque.data,
        logged_torque_nm=logged[0],
        logged_active=logged[1],
        logged_data=logged[2],
        request_match=request_match,
        status_match=status_match,
        decision_match=decision_match,
    )


# ---------------------------------------------------------------------------------- journal
_NON_FINITE: Final = {"Infinity": math.inf, "-Infinity": -math.inf, "NaN": math.nan}


def header_config(
    header: JournalHeader, source: str = "the journal header's config"
) -> ServiceConfig:
    """The configuration a journal's header holds, validated.

    The header spells non-finite numbers as strings (strict JSON, :func:`json_safe`); they are
    numbers again here, where the configuration's schema has a number (and only there).

    Raises:
        ConfigError: the configuration is not valid (for this version of rpic_can).
    """
    return parse_config(_restore_non_finite(dict(header.config), ServiceConfig), source)


def _restore_non_finite(data: dict[str, Any], model: type[BaseModel]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        spec = model.model_fields.get(key)
        kind = None if spec is None else spec.annotation
        if isinstance(value, dict) and isinstance(kind, type) and issubclass(kind, BaseModel):
            value = _restore_non_finite(value, kind)
        elif isinstance(value, str) and value in _NON_FINITE and _allows_float(kind):
            value = _NON_FINITE[value]
        out[key] = value
    return out


def _allows_float(kind: Any) -> bool:
    return kind is float or float in typing.get_args(kind)


def replay_journal(journal: Journal, config: ServiceConfig | None = None) -> Replay:
    """Replay a tick journal; ``config`` replaces the one in its header when given.

    Raises:
        ConfigError: the header's configuration is not valid (for this version of rpic_can).
    """
    header = journal.header
    first = journal.paths[0]
    notes: list[str] = []
    if config is None:
        config = header_config(header, f"{first} line 1 (the header's config)")
        notes.append("configuration from the journal's header")
    else:
        notes.append("configuration given instead of the journal's")
    exact = journal.from_start
    if not exact:
        notes.append(
            f"APPROXIMATE: {first} is segment {header.segment} of its run (starts at "
            f"k={header.first_k}); the service's state before it is not in the journal, so "
            "the replay starts from a fresh state and may differ until it has caught up"
        )
    env = current_environment()
    changed = [
        f"{name} {header.environment[name]} -> {env.get(name, 'absent')}"
        for name in sorted(header.environment)
        if header.environment[name] != env.get(name, "absent")
    ]
    if changed:
        notes.append(
            "recorded with other versions (" + ", ".join(changed) + "): floating-point "
            "results may differ in the last bits"
        )
    if header.dbc_sha256 != file_sha256(default_dbc_path()):
        notes.append("the daemon used a different DBC: frames may decode and encode differently")
    summary = ReplaySummary("journal", exact, notes)
    engine = _Engine(config)
    if header.calibration is not None:
        try:
            engine.loop.cruise.calibration.restore(header.calibration)
            notes.append("wheel calibration restored from the journal's header")
        except ValueError as error:
            notes.append(f"the header's wheel calibration is not usable ({error}): uncalibrated")
    return Replay(
        _journal_ticks(journal, engine, summary),
        summary,
        config,
        " ".join(str(p) for p in journal.paths),
    )


def _journal_ticks(
    journal: Journal, engine: _Engine, summary: ReplaySummary
) -> Iterator[ReplayTick]:
    t0 = math.nan
    status_synced = journal.from_start
    loop = engine.loop
    for entry in journal:
        if engine.ticks_run == 0:
            t0 = entry.now_s
            if not journal.from_start:  # a mid-run segment: take up the daemon's counts
                skipped = skipped_deadlines(entry.late_s, engine.config.loop.tick_s)
                loop.k = entry.k - skipped
                loop.counters.overruns = entry.overruns - skipped
                loop.torque_counter = entry.torque.counter
        if not status_synced and entry.status is not None:
            loop.status_counter = entry.status.counter
            status_synced = True
        sends = (entry.torque.sent,) + (() if entry.status is None else (entry.status.sent,))
        out = engine.tick(entry.now_s, entry.late_s, entry.frames, (), sends, entry.dropped)
        status_match: bool | None = None
        if out.status is not None:
            status_match = entry.status is not None and entry.status.data == out.status.data
        elif entry.status is not None:
            status_match = False  # the journal has a status frame on a tick that sends none
        logged = entry.torque
        yield _row(
            t0,
            len(entry.frames),
            out,
            (
                float(logged.signals.get("TORQUE_REQUEST", math.nan)),
                bool(logged.signals.get("REQUEST_ACTIVE", 0)),
                logged.data,
            ),
            logged.data == out.torque.data,
            status_match,
            _decision_match(entry, out),
        )
    final = journal.final
    if final is not None:
        expected = engine.loop.final().data  # the loop's own last frame, as the daemon's
        summary.final_match = final.torque.data == expected
        summary.clean_stop = final.reason == "stopped" and journal.end is not None
        if not summary.final_match:
            summary.notes.append(
                f"the final request differs: journal {final.torque.data.hex()}, replayed "
                f"{expected.hex()}"
                + (
                    ""
                    if summary.clean_stop
                    else f" (the run ended by {final.reason!r}: its "
                    "last tick may have been cut short after sending)"
                )
            )
    elif summary.exact:
        summary.notes.append("the journal has no final request (the daemon did not stop cleanly)")
    summary.warnings.extend(journal.warnings)


def _decision_match(entry: TickEntry, out: TickOutput) -> bool:
    r = out.result
    return (
        entry.k == out.k
        and entry.state is r.state
        and entry.fault is r.fault
        and entry.trusted_mask == r.trusted_mask
        and entry.forced == out.forced
        and entry.overruns == out.overruns
    )


# ---------------------------------------------------------------------------------- bus log
MAX_STEP_BACK_S: Final = 1.0
"""How far (s) a bus log's frame may be stamped before the latest one logged ahead of it; a
larger step back is an error (logs pieced together, a clock step). Smaller ones happen: a
logger on a busy machine writes frames of several senders out of order by tens of ms."""

MAX_GAP_S: Final = 86_400.0
"""The longest pause (s) between two frames of a bus log; a longer one is taken for a broken
timestamp (it would be replayed tick by tick at the configured rate)."""

_PLAIN_CANDUMP: Final = re.compile(
    r"^\s*(?:\([^)]*\)\s+)?\S+\s+(?:[RT]X\s+\S+\s+\S+\s+)?[0-9A-Fa-f]{1,8}\s+\[\d{1,2}\]"
)
"""A line of candump's default output (``  vcan0  123   [8]  11 22 ...``, also with ``-t``
or ``-x``), which is not the ``-L`` log format."""


class BusLog:
    """A bus log opened for reading: iterate it for its :class:`BusFrame` s, in file order.

    Each iteration reads the file anew. Afterwards :attr:`warnings` says what was tolerated (a
    last line cut short) and :attr:`frames_read` how many frames were yielded. Iteration raises
    :class:`BusLogError` for what cannot be read, naming the file and the line or frame.

    Attributes:
        path: the file.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.warnings: list[str] = []
        self.frames_read = 0

    def __iter__(self) -> Iterator[BusFrame]:
        self.warnings = []
        self.frames_read = 0
        suffixes = [x.lower() for x in self.path.suffixes[-2:]]
        candump = suffixes[-1:] == [".log"] or suffixes == [".log", ".gz"]
        messages = self._candump_l(suffixes[-1] == ".gz") if candump else self._python_can()
        latest: tuple[str, float] | None = None  # the latest timestamp so far, and where
        for where, msg in messages:
            stamp = float(msg.timestamp)
            if not math.isfinite(stamp):
                raise BusLogError(f"{where}: timestamp {stamp!r} is not a finite number")
            if latest is not None:
                step = stamp - latest[1]
                if step < -MAX_STEP_BACK_S:
                    raise BusLogError(
                        f"{where}: timestamp {stamp:.6f} is {-step:.6f} s before that of "
                        f"{latest[0]} ({latest[1]:.6f}): the log is not in time order (logs "
                        "pieced together? a clock step?)"
                    )
                if step > MAX_GAP_S:
                    raise BusLogError(
                        f"{where}: timestamp {stamp:.6f} is {step:.0f} s after that of "
                        f"{latest[0]}: a broken timestamp"
                    )
            if latest is None or stamp >= latest[1]:
                latest = (where, stamp)
            if not is_classic_data_frame(msg):
                continue
            self.frames_read += 1
            yield BusFrame(int(msg.arbitration_id), bytes(msg.data), stamp)

    def _candump_l(self, gzipped: bool) -> Iterator[tuple[str, can.Message]]:
        """The messages of a candump ``-L`` log (optionally gzipped), line by line."""
        import can

        opener: Any = gzip.open if gzipped else open
        try:
            fh = opener(self.path, "rb")
        except OSError as error:
            raise BusLogError(f"{self.path}: cannot be read: {error.strerror}") from None
        with fh:
            number = 0
            try:
                for number, raw in enumerate(fh, start=1):
                    where = f"{self.path} line {number}"
                    if not raw.endswith(b"\n"):
                        _candump_text(raw.rstrip(b"\0"), where)  # a binary file is no cut line
                        self.warnings.append(
                            f"{where}: the last line is cut short (no newline at its end; the "
                            f"recorder was probably stopped mid-line): ignored: {raw[:60]!r}"
                        )
                        return
                    text = _candump_text(raw, where)
                    if not text:
                        continue
                    try:
                        parsed = list(can.io.CanutilsLogReader(io.StringIO(text)))
                    except (ValueError, IndexError):
                        raise BusLogError(
                            f"{where}: not a candump -L line (one reads "
                            f"'(1700000000.000000) can0 123#1122334455667788'): {text[:60]!r}"
                        ) from None
                    for msg in parsed:
                        yield where, msg
            except (OSError, EOFError, gzip.BadGzipFile) as error:
                if gzipped and isinstance(error, EOFError):
                    self.warnings.append(
                        f"{self.path}: the compressed file is cut short after line {number}: "
                        "read up to there"
                    )
                    return
                detail = error.strerror if isinstance(error, OSError) and error.strerror else error
                raise BusLogError(
                    f"{self.path} line {number + 1}: cannot be read: {detail}"
                ) from None

    def _python_can(self) -> Iterator[tuple[str, can.Message]]:
        """The messages of any other format python-can reads (``.asc``, ``.blf``, …)."""
        import can

        try:
            reader = can.LogReader(str(self.path))
        except ValueError as error:
            known = ", ".join(sorted(can.io.player.MESSAGE_READERS))
            raise BusLogError(
                f"{self.path}: not a bus log python-can reads ({error}; it reads {known}, "
                "also gzipped as .gz)"
            ) from None
        except OSError as error:
            raise BusLogError(f"{self.path}: cannot be read: {error.strerror}") from None
        except Exception as error:  # a format's reader checks the file's head (BLFParseError)
            raise BusLogError(
                f"{self.path}: not a {self.path.suffix} bus log ({type(error).__name__}: {error})"
            ) from None
        count = 0
        try:
            for msg in reader:
                count += 1
                yield f"{self.path} frame {count}", msg
        except Exception as error:  # the format readers raise what their parsers raise
            raise BusLogError(
                f"{self.path}: frame {count + 1} cannot be read ({type(error).__name__}: {error})"
            ) from None
        finally:
            stop = getattr(reader, "stop", None)
            if stop is not None:
                with contextlib.suppress(Exception):
                    stop()


def _candump_text(raw: bytes, where: str) -> str:
    """A candump -L line as text (stripped), refusing binary data and candump's plain format."""
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError as error:
        raise BusLogError(
            f"{where}: not ASCII text (byte {error.start} is 0x{raw[error.start]:02x}): a "
            "candump -L log is ASCII (a binary file named .log?)"
        ) from None
    if "\0" in text:
        raise BusLogError(f"{where}: holds NUL bytes: not a candump -L log")
    if _PLAIN_CANDUMP.match(text):
        raise BusLogError(
            f"{where}: candump's plain output ({text[:40].strip()!r}…) has no -L timestamps "
            "and ids in the form ID#DATA; record the bus with `candump -L` (e.g. "
            "`candump -L can0 > capture.log`)"
        )
    return text


def read_bus_log(path: Path) -> BusLog:
    """A bus log's classic 11-bit data frames, in file order (see :class:`BusLog`).

    candump ``-L`` ``.log`` files (also ``.log.gz``) are read line by line (errors name the
    line); other formats through :class:`can.LogReader`. Error, remote, extended-id and FD
    frames are skipped, as the daemon's receive side skips them. A ``.log`` whose last line is
    cut short (no newline at its end: the recorder was killed) is read up to that line, with a
    warning. Timestamps must be finite and in time order (up to :data:`MAX_STEP_BACK_S`).

    Raises:
        BusLogError: the path is missing or not a regular file (checked now); the file is of an
            unknown format, or a line or frame cannot be read (when iterated).
    """
    path = Path(path)
    if path.is_dir():
        raise BusLogError(f"{path}: is a directory, not a bus log")
    if not path.exists():
        raise BusLogError(f"{path}: no such file")
    if not path.is_file():
        raise BusLogError(f"{path}: not a regular file")
    return BusLog(path)


def has_torque_requests(frames: Iterable[BusFrame]) -> bool:
    """Whether the log holds the daemon's TORQUE_REQUEST frames (stops at the first)."""
    request_id = Codec().spec("TORQUE_REQUEST").frame_id
    return any(f.arbitration_id == request_id for f in frames)


def replay_bus_log(
    frames: Iterable[BusFrame],
    config: ServiceConfig,
    ticks: BusTicks = "markers",
    *,
    source_name: str = "bus log",
) -> Replay:
    """Replay a bus log (approximate; see the module docstring).

    Args:
        frames: the log's frames in file order (:func:`read_bus_log`).
        config: the service configuration to replay with.
        ticks: ``markers``: one tick per TORQUE_REQUEST frame of the daemon; ``rate``: ticks
            at the configured rate from the first frame.
    """
    if ticks not in ("markers", "rate"):
        raise ValueError(f"ticks: expected 'markers' or 'rate', got {ticks!r}")
    how = (
        "one tick per TORQUE_REQUEST frame on the bus (the frames before it make up the tick)"
        if ticks == "markers"
        else f"ticks at the configured {config.loop.rate_hz:g} Hz from the first frame"
    )
    notes = [
        f"APPROXIMATE: replayed from a bus log, {how}; the log does not say which frames each "
        "tick drained or when exactly it ran, and shows the faults the loop forced (overruns, "
        "send failures) only through its 10 Hz status frames, so ticks may differ although "
        "nothing is wrong",
        "compared: the torque and active bit of the request seen on the bus at that tick",
    ]
    summary = ReplaySummary("bus-log", False, notes)
    engine = _Engine(config)
    body = (
        _marker_ticks(frames, engine, source_name)
        if ticks == "markers"
        else _rate_ticks(frames, engine)
    )
    return Replay(_with_log_warnings(body, frames, summary), summary, config, source_name)


def _with_log_warnings(
    body: Iterator[ReplayTick], frames: Iterable[BusFrame], summary: ReplaySummary
) -> Iterator[ReplayTick]:
    yield from body
    if isinstance(frames, BusLog):
        summary.warnings.extend(frames.warnings)


def _decoded_request(
    codec: Codec, frame: BusFrame
) -> tuple[float | None, bool | None, bytes | None]:
    try:
        signals = codec.decode(frame.arbitration_id, frame.data).signals
    except ValueError:
        return None, None, frame.data
    return float(signals["TORQUE_REQUEST"]), bool(signals["REQUEST_ACTIVE"]), frame.data


def _request_match(
    out: TickOutput, logged: tuple[float | None, bool | None, bytes | None]
) -> bool | None:
    torque, active, _ = logged
    if torque is None or active is None:
        return None
    command = out.result.command
    return command.torque_nm == torque and command.active == active


def _own_ids(codec: Codec) -> tuple[int, int]:
    return codec.spec("TORQUE_REQUEST").frame_id, codec.spec("RPIC_STATUS").frame_id


_FORCED_CODES: Final = frozenset(
    {FaultCode.LOOP_OVERRUN, FaultCode.BUS_FAULT, FaultCode.INTERNAL_ERROR}
)
"""Fault codes only the loop forces (they cannot come out of a replayed tick by themselves)."""


def _forced_from_status(engine: _Engine, frame: BusFrame) -> FaultCode | None:
    """The fault to force when the daemon's status reports a forced one the replay lacks.

    Not one the replay was in less than a status period ago: it left it on the driver's
    engage, which it saw before the daemon did (a frame the daemon got late), and the status
    is the daemon's, still in FAULT for a tick or two; forcing it again would keep the replay
    in FAULT until the driver's next engage. A new fault of the kind is forced by the status
    after (so a status period late at most, as any forced fault).
    """
    if engine.loop.cruise.gate.state is GateState.FAULT:
        return None
    try:
        signals = engine.codec.decode(frame.arbitration_id, frame.data).signals
        code = FaultCode(int(signals["FAULT_CODE"]))
    except ValueError:  # a frame that does not decode, a fault code this version lacks
        return None
    if int(signals["STATE"]) != GateState.FAULT or code not in _FORCED_CODES:
        return None
    last = engine.last_fault
    if (
        last is not None
        and last[1] is code
        and engine.ticks_run - last[0] <= engine.ticks_per_status
    ):
        return None
    return code


def _marker_ticks(
    frames: Iterable[BusFrame], engine: _Engine, source_name: str
) -> Iterator[ReplayTick]:
    request_id, status_id = _own_ids(engine.codec)
    pending: list[Frame] = []
    forced: tuple[FaultCode, ...] = ()
    t0: float | None = None
    last_s = -math.inf
    for frame in frames:
        if frame.arbitration_id == status_id:
            fault = _forced_from_status(engine, frame)
            if fault is not None:
                forced = (fault,)
            continue
        if frame.arbitration_id != request_id:
            pending.append((frame.arbitration_id, frame.data, frame.timestamp_s))
            continue
        now = frame.timestamp_s
        if now < last_s - MAX_STEP_BACK_S:
            raise BusLogError(
                f"{source_name}: tick k={engine.loop.k}: its TORQUE_REQUEST at {now:.6f} s is "
                f"before the previous one at {last_s:.6f} s: ticks cannot go back in time"
            )
        now = last_s = max(now, last_s)  # a request logged a little out of order
        if t0 is None:
            t0 = now
            # The daemon drops what arrived before its first deadline (its start-up's traffic),
            # and its first tick runs at once: so the replay feeds nothing before the first
            # request (a log that starts mid-drive has lost that tick's frames anyway).
            pending = []
            logged_counter = frame.data[1] & 0x0F if len(frame.data) > 1 else 0
            engine.loop.torque_counter = logged_counter  # align the counters with the daemon's
        out = engine.tick(now, 0.0, pending, forced)
        logged = _decoded_request(engine.codec, frame)
        yield _row(t0, len(pending), out, logged, _request_match(out, logged), None)
        pending, forced = [], ()


def _rate_ticks(frames: Iterable[BusFrame], engine: _Engine) -> Iterator[ReplayTick]:
    request_id, status_id = _own_ids(engine.codec)
    tick_s = engine.config.loop.tick_s
    t0: float | None = None
    k = 0
    pending: list[Frame] = []
    # The last tick run, waiting for its request to show up on the bus.
    held: tuple[TickOutput, int] | None = None
    seen: BusFrame | None = None
    forced: tuple[FaultCode, ...] = ()

    def emit() -> ReplayTick:
        assert held is not None and t0 is not None
        out, n = held
        logged = _decoded_request(engine.codec, seen) if seen is not None else (None, None, None)
        return _row(t0, n, out, logged, _request_match(out, logged), None)

    for frame in frames:
        if t0 is None:
            t0 = frame.timestamp_s
        while frame.timestamp_s > t0 + k * tick_s:
            if held is not None:
                yield emit()
            out = engine.tick(t0 + k * tick_s, 0.0, pending, forced)
            held, seen, forced = (out, len(pending)), None, ()
            pending = []
            k += 1
        if frame.arbitration_id == request_id:
            # The request of the tick just run goes out within one tick of its time.
            if held is not None and seen is None:
                seen = frame
            continue
        if frame.arbitration_id == status_id:
            fault = _forced_from_status(engine, frame)
            if fault is not None:
                forced = (fault,)
            continue
        pending.append((frame.arbitration_id, frame.data, frame.timestamp_s))
    if held is not None:
        yield emit()


# ---------------------------------------------------------------------------------- output
def tick_row(tick: ReplayTick) -> dict[str, Any]:
    """A tick as a flat row (:data:`TICK_COLUMNS`): enum names, hex payloads, None blanks."""
    return {
        "k": tick.k,
        "time_s": tick.time_s,
        "t_s": round(tick.t_s, 6),
        "frames": tick.frames,
        "forced": " ".join(tick.forced),
        "state": tick.state.name.lower(),
        "fault": tick.fault.name.lower(),
        "trusted_mask": tick.trusted_mask,
        "estimate_mps": _finite_or_none(tick.estimate_mps),
        "alpha": tick.alpha,
        "reference_mps": tick.reference_mps,
        "set_speed_mps": _finite_or_none(tick.set_speed_mps),
        "applied_nm": _finite_or_none(tick.applied_nm),
        "torque_nm": tick.torque_nm,
        "active": int(tick.active),
        "logged_torque_nm": tick.logged_torque_nm,
        "logged_active": None if tick.logged_active is None else int(tick.logged_active),
        "match": None if tick.request_match is None else int(tick.request_match),
        "status_match": None if tick.status_match is None else int(tick.status_match),
        "decision_match": None if tick.decision_match is None else int(tick.decision_match),
        "request_hex": tick.data.hex(),
        "logged_hex": None if tick.logged_data is None else tick.logged_data.hex(),
    }


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
