"""tools/supervise.py: the model of systemd's supervision of a service unit.

Pure parts (time spans, unit syntax, systemd's decision tables) are tested in-process; the
supervision itself by running the tool on small stdlib child scripts that speak sd_notify.
Timing is judged with generous bounds (the machine is shared): order and counts, and lower
bounds that a timer cannot beat, rather than milliseconds.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUPERVISE = ROOT / "tools" / "supervise.py"
REAL_UNIT = ROOT / "service" / "rpic-can.service"
WAIT_S = 30.0  # upper bound for anything to happen on a loaded machine


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("supervise", SUPERVISE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["supervise"] = module
    spec.loader.exec_module(module)
    return module


sv = _load()


def write_unit(path: Path, service: str, unit: str = "") -> Path:
    text = "[Unit]\nDescription=test\n" + textwrap.dedent(unit)
    text += "\n[Service]\nExecStart=/bin/true\n" + textwrap.dedent(service)
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------------------------
# Time spans


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("200ms", 0.2),
        ("1s", 1.0),
        ("5", 5.0),
        ("1min 30s", 90.0),
        ("1min30", 90.0),
        ("  2h ", 7200.0),
        ("1.5s", 1.5),
        (".5", 0.5),
        ("100us", 0.0001),
        ("100 µs", 0.0001),
        ("1d 1h 1m 1s 1ms", 90061.001),
        ("1w", 604800.0),
        ("1M", 2629800.0),
        ("1y", 31557600.0),
        ("0", 0.0),
        ("infinity", math.inf),
        (" infinity ", math.inf),
    ],
)
def test_timespans_follow_systemd(text: str, seconds: float) -> None:
    assert sv.parse_timespan(text) == pytest.approx(seconds, rel=1e-12, abs=0)


def test_timespans_are_exact_microseconds() -> None:
    assert sv.parse_timespan_us("200ms") == 200_000
    assert sv.parse_timespan_us("1.0000001s") == 1_000_000  # below 1 µs is dropped
    assert sv.parse_timespan_us("12.34 .56") == 12_900_000  # systemd accepts this
    assert sv.parse_timespan_us("infinity") is None


@pytest.mark.parametrize(
    "text", ["", "   ", "abc", "5x", "-1", "1.2.3", "3.", "3.s", "infinityx", "1 mo", "s"]
)
def test_malformed_timespans_are_refused(text: str) -> None:
    with pytest.raises(ValueError):
        sv.parse_timespan(text)


def test_signal_names() -> None:
    assert sv.parse_signal("SIGTERM") == signal.SIGTERM
    assert sv.parse_signal("TERM") == signal.SIGTERM
    assert sv.parse_signal("9") == signal.SIGKILL
    assert sv.parse_signal("SIGRTMIN+2") == signal.SIGRTMIN + 2
    assert sv.signal_name(signal.SIGABRT) == "SIGABRT"
    for bad in ("SIGFOO", "sigterm", "0", "999", "RTMIN+99"):
        with pytest.raises(ValueError):
            sv.parse_signal(bad)


# ---------------------------------------------------------------------------------------------
# Unit files


def test_missing_keys_take_systemds_defaults(tmp_path: Path) -> None:
    s = sv.load_unit(write_unit(tmp_path / "a.service", ""))
    assert (s.type, s.restart, s.restart_s) == ("simple", "no", 0.1)
    assert (s.timeout_start_s, s.timeout_stop_s, s.abort_timeout_s) == (90.0, 90.0, 90.0)
    assert s.watchdog_s == 0 and not s.watchdog_enabled
    assert (s.kill_signal, s.final_kill_signal, s.watchdog_signal) == (
        signal.SIGTERM,
        signal.SIGKILL,
        signal.SIGABRT,
    )
    assert (s.kill_mode, s.send_sigkill) == ("control-group", True)
    assert (s.start_limit_interval_s, s.start_limit_burst) == (10.0, 5)
    assert s.effective_notify_access == "none"
    assert s.success_exit_codes == frozenset() and s.success_signals == frozenset()


def test_notify_access_becomes_main_for_notify_or_a_watchdog(tmp_path: Path) -> None:
    notify = sv.load_unit(write_unit(tmp_path / "n.service", "Type=notify\n"))
    assert notify.effective_notify_access == "main"
    watchdog = sv.load_unit(write_unit(tmp_path / "w.service", "WatchdogSec=3\n"))
    assert watchdog.effective_notify_access == "main" and watchdog.watchdog_s == 3.0
    explicit = sv.load_unit(write_unit(tmp_path / "e.service", "Type=notify\nNotifyAccess=all\n"))
    assert explicit.effective_notify_access == "all"


def test_timeouts_zero_means_infinity_and_timeoutsec_sets_both(tmp_path: Path) -> None:
    s = sv.load_unit(write_unit(tmp_path / "a.service", "TimeoutSec=7\nTimeoutStopSec=0\n"))
    assert s.timeout_start_s == 7.0 and s.timeout_stop_s == math.inf
    s = sv.load_unit(write_unit(tmp_path / "b.service", "TimeoutStartSec=infinity\n"))
    assert s.timeout_start_s == math.inf
    s = sv.load_unit(write_unit(tmp_path / "c.service", "TimeoutAbortSec=0\nTimeoutStopSec=4\n"))
    assert s.abort_timeout_s == 0.0  # unlike the others, TimeoutAbortSec=0 means "at once"


def test_unit_file_syntax(tmp_path: Path) -> None:
    path = tmp_path / "syntax.service"
    path.write_text(
        "# comment\n"
        "; another\n"
        "[Unit]\n"
        "StartLimitBurst = 7\n"
        "[Service]\n"
        "Restart=always\n"
        "Restart=on-abort\n"  # the last assignment wins
        "RestartSec=5s\n"
        "RestartSec=\n"  # empty: back to the default
        "SuccessExitStatus=3 \\\n"
        "# a comment between continued lines is skipped\n"
        "  SIGUSR1 4\n"
        "NoSuchKey=whatever\n"  # unknown keys are ignored
        "Line without equals sign\n"
        "[X-Vendor]\n"
        "Restart=garbage\n"  # unknown sections are ignored
    )
    s = sv.load_unit(path)
    assert s.start_limit_burst == 7
    assert s.restart == "on-abort" and s.restart_s == 0.1
    assert s.success_exit_codes == {3, 4} and s.success_signals == {signal.SIGUSR1}


@pytest.mark.parametrize(
    ("line", "value"),
    [
        ("RestartSec=fast", "fast"),
        ("Restart=sometimes", "sometimes"),
        ("KillSignal=SIGFOO", "SIGFOO"),
        ("StartLimitBurst=-1", "-1"),
        ("WatchdogSec=1 parsec", "1 parsec"),
        ("Type=forking", "forking"),
        ("SuccessExitStatus=300", "300"),
    ],
)
def test_malformed_value_names_file_line_key_and_value(
    tmp_path: Path, line: str, value: str
) -> None:
    path = write_unit(tmp_path / "bad.service", f"Type=notify\n{line}\n")
    line_number = path.read_text().splitlines().index(line) + 1
    key = line.split("=")[0]
    with pytest.raises(sv.UnitFileError) as error:
        sv.load_unit(path)
    message = str(error.value)
    assert message.startswith(f"{path}:{line_number}: {key}={value}: "), message


def test_set_overrides_apply_after_the_file(tmp_path: Path) -> None:
    path = write_unit(tmp_path / "a.service", "TimeoutStartSec=60\n", "StartLimitBurst=2\n")
    s = sv.load_unit(path, ["TimeoutStartSec=600", "StartLimitBurst=9"])
    assert s.timeout_start_s == 600.0 and s.start_limit_burst == 9
    with pytest.raises(sv.UnitFileError, match=r"^--set: TimeoutStartSec=soon: "):
        sv.load_unit(path, ["TimeoutStartSec=soon"])
    with pytest.raises(sv.UnitFileError, match="not a setting this model knows"):
        sv.load_unit(path, ["TimeoutStartSecs=5"])


def test_the_real_unit_parses() -> None:
    s = sv.load_unit(REAL_UNIT)
    assert s.type == "notify" and s.effective_notify_access == "main"
    assert s.restart == "on-failure"
    assert s.restart_s == pytest.approx(0.2)
    assert s.watchdog_s == pytest.approx(1.0)
    assert (s.timeout_start_s, s.timeout_stop_s) == (60.0, 5.0)
    assert s.kill_signal == signal.SIGTERM
    assert (s.start_limit_interval_s, s.start_limit_burst) == (60.0, 20)
    assert "ExecStartPre" in s.unmodelled


# ---------------------------------------------------------------------------------------------
# systemd's decisions

# systemd.service(5), "Table 2. Exit causes and the effect of the Restart= settings", plus the
# results the table has no row for, as service_shall_restart() decides them.
RESTART_TABLE = {
    #              no     always on-succ on-fail on-abn on-abort on-wd
    "success": (False, True, True, False, False, False, False),
    "exit-code": (False, True, False, True, False, False, False),
    "signal": (False, True, False, True, True, True, False),
    "core-dump": (False, True, False, True, True, True, False),
    "timeout": (False, True, False, True, True, False, False),
    "watchdog": (False, True, False, True, True, False, True),
    "protocol": (False, True, False, True, True, False, False),
}


@pytest.mark.parametrize("result", sorted(RESTART_TABLE))
def test_restart_follows_systemds_table(result: str) -> None:
    got = tuple(sv.shall_restart(policy, result) for policy in sv.RESTART_POLICIES)
    assert got == RESTART_TABLE[result]


def test_exit_classification() -> None:
    assert sv.classify_exit("exited", 0) == "success"
    assert sv.classify_exit("exited", 1) == "exit-code"
    assert sv.classify_exit("exited", 143) == "exit-code"  # a shell's "killed by TERM" is not
    assert sv.classify_exit("exited", 3, frozenset({3})) == "success"
    for clean in (signal.SIGHUP, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
        assert sv.classify_exit("killed", clean) == "success"
    assert sv.classify_exit("killed", signal.SIGKILL) == "signal"
    assert sv.classify_exit("killed", signal.SIGKILL, success_signals={signal.SIGKILL}) == (
        "success"
    )
    assert sv.classify_exit("dumped", signal.SIGABRT) == "core-dump"


def test_start_limit_is_a_fixed_window() -> None:
    limit = sv.StartLimit(interval_s=10.0, burst=3)
    assert [limit.allow(t) for t in (0.0, 1.0, 2.0)] == [True, True, True]
    assert not limit.allow(9.9)  # fourth start within 10 s of the window's first
    assert limit.allow(10.5)  # a new window opens
    assert [limit.allow(t) for t in (11.0, 12.0, 13.0)] == [True, True, False]
    assert all(sv.StartLimit(0.0, 3).allow(t) for t in range(10))  # 0 disables


def test_event_lines_are_machine_readable() -> None:
    line = sv.format_event(
        "ready", {"pid": 12, "after_s": 0.4125, "status": 'up "now"', "gone": None}
    )
    assert line == 'supervise: ready pid=12 after_s=0.412 status="up \\"now\\""'
    assert sv.parse_event_line(line) == (
        "ready",
        {"pid": "12", "after_s": "0.412", "status": 'up "now"'},
    )
    assert sv.parse_event_line("some child output") is None


# ---------------------------------------------------------------------------------------------
# Supervision, end to end

CHILD_PRELUDE = """\
import os, resource, signal, socket, sys, time
resource.setrlimit(resource.RLIMIT_CORE, (0, 0))  # a SIGABRT must not leave core files
HERE = sys.argv[1]
_address = os.environ.get("NOTIFY_SOCKET", "")
_sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)

