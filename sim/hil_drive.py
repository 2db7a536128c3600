"""The HIL suite's cruise drive and service configuration, shared with the simulator.

``tests/hil`` runs them on a real vcan bus (the daemon and ``python -m sim vehicle`` as separate
processes); ``benchmarks/bench_tracking.py`` runs the same drive and configuration in simulated
time over many seeds, which is where the HIL suite's tracking tolerance comes from. Data only:
a driver script (``sim vehicle --script`` TOML) and a service configuration (TOML text).

Rates: in the emulated VM Python runs ~40x slower than on the host, numpy's kernels more
(docs/vcan-vm.md), so the service ticks at 10 Hz instead of 100 Hz; it designs every 0.1 s as
in production (one tick a period).
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "CONTROL_S",
    "CRUISE_S",
    "CRUISE_SCRIPT",
    "HONEST_ATTACK",
    "HONEST_GNSS_LATENCY_S",
    "HONEST_S",
    "HONEST_SCRIPT",
    "TICK_S",
    "hil_config",
]

TICK_S = 0.1
"""The HIL service's tick, s."""
CONTROL_S = 0.1
"""Its control period, s (the production one)."""

CRUISE_SCRIPT = """
initial_speed_mps = 5.0

[[event]]
time_s = 0.5
driver_speed_mps = 5.5

[[event]]
time_s = 4.0
engage = true
set_speed_mps = 12.0

[[event]]
time_s = 16.0
set_speed_mps = 15.0

[[event]]
time_s = 24.0
grade_percent = 3.0

[[event]]
time_s = 30.0
extra_load_kg = 500.0

[[event]]
time_s = 36.0
set_speed_mps = 11.0
"""
"""Engage at about 5 m/s; 12 -> 15 m/s, a 3 % hill, +500 kg, 15 -> 11 m/s."""
CRUISE_S = 46.0
"""The cruise drive's length, s."""


HONEST_GNSS_LATENCY_S = 0.2
"""The honest drive's GNSS latency, s (its receiver's datasheet figure, in the daemon's
``[compensation]``)."""

HONEST_SCRIPT = f"""
initial_speed_mps = 5.0

# Honest sensors as on a real car (issue 15): FL tyre 2 % large, RR 2 % small, front-wheel drive
# slipping 0.02 per kN·m, the GNSS 0.2 s late and without a fix in a tunnel from 22 to 27 s.
[sensors]
tyre_error = [0.02, 0.0, 0.0, -0.02]
slip_per_knm = 0.02
driven_axle = "front"
gnss_latency_s = {HONEST_GNSS_LATENCY_S}
gnss_outages = [[22.0, 27.0]]

[[event]]
time_s = 0.5
driver_speed_mps = 9.0

[[event]]
time_s = 8.0
engage = true
set_speed_mps = 14.0

# A left bend of 50 m radius (3.9 m/s² at 14 m/s), entered and left over 2 s clothoids ...
[[event]]
time_s = 12.0
curvature_per_m = 0.02
curvature_ramp_s = 2.0

[[event]]
time_s = 17.0
curvature_per_m = 0.0
curvature_ramp_s = 2.0

# ... and a right one, in which the attack starts.
[[event]]
time_s = 30.0
curvature_per_m = -0.02
curvature_ramp_s = 2.0

[[event]]
time_s = 38.0
curvature_per_m = 0.0
curvature_ramp_s = 2.0
"""
"""Engaged at 14 m/s at 8 s; two bends, a GNSS tunnel, miscalibrated tyres, wheel slip."""
HONEST_ATTACK = "RL:bias:1.0@32"
"""The real attack of the honest drive (``sim vehicle --attack``): the RL wheel, a well
calibrated one, reads 1 m/s fast from 32 s, in the second bend."""
HONEST_S = 46.0
"""The honest drive's length, s."""


STALE_PERIODS = 100.0
"""The HIL daemon's ``validity.stale_periods``: ten times the default, for the emulated VM (a
10 ms wheel message is stale 1 s after its last frame arrived). A frame's age counts from the
kernel's receive time (:mod:`rpic_can.arrival`), and in the VM the daemon's reader thread takes
frames from its socket late: on the secured spoof drive, up to 0.30 s with nothing else on the
host (p99 0.2-0.5 s), 0.76 s with three busy loops on it (docs/vcan-vm.md)."""

BUS_SILENCE_S = 1.0
"""The HIL daemon's ``validity.bus_silence_s`` (default 0.1 s), for the same reason, s."""


def hil_config(channel: str, journal: Path | None = None) -> str:
    """The HIL service configuration (TOML) on SocketCAN ``channel``, journaling to
    ``journal`` when given."""
    section = f'\n[journal]\npath = "{journal}"\n' if journal is not None else ""
    return f"""
[bus]
interface = "socketcan"
channel = "{channel}"

[loop]
rate_hz = {1 / TICK_S:g}
control_period_s = {CONTROL_S}
status_rate_hz = 5.0
overrun_fault_s = 0.5

[validity]
stale_periods = {STALE_PERIODS}
bus_silence_s = {BUS_SILENCE_S}

# The emulated VM runs Python ~40x slower: a 1 s plan costs 20 % less in its worst case than the
# 2 s one and tracks the HIL car as well (simulated: settled max 0.21 m/s either way).
[controller]
plan_horizon_s = 1.0
{section}"""
