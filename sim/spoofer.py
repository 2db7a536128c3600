"""A bus attacker without keys that impersonates the speed sensors (issue 14's ``spoof``).

It listens to the bus, and right after each genuine speed frame it sends ``copies`` frames of
its own on the same id, with the speeds moved by ``offset_mps``. Everything a node without keys
can get right, it gets right: the DBC is no secret, so the payload is well formed, the E2E CRC
matches, and the alive counter is the genuine one's successor. On the classic profile its frames
are therefore the ones the receiver takes — each genuine frame after it looks like a repeated
counter — and it takes over the fused speed. On the secured profile it claims a freshness
value ``lead`` frames ahead of the genuine frame's (a fresh one even when it answers late: a
stale one would be refused before its authenticator is looked at), but it cannot compute the
authenticator: it sends random bytes there.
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

__all__ = ["SPEED_SIGNALS", "Spoofer"]

SPEED_SIGNALS = {
    "WHEEL_SPEEDS_FRONT": ("SPEED_FL", "SPEED_FR"),
    "WHEEL_SPEEDS_REAR": ("SPEED_RL", "SPEED_RR"),
    "GNSS_SPEED": ("GNSS_SPEED",),
}
"""The speed signals of each message the spoofer rewrites."""


class Spoofer(can.Listener):
    """Send lies right behind each genuine speed frame (module docstring).

    Args:
        bus: where to send (its own handle on the bus the frames are heard on).
        offset_mps: added to every speed it rewrites, m/s.
        copies: frames sent per genuine frame (3: three times the sensors' rate).
        ramp_s: the lie grows from 0 to ``offset_mps`` over this long from the first frame the
            spoofer hears (a step of all five sensors at once is a jump no car makes: the
            daemon's estimator faults on it), s; 0: at once.
        lead: secured profile: how many frames ahead of the genuine frame's freshness its
            first forged frame claims to be (the next ones count on from there). Far enough
            ahead to be fresh even when the spoofer answers late (in the emulated VM it lagged
            by more than 8 frames), and within the receiver's acceptance window.
        layout: the secured profile's layout, or None for the classic profile.
        messages: the messages to impersonate (default: all four wheels and the GNSS).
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
    ) -> None:
        self.bus = bus
        self.offset_mps = offset_mps
        self.ramp_s = ramp_s
        self.lead = lead
        self._first_s: float | None = None
        self.copies = copies
        self.layout = layout
        self.codec = Codec()
        self._targets = {self.codec.spec(name).frame_id: name for name in messages}
        self._lock = threading.Lock()
        self.sent = 0
        """Frames sent so far."""

    def on_message_received(self, msg: can.Message) -> None:
        name = self._targets.get(msg.arbitration_id)
        if name is None or msg.is_error_frame or msg.is_remote_frame:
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
        offset = share * self.offset_mps
        low, high, _ = self.codec.signal_range(name, SPEED_SIGNALS[name][0])
        for signal in SPEED_SIGNALS[name]:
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