def notify(text):
    address = "\\0" + _address[1:] if _address.startswith("@") else _address
    _sock.sendto(text.encode(), address)

def note(name, text):
    with open(os.path.join(HERE, name), "a") as f:
        f.write(text + "\\n")

def start_number():
    path = os.path.join(HERE, "starts")
    n = int(open(path).read()) + 1 if os.path.exists(path) else 1
    with open(path, "w") as f:
        f.write(str(n))
    return n
"""


class Supervised:
    """tools/supervise.py running a child script, its events read from the JSON Lines file."""

    def __init__(self, tmp_path: Path, unit: Path, child: str, *options: str) -> None:
        self.dir = tmp_path
        self.events_path = tmp_path / "events.jsonl"
        script = tmp_path / "child.py"
        script.write_text(CHILD_PRELUDE + textwrap.dedent(child))
        command = [sys.executable, "-I", "-S", str(script), str(tmp_path)]
        self._stdout = open(tmp_path / "stdout.txt", "w")  # noqa: SIM115
        self._stderr = open(tmp_path / "stderr.txt", "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [
                sys.executable,
                str(SUPERVISE),
                "--unit",
                str(unit),
                "--events",
                str(self.events_path),
                *options,
                "--",
                *command,
            ],
            stdout=self._stdout,
            stderr=self._stderr,
            cwd=tmp_path,
        )

    def events(self) -> list[dict[str, Any]]:
        if not self.events_path.exists():
            return []
        lines = self.events_path.read_text().splitlines(keepends=True)
        return [json.loads(line) for line in lines if line.endswith("\n")]

    def named(self, name: str) -> list[dict[str, Any]]:
        return [e for e in self.events() if e["event"] == name]

    def wait_for(
        self, predicate: Callable[[dict[str, Any]], bool], what: str, timeout_s: float = WAIT_S
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            for event in self.events():
                if predicate(event):
                    return event
            if self.proc.poll() is not None and not any(predicate(e) for e in self.events()):
                pytest.fail(
                    f"supervisor exited ({self.proc.returncode}) before {what}: {self.log()}"
                )
            if time.monotonic() > deadline:
                pytest.fail(f"no {what} within {timeout_s} s: {self.log()}")
            time.sleep(0.02)

    def wait_event(self, name: str, nth: int = 1, **fields: Any) -> dict[str, Any]:
        def matches(event: dict[str, Any]) -> bool:
            return event["event"] == name and all(event.get(k) == v for k, v in fields.items())

        self.wait_for(lambda e: sum(map(matches, self.events())) >= nth, f"{name} #{nth} {fields}")
        return [e for e in self.events() if matches(e)][nth - 1]

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        return self.wait_exit()

    def wait_exit(self, timeout_s: float = WAIT_S) -> int:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"supervisor still running after {timeout_s} s: {self.log()}")

    def log(self) -> str:
        self._stdout.flush()
        return (self.dir / "stdout.txt").read_text() + (self.dir / "stderr.txt").read_text()

    def text_events(self) -> list[tuple[str, dict[str, str]]]:
        lines = (self.dir / "stdout.txt").read_text().splitlines()
        return [parsed for line in lines if (parsed := sv.parse_event_line(line)) is not None]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        # Never leave a child (or a grandchild a test noted) of a failed test behind.
        pids = [started["pid"] for started in self.named("started")]
        noted = self.dir / "grandchild"
        if noted.exists():
            pids += [int(pid) for pid in noted.read_text().split()]
        for pid in pids:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        self._stdout.close()
        self._stderr.close()


@pytest.fixture
def supervise(tmp_path: Path) -> Iterator[Callable[..., Supervised]]:
    runs: list[Supervised] = []

    def start(service: str, child: str, *options: str, unit: str = "") -> Supervised:
        path = write_unit(tmp_path / "test.service", service, unit)
        run = Supervised(tmp_path, path, child, *options)
        runs.append(run)
        return run

    yield start
    for run in runs:
        run.close()


def gone(pid: int) -> bool:
    """No such process, or only a zombie left (its parent has not reaped it yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rfind(")") + 2] in "ZX"


