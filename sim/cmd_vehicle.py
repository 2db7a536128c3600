"""``python -m sim vehicle``: the simulated vehicle ECU as its own process on a CAN bus.

Sends the wheel-speed, GNSS, cruise-command and powertrain frames at their DBC cycle times
(correct counters and CRCs), applies the torque requests it receives (saturated; zero from the
service on an inactive request, the driver's own torque instead), follows a driver script, and
writes the ground truth to a CSV for the test to compare. Stops after ``--duration`` seconds or
on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

import can

from rpic_can.codec import Codec
from sim.demo import demo_script, parse_attack
from sim.ecu import REQUEST_TIMEOUT_S, SensorNoise, VehicleEcu, load_script, run_realtime

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``vehicle`` subcommand."""
    p = sub.add_parser("vehicle", help="run the simulated vehicle ECU on a CAN bus in real time")
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--interface", default="socketcan", help="python-can interface")
    p.add_argument(
        "--script", type=Path, default=None, help="driver script (TOML); default: the demo's"
    )
    p.add_argument("--duration", type=float, default=60.0, help="seconds")
    p.add_argument(
        "--tick", type=float, default=0.01, help="world step and frame-scheduling period, s"
    )
    p.add_argument("--truth", type=Path, default=None, help="write ground truth (CSV) here")
    p.add_argument(
        "--truth-every",
        type=int,
        default=10,
        metavar="N",
        help="write a truth row every N vehicle ticks (1: every tick, for acceleration and jerk)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--silence",
        action="append",
        default=[],
        metavar="MESSAGE@SECONDS",
        help="stop sending MESSAGE from that time on, e.g. WHEEL_SPEEDS_FRONT@20 (repeatable)",
    )
    p.add_argument(
        "--request-timeout",
        type=float,
        default=REQUEST_TIMEOUT_S,
        help="age (s) after which the powertrain ignores a torque request",
    )
    p.add_argument(
        "--attack",
        action="append",
        default=[],
        metavar="SENSOR:KIND:MAG",
        help="a compromised sensor inside the ECU (from t=0), e.g. FL:bias:2",
    )
    p.set_defaults(func=run)


def _parse_silence(text: str) -> tuple[str, float]:
    name, sep, since = text.partition("@")
    try:
        if not sep:
            raise ValueError("no '@'")
        return name, float(since)
    except ValueError as error:
        raise ValueError(f"--silence: expected MESSAGE@SECONDS, got {text!r} ({error})") from None


def run(args: argparse.Namespace) -> int:
    try:
        script = load_script(args.script) if args.script is not None else demo_script()
        attacks = tuple(parse_attack(a, start_s=0.0) for a in args.attack)
        silence = tuple(_parse_silence(text) for text in args.silence)
        if args.truth_every < 1:
            raise ValueError(f"--truth-every: must be at least 1, got {args.truth_every}")
    except (OSError, ValueError) as error:
        print(f"vehicle: {error}", file=sys.stderr)
        return 2
    # Like a real ECU's acceptance filter (in the kernel on SocketCAN): it reads only the
    # torque request, so a flood on other ids costs it nothing.
    request_id = Codec().spec("TORQUE_REQUEST").frame_id
    only_requests: list[can.typechecking.CanFilter] = [
        {"can_id": request_id, "can_mask": 0x7FF, "extended": False}
    ]
    bus = can.Bus(interface=args.interface, channel=args.channel, can_filters=only_requests)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    ecu = VehicleEcu(
        script,
        noise=SensorNoise(),
        attacks=attacks,
        seed=args.seed,
        request_timeout_s=args.request_timeout,
        silence=silence,
    )
    print(f"vehicle: running on {args.interface} {args.channel}", flush=True)
    try:
        if args.truth is not None:
            with args.truth.open("w", newline="", encoding="utf-8") as out:
                run_realtime(
                    ecu,
                    bus,
                    args.duration,
                    stop=stop,
                    tick_s=args.tick,
                    truth_out=out,
                    truth_every=args.truth_every,
                )
        else:
            run_realtime(ecu, bus, args.duration, stop=stop, tick_s=args.tick)
    finally:
        bus.shutdown()
    print("vehicle: stopped", flush=True)
    return 0
