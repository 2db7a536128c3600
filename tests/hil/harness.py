"""What the HIL tests share: the processes, their time budget, ground truth and replay (the HIL
configuration and cruise drive are :mod:`sim.hil_drive`'s, shared with the benchmarks).

``rpic-can run`` (the real CLI, the real SocketCAN bus), ``python -m sim vehicle`` and
``python -m sim attack`` run as subprocesses on vcan0; Debian's ``candump -L`` records the bus as
an independent witness (conftest). Rates: in the emulated VM Python runs ~40x slower than on the
host, numpy's kernels more (docs/vcan-vm.md), so the service ticks at 10 Hz instead of 100 Hz; it
designs every 0.1 s as in production (one tick a period); the vehicle steps its world every
20 ms. At 20 Hz the vehicle form's worst planning tick (a set-speed step with several bounds
active: 0.6–0.75 ms on the host) overran the 50 ms tick once per cruise drive in the VM.
"""

from __future__ import annotations

import csv
import math
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import pytest

from sim.hil_drive import TICK_S, hil_config

ROOT = Path(__file__).resolve().parents[2]
RPIC_CAN = Path(sys.executable).parent / "rpic-can"
UNIT = ROOT / "service" / "rpic-can.service"
SIM = (sys.executable, "-m", "sim")
START_TIMEOUT_S = 600.0  # Python start-up in the emulated VM takes tens of seconds
TEST_BUDGET_S = 540.0
"""The wall time one HIL test may spend on its processes (starting, driving, replaying): below
pytest's 600 s per-test timeout (pyproject.toml), so a test on a starved VM fails saying so and
what took how long, not with pytest-timeout's stack dump of a wait."""

STARVED = "the VM was starved"
"""How every failure that the VM's starvation explains begins (the explicit checks in the tests, the
budget's, and the witness's verdict on a failed drive): the HIL conftest reruns those tests."""

# Tracking tolerance against the shaped reference, on the settled ticks (sim.metrics: engaged, 3 s
# after an engagement or a set-speed change). The paper's cruise run (Fig. 5-6: a 5 -> 15 step under
# disturbances w in [-1, 0.01] per step) settles into a band of about +-1 of its set point, with
# a lag; it gives no sharper figure. These bounds were set for the paper's window form, whose
# simulated worst case on this drive was 0.96 m/s (rms 0.15). For the vehicle form the
# simulator gives, for this configuration and the cruise drive (benchmarks/bench_tracking.py: the
# same CruiseControl in simulated time, 30 seeds without and 30 with a biased wheel), the runs'
# largest |v - r| at median 0.15 m/s and worst 0.24 m/s, their rms at median 0.036 and worst
# 0.051 m/s; on a loaded VM (one CPU burner on the host) the cruise drive measured 0.22 / 0.050.
# The bounds stay where they are because the fault drives' holds share them (a GNSS ramp, stopped
# sensors, a flood), which the benchmark does not simulate. They fail a controller that does
# not track: the paper's inverse fit freezes the torque (rms 6 m/s), and the lock-in
# docs/controller.md describes lost 3.2 m/s on the hill (rms 1.2 m/s). A fusion that follows a
# lying sensor is caught on the status masks.
TRACK_MAX_MPS = 2.0
TRACK_RMS_MPS = 0.4

# A driver who drives at 9 m/s by hand, then engages cruise at 14 m/s at 8 s.
STEADY_SCRIPT = """
initial_speed_mps = 5.0

[[event]]
time_s = 0.5
driver_speed_mps = 9.0

[[event]]
time_s = 8.0
engage = true
set_speed_mps = 14.0
"""


