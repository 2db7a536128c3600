"""``python -m sim attack``: an attacker on the CAN bus, as its own process.

Transport faults, injected beside the genuine traffic:

* ``bad-crc`` — frames on a message's id with a correct layout and counter but a wrong CRC;
* ``repeat-counter`` — genuine-looking frames (right CRC) whose alive counter repeats;
* ``flood`` — the highest-priority id (0x000) at ``--rate-hz`` (4000 is what a 500 kbit/s bus
  carries at most), from the kernel's broadcast manager on SocketCAN; ``inf``: a Python loop
  as fast as the bus takes it;
* ``delay`` — a man in the middle that cannot remove frames (CAN is a broadcast bus) but
  records the genuine frames of a message and sends each again ``--delay-s`` later: stale
  values with stale counters beside the live ones.

and a node without keys that impersonates sensors:

* ``spoof`` — right behind each genuine frame of the ``--targets`` (default: the four wheels
  and the GNSS; the powertrain's POWERTRAIN_STATUS and the daemon's TORQUE_REQUEST too),
  ``--copies`` frames of its own with the speeds moved by ``--offset`` and the torques by
  ``--torque-offset`` (reached over ``--ramp-s``; a forged request is active): right layout,
  CRC and the next alive counter (:mod:`sim.spoofer`). ``--secured``: as CAN FD frames of the
  secured profile, a freshness value ahead of the genuine one and a random authenticator (it
  has no key).

and a recorder that replays genuine frames:

* ``replay`` — records ``--record-s`` of every catalogue message it hears (or the
  ``--targets``) and their sync frames, then sends the recording again once, in the spacing it
  came in; on the secured profile (CAN FD frames, re-sent as CAN FD) their authenticators
  verify and their freshness is old. ``delay`` with ``--secured`` does the same for one
  message, continuously.

(A compromised *sensor* — well-formed frames with false values — is the vehicle ECU's
``--attack SENSOR:KIND:MAG``: the false values come from the sensor's own ECU, so the frames are
in sequence and pass every transport check, which is the point.)
"""

from __future__ import annotations

import argparse
import math
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable

import can

from rpic_can.codec import COUNTER_MODULUS, Codec
from rpic_can.secoc import SecuredLayout, SecurityConfig
from rpic_can.secure_bus import sync_id
from sim.cli import HelpFormatter, UsageError, float_above, float_at_least, int_at_least, open_bus
from sim.spoofer import SPEED_SIGNALS, TARGETS, Spoofer

__all__ = ["DelayLine", "register", "run"]

KINDS = ("bad-crc", "repeat-counter", "flood", "delay", "spoof", "replay")

OPTION_KINDS: dict[str, tuple[str, ...]] = {
    "message": ("bad-crc", "repeat-counter", "delay"),
    "rate_hz": ("bad-crc", "repeat-counter", "flood"),
    "delay_s": ("delay",),
    "offset": ("spoof",),
    "torque_offset": ("spoof",),
    "targets": ("spoof", "replay"),
    "record_s": ("replay",),
    "copies": ("spoof",),
    "ramp_s": ("spoof",),
    "secured": ("spoof", "delay"),
}
"""The kinds each kind-specific option acts on: given with another kind, it is refused (it
would be ignored: a bad-crc attack told --targets GNSS_SPEED attacked the rear wheels)."""

OPTION_DEFAULTS: dict[str, object] = {
    "message": "WHEEL_SPEEDS_REAR",
    "rate_hz": 20.0,
    "delay_s": 0.5,
    "offset": -3.0,
    "torque_offset": 1000.0,
    "record_s": 10.0,
    "copies": 3,
    "ramp_s": 3.0,
}
"""What a kind-specific option is when not given (None on the command line: not given)."""


