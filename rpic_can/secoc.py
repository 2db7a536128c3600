"""Authenticated frames in the style of AUTOSAR SecOC: the pure core (issue 14).

A node on the bus that holds no key can still send well-formed frames — CRC-8 and a 4-bit alive
counter protect against transport faults, not against anyone — and so impersonate every wheel
and the GNSS at once, which no M-of-N fusion survives. A secured frame carries proof that its
sender holds the key of its message, and that it is new:

``authentic PDU || truncated freshness || truncated authenticator || zero padding``

- **authentic PDU**: the classic 8-byte frame as the codec makes it, its E2E CRC and alive
  counter included (transport faults and authentication stay separate checks);
- **freshness value** (FV): a 64-bit counter per sender, +1 per frame, never reused; the frame
  carries its low ``freshness_bits`` (big-endian, whole bytes) and the receiver reconstructs the
  full value from the last one it accepted (:func:`reconstruct`);
- **authenticator**: AES-128-CMAC (RFC 4493) over ``data id (2 bytes) || authentic PDU || full
  FV (8 bytes)``, all big-endian, truncated to its most significant ``mac_bits``;
- padded with zeros to the next CAN FD length (8 + 2 + 4 = 14 bytes → 16 with the defaults).

Receive rules (:class:`Verifier`), per arbitration id: a frame whose authenticator does not
verify is dropped as ``mac``; one that is genuine but not newer than the last accepted frame (a
replay, a duplicate) or too far ahead of it (beyond ``acceptance_window`` frames: the receiver
can no longer be sure of the upper bits) is dropped as ``freshness``. A genuine replay is told
from a forgery by trying the reconstructions one and two counter wraps back, which only cost a
CMAC when a frame has already failed.

Guessing an authenticator is what a short one invites, so verifications are limited two ways:

- a **verification budget** per id, a token bucket of ``verify_budget_factor`` times the
  message's own rate (8 × 101 frames/s for a wheel frame and its syncs): a frame that finds no
  token is dropped unverified as ``budget``. Genuine traffic with a spoofer at three times its
  rate fits the budget with room for bursts; any faster sender can only be guessing (or
  flooding, which a bus always allows);
- a **lockout**: ``lockout_failures`` authenticators in a row that do not verify on one id,
  when nothing from that id has verified for ``lockout_quiet_s``, lock it for ``lockout_s``;
  every frame of it is then dropped as ``lockout`` without a look. While the genuine sender is
  heard — its frames keep verifying — a spoofer's failures, however many in a row, lock
  nothing out: a lockout then would drop the genuine frames too and hand the attacker the
  denial of service it could not get otherwise, and the budget already bounds its guesses. So
  the lockout trips only when nothing genuine arrives: a spoofer alone on a silent sensor. It
  ends by itself after ``lockout_s`` (the recovery: nothing to do; the counters say it
  happened).

With the defaults (32 bits, about 800 verifications/s) a guess succeeds with probability 2⁻³² and
a first success is expected after about 2 months of guessing at the budget's full rate on one
id; 24-bit authenticators bring that to 6 hours and need keys changed more often than that
(docs/security.md).

Synchronisation: a receiver that has not accepted anything from a sender yet — a new vehicle, a
lost state file — cannot reconstruct its FV. Every sender therefore also sends, about once a
second, a **sync frame**: a secured frame under the message's sync data id
(:func:`sync_data_id`) whose authentic PDU is its full 64-bit FV. A sync whose FV is newer than
the last accepted one moves the receiver there (:meth:`Verifier.verify_sync`); an older one is a
replay (``freshness``). Senders persist their counter with a reserve (:class:`FreshnessCounter`):
after a restart they continue beyond anything they might have sent, never reusing an FV; the
receiver persists what it last accepted (:meth:`Verifier.state`), so a sync replayed to a freshly
restarted receiver cannot take it back in time.

Pure: no clock (times are passed in), no bus, no file; keys are given as bytes
(:mod:`rpic_can.keys` reads them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC
from pydantic import Field, field_validator, model_validator

from rpic_can.section import Section, names_a_file

__all__ = [
    "CAN_FD_LENGTHS",
    "FV_BITS",
    "FreshnessCounter",
    "SecuredLayout",
    "SecurityConfig",
    "Signer",
    "Verdict",
    "Verifier",
    "aes_cmac",
    "authenticator",
    "reconstruct",
    "secure",
    "secure_sync",
    "sync_data_id",
]

FV_BITS: Final = 64
"""Width of the full freshness value."""

CAN_FD_LENGTHS: Final = (8, 12, 16, 20, 24, 32, 48, 64)
"""The payload lengths a CAN FD frame can have beyond 8 bytes (DLC 9..15), and 8."""

SYNC_DATA_ID_OFFSET: Final = 0x100
"""A message's sync frames are authenticated under its data id plus this (data ids are one byte,
so a sync can never verify as a data frame, nor the other way round)."""

AUTHENTIC_LENGTH: Final = 8
"""Bytes of the authentic PDU (the classic frame) in every secured frame."""

Reason = Literal["length", "mac", "freshness", "lockout", "budget"]


class SecurityConfig(Section):
    """``[security]``: authenticated frames on the bus.

    ``mode = "none"`` is the classic profile: 8-byte frames with CRC and alive counter only,
    for buses without CAN FD; it protects against transport faults, not against any node that
    sends frames of its own. ``"secoc"`` secures every frame as the module docstring says.
    """

    mode: Literal["none", "secoc"] = "none"
    mac_bits: int = Field(32, ge=24, le=64, multiple_of=8)
    """Bits of the truncated authenticator in each frame (24–64)."""
    freshness_bits: int = Field(16, ge=8, le=32, multiple_of=8)
    """Low bits of the 64-bit freshness value carried in each frame."""
    acceptance_window: int = Field(1024, ge=1)
    """Frames a sender may be ahead of the last one accepted from it (frames lost on the way);
    beyond it a frame is refused until the sender's next sync frame. Below
    ``2**freshness_bits``."""
    lockout_failures: int = Field(16, ge=1, le=1_000_000)
    """Authenticators in a row that do not verify on one id and lock it out."""
    verify_budget_factor: float = Field(8.0, ge=1.0, le=100.0)
    """Verifications allowed per id, as a multiple of the message's own frame rate."""
    lockout_s: float = Field(5.0, gt=0.0, le=3600.0)
    """How long a locked-out id's frames are dropped unverified, s."""
    lockout_quiet_s: float = Field(0.5, gt=0.0, le=60.0)
    """A lockout trips only when nothing from the id has verified for this long, s (a live
    sender is never locked out with its spoofer)."""
    sync_period_s: float = Field(1.0, gt=0.0, le=60.0)
    """How often each sender sends its sync frame, s."""
    counter_reserve: int = Field(65_536, ge=1)
    """Frames a sender may send between two saves of its counter: after a restart it continues
    this far beyond the saved value, so that no freshness value is ever used twice."""
    key_file: Path | None = Field(None, strict=False)
    """The key file (:mod:`rpic_can.keys`); None: the systemd credential
    ``$CREDENTIALS_DIRECTORY/rpic-can.key``. Never the key itself: keys are not configuration."""
    state_path: Path | None = Field(None, strict=False)
    """Where the last accepted freshness value of each sender is kept across restarts (the
    unit's StateDirectory); None: not kept (a restarted receiver waits for the syncs)."""

    _files = field_validator("key_file", "state_path", mode="before")(names_a_file)

    @model_validator(mode="after")
    def _window_fits(self) -> SecurityConfig:
        if self.acceptance_window >= 1 << self.freshness_bits:
            raise ValueError(
                f"acceptance_window: {self.acceptance_window} must be below "
                f"2**freshness_bits = {1 << self.freshness_bits}"
            )
        return self


