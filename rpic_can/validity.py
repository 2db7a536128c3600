"""Receive validity: turn raw frames into "latest valid value with its receive time" per input.

Per message, as production vehicle stacks do it (compare opendbc's ``CANParser``):

* **Codec checks** per frame (:meth:`rpic_can.codec.Codec.decode`): length, CRC-8 with the
  message's data id, signal ranges. A failing frame is dropped and counted under its reason.
* **Alive counter** per frame: it must advance by exactly 1 modulo 16. A repeated or jumped
  counter drops the frame (reason ``counter``) *and resynchronises* on it, so after a gap of lost
  frames exactly one frame is dropped and the next in-sequence frame is accepted again. The first
  frame ever, and the first frame after the message went stale, is accepted as a resync without
  a counter check.
* **Debounce**: a message starts invalid; it turns valid after ``valid_after`` consecutive
  accepted frames and invalid after ``invalid_after`` consecutive dropped frames (isolated bad
  frames are dropped but do not invalidate it).
* **Freshness**: a message is stale when its last accepted frame is older than
  ``stale_periods`` × its DBC cycle time. Going stale (counted once per episode under ``stale``)
  invalidates the message and restarts the debounce, so it needs ``valid_after`` good frames again.
* **Bus silence**: no frame at all (good, bad or unknown) for more than ``bus_silence_s``, or
  none ever received.

A message is *valid* when debounced-good and fresh. A compromised sensor that sends well-formed
frames with false values passes all of this; telling it apart is the fusion's job.

Everything here is clock-free: frames come with their receive time and :meth:`Receiver.evaluate`
takes ``now_s`` (monotonic seconds, same clock as the frame timestamps). Nothing logs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Generic, TypeVar

import can
from pydantic import Field

from rpic_can.codec import (
    AUTHENTICATION_REASONS,
    COUNTER_MODULUS,
    Codec,
    DecodedFrame,
    FrameRejected,
    Reason,
)
from rpic_can.section import Section

__all__ = [
    "GNSS_MESSAGE",
    "SPEED_SENSORS",
    "CruiseCommand",
    "Latest",
    "MessageStatus",
    "PowertrainStatus",
    "ReceiveCounters",
    "ReceiveSnapshot",
    "Receiver",
    "SpeedReading",
    "ValidityConfig",
    "is_classic_data_frame",
]

SPEED_SENSORS: tuple[str, ...] = ("FL", "FR", "RL", "RR", "GNSS")
"""Speed sensors in the order of the status frame's TRUSTED_MASK bits (bit 0 = FL)."""

GNSS_MESSAGE = "GNSS_SPEED"
CRUISE_MESSAGE = "CRUISE_COMMAND"
POWERTRAIN_MESSAGE = "POWERTRAIN_STATUS"
YAW_MESSAGE = "YAW_RATE"
"""Optional: without it the wheels are used uncompensated in turns; not part of ``can_valid``."""
_WHEEL_SIGNALS: tuple[tuple[str, str, str], ...] = (
    ("FL", "WHEEL_SPEEDS_FRONT", "SPEED_FL"),
    ("FR", "WHEEL_SPEEDS_FRONT", "SPEED_FR"),
    ("RL", "WHEEL_SPEEDS_REAR", "SPEED_RL"),
    ("RR", "WHEEL_SPEEDS_REAR", "SPEED_RR"),
)
SENSOR_MESSAGES: dict[str, str] = {sensor: message for sensor, message, _ in _WHEEL_SIGNALS} | {
    "GNSS": GNSS_MESSAGE
}
"""The message that carries each speed sensor's reading."""
INPUT_MESSAGES: tuple[str, ...] = (
    "WHEEL_SPEEDS_FRONT",
    "WHEEL_SPEEDS_REAR",
    GNSS_MESSAGE,
    CRUISE_MESSAGE,
    POWERTRAIN_MESSAGE,
)
"""The messages the service consumes; :attr:`ReceiveSnapshot.can_valid` covers these."""

FRAMES_OK = "ok"
"""Counter key: frames accepted."""
NO_FIX = "no_fix"
"""Counter key: accepted GNSS frames whose fix quality is too low to carry a speed."""
BUS_SILENT = "bus_silent"
"""Counter key (totals only): bus-silence episodes."""

T = TypeVar("T")


