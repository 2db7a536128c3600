"""Cost of authenticated frames (rpic_can.secoc): sign and verify per frame, beside decoding.

Prints µs per frame (median of repeats, hot loop) for: the codec's decode of a classic frame
(what the receive path pays today), signing a frame, verifying a genuine frame, and dropping a
forged one (its authenticator, then the replay check one and two counter wraps back: three
CMACs), with the default layout (32-bit authenticator, 16-bit freshness). Issue 14's target:
verify <= 20 µs per frame on this machine. Then (``--service-s``, default 20) the daemon at
100 Hz against the simulated car on the virtual bus, once classic and once secured (the car
signing and verifying too), interleaved twice: the process's CPU per tick (daemon, car and
receive threads), the loop thread's, and their ratio secured / classic. Target: the daemon's
CPU grows by <= 10 %. The car's signing is in the process figure; the loop thread's is the
daemon's alone.

    .venv/bin/python benchmarks/bench_secoc.py [--frames 20000] [--service-s 20]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can

from rpic_can.codec import Codec
from rpic_can.config import ServiceConfig
from rpic_can.keys import load_key_file, write_key_file
from rpic_can.sdnotify import Notifier
from rpic_can.secoc import SecuredLayout, SecurityConfig, Signer, Verifier, secure, secure_sync
from rpic_can.secure_bus import SecureLink
from rpic_can.service import CruiseService
from sim.demo import demo_script
from sim.ecu import VehicleEcu, realtime_in_background

KEY, FORGER_KEY = bytes(range(16)), bytes(range(16, 32))
BASE = 1_000_000
"""The sender's freshness value when the bench starts (past two wraps of 16 bits, so that a
forged frame costs its own CMAC and both replay checks)."""


def per_call_us(fn: Callable[[int], object], count: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean µs of ``fn(i)`` for i in range(count)."""
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(count):
            fn(i)
        runs.append((time.perf_counter() - start) / count * 1e6)
    return statistics.median(runs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000, help="frames per timed loop")
    parser.add_argument(
        "--service-s", type=float, default=20.0, help="s of each service run (0: none)"
    )
    args = parser.parse_args()
    n = args.frames

    codec = Codec()
    spec = codec.spec("WHEEL_SPEEDS_FRONT")
    pdu = codec.encode("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 20.0, "SPEED_FR": 20.01}, 3)
    config = SecurityConfig(mode="secoc")
    layout = SecuredLayout.of(config)

    def verifier() -> Verifier:
        v = Verifier(config, {spec.frame_id: (KEY,)}, {spec.frame_id: spec.data_id})
        v.verify_sync(spec.frame_id, secure_sync(KEY, spec.data_id, BASE, layout), 0.0)
        return v

    repeats = 5
    genuine = [secure(KEY, spec.data_id, pdu, BASE + i + 1, layout) for i in range(n * repeats)]
    forged = [secure(FORGER_KEY, spec.data_id, pdu, BASE + i % 500 + 1, layout) for i in range(n)]
    signer = Signer(KEY, layout)
    assert signer.secure(spec.data_id, pdu, BASE + 1) == genuine[0]

    decode_us = per_call_us(lambda i: codec.decode(spec.frame_id, pdu), n)
    sign_us = per_call_us(lambda i: signer.secure(spec.data_id, pdu, BASE + i + 1), n)
    v = verifier()
    frames = iter(genuine)  # each genuine frame once, in order: every one is the next
    verify_us = per_call_us(lambda i: v.verify(spec.frame_id, next(frames), 0.0), n, repeats)
    accepted = v.last_accepted(spec.frame_id)
    loose = Verifier(
        config.model_copy(update={"lockout_failures": 10**6}),
        {spec.frame_id: (KEY,)},
        {spec.frame_id: spec.data_id},
    )
    loose.verify_sync(spec.frame_id, secure_sync(KEY, spec.data_id, BASE, layout), 0.0)
    drop_us = per_call_us(lambda i: loose.verify(spec.frame_id, forged[i], 0.0), n)

    print(
        f"authenticated frames, {layout.mac_bits}-bit authenticator, "
        f"{layout.freshness_bits}-bit freshness, {layout.length}-byte CAN FD frames"
    )
    print(f"  decode a classic frame (today's receive path)   {decode_us:6.2f} µs")
    print(f"  sign a frame                                    {sign_us:6.2f} µs")
    print(
        f"  verify a genuine frame                          {verify_us:6.2f} µs "
        f"(target <= 20 µs; {verify_us / decode_us:.1f}x a decode)"
    )
    print(f"  drop a forged frame (three CMACs)               {drop_us:6.2f} µs")
    if args.service_s > 0:
        service_comparison(args.service_s)
    if accepted != BASE + n * repeats or loose.counts(spec.frame_id) != {"mac": n * 5}:
        print(
            f"  ERROR: {accepted - BASE} of {n * repeats} genuine frames accepted, forged "
            f"ones dropped as {loose.counts(spec.frame_id)}",
            file=sys.stderr,
        )
        return 1
    return 0


def service_run(duration_s: float, secured: bool, key: Path) -> tuple[float, float, int]:
    """(process CPU ms per tick, loop-thread CPU p50 µs, frames dropped) of one service run."""
    channel = f"bench-secoc-{os.getpid()}-{int(secured)}"
    settings: dict[str, object] = {"bus": {"interface": "virtual", "channel": channel}}
    if secured:
        settings["security"] = {"mode": "secoc", "key_file": str(key)}
    config = ServiceConfig.model_validate(settings)
    link = (
        SecureLink(
            config.security,
            Codec(),
            load_key_file(key),
            receives=("TORQUE_REQUEST",),
            sends=VehicleEcu.OUTPUTS,
        )
        if secured
        else None
    )
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service = CruiseService(config, notifier=Notifier({}))
    try:
        with realtime_in_background(VehicleEcu(demo_script(), link=link), ecu_bus, duration_s + 1):
            cpu0 = time.process_time()
            service.run(duration_s)
            cpu = time.process_time() - cpu0
    finally:
        ecu_bus.shutdown()
    ticks = max(service.stats.ticks, 1)
    loop_us = statistics.median(service.stats.tick_cpu_s) * 1e6
    totals = service.receiver.counters().totals
    dropped = sum(totals.get(r, 0) for r in ("mac", "freshness", "lockout", "budget"))
    return 1e3 * cpu / ticks, loop_us, dropped


def service_comparison(duration_s: float) -> None:
    with tempfile.TemporaryDirectory(prefix="bench-secoc-") as tmp:
        key = Path(tmp) / "secoc.key"
        write_key_file(key)
        runs: dict[bool, list[tuple[float, float, int]]] = {False: [], True: []}
        for secured in (False, True, False, True):
            runs[secured].append(service_run(duration_s, secured, key))
    print(f"the daemon at 100 Hz with the simulated car, {duration_s:g} s per run, 2 runs each:")
    for secured, label in ((False, "classic"), (True, "secured")):
        process = statistics.mean(r[0] for r in runs[secured])
        loop = statistics.mean(r[1] for r in runs[secured])
        dropped = sum(r[2] for r in runs[secured])
        print(
            f"  {label:8s} process CPU {process:5.2f} ms/tick, loop thread p50 {loop:5.0f} µs"
            f" ({dropped} frames dropped)"
        )
    ratio = statistics.mean(r[0] for r in runs[True]) / statistics.mean(r[0] for r in runs[False])
    print(
        f"  secured / classic, process CPU: {ratio:.2f} (target <= 1.10 for the daemon; the "
        "car's signing is in this figure too)"
    )


if __name__ == "__main__":
    sys.exit(main())
