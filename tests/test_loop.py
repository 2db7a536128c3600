"""The one loop step (rpic_can/loop.py): its rules, and that the tick's order lives only there."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from rpic_can.codec import COUNTER_MODULUS
from rpic_can.config import ServiceConfig
from rpic_can.loop import (
    TX_FAILURES_FOR_BUS_FAULT,
    ControlLoop,
    TickInput,
    TickOutput,
    skipped_deadlines,
)
from rpic_can.safety import FaultCode, GateState
from sim.closed_loop import simulate
from sim.ecu import DriverEvent, DriverScript, VehicleEcu

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ServiceConfig()
TICK = CONFIG.loop.tick_s
SCRIPT = DriverScript(
    initial_speed_mps=15.0,
    events=(
        DriverEvent(0.2, driver_speed_mps=15.0),
        DriverEvent(1.0, engage=True, set_speed_mps=16.0),
    ),
)


class Bus:
    """A transmit port that records the frames and fails when told to."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []
        self.failing = False

    def __call__(self, arbitration_id: int, data: bytes) -> str | None:
        if self.failing:
            return "no buffer space"
        self.sent.append((arbitration_id, data))
        return None


def engaged_loop(bus: Bus) -> tuple[ControlLoop, VehicleEcu, list[TickOutput]]:
    """A loop driven by the simulated ECU up to 2 s: engaged at 1 s."""
    loop = ControlLoop(CONFIG, bus)
    ecu = VehicleEcu(SCRIPT)
    outs = [step(loop, ecu) for _ in range(200)]
    assert outs[-1].result.state is GateState.ENGAGED
    return loop, ecu, outs


def step(loop: ControlLoop, ecu: VehicleEcu, late_s: float = 0.0) -> TickOutput:
    now = loop.k * TICK + late_s
    frames = tuple((m.arbitration_id, bytes(m.data), now) for m in ecu.frames_due(frozenset()))
    out = loop.step(TickInput(now, late_s, frames))
    ecu.advance(TICK)
    return out


def test_a_tick_a_period_late_skips_deadlines_and_counts_them() -> None:
    assert [skipped_deadlines(s, 0.01) for s in (0.0, 0.0099, 0.01, 0.025, -1.0)] == [0, 0, 1, 2, 0]
    loop, ecu, _ = engaged_loop(Bus())
    k = loop.k
    out = step(loop, ecu, late_s=2.5 * TICK)
    assert (out.k, out.skipped, out.overruns, loop.k) == (k + 2, 2, 2, k + 3)
    assert abs(out.lateness_s - 0.5 * TICK) < 1e-12
    assert out.forced == () and out.result.state is GateState.ENGAGED  # late, but not a fault
    assert loop.counters.ticks == 201


def test_a_tick_later_than_the_fault_bound_latches_loop_overrun_and_says_why() -> None:
    loop, ecu, _ = engaged_loop(Bus())
    out = step(loop, ecu, late_s=CONFIG.loop.overrun_fault_s + 0.02)
    assert [(f.at, f.fault) for f in out.forced] == [("before", FaultCode.LOOP_OVERRUN)]
    assert out.result.state is GateState.FAULT and out.result.fault is FaultCode.LOOP_OVERRUN
    assert [(e.level, e.text) for e in out.events] == [
        ("error", "state ENGAGED -> FAULT: loop_overrun (120 ms late)")
    ]
    assert not out.result.command.active


def test_failing_sends_while_engaged_latch_bus_fault_after_the_tick() -> None:
    bus = Bus()
    loop, ecu, _ = engaged_loop(bus)
    bus.failing = True
    outs = [step(loop, ecu) for _ in range(TX_FAILURES_FOR_BUS_FAULT)]
    assert all(not o.torque.sent for o in outs)
    assert outs[0].events[0].text == "cannot send TORQUE_REQUEST: no buffer space"
    failed = [1 + (o.status is not None) for o in outs]  # a status tick sends two frames
    first = next(i for i, o in enumerate(outs) if o.forced)
    assert sum(failed[: first + 1]) >= TX_FAILURES_FOR_BUS_FAULT > sum(failed[:first])
    assert [(f.at, f.fault) for f in outs[first].forced] == [("after", FaultCode.BUS_FAULT)]
    assert outs[first].result.state is GateState.ENGAGED  # forced after the tick's decision
    assert loop.cruise.gate.state is GateState.FAULT
    assert "sends in a row failed" in outs[first].events[-1].text
    bus.failing = False
    again = step(loop, ecu)
    assert again.torque.sent and any("works again after" in e.text for e in again.events)
    assert loop.counters.tx_errors == sum(failed)


def test_counters_wrap_and_status_frames_go_out_on_their_deadlines() -> None:
    bus = Bus()
    _, _, outs = engaged_loop(bus)
    assert [o.torque.counter for o in outs[:20]] == [k % COUNTER_MODULUS for k in range(20)]
    status = [o for o in outs if o.status is not None]
    assert [o.k for o in status] == list(range(0, 200, CONFIG.loop.ticks_per_status))
    assert [o.status.counter for o in status if o.status] == [
        i % COUNTER_MODULUS for i in range(len(status))
    ]
    assert len(bus.sent) == len(outs) + len(status)


def test_the_simulator_runs_the_loop_with_status_frames_and_forced_faults() -> None:
    """The simulator no longer has its own copy of the tick: its stalls skip deadlines and
    force LOOP_OVERRUN exactly as the daemon's, and it sends status frames."""
    ticks = simulate(CONFIG, SCRIPT, 3.0, stall_s=lambda t: 0.2 if abs(t - 2.0) < 1e-9 else 0.0)
    outs = [t.output for t in ticks]
    stalled = next(o for o in outs if o.skipped)
    assert stalled.skipped == 20 and stalled.k == 220
    assert [(f.at, f.fault) for f in stalled.forced] == [("before", FaultCode.LOOP_OVERRUN)]
    assert len(ticks) == 300 - 20
    assert sum(o.status is not None for o in outs) >= 27


def test_the_order_of_a_tick_is_written_once() -> None:
    """The shells (daemon, replay, simulator) feed, decide and send only through the loop
    (start-up checks aside: ``preflight`` encodes the torque limits once, before any tick)."""
    copies = re.compile(
        r"receiver\.feed\(|cruise\.tick\(|force_fault\(|encode\(\s*\"TORQUE_REQUEST"
    )
    for path in ("rpic_can/service.py", "rpic_can/replay.py", "sim/closed_loop.py"):
        source = (ROOT / path).read_text()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.FunctionDef) and node.name != "preflight":
                found = copies.findall(ast.get_source_segment(source, node) or "")
                assert not found, f"{path}: {node.name} runs part of the tick itself: {found}"
    loop_source = (ROOT / "rpic_can/loop.py").read_text()
    assert all(s in loop_source for s in ("receiver.feed(", "cruise.tick(", "force_fault("))
