"""The tick journal: what the daemon took in, was forced to do and sent, tick by tick.

A journal is a JSON Lines file (one JSON object a line, UTF-8) that holds everything needed to
re-run every tick of the service exactly (:mod:`rpic_can.replay`): the frames each tick drained
from the receive queue, with their receive stamps; the tick's time and lateness; faults forced
from outside the decision logic (loop overrun before the tick, send failures after it); and the
frames it sent. A bus capture cannot say which frames each tick drained; this can. The format
is in docs/replay.md; the records are, by ``"type"``:

``header``   first line of every file: ``format``, ``version``, ``run_id``, ``segment`` (0 for
             the file a run starts with, +1 per rotation), ``first_k``, the package and library
             versions, the DBC's SHA-256, the start time (UTC and monotonic s) and the full
             effective ``config``.
``tick``     the tick's input (:class:`rpic_can.loop.TickInput`): ``now_s`` (monotonic s),
             ``late_s`` (how late after the deadline the loop expected, s), ``frames``
             (``[id, data hex, stamp s]`` in feed order); the send results (``sent`` in
             ``torque`` and ``status``); and, to check a replay against, its output: ``k`` (tick
             index on the deadline grid: skipped deadlines skip indices), ``lateness_s``
             (after re-alignment), optional ``forced`` (``[{"at": "before"|"after", "fault":
             name}]``), ``torque`` and, on status ticks, ``status`` (each ``{"counter",
             "signals", "data", "sent"}``), the decision ``state``, ``fault``, ``trusted_mask``,
             and ``overruns`` (the loop's count after the tick).
``final``    the inactive request sent at shutdown: ``reason``, ``now_s``, ``torque``.
``end``      written on a clean close: ``reason``, ``ticks``, ``overruns``.

Writing (:class:`JournalWriter`) never blocks or breaks the control loop: the loop only appends
an immutable :class:`TickEntry` to a bounded in-memory queue; a background thread encodes the
records, writes them every ``flush_interval_s`` and rotates the file to ``PATH.1`` when it
would pass ``max_bytes``. An I/O error is logged once and turns the journal off; the loop goes
on. Nothing here touches the CAN bus: frames are ``(arbitration id, bytes, stamp)`` tuples.

Version 2 (this one) is written by the one loop (:mod:`rpic_can.loop`); a version-1 file (rpic_can
before it) is refused with a clear error: its ticks lack the raw lateness the loop now decides
from, so it would replay only approximately; replay it with the rpic_can that wrote it.

Reading (:func:`read_journal`) takes plain or gzipped (``*.gz``) files, checks every line and
names the file, line and field that is wrong (:class:`JournalError`); a truncated last line —
the daemon killed mid-write — is skipped with a warning.
"""

from __future__ import annotations

import contextlib
import errno
import gzip
import hashlib
import importlib.metadata
import json
import logging
import math
import os
import platform
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final, Literal

from rpic_can.background import BatchWorker
from rpic_can.safety import FaultCode, GateState

__all__ = [
    "FORMAT",
    "VERSION",
    "DroppedFrame",
    "EndEntry",
    "FinalEntry",
    "ForcedFault",
    "Journal",
    "JournalError",
    "JournalHeader",
    "JournalWriter",
    "SentFrame",
    "TickEntry",
    "current_environment",
    "encode_record",
    "file_sha256",
    "journal_path_problem",
    "json_safe",
    "looks_like_journal",
    "read_journal",
    "rotated_path",
]

_LOG = logging.getLogger(__name__)

FORMAT: Final = "rpic_can-tick-journal"
VERSION: Final = 2

Frame = tuple[int, bytes, float]
"""A received frame as fed to the validity layer: arbitration id, payload, stamp (monotonic s)."""

DroppedFrame = tuple[int, str, float]
"""A frame the secured receive path dropped before decoding: arbitration id, the reason
(``mac``, ``freshness``, ``lockout``, ``budget``, ``length``), receive stamp (monotonic s)."""

_DROP_REASONS = ("mac", "freshness", "lockout", "budget", "length")

SignalValues = Mapping[str, float | int]


class JournalError(ValueError):
    """A journal file is missing, unreadable or malformed; the message names file and line."""


# ---------------------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class SentFrame:
    """A frame the service handed to the bus.

    Attributes:
        counter: its alive counter (0..15).
        signals: the payload signals it was encoded from (DBC names and units).
        data: the encoded payload.
        sent: the bus accepted it (False: the send failed; the counter still advanced).
    """

    counter: int
    signals: SignalValues
    data: bytes
    sent: bool


