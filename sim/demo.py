"""``rpic-can demo``: the real service driving a simulated car on python-can's virtual bus.

One process, no hardware, no kernel support: the vehicle ECU (:mod:`sim.ecu`) runs in a thread
at 100 Hz on a ``virtual`` bus channel; the unmodified :class:`~rpic_can.service.CruiseService`
runs its loop on the same channel. The driver drives by hand for a few seconds (the controller
identifies the car from that), engages at 20 m/s, then meets a 4 % hill, a 600 kg load, a set
speed change and an accelerator override — none of which the service is told about. Ends with
a printed summary, an ``.rrd`` recording and a PNG (:mod:`sim.demo_figure`).

:meth:`Demo.stop` (safe from a signal handler: the CLI calls it on SIGINT and SIGTERM) ends the
drive early and cleanly — the service sends its inactive request and closes the recording — and
the summary and the figure of what was driven follow as after a full drive. Memory does not
grow with the drive's length (:mod:`sim.demo_trace`).
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import can

from rpic_can.config import ServiceConfig, TelemetryConfig
from rpic_can.cruise import TickResult
from rpic_can.journal import journal_path_problem
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService
from rpic_can.telemetry import RERUN_MISSING, rerun_available
from sim.demo_drive import (
    ATTACK_KINDS,
    ATTACK_START_S,
    SENSORS,
    DemoOptionError,
    attack_kind,
    demo_script,
    describe_attack,
    parse_attack,
)
from sim.demo_trace import DemoRecorder
from sim.ecu import DriverEvent, SensorAttack, VehicleEcu, realtime_in_background
from sim.ride import RideMetrics

__all__ = [
    "ATTACK_KINDS",
    "ATTACK_START_S",
    "SENSORS",
    "Demo",
    "DemoOptionError",
    "DemoOptions",
    "DemoSummary",
    "demo_options",
    "demo_script",
    "describe_attack",
    "parse_attack",
    "run_demo",
]

SETTLE_S = 3.0
"""Seconds after engagement, a set-speed change or an override excluded from the error."""

DEFAULT_OUT = Path("out/demo")

RRD_FOOTER_MAX_S = 300.0
"""Longest drive whose ``.rrd`` gets a footer (its chunk index, for fast random access), s.
rerun holds that index in memory until the file closes — measured 0.19 MB/s at 100 Hz, the
demo's largest growth — so a longer drive goes without (``rerun rrd optimize`` adds one)."""


def _event_label(e: DriverEvent) -> str:
    parts = []
    if e.engage:
        parts.append("engage")
    if e.resume:
        parts.append("resume")
    if e.cancel:
        parts.append("cancel")
    if e.set_speed_mps is not None:
        parts.append(f"set {e.set_speed_mps:g} m/s")
    if e.driver_speed_mps is not None:
        parts.append(f"driver aims {e.driver_speed_mps:g} m/s")
    if e.grade_percent is not None:
        parts.append(f"grade {e.grade_percent:g} %")
    if e.extra_load_kg is not None:
        parts.append(f"load +{e.extra_load_kg:g} kg")
    if e.accel_s > 0.0:
        parts.append(f"accelerator {e.accel_s:g} s")
    if e.brake_s > 0.0:
        parts.append(f"brake {e.brake_s:g} s")
    return ", ".join(parts)


@dataclass(frozen=True)
class DemoOptions:
    """A checked demo run (see :func:`demo_options`)."""

    duration_s: float = 60.0
    out_dir: Path = DEFAULT_OUT
    attacks: tuple[SensorAttack, ...] = ()
    seed: int = 0
    record: bool = True
    figure: bool = True
    journal: Path | None = None
    """Write the drive's tick journal here (``rpic-can replay --check`` reproduces it)."""

    @property
    def rrd_path(self) -> Path | None:
        return self.out_dir / "demo.rrd" if self.record else None

    @property
    def png_path(self) -> Path | None:
        return self.out_dir / "demo.png" if self.figure else None

    @property
    def rrd_footer(self) -> bool:
        """Write the ``.rrd`` footer: only for drives up to :data:`RRD_FOOTER_MAX_S`."""
        return self.duration_s <= RRD_FOOTER_MAX_S


def _prepare_output(out_dir: Path, targets: Sequence[Path]) -> None:
    """Make ``out_dir`` and make sure the ``targets`` in it can be written."""
    if not targets:
        return
    if out_dir.exists() and not out_dir.is_dir():
        raise DemoOptionError(f"--out: {out_dir} exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DemoOptionError(
            f"--out: cannot create the folder {out_dir}: {error.strerror or error}"
        ) from None
    for path in targets:
        if path.exists() and not path.is_file():
            raise DemoOptionError(f"--out: {path} exists and is not a file")
        if path.exists() and not os.access(path, os.W_OK):
            raise DemoOptionError(f"--out: {path} exists and cannot be overwritten")
    try:
        with tempfile.TemporaryFile(dir=out_dir):
            pass
    except OSError as error:
        raise DemoOptionError(
            f"--out: cannot write in the folder {out_dir}: {error.strerror or error}"
        ) from None


