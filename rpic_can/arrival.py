"""When a received frame arrived: the kernel's receive time, on the loop's monotonic clock.

The service's reader thread takes frames off the bus socket and stamps them; validity judges a
message's freshness, and fusion compensates a measurement's age, by that stamp. A reader thread
that falls behind (a busy machine, a flood) takes frames from the socket's queue late; stamped
with the time the thread got to them, frames seconds old would look fresh, and the controller
would act on a car seconds in the past without any check noticing. So the stamp is the time the
kernel received the frame: SocketCAN gives it (``SO_TIMESTAMPNS``, python-can's
``Message.timestamp``) on the wall clock, and :func:`arrival` moves it onto the monotonic clock
by the wait the two clocks measure together.

:class:`SocketWaits` keeps how long frames waited, for the stop log: a reader that runs behind
is then a figure, not a guess. Pure: every time is an argument.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import NamedTuple

MAX_PLAUSIBLE_WAIT_S = 60.0
"""Longest wait (s) taken as a wait: beyond it (or below −CLOCK_TOLERANCE_S) the wall clock
stepped between the kernel's stamp and the reader's, and the frame is stamped when it was read."""

CLOCK_TOLERANCE_S = 0.01
"""A wait this far below zero (s) is a wall clock slewed in the meantime: taken as no wait."""


class Arrival(NamedTuple):
    """A frame's arrival: ``stamp_s`` on the monotonic clock; ``waited_s`` how long it sat in the
    socket's queue (None when the kernel's stamp was missing or implausible). A named tuple: one
    is made per received frame, on the reader thread."""

    stamp_s: float
    waited_s: float | None


def arrival(read_monotonic_s: float, read_wall_s: float, kernel_wall_s: float | None) -> Arrival:
    """The arrival of a frame read at ``read_monotonic_s`` / ``read_wall_s`` (the two clocks, s,
    read together) that the kernel stamped ``kernel_wall_s`` (wall clock s; None or not finite:
    no stamp). Without a plausible stamp the frame arrived when it was read."""
    if kernel_wall_s is None or not math.isfinite(kernel_wall_s):
        return Arrival(read_monotonic_s, None)
    waited = read_wall_s - kernel_wall_s
    if not -CLOCK_TOLERANCE_S <= waited <= MAX_PLAUSIBLE_WAIT_S:
        return Arrival(read_monotonic_s, None)
    waited = max(0.0, waited)
    return Arrival(read_monotonic_s - waited, waited)


WAIT_EDGES_S = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
"""Upper edges of the wait histogram's bins, s (the last bin is open)."""


@dataclass
class SocketWaits:
    """How long received frames waited in the bus socket before the reader took them."""

    counts: list[int] = field(default_factory=lambda: [0] * (len(WAIT_EDGES_S) + 1))
    longest_s: float = 0.0
    unstamped: int = 0
    """Frames without a plausible kernel stamp (stamped when read)."""

    def add(self, waited_s: float | None) -> None:
        """Count one frame's wait (s; None: it had no plausible stamp)."""
        if waited_s is None:
            self.unstamped += 1
            return
        self.counts[bisect.bisect_left(WAIT_EDGES_S, waited_s)] += 1
        self.longest_s = max(self.longest_s, waited_s)

    @property
    def stamped(self) -> int:
        """Frames whose wait is known."""
        return sum(self.counts)

    def quantile_bound_s(self, q: float) -> float:
        """An upper bound (s) on the ``q`` quantile (0 < q ≤ 1) of the known waits: the upper
        edge of the bin it falls in (the longest wait for the open bin); 0 with no frame.

        Raises:
            ValueError: ``q`` is not in (0, 1].
        """
        if not 0.0 < q <= 1.0:
            raise ValueError(f"q: a quantile must be in (0, 1], got {q!r}")
        total = self.stamped
        if total == 0:
            return 0.0
        need = math.ceil(q * total)
        seen = 0
        for index, count in enumerate(self.counts[: len(WAIT_EDGES_S)]):
            seen += count
            if seen >= need:
                return WAIT_EDGES_S[index]
        return self.longest_s  # in the open bin past the last edge

    def describe(self) -> str:
        """One line for the stop log."""
        if self.stamped == 0:
            known = "no frame had a kernel receive time"
        else:
            known = (
                f"p50 <= {self.quantile_bound_s(0.5) * 1e3:g} ms, "
                f"p99 <= {self.quantile_bound_s(0.99) * 1e3:g} ms, "
                f"longest {self.longest_s * 1e3:.1f} ms, over {self.stamped} frames"
            )
        extra = f"; {self.unstamped} without a plausible stamp" if self.unstamped else ""
        return f"frames waited in the bus socket: {known}{extra}"