def _kind_options(args: argparse.Namespace) -> None:
    """Refuse a kind-specific option given with a kind it does not act on; fill the defaults
    of those not given (UsageError naming the option)."""
    for dest, kinds in OPTION_KINDS.items():
        value = getattr(args, dest)
        given = value is not None and value is not False  # (0.0 == False: compare by identity)
        if given and args.kind not in kinds:
            option = "--" + dest.replace("_", "-")
            raise UsageError(
                f"{option}: acts on --kind {' / '.join(kinds)} only, not on --kind {args.kind} "
                "(it would be ignored)"
            )
    for dest, default in OPTION_DEFAULTS.items():
        if getattr(args, dest) is None:
            setattr(args, dest, default)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``attack`` subcommand."""
    messages = tuple(spec.name for spec in Codec().specs)
    p = sub.add_parser(
        "attack",
        help="inject transport faults on a CAN bus",
        description="Inject transport faults on a CAN bus beside the genuine traffic: bad-crc "
        "(wrong CRC), repeat-counter (repeated alive counter), flood (id 0x000 at --rate-hz), "
        "delay (genuine frames of --message sent again --delay-s later); spoof (forged "
        "frames of --targets behind the genuine ones); replay (--record-s of genuine frames, "
        "sent again once). Stops after --duration (replay: once the recording is sent) or on "
        "SIGTERM/SIGINT; SIGUSR1 ends the --start wait.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--channel", default="vcan0", help="CAN channel (network interface)")
    p.add_argument(
        "--interface", default="socketcan", help="python-can interface, e.g. socketcan, virtual"
    )
    p.add_argument("--kind", choices=KINDS, required=True, help=f"one of: {', '.join(KINDS)}")
    p.add_argument(
        "--message",
        choices=messages,
        default=None,
        metavar="MESSAGE",
        help=f"bad-crc, repeat-counter, delay: the target message, one of: {', '.join(messages)} "
        f"(default: {OPTION_DEFAULTS['message']})",
    )
    p.add_argument(
        "--rate-hz",
        type=float_above(0.0, allow_inf=True),
        default=None,
        metavar="HZ",
        help="bad-crc, repeat-counter, flood: injected frames per second, > 0 (flood on "
        "socketcan: sent by the kernel's broadcast manager at this rate; 'inf' for a Python "
        f"loop as fast as the bus takes) (default: {OPTION_DEFAULTS['rate_hz']})",
    )
    p.add_argument(
        "--start",
        type=float_at_least(0.0),
        default=0.0,
        metavar="S",
        help="seconds (finite, >= 0) before the first frame; SIGUSR1 starts it earlier (for "
        "tests that sync)",
    )
    p.add_argument(
        "--duration",
        type=float_above(0.0),
        default=10.0,
        metavar="S",
        help="seconds of injection, finite, > 0 (not replay: it ends once its recording is sent)",
    )
    p.add_argument(
        "--delay-s",
        type=float_above(0.0),
        default=None,
        metavar="S",
        help="delay: how late frames come again, s (finite, > 0) (default: "
        f"{OPTION_DEFAULTS['delay_s']})",
    )
    p.add_argument(
        "--offset",
        type=float,
        default=None,
        metavar="MPS",
        help="spoof: added to every speed, m/s (finite, |offset| <= 50) (default: "
        f"{OPTION_DEFAULTS['offset']})",
    )
    p.add_argument(
        "--torque-offset",
        type=float,
        default=None,
        metavar="NM",
        help="spoof: added to every torque it rewrites (POWERTRAIN_STATUS, TORQUE_REQUEST), "
        f"N·m (finite, |offset| <= 5000) (default: {OPTION_DEFAULTS['torque_offset']})",
    )
    p.add_argument(
        "--targets",
        type=_message_list,
        default=None,
        metavar="M1,M2",
        help="spoof: the messages to impersonate, some of "
        f"{', '.join(TARGETS)} (default: {', '.join(SPEED_SIGNALS)}); replay: the messages to "
        "record with their syncs (default: every message of the catalogue)",
    )
    p.add_argument(
        "--record-s",
        type=float_above(0.0),
        default=None,
        metavar="S",
        help="replay: seconds of frames to record before sending them again (finite, > 0) "
        f"(default: {OPTION_DEFAULTS['record_s']})",
    )
    p.add_argument(
        "--copies",
        type=int_at_least(1),
        default=None,
        metavar="N",
        help="spoof: frames sent behind each genuine one (3: three times the sensors' rate) "
        f"(default: {OPTION_DEFAULTS['copies']})",
    )
    p.add_argument(
        "--ramp-s",
        type=float_at_least(0.0),
        default=None,
        metavar="S",
        help="spoof: the offset is reached over this long (0: at once), s (default: "
        f"{OPTION_DEFAULTS['ramp_s']})",
    )
    p.add_argument(
        "--secured",
        action="store_true",
        help="spoof: CAN FD frames of the secured profile (the daemon's default [security] "
        "layout), with a random authenticator; delay: hear and re-send the secured profile's "
        "CAN FD frames (a replay of recorded genuine frames); replay always hears CAN FD",
    )
    p.set_defaults(func=run)


def _message_list(text: str) -> tuple[str, ...]:
    """``--targets``: comma-separated catalogue message names (checked per kind in run)."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    known = {spec.name for spec in Codec().specs}
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated message names of the catalogue, got {text!r}"
        )
    return names