class Budget:
    """One HIL test's wall time: every wait on the VM's processes spends from it.

    A process that is slow to start on a loaded host is not a failure by itself; a test whose
    processes together outlast ``total_s`` is, and :meth:`starved` says so with the time each
    step took, so a starved VM is never mistaken for a controller or harness fault.
    """

    def __init__(
        self, total_s: float = TEST_BUDGET_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not total_s > 0:
            raise ValueError(f"total_s: must be positive seconds, got {total_s}")
        self.total_s = total_s
        self._clock = clock
        self._start = clock()
        self.steps: list[tuple[str, float]] = []

    def left_s(self) -> float:
        """Seconds left (negative once overspent)."""
        return self.total_s - (self._clock() - self._start)

    def timeout_s(self, limit_s: float) -> float:
        """``limit_s`` cut to what is left, never below zero."""
        return max(0.0, min(limit_s, self.left_s()))

    def spent(self) -> bool:
        return self.left_s() <= 0.0

    def note(self, step: str, took_s: float) -> None:
        """Record that ``step`` ("daemon started", ...) took ``took_s`` seconds."""
        self.steps.append((step, took_s))

    def starved(self, waiting_for: str, waited_s: float) -> NoReturn:
        done = ", ".join(f"{step} in {took:.0f} s" for step, took in self.steps) or "nothing"
        pytest.fail(
            f"{STARVED}: still waiting for {waiting_for} after {waited_s:.0f} s when "
            f"this test's {self.total_s:.0f} s were spent (before that: {done}). On a quiet VM "
            "each process starts in well under a minute (docs/vcan-vm.md); run the vcan suite "
            "on a less loaded host.",
            pytrace=False,
        )


_budget = Budget()


def begin_test() -> Budget:
    """A fresh :class:`Budget` for the test about to run (conftest calls this for each)."""
    global _budget
    _budget = Budget()
    return _budget


def budget() -> Budget:
    """The running test's budget."""
    return _budget


class Process:
    """A subprocess whose output lines are collected (and waited for) in the background.
    Waits are cut to the running test's :func:`budget`."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self.name = log.stem
        self.lines: list[str] = []
        self._seen = threading.Condition()
        self.proc = subprocess.Popen(
            args,
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with self.log.open("w", encoding="utf-8") as out:
            for line in self.proc.stdout:
                out.write(line)
                out.flush()
                with self._seen:
                    self.lines.append(line)
                    self._seen.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> float:
        """Wait until the process prints a line containing ``text``; returns the seconds waited.
        Fails when it exits first or ``timeout_s`` passes, or as starved when the test's budget
        runs out first."""
        start = time.monotonic()
        deadline = start + budget().timeout_s(timeout_s)
        with self._seen:
            while not any(text in line for line in self.lines):
                remaining = deadline - time.monotonic()
                if remaining <= 0 and budget().spent() and self.proc.poll() is None:
                    budget().starved(f"{self.name} to print {text!r}", time.monotonic() - start)
                if remaining <= 0 or self.proc.poll() is not None:
                    pytest.fail(f"{self.log.name}: never printed {text!r}:\n{''.join(self.lines)}")
                self._seen.wait(min(remaining, 1.0))
        return time.monotonic() - start

    def finish(self, timeout_s: float) -> int:
        """Wait for the process to exit by itself; its exit status. Fails when it runs past
        ``timeout_s``, or as starved when the test's budget runs out first."""
        start = time.monotonic()
        try:
            rc = self.proc.wait(budget().timeout_s(timeout_s))
        except subprocess.TimeoutExpired:
            if budget().spent():
                budget().starved(f"{self.name} to finish", time.monotonic() - start)
            pytest.fail(f"{self.log.name}: still running after {timeout_s:.0f} s")
        budget().note(f"{self.name} finished", time.monotonic() - start)
        return rc

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 120.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout_s)


def unit_nice() -> int:
    """The ``Nice=`` of the systemd unit: the HIL runs the daemon with the priority it has
    deployed. Measured in the VM on the cruise drive: the slowest tick's wait beyond its own CPU
    (the simulated car, candump and pytest share the two vCPUs) was 37-55 ms without, 16 ms with."""
    match = re.search(r"^Nice=(-?\d+)$", UNIT.read_text(), re.MULTILINE)
    assert match is not None, f"{UNIT}: no Nice= line"
    return int(match.group(1))


def start_daemon(
    tmp_path: Path, channel: str, journal: Path | None = None, extra_toml: str = ""
) -> Process:
    """``rpic-can run`` with the HIL configuration (and ``extra_toml`` appended: a section
    the HIL configuration does not have); returns once its loop runs."""
    config = tmp_path / "hil.toml"
    config.write_text(hil_config(channel, journal) + extra_toml)
    run = [str(RPIC_CAN), "run", "--config", str(config)]
    daemon = Process(["nice", "-n", str(unit_nice()), *run], tmp_path / "daemon.log")
    try:
        budget().note("daemon started", daemon.wait_for("running on socketcan", START_TIMEOUT_S))
    except BaseException:
        kill_leftovers(daemon)
        raise
    return daemon


