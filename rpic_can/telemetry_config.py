"""Telemetry's settings (the ``[telemetry]`` table): one pydantic model, validated once.

The rerun adapter (:mod:`rpic_can.telemetry`) takes this model as it is; the configuration
(:mod:`rpic_can.config`) composes it without importing the adapter, so validating a file never
loads rerun.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Final
from urllib.parse import urlsplit

from pydantic import Field, field_validator, model_validator

from rpic_can.section import Section, names_a_file

__all__ = ["ENTITY_GROUPS", "TelemetryConfig", "check_connect_url", "host_port"]

#: Entity groups that :attr:`TelemetryConfig.entity_decimate` may name, and what they cover.
ENTITY_GROUPS: Final[Mapping[str, str]] = {
    "speed": "speed/raw/*, speed/estimate, speed/truth, speed/setpoint",
    "tracking": "tracking/*",
    "selection": "selection/<sensor>",
    "alpha": "alpha/used, alpha/bound",
    "torque": "torque/requested, torque/applied, torque/limits",
    "service": "service/state, service/fault, service/auth_dropped",
    "timing": "timing/*",
    "calibration": "calibration/scale/<wheel>, calibration/slip/<wheel>",
}

_URL_SCHEMES: Final = ("rerun://", "rerun+http://", "rerun+https://")


def check_connect_url(url: object) -> str:
    """``url`` if it is a rerun gRPC URL (``rerun+http://host:port/proxy``), else ValueError
    saying what is wrong with it (prefixed ``connect_url:``)."""
    if not isinstance(url, str) or not url.startswith(_URL_SCHEMES):
        raise ValueError(
            f"connect_url: scheme must be one of {', '.join(_URL_SCHEMES)}, got {url!r}"
        )
    if not url.rstrip("/").endswith("/proxy"):
        raise ValueError(f"connect_url: path must be /proxy (rerun's gRPC), got {url!r}")
    host_port(url)
    return url


def host_port(url: str) -> tuple[str, int]:
    """The host and TCP port of a rerun gRPC URL (ValueError naming ``connect_url``)."""
    parts = urlsplit(url)
    default = 80 if parts.scheme == "rerun+http" else 443
    try:
        port = parts.port or default
    except ValueError as exc:
        raise ValueError(f"connect_url: bad port in {url!r}: {exc}") from exc
    if not parts.hostname:
        raise ValueError(f"connect_url: no host in {url!r}")
    return parts.hostname, port


class TelemetryConfig(Section):
    """Where telemetry goes and how much of it (rerun sinks; several may be on at once).

    Attributes:
        save_path: write an ``.rrd`` file there (overwritten).
        spawn: spawn a local viewer (the ``rerun`` executable) on ``spawn_port`` and stream to it.
        connect_url: gRPC URL of a running viewer, e.g. ``"rerun+http://127.0.0.1:9876/proxy"``.
        serve_web: host a gRPC server on ``grpc_port`` and a web viewer on ``web_port``.
        web_port: HTTP port of the served web viewer.
        decimate: log every n-th tick (``tick % decimate == 0``).
        entity_decimate: extra per-group decimation, group name → n (see :data:`ENTITY_GROUPS`);
            a group is logged on ticks with ``tick % n == 0`` (on top of ``decimate``).
        file_footer: write the ``.rrd`` footer (chunk manifest). rerun keeps per-chunk metadata
            for it in memory for the whole run (measured ≈ 0.13 MB/s at 100 Hz), so it is off by
            default; ``rerun rrd optimize`` adds it afterwards. The file reads fine without it.
        save_max_bytes: when the ``.rrd`` file reaches this size (bytes; checked every
            ``flush_period_s``) it moves to ``PATH.1`` (older ones to ``PATH.2`` …) and a new
            file starts, which holds the static data (blueprint, limits) again.
        save_files_kept: files kept, the current one included; older ones are deleted. The
            disk used is at most about ``save_max_bytes · save_files_kept``.
        queue_size: bounded hand-off queue, in records; the oldest is dropped when full.
        flush_period_s: how often the background thread drains the queue and sends (s).
        spawn_port: gRPC port of the spawned viewer.
        grpc_port: gRPC port of the server hosted for ``serve_web``.
        server_memory_limit: memory the hosted gRPC server (``serve_web``) keeps for late
            viewers, e.g. ``"64MiB"``; the oldest data is dropped beyond it.
        close_timeout_s: how long :meth:`Telemetry.close` waits for each stream to take the
            data (s).
        probe_period_s: how often a viewer's TCP port is probed to connect or drop it (s).
        probe_timeout_s: timeout of one probe (s).
        viewer_memory_limit: memory limit passed to a spawned viewer, e.g. ``"25%"``, ``"2GB"``.
    """

    save_path: Path | None = Field(None, strict=False, description="record to this .rrd file")
    spawn: bool = Field(False, description="spawn a local viewer")
    connect_url: str | None = Field(None, description="gRPC URL of a running viewer")
    serve_web: bool = Field(False, description="serve a web viewer")
    web_port: int = Field(9090, gt=0, lt=65536)
    grpc_port: int = Field(9876, gt=0, lt=65536, description="gRPC port served for serve_web")
    decimate: int = Field(1, ge=1, le=1000, description="log every n-th tick")
    entity_decimate: dict[str, int] = Field(
        default_factory=dict, description="extra decimation per entity group"
    )
    file_footer: bool = Field(
        False, description="write the .rrd manifest (costs memory that grows with the drive)"
    )
    save_max_bytes: int = Field(
        256 * 1024 * 1024,
        ge=64 * 1024,
        description="size at which the .rrd file moves to PATH.1 and a new one starts, bytes",
    )
    save_files_kept: int = Field(
        2, ge=1, le=100, description=".rrd files kept, the current one included"
    )
    queue_size: int = Field(4096, ge=1, description="records queued for the sender at most")
    flush_period_s: float = Field(0.2, gt=0, description="how often the sender sends, s")
    spawn_port: int = Field(9876, gt=0, lt=65536, description="gRPC port of a spawned viewer")
    server_memory_limit: str = Field("64MiB", min_length=1, pattern=r"\S")
    close_timeout_s: float = Field(5.0, gt=0, description="wait per stream at close, s")
    probe_period_s: float = Field(1.0, gt=0, description="viewer port probe period, s")
    probe_timeout_s: float = Field(0.2, gt=0, description="one probe's timeout, s")
    viewer_memory_limit: str = Field("25%", min_length=1, pattern=r"\S")

    _a_file = field_validator("save_path", mode="before")(names_a_file)

    @field_validator("connect_url")
    @classmethod
    def _rerun_url(cls, value: str | None) -> str | None:
        if value is None:
            return None
        try:
            return check_connect_url(value)
        except ValueError as error:
            raise ValueError(str(error).removeprefix("connect_url: ")) from None

    @field_validator("entity_decimate")
    @classmethod
    def _known_groups(cls, value: dict[str, int]) -> dict[str, int]:
        unknown = sorted(set(value) - set(ENTITY_GROUPS))
        if unknown:
            raise ValueError(f"unknown entity groups {unknown}; known: {sorted(ENTITY_GROUPS)}")
        bad = {k: n for k, n in value.items() if n < 1}
        if bad:
            raise ValueError(f"decimation must be >= 1, got {bad}")
        return value

    @model_validator(mode="after")
    def _distinct_ports(self) -> TelemetryConfig:
        if self.serve_web and self.web_port == self.grpc_port:
            raise ValueError(
                f"web_port: the web viewer and the gRPC server need two ports, both are "
                f"{self.web_port}"
            )
        if self.spawn and self.serve_web and self.spawn_port == self.grpc_port:
            raise ValueError(
                f"grpc_port: the served gRPC port must differ from spawn_port when both spawn "
                f"and serve_web are on, both are {self.grpc_port}"
            )
        return self

    @property
    def enabled(self) -> bool:
        """True when at least one sink is configured."""
        return (
            self.save_path is not None
            or self.spawn
            or self.connect_url is not None
            or self.serve_web
        )
