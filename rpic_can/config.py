"""The service's configuration: one TOML file, validated by pydantic.

Every value has a default suited to a passenger car on a 500 kbit/s bus; a file only needs
the values that differ. Every invalid value is rejected at start with its field path and the
reason (:class:`ConfigError`). Types are strict: ``rate_hz = "100"`` or ``enabled = "yes"`` is
refused, not coerced (an integer is accepted where a number is expected); no number may be
infinite or NaN; a file that is not UTF-8 text is refused. Units are in the field names:
``_mps`` m/s, ``_s`` seconds, ``_hz`` hertz, ``_nm`` N·m. α*, η and σ are per *control period*
and in m/s (DESIGN.md §2b).
"""

from __future__ import annotations

import math
import os
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import can
from pydantic import (
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from rpic_can.codec import Codec
from rpic_can.fusion import max_corrupted as fusion_max_corrupted
from rpic_can.powertrain_lag import MAX_DEAD_TICKS
from rpic_can.secoc import SecurityConfig
from rpic_can.section import Section, names_a_file
from rpic_can.sensor_compensation import CompensationConfig
from rpic_can.telemetry_config import TelemetryConfig
from rpic_can.validity import SPEED_SENSORS, ValidityConfig

__all__ = [
    "BusConfig",
    "ConfigError",
    "ControllerConfig",
    "DesignConfig",
    "FusionConfig",
    "JournalConfig",
    "LoopConfig",
    "ReferenceConfig",
    "SafetyConfig",
    "SensorConfig",
    "ServiceConfig",
    "TelemetryConfig",
    "ValidityConfig",
    "load_config",
    "parse_config",
]


class ConfigError(ValueError):
    """The configuration is invalid; ``errors`` lists ``(field path, reason)`` pairs."""

    def __init__(self, source: str, errors: list[tuple[str, str]]) -> None:
        self.source = source
        self.errors = errors
        lines = "\n".join(f"  {path}: {reason}" for path, reason in errors)
        super().__init__(f"invalid configuration {source}:\n{lines}")


@lru_cache(maxsize=1)
def torque_signal_range() -> tuple[float, float, float]:
    """``(lowest, highest, resolution)`` of TORQUE_REQUEST's torque in the packaged DBC, N·m."""
    return Codec().signal_range("TORQUE_REQUEST", "TORQUE_REQUEST")


RECEIVE_QUEUE_BYTES = 2**20
"""The bus socket's receive queue asked by default: 1 MiB, which the kernel doubles. A frame
takes under 1 KiB of socket memory, so that holds thousands of frames, seconds of this
catalogue's traffic; the kernel's own default (``net.core.rmem_default``, 208 KiB) holds a few
hundred, a fraction of a second of a replayed bus. ``service/60-rpic-can.conf`` raises
``net.core.rmem_max`` so that the kernel grants it."""


class BusConfig(Section):
    """The CAN bus (python-can's ``interface`` and ``channel``)."""

    interface: str = "socketcan"
    channel: str = Field("can0", min_length=1)
    bitrate: int = Field(500_000, gt=0, le=1_000_000, description="bit/s (classic CAN)")
    receive_queue_bytes: int = Field(
        RECEIVE_QUEUE_BYTES,
        ge=0,
        le=64 * 2**20,
        description=(
            "bytes of kernel memory asked for the bus socket's receive queue (SO_RCVBUF; the"
            " kernel caps it at net.core.rmem_max and doubles it): frames wait there while"
            " the reader thread is not run; 0 keeps the kernel's default"
        ),
    )

    @field_validator("interface")
    @classmethod
    def _known_interface(cls, value: str) -> str:
        if value not in can.VALID_INTERFACES:
            raise ValueError(
                f"unknown python-can interface {value!r}; known: "
                f"{', '.join(sorted(can.VALID_INTERFACES))}"
            )
        return value

    @model_validator(mode="after")
    def _a_network_interface_name(self) -> BusConfig:
        # Linux's IFNAMSIZ is 16 with the terminating NUL: a longer name can never be opened.
        name = self.channel
        if self.interface == "socketcan" and (
            len(name.encode()) > 15
            or name in (".", "..")
            or any(c in name for c in "/:")
            or any(c.isspace() for c in name)
        ):
            raise ValueError(
                f"channel: {name!r} is not a Linux network interface name (at most 15 bytes, "
                "no '/', ':' or whitespace, not '.' or '..')"
            )
        return self


class LoopConfig(Section):
    """Timing of the service loop."""

    rate_hz: float = Field(
        100.0, gt=0, le=1000, description="tick rate; torque frames go out each tick"
    )
    control_period_s: float = Field(
        0.1, gt=0, le=2.0, description="controller redesign period; a whole number of ticks"
    )
    status_rate_hz: float = Field(10.0, gt=0, le=100, description="status frame rate")
    overrun_fault_s: float = Field(
        0.1, gt=0, description="a tick starting this late latches the LOOP_OVERRUN fault"
    )

    @property
    def tick_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def ticks_per_control(self) -> int:
        return round(self.control_period_s * self.rate_hz)

    @property
    def ticks_per_status(self) -> int:
        return max(1, round(self.rate_hz / self.status_rate_hz))

    @model_validator(mode="after")
    def _whole_ticks(self) -> LoopConfig:
        ratio = self.control_period_s * self.rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_period_s: {self.control_period_s} s is not a whole number of "
                f"{self.tick_s:g} s ticks"
            )
        per_status = self.rate_hz / self.status_rate_hz
        if per_status < 1 or abs(per_status - round(per_status)) > 1e-6:
            raise ValueError(
                f"status_rate_hz: {self.status_rate_hz:g} Hz is not the tick rate "
                f"{self.rate_hz:g} Hz divided by a whole number (the status frame goes out "
                f"every n-th tick)"
            )
        return self