@dataclass(frozen=True, slots=True)
class ForcedFault:
    """A fault latched from outside the decision logic, ``before`` or ``after`` the tick."""

    at: Literal["before", "after"]
    fault: FaultCode


@dataclass(frozen=True, slots=True)
class TickEntry:
    """One tick of the service loop: its input, its send results and, to check against, its
    output (:func:`rpic_can.loop.journal_entry` makes one from the loop's input and output).

    Attributes:
        k: tick index on the deadline grid ``start + k · tick_s`` (missed deadlines skip).
        now_s: the tick's time (monotonic s): validity is evaluated and faults stamped at it.
        late_s: how late the tick started after the deadline the loop expected (s; the input).
        lateness_s: how late the tick started after its (re-aligned) deadline (s).
        frames: the frames drained this tick, in feed order.
        forced: faults forced this tick (loop overrun before it, send failures after it).
        dropped: the frames the secured receive path dropped since the last tick (written
            only when there are any: a journal of the classic profile has none).
        torque: the TORQUE_REQUEST frame sent this tick.
        status: the RPIC_STATUS frame, on the ticks that send one.
        state, fault, trusted_mask: the decision (gate state and latched fault after the tick,
            the fusion's trusted sensors as a status-frame bit mask).
        overruns: the loop's overrun count after this tick.
    """

    k: int
    now_s: float
    late_s: float
    lateness_s: float
    frames: tuple[Frame, ...]
    forced: tuple[ForcedFault, ...]
    torque: SentFrame
    status: SentFrame | None
    state: GateState
    fault: FaultCode
    trusted_mask: int
    overruns: int
    dropped: tuple[DroppedFrame, ...] = ()


@dataclass(frozen=True)
class FinalEntry:
    """The inactive request sent when the loop ends (``reason``: stopped / internal error)."""

    reason: str
    now_s: float
    torque: SentFrame


@dataclass(frozen=True)
class EndEntry:
    """A clean close: why, and the loop's tick and overrun counts at the end."""

    reason: str
    ticks: int
    overruns: int


@dataclass(frozen=True)
class JournalHeader:
    """The first line of every journal file.

    Attributes:
        run_id: the same for every file (segment) of one run of the daemon.
        segment: 0 for the file a run starts with, +1 per rotation.
        first_k: the first tick's ``k`` in this file (None: it holds no tick).
        package_version: ``rpic_can.__version__`` of the daemon.
        environment: versions of what the numbers depend on (python, numpy, scipy, cantools).
        dbc_sha256: SHA-256 of the DBC the daemon encoded and decoded with.
        started_utc: wall-clock start of the run, ISO 8601 UTC (for orientation only).
        started_monotonic_s: the monotonic clock at that moment (s).
        config: the full effective configuration, as a JSON document (non-finite floats as
            the strings ``"Infinity"``/``"-Infinity"``/``"NaN"``).
        calibration: the wheel calibration the run started from (restored from an earlier
            run, ``compensation.state_path``), or None: it started uncalibrated. A replay
            starts from it. (Optional: journals without it are read as None.)
    """

    run_id: str
    segment: int
    first_k: int | None
    package_version: str
    environment: Mapping[str, str]
    dbc_sha256: str
    started_utc: str
    started_monotonic_s: float
    config: Mapping[str, Any]
    version: int = VERSION
    calibration: Mapping[str, Any] | None = None


Body = TickEntry | FinalEntry | EndEntry
"""The records after a file's header."""
Record = JournalHeader | Body


ENVIRONMENT_PACKAGES: Final = {
    "numpy": "numpy",
    "scipy": "scipy",
    "cantools": "cantools",
    "python-can": "can",
    "pydantic": "pydantic",
}
"""Libraries (distribution: module) whose versions the header records: the numbers or the
frames depend on them."""


def current_environment() -> dict[str, str]:
    """This process's Python and library versions, as a header's ``environment``."""
    out = {"python": platform.python_version()}
    for name, module in ENVIRONMENT_PACKAGES.items():
        version = getattr(sys.modules.get(module), "__version__", None)
        if not isinstance(version, str):  # not imported yet: ask the package metadata
            try:
                version = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                version = "absent"
        out[name] = version
    return out


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes (for the DBC the daemon used)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float spelled as a string, for strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def _sent(frame: SentFrame) -> dict[str, Any]:
    return {
        "counter": frame.counter,
        "signals": dict(frame.signals),
        "data": frame.data.hex(),
        "sent": frame.sent,
    }


