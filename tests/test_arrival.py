"""A frame's arrival is the kernel's receive time (rpic_can.arrival), so a frame that waited in
the bus socket while the reader thread ran behind keeps its age, and validity sees it old."""

from __future__ import annotations

import can
import pytest

from rpic_can.arrival import WAIT_EDGES_S, SocketWaits, arrival
from rpic_can.codec import Codec
from rpic_can.service import _FrameQueue
from rpic_can.validity import Receiver

WALL_MINUS_MONOTONIC_S = 1.7e9  # the wall clock is the epoch's, the monotonic one the boot's


def test_a_frame_that_waited_is_stamped_when_the_kernel_received_it() -> None:
    came = arrival(100.0, 100.0 + WALL_MINUS_MONOTONIC_S, 99.2 + WALL_MINUS_MONOTONIC_S)
    assert came.stamp_s == pytest.approx(99.2)
    assert came.waited_s == pytest.approx(0.8)


@pytest.mark.parametrize(
    ("kernel_wall_s", "why"),
    [
        (None, "no kernel stamp"),
        (float("nan"), "a stamp that is not a number"),
        (WALL_MINUS_MONOTONIC_S + 100.5, "the wall clock stepped back after the kernel's stamp"),
        (WALL_MINUS_MONOTONIC_S + 100.0 - 61.0, "the wall clock stepped forward a minute"),
    ],
)
def test_without_a_plausible_kernel_stamp_a_frame_arrived_when_it_was_read(
    kernel_wall_s: float | None, why: str
) -> None:
    came = arrival(100.0, 100.0 + WALL_MINUS_MONOTONIC_S, kernel_wall_s)
    assert (came.stamp_s, came.waited_s) == (100.0, None), why


def test_a_wall_clock_slewed_by_a_few_ms_is_no_wait() -> None:
    came = arrival(100.0, 100.0 + WALL_MINUS_MONOTONIC_S, 100.004 + WALL_MINUS_MONOTONIC_S)
    assert (came.stamp_s, came.waited_s) == (100.0, 0.0)


def test_the_wait_histogram_bounds_its_quantiles_and_says_them() -> None:
    waits = SocketWaits()
    for _ in range(98):
        waits.add(0.0004)
    waits.add(0.15)
    waits.add(2.5)
    waits.add(None)
    assert waits.stamped == 100 and waits.unstamped == 1
    assert waits.quantile_bound_s(0.5) == WAIT_EDGES_S[0]
    assert waits.quantile_bound_s(0.99) == 0.2  # the bin of 0.15 s
    assert waits.quantile_bound_s(1.0) == 5.0  # the bin of 2.5 s
    assert waits.longest_s == 2.5
    line = waits.describe()
    assert line == (
        "frames waited in the bus socket: p50 <= 1 ms, p99 <= 200 ms, longest 2500.0 ms, "
        "over 100 frames; 1 without a plausible stamp"
    )
    waits.add(30.0)  # past the last edge: the open bin's bound is the longest wait
    assert waits.quantile_bound_s(1.0) == 30.0
    with pytest.raises(ValueError, match="q: a quantile must be in"):
        waits.quantile_bound_s(0.0)
    assert SocketWaits().describe().endswith("no frame had a kernel receive time")


def wheel_frame(codec: Codec, counter: int, kernel_wall_s: float) -> can.Message:
    data = codec.encode("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 14.0, "SPEED_FR": 14.0}, counter)
    return can.Message(
        arbitration_id=codec.spec("WHEEL_SPEEDS_FRONT").frame_id,
        data=data,
        is_extended_id=False,
        timestamp=kernel_wall_s,
    )


def test_the_reader_stamps_a_socketcan_frame_with_its_kernel_time_and_validity_sees_it_old() -> (
    None
):
    codec = Codec()
    mono, wall = [50.0], [50.0 + WALL_MINUS_MONOTONIC_S]
    queue = _FrameQueue(lambda: mono[0], kernel_stamps=True, wall_clock=lambda: wall[0])
    # Two frames the kernel received at 49.0 s and 49.01 s, read by a thread 1 s behind.
    queue.on_message_received(wheel_frame(codec, 0, 49.0 + WALL_MINUS_MONOTONIC_S))
    queue.on_message_received(wheel_frame(codec, 1, 49.01 + WALL_MINUS_MONOTONIC_S))
    stamps = [t for _, _, t in queue.frames]
    assert stamps == [pytest.approx(49.0), pytest.approx(49.01)]
    assert queue.waits.stamped == 2 and queue.waits.longest_s == pytest.approx(1.0)
    receiver = Receiver(codec)
    for arbitration_id, data, stamp in queue.frames:
        assert receiver.feed(arbitration_id, data, stamp) is None
    stale_after_s = receiver.config.stale_periods * codec.spec("WHEEL_SPEEDS_FRONT").period_s
    assert stale_after_s < 1.0  # the wait is longer than the message may be old
    status = receiver.evaluate(50.0).messages["WHEEL_SPEEDS_FRONT"]
    assert status.received_s == pytest.approx(49.01) and not status.fresh
    # Stamped when read (as before), the same frames would have looked fresh.
    naive = _FrameQueue(lambda: mono[0])
    naive.on_message_received(wheel_frame(codec, 2, 49.0 + WALL_MINUS_MONOTONIC_S))
    assert [t for _, _, t in naive.frames] == [50.0] and naive.waits.stamped == 0


def test_frames_that_arrived_before_the_first_tick_never_reach_the_loop() -> None:
    """A restarted daemon opens its socket while the car drives: what arrived before its first
    deadline (here 2 s of start-up) is dropped, queued or still in the socket, and counted;
    tick 0 gets only frames from its start on (it decoded the whole backlog, and latched
    LOOP_OVERRUN, on every restart in the VM). The waits start over with the loop."""
    codec = Codec()
    mono, wall = [50.0], [50.0 + WALL_MINUS_MONOTONIC_S]
    queue = _FrameQueue(lambda: mono[0], kernel_stamps=True, wall_clock=lambda: wall[0])
    queue.on_message_received(wheel_frame(codec, 0, 48.0 + WALL_MINUS_MONOTONIC_S))
    queue.on_message_received(wheel_frame(codec, 1, 49.0 + WALL_MINUS_MONOTONIC_S))
    assert len(queue.frames) == 2 and queue.waits.longest_s == pytest.approx(2.0)
    assert queue.start_at(50.0) == 2
    assert not queue.frames and queue.waits.stamped == 0
    # The reader, behind, reads the rest of the start-up backlog, then the first tick's frame.
    queue.on_message_received(wheel_frame(codec, 2, 49.99 + WALL_MINUS_MONOTONIC_S))
    mono[0], wall[0] = 50.02, 50.02 + WALL_MINUS_MONOTONIC_S
    queue.on_message_received(wheel_frame(codec, 3, 50.01 + WALL_MINUS_MONOTONIC_S))
    assert [t for _, _, t in queue.frames] == [pytest.approx(50.01)]
    assert queue.discarded == 3
    assert queue.waits.stamped == 1 and queue.waits.longest_s == pytest.approx(0.01)
    # Stamped when read (python-can's virtual bus): what was read before the start is dropped.
    naive = _FrameQueue(lambda: mono[0])
    naive.on_message_received(wheel_frame(codec, 4, 0.0))
    assert naive.start_at(50.03) == 1 and not naive.frames
    mono[0] = 50.04
    naive.on_message_received(wheel_frame(codec, 5, 0.0))
    assert [t for _, _, t in naive.frames] == [50.04] and naive.discarded == 1
