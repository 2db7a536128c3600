"""``rpic-can demo``: a clean stop on a signal, option errors, bounded memory, the figure."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from rpic_can.cli import main
from rpic_can.control import ControlStatus
from rpic_can.cruise import TickResult
from rpic_can.safety import FaultCode, GateState, TorqueCommand
from sim import demo as demo_module
from sim.attacks import ATTACK_KINDS as SIM_ATTACK_KINDS
from sim.demo import (
    ATTACK_KINDS,
    SENSORS,
    Demo,
    DemoOptionError,
    DemoOptions,
    DemoSummary,
    attack_kind,
    demo_options,
    demo_title,
    parse_attack,
)
from sim.demo_figure import bin_reduce, demo_figure
from sim.demo_trace import DecimatedSeries, DemoRecorder
from sim.ecu import SensorAttack
from sim.ride import RideMetrics, RideTrace, ride_metrics
from sim.ride_stream import RideAccumulator

ROOT = Path(__file__).resolve().parents[1]
TICK_S = 0.01


# ---------------------------------------------------------------------------- a clean stop


def test_sigint_stops_the_demo_cleanly_with_its_summary_and_figure(tmp_path: Path) -> None:
    """Ctrl-C: no traceback, the service's clean stop, the summary so far, the PNG, exit 0."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rpic_can.cli", "demo", "--duration", "60", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        # SIGINT as from a terminal, even when this test runs where it is ignored (a
        # background job): an ignored SIGINT stays ignored in the demo.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    err_lines: list[str] = []
    running = threading.Event()

    def pump() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            err_lines.append(line)
            if "running on virtual" in line:
                running.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    try:
        assert running.wait(120), "".join(err_lines)
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        assert proc.stdout is not None
        out = proc.stdout.read()
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    err = "".join(err_lines)
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "internal error" not in err, err
    assert "stopped after" in err  # the service's clean stop (inactive request sent)
    assert out.startswith("demo: stopped by SIGINT after "), out
    assert "of 60 s" in out and "tracking error" in out and "trusted" in out, out
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    assert (tmp_path / "demo.rrd").stat().st_size > 1_000


def test_sigterm_stops_the_demo_and_an_ignored_sighup_stays_ignored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    during: dict[signal.Signals, object] = {}

    def run(self: Demo) -> DemoSummary:
        during.update({s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)})
        signal.raise_signal(signal.SIGTERM)
        time.sleep(0.01)  # the handler runs in this thread between two bytecodes
        stopped = self.stopped_by
        return DemoSummary(
            60.0, 0, math.nan, math.nan, math.nan, {}, 0, math.nan, None, None, stopped_by=stopped
        )

    monkeypatch.setattr(Demo, "run", run)
    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        rc = main(["demo", "--out", str(tmp_path)])
        after = signal.getsignal(signal.SIGHUP)
    finally:
        signal.signal(signal.SIGHUP, before)
    assert rc == 0
    assert capsys.readouterr().out.startswith("demo: stopped by SIGTERM before the first tick")
    assert during[signal.SIGHUP] is signal.SIG_IGN and callable(during[signal.SIGTERM])
    assert after is signal.SIG_IGN and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_stop_from_another_thread_ends_the_drive_early(tmp_path: Path) -> None:
    """Stopped from another thread once the demo's own record holds 60 ticks (not after a
    wall-clock delay: on a busy machine the drive starts late, and a 1.5 s timer once fired
    after 48 ticks)."""
    demo = Demo(demo_options(30.0, out_dir=tmp_path, record=False))

    def stop_once_driven() -> None:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            recorder = demo.recorder
            if recorder is not None and recorder.ticks >= 60:
                break
            time.sleep(0.01)
        demo.stop("test")

    stopper = threading.Thread(target=stop_once_driven)
    stopper.start()
    started = time.monotonic()
    try:
        summary = demo.run()
    finally:
        stopper.join()
    assert time.monotonic() - started < 15.0
    assert summary.stopped_by == "test" and summary.ticks > 50
    assert summary.driven_s < 10.0
    assert summary.lines()[0].startswith("demo: stopped by test after ")
    assert summary.png_path == tmp_path / "demo.png" and summary.png_path.stat().st_size > 10_000


