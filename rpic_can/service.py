"""The cruise-control service: the real-time shell around the loop, over a python-can bus.

Data flows one way (DESIGN.md §1): frames in (a :class:`can.Notifier` thread appends them to
a queue, stamped with the monotonic clock) → each tick the shell drains the queue into one
:meth:`~rpic_can.loop.ControlLoop.step` (validity, decision, request, status frame, forced
faults: the tick's order lives there, not here) → the shell logs the step's events, tells
systemd, journals the tick and hands telemetry its record on a side branch that never blocks.

Timing: ticks sit on absolute monotonic deadlines ``start + k · tick`` (no drift); the shell
sleeps to the deadline of the loop's next ``k`` and passes how late it woke. The loop skips
missed deadlines (an overrun) and latches LOOP_OVERRUN beyond ``loop.overrun_fault_s``.
Overruns and jitter go to telemetry and the status frame.

Shutdown: SIGTERM/SIGINT (or :meth:`CruiseService.stop`) ends the loop after the current
tick; the last torque frame sent is the inactive request; then STOPPING, journal and telemetry
flush, and the bus closes. An unexpected exception in a tick also sends the inactive request
before it propagates (the CLI turns it into a non-zero exit, and systemd restarts the service).

Journal: with ``journal.path`` set, every tick's drained frames, forced faults and sent frames
go to a tick journal (:mod:`rpic_can.journal`) that ``rpic-can replay`` re-runs exactly.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from rpic_can.arrival import SocketWaits, arrival
from rpic_can.bus_errors import bus_open_reason
from rpic_can.calibration_store import load_state, move_aside, save_state
from rpic_can.codec import Codec
from rpic_can.config import ServiceConfig
from rpic_can.cruise import CruiseControl, TickResult, request_signals
from rpic_can.journal import DroppedFrame, FinalEntry, JournalWriter, journal_path_problem
from rpic_can.keys import KeyFileError, key_file_path, load_key_file
from rpic_can.loop import (
    OWN_MESSAGES,
    ControlLoop,
    LoopCounters,
    TickInput,
    TickOutput,
    journal_entry,
    journal_header,
)
from rpic_can.safety import FaultCode, GateState, TorqueCommand
from rpic_can.sdnotify import Notifier, watchdog_interval_s
from rpic_can.secure_bus import SecureLink, fd_message
from rpic_can.telemetry import (
    Telemetry,
    TickRecord,
    file_path_problem,
    sink_problems,
)
from rpic_can.validity import Receiver, is_classic_data_frame

__all__ = [
    "BusOpenError",
    "CruiseService",
    "LoopStats",
    "open_bus",
    "preflight",
    "receive_filters",
    "size_receive_queue",
    "socket_drops",
]

log = logging.getLogger("rpic_can.service")

GIL_SWITCH_INTERVAL_S = 0.0005
"""How long another Python thread may hold the GIL while the loop waits (s)."""

_LEVELS = {"info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
_TELEMETRY_LEVELS = {"info": "info", "warning": "warn", "error": "error"}


@dataclass
class LoopStats:
    """Timing and bus counters of a running service.

    Attributes:
        counters: the loop's own counts (:class:`~rpic_can.loop.LoopCounters`), also as the
            read-only ``ticks``, ``overruns``, ``rx_frames``, ``tx_frames``, ``tx_errors``.
        ticks: ticks run.
        overruns: ticks that started one period or more after their deadline.
        jitter_s: lateness of every tick start (s), the most recent ``maxlen`` of them.
        tick_cpu_s: CPU time of each tick's work (s), the most recent ``maxlen`` of them.
        rx_frames: frames received; tx_frames / tx_errors: frames sent / failed sends.
        slowest_tick: ``(k, wall_s, cpu_s)`` of the tick that took longest from its start to its
            end (wall clock), with the loop thread's CPU time in it: CPU close to wall means the
            tick's own work (or a garbage collection in it) was slow; CPU far below wall means
            the thread waited (another thread held the GIL, or the machine ran other work).
        gc_runs / gc_longest_s: garbage collections while the loop ran (any thread) and the
            longest one (s).
    """

    counters: LoopCounters = field(default_factory=LoopCounters)
    jitter_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    tick_cpu_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    slowest_tick: tuple[int, float, float] | None = None
    gc_runs: int = 0
    gc_longest_s: float = 0.0

    @property
    def ticks(self) -> int:
        return self.counters.ticks

    @property
    def overruns(self) -> int:
        return self.counters.overruns

    @property
    def rx_frames(self) -> int:
        return self.counters.rx_frames

    @property
    def tx_frames(self) -> int:
        return self.counters.tx_frames

    @property
    def tx_errors(self) -> int:
        return self.counters.tx_errors

    def describe_timing(self) -> str:
        """One line on the ticks' CPU, the slowest tick and the collections (for the stop log)."""
        if self.slowest_tick is None:
            return "no tick ran"
        k, wall_s, cpu_s = self.slowest_tick
        cpu = sorted(self.tick_cpu_s)
        p50, p99 = cpu[len(cpu) // 2], cpu[min(len(cpu) - 1, (99 * len(cpu)) // 100)]
        return (
            f"tick CPU p50 {p50 * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms; slowest tick k={k}: "
            f"{wall_s * 1e3:.1f} ms, {cpu_s * 1e3:.1f} ms of it CPU in the loop thread; garbage "
            f"collections: {self.gc_runs}, longest {self.gc_longest_s * 1e3:.1f} ms"
        )


class _GcTimer:
    """Counts garbage collections and keeps the longest (a ``gc.callbacks`` entry)."""

    def __init__(self, stats: LoopStats) -> None:
        self._stats = stats
        self._started = 0.0

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._started = time.perf_counter()
            return
        self._stats.gc_runs += 1
        self._stats.gc_longest_s = max(
            self._stats.gc_longest_s, time.perf_counter() - self._started
        )


class BusOpenError(OSError):
    """The configured CAN bus could not be opened; the message names interface and channel."""


def receive_filters(
    codec: Codec, link: SecureLink | None = None
) -> list[can.typechecking.CanFilter]:
    """Acceptance filters for the frames the service reads: every catalogue message but its own
    (and, in the secured profile, their sync frames).

    On SocketCAN they are installed in the kernel (``CAN_RAW_FILTER``), so frames on other ids —
    a flood of high-priority frames, say — never reach the process, and cost it nothing.
    """
    ids = [spec.frame_id for spec in codec.specs if spec.name not in OWN_MESSAGES]
    if link is not None:
        ids += [i for i in link.receive_ids if i not in ids]
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


def input_messages(codec: Codec) -> tuple[str, ...]:
    """The catalogue's messages the service receives (all but its own)."""
    return tuple(spec.name for spec in codec.specs if spec.name not in OWN_MESSAGES)


def make_secure_link(
    config: ServiceConfig, codec: Codec, *, move_bad_state: bool = True
) -> SecureLink | None:
    """The secured profile's link (``security.mode = "secoc"``), or None for the classic one:
    the key file read and checked (:mod:`rpic_can.keys`), the state of an earlier run restored
    (an unusable state file is moved aside to ``PATH.bad``: the link then waits for the
    senders' syncs, as on a new vehicle; with ``move_bad_state`` false it is left alone and
    :class:`BadSecurityState` says why, for ``check-config``).

    Raises:
        ValueError: the key file cannot be used (the message names it and why).
    """
    security = config.security
    if security.mode == "none":
        return None
    try:
        slots = load_key_file(key_file_path(security.key_file))
    except KeyFileError as error:
        raise ValueError(f"security: {error}") from None
    state = None
    if security.state_path is not None:
        try:
            state = load_state(security.state_path)
            return SecureLink(
                security,
                codec,
                slots,
                receives=input_messages(codec),
                sends=OWN_MESSAGES,
                state=state,
            )
        except ValueError as error:
            fate = "leave it in place" if security.state_path.is_dir() else "move it aside"
            if not move_bad_state:
                raise BadSecurityState(
                    f"security.state_path: {error}; run would {fate} and wait for the "
                    "senders' syncs"
                ) from None
            aside = move_aside(security.state_path)
            log.warning(
                "security: the freshness state is not usable (%s); %s, waiting for the "
                "senders' syncs",
                error,
                f"moved to {aside}" if aside is not None else "left in place",
            )
    return SecureLink(security, codec, slots, receives=input_messages(codec), sends=OWN_MESSAGES)


class BadSecurityState(ValueError):
    """The freshness state file cannot be used (``run`` moves it aside and goes on)."""


def open_bus(config: ServiceConfig, link: SecureLink | None = None) -> can.BusABC:
    """Open the configured python-can bus (``socketcan``/``can0`` in a vehicle), receiving only
    the catalogue's input frames (:func:`receive_filters`); CAN FD in the secured profile. Its
    kernel socket's receive queue is sized by ``bus.receive_queue_bytes``
    (:func:`size_receive_queue`)."""
    opened = _open_bus(config, link)
    asked = config.bus.receive_queue_bytes
    granted = size_receive_queue(opened, asked) if asked else None
    if granted is not None and granted < 2 * asked:
        log.warning(
            "the bus socket's receive queue is %d bytes, not the %d asked "
            "(bus.receive_queue_bytes, doubled by the kernel): net.core.rmem_max caps it; "
            "a reader thread not run for a while loses frames sooner "
            "(service/60-rpic-can.conf raises the cap)",
            granted,
            2 * asked,
        )
    elif granted is not None:
        log.info("the bus socket's receive queue is %d bytes", granted)
    return opened


def size_receive_queue(bus: can.BusABC, asked_bytes: int) -> int | None:
    """Ask the kernel for an ``asked_bytes`` receive queue on ``bus``'s socket (``SO_RCVBUF``;
    Linux caps the request at ``net.core.rmem_max`` and doubles it for its own bookkeeping) and
    return the size it granted, or None for a bus without a kernel socket (python-can's virtual
    bus, other interfaces).

    Raises:
        ValueError: ``asked_bytes`` is not a positive number of bytes.
    """
    if asked_bytes <= 0:
        raise ValueError(f"asked_bytes: must be a positive number of bytes, got {asked_bytes}")
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, asked_bytes)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError as error:
        log.warning("the bus socket's receive queue cannot be sized: %s", error)
        return None


