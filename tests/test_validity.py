"""Receive validity: reasons, counters, debounce, staleness, bus silence, sensor verdicts."""

from __future__ import annotations

from collections.abc import Mapping

import pytest

from rpic_can.codec import Codec, Reason, e2e_crc
from rpic_can.validity import (
    SPEED_SENSORS,
    CruiseCommand,
    Receiver,
    ValidityConfig,
)

EPS = 1e-6

DEFAULT_SIGNALS: dict[str, dict[str, float]] = {
    "WHEEL_SPEEDS_FRONT": {"SPEED_FL": 20.0, "SPEED_FR": 20.1},
    "WHEEL_SPEEDS_REAR": {"SPEED_RL": 19.9, "SPEED_RR": 20.2},
    "GNSS_SPEED": {"GNSS_SPEED": 20.05, "GNSS_SPEED_ACCURACY": 0.1, "GNSS_FIX_QUALITY": 2},
    "CRUISE_COMMAND": {
        "SET_SPEED": 25.0,
        "ENGAGE": 1,
        "CANCEL": 0,
        "RESUME": 0,
        "BRAKE_PRESSED": 0,
        "ACCEL_PRESSED": 1,
    },
    "POWERTRAIN_STATUS": {"APPLIED_TORQUE": -120.5},
}


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


