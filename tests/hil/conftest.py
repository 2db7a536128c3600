"""Fixtures for tests on a real SocketCAN vcan bus (run in the VM of tools/vcan_vm.py if need be).

Policy for ``@pytest.mark.vcan`` tests when the bus is missing: under ``CI=true`` they FAIL (a CI
run that silently skipped the bus tests would prove nothing); elsewhere they are skipped with the
reason. The interface name is ``vcan0`` unless ``RPIC_CAN_VCAN_CHANNEL`` names another one.
The same policy applies to the can-utils programs (``candump``, ``cansend``, ``cangen``).

The bus recorder is ``candump -L`` (Debian's can-utils), not python-can's ``can.Logger``: it is an
independent witness that shares no code with the project or with python-can, and its log format
(``(seconds.micros) channel ID#DATA``) is the one candump/canplayer users know. Use the
``candump_recorder`` fixture: ``rec = candump_recorder()`` starts a recorder on the channel and
returns once candump's socket is attached to the bus; ``rec.stop()`` ends it and returns the
frames as :class:`CandumpFrame` (all recorders are stopped at teardown; the raw log stays at
``rec.log_path``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Generator, Iterator
from pathlib import Path

import pytest

from hil.harness import RERUNS, STARVED, Budget, Witness, begin_test, rerun_when_starved

CHANNEL_ENV = "RPIC_CAN_VCAN_CHANNEL"
ARTIFACTS_ENV = "RPIC_CAN_HIL_ARTIFACTS"  # dev.py hil: out/hil (copied back from the VM)
CAN_UTILS = ("candump", "cansend", "cangen")
RCVLIST = Path("/proc/net/can/rcvlist_all")
RERUN_DELAY_S = 30.0
"""Pause before a starved test runs again, for a burst of load on the host to pass (10 s until
2026-12-24: the landing's three flood attempts, 10 s apart, were all starved)."""
WITNESS = pytest.StashKey[Witness]()
SESSION_START = pytest.StashKey[float]()
PASSED_STARVED = pytest.StashKey[list[str]]()


def vcan_channel() -> str:
    """Name of the vcan interface the tests use: ``$RPIC_CAN_VCAN_CHANNEL`` or ``vcan0``."""
    return os.environ.get(CHANNEL_ENV, "").strip() or "vcan0"


def interface_is_up(channel: str) -> bool:
    """True when network interface ``channel`` exists and is administratively up."""
    try:
        socket.if_nametoindex(channel)
        flags = int((Path("/sys/class/net") / channel / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return False
    return bool(flags & 0x1)  # IFF_UP


def missing_bus_reason(channel: str) -> str | None:
    """Why the vcan tests cannot run here, or None when ``channel`` and can-utils are present."""
    if not interface_is_up(channel):
        return (
            f"no up SocketCAN interface {channel!r} on this kernel; run the vcan tests with "
            "'python3 dev.py hil' (tools/vcan_vm.py boots a VM with one)"
        )
    absent = [tool for tool in CAN_UTILS if shutil.which(tool) is None]
    if absent:
        return f"can-utils programs {absent} not on PATH (apt-get install can-utils)"
    return None


def in_ci() -> bool:
    """True under CI=true, where a missing bus is a failure rather than a reason to skip."""
    return os.environ.get("CI", "").strip().lower() == "true"


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is None:
        return
    reason = missing_bus_reason(vcan_channel())
    if reason is None:
        return
    if in_ci():
        pytest.fail(f"CI=true and the vcan bus is unavailable: {reason}", pytrace=False)
    pytest.skip(reason)


def _rerun_condition(item: pytest.Item, error: BaseException | None = None) -> bool:
    """pytest-rerunfailures' condition for one vcan test (:func:`rerun_when_starved`)."""
    started = item.config.stash.get(SESSION_START, time.monotonic())
    return rerun_when_starved(error, item.stash.get(WITNESS, None), time.monotonic() - started)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every vcan test whose failure the VM's starvation explains runs again, up to RERUNS
    times (pytest-rerunfailures; the summary counts them as "rerun"); any other failure is
    final at once. (A conftest below the root is loaded at collection, after the session
    started: the session's clock for RERUN_UNTIL_S starts here.)"""
    config.stash.setdefault(SESSION_START, time.monotonic())
    for item in items:
        if item.get_closest_marker("vcan") is not None:
            condition = functools.partial(_rerun_condition, item)
            item.add_marker(
                pytest.mark.flaky(reruns=RERUNS, reruns_delay=RERUN_DELAY_S, condition=condition)
            )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    """A drive's check that failed on a starved VM is reported with what its witness saw; a
    drive that passed although the VM starved it is listed at the end of the session."""
    report = yield
    witness = item.stash.get(WITNESS, None)
    why = witness.why() if witness is not None and report.when == "call" else None
    if why is not None and report.failed:
        report.sections.append(
            (
                STARVED,
                f"{STARVED}, not the controller at fault: {why} (counted from the daemon's and "
                "the car's own records); the check above failed on that drive, and the test "
                "runs again while the session has time (conftest); run the vcan suite on a less "
                "loaded host",
            )
        )
    elif why is not None and report.passed:
        item.config.stash.setdefault(PASSED_STARVED, []).append(f"{item.nodeid}: {why}")
    return report


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    passed = terminalreporter.config.stash.get(PASSED_STARVED, [])
    if passed:
        terminalreporter.section("vcan drives that passed every check on a starved VM")
        for line in passed:
            terminalreporter.write_line(line)


@dataclasses.dataclass(frozen=True)
class CandumpFrame:
    """One line of a ``candump -L`` log: receive time (s since the epoch), channel and frame."""

    timestamp_s: float
    channel: str
    arbitration_id: int
    data: bytes
    is_extended_id: bool
    is_remote_frame: bool
    is_fd: bool

    @staticmethod
    def parse(line: str) -> CandumpFrame:
        """Parse ``(1700000000.123456) vcan0 123#DEADBEEF`` (also ``##`` FD and ``#R`` RTR)."""
        try:
            stamp, channel, frame = line.split()
            timestamp_s = float(stamp.strip("()"))
            ident, _, payload = frame.partition("#")
        except ValueError as exc:
            raise ValueError(f"line: not a candump -L line: {line!r}") from exc
        is_fd = payload.startswith("#")
        if is_fd:
            payload = payload[2:]  # the flags nibble after '##'
        is_remote = payload.upper().startswith("R")
        try:
            data = b"" if is_remote else bytes.fromhex(payload)
            arbitration_id = int(ident, 16)
        except ValueError as exc:
            raise ValueError(f"line: bad identifier or payload in {line!r}") from exc
        return CandumpFrame(
            timestamp_s=timestamp_s,
            channel=channel,
            arbitration_id=arbitration_id,
            data=data,
            is_extended_id=len(ident) == 8,
            is_remote_frame=is_remote,
            is_fd=is_fd,
        )


def _receiver_count(channel: str) -> int:
    """Number of CAN_RAW receivers registered on ``channel`` (from /proc/net/can/rcvlist_all)."""
    try:
        text = RCVLIST.read_text()
    except OSError:
        return -1
    return sum(1 for line in text.splitlines() if line.split()[:1] == [channel])


CANDUMP_QUEUE_BYTES = 8 * 2**20
"""The recorder's socket receive queue (``candump -r``; as root it is granted past rmem_max):
seconds of the flood drive's 4000 frames/s, so a recorder not run for a while loses none."""


class CandumpRecorder:
    """A ``candump -L <channel>`` subprocess writing a log file; stop() returns its frames."""

    def __init__(self, channel: str, log_path: Path, start_timeout_s: float = 30.0) -> None:
        if start_timeout_s <= 0:
            raise ValueError(f"start_timeout_s: must be positive seconds, got {start_timeout_s}")
        self.channel = channel
        self.log_path = log_path
        before = _receiver_count(channel)
        self._log = log_path.open("wb")
        self._proc = subprocess.Popen(
            ["candump", "-L", "-r", str(CANDUMP_QUEUE_BYTES), channel],
            stdout=self._log,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + start_timeout_s
        # candump prints nothing when ready; its receiver appearing in the kernel's list means
        # it is attached. Without /proc/net/can, fall back to a fixed pause.
        if before < 0:
            time.sleep(1.0)
        while before >= 0 and _receiver_count(channel) <= before:
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode(errors="replace") if self._proc.stderr else ""
                raise RuntimeError(f"candump -L {channel} exited {self._proc.returncode}: {err}")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"candump -L {channel} not attached after {start_timeout_s} s")
            time.sleep(0.02)

    def stop(self) -> list[CandumpFrame]:
        """End candump (SIGINT, as a user would) and return the frames it logged, in order."""
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=10)
        if self._proc.stderr is not None:
            self._proc.stderr.close()
        self._log.close()
        return self.frames()

    def frames(self) -> list[CandumpFrame]:
        """The frames logged so far."""
        text = self.log_path.read_text()
        return [CandumpFrame.parse(line) for line in text.splitlines() if line.strip()]


@pytest.fixture(autouse=True)
def keep_artifacts(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[None]:
    """After each test, copy its temporary directory (daemon, vehicle and attacker logs, the
    candump log, ground truth) to ``$RPIC_CAN_HIL_ARTIFACTS/<test name>`` when that is set: in
    the VM the test's own /tmp is gone when the guest powers off. A rerun's go to
    ``<test name>.rerunN``. Autouse, so it is torn down after the recorders have stopped."""
    yield
    root = os.environ.get(ARTIFACTS_ENV, "").strip()
    if root:
        reruns = getattr(request.node, "execution_count", 1) - 1  # pytest-rerunfailures' count
        name = request.node.name + (f".rerun{reruns}" if reruns > 0 else "")
        shutil.copytree(tmp_path, Path(root) / name, dirs_exist_ok=True)


@pytest.fixture(autouse=True)
def hil_budget() -> Budget:
    """Each test's own time budget for its processes (hil/harness.py)."""
    return begin_test()


@pytest.fixture
def witness(request: pytest.FixtureRequest) -> Witness:
    """This drive's :class:`Witness` (hil/harness.py): hand it the daemon's log and the truth
    CSV once the processes have stopped, before the first check."""
    seen = Witness()
    request.node.stash[WITNESS] = seen
    return seen


@pytest.fixture
def channel() -> str:
    """The vcan interface name for this run."""
    return vcan_channel()


@pytest.fixture
def candump_recorder(tmp_path: Path, channel: str) -> Iterator[Callable[[], CandumpRecorder]]:
    """Factory: each call starts a ``candump -L`` recorder on the channel (stopped at teardown)."""
    started: list[CandumpRecorder] = []

    def start() -> CandumpRecorder:
        recorder = CandumpRecorder(channel, tmp_path / f"candump-{len(started)}.log")
        started.append(recorder)
        return recorder

    yield start
    for recorder in started:
        recorder.stop()
