"""Frame codec: the DBC catalogue, E2E protection (alive counter + CRC-8) and strict ranges.

Every frame of the catalogue (``dbc/rpic_can.dbc``) has the same end-to-end protection layout:

* byte 0 — signal ``CRC``: CRC-8 H2F (:mod:`rpic_can.crc`) over payload bytes ``1..length-1``
  followed by the message's one-byte data id (DBC message attribute ``E2EDataId``);
* bits 8..11 (low nibble of byte 1) — signal ``COUNTER``: a 4-bit alive counter.

:meth:`Codec.encode` sets both and refuses any value outside the signal's DBC range (no silent
clamp). :meth:`Codec.decode` checks length, CRC / data id and ranges and raises a
:class:`FrameRejected` whose :attr:`~FrameRejected.reason` says which check failed. Counter
sequencing is stateful and lives in :mod:`rpic_can.validity`.

Encoding and decoding go through ``cantools``; the codec adds only the E2E bytes and the range
checks. Decoded values come back in the DBC's units (m/s, N·m, ...): ``float`` for scaled signals,
``int`` for integer signals (flags, enums, counters).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from importlib.resources import as_file, files
from pathlib import Path
from typing import Any, Final

import can
import cantools

from rpic_can.crc import CRC8_H2F_INIT, CRC8_H2F_XOR_OUT, crc8_h2f_table

__all__ = [
    "AUTHENTICATION_REASONS",
    "COUNTER_MODULUS",
    "COUNTER_SIGNAL",
    "CRC_SIGNAL",
    "Codec",
    "DecodedFrame",
    "EncodeError",
    "FrameRejected",
    "MessageSpec",
    "Reason",
    "default_dbc_path",
    "e2e_crc",
]

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "COUNTER"
COUNTER_MODULUS = 16
_DATA_ID_ATTRIBUTE = "E2EDataId"
_E2E_SIGNALS = frozenset({CRC_SIGNAL, COUNTER_SIGNAL})

SignalValue = int | float | bool | str


class Reason(StrEnum):
    """Why a received frame was dropped or a message was found wanting (counter keys)."""

    UNKNOWN = "unknown"
    """Arbitration id not in the catalogue (or an extended, remote or error frame)."""
    LENGTH = "length"
    """Payload length differs from the message's DLC (truncated or padded frame)."""
    CRC = "crc"
    """CRC-8 does not match the payload and the message's data id."""
    DATA_ID = "data_id"
    """CRC matches the data id of a *different* catalogue message (frame on the wrong id)."""
    RANGE = "range"
    """CRC is good but a signal decodes outside its DBC range or enum."""
    COUNTER = "counter"
    """Alive counter repeated or jumped (set by :mod:`rpic_can.validity`)."""
    STALE = "stale"
    """No good frame for too long (set by :mod:`rpic_can.validity`)."""
    MAC = "mac"
    """Secured profile: the frame's authenticator does not verify (:mod:`rpic_can.secoc`)."""
    FRESHNESS = "freshness"
    """Secured profile: a genuine frame that is not newer (a replay), or one too far ahead."""
    LOCKOUT = "lockout"
    """Secured profile: dropped unverified while its id is locked out after failures."""
    BUDGET = "budget"
    """Secured profile: dropped unverified beyond the id's verification budget."""


AUTHENTICATION_REASONS: Final = frozenset(
    {Reason.MAC, Reason.FRESHNESS, Reason.LOCKOUT, Reason.BUDGET}
)
"""The reasons the secured receive path drops a frame for (before the codec sees it)."""


class FrameRejected(ValueError):
    """A received frame failed a codec check.

    Attributes:
        reason: which check failed.
        arbitration_id: the frame's id.
        message_name: the catalogue message for that id, or ``None`` if unknown.
        counter: the frame's alive counter when its CRC was good (``range`` rejections),
            else ``None``; the receiver keeps its counter sequence with it.
    """

    def __init__(
        self,
        reason: Reason,
        arbitration_id: int,
        message_name: str | None,
        detail: str,
        counter: int | None = None,
    ) -> None:
        where = message_name if message_name is not None else "unknown message"
        super().__init__(f"frame 0x{arbitration_id:03X} ({where}) rejected [{reason}]: {detail}")
        self.reason = reason
        self.arbitration_id = arbitration_id
        self.message_name = message_name
        self.counter = counter


class EncodeError(ValueError):
    """A value to encode is missing, unknown, non-finite or outside its DBC range."""


