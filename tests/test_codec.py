"""Codec: DBC catalogue, E2E bytes, strict ranges, every rejection reason."""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rpic_can.codec import (
    Codec,
    EncodeError,
    FrameRejected,
    Reason,
    default_dbc_path,
    e2e_crc,
)
from rpic_can.crc import crc8_h2f

REPO_DBC = Path(__file__).resolve().parents[1] / "dbc" / "rpic_can.dbc"

EXPECTED = {
    # name: (id, period_s, payload signals)
    "WHEEL_SPEEDS_FRONT": (0x0A0, 0.01, {"SPEED_FL", "SPEED_FR"}),
    "WHEEL_SPEEDS_REAR": (0x0A1, 0.01, {"SPEED_RL", "SPEED_RR"}),
    "YAW_RATE": (0x0A2, 0.01, {"YAW_RATE"}),
    "GNSS_SPEED": (0x0B0, 0.1, {"GNSS_SPEED", "GNSS_SPEED_ACCURACY", "GNSS_FIX_QUALITY"}),
    "CRUISE_COMMAND": (
        0x0C0,
        0.05,
        {"SET_SPEED", "ENGAGE", "CANCEL", "RESUME", "BRAKE_PRESSED", "ACCEL_PRESSED"},
    ),
    "POWERTRAIN_STATUS": (0x0D0, 0.01, {"APPLIED_TORQUE"}),
    "TORQUE_REQUEST": (0x100, 0.01, {"TORQUE_REQUEST", "REQUEST_ACTIVE"}),
    "RPIC_STATUS": (
        0x300,
        0.1,
        {"STATE", "TRUSTED_MASK", "AUTH_ALERT", "ALPHA", "FAULT_CODE", "OVERRUNS"},
    ),
}


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def _signal(codec: Codec, message: str, name: str) -> object:
    return codec.database.get_message_by_name(message).get_signal_by_name(name)


def _midpoints(codec: Codec, message: str) -> dict[str, float]:
    """A valid value for every payload signal: the lower bound of each range."""
    values: dict[str, float] = {}
    for name in codec.spec(message).signals:
        signal = _signal(codec, message, name)
        values[name] = float(signal.minimum)  # type: ignore[attr-defined]
    return values


def _frame_with_raw(codec: Codec, message: str, raw: dict[str, int], data_id: int) -> bytes:
    """Pack raw values by cantools (no range check) and seal with a correct CRC."""
    db_message = codec.database.get_message_by_name(message)
    data = {s.name: 0 for s in db_message.signals}
    data.update(raw)
    payload = bytearray(db_message.encode(data, scaling=False, strict=False))
    payload[0] = e2e_crc(payload[1:], data_id)
    return bytes(payload)


def test_packaged_dbc_is_the_repository_dbc() -> None:
    packaged = default_dbc_path()
    assert packaged.is_file()
    assert packaged.read_bytes() == REPO_DBC.read_bytes()


def test_catalogue_matches_the_documented_layout(codec: Codec) -> None:
    specs = {s.name: s for s in codec.specs}
    assert set(specs) == set(EXPECTED)
    for name, (frame_id, period_s, signals) in EXPECTED.items():
        spec = specs[name]
        assert spec.frame_id == frame_id
        assert spec.frame_id < 0x800
        assert spec.length == 8
        assert spec.period_s == pytest.approx(period_s)
        assert set(spec.signals) == signals
        assert codec.spec(frame_id) is spec
    assert len({s.data_id for s in codec.specs}) == len(EXPECTED)


def test_every_signal_has_units_and_ranges_in_the_dbc(codec: Codec) -> None:
    for spec in codec.specs:
        for name in spec.signals:
            signal = _signal(codec, spec.name, name)
            assert signal.minimum is not None, (spec.name, name)  # type: ignore[attr-defined]
            assert signal.maximum is not None, (spec.name, name)  # type: ignore[attr-defined]
    assert _signal(codec, "WHEEL_SPEEDS_FRONT", "SPEED_FL").unit == "m/s"  # type: ignore[attr-defined]
    assert _signal(codec, "POWERTRAIN_STATUS", "APPLIED_TORQUE").unit == "Nm"  # type: ignore[attr-defined]