def _open_bus(config: ServiceConfig, link: SecureLink | None) -> can.BusABC:
    bus = config.bus
    filters = receive_filters(Codec(), link)
    fd: dict[str, Any] = {"fd": True} if link is not None else {}
    try:
        if bus.interface in ("socketcan", "virtual"):  # socketcan: the link owns the bitrate
            return can.Bus(interface=bus.interface, channel=bus.channel, can_filters=filters, **fd)
        return can.Bus(
            interface=bus.interface,
            channel=bus.channel,
            bitrate=bus.bitrate,
            can_filters=filters,
            **fd,
        )
    except (OSError, can.CanError, ValueError) as error:
        raise BusOpenError(
            f"cannot open the CAN bus (interface {bus.interface!r}, channel {bus.channel!r}): "
            f"{bus_open_reason(error, bus.channel)}"
        ) from error


SO_MEMINFO = 55
"""Linux's ``SO_MEMINFO`` socket option (<asm-generic/socket.h>; Python's socket module does
not name it): an array of the socket's memory counters, ``SK_MEMINFO_VARS`` u32 values."""
SK_MEMINFO_VARS = 9
SK_MEMINFO_DROPS = 8
"""Index of ``sk_drops`` in ``SO_MEMINFO``'s array (<linux/sock_diag.h>): frames the kernel
dropped at the socket because its receive queue was full."""


