"""Telemetry: record to an .rrd, read it back with rerun's own reader, compare with the loop."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from rpic_can.control import ParameterInvariantController
from rpic_can.design import design_alpha
from rpic_can.fusion import fuse
from rpic_can.telemetry import Telemetry, TelemetryConfig, TickRecord

SENSORS = ("wheel_fl", "wheel_rr", "gnss")
C = np.array([2.0, 3.0, 4.0])


def cruise_attack(n_ticks: int, seed: int) -> list[TickRecord]:
    """The paper's §5.2 cruise plant with sensor 3 attacked by N(0, 10) noise, through the core."""
    rng = np.random.default_rng(seed)
    controller = ParameterInvariantController(u_min=-1.0, u_max=5.0)
    x = 5.0
    records = []
    for k in range(n_ticks):
        r = 5.0 if k < 50 else 15.0
        attack = np.array([0.0, 0.0, rng.normal(0.0, math.sqrt(10.0))])
        y = C * x + rng.normal(0.0, 1.0, 3) + attack
        fused = fuse(y, C)
        design = design_alpha(0.1, 1.0, 0.01, fused.information)
        u = controller.step(fused.estimate, design.alpha, setpoint=r)
        records.append(
            TickRecord(
                tick=k,
                time_s=0.1 * k,
                raw_speeds=tuple(float(v) for v in y / C),
                trusted=tuple(bool(b) for b in fused.mask),
                estimate=fused.estimate,
                alpha=design.alpha,
                alpha_bound=design.bound,
                setpoint=r,
                u_requested=u,
                u_applied=u,
                truth=x,
            )
        )
        x = 0.95 * x + u - 1.0 + rng.normal(0.0, 0.1)
    return records


def read_rrd(path: Path) -> dict[str, dict[str, list[Any]]]:
    """Non-static rows per entity (columns as lists; times in ns), sorted by tick."""
    raw: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # files written without footer warn on open
        chunks = list(RrdReader(path).stream())
    for chunk in chunks:
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name, column in zip(batch.schema.names, batch.columns, strict=True):
            if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
                column = column.cast(pa.int64())  # nanoseconds
            raw[chunk.entity_path][name].extend(column.to_pylist())
    out: dict[str, dict[str, list[Any]]] = {}
    for entity, cols in raw.items():
        key = cols["tick"] if "tick" in cols else cols["rerun.controls.RowId"]
        order = sorted(range(len(key)), key=lambda i: key[i])
        out[entity] = {name: [vals[i] for i in order] for name, vals in cols.items()}
    return out


def scalars(rows: dict[str, list[Any]]) -> np.ndarray:
    return np.array([v[0] if len(v) == 1 else v for v in rows["Scalars:scalars"]], dtype=float)


def record(path: Path, records: list[TickRecord], **kwargs: Any) -> Telemetry:
    cfg = TelemetryConfig(save_path=path, **kwargs)
    with Telemetry(
        cfg, SENSORS, u_limits=(-1.0, 5.0), eta=1.0, recording_id="test-run"
    ) as telemetry:
        for rec in records:
            telemetry.log(rec)
    return telemetry


