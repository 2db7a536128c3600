"""The service's loop and the simulated car in one deterministic loop, faster than real time.

No bus, no threads, no clock: every tick the ECU's frames are encoded by the codec and handed,
with their (simulated) receive time, to the same :class:`~rpic_can.loop.ControlLoop` the daemon
runs — validity, decision, counters, forced faults, status frames — and the frames it sends go
back to the ECU (which acts on the TORQUE_REQUEST). What the daemon adds on top — the bus, the
clock and its deadlines, systemd — is tested separately; this is what makes the control
behaviour testable in seconds and reproducible bit for bit.

A drive can stall the loop (``stall_s``): the tick due at a time starts that much later, the
ECU's frames of the stalled ticks queue up for it, and the loop skips the missed deadlines and
forces LOOP_OVERRUN as it does on a busy machine. With ``journal`` the run is written as a tick
journal that ``rpic-can replay --check`` reproduces exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rpic_can.config import ServiceConfig
from rpic_can.cruise import TickResult
from rpic_can.cruise_controller import CruiseController
from rpic_can.journal import FinalEntry, Frame, JournalWriter
from rpic_can.loop import ControlLoop, TickInput, TickOutput, journal_entry, journal_header
from sim.ecu import DriverScript, SensorAttack, VehicleEcu

__all__ = ["SimulatedTick", "simulate"]


@dataclass(frozen=True)
class SimulatedTick:
    """One tick: the service's decision and the ground truth right after it.

    Attributes:
        result: the cruise decision (``output.result``).
        true_speed_mps: the car's true speed after the tick's request took effect.
        applied_nm: the torque the powertrain applies then.
        output: everything the loop did on the tick (frames sent, forced faults, events).
    """

    result: TickResult
    true_speed_mps: float
    applied_nm: float
    output: TickOutput


def simulate(
    config: ServiceConfig,
    script: DriverScript,
    duration_s: float,
    *,
    attacks: tuple[SensorAttack, ...] = (),
    seed: int = 0,
    silenced: Callable[[float], frozenset[str]] | None = None,
    controller: CruiseController | None = None,
    stall_s: Callable[[float], float] | None = None,
    journal: Path | None = None,
    on_loop: Callable[[ControlLoop], None] | None = None,
    calibration: Mapping[str, Any] | None = None,
) -> list[SimulatedTick]:
    """Run ``duration_s`` simulated seconds at the configured tick rate.

    Args:
        silenced: time (s) → names of ECU messages that are not sent at that time (a stopped
            sensor, a dead ECU).
        controller: the speed controller behind the service's tick (default: the one the
            configuration names); the baselines are swapped in here, nothing else changes.
        stall_s: time of a deadline (s) → how long (s, ≥ 0) the tick due then starts late.
            Ticks whose deadlines pass during a stall are skipped, as in the daemon.
        journal: write the run as a tick journal at this path (a tick per loop tick, the
            final inactive request, a clean end), as the daemon would.
        on_loop: called once with the loop before the first tick (to look at its state after
            the run, e.g. the wheel calibration ``loop.cruise.calibration``).
        calibration: a wheel calibration to start from (``WheelCalibration.state()`` of an
            earlier run), as the daemon restores it from ``compensation.state_path``.

    Returns:
        One :class:`SimulatedTick` per tick the loop ran (a tick per deadline unless stalled).
    """
    ecu = VehicleEcu(script, attacks=attacks, seed=seed)
    clock = {"now_s": 0.0}

    def to_ecu(arbitration_id: int, data: bytes) -> str | None:
        ecu.on_frame(arbitration_id, data, clock["now_s"])
        return None

    loop = ControlLoop(config, to_ecu, controller=controller)
    if calibration is not None:
        loop.cruise.calibration.restore(calibration)
    if on_loop is not None:
        on_loop(loop)
    writer = _open_journal(journal, config, calibration)
    tick_s = config.loop.tick_s
    deadlines = round(duration_s / tick_s)
    pending: list[Frame] = []
    out: list[SimulatedTick] = []
    e = 0  # the ECU's tick: it runs on every deadline, stalled loop or not
    while loop.k < deadlines:
        deadline = loop.k * tick_s
        late = stall_s(deadline) if stall_s is not None else 0.0
        if not late >= 0.0:
            raise ValueError(f"stall_s({deadline:g}) must be >= 0 s, got {late!r}")
        now = deadline + late
        # The ECU's ticks up to the loop's start: their frames wait in the receive queue.
        while True:
            t = e * tick_s
            skip = silenced(t) if silenced is not None else frozenset()
            pending.extend((m.arbitration_id, bytes(m.data), t) for m in ecu.frames_due(skip))
            if (e + 1) * tick_s > now:
                break
            ecu.advance(tick_s)
            e += 1
        clock["now_s"] = now
        tick = TickInput(now, late, tuple(pending))
        pending = []
        output = loop.step(tick)
        if writer is not None:
            writer.tick(journal_entry(tick, output))
        ecu.advance(tick_s)
        e += 1
        out.append(
            SimulatedTick(output.result, ecu.vehicle.speed_mps, ecu.vehicle.torque_nm, output)
        )
    if writer is not None:
        clock["now_s"] = loop.k * tick_s
        writer.final(FinalEntry("stopped", clock["now_s"], loop.final()))
        c = loop.counters
        writer.close(reason="stopped", ticks=c.ticks, overruns=c.overruns)
        if writer.failed:
            raise OSError(f"journal {journal}: could not be written (see the log)")
    return out


def _open_journal(
    path: Path | None, config: ServiceConfig, calibration: Mapping[str, Any] | None = None
) -> JournalWriter | None:
    if path is None:
        return None
    header = journal_header(config, 0.0, calibration)
    writer = JournalWriter(Path(path), header, max_bytes=1 << 40)
    if not writer.open():
        raise OSError(f"journal {path}: cannot be opened for writing (see the log)")
    return writer