ATTACKER_NICE = 10
"""On a car the attacker is a node of its own, with its own CPU. In the VM it shares the two
vCPUs with the daemon and the simulated car: at the normal priority the secured spoofer (three
forged frames behind each genuine one) left the car's world up to 1.2 s behind real time on a
quiet VM, and the replayer 0.5 s (``car_starvation``). It therefore runs at a lower priority:
later when the VM is busy, answering only what it heard within the last second
(``sim.spoofer.Spoofer.max_age_s``); each test counts what it sent."""


def start_attacker(tmp_path: Path, channel: str, kind: str, args: str) -> Process:
    """``python -m sim attack --kind KIND ARGS``; returns once it is on the bus. Pass
    ``--start 3600`` and send SIGUSR1 to start it exactly when needed."""
    attacker = Process(
        [
            *("nice", "-n", str(ATTACKER_NICE)),
            *(*SIM, "attack", "--channel", channel, "--kind", kind),
            *args.split(),
        ],
        tmp_path / "attacker.log",
    )
    budget().note("attacker started", attacker.wait_for(f"attack: {kind}", START_TIMEOUT_S))
    return attacker


def kill_leftovers(*processes: Process | None) -> None:
    """SIGKILL whatever of ``processes`` still runs (a failed test's teardown)."""
    for p in processes:
        if p is not None and p.proc.poll() is None:
            p.proc.kill()


CAR_NICE = -15
"""The simulated car runs first, above the daemon's ``Nice=`` (-10): a HIL rig runs its plant in
real time, and a car's physics never waits. At the normal priority, in the secured drives, the
daemon verifying every genuine and forged frame (nice -10) left the car's world up to 1 s behind
real time on a quiet VM (``car_starvation``); the daemon, not the car, must feel the VM's limit."""


def start_vehicle(
    tmp_path: Path, channel: str, script: str, duration_s: float, *extra: str
) -> tuple[Process, Path]:
    """``python -m sim vehicle`` on the bus with a driver script; returns it and its truth CSV."""
    script_path = tmp_path / "drive.toml"
    script_path.write_text(script)
    truth_csv = tmp_path / "truth.csv"
    args = (
        f"--duration {duration_s} --tick 0.02 --request-timeout {5 * TICK_S} "
        f"--script {script_path} --truth {truth_csv} --truth-every 1"
    )
    vehicle = Process(
        ["nice", "-n", str(CAR_NICE), *SIM, "vehicle", "--channel", channel, *args.split(), *extra],
        tmp_path / "vehicle.log",
    )
    budget().note("vehicle started", vehicle.wait_for("vehicle: running", START_TIMEOUT_S))
    return vehicle, truth_csv