READY_AND_WAIT = """\
notify("READY=1\\nSTATUS=up")
while True:
    time.sleep(1)
"""


def test_ready_status_and_stop_with_kill_signal(supervise: Callable[..., Supervised]) -> None:
    run = supervise(
        "Type=notify\nKillSignal=SIGUSR1\nTimeoutStopSec=20\n",
        """\
        def on(signum, frame):
            note("signals", signal.Signals(signum).name)
            sys.exit(0)
        signal.signal(signal.SIGUSR1, on)
        signal.signal(signal.SIGTERM, on)
        note("env", repr((os.environ.get("NOTIFY_SOCKET"), os.environ.get("WATCHDOG_USEC"))))
        notify("STATUS=starting")
        time.sleep(0.2)
        notify("READY=1\\nSTATUS=up")
        while True:
            time.sleep(1)
        """,
    )
    ready = run.wait_event("ready")
    started = run.named("started")[0]
    assert ready["pid"] == started["pid"] and ready["status"] == "up"
    assert ready["after_s"] >= 0.2  # not before the child said READY=1
    assert run.named("status")[0]["status"] == "starting"
    config = run.named("config")[0]
    assert (run.dir / "env").read_text().strip() == repr((config["notify_socket"], None))

    assert run.stop() == 0
    assert (run.dir / "signals").read_text().split() == ["SIGUSR1"]  # KillSignal, not SIGTERM
    names = [e["event"] for e in run.events()]
    assert names[-4:] == ["stop-requested", "kill", "exited", "stopped"]
    assert run.named("kill")[0]["signal"] == "SIGUSR1"
    exited = run.named("exited")[0]
    assert (exited["code"], exited["status"], exited["result"]) == ("exited", 0, "success")
    assert run.named("stopped")[0]["result"] == "success"
    # The text lines on stdout carry the same events as the JSON Lines file.
    assert [name for name, _ in run.text_events()] == names


