"""One node's secured profile over the catalogue (``security.mode = "secoc"``).

:class:`SecureLink` joins the pure core (:mod:`rpic_can.secoc`) to the codec's messages: it
verifies the frames a node receives and signs the ones it sends, each message with its own key
derived from the master key (:mod:`rpic_can.keys`), and it sends each of its messages' sync
frames on the message's sync id (:func:`sync_id`, the data id + 0x400) about once a second.

The daemon uses it in its shell, not in the loop: received frames are verified on the receive
thread as they arrive and the loop gets the authentic 8-byte PDUs (and the list of what was
dropped, and why), so a journal replays without any key; what the loop sends is signed on its
way to the bus. The simulated vehicle ECU uses it the same way for the frames it sends and the
torque requests it receives.

Its state — the last freshness value accepted from each sender and the counter of each message
it sends — is a small JSON document (:meth:`SecureLink.state`) kept in the unit's state
directory (``security.state_path``) and restored at start.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Final

import can

from rpic_can.codec import Codec, Reason
from rpic_can.keys import KeySlots, key_check_value
from rpic_can.secoc import (
    FreshnessCounter,
    SecuredLayout,
    SecurityConfig,
    Signer,
    Verifier,
)

__all__ = ["SYNC_ID_OFFSET", "SecureLink", "fd_message", "sync_id"]

SYNC_ID_OFFSET: Final = 0x400
"""A message's sync frames go on its arbitration id plus this (11-bit ids end at 0x7FF)."""

STATE_VERSION: Final = 1


def sync_id(frame_id: int) -> int:
    """The arbitration id of ``frame_id``'s sync frames.

    Raises:
        ValueError: the sync id would not be an 11-bit id.
    """
    out = frame_id + SYNC_ID_OFFSET
    if not 0 <= frame_id < SYNC_ID_OFFSET or out > 0x7FF:
        raise ValueError(f"frame_id: {frame_id:#x} has no 11-bit sync id (+{SYNC_ID_OFFSET:#x})")
    return out


def fd_message(arbitration_id: int, data: bytes) -> can.Message:
    """A secured frame as python-can sends it: CAN FD with bit-rate switching, 11-bit id."""
    return can.Message(
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
    )


