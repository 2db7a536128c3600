"""Honest but imperfect sensors in the simulated ECU (:mod:`sim.sensor_model`, :mod:`sim.ecu`).

Each effect is checked against its formula on the ECU's own frames (decoded through the codec),
with the noise switched off where the formula is exact; and with every setting at its default
the ECU must send exactly the frames it sent before the model existed.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rpic_can.codec import Codec
from sim.ecu import DriverEvent, DriverScript, SensorNoise, VehicleEcu, load_script
from sim.sensor_model import (
    HonestSensors,
    draw_tyre_errors,
    in_outage,
    quantise,
    sensed_wheel_speeds_mps,
    slip_factors,
    wheel_speeds_mps,
)

TICK_S = 0.01
# Noise off (GNSS at the smallest accuracy its frame can state, 0.001 m/s)
QUIET = SensorNoise(wheel_std_mps=0.0, gnss_std_mps=0.001, yaw_std_rps=0.0)
GNSS_QUIET = 5 * 0.001
ROUNDING = 0.005 + 1e-9  # the speed frames carry 0.01 m/s
SPEEDS = ("WHEEL_SPEEDS_FRONT", "WHEEL_SPEEDS_REAR", "GNSS_SPEED")
BEFORE = (*SPEEDS, "CRUISE_COMMAND", "POWERTRAIN_STATUS")  # the messages sent before YAW_RATE
CODEC = Codec()


@dataclass(frozen=True)
class Sent:
    """One frame the ECU sent, with the truth at the moment it was made."""

    time_s: float
    speed_mps: float  # true speed
    torque_nm: float  # applied wheel torque
    name: str
    arbitration_id: int
    data: bytes

    @property
    def signals(self) -> dict[str, Any]:
        return dict(CODEC.decode(self.arbitration_id, self.data).signals)


def drive(
    script: DriverScript,
    seconds: float,
    *,
    seed: int = 3,
    noise: SensorNoise | None = None,
    request_nm: float | None = None,
    **kwargs: Any,
) -> tuple[VehicleEcu, list[Sent]]:
    """Run the ECU ``seconds`` at 10 ms, every frame recorded; ``request_nm``: a constant torque
    request from the cruise service, else the driver drives."""
    ecu = VehicleEcu(script, noise=noise, seed=seed, codec=CODEC, **kwargs)
    sent: list[Sent] = []
    for _ in range(round(seconds / TICK_S)):
        v, torque = ecu.vehicle.speed_mps, ecu.vehicle.torque_nm
        for m in ecu.frames_due():
            name = CODEC.spec(m.arbitration_id).name
            sent.append(Sent(ecu.time_s, v, torque, name, m.arbitration_id, bytes(m.data)))
        if request_nm is not None:
            ecu.on_torque_request(True, request_nm, ecu.time_s)
        ecu.advance(TICK_S)
    return ecu, sent


def of(sent: list[Sent], name: str) -> list[Sent]:
    return [s for s in sent if s.name == name]


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"tyre_error": (0.06, 0.0, 0.0, 0.0)}, r"tyre_error\[FL\]"),
        ({"tyre_error": (0.0, math.nan, 0.0, 0.0)}, r"tyre_error\[FR\]: must be finite"),
        ({"tyre_error": (0.0, 0.0, 0.0)}, "tyre_error: must be 4 numbers"),
        ({"tyre_error": "0000"}, "tyre_error: must be 4 numbers"),
        ({"tyre_error": (0.0, 0.0, True, 0.0)}, r"tyre_error\[RL\]: must be a number"),
        ({"tyre_spread": -0.01}, "tyre_spread: must be within"),
        ({"tyre_spread": 0.06}, "tyre_spread"),
        ({"track_width_m": 0.5}, r"track_width_m: must be within \(0.5, 3\]"),
        ({"track_width_m": math.inf}, "track_width_m: must be finite"),
        ({"wheelbase_m": 6.5}, "wheelbase_m"),
        ({"wheelbase_m": "2.7"}, "wheelbase_m: must be a number"),
        ({"driven_axle": "middle"}, "driven_axle: expected one of front|rear|all"),
        ({"slip_per_knm": 0.3}, "slip_per_knm"),
        ({"slip_per_knm": True}, "slip_per_knm: must be a number, got bool"),
        ({"gnss_latency_s": 1.5}, "gnss_latency_s"),
        ({"gnss_latency_s": -0.1}, "gnss_latency_s"),
        ({"gnss_outages": ((2.0, 1.0),)}, r"gnss_outages\[0\]: start_s must be < end_s"),
        ({"gnss_outages": ((0.0, 5.0), (4.0, 6.0))}, r"gnss_outages\[1\].*overlap"),
        ({"gnss_outages": ((5.0, 6.0), (0.0, 1.0))}, r"gnss_outages\[1\].*time order"),
        ({"gnss_outages": ((0.0, math.inf),)}, r"gnss_outages\[0\] end_s: must be finite"),
        ({"gnss_outages": ((0.0, 1.0, 2.0),)}, r"gnss_outages\[0\]: must be a"),
        ({"gnss_outages": 3.0}, "gnss_outages: must be a sequence"),
        ({"wheel_quantum_mps": -0.1}, "wheel_quantum_mps"),
        ({"wheel_quantum_mps": 2.0}, "wheel_quantum_mps"),
    ],
)
def test_bad_sensor_settings_name_the_field_and_why(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}"):
        HonestSensors(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"curvature_per_m": 0.25}, "curvature_per_m: 0.25 1/m is beyond ±0.2"),
        ({"curvature_per_m": -0.21}, "curvature_per_m"),
        ({"curvature_per_m": math.nan}, "curvature_per_m: must be a finite number"),
        ({"curvature_per_m": True}, "curvature_per_m: must be a finite number"),
        ({"curvature_ramp_s": 2.0}, "curvature_ramp_s: 2.0 s given without curvature_per_m"),
        ({"curvature_per_m": 0.01, "curvature_ramp_s": -1.0}, "curvature_ramp_s: must be >= 0"),
        ({"curvature_per_m": 0.01, "curvature_ramp_s": math.inf}, "curvature_ramp_s: must be a"),
        ({"grade_ramp_s": 2.0}, "grade_ramp_s: 2.0 s given without grade_percent"),
    ],
)
def test_bad_curvature_events_name_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}"):
        DriverEvent(1.0, **kwargs)


def test_settings_are_normalised_to_float_tuples() -> None:
    s = HonestSensors(
        tyre_error=[0.01, 0, 0, -0.01],  # type: ignore[arg-type]
        gnss_outages=[[1, 2]],  # type: ignore[list-item]
        slip_per_knm=0,
    )
    assert s.tyre_error == (0.01, 0.0, 0.0, -0.01) and isinstance(s.tyre_error, tuple)
    assert s.gnss_outages == ((1.0, 2.0),) and isinstance(s.gnss_outages[0][0], float)
    assert isinstance(s.slip_per_knm, float)
    hash(s)  # frozen and hashable, like the rest of a DriverScript


# ---------------------------------------------------------------- defaults: as before
FINGERPRINT_SCRIPT = DriverScript(
    initial_speed_mps=20.0,
    events=(
        DriverEvent(1.0, driver_speed_mps=24.0),
        DriverEvent(2.5, grade_percent=3.0, grade_ramp_s=1.0),
        DriverEvent(3.5, brake_s=0.5),
    ),
)
FIRST_200_SPEED_FRAMES_SHA256 = "3883f6b4e481cfee6e5a7a1ac40efbbceaa72c6f33edab2fcdf114c5984d759b"
ALL_FRAMES_5_S_SHA256 = "f12475be7f54d18f996483896eb0238d723ea0565973f4d2282cb817adf7ca8e"


def test_with_every_default_the_frames_are_those_of_the_ecu_before_the_sensor_model() -> None:
    """The fingerprints were measured on the ECU as it was before the sensor model
    (``git show HEAD:sim/ecu.py`` at commit 309da81, loaded as a module, same script, seed 11,
    500 ticks of 10 ms): the sha256 of the concatenated data bytes of the first 200
    WHEEL_SPEEDS_FRONT / WHEEL_SPEEDS_REAR / GNSS_SPEED frames, and of every frame of the five
    messages it sent (2-byte big-endian id + data, in sending order) over the 5 s. They pin the
    noise draws and their order: an extra draw from the noise generator, a reordered frame or a
    floating-point change in a default speed changes them."""
    _, implicit = drive(FINGERPRINT_SCRIPT, 5.0, seed=11)
    explicit_script = DriverScript(
        initial_speed_mps=20.0, events=FINGERPRINT_SCRIPT.events, sensors=HonestSensors()
    )
    _, explicit = drive(explicit_script, 5.0, seed=11)
    assert [(s.arbitration_id, s.data) for s in implicit] == [
        (s.arbitration_id, s.data) for s in explicit
    ]
    speeds = [s.data for s in implicit if s.name in SPEEDS][:200]
    assert len(speeds) == 200
    assert hashlib.sha256(b"".join(speeds)).hexdigest() == FIRST_200_SPEED_FRAMES_SHA256
    before = [s.arbitration_id.to_bytes(2, "big") + s.data for s in implicit if s.name in BEFORE]
    assert len(before) == 1650
    assert hashlib.sha256(b"".join(before)).hexdigest() == ALL_FRAMES_5_S_SHA256


def test_yaw_rate_is_sent_last_at_100_hz_and_reads_zero_on_a_straight_road() -> None:
    ecu, sent = drive(FINGERPRINT_SCRIPT, 1.0, seed=11)
    assert VehicleEcu.OUTPUTS[-1] == "YAW_RATE"
    yaw = of(sent, "YAW_RATE")
    assert len(yaw) == 100
    ticks: dict[float, list[str]] = {}
    for s in sent:
        ticks.setdefault(s.time_s, []).append(s.name)
    assert all(names[-1] == "YAW_RATE" for names in ticks.values())
    values = [s.signals["YAW_RATE"] for s in yaw]
    assert all(abs(w) < 0.002 * 5 for w in values) and any(w != 0.0 for w in values)
    truth = ecu.truth()
    assert list(truth)[-2:] == ["yaw_rate_rps", "curvature_per_m"]
    assert truth["yaw_rate_rps"] == 0.0 and truth["curvature_per_m"] == 0.0


# ---------------------------------------------------------------- tyres
def test_a_tyre_two_percent_large_reads_two_percent_slow() -> None:
    sensors = HonestSensors(tyre_error=(0.02, 0.0, 0.0, 0.0))
    assert sensed_wheel_speeds_mps(20.0, 0.0, 0.0, sensors.tyre_error, sensors) == (
        20.0 / 1.02,
        20.0,
        20.0,
        20.0,
    )
    _, sent = drive(DriverScript(initial_speed_mps=20.0, sensors=sensors), 2.0, noise=QUIET)
    front = of(sent, "WHEEL_SPEEDS_FRONT")
    assert len(front) == 200
    for s in front:
        assert abs(s.signals["SPEED_FL"] - s.speed_mps / 1.02) <= ROUNDING
        assert abs(s.signals["SPEED_FR"] - s.speed_mps) <= ROUNDING
    assert all(s.signals["SPEED_FL"] < s.speed_mps - 0.3 for s in front)  # 2 % of 20 m/s


def test_tyre_spread_is_drawn_once_from_the_seed_and_leaves_the_noise_draws_alone() -> None:
    sensors = HonestSensors(tyre_error=(0.01, 0.0, 0.0, 0.0), tyre_spread=0.03)
    script = DriverScript(initial_speed_mps=20.0, sensors=sensors)
    a, b, c = (VehicleEcu(script, seed=s) for s in (5, 5, 6))
    assert a.tyre_error == b.tyre_error != c.tyre_error
    assert all(abs(e - base) <= 0.03 for e, base in zip(a.tyre_error, (0.01, 0, 0, 0), strict=True))
    assert len(set(a.tyre_error)) == 4
    untouched = np.random.default_rng(0)
    assert draw_tyre_errors(HonestSensors(), untouched) == (0.0, 0.0, 0.0, 0.0)
    assert untouched.random() == np.random.default_rng(0).random()
    # The spread changes the wheels, not the sequence of noise draws: GNSS is as without it.
    _, spread = drive(script, 2.0, seed=5)
    _, plain = drive(DriverScript(initial_speed_mps=20.0), 2.0, seed=5)
    assert [s.data for s in of(spread, "GNSS_SPEED")] == [s.data for s in of(plain, "GNSS_SPEED")]
    assert of(spread, "WHEEL_SPEEDS_REAR") != of(plain, "WHEEL_SPEEDS_REAR")


# ---------------------------------------------------------------- a bend
def test_kinematics_of_a_steady_left_turn() -> None:
    s = HonestSensors()  # track 1.6 m, wheelbase 2.7 m
    fl, fr, rl, rr = wheel_speeds_mps(20.0, 0.4, s)
    assert rl == pytest.approx(20.0 - 0.4 * 0.8) and rr == pytest.approx(20.0 + 0.4 * 0.8)
    assert fl == pytest.approx(math.hypot(19.68, 0.4 * 2.7))
    assert fr == pytest.approx(math.hypot(20.32, 0.4 * 2.7))
    assert wheel_speeds_mps(20.0, -0.4, s) == (fr, fl, rr, rl)  # a right turn mirrors it
    assert wheel_speeds_mps(0.1, 0.4, HonestSensors(track_width_m=3.0))[2] == 0.0  # clamped
    assert wheel_speeds_mps(20.0, 0.0, s) == (20.0, 20.0, 20.0, 20.0)


def test_in_a_50_m_left_bend_at_20_mps_the_wheels_and_the_gyro_see_the_turn() -> None:
    kappa = 1.0 / 50.0
    script = DriverScript(
        initial_speed_mps=20.0,
        events=(DriverEvent(0.0, curvature_per_m=kappa, driver_speed_mps=20.0),),
    )
    ecu, sent = drive(script, 3.0, noise=QUIET)
    rear, front = of(sent, "WHEEL_SPEEDS_REAR")[1:], of(sent, "WHEEL_SPEEDS_FRONT")[1:]
    assert len(rear) == len(front) == 299
    for r, f in zip(rear, front, strict=True):
        w = r.speed_mps * kappa  # ≈ 0.4 rad/s
        assert abs(r.signals["SPEED_RL"] - (r.speed_mps - w * 0.8)) <= ROUNDING
        assert abs(r.signals["SPEED_RR"] - (r.speed_mps + w * 0.8)) <= ROUNDING
        assert abs(f.signals["SPEED_FL"] - math.hypot(f.speed_mps - w * 0.8, w * 2.7)) <= ROUNDING
        assert abs(f.signals["SPEED_FR"] - math.hypot(f.speed_mps + w * 0.8, w * 2.7)) <= ROUNDING
    assert all(abs(r.speed_mps - 20.0) < 0.5 for r in rear)
    assert rear[-1].signals["SPEED_RL"] == pytest.approx(19.68, abs=0.2)
    assert rear[-1].signals["SPEED_RR"] == pytest.approx(20.32, abs=0.2)
    # the gyro, with its default noise
    _, noisy = drive(script, 3.0)
    yaw = of(noisy, "YAW_RATE")[1:]
    for s in yaw:
        assert abs(s.signals["YAW_RATE"] - s.speed_mps * kappa) < 5 * 0.002 + 1e-4
    mean = sum(s.signals["YAW_RATE"] for s in yaw) / len(yaw)
    assert mean == pytest.approx(0.4, abs=0.01)
    truth = ecu.truth()
    assert truth["curvature_per_m"] == kappa
    assert truth["yaw_rate_rps"] == pytest.approx(ecu.vehicle.speed_mps * kappa)


def test_a_clothoid_ramps_the_curvature_and_a_tight_fast_bend_clips_the_gyro() -> None:
    events = (DriverEvent(1.0, curvature_per_m=0.02, curvature_ramp_s=2.0),)
    ecu = VehicleEcu(DriverScript(initial_speed_mps=20.0, events=events))
    seen = {}
    for k in range(400):
        seen[k] = ecu.truth()["curvature_per_m"]
        ecu.advance(TICK_S)
    assert seen[50] == 0.0 and seen[200] == pytest.approx(0.01, abs=1e-4) and seen[399] == 0.02
    tight = DriverScript(initial_speed_mps=30.0, events=(DriverEvent(0.0, curvature_per_m=0.2),))
    _, sent = drive(tight, 0.1)
    assert [s.signals["YAW_RATE"] for s in of(sent, "YAW_RATE")[1:]] == [3.2767] * 9


# ---------------------------------------------------------------- slip
def test_slip_factors_by_axle_and_sign() -> None:
    front = HonestSensors(slip_per_knm=0.1)
    assert slip_factors(1000.0, front) == (1.1, 1.1, 1.0, 1.0)
    assert slip_factors(1000.0, HonestSensors(slip_per_knm=0.1, driven_axle="rear")) == (
        1.0,
        1.0,
        1.1,
        1.1,
    )
    assert slip_factors(1000.0, HonestSensors(slip_per_knm=0.1, driven_axle="all")) == (1.05,) * 4
    assert slip_factors(-2000.0, front) == (0.9,) * 4  # braking: every wheel, half share
    assert slip_factors(500.0, HonestSensors()) == (1.0,) * 4


def test_driven_wheels_read_high_under_drive_torque_and_all_read_low_braking() -> None:
    sensors = HonestSensors(slip_per_knm=0.1, driven_axle="front")
    script = DriverScript(
        initial_speed_mps=10.0,
        events=(DriverEvent(0.0, driver_speed_mps=25.0), DriverEvent(3.0, brake_s=2.0)),
        sensors=sensors,
    )
    _, sent = drive(script, 5.0, noise=QUIET)
    front, rear = of(sent, "WHEEL_SPEEDS_FRONT"), of(sent, "WHEEL_SPEEDS_REAR")
    driving = [(f, r) for f, r in zip(front, rear, strict=True) if f.torque_nm > 500.0]
    braking = [(f, r) for f, r in zip(front, rear, strict=True) if f.torque_nm < -500.0]
    assert len(driving) > 100 and len(braking) > 100
    for f, r in [*driving, *braking]:
        t = f.torque_nm / 1000.0
        factor = 1.0 + 0.1 * t if t > 0 else 1.0 + 0.05 * t
        assert abs(f.signals["SPEED_FL"] - f.speed_mps * factor) <= ROUNDING
        assert abs(f.signals["SPEED_FR"] - f.speed_mps * factor) <= ROUNDING
        rear_factor = 1.0 if t > 0 else factor
        assert abs(r.signals["SPEED_RL"] - r.speed_mps * rear_factor) <= ROUNDING
        assert abs(r.signals["SPEED_RR"] - r.speed_mps * rear_factor) <= ROUNDING
    assert all(f.signals["SPEED_FL"] > f.speed_mps + 0.2 for f, _ in driving)
    assert all(r.signals["SPEED_RL"] < r.speed_mps - 0.2 for _, r in braking)


# ---------------------------------------------------------------- GNSS
def test_gnss_latency_trails_a_constant_acceleration_by_a_times_the_latency() -> None:
    latency_s = 0.5
    sensors = HonestSensors(gnss_latency_s=latency_s)
    script = DriverScript(initial_speed_mps=10.0, sensors=sensors)
    _, sent = drive(script, 4.0, noise=QUIET, request_nm=2000.0)
    truth = {round(s.time_s / TICK_S): s.speed_mps for s in sent}
    gnss = of(sent, "GNSS_SPEED")
    early = [g for g in gnss if g.time_s < latency_s - 1e-9]
    assert early and all(
        abs(g.signals["GNSS_SPEED"] - 10.0) <= ROUNDING + GNSS_QUIET for g in early
    )
    late = [g for g in gnss if g.time_s >= 1.5 - 1e-9]
    assert len(late) >= 20
    lag = round(latency_s / TICK_S)
    for g in late:
        k = round(g.time_s / TICK_S)
        assert abs(g.signals["GNSS_SPEED"] - truth[k - lag]) <= ROUNDING + GNSS_QUIET
        a = (truth[k + 1] - truth[k - 1]) / (2 * TICK_S)  # the car's acceleration now
        assert a > 3.0
        trail = g.speed_mps - g.signals["GNSS_SPEED"]
        assert trail == pytest.approx(a * latency_s, rel=0.03, abs=ROUNDING + GNSS_QUIET)


def test_an_outage_sends_no_fix_inside_and_leaves_every_other_frame_unchanged() -> None:
    """Decision: during an outage the GNSS noise is still drawn (and discarded), so the draws,
    hence every frame outside the outage and every wheel frame, are those of a run without."""
    assert in_outage(1.0, ((1.0, 2.0),)) and not in_outage(2.0, ((1.0, 2.0),))
    sensors = HonestSensors(gnss_outages=((1.0, 2.0), (2.5, 2.8)))
    _, tunnel = drive(DriverScript(initial_speed_mps=20.0, sensors=sensors), 3.5)
    _, open_sky = drive(DriverScript(initial_speed_mps=20.0), 3.5)
    assert len(tunnel) == len(open_sky)
    inside = 0
    for t, o in zip(tunnel, open_sky, strict=True):
        assert (t.time_s, t.name) == (o.time_s, o.name)
        if t.name == "GNSS_SPEED" and in_outage(t.time_s, sensors.gnss_outages):
            inside += 1
            assert t.signals["GNSS_FIX_QUALITY"] == 0 and t.signals["GNSS_SPEED"] == 0.0
            assert o.signals["GNSS_FIX_QUALITY"] == 3 and o.signals["GNSS_SPEED"] > 15.0
        else:
            assert t.data == o.data
    assert inside == 10 + 3
    outside = [g for g in of(tunnel, "GNSS_SPEED") if not in_outage(g.time_s, sensors.gnss_outages)]
    assert outside and all(g.signals["GNSS_FIX_QUALITY"] == 3 for g in outside)


# ---------------------------------------------------------------- quantisation
def test_quantise_rounds_to_the_nearest_multiple_under_a_ceiling() -> None:
    assert quantise(1.13, 0.25) == 1.25 and quantise(1.12, 0.25) == 1.0
    capped = quantise(149.9, 0.7, 150.0)
    assert capped <= 150.0 and capped == pytest.approx(214 * 0.7)
    with pytest.raises(ValueError, match="quantum"):
        quantise(1.0, 0.0)


def test_wheel_readings_are_multiples_of_the_quantum() -> None:
    quantum = 0.25
    sensors = HonestSensors(wheel_quantum_mps=quantum)
    script = DriverScript(initial_speed_mps=20.0, sensors=sensors)
    _, coarse = drive(script, 2.0)
    _, fine = drive(DriverScript(initial_speed_mps=20.0), 2.0)
    wheels = 0
    for c, f in zip(coarse, fine, strict=True):
        if not c.name.startswith("WHEEL_SPEEDS"):
            assert c.data == f.data  # quantising draws nothing
            continue
        for signal, value in c.signals.items():
            wheels += 1
            assert value / quantum == pytest.approx(round(value / quantum), abs=1e-6)
            assert abs(value - f.signals[signal]) <= quantum / 2 + ROUNDING
    assert wheels == 800
    assert len({s.signals["SPEED_FL"] for s in of(coarse, "WHEEL_SPEEDS_FRONT")}) < 10


# ---------------------------------------------------------------- driver scripts
GOOD_TOML = """
initial_speed_mps = 15.0