def test_cruise_attack_round_trip(tmp_path: Path) -> None:
    records = cruise_attack(120, seed=7)
    path = tmp_path / "run.rrd"
    t0 = time.time()
    telemetry = record(path, records)
    t1 = time.time()
    assert telemetry.dropped == 0 and telemetry.invalid == 0 and telemetry.written == 120
    data = read_rrd(path)

    per_tick = [
        *(f"/speed/raw/{s}" for s in SENSORS),
        "/speed/estimate",
        "/speed/truth",
        "/speed/setpoint",
        "/tracking/estimate_error",
        "/tracking/true_error",
        "/tracking/sqrt_eta",
        *(f"/selection/{s}" for s in SENSORS),
        "/alpha/used",
        "/alpha/bound",
        "/torque/requested",
        "/torque/applied",
        "/torque/limits",
    ]
    # No state, fault, jitter or overruns were given: those entities must not appear.
    assert set(data) == {*per_tick, "/timing/telemetry_dropped"}
    for entity in per_tick:
        assert data[entity]["tick"] == list(range(120)), entity
        np.testing.assert_allclose(data[entity]["time"], 1e8 * np.arange(120), atol=1.0)
    walls = [1e-9 * w for w in data["/alpha/used"]["wall_time"]]
    assert walls == sorted(walls) and t0 - 1 <= walls[0] and walls[-1] <= t1 + 1

    mask = np.array([r.trusted for r in records])
    for i, name in enumerate(SENSORS):
        rows = data[f"/selection/{name}"]
        np.testing.assert_array_equal(scalars(rows), mask[:, i].astype(float))
        labels = [s[0] for s in rows["StateChange:state"]]
        assert labels == ["trusted" if b else "rejected" for b in mask[:, i]]
        np.testing.assert_array_equal(
            scalars(data[f"/speed/raw/{name}"]), [r.raw_speeds[i] for r in records]
        )
    # The attacked sensor is trusted less often than the honest ones (a real attack run).
    assert mask[:, 2].mean() < min(mask[:, 0].mean(), mask[:, 1].mean())

    np.testing.assert_array_equal(scalars(data["/speed/estimate"]), [r.estimate for r in records])
    np.testing.assert_array_equal(scalars(data["/alpha/used"]), [r.alpha for r in records])
    bound = [math.nan if r.alpha_bound is None else r.alpha_bound for r in records]
    np.testing.assert_array_equal(scalars(data["/alpha/bound"]), bound)
    np.testing.assert_array_equal(
        scalars(data["/torque/requested"]), [r.u_requested for r in records]
    )
    np.testing.assert_array_equal(scalars(data["/speed/truth"]), [r.truth for r in records])
    np.testing.assert_allclose(
        scalars(data["/tracking/estimate_error"]),
        [abs(r.estimate - r.setpoint) for r in records],
    )
    np.testing.assert_array_equal(scalars(data["/torque/limits"]), np.tile([-1.0, 5.0], (120, 1)))
    np.testing.assert_array_equal(scalars(data["/tracking/sqrt_eta"]), np.ones(120))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no footer by default
        reader = RrdReader(path)
    (rec_store,) = reader.recordings()
    assert rec_store.application_id == "rpic_can" and rec_store.recording_id == "test-run"
    blueprints = reader.blueprints()
    assert blueprints and all(b.application_id == "rpic_can" for b in blueprints)


def _service_records(n: int) -> list[TickRecord]:
    out = []
    for k in range(n):
        out.append(
            TickRecord(
                tick=k,
                time_s=0.01 * k,
                raw_speeds=(10.0, math.nan if k % 5 == 0 else 10.1, 10.2),
                trusted=(True, k % 5 != 0, k % 2 == 0),
                estimate=10.05,
                alpha=1.0 if k >= 10 else 0.3,
                alpha_bound=None if k >= 10 else 0.3,
                setpoint=12.0,
                u_requested=50.0,
                state="engaged" if k < 15 else "fault",
                fault="too few sensors" if k >= 15 else None,
                jitter_s=1e-4 * k,
                overruns=k // 7,
                auth_dropped=3 * k,
            )
        )
    return out


