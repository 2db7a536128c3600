"""The reference drives whose journals pin the loop's behaviour (openpilot's process replay).

Each drive is a few simulated seconds through :func:`sim.closed_loop.simulate` with the default
configuration, written as a tick journal. The journals are committed under ``tests/refs/``
(gzipped) and ``tests/test_pinned_replay.py`` replays them through the current
:class:`~rpic_can.loop.ControlLoop` on every test run: any difference in a request, a status
frame or a decision fails, naming the first tick. When a change of behaviour is intended,
regenerate them on purpose with ``python3 dev.py update-refs`` and say in the commit why the
behaviour changed.

``python -m sim.reference_drives DIR`` writes every drive's journal into DIR.
"""

from __future__ import annotations

import argparse
import gzip
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from rpic_can.config import ServiceConfig
from sim.closed_loop import simulate
from sim.ecu import DriverEvent, DriverScript, SensorAttack

__all__ = ["REFERENCE_DRIVES", "ReferenceDrive", "reference_path", "write_reference"]

_CRUISE: Final = (
    DriverEvent(0.2, driver_speed_mps=15.0),
    DriverEvent(1.0, engage=True, set_speed_mps=17.0),
    DriverEvent(4.0, set_speed_mps=15.0),
)
"""Drive by hand at 15 m/s, engage at 1 s for 17 m/s, then a step down to 15 m/s."""


@dataclass(frozen=True)
class ReferenceDrive:
    """One pinned drive: what happens, and what its journal must show to be worth pinning.

    Attributes:
        name: file stem under ``tests/refs/``.
        what: one line for the test report.
        script: the driver and the road.
        duration_s: simulated seconds (short: a journal is ~40 kB per second before gzip).
        attacks: lying sensors.
        stall_s: deadline time (s) → how late that tick starts (s): an overloaded machine.
    """

    name: str
    what: str
    script: DriverScript
    duration_s: float = 6.0
    attacks: tuple[SensorAttack, ...] = ()
    stall_s: Callable[[float], float] | None = None


def _overrun_flood(deadline_s: float) -> float:
    """From 2 s to 3 s every tenth tick starts 35 ms late (three deadlines skipped), and the
    tick due at 3.5 s starts 150 ms late (past ``loop.overrun_fault_s``: LOOP_OVERRUN)."""
    k = round(deadline_s * 100)
    if 200 <= k < 300 and k % 10 == 0:
        return 0.035
    return 0.15 if k == 350 else 0.0


REFERENCE_DRIVES: Final = {
    d.name: d
    for d in (
        ReferenceDrive(
            "no_attack",
            "engage, accelerate to 17 m/s, step down to 15 m/s; honest sensors",
            DriverScript(initial_speed_mps=15.0, events=_CRUISE),
        ),
        ReferenceDrive(
            "biased_wheel",
            "the cruise drive with the front-left wheel 2 m/s high from 2 s",
            DriverScript(initial_speed_mps=15.0, events=_CRUISE),
            attacks=(SensorAttack("FL", "bias", 2.0, 2.0),),
        ),
        ReferenceDrive(
            "ramping_gnss",
            "the cruise drive with the GNSS speed ramping away at 1 m/s per s from 1.5 s",
            DriverScript(initial_speed_mps=15.0, events=_CRUISE),
            attacks=(SensorAttack("GNSS", "ramp", 1.0, 1.5),),
        ),
        ReferenceDrive(
            "overrun_flood",
            "the cruise drive on a loaded machine: skipped deadlines, LOOP_OVERRUN, re-engage",
            DriverScript(
                initial_speed_mps=15.0, events=(*_CRUISE[:2], DriverEvent(4.5, engage=True))
            ),
            stall_s=_overrun_flood,
        ),
        ReferenceDrive(
            "brake_disengage",
            "the cruise drive, braked at 3 s (disengages), resumed at 4.5 s",
            DriverScript(
                initial_speed_mps=15.0,
                events=(
                    *_CRUISE[:2],
                    DriverEvent(3.0, brake_s=0.5),
                    DriverEvent(4.5, resume=True),
                ),
            ),
        ),
    )
}
"""The pinned drives, by name."""


def reference_path(directory: Path, name: str) -> Path:
    """Where drive ``name``'s journal lives in ``directory``."""
    return Path(directory) / f"{name}.jsonl.gz"


def write_reference(drive: ReferenceDrive, directory: Path) -> Path:
    """Run ``drive`` and write its journal, gzipped, into ``directory``; returns the path.

    Deterministic except for the header's run id, start time and versions.
    """
    target = reference_path(directory, drive.name)
    with tempfile.TemporaryDirectory(prefix="rpic-ref-") as tmp:
        plain = Path(tmp) / "journal.jsonl"
        simulate(
            ServiceConfig(),
            drive.script,
            drive.duration_s,
            attacks=drive.attacks,
            stall_s=drive.stall_s,
            journal=plain,
        )
        with plain.open("rb") as src, gzip.GzipFile(target, "wb", mtime=0) as dst:
            shutil.copyfileobj(src, dst)
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sim.reference_drives",
        description="Write the reference drives' journals (python3 dev.py update-refs).",
    )
    parser.add_argument("directory", type=Path, help="where to write them (tests/refs)")
    args = parser.parse_args(argv)
    if not args.directory.is_dir():
        parser.error(f"{args.directory}: not a directory")
    for drive in REFERENCE_DRIVES.values():
        path = write_reference(drive, args.directory)
        print(f"{path}: {drive.what} ({path.stat().st_size / 1024:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
