"""CAN layer throughput: decode + validate frames per second on one core, against the bus limit.

A 500 kbit/s classic CAN bus carries at most about 4,000 8-byte frames per second (an 8-byte
data frame is 111 bits before bit stuffing, up to ~135 with it). This script replays the
service's real traffic mix (front/rear wheel speeds and powertrain status at 100 Hz, cruise
command at 20 Hz, GNSS at 10 Hz, all with correct counters and CRCs) through

- ``Codec.decode`` alone,
- ``Receiver.feed`` (decode + counter/debounce/freshness bookkeeping),
- ``Receiver.feed`` on a mix with 10 % corrupted frames (CRC, counter, length),
and prints frames per second and the multiple of the 4,000 frames/s bus limit for each; then the
cost of one ``Receiver.evaluate`` + ``CommandGate.step`` per 10 ms tick and the share of one
core the layer would take on a saturated bus. All measured in this one run (best of
``--repeat``). Run: ``.venv/bin/python benchmarks/bench_can.py``.
"""

from __future__ import annotations

import argparse
import random
import time
from collections.abc import Callable

from rpic_can.codec import Codec, FrameRejected
from rpic_can.safety import CommandGate
from rpic_can.validity import Receiver

BUS_LIMIT_FPS = 4000.0

SIGNALS: dict[str, dict[str, float]] = {
    "WHEEL_SPEEDS_FRONT": {"SPEED_FL": 20.0, "SPEED_FR": 20.1},
    "WHEEL_SPEEDS_REAR": {"SPEED_RL": 19.9, "SPEED_RR": 20.2},
    "POWERTRAIN_STATUS": {"APPLIED_TORQUE": 250.0},
    "CRUISE_COMMAND": {
        "SET_SPEED": 25.0,
        "ENGAGE": 0,
        "CANCEL": 0,
        "RESUME": 0,
        "BRAKE_PRESSED": 0,
        "ACCEL_PRESSED": 0,
    },
    "GNSS_SPEED": {"GNSS_SPEED": 20.0, "GNSS_SPEED_ACCURACY": 0.1, "GNSS_FIX_QUALITY": 2},
}
EVERY_TICKS = {
    "WHEEL_SPEEDS_FRONT": 1,
    "WHEEL_SPEEDS_REAR": 1,
    "POWERTRAIN_STATUS": 1,
    "CRUISE_COMMAND": 5,
    "GNSS_SPEED": 10,
}

Frame = tuple[int, bytes, float]


def traffic(codec: Codec, ticks: int, corrupt_share: float, seed: int = 1) -> list[list[Frame]]:
    """Frames grouped per 10 ms tick, optionally with a share of corrupted frames."""
    rng = random.Random(seed)
    counters = dict.fromkeys(SIGNALS, 0)
    out: list[list[Frame]] = []
    for tick in range(ticks):
        t_s = tick * 0.01
        frames: list[Frame] = []
        for name, every in EVERY_TICKS.items():
            if tick % every:
                continue
            spec = codec.spec(name)
            data = codec.encode(name, SIGNALS[name], counters[name])
            counters[name] = (counters[name] + 1) % 16
            if rng.random() < corrupt_share:
                kind = rng.randrange(3)
                if kind == 0:
                    data = data[:3] + bytes([data[3] ^ 0x10]) + data[4:]
                elif kind == 1:
                    counters[name] = (counters[name] + 1) % 16  # next frame jumps
                else:
                    data = data[:6]
            frames.append((spec.frame_id, data, t_s))
        out.append(frames)
    return out


def best_rate(run: Callable[[], int], repeat: int) -> float:
    best = 0.0
    for _ in range(repeat):
        start = time.perf_counter()
        n = run()
        elapsed = time.perf_counter() - start
        best = max(best, n / elapsed)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=6000, help="10 ms ticks of traffic")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    codec = Codec()
    clean = traffic(codec, args.ticks, 0.0)
    dirty = traffic(codec, args.ticks, 0.10)
    flat_clean = [f for tick in clean for f in tick]
    flat_dirty = [f for tick in dirty for f in tick]

    def decode_only() -> int:
        decode = codec.decode
        for frame_id, data, _ in flat_clean:
            decode(frame_id, data)
        return len(flat_clean)

    def feed(frames: list[Frame]) -> Callable[[], int]:
        def run() -> int:
            rx = Receiver(codec)
            for frame_id, data, t_s in frames:
                rx.feed(frame_id, data, t_s)
            return len(frames)

        return run

    def tick_only() -> int:
        """evaluate + gate step on a receiver that has seen the clean traffic (per tick)."""
        for k in range(n_ticks):
            gate.step_snapshot(rx_full.evaluate(t_end + k * 1e-6), requested_torque_nm=0.0)
        return n_ticks

    rx_full = Receiver(codec)
    for frame_id, data, t_s in flat_clean:
        rx_full.feed(frame_id, data, t_s)
    t_end = flat_clean[-1][2]
    gate = CommandGate()
    n_ticks = 2000

    rows = [
        ("Codec.decode", decode_only),
        ("Receiver.feed (clean)", feed(flat_clean)),
        ("Receiver.feed (10% bad)", feed(flat_dirty)),
    ]
    try:  # sanity: the clean traffic must decode
        decode_only()
    except FrameRejected as error:
        raise SystemExit(f"benchmark traffic is broken: {error}") from error

    print(f"frames: {len(flat_clean)} clean, {len(flat_dirty)} with 10% corrupted")
    print(f"traffic mix: {len(flat_clean) / (args.ticks * 0.01):.0f} frames/s on the real bus")
    print(f"{'path':26s} {'frames/s':>10s} {'x bus limit (4000/s)':>22s} {'us/frame':>9s}")
    rates: dict[str, float] = {}
    for label, run in rows:
        rate = rates[label] = best_rate(run, args.repeat)
        print(f"{label:26s} {rate:10.0f} {rate / BUS_LIMIT_FPS:22.1f} {1e6 / rate:9.2f}")
    tick_rate = best_rate(tick_only, args.repeat)
    print(f"evaluate + gate step: {1e6 / tick_rate:.1f} us per 10 ms tick")
    share = BUS_LIMIT_FPS / rates["Receiver.feed (clean)"] + 100.0 / tick_rate
    print(
        f"one core at a saturated bus (4000 frames/s fed + 100 ticks/s): {100 * share:.1f} % busy"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