def test_service_state_faults_timing_and_events(tmp_path: Path) -> None:
    path = tmp_path / "svc.rrd"
    records = _service_records(20)
    with Telemetry(TelemetryConfig(save_path=path, file_footer=True), SENSORS) as telemetry:
        telemetry.event(0, 0.0, "engaged by driver")
        for rec in records:
            telemetry.log(rec)
        telemetry.event(15, 0.15, "disengaged: too few valid speed sensors", level="error")
    data = read_rrd(path)
    assert [s[0] for s in data["/service/state"]["StateChange:state"]] == [r.state for r in records]
    assert [s[0] for s in data["/service/fault"]["StateChange:state"]] == [
        r.fault or "" for r in records
    ]
    np.testing.assert_allclose(
        scalars(data["/timing/jitter_ms"]), [1e3 * (r.jitter_s or 0.0) for r in records]
    )
    np.testing.assert_array_equal(scalars(data["/timing/overruns"]), [r.overruns for r in records])
    np.testing.assert_array_equal(
        scalars(data["/service/auth_dropped"]), [r.auth_dropped for r in records]
    )
    bound = scalars(data["/alpha/bound"])
    assert np.all(np.isnan(bound[10:])) and np.all(bound[:10] == 0.3)
    # Missing sensor: NaN speed, not trusted, "missing" lane.
    mid = data["/selection/wheel_rr"]
    assert [s[0] for s in mid["StateChange:state"]] == [
        "missing" if k % 5 == 0 else "trusted" for k in range(20)
    ]
    assert np.isnan(scalars(data["/speed/raw/wheel_rr"])[::5]).all()
    # No limits or η were given: no limit or threshold series.
    assert "/torque/limits" not in data and "/tracking/sqrt_eta" not in data
    events = data["/service/events"]
    assert events["tick"] == [0, 15]
    assert [t[0] for t in events["TextLog:text"]] == [
        "engaged by driver",
        "disengaged: too few valid speed sensors",
    ]
    assert [lv[0] for lv in events["TextLog:level"]] == ["INFO", "ERROR"]


def test_the_wheel_calibration_is_drawn_in_percent_per_wheel(tmp_path: Path) -> None:
    """``wheel_names``: each wheel's learnt scale (as its deviation from 1) and slip, in %,
    under calibration/scale/<wheel> and calibration/slip/<wheel>; a record without them adds
    no row there; a record with the wrong number of wheels is counted invalid, not drawn."""
    path = tmp_path / "cal.rrd"
    wheels = ("wheel_fl", "wheel_rr")
    records = [
        dataclasses.replace(
            r,
            wheel_scales=None if k == 3 else (1.0 + 0.001 * k, 0.98),
            wheel_slips_per_knm=None if k == 3 else (0.02, 0.0005 * k),
        )
        for k, r in enumerate(_service_records(8))
    ]
    bad = dataclasses.replace(records[0], tick=99, wheel_scales=(1.0,))
    with Telemetry(TelemetryConfig(save_path=path), SENSORS, wheel_names=wheels) as telemetry:
        for rec in [*records, bad]:
            telemetry.log(rec)
    assert telemetry.invalid == 1
    data = read_rrd(path)
    kept = [k for k in range(8) if k != 3]
    assert data["/calibration/scale/wheel_fl"]["tick"] == kept
    drawn = {e: scalars(rows) for e, rows in data.items() if e.startswith("/calibration")}
    np.testing.assert_allclose(drawn["/calibration/scale/wheel_fl"], [0.1 * k for k in kept])
    np.testing.assert_allclose(drawn["/calibration/scale/wheel_rr"], [-2.0] * 7)
    np.testing.assert_allclose(drawn["/calibration/slip/wheel_fl"], [2.0] * 7)
    np.testing.assert_allclose(drawn["/calibration/slip/wheel_rr"], [0.05 * k for k in kept])
    assert "/calibration/scale/gnss" not in data
    # Without wheel_names the fields are not drawn, and the records are not lost.
    plain = tmp_path / "plain.rrd"
    with Telemetry(TelemetryConfig(save_path=plain), SENSORS) as telemetry:
        for rec in records:
            telemetry.log(rec)
    assert telemetry.invalid == 0 and not any(e.startswith("/calibration") for e in read_rrd(plain))
    with pytest.raises(ValueError, match="wheel_names"):
        Telemetry(TelemetryConfig(save_path=path), SENSORS, wheel_names=("wheel_xx",))


def test_decimation_global_and_per_entity(tmp_path: Path) -> None:
    path = tmp_path / "dec.rrd"
    record(
        path,
        cruise_attack(60, seed=3),
        decimate=2,
        entity_decimate={"selection": 4, "alpha": 3},
    )
    data = read_rrd(path)
    assert data["/speed/estimate"]["tick"] == list(range(0, 60, 2))
    assert data["/torque/requested"]["tick"] == list(range(0, 60, 2))
    assert data["/selection/gnss"]["tick"] == list(range(0, 60, 4))
    assert data["/alpha/used"]["tick"] == list(range(0, 60, 6))