class SecureLink:
    """Verify what a node receives, sign what it sends (module docstring).

    Args:
        config: the ``[security]`` settings.
        codec: the catalogue (message ids, data ids, cycle times).
        keys: the master key slots; each message's keys are derived from them.
        receives: the messages this node receives (verified); their sync ids are received too.
        sends: the messages this node sends (signed, with their syncs).
        state: a :meth:`state` document of an earlier run, or None.

    Raises:
        ValueError: an unknown message name, or a state document that is not usable (naming
            the field).
    """

    def __init__(
        self,
        config: SecurityConfig,
        codec: Codec,
        keys: KeySlots,
        *,
        receives: Sequence[str],
        sends: Sequence[str],
        state: Mapping[str, Any] | None = None,
    ) -> None:
        self.config = config
        self.layout = SecuredLayout.of(config)
        self.key_check_values = tuple(key_check_value(k) for k in keys.all)
        """The master key slots' check values, current first (for the log; never a key)."""
        specs = {spec.name: spec for spec in codec.specs}
        unknown = [n for n in (*receives, *sends) if n not in specs]
        if unknown:
            raise ValueError(f"messages: {unknown} are not in the catalogue")
        received = [specs[n] for n in receives]
        self._data_ids = {s.frame_id: s.data_id for s in received}
        self._sync_ids = {sync_id(s.frame_id): s.frame_id for s in received}
        self.verifier = Verifier(
            config,
            {s.frame_id: keys.derived(s.name) for s in received},
            self._data_ids,
            {s.frame_id: 1.0 / s.period_s + 1.0 / config.sync_period_s for s in received},
        )
        saved = dict(state or {})
        if saved and saved.get("version") != STATE_VERSION:
            raise ValueError(f"version: expected {STATE_VERSION}, got {saved.get('version')!r}")
        floors = saved.get("received", {})
        counters = saved.get("sent", {})
        if not isinstance(floors, dict) or not isinstance(counters, dict):
            raise ValueError("received, sent: expected JSON objects")
        self.verifier.restore(floors)
        self._signers: dict[int, tuple[int, Signer, FreshnessCounter]] = {}
        for name in sends:
            spec = specs[name]
            value = counters.get(name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**64
            ):
                raise ValueError(f"sent.{name}: expected a 64-bit counter, got {value!r}")
            counter = FreshnessCounter(value, config.counter_reserve)
            signer = Signer(keys.derived(name)[0], self.layout)
            self._signers[spec.frame_id] = (spec.data_id, signer, counter)
        self._names = {specs[n].frame_id: n for n in sends}
        self._next_sync_s = -math.inf

    # -------------------------------------------------------------- receive
    @property
    def receive_ids(self) -> tuple[int, ...]:
        """Every arbitration id this node must receive: its messages' and their syncs'."""
        return (*self._data_ids, *self._sync_ids)

    def receive(self, arbitration_id: int, data: bytes, now_s: float) -> bytes | Reason | None:
        """One received frame: the authentic PDU of a genuine data frame, None for a genuine
        sync (consumed here), or the :class:`~rpic_can.codec.Reason` it was dropped for.
        Frames on ids this link does not secure are returned as they are (the caller's
        catalogue decides about them)."""
        target = self._sync_ids.get(arbitration_id)
        if target is not None:
            verdict = self.verifier.verify_sync(target, data, now_s)
            return None if verdict.reason is None else Reason(verdict.reason)
        if arbitration_id not in self._data_ids:
            return bytes(data)
        verdict = self.verifier.verify(arbitration_id, data, now_s)
        if verdict.reason is None and verdict.pdu is not None:
            return verdict.pdu
        return Reason(verdict.reason or "mac")

    def dropped(self, arbitration_id: int) -> Mapping[str, int]:
        """What was dropped from ``arbitration_id`` (a data id), by reason."""
        return self.verifier.counts(arbitration_id)

    # -------------------------------------------------------------- send
    def secure(self, arbitration_id: int, pdu: bytes) -> bytes:
        """The secured frame of one of this node's messages (its next freshness value).

        Raises:
            KeyError: ``arbitration_id`` is not a message this node sends.
        """
        data_id, signer, counter = self._signers[arbitration_id]
        return signer.secure(data_id, pdu, counter.next())

    def syncs_due(self, now_s: float) -> list[tuple[int, bytes]]:
        """The sync frames to send now — every message's, once each ``sync_period_s`` (and at
        the first call) — as ``(arbitration id, data)``. A sync takes the message's next
        freshness value, so a receiver moves to it and the frames after it are newer."""
        if now_s < self._next_sync_s:
            return []
        self._next_sync_s = now_s + self.config.sync_period_s
        return [
            (sync_id(frame_id), signer.secure_sync(data_id, counter.next()))
            for frame_id, (data_id, signer, counter) in self._signers.items()
        ]

    @property
    def save_due(self) -> bool:
        """A send counter has used half its reserve since its last save: save the state."""
        return any(counter.save_due for _, _, counter in self._signers.values())

    # -------------------------------------------------------------- state
    def state(self) -> dict[str, Any]:
        """What to keep across restarts (the module docstring); call :meth:`saved` once it is
        written."""
        return {
            "version": STATE_VERSION,
            "received": self.verifier.state(),
            "sent": {self._names[i]: c.to_save for i, (_, _, c) in self._signers.items()},
        }

    def saved(self, sent: Iterable[str] | None = None) -> None:
        """Say the state was written (the send counters start their reserve again)."""
        for frame_id, (_, _, counter) in self._signers.items():
            if sent is None or self._names[frame_id] in sent:
                counter.saved()