def _frame(codec: Codec, kind: str, message: str, counter: int) -> can.Message:
    if kind == "flood":
        return can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False)
    spec = codec.spec(message)
    # A plausible payload: every signal at its value zero, which is inside each DBC range here.
    signals = {name: 0 for name in spec.signals}
    if message == "GNSS_SPEED":
        signals["GNSS_SPEED_ACCURACY"] = 1
    data = bytearray(codec.encode(message, signals, counter % COUNTER_MODULUS))
    if kind == "bad-crc":
        data[0] ^= 0x5A
    return can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False)


class DelayLine:
    """The ``delay`` and ``replay`` attacks' memory: frames seen at ``t`` come out again at
    ``t + delay_s``.

    Args:
        arbitration_ids: the ids it records (one id, or several).
        delay_s: how much later each frame comes out again, s.
        until_s: it records frames seen before this time only (``replay``: the end of its
            recording), s on the caller's clock; default: always.
    """

    def __init__(
        self, arbitration_ids: int | Iterable[int], delay_s: float, until_s: float = math.inf
    ) -> None:
        if not delay_s > 0:
            raise ValueError(f"delay_s: must be > 0 seconds, got {delay_s}")
        ids = {arbitration_ids} if isinstance(arbitration_ids, int) else set(arbitration_ids)
        if not ids:
            raise ValueError("arbitration_ids: expected at least one id")
        self.arbitration_ids = frozenset(ids)
        self.delay_s = delay_s
        self.until_s = until_s
        self._pending: deque[tuple[float, can.Message]] = deque()

    def observe(self, msg: can.Message, now_s: float) -> None:
        """Remember a received frame if it is one of the target ids' (``now_s``: monotonic s)
        and the recording still runs; a CAN FD frame (the secured profile's) is sent again as
        one."""
        if (
            msg.arbitration_id in self.arbitration_ids
            and not msg.is_extended_id
            and now_s < self.until_s
        ):
            copy = can.Message(
                arbitration_id=msg.arbitration_id,
                data=bytes(msg.data),
                is_extended_id=False,
                is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch,
            )
            self._pending.append((now_s + self.delay_s, copy))

    def next_due_s(self) -> float | None:
        return self._pending[0][0] if self._pending else None

    def due(self, now_s: float) -> list[can.Message]:
        """The frames whose time has come, oldest first (removed from the line)."""
        out = []
        while self._pending and self._pending[0][0] <= now_s:
            out.append(self._pending.popleft()[1])
        return out


def _run_delay(args: argparse.Namespace, bus: can.BusABC, stop: threading.Event) -> tuple[int, int]:
    line = DelayLine(Codec().spec(args.message).frame_id, args.delay_s)
    sent, failed, _ = _run_line(line, bus, stop, time.monotonic() + args.duration)
    return sent, failed


def _run_replay(
    args: argparse.Namespace, bus: can.BusABC, stop: threading.Event
) -> tuple[int, int]:
    """Record ``--record-s`` of the targets and their syncs, then send it all again once."""
    codec = Codec()
    names = args.targets or tuple(spec.name for spec in codec.specs)
    ids = {codec.spec(name).frame_id for name in names}
    ids |= {sync_id(i) for i in ids}
    while bus.recv(timeout=0.0) is not None:
        pass  # what the socket queued while waiting for --start is not part of the recording
    start = time.monotonic()
    line = DelayLine(ids, args.record_s, until_s=start + args.record_s)
    sent, failed, by_id = _run_line(line, bus, stop, start + 2.0 * args.record_s + 0.1)
    label = {spec.frame_id: spec.name for spec in codec.specs}
    label |= {sync_id(spec.frame_id): f"sync {spec.name}" for spec in codec.specs}
    counts = ", ".join(f"{label[i]}={n}" for i, n in sorted(by_id.items()))
    print(f"attack: replayed by message: {counts or 'none'}", flush=True)
    return sent, failed


def _run_line(
    line: DelayLine, bus: can.BusABC, stop: threading.Event, end_s: float
) -> tuple[int, int, Counter[int]]:
    """Hear the bus into ``line`` and send what comes due, until ``end_s`` (monotonic s) or
    ``stop``; returns the frames sent, refused, and sent by arbitration id."""
    sent = failed = 0
    by_id: Counter[int] = Counter()
    while not stop.is_set() and time.monotonic() < end_s:
        now = time.monotonic()
        due_s = line.next_due_s()
        wait = 0.05 if due_s is None else min(0.05, max(0.0, due_s - now))
        msg = bus.recv(timeout=wait)
        now = time.monotonic()
        if msg is not None:
            line.observe(msg, now)
        for frame in line.due(now):
            try:
                bus.send(frame, timeout=0.01)
                sent += 1
                by_id[frame.arbitration_id] += 1
            except can.CanError:
                failed += 1
    return sent, failed, by_id


