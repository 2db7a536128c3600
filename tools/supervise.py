#!/usr/bin/env python3
"""A small, honest model of how systemd supervises one service, driven by the unit file itself.

For machines (and test VMs) where systemd cannot run: it starts COMMAND in place of the unit's
``ExecStart=``, speaks the ``sd_notify`` protocol, and applies the unit's ``Type=``, ``Restart=``,
timeouts, watchdog, kill signals and start rate limit the way systemd's service state machine
(``src/core/service.c``) does, printing one line per event::

    python3 tools/supervise.py --unit service/rpic-can.service [--set Key=Value ...]
                               [--events FILE] -- COMMAND [ARGS...]

Exit status: 0 when the unit ends ``inactive`` (a clean stop, or a clean final exit that
Restart= does not restart), 1 when it ends ``failed`` (start limit hit, a failure Restart= does
not restart, a stop that needed SIGKILL or ended with an unclean exit), 2 for usage or unit-file
errors. Standard library only (Python 3.11+, Linux).

What is modelled (systemd semantics, checked against systemd's source):

* Unit file syntax: ``[Section]`` headers, ``Key=Value`` with whitespace around ``=`` ignored,
  ``#``/``;`` comment lines (also between continued lines), a trailing backslash continues the
  line, the last assignment wins, an empty assignment resets to the default, unknown keys and
  sections are ignored. A malformed value of a modelled key is an error naming file:line, key and
  value. ``--set Key=Value`` overrides are applied after the file, like a drop-in.
* Settings and their defaults when missing (systemd's built-in manager defaults):
  ``Type=simple`` (also ``exec``, ``notify``; ``idle`` behaves as ``simple``), ``Restart=no``,
  ``RestartSec=100ms``, ``TimeoutStartSec=90s``, ``TimeoutStopSec=90s``, ``TimeoutSec=`` (both),
  ``TimeoutAbortSec=`` (unset: TimeoutStopSec applies), ``WatchdogSec=0`` (off),
  ``KillSignal=SIGTERM``, ``FinalKillSignal=SIGKILL``, ``WatchdogSignal=SIGABRT``,
  ``KillMode=control-group`` (also ``mixed``, ``process``), ``SendSIGKILL=yes``,
  ``NotifyAccess=none`` (becomes ``main`` for Type=notify or with a watchdog, as in systemd),
  ``SuccessExitStatus=`` (empty), ``StartLimitIntervalSec=10s``, ``StartLimitBurst=5`` (in
  ``[Unit]``; the old ``[Service]`` ``StartLimitInterval=``/``StartLimitBurst=`` also work).
  Time spans use systemd's parser: ``200ms``, ``1s``, ``5`` (seconds), ``1min 30s``, ``1.5h``,
  ``infinity``; a time-out of 0 means infinity (TimeoutAbortSec=0: at once), a watchdog of 0
  or infinity means off.
* Notify protocol: a private AF_UNIX datagram socket in a fresh temporary directory (an abstract
  ``@`` name if no directory can be made) is passed as ``$NOTIFY_SOCKET``; the sender of every
  datagram is taken from its SCM_CREDENTIALS. NotifyAccess=main/exec accept only the main
  process; =all any process of the service; rejected messages are counted and reported.
  ``READY=1``, ``STATUS=``, ``STOPPING=1``, ``WATCHDOG=1``, ``WATCHDOG=trigger``,
  ``WATCHDOG_USEC=`` and ``EXTEND_TIMEOUT_USEC=`` are interpreted; other fields are ignored and
  passed file descriptors are closed.
* Start: Type=simple is up at once; Type=exec once execve() succeeded; Type=notify when the main
  process sends READY=1, which must come within TimeoutStartSec, else the start fails with result
  ``timeout`` (KillSignal, then SIGKILL after TimeoutStopSec, as on a stop). A notify service
  that exits cleanly before READY=1 fails with result ``protocol``.
* Watchdog: with WatchdogSec set the child gets ``$WATCHDOG_USEC`` and ``$WATCHDOG_PID``. The
  timer is armed when the service becomes ready (READY=1 for notify; at once for simple) or by an
  earlier WATCHDOG=1, and re-armed by every WATCHDOG=1. When it expires: WatchdogSignal (SIGABRT)
  to the service, SIGKILL after TimeoutAbortSec, result ``watchdog``.
* Exit classification: exit status 0 or one in SuccessExitStatus, or death by SIGHUP, SIGINT,
  SIGTERM, SIGPIPE or a signal in SuccessExitStatus, is ``success``; other exit statuses are
  ``exit-code``, other signals ``signal``, a core dump ``core-dump``; a result the supervisor
  caused first (``timeout``, ``watchdog``, ``protocol``) takes precedence. Restart= then decides
  with systemd's table, after RestartSec. Every start (the first one too) passes the start rate
  limit, a fixed window like systemd's: the first start opens a window of StartLimitIntervalSec,
  and a start beyond StartLimitBurst within it ends supervision (``start-limit-hit``); the unit's
  result then stays that of the failure before, as in systemd.
* Stopping and killing: SIGTERM, SIGINT or SIGHUP to the supervisor stop the service (no
  restart): KillSignal (followed by SIGCONT, as systemd does) to the main process and, with
  KillMode=control-group, to every other process of the service; after TimeoutStopSec SIGKILL.
  When the main process has gone, the rest of the service gets KillSignal again, then SIGKILL
  after TimeoutStopSec (systemd's final-sigterm/final-sigkill). Repeated stop signals change
  nothing, as repeated stop jobs do not in systemd. A stop during the restart delay gives up the
  restart and the unit ends ``inactive`` (exit status 0), as systemd's does.

Simplifications versus real systemd (also in docs/supervise.md):

* No cgroup. The service's processes are approximated as: every descendant of the supervisor
  (it makes itself a child subreaper, so orphaned grandchildren stay its descendants) plus every
  member of the main process's process group, read from ``/proc``; without ``/proc`` it falls back
  to ``killpg`` on that group. A process that escapes both (a daemon reparented elsewhere) is not
  found; zombies count as gone.
* The main process runs in its own session and process group (``setsid``, as systemd does), with
  signals reset to default, stdin on /dev/null, stdout/stderr inherited from the supervisor, and
  the supervisor's own environment (minus any inherited NOTIFY_SOCKET/WATCHDOG_*/LISTEN_*) plus
  NOTIFY_SOCKET/WATCHDOG_USEC/WATCHDOG_PID. User=, Group=, Environment=, WorkingDirectory=,
  UMask=, sandboxing and resource limits are not applied; the keys that change the process
  lifecycle but are not modelled (ExecStartPre= and friends, RestartPreventExitStatus=, ...) are
  listed in the ``config`` event as ``unmodelled``.
* No ExecStartPre/Post/Stop/StopPost/Reload, no drop-in directories, no dependencies, no
  RuntimeMaxSec, RestartSteps, RestartMode, TimeoutStart/StopFailureMode (always ``terminate``),
  OOMPolicy (an OOM kill shows as result ``signal``), FDSTORE, MAINPID= or reload protocol.
  SuccessExitStatus= takes numbers and signal names, not exit status names.
* WATCHDOG=1 is honoured while starting or running, not while stopping; a failure to fork reports
  result ``resources``; an exec failure is exit status 203 (systemd's EXIT_EXEC), result
  ``exit-code``.
* A malformed value is an error (exit status 2); systemd logs and ignores such a line.
* If the supervisor itself is killed with SIGKILL, the service keeps running.

Output: one line per event on stdout, ``supervise: EVENT key=value ...`` (a value with spaces
or quotes is a JSON string; durations are seconds in keys ending ``_s``), flushed at once.
``--events FILE`` writes the same events as JSON Lines with ``t_s``, CLOCK_MONOTONIC seconds
(comparable with ``time.monotonic()`` in other processes). See docs/supervise.md for the list.
"""

