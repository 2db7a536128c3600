"""The vehicle ECU's silence schedule and the attacker's frames (host tests, no bus)."""

from __future__ import annotations

import pytest

from rpic_can.codec import Codec, FrameRejected, Reason
from sim.cmd_attack import _frame
from sim.cmd_vehicle import _parse_silence
from sim.ecu import DriverScript, VehicleEcu


def test_attack_frames_fail_exactly_the_check_they_target() -> None:
    codec = Codec()
    bad = _frame(codec, "bad-crc", "WHEEL_SPEEDS_REAR", 5)
    with pytest.raises(FrameRejected) as info:
        codec.decode(bad.arbitration_id, bytes(bad.data))
    assert info.value.reason is Reason.CRC
    repeated = [_frame(codec, "repeat-counter", "GNSS_SPEED", 0) for _ in range(2)]
    assert [codec.decode(m.arbitration_id, bytes(m.data)).counter for m in repeated] == [0, 0]
    flood = _frame(codec, "flood", "", 0)
    assert flood.arbitration_id == 0 and not flood.is_extended_id
    with pytest.raises(FrameRejected) as info:
        codec.decode(flood.arbitration_id, bytes(flood.data))
    assert info.value.reason is Reason.UNKNOWN


def test_silenced_messages_stop_at_their_time() -> None:
    ecu = VehicleEcu(DriverScript(), silence=(("WHEEL_SPEEDS_FRONT", 0.05),))
    codec = ecu.codec
    front = codec.spec("WHEEL_SPEEDS_FRONT").frame_id
    seen = []
    for _ in range(10):  # 0.1 s at 10 ms
        seen.extend((ecu.time_s, m.arbitration_id) for m in ecu.frames_due())
        ecu.advance(0.01)
    front_times = [t for t, i in seen if i == front]
    assert front_times and max(front_times) < 0.05
    with pytest.raises(ValueError, match="silence"):
        VehicleEcu(DriverScript(), silence=(("NOPE", 1.0),))
    assert _parse_silence("GNSS_SPEED@12.5") == ("GNSS_SPEED", 12.5)
    with pytest.raises(ValueError, match="--silence"):
        _parse_silence("GNSS_SPEED")