def replay_journal(tmp_path: Path, journal: Path) -> list[dict[str, str]]:
    """``rpic-can replay JOURNAL --check``: exit 0 means every tick's request and status frame
    came out byte for byte as the daemon sent them. Returns the replayed ticks."""
    out = tmp_path / "replay.csv"
    start = time.monotonic()
    try:
        done = subprocess.run(
            [str(RPIC_CAN), "replay", str(journal), "--out", str(out), "--check"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=budget().timeout_s(START_TIMEOUT_S),
        )
    except subprocess.TimeoutExpired:
        if budget().spent():
            budget().starved("rpic-can replay --check", time.monotonic() - start)
        raise
    budget().note("replay", time.monotonic() - start)
    assert done.returncode == 0, f"replay --check: {done.returncode}\n{done.stdout}{done.stderr}"
    with out.open(encoding="utf-8") as src:
        return list(csv.DictReader(line for line in src if not line.startswith("#")))


def timeline(
    status: list[tuple[float, dict[str, float]]], truth: list[dict[str, float]], lines: list[str]
) -> str:
    """What a failing HIL assertion prints: the daemon's log, and per second of the drive the
    status frames' states and masks beside the true speed (the VM keeps no other trace)."""
    out = [
        "daemon log:",
        *(line.rstrip() for line in lines),
        "t[s] states masks(GNSS RR RL FR FL) speed[m/s]",
    ]
    for second in range(int(max((t for t, _ in status), default=0.0)) + 1):
        now = [s for t, s in status if second <= t < second + 1]
        speeds = [r["speed_mps"] for r in truth if second <= r["time_s"] < second + 1]
        states = "".join(str(int(s["STATE"])) for s in now)
        masks = " ".join(f"{int(s['TRUSTED_MASK']):05b}" for s in now)
        speed = f"{min(speeds):.2f}..{max(speeds):.2f}" if speeds else "-"
        out.append(f"{second:4d} {states:6s} {masks} {speed}")
    return "\n".join(out)


STARVED_SHARE = 0.01
"""A daemon that skipped more than this share of its deadlines was starved by its machine."""


def starvation(log: str, *, counters_are_the_cars: bool = False) -> str | None:
    """Why the daemon's own records say the VM starved it, or None: deadlines it skipped
    (overruns, from its "stopped after N ticks, M overruns" lines) beyond STARVED_SHARE, a
    LOOP_OVERRUN fault, or (``counters_are_the_cars``: no one but the car breaks alive counters
    in this drive) frames the bus lost or reordered (:func:`lost_frames`), or frames the kernel
    dropped at the daemon's full socket (its stop log's warning)."""
    counts = [(int(t), int(o)) for t, o in re.findall(r"after (\d+) ticks, (\d+) overruns", log)]
    ticks, overruns = sum(t for t, _ in counts), sum(o for _, o in counts)
    reasons = []
    if overruns > STARVED_SHARE * (ticks + overruns):
        reasons.append(f"the daemon skipped {overruns} of {ticks + overruns} deadlines")
    if "loop_overrun" in log:
        reasons.append("a tick started so late that LOOP_OVERRUN latched")
    lost = lost_frames(log) if counters_are_the_cars else None
    if lost is not None:
        reasons.append(lost)
    at_socket = sum(int(n) for n in re.findall(r"the kernel dropped (\d+) frames at the bus", log))
    if at_socket:
        reasons.append(
            f"the kernel dropped {at_socket} frames at the daemon's socket, its receive queue "
            "full: the daemon's reader thread was not given the CPU"
        )
    waited = [float(ms) / 1e3 for ms in re.findall(r"bus socket: .*?longest ([\d.]+) ms", log)]
    if waited and max(waited) > READER_BEHIND_S:
        reasons.append(
            f"a frame waited {max(waited):.2f} s in the daemon's socket: the daemon's reader "
            "thread was not given the CPU"
        )
    return "; ".join(reasons) or None


READER_BEHIND_S = 3 * TICK_S
"""A daemon whose reader thread left a frame this long (s) in the bus socket was starved: it
controlled on a car three control ticks in the past. (The daemon takes frames up to the HIL's
stale limit, sim.hil_drive.STALE_PERIODS; a failed drive with a wait longer than this judges the
VM, not the daemon.)"""


SOFTNET_STAT = Path("/proc/net/softnet_stat")


def backlog_drops() -> int | None:
    """Frames (packets) the kernel has dropped from its per-CPU receive backlogs since boot
    (``/proc/net/softnet_stat``'s second column, summed over the CPUs), or None without it. A
    vcan frame sent waits there for the receiving softirq; a vCPU the host does not run lets
    the backlog overflow (``net.core.netdev_max_backlog``), and the frame is lost for every
    receiver, candump included."""
    try:
        lines = SOFTNET_STAT.read_text().splitlines()
    except OSError:
        return None
    return sum(int(line.split()[1], 16) for line in lines if len(line.split()) > 1)


def lost_frames(log: str) -> str | None:
    """Why the daemon's verdict counts say the VM's bus lost or reordered the car's frames, or
    None: any frame dropped for a broken alive counter (its "received frames by verdict:" line).

    The car steps every message's counter and a quiet VM's vcan delivers its frames in order;
    a starved VM lost some and delivered others late (docs/vcan-vm.md, the loaded run of
    2026-12-22). Meaningful only in drives in which no one else breaks counters (a classic
    spoofer does, on purpose)."""
    counted = re.findall(r"received frames by verdict: .*?\bcounter=(\d+)", log)
    dropped = sum(int(n) for n in counted)
    if dropped == 0:
        return None
    return (
        f"the daemon dropped {dropped} of the car's frames for a broken alive counter: the VM's "
        "bus lost them or delivered them out of order"
    )


def assert_holds(speeds: list[float], set_speed: float, why: str) -> None:
    """A settled hold of ``set_speed`` (m/s) within the tracking tolerance (TRACK_*)."""
    assert speeds, why
    e = [v - set_speed for v in speeds]
    worst, rms = max(map(abs, e)), math.sqrt(sum(x * x for x in e) / len(e))
    print(f"hold {set_speed} m/s: max {worst:.2f}, rms {rms:.3f} m/s")
    assert worst < TRACK_MAX_MPS and rms < TRACK_RMS_MPS, f"max {worst}, rms {rms}\n{why}"


def hold_timeline(
    truth: list[dict[str, float]], replayed: list[dict[str, str]], start: float, end: float
) -> str:
    """What a failed hold prints: per second from ``start`` to ``end`` (CLOCK_MONOTONIC s), the
    car's truth (true speed, the request it holds and the share of its steps that applied it,
    the torque applied, how far its world ran behind real time) beside the daemon's replayed
    ticks (its estimate, reference, set speed and request), so a departure says which side
    left the set speed first (the VM keeps no other trace)."""
    behind = car_behind_s(truth)

    def mean(values: list[float]) -> str:
        finite = [v for v in values if math.isfinite(v)]
        return f"{sum(finite) / len(finite):8.2f}" if finite else "       -"

    def num(text: str | None) -> float:
        return float(text) if text not in (None, "") else math.nan

    out = [
        "t[s]  true_v  est_v   ref_v   set_v  daemon_nm  car_req_nm applied_nm applied%  car_late_s"
    ]
    second = start
    while second < end:
        rows = [i for i, r in enumerate(truth) if second <= r["monotonic_s"] < second + 1.0]
        car = [truth[i] for i in rows]
        ticks = [t for t in replayed if second <= num(t["time_s"]) < second + 1.0]
        late = [behind[i] for i in rows]
        share = f"{100.0 * sum(r['request_applied'] for r in car) / len(car):8.0f}" if car else "-"
        out.append(
            f"{second - start:4.0f} {mean([r['speed_mps'] for r in car])}"
            f"{mean([num(t['estimate_mps']) for t in ticks])}"
            f"{mean([num(t['reference_mps']) for t in ticks])}"
            f"{mean([num(t['set_speed_mps']) for t in ticks])}"
            f"{mean([num(t['torque_nm']) for t in ticks])}   "
            f"{mean([r['request_nm'] for r in car])}   "
            f"{mean([r['applied_nm'] for r in car])} {share} {mean(late)}"
        )
        second += 1.0
    return "\n".join(out)


CAR_LATE_S = 0.1
"""A simulated car whose world runs this far behind real time (s) is not a car any more: on a
quiet VM it runs at most 24–40 ms behind (the cruise and honest drives), on a host with one CPU
burner beside the VM it ran 0.23 s behind at the median and 1.08 s at worst."""


def car_behind_s(truth: list[dict[str, float]]) -> list[float]:
    """Per truth row, how far the car's world ran behind real time since its first row, s: the
    growth of ``monotonic_s − time_s``."""
    if not truth:
        return []
    m0, t0 = truth[0]["monotonic_s"], truth[0]["time_s"]
    return [(r["monotonic_s"] - m0) - (r["time_s"] - t0) for r in truth]


def car_starvation(truth: list[dict[str, float]]) -> str | None:
    """Why the car's own truth says the VM starved it, or None.

    ``python -m sim vehicle`` steps its world on absolute deadlines, and catches up when it is
    late; each truth row has its simulated ``time_s`` and the ``monotonic_s`` it was written at.
    How far the world ran behind real time is the growth of ``monotonic_s − time_s`` since the
    first row. A car that ran more than CAR_LATE_S behind on more than STARVED_SHARE of its
    steps sent its frames late and in bursts and took the daemon's requests late: its ride and
    tracking say nothing about the daemon then."""
    if not truth:
        return None
    behind = car_behind_s(truth)
    late = sum(b > CAR_LATE_S for b in behind)
    if late <= STARVED_SHARE * len(behind):
        return None
    return (
        f"the simulated car ran more than {CAR_LATE_S * 1e3:.0f} ms behind real time on {late} "
        f"of its {len(behind)} steps (at worst {max(behind):.2f} s)"
    )


def read_truth(path: Path) -> list[dict[str, float]]:
    """The car's truth log, one dict per row (every field a float)."""
    with path.open(encoding="utf-8") as src:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(src)]