from __future__ import annotations

import argparse
import array
import contextlib
import json
import math
import os
import re
import secrets
import selectors
import shlex
import shutil
import signal
import socket
import struct
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn, TextIO

__all__ = [
    "Assignment",
    "EventLog",
    "StartLimit",
    "Supervisor",
    "UnitFileError",
    "UnitSettings",
    "classify_exit",
    "format_event",
    "load_unit",
    "main",
    "parse_event_line",
    "parse_signal",
    "parse_timespan",
    "parse_timespan_us",
    "read_unit_file",
    "settings_from_assignments",
    "shall_restart",
    "signal_name",
]

EXIT_INACTIVE = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_EXEC = 203  # systemd's EXIT_EXEC: the child could not execve() the command

SERVICE_TYPES = ("simple", "exec", "notify", "idle")
RESTART_POLICIES = (
    "no",
    "always",
    "on-success",
    "on-failure",
    "on-abnormal",
    "on-abort",
    "on-watchdog",
)
NOTIFY_ACCESS = ("none", "main", "exec", "all")
KILL_MODES = ("control-group", "mixed", "process")
RESULTS = (
    "success",
    "exit-code",
    "signal",
    "core-dump",
    "watchdog",
    "timeout",
    "protocol",
    "resources",
    "start-limit-hit",
)
CLEAN_SIGNALS = frozenset({signal.SIGHUP, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE})

# Keys that change the process lifecycle under systemd but are not modelled here.
UNMODELLED_KEYS = frozenset(
    {
        "ExecCondition",
        "ExecStartPre",
        "ExecStartPost",
        "ExecReload",
        "ExecStop",
        "ExecStopPost",
        "RestartPreventExitStatus",
        "RestartForceExitStatus",
        "RestartSteps",
        "RestartMaxDelaySec",
        "RestartMode",
        "RestartKillSignal",
        "RuntimeMaxSec",
        "RuntimeRandomizedExtraSec",
        "RemainAfterExit",
        "ExitType",
        "SendSIGHUP",
        "TimeoutStartFailureMode",
        "TimeoutStopFailureMode",
        "StartLimitAction",
        "FailureAction",
        "SuccessAction",
        "OOMPolicy",
        "PIDFile",
        "BusName",
        "FileDescriptorStoreMax",
        "User",
        "Group",
        "Environment",
        "EnvironmentFile",
        "WorkingDirectory",
        "UMask",
    }
)


class UnitFileError(ValueError):
    """A unit file (or a ``--set`` override) that cannot be read or has a malformed value."""


# --------------------------------------------------------------------------------------------
# Values: time spans, signals, exit statuses, booleans


_USEC_PER_SEC = 1_000_000
_USEC_INFINITY = 2**64 - 1
# systemd's time units in its own matching order (prefix match: the first that fits wins).
_TIME_UNITS: tuple[tuple[str, int], ...] = (
    ("seconds", 1_000_000),
    ("second", 1_000_000),
    ("sec", 1_000_000),
    ("s", 1_000_000),
    ("minutes", 60_000_000),
    ("minute", 60_000_000),
    ("min", 60_000_000),
    ("months", 2_629_800_000_000),
    ("month", 2_629_800_000_000),
    ("M", 2_629_800_000_000),
    ("msec", 1_000),
    ("ms", 1_000),
    ("m", 60_000_000),
    ("hours", 3_600_000_000),
    ("hour", 3_600_000_000),
    ("hr", 3_600_000_000),
    ("h", 3_600_000_000),
    ("days", 86_400_000_000),
    ("day", 86_400_000_000),
    ("d", 86_400_000_000),
    ("weeks", 604_800_000_000),
    ("week", 604_800_000_000),
    ("w", 604_800_000_000),
    ("years", 31_557_600_000_000),
    ("year", 31_557_600_000_000),
    ("y", 31_557_600_000_000),
    ("usec", 1),
    ("us", 1),
    ("\u03bcs", 1),  # GREEK SMALL LETTER MU
    ("\u00b5s", 1),  # MICRO SIGN
)
_WHITESPACE = " \t\n\r"


def parse_timespan_us(text: str, default_unit_us: int = _USEC_PER_SEC) -> int | None:
    """A systemd time span in microseconds, or None for ``infinity``.

    Follows systemd's ``parse_time()``: numbers with an optional fraction, each followed by an
    optional unit (default: seconds), summed (``1min 30s``, ``1min30``, ``1.5h``). Raises
    ValueError saying what is wrong.
    """
    p = text.lstrip(_WHITESPACE)
    if p.startswith("infinity"):
        if p[len("infinity") :].strip(_WHITESPACE):
            raise ValueError("text after 'infinity'")
        return None
    total = 0
    something = False
    i = 0
    n = len(p)
    while True:
        while i < n and p[i] in _WHITESPACE:
            i += 1
        if i == n:
            if not something:
                raise ValueError("empty time span")
            break
        if p[i] == "-":
            raise ValueError("negative time span")
        start = i
        j = i + 1 if p[i] == "+" and i + 1 < n and p[i + 1].isdigit() else i
        k = j
        while k < n and p[k].isascii() and p[k].isdigit():
            k += 1
        integer = int(p[j:k]) if k > j else 0
        end_of_number = k if k > j else start
        fraction: str | None = None
        if end_of_number < n and p[end_of_number] == ".":
            q = end_of_number + 1
            while q < n and p[q].isascii() and p[q].isdigit():
                q += 1
            fraction = p[end_of_number + 1 : q]
            after = q
        elif end_of_number == start:
            raise ValueError(f"expected a number at {p[start:]!r}")
        else:
            after = end_of_number
        unit_at = after
        while unit_at < n and p[unit_at] in _WHITESPACE:
            unit_at += 1
        multiplier = default_unit_us
        resume = unit_at
        for suffix, usec in _TIME_UNITS:
            if p.startswith(suffix, unit_at):
                multiplier = usec
                resume = unit_at + len(suffix)
                break
        else:
            if unit_at == after and after < n:
                raise ValueError(f"unknown unit at {p[after:]!r}")
        total += integer * multiplier
        if fraction is not None:
            if not fraction:
                raise ValueError("a '.' must be followed by digits")
            scale = multiplier // 10
            for digit in fraction:
                total += int(digit) * scale
                scale //= 10
        if total >= _USEC_INFINITY:
            raise ValueError("time span out of range")
        something = True
        i = resume
    return total


def parse_timespan(text: str) -> float:
    """A systemd time span in seconds (``math.inf`` for ``infinity``); see parse_timespan_us."""
    usec = parse_timespan_us(text)
    return math.inf if usec is None else usec / _USEC_PER_SEC