class SensorConfig(Section):
    """One speed sensor: ``reading = gain · speed + noise`` with noise ``std_mps``."""

    enabled: bool = True
    gain: float = Field(
        1.0, ge=0.5, le=2.0, description="reading per unit of true speed (0.5..2: beyond, broken)"
    )
    std_mps: float = Field(
        0.05, ge=1e-4, le=10.0, description="noise standard deviation, m/s (1e-4..10)"
    )


class GnssSensorConfig(SensorConfig):
    """The GNSS speed: its noise is the frame's speed accuracy, floored at ``std_mps``."""

    std_mps: float = Field(
        0.1, ge=1e-4, le=10.0, description="lowest noise std believed, m/s (1e-4..10)"
    )
    use_frame_accuracy: bool = True


class SensorsConfig(Section):
    FL: SensorConfig = SensorConfig()
    FR: SensorConfig = SensorConfig()
    RL: SensorConfig = SensorConfig()
    RR: SensorConfig = SensorConfig()
    GNSS: GnssSensorConfig = GnssSensorConfig()

    def by_name(self, name: str) -> SensorConfig:
        value: SensorConfig = getattr(self, name)
        return value


class FusionConfig(Section):
    policy: Literal["paper", "chi2"] = "paper"
    max_corrupted: int | None = Field(
        None, ge=0, description="sensors that may lie; None: the most the count allows"
    )
    significance: float = Field(0.01, gt=0, lt=1, description="chi2 policy's test level")
    max_age_compensation_s: float = Field(
        0.25,
        ge=0,
        le=1.0,
        description=(
            "each speed is carried forward to the tick by its frame's age (s, at most this) "
            "times the car's measured acceleration before fusion; 0: off"
        ),
    )


class DesignConfig(Section):
    """Proposition 3, per control period, in m/s."""

    alpha_star: float = Field(0.4, ge=0, le=1, description="desired contraction of e² per period")
    eta_mps2: float = Field(0.09, gt=0, description="η: error² (m/s)² above which it applies")
    sigma_mps2: float = Field(1e-4, ge=0, description="σ: process-noise variance per period")
    alpha_max: float = Field(0.98, ge=0, le=1, description="cap on the α used")
    alpha_fallback: float = Field(
        1.0, ge=0, le=1, description="α used when no controller exists (Corollary 2 fails)"
    )


