"""``rpic-can demo``: the real service driving a simulated car on python-can's virtual bus.

One process, no hardware, no kernel support: the vehicle ECU (:mod:`sim.ecu`) runs in a thread
at 100 Hz on a ``virtual`` bus channel; the unmodified :class:`~rpic_can.service.CruiseService`
runs its loop on the same channel. The driver drives by hand for a few seconds (the controller
identifies the car from that), engages at 20 m/s, then meets a 4 % hill, a 600 kg load, a set
speed change and an accelerator override — none of which the service is told about. Ends with
a printed summary, an ``.rrd`` recording and a PNG.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from rpic_can.config import ServiceConfig, TelemetrySinkConfig
from rpic_can.cruise import TickResult
from rpic_can.safety import GateState
from rpic_can.sdnotify import Notifier
from rpic_can.service import CruiseService
from sim.ecu import DriverEvent, DriverScript, SensorAttack, VehicleEcu, run_realtime
from sim.ride import RideMetrics, RideTrace, ride_metrics

__all__ = ["DemoSummary", "demo_script", "parse_attack", "run_demo"]

SETTLE_S = 3.0
"""Seconds after engagement, a set-speed change or an override excluded from the error."""


def demo_script() -> DriverScript:
    """The demo's drive (times in s)."""
    return DriverScript(
        initial_speed_mps=5.0,
        events=(
            DriverEvent(1.0, driver_speed_mps=9.0),
            DriverEvent(6.0, engage=True, set_speed_mps=20.0),
            DriverEvent(25.0, grade_percent=4.0),
            DriverEvent(35.0, extra_load_kg=600.0),
            DriverEvent(42.0, set_speed_mps=14.0),
            DriverEvent(50.0, accel_s=2.0),
            DriverEvent(55.0, set_speed_mps=22.0),
        ),
    )


def parse_attack(text: str, start_s: float = 10.0) -> SensorAttack:
    """``SENSOR:KIND:MAGNITUDE``, e.g. ``FL:bias:3`` or ``GNSS:ramp:0.5``."""
    try:
        sensor, kind, magnitude = text.split(":")
        return SensorAttack(sensor.upper(), kind, float(magnitude), start_s)
    except ValueError as error:
        raise ValueError(
            f"--attack: expected SENSOR:KIND:MAGNITUDE, got {text!r} ({error})"
        ) from None


@dataclass(frozen=True)
class DemoSummary:
    duration_s: float
    ticks: int
    engaged_share: float
    rms_error_mps: float
    max_error_mps: float
    trusted_share: dict[str, float]
    overruns: int
    jitter_p99_ms: float
    rrd_path: Path | None
    png_path: Path | None
    ride: RideMetrics | None = None

    def lines(self) -> list[str]:
        trusted = ", ".join(f"{k} {v:.2f}" for k, v in self.trusted_share.items())
        out = [
            f"demo: {self.duration_s:g} s, {self.ticks} ticks, engaged {self.engaged_share:.0%}",
            f"  tracking error vs the shaped reference (engaged, {SETTLE_S:g} s after each "
            f"change excluded): rms {self.rms_error_mps:.3f} m/s, max {self.max_error_mps:.3f} m/s",
            *(
                ["  the ride, judged on the true speed (transitions included):"]
                + [f"  {line}" for line in self.ride.lines()]
                if self.ride is not None
                else []
            ),
            f"  share of ticks each sensor was trusted: {trusted}",
            f"  loop: {self.overruns} overruns, p99 jitter {self.jitter_p99_ms:.2f} ms",
        ]
        if self.rrd_path is not None:
            out.append(f"  rerun recording: {self.rrd_path}")
        if self.png_path is not None:
            out.append(f"  figure: {self.png_path}")
        return out