def demo_options(
    duration_s: float = 60.0,
    *,
    attacks: Sequence[str | SensorAttack] = (),
    seed: int = 0,
    out_dir: Path | str = DEFAULT_OUT,
    record: bool = True,
    figure: bool = True,
    journal: Path | None = None,
) -> DemoOptions:
    """Check the options of a run and prepare its output folder (created if missing, probed
    for writing) — all before anything is driven. ``attacks``: ``--attack`` texts (see
    :func:`parse_attack`) or attacks; ``journal``: a tick journal to write (its folder must
    exist). Raises :class:`DemoOptionError`."""
    duration = float(duration_s)
    if not (math.isfinite(duration) and duration > 0.0):
        raise DemoOptionError(
            f"--duration: must be a finite number of seconds > 0, got {duration_s}"
        )
    tick_s = ServiceConfig().loop.tick_s  # the demo's daemon runs the default loop
    if duration < tick_s:
        raise DemoOptionError(f"--duration: {duration:g} s is shorter than one tick ({tick_s:g} s)")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise DemoOptionError(f"--seed: must be an integer >= 0, got {seed!r}")
    parsed = tuple(a if isinstance(a, SensorAttack) else parse_attack(a) for a in attacks)
    for a in parsed:  # a SensorAttack checks its own magnitude and start
        if a.start_s >= duration:
            kind = attack_kind(a)
            raise DemoOptionError(
                f"--attack: {describe_attack(a)} would start after the drive ends "
                f"(--duration {duration:g}); start it earlier, e.g. "
                f"{a.sensor}:{kind}:{a.magnitude:g}@{max(0.0, duration / 2):g}"
            )
    if record and not rerun_available():
        raise DemoOptionError(f"--no-rrd or install it: {RERUN_MISSING}")
    if journal is not None:
        journal = Path(journal)
        if journal.exists() and not journal.is_file():
            raise DemoOptionError(f"--journal: {journal} exists and is not a file")
        if not journal.parent.is_dir():
            raise DemoOptionError(f"--journal: the folder {journal.parent} does not exist")
        if not os.access(journal.parent, os.W_OK):
            raise DemoOptionError(f"--journal: cannot write in the folder {journal.parent}")
        problem = journal_path_problem(journal)
        if problem is not None:
            raise DemoOptionError(f"--journal: {problem}")
    if not str(out_dir).strip():  # Path("") would be the current directory
        raise DemoOptionError(f"--out: must name a folder, got {str(out_dir)!r}")
    options = DemoOptions(duration, Path(out_dir), parsed, seed, record, figure, journal)
    targets = [p for p in (options.rrd_path, options.png_path) if p is not None]
    if journal is not None:
        for target in targets:
            if os.path.abspath(target) == os.path.abspath(journal):
                raise DemoOptionError(
                    f"--journal: {journal} is the demo's own {target.suffix} output "
                    f"(--out {options.out_dir}); name another file"
                )
    _prepare_output(options.out_dir, targets)
    return options


