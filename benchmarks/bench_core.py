"""Numeric-core benchmark: fusion, controller step, and one full tick of the core.

Prints, for this machine:
- ``fuse`` µs per call at N = 5, 8, 12, 16 and the ratio against a plain Python loop over
  the same candidate subsets (target: ≥ 20× at N = 12);
- ``ParameterInvariantController.step`` µs per call at window 20 / horizon 10;
- fusion + α design + control at N = 5 as a share of a 10 ms tick (target: p99 < 2.5 %);
- the daemon's whole decision per tick, ``CruiseControl.tick`` with the default vehicle-form
  controller (fusion, Kalman filter, lag identification, α design, reference, bounded plan,
  gate), on closed-loop fleet drives: p50/p99 per tick and per planning tick, as a share of a
  10 ms tick (target: p99 <= 2 %, plan included);
- what the honest-sensor compensation (``[compensation]``: cornering, wheel calibration,
  GNSS latency) costs in that tick: the same snapshots through a second ``CruiseControl``
  with ``compensation.enabled = false``, the two timed alternately.

Ratios are measured in one run, interleaved, so machine noise affects both sides alike.
Run: ``.venv/bin/python benchmarks/bench_core.py``.
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rpic_can.control import ParameterInvariantController
from rpic_can.design import design_alpha
from rpic_can.fusion import candidate_subsets, fuse, max_corrupted


def fuse_loop(y: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray]:
    """Proposition 1 written as the obvious loop over subsets (the baseline)."""
    n = y.size
    subsets = candidate_subsets(n, max_corrupted(n))
    best_score, best_mask = np.inf, subsets[0]
    for mask in subsets:
        ys, cs = y[mask], c[mask]
        info = float(cs @ cs)
        stat = float(ys @ ys - (cs @ ys) ** 2 / info)
        dof = int(mask.sum()) - 1
        score = (stat - dof) ** 2 / (2 * dof) if dof else 0.0
        if score < best_score:
            best_score, best_mask = score, mask
    cs, ys = c[best_mask], y[best_mask]
    return float(cs @ ys / (cs @ cs)), best_mask


def time_per_call_us(fn: Callable[[], object], min_time_s: float = 0.2) -> float:
    fn()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < min_time_s:
        fn()
        calls += 1
    return 1e6 * elapsed / calls


def bench_fusion() -> None:
    print("fuse (paper policy) per call, vectorised vs plain loop over subsets")
    print(f"{'N':>3} {'subsets':>8} {'vectorised µs':>14} {'loop µs':>10} {'ratio':>7}")
    rng = np.random.default_rng(0)
    for n in (5, 8, 12, 16):
        c = rng.uniform(1, 10, n)
        y = c * 12.0 + rng.standard_normal(n)
        fuse(y, c)  # builds the cached subset matrix
        ratios, vec_us, loop_us = [], [], []
        for _ in range(3):  # interleave A and B
            a = time_per_call_us(lambda y=y, c=c: fuse(y, c))
            b = time_per_call_us(lambda y=y, c=c: fuse_loop(y, c), min_time_s=0.3)
            vec_us.append(a)
            loop_us.append(b)
            ratios.append(b / a)
        subsets = len(candidate_subsets(n, max_corrupted(n)))
        print(
            f"{n:>3} {subsets:>8} {statistics.median(vec_us):>14.1f} "
            f"{statistics.median(loop_us):>10.1f} {statistics.median(ratios):>6.1f}x"
        )


def bench_step() -> None:
    rng = np.random.default_rng(1)
    controller = ParameterInvariantController(window=20, horizon=10)
    x = 5.0
    for _ in range(40):
        u = controller.step(x + rng.normal(0, 0.1), 0.3)
        x = 0.8 * x + u - 1.0
    state = {"x": x}

    def one() -> None:
        u = controller.step(state["x"] + rng.normal(0, 0.1), 0.3)
        state["x"] = 0.8 * state["x"] + u - 1.0

    print(f"controller step (window 20 / horizon 10): {time_per_call_us(one):.1f} µs per call")


def bench_tick() -> None:
    rng = np.random.default_rng(2)
    gains = np.array([2.0, 3.0, 4.0, 5.0, 10.0])
    controller = ParameterInvariantController(window=20, horizon=10)
    x, durations = 5.0, []
    for k in range(20000):
        y = gains * x + rng.standard_normal(5)
        start = time.perf_counter()
        fused = fuse(y, gains)
        alpha = design_alpha(0.1, 1.0, 0.01, fused.information).alpha
        u = controller.step(fused.estimate, alpha)
        if k >= 100:
            durations.append(time.perf_counter() - start)
        x = 0.8 * x + u - 1.0 + rng.normal(0, 0.1)
        if k % 30 == 29:
            x += 5.0
    d = np.array(durations) * 1e6
    p50, p99 = np.percentile(d, [50, 99])
    print(
        f"fusion + design + control, N=5: p50 {p50:.1f} µs, p99 {p99:.1f} µs, max {d.max():.1f} µs"
        f" -> p99 is {p99 / 100:.2f} % of a 10 ms tick (target < 2.5 %)"
    )


def bench_cruise_tick() -> None:
    """``CruiseControl.tick`` alone, on the fleet drive of a light and a heavy, slow car."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from rpic_can.codec import Codec
    from rpic_can.cruise import CruiseControl
    from rpic_can.validity import Receiver
    from sim.ecu import VehicleEcu
    from sim.fleet import fleet_config, fleet_drive, get_car

    every, planning = [], []
    for name in ("nominal", "van-heavy-slow"):
        car = get_car(name)
        config, drive = fleet_config(car), fleet_drive(car)
        codec = Codec()
        ecu = VehicleEcu(drive.script, codec=codec, seed=1)
        receiver = Receiver(codec, config.validity)
        cruise = CruiseControl(config)
        cruise.warm_up()
        request_id = codec.spec("TORQUE_REQUEST").frame_id
        tick_s = config.loop.tick_s
        for k in range(round(drive.duration_s / tick_s)):
            now = k * tick_s
            for msg in ecu.frames_due():
                receiver.feed(msg.arbitration_id, bytes(msg.data), now)
            snapshot = receiver.evaluate(now)
            start = time.perf_counter()
            result = cruise.tick(snapshot)
            elapsed = time.perf_counter() - start
            every.append(elapsed)
            if result.designed:
                planning.append(elapsed)
            signals = {
                "TORQUE_REQUEST": result.command.torque_nm,
                "REQUEST_ACTIVE": int(result.command.active),
            }
            ecu.on_frame(request_id, codec.encode("TORQUE_REQUEST", signals, k % 16), now)
            ecu.advance(tick_s)
    d, p = np.array(every) * 1e6, np.array(planning) * 1e6
    p50, p99 = np.percentile(d, [50, 99])
    q50, q99 = np.percentile(p, [50, 99])
    print(
        f"CruiseControl.tick (vehicle form), {d.size} ticks: p50 {p50:.1f} µs, p99 {p99:.1f} µs, "
        f"max {d.max():.0f} µs -> p99 is {p99 / 100:.2f} % of a 10 ms tick (target <= 2 %)"
    )
    print(f"  planning ticks only ({p.size}): p50 {q50:.1f} µs, p99 {q99:.1f} µs")