class ValidityConfig(Section):
    """Receive-validity thresholds (the ``[validity]`` table; validated here, once).

    Attributes:
        stale_periods: a message is stale when its last accepted frame is older than this many
            of its DBC cycle times (> 0).
        invalid_after: consecutive dropped frames that make a message invalid (≥ 1).
        valid_after: consecutive accepted frames that make an invalid message valid (≥ 1).
        bus_silence_s: no frame at all for longer than this (seconds, > 0) is a silent bus.
        min_gnss_fix: lowest GNSS_FIX_QUALITY whose speed counts as a measurement (1..5;
            0 is NO_FIX).
    """

    stale_periods: float = Field(10.0, gt=0, description="cycle times before a message is stale")
    invalid_after: int = Field(3, ge=1, description="bad frames in a row that invalidate")
    valid_after: int = Field(3, ge=1, description="good frames in a row that revalidate")
    bus_silence_s: float = Field(0.1, gt=0, description="no frame at all for this long: silent bus")
    min_gnss_fix: int = Field(1, ge=1, le=5)


@dataclass(frozen=True, slots=True)
class CruiseCommand:
    """The driver's cruise command (CRUISE_COMMAND frame).

    Attributes:
        set_speed_mps: driver set speed, m/s.
        engage, cancel, resume: buttons held.
        brake_pressed, accel_pressed: pedal switches.
    """

    set_speed_mps: float
    engage: bool = False
    cancel: bool = False
    resume: bool = False
    brake_pressed: bool = False
    accel_pressed: bool = False


@dataclass(frozen=True, slots=True)
class PowertrainStatus:
    """The powertrain's report (POWERTRAIN_STATUS frame): ``applied_torque_nm`` in N·m."""

    applied_torque_nm: float


@dataclass(frozen=True, slots=True)
class Latest(Generic[T]):
    """The latest accepted value of a message and whether it is usable now.

    Attributes:
        valid: the message is debounced-good and fresh at the evaluation time.
        value: the last accepted value (kept when the message turns invalid), or ``None`` if
            no frame was ever accepted.
        received_s: receive time of ``value`` (s), or ``None``.
        age_s: evaluation time minus ``received_s`` (s), or ``None``.
    """

    valid: bool
    value: T | None
    received_s: float | None
    age_s: float | None


@dataclass(frozen=True, slots=True)
class SpeedReading:
    """One speed sensor's latest measurement.

    Attributes:
        sensor: ``"FL"``, ``"FR"``, ``"RL"``, ``"RR"`` or ``"GNSS"``.
        valid: usable now: its message is valid and (GNSS) the latest frame has a fix.
        speed_mps: latest measured speed (m/s), or ``None`` if there never was one. For GNSS
            this is the latest frame *with a fix*.
        received_s: receive time of ``speed_mps`` (s), or ``None``.
        accuracy_mps: GNSS only: 1-sigma speed accuracy (m/s) of that frame.
        fix_quality: GNSS only: fix quality of that frame (0 NO_FIX ... 5 RTK_FIXED).
    """

    sensor: str
    valid: bool
    speed_mps: float | None
    received_s: float | None
    accuracy_mps: float | None = None
    fix_quality: int | None = None


@dataclass(frozen=True, slots=True)
class MessageStatus:
    """Validity of one message at the evaluation time.

    Attributes:
        name: message name.
        valid: ``debounced_ok and fresh``.
        debounced_ok: the consecutive-frame debounce currently says good.
        fresh: an accepted frame arrived within ``stale_periods`` cycle times.
        received_s: time of the last accepted frame (s), or ``None``.
    """

    name: str
    valid: bool
    debounced_ok: bool
    fresh: bool
    received_s: float | None


@dataclass(frozen=True)
class ReceiveCounters:
    """Counts since start (or :meth:`Receiver.reset`).

    Attributes:
        totals: reason (``crc``, ``counter``, ``data_id``, ``unknown``, ``length``, ``stale``,
            ``range``, plus ``ok``, ``no_fix``, ``bus_silent``) → count over all messages.
        per_message: message name → reason → count (``unknown`` is never per message).
    """

    totals: Mapping[str, int]
    per_message: Mapping[str, Mapping[str, int]]