@dataclass(frozen=True)
class DemoSummary:
    """What the demo prints at the end.

    Attributes:
        duration_s: the drive asked for, s; driven_s: the drive driven, s (less when stopped).
        ticks: service ticks run; engaged_share: share of them engaged.
        rms_error_mps, max_error_mps: truth − reference over the settled engaged ticks, m/s.
        trusted_share: per sensor, the share of ticks fusion trusted it.
        overruns, jitter_p99_ms: the loop's missed deadlines and 99th-percentile lateness.
        rrd_path, png_path: what was written (None: not written).
        ride: the ride metrics (None: fewer than 2 ticks, or see ``notes``).
        stopped_by: what ended the drive early (e.g. ``SIGINT``), None when it ran its time.
        notes: further lines to print.
        figure_error: why the figure could not be written, None when it was (or not asked).
        journal_path: the tick journal written (None: not asked, or see ``journal_error``).
        journal_error: why the tick journal asked for was not written whole, None when it was.
        failure: the exception that ended the drive (the service logged it and sent its
            inactive request first), None after a clean end.
    """

    duration_s: float
    ticks: int
    engaged_share: float
    rms_error_mps: float
    max_error_mps: float
    trusted_share: dict[str, float]
    overruns: int
    jitter_p99_ms: float
    rrd_path: Path | None
    png_path: Path | None
    ride: RideMetrics | None = None
    driven_s: float = math.nan
    stopped_by: str | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    figure_error: str | None = None
    failure: str | None = None
    journal_path: Path | None = None
    journal_error: str | None = None

    def lines(self) -> list[str]:
        if self.ticks == 0:
            out = [
                f"demo: stopped by {self.stopped_by or 'request'} before the first tick; "
                "nothing was driven"
            ]
        else:
            if self.stopped_by is not None:
                head = (
                    f"demo: stopped by {self.stopped_by} after {self.driven_s:.1f} s "
                    f"of {self.duration_s:g} s"
                )
            else:
                head = f"demo: {self.duration_s:g} s"
            trusted = ", ".join(f"{k} {v:.2f}" for k, v in self.trusted_share.items())
            out = [
                f"{head}, {self.ticks} ticks, engaged {self.engaged_share:.0%}",
                f"  tracking error vs the shaped reference (engaged, {SETTLE_S:g} s after each "
                f"change excluded): rms {_mps(self.rms_error_mps)}, "
                f"max {_mps(self.max_error_mps)}",
                *(
                    ["  the ride, judged on the true speed (transitions included):"]
                    + [f"  {line}" for line in self.ride.lines()]
                    if self.ride is not None
                    else []
                ),
                *(f"  {note}" for note in self.notes),
                f"  share of ticks each sensor was trusted: {trusted}",
                f"  loop: {self.overruns} overruns, p99 jitter {self.jitter_p99_ms:.2f} ms",
            ]
        if self.rrd_path is not None:
            out.append(f"  rerun recording: {self.rrd_path}")
        if self.png_path is not None:
            out.append(f"  figure: {self.png_path}")
        if self.figure_error is not None:
            out.append(f"  no figure: {self.figure_error}")
        if self.journal_path is not None:
            out.append(f"  tick journal: {self.journal_path}")
        if self.journal_error is not None:
            out.append(f"  no tick journal: {self.journal_error}")
        return out


def _drive_text(until_s: float) -> str:
    """What happens in the demo's drive up to ``until_s`` (s), in a few words."""
    seen: list[str] = []
    for e in demo_script().events:
        if e.time_s > until_s:
            break
        words = (
            ("engagement" if e.engage else None),
            ("hill" if e.grade_percent is not None else None),
            ("load" if e.extra_load_kg is not None else None),
            ("set-speed change" if e.set_speed_mps is not None and not e.engage else None),
            ("override" if e.accel_s > 0.0 or e.brake_s > 0.0 else None),
        )
        seen += [w for w in words if w is not None and w not in seen]
    return ", ".join(seen) or "driving by hand"


def _mps(value: float) -> str:
    return f"{value:.3f} m/s" if math.isfinite(value) else "n/a m/s"


def demo_title(options: DemoOptions, driven_s: float, stopped_by: str | None) -> str:
    """The figure's title: the drive, the attacks and the seed."""
    attacks = "; ".join(f"attack {describe_attack(a)}" for a in options.attacks) or "no attack"
    drive = f"{options.duration_s:g} s drive"
    if stopped_by is not None:
        drive += f" (stopped by {stopped_by} after {driven_s:.1f} s)"
    until = driven_s if math.isfinite(driven_s) else options.duration_s
    return f"rpic-can demo: {drive}: {_drive_text(until)}\n{attacks}; seed {options.seed}"


