"""rpic_can — resilient parameter-invariant cruise control over SocketCAN.

The numeric core (:mod:`rpic_can.fusion`, :mod:`rpic_can.design`, :mod:`rpic_can.control`)
is pure: no CAN, I/O or clock, so the simulator, the daemon and the tests drive the same code.
"""

__version__ = "0.1.0"
