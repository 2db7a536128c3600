"""``python -m sim attack``: an attacker on the CAN bus, as its own process.

Transport faults, injected beside the genuine traffic:

* ``bad-crc`` — frames on a message's id with a correct layout and counter but a wrong CRC;
* ``repeat-counter`` — genuine-looking frames (right CRC) whose alive counter repeats;
* ``flood`` — the highest-priority id (0x000) as fast as the bus takes it.

(A compromised *sensor* — well-formed frames with false values — is the vehicle ECU's
``--attack SENSOR:KIND:MAG``: the false values come from the sensor's own ECU, so the frames are
in sequence and pass every transport check, which is the point.)
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import can

from rpic_can.codec import Codec

__all__ = ["register", "run"]

KINDS = ("bad-crc", "repeat-counter", "flood")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``attack`` subcommand."""
    p = sub.add_parser("attack", help="inject transport faults on a CAN bus")
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--interface", default="socketcan", help="python-can interface")
    p.add_argument("--kind", choices=KINDS, required=True)
    p.add_argument("--message", default="WHEEL_SPEEDS_REAR", help="target message (not flood)")
    p.add_argument("--rate-hz", type=float, default=20.0, help="injected frames per second")
    p.add_argument(
        "--start",
        type=float,
        default=0.0,
        help="seconds before the first frame; SIGUSR1 starts it earlier (for tests that sync)",
    )
    p.add_argument("--duration", type=float, default=10.0, help="seconds of injection")
    p.set_defaults(func=run)


def _frame(codec: Codec, kind: str, message: str, counter: int) -> can.Message:
    if kind == "flood":
        return can.Message(arbitration_id=0x000, data=bytes(8), is_extended_id=False)
    spec = codec.spec(message)
    # A plausible payload: every signal at its value zero, which is inside each DBC range here.
    signals = {name: 0 for name in spec.signals}
    if message == "GNSS_SPEED":
        signals["GNSS_SPEED_ACCURACY"] = 1
    data = bytearray(codec.encode(message, signals, counter % 16))
    if kind == "bad-crc":
        data[0] ^= 0x5A
    return can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False)


def run(args: argparse.Namespace) -> int:
    codec = Codec()
    if args.kind != "flood" and args.message not in {s.name for s in codec.specs}:
        print(f"attack: --message: {args.message!r} is not in the catalogue", file=sys.stderr)
        return 2
    if not args.rate_hz > 0:
        print(f"attack: --rate-hz: must be > 0, got {args.rate_hz}", file=sys.stderr)
        return 2
    stop, go = threading.Event(), threading.Event()

    def on_stop(*_: object) -> None:
        stop.set()
        go.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_stop)
    signal.signal(signal.SIGUSR1, lambda *_: go.set())
    bus = can.Bus(interface=args.interface, channel=args.channel)
    print(f"attack: {args.kind} on {args.channel}", flush=True)
    sent = failed = 0
    try:
        go.wait(args.start)
        if stop.is_set():
            return 0
        print("attack: injecting", flush=True)
        period = 0.0 if args.kind == "flood" else 1.0 / args.rate_hz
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
                delay = start + k * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    finally:
        bus.shutdown()
    print(f"attack: sent {sent} frames ({failed} refused by the bus)", flush=True)
    return 0