class ControllerConfig(Section):
    """The speed controller. ``form = "vehicle"`` (the default) identifies the car by its
    structure and plans through the powertrain (docs/controller.md); ``"window"`` is the paper's
    literal window regression on period means (``window`` .. ``rcond`` apply to it only)."""

    form: Literal["vehicle", "window"] = "vehicle"
    plan_horizon_s: float = Field(2.0, gt=0, le=10, description="vehicle form: planning horizon, s")
    smoothness_s2: float = Field(
        0.02, ge=0, le=10, description="vehicle form: weight of request steps (accel units), s²"
    )
    conservative_sigmas: float = Field(
        2.0, ge=0, le=10, description="vehicle form: gain margin (std) until the car is identified"
    )
    max_dead_time_s: float = Field(
        0.25, ge=0, le=1.0, description="vehicle form: largest powertrain dead time considered, s"
    )
    prior_lag_s: float = Field(
        0.3, ge=0, le=5.0, description="vehicle form: powertrain lag assumed until identified, s"
    )
    capability_margin: float = Field(
        0.8, gt=0, le=1, description="vehicle form: share of the identified capability used"
    )
    governor_gap_mps: float = Field(
        0.2, ge=0, le=5, description="a saturated controller this far behind holds the reference"
    )
    # The bounds of the bounds: a road vehicle (a 100 kg quadricycle to a 100 t road train, a
    # 0.1 m to a 1.5 m wheel). Outside them a value is a slip of units (tonnes for kg, say), and
    # the gain's range they imply would overflow the filter's arithmetic.
    mass_min_kg: float = Field(
        800.0, ge=100, le=100_000, description="vehicle form: lightest car believed, kg"
    )
    mass_max_kg: float = Field(
        4000.0, ge=100, le=100_000, description="vehicle form: heaviest car believed, kg"
    )
    wheel_radius_min_m: float = Field(
        0.25, ge=0.1, le=1.5, description="vehicle form: smallest wheel, m"
    )
    wheel_radius_max_m: float = Field(
        0.40, ge=0.1, le=1.5, description="vehicle form: largest wheel, m"
    )
    window: int = Field(20, ge=4, le=500, description="estimates in the identification window")
    horizon: int = Field(10, ge=1, le=200, description="control periods designed ahead")
    identification: Literal["inverse", "forward"] = "forward"
    input_gain_sign: Literal[-1, 1] | None = Field(
        1, description="sign of the torque→speed gain (+1), or None if unknown"
    )
    excitation_nm: float = Field(
        50.0, ge=0, le=1000, description="start-up excitation amplitude while the window is short"
    )
    max_condition: float = Field(
        float("inf"),
        ge=1,
        allow_inf_nan=True,
        description="a worse-conditioned window keeps the last good fit (inf: no limit)",
    )
    rcond: float = Field(1e-9, gt=0, lt=1)

    @field_validator("max_condition", mode="before")
    @classmethod
    def _infinity_as_written(cls, value: Any) -> Any:
        # strict JSON (the journal's header) writes inf as "Infinity"; TOML writes inf
        if isinstance(value, str) and value in ("Infinity", "inf", "+inf"):
            return float("inf")
        return value

    @model_validator(mode="after")
    def _ranges(self) -> ControllerConfig:
        if self.mass_min_kg >= self.mass_max_kg:
            raise ValueError("mass_min_kg: must be below mass_max_kg")
        if self.wheel_radius_min_m >= self.wheel_radius_max_m:
            raise ValueError("wheel_radius_min_m: must be below wheel_radius_max_m")
        return self


