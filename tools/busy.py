#!/usr/bin/env python3
"""Run a command on a busy machine: N processes burn a CPU core each beside it.

    python3 tools/busy.py [--burners N] -- COMMAND [ARG ...]

The tests must hold on a user's laptop that runs other work (issue 13). This is the check:
``python3 tools/busy.py --burners 2 -- python3 dev.py test`` runs the suite with two cores'
worth of other work on the machine. The burners run at normal priority (they compete with the
command as a user's other work would), are started before the command and are killed when it
ends, however it ends. Prints the burners' count, the 1-minute load average before and after
and the command's wall time on stderr; exits with the command's exit code (2: usage error).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence


def burn(parent_pid: int) -> None:
    """Spin one core until killed, or until ``parent_pid`` is no longer this process's parent
    (busy.py itself was SIGKILLed: no burner outlives it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the command; we kill burners
    x = 0
    while os.getppid() == parent_pid:
        for _ in range(1_000_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF


def _stop(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)  # runs main's finally: the burners are killed


def _burners(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= 64:
        raise argparse.ArgumentTypeError(f"must be in 0..64, got {value}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tools/busy.py",
        description="Run COMMAND while N processes each burn a CPU core.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--burners", type=_burners, default=2, help="CPU-burning processes")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the command, after --")
    args = parser.parse_args(argv)
    command = list(args.command)
    if command and command[0] == "--":
        command = command[1:]
    if not command:
        parser.error("give the command to run after '--'")
    ctx = multiprocessing.get_context("spawn")
    me = os.getpid()
    procs = [ctx.Process(target=burn, args=(me,), daemon=True) for _ in range(args.burners)]
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _stop)
    load_before = os.getloadavg()[0]
    start = time.monotonic()
    try:
        for proc in procs:
            proc.start()
        try:
            rc = subprocess.call(command)
        except FileNotFoundError:
            print(f"busy.py: {command[0]!r} not found", file=sys.stderr)
            return 2
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.join(timeout=5)
    print(
        f"busy.py: {args.burners} burner(s); load 1-min {load_before:.1f} before, "
        f"{os.getloadavg()[0]:.1f} at the end; command took {time.monotonic() - start:.0f} s, "
        f"exit {rc}",
        file=sys.stderr,
    )
    return rc


if __name__ == "__main__":
    sys.exit(main())
