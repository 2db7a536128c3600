"""The base of every configuration model: the one place the strictness rules are written.

A section is a frozen pydantic model that refuses unknown keys, never coerces (a TOML string or
boolean never becomes a number, or back; an integer is accepted where a number is expected) and
refuses infinite or NaN numbers. Each module that takes settings owns its section
(:class:`rpic_can.validity.ValidityConfig`, :class:`rpic_can.telemetry_config.TelemetryConfig`,
...), and :class:`rpic_can.config.ServiceConfig` composes them: a rule lives in one model, and
the runtime objects take the validated model as it is.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["Section"]


class Section(BaseModel):
    """Strict, frozen, closed: see the module docstring."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