# ---------------------------------------------------------------------------------- the MAC
def _check_key(key: bytes) -> None:
    if not isinstance(key, bytes | bytearray) or len(key) != 16:
        raise ValueError(
            f"key: expected 16 bytes (AES-128), got "
            f"{len(key) if isinstance(key, bytes | bytearray) else type(key).__name__}"
        )


def aes_cmac(key: bytes, message: bytes) -> bytes:
    """AES-128-CMAC of ``message`` (RFC 4493), 16 bytes.

    Raises:
        ValueError: ``key`` is not 16 bytes.
    """
    _check_key(key)
    mac = CMAC(algorithms.AES(bytes(key)))
    mac.update(bytes(message))
    return mac.finalize()


def _check_fv(freshness: int) -> None:
    if isinstance(freshness, bool) or not isinstance(freshness, int):
        raise TypeError(f"freshness: expected an int, got {type(freshness).__name__}")
    if not 0 <= freshness < 1 << FV_BITS:
        raise ValueError(f"freshness: {freshness} is outside 0 .. 2**64 - 1")


def _mac_input(data_id: int, pdu: bytes, freshness: int) -> bytes:
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data_id: {data_id} is outside 0 .. 0xFFFF")
    return data_id.to_bytes(2, "big") + bytes(pdu) + freshness.to_bytes(8, "big")