class Demo:
    """One demo drive: :meth:`run` it; :meth:`stop` ends it early (from any thread or a signal
    handler), after which :meth:`run` still returns the summary of what was driven."""

    def __init__(self, options: DemoOptions) -> None:
        self.options = options
        self.stopped_by: str | None = None
        self._service: CruiseService | None = None
        self.recorder: DemoRecorder | None = None

    def stop(self, reason: str = "request") -> None:
        """End the drive after the current tick; ``reason`` is named in the summary."""
        if self.stopped_by is None:
            self.stopped_by = reason
        service = self._service
        if service is not None:
            service.stop()

    def run(self) -> DemoSummary:
        """Drive (in real time), then write the figure and return the summary."""
        o = self.options
        channel = f"rpic-demo-{os.getpid()}-{threading.get_ident()}-{id(self)}"
        rrd = o.rrd_path
        sink = TelemetryConfig(save_path=rrd, file_footer=o.rrd_footer)
        journal = {} if o.journal is None else {"journal": {"path": str(o.journal)}}
        config = ServiceConfig.model_validate(
            {"bus": {"interface": "virtual", "channel": channel}, **journal}
        ).model_copy(update={"telemetry": sink})
        recorder = DemoRecorder(
            config.loop.tick_s,
            accel_max_mps2=config.reference.envelope_accel_mps2,
            decel_max_mps2=config.reference.envelope_decel_mps2,
            settle_s=SETTLE_S,
        )
        self.recorder = recorder
        ecu = VehicleEcu(demo_script(), attacks=o.attacks, seed=o.seed)
        ecu_bus = can.Bus(interface="virtual", channel=channel)
        service_bus = can.Bus(interface="virtual", channel=channel)

        def collect(result: TickResult) -> None:
            # float reads of the ECU thread's state: safe across threads
            recorder.add(result, ecu.vehicle.speed_mps, ecu.time_s)

        service = CruiseService(config, service_bus, notifier=Notifier({}), on_tick=collect)
        self._service = service
        if self.stopped_by is not None:
            service.stop()
        failure: str | None = None
        try:
            with realtime_in_background(ecu, ecu_bus, o.duration_s + 1.0):
                service.run(o.duration_s)
        except Exception as error:  # logged by the service, after its inactive request
            failure = f"{type(error).__name__}: {error}"
            self.stopped_by = self.stopped_by or "an internal error"
        finally:
            service_bus.shutdown()
            ecu_bus.shutdown()
        png, figure_error = self._draw(recorder)
        summary = summarise(recorder, service, o, png, self.stopped_by, figure_error)
        journal_path, journal_error = None, None
        if o.journal is not None:
            if service.journal is None or not service.journal.whole:
                journal_error = f"{o.journal} was not written whole (the log above says why)"
            else:
                journal_path = o.journal
        return replace(
            summary, failure=failure, journal_path=journal_path, journal_error=journal_error
        )

    def _draw(self, recorder: DemoRecorder) -> tuple[Path | None, str | None]:
        o = self.options
        path = o.png_path
        if path is None:
            return None, None
        if recorder.ticks == 0:
            return None, None  # nothing to draw; the summary says no tick was driven
        from sim.demo_figure import demo_figure, save_demo_figure

        fig = demo_figure(
            recorder,
            title=demo_title(o, recorder.driven_s, self.stopped_by),
            attack_marks=[(a.start_s, f"attack: {describe_attack(a)}") for a in o.attacks],
            event_marks=[
                (e.time_s, _event_label(e))
                for e in demo_script().events
                if e.time_s <= recorder.end_vehicle_s
            ],
            attacked=sorted({a.sensor for a in o.attacks}),
        )
        try:
            save_demo_figure(fig, path)
        except OSError as error:
            return None, f"cannot write {path}: {error.strerror or error}"
        return path, None


def summarise(
    recorder: DemoRecorder,
    service: CruiseService,
    options: DemoOptions,
    png: Path | None,
    stopped_by: str | None,
    figure_error: str | None = None,
) -> DemoSummary:
    """The summary of a drive from its record and the service's loop statistics."""
    import numpy as np

    jitter = np.array(service.stats.jitter_s) * 1e3
    notes: list[str] = []
    if recorder.ride_problem is not None:
        notes.append(f"the ride: not judged ({recorder.ride_problem})")
    elif recorder.ticks and not recorder.ride.jerk_p99_exact:
        notes.append("(jerk p99 from a histogram past the exact samples kept: within 0.05 %)")
    rrd = options.rrd_path
    if rrd is not None and not options.rrd_footer:
        notes.append(
            f"(the .rrd has no footer on drives over {RRD_FOOTER_MAX_S:g} s, to keep memory "
            "bounded: `rerun rrd optimize` adds one)"
        )
    return DemoSummary(
        duration_s=options.duration_s,
        ticks=recorder.ticks,
        engaged_share=recorder.engaged_share,
        rms_error_mps=recorder.settled_rms_mps,
        max_error_mps=recorder.settled_max_mps,
        trusted_share=recorder.trusted_share,
        overruns=service.stats.overruns,
        jitter_p99_ms=float(np.percentile(jitter, 99)) if jitter.size else math.nan,
        rrd_path=rrd if rrd is not None and rrd.exists() else None,
        png_path=png,
        ride=recorder.ride_metrics(),
        driven_s=recorder.driven_s,
        stopped_by=stopped_by,
        notes=tuple(notes),
        figure_error=figure_error,
    )


def run_demo(
    duration_s: float = 60.0,
    *,
    out_dir: Path = DEFAULT_OUT,
    attacks: tuple[SensorAttack, ...] = (),
    seed: int = 0,
    record: bool = True,
    figure: bool = True,
) -> DemoSummary:
    """Check the options (:class:`DemoOptionError`), run the demo for ``duration_s`` real
    seconds and summarise it."""
    options = demo_options(
        duration_s, attacks=attacks, seed=seed, out_dir=out_dir, record=record, figure=figure
    )
    return Demo(options).run()