[sensors]
tyre_error = [0.01, 0.0, -0.01, 0]
tyre_spread = 0.005
driven_axle = "rear"
slip_per_knm = 0.05
gnss_latency_s = 0.2
gnss_outages = [[10.0, 12.5], [20, 21]]
wheel_quantum_mps = 0.1

[[event]]
time_s = 5.0
curvature_per_m = 0.01
curvature_ramp_s = 3.0

[[event]]
time_s = 15.0
curvature_per_m = 0
"""


def test_a_toml_script_with_sensors_and_curvature_loads_and_runs(tmp_path: Path) -> None:
    path = tmp_path / "drive.toml"
    path.write_text(GOOD_TOML, encoding="utf-8")
    script = load_script(path)
    s = script.sensors
    assert s.tyre_error == (0.01, 0.0, -0.01, 0.0)
    assert s.gnss_outages == ((10.0, 12.5), (20.0, 21.0))
    assert (s.driven_axle, s.slip_per_knm, s.gnss_latency_s) == ("rear", 0.05, 0.2)
    assert [(e.curvature_per_m, e.curvature_ramp_s) for e in script.events] == [
        (0.01, 3.0),
        (0, 0.0),
    ]
    ecu, sent = drive(script, 1.0)
    assert of(sent, "YAW_RATE") and ecu.tyre_error != s.tyre_error  # the spread was drawn


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ("[sensors]\nslip_per_knm = 0.5\n", "slip_per_knm"),
        ("[sensors]\ntyre_error = [0.01, 0.0]\n", "tyre_error"),
        ("[sensors]\ngnss_outages = [[3.0, 2.0]]\n", r"gnss_outages\[0\]"),
        ("[sensors]\ndriven_axle = 4\n", "driven_axle"),
        ("[sensors]\ntyre_eror = [0, 0, 0, 0]\n", "tyre_eror"),
        ("sensors = 3\n", "sensors: must be a table"),
        ("[[event]]\ntime_s = 1.0\ncurvature_per_m = 0.5\n", "curvature_per_m"),
        ("[[event]]\ntime_s = 1.0\ncurvature_ramp_s = 2.0\n", "curvature_ramp_s"),
    ],
)
def test_a_bad_toml_script_names_the_field(tmp_path: Path, table: str, field: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(table, encoding="utf-8")
    with pytest.raises(ValueError, match=f"^{path}: invalid driver script: .*{field}"):
        load_script(path)