def _sweep_values(signal: object) -> list[float]:
    scale = float(signal.scale)  # type: ignore[attr-defined]
    offset = float(signal.offset)  # type: ignore[attr-defined]
    raw_lo = math.ceil((float(signal.minimum) - offset) / scale - 1e-6)  # type: ignore[attr-defined]
    raw_hi = math.floor((float(signal.maximum) - offset) / scale + 1e-6)  # type: ignore[attr-defined]
    step = max(1, (raw_hi - raw_lo) // 1500)
    raws = sorted({*range(raw_lo, raw_hi + 1, step), raw_hi})
    return [raw * scale + offset for raw in raws]


@pytest.mark.parametrize("message", sorted(EXPECTED))
def test_round_trip_over_the_full_range_of_every_signal(codec: Codec, message: str) -> None:
    spec = codec.spec(message)
    base = _midpoints(codec, message)
    for name in spec.signals:
        signal = _signal(codec, message, name)
        scale = float(signal.scale)  # type: ignore[attr-defined]
        for counter, value in enumerate(_sweep_values(signal)):
            signals = dict(base, **{name: value})
            data = codec.encode(message, signals, counter % 16)
            assert len(data) == spec.length
            frame = codec.decode(spec.frame_id, data)
            assert frame.name == message
            assert frame.counter == counter % 16
            assert frame.signals[name] == pytest.approx(value, abs=scale * 1e-6)
            for other, other_value in base.items():
                if other != name:
                    assert frame.signals[other] == pytest.approx(other_value, abs=1e-9)


@pytest.mark.parametrize("message", sorted(EXPECTED))
def test_values_just_outside_the_range_are_refused_not_clamped(codec: Codec, message: str) -> None:
    base = _midpoints(codec, message)
    for name in codec.spec(message).signals:
        signal = _signal(codec, message, name)
        scale = float(signal.scale)  # type: ignore[attr-defined]
        for bad in (
            float(signal.minimum) - scale,  # type: ignore[attr-defined]
            float(signal.maximum) + scale,  # type: ignore[attr-defined]
        ):
            with pytest.raises(EncodeError) as info:
                codec.encode(message, dict(base, **{name: bad}), 0)
            assert message in str(info.value)
            assert name in str(info.value)


def test_non_finite_missing_unknown_and_reserved_signals_are_refused(codec: Codec) -> None:
    base = {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}
    with pytest.raises(EncodeError, match=r"TORQUE_REQUEST\.TORQUE_REQUEST.*not finite"):
        codec.encode("TORQUE_REQUEST", dict(base, TORQUE_REQUEST=math.nan), 0)
    with pytest.raises(EncodeError, match="not finite"):
        codec.encode("TORQUE_REQUEST", dict(base, TORQUE_REQUEST=math.inf), 0)
    with pytest.raises(EncodeError, match=r"missing signals \['REQUEST_ACTIVE'\]"):
        codec.encode("TORQUE_REQUEST", {"TORQUE_REQUEST": 1.0}, 0)
    with pytest.raises(EncodeError, match=r"unknown signals \['BOGUS'\]"):
        codec.encode("TORQUE_REQUEST", dict(base, BOGUS=1), 0)
    with pytest.raises(EncodeError, match="set by the codec"):
        codec.encode("TORQUE_REQUEST", dict(base, CRC=3), 0)
    with pytest.raises(KeyError, match="NOPE"):
        codec.encode("NOPE", base, 0)


@pytest.mark.parametrize("counter", [-1, 16, 1.0, True])
def test_counter_outside_four_bits_is_refused(codec: Codec, counter: object) -> None:
    with pytest.raises(ValueError, match="counter"):
        codec.encode("TORQUE_REQUEST", {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}, counter)  # type: ignore[arg-type]


def test_e2e_layout_crc_in_byte_0_counter_in_low_nibble_of_byte_1(codec: Codec) -> None:
    spec = codec.spec("POWERTRAIN_STATUS")
    data = codec.encode("POWERTRAIN_STATUS", {"APPLIED_TORQUE": -1.5}, 11)
    assert data[1] & 0x0F == 11
    assert data[0] == crc8_h2f(data[1:] + bytes([spec.data_id]))
    assert int.from_bytes(data[2:4], "little", signed=True) == -3  # 0.5 N·m resolution


def test_enum_names_and_bools_encode(codec: Codec) -> None:
    data = codec.encode(
        "RPIC_STATUS",
        {
            "STATE": "ENGAGED",
            "TRUSTED_MASK": 0b10111,
            "AUTH_ALERT": True,
            "ALPHA": 0.25,
            "FAULT_CODE": 0,
            "OVERRUNS": 7,
        },
        3,
    )
    frame = codec.decode(0x300, data)
    assert frame.signals["STATE"] == 2
    assert frame.signals["TRUSTED_MASK"] == 0b10111
    assert frame.signals["AUTH_ALERT"] == 1
    assert frame.signals["ALPHA"] == pytest.approx(0.25)
    data = codec.encode(
        "CRUISE_COMMAND",
        {
            "SET_SPEED": 27.78,
            "ENGAGE": True,
            "CANCEL": False,
            "RESUME": False,
            "BRAKE_PRESSED": True,
            "ACCEL_PRESSED": False,
        },
        0,
    )
    frame = codec.decode(0x0C0, data)
    assert frame.signals["ENGAGE"] == 1
    assert frame.signals["BRAKE_PRESSED"] == 1
    assert frame.signals["CANCEL"] == 0
    assert codec.choices("GNSS_SPEED", "GNSS_FIX_QUALITY")[0] == "NO_FIX"


@settings(max_examples=200, deadline=None)
@given(
    speed=st.floats(0.0, 150.0),
    accuracy=st.floats(0.001, 65.535),
    fix=st.integers(0, 5),
    counter=st.integers(0, 15),
)
def test_gnss_round_trip_property(
    codec: Codec, speed: float, accuracy: float, fix: int, counter: int
) -> None:
    signals = {"GNSS_SPEED": speed, "GNSS_SPEED_ACCURACY": accuracy, "GNSS_FIX_QUALITY": fix}
    frame = codec.decode(0x0B0, codec.encode("GNSS_SPEED", signals, counter))
    assert frame.signals["GNSS_SPEED"] == pytest.approx(speed, abs=0.005 + 1e-9)
    assert frame.signals["GNSS_SPEED_ACCURACY"] == pytest.approx(accuracy, abs=0.0005 + 1e-9)
    assert frame.signals["GNSS_FIX_QUALITY"] == fix
    assert frame.counter == counter


def _reason(codec: Codec, frame_id: int, data: bytes) -> Reason:
    with pytest.raises(FrameRejected) as info:
        codec.decode(frame_id, data)
    assert info.value.arbitration_id == frame_id
    return info.value.reason


@pytest.mark.parametrize("message", sorted(EXPECTED))
def test_every_corrupted_byte_is_rejected(codec: Codec, message: str) -> None:
    spec = codec.spec(message)
    other_ids = {s.data_id for s in codec.specs} - {spec.data_id}
    good = codec.encode(message, _midpoints(codec, message), 5)
    reasons: dict[Reason, int] = {}
    for position in range(spec.length):
        for mask in range(1, 256):
            bad = bytearray(good)
            bad[position] ^= mask
            reason = _reason(codec, spec.frame_id, bytes(bad))
            # Oracle: the corrupted frame is by chance sealed for another catalogue message.
            forged = any(e2e_crc(bad[1:], other) == bad[0] for other in other_ids)
            assert reason == (Reason.DATA_ID if forged else Reason.CRC)
            reasons[reason] = reasons.get(reason, 0) + 1
    # A random corruption lands on one of the 6 other data ids with probability 6/256.
    assert reasons[Reason.CRC] > 0.95 * spec.length * 255


def test_wrong_data_id_is_counted_as_data_id(codec: Codec) -> None:
    front = codec.spec("WHEEL_SPEEDS_FRONT")
    rear = codec.spec("WHEEL_SPEEDS_REAR")
    front_frame = codec.encode("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 10.0, "SPEED_FR": 10.0}, 1)
    # A front frame replayed on the rear id: same layout, CRC sealed with the front data id.
    assert _reason(codec, rear.frame_id, front_frame) == Reason.DATA_ID
    # A frame sealed with another message's data id on its own id.
    resealed = bytearray(front_frame)
    resealed[0] = e2e_crc(resealed[1:], codec.spec("CRUISE_COMMAND").data_id)
    assert _reason(codec, front.frame_id, bytes(resealed)) == Reason.DATA_ID
    # A data id no catalogue message uses cannot be told from corruption.
    resealed[0] = e2e_crc(resealed[1:], 0x00)
    assert _reason(codec, front.frame_id, bytes(resealed)) == Reason.CRC


@pytest.mark.parametrize("message", sorted(EXPECTED))
def test_truncated_and_padded_frames_are_rejected_as_length(codec: Codec, message: str) -> None:
    spec = codec.spec(message)
    good = codec.encode(message, _midpoints(codec, message), 0)
    for length in range(spec.length):
        assert _reason(codec, spec.frame_id, good[:length]) == Reason.LENGTH
    assert _reason(codec, spec.frame_id, good + b"\x00") == Reason.LENGTH


@pytest.mark.parametrize("frame_id", [0x000, 0x0A3, 0x101, 0x7FF, 0x1FFFFFFF])
def test_unknown_ids_are_rejected_as_unknown(codec: Codec, frame_id: int) -> None:
    with pytest.raises(FrameRejected) as info:
        codec.decode(frame_id, bytes(8))
    assert info.value.reason == Reason.UNKNOWN
    assert info.value.message_name is None


@pytest.mark.parametrize(
    ("message", "raw"),
    [
        ("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 15001}),
        ("WHEEL_SPEEDS_REAR", {"SPEED_RR": 0xFFFF}),
        ("GNSS_SPEED", {"GNSS_SPEED_ACCURACY": 0}),  # accuracy must be > 0
        ("GNSS_SPEED", {"GNSS_FIX_QUALITY": 6}),
        ("CRUISE_COMMAND", {"SET_SPEED": 7001}),
        ("POWERTRAIN_STATUS", {"APPLIED_TORQUE": -10001}),
        ("TORQUE_REQUEST", {"TORQUE_REQUEST": 10001}),
        ("RPIC_STATUS", {"STATE": 5}),
        ("RPIC_STATUS", {"FAULT_CODE": 10}),
        ("RPIC_STATUS", {"ALPHA": 10001}),
    ],
)
def test_well_sealed_out_of_range_values_are_rejected_as_range(
    codec: Codec, message: str, raw: dict[str, int]
) -> None:
    spec = codec.spec(message)
    base: dict[str, int] = {}
    if message == "GNSS_SPEED":
        base["GNSS_SPEED_ACCURACY"] = 1
    data = _frame_with_raw(codec, message, dict(base, **raw), spec.data_id)
    with pytest.raises(FrameRejected, match=next(iter(raw))) as info:
        codec.decode(spec.frame_id, data)
    assert info.value.reason == Reason.RANGE
    assert info.value.message_name == message


def test_can_message_convenience(codec: Codec) -> None:
    msg = codec.encode_message(
        "TORQUE_REQUEST", {"TORQUE_REQUEST": 120.5, "REQUEST_ACTIVE": 1}, 9, timestamp_s=1.5
    )
    assert msg.arbitration_id == 0x100
    assert not msg.is_extended_id
    assert msg.timestamp == 1.5
    frame = codec.decode_message(msg)
    assert frame.signals == {"TORQUE_REQUEST": 120.5, "REQUEST_ACTIVE": 1}
    extended = can.Message(arbitration_id=0x100, data=msg.data, is_extended_id=True)
    with pytest.raises(FrameRejected) as info:
        codec.decode_message(extended)
    assert info.value.reason == Reason.UNKNOWN
    remote = can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8)
    with pytest.raises(FrameRejected) as info:
        codec.decode_message(remote)
    assert info.value.reason == Reason.UNKNOWN


def test_a_dbc_without_e2e_layout_is_refused(tmp_path: Path) -> None:
    text = REPO_DBC.read_text()
    broken = tmp_path / "broken.dbc"
    broken.write_text(text.replace(' SG_ CRC : 0|8@1+ (1,0) [0|255] "" RPIC\n', "", 1))
    with pytest.raises(ValueError, match=r"WHEEL_SPEEDS_FRONT.*CRC"):
        Codec(broken)
    shared = tmp_path / "shared.dbc"
    shared.write_text(text.replace('BA_ "E2EDataId" BO_ 161 34;', 'BA_ "E2EDataId" BO_ 161 33;'))
    with pytest.raises(ValueError, match="share data id 33"):
        Codec(shared)


def _cantools_only(codec: Codec) -> Codec:
    """The same catalogue with every frame packed and unpacked by cantools (the reference)."""
    slow = Codec()
    slow._by_id = {i: dataclasses.replace(e, packed=False) for i, e in codec._by_id.items()}
    slow._by_name = {e.spec.name: e for e in slow._by_id.values()}
    return slow


@pytest.mark.parametrize("message", sorted(EXPECTED))
def test_the_codecs_own_packing_is_bit_for_bit_cantools(codec: Codec, message: str) -> None:
    """Encode and decode by integer shifts give exactly cantools' bytes and values, over random
    values in every signal's range, its edges and just outside it (then both refuse alike)."""
    assert all(e.packed for e in codec._by_id.values())  # the path under test is the one used
    slow = _cantools_only(codec)
    rng = random.Random(message)
    spec = codec.spec(message)
    lows_highs = {name: codec.signal_range(message, name) for name in spec.signals}
    for trial in range(400):
        values: dict[str, float | int] = {}
        for name, (low, high, step) in lows_highs.items():
            pick = rng.random()
            if trial < 2:
                values[name] = low if trial == 0 else high
            elif pick < 0.05:
                values[name] = low - step * rng.choice([0.4, 0.6, 3.0])
            elif pick < 0.1:
                values[name] = high + step * rng.choice([0.4, 0.6, 3.0])
            elif step == 1.0 and rng.random() < 0.5:
                values[name] = rng.randint(int(low), int(high))
            else:
                values[name] = rng.uniform(low, high)
        counter = rng.randrange(16)
        try:
            expected = slow.encode(message, values, counter)
        except EncodeError as error:
            with pytest.raises(EncodeError) as ours:
                codec.encode(message, values, counter)
            assert str(ours.value) == str(error)
            continue
        data = codec.encode(message, values, counter)
        assert data == expected, (values, data.hex(), expected.hex())
        assert codec.decode(spec.frame_id, data) == slow.decode(spec.frame_id, data)
    for _ in range(400):  # any sealed payload: values, or the same range rejection
        payload = bytearray(rng.randbytes(spec.length))
        payload[0] = e2e_crc(payload[1:], spec.data_id)
        try:
            reference = slow.decode(spec.frame_id, bytes(payload))
        except FrameRejected as error:
            with pytest.raises(FrameRejected) as ours:
                codec.decode(spec.frame_id, bytes(payload))
            assert (ours.value.reason, str(ours.value), ours.value.counter) == (
                error.reason,
                str(error),
                error.counter,
            )
            continue
        assert codec.decode(spec.frame_id, bytes(payload)) == reference