class Sender:
    """Builds in-sequence frames per message, as a well-behaved ECU would."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.counters: dict[str, int] = {}

    def frame(
        self, message: str, signals: Mapping[str, float] | None = None, counter: int | None = None
    ) -> tuple[int, bytes]:
        if counter is None:
            counter = self.counters.get(message, -1) + 1
        self.counters[message] = counter % 16
        values = dict(DEFAULT_SIGNALS[message], **(signals or {}))
        return self.codec.spec(message).frame_id, self.codec.encode(message, values, counter % 16)

    def send(
        self,
        rx: Receiver,
        message: str,
        t_s: float,
        signals: Mapping[str, float] | None = None,
        counter: int | None = None,
    ) -> Reason | None:
        frame_id, data = self.frame(message, signals, counter)
        return rx.feed(frame_id, data, t_s)


def _all_inputs(sender: Sender, rx: Receiver, t_s: float, frames: int = 3) -> float:
    for _ in range(frames):
        for message in DEFAULT_SIGNALS:
            assert sender.send(rx, message, t_s) is None
        t_s += 0.01
    return t_s - 0.01


def test_nothing_is_valid_before_any_frame(codec: Codec) -> None:
    rx = Receiver(codec)
    snap = rx.evaluate(0.0)
    assert snap.bus_silent
    assert not snap.can_valid
    assert snap.n_valid_speeds == 0
    assert not snap.cruise.valid and snap.cruise.value is None and snap.cruise.received_s is None
    assert not snap.powertrain.valid and snap.powertrain.value is None
    assert tuple(snap.speeds) == SPEED_SENSORS
    assert all(r.speed_mps is None and not r.valid for r in snap.speeds.values())
    assert rx.counters().totals[Reason.STALE] == 0
    assert rx.counters().totals["bus_silent"] == 0  # silent from the start is no episode


def test_snapshot_carries_values_and_receive_times(codec: Codec) -> None:
    rx = Receiver(codec)
    t = _all_inputs(Sender(codec), rx, 1.0)
    snap = rx.evaluate(t + 0.005)
    assert snap.can_valid and not snap.bus_silent
    assert snap.n_valid_speeds == 5
    assert snap.speeds["FL"].speed_mps == pytest.approx(20.0)
    assert snap.speeds["FR"].speed_mps == pytest.approx(20.1)
    assert snap.speeds["RL"].speed_mps == pytest.approx(19.9)
    assert snap.speeds["RR"].speed_mps == pytest.approx(20.2)
    gnss = snap.speeds["GNSS"]
    assert gnss.speed_mps == pytest.approx(20.05)
    assert gnss.accuracy_mps == pytest.approx(0.1)
    assert gnss.fix_quality == 2
    assert all(r.received_s == pytest.approx(t) for r in snap.speeds.values())
    assert snap.cruise.value == CruiseCommand(
        set_speed_mps=pytest.approx(25.0),  # type: ignore[arg-type]
        engage=True,
        accel_pressed=True,
    )
    assert snap.cruise.age_s == pytest.approx(0.005)
    assert snap.powertrain.value is not None
    assert snap.powertrain.value.applied_torque_nm == -120.5
    assert rx.counters().totals["ok"] == 15


@pytest.mark.parametrize(("valid_after", "invalid_after"), [(3, 3), (1, 1), (4, 2), (2, 5)])
def test_debounce_both_ways(codec: Codec, valid_after: int, invalid_after: int) -> None:
    rx = Receiver(codec, ValidityConfig(valid_after=valid_after, invalid_after=invalid_after))
    sender = Sender(codec)
    msg = "WHEEL_SPEEDS_FRONT"
    t = 0.0
    for _ in range(valid_after - 1):
        assert sender.send(rx, msg, t) is None
        assert not rx.evaluate(t).messages[msg].valid
        t += 0.01
    assert sender.send(rx, msg, t) is None
    assert rx.evaluate(t).messages[msg].valid
    # Bad frames (CRC): the message stays valid until invalid_after consecutive ones.
    for k in range(invalid_after):
        t += 0.01
        frame_id, data = sender.frame(msg)
        assert rx.feed(frame_id, bytes([data[0] ^ 0x01]) + data[1:], t) == Reason.CRC
        assert rx.evaluate(t).messages[msg].valid == (k + 1 < invalid_after)
    assert not rx.evaluate(t).speeds["FL"].valid
    # The sender kept counting: the next good frame is out of sequence w.r.t. the last good
    # one, so it is dropped as a counter jump and resynchronises.
    t += 0.01
    assert sender.send(rx, msg, t) == Reason.COUNTER
    for _ in range(valid_after - 1):
        t += 0.01
        assert sender.send(rx, msg, t) is None
        assert not rx.evaluate(t).messages[msg].valid
    t += 0.01
    assert sender.send(rx, msg, t) is None
    assert rx.evaluate(t).messages[msg].valid


def test_isolated_bad_frames_do_not_invalidate(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    t = 0.0
    for k in range(60):
        t += 0.01
        if k > 5 and k % 3 == 0:
            frame_id, data = sender.frame("WHEEL_SPEEDS_REAR")
            assert rx.feed(frame_id, data[:7], t) == Reason.LENGTH
        else:
            sender.send(rx, "WHEEL_SPEEDS_REAR", t)
        if k > 5:
            assert rx.evaluate(t).speeds["RR"].valid


def test_counter_repeat_and_jump_are_dropped_and_resynchronised(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    msg = "POWERTRAIN_STATUS"
    assert sender.send(rx, msg, 0.00, counter=14) is None  # first frame: any counter
    assert sender.send(rx, msg, 0.01, counter=15) is None
    assert sender.send(rx, msg, 0.02, counter=0) is None  # wraps modulo 16
    assert sender.send(rx, msg, 0.03, counter=0) == Reason.COUNTER  # repeat
    assert sender.send(rx, msg, 0.04, counter=1) is None
    # Three frames lost: the first after the gap is dropped, the next is accepted.
    assert sender.send(rx, msg, 0.08, counter=5) == Reason.COUNTER
    assert sender.send(rx, msg, 0.09, counter=6) is None
    # A jump backwards is a jump too.
    assert sender.send(rx, msg, 0.10, counter=2) == Reason.COUNTER
    assert sender.send(rx, msg, 0.11, counter=3) is None
    counts = rx.counters()
    assert counts.per_message[msg][Reason.COUNTER] == 3
    assert counts.per_message[msg]["ok"] == 6
    assert counts.totals[Reason.COUNTER] == 3
    assert rx.evaluate(0.11).powertrain.valid  # isolated drops, debounce holds


def test_a_counter_error_does_not_store_the_frame_value(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    for k in range(3):
        sender.send(rx, "POWERTRAIN_STATUS", k * 0.01, {"APPLIED_TORQUE": 10.0})
    assert sender.send(rx, "POWERTRAIN_STATUS", 0.03, {"APPLIED_TORQUE": 99.0}, counter=2) == (
        Reason.COUNTER
    )
    latest = rx.evaluate(0.03).powertrain
    assert latest.value is not None and latest.value.applied_torque_nm == 10.0
    assert latest.received_s == pytest.approx(0.02)


@pytest.mark.parametrize("message", sorted(DEFAULT_SIGNALS))
def test_every_corrupted_byte_is_dropped_and_counted_under_its_reason(
    codec: Codec, message: str
) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    spec = codec.spec(message)
    other_ids = [s.data_id for s in codec.specs if s.name != message]
    frame_id, good = sender.frame(message)
    expected = {Reason.CRC: 0, Reason.DATA_ID: 0}
    for position in range(spec.length):
        for mask in range(1, 256):
            bad = bytearray(good)
            bad[position] ^= mask
            forged = any(e2e_crc(bad[1:], other) == bad[0] for other in other_ids)
            reason = Reason.DATA_ID if forged else Reason.CRC
            expected[reason] += 1
            assert rx.feed(frame_id, bytes(bad), 0.0) == reason
    counts = rx.counters()
    assert counts.per_message[message][Reason.CRC] == expected[Reason.CRC]
    assert counts.per_message[message][Reason.DATA_ID] == expected[Reason.DATA_ID]
    assert counts.per_message[message]["ok"] == 0
    assert counts.totals[Reason.CRC] == expected[Reason.CRC]
    assert rx.evaluate(0.0).messages[message].received_s is None
    # None of the corrupted frames disturbed the counter: the untouched frame is accepted.
    assert rx.feed(frame_id, good, 0.0) is None


def test_reasons_are_counted_per_message_and_in_total(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    front_id, front = sender.frame("WHEEL_SPEEDS_FRONT")
    rear_id = codec.spec("WHEEL_SPEEDS_REAR").frame_id
    assert rx.feed(rear_id, front, 0.0) == Reason.DATA_ID  # front frame replayed on rear id
    assert rx.feed(front_id, front[:5], 0.0) == Reason.LENGTH
    assert rx.feed(front_id, front + b"\x00", 0.0) == Reason.LENGTH
    assert rx.feed(0x123, front, 0.0) == Reason.UNKNOWN
    assert rx.feed(front_id, front, 0.0) is None
    # A well-sealed out-of-range value (GNSS accuracy 0): range, and the counter sequence holds.
    gnss = codec.database.get_message_by_name("GNSS_SPEED")
    raw = bytearray(
        gnss.encode(
            {
                "CRC": 0,
                "COUNTER": 0,
                "GNSS_SPEED": 1000,
                "GNSS_SPEED_ACCURACY": 0,
                "GNSS_FIX_QUALITY": 2,
            },
            scaling=False,
            strict=False,
        )
    )
    raw[0] = e2e_crc(raw[1:], codec.spec("GNSS_SPEED").data_id)
    gnss_id = codec.spec("GNSS_SPEED").frame_id
    assert sender.send(rx, "GNSS_SPEED", 0.0, counter=15) is None
    assert rx.feed(gnss_id, bytes(raw), 0.0) == Reason.RANGE
    assert sender.send(rx, "GNSS_SPEED", 0.0, counter=1) is None  # in sequence after counter 0
    counts = rx.counters()
    assert counts.per_message["WHEEL_SPEEDS_REAR"][Reason.DATA_ID] == 1
    assert counts.per_message["WHEEL_SPEEDS_FRONT"][Reason.LENGTH] == 2
    assert counts.per_message["GNSS_SPEED"][Reason.RANGE] == 1
    assert counts.totals[Reason.UNKNOWN] == 1
    assert all(m.get(Reason.UNKNOWN, 0) == 0 for m in counts.per_message.values())
    assert counts.totals["ok"] == 3


@pytest.mark.parametrize("stale_periods", [10.0, 3.0, 25.0])
@pytest.mark.parametrize(
    ("message", "period_s"), [("WHEEL_SPEEDS_FRONT", 0.01), ("GNSS_SPEED", 0.1)]
)
def test_stale_at_the_configured_threshold(
    codec: Codec, stale_periods: float, message: str, period_s: float
) -> None:
    rx = Receiver(codec, ValidityConfig(stale_periods=stale_periods))
    sender = Sender(codec)
    t0 = 100.0
    for k in range(3):
        assert sender.send(rx, message, t0 + k * period_s) is None
    last = t0 + 2 * period_s
    limit = stale_periods * period_s
    assert rx.evaluate(last + limit - EPS).messages[message].valid
    assert rx.counters().totals[Reason.STALE] == 0
    snap = rx.evaluate(last + limit + EPS)
    assert not snap.messages[message].valid
    assert not snap.messages[message].fresh
    assert rx.counters().per_message[message][Reason.STALE] == 1
    rx.evaluate(last + 10 * limit)
    assert rx.counters().per_message[message][Reason.STALE] == 1  # once per episode
    # Recovery: the first frame after a timeout resynchronises (any counter) and the
    # debounce starts again.
    t = last + 20 * limit
    assert sender.send(rx, message, t, counter=9) is None
    assert not rx.evaluate(t).messages[message].valid
    for k in (1, 2):
        assert sender.send(rx, message, t + k * period_s) is None
    assert rx.evaluate(t + 2 * period_s).messages[message].valid
    assert rx.counters().per_message[message][Reason.STALE] == 1


def test_staleness_noticed_on_frame_arrival_without_evaluation(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    for k in range(3):
        sender.send(rx, "CRUISE_COMMAND", k * 0.05)
    # 2 s of silence on this message, no evaluate in between; then an arbitrary counter.
    assert sender.send(rx, "CRUISE_COMMAND", 2.1, counter=7) is None
    assert rx.counters().per_message["CRUISE_COMMAND"][Reason.STALE] == 1
    assert not rx.evaluate(2.1).cruise.valid


def test_bad_frames_do_not_keep_a_message_fresh(codec: Codec) -> None:
    rx = Receiver(codec, ValidityConfig(invalid_after=1000))
    sender = Sender(codec)
    for k in range(3):
        sender.send(rx, "WHEEL_SPEEDS_FRONT", k * 0.01)
    t = 0.02
    while t < 0.3:
        t += 0.01
        frame_id, data = sender.frame("WHEEL_SPEEDS_FRONT")
        rx.feed(frame_id, data[:4], t)
    snap = rx.evaluate(t)
    assert not snap.speeds["FL"].valid
    assert snap.speeds["FL"].received_s == pytest.approx(0.02)
    assert not snap.bus_silent  # the bus itself is busy


@pytest.mark.parametrize("silence_s", [0.1, 0.025, 1.0])
def test_bus_silence_at_the_configured_threshold(codec: Codec, silence_s: float) -> None:
    rx = Receiver(codec, ValidityConfig(bus_silence_s=silence_s))
    rx.feed(0x7FF, b"\x00", 5.0)  # any frame, even an unknown one, means the bus is alive
    assert not rx.evaluate(5.0 + silence_s - EPS).bus_silent
    assert rx.evaluate(5.0 + silence_s + EPS).bus_silent
    assert rx.evaluate(5.0 + 3 * silence_s).bus_silent
    assert rx.counters().totals["bus_silent"] == 1
    Sender(codec).send(rx, "WHEEL_SPEEDS_FRONT", 6.0 + 3 * silence_s)
    assert not rx.evaluate(6.0 + 3 * silence_s).bus_silent
    assert rx.evaluate(7.0 + 6 * silence_s).bus_silent
    assert rx.counters().totals["bus_silent"] == 2


def test_gnss_without_fix_is_not_a_valid_speed(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    for k in range(3):
        sender.send(rx, "GNSS_SPEED", k * 0.1, {"GNSS_SPEED": 30.0, "GNSS_FIX_QUALITY": 2})
    assert rx.evaluate(0.2).speeds["GNSS"].valid
    assert sender.send(rx, "GNSS_SPEED", 0.3, {"GNSS_SPEED": 0.0, "GNSS_FIX_QUALITY": 0}) is None
    snap = rx.evaluate(0.3)
    assert snap.messages["GNSS_SPEED"].valid  # the frame itself is fine ...
    gnss = snap.speeds["GNSS"]
    assert not gnss.valid  # ... but it carries no speed
    assert gnss.speed_mps == pytest.approx(30.0)  # the latest speed *with* a fix
    assert gnss.received_s == pytest.approx(0.2)
    assert gnss.fix_quality == 2
    assert rx.counters().per_message["GNSS_SPEED"]["no_fix"] == 1
    assert sender.send(rx, "GNSS_SPEED", 0.4, {"GNSS_SPEED": 31.0, "GNSS_FIX_QUALITY": 1}) is None
    assert rx.evaluate(0.4).speeds["GNSS"].valid
    assert rx.evaluate(0.4).speeds["GNSS"].speed_mps == pytest.approx(31.0)


def test_min_gnss_fix_is_configurable(codec: Codec) -> None:
    rx = Receiver(codec, ValidityConfig(min_gnss_fix=2))
    sender = Sender(codec)
    for k in range(3):
        sender.send(rx, "GNSS_SPEED", k * 0.1, {"GNSS_FIX_QUALITY": 1})
    assert not rx.evaluate(0.2).speeds["GNSS"].valid
    sender.send(rx, "GNSS_SPEED", 0.3, {"GNSS_FIX_QUALITY": 3})
    assert rx.evaluate(0.3).speeds["GNSS"].valid


def test_one_message_down_takes_its_two_wheels_only(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    t = _all_inputs(sender, rx, 0.0)
    for _ in range(12):  # everything but the rear wheels keeps coming
        t += 0.01
        for message in DEFAULT_SIGNALS:
            if message != "WHEEL_SPEEDS_REAR":
                sender.send(rx, message, t)
    snap = rx.evaluate(t)
    assert [snap.speeds[s].valid for s in SPEED_SENSORS] == [True, True, False, False, True]
    assert snap.n_valid_speeds == 3
    assert not snap.can_valid
    assert snap.cruise.valid and snap.powertrain.valid


def test_a_well_formed_false_value_passes_by_design(codec: Codec) -> None:
    rx = Receiver(codec)
    sender = Sender(codec)
    for k in range(3):
        sender.send(rx, "WHEEL_SPEEDS_FRONT", k * 0.01, {"SPEED_FL": 20.0 + 40.0 * k})
    snap = rx.evaluate(0.02)
    assert snap.speeds["FL"].valid
    assert snap.speeds["FL"].speed_mps == pytest.approx(100.0)


def test_can_message_convenience_and_reset(codec: Codec) -> None:
    import can

    rx = Receiver(codec)
    msg = codec.encode_message("POWERTRAIN_STATUS", {"APPLIED_TORQUE": 5.0}, 0, timestamp_s=3.0)
    assert rx.feed_message(msg) is None
    assert rx.evaluate(3.0).powertrain.received_s == 3.0
    ext = can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=True)
    assert rx.feed_message(ext) == Reason.UNKNOWN
    rx.reset()
    assert rx.counters().totals["ok"] == 0
    assert rx.evaluate(3.0).powertrain.value is None


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"stale_periods": 0.0}, "stale_periods"),
        ({"stale_periods": float("nan")}, "stale_periods"),
        ({"invalid_after": 0}, "invalid_after"),
        ({"valid_after": 1.5}, "valid_after"),
        ({"bus_silence_s": -1.0}, "bus_silence_s"),
        ({"min_gnss_fix": 0}, "min_gnss_fix"),
    ],
)
def test_config_errors_name_the_field(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        ValidityConfig(**kwargs)  # type: ignore[arg-type]
