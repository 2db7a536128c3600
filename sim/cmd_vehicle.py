"""``python -m sim vehicle``: the simulated vehicle ECU as its own process on a CAN bus.

Sends the wheel-speed, GNSS, cruise-command and powertrain frames at their DBC cycle times
(correct counters and CRCs), applies the torque requests it receives (saturated; zero from the
service on an inactive request, the driver's own torque instead), follows a driver script, and
writes the ground truth to a CSV for the test to compare. Stops after ``--duration`` seconds or
on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import math
import signal
import threading
from pathlib import Path

import can

from rpic_can.codec import Codec
from rpic_can.keys import KeyFileError, load_key_file
from rpic_can.secoc import SecurityConfig
from rpic_can.secure_bus import SecureLink, sync_id
from sim.cli import HelpFormatter, UsageError, float_above, float_at_least, int_at_least, open_bus
from sim.demo_drive import demo_script, parse_attack
from sim.ecu import (
    REQUEST_TIMEOUT_S,
    WHEELS,
    SensorAttack,
    SensorNoise,
    VehicleEcu,
    load_script,
    run_realtime,
)

__all__ = ["register", "run"]


#: The shortest ``--tick``, s: a Python loop cannot keep real time at a finer step.
MIN_TICK_S = 0.001
#: The compromised-sensor kinds of ``--attack`` (see :class:`sim.ecu.SensorAttack`).
ATTACK_KINDS = ("bias", "ramp", "freeze", "gaussian", "scale")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``vehicle`` subcommand."""
    p = sub.add_parser(
        "vehicle",
        help="run the simulated vehicle ECU on a CAN bus in real time",
        description="Run the simulated vehicle ECU on a CAN bus in real time: send its frames, "
        "apply the torque requests it receives, follow a driver script. Stops after --duration "
        "or on SIGTERM/SIGINT.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--channel", default="vcan0", help="CAN channel (network interface)")
    p.add_argument(
        "--interface", default="socketcan", help="python-can interface, e.g. socketcan, virtual"
    )
    p.add_argument(
        "--script",
        type=Path,
        default=None,
        metavar="TOML",
        help="driver script (TOML); default: the demo's",
    )
    p.add_argument(
        "--duration",
        type=float_above(0.0),
        default=60.0,
        metavar="S",
        help="seconds to run, finite, > 0",
    )
    p.add_argument(
        "--tick",
        type=float_at_least(MIN_TICK_S),
        default=0.01,
        metavar="S",
        help=f"world step and frame-scheduling period, s (>= {MIN_TICK_S:g})",
    )
    p.add_argument(
        "--truth", type=Path, default=None, metavar="CSV", help="write ground truth (CSV) here"
    )
    p.add_argument(
        "--truth-every",
        type=int_at_least(1),
        default=10,
        metavar="N",
        help="write a truth row every N >= 1 vehicle ticks (1: every tick, for acceleration "
        "and jerk)",
    )
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the sensor noise, >= 0")
    p.add_argument(
        "--silence",
        action="append",
        default=[],
        metavar="MESSAGE@SECONDS",
        help="stop sending MESSAGE from that time on, e.g. WHEEL_SPEEDS_FRONT@20 (repeatable); "
        f"MESSAGE one of: {', '.join(VehicleEcu.OUTPUTS)}",
    )
    p.add_argument(
        "--request-timeout",
        type=float_above(0.0),
        default=REQUEST_TIMEOUT_S,
        metavar="S",
        help="age (s, > 0) after which the powertrain ignores a torque request",
    )
    p.add_argument(
        "--attack",
        action="append",
        default=[],
        metavar="SENSOR:KIND:MAG[@START]",
        help="a compromised sensor inside the ECU from START s (default 0), e.g. FL:bias:2 or "
        "RL:bias:1@32 (repeatable); "
        f"SENSOR one of: {' '.join((*WHEELS, 'GNSS'))}; KIND one of: "
        f"{' '.join(ATTACK_KINDS)} (bias in m/s, ramp in m/s per s, gaussian: std in m/s >= 0, "
        "scale: a factor)",
    )
    p.add_argument(
        "--secoc-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="speak the secured profile (CAN FD, the daemon's default [security] layout) with "
        "this key file: sign every frame, verify the torque request (docs/security.md)",
    )
    p.set_defaults(func=run)


def _parse_silence(text: str) -> tuple[str, float]:
    """``MESSAGE@SECONDS`` -> (message, from time s); ValueError naming ``--silence``."""
    name, sep, since = text.partition("@")
    try:
        if not sep:
            raise ValueError("no '@'")
        since_s = float(since)
        if not (math.isfinite(since_s) and since_s >= 0.0):
            raise ValueError("SECONDS must be a finite time >= 0")
        if name not in VehicleEcu.OUTPUTS:
            raise ValueError(f"MESSAGE must be one of {', '.join(VehicleEcu.OUTPUTS)}")
        return name, since_s
    except ValueError as error:
        raise ValueError(f"--silence: expected MESSAGE@SECONDS, got {text!r} ({error})") from None


def _parse_attack(text: str) -> SensorAttack:
    """``SENSOR:KIND:MAG[@START]`` -> the attack from START s (default 0); ValueError naming
    ``--attack``."""
    attack = parse_attack(text, start_s=0.0)
    if not math.isfinite(attack.magnitude):
        raise ValueError(f"--attack: MAG must be a finite number, got {text!r}")
    if attack.kind == "gaussian" and attack.magnitude < 0:
        raise ValueError(f"--attack: a gaussian MAG is a standard deviation, >= 0, got {text!r}")
    return attack


def _ecu(args: argparse.Namespace) -> VehicleEcu:
    """The ECU the arguments describe; UsageError naming the option that is wrong."""
    try:
        script = load_script(args.script) if args.script is not None else demo_script()
    except OSError as error:
        raise UsageError(
            f"--script: cannot read {str(args.script)!r}: {error.strerror or error}"
        ) from None
    except ValueError as error:
        raise UsageError(f"--script: {error}") from None
    try:
        attacks = tuple(_parse_attack(a) for a in args.attack)
        silence = tuple(_parse_silence(text) for text in args.silence)
    except ValueError as error:
        raise UsageError(str(error)) from None
    link = None
    if args.secoc_key is not None:
        try:
            slots = load_key_file(args.secoc_key)
        except KeyFileError as error:
            raise UsageError(f"--secoc-key: {error}") from None
        link = SecureLink(
            SecurityConfig(mode="secoc"),
            Codec(),
            slots,
            receives=("TORQUE_REQUEST",),
            sends=VehicleEcu.OUTPUTS,
        )
    return VehicleEcu(
        script,
        noise=SensorNoise(),
        attacks=attacks,
        seed=args.seed,
        request_timeout_s=args.request_timeout,
        silence=silence,
        link=link,
    )


def run(args: argparse.Namespace) -> int:
    """Run the ECU on the bus until ``--duration`` or a signal; 2 on a bad input."""
    ecu = _ecu(args)
    # Like a real ECU's acceptance filter (in the kernel on SocketCAN): it reads only the
    # torque request, so a flood on other ids costs it nothing.
    request_id = Codec().spec("TORQUE_REQUEST").frame_id
    only_requests: list[can.typechecking.CanFilter] = [
        {"can_id": request_id, "can_mask": 0x7FF, "extended": False}
    ]
    fd: dict[str, bool] = {}
    if ecu.link is not None:
        only_requests.append({"can_id": sync_id(request_id), "can_mask": 0x7FF, "extended": False})
        fd["fd"] = True
    bus = open_bus(args.interface, args.channel, can_filters=only_requests, **fd)
    try:
        try:
            truth = (
                args.truth.open("w", newline="", encoding="utf-8")
                if args.truth is not None
                else None
            )
        except OSError as error:
            raise UsageError(
                f"--truth: cannot write {str(args.truth)!r}: {error.strerror or error}"
            ) from None
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        print(f"vehicle: running on {args.interface} {args.channel}", flush=True)
        if truth is not None:
            with truth:
                run_realtime(
                    ecu,
                    bus,
                    args.duration,
                    stop=stop,
                    tick_s=args.tick,
                    truth_out=truth,
                    truth_every=args.truth_every,
                )
        else:
            run_realtime(ecu, bus, args.duration, stop=stop, tick_s=args.tick)
    finally:
        bus.shutdown()
    if ecu.link is not None:
        rejected = ", ".join(f"{k}={v}" for k, v in sorted(ecu.rejected_requests.items()))
        print(f"vehicle: torque requests rejected: {rejected or 'none'}", flush=True)
    print("vehicle: stopped", flush=True)
    return 0