def parse_signal(text: str) -> int:
    """A signal number from ``SIGTERM``, ``TERM``, ``15``, ``SIGRTMIN+3`` (systemd's rules)."""
    value = text.strip()
    if value.isdigit():
        number = int(value)
        if 1 <= number < signal.NSIG:
            return number
        raise ValueError(f"no signal number {number}")
    name = value[3:] if value.startswith("SIG") else value
    if name and name.isupper() and name.isalnum() and not name.startswith("RT"):
        try:
            return int(signal.Signals["SIG" + name])
        except KeyError:
            pass
    rtmin, rtmax = int(signal.SIGRTMIN), int(signal.SIGRTMAX)
    number = -1
    if match := re.fullmatch(r"RTMIN(?:\+(\d+))?", name):
        number = rtmin + int(match[1] or 0)
    elif match := re.fullmatch(r"RTMAX(?:-(\d+))?", name):
        number = rtmax - int(match[1] or 0)
    if rtmin <= number <= rtmax:
        return number
    raise ValueError("not a signal name or number")


def signal_name(number: int) -> str:
    """``SIGTERM`` for 15; ``SIGRTMIN+n`` for real-time signals; the number if unknown."""
    try:
        return signal.Signals(number).name
    except ValueError:
        pass
    rtmin, rtmax = int(signal.SIGRTMIN), int(signal.SIGRTMAX)
    return f"SIGRTMIN+{number - rtmin}" if rtmin < number <= rtmax else str(number)


def _parse_bool(text: str) -> bool:
    value = text.strip().lower()
    if value in ("1", "yes", "y", "true", "t", "on"):
        return True
    if value in ("0", "no", "n", "false", "f", "off"):
        return False
    raise ValueError("not a boolean (yes/no, true/false, on/off, 1/0)")


def _parse_choice(text: str, choices: Sequence[str]) -> str:
    if text in choices:
        return text
    raise ValueError(f"expected one of {', '.join(choices)}")


def _parse_exit_statuses(text: str) -> tuple[frozenset[int], frozenset[int]]:
    codes: set[int] = set()
    signals: set[int] = set()
    for word in text.split():
        if word.isdigit():
            code = int(word)
            if code > 255:
                raise ValueError(f"exit status {code} is not in 0..255")
            codes.add(code)
            continue
        try:
            signals.add(parse_signal(word))
        except ValueError:
            raise ValueError(
                f"{word!r} is neither an exit status number nor a signal name "
                "(exit status names are not modelled; use the number)"
            ) from None
    return frozenset(codes), frozenset(signals)


# --------------------------------------------------------------------------------------------
# The unit file


@dataclass(frozen=True)
class Assignment:
    """One ``Key=Value`` line: its section, and where it came from (``file:line`` or ``--set``)."""

    section: str
    key: str
    value: str
    where: str


@dataclass(frozen=True)
class UnitSettings:
    """The settings of one service unit that the supervisor models, with systemd's defaults.

    Durations are seconds; ``math.inf`` means infinity (no time-out). ``watchdog_s`` 0 means off.
    ``timeout_abort_s`` None means "TimeoutStopSec applies".
    """

    path: str = ""
    type: str = "simple"
    restart: str = "no"
    restart_s: float = 0.1
    timeout_start_s: float = 90.0
    timeout_stop_s: float = 90.0
    timeout_abort_s: float | None = None
    watchdog_s: float = 0.0
    kill_signal: int = int(signal.SIGTERM)
    final_kill_signal: int = int(signal.SIGKILL)
    watchdog_signal: int = int(signal.SIGABRT)
    kill_mode: str = "control-group"
    send_sigkill: bool = True
    notify_access: str = "none"
    start_limit_interval_s: float = 10.0
    start_limit_burst: int = 5
    success_exit_codes: frozenset[int] = frozenset()
    success_signals: frozenset[int] = frozenset()
    unmodelled: tuple[str, ...] = ()

    @property
    def effective_notify_access(self) -> str:
        """NotifyAccess as systemd applies it: ``main`` if unset and notify or a watchdog."""
        if self.notify_access == "none" and (self.type == "notify" or self.watchdog_s > 0):
            return "main"
        return self.notify_access

    @property
    def watchdog_enabled(self) -> bool:
        return 0 < self.watchdog_s < math.inf

    @property
    def abort_timeout_s(self) -> float:
        return self.timeout_stop_s if self.timeout_abort_s is None else self.timeout_abort_s


_Values = dict[str, Any]
_Handler = Callable[[str, _Values], None]


def _timeout(field: str) -> _Handler:
    def handle(value: str, values: _Values) -> None:
        seconds = parse_timespan(value)
        values[field] = math.inf if seconds == 0 else seconds

    return handle


def _timespan(field: str) -> _Handler:
    def handle(value: str, values: _Values) -> None:
        values[field] = parse_timespan(value)

    return handle


def _both_timeouts(value: str, values: _Values) -> None:
    _timeout("timeout_start_s")(value, values)
    values["timeout_stop_s"] = values["timeout_start_s"]


def _choice(field: str, choices: Sequence[str]) -> _Handler:
    def handle(value: str, values: _Values) -> None:
        values[field] = _parse_choice(value, choices)

    return handle


def _service_type(value: str, values: _Values) -> None:
    if value in ("forking", "oneshot", "dbus", "notify-reload"):
        raise ValueError(f"Type={value} is not modelled (supported: {', '.join(SERVICE_TYPES)})")
    values["type"] = _parse_choice(value, SERVICE_TYPES)


def _kill_mode(value: str, values: _Values) -> None:
    if value == "none":
        raise ValueError(f"KillMode=none is not modelled (supported: {', '.join(KILL_MODES)})")
    values["kill_mode"] = _parse_choice(value, KILL_MODES)


def _signal_field(field: str) -> _Handler:
    def handle(value: str, values: _Values) -> None:
        values[field] = parse_signal(value)

    return handle


def _send_sigkill(value: str, values: _Values) -> None:
    values["send_sigkill"] = _parse_bool(value)


def _burst(value: str, values: _Values) -> None:
    if not value.isdigit():
        raise ValueError("not an unsigned integer")
    values["start_limit_burst"] = int(value)


def _success_exit_status(value: str, values: _Values) -> None:
    codes, signals = _parse_exit_statuses(value)
    values["success_exit_codes"] = values.get("success_exit_codes", frozenset()) | codes
    values["success_signals"] = values.get("success_signals", frozenset()) | signals