class ReferenceConfig(Section):
    """Comfort limits of the set-speed shaping, inside ISO 15622's envelope for ACC
    (+2.0 / −3.5 m/s², the braking figure a 2 s average; jerk 2.5 m/s³ at speed, 5 below
    5 m/s). The reference keeps a margin below the envelope (1.8 / 3.2 m/s²) so that the
    controller can still close an error while the reference accelerates or brakes at its
    limit; the controller's desired trajectory keeps to the envelope itself."""

    max_accel_mps2: float = Field(
        1.8, gt=0, le=2.0, description="reference's largest acceleration, m/s²"
    )
    max_decel_mps2: float = Field(
        3.2, gt=0, le=3.5, description="reference's largest deceleration, m/s²"
    )
    envelope_accel_mps2: float = Field(
        2.0, gt=0, le=2.0, description="the car's largest acceleration, m/s² (ISO 15622: 2.0)"
    )
    envelope_decel_mps2: float = Field(
        3.5, gt=0, le=3.5, description="the car's largest deceleration, m/s² (ISO 15622: 3.5)"
    )
    max_jerk_mps3: float = Field(
        2.5, gt=0, le=5.0, description="largest jerk at speed, m/s³ (comfort: 2.5)"
    )
    max_jerk_low_speed_mps3: float = Field(
        5.0, gt=0, le=5.0, description="largest jerk below low_speed_mps, m/s³ (comfort: 5)"
    )
    low_speed_mps: float = Field(
        5.0, ge=0, le=20, description="below this speed the low-speed jerk limit applies, m/s"
    )
    follow_powertrain_lag: bool = Field(
        True,
        description=(
            "pass the shaped reference through the powertrain's identified delay (lag + dead "
            "time) before the car is asked to follow it: no catching up on a delay, so no jerk "
            "beyond the limit; the set speed is reached that much later"
        ),
    )

    @model_validator(mode="after")
    def _inside_envelope(self) -> ReferenceConfig:
        if self.max_accel_mps2 > self.envelope_accel_mps2:
            raise ValueError("max_accel_mps2: must not exceed envelope_accel_mps2")
        if self.max_decel_mps2 > self.envelope_decel_mps2:
            raise ValueError("max_decel_mps2: must not exceed envelope_decel_mps2")
        return self


class SafetyConfig(Section):
    """Command limits and engagement rules (DESIGN.md §4)."""

    torque_min_nm: float = Field(-3000.0, le=0)
    torque_max_nm: float = Field(2000.0, ge=0)
    rate_limit_nm_per_s: float = Field(5000.0, gt=0, description="largest change of the request")
    min_valid_speed_sensors: int = Field(3, ge=1, le=len(SPEED_SENSORS))
    max_set_speed_mps: float = Field(45.0, gt=0, le=70)

    @model_validator(mode="after")
    def _limits(self) -> SafetyConfig:
        if self.torque_min_nm >= self.torque_max_nm:
            raise ValueError("torque_min_nm: must be below torque_max_nm")
        lowest, highest, step = torque_signal_range()
        for name in ("torque_min_nm", "torque_max_nm"):
            value = getattr(self, name)
            if not lowest <= value <= highest:
                raise ValueError(
                    f"{name}: {value:g} N·m is outside the torque request's DBC range "
                    f"[{lowest:g}, {highest:g}] N·m"
                )
            steps = value / step
            if abs(steps - round(steps)) > 1e-9:
                raise ValueError(
                    f"{name}: {value:g} N·m is not on the torque request's {step:g} N·m grid"
                )
        return self


class JournalConfig(Section):
    """The tick journal for ``rpic-can replay`` (docs/replay.md); off unless ``path`` is set."""

    path: Path | None = Field(
        None, strict=False, description="write the tick journal (JSON Lines) here"
    )
    max_bytes: int = Field(
        256 * 1024 * 1024,
        ge=64 * 1024,
        description="size at which the file moves to PATH.1 (one older file is kept), bytes",
    )
    flush_interval_s: float = Field(
        0.5, gt=0, le=10, description="queued records are written at least this often (s)"
    )

    _a_file = field_validator("path", mode="before")(names_a_file)

    @field_validator("path")
    @classmethod
    def _written_plain(cls, value: Path | None) -> Path | None:
        if value is not None and value.name.endswith(".gz"):
            raise ValueError(
                f"the journal is written as plain text, not gzip: name it without .gz, got "
                f"{str(value)!r} (a rotated file can be compressed afterwards: replay reads "
                ".jsonl.gz)"
            )
        return value