def test_sigkill_after_ready_is_restarted_after_restartsec(
    supervise: Callable[..., Supervised],
) -> None:
    run = supervise("Type=notify\nRestart=on-failure\nRestartSec=300ms\n", READY_AND_WAIT)
    first = run.wait_event("ready")
    os.kill(first["pid"], signal.SIGKILL)
    second = run.wait_event("ready", nth=2)
    assert second["pid"] != first["pid"]

    exited = run.named("exited")[0]
    assert exited["pid"] == first["pid"]
    assert (exited["code"], exited["signal"], exited["result"]) == ("killed", "SIGKILL", "signal")
    restarting = run.named("restarting")[0]
    assert restarting["delay_s"] == pytest.approx(0.3)
    assert restarting["restart"] == "on-failure" and restarting["result"] == "signal"
    started = run.named("started")
    assert [s["start"] for s in started] == [1, 2] and started[1]["restarts"] == 1
    latency_s = started[1]["t_s"] - exited["t_s"]
    assert 0.29 <= latency_s < 15.0  # RestartSec is a lower bound; the rest is the machine

    assert run.stop() == 0
    assert len(run.named("started")) == 2


def test_clean_exit_is_not_restarted_under_on_failure(
    supervise: Callable[..., Supervised],
) -> None:
    run = supervise(
        "Type=notify\nRestart=on-failure\nRestartSec=0\n",
        'notify("READY=1")\ntime.sleep(0.2)\nsys.exit(0)\n',
    )
    assert run.wait_exit() == 0
    assert len(run.named("started")) == 1
    assert run.named("exited")[0]["result"] == "success"
    assert not run.named("restarting")
    assert run.events()[-1]["event"] == "stopped"


