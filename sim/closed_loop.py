"""The service's decision logic and the simulated car in one deterministic loop, faster than
real time.

No bus, no threads, no clock: every tick the ECU's frames are encoded by the codec, fed to the
validity layer as bytes with their (simulated) receive time, the same
:class:`~rpic_can.cruise.CruiseControl` the daemon runs decides, and its request goes back to
the ECU as a decoded TORQUE_REQUEST frame. What the daemon adds on top — the bus, the fixed-rate
loop, systemd — is tested separately; this is what makes the control behaviour testable in
seconds and reproducible bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from rpic_can.codec import COUNTER_MODULUS, Codec
from rpic_can.config import ServiceConfig
from rpic_can.cruise import CruiseControl, TickResult, validity_config
from rpic_can.cruise_controller import CruiseController
from rpic_can.validity import Receiver
from sim.ecu import DriverScript, SensorAttack, VehicleEcu

__all__ = ["SimulatedTick", "simulate"]


@dataclass(frozen=True)
class SimulatedTick:
    """One tick: the service's decision and the ground truth right after it."""

    result: TickResult
    true_speed_mps: float
    applied_nm: float


def simulate(
    config: ServiceConfig,
    script: DriverScript,
    duration_s: float,
    *,
    attacks: tuple[SensorAttack, ...] = (),
    seed: int = 0,
    silenced: Callable[[float], frozenset[str]] | None = None,
    controller: CruiseController | None = None,
) -> list[SimulatedTick]:
    """Run ``duration_s`` simulated seconds at the configured tick rate.

    Args:
        silenced: time (s) → names of ECU messages that are not sent at that time (a stopped
            sensor, a dead ECU).
        controller: the speed controller behind the service's tick (default: the one the
            configuration names); the baselines are swapped in here, nothing else changes.
    """
    codec = Codec()
    ecu = VehicleEcu(script, codec=codec, attacks=attacks, seed=seed)
    receiver = Receiver(codec, validity_config(config))
    cruise = CruiseControl(config, controller)
    tick_s = config.loop.tick_s
    request_id = codec.spec("TORQUE_REQUEST").frame_id
    counter = 0
    out: list[SimulatedTick] = []
    for k in range(round(duration_s / tick_s)):
        now = k * tick_s
        skip = silenced(now) if silenced is not None else frozenset()
        for msg in ecu.frames_due(skip):
            receiver.feed(msg.arbitration_id, bytes(msg.data), now)
        result = cruise.tick(receiver.evaluate(now))
        data = codec.encode(
            "TORQUE_REQUEST",
            {
                "TORQUE_REQUEST": result.command.torque_nm,
                "REQUEST_ACTIVE": int(result.command.active),
            },
            counter,
        )
        counter = (counter + 1) % COUNTER_MODULUS
        ecu.on_frame(request_id, data, now)
        ecu.advance(tick_s)
        out.append(SimulatedTick(result, ecu.vehicle.speed_mps, ecu.vehicle.torque_nm))
    return out