@dataclass(frozen=True, slots=True)
class ReceiveSnapshot:
    """Everything the control loop needs from the bus at one instant.

    Attributes:
        time_s: the evaluation time (s).
        speeds: sensor name → :class:`SpeedReading`, in :data:`SPEED_SENSORS` order.
        cruise: latest driver cruise command with its validity.
        powertrain: latest powertrain status with its validity.
        bus_silent: no frame at all for longer than ``bus_silence_s``.
        messages: message name → :class:`MessageStatus` for every catalogue message.
        yaw_rate: latest yaw rate (rad/s, positive left) with its validity; optional input.
    """

    time_s: float
    speeds: Mapping[str, SpeedReading]
    cruise: Latest[CruiseCommand]
    powertrain: Latest[PowertrainStatus]
    bus_silent: bool
    messages: Mapping[str, MessageStatus]
    yaw_rate: Latest[float] = Latest(valid=False, value=None, received_s=None, age_s=None)

    @property
    def n_valid_speeds(self) -> int:
        """How many speed sensors are valid now."""
        return sum(1 for reading in self.speeds.values() if reading.valid)

    @property
    def can_valid(self) -> bool:
        """One verdict: the bus is not silent and every input message is valid."""
        return not self.bus_silent and all(
            self.messages[name].valid for name in INPUT_MESSAGES if name in self.messages
        )


@dataclass
class _Track:
    """Mutable receive state of one message (owned by one :class:`Receiver`)."""

    name: str
    period_s: float
    stale_after_s: float
    counts: dict[str, int]
    last_counter: int | None = None
    good_streak: int = 0
    bad_streak: int = 0
    debounced_ok: bool = False
    stale_reported: bool = False
    last_frame: DecodedFrame | None = None
    received_s: float | None = None
    fix_frame: DecodedFrame | None = None
    fix_received_s: float | None = None
    status: MessageStatus | None = None
    """The last :class:`MessageStatus` built, handed out again while it still holds (the
    snapshot's records are immutable, so one that has not changed need not be built anew)."""
    value: Any = None
    """The last decoded value built from ``last_frame`` (CruiseCommand, PowertrainStatus)."""
    value_frame: DecodedFrame | None = None


def is_classic_data_frame(message: can.Message) -> bool:
    """Whether a frame is one the catalogue can hold: a classic CAN data frame with an 11-bit
    id (not extended, remote, error or FD). The service's receive queue, :meth:`Receiver.
    feed_message` and the bus-log reader all take only these."""
    return not (
        message.is_extended_id or message.is_remote_frame or message.is_error_frame or message.is_fd
    )