# (section, key) -> (fields reset by an empty assignment, handler)
_HANDLERS: dict[tuple[str, str], tuple[tuple[str, ...], _Handler]] = {
    ("Service", "Type"): (("type",), _service_type),
    ("Service", "Restart"): (("restart",), _choice("restart", RESTART_POLICIES)),
    ("Service", "RestartSec"): (("restart_s",), _timespan("restart_s")),
    ("Service", "TimeoutStartSec"): (("timeout_start_s",), _timeout("timeout_start_s")),
    ("Service", "TimeoutStopSec"): (("timeout_stop_s",), _timeout("timeout_stop_s")),
    ("Service", "TimeoutSec"): (("timeout_start_s", "timeout_stop_s"), _both_timeouts),
    ("Service", "TimeoutAbortSec"): (("timeout_abort_s",), _timespan("timeout_abort_s")),
    ("Service", "WatchdogSec"): (("watchdog_s",), _timespan("watchdog_s")),
    ("Service", "KillSignal"): (("kill_signal",), _signal_field("kill_signal")),
    ("Service", "FinalKillSignal"): (("final_kill_signal",), _signal_field("final_kill_signal")),
    ("Service", "WatchdogSignal"): (("watchdog_signal",), _signal_field("watchdog_signal")),
    ("Service", "KillMode"): (("kill_mode",), _kill_mode),
    ("Service", "SendSIGKILL"): (("send_sigkill",), _send_sigkill),
    ("Service", "NotifyAccess"): (("notify_access",), _choice("notify_access", NOTIFY_ACCESS)),
    ("Service", "SuccessExitStatus"): (
        ("success_exit_codes", "success_signals"),
        _success_exit_status,
    ),
    ("Service", "StartLimitInterval"): (
        ("start_limit_interval_s",),
        _timespan("start_limit_interval_s"),
    ),
    ("Service", "StartLimitBurst"): (("start_limit_burst",), _burst),
    ("Unit", "StartLimitIntervalSec"): (
        ("start_limit_interval_s",),
        _timespan("start_limit_interval_s"),
    ),
    ("Unit", "StartLimitInterval"): (
        ("start_limit_interval_s",),
        _timespan("start_limit_interval_s"),
    ),
    ("Unit", "StartLimitBurst"): (("start_limit_burst",), _burst),
}


def read_unit_file(path: Path) -> list[Assignment]:
    """The ``Key=Value`` assignments of a unit file, in order, with systemd's line syntax."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UnitFileError(f"{path}: cannot read the unit file: {exc}") from None
    assignments: list[Assignment] = []
    section: str | None = None
    continued: str | None = None
    continued_from = 0
    for number, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.lstrip(_WHITESPACE)
        if stripped[:1] in ("#", ";"):
            continue  # comment lines are skipped, also between continued lines
        logical = raw if continued is None else continued + raw
        first_line = number if continued is None else continued_from
        trailing = len(logical) - len(logical.rstrip("\\"))
        if trailing % 2 == 1:  # an unescaped backslash at the end continues the line
            continued = logical[:-1] + " "
            continued_from = first_line
            continue
        continued = None
        line = logical.strip(_WHITESPACE)
        if not line:
            continue
        where = f"{path}:{first_line}"
        if line.startswith("["):
            if not line.endswith("]") or len(line) < 3:
                raise UnitFileError(f"{where}: invalid section header {line!r}")
            section = line[1:-1]
            continue
        if section is None or "=" not in line:
            continue  # systemd ignores (with a warning) assignments outside a section, no '='
        key, _, value = line.partition("=")
        key, value = key.strip(_WHITESPACE), value.strip(_WHITESPACE)
        if key:
            assignments.append(Assignment(section, key, value, where))
    if continued is not None:
        line = continued.strip(_WHITESPACE)
        if section is not None and "=" in line:
            key, _, value = line.partition("=")
            where = f"{path}:{continued_from}"
            assignments.append(Assignment(section, key.strip(), value.strip(), where))
    return assignments


def _override_assignment(text: str) -> Assignment:
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key:
        raise UnitFileError(f"--set: {text!r}: expected Key=Value")
    for section in ("Service", "Unit"):
        if (section, key) in _HANDLERS:
            return Assignment(section, key, value, "--set")
    known = sorted({k for _, k in _HANDLERS})
    raise UnitFileError(
        f"--set: {key}={value}: {key} is not a setting this model knows (known: {', '.join(known)})"
    )


def settings_from_assignments(assignments: Iterable[Assignment], path: str = "") -> UnitSettings:
    """Apply assignments in order (later wins, empty resets) over systemd's defaults."""
    values: _Values = {}
    unmodelled: list[str] = []
    for item in assignments:
        entry = _HANDLERS.get((item.section, item.key))
        if entry is None:
            if (
                item.section in ("Unit", "Service")
                and item.key in UNMODELLED_KEYS
                and item.key not in unmodelled
            ):
                unmodelled.append(item.key)
            continue
        fields, handler = entry
        if not item.value:
            for name in fields:
                values.pop(name, None)
            continue
        try:
            handler(item.value, values)
        except ValueError as exc:
            raise UnitFileError(f"{item.where}: {item.key}={item.value}: {exc}") from None
    return replace(UnitSettings(path=path, unmodelled=tuple(unmodelled)), **values)


def load_unit(path: Path, overrides: Sequence[str] = ()) -> UnitSettings:
    """Read a unit file and apply ``--set Key=Value`` overrides after it (like a drop-in)."""
    assignments = read_unit_file(path)
    assignments += [_override_assignment(text) for text in overrides]
    return settings_from_assignments(assignments, str(path))


# --------------------------------------------------------------------------------------------
# systemd's decisions, as pure functions


def classify_exit(
    code: str,
    status: int,
    success_exit_codes: frozenset[int] = frozenset(),
    success_signals: frozenset[int] = frozenset(),
) -> str:
    """systemd's result for a main process that ended: code is exited, killed or dumped.

    ``status`` is the exit status for ``exited`` and the signal number otherwise.
    """
    if code == "exited":
        return "success" if status == 0 or status in success_exit_codes else "exit-code"
    if code == "killed":
        return "success" if status in CLEAN_SIGNALS or status in success_signals else "signal"
    if code == "dumped":
        return "core-dump"
    raise ValueError(f"unknown exit code kind {code!r}")


def shall_restart(restart: str, result: str) -> bool:
    """Whether Restart= restarts after a unit result (systemd's ``service_shall_restart``)."""
    if restart == "no":
        return False
    if restart == "always":
        return True
    if restart == "on-success":
        return result == "success"
    if restart == "on-failure":
        return result != "success"
    if restart == "on-abnormal":
        return result not in ("success", "exit-code")
    if restart == "on-watchdog":
        return result == "watchdog"
    if restart == "on-abort":
        return result in ("signal", "core-dump")
    raise ValueError(f"unknown Restart= policy {restart!r}")


class StartLimit:
    """systemd's start rate limit: a fixed window opened by the first start, not sliding.

    More than ``burst`` starts within ``interval_s`` of the window's first start are refused;
    a start after the window has passed opens a new one. 0 for either disables the limit.
    """

    def __init__(self, interval_s: float, burst: int) -> None:
        self.interval_s = interval_s
        self.burst = burst
        self._begin_s: float | None = None
        self._count = 0

    def allow(self, now_s: float) -> bool:
        if self.interval_s <= 0 or self.burst <= 0:
            return True
        if self._begin_s is None or now_s - self._begin_s > self.interval_s:
            self._begin_s = now_s
            self._count = 1
            return True
        self._count += 1
        return self._count <= self.burst


# --------------------------------------------------------------------------------------------
# Events


_BARE = re.compile(r"[A-Za-z0-9_.,:/@+-]+")
_FIELD = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)=("(?:[^"\\]|\\.)*"|\S*)')


def _text_value(value: object) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "infinity" if math.isinf(value) else f"{value:.3f}"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list | tuple | frozenset | set):
        return _text_value(",".join(str(item) for item in value))
    text = str(value)
    return text if _BARE.fullmatch(text) else json.dumps(text, ensure_ascii=False)


def _json_value(value: object) -> object:
    if isinstance(value, float) and math.isinf(value):
        return "infinity"
    if isinstance(value, float):
        return round(value, 6)
    if isinstance(value, frozenset | set):
        return sorted(value)
    if isinstance(value, tuple):
        return list(value)
    return value