def authenticator(key: bytes, data_id: int, pdu: bytes, freshness: int, mac_bits: int) -> bytes:
    """The truncated authenticator: the first ``mac_bits // 8`` bytes of the CMAC over
    ``data id || pdu || freshness`` (the module docstring)."""
    _check_fv(freshness)
    if mac_bits % 8 or not 8 <= mac_bits <= 128:
        raise ValueError(f"mac_bits: {mac_bits} is not a whole number of bytes in 8..128")
    return aes_cmac(key, _mac_input(data_id, pdu, freshness))[: mac_bits // 8]


def sync_data_id(data_id: int) -> int:
    """The data id a message's sync frames are authenticated under."""
    return SYNC_DATA_ID_OFFSET + data_id


# ---------------------------------------------------------------------------------- freshness
def reconstruct(last: int, truncated: int, bits: int) -> int:
    """The smallest freshness value above ``last`` whose low ``bits`` are ``truncated``.

    Raises:
        ValueError: ``truncated`` does not fit in ``bits``, or ``last`` is not a 64-bit value.
    """
    modulus = 1 << bits
    if not 0 <= truncated < modulus:
        raise ValueError(f"truncated: {truncated} does not fit in {bits} bits")
    _check_fv(last)
    candidate = (last & ~(modulus - 1)) | truncated
    if candidate <= last:
        candidate += modulus
    return candidate


class FreshnessCounter:
    """A sender's freshness value: +1 per frame, never reused across restarts.

    Args:
        saved: the value last saved (:attr:`to_save`), or None for a sender that never ran.
        reserve: frames the sender may send between two saves; a restart continues beyond
            ``saved + reserve``.
    """

    def __init__(self, saved: int | None, reserve: int) -> None:
        if reserve < 1:
            raise ValueError(f"reserve: must be >= 1, got {reserve}")
        if saved is not None:
            _check_fv(saved)
        self.reserve = reserve
        self.value = 0 if saved is None else saved + reserve
        """The last value used (the next frame gets ``value + 1``)."""
        self._saved_at = self.value

    def next(self) -> int:
        """The freshness value of the next frame."""
        self.value += 1
        if self.value >= 1 << FV_BITS:
            raise OverflowError("freshness: the 64-bit counter is exhausted; re-key the sender")
        return self.value

    @property
    def to_save(self) -> int:
        """What to persist now: a restart from it continues beyond every value used so far,
        as long as it is saved again before ``reserve`` more frames (:attr:`save_due`)."""
        return self.value

    @property
    def save_due(self) -> bool:
        """More than half the reserve has been used since the last :meth:`saved`."""
        return self.value - self._saved_at > self.reserve // 2

    def saved(self) -> None:
        """Say that :attr:`to_save` has been persisted."""
        self._saved_at = self.value


# ---------------------------------------------------------------------------------- layout
@dataclass(frozen=True)
class SecuredLayout:
    """Where each part sits in a secured frame, for given truncations."""

    mac_bits: int
    freshness_bits: int

    @property
    def fv_bytes(self) -> int:
        return self.freshness_bits // 8

    @property
    def mac_bytes(self) -> int:
        return self.mac_bits // 8

    @property
    def used(self) -> int:
        """Bytes that carry something (PDU, freshness, authenticator)."""
        return AUTHENTIC_LENGTH + self.fv_bytes + self.mac_bytes

    @property
    def length(self) -> int:
        """The CAN FD payload length the frame is padded to."""
        return next(n for n in CAN_FD_LENGTHS if n >= self.used)

    @classmethod
    def of(cls, config: SecurityConfig) -> SecuredLayout:
        return cls(config.mac_bits, config.freshness_bits)


def secure(key: bytes, data_id: int, pdu: bytes, freshness: int, layout: SecuredLayout) -> bytes:
    """The secured frame of an 8-byte authentic ``pdu`` sent with ``freshness``.

    Raises:
        ValueError: ``pdu`` is not 8 bytes, or a bad key, data id or freshness value.
    """
    if len(pdu) != AUTHENTIC_LENGTH:
        raise ValueError(f"pdu: expected {AUTHENTIC_LENGTH} bytes, got {len(pdu)}")
    mac = authenticator(key, data_id, pdu, freshness, layout.mac_bits)
    low = freshness & ((1 << layout.freshness_bits) - 1)
    body = bytes(pdu) + low.to_bytes(layout.fv_bytes, "big") + mac
    return body + bytes(layout.length - len(body))


class Signer:
    """The send side for one key: :func:`secure` with the key schedule made once (a fresh
    CMAC object per frame costs several times the MAC itself)."""

    def __init__(self, key: bytes, layout: SecuredLayout) -> None:
        _check_key(key)
        self.layout = layout
        self._base = CMAC(algorithms.AES(bytes(key)))

    def secure(self, data_id: int, pdu: bytes, freshness: int) -> bytes:
        """:func:`secure` with this signer's key (same checks, same bytes)."""
        if len(pdu) != AUTHENTIC_LENGTH:
            raise ValueError(f"pdu: expected {AUTHENTIC_LENGTH} bytes, got {len(pdu)}")
        _check_fv(freshness)
        layout = self.layout
        mac = self._base.copy()
        mac.update(_mac_input(data_id, pdu, freshness))
        low = freshness & ((1 << layout.freshness_bits) - 1)
        body = (
            bytes(pdu) + low.to_bytes(layout.fv_bytes, "big") + mac.finalize()[: layout.mac_bytes]
        )
        return body + bytes(layout.length - len(body))

    def secure_sync(self, data_id: int, freshness: int) -> bytes:
        """:func:`secure_sync` with this signer's key."""
        _check_fv(freshness)
        return self.secure(sync_data_id(data_id), freshness.to_bytes(8, "big"), freshness)


def secure_sync(key: bytes, data_id: int, freshness: int, layout: SecuredLayout) -> bytes:
    """A sync frame: the full ``freshness`` as the authentic PDU, under the sync data id."""
    _check_fv(freshness)
    return secure(key, sync_data_id(data_id), freshness.to_bytes(8, "big"), freshness, layout)


# ---------------------------------------------------------------------------------- receive
@dataclass(frozen=True)
class Verdict:
    """What the verifier made of one secured frame.

    Attributes:
        pdu: the authentic 8-byte PDU when accepted, else None.
        reason: why it was dropped (None when accepted).
        freshness: the full freshness value accepted (or tried), None if not reconstructed.
        detail: a sentence for the log.
    """

    pdu: bytes | None
    reason: Reason | None
    freshness: int | None = None
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.reason is None


@dataclass
class _Peer:
    last: int | None = None  # the last freshness value accepted from this sender
    failures: int = 0  # authenticators in a row that did not verify
    locked_until_s: float = float("-inf")
    lockouts: int = 0
    accepted_at_s: float = float("-inf")  # when a frame of this id last verified
    counts: dict[str, int] = field(default_factory=dict)
    budget_per_s: float = math.inf  # verifications per second (the token bucket's refill)
    capacity: float = math.inf  # the bucket's size
    tokens: float = math.inf
    tokens_at_s: float = -math.inf
    verified: int = 0  # frames verified (a CMAC computed)


class Verifier:
    """The receive side: authenticate, check freshness, lock out; per arbitration id.

    Args:
        config: the ``[security]`` settings (its mode is not checked here).
        keys: per arbitration id, the keys its frames may be signed with, current first (two
            during a rotation).
        data_ids: per arbitration id, its E2E data id (the DBC's ``E2EDataId``).
        rates_hz: per arbitration id, its frames per second (data and sync frames together),
            for the verification budget; an id without one has no budget.
    """

    def __init__(
        self,
        config: SecurityConfig,
        keys: Mapping[int, Sequence[bytes]],
        data_ids: Mapping[int, int],
        rates_hz: Mapping[int, float] | None = None,
    ) -> None:
        missing = sorted(set(data_ids) - set(keys))
        if missing:
            raise ValueError(f"keys: no key for ids {[hex(i) for i in missing]}")
        self.config = config
        self.layout = SecuredLayout.of(config)
        self._data_ids = dict(data_ids)
        self._macs: dict[int, list[CMAC]] = {}
        for frame_id, slots in keys.items():
            if not 1 <= len(slots) <= 2:
                raise ValueError(f"keys: id {frame_id:#x} has {len(slots)} keys; expected 1 or 2")
            for key in slots:
                _check_key(key)
            self._macs[frame_id] = [CMAC(algorithms.AES(bytes(k))) for k in slots]
        self._peers: dict[int, _Peer] = {i: _Peer() for i in data_ids}
        for frame_id, rate in (rates_hz or {}).items():
            if not (math.isfinite(rate) and rate > 0.0):
                raise ValueError(f"rates_hz: id {frame_id:#x} has rate {rate}; expected > 0")
            peer = self._peers[frame_id]
            peer.budget_per_s = config.verify_budget_factor * rate
            # A tenth of a second of budget at once (at least a few frames): bursts of a
            # sender that was held up pass.
            peer.capacity = peer.tokens = max(4.0, 0.1 * peer.budget_per_s)

    # -------------------------------------------------------------- state
    def state(self) -> dict[str, int]:
        """The last freshness value accepted per id (hex id → value), to persist."""
        return {f"{i:#05x}": p.last for i, p in self._peers.items() if p.last is not None}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Continue from :meth:`state` of an earlier run (a floor: nothing older is accepted).

        Raises:
            ValueError: naming the entry: an unknown id or a value that is not a 64-bit int.
        """
        floors: dict[int, int] = {}
        for text, value in state.items():
            try:
                frame_id = int(text, 16)
            except ValueError:
                raise ValueError(f"{text!r}: not a hex arbitration id") from None
            if frame_id not in self._peers:
                raise ValueError(f"{text!r}: not a secured id of this configuration")
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**64:
                raise ValueError(f"{text!r}: expected a 64-bit freshness value, got {value!r}")
            floors[frame_id] = value
        for frame_id, value in floors.items():
            peer = self._peers[frame_id]
            peer.last = value if peer.last is None else max(peer.last, value)

    def counts(self, frame_id: int) -> Mapping[str, int]:
        """Frames dropped from ``frame_id`` by reason (``mac``, ``freshness``, ``lockout``,
        ``budget``, ``length``)."""
        return dict(self._peers[frame_id].counts)

    def last_accepted(self, frame_id: int) -> int | None:
        return self._peers[frame_id].last

    # -------------------------------------------------------------- frames
    def verify(self, frame_id: int, data: bytes, now_s: float) -> Verdict:
        """Check one data frame of ``frame_id`` received at ``now_s`` (s, any monotonic clock).

        Raises:
            KeyError: ``frame_id`` is not a secured id of this verifier.
        """
        return self._verify(frame_id, data, now_s, sync=False)

    def verify_sync(self, frame_id: int, data: bytes, now_s: float) -> Verdict:
        """Check one sync frame of ``frame_id``; when it is genuine and newer, the receiver
        moves to its freshness value (the next data frame must be newer still)."""
        return self._verify(frame_id, data, now_s, sync=True)

    def _verify(self, frame_id: int, data: bytes, now_s: float, *, sync: bool) -> Verdict:
        peer = self._peers[frame_id]
        layout = self.layout
        if now_s < peer.locked_until_s:
            return self._drop(
                peer, "lockout", None, f"locked out until {peer.locked_until_s:.3f} s"
            )
        if len(data) != layout.length or any(data[layout.used :]):
            detail = f"{len(data)} bytes, expected {layout.length} with zero padding"
            return self._drop(peer, "length", None, detail)
        if not self._take_token(peer, now_s):
            detail = f"more than {peer.budget_per_s:g} verifications/s: dropped unverified"
            return self._drop(peer, "budget", None, detail)
        pdu = bytes(data[:AUTHENTIC_LENGTH])
        low = int.from_bytes(data[AUTHENTIC_LENGTH : AUTHENTIC_LENGTH + layout.fv_bytes], "big")
        mac = bytes(data[AUTHENTIC_LENGTH + layout.fv_bytes : layout.used])
        data_id = self._data_ids[frame_id]
        if sync:
            data_id = sync_data_id(data_id)
            claimed = int.from_bytes(pdu, "big")
            if claimed & ((1 << layout.freshness_bits) - 1) != low:
                return self._fail(
                    peer, now_s, "mac", claimed, "sync: its two freshness fields differ"
                )
            if not self._genuine(frame_id, data_id, pdu, claimed, mac):
                return self._fail(
                    peer, now_s, "mac", claimed, "sync: authenticator does not verify"
                )
            if peer.last is not None and claimed <= peer.last:
                detail = f"sync {claimed} not after {peer.last}"
                return self._drop(peer, "freshness", claimed, detail)
            return self._accept(peer, pdu, claimed, now_s)
        if peer.last is None:
            return self._drop(
                peer, "freshness", None, "no freshness value accepted yet: waiting for a sync"
            )
        candidate = reconstruct(peer.last, low, layout.freshness_bits)
        ahead = candidate - peer.last
        if ahead <= self.config.acceptance_window and self._genuine(
            frame_id, data_id, pdu, candidate, mac
        ):
            return self._accept(peer, pdu, candidate, now_s)
        # Not acceptable as the next frame: a genuine old one (a replay, a duplicate), or a
        # forgery? Only a frame that already failed pays for these tries.
        modulus = 1 << layout.freshness_bits
        for back in (1, 2):
            older = candidate - back * modulus
            if older >= 0 and self._genuine(frame_id, data_id, pdu, older, mac):
                detail = f"genuine but old: {older} <= {peer.last}"
                return self._drop(peer, "freshness", older, detail)
        if ahead > self.config.acceptance_window:
            detail = (
                f"{ahead} frames ahead of the last accepted, beyond the acceptance window "
                f"of {self.config.acceptance_window}: waiting for a sync"
            )
            return self._drop(peer, "freshness", candidate, detail)
        return self._fail(peer, now_s, "mac", candidate, "authenticator does not verify")

    @staticmethod
    def _take_token(peer: _Peer, now_s: float) -> bool:
        if peer.budget_per_s == math.inf:
            peer.verified += 1
            return True
        elapsed = max(0.0, now_s - peer.tokens_at_s)
        peer.tokens = min(peer.capacity, peer.tokens + elapsed * peer.budget_per_s)
        peer.tokens_at_s = now_s
        if peer.tokens < 1.0:
            return False
        peer.tokens -= 1.0
        peer.verified += 1
        return True

    def verified(self, frame_id: int) -> int:
        """Frames of ``frame_id`` whose authenticator was computed (the budget's spending)."""
        return self._peers[frame_id].verified

    def _genuine(self, frame_id: int, data_id: int, pdu: bytes, fv: int, mac: bytes) -> bool:
        message = _mac_input(data_id, pdu, fv)
        for base in self._macs[frame_id]:
            computed = base.copy()
            computed.update(message)
            if computed.finalize()[: len(mac)] == mac:
                return True
        return False

    def _accept(self, peer: _Peer, pdu: bytes, freshness: int, now_s: float) -> Verdict:
        peer.last = freshness
        peer.failures = 0
        peer.accepted_at_s = now_s
        return Verdict(pdu, None, freshness)

    def _drop(self, peer: _Peer, reason: Reason, fv: int | None, detail: str) -> Verdict:
        peer.counts[reason] = peer.counts.get(reason, 0) + 1
        return Verdict(None, reason, fv, detail)

    def _fail(
        self, peer: _Peer, now_s: float, reason: Reason, fv: int | None, detail: str
    ) -> Verdict:
        """An authenticator that did not verify: counted toward the lockout."""
        peer.failures += 1
        quiet = now_s - peer.accepted_at_s >= self.config.lockout_quiet_s
        if peer.failures >= self.config.lockout_failures and quiet:
            peer.failures = 0
            peer.locked_until_s = now_s + self.config.lockout_s
            peer.lockouts += 1
            detail += f"; {self.config.lockout_failures} in a row: locked out"
        return self._drop(peer, reason, fv, detail)

    def lockouts(self, frame_id: int) -> int:
        """How many times ``frame_id`` has been locked out."""
        return self._peers[frame_id].lockouts