def test_missing_watchdog_ping_aborts_and_restarts(supervise: Callable[..., Supervised]) -> None:
    run = supervise(
        "Type=notify\nWatchdogSec=600ms\nRestart=on-failure\nRestartSec=100ms\n",
        """\
        env = os.environ
        note("env", f"{env.get('WATCHDOG_USEC')} {env.get('WATCHDOG_PID')} {os.getpid()}")
        n = start_number()
        if n == 1:
            time.sleep(0.3)  # a watchdog armed at fork instead of at READY=1 would show
        notify("READY=1")
        while True:  # the first run never pings; later ones do, six times per WatchdogSec
            time.sleep(0.1)
            if n > 1:
                notify("WATCHDOG=1")
        """,
    )
    timeout = run.wait_event("watchdog-timeout")
    second = run.wait_event("ready", nth=2)
    first = run.named("ready")[0]
    assert timeout["pid"] == first["pid"] and timeout["limit_s"] == pytest.approx(0.6)
    assert timeout["t_s"] - first["t_s"] >= 0.59  # armed at READY=1, not earlier
    kill = run.named("kill")[0]
    assert (kill["signal"], kill["main"]) == ("SIGABRT", first["pid"])
    exited = run.named("exited")[0]
    assert (exited["signal"], exited["result"]) == ("SIGABRT", "watchdog")
    assert run.named("restarting")[0]["result"] == "watchdog"

    usec, watchdog_pid, own_pid = (run.dir / "env").read_text().split("\n")[0].split()
    assert usec == "600000" and watchdog_pid == own_pid

    time.sleep(1.5)  # 2.5 watchdog periods of a child that pings: no second timeout
    assert len(run.named("watchdog-timeout")) == 1
    assert run.stop() == 0
    assert run.named("exited")[-1]["pid"] == second["pid"]
    assert run.named("exited")[-1]["watchdog_pings"] >= 5