def bench_compensation() -> None:
    """The compensation's share of ``CruiseControl.tick``: the nominal car's fleet drive with
    honest imperfect sensors (cause ``all``: tyres, slip, GNSS latency, a tunnel, bends); every
    snapshot goes through a compensating and a plain ``CruiseControl``, in alternating order
    (the compensating one drives the car)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from rpic_can.codec import Codec
    from rpic_can.cruise import CruiseControl
    from rpic_can.validity import Receiver
    from sim.ecu import VehicleEcu
    from sim.fleet import get_car
    from sim.honest_drives import honest_config, honest_drive

    car = get_car("nominal")
    drive = honest_drive("all", car)
    on_config = honest_config("all", car)
    off_config = honest_config("all", car, compensation=False)
    codec = Codec()
    ecu = VehicleEcu(drive.script, codec=codec, seed=1)
    receiver = Receiver(codec, on_config.validity)
    on, off = CruiseControl(on_config), CruiseControl(off_config)
    on.warm_up()
    off.warm_up()
    request_id = codec.spec("TORQUE_REQUEST").frame_id
    tick_s = on_config.loop.tick_s
    times: dict[bool, list[float]] = {True: [], False: []}
    for k in range(round(drive.duration_s / tick_s)):
        now = k * tick_s
        for msg in ecu.frames_due():
            receiver.feed(msg.arbitration_id, bytes(msg.data), now)
        snapshot = receiver.evaluate(now)
        order = ((on, True), (off, False)) if k % 2 else ((off, False), (on, True))
        for cruise, compensating in order:
            start = time.perf_counter()
            out = cruise.tick(snapshot)
            times[compensating].append(time.perf_counter() - start)
            if compensating:
                result = out
        signals = {
            "TORQUE_REQUEST": result.command.torque_nm,
            "REQUEST_ACTIVE": int(result.command.active),
        }
        ecu.on_frame(request_id, codec.encode("TORQUE_REQUEST", signals, k % 16), now)
        ecu.advance(tick_s)
    with_, without = (np.array(times[b]) * 1e6 for b in (True, False))
    w50, o50 = float(np.median(with_)), float(np.median(without))
    w99, o99 = (float(np.percentile(x, 99)) for x in (with_, without))
    print(
        f"compensation in CruiseControl.tick ({with_.size} ticks, honest sensors 'all'): p50 "
        f"{w50:.1f} µs with, {o50:.1f} µs without (+{w50 - o50:.1f} µs, ratio "
        f"{w50 / o50:.2f}); p99 {w99:.1f} / {o99:.1f} µs"
    )


def main() -> int:
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}")
    bench_fusion()
    bench_step()
    bench_tick()
    bench_cruise_tick()
    bench_compensation()
    return 0


if __name__ == "__main__":
    sys.exit(main())