def socket_drops(bus: can.BusABC) -> int | None:
    """Frames the kernel dropped at ``bus``'s socket because its receive queue was full (the
    reader did not keep up), or None when that cannot be known: a bus without a kernel socket
    (python-can's virtual bus, other interfaces) or a kernel without ``SO_MEMINFO``."""
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * SK_MEMINFO_VARS)
    except OSError:
        return None
    if len(raw) < 4 * SK_MEMINFO_VARS:
        return None
    return int(struct.unpack_from(f"={SK_MEMINFO_VARS}I", raw)[SK_MEMINFO_DROPS])


def preflight(config: ServiceConfig) -> list[str]:
    """Every start-up check of ``rpic-can run`` that needs no bus, made the way ``run`` makes
    them: the codec and the packaged DBC, the receive rules, the whole numeric path built from
    the configuration and run once on made-up data (as the loop's warm-up does), the torque
    limits encoded into a request frame. Returns warnings: what ``run`` would switch off and
    go on without (a telemetry sink, the journal).

    Raises:
        ValueError, RuntimeError, OSError: what would stop ``run`` from starting.
    """
    codec = Codec()
    Receiver(codec, config.validity)
    state_warning = None
    try:
        make_secure_link(config, codec, move_bad_state=False)
    except BadSecurityState as error:
        state_warning = str(error)
    cruise = CruiseControl(config)
    cruise.warm_up()
    s = config.safety
    for torque in (s.torque_min_nm, s.torque_max_nm):
        codec.encode("TORQUE_REQUEST", request_signals(TorqueCommand(True, torque)), 0)
    warnings = [
        f"telemetry {sink}: {why}; run goes on without it"
        for sink, why in sink_problems(config.telemetry).items()
    ]
    if config.journal.path is not None:
        why = journal_path_problem(config.journal.path) or file_path_problem(config.journal.path)
        if why is not None:
            warnings.append(f"journal: {why}; run goes on without it")
    kept = (
        ("compensation.state_path", config.compensation.state_path, config.compensation.enabled),
        # (a bad freshness state file is already said, with what run would do about it)
        ("security.state_path", config.security.state_path, config.security.mode != "none"),
    )
    for setting, state_path, used in kept:
        if (
            state_path is not None
            and used
            and not (setting.startswith("security") and state_warning is not None)
        ):
            why = file_path_problem(state_path)
            if why is not None:
                warnings.append(f"{setting}: {why}; run goes on without keeping that state")
    if state_warning is not None:
        warnings.append(state_warning)
    return warnings


