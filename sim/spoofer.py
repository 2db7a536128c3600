"""A bus attacker without keys that impersonates the speed sensors, the powertrain and the
daemon itself (issue 14's ``spoof``).

It listens to the bus, and right after each genuine frame of a message it impersonates it sends
``copies`` frames of its own on the same id: the speeds moved by ``offset_mps``; the torque the
powertrain reports as applied (POWERTRAIN_STATUS, to the daemon) or the torque the daemon
requests (TORQUE_REQUEST, to the powertrain, made active) moved by ``torque_offset_nm``.
Everything a node without keys can get right, it gets right: the DBC is no secret, so the
payload is well formed, the E2E CRC matches, and the alive counter is the genuine one's
successor. On the classic profile its frames are therefore the ones the receiver takes — each
genuine frame after it looks like a repeated counter — and it takes over the fused speed. On
the secured profile it claims a freshness value ``lead`` frames ahead of the genuine frame's (a
fresh one even when it answers late: a stale one would be refused before its authenticator is
looked at), but it cannot compute the authenticator: it sends random bytes there.
"""

from __future__ import annotations

import contextlib
import secrets
import threading
import time
from collections.abc import Iterable

import can

from rpic_can.codec import COUNTER_MODULUS, Codec
from rpic_can.secoc import SecuredLayout
from rpic_can.secure_bus import fd_message

__all__ = ["SPEED_SIGNALS", "TARGETS", "TORQUE_SIGNALS", "Spoofer"]

SPEED_SIGNALS = {
    "WHEEL_SPEEDS_FRONT": ("SPEED_FL", "SPEED_FR"),
    "WHEEL_SPEEDS_REAR": ("SPEED_RL", "SPEED_RR"),
    "GNSS_SPEED": ("GNSS_SPEED",),
}
"""The speed signals of each message the spoofer rewrites (m/s)."""

TORQUE_SIGNALS = {
    "POWERTRAIN_STATUS": ("APPLIED_TORQUE",),
    "TORQUE_REQUEST": ("TORQUE_REQUEST",),
}
"""The torque signals of each message the spoofer rewrites (N·m)."""

TARGETS = (*SPEED_SIGNALS, *TORQUE_SIGNALS)
"""Every message the spoofer can impersonate."""


class Spoofer(can.Listener):
    """Send lies right behind each genuine speed frame (module docstring).

    Args:
        bus: where to send (its own handle on the bus the frames are heard on).
        offset_mps: added to every speed it rewrites, m/s.
        torque_offset_nm: added to every torque it rewrites, N·m (a forged TORQUE_REQUEST is
            always active: the genuine request plus this).
        copies: frames sent per genuine frame (3: three times the sensors' rate).
        ramp_s: the lie grows from 0 to ``offset_mps`` over this long from the first frame the
            spoofer hears (a step of all five sensors at once is a jump no car makes: the
            daemon's estimator faults on it), s; 0: at once.
        lead: secured profile: how many frames ahead of the genuine frame's freshness its
            first forged frame claims to be (the next ones count on from there). Far enough
            ahead to be fresh even when the spoofer answers late (in the emulated VM it lagged
            by more than 8 frames), and within the receiver's acceptance window.
        max_age_s: a genuine frame heard longer ago than this (by its bus timestamp, s) is not
            answered: an attacker answers the traffic it hears, and its answer to a stale frame
            would only be refused as ``freshness`` (a tool's artefact: a low-priority spoofer in
            the VM fell 2 s behind and 90 of its answers counted so). Counted in
            :attr:`stale`.
        layout: the secured profile's layout, or None for the classic profile.
        messages: the messages to impersonate, from :data:`TARGETS` (default: all four wheels
            and the GNSS).

    Raises:
        ValueError: a message it cannot impersonate, or a copies count below 1.
    """

    def __init__(
        self,
        bus: can.BusABC,
        offset_mps: float,
        *,
        copies: int = 3,
        layout: SecuredLayout | None = None,
        messages: Iterable[str] = tuple(SPEED_SIGNALS),
        ramp_s: float = 0.0,
        lead: int = 100,
        torque_offset_nm: float = 0.0,
        max_age_s: float = 1.0,
    ) -> None:
        names = tuple(messages)
        unknown = [n for n in names if n not in TARGETS]
        if unknown or not names:
            raise ValueError(f"messages: expected some of {', '.join(TARGETS)}, got {names}")
        if copies < 1:
            raise ValueError(f"copies: must be at least 1, got {copies}")
        self.bus = bus
        self.offset_mps = offset_mps
        self.torque_offset_nm = torque_offset_nm
        self.ramp_s = ramp_s
        self.lead = lead
        self._first_s: float | None = None
        self.copies = copies
        self.layout = layout
        self.codec = Codec()
        self._targets = {self.codec.spec(name).frame_id: name for name in names}
        self._lock = threading.Lock()
        self.sent = 0
        """Frames sent so far."""
        self.sent_by_message: dict[str, int] = dict.fromkeys(names, 0)
        """Frames sent so far, by message name."""
        self.max_age_s = max_age_s
        self.stale = 0
        """Genuine frames not answered because they were older than ``max_age_s``."""

    def on_message_received(self, msg: can.Message) -> None:
        name = self._targets.get(msg.arbitration_id)
        if name is None or msg.is_error_frame or msg.is_remote_frame:
            return
        if msg.timestamp and time.time() - msg.timestamp > self.max_age_s:
            self.stale += 1
            return
        data = bytes(msg.data)
        try:
            frame = self.codec.decode(msg.arbitration_id, data[:8])
        except ValueError:
            return  # not a frame it can read (one of its own it hears back, say)
        signals = dict(frame.signals)
        now = time.monotonic()
        if self._first_s is None:
            self._first_s = now
        share = 1.0 if self.ramp_s <= 0.0 else min(1.0, (now - self._first_s) / self.ramp_s)
        if name in SPEED_SIGNALS:
            rewrites, offset = SPEED_SIGNALS[name], share * self.offset_mps
        else:
            rewrites, offset = TORQUE_SIGNALS[name], share * self.torque_offset_nm
        if name == "TORQUE_REQUEST":
            signals["REQUEST_ACTIVE"] = 1
        low, high, _ = self.codec.signal_range(name, rewrites[0])
        for signal in rewrites:
            signals[signal] = min(max(float(signals[signal]) + offset, low), high)
        for k in range(self.copies):
            counter = (frame.counter + 1 + k) % COUNTER_MODULUS
            pdu = self.codec.encode(name, signals, counter)
            if self.layout is not None:
                forged = fd_message(msg.arbitration_id, self._secured(pdu, data, k))
            else:
                forged = can.Message(
                    arbitration_id=msg.arbitration_id, data=pdu, is_extended_id=False
                )
            with contextlib.suppress(can.CanError):
                self.bus.send(forged, timeout=0.01)
                with self._lock:
                    self.sent += 1
                    self.sent_by_message[name] += 1

    def _secured(self, pdu: bytes, genuine: bytes, k: int) -> bytes:
        """``pdu`` with the genuine frame's freshness plus ``lead + k`` and a random
        authenticator."""
        layout = self.layout
        assert layout is not None
        start = 8
        fv = int.from_bytes(genuine[start : start + layout.fv_bytes], "big")
        fv = (fv + self.lead + k) % (1 << layout.freshness_bits)
        body = pdu + fv.to_bytes(layout.fv_bytes, "big") + secrets.token_bytes(layout.mac_bytes)
        return body + bytes(layout.length - len(body))
