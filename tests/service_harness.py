"""Test harness: the real ``rpic-can run`` CLI on a virtual bus, with the simulated car and a
frame recorder in the same process (python-can's virtual bus does not cross processes).

    python tests/service_harness.py CONFIG RECORD_JSON [raise-at-tick N]

Prints ``engaged`` once the first active torque request is seen, then waits for the CLI to
return (SIGTERM/SIGINT, or the optional injected fault), writes every TORQUE_REQUEST frame
seen on the bus to RECORD_JSON and exits with the CLI's exit code.
"""

from __future__ import annotations

import json
import sys
import threading

import can

from rpic_can import cli, cruise
from rpic_can.codec import Codec
from rpic_can.config import load_config
from sim.ecu import DriverEvent, DriverScript, VehicleEcu, realtime_in_background

SCRIPT = DriverScript(
    initial_speed_mps=5.0,
    events=(
        DriverEvent(0.3, driver_speed_mps=9.0),
        DriverEvent(2.5, engage=True, set_speed_mps=15.0),
    ),
)


def main() -> int:
    config_path, record_path = sys.argv[1], sys.argv[2]
    if len(sys.argv) > 4 and sys.argv[3] == "raise-at-tick":
        fail_at = int(sys.argv[4])
        original = cruise.CruiseControl.tick
        original_warm_up = cruise.CruiseControl.warm_up
        warming = threading.Event()  # the warm-up's scratch drive ticks too: never fail in it

        def failing(self: cruise.CruiseControl, snapshot: object) -> cruise.TickResult:
            result = original(self, snapshot)  # type: ignore[arg-type]
            if result.tick >= fail_at and not warming.is_set():
                raise RuntimeError("injected fault inside a tick")
            return result

        def warm_up(self: cruise.CruiseControl) -> None:
            warming.set()
            try:
                original_warm_up(self)
            finally:
                warming.clear()

        cruise.CruiseControl.tick = failing  # type: ignore[method-assign]
        cruise.CruiseControl.warm_up = warm_up  # type: ignore[method-assign]

    channel = load_config(config_path).bus.channel
    codec = Codec()
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    frames: list[dict[str, float]] = []
    engaged = threading.Event()

    class Recorder(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            if msg.arbitration_id != torque_id:
                return
            signals = codec.decode(msg.arbitration_id, bytes(msg.data)).signals
            frames.append(
                {"active": signals["REQUEST_ACTIVE"], "torque": signals["TORQUE_REQUEST"]}
            )
            if signals["REQUEST_ACTIVE"] and not engaged.is_set():
                engaged.set()
                print("engaged", flush=True)

    recorder_bus = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(recorder_bus, [Recorder()])
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    with realtime_in_background(VehicleEcu(SCRIPT), ecu_bus, 120.0):
        rc = cli.main(["run", "--config", config_path])
    notifier.stop()
    with open(record_path, "w", encoding="utf-8") as out:
        json.dump(frames, out)
    return rc


if __name__ == "__main__":
    sys.exit(main())