def _run_cyclic_flood(
    args: argparse.Namespace, bus: can.BusABC, stop: threading.Event
) -> tuple[int, int]:
    """The flood from the kernel: SocketCAN's broadcast manager sends the frame every
    1/rate s, so the rate does not depend on how fast Python runs (in an emulated VM a Python
    send loop reaches ~600 frames/s). Returns the frames due in the time it ran."""
    task = bus.send_periodic(_frame(Codec(), "flood", "", 0), period=1.0 / args.rate_hz)
    start = time.monotonic()
    stop.wait(args.duration)
    elapsed = time.monotonic() - start
    task.stop()
    return int(elapsed * args.rate_hz), 0


def _run_inject(
    args: argparse.Namespace, bus: can.BusABC, stop: threading.Event
) -> tuple[int, int]:
    codec = Codec()
    period = 0.0 if args.kind == "flood" else 1.0 / args.rate_hz
    sent = failed = 0
    start = time.monotonic()
    k = 0
    while not stop.is_set() and time.monotonic() - start < args.duration:
        # repeat-counter: every frame carries counter 0, so all but the first repeat.
        counter = 0 if args.kind == "repeat-counter" else k
        try:
            bus.send(_frame(codec, args.kind, args.message, counter), timeout=0.01)
            sent += 1
        except can.CanError:
            failed += 1
        k += 1
        if period:
            # Wait for the next frame, but no longer than the injection lasts, and wake on a
            # signal (a slow --rate-hz must not keep the process past --duration or SIGTERM).
            now = time.monotonic()
            delay = min(start + k * period, start + args.duration) - now
            if delay > 0:
                stop.wait(delay)
    return sent, failed


def _run_spoof(args: argparse.Namespace, bus: can.BusABC, stop: threading.Event) -> tuple[int, int]:
    layout = SecuredLayout.of(SecurityConfig(mode="secoc")) if args.secured else None
    spoofer = Spoofer(
        bus,
        args.offset,
        copies=args.copies,
        layout=layout,
        ramp_s=args.ramp_s,
        torque_offset_nm=args.torque_offset,
        messages=args.targets or tuple(SPEED_SIGNALS),
    )
    # What the socket queued while the attacker waited for --start is old: answered now, it
    # would claim freshness values the receiver has long passed (a tool's artefact, not an
    # attack: in the VM it made the first nine forged frames count as freshness).
    while bus.recv(timeout=0.0) is not None:
        pass
    notifier = can.Notifier(bus, [spoofer], timeout=0.05)
    try:
        stop.wait(args.duration)
    finally:
        notifier.stop()
    counts = ", ".join(f"{name}={n}" for name, n in spoofer.sent_by_message.items())
    print(f"attack: spoofed by message: {counts}", flush=True)
    print(f"attack: {spoofer.stale} genuine frames heard too late to answer", flush=True)
    return spoofer.sent, 0


def run(args: argparse.Namespace) -> int:
    """Inject until ``--duration`` or a signal; 2 on a bad input or a bus that will not open."""
    stop, go = threading.Event(), threading.Event()

    def on_stop(*_: object) -> None:
        stop.set()
        go.set()

    _kind_options(args)
    if not (math.isfinite(args.offset) and abs(args.offset) <= 50.0):
        raise UsageError(f"--offset: expected a finite speed within ±50 m/s, got {args.offset}")
    if not (math.isfinite(args.torque_offset) and abs(args.torque_offset) <= 5000.0):
        raise UsageError(
            f"--torque-offset: expected a finite torque within ±5000 N·m, got {args.torque_offset}"
        )
    if args.kind == "spoof" and args.targets is not None:
        cannot = [n for n in args.targets if n not in TARGETS]
        if cannot:
            raise UsageError(
                f"--targets: spoof impersonates {', '.join(TARGETS)}; not {', '.join(cannot)}"
            )
    fd = args.secured or args.kind == "replay"
    bus = open_bus(args.interface, args.channel, **({"fd": True} if fd else {}))
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_stop)
    signal.signal(signal.SIGUSR1, lambda *_: go.set())
    print(f"attack: {args.kind} on {args.channel}", flush=True)
    sent = failed = 0
    try:
        go.wait(args.start)
        if stop.is_set():
            return 0
        print("attack: injecting", flush=True)
        if args.kind == "delay":
            run_kind = _run_delay
        elif args.kind == "spoof":
            run_kind = _run_spoof
        elif args.kind == "replay":
            run_kind = _run_replay
        elif args.kind == "flood" and args.rate_hz != math.inf and args.interface == "socketcan":
            run_kind = _run_cyclic_flood
        else:
            run_kind = _run_inject
        sent, failed = run_kind(args, bus, stop)
    finally:
        bus.shutdown()
    print(f"attack: sent {sent} frames ({failed} refused by the bus)", flush=True)
    return 0