def test_full_queue_drops_the_oldest_and_counts(tmp_path: Path) -> None:
    path = tmp_path / "drop.rrd"
    records = cruise_attack(100, seed=1)
    # The background thread sleeps for the whole test, so the queue only fills.
    telemetry = record(path, records, queue_size=10, flush_period_s=60.0)
    assert telemetry.dropped == 90 and telemetry.written == 10
    data = read_rrd(path)
    assert data["/speed/estimate"]["tick"] == list(range(90, 100))
    assert scalars(data["/timing/telemetry_dropped"]).tolist() == [90.0]


def test_log_never_raises_on_bad_records(tmp_path: Path) -> None:
    path = tmp_path / "bad.rrd"
    good = cruise_attack(3, seed=2)
    short = TickRecord(3, 0.3, (1.0,), (True,), 1.0, 0.5, 0.5, 1.0, 0.0)
    nonsense = TickRecord("x", 0.4, (1.0,) * 3, (True,) * 3, 1.0, 0.5, 0.5, 1.0, 0.0)  # type: ignore[arg-type]
    with Telemetry(TelemetryConfig(save_path=path), SENSORS) as telemetry:
        for rec in (*good, short, nonsense):
            telemetry.log(rec)
        telemetry.event("not a tick", 0.0, "x")  # type: ignore[arg-type]
        telemetry.event(1, 0.1, "odd level", level="loud")
    assert telemetry.invalid == 3 and telemetry.written == 3 and telemetry.errors == 0
    data = read_rrd(path)
    assert data["/speed/estimate"]["tick"] == [0, 1, 2]
    assert [lv[0] for lv in data["/service/events"]["TextLog:level"]] == ["INFO"]
    # After close, log and event are silent no-ops.
    telemetry.log(good[0])
    telemetry.event(0, 0.0, "late")
    telemetry.close()