def format_event(event: str, fields: Mapping[str, object]) -> str:
    """``supervise: EVENT key=value ...``; fields whose value is None are left out."""
    parts = [f"supervise: {event}"]
    parts += [f"{key}={_text_value(value)}" for key, value in fields.items() if value is not None]
    return " ".join(parts)


def parse_event_line(line: str) -> tuple[str, dict[str, str]] | None:
    """The event name and fields (as text) of a ``supervise:`` line, or None for other lines."""
    if not line.startswith("supervise: "):
        return None
    body = line[len("supervise: ") :].rstrip("\n")
    event, _, rest = body.partition(" ")
    fields: dict[str, str] = {}
    for match in _FIELD.finditer(rest):
        raw = match[2]
        fields[match[1]] = str(json.loads(raw)) if raw.startswith('"') else raw
    return event, fields


class EventLog:
    """Writes each event as a text line to ``out`` and, optionally, as JSON to ``jsonl``."""

    def __init__(self, out: TextIO, jsonl: TextIO | None = None) -> None:
        self._out: TextIO | None = out
        self._jsonl = jsonl

    def emit(self, event: str, **fields: object) -> None:
        now_s = time.monotonic()
        if self._out is not None:
            try:
                self._out.write(format_event(event, fields) + "\n")
                self._out.flush()
            except (BrokenPipeError, OSError, ValueError):
                self._out = None  # a closed stdout must not stop the supervision
        if self._jsonl is not None:
            record: dict[str, object] = {"t_s": round(now_s, 6), "event": event}
            record.update({k: _json_value(v) for k, v in fields.items() if v is not None})
            self._jsonl.write(json.dumps(record, ensure_ascii=False) + "\n")
            self._jsonl.flush()

    def close(self) -> None:
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None


# --------------------------------------------------------------------------------------------
# Processes


_CREDENTIALS = struct.Struct("iII")  # struct ucred: pid, uid, gid
_NOTIFY_BUFFER = 4096  # systemd's NOTIFY_BUFFER_MAX (PIPE_BUF)
_MAX_FDS = 253  # SCM_MAX_FD
_PR_SET_CHILD_SUBREAPER = 36


