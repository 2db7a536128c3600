"""One tick of the service, written once: what the daemon, the replay and the simulator all run.

:class:`ControlLoop` owns everything a tick does between "the frames this tick drained" and
"the frames it sent": the codec, the validity layer (:class:`~rpic_can.validity.Receiver`), the
cruise decision (:class:`~rpic_can.cruise.CruiseControl`), the alive counters, the overrun rule
(a tick one period or more late skips the missed deadlines; later than ``loop.overrun_fault_s``
latches LOOP_OVERRUN before the tick), the bus-fault rule (``TX_FAILURES_FOR_BUS_FAULT`` failed
sends in a row while engaged latch BUS_FAULT after it) and the status cadence (an RPIC_STATUS
frame on every ``loop.ticks_per_status``-th deadline). The order of a tick is
:meth:`ControlLoop.step`, and only there:

1. skip the missed deadlines and count them as overruns; force LOOP_OVERRUN if too late;
2. force the faults the input names (an approximate bus-log replay only);
3. feed the drained frames to the validity layer, evaluate it at the tick's time;
4. decide (:meth:`CruiseControl.tick`);
5. encode and send the torque request; force BUS_FAULT if sends keep failing while engaged;
6. on status ticks, encode and send the status frame.

What surrounds it is a shell with its own I/O: the service (:mod:`rpic_can.service`: clock,
deadlines, bus, systemd notify, journal, telemetry), the replay (:mod:`rpic_can.replay`:
recorded inputs, recorded send results) and the simulator (``sim/closed_loop.py``: the
simulated ECU's frames). Sending is injected (:class:`Transmit`), so no clock, bus or file is
touched here, and a journal of :class:`TickInput` s plus the send results replays exactly.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Final, Literal

from rpic_can import __version__
from rpic_can.codec import COUNTER_MODULUS, Codec, Reason, default_dbc_path
from rpic_can.config import ServiceConfig
from rpic_can.cruise import (
    CruiseControl,
    TickResult,
    request_signals,
    status_signals,
)
from rpic_can.cruise_controller import CruiseController
from rpic_can.journal import (
    DroppedFrame,
    ForcedFault,
    Frame,
    JournalHeader,
    SentFrame,
    TickEntry,
    current_environment,
    file_sha256,
)
from rpic_can.safety import INACTIVE, FaultCode, GateState, TorqueCommand
from rpic_can.validity import Receiver

__all__ = [
    "OWN_MESSAGES",
    "TX_FAILURES_FOR_BUS_FAULT",
    "ControlLoop",
    "LoopCounters",
    "LoopEvent",
    "TickInput",
    "TickOutput",
    "Transmit",
    "journal_entry",
    "journal_header",
    "skipped_deadlines",
]

OWN_MESSAGES: Final = ("TORQUE_REQUEST", "RPIC_STATUS")
"""The messages the daemon sends (it never feeds them to its own validity layer)."""

TX_FAILURES_FOR_BUS_FAULT: Final = 10
"""Consecutive failed sends after which the bus is treated as faulty (frames, not ticks: a
status tick's request and status frame count as two)."""

CONTROLLER_STATUS_MEANING: Final = {
    "conservative": " (the car is not identified yet: planning with a cautious gain)",
    "hold": " (no plan could be made: holding the last request)",
    "designed": " (planning with the identified car)",
}
"""What a change of the controller's status means, for the log."""

Transmit = Callable[[int, bytes], "str | None"]
"""Hands a frame (arbitration id, payload) to the bus: None when it was accepted, else why not
(one line, for the log). The service sends on its bus, the replay answers from the journal,
the simulator hands the frame to the simulated ECU."""


def skipped_deadlines(late_s: float, tick_s: float) -> int:
    """Deadlines a tick ``late_s`` late skips (whole periods late; missed ones are not made up)."""
    return int(late_s // tick_s) if late_s >= tick_s else 0


@dataclass(frozen=True, slots=True)
class TickInput:
    """What one tick takes in from outside (with the send results, what the journal stores).

    Attributes:
        now_s: the tick's time (monotonic s): validity is evaluated and faults stamped at it.
        late_s: how late the tick started after the deadline of the tick the loop expects
            next (:attr:`ControlLoop.k`), in s. One period or more skips deadlines.
        frames: the frames drained from the receive queue, in arrival order, each
            ``(arbitration id, payload, receive stamp in monotonic s)``.
        forced: faults to latch before the tick from what an outside record says (an
            approximate replay of a bus log, from the daemon's status frames); the daemon
            itself never sets this.
        dropped: the frames the secured receive path dropped since the last tick (before
            decoding: no key is needed to replay them), each ``(arbitration id, reason,
            receive stamp)`` with an authentication :class:`~rpic_can.codec.Reason`.
    """

    now_s: float
    late_s: float
    frames: tuple[Frame, ...]
    forced: tuple[FaultCode, ...] = ()
    dropped: tuple[DroppedFrame, ...] = ()


@dataclass(frozen=True, slots=True)
class LoopEvent:
    """Something the log and telemetry should say: a state change, a forced fault, a send that
    failed or works again, a change of what the controller does."""

    level: Literal["info", "warning", "error"]
    text: str


@dataclass(frozen=True, slots=True)
class TickOutput:
    """What one tick did.

    Attributes:
        k: the tick's index on the deadline grid ``start + k · tick_s``.
        lateness_s: how late it started after its own (re-aligned) deadline (s).
        skipped: deadlines skipped before it (overruns counted this tick).
        result: the cruise decision.
        torque: the request frame sent.
        status: the status frame, on the ticks that send one.
        forced: the faults the loop forced (LOOP_OVERRUN before, BUS_FAULT after, and any
            the input named, before).
        events: what to log, in order.
        overruns: the loop's overrun count after this tick.
    """

    k: int
    lateness_s: float
    skipped: int
    result: TickResult
    torque: SentFrame
    status: SentFrame | None
    forced: tuple[ForcedFault, ...]
    events: tuple[LoopEvent, ...]
    overruns: int


@dataclass
class LoopCounters:
    """The loop's running counts: ticks run, deadlines skipped, frames in and out."""

    ticks: int = 0
    overruns: int = 0
    rx_frames: int = 0
    tx_frames: int = 0
    tx_errors: int = 0
    auth_dropped: int = 0
    """Frames the secured receive path dropped as mac, freshness, lockout or budget."""


class ControlLoop:
    """The tick of the service (module docstring): frames in, decision, frames out.

    Args:
        config: the validated configuration.
        transmit: hands each frame this loop sends to the bus (:data:`Transmit`).
        controller: the speed controller behind the decision (default: the one
            ``controller.form`` names; the simulator swaps baselines in here).

    Attributes:
        k: the deadline index the next tick is expected at (the shell's next deadline is
            ``start + k · tick_s``).
        torque_counter, status_counter: the next alive counters (0..15).
        counters: ticks, overruns and frames so far.
    """

    def __init__(
        self,
        config: ServiceConfig,
        transmit: Transmit,
        *,
        controller: CruiseController | None = None,
    ) -> None:
        self.config = config
        self.codec = Codec()
        self.receiver = Receiver(self.codec, config.validity)
        self.cruise = CruiseControl(config, controller)
        self.transmit = transmit
        self.k = 0
        self.torque_counter = 0
        self.status_counter = 0
        self.counters = LoopCounters()
        self._tick_s = config.loop.tick_s
        self._overrun_fault_s = config.loop.overrun_fault_s
        self._ticks_per_status = config.loop.ticks_per_status
        self._failures_in_a_row = 0
        self._controller_status: str | None = None
        self._auth_alert = False  # a frame dropped by authentication since the last status
        self._ids = {name: self.codec.spec(name).frame_id for name in OWN_MESSAGES}

    # ------------------------------------------------------------------ the tick
    def step(self, tick: TickInput) -> TickOutput:
        """Run one tick (the order in the module docstring)."""
        events: list[LoopEvent] = []
        forced: list[ForcedFault] = []
        skipped = skipped_deadlines(tick.late_s, self._tick_s)
        k = self.k + skipped
        self.counters.overruns += skipped
        if tick.late_s > self._overrun_fault_s:
            why = f"{tick.late_s * 1e3:.0f} ms late"
            self._force(tick.now_s, FaultCode.LOOP_OVERRUN, "before", why, forced, events)
        for fault in tick.forced:
            self._force(tick.now_s, fault, "before", "from the recorded status", forced, events)
        for arbitration_id, reason, stamp in tick.dropped:
            self.receiver.reject(arbitration_id, Reason(reason), stamp)
            if reason != Reason.LENGTH:
                self._auth_alert = True
                self.counters.auth_dropped += 1
        for arbitration_id, data, stamp in tick.frames:
            self.receiver.feed(arbitration_id, data, stamp)
        self.counters.rx_frames += len(tick.frames)
        result = self.cruise.tick(self.receiver.evaluate(tick.now_s))
        torque = self._send_torque(result.command, events)
        if (
            self._failures_in_a_row >= TX_FAILURES_FOR_BUS_FAULT
            and result.state is GateState.ENGAGED
        ):
            why = f"{self._failures_in_a_row} sends in a row failed"
            self._force(tick.now_s, FaultCode.BUS_FAULT, "after", why, forced, events)
        status = None
        if k % self._ticks_per_status == 0:
            signals = status_signals(result, self.counters.overruns, self._auth_alert)
            self._auth_alert = False
            status = self._send("RPIC_STATUS", signals, self.status_counter, events)
            self.status_counter = (self.status_counter + 1) % COUNTER_MODULUS
        if result.transition is not None:
            t = result.transition
            level: Literal["info", "error"] = "error" if t.to_state is GateState.FAULT else "info"
            text = f"state {t.from_state.name} -> {t.to_state.name} ({t.reason.value})"
            events.append(LoopEvent(level, text))
        status_now = result.controller_status.value
        if self._controller_status is not None and status_now != self._controller_status:
            meaning = CONTROLLER_STATUS_MEANING.get(status_now, "")
            events.append(LoopEvent("info", f"controller: {status_now}{meaning}"))
        self._controller_status = status_now
        self.k = k + 1
        self.counters.ticks += 1
        return TickOutput(
            k=k,
            lateness_s=tick.late_s - skipped * self._tick_s,
            skipped=skipped,
            result=result,
            torque=torque,
            status=status,
            forced=tuple(forced),
            events=tuple(events),
            overruns=self.counters.overruns,
        )

    def final(self) -> SentFrame:
        """Send the inactive request, the last frame of a run (a stop, an error, a shutdown)."""
        return self._send_torque(INACTIVE, [])

    # ------------------------------------------------------------------ helpers
    def _force(
        self,
        now_s: float,
        fault: FaultCode,
        at: Literal["before", "after"],
        why: str,
        forced: list[ForcedFault],
        events: list[LoopEvent],
    ) -> None:
        """Latch a fault the loop saw, and say so where the gate's own faults are said."""
        forced.append(ForcedFault(at, fault))
        transition = self.cruise.force_fault(now_s, fault).transition
        if transition is None:
            return  # already in FAULT: the first fault stays latched and was said
        events.append(
            LoopEvent(
                "error",
                f"state {transition.from_state.name} -> {transition.to_state.name}: "
                f"{transition.reason.value} ({why})",
            )
        )

    def _send_torque(self, command: TorqueCommand, events: list[LoopEvent]) -> SentFrame:
        sent = self._send("TORQUE_REQUEST", request_signals(command), self.torque_counter, events)
        self.torque_counter = (self.torque_counter + 1) % COUNTER_MODULUS
        return sent

    def _send(
        self, name: str, signals: dict[str, float | int], counter: int, events: list[LoopEvent]
    ) -> SentFrame:
        data = self.codec.encode(name, signals, counter)
        error = self.transmit(self._ids[name], data)
        if error is not None:
            self.counters.tx_errors += 1
            self._failures_in_a_row += 1
            if self._failures_in_a_row == 1:
                events.append(LoopEvent("warning", f"cannot send {name}: {error}"))
            return SentFrame(counter, signals, data, False)
        if self._failures_in_a_row >= TX_FAILURES_FOR_BUS_FAULT:
            events.append(
                LoopEvent("info", f"sending works again after {self._failures_in_a_row} failures")
            )
        self._failures_in_a_row = 0
        self.counters.tx_frames += 1
        return SentFrame(counter, signals, data, True)


# ---------------------------------------------------------------------------------- journal
def journal_header(
    config: ServiceConfig,
    started_monotonic_s: float,
    calibration: Mapping[str, Any] | None = None,
) -> JournalHeader:
    """The tick journal's header for a run starting now (``started_monotonic_s`` on the loop's
    clock): a fresh run id, this process's versions, the packaged DBC's hash, the config, and
    the wheel calibration the run starts from (None: uncalibrated)."""
    return JournalHeader(
        run_id=uuid.uuid4().hex,
        segment=0,
        first_k=0,
        package_version=__version__,
        environment=current_environment(),
        dbc_sha256=file_sha256(default_dbc_path()),
        started_utc=datetime.now(UTC).isoformat(timespec="milliseconds"),
        started_monotonic_s=started_monotonic_s,
        config=config.model_dump(mode="json"),
        calibration=calibration,
    )


def journal_entry(tick: TickInput, out: TickOutput) -> TickEntry:
    """The journal's record of one tick: its input, what it sent, and its decision."""
    r = out.result
    return TickEntry(
        k=out.k,
        now_s=tick.now_s,
        late_s=tick.late_s,
        lateness_s=out.lateness_s,
        frames=tick.frames,
        dropped=tick.dropped,
        forced=out.forced,
        torque=out.torque,
        status=out.status,
        state=r.state,
        fault=r.fault,
        trusted_mask=r.trusted_mask,
        overruns=out.overruns,
    )
