"""Why a CAN bus did not open, in words a user can act on (the service and the simulator's
tools say it the same way)."""

from __future__ import annotations

import errno

__all__ = ["bus_open_reason"]


def bus_open_reason(error: BaseException, channel: str) -> str:
    """The error's own text, with what it means when the kernel gave it: no SocketCAN in this
    kernel (``EAFNOSUPPORT``), or no network interface of that name (``ENODEV``, with how to
    make a virtual one)."""
    reason = str(error) or type(error).__name__
    if isinstance(error, OSError) and error.errno == errno.EAFNOSUPPORT:
        reason += " (this kernel has no SocketCAN support)"
    elif isinstance(error, OSError) and error.errno == errno.ENODEV:
        reason += f" (no network interface {channel!r}; for a virtual one: "
        reason += f"ip link add dev {channel} type vcan && ip link set up {channel})"
    return reason