@dataclass(frozen=True)
class MessageSpec:
    """What the catalogue says about one message.

    Attributes:
        name: DBC message name, e.g. ``"WHEEL_SPEEDS_FRONT"``.
        frame_id: 11-bit arbitration id.
        length: payload length in bytes (DLC).
        period_s: nominal cycle time (``GenMsgCycleTime``) in seconds.
        data_id: E2E data id folded into the CRC (0..255).
        signals: names of the payload signals (without ``CRC`` and ``COUNTER``).
    """

    name: str
    frame_id: int
    length: int
    period_s: float
    data_id: int
    signals: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """A frame that passed the codec's checks.

    Attributes:
        name: message name.
        frame_id: arbitration id.
        counter: alive counter (0..15).
        signals: payload signal values in DBC units (``CRC``/``COUNTER`` excluded).
    """

    name: str
    frame_id: int
    counter: int
    signals: dict[str, int | float]


@dataclass(frozen=True)
class _RawSignal:
    name: str
    raw_min: int
    raw_max: int
    scale: float
    offset: float
    is_integer: bool
    choices: frozenset[int] | None
    start: int
    """First bit of a little-endian signal (cantools' numbering), or -1 for any other layout."""
    length: int
    signed: bool
    conversion: Any  # cantools' conversion of the signal (its own scaled-to-raw rule)
    minimum: float | None
    maximum: float | None
    """The DBC's physical range, widened by cantools' strict tolerance (1e-6 of the scale)."""


@dataclass(frozen=True)
class _Entry:
    spec: MessageSpec
    message: Any  # cantools.database.can.Message (untyped library)
    signals: tuple[_RawSignal, ...]
    packed: bool
    """Every signal is a little-endian integer field: frames are packed and unpacked here with
    integer shifts, bit for bit what cantools' bitstruct path gives (tests/test_codec.py checks
    it on random payloads), at a fraction of its cost on the loop's every frame."""


def default_dbc_path() -> Path:
    """Path of the packaged DBC (``rpic_can/data/rpic_can.dbc``, a copy of ``dbc/rpic_can.dbc``)."""
    resource = files("rpic_can").joinpath("data", "rpic_can.dbc")
    with as_file(resource) as path:
        return Path(path)


def e2e_crc(payload_after_crc: bytes | bytearray | memoryview, data_id: int) -> int:
    """CRC-8 H2F over ``payload_after_crc`` (bytes 1.. of a frame) followed by ``data_id``."""
    if not 0 <= data_id <= 0xFF:
        raise ValueError(f"data_id: {data_id} is not a byte (0..255)")
    table = crc8_h2f_table()
    crc = CRC8_H2F_INIT
    for byte in bytes(payload_after_crc):
        crc = table[crc ^ byte]
    crc = table[crc ^ data_id]
    return crc ^ CRC8_H2F_XOR_OUT


def _raw_bounds(signal: Any, message_name: str) -> tuple[int, int]:
    length = int(signal.length)
    lo, hi = (
        (-(1 << (length - 1)), (1 << (length - 1)) - 1)
        if signal.is_signed
        else (
            0,
            (1 << length) - 1,
        )
    )
    scale = float(signal.scale)
    offset = float(signal.offset)
    if scale <= 0:
        raise ValueError(
            f"dbc: signal {signal.name!r} of {message_name!r} has scale {scale}; expected > 0"
        )
    if signal.minimum is not None:
        lo = max(lo, math.ceil((float(signal.minimum) - offset) / scale - 1e-6))
    if signal.maximum is not None:
        hi = min(hi, math.floor((float(signal.maximum) - offset) / scale + 1e-6))
    if lo > hi:
        raise ValueError(f"dbc: signal {signal.name!r} of {message_name!r} has an empty range")
    return lo, hi


def _packable(signal: Any) -> bool:
    """Whether the codec's integer packing covers ``signal`` (else cantools packs the message)."""
    return bool(
        signal.byte_order == "little_endian"
        and not signal.is_float
        and not signal.is_multiplexer
        and signal.multiplexer_ids is None
    )