def run_demo(
    duration_s: float = 60.0,
    *,
    out_dir: Path = Path("out/demo"),
    attacks: tuple[SensorAttack, ...] = (),
    seed: int = 0,
    record: bool = True,
    figure: bool = True,
) -> DemoSummary:
    """Run the demo for ``duration_s`` real seconds and summarise it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    channel = f"rpic-demo-{os.getpid()}-{threading.get_ident()}"
    rrd = out_dir / "demo.rrd" if record else None
    config = ServiceConfig.model_validate(
        {"bus": {"interface": "virtual", "channel": channel}}
    ).model_copy(update={"telemetry": TelemetrySinkConfig(save_path=rrd, file_footer=True)})
    ecu = VehicleEcu(demo_script(), attacks=attacks, seed=seed)
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    rows: list[tuple[TickResult, float]] = []

    def collect(result: TickResult) -> None:
        rows.append((result, ecu.vehicle.speed_mps))  # a float read: safe across threads

    stop = threading.Event()
    ecu_thread = threading.Thread(
        target=run_realtime,
        args=(ecu, ecu_bus, duration_s + 1.0),
        kwargs={"stop": stop},
        name="vehicle-ecu",
        daemon=True,
    )
    service = CruiseService(config, service_bus, notifier=Notifier({}), on_tick=collect)
    ecu_thread.start()
    try:
        service.run(duration_s)
    finally:
        stop.set()
        ecu_thread.join(timeout=5.0)
        service_bus.shutdown()
        ecu_bus.shutdown()
    png = out_dir / "demo.png" if figure else None
    if png is not None:
        plot_demo(rows, png)
    return summarise(rows, service, duration_s, rrd, png)


def _settled(rows: list[tuple[TickResult, float]]) -> np.ndarray:
    """Ticks engaged for at least SETTLE_S and SETTLE_S past any set-speed change."""
    keep = np.zeros(len(rows), dtype=bool)
    since = -math.inf
    last_set = math.nan
    for i, (r, _) in enumerate(rows):
        if r.state is not GateState.ENGAGED or r.set_speed_mps != last_set:
            since = r.time_s
            last_set = r.set_speed_mps
        keep[i] = r.state is GateState.ENGAGED and r.time_s - since >= SETTLE_S
    return keep


def summarise(
    rows: list[tuple[TickResult, float]],
    service: CruiseService,
    duration_s: float,
    rrd: Path | None,
    png: Path | None,
) -> DemoSummary:
    if not rows:
        raise RuntimeError("the demo ran no tick")
    engaged = np.array([r.state is GateState.ENGAGED for r, _ in rows])
    keep = _settled(rows)
    errors = np.array([truth - r.reference_mps for r, truth in rows])[keep]
    sensors = rows[0][0].sensors
    trusted = np.array([r.trusted for r, _ in rows], dtype=float)
    jitter = np.array(service.stats.jitter_s) * 1e3
    tick_s = service.config.loop.tick_s
    ride = ride_metrics(
        RideTrace.from_columns(
            tick_s=tick_s,
            true_speed_mps=[truth for _, truth in rows],
            reference_mps=[r.reference_mps for r, _ in rows],
            set_speed_mps=[r.set_speed_mps for r, _ in rows],
            engaged=engaged,
            request_nm=[r.command.torque_nm for r, _ in rows],
        ),
        accel_max_mps2=service.config.reference.envelope_accel_mps2,
        decel_max_mps2=service.config.reference.envelope_decel_mps2,
    )
    return DemoSummary(
        duration_s=duration_s,
        ticks=len(rows),
        engaged_share=float(engaged.mean()),
        rms_error_mps=float(np.sqrt(np.mean(errors**2))) if errors.size else math.nan,
        max_error_mps=float(np.max(np.abs(errors))) if errors.size else math.nan,
        trusted_share={s: float(trusted[:, i].mean()) for i, s in enumerate(sensors)},
        overruns=service.stats.overruns,
        jitter_p99_ms=float(np.percentile(jitter, 99)) if jitter.size else math.nan,
        rrd_path=rrd,
        png_path=png,
        ride=ride,
    )


def plot_demo(rows: list[tuple[TickResult, float]], path: Path) -> None:
    """Speeds, torque, trusted sensors, α and state, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r.time_s for r, _ in rows])
    t -= t[0]
    fig, ax = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    ax[0].plot(t, [truth for _, truth in rows], label="true speed", lw=1.5)
    ax[0].plot(t, [r.estimate_mps for r, _ in rows], label="fused estimate", lw=0.8)
    ax[0].plot(t, [r.reference_mps for r, _ in rows], "--", label="shaped reference")
    ax[0].plot(t, [r.set_speed_mps for r, _ in rows], ":", label="set speed")
    ax[0].set_ylabel("speed [m/s]")
    ax[0].legend(loc="lower right", fontsize=8)
    ax[1].plot(t, [r.command.torque_nm for r, _ in rows], label="request")
    ax[1].plot(t, [r.applied_nm for r, _ in rows], label="applied")
    ax[1].set_ylabel("torque [N·m]")
    ax[1].legend(loc="upper right", fontsize=8)
    sensors = rows[0][0].sensors
    for i, _s in enumerate(sensors):
        on = np.array([r.trusted[i] for r, _ in rows])
        ax[2].plot(t[on], np.full(on.sum(), i + 1), "|", ms=4)
    ax[2].set_yticks(range(1, len(sensors) + 1), sensors)
    ax[2].set_ylabel("trusted")
    ax[3].plot(t, [r.alpha for r, _ in rows], label="α used")
    ax[3].plot(
        t,
        [r.alpha_bound if r.alpha_bound is not None else np.nan for r, _ in rows],
        ":",
        label="Prop. 3 bound",
    )
    ax[3].set_ylabel("α per period")
    ax[3].legend(loc="lower right", fontsize=8)
    ax[4].plot(t, [int(r.state) for r, _ in rows], drawstyle="steps-post")
    ax[4].set_yticks([s.value for s in GateState], [s.name.lower() for s in GateState])
    ax[4].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