@pytest.mark.parametrize("restart", ["no", "on-failure"])
def test_no_ready_within_timeoutstartsec_fails_the_start(
    supervise: Callable[..., Supervised], restart: str
) -> None:
    run = supervise(
        f"Type=notify\nTimeoutStartSec=1s\nTimeoutStopSec=10\nRestart={restart}\n"
        "RestartSec=100ms\n",
        """\
        if start_number() > 1:
            notify("READY=1")
        while True:
            time.sleep(1)
        """,
    )
    timeout = run.wait_event("start-timeout")
    started = run.named("started")[0]
    assert timeout["pid"] == started["pid"] and timeout["t_s"] - started["t_s"] >= 0.99
    exited = run.wait_event("exited")
    # Killed by KillSignal (SIGTERM, a clean death), but the start had already failed.
    assert (exited["signal"], exited["result"]) == ("SIGTERM", "timeout")
    if restart == "no":
        assert run.wait_exit() == 1
        last = run.events()[-1]
        assert (last["event"], last["result"]) == ("failed", "timeout")
    else:
        assert run.wait_event("restarting")["result"] == "timeout"
        run.wait_event("ready")
        assert run.stop() == 0
        assert [s["start"] for s in run.named("started")] == [1, 2]


def test_start_limit_hit_after_burst_fast_failures(supervise: Callable[..., Supervised]) -> None:
    run = supervise(
        "Restart=on-failure\nRestartSec=0\n",
        "sys.exit(3)\n",
        unit="StartLimitIntervalSec=60\nStartLimitBurst=3\n",
    )
    assert run.wait_exit() == 1
    assert len(run.named("started")) == 3
    assert all(e["status"] == 3 and e["result"] == "exit-code" for e in run.named("exited"))
    hit = run.named("start-limit-hit")
    assert len(hit) == 1 and hit[0]["burst"] == 3
    # As in systemd, the unit's result stays that of the failure that led to the refusal.
    assert run.events()[-1]["event"] == "failed" and run.events()[-1]["result"] == "exit-code"


