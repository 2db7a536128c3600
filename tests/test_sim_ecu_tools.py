"""The vehicle ECU's silence schedule and the attacker's frames (host tests, no bus)."""

from __future__ import annotations

import can
import pytest

from rpic_can.codec import Codec, FrameRejected, Reason
from rpic_can.validity import Receiver, ValidityConfig
from sim.cmd_attack import DelayLine, _frame
from sim.cmd_vehicle import _parse_silence
from sim.ecu import DriverScript, VehicleEcu, realtime_in_background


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
    for bad in ("GNSS_SPEED", "GNSS_SPEED@x", "GNSS_SPEED@nan", "GNSS_SPEED@-1", "NOPE@1"):
        with pytest.raises(ValueError, match="^--silence"):
            _parse_silence(bad)


def test_delayed_copies_of_a_message_make_it_invalid_rather_than_stale_but_valid() -> None:
    """The ``delay`` attack: every genuine rear-wheel frame comes again 0.5 s later. The stale
    copies break the alive-counter sequence, so the receiver drops frames of both streams and the
    message goes invalid (the fusion then goes on without it) instead of passing old values as
    fresh ones."""
    codec = Codec()
    spec = codec.spec("WHEEL_SPEEDS_REAR")
    line = DelayLine(spec.frame_id, 0.5)
    receiver = Receiver(codec, ValidityConfig())
    signals = {n: 10.0 if "SPEED" in n else 0 for n in spec.signals}
    valid, replayed = [], 0
    for k in range(300):  # 3 s of 10 ms frames
        t = k * 0.01
        for copy in line.due(t):
            receiver.feed(copy.arbitration_id, bytes(copy.data), t)
            replayed += 1
        msg = codec.encode_message("WHEEL_SPEEDS_REAR", signals, k % 16)
        receiver.feed(msg.arbitration_id, bytes(msg.data), t)
        line.observe(msg, t)
        valid.append(receiver.evaluate(t).messages["WHEEL_SPEEDS_REAR"].valid)
    assert replayed == 250  # the copies of the first 2.5 s
    assert all(valid[10:50])  # genuine alone: valid after the debounce
    assert not any(valid[60:])  # with the copies: invalid from shortly after they start
    assert receiver.counters().totals["counter"] > 250
    line.observe(_frame(codec, "bad-crc", "GNSS_SPEED", 0), 3.0)  # not the target: ignored
    rest = line.due(10.0)
    assert len(rest) == 50 and {m.arbitration_id for m in rest} == {spec.frame_id}
    with pytest.raises(ValueError, match="delay_s"):
        DelayLine(spec.frame_id, 0.0)


def test_cyclic_flood_sends_at_the_asked_rate_until_stopped() -> None:
    """The flood's cyclic task (the kernel's broadcast manager on SocketCAN; python-can's thread
    on the virtual bus used here) sends id 0 at --rate-hz for --duration."""
    import argparse
    import threading
    import time

    import can

    from sim.cmd_attack import _run_cyclic_flood

    channel = f"flood-{time.monotonic_ns()}"
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        args = argparse.Namespace(rate_hz=200.0, duration=1.0)
        due, failed = _run_cyclic_flood(args, tx, threading.Event())
        got = []
        while (msg := rx.recv(timeout=0.1)) is not None:
            got.append(msg.arbitration_id)
    assert 190 <= due <= 215 and failed == 0
    assert set(got) == {0} and 0.6 * due <= len(got) <= due + 2


@pytest.mark.timeout(20)
def test_a_slow_injection_rate_does_not_outlast_the_duration_or_a_stop() -> None:
    """``--rate-hz 0.001`` means one frame, then the wait for the next must end with
    ``--duration`` (it used to sleep the whole period: 1000 s here, or an OverflowError for
    1e-300) and on SIGTERM (the stop event)."""
    import argparse
    import threading
    import time

    import can

    from sim.cmd_attack import _run_inject

    channel = f"slow-{time.monotonic_ns()}"
    with can.Bus(interface="virtual", channel=channel) as tx:
        for rate_hz in (0.001, 1e-300):
            args = argparse.Namespace(
                kind="bad-crc", message="WHEEL_SPEEDS_REAR", rate_hz=rate_hz, duration=0.3
            )
            t0 = time.monotonic()
            sent, failed = _run_inject(args, tx, threading.Event())
            assert (sent, failed) == (1, 0)
            assert time.monotonic() - t0 < 2.0
        stop = threading.Event()
        threading.Timer(0.2, stop.set).start()
        args.duration = 60.0
        t0 = time.monotonic()
        _run_inject(args, tx, stop)
        assert time.monotonic() - t0 < 2.0


def test_the_car_in_the_background_stops_when_its_block_ends_even_by_an_error() -> None:
    from sim.demo import demo_script

    bus = can.Bus(interface="virtual", channel=f"bg-{id(object())}")
    ecu = VehicleEcu(demo_script())
    try:
        with pytest.raises(RuntimeError), realtime_in_background(ecu, bus, 3600.0) as thread:
            assert thread.is_alive()
            raise RuntimeError("the service failed")
        assert not thread.is_alive()
    finally:
        bus.shutdown()


def test_the_vehicles_attack_option_takes_a_start_time() -> None:
    """``sim vehicle --attack RL:bias:1@32``: the compromised wheel lies from 32 s (the HIL
    honest drive's attack); without ``@`` from the start; a bad start is refused by name."""
    from sim.cmd_vehicle import _parse_attack

    attack = _parse_attack("RL:bias:1@32")
    assert (attack.sensor, attack.kind, attack.magnitude, attack.start_s) == ("RL", "bias", 1, 32)
    assert _parse_attack("FL:bias:2").start_s == 0.0
    for bad in ("RL:bias:1@-1", "RL:bias:1@nan", "RL:bias:inf"):
        with pytest.raises(ValueError, match="--attack"):
            _parse_attack(bad)