def _become_subreaper() -> bool:
    """Make orphaned descendants reparent to this process (prctl PR_SET_CHILD_SUBREAPER)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0)
    except (ImportError, OSError, AttributeError):
        return False


def _proc_table() -> dict[int, tuple[int, int, str]] | None:
    """pid -> (parent pid, process group, state letter) for every process, from /proc."""
    try:
        names = os.listdir("/proc")
    except OSError:
        return None
    table: dict[int, tuple[int, int, str]] = {}
    for name in names:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as stat:
                data = stat.read()
        except OSError:
            continue
        fields = data[data.rfind(b")") + 2 :].split()
        if len(fields) >= 3:
            table[int(name)] = (int(fields[1]), int(fields[2]), fields[0].decode())
    return table if table else None


def _exec_child(
    argv: Sequence[str], env: dict[str, str], watchdog: bool, error_fd: int
) -> NoReturn:
    """In the forked child: a fresh session, default signals, stdin /dev/null, then execve."""
    try:
        os.setsid()
        for signum in signal.valid_signals():
            if signum in (signal.SIGKILL, signal.SIGSTOP):
                continue
            with contextlib.suppress(OSError, ValueError, RuntimeError):
                signal.signal(signum, signal.SIG_DFL)
        with contextlib.suppress(ValueError):
            signal.set_wakeup_fd(-1)
        signal.pthread_sigmask(signal.SIG_SETMASK, ())
        devnull = os.open(os.devnull, os.O_RDONLY)
        if devnull != 0:
            os.dup2(devnull, 0)
            os.close(devnull)
        if watchdog:
            env["WATCHDOG_PID"] = str(os.getpid())
        os.execvpe(argv[0], list(argv), env)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.write(error_fd, f"{argv[0]}: {exc}".encode(errors="replace"))
    os._exit(EXIT_EXEC)


class _SpawnError(Exception):
    pass


# --------------------------------------------------------------------------------------------
# The supervisor


START = "start"
RUNNING = "running"
STOP_WATCHDOG = "stop-watchdog"
STOP_SIGTERM = "stop-sigterm"
STOP_SIGKILL = "stop-sigkill"
FINAL_SIGTERM = "final-sigterm"
FINAL_SIGKILL = "final-sigkill"
AUTO_RESTART = "auto-restart"
DEAD = "dead"
_STOP_STATES = (STOP_WATCHDOG, STOP_SIGTERM, STOP_SIGKILL)
_FINAL_STATES = (FINAL_SIGTERM, FINAL_SIGKILL)
_POLL_S = 0.05  # how often an emptying process group is checked
_IDLE_POLL_S = 1.0  # safety net: reap and check even without a wake-up


class Supervisor:
    """Runs ``command`` as the main process of the unit described by ``settings``.

    One instance supervises one unit until it ends inactive or failed; ``run()`` returns the
    exit status (0 inactive, 1 failed). Single-threaded: one select loop over the notify socket
    and a signal wake-up pipe, with deadlines on CLOCK_MONOTONIC.
    """

    def __init__(
        self,
        settings: UnitSettings,
        command: Sequence[str],
        events: EventLog,
        environ: Mapping[str, str] | None = None,
    ) -> None:
        if not command:
            raise ValueError("no command to run")
        self.settings = settings
        self.command = list(command)
        self.events = events
        self._environ = dict(os.environ if environ is None else environ)
        self._limit = StartLimit(settings.start_limit_interval_s, settings.start_limit_burst)
        self._state = DEAD
        self._deadline_s: float | None = None
        self._watchdog_deadline_s: float | None = None
        self._watchdog_s = settings.watchdog_s
        self._main: int | None = None
        self._pgid: int | None = None
        self._started_at_s = 0.0
        self._status: str | None = None
        self._notify_stopping = False
        self._result = "success"
        self._forbid_restart = False
        self._starts = 0
        self._restarts = 0
        self._rejected = 0
        self._pings = 0
        self._wait_group = False
        self._exit_status: int | None = None
        self._pending_signals: list[int] = []
        self._selector = selectors.DefaultSelector()
        self._sock: socket.socket | None = None
        self._sock_dir: str | None = None
        self._notify_address: str | None = None
        self._wake_r = -1
        self._wake_w = -1
        self._old_handlers: dict[int, Any] = {}
        self._old_wakeup_fd = -1
        self._subreaper = False

    # -- public ------------------------------------------------------------------------------

    def run(self) -> int:
        """Supervise until the unit ends; returns 0 (inactive) or 1 (failed)."""
        self._setup()
        try:
            self._emit_config()
            self._start()
            while self._exit_status is None:
                self._loop_once()
            return self._exit_status
        finally:
            self._teardown()

    # -- setup -------------------------------------------------------------------------------

    def _setup(self) -> None:
        self._subreaper = _become_subreaper()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, self._drain_wakeup)
        self._old_wakeup_fd = signal.set_wakeup_fd(self._wake_w, warn_on_full_buffer=False)
        for signum in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            self._old_handlers[signum] = signal.signal(signum, self._on_signal)
        if self.settings.effective_notify_access != "none":
            self._open_notify_socket()

    def _teardown(self) -> None:
        for signum, handler in self._old_handlers.items():
            signal.signal(signum, handler)
        signal.set_wakeup_fd(self._old_wakeup_fd)
        self._selector.close()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        if self._sock is not None:
            self._sock.close()
        if self._sock_dir is not None:
            shutil.rmtree(self._sock_dir, ignore_errors=True)

    def _open_notify_socket(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        try:
            directory = tempfile.mkdtemp(prefix="supervise-")
            self._sock_dir = directory
            path = os.path.join(directory, "notify")
            if len(os.fsencode(path)) >= 108:
                raise OSError("socket path too long")
            sock.bind(path)
            self._notify_address = path
        except OSError:
            if self._sock_dir is not None:
                shutil.rmtree(self._sock_dir, ignore_errors=True)
                self._sock_dir = None
            name = f"supervise-{os.getpid()}-{secrets.token_hex(8)}"
            sock.bind("\0" + name)
            self._notify_address = "@" + name
        self._sock = sock
        self._selector.register(sock, selectors.EVENT_READ, self._drain_notify)

    def _emit_config(self) -> None:
        s = self.settings
        self.events.emit(
            "config",
            unit=s.path,
            type=s.type,
            restart=s.restart,
            restart_s=s.restart_s,
            timeout_start_s=s.timeout_start_s,
            timeout_stop_s=s.timeout_stop_s,
            timeout_abort_s=s.abort_timeout_s,
            watchdog_s=s.watchdog_s,
            watchdog_signal=signal_name(s.watchdog_signal),
            kill_signal=signal_name(s.kill_signal),
            final_kill_signal=signal_name(s.final_kill_signal),
            kill_mode=s.kill_mode,
            send_sigkill=s.send_sigkill,
            notify_access=s.effective_notify_access,
            start_limit_interval_s=s.start_limit_interval_s,
            start_limit_burst=s.start_limit_burst,
            success_exit_status=[str(n) for n in sorted(s.success_exit_codes)]
            + [signal_name(n) for n in sorted(s.success_signals)],
            unmodelled=list(s.unmodelled),
            notify_socket=self._notify_address,
            subreaper=self._subreaper,
            command=shlex.join(self.command),
        )

    # -- the loop ----------------------------------------------------------------------------

    def _loop_once(self) -> None:
        for key, _ in self._selector.select(self._next_timeout_s()):
            callback: Callable[[], None] = key.data
            callback()
        # systemd's order: notify messages (above), then SIGCHLD, then stop requests, timers.
        self._reap()
        self._handle_signals()
        self._check_progress()
        self._check_timers()

    def _next_timeout_s(self) -> float:
        now_s = time.monotonic()
        timeout_s = _IDLE_POLL_S
        for deadline_s in (self._deadline_s, self._watchdog_deadline_s):
            if deadline_s is not None:
                timeout_s = min(timeout_s, deadline_s - now_s)
        if self._wait_group and self._main is None:
            timeout_s = min(timeout_s, _POLL_S)
        return max(0.0, timeout_s)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if signum != signal.SIGCHLD:
            self._pending_signals.append(signum)

    def _drain_wakeup(self) -> None:
        try:
            while os.read(self._wake_r, 512):
                pass
        except (BlockingIOError, InterruptedError):
            pass

    def _handle_signals(self) -> None:
        while self._pending_signals:
            self._on_stop_request(self._pending_signals.pop(0))

    def _check_timers(self) -> None:
        now_s = time.monotonic()
        if self._deadline_s is not None and now_s >= self._deadline_s:
            self._deadline_s = None
            self._on_timeout()
        # The watchdog goes last: everything else that might be a sign of life comes first.
        if self._watchdog_deadline_s is not None and time.monotonic() >= self._watchdog_deadline_s:
            self._watchdog_deadline_s = None
            if self._state in (START, RUNNING):
                self.events.emit("watchdog-timeout", pid=self._main, limit_s=self._watchdog_s)
                self._enter_signal(STOP_WATCHDOG, "watchdog")

    def _set_state(self, state: str, timeout_s: float | None = None) -> None:
        self._state = state
        if timeout_s is None or math.isinf(timeout_s):
            self._deadline_s = None
        else:
            self._deadline_s = time.monotonic() + timeout_s
        if state not in (START, RUNNING):
            self._watchdog_deadline_s = None

    # -- starting ----------------------------------------------------------------------------

    def _start(self) -> None:
        if not self._limit.allow(time.monotonic()):
            self.events.emit(
                "start-limit-hit",
                starts=self._starts,
                interval_s=self.settings.start_limit_interval_s,
                burst=self.settings.start_limit_burst,
            )
            # systemd: service_enter_dead(START_LIMIT_HIT) keeps an earlier failure's result.
            self._enter_dead("start-limit-hit", allow_restart=False)
            return
        self._result = "success"
        self._status = None
        self._notify_stopping = False
        self._watchdog_s = self.settings.watchdog_s
        self._pings = 0
        self._starts += 1
        try:
            pid, exec_error = self._spawn()
        except _SpawnError as exc:
            self.events.emit("spawn-failed", error=str(exc))
            self._enter_signal(STOP_SIGTERM, "resources")
            return
        self._main = pid
        self._pgid = pid
        self._started_at_s = time.monotonic()
        self.events.emit("started", pid=pid, start=self._starts, restarts=self._restarts)
        kind = self.settings.type
        if kind in ("simple", "idle"):
            self._enter_running()
        else:
            self._set_state(START, self.settings.timeout_start_s)
        if exec_error is not None:
            self.events.emit("exec-failed", pid=pid, error=exec_error)
        elif kind == "exec" and self._state == START:
            self._enter_running()

    def _child_environment(self) -> dict[str, str]:
        env = {
            key: value
            for key, value in self._environ.items()
            if key not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")
            and not key.startswith("LISTEN_")
        }
        if self._notify_address is not None:
            env["NOTIFY_SOCKET"] = self._notify_address
        if self.settings.watchdog_enabled:
            env["WATCHDOG_USEC"] = str(round(self.settings.watchdog_s * _USEC_PER_SEC))
        return env

    def _spawn(self) -> tuple[int, str | None]:
        env = self._child_environment()
        error_r, error_w = os.pipe()
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, signal.valid_signals())
        try:
            pid = os.fork()
        except OSError as exc:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
            os.close(error_r)
            os.close(error_w)
            raise _SpawnError(f"fork: {exc}") from None
        if pid == 0:
            os.close(error_r)
            _exec_child(self.command, env, self.settings.watchdog_enabled, error_w)
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        os.close(error_w)
        chunks: list[bytes] = []
        try:
            while chunk := os.read(error_r, 4096):  # EOF once execve() succeeded
                chunks.append(chunk)
        finally:
            os.close(error_r)
        return pid, (b"".join(chunks).decode(errors="replace") if chunks else None)

    def _enter_running(self) -> None:
        """systemd's start-post → running: the service is up; arm the watchdog."""
        self._reset_watchdog()
        self._set_state(RUNNING)
        self.events.emit(
            "ready",
            pid=self._main,
            after_s=time.monotonic() - self._started_at_s,
            status=self._status,
        )
        if self._notify_stopping:
            self._stop_by_notify()

    def _reset_watchdog(self) -> None:
        if 0 < self._watchdog_s < math.inf:
            self._watchdog_deadline_s = time.monotonic() + self._watchdog_s
        else:
            self._watchdog_deadline_s = None

    # -- notify messages ---------------------------------------------------------------------

    def _drain_notify(self) -> None:
        assert self._sock is not None
        ancillary = socket.CMSG_SPACE(_CREDENTIALS.size) + socket.CMSG_SPACE(_MAX_FDS * 4)
        while True:
            try:
                data, ancdata, flags, _ = self._sock.recvmsg(
                    _NOTIFY_BUFFER, ancillary, socket.MSG_CMSG_CLOEXEC
                )
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.events.emit("notify-error", error=str(exc))
                return
            sender: int | None = None
            for level, kind, payload in ancdata:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == socket.SCM_CREDENTIALS and len(payload) >= _CREDENTIALS.size:
                    sender = _CREDENTIALS.unpack_from(payload)[0]
                elif kind == socket.SCM_RIGHTS:
                    fds = array.array("i")
                    fds.frombytes(payload[: len(payload) - len(payload) % fds.itemsize])
                    for fd in fds:  # no FDSTORE in this model: close what was passed
                        with contextlib.suppress(OSError):
                            os.close(fd)
            if flags & socket.MSG_TRUNC:
                self._reject(sender, "truncated")
            elif sender is None:
                self._reject(sender, "no-credentials")
            elif not self._authorized(sender):
                self._reject(sender, "not-main" if self._main is not None else "no-main")
            else:
                self._on_message(sender, _parse_datagram(data))

    def _authorized(self, sender: int) -> bool:
        access = self.settings.effective_notify_access
        if access in ("main", "exec"):
            return sender == self._main
        if access == "all":
            if sender == self._main:
                return True
            pids = self._service_pids()
            return pids is not None and sender in pids
        return False

    def _reject(self, sender: int | None, reason: str) -> None:
        self._rejected += 1
        self.events.emit(
            "notify-rejected",
            sender=sender,
            main=self._main,
            reason=reason,
            rejected=self._rejected,
        )

    def _on_message(self, pid: int, fields: Mapping[str, str]) -> None:
        if "STATUS" in fields:
            text = fields["STATUS"]
            new_status = text if text else None
        else:
            new_status = self._status
        changed = new_status != self._status
        self._status = new_status
        becomes_ready = False
        if fields.get("STOPPING") == "1":
            if not self._notify_stopping:
                self.events.emit("stopping", pid=pid, status=self._status)
                changed = False
            self._notify_stopping = True
            if self._state == RUNNING:
                self._stop_by_notify()
        elif not self._notify_stopping and fields.get("READY") == "1":
            becomes_ready = self.settings.type == "notify" and self._state == START
        if becomes_ready:
            self._enter_running()
        elif changed:
            self.events.emit("status", pid=pid, status=self._status)
        extend = fields.get("EXTEND_TIMEOUT_USEC")
        if extend is not None and extend.isdigit():
            until_s = time.monotonic() + int(extend) / _USEC_PER_SEC
            if self._deadline_s is not None and self._deadline_s < until_s:
                self._deadline_s = until_s
            if self._watchdog_deadline_s is not None and self._watchdog_deadline_s < until_s:
                self._watchdog_deadline_s = until_s
            self.events.emit("timeout-extended", pid=pid, by_s=int(extend) / _USEC_PER_SEC)
        watchdog = fields.get("WATCHDOG")
        if watchdog == "1" and self._state in (START, RUNNING):
            self._pings += 1
            self._reset_watchdog()
        elif watchdog == "trigger" and self._state in (START, RUNNING):
            self.events.emit("watchdog-trigger", pid=pid, status=self._status)
            self._enter_signal(STOP_WATCHDOG, "watchdog")
        override = fields.get("WATCHDOG_USEC")
        if override is not None and override.isdigit() and self._state in (START, RUNNING):
            self._watchdog_s = int(override) / _USEC_PER_SEC
            self.events.emit("watchdog-override", pid=pid, limit_s=self._watchdog_s)
            self._reset_watchdog()

    def _stop_by_notify(self) -> None:
        """STOPPING=1: as if SIGTERM had been sent; wait TimeoutStopSec for the exit."""
        self._wait_group = False
        self._set_state(STOP_SIGTERM, self.settings.timeout_stop_s)

    # -- stopping and killing ----------------------------------------------------------------

    def _on_stop_request(self, signum: int) -> None:
        if self._exit_status is not None:
            return
        self._forbid_restart = True
        self.events.emit("stop-requested", signal=signal_name(signum), state=self._state)
        if self._state in (START, RUNNING, STOP_WATCHDOG):
            self._enter_signal(STOP_SIGTERM, "success")
        elif self._state == AUTO_RESTART:
            self._finish(failed=False)  # systemd: a stop gives up the restart; unit inactive
        # Already stopping: like systemd, a repeated stop request changes nothing.

    def _service_pids(self) -> set[int] | None:
        """The service's processes (not zombies): descendants of this process and members of
        the main process's group. None when /proc cannot be read."""
        table = _proc_table()
        if table is None:
            return None
        me = os.getpid()
        children: dict[int, list[int]] = {}
        for pid, (ppid, _, _) in table.items():
            children.setdefault(ppid, []).append(pid)
        found: set[int] = set()
        stack = list(children.get(me, ()))
        while stack:
            pid = stack.pop()
            if pid not in found:
                found.add(pid)
                stack.extend(children.get(pid, ()))
        if self._pgid is not None:
            found.update(pid for pid, (_, pgrp, _) in table.items() if pgrp == self._pgid)
        return {pid for pid in found if pid != me and table[pid][2] not in ("Z", "X")}

    def _group_empty(self) -> bool:
        pids = self._service_pids()
        if pids is not None:
            return not pids
        if self._pgid is None:
            return True
        try:
            os.killpg(self._pgid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    @staticmethod
    def _send(pid: int, sig: int) -> bool:
        try:
            os.kill(pid, sig)
            if sig not in (signal.SIGKILL, signal.SIGCONT):
                os.kill(pid, signal.SIGCONT)  # systemd's kill_and_sigcont
        except (ProcessLookupError, PermissionError):
            return False
        return True

    def _kill(self, operation: str, state: str) -> bool:
        """Signal the service for a state; True if there is something to wait for."""
        s = self.settings
        sig = {"terminate": s.kill_signal, "kill": s.final_kill_signal}.get(
            operation, s.watchdog_signal
        )
        group = s.kill_mode == "control-group" or (s.kill_mode == "mixed" and operation == "kill")
        main = self._main
        others: list[int] = []
        fallback = False
        if group:
            pids = self._service_pids()
            if pids is None:
                fallback = self._pgid is not None and not self._group_empty()
            else:
                others = sorted(pids - {main} if main is not None else pids)
        if main is not None:
            self._send(main, sig)
        for pid in others:
            self._send(pid, sig)
        if fallback and self._pgid is not None:
            try:
                os.killpg(self._pgid, sig)
            except (ProcessLookupError, PermissionError):
                fallback = False
        self._wait_group = group and (bool(others) or fallback)
        if main is not None or others or fallback:
            self.events.emit(
                "kill",
                signal=signal_name(sig),
                main=main,
                others=len(others) if not fallback else "process-group",
                state=state,
            )
        return main is not None or self._wait_group

    def _enter_signal(self, state: str, result: str) -> None:
        """systemd's service_enter_signal: signal, then wait for the exit or move on."""
        if self._result == "success":
            self._result = result
        operation = {
            STOP_WATCHDOG: "watchdog",
            STOP_SIGTERM: "terminate",
            FINAL_SIGTERM: "terminate",
            STOP_SIGKILL: "kill",
            FINAL_SIGKILL: "kill",
        }[state]
        self._watchdog_deadline_s = None
        waiting = self._kill(operation, state)
        if waiting:
            timeout_s = (
                self.settings.abort_timeout_s
                if operation == "watchdog"
                else self.settings.timeout_stop_s
            )
            self._set_state(state, timeout_s)
        elif state in (STOP_WATCHDOG, STOP_SIGTERM) and self.settings.send_sigkill:
            self._enter_signal(STOP_SIGKILL, "success")
        elif state in _STOP_STATES:
            self._stop_post("success")
        elif state == FINAL_SIGTERM and self.settings.send_sigkill:
            self._enter_signal(FINAL_SIGKILL, "success")
        else:
            self._enter_dead("success", allow_restart=True)

    def _stop_post(self, result: str) -> None:
        """The main process is gone: the rest of the service gets KillSignal (final-sigterm)."""
        if self._result == "success":
            self._result = result
        self._enter_signal(FINAL_SIGTERM, "success")

    def _check_progress(self) -> None:
        if not self._wait_group or self._main is not None:
            return
        if self._state in _STOP_STATES and self._group_empty():
            self._stop_post("success")
        elif self._state in _FINAL_STATES and self._group_empty():
            self._enter_dead("success", allow_restart=True)

    def _on_timeout(self) -> None:
        state = self._state
        s = self.settings
        if state == START:
            self.events.emit("start-timeout", pid=self._main, limit_s=s.timeout_start_s)
            self._enter_signal(STOP_SIGTERM, "timeout")
        elif state in (STOP_WATCHDOG, STOP_SIGTERM):
            limit_s = s.abort_timeout_s if state == STOP_WATCHDOG else s.timeout_stop_s
            self.events.emit("stop-timeout", state=state, pid=self._main, limit_s=limit_s)
            if s.send_sigkill:
                self._enter_signal(STOP_SIGKILL, "timeout")
            else:
                self._stop_post("timeout")
        elif state == STOP_SIGKILL:
            self.events.emit("stop-timeout", state=state, pid=self._main, limit_s=s.timeout_stop_s)
            self._stop_post("timeout")  # "Processes still around after SIGKILL. Ignoring."
        elif state == FINAL_SIGTERM:
            self.events.emit("stop-timeout", state=state, limit_s=s.timeout_stop_s)
            if s.send_sigkill:
                self._enter_signal(FINAL_SIGKILL, "timeout")
            else:
                self._enter_dead("timeout", allow_restart=False)
        elif state == FINAL_SIGKILL:
            self.events.emit("stop-timeout", state=state, limit_s=s.timeout_stop_s)
            self._enter_dead("timeout", allow_restart=True)
        elif state == AUTO_RESTART:
            self._restarts += 1
            self._start()

    # -- the main process ending -------------------------------------------------------------

    def _reap(self) -> None:
        while True:
            try:
                pid, wait_status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            except InterruptedError:
                continue
            if pid == 0:
                return
            if pid == self._main:
                self._on_main_exit(pid, wait_status)

    def _on_main_exit(self, pid: int, wait_status: int) -> None:
        s = self.settings
        if os.WIFEXITED(wait_status):
            code, number = "exited", os.WEXITSTATUS(wait_status)
        elif os.WIFSIGNALED(wait_status):
            number = os.WTERMSIG(wait_status)
            code = "dumped" if os.WCOREDUMP(wait_status) else "killed"
        else:
            return
        result = classify_exit(code, number, s.success_exit_codes, s.success_signals)
        state = self._state
        if state == START and s.type == "notify" and result == "success":
            result = "protocol"  # never became ready, and never will
        self._main = None
        if self._result == "success":
            self._result = result
        self.events.emit(
            "exited",
            pid=pid,
            code=code,
            status=number if code == "exited" else None,
            signal=signal_name(number) if code != "exited" else None,
            result=self._result,
            runtime_s=time.monotonic() - self._started_at_s,
            watchdog_pings=self._pings if s.watchdog_enabled else None,
        )
        if state in (START, RUNNING):
            self._enter_signal(STOP_SIGTERM, result)
        elif state in _STOP_STATES:
            self._stop_post(result)
        elif state in _FINAL_STATES:  # a main process that outlived SIGKILL finally went
            self._enter_dead(result, allow_restart=True)

    def _enter_dead(self, result: str, allow_restart: bool) -> None:
        if self._result == "success":
            self._result = result
        self._wait_group = False
        self._main = None  # one that survived SIGKILL is left behind (reported as leftover)
        if self._forbid_restart:
            allow_restart = False
        if allow_restart and shall_restart(self.settings.restart, self._result):
            self.events.emit(
                "restarting",
                delay_s=self.settings.restart_s,
                restart=self.settings.restart,
                result=self._result,
            )
            self._set_state(AUTO_RESTART, self.settings.restart_s)
            return
        self._finish(failed=self._result != "success")

    def _finish(self, failed: bool) -> None:
        self._set_state(DEAD)
        leftover = self._service_pids()
        if leftover:
            self.events.emit("leftover", pids=sorted(leftover))
        self.events.emit("failed" if failed else "stopped", result=self._result)
        self._exit_status = EXIT_FAILED if failed else EXIT_INACTIVE


def _parse_datagram(data: bytes) -> dict[str, str]:
    """``KEY=VALUE`` lines of a notify datagram; the first occurrence of a key wins."""
    fields: dict[str, str] = {}
    for line in data.decode("utf-8", errors="replace").split("\n"):
        key, sep, value = line.partition("=")
        if sep and key and key not in fields:
            fields[key] = value
    return fields


# --------------------------------------------------------------------------------------------
# Command line


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="supervise.py",
        description="Run COMMAND as the main process of a systemd service unit, modelling "
        "systemd's supervision (Type=, Restart=, timeouts, watchdog, kill, start limit).",
    )
    parser.add_argument("--unit", required=True, type=Path, help="the .service unit file")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="Key=Value",
        help="override a unit setting after the file (repeatable), e.g. TimeoutStartSec=600",
    )
    parser.add_argument(
        "--events", type=Path, help="also write the events as JSON Lines to this file"
    )
    parser.add_argument(
        "command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...] (replaces ExecStart=)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    command: list[str] = list(args.command)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command:
        parser.error("no COMMAND given (put it after --)")
    try:
        settings = load_unit(args.unit, args.overrides)
    except UnitFileError as exc:
        print(f"supervise: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    jsonl: TextIO | None = None
    if args.events is not None:
        try:
            jsonl = open(args.events, "w", encoding="utf-8")  # noqa: SIM115 - closed by EventLog
        except OSError as exc:
            print(f"supervise: error: --events {args.events}: {exc}", file=sys.stderr)
            return EXIT_USAGE
    events = EventLog(sys.stdout, jsonl)
    try:
        return Supervisor(settings, command, events).run()
    finally:
        events.close()


if __name__ == "__main__":
    sys.exit(main())