RERUNS = 4
"""How many times a HIL test whose failure the VM's starvation explains is run again. Four: the
landing CI of 2026-12-24 ran the flood drive three times on a loaded host, each time starved
(candump kept 9338–10128 of 40025 flood frames, a quiet VM 16500), and the suite failed on it.
Only a drive the witness or the check itself calls starved runs again; the checks are the same
on every attempt, and RERUN_UNTIL_S still ends the reruns in time."""

RERUN_UNTIL_S = 3000.0
"""A rerun starts only this long (s) into the vcan session: one more test (TEST_BUDGET_S, then
its report) must end before the VM's own limit (dev.py's HIL_VM_S), or the whole suite's result
would be lost to that timeout."""


class Witness:
    """What one HIL drive leaves to tell whether the VM starved it: the daemon's log and the
    car's truth log (:func:`starvation`, :func:`car_starvation`).

    A test hands them over with :meth:`saw` as soon as its processes have stopped, and then
    judges the drive. The witness is asked only when a check fails: a drive on a busy VM that
    still met every check passed, a failed one is reported with the VM's starvation beside the
    check that failed (conftest), and run again (:func:`rerun_when_starved`)."""

    def __init__(self, backlog: Callable[[], int | None] = backlog_drops) -> None:
        self._log: str | None = None
        self._truth_csv: Path | None = None
        self._counters_are_the_cars = False
        self._backlog = backlog
        self._backlog_before = backlog()
        self._backlog_dropped: int | None = None
        self._why: tuple[str | None] | None = None  # computed once, when first asked

    def saw(
        self, log: str, truth_csv: Path | None = None, *, counters_are_the_cars: bool = False
    ) -> None:
        """The drive's daemon log and, when a car drove, its truth CSV.
        ``counters_are_the_cars``: see :func:`starvation`."""
        self._log, self._truth_csv = log, truth_csv
        self._counters_are_the_cars = counters_are_the_cars
        self._why = None
        after = self._backlog()
        if after is not None and self._backlog_before is not None:
            self._backlog_dropped = after - self._backlog_before

    def why(self) -> str | None:
        """Why the daemon's or the car's own records, or the kernel's count of the frames its
        receive backlog dropped during the drive, say the VM starved this drive, or None.
        Asked twice for a failed drive (its report, the rerun's condition): read once."""
        if self._why is None:
            self._why = (self._reasons(),)
        return self._why[0]

    def _reasons(self) -> str | None:
        reasons: list[str | None] = []
        if self._backlog_dropped:
            reasons.append(
                f"the VM's kernel dropped {self._backlog_dropped} frames from its receive "
                "backlog during the drive (/proc/net/softnet_stat): they never reached a socket"
            )
        if self._log is not None:
            reasons.append(starvation(self._log, counters_are_the_cars=self._counters_are_the_cars))
        if self._truth_csv is not None:
            try:
                truth = read_truth(self._truth_csv)
            except (OSError, ValueError):
                truth = []  # a car that never started, or was killed mid-row: no verdict
            reasons.append(car_starvation(truth))
        return "; ".join(r for r in reasons if r) or None


def rerun_when_starved(
    error: BaseException | None, witness: Witness | None, session_s: float
) -> bool:
    """Whether a failed HIL test is run again: its failure says the VM was starved (STARVED),
    or its witness (None: the test has none) says so, and the session is ``session_s`` in,
    before RERUN_UNTIL_S."""
    said = error is not None and STARVED in str(error)
    seen = witness is not None and witness.why() is not None
    return (said or seen) and session_s < RERUN_UNTIL_S
