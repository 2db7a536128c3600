"""The learnt wheel calibration kept across restarts (``compensation.state_path``).

A small JSON document (:meth:`rpic_can.sensor_compensation.WheelCalibration.state`) in the
unit's ``StateDirectory``. Written atomically — to a temporary file beside it, flushed and
synced, then renamed over the old one — so a power cut leaves the old or the new document,
never half of one. A document that cannot be read or used is moved aside to ``PATH.bad``
(kept for inspection, never overwritten by the next save) and the car starts uncalibrated; a
directory at ``PATH`` is left where it is (the state is then not kept: every save fails, and
says so).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

__all__ = ["load_state", "move_aside", "save_state"]


def load_state(path: Path) -> dict[str, Any] | None:
    """The document at ``path``, or None if there is none yet.

    Raises:
        ValueError: naming the path: unreadable, not JSON, or not a JSON object.
    """
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, not a state file (name a file in it)")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as error:
        raise ValueError(f"{path}: cannot be read ({error.strerror or error})") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(document, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(document).__name__}")
    return document


def save_state(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (see the module docstring).

    Raises:
        OSError: the directory is not writable, the disk is full, ...
    """
    tmp = path.with_name(f".{path.name}.tmp")
    data = json.dumps(state, indent=1, sort_keys=True) + "\n"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):  # a save that failed leaves nothing behind
            tmp.unlink()
        raise


def move_aside(path: Path) -> Path | None:
    """Rename an unusable document to ``PATH.bad``; returns the new path (None if it failed, or
    if ``path`` is a directory: only a document is ever moved, never what holds others)."""
    if path.is_dir():
        return None
    bad = path.with_name(path.name + ".bad")
    try:
        os.replace(path, bad)
    except OSError:
        return None
    return bad
