"""Live and recorded inspection of the control loop in rerun.

One small interface for the daemon, ``demo`` and the simulator: the loop builds a
:class:`TickRecord` per tick and hands it to :meth:`Telemetry.log`, which only appends it to a
bounded in-memory queue (oldest dropped when full, counted in :attr:`Telemetry.dropped`) and
returns. A background thread owns a dedicated ``rerun.RecordingStream`` (application id
``rpic_can``; never rerun's global recording), drains the queue every
:attr:`TelemetryConfig.flush_period_s` and sends each entity's rows as one column batch
(``send_columns``), which costs far less than one ``log`` call per value.

Sinks (several at once): save an ``.rrd``, spawn a local viewer, connect to a running viewer by
gRPC URL, or host a gRPC server plus a web viewer. With no sink configured the object is a
no-op and rerun is never imported (importing it costs about 0.8 s).

Entities written (rerun 0.41; ``tick`` sequence timeline, ``time`` duration timeline from
``TickRecord.time_s``, ``wall_time`` timestamp timeline from the host clock at ``log``):

==============================  ==========================================================
``speed/raw/<sensor>``          what each sensor claims the state is (state unit), NaN if missing
``speed/estimate``              fused estimate x̂ (state unit)
``speed/truth``                 true state, when a simulator knows it (state unit)
``speed/setpoint``              reference r(k) (state unit)
``tracking/estimate_error``     ‖x̂ − r‖ (state unit)
``tracking/true_error``         ‖x − r‖ when the truth is known (state unit)
``tracking/sqrt_eta``           √η, the ‖x − r‖ threshold of the specification (state unit)
``selection/<sensor>``          Scalars 1/0 (trusted or not) and a StateChange
                                ``trusted`` / ``rejected`` / ``missing`` (one lane per sensor)
``alpha/used``                  convergence rate α used this step (dimensionless)
``alpha/bound``                 Proposition 3 bound; NaN when no controller exists
``torque/requested``            controller output after clipping (input unit)
``torque/applied``              what the actuator applied, when known (input unit)
``torque/limits``               two series, lower and upper limit (input unit)
``service/state``               engagement state (StateChange)
``service/fault``               active fault text, empty when none (StateChange)
``service/events``              state changes and faults from :meth:`Telemetry.event` (TextLog)
``timing/jitter_ms``            tick start lateness (ms)
``timing/overruns``             cumulative loop overruns (count)
``service/auth_dropped``        frames the secured profile dropped so far (count; secoc only)
``calibration/scale/<wheel>``   a wheel's learnt scale − 1 (%; ``wheel_names`` only)
``calibration/slip/<wheel>``    a wheel's learnt slip coefficient (% per kN·m)
``timing/telemetry_dropped``    records dropped by the hand-off queue so far (count)
==============================  ==========================================================

The default blueprint sent with the recording follows the paper's figures top to bottom —
state, ‖x − r‖ with √η, input, sensor selection, α — plus a row for the service (state and
fault lanes, event log, loop timing).
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Final

from rpic_can.background import BatchWorker
from rpic_can.telemetry_config import ENTITY_GROUPS, TelemetryConfig, check_connect_url, host_port

if TYPE_CHECKING:  # pragma: no cover - typing only; rerun is imported lazily
    import numpy as np
    import numpy.typing as npt

__all__ = [
    "APPLICATION_ID",
    "ENTITY_GROUPS",
    "Telemetry",
    "TelemetryConfig",
    "TickRecord",
    "check_connect_url",
    "file_path_problem",
    "make_blueprint",
    "rerun_available",
    "sink_problems",
]

_LOG = logging.getLogger(__name__)

APPLICATION_ID: Final = "rpic_can"


RERUN_MISSING: Final = (
    "rerun-sdk is not installed, and telemetry needs it: pip install 'rpic_can[telemetry]' "
    "(or turn the telemetry sinks off)"
)


def rerun_available() -> bool:
    """True when the ``rerun`` package (rerun-sdk) can be imported."""
    import importlib.util

    return importlib.util.find_spec("rerun") is not None


_LEVELS: Final = ("trace", "debug", "info", "warn", "error", "critical")


@dataclass(frozen=True, slots=True)
class TickRecord:
    """What the loop decided in one tick.

    Attributes:
        tick: step/tick number (the ``tick`` sequence timeline).
        time_s: seconds since start, sim time or monotonic (the ``time`` timeline).
        raw_speeds: per-sensor reading in state units (``z_i / g_i``: what the sensor claims
            the state is); NaN if missing this tick.
        trusted: fusion mask per sensor (False if missing).
        estimate: fused estimate x̂ (state units).
        alpha: convergence rate α used this step (dimensionless).
        alpha_bound: Proposition 3 bound; None when no controller exists.
        setpoint: reference r(k) (state units).
        u_requested: controller output after clipping (input units).
        u_applied: what the actuator applied, if known (input units).
        truth: true state, when a simulator knows it (state units).
        state: engagement state name, e.g. ``"engaged"``.
        fault: active fault text, if any.
        jitter_s: tick start lateness (s).
        overruns: cumulative loop overruns (count).
        auth_dropped: cumulative frames the secured profile dropped (mac, freshness, lockout,
            budget; count); None on the classic profile.
        wheel_scales: the wheel calibration's scale of each wheel (dimensionless, 1: the
            nominal tyre), in the order of the telemetry's ``wheel_names``; None without
            compensation. Drawn as the deviation from 1 in %.
        wheel_slips_per_knm: its learnt slip coefficient of each wheel (slip ratio per kN·m
            of wheel torque), same order; drawn in % per kN·m.
    """

    tick: int
    time_s: float
    raw_speeds: tuple[float, ...]
    trusted: tuple[bool, ...]
    estimate: float
    alpha: float
    alpha_bound: float | None
    setpoint: float
    u_requested: float
    u_applied: float | None = None
    truth: float | None = None
    state: str | None = None
    fault: str | None = None
    jitter_s: float | None = None
    overruns: int | None = None
    auth_dropped: int | None = None
    wheel_scales: tuple[float, ...] | None = None
    wheel_slips_per_knm: tuple[float, ...] | None = None


@dataclass(frozen=True, slots=True)
class _Event:
    tick: int
    time_s: float
    text: str
    level: str
    wall_ns: int


_Item = tuple[TickRecord, int] | _Event


@dataclass
class _Remote:
    """A viewer the recording is pushed to over gRPC (``connect_url`` or the spawned one)."""

    url: str
    host: str
    port: int
    stream: Any = None
    next_probe_s: float = 0.0
    connects: int = 0


def file_path_problem(path: Path) -> str | None:
    """None if a file ``path`` can be created (its folder exists or can be made, writable),
    else why not."""
    if path.is_dir():
        return f"{path} is a directory, not a file"
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        return f"{folder} is not a directory"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"{folder} is not writable"
    return None


def sink_problems(config: TelemetryConfig) -> dict[str, str]:
    """What would keep each configured sink from opening, checked without opening it: sink →
    why. The service starts without such a sink (and logs why); ``rpic-can check-config``
    prints these. Empty when every configured sink looks usable."""
    problems: dict[str, str] = {}
    if not config.enabled:
        return problems
    if not rerun_available():
        return {"telemetry": RERUN_MISSING}
    if config.save_path is not None:
        why = file_path_problem(config.save_path)
        if why is not None:
            problems["save_path"] = why
    if config.serve_web:
        for name, port in (("grpc_port", config.grpc_port), ("web_port", config.web_port)):
            try:
                _check_bindable(name, port)
            except RuntimeError as exc:
                problems["serve_web"] = str(exc)
                break
    if config.spawn and shutil.which("rerun") is None and _viewer_executable() is None:
        problems["spawn"] = "no rerun viewer executable found (pip install rerun-sdk)"
    return problems


def _check_bindable(name: str, port: int) -> None:
    """Raise RuntimeError naming ``name`` when TCP ``port`` cannot be bound on all interfaces."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("0.0.0.0", port))  # the served viewer binds all interfaces
        except OSError as exc:
            raise RuntimeError(f"{name}: cannot serve on port {port}: {exc}") from exc