@pytest.mark.parametrize("access", ["main", "all"])
def test_notify_access_decides_whether_a_grandchild_is_heard(
    supervise: Callable[..., Supervised], access: str
) -> None:
    run = supervise(
        f"Type=notify\nNotifyAccess={access}\n",
        """\
        pid = os.fork()
        if pid == 0:
            notify("READY=1\\nSTATUS=grandchild")
            time.sleep(1.0)  # stay alive while the supervisor looks at the sender
            os._exit(0)
        note("grandchild", str(pid))
        os.waitpid(pid, 0)
        notify("READY=1\\nSTATUS=main")
        while True:
            time.sleep(1)
        """,
    )
    ready = run.wait_event("ready")
    grandchild = int((run.dir / "grandchild").read_text())
    assert ready["pid"] == run.named("started")[0]["pid"]
    if access == "main":
        assert ready["status"] == "main"
        rejected = run.named("notify-rejected")
        assert [(e["sender"], e["reason"]) for e in rejected] == [(grandchild, "not-main")]
        assert rejected[0]["t_s"] < ready["t_s"]
    else:
        assert ready["status"] == "grandchild" and not run.named("notify-rejected")
    assert run.stop() == 0


def test_stop_kills_the_rest_of_the_service_too(supervise: Callable[..., Supervised]) -> None:
    run = supervise(
        "Type=notify\nTimeoutStopSec=3s\n",
        """\
        pid = os.fork()
        if pid == 0:
            os.setsid()  # leaves the process group: only the descendant walk finds it
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            while True:
                time.sleep(1)
        note("grandchild", str(pid))
        notify("READY=1")
        while True:
            time.sleep(1)
        """,
    )
    ready = run.wait_event("ready")
    grandchild = int((run.dir / "grandchild").read_text())
    assert not gone(grandchild)
    # A leftover that needed SIGKILL after TimeoutStopSec fails the unit, as in systemd.
    assert run.stop() == 1
    kills = [(e["signal"], e.get("main"), e["others"]) for e in run.named("kill")]
    assert kills == [
        ("SIGTERM", ready["pid"], 1),  # stop-sigterm: main and the rest
        ("SIGTERM", None, 1),  # final-sigterm: the rest, once the main process has gone
        ("SIGKILL", None, 1),  # final-sigkill after TimeoutStopSec
    ]
    assert run.named("stop-timeout")[0]["state"] == "final-sigterm"
    assert run.events()[-1]["event"] == "failed" and run.events()[-1]["result"] == "timeout"
    assert gone(grandchild)


def test_stop_during_the_restart_delay_ends_inactive(supervise: Callable[..., Supervised]) -> None:
    run = supervise("Restart=always\nRestartSec=60\n", "sys.exit(1)\n")
    run.wait_event("restarting")
    assert run.stop() == 0  # systemd gives up the restart: inactive, not failed
    assert len(run.named("started")) == 1
    last = run.events()[-1]
    assert (last["event"], last["result"]) == ("stopped", "exit-code")


def test_stopping_notification_then_no_exit_is_killed(
    supervise: Callable[..., Supervised],
) -> None:
    run = supervise(
        "Type=notify\nTimeoutStopSec=500ms\n",
        """\
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        notify("READY=1")
        time.sleep(0.1)
        notify("STOPPING=1\\nSTATUS=draining")
        time.sleep(60)
        """,
    )
    assert run.wait_exit() == 1
    stopping = run.named("stopping")[0]
    assert stopping["status"] == "draining"
    timeout = run.named("stop-timeout")[0]
    assert timeout["state"] == "stop-sigterm" and timeout["t_s"] - stopping["t_s"] >= 0.49
    assert [e["signal"] for e in run.named("kill")] == ["SIGKILL"]  # STOPPING=1 is the SIGTERM
    exited = run.named("exited")[0]
    assert (exited["signal"], exited["result"]) == ("SIGKILL", "timeout")