def encode_record(record: Record) -> bytes:
    """One record as a JSON line (UTF-8, ending in a newline)."""
    obj: dict[str, Any]
    if isinstance(record, TickEntry):
        obj = {
            "type": "tick",
            "k": record.k,
            "now_s": record.now_s,
            "late_s": record.late_s,
            "lateness_s": record.lateness_s,
            "frames": [[i, d.hex(), s] for i, d, s in record.frames],
        }
        if record.dropped:
            obj["dropped"] = [[i, reason, s] for i, reason, s in record.dropped]
        if record.forced:
            obj["forced"] = [{"at": f.at, "fault": f.fault.name.lower()} for f in record.forced]
        obj["torque"] = _sent(record.torque)
        if record.status is not None:
            obj["status"] = _sent(record.status)
        obj["state"] = record.state.name.lower()
        obj["fault"] = record.fault.name.lower()
        obj["trusted_mask"] = record.trusted_mask
        obj["overruns"] = record.overruns
    elif isinstance(record, JournalHeader):
        obj = {
            "type": "header",
            "format": FORMAT,
            "version": record.version,
            "run_id": record.run_id,
            "segment": record.segment,
            "first_k": record.first_k,
            "package_version": record.package_version,
            "environment": dict(record.environment),
            "dbc_sha256": record.dbc_sha256,
            "started_utc": record.started_utc,
            "started_monotonic_s": record.started_monotonic_s,
            "config": json_safe(dict(record.config)),
        }
        if record.calibration is not None:
            obj["calibration"] = json_safe(dict(record.calibration))
    elif isinstance(record, FinalEntry):
        obj = {
            "type": "final",
            "reason": record.reason,
            "now_s": record.now_s,
            "torque": _sent(record.torque),
        }
    else:
        obj = {
            "type": "end",
            "reason": record.reason,
            "ticks": record.ticks,
            "overruns": record.overruns,
        }
    return (json.dumps(obj, separators=(",", ":")) + "\n").encode("utf-8")


def rotated_path(path: Path) -> Path:
    """Where the previous file goes on rotation: ``PATH.1``."""
    return path.with_name(path.name + ".1")


