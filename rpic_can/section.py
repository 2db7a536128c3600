"""The base of every configuration model: the one place the strictness rules are written.

A section is a frozen pydantic model that refuses unknown keys, never coerces (a TOML string or
boolean never becomes a number, or back; an integer is accepted where a number is expected) and
refuses infinite or NaN numbers. Each module that takes settings owns its section
(:class:`rpic_can.validity.ValidityConfig`, :class:`rpic_can.telemetry_config.TelemetryConfig`,
...), and :class:`rpic_can.config.ServiceConfig` composes them: a rule lives in one model, and
the runtime objects take the validated model as it is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict

__all__ = ["Section", "names_a_file"]


class Section(BaseModel):
    """Strict, frozen, closed: see the module docstring."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def names_a_file(value: Any) -> Any:
    """The rule of every setting that names a file (a pydantic ``mode="before"`` field
    validator): an empty name, or one that ends in a folder (``.``, ``..``), is refused, since
    the file would be the current directory or its parent."""
    if isinstance(value, str | Path) and (
        str(value).strip() == "" or Path(value).name in ("", ".", "..")
    ):
        raise ValueError(f"must name a file, got {str(value)!r}")
    return value