def test_notify_service_exiting_before_ready_is_a_protocol_failure(
    supervise: Callable[..., Supervised],
) -> None:
    run = supervise("Type=notify\n", "sys.exit(0)\n")
    assert run.wait_exit() == 1
    assert run.named("exited")[0]["result"] == "protocol"
    assert not run.named("ready")


def test_project_notifier_is_understood(tmp_path: Path) -> None:
    """The daemon's own sd_notify code (rpic_can.sdnotify) against the model, watchdog included."""
    unit = write_unit(tmp_path / "rpic.service", "Type=notify\nWatchdogSec=2s\n")
    child = tmp_path / "daemon.py"
    child.write_text(
        textwrap.dedent(
            """\
            import signal, sys, time
            from rpic_can.sdnotify import Notifier, watchdog_interval_s
            notifier = Notifier()
            assert watchdog_interval_s() == 1.0, watchdog_interval_s()  # WATCHDOG_PID is ours
            def stop(signum, frame):
                notifier.stopping()
                sys.exit(0)
            signal.signal(signal.SIGTERM, stop)
            notifier.ready("state=off")
            while True:
                notifier.watchdog()
                time.sleep(0.2)
            """
        )
    )
    events = tmp_path / "events.jsonl"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [
            sys.executable,
            str(SUPERVISE),
            "--unit",
            str(unit),
            "--events",
            str(events),
            "--",
            sys.executable,
            str(child),
        ],
        stdout=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + WAIT_S
        while not (events.exists() and '"ready"' in events.read_text()):
            assert proc.poll() is None and time.monotonic() < deadline, events.read_text()
            time.sleep(0.02)
        time.sleep(2.5)  # longer than WatchdogSec: the pings must keep it alive
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(WAIT_S) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    records = [json.loads(line) for line in events.read_text().splitlines()]
    ready = next(r for r in records if r["event"] == "ready")
    assert ready["status"] == "state=off"
    assert not [r for r in records if r["event"] == "watchdog-timeout"]
    exited = next(r for r in records if r["event"] == "exited")
    assert (exited["status"], exited["result"]) == (0, "success")


def test_command_that_cannot_be_executed(tmp_path: Path) -> None:
    unit = write_unit(tmp_path / "a.service", "Type=exec\n")
    proc = subprocess.run(
        [sys.executable, str(SUPERVISE), "--unit", str(unit), "--", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    events = [sv.parse_event_line(line) for line in proc.stdout.splitlines()]
    names = [event[0] for event in events if event is not None]
    assert "exec-failed" in names and "ready" not in names  # Type=exec: up only after execve
    exited = next(fields for name, fields in filter(None, events) if name == "exited")
    assert (exited["status"], exited["result"]) == ("203", "exit-code")


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--unit", "{unit}"], "no COMMAND"),
        (["--unit", "{bad}", "--", "true"], "{bad}:6: RestartSec=soon: "),
        (["--unit", "{unit}", "--set", "Foo=1", "--", "true"], "--set: Foo=1: "),
        (["--unit", "{missing}", "--", "true"], "cannot read the unit file"),
    ],
)
def test_usage_and_unit_errors_exit_2(tmp_path: Path, arguments: list[str], message: str) -> None:
    paths = {
        "unit": str(write_unit(tmp_path / "ok.service", "")),
        "bad": str(write_unit(tmp_path / "bad.service", "RestartSec=soon\n")),
        "missing": str(tmp_path / "missing.service"),
    }
    proc = subprocess.run(
        [sys.executable, str(SUPERVISE), *(a.format(**paths) for a in arguments)],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert proc.returncode == 2
    assert message.format(**paths) in proc.stderr