def _pack(entry: _Entry, data: Mapping[str, SignalValue], counter: int) -> bytes | None:
    """The payload (CRC byte 0) of a packed message, or None where cantools must decide: a
    choice name, a value outside the DBC's range or a raw value outside its field (cantools
    then encodes it, or raises its own error, exactly as without this path)."""
    word = counter << 8
    for signal in entry.signals:
        value = data[signal.name]
        if isinstance(value, str):
            return None
        raw = signal.conversion.numeric_scaled_to_raw(value)
        in_table = signal.conversion.choices and raw in signal.conversion.choices
        if not in_table and (
            (signal.minimum is not None and value < signal.minimum)
            or (signal.maximum is not None and value > signal.maximum)
        ):
            return None
        if not isinstance(raw, int):
            return None
        half = 1 << (signal.length - 1)
        if signal.signed:
            if not -half <= raw < half:
                return None
            raw &= (1 << signal.length) - 1
        elif not 0 <= raw < 2 * half:
            return None
        word |= raw << signal.start
    return word.to_bytes(entry.spec.length, "little")


def _check_e2e_layout(message: Any) -> None:
    by_name = {s.name: s for s in message.signals}
    crc = by_name.get(CRC_SIGNAL)
    counter = by_name.get(COUNTER_SIGNAL)
    if crc is None or crc.start != 0 or crc.length != 8 or crc.byte_order != "little_endian":
        raise ValueError(f"dbc: message {message.name!r} needs signal CRC at bits 0..7")
    if (
        counter is None
        or counter.start != 8
        or counter.length != 4
        or counter.byte_order != "little_endian"
    ):
        raise ValueError(f"dbc: message {message.name!r} needs signal COUNTER at bits 8..11")
    if message.is_extended_frame:
        raise ValueError(f"dbc: message {message.name!r} must use an 11-bit id")
    if not message.cycle_time:
        raise ValueError(f"dbc: message {message.name!r} has no GenMsgCycleTime")