def make_telemetry(
    config: ServiceConfig, sensor_names: tuple[str, ...], wheels: tuple[str, ...] = ()
) -> Telemetry:
    """The service's telemetry from the configuration, tolerant: a sink that cannot be opened
    (port in use, folder not writable, rerun-sdk missing) is logged and left out. ``wheels``:
    the sensors whose learnt calibration the records carry."""
    return Telemetry(
        config.telemetry,
        sensor_names,
        u_limits=(config.safety.torque_min_nm, config.safety.torque_max_nm),
        eta=config.design.eta_mps2,
        wheel_names=wheels,
        tolerant=True,
    )


class _FrameQueue(can.Listener):
    """Receive side: stamp each frame with its arrival on the monotonic clock and queue it
    (never blocks).

    With ``kernel_stamps`` (SocketCAN) the stamp is the kernel's receive time
    (:mod:`rpic_can.arrival`), so a frame that waited in the socket while this thread ran
    behind keeps its age; :attr:`waits` counts the waits. Otherwise (python-can's virtual bus
    in tests) a frame arrives when it is read.

    In the secured profile each frame is verified here, on the receive thread, as it arrives:
    the loop gets the authentic PDUs, and what was dropped and why (:attr:`dropped`).

    Frames that arrived before the loop's first deadline (:meth:`start_at`) are dropped, not
    queued: what the bus sent while the daemon started (a restart with the car driving) is
    history, and tick 0 decoding all of it latched LOOP_OVERRUN in the VM on every restart.
    They are counted in :attr:`discarded`; their waits are not among :attr:`waits`."""

    def __init__(
        self,
        clock: Callable[[], float],
        link: SecureLink | None = None,
        *,
        kernel_stamps: bool = False,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.frames: deque[tuple[int, bytes, float]] = deque(maxlen=65_536)
        self.dropped: deque[DroppedFrame] = deque(maxlen=65_536)
        self._clock = clock
        self._wall_clock = wall_clock
        self._link = link
        self.kernel_stamps = kernel_stamps
        self.waits = SocketWaits()
        self.errors = 0
        self.accept_from_s = -math.inf
        """Frames that arrived before this (monotonic s) are dropped: see :meth:`start_at`."""
        self.discarded = 0

    def start_at(self, start_s: float) -> int:
        """Take only frames that arrive from ``start_s`` (monotonic s) on; drop those queued.

        Returns how many queued frames were dropped. The socket waits start over: they are
        the loop's, not the start-up's. A frame the reader thread had stamped before this call
        and queues just after it reaches the loop as a late frame (the validity layer judges
        its age); one at most."""
        self.accept_from_s = start_s
        queued = len(self.frames)
        self.frames.clear()
        self.discarded += queued
        self.waits = SocketWaits()
        return queued

    def _arrived(self, msg: can.Message) -> float:
        """The frame's arrival, monotonic s; its wait is counted if it is not dropped."""
        if not self.kernel_stamps:
            return self._clock()
        came = arrival(self._clock(), self._wall_clock(), msg.timestamp)
        if came.stamp_s >= self.accept_from_s:
            self.waits.add(came.waited_s)
        return came.stamp_s

    def on_message_received(self, msg: can.Message) -> None:
        link = self._link
        if link is not None and not (
            msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
        ):
            now = self._arrived(msg)
            # Verified even when dropped: a sync frame moves the freshness on.
            verdict = link.receive(msg.arbitration_id, bytes(msg.data), now)
            if now < self.accept_from_s:
                self.discarded += 1
            elif isinstance(verdict, bytes):
                self.frames.append((msg.arbitration_id, verdict, now))
            elif verdict is not None:
                self.dropped.append((msg.arbitration_id, verdict.value, now))
            return
        if not is_classic_data_frame(msg):
            self.errors += msg.is_error_frame
            return
        now = self._arrived(msg)
        if now < self.accept_from_s:
            self.discarded += 1
        else:
            self.frames.append((msg.arbitration_id, bytes(msg.data), now))

    def on_error(self, exc: Exception) -> None:
        self.errors += 1


class CruiseService:
    """The daemon: owns the bus, the loop, the notify socket and telemetry.

    Args:
        config: validated configuration.
        bus: an open python-can bus; by default one is opened from ``config.bus``.
        clock: monotonic clock in seconds (tests may pass a fake).
        notifier: systemd notify sender (default: from ``$NOTIFY_SOCKET``).
        telemetry: telemetry sink (default: from ``config.telemetry``).
        on_tick: called with every tick's result (in the loop thread; keep it cheap).

    Attributes:
        journal: the tick journal's writer while running with ``journal.path`` set (it stays
            after :meth:`run` for its counters), else None.
    """

    def __init__(
        self,
        config: ServiceConfig,
        bus: can.BusABC | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        notifier: Notifier | None = None,
        telemetry: Telemetry | None = None,
        on_tick: Callable[[TickResult], None] | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.notify = notifier if notifier is not None else Notifier()
        self.loop = ControlLoop(config, self._transmit)
        self._calibration_saved_s = -math.inf
        self._calibration_saver: threading.Thread | None = None
        self._calibration_save_failed = False
        self._restore_calibration()
        self._starting_calibration = (
            self.cruise.calibration.state() if self._calibration_restored else None
        )
        # Telemetry never keeps the controller from starting: a sink that cannot be opened is
        # logged and left out (Telemetry.disabled_sinks), the others go on.
        wheels = self.cruise.calibration.wheels if config.compensation.enabled else ()
        self._calibrated = bool(wheels)
        self.telemetry = (
            telemetry
            if telemetry is not None
            else make_telemetry(config, self.cruise.sensors, tuple(wheels))
        )
        self._own_bus = bus is None
        try:
            self.link = make_secure_link(config, self.codec)
            """The secured profile's link (``security.mode = "secoc"``), else None."""
            self.bus = bus if bus is not None else open_bus(config, self.link)
        except BaseException:
            self.telemetry.close()
            raise
        self._security_saver: threading.Thread | None = None
        self.on_tick = on_tick
        self.stats = LoopStats(self.loop.counters)
        self._queue = _FrameQueue(
            clock, self.link, kernel_stamps=config.bus.interface == "socketcan"
        )
        self._notifier: can.Notifier | None = None
        self._stop = threading.Event()
        self._last: TickResult | None = None
        self._status_text = ""
        self.journal: JournalWriter | None = None

    @property
    def codec(self) -> Codec:
        return self.loop.codec

    @property
    def receiver(self) -> Receiver:
        return self.loop.receiver

    @property
    def cruise(self) -> CruiseControl:
        return self.loop.cruise

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask the loop to end after the current tick (safe from a signal handler)."""
        self._stop.set()

    @property
    def last_result(self) -> TickResult | None:
        return self._last

    @property
    def frames_before_start(self) -> int:
        """Frames dropped because they arrived before the loop's first deadline (the bus's
        traffic while the daemon started); the journal holds none of them."""
        return self._queue.discarded

    def run(self, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` (or for ``duration_s``), then shut down cleanly.

        Raises whatever a tick raised, after sending the inactive request.
        """
        tick_s = self.config.loop.tick_s
        # The receive and telemetry threads share the GIL with the loop; by default a waiting
        # thread gets it only after 5 ms. A short interval bounds how late a tick can start.
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_interval, GIL_SWITCH_INTERVAL_S))
        # Everything allocated so far (modules, config, codec, numpy, rerun: ~85k objects) lives
        # as long as the process. A full collection scans it all — about 30 ms on a desktop
        # core, several ticks — whenever enough new objects survive. Frozen, it is never
        # scanned again; what the loop allocates is still collected.
        gc.collect()
        gc.freeze()
        gc_timer = _GcTimer(self.stats)
        gc.callbacks.append(gc_timer)
        try:
            self._run(tick_s, duration_s)
        finally:
            gc.callbacks.remove(gc_timer)
            gc.unfreeze()
            sys.setswitchinterval(switch_interval)

    def _run(self, tick_s: float, duration_s: float | None) -> None:
        try:
            self._notifier = can.Notifier(self.bus, [self._queue], timeout=0.05)
            self._open_journal()
            warm = time.perf_counter()
            self.cruise.warm_up()
            log.debug("numeric path warmed up in %.1f ms", (time.perf_counter() - warm) * 1e3)
        except BaseException:
            log.exception("cannot start the control loop: sending the inactive request")
            self._send_final("start-up failed")
            self._shutdown("start-up failed")
            raise
        watchdog_s = watchdog_interval_s()
        if self.link is not None:
            self._send_syncs(self.clock())  # before any frame: receivers join at once
            kcv = self.link.key_check_values
            log.info(
                "security: secoc (%d-bit authenticator, %d-bit freshness), key kcv %s%s",
                self.config.security.mac_bits,
                self.config.security.freshness_bits,
                kcv[0],
                "".join(f", previous kcv {v}" for v in kcv[1:]),
            )
        self.notify.ready(self._describe(GateState.OFF, FaultCode.NONE))
        log.info(
            "running on %s %s at %g Hz (control every %g s)",
            self.config.bus.interface,
            self.config.bus.channel,
            self.config.loop.rate_hz,
            self.config.loop.control_period_s,
        )
        start = self.clock()
        dropped = self._queue.start_at(start)
        if dropped:
            log.info("start-up: %d frames that arrived before the first tick dropped", dropped)
        end = start + duration_s if duration_s is not None else math.inf
        next_watchdog = start
        try:
            while not self._stop.is_set():
                deadline = start + self.loop.k * tick_s
                if deadline >= end:
                    break
                now = self._sleep_until(deadline)
                cpu0, wall0 = time.thread_time(), time.perf_counter()
                out = self._tick(now, now - deadline)
                self.stats.jitter_s.append(out.lateness_s)
                if now - self._calibration_saved_s >= self.config.compensation.state_save_s:
                    self._save_calibration_in_background(now)
                if watchdog_s is not None and now >= next_watchdog:
                    self.notify.watchdog()
                    next_watchdog = now + watchdog_s
                cpu_s, wall_s = time.thread_time() - cpu0, time.perf_counter() - wall0
                self.stats.tick_cpu_s.append(cpu_s)
                slowest = self.stats.slowest_tick
                if slowest is None or wall_s > slowest[1]:
                    self.stats.slowest_tick = (out.k, wall_s, cpu_s)
        except BaseException:
            log.exception("internal error in the control loop: sending the inactive request")
            self._send_final("internal error")
            self._shutdown("internal error")
            raise
        self._send_final("stopped")
        self._shutdown("stopped")

    def _open_journal(self) -> None:
        j = self.config.journal
        if j.path is None:
            return
        try:
            writer = JournalWriter(
                j.path,
                journal_header(self.config, self.clock(), self._starting_calibration),
                max_bytes=j.max_bytes,
                flush_interval_s=j.flush_interval_s,
            )
        except Exception:  # the journal must never keep the service from running
            log.exception("tick journal: cannot be set up; running without it")
            return
        if writer.open():
            log.info("tick journal: %s", j.path)
        self.journal = writer

    def _send_final(self, reason: str) -> None:
        """The last frame: the inactive request, journaled as the run's final record."""
        sent = self.loop.final()
        if self.journal is not None:
            self.journal.final(FinalEntry(reason, self.clock(), sent))

    # ------------------------------------------------------------------ one tick
    def _tick(self, now: float, late_s: float) -> TickOutput:
        """Drain the receive queue, run the loop's step, then say what it did."""
        frames, dropped = self._queue.frames, self._queue.dropped
        tick = TickInput(
            now,
            late_s,
            tuple([frames.popleft() for _ in range(len(frames))]),
            (),
            tuple([dropped.popleft() for _ in range(len(dropped))]) if dropped else (),
        )
        out = self.loop.step(tick)
        if self.link is not None:
            self._send_syncs(now)
            if self.link.save_due:
                self._save_security_in_background()
        if self.journal is not None and self.journal.active:
            self.journal.tick(journal_entry(tick, out))
        for event in out.events:
            log.log(_LEVELS[event.level], "%s", event.text)
            self.telemetry.event(out.k, now, event.text, level=_TELEMETRY_LEVELS[event.level])
        result = out.result
        text = self._describe(result.state, result.fault)
        if text != self._status_text:
            self._status_text = text
            self.notify.status(text)
        if self.telemetry.enabled:  # the record is not built for nothing
            self.telemetry.log(self._record(out))
        self._last = result
        if self.on_tick is not None:
            self.on_tick(result)
        return out

    def _describe(self, state: GateState, fault: FaultCode) -> str:
        return f"state={state.name.lower()} fault={fault.name.lower()}"

    def _record(self, out: TickOutput) -> TickRecord:
        r = out.result
        calibration = self.cruise.calibration if self._calibrated else None
        return TickRecord(
            tick=r.tick,
            time_s=r.time_s,
            raw_speeds=r.speeds_mps,
            trusted=r.trusted,
            estimate=r.estimate_mps,
            alpha=r.alpha,
            alpha_bound=r.alpha_bound,
            setpoint=r.reference_mps,
            u_requested=r.command.torque_nm,
            u_applied=r.applied_nm if math.isfinite(r.applied_nm) else None,
            state=r.state.name.lower(),
            fault=None if r.fault is FaultCode.NONE else r.fault.name.lower(),
            jitter_s=out.lateness_s,
            overruns=out.overruns,
            auth_dropped=None if self.link is None else self.loop.counters.auth_dropped,
            wheel_scales=None if calibration is None else tuple(calibration.scales),
            wheel_slips_per_knm=None if calibration is None else tuple(calibration.slip_per_knm),
        )

    # ------------------------------------------------------------------ frames out
    def _transmit(self, arbitration_id: int, data: bytes) -> str | None:
        if self.link is not None:
            msg = fd_message(arbitration_id, self.link.secure(arbitration_id, data))
        else:
            msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.002)
        except can.CanError as error:
            return str(error) or type(error).__name__
        return None

    def _send_syncs(self, now_s: float) -> None:
        """The secured profile's sync frames, when due (a send that fails waits for the next
        period: receivers that missed one take the next)."""
        assert self.link is not None
        for arbitration_id, data in self.link.syncs_due(now_s):
            with contextlib.suppress(can.CanError):
                self.bus.send(fd_message(arbitration_id, data), timeout=0.002)

    def _save_security(self, state: dict[str, object]) -> None:
        path = self.config.security.state_path
        if path is None or self.link is None:
            return
        try:
            save_state(path, state)
        except OSError as error:
            log.warning("security: the freshness state cannot be saved to %s (%s)", path, error)
            return
        self.link.saved()

    def _save_security_in_background(self) -> None:
        """The send counters have used half their reserve: save them (copied here, written
        off the loop's thread)."""
        saver = self._security_saver
        if self.link is None or (saver is not None and saver.is_alive()):
            return
        self._security_saver = threading.Thread(
            target=self._save_security,
            args=(self.link.state(),),
            name="security-save",
            daemon=True,
        )
        self._security_saver.start()

    # ------------------------------------------------------------------ helpers
    def _sleep_until(self, deadline: float) -> float:
        """Sleep to ``deadline`` (absolute, on :attr:`clock`); wake early only to stop."""
        while True:
            now = self.clock()
            remaining = deadline - now
            if remaining <= 0.0 or self._stop.is_set():
                return now
            time.sleep(min(remaining, 0.05))

    # ------------------------------------------------------------------ wheel calibration
    def _restore_calibration(self) -> None:
        """Continue from the calibration an earlier run learnt (``compensation.state_path``);
        an unusable file is moved aside to ``PATH.bad`` and the car starts uncalibrated."""
        self._calibration_restored = False
        c = self.config.compensation
        path = c.state_path
        if path is None or not c.enabled:
            return
        calibration = self.cruise.calibration
        try:
            state = load_state(path)
            if state is None:
                log.info("wheel calibration: none at %s yet; learning from scratch", path)
                return
            calibration.restore(state)
            self._calibration_restored = True
        except ValueError as error:
            bad = move_aside(path)
            log.warning(
                "wheel calibration: %s; %s, learning from scratch",
                error,  # (it names the path)
                f"moved to {bad}" if bad is not None else "left in place",
            )
            return
        scales = ", ".join(
            f"{w} {s:.4f}" for w, s in zip(calibration.wheels, calibration.scales, strict=True)
        )
        log.info("wheel calibration: restored from %s (scales %s)", path, scales)

    def _save_calibration(self, state: dict[str, object]) -> None:
        path = self.config.compensation.state_path
        if path is None:
            return
        try:
            save_state(path, state)
        except OSError as error:
            if not self._calibration_save_failed:  # once per episode, not once a minute
                log.warning("wheel calibration: cannot be saved to %s (%s)", path, error)
            self._calibration_save_failed = True
            return
        if self._calibration_save_failed:
            log.info("wheel calibration: saved to %s again", path)
        self._calibration_save_failed = False

    def _save_calibration_in_background(self, now_s: float) -> None:
        """Every ``state_save_s``: the state is copied on the loop's thread, written off it."""
        c = self.config.compensation
        self._calibration_saved_s = now_s
        if c.state_path is None or not c.enabled:
            return
        saver = self._calibration_saver
        if saver is not None and saver.is_alive():
            return  # the last write is still under way (a slow disk): skip this one
        self._calibration_saver = threading.Thread(
            target=self._save_calibration,
            args=(self.cruise.calibration.state(),),
            name="calibration-save",
            daemon=True,
        )
        self._calibration_saver.start()

    def _shutdown(self, why: str) -> None:
        self.notify.stopping(f"{why}; {self._status_text}")
        saver = self._calibration_saver
        if saver is not None:
            saver.join(5.0)
        if self.config.compensation.state_path is not None and self.config.compensation.enabled:
            self._save_calibration(self.cruise.calibration.state())
        if self.link is not None:
            if self._security_saver is not None:
                self._security_saver.join(5.0)
            self._save_security(self.link.state())
        if self.journal is not None:
            self.journal.close(reason=why, ticks=self.stats.ticks, overruns=self.stats.overruns)
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        try:
            self.telemetry.close()
        except Exception:  # telemetry must never keep the service from stopping
            log.exception("telemetry did not close cleanly")
        with contextlib.suppress(NotImplementedError, can.CanError):
            self.bus.flush_tx_buffer()
        dropped_at_socket = socket_drops(self.bus)
        if self._own_bus:
            self.bus.shutdown()
        log.info("%s after %d ticks, %d overruns", why, self.stats.ticks, self.stats.overruns)
        log.info("%s", self.stats.describe_timing())
        totals = self.receiver.counters().totals
        verdicts = ", ".join(f"{why}={count}" for why, count in sorted(totals.items()) if count)
        log.info("received frames by verdict: %s", verdicts or "none received")
        if self._queue.kernel_stamps:
            log.info("%s", self._queue.waits.describe())
        if dropped_at_socket:
            log.warning(
                "the kernel dropped %d frames at the bus socket: its receive queue was full "
                "(the reader thread did not keep up)",
                dropped_at_socket,
            )