def test_a_stop_before_the_drive_drives_nothing_and_says_so(tmp_path: Path) -> None:
    demo = Demo(demo_options(30.0, out_dir=tmp_path, record=False))
    demo.stop("SIGINT")
    summary = demo.run()
    assert summary.ticks == 0 and summary.png_path is None and summary.figure_error is None
    assert "before the first tick" in summary.lines()[0]


def test_a_figure_that_cannot_be_written_is_reported_after_the_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sim.demo_figure

    def refuse(*_: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(sim.demo_figure, "save_demo_figure", refuse)
    rc = main(["demo", "--duration", "0.3", "--out", str(tmp_path), "--no-rrd"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert out.startswith("demo: 0.3 s") and "no figure: cannot write" in out
    assert "--out: cannot write" in err and "Permission denied" in err and "Traceback" not in err


def test_an_internal_error_in_the_drive_still_summarises_and_exits_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    add = DemoRecorder.add

    def add_then_fail(self: DemoRecorder, *args: object, **kwargs: object) -> None:
        add(self, *args, **kwargs)  # type: ignore[arg-type]
        if self.ticks == 30:
            raise RuntimeError("injected")

    monkeypatch.setattr(DemoRecorder, "add", add_then_fail)
    rc = main(["demo", "--duration", "5", "--out", str(tmp_path), "--no-rrd"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert out.startswith("demo: stopped by an internal error after 0.3 s of 5 s, 30 ticks")
    assert "figure: " in out and (tmp_path / "demo.png").stat().st_size > 10_000
    assert err.endswith("request was sent): RuntimeError: injected\n"), err


# ---------------------------------------------------------------------------- options


@pytest.mark.parametrize(
    ("args", "option", "why"),
    [
        (["--duration", "nan"], "--duration", "finite"),
        (["--duration", "inf"], "--duration", "finite"),
        (["--duration=-inf"], "--duration", "finite"),
        (["--duration", "0"], "--duration", "> 0"),
        (["--duration", "-3"], "--duration", "> 0"),
        (["--duration", "1e-300"], "--duration", "shorter than one tick (0.01 s)"),
        (["--seed", "-1"], "--seed", ">= 0"),
        (["--attack", "FL:bias:nan"], "--attack", "finite"),
        (["--attack", "FL:bias:inf"], "--attack", "finite"),
        (["--attack", "FL:ramp:-inf"], "--attack", "finite"),
        (["--attack", "FL:bias:abc"], "--attack", "not a number"),
        (["--attack", "XX:bias:1"], "--attack", "FL FR RL RR GNSS"),
        (["--attack", "FL:sideways:1"], "--attack", "bias ramp freeze gaussian scale"),
        (["--attack", "FL:bias"], "--attack", "needs a magnitude"),
        (["--attack", "FL:bias:1:2"], "--attack", "SENSOR:KIND:MAG"),
        (["--attack", "FL:gaussian:-1"], "--attack", ">= 0"),
        (["--attack", "FL:scale:-2"], "--attack", ">= 0"),
        (["--attack", "FL:bias:3@nan"], "--attack", "finite"),
        (["--attack", "FL:bias:3@-1"], "--attack", ">= 0 s"),
        (["--attack", "GNSS:ramp:1e308"], "--attack", "beyond"),  # the ECU's own limit
        (["--duration", "5", "--attack", "FL:bias:3"], "--attack", "after the drive ends"),
    ],
)
def test_a_wrong_option_exits_2_with_one_message_naming_it(
    args: list[str],
    option: str,
    why: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out_dir = tmp_path / "out"
    rc = main(["demo", *args, "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"rpic-can demo: {option}: "), err
    assert why in lines[0], err
    assert not out_dir.exists()  # refused before anything was driven or written


def test_an_empty_output_folder_is_refused_not_taken_for_the_current_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    rc = main(["demo", "--duration", "0.3", "--no-rrd", "--out", ""])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert err.strip() == "rpic-can demo: --out: must name a folder, got ''", err
    assert list(tmp_path.iterdir()) == []  # nothing written into the current directory


def test_an_existing_file_as_the_output_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    file = tmp_path / "passwd"
    file.write_text("root:x:0:0\n")
    assert main(["demo", "--duration", "1", "--out", str(file)]) == 2
    err = capsys.readouterr().err
    assert err == f"rpic-can demo: --out: {file} exists and is not a folder\n"
    assert file.read_text() == "root:x:0:0\n"
    assert main(["demo", "--duration", "1", "--out", str(file / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rpic-can demo: --out: cannot create the folder {file / 'sub'}: ")


def test_an_unwritable_output_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # /proc takes no new file, not even from root.
    assert main(["demo", "--duration", "1", "--out", "/proc"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rpic-can demo: --out: cannot write in the folder /proc: "), err
    (tmp_path / "demo.png").mkdir()
    assert main(["demo", "--duration", "1", "--out", str(tmp_path), "--no-rrd"]) == 2
    err = capsys.readouterr().err
    assert err == f"rpic-can demo: --out: {tmp_path / 'demo.png'} exists and is not a file\n"
    # Nothing to write: the folder is not needed.
    options = demo_options(1.0, out_dir=Path("/proc/none"), record=False, figure=False)
    assert options.rrd_path is None and options.png_path is None


def test_sensor_and_kind_are_both_case_insensitive() -> None:
    assert parse_attack("fl:BIAS:3") == SensorAttack("FL", "bias", 3.0, 10.0)
    assert parse_attack("Gnss:Ramp:0.5@20") == SensorAttack("GNSS", "ramp", 0.5, 20.0)
    assert parse_attack("rr:FREEZE") == SensorAttack("RR", "freeze", 0.0, 10.0)
    assert parse_attack("FR:scale:1.2", start_s=0.0).start_s == 0.0


def test_the_noise_kind_is_called_gaussian_as_in_sim_with_noise_as_an_alias() -> None:
    assert set(ATTACK_KINDS) <= set(SIM_ATTACK_KINDS)
    assert "noise" not in ATTACK_KINDS
    for text in ("FL:gaussian:0.5", "FL:GAUSSIAN:0.5", "fl:noise:0.5"):
        attack = parse_attack(text)
        assert attack_kind(attack) == "gaussian" and attack.magnitude == 0.5
    with pytest.raises(DemoOptionError) as error:
        parse_attack("FL:gauss:1")
    assert str(error.value).endswith("kinds: bias ramp freeze gaussian scale (any case)")


def test_help_shows_the_defaults_the_attack_kinds_and_the_sensors(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as done:
        main(["demo", "--help"])  # the simulator's parser, found through the entry point
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for default in ("(default: 60)", "(default: 0)", "(default: out/demo)", "(default: 10)"):
        assert default in text, text
    for kind in ATTACK_KINDS:
        assert f"{kind}:" in text, kind
    for sensor in SENSORS:
        assert sensor in text, sensor
    assert "Ctrl-C" in text and "exit status is 0" in text


# ---------------------------------------------------------------------------- bounded memory


def synthetic_drive(n: int, seed: int = 1) -> list[tuple[TickResult, float]]:
    """``n`` ticks of a drive: engage, set-speed changes (one to NaN and back), an override,
    a disengagement and re-engagement, noisy speeds, a one-tick exclusion and a fault."""
    rng = np.random.default_rng(seed)
    truth = 15.0 + np.cumsum(rng.normal(0.0, 0.01, n)) + 3.0 * np.sin(np.arange(n) / 700.0)
    ticks = []
    for k in range(n):
        engaged = 300 <= k < int(0.45 * n) or int(0.5 * n) <= k
        if int(0.3 * n) <= k < int(0.3 * n) + 40:
            state = GateState.PAUSED
            engaged = False
        else:
            state = GateState.ENGAGED if engaged else GateState.STANDBY
        set_speed = 20.0 if k < int(0.2 * n) else 14.0 if k < int(0.6 * n) else 22.0
        if int(0.47 * n) <= k < int(0.48 * n):
            set_speed = math.nan
        v = float(truth[k])
        reference = v + float(rng.normal(0.0, 0.05))
        trusted = (k != n // 2, True, k % 3 != 0, True, k % 5 != 0)
        fault = FaultCode.TOO_FEW_SPEED_SENSORS if k == int(0.7 * n) else FaultCode.NONE
        torque = float(rng.normal(200.0, 30.0)) if engaged else 0.0
        ticks.append(
            (
                TickResult(
                    tick=k,
                    time_s=1000.0 + k * TICK_S,
                    command=TorqueCommand(engaged, torque),
                    state=state,
                    fault=fault,
                    transition=None,
                    sensors=SENSORS,
                    speeds_mps=tuple(v + float(d) for d in rng.normal(0.0, 0.05, 5)),
                    trusted=trusted,
                    estimate_mps=v,
                    information=1.0,
                    alpha=0.6,
                    alpha_bound=0.7,
                    reference_mps=reference if engaged else math.nan,
                    set_speed_mps=set_speed,
                    requested_nm=torque,
                    applied_nm=torque,
                    designed=False,
                    controller_status=ControlStatus.DESIGNED,
                ),
                v,
            )
        )
    return ticks


def batch_ride(ticks: list[tuple[TickResult, float]]) -> RideMetrics:
    return ride_metrics(
        RideTrace.from_columns(
            tick_s=TICK_S,
            true_speed_mps=[v for _, v in ticks],
            reference_mps=[r.reference_mps for r, _ in ticks],
            set_speed_mps=[r.set_speed_mps for r, _ in ticks],
            engaged=[r.state is GateState.ENGAGED for r, _ in ticks],
            request_nm=[r.command.torque_nm for r, _ in ticks],
        )
    )


def assert_same_metrics(got: RideMetrics, want: RideMetrics, p99_rel: float = 0.0) -> None:
    for f in fields(RideMetrics):
        a, b = getattr(got, f.name), getattr(want, f.name)
        if f.name in ("settled_rms_mps", "rms_error_mps", "torque_tv_nm_per_s"):
            assert a == pytest.approx(b, rel=1e-9, nan_ok=True), f.name  # summed in tick order
        elif f.name == "jerk_p99_mps3" and p99_rel:
            assert a == pytest.approx(b, rel=p99_rel), f.name
        elif isinstance(b, float) and math.isnan(b):
            assert math.isnan(a), f.name
        else:
            assert a == b, f.name


def test_the_recorder_stays_bounded_and_its_summary_equals_the_full_series() -> None:
    ticks = synthetic_drive(40_000)
    recorder = DemoRecorder(TICK_S, max_bins=256, exact_jerk_samples=1_000)
    stored = []
    for r, truth in ticks:
        recorder.add(r, truth, r.time_s - 1000.0)
        assert recorder.series is not None
        stored.append(recorder.series.stored_bins * len(recorder.series.columns))
    assert recorder.series is not None
    assert max(stored) <= 256 * len(recorder.series.columns)  # not one more point, ever
    assert recorder.series.width == 256  # 40 000 ticks in 157 bins of 256
    assert recorder.ride.stored_samples == 0 and not recorder.ride.jerk_p99_exact
    ride = recorder.ride_metrics()
    assert ride is not None
    batch = batch_ride(ticks)
    assert_same_metrics(ride, batch, p99_rel=1e-3)
    # The demo's own settled error is sim.metrics's, the one the batch judge uses too.
    assert recorder.settled_ticks == batch.settled_ticks > 30_000
    assert recorder.settled_rms_mps == pytest.approx(batch.settled_rms_mps, rel=1e-9)
    assert recorder.settled_max_mps == batch.settled_max_mps
    engaged = [r.state is GateState.ENGAGED for r, _ in ticks]
    assert recorder.engaged_share == pytest.approx(float(np.mean(engaged)), abs=0)
    for i, s in enumerate(SENSORS):
        share = float(np.mean([r.trusted[i] for r, _ in ticks]))
        assert recorder.trusted_share[s] == pytest.approx(share, abs=1e-15)
    assert recorder.faults_seen == {FaultCode.TOO_FEW_SPEED_SENSORS}
    assert recorder.driven_s == pytest.approx(400.0)
    view = recorder.series.view()
    # The one tick FL was excluded and the one tick with a fault survive the decimation.
    assert np.count_nonzero(view.low[:, view.column("trusted FL")] == 0.0) == 1
    assert np.count_nonzero(view.high[:, view.column("fault")] == 4.0) == 1
    assert float(np.nanmax(view.high[:, view.column("true")])) == max(v for _, v in ticks)


def test_the_ride_metrics_streamed_are_the_batch_ones() -> None:
    ticks = synthetic_drive(12_000, seed=3)
    acc = RideAccumulator(TICK_S)
    for r, truth in ticks:
        acc.add(
            truth,
            r.reference_mps,
            r.set_speed_mps,
            r.state is GateState.ENGAGED,
            r.command.torque_nm,
        )
    assert acc.jerk_p99_exact
    metrics = acc.metrics()
    assert len(metrics.reach_times_s) >= 4
    assert_same_metrics(metrics, batch_ride(ticks))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_ride_metrics_streamed_on_random_flapping_drives(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, dt = 3_000, 0.05
    v = np.abs(10.0 + np.cumsum(rng.normal(0.0, 0.3, n)))
    engaged = rng.random(n) < 0.9
    engaged[rng.integers(0, n, 30)] = False
    set_speed = np.repeat(rng.choice([np.nan, 12.0, 15.0, 18.0], n // 100), 100)
    reference = np.where(engaged, v + rng.normal(0.0, 0.2, n), np.nan)
    request = rng.normal(0.0, 100.0, n)
    acc = RideAccumulator(dt, settle_s=1.0)
    for k in range(n):
        acc.add(v[k], reference[k], set_speed[k], bool(engaged[k]), request[k])
    trace = RideTrace.from_columns(
        tick_s=dt,
        true_speed_mps=v,
        reference_mps=reference,
        set_speed_mps=set_speed,
        engaged=engaged,
        request_nm=request,
    )
    assert_same_metrics(acc.metrics(), ride_metrics(trace, settle_s=1.0))


def test_a_decimated_series_keeps_its_extremes_and_its_mean() -> None:
    series = DecimatedSeries(("a", "b"), max_bins=64)
    n = 100_000
    for k in range(n):
        a = -5.0 if k == 54_321 else 1.0
        b = 9.0 if k == 77_777 else math.nan if k % 2 else 0.0
        series.add(k * TICK_S, (a, b))
        assert series.stored_bins <= 64
    view = series.view()
    assert series.samples == n and view.width == 2048
    assert np.count_nonzero(view.low[:, 0] == -5.0) == 1
    assert np.count_nonzero(view.high[:, 1] == 9.0) == 1
    assert view.time_s[0] == 0.0 and np.all(np.diff(view.time_s) > 0)
    counts = np.minimum(view.width, n - np.arange(view.time_s.size) * view.width)
    assert float(np.sum(view.mean[:, 0] * counts)) == pytest.approx(n - 6.0)


def test_one_tick_excluded_in_a_long_drive_stays_visible_after_pixel_binning() -> None:
    n = 1_000_000
    trusted = np.ones((n, 5))
    trusted[123_457, 2] = 0.0
    starts, low = bin_reduce(trusted, 700, "min")
    assert low.shape == (700, 5) and starts[0] == 0 and np.all(np.diff(starts) > 0)
    assert np.count_nonzero(low == 0.0) == 1
    row = int(np.flatnonzero(low[:, 2] == 0.0)[0])
    assert starts[row] <= 123_457 < (starts[row + 1] if row + 1 < 700 else n)
    _, share = bin_reduce(trusted, 700, "mean")
    assert 0.99 < share[row, 2] < 1.0
    # A bin with only missing values stays missing; short inputs come back as they are.
    _, high = bin_reduce(np.array([np.nan, np.nan, 1.0, 2.0]), 2, "max")
    assert math.isnan(high[0]) and high[1] == 2.0
    assert bin_reduce([[1.0], [0.0]], 10, "min")[1].tolist() == [[1.0], [0.0]]


# ---------------------------------------------------------------------------- the figure


def test_the_figure_has_a_title_raw_readings_attack_marker_and_faults(tmp_path: Path) -> None:
    attack = parse_attack("FL:bias:3")
    options = DemoOptions(duration_s=50.0, out_dir=tmp_path, attacks=(attack,), seed=7)
    recorder = DemoRecorder(TICK_S)
    for r, truth in synthetic_drive(5_000):
        recorder.add(r, truth, r.time_s - 1000.0)
    fig = demo_figure(
        recorder,
        title=demo_title(options, recorder.driven_s, None),
        attack_marks=[(attack.start_s, "attack")],
        event_marks=[(6.0, "engage")],
        attacked=["FL"],
    )
    title = fig.get_suptitle()
    assert "seed 7" in title and "attack FL bias +3 m/s from 10 s" in title
    _, raw, _, trust, _, state = fig.axes
    assert {line.get_label() for line in raw.get_lines()} >= {*SENSORS, "true"}
    for ax in fig.axes:
        assert any(np.array_equal(line.get_xdata(), [10.0, 10.0]) for line in ax.get_lines())
    assert "FL*" in [t.get_text() for t in trust.get_yticklabels()]
    legend = state.get_legend()
    assert legend is not None
    assert "fault 4: too_few_speed_sensors" in [t.get_text() for t in legend.get_texts()]
    path = tmp_path / "demo.png"
    fig.savefig(path)
    assert path.stat().st_size > 10_000
    assert demo_module.describe_attack(attack) in title


def test_without_rerun_the_demo_says_how_to_install_it_or_to_pass_no_rrd(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """issue 13: plain `pip install .` made the demo die with ModuleNotFoundError: rerun."""
    import sim.demo as demo_module

    monkeypatch.setattr(demo_module, "rerun_available", lambda: False)
    with pytest.raises(demo_module.DemoOptionError, match=r"--no-rrd or install it: .*pip install"):
        demo_module.demo_options(5.0, out_dir=tmp_path)
    assert demo_module.demo_options(5.0, out_dir=tmp_path, record=False).rrd_path is None


def test_the_demo_journal_replays_exactly(tmp_path: Path) -> None:
    """``rpic-can demo --journal PATH`` writes what ``rpic-can replay PATH --check`` reproduces,
    tick for tick (the demo runs the daemon's own loop on a virtual bus)."""
    journal = tmp_path / "demo.jsonl"
    cli = [sys.executable, "-m", "rpic_can.cli"]
    options = ["--duration", "2", "--out", str(tmp_path), "--no-rrd", "--no-png"]
    demo = subprocess.run(
        [*cli, "demo", *options, "--attack", "FL:bias:3@0.5", "--journal", str(journal)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert demo.returncode == 0, demo.stderr
    replay = subprocess.run(
        [*cli, "replay", str(journal), "--check", "--out", str(tmp_path / "replayed.csv")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert replay.returncode == 0, replay.stdout[-2000:] + replay.stderr
    rows = [r for r in (tmp_path / "replayed.csv").read_text().splitlines() if r[:1] != "#"]
    assert len(rows) > 50  # the column names, then a tick per row: the drive really ran


def test_a_journal_path_that_is_a_folder_is_refused_before_driving(tmp_path: Path) -> None:
    with pytest.raises(DemoOptionError, match="--journal: .* exists and is not a file"):
        demo_options(2.0, out_dir=tmp_path, record=False, journal=tmp_path)
    with pytest.raises(DemoOptionError, match="--journal: the folder .* does not exist"):
        demo_options(2.0, out_dir=tmp_path, record=False, journal=tmp_path / "no" / "j.jsonl")


def test_a_journal_path_that_would_cost_another_file_is_refused_before_driving(
    tmp_path: Path,
) -> None:
    """The demo's own figure or recording, or someone's file that is not a journal, is never
    the journal (before, the figure was written over the journal, or the notes moved to .1)."""
    with pytest.raises(DemoOptionError, match=r"--journal: .*demo\.png is the demo's own \.png"):
        demo_options(2.0, out_dir=tmp_path, record=False, journal=tmp_path / "demo.png")
    with pytest.raises(DemoOptionError, match=r"--journal: .*demo\.rrd is the demo's own \.rrd"):
        demo_options(2.0, out_dir=tmp_path, figure=False, journal=Path(f"{tmp_path}/./demo.rrd"))
    notes = tmp_path / "notes.txt"
    notes.write_text("someone's notes\n")
    with pytest.raises(DemoOptionError, match="--journal: .*notes.txt exists and is not a journal"):
        demo_options(2.0, out_dir=tmp_path, record=False, journal=notes)
    assert notes.read_text() == "someone's notes\n"


def test_a_journal_that_was_not_written_is_reported_and_exits_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from rpic_can.journal import JournalWriter

    def refuse(self: JournalWriter) -> bool:
        self._fail(OSError(28, "No space left on device"))
        return False

    monkeypatch.setattr(JournalWriter, "open", refuse)
    journal = tmp_path / "j.jsonl"
    base = ["demo", "--duration", "0.3", "--out", str(tmp_path), "--no-rrd", "--no-png"]
    rc = main([*base, "--journal", str(journal)])
    out, err = capsys.readouterr()
    assert rc == 1
    assert out.startswith("demo: 0.3 s") and f"no tick journal: {journal} was not written" in out
    assert f"--journal: {journal} was not written whole" in err and "Traceback" not in err
    monkeypatch.undo()  # the same drive with a journal that opens: exit 0, and it says where
    rc = main([*base, "--journal", str(journal)])
    out, _ = capsys.readouterr()
    assert rc == 0 and f"tick journal: {journal}" in out and journal.stat().st_size > 0