class Receiver:
    """Per-message validity over the catalogue's frames.

    Args:
        codec: the frame codec (a fresh :class:`~rpic_can.codec.Codec` by default).
        config: thresholds.
    """

    def __init__(self, codec: Codec | None = None, config: ValidityConfig | None = None) -> None:
        self._codec = codec if codec is not None else Codec()
        self._config = config if config is not None else ValidityConfig()
        self._tracks: dict[int, _Track] = {}
        self._totals: dict[str, int] = {}
        self._last_any_s: float | None = None
        self._silence_reported = False
        self.reset()

    @property
    def config(self) -> ValidityConfig:
        """The thresholds in use."""
        return self._config

    @property
    def codec(self) -> Codec:
        """The codec frames are decoded with."""
        return self._codec

    def reset(self) -> None:
        """Forget every frame and counter (as at start)."""
        keys = [r.value for r in Reason] + [FRAMES_OK, NO_FIX]
        self._tracks = {
            spec.frame_id: _Track(
                name=spec.name,
                period_s=spec.period_s,
                stale_after_s=self._config.stale_periods * spec.period_s,
                counts=dict.fromkeys(keys, 0),
            )
            for spec in self._codec.specs
        }
        self._totals = dict.fromkeys([*keys, BUS_SILENT], 0)
        self._last_any_s = None
        self._silence_reported = False

    # ------------------------------------------------------------------ frames
    def feed(
        self, arbitration_id: int, data: bytes | bytearray | memoryview, timestamp_s: float
    ) -> Reason | None:
        """Take one received frame.

        Args:
            arbitration_id: 11-bit id.
            data: payload.
            timestamp_s: receive time (monotonic seconds).

        Returns:
            ``None`` if the frame was accepted, else the reason it was dropped.
        """
        self._last_any_s = timestamp_s
        track = self._tracks.get(arbitration_id)
        if track is None:
            self._totals[Reason.UNKNOWN] += 1
            return Reason.UNKNOWN
        self._refresh(track, timestamp_s)
        try:
            frame = self._codec.decode(arbitration_id, data)
        except FrameRejected as rejected:
            if rejected.counter is not None:
                track.last_counter = rejected.counter
            return self._bad(track, rejected.reason)
        last = track.last_counter
        track.last_counter = frame.counter
        if last is not None and frame.counter != (last + 1) % COUNTER_MODULUS:
            return self._bad(track, Reason.COUNTER)
        self._good(track, frame, timestamp_s)
        return None

    def reject(self, arbitration_id: int, reason: Reason, timestamp_s: float) -> None:
        """Count a frame the secured receive path dropped before decoding (its authenticator
        or freshness failed, its id was locked out or over budget, or it had not the secured
        frame's length).

        Such a frame says nothing about the sender it claims to be — a spoofer sends them — so
        it leaves the message's debounce alone: a sensor whose genuine frames stop arriving
        goes stale and leaves the fusion like a silent one, never as a liar to out-vote.

        Raises:
            ValueError: ``reason`` is neither an authentication reason nor ``length``.
        """
        if reason not in AUTHENTICATION_REASONS and reason is not Reason.LENGTH:
            raise ValueError(f"reason: {reason!r} is not an authentication reason or length")
        if self._last_any_s is None or timestamp_s > self._last_any_s:
            self._last_any_s = timestamp_s
        track = self._tracks.get(arbitration_id)
        if track is not None:
            track.counts[reason] += 1
        self._totals[reason] += 1

    def feed_message(self, message: can.Message) -> Reason | None:
        """:meth:`feed` for a ``can.Message`` (its ``timestamp`` is the receive time).

        Extended, remote, error and FD frames are dropped as ``unknown``."""
        if not is_classic_data_frame(message):
            self._last_any_s = float(message.timestamp)
            self._totals[Reason.UNKNOWN] += 1
            return Reason.UNKNOWN
        return self.feed(int(message.arbitration_id), message.data, float(message.timestamp))

    def _bad(self, track: _Track, reason: Reason) -> Reason:
        track.counts[reason] += 1
        self._totals[reason] += 1
        track.good_streak = 0
        track.bad_streak += 1
        if track.bad_streak >= self._config.invalid_after:
            track.debounced_ok = False
        return reason

    def _good(self, track: _Track, frame: DecodedFrame, timestamp_s: float) -> None:
        track.counts[FRAMES_OK] += 1
        self._totals[FRAMES_OK] += 1
        track.bad_streak = 0
        track.good_streak += 1
        if track.good_streak >= self._config.valid_after:
            track.debounced_ok = True
        track.last_frame = frame
        track.received_s = timestamp_s
        track.stale_reported = False
        if track.name == GNSS_MESSAGE:
            if int(frame.signals["GNSS_FIX_QUALITY"]) >= self._config.min_gnss_fix:
                track.fix_frame = frame
                track.fix_received_s = timestamp_s
            else:
                track.counts[NO_FIX] += 1
                self._totals[NO_FIX] += 1

    def _refresh(self, track: _Track, now_s: float) -> bool:
        """Update freshness at ``now_s``; returns whether the message is fresh."""
        if track.received_s is None:
            return False
        if now_s - track.received_s <= track.stale_after_s:
            return True
        if not track.stale_reported:
            track.stale_reported = True
            track.counts[Reason.STALE] += 1
            self._totals[Reason.STALE] += 1
            track.debounced_ok = False
            track.good_streak = 0
            track.bad_streak = 0
            track.last_counter = None  # the next frame resynchronises the counter
        return False

    # -------------------------------------------------------------- verdicts
    def evaluate(self, now_s: float) -> ReceiveSnapshot:
        """Validity of everything at ``now_s`` (monotonic seconds, the frames' clock).

        Also counts stale and bus-silence episodes that began before ``now_s``.
        """
        statuses: dict[str, MessageStatus] = {}
        by_name: dict[str, _Track] = {}
        for track in self._tracks.values():
            fresh = self._refresh(track, now_s)
            status = track.status
            if (
                status is None
                or status.fresh is not fresh
                or status.debounced_ok is not track.debounced_ok
                or status.received_s != track.received_s
            ):
                status = track.status = MessageStatus(
                    name=track.name,
                    valid=fresh and track.debounced_ok,
                    debounced_ok=track.debounced_ok,
                    fresh=fresh,
                    received_s=track.received_s,
                )
            statuses[track.name] = status
            by_name[track.name] = track
        silent = self._last_any_s is None or now_s - self._last_any_s > self._config.bus_silence_s
        if silent and self._last_any_s is not None and not self._silence_reported:
            self._totals[BUS_SILENT] += 1
            self._silence_reported = True
        elif not silent:
            self._silence_reported = False

        speeds: dict[str, SpeedReading] = {}
        for sensor, message, signal in _WHEEL_SIGNALS:
            track = by_name[message]
            frame = track.last_frame
            speeds[sensor] = SpeedReading(
                sensor=sensor,
                valid=statuses[message].valid,
                speed_mps=float(frame.signals[signal]) if frame is not None else None,
                received_s=track.received_s,
            )
        gnss = by_name[GNSS_MESSAGE]
        fix = gnss.fix_frame
        speeds["GNSS"] = SpeedReading(
            sensor="GNSS",
            valid=statuses[GNSS_MESSAGE].valid and fix is not None and fix is gnss.last_frame,
            speed_mps=float(fix.signals["GNSS_SPEED"]) if fix is not None else None,
            received_s=gnss.fix_received_s,
            accuracy_mps=float(fix.signals["GNSS_SPEED_ACCURACY"]) if fix is not None else None,
            fix_quality=int(fix.signals["GNSS_FIX_QUALITY"]) if fix is not None else None,
        )

        cruise_track = by_name[CRUISE_MESSAGE]
        cruise_value = cruise_track.value
        if cruise_track.last_frame is not cruise_track.value_frame:
            cruise_track.value_frame = cruise_track.last_frame
            cruise_value = cruise_track.value = _cruise_command(cruise_track.last_frame)
        pt_track = by_name[POWERTRAIN_MESSAGE]
        pt_value = pt_track.value
        if pt_track.last_frame is not pt_track.value_frame:
            pt_track.value_frame = frame = pt_track.last_frame
            pt_value = pt_track.value = (
                None
                if frame is None
                else PowertrainStatus(applied_torque_nm=float(frame.signals["APPLIED_TORQUE"]))
            )
        yaw_track = by_name.get(YAW_MESSAGE)
        yaw = _NO_YAW
        if yaw_track is not None:
            frame = yaw_track.last_frame
            yaw_value = float(frame.signals["YAW_RATE"]) if frame is not None else None
            yaw = _latest(statuses[YAW_MESSAGE].valid, yaw_value, yaw_track, now_s)
        return ReceiveSnapshot(
            time_s=now_s,
            speeds=MappingProxyType(speeds),
            cruise=_latest(statuses[CRUISE_MESSAGE].valid, cruise_value, cruise_track, now_s),
            powertrain=_latest(statuses[POWERTRAIN_MESSAGE].valid, pt_value, pt_track, now_s),
            bus_silent=silent,
            messages=MappingProxyType(statuses),
            yaw_rate=yaw,
        )

    def counters(self) -> ReceiveCounters:
        """A copy of the per-reason counters."""
        return ReceiveCounters(
            totals=MappingProxyType(dict(self._totals)),
            per_message=MappingProxyType(
                {t.name: MappingProxyType(dict(t.counts)) for t in self._tracks.values()}
            ),
        )


def _cruise_command(frame: DecodedFrame | None) -> CruiseCommand | None:
    if frame is None:
        return None
    s = frame.signals
    return CruiseCommand(
        set_speed_mps=float(s["SET_SPEED"]),
        engage=bool(s["ENGAGE"]),
        cancel=bool(s["CANCEL"]),
        resume=bool(s["RESUME"]),
        brake_pressed=bool(s["BRAKE_PRESSED"]),
        accel_pressed=bool(s["ACCEL_PRESSED"]),
    )


_NO_YAW: Latest[float] = Latest(valid=False, value=None, received_s=None, age_s=None)


def _latest(valid: bool, value: T | None, track: _Track, now_s: float) -> Latest[T]:
    received = track.received_s
    return Latest(
        valid=valid,
        value=value,
        received_s=received,
        age_s=None if received is None else now_s - received,
    )
