"""Where the service loop's CPU goes, per stage of a tick (used by bench_service.py).

:func:`instrument` wraps the callables one tick goes through — on the instance, the service code
is unchanged — with timers of the calling thread's CPU (``time.thread_time_ns``). Time is
*exclusive*: a stage's own, its instrumented callees' subtracted (the gate inside the decision,
the encoder inside the status frame). What no stage claims is the loop's own bookkeeping
(``other``: draining the receive queue, counters, logging, notify, the loop's timing). The
timers cost about 1 µs a call; the benchmark runs them in a run of their own.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

import rpic_can.loop as loop_module
from rpic_can.service import CruiseService

__all__ = ["STAGES", "StageTimer", "instrument"]

STAGES = (
    "decode",
    "validity",
    "fusion",
    "estimator",
    "design + plan",
    "gate",
    "decision, rest",
    "encode",
    "send",
    "status signals",
    "journal",
    "telemetry",
    "other",
)
"""The stages, in a tick's order (``other``: what the loop does around them)."""


class StageTimer:
    """Exclusive CPU time per stage, summed per tick (ns)."""

    def __init__(self) -> None:
        self._stack: list[list[int]] = []  # [start_ns, callee_ns] per open call
        self.current: dict[str, int] = defaultdict(int)
        self.ticks: list[dict[str, int]] = []

    def wrap(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.thread_time_ns
        stack = self._stack
        current = self.current

        def timed(*args: Any, **kwargs: Any) -> Any:
            frame = [clock(), 0]
            stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                stack.pop()
                elapsed = clock() - frame[0]
                current[stage] += elapsed - frame[1]
                if stack:
                    stack[-1][1] += elapsed

        return timed

    def end_tick(self) -> None:
        """Close a tick (call once a tick, from the loop's thread)."""
        self.ticks.append(dict(self.current))
        self.current.clear()

    def breakdown_us(self, tick_cpu_s: Sequence[float]) -> dict[str, tuple[float, float, float]]:
        """Per stage: (mean, p50, p99) µs per tick, over the ticks closed so far;
        ``tick_cpu_s`` is the loop's own CPU figure for the same ticks (``other`` is what the
        stages leave of it)."""
        if len(tick_cpu_s) != len(self.ticks) or not self.ticks:
            raise ValueError(
                f"tick_cpu_s: expected one figure per closed tick ({len(self.ticks)}), "
                f"got {len(tick_cpu_s)}"
            )
        table = np.zeros((len(self.ticks), len(STAGES)))
        for i, (tick, cpu_s) in enumerate(zip(self.ticks, tick_cpu_s, strict=True)):
            for j, stage in enumerate(STAGES[:-1]):
                table[i, j] = tick.get(stage, 0) / 1e3
            table[i, -1] = max(0.0, cpu_s * 1e6 - table[i, :-1].sum())
        p50, p99 = np.percentile(table, [50, 99], axis=0)
        mean = table.mean(axis=0)
        return {s: (mean[j], p50[j], p99[j]) for j, s in enumerate(STAGES)}


def instrument(service: CruiseService) -> StageTimer:
    """Wrap ``service``'s tick stages; call :meth:`StageTimer.end_tick` once a tick."""
    timer = StageTimer()
    cruise = service.cruise
    receiver = service.receiver
    codec = service.codec
    pairs: list[tuple[object, str, str]] = [
        (receiver._codec, "decode", "decode"),
        (receiver, "feed", "validity"),
        (receiver, "evaluate", "validity"),
        (cruise, "_fuse", "fusion"),
        (cruise.controller, "observe_tick", "estimator"),
        (cruise, "_control_period", "design + plan"),
        (cruise.gate, "step_snapshot", "gate"),
        (cruise, "tick", "decision, rest"),
        (codec, "encode", "encode"),
        (service.bus, "send", "send"),
        (loop_module, "status_signals", "status signals"),
        (service, "_record", "telemetry"),
        (service.telemetry, "log", "telemetry"),
    ]
    if service.journal is not None:
        pairs.append((service.journal, "tick", "journal"))
    for owner, name, stage in pairs:
        setattr(owner, name, timer.wrap(stage, getattr(owner, name)))
    return timer