class Codec:
    """Encode and decode the catalogue's frames with E2E protection and strict ranges.

    Args:
        dbc_path: the DBC to load; defaults to the packaged ``rpic_can.dbc``.

    Raises:
        ValueError: if the DBC breaks the catalogue's rules (E2E layout, 11-bit ids, a cycle
            time and a unique ``E2EDataId`` on every message).
    """

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        database: Any = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        self._db = database
        by_id: dict[int, _Entry] = {}
        by_name: dict[str, _Entry] = {}
        seen_data_ids: dict[int, str] = {}
        for message in database.messages:
            _check_e2e_layout(message)
            attributes = message.dbc.attributes if message.dbc is not None else {}
            if _DATA_ID_ATTRIBUTE not in attributes:
                raise ValueError(f"dbc: message {message.name!r} has no {_DATA_ID_ATTRIBUTE}")
            data_id = int(attributes[_DATA_ID_ATTRIBUTE].value)
            if not 0 <= data_id <= 0xFF:
                raise ValueError(f"dbc: message {message.name!r} has data id {data_id} > 255")
            if data_id in seen_data_ids:
                raise ValueError(
                    f"dbc: messages {seen_data_ids[data_id]!r} and {message.name!r} share "
                    f"data id {data_id}"
                )
            seen_data_ids[data_id] = message.name
            raw_signals = []
            for signal in message.signals:
                if signal.name in _E2E_SIGNALS:
                    continue
                raw_min, raw_max = _raw_bounds(signal, message.name)
                scale = float(signal.scale)
                offset = float(signal.offset)
                tolerance = abs(float(signal.conversion.scale)) * 1e-6
                raw_signals.append(
                    _RawSignal(
                        name=signal.name,
                        raw_min=raw_min,
                        raw_max=raw_max,
                        scale=scale,
                        offset=offset,
                        is_integer=scale == 1.0 and offset == 0.0,
                        choices=frozenset(int(k) for k in signal.choices)
                        if signal.choices
                        else None,
                        start=int(signal.start) if _packable(signal) else -1,
                        length=int(signal.length),
                        signed=bool(signal.is_signed),
                        conversion=signal.conversion,
                        minimum=None
                        if signal.minimum is None
                        else float(signal.minimum) - tolerance,
                        maximum=None
                        if signal.maximum is None
                        else float(signal.maximum) + tolerance,
                    )
                )
            spec = MessageSpec(
                name=message.name,
                frame_id=int(message.frame_id),
                length=int(message.length),
                period_s=float(message.cycle_time) / 1000.0,
                data_id=data_id,
                signals=tuple(s.name for s in raw_signals),
            )
            entry = _Entry(
                spec=spec,
                message=message,
                signals=tuple(raw_signals),
                packed=all(r.start >= 0 for r in raw_signals),
            )
            by_id[spec.frame_id] = entry
            by_name[spec.name] = entry
        self._by_id = by_id
        self._by_name = by_name
        self._data_ids = {e.spec.data_id: e.spec.name for e in by_id.values()}
        self._table = crc8_h2f_table()

    @property
    def database(self) -> Any:
        """The underlying ``cantools`` database (read it, do not modify it)."""
        return self._db

    @property
    def specs(self) -> tuple[MessageSpec, ...]:
        """All messages of the catalogue, ordered by arbitration id."""
        return tuple(self._by_id[i].spec for i in sorted(self._by_id))

    def spec(self, message: str | int) -> MessageSpec:
        """The :class:`MessageSpec` of a message given by name or arbitration id.

        Raises:
            KeyError: if the catalogue has no such message.
        """
        entry = self._by_name.get(message) if isinstance(message, str) else None
        if isinstance(message, int):
            entry = self._by_id.get(message)
        if entry is None:
            raise KeyError(f"message: {message!r} is not in the catalogue")
        return entry.spec

    def signal_range(self, message_name: str, signal_name: str) -> tuple[float, float, float]:
        """``(lowest, highest, resolution)`` a payload signal can carry, in its unit.

        Raises:
            KeyError: if the message or the signal is not in the catalogue.
        """
        for signal in self._entry(message_name).signals:
            if signal.name == signal_name:
                return (
                    signal.raw_min * signal.scale + signal.offset,
                    signal.raw_max * signal.scale + signal.offset,
                    signal.scale,
                )
        raise KeyError(f"signal_name: {message_name!r} has no payload signal {signal_name!r}")

    def choices(self, message_name: str, signal_name: str) -> dict[int, str]:
        """The enum of a signal (raw value → name); empty for non-enum signals."""
        message = self._entry(message_name).message
        signal = message.get_signal_by_name(signal_name)
        return {int(k): str(v) for k, v in (signal.choices or {}).items()}

    def _entry(self, message_name: str) -> _Entry:
        entry = self._by_name.get(message_name)
        if entry is None:
            raise KeyError(f"message_name: {message_name!r} is not in the catalogue")
        return entry

    # ------------------------------------------------------------------ encode
    def encode(self, message_name: str, signals: Mapping[str, SignalValue], counter: int) -> bytes:
        """Encode one frame's payload with its alive counter and CRC.

        Args:
            message_name: catalogue message, e.g. ``"TORQUE_REQUEST"``.
            signals: every payload signal of the message in DBC units (``CRC`` and
                ``COUNTER`` are set here and must not be given). Enum signals take the raw
                int or the enum name.
            counter: alive counter, 0..15.

        Raises:
            KeyError: unknown message.
            EncodeError: a missing, unknown, non-finite or out-of-range signal; the message
                names the message and the signal.
            ValueError: ``counter`` outside 0..15.
        """
        entry = self._entry(message_name)
        if isinstance(counter, bool) or not isinstance(counter, int):
            raise ValueError(f"counter: expected an int in 0..15, got {counter!r}")
        if not 0 <= counter < COUNTER_MODULUS:
            raise ValueError(f"counter: {counter} is outside 0..15")
        given = set(signals)
        reserved = given & _E2E_SIGNALS
        if reserved:
            raise EncodeError(
                f"{message_name}: signals {sorted(reserved)} are set by the codec, not the caller"
            )
        missing = [s for s in entry.spec.signals if s not in given]
        if missing:
            raise EncodeError(f"{message_name}: missing signals {missing}")
        unknown = sorted(given - set(entry.spec.signals))
        if unknown:
            raise EncodeError(f"{message_name}: unknown signals {unknown}")
        data: dict[str, SignalValue] = {CRC_SIGNAL: 0, COUNTER_SIGNAL: counter}
        for name in entry.spec.signals:
            value = signals[name]
            if isinstance(value, float) and not math.isfinite(value):
                raise EncodeError(f"{message_name}.{name}: value {value} is not finite")
            if not isinstance(value, int | float | str):
                raise EncodeError(
                    f"{message_name}.{name}: expected a number, got {type(value).__name__}"
                )
            data[name] = int(value) if isinstance(value, bool) else value
        packed = _pack(entry, data, counter) if entry.packed else None
        payload = bytearray(packed) if packed is not None else self._cantools_encode(entry, data)
        table = self._table
        crc = CRC8_H2F_INIT
        for byte in payload[1:]:
            crc = table[crc ^ byte]
        payload[0] = table[crc ^ entry.spec.data_id] ^ CRC8_H2F_XOR_OUT  # e2e_crc, inline
        return bytes(payload)

    @staticmethod
    def _cantools_encode(entry: _Entry, data: Mapping[str, SignalValue]) -> bytearray:
        message_name = entry.spec.name
        try:
            return bytearray(entry.message.encode(data, scaling=True, strict=True))
        except (cantools.database.EncodeError, KeyError, ValueError, TypeError) as error:
            raise EncodeError(f"{message_name}: cannot encode: {error}") from error

    def encode_message(
        self,
        message_name: str,
        signals: Mapping[str, SignalValue],
        counter: int,
        timestamp_s: float = 0.0,
    ) -> can.Message:
        """:meth:`encode` wrapped in a classic 11-bit ``can.Message``."""
        entry = self._entry(message_name)
        return can.Message(
            arbitration_id=entry.spec.frame_id,
            data=self.encode(message_name, signals, counter),
            is_extended_id=False,
            is_fd=False,
            timestamp=timestamp_s,
        )

    # ------------------------------------------------------------------ decode
    def decode(self, arbitration_id: int, data: bytes | bytearray | memoryview) -> DecodedFrame:
        """Check and decode one received frame.

        Checks, in order: known id (``unknown``), exact length (``length``), CRC with the
        message's data id (``crc``, or ``data_id`` when the CRC instead matches the data id of
        another catalogue message), signal ranges and enums (``range``).

        Raises:
            FrameRejected: with the reason of the first failed check.
        """
        entry = self._by_id.get(arbitration_id)
        if entry is None:
            raise FrameRejected(Reason.UNKNOWN, arbitration_id, None, "id not in the catalogue")
        spec = entry.spec
        payload = data if type(data) is bytes else bytes(data)
        if len(payload) != spec.length:
            raise FrameRejected(
                Reason.LENGTH,
                arbitration_id,
                spec.name,
                f"{len(payload)} bytes, expected {spec.length}",
            )
        table = self._table
        crc = CRC8_H2F_INIT
        for byte in payload[1:]:
            crc = table[crc ^ byte]
        if table[crc ^ spec.data_id] ^ CRC8_H2F_XOR_OUT != payload[0]:
            for other_id, other_name in self._data_ids.items():
                if other_id != spec.data_id and (
                    table[crc ^ other_id] ^ CRC8_H2F_XOR_OUT == payload[0]
                ):
                    raise FrameRejected(
                        Reason.DATA_ID,
                        arbitration_id,
                        spec.name,
                        f"CRC matches data id {other_id} of {other_name}, expected {spec.data_id}",
                    )
            raise FrameRejected(
                Reason.CRC, arbitration_id, spec.name, f"CRC 0x{payload[0]:02X} does not match"
            )
        raws: list[int] = []
        if entry.packed:
            word = int.from_bytes(payload, "little")
            counter = (word >> 8) & 0xF
            for signal in entry.signals:
                value = (word >> signal.start) & ((1 << signal.length) - 1)
                if signal.signed and value >> (signal.length - 1):
                    value -= 1 << signal.length
                raws.append(value)
        else:
            raw = entry.message.decode(payload, decode_choices=False, scaling=False)
            counter = int(raw[COUNTER_SIGNAL])
            raws = [int(raw[signal.name]) for signal in entry.signals]
        values: dict[str, int | float] = {}
        for signal, value in zip(entry.signals, raws, strict=True):
            if not signal.raw_min <= value <= signal.raw_max or (
                signal.choices is not None and value not in signal.choices
            ):
                raise FrameRejected(
                    Reason.RANGE,
                    arbitration_id,
                    spec.name,
                    f"signal {signal.name} raw value {value} outside its range or enum",
                    counter=counter,
                )
            values[signal.name] = (
                value if signal.is_integer else value * signal.scale + signal.offset
            )
        return DecodedFrame(spec.name, arbitration_id, counter, values)

    def decode_message(self, message: can.Message) -> DecodedFrame:
        """:meth:`decode` for a ``can.Message``; extended, remote, error and FD frames are
        rejected as ``unknown``."""
        arbitration_id = int(message.arbitration_id)
        if (
            message.is_extended_id
            or message.is_remote_frame
            or message.is_error_frame
            or message.is_fd
        ):
            raise FrameRejected(
                Reason.UNKNOWN,
                arbitration_id,
                None,
                "not a classic 11-bit data frame",
            )
        return self.decode(arbitration_id, message.data)
