"""The one background writer the loop's sinks share (the tick journal, telemetry).

The control loop must never wait for a disk or a viewer. A :class:`BatchWorker` gives it a
bounded in-memory queue it appends to under a short lock (:meth:`BatchWorker.put`, never
blocking on I/O, never raising), and one daemon thread that wakes every ``period_s`` (or when
told to), takes everything queued and hands it to the sink's ``handle`` in one batch, in order.
What happens when the queue is full is the sink's choice: ``drop_oldest`` (telemetry: the
newest data matters, the drops are counted) or ``refuse`` (the journal: a gap in it would make
the replay lie, so it stops instead; :meth:`BatchWorker.put` says so and ``force`` still queues
the record that says why). :meth:`BatchWorker.close` hands over the rest and waits for the
thread.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Generic, Literal, TypeVar

__all__ = ["BatchWorker", "Overflow"]

T = TypeVar("T")
Overflow = Literal["drop_oldest", "refuse"]


class BatchWorker(Generic[T]):
    """A bounded queue drained in batches by one thread (see the module docstring).

    Args:
        name: the thread's name.
        handle: called in the thread with each batch (possibly empty: it is called every
            period, so a sink can do periodic work); it should not raise (an exception ends
            the thread and is the sink's to prevent).
        period_s: how often the thread wakes at least (s, > 0).
        capacity: records queued at most (≥ 1).
        overflow: what :meth:`put` does when the queue is full.
    """

    def __init__(
        self,
        name: str,
        handle: Callable[[list[T]], None],
        *,
        period_s: float,
        capacity: int,
        overflow: Overflow,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s: must be > 0, got {period_s}")
        if capacity < 1:
            raise ValueError(f"capacity: must be >= 1, got {capacity}")
        if overflow not in ("drop_oldest", "refuse"):
            raise ValueError(f"overflow: expected 'drop_oldest' or 'refuse', got {overflow!r}")
        self._name = name
        self._handle = handle
        self._period_s = period_s
        self._capacity = capacity
        self._overflow = overflow
        self._queue: deque[T] = deque()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._thread: threading.Thread | None = None
        self.dropped = 0
        """Records dropped (``drop_oldest``) or refused (``refuse``) because the queue was full."""

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    @property
    def pending(self) -> int:
        """Records queued and not yet handed to ``handle``."""
        return len(self._queue)

    def put(self, item: T, *, force: bool = False) -> bool:
        """Queue ``item`` (the loop's side: a short lock, no I/O, never raises).

        Returns False when the queue was full and ``item`` was refused (``refuse``); with
        ``drop_oldest`` the oldest record goes instead and this returns True. ``force`` queues
        it beyond the capacity (the record that says why a sink stopped).
        """
        with self._lock:
            if force or len(self._queue) < self._capacity:
                self._queue.append(item)
                return True
            self.dropped += 1
            if self._overflow == "refuse":
                return False
            self._queue.popleft()
            self._queue.append(item)
            return True

    def wake(self) -> None:
        """Have the thread take the queue now rather than at its next period."""
        self._wake.set()

    def discard(self) -> None:
        """Forget what is queued (a sink that failed)."""
        with self._lock:
            self._queue.clear()

    def close(self, timeout_s: float | None = None) -> bool:
        """Hand the rest to ``handle`` (one last batch) and wait for the thread (at most
        ``timeout_s``; None: as long as it takes). False if it had not finished by then."""
        with self._lock:
            self._closing = True
        self._wake.set()
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            self._wake.wait(self._period_s)
            self._wake.clear()
            with self._lock:
                batch = list(self._queue)
                self._queue.clear()
                closing = self._closing
            self._handle(batch)
            if closing:
                return