# ---------------------------------------------------------------------------------- writing
class JournalWriter:
    """Writes a journal from the control loop without ever blocking or breaking it.

    Args:
        path: the journal file. An existing journal is moved to ``PATH.1`` first (so the run
            before a restart is kept); when the file would grow past ``max_bytes`` it is moved
            to ``PATH.1`` (replacing the older one) and a new segment starts with its own header.
        header: the run's header (``segment`` 0); rotated files get a copy with the next
            segment number and their first tick's ``k``.
        max_bytes: size limit of one file (bytes).
        flush_interval_s: the background thread writes what is queued at least this often (s);
            this is what a SIGKILL can lose.
        max_pending: records queued but not yet written beyond which the writer is taken to be
            stuck: the journal then stops (with an ``end`` record saying so), the loop goes on.

    The loop calls :meth:`tick` (and :meth:`final`), which only append to a queue and never
    raise; :meth:`close` writes the rest and an ``end`` record and waits for the thread.
    """

    def __init__(
        self,
        path: Path,
        header: JournalHeader,
        *,
        max_bytes: int,
        flush_interval_s: float = 0.5,
        max_pending: int = 20_000,
    ) -> None:
        if max_bytes <= 0:
            raise ValueError(f"max_bytes: must be > 0, got {max_bytes}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s: must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self._header = header
        self._max_bytes = max_bytes
        self._flush_interval_s = flush_interval_s
        self._max_pending = max_pending
        self._worker: BatchWorker[Record] = BatchWorker(
            "rpic_can-journal",
            self._handle,
            period_s=flush_interval_s,
            capacity=max_pending,
            overflow="refuse",  # a gap would make the replay lie: stop instead
        )
        self._active = False
        self._failed = False
        self._fell_behind = False
        self._file: Any = None
        self._size = 0
        self._segment = 0
        self._taken = 0
        self._last_k = -1
        self.records = 0
        """Records written to disk so far (headers included)."""
        self.bytes_written = 0
        """Bytes written to disk so far, over all segments."""
        self.cpu_s = 0.0
        """CPU time the background thread spent encoding and writing records (s)."""
        self._file_records = 0

    @property
    def active(self) -> bool:
        """Whether records are still being taken (False after an error, overflow or close)."""
        return self._active

    @property
    def failed(self) -> bool:
        """Whether an I/O error turned the journal off."""
        return self._failed

    @property
    def whole(self) -> bool:
        """Whether every record taken so far was written: no I/O error, and the writer never
        fell behind (the journal then stops early, with an ``end`` record saying so)."""
        return not (self._failed or self._fell_behind)

    def open(self) -> bool:
        """Open the file and start the writer thread; on an I/O error log it and return False.

        A ``path`` that names a directory or a file that is not a journal (or whose ``PATH.1``
        does: :func:`journal_path_problem`) is such an error: the journal is off and nothing is
        moved or removed.
        """
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            _move_aside(self.path)
            self._file = open(self.path, "wb")  # noqa: SIM115 - owned by the writer thread
            self._write(encode_record(self._header))
        except OSError as error:
            self._fail(error)
            return False
        self._active = True
        self._worker.start()
        return True

    # -- the loop's side -----------------------------------------------------------------
    def tick(self, entry: TickEntry) -> None:
        """Queue one tick (called by the loop; never blocks on I/O, never raises)."""
        if self._active:
            self._taken += 1
            self._last_k = entry.k
            self._put(entry)

    def final(self, entry: FinalEntry) -> None:
        """Queue the shutdown request (never raises)."""
        if self._active:
            self._put(entry)

    def _put(self, record: Record) -> None:
        if self._worker.put(record):
            return
        behind = self._worker.pending
        self._active = False
        self._fell_behind = True
        ticks = self._taken - 1  # this record is not written
        overruns = self._last_k - ticks if ticks else 0  # k = ticks before + overruns
        self._worker.put(EndEntry("journal writer fell behind", ticks, overruns), force=True)
        self._worker.wake()
        _LOG.error(
            "journal %s: the writer fell %d records behind; journal stopped, the service goes on",
            self.path,
            behind,
        )

    def close(self, *, reason: str, ticks: int, overruns: int, timeout_s: float = 2.0) -> None:
        """Write what is queued and an ``end`` record, close the file (waits ≤ ``timeout_s``)."""
        if self._active:
            self._worker.put(EndEntry(reason, ticks, overruns), force=True)
        self._active = False
        if not self._worker.close(timeout_s):
            _LOG.error("journal %s: not flushed within %g s on close", self.path, timeout_s)
            return
        self._close_file()

    # -- the writer thread (rpic_can.background) --------------------------------------------
    def _handle(self, records: list[Record]) -> None:
        if records and not self._failed:
            cpu0 = time.thread_time()
            self._flush(records)
            self.cpu_s += time.thread_time() - cpu0

    def _flush(self, records: list[Record]) -> None:
        lines: list[bytes] = []
        first_k: int | None = None
        try:
            for i, record in enumerate(records):
                lines.append(encode_record(record))
                if first_k is None and isinstance(record, TickEntry):
                    first_k = record.k
                if i % 16 == 15:
                    time.sleep(0)  # let the control loop have the GIL between records
        except Exception as error:  # a record that cannot be encoded must not stop the loop
            self._fail(error)
            return
        chunk = b"".join(lines)
        try:
            if self._size + len(chunk) > self._max_bytes and self._file_records > 1:
                self._rotate(first_k)
            self._write(chunk, len(lines))
            self._file.flush()
        except OSError as error:
            self._fail(error)

    def _rotate(self, first_k: int | None) -> None:
        file, self._file = self._file, None  # closed: an error below must not flush it again
        file.close()
        _move_aside(self.path)
        self._segment += 1
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed on the next rotation/close
        self._size = self._file_records = 0
        self._write(encode_record(replace(self._header, segment=self._segment, first_k=first_k)))

    def _write(self, data: bytes, records: int = 1) -> None:
        self._file.write(data)
        self._size += len(data)
        self.bytes_written += len(data)
        self.records += records
        self._file_records += records

    def _fail(self, error: Exception) -> None:
        if self._failed:
            return
        self._failed = True
        self._active = False
        detail = error.strerror if isinstance(error, OSError) and error.strerror else error
        _LOG.error("journal %s: %s; journal off, the service goes on", self.path, detail)
        self._worker.discard()
        self._close_file()

    def _close_file(self) -> None:
        if self._file is None:
            return
        file, self._file = self._file, None
        with contextlib.suppress(OSError):
            file.flush()
            os.fsync(file.fileno())
        with contextlib.suppress(OSError):
            file.close()


def journal_path_problem(path: Path) -> str | None:
    """Why a journal would not start at ``path``, checked without touching anything, or None.

    A journal only ever renames or replaces its own files: it refuses when ``path`` or
    ``PATH.1`` is a directory, or a file with content that does not start like a journal (a
    JSON object; see :func:`looks_like_journal`) — a path given by mistake must not cost the
    file it names, nor the ``PATH.1`` beside it.
    """
    for candidate in (path, rotated_path(path)):
        if candidate.is_dir():
            return f"{candidate} is a directory, not a journal file"
        if candidate.exists() and not candidate.is_file():
            return f"{candidate} is not a regular file (a device, a pipe, a socket)"
        if candidate.is_file() and not _written_like_a_journal(candidate):
            return (
                f"{candidate} exists and is not a journal (it does not start with a JSON "
                "object); it is left alone: name another file, or remove it"
            )
    return None


def _written_like_a_journal(path: Path) -> bool:
    """Whether a file at a journal's path may be taken for one of its own: empty, starting
    like a journal, or starting with zero bytes (what a power cut can leave of a file whose
    data was not yet on disk)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError:
        return False
    return not head.strip(b"\x00") or head.lstrip().startswith(b"{")


def _move_aside(path: Path) -> None:
    """Move an existing journal file at ``path`` to ``PATH.1`` (replacing an older one).

    Raises:
        FileExistsError: :func:`journal_path_problem` refuses (nothing is moved or removed).
    """
    problem = journal_path_problem(path)
    if problem is not None:
        raise FileExistsError(errno.EEXIST, problem, str(path))
    older = rotated_path(path)
    if path.exists():
        os.replace(path, older)


# ---------------------------------------------------------------------------------- reading
class Journal:
    """A journal opened for reading: its header now, its records as one streaming pass.

    Open it with :func:`read_journal`. Iterating yields every :class:`TickEntry` in order,
    over all files; afterwards :attr:`final` and :attr:`end` hold the shutdown request and the
    clean-close record (None if absent) and :attr:`warnings` what was tolerated. Lines are
    checked as they are read, so iteration may raise :class:`JournalError`.

    Attributes:
        paths: the files, oldest segment first.
        header: the first file's header.
    """

    def __init__(self, paths: tuple[Path, ...], headers: tuple[JournalHeader, ...]) -> None:
        self.paths = paths
        self.header = headers[0]
        self._last_header = headers[-1]
        self.final: FinalEntry | None = None
        self.end: EndEntry | None = None
        self.warnings: list[str] = []
        self._consumed = False

    @property
    def from_start(self) -> bool:
        """Whether the journal begins with the run's first segment (segment 0)."""
        return self.header.segment == 0

    def __iter__(self) -> Iterator[TickEntry]:
        if self._consumed:
            raise RuntimeError("a Journal is read in one pass; open it again to re-read")
        self._consumed = True
        last: TickEntry | None = None
        for index, path in enumerate(self.paths):
            if index and (self.final is not None or self.end is not None):
                raise JournalError(f"{path}: {self.paths[index - 1]} already ended the run")
            for where, record in _records(path, self.warnings):
                if isinstance(record, TickEntry):
                    if last is not None and record.k <= last.k:
                        raise JournalError(f"{where}: k={record.k} does not follow k={last.k}")
                    # k counts the deadlines, run or skipped (an overrun): a jump the overrun
                    # count does not account for is a tick missing from the file.
                    skipped = record.overruns - last.overruns if last is not None else 0
                    if last is not None and record.k - last.k != 1 + skipped:
                        missing = record.k - last.k - 1 - skipped
                        what = (
                            f"{missing} tick record(s) missing"
                            if missing > 0
                            else "more overruns than deadlines between them"
                        )
                        raise JournalError(
                            f"{where}: k={record.k} follows k={last.k} with {skipped} overruns "
                            f"between: {what} (the file was cut or edited, or pieced together)"
                        )
                    if last is not None and record.now_s < last.now_s:
                        raise JournalError(
                            f"{where} (k={record.k}): now_s={record.now_s!r} goes back in "
                            "time from the "
                            f"previous tick's now_s={last.now_s!r} (k={last.k}): the loop's "
                            "clock is monotonic, so the file is corrupt or pieced together"
                        )
                    if self.final is not None or self.end is not None:
                        raise JournalError(f"{where}: a tick after the run ended")
                    last = record
                    yield record
                elif isinstance(record, FinalEntry):
                    self.final = record
                else:
                    self.end = record
        if self.end is None:
            last_path = self.paths[-1]
            newer = last_path.with_name(last_path.name.removesuffix(".1"))
            if last_path.name.endswith(".1") and _same_run(newer, self._last_header):
                why = (
                    f"it is a rotated segment, and its run may continue in {newer} (give "
                    f"{last_path} {newer}, oldest first)"
                )
            else:
                why = "the daemon did not close the journal (killed, crashed, or still running)"
            self.warnings.append(f"{last_path}: no end record: {why}")

    def line_count(self) -> int:
        """Lines in the files after their headers: an upper bound on the ticks (``final`` and
        ``end`` are lines too), for a progress bar. Reads the files once more; 0 if it cannot.
        """
        lines = 0
        for path in self.paths:
            try:
                with _open(path) as fh:
                    while chunk := fh.read(1 << 20):
                        lines += chunk.count(b"\n")
            except (OSError, EOFError, JournalError):
                return 0
            lines -= 1  # the header
        return max(lines, 0)


def looks_like_journal(path: Path) -> bool:
    """Whether ``path`` starts like a journal (a JSON object), judging by its first bytes."""
    try:
        with _open(path) as fh:
            head: bytes = fh.read(64).lstrip()
    except (OSError, EOFError, JournalError):
        return False
    return head.startswith(b"{")


def read_journal(paths: Path | str | Sequence[Path | str]) -> Journal:
    """Open a journal: one file, or the files of one run oldest first (``PATH.1 PATH``).

    Reads and checks each file's header now; the records are read when iterated.

    Raises:
        JournalError: a file is missing, unreadable or has no valid header, or the files are
            not consecutive segments of one run (each message names the file and line).
    """
    files = (paths,) if isinstance(paths, Path | str) else tuple(paths)
    if not files:
        raise JournalError("no journal file given")
    resolved = tuple(Path(p) for p in files)
    seen: dict[Path, Path] = {}
    for path in resolved:
        same = seen.setdefault(path.resolve(), path)
        if same is not path:
            raise JournalError(f"{path}: given twice (as {same} too); give each file once")
    headers = tuple(_read_header(p) for p in resolved)
    first = headers[0]
    for i in range(1, len(resolved)):
        path, header = resolved[i], headers[i]
        if header.run_id != first.run_id:
            raise JournalError(
                f"{path}: run {header.run_id} is not the run of {resolved[0]} ({first.run_id})"
            )
        if header.segment != first.segment + i:
            raise JournalError(
                f"{path}: segment {header.segment} does not follow {resolved[i - 1]} "
                f"(segment {headers[i - 1].segment}); give the files oldest first"
            )
    return Journal(resolved, headers)


def _same_run(path: Path, header: JournalHeader) -> bool:
    """Whether ``path`` is the next segment of ``header``'s run (False if it is not a
    journal at all): a ``PATH.1`` beside it was rotated, not left by a run that was killed."""
    try:
        other = _read_header(path)
    except JournalError:
        return False
    return other.run_id == header.run_id and other.segment == header.segment + 1


def _open(path: Path) -> Any:
    try:
        if path.name.endswith(".gz"):
            return gzip.open(path, "rb")
        return open(path, "rb")
    except FileNotFoundError:
        raise JournalError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise JournalError(f"{path}: is a directory, not a journal") from None
    except OSError as error:
        raise JournalError(f"{path}: cannot be read: {error.strerror}") from None


def _why(error: OSError | EOFError) -> str:
    """An I/O error in a few words (a gzip error has no ``strerror``)."""
    return str(getattr(error, "strerror", None) or error or type(error).__name__)


_MAX_HEADER_BYTES: Final = 1 << 20
"""A header line longer than this is not a header (a binary file, say): it is not read whole."""


def _read_header(path: Path) -> JournalHeader:
    with _open(path) as fh:
        try:
            raw = fh.readline(_MAX_HEADER_BYTES)
        except (OSError, EOFError) as error:
            raise JournalError(f"{path}: cannot be read: {_why(error)}") from None
    where = f"{path} line 1"
    if not raw.strip():
        raise JournalError(f"{where}: empty, not a journal")
    if len(raw) == _MAX_HEADER_BYTES and not raw.endswith(b"\n"):
        raise JournalError(f"{where}: longer than {_MAX_HEADER_BYTES} bytes: not a journal header")
    try:
        obj = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise JournalError(f"{where}: not a journal header (not JSON: {error})") from None
    if not isinstance(obj, dict) or obj.get("type") != "header":
        kind = obj.get("type") if isinstance(obj, dict) else type(obj).__name__
        raise JournalError(f"{where}: the first line must be a journal header, got {kind!r}")
    return _parse_header(obj, where)


def _records(path: Path, warnings: list[str]) -> Iterator[tuple[str, Body]]:
    """The records after the header, with where they are; a bad last line is a warning."""
    with _open(path) as fh:
        fh.readline()  # the header, checked by read_journal
        number = 1
        pending: tuple[int, bytes] | None = None
        while True:
            try:
                raw = fh.readline()
            except EOFError as error:  # a .gz cut short: its complete lines are kept
                warnings.append(
                    f"{path}: the compressed file ends early ({_why(error)}); the records "
                    f"before line {number + 1} are read, the rest is lost"
                )
                if pending is not None:
                    cut = not pending[1].endswith(b"\n")
                    record = _record(path, *pending, cut=cut, warnings=warnings)
                    if record is not None:
                        yield record
                return
            except OSError as error:
                raise JournalError(f"{path}: cannot be read: {_why(error)}") from None
            if pending is not None:
                cut = not raw and not pending[1].endswith(b"\n")  # a last line cut short
                record = _record(path, *pending, cut=cut, warnings=warnings)
                if record is not None:
                    yield record
            if not raw:
                return
            number += 1
            pending = (number, raw)


def _record(
    path: Path, number: int, raw: bytes, *, cut: bool, warnings: list[str]
) -> tuple[str, Body] | None:
    """One record; None for a last line cut short (no newline at its end), with a warning."""
    where = f"{path} line {number}"
    try:
        obj = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        if cut:
            warnings.append(
                f"{where}: truncated last line ignored ({error}); the daemon was probably "
                "stopped mid-write"
            )
            return None
        raise JournalError(f"{where}: not a JSON object: {error}") from None
    if not isinstance(obj, dict):
        raise JournalError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind == "tick":
        return where, _parse_tick(obj, where)
    if kind == "final":
        return where, FinalEntry(
            reason=_get(obj, "reason", str, where),
            now_s=_float(obj, "now_s", where),
            torque=_parse_sent(_get(obj, "torque", dict, where), f"{where}: torque"),
        )
    if kind == "end":
        return where, EndEntry(
            reason=_get(obj, "reason", str, where),
            ticks=_get(obj, "ticks", int, where),
            overruns=_get(obj, "overruns", int, where),
        )
    if kind == "header":
        raise JournalError(f"{where}: a second header inside one file")
    raise JournalError(f"{where}: unknown record type {kind!r}")


def _get(obj: Mapping[str, Any], key: str, kind: type[Any], where: str) -> Any:
    if key not in obj:
        raise JournalError(f"{where}: {key}: missing")
    value = obj[key]
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if not ok:
        raise JournalError(
            f"{where}: {key}: expected {kind.__name__}, got {type(value).__name__} {value!r:.40}"
        )
    return value


def _float(obj: Mapping[str, Any], key: str, where: str) -> float:
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise JournalError(f"{where}: {key}: expected a number, got {value!r:.40}")
    return float(value)


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _hex(text: Any, where: str) -> bytes:
    if not isinstance(text, str):
        raise JournalError(f"{where}: expected a hex string, got {text!r:.40}")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise JournalError(f"{where}: not hex: {text!r:.40}") from None


def _parse_header(obj: Mapping[str, Any], where: str) -> JournalHeader:
    if obj.get("format") != FORMAT:
        raise JournalError(f"{where}: format: expected {FORMAT!r}, got {obj.get('format')!r}")
    version = _get(obj, "version", int, where)
    if version == 1:
        raise JournalError(
            f"{where}: version: a version-1 journal (written by rpic_can "
            f"{obj.get('package_version', '?')}, before the one-loop change); this rpic_can "
            f"reads version {VERSION}, whose ticks hold the raw lateness the loop decides from. "
            "Replay it with the rpic_can that wrote it, or record the drive again"
        )
    if version != VERSION:
        raise JournalError(
            f"{where}: version: this rpic_can reads journal version {VERSION}, got {version}"
        )
    first_k = obj.get("first_k")
    if first_k is not None and (isinstance(first_k, bool) or not isinstance(first_k, int)):
        raise JournalError(f"{where}: first_k: expected an int or null, got {first_k!r:.40}")
    environment = _get(obj, "environment", dict, where)
    calibration = obj.get("calibration")
    if calibration is not None and not isinstance(calibration, dict):
        raise JournalError(
            f"{where}: calibration: expected an object or absent, got {calibration!r:.40}"
        )
    return JournalHeader(
        run_id=_get(obj, "run_id", str, where),
        segment=_get(obj, "segment", int, where),
        first_k=first_k,
        package_version=_get(obj, "package_version", str, where),
        environment={str(k): str(v) for k, v in environment.items()},
        dbc_sha256=_get(obj, "dbc_sha256", str, where),
        started_utc=_get(obj, "started_utc", str, where),
        started_monotonic_s=_float(obj, "started_monotonic_s", where),
        config=_get(obj, "config", dict, where),
        version=version,
        calibration=calibration,
    )


def _parse_sent(obj: Mapping[str, Any], where: str) -> SentFrame:
    counter = _get(obj, "counter", int, where)
    if not 0 <= counter <= 15:
        raise JournalError(f"{where}: counter: {counter} is outside 0..15")
    signals = _get(obj, "signals", dict, where)
    for name, value in signals.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise JournalError(f"{where}: signals.{name}: expected a number, got {value!r:.40}")
    return SentFrame(
        counter=counter,
        signals=signals,
        data=_hex(obj.get("data"), f"{where}: data"),
        sent=_get(obj, "sent", bool, where),
    )


_FAULTS = {code.name.lower(): code for code in FaultCode if code is not FaultCode.NONE}
_ALL_FAULTS = {code.name.lower(): code for code in FaultCode}
_STATES = {state.name.lower(): state for state in GateState}


def _parse_tick(obj: Mapping[str, Any], where: str) -> TickEntry:
    k = _get(obj, "k", int, where)
    if k < 0:
        raise JournalError(f"{where}: k: a tick index is >= 0, got {k}")
    where = f"{where} (k={k})"
    frames: list[Frame] = []
    for i, item in enumerate(_get(obj, "frames", list, where)):
        at = f"{where}: frames[{i}]"
        if not isinstance(item, list) or len(item) != 3:
            raise JournalError(f"{at}: expected [id, data hex, stamp], got {item!r:.60}")
        arbitration_id, data, stamp = item
        if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int):
            raise JournalError(f"{at}: id: expected an int, got {arbitration_id!r:.40}")
        if not _is_finite_number(stamp):
            raise JournalError(f"{at}: stamp: expected a finite number, got {stamp!r:.40}")
        frames.append((arbitration_id, _hex(data, f"{at}: data"), float(stamp)))
    dropped: list[DroppedFrame] = []
    for i, item in enumerate(obj.get("dropped", [])):
        at = f"{where}: dropped[{i}]"
        if not isinstance(item, list) or len(item) != 3:
            raise JournalError(f"{at}: expected [id, reason, stamp], got {item!r:.60}")
        arbitration_id, reason, stamp = item
        if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int):
            raise JournalError(f"{at}: id: expected an int, got {arbitration_id!r:.40}")
        if reason not in _DROP_REASONS:
            raise JournalError(f"{at}: reason: unknown {reason!r}; known: {list(_DROP_REASONS)}")
        if not _is_finite_number(stamp):
            raise JournalError(f"{at}: stamp: expected a finite number, got {stamp!r:.40}")
        dropped.append((arbitration_id, reason, float(stamp)))
    forced: list[ForcedFault] = []
    for i, item in enumerate(obj.get("forced", [])):
        at = f"{where}: forced[{i}]"
        if not isinstance(item, dict) or item.get("at") not in ("before", "after"):
            raise JournalError(f"{at}: expected {{'at': 'before'|'after', 'fault': name}}")
        fault = _FAULTS.get(str(item.get("fault")))
        if fault is None:
            raise JournalError(
                f"{at}: fault: unknown {item.get('fault')!r}; known: {sorted(_FAULTS)}"
            )
        forced.append(ForcedFault(item["at"], fault))
    status = obj.get("status")
    now_s = _float(obj, "now_s", where)
    if not math.isfinite(now_s):
        raise JournalError(f"{where}: now_s: expected a finite number, got {now_s!r}")
    late_s = _float(obj, "late_s", where)
    if not math.isfinite(late_s):
        raise JournalError(f"{where}: late_s: expected a finite number, got {late_s!r}")
    state = _STATES.get(str(obj.get("state")))
    if state is None:
        raise JournalError(
            f"{where}: state: unknown {obj.get('state')!r}; known: {sorted(_STATES)}"
        )
    latched = _ALL_FAULTS.get(str(obj.get("fault")))
    if latched is None:
        raise JournalError(
            f"{where}: fault: unknown {obj.get('fault')!r}; known: {sorted(_ALL_FAULTS)}"
        )
    trusted_mask = _get(obj, "trusted_mask", int, where)
    overruns = _get(obj, "overruns", int, where)
    if trusted_mask < 0 or overruns < 0:
        raise JournalError(
            f"{where}: trusted_mask and overruns are >= 0, got {trusted_mask} and {overruns}"
        )
    return TickEntry(
        k=k,
        now_s=now_s,
        late_s=late_s,
        lateness_s=_float(obj, "lateness_s", where),
        frames=tuple(frames),
        forced=tuple(forced),
        dropped=tuple(dropped),
        torque=_parse_sent(_get(obj, "torque", dict, where), f"{where}: torque"),
        status=None
        if status is None
        else _parse_sent(_get(obj, "status", dict, where), f"{where}: status"),
        state=state,
        fault=latched,
        trusted_mask=trusted_mask,
        overruns=overruns,
    )