def _reachable(host: str, port: int, timeout_s: float) -> bool:
    """True when something accepts TCP connections on ``host:port`` within ``timeout_s``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def _viewer_executable() -> str | None:
    """The ``rerun`` viewer on PATH, else the one installed next to this Python (a venv)."""
    if shutil.which("rerun") is not None:
        return None  # let rerun find it
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.is_file() else None


def _drop_stream(stream: Any) -> None:
    try:
        stream.disconnect()
    except Exception as exc:  # pragma: no cover - best effort on a lost viewer
        _LOG.debug("telemetry: disconnect of a lost viewer failed: %s", exc)


_SENSOR_COLORS: Final = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
_ESTIMATE_COLOR: Final = (214, 39, 40)
_TRUTH_COLOR: Final = (20, 20, 20)
_SETPOINT_COLOR: Final = (120, 120, 120)
_TRUSTED_COLOR: Final = (44, 160, 44)
_REJECTED_COLOR: Final = (214, 39, 40)
_MISSING_COLOR: Final = (150, 150, 150)


def make_blueprint(*, state_unit: str = "m/s", input_unit: str = "N·m") -> Any:
    """The default viewer layout, as a ``rerun.blueprint.Blueprint`` (imports rerun).

    Top to bottom like the paper's figures: state (sensors, estimate, set-point), ‖x − r‖ with
    √η, input (torque), sensor selection, α; then a row for the service.
    """
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(
                origin="/speed", name=f"State: sensors, estimate, set-point [{state_unit}]"
            ),
            rrb.TimeSeriesView(origin="/tracking", name=f"‖x − r‖ and √η [{state_unit}]"),
            rrb.TimeSeriesView(
                origin="/torque", name=f"Input: requested, applied, limits [{input_unit}]"
            ),
            rrb.StateTimelineView(
                origin="/selection", name="Sensor selection (trusted / rejected)"
            ),
            rrb.TimeSeriesView(
                origin="/alpha",
                name="α used and Proposition 3 bound [–]",
            ),
            rrb.Horizontal(
                rrb.StateTimelineView(
                    origin="/service",
                    contents=["$origin/state", "$origin/fault"],
                    name="Service state / fault",
                ),
                rrb.TextLogView(origin="/service/events", name="Events"),
                rrb.TimeSeriesView(origin="/timing", name="Loop timing [ms, count]"),
                rrb.TimeSeriesView(
                    origin="/calibration", name="Wheel calibration: scale − 1, slip [%]"
                ),
            ),
            row_shares=[3, 2, 2, 2, 2, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="tick", state="collapsed"),
    )


class Telemetry:
    """Hands :class:`TickRecord` s to rerun without blocking the control loop.

    Args:
        config: sinks and rates; with no sink configured this object does nothing.
        sensor_names: one name per sensor, in the order of ``raw_speeds`` / ``trusted``; used as
            entity names, so they must be unique and non-empty and contain no ``/``.
        u_limits: (lower, upper) actuator limits in input units, drawn on the torque plot.
        eta: the specification's η in (state units)²; √η is drawn on the ‖x − r‖ plot.
        wheel_names: the sensors, among ``sensor_names``, whose calibration the records carry
            (``TickRecord.wheel_scales``, in this order); empty: none.
        state_unit: unit of the state for labels, e.g. ``"m/s"``.
        input_unit: unit of the input for labels, e.g. ``"N·m"``.
        recording_id: rerun recording id (a fresh one when None).
        tolerant: a sink that cannot be opened (or rerun-sdk missing) is logged, named in
            :attr:`disabled_sinks` and left out instead of raising; the daemon's choice, so
            that telemetry never keeps the controller from starting.

    Memory: the hand-off queue holds at most ``queue_size`` records. Viewers reached by gRPC
    (``connect_url``, ``spawn``) are connected only while a TCP probe of their port succeeds
    (every ``probe_period_s``), because rerun 0.41's ``GrpcSink`` buffers without bound while it
    cannot reach its viewer (measured ≈ 0.85 MB/s at 100 Hz). A viewer that is not listening
    therefore gets nothing, and one that starts listening later gets the data from then on
    (the ``.rrd`` file, if configured, always has everything). The served gRPC server keeps at
    most ``server_memory_limit`` for late viewers.

    Raises:
        ValueError: a malformed argument (the message names it).
        RuntimeError: a sink could not be opened (spawning the viewer failed, file not
            writable, port in use).
    """

    def __init__(
        self,
        config: TelemetryConfig,
        sensor_names: Sequence[str],
        *,
        u_limits: tuple[float, float] | None = None,
        eta: float | None = None,
        wheel_names: Sequence[str] = (),
        state_unit: str = "m/s",
        input_unit: str = "N·m",
        recording_id: str | None = None,
        tolerant: bool = False,
    ) -> None:
        names = tuple(sensor_names)
        wheels = tuple(wheel_names)
        if isinstance(sensor_names, str) or not names:
            raise ValueError(
                f"sensor_names: expected a non-empty list of names, got {sensor_names!r}"
            )
        for name in names:
            if not isinstance(name, str) or not name or "/" in name or name != name.strip():
                raise ValueError(
                    f"sensor_names: each name must be a non-empty string without '/' or "
                    f"surrounding spaces, got {name!r}"
                )
        if len(set(names)) != len(names):
            raise ValueError(f"sensor_names: names must be unique, got {list(names)}")
        if isinstance(wheel_names, str) or len(set(wheels)) != len(wheels):
            raise ValueError(f"wheel_names: expected unique sensor names, got {wheel_names!r}")
        if not set(wheels) <= set(names):
            raise ValueError(f"wheel_names: {wheels} are not all among sensor_names {names}")
        if u_limits is not None:
            lo, hi = (float(v) for v in u_limits)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(
                    f"u_limits: expected finite (lower, upper) with lower ≤ upper, got {u_limits!r}"
                )
            u_limits = (lo, hi)
        if eta is not None and not (math.isfinite(eta) and eta > 0):
            raise ValueError(f"eta: must be a finite number > 0, got {eta!r}")

        self._config = config
        self._names = names
        self._wheels = wheels
        self._u_limits = u_limits
        self._eta = eta
        self._state_unit = state_unit
        self._input_unit = input_unit
        self._decimate = config.decimate
        self._group_every = {g: config.entity_decimate.get(g, 1) for g in ENTITY_GROUPS}
        self._lock = threading.Lock()  # the counters below, from the caller and the thread
        self._worker: BatchWorker[_Item] = BatchWorker(
            "rpic_can-telemetry",
            self._handle,
            period_s=config.flush_period_s,
            capacity=config.queue_size,
            overflow="drop_oldest",  # the newest data matters; drops are counted and shown
        )
        self._invalid = 0
        self._errors = 0
        self._written = 0
        self._closed = False
        self._recording_id = recording_id if recording_id is not None else uuid.uuid4().hex
        self._local: Any = None
        self._file: Any = None
        self._file_has_records = False
        self._tolerant = tolerant
        self.disabled_sinks: dict[str, str] = {}
        """Sinks left out because they could not be opened (``tolerant``): sink → why."""
        self.rotations = 0
        """How often the ``.rrd`` file was full and moved aside."""
        self._remotes: list[_Remote] = []
        self._droppers: list[threading.Thread] = []
        self._active = config.enabled
        self.urls: dict[str, str] = {}
        """Where to look: ``"grpc"`` / ``"web"`` URLs of served viewers, ``"file"`` path."""
        if not self._active:
            return
        try:
            self._open()
        except RuntimeError as exc:
            for stream in self._streams():
                _drop_stream(stream)
            if not self._tolerant:
                raise
            self.disabled_sinks["telemetry"] = str(exc)
            _LOG.error("telemetry: off: %s", exc)
            self._active = False
            return
        except BaseException:
            for stream in self._streams():
                _drop_stream(stream)
            raise
        self._worker.start()

    # -- caller side -------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True while records are accepted (a sink is configured and not closed)."""
        return self._active and not self._closed

    @property
    def dropped(self) -> int:
        """Records (and events) dropped because the hand-off queue was full."""
        return self._worker.dropped

    @property
    def invalid(self) -> int:
        """Records skipped because they did not match the sensors (wrong lengths, bad types)."""
        return self._invalid

    @property
    def errors(self) -> int:
        """Batches the background thread failed to send (logged as warnings)."""
        return self._errors

    @property
    def viewers_connected(self) -> int:
        """Viewer streams (``connect_url``, spawned viewer) currently connected."""
        return sum(r.stream is not None for r in self._remotes)

    @property
    def written(self) -> int:
        """Tick records taken off the queue and processed so far (sent to every connected
        sink; when none is connected, such as a viewer not yet up, they are dropped)."""
        return self._written

    def log(self, record: TickRecord) -> None:
        """Queue one tick's record; never blocks on I/O and never raises."""
        if not self._active or self._closed:
            return
        try:
            if record.tick % self._decimate:
                return
            item = (record, time.time_ns())
        except Exception:  # a malformed record must not reach the loop
            self._count_invalid()
            return
        self._put(item)

    def event(self, tick: int, time_s: float, text: str, level: str = "info") -> None:
        """Queue a state change or fault message (never decimated); never raises.

        ``level`` is one of trace, debug, info, warn, error, critical.
        """
        if not self._active or self._closed:
            return
        try:
            lvl = str(level).lower()
            if lvl not in _LEVELS:
                lvl = "info"
            item = _Event(int(tick), float(time_s), str(text), lvl, time.time_ns())
        except Exception:
            self._count_invalid()
            return
        self._put(item)

    def _count_invalid(self) -> None:
        with self._lock:  # counted from the caller's thread and the background thread
            self._invalid += 1

    def _put(self, item: _Item) -> None:
        self._worker.put(item)

    def close(self) -> None:
        """Send what is queued, then finish every sink.

        Blocks until the last batch is handed to rerun and each sink has taken it, at most
        about ``close_timeout_s`` per stream (an unreachable viewer never is a stream here:
        see :class:`Telemetry`).
        """
        if not self._active or self._closed:
            self._closed = True
            return
        self._closed = True
        self._worker.close()
        for stream in self._streams():
            try:
                stream.flush(timeout_sec=self._config.close_timeout_s)
            except Exception as exc:  # a viewer that went away while connected
                _LOG.warning("telemetry: flush on close did not complete: %s", exc)
            try:
                stream.disconnect()
            except Exception as exc:
                _LOG.warning("telemetry: disconnect failed: %s", exc)
        self._local = None
        self._file = None
        for remote in self._remotes:
            remote.stream = None
        for dropper in self._droppers:
            dropper.join(timeout=self._config.close_timeout_s + 6.0)

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- background side ---------------------------------------------------------------------

    def _open(self) -> None:
        """Open the always-on streams (file, served gRPC) and prepare the viewer connections.

        Each sink is opened on its own: with ``tolerant``, one that cannot be opened is logged,
        named in :attr:`disabled_sinks` and left out, and the others go on.
        """
        cfg = self._config
        if not rerun_available():
            raise RuntimeError(RERUN_MISSING)
        if cfg.save_path is not None:
            self._guard("save_path", self._open_file)
        if cfg.serve_web:
            self._guard("serve_web", self._open_server)
        if cfg.spawn:
            self._guard("spawn", self._spawn_viewer)
        if cfg.connect_url is not None:
            host, port = host_port(cfg.connect_url)
            self._remotes.append(_Remote(cfg.connect_url, host, port))
        self._update_remotes(force=True)

    def _guard(self, sink: str, open_sink: Callable[[], None]) -> None:
        try:
            open_sink()
        except RuntimeError as exc:
            if not self._tolerant:
                raise
            self.disabled_sinks[sink] = str(exc)
            _LOG.error("telemetry: %s is off: %s", sink, exc)

    def _open_file(self) -> None:
        import rerun as rr

        path = self._config.save_path
        assert path is not None
        if path.is_dir():
            raise RuntimeError(f"save_path: {path} is a directory, not an .rrd file")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RuntimeError(f"save_path: cannot create {path.parent}: {exc}") from exc
        if not os.access(path.parent, os.W_OK):
            raise RuntimeError(f"save_path: {path.parent} is not writable")
        sink = rr.FileSink(path, write_footer=self._config.file_footer)
        self._file = self._new_stream([sink], "save_path")
        self._file_has_records = False
        self.urls["file"] = str(path)

    def _open_server(self) -> None:
        import rerun as rr

        cfg = self._config
        # rerun 0.41 does not report a gRPC port in use (its server thread just stops).
        _check_bindable("grpc_port", cfg.grpc_port)
        _check_bindable("web_port", cfg.web_port)
        server = rr.GrpcServerSink(port=cfg.grpc_port, server_memory_limit=cfg.server_memory_limit)
        self._local = self._new_stream([server], "serve_web")
        self.urls["grpc"] = server.uri.replace("://0.0.0.0:", "://127.0.0.1:")
        try:
            rr.serve_web_viewer(
                web_port=cfg.web_port, open_browser=False, connect_to=self.urls["grpc"]
            )
        except Exception as exc:
            raise RuntimeError(f"web_port: could not serve the web viewer: {exc}") from exc
        self.urls["web"] = f"http://127.0.0.1:{cfg.web_port}/?url={self.urls['grpc']}"

    def _spawn_viewer(self) -> None:
        import rerun as rr

        cfg = self._config
        try:
            # A stream is needed only to call spawn; the viewer connection is gated below.
            probe = rr.RecordingStream(APPLICATION_ID, recording_id=self._recording_id)
            rr.spawn(
                port=cfg.spawn_port,
                connect=False,
                memory_limit=cfg.viewer_memory_limit,
                executable_path=_viewer_executable(),
                recording=probe,
            )
        except Exception as exc:
            raise RuntimeError(f"spawn: could not start a rerun viewer: {exc}") from exc
        url = f"rerun+http://127.0.0.1:{cfg.spawn_port}/proxy"
        self._remotes.append(_Remote(url, "127.0.0.1", cfg.spawn_port))
        self.urls["spawn"] = url

    def _rotate_file(self) -> None:
        """Move a full ``.rrd`` file aside (``PATH.1`` …) and start a new one at ``PATH``."""
        cfg = self._config
        path = cfg.save_path
        if self._file is None or path is None or not self._file_has_records:
            return
        try:
            # rerun writes the file on its own thread: what it holds goes out first, so that the
            # size seen is the data logged (else a busy machine overshoots the cap by the lag)
            self._file.flush(timeout_sec=cfg.close_timeout_s)
        except Exception as exc:
            _LOG.debug("telemetry: flush before the size check did not complete: %s", exc)
        try:
            size = path.stat().st_size
        except OSError:
            return
        if size < cfg.save_max_bytes or not self._file_has_records:
            return  # a new file holds the static data only: rotating it again gains nothing
        old = self._file
        self._file = None
        try:
            old.flush(timeout_sec=cfg.close_timeout_s)
        except Exception as exc:
            _LOG.warning("telemetry: flush before rotation did not complete: %s", exc)
        _drop_stream(old)
        try:
            kept = cfg.save_files_kept
            oldest = path.with_name(f"{path.name}.{kept - 1}")
            if kept == 1:
                path.unlink(missing_ok=True)
            else:
                oldest.unlink(missing_ok=True)
                for i in range(kept - 2, 0, -1):
                    older = path.with_name(f"{path.name}.{i}")
                    if older.exists():
                        older.replace(path.with_name(f"{path.name}.{i + 1}"))
                path.replace(path.with_name(f"{path.name}.1"))
            self._open_file()
            self.rotations += 1
        except (OSError, RuntimeError) as exc:
            self._errors += 1
            self.disabled_sinks["save_path"] = f"rotation failed: {exc}"
            _LOG.error("telemetry: the .rrd file could not be rotated, recording stops: %s", exc)

    def _new_stream(self, sinks: list[Any], what: str) -> Any:
        import rerun as rr

        stream = rr.RecordingStream(APPLICATION_ID, recording_id=self._recording_id)
        blueprint = make_blueprint(state_unit=self._state_unit, input_unit=self._input_unit)
        try:
            stream.set_sinks(*sinks, default_blueprint=blueprint)
        except Exception as exc:
            raise RuntimeError(f"{what}: telemetry sink could not be opened: {exc}") from exc
        stream.set_log_tick_enabled(False)
        self._log_static(stream)
        return stream

    def _update_remotes(self, *, force: bool = False) -> None:
        """Connect to viewers that listen, drop the streams of viewers that went away.

        rerun 0.41's ``GrpcSink`` buffers without limit while it cannot reach its viewer, so a
        viewer stream exists only while a TCP probe of the viewer's port succeeds; data logged
        while no viewer listens is not kept for it (it still goes to the file, if any).
        """
        import rerun as rr

        now = time.monotonic()
        for remote in self._remotes:
            if not force and now < remote.next_probe_s:
                continue
            remote.next_probe_s = now + self._config.probe_period_s
            up = _reachable(remote.host, remote.port, self._config.probe_timeout_s)
            if up and remote.stream is None:
                try:
                    remote.stream = self._new_stream([rr.GrpcSink(remote.url)], remote.url)
                    remote.connects += 1
                except Exception as exc:
                    _LOG.warning("telemetry: could not connect to %s: %s", remote.url, exc)
            elif not up and remote.stream is not None:
                stream, remote.stream = remote.stream, None
                # disconnect() waits up to 5 s for the lost viewer; do not hold the batch loop.
                dropper = threading.Thread(
                    target=_drop_stream, args=(stream,), name="rpic_can-telemetry-drop", daemon=True
                )
                dropper.start()
                self._droppers = [d for d in self._droppers if d.is_alive()] + [dropper]

    def _log_static(self, rec: Any) -> None:
        import rerun as rr

        su, iu = self._state_unit, self._input_unit
        for i, name in enumerate(self._names):
            color = _SENSOR_COLORS[i % len(_SENSOR_COLORS)]
            rec.log(
                f"speed/raw/{name}",
                rr.SeriesLines(names=f"{name} [{su}]", colors=[color], widths=1.0),
                static=True,
            )
            rec.log(
                f"selection/{name}",
                rr.SeriesPoints(names=f"{name} trusted [1/0]", colors=[color], markers="cross"),
                rr.StateConfiguration(
                    values=["trusted", "rejected", "missing"],
                    colors=[_TRUSTED_COLOR, _REJECTED_COLOR, _MISSING_COLOR],
                ),
                static=True,
            )
        for name in self._wheels:
            color = _SENSOR_COLORS[self._names.index(name) % len(_SENSOR_COLORS)]
            rec.log(
                f"calibration/scale/{name}",
                rr.SeriesLines(names=f"{name} scale − 1 [%]", colors=[color], widths=1.5),
                static=True,
            )
            rec.log(
                f"calibration/slip/{name}",
                rr.SeriesLines(names=f"{name} slip [%/kN·m]", colors=[color], widths=1.0),
                static=True,
            )
        statics: tuple[tuple[str, Any], ...] = (
            (
                "speed/estimate",
                rr.SeriesLines(names=f"estimate x̂ [{su}]", colors=[_ESTIMATE_COLOR], widths=2.5),
            ),
            (
                "speed/truth",
                rr.SeriesLines(names=f"true x [{su}]", colors=[_TRUTH_COLOR], widths=1.5),
            ),
            (
                "speed/setpoint",
                rr.SeriesLines(names=f"set-point r [{su}]", colors=[_SETPOINT_COLOR], widths=1.5),
            ),
            (
                "tracking/estimate_error",
                rr.SeriesPoints(
                    names=f"‖x̂ − r‖ [{su}]",
                    colors=[_ESTIMATE_COLOR],
                    markers="cross",
                    marker_sizes=2.0,
                ),
            ),
            ("tracking/true_error", rr.SeriesLines(names=f"‖x − r‖ [{su}]", colors=[_TRUTH_COLOR])),
            ("tracking/sqrt_eta", rr.SeriesLines(names=f"√η [{su}]", colors=[_SETPOINT_COLOR])),
            ("alpha/used", rr.SeriesLines(names="α used [–]", colors=[(31, 119, 180)], widths=1.5)),
            ("alpha/bound", rr.SeriesLines(names="Prop. 3 bound [–]", colors=[(255, 127, 14)])),
            (
                "torque/requested",
                rr.SeriesLines(names=f"requested [{iu}]", colors=[(31, 119, 180)], widths=1.5),
            ),
            ("torque/applied", rr.SeriesLines(names=f"applied [{iu}]", colors=[(44, 160, 44)])),
            (
                "torque/limits",
                rr.SeriesLines(
                    names=[f"lower limit [{iu}]", f"upper limit [{iu}]"],
                    colors=[_SETPOINT_COLOR, _SETPOINT_COLOR],
                ),
            ),
            ("timing/jitter_ms", rr.SeriesLines(names="tick jitter [ms]")),
            ("timing/overruns", rr.SeriesLines(names="overruns [count]")),
            ("service/auth_dropped", rr.SeriesLines(names="dropped by authentication [count]")),
            ("timing/telemetry_dropped", rr.SeriesLines(names="telemetry dropped [count]")),
        )
        for path, archetype in statics:
            rec.log(path, archetype, static=True)

    def _handle(self, items: list[_Item]) -> None:
        """One period of the background thread (rpic_can.background): viewers, send, rotate."""
        try:
            if self._remotes:
                self._update_remotes()
            if items:
                self._send(items)
            self._rotate_file()
        except Exception as exc:
            self._errors += 1
            _LOG.warning("telemetry: a batch of %d items was not sent: %s", len(items), exc)

    def _streams(self) -> list[Any]:
        return [
            s
            for s in (self._file, self._local, *(r.stream for r in self._remotes))
            if s is not None
        ]

    def _send(self, items: list[_Item]) -> None:
        records: list[tuple[TickRecord, int]] = []
        events: list[_Event] = []
        n, n_wheels = len(self._names), len(self._wheels)
        for item in items:
            if isinstance(item, _Event):
                events.append(item)
                continue
            rec = item[0]
            if (
                isinstance(rec, TickRecord)
                and len(rec.raw_speeds) == n
                and len(rec.trusted) == n
                # calibration is drawn only for the wheels named at construction
                and (not n_wheels or rec.wheel_scales is None or len(rec.wheel_scales) == n_wheels)
                and (
                    not n_wheels
                    or rec.wheel_slips_per_knm is None
                    or len(rec.wheel_slips_per_knm) == n_wheels
                )
            ):
                records.append(item)
            else:
                self._count_invalid()
        streams = self._streams()
        self._written += len(records)
        if not streams:
            return  # nobody listens (viewer not up, no file): drop without converting
        if records:
            self._file_has_records = self._file is not None
            for path, indexes, columns in self._record_chunks(records):
                for stream in streams:
                    stream.send_columns(path, indexes=indexes, columns=columns)
                # Let the control loop take the GIL between entities: converting a batch
                # holds it for milliseconds otherwise (up to the 5 ms switch interval).
                time.sleep(0)
        if events:
            import rerun as rr

            for stream in streams:
                for ev in events:
                    stream.set_time("tick", sequence=ev.tick)
                    stream.set_time("time", duration=ev.time_s)
                    stream.set_time("wall_time", timestamp=ev.wall_ns * 1e-9)
                    stream.log("service/events", rr.TextLog(ev.text, level=ev.level.upper()))

    def _record_chunks(self, records: list[tuple[TickRecord, int]]) -> list[tuple[str, Any, Any]]:
        """Column batches ``(entity path, time columns, component columns)`` for the records."""
        import numpy as np
        import rerun as rr

        chunks: list[tuple[str, Any, Any]] = []
        ticks = np.fromiter((r.tick for r, _ in records), dtype=np.int64, count=len(records))
        times = np.fromiter((r.time_s for r, _ in records), dtype=np.float64, count=len(records))
        walls = np.fromiter((w for _, w in records), dtype=np.int64, count=len(records))

        def send(path: str, rows: npt.NDArray[np.bool_] | None, columns: Any) -> None:
            if rows is None:
                t, s, w = ticks, times, walls
            else:
                t, s, w = ticks[rows], times[rows], walls[rows]
            if t.size == 0:
                return
            indexes = [
                rr.TimeColumn("tick", sequence=t),
                rr.TimeColumn("time", duration=s),
                rr.TimeColumn("wall_time", timestamp=w.astype("datetime64[ns]")),
            ]
            chunks.append((path, indexes, columns))
            time.sleep(0)  # yield the GIL to the control loop between entities

        def group_rows(group: str) -> npt.NDArray[np.bool_] | None:
            every = self._group_every[group]
            return None if every == 1 else (ticks % every == 0)

        def subset(
            rows: npt.NDArray[np.bool_] | None, values: npt.NDArray[Any]
        ) -> npt.NDArray[Any]:
            return values if rows is None else values[rows]

        def optional(
            rows: npt.NDArray[np.bool_] | None, values: list[float | None]
        ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64]]:
            present = np.fromiter((v is not None for v in values), dtype=bool, count=len(values))
            if rows is not None:
                present &= rows
            arr = np.array([v for v, p in zip(values, present, strict=True) if p], dtype=np.float64)
            return present, arr

        recs = [r for r, _ in records]
        estimate = np.array([r.estimate for r in recs], dtype=np.float64)
        setpoint = np.array([r.setpoint for r in recs], dtype=np.float64)
        truths: list[float | None] = [r.truth for r in recs]

        # state, sensors, estimate, set-point
        rows = group_rows("speed")
        raw = np.array([r.raw_speeds for r in recs], dtype=np.float64).reshape(len(recs), -1)
        for i, name in enumerate(self._names):
            send(f"speed/raw/{name}", rows, rr.Scalars.columns(scalars=subset(rows, raw[:, i])))
        send("speed/estimate", rows, rr.Scalars.columns(scalars=subset(rows, estimate)))
        send("speed/setpoint", rows, rr.Scalars.columns(scalars=subset(rows, setpoint)))
        present, truth = optional(rows, truths)
        send("speed/truth", present, rr.Scalars.columns(scalars=truth))

        # ‖x − r‖ with √η
        rows = group_rows("tracking")
        send(
            "tracking/estimate_error",
            rows,
            rr.Scalars.columns(scalars=np.abs(subset(rows, estimate - setpoint))),
        )
        present, truth = optional(rows, truths)
        if present.any():
            send(
                "tracking/true_error",
                present,
                rr.Scalars.columns(scalars=np.abs(truth - setpoint[present])),
            )
        if self._eta is not None:
            count = len(recs) if rows is None else int(rows.sum())
            send(
                "tracking/sqrt_eta",
                rows,
                rr.Scalars.columns(scalars=np.full(count, math.sqrt(self._eta))),
            )

        # sensor selection
        rows = group_rows("selection")
        mask = np.array([r.trusted for r in recs], dtype=bool).reshape(len(recs), -1)
        missing = ~np.isfinite(raw)
        for i, name in enumerate(self._names):
            bits = mask[:, i] & ~missing[:, i]
            labels = np.where(missing[:, i], "missing", np.where(bits, "trusted", "rejected"))
            send(
                f"selection/{name}",
                rows,
                [
                    *rr.Scalars.columns(scalars=subset(rows, bits.astype(np.float64))),
                    *rr.StateChange.columns(state=subset(rows, labels).tolist()),
                ],
            )

        # α and its bound
        rows = group_rows("alpha")
        alpha = np.array([r.alpha for r in recs], dtype=np.float64)
        bound = np.array(
            [math.nan if r.alpha_bound is None else r.alpha_bound for r in recs], dtype=np.float64
        )
        send("alpha/used", rows, rr.Scalars.columns(scalars=subset(rows, alpha)))
        send("alpha/bound", rows, rr.Scalars.columns(scalars=subset(rows, bound)))

        # input
        rows = group_rows("torque")
        u_req = np.array([r.u_requested for r in recs], dtype=np.float64)
        send("torque/requested", rows, rr.Scalars.columns(scalars=subset(rows, u_req)))
        present, applied = optional(rows, [r.u_applied for r in recs])
        send("torque/applied", present, rr.Scalars.columns(scalars=applied))
        if self._u_limits is not None:
            count = len(recs) if rows is None else int(rows.sum())
            limits = np.tile(np.array(self._u_limits, dtype=np.float64), (count, 1))
            send("torque/limits", rows, rr.Scalars.columns(scalars=limits))

        # service state and fault lanes
        rows = group_rows("service")
        states = [r.state for r in recs]
        present = np.fromiter((s is not None for s in states), dtype=bool, count=len(states))
        if rows is not None:
            present &= rows
        if present.any():
            send(
                "service/state",
                present,
                rr.StateChange.columns(
                    state=[str(s) for s, p in zip(states, present, strict=True) if p]
                ),
            )
        faults = [r.fault for r in recs]
        has_state = present  # a fault lane only where the service reports its state
        fault_rows = has_state | np.fromiter(
            (f is not None for f in faults), dtype=bool, count=len(faults)
        )
        if rows is not None:
            fault_rows &= rows
        if fault_rows.any():
            send(
                "service/fault",
                fault_rows,
                rr.StateChange.columns(
                    state=[(f or "") for f, p in zip(faults, fault_rows, strict=True) if p]
                ),
            )

        auth: list[float | None] = [
            None if r.auth_dropped is None else float(r.auth_dropped) for r in recs
        ]
        present, dropped = optional(group_rows("service"), auth)
        send("service/auth_dropped", present, rr.Scalars.columns(scalars=dropped))

        # the wheel calibration (the scales' deviation from 1 and the slips, in %)
        if self._wheels:
            rows = group_rows("calibration")
            present = np.fromiter(
                (r.wheel_scales is not None and r.wheel_slips_per_knm is not None for r in recs),
                dtype=bool,
                count=len(recs),
            )
            if rows is not None:
                present &= rows
            if present.any():
                n_wheels = len(self._wheels)
                chosen = [r for r, p in zip(recs, present, strict=True) if p]
                scales = np.array([r.wheel_scales for r in chosen], dtype=np.float64)
                slips = np.array([r.wheel_slips_per_knm for r in chosen], dtype=np.float64)
                scales = scales.reshape(len(chosen), n_wheels)
                slips = slips.reshape(len(chosen), n_wheels)
                for i, name in enumerate(self._wheels):
                    send(
                        f"calibration/scale/{name}",
                        present,
                        rr.Scalars.columns(scalars=100.0 * (scales[:, i] - 1.0)),
                    )
                    send(
                        f"calibration/slip/{name}",
                        present,
                        rr.Scalars.columns(scalars=100.0 * slips[:, i]),
                    )

        # loop timing
        rows = group_rows("timing")
        present, jitter = optional(rows, [r.jitter_s for r in recs])
        send("timing/jitter_ms", present, rr.Scalars.columns(scalars=jitter * 1e3))
        overruns: list[float | None] = [
            None if r.overruns is None else float(r.overruns) for r in recs
        ]
        present, over = optional(rows, overruns)
        send("timing/overruns", present, rr.Scalars.columns(scalars=over))
        last = np.zeros(len(recs), dtype=bool)
        last[-1] = True
        send(
            "timing/telemetry_dropped",
            last,
            rr.Scalars.columns(scalars=np.array([float(self._worker.dropped)])),
        )
        return chunks