class ServiceConfig(Section):
    """The whole configuration file."""

    bus: BusConfig = BusConfig()
    loop: LoopConfig = LoopConfig()
    sensors: SensorsConfig = SensorsConfig()
    fusion: FusionConfig = FusionConfig()
    compensation: CompensationConfig = CompensationConfig()
    design: DesignConfig = DesignConfig()
    controller: ControllerConfig = ControllerConfig()
    reference: ReferenceConfig = ReferenceConfig()
    safety: SafetyConfig = SafetyConfig()
    validity: ValidityConfig = ValidityConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    journal: JournalConfig = JournalConfig()
    security: SecurityConfig = SecurityConfig()

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """Enabled speed sensors in status-mask order."""
        return tuple(n for n in SPEED_SENSORS if self.sensors.by_name(n).enabled)

    @model_validator(mode="after")
    def _consistent(self) -> ServiceConfig:
        enabled = len(self.sensor_names)
        if enabled == 0:
            raise ValueError("sensors: every speed sensor is disabled")
        if self.safety.min_valid_speed_sensors > enabled:
            raise ValueError(
                f"safety.min_valid_speed_sensors: {self.safety.min_valid_speed_sensors} "
                f"exceeds the {enabled} enabled sensors"
            )
        m = self.fusion.max_corrupted
        if m is not None and m > fusion_max_corrupted(enabled):
            raise ValueError(
                f"fusion.max_corrupted: {m} exceeds the {fusion_max_corrupted(enabled)} that "
                f"{enabled} enabled sensors tolerate (a healthy majority is needed)"
            )
        self._files_of_their_own()
        dead_ticks = math.ceil(self.controller.max_dead_time_s / self.loop.tick_s)
        if self.controller.form == "vehicle" and dead_ticks > MAX_DEAD_TICKS:
            raise ValueError(
                f"controller.max_dead_time_s: {self.controller.max_dead_time_s:g} s is "
                f"{dead_ticks} ticks at loop.rate_hz {self.loop.rate_hz:g}, more than the "
                f"{MAX_DEAD_TICKS} the lag identification considers; lower one of them"
            )
        per_tick = self.safety.rate_limit_nm_per_s * self.loop.tick_s
        step = torque_signal_range()[2]
        if per_tick < step:
            raise ValueError(
                f"safety.rate_limit_nm_per_s: {self.safety.rate_limit_nm_per_s:g} N·m/s is less "
                f"than one {step:g} N·m step per {self.loop.tick_s:g} s tick"
            )
        return self

    def _files_of_their_own(self) -> None:
        """Every file setting names a file no other one names: two on one file would destroy
        each other's content (the journal written over the calibration, the freshness state
        over the key)."""
        named: dict[str, str] = {}
        for setting, path in (
            ("journal.path", self.journal.path),
            ("telemetry.save_path", self.telemetry.save_path),
            ("compensation.state_path", self.compensation.state_path),
            ("security.state_path", self.security.state_path),
            ("security.key_file", self.security.key_file),
        ):
            if path is None:
                continue
            where = os.path.normpath(os.path.abspath(path))
            if where in named:
                raise ValueError(
                    f"{named[where]} and {setting}: both name {where}; each needs a file of its own"
                )
            named[where] = setting


def _format_errors(error: ValidationError) -> list[tuple[str, str]]:
    out = []
    for item in error.errors():
        path = ".".join(str(p) for p in item["loc"]) or "(file)"
        message = item["msg"].removeprefix("Value error, ")
        out.append((path, message))
    return out


def parse_config(data: dict[str, Any], source: str = "<dict>") -> ServiceConfig:
    """Validate a decoded TOML document; raise :class:`ConfigError` naming every bad field."""
    try:
        return ServiceConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(source, _format_errors(error)) from None


def load_config(path: str | Path) -> ServiceConfig:
    """Read and validate a TOML configuration file."""
    file = Path(path)
    if file.is_dir():
        raise ConfigError(str(file), [("(file)", "is a directory, not a TOML file")])
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as error:
        raise ConfigError(str(file), [("(file)", f"cannot be read: {error.strerror}")]) from None
    except UnicodeDecodeError as error:
        raise ConfigError(
            str(file),
            [("(file)", f"is not UTF-8 text (byte {error.start}): not a TOML configuration")],
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(str(file), [("(file)", f"is not valid TOML: {error}")]) from None
    return parse_config(data, str(file))