def test_disabled_is_a_no_op_and_does_not_import_rerun() -> None:
    code = (
        "import sys\n"
        "from rpic_can.telemetry import Telemetry, TelemetryConfig, TickRecord\n"
        "cfg = TelemetryConfig()\n"
        "assert not cfg.enabled\n"
        "with Telemetry(cfg, ['a', 'b']) as t:\n"
        "    t.log(TickRecord(0, 0.0, (1.0, 2.0), (True, True), 1.5, 0.5, 0.6, 1.0, 0.0))\n"
        "    t.event(0, 0.0, 'hello')\n"
        "assert t.dropped == 0 and t.written == 0 and not t.enabled\n"
        "assert 'rerun' not in sys.modules and 'rerun_bindings' not in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"connect_url": "http://127.0.0.1:9876/proxy"}, "connect_url"),
        ({"connect_url": "rerun+http://127.0.0.1:9876/"}, "connect_url"),
        ({"connect_url": "rerun+http://127.0.0.1:99999/proxy"}, "connect_url"),
        ({"decimate": 0}, "decimate"),
        ({"queue_size": 0}, "queue_size"),
        ({"web_port": 0}, "web_port"),
        ({"entity_decimate": {"speeds": 2}}, "entity_decimate"),
        ({"entity_decimate": {"alpha": 0}}, "entity_decimate"),
        ({"flush_period_s": 0.0}, "flush_period_s"),
        ({"spawn": True, "serve_web": True}, "grpc_port"),
        ({"server_memory_limit": ""}, "server_memory_limit"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(kwargs: dict[str, Any], argument: str) -> None:
    with pytest.raises(ValueError, match=argument):
        TelemetryConfig(**kwargs)


@pytest.mark.parametrize(
    ("names", "kwargs", "argument"),
    [
        ([], {}, "sensor_names"),
        (["a", "a"], {}, "sensor_names"),
        (["a/b"], {}, "sensor_names"),
        (["a"], {"u_limits": (5.0, -1.0)}, "u_limits"),
        (["a"], {"eta": 0.0}, "eta"),
    ],
)
def test_telemetry_rejects_bad_arguments(
    names: list[str], kwargs: dict[str, Any], argument: str, tmp_path: Path
) -> None:
    with pytest.raises(ValueError, match=argument):
        Telemetry(TelemetryConfig(save_path=tmp_path / "x.rrd"), names, **kwargs)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def _wait_for_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"nothing listens on port {port} after {timeout_s} s")


def test_unreachable_viewer_costs_nothing_and_close_is_quick(tmp_path: Path) -> None:
    port = _free_port()
    cfg = TelemetryConfig(
        save_path=tmp_path / "u.rrd",
        connect_url=f"rerun+http://127.0.0.1:{port}/proxy",
        flush_period_s=0.05,
    )
    records = cruise_attack(50, seed=5)
    with Telemetry(cfg, SENSORS) as telemetry:
        for rec in records:
            telemetry.log(rec)
        time.sleep(0.2)
        assert telemetry.viewers_connected == 0
        started = time.monotonic()
    assert time.monotonic() - started < 3.0
    assert read_rrd(tmp_path / "u.rrd")["/speed/estimate"]["tick"] == list(range(50))


@pytest.mark.skipif(
    shutil.which("rerun", path=os.path.dirname(sys.executable)) is None,
    reason="the rerun CLI is not installed next to this Python",
)
def test_viewer_that_starts_later_gets_the_data_from_then_on(tmp_path: Path) -> None:
    port = _free_port()
    received = tmp_path / "received.rrd"
    cfg = TelemetryConfig(
        connect_url=f"rerun+http://127.0.0.1:{port}/proxy",
        flush_period_s=0.05,
        probe_period_s=0.1,
    )
    records = cruise_attack(40, seed=9)
    rerun_cli = str(Path(sys.executable).with_name("rerun"))
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    with Telemetry(cfg, SENSORS) as telemetry:
        for rec in records[:20]:
            telemetry.log(rec)
        # these 20 are drained while nobody listens: not kept for the viewer (wait for the
        # drain itself, not for a time that a busy machine may not keep)
        deadline = time.monotonic() + 30.0
        while telemetry.written < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert telemetry.written == 20
        assert telemetry.viewers_connected == 0
        server = subprocess.Popen(
            [rerun_cli, "--port", str(port), "--save", str(received)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            # a test run started in the background inherits SIGINT ignored (POSIX shells do
            # that to background jobs), and so would the viewer: it must stop on SIGINT below
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        try:
            _wait_for_port(port, 60.0)
            deadline = time.monotonic() + 30.0
            while telemetry.viewers_connected == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert telemetry.viewers_connected == 1
            for rec in records[20:]:
                telemetry.log(rec)
        finally:
            # the viewer writes its file and exits on SIGINT once its client has gone: close
            # first (also when an assertion above failed, so that its message is the one seen)
            telemetry.close()
            time.sleep(0.5)
            server.send_signal(signal.SIGINT)
            try:
                server.wait(timeout=120)  # it writes the file out first: slow on a busy machine
            except subprocess.TimeoutExpired:
                pass
            finally:
                exited = server.poll() is not None
                if not exited:  # never leave the viewer running after the test
                    server.kill()
                    server.wait()
    assert exited, "the rerun viewer did not exit within 120 s of SIGINT"
    data = read_rrd(received)
    assert data["/speed/estimate"]["tick"] == list(range(20, 40))
    np.testing.assert_array_equal(scalars(data["/alpha/used"]), [r.alpha for r in records[20:]])


def test_serve_web_hosts_grpc_and_web_viewer(tmp_path: Path) -> None:
    grpc_port, web_port = _free_port(), _free_port()
    cfg = TelemetryConfig(serve_web=True, grpc_port=grpc_port, web_port=web_port)
    with Telemetry(cfg, SENSORS) as telemetry:
        for rec in cruise_attack(10, seed=4):
            telemetry.log(rec)
        assert f":{grpc_port}" in telemetry.urls["grpc"]
        assert telemetry.urls["web"].startswith(f"http://127.0.0.1:{web_port}/?url=")
        _wait_for_port(grpc_port, 5.0)
        _wait_for_port(web_port, 5.0)
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=5) as page:
            assert page.status == 200
            assert b"rerun" in page.read().lower()


def test_serve_web_on_a_port_in_use_raises_naming_it(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(RuntimeError, match="grpc_port"):
            Telemetry(TelemetryConfig(serve_web=True, grpc_port=port), SENSORS)


def test_a_full_rrd_file_rotates_and_at_most_the_kept_files_remain(tmp_path: Path) -> None:
    """issue 13: the .rrd sink had no size cap (≈ 780 MB an hour at 100 Hz)."""
    path = tmp_path / "drive.rrd"
    cfg = TelemetryConfig(
        save_path=path, flush_period_s=0.02, save_max_bytes=150_000, save_files_kept=3
    )
    records = cruise_attack(3000, seed=5)
    with Telemetry(cfg, SENSORS, u_limits=(-1.0, 5.0), eta=1.0) as telemetry:
        for start in range(0, len(records), 100):
            for rec in records[start : start + 100]:
                telemetry.log(rec)
            deadline = time.monotonic() + 5.0
            while telemetry.written < start + 100 and time.monotonic() < deadline:
                time.sleep(0.01)
        rotations = telemetry.rotations
        telemetry.close()
    assert rotations >= 5, "3000 ticks (≈ 1 kB each) are many times 150 kB"
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["drive.rrd", "drive.rrd.1", "drive.rrd.2"]
    ticks: list[int] = []
    for name in ("drive.rrd.2", "drive.rrd.1", "drive.rrd"):
        data = read_rrd(tmp_path / name)  # each file reads on its own, static data included
        ticks.extend(data.get("/speed/estimate", {}).get("tick", []))  # new: may be empty
    assert ticks == list(range(ticks[0], 3000)), "the kept files hold the last ticks, in order"
    assert 0 < ticks[0] < 3000 - 200
    # one check per flush period: a file overshoots the cap by at most a batch of records
    for name in files:
        assert (tmp_path / name).stat().st_size < 150_000 + 120_000


def test_a_sink_that_cannot_open_is_left_out_when_tolerant(tmp_path: Path) -> None:
    """issue 13: a port in use stopped the daemon from starting."""
    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cfg = TelemetryConfig(
            serve_web=True, grpc_port=port, save_path=tmp_path / "t.rrd", flush_period_s=0.05
        )
        with pytest.raises(RuntimeError, match="grpc_port"):
            Telemetry(cfg, SENSORS)
        with Telemetry(cfg, SENSORS, tolerant=True) as telemetry:
            assert set(telemetry.disabled_sinks) == {"serve_web"}
            assert "grpc_port" in telemetry.disabled_sinks["serve_web"]
            assert telemetry.enabled
            for rec in cruise_attack(20, seed=1):
                telemetry.log(rec)
    assert read_rrd(tmp_path / "t.rrd")["/speed/estimate"]["tick"] == list(range(20))


def test_without_rerun_a_tolerant_telemetry_is_off_and_says_how_to_install(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import rpic_can.telemetry as telemetry_module

    monkeypatch.setattr(telemetry_module, "rerun_available", lambda: False)
    cfg = TelemetryConfig(save_path=tmp_path / "t.rrd")
    with pytest.raises(RuntimeError, match=r"pip install 'rpic_can\[telemetry\]'"):
        Telemetry(cfg, SENSORS)
    telemetry = Telemetry(cfg, SENSORS, tolerant=True)
    assert not telemetry.enabled
    assert "rpic_can[telemetry]" in telemetry.disabled_sinks["telemetry"]
    telemetry.log(cruise_attack(1, seed=1)[0])  # a no-op, never an error
    telemetry.close()
    assert telemetry_module.sink_problems(cfg) == {"telemetry": telemetry_module.RERUN_MISSING}
