"""The secured profile end to end on a virtual bus: the daemon, the simulated car, and a spoofer
with no key that impersonates all four wheels and the GNSS at three times their rate.

On the classic profile the spoofer takes the car over: its frames are well formed, their CRC
matches and their alive counter follows the genuine one, so the fused speed is its lie and the
car runs away from the set speed. On the secured profile (``security.mode = "secoc"``) every one
of its frames is dropped as ``mac`` and the car holds its set speed as without it. These run in
real time (about 12 s each) and are judged by the service's own records and the car's truth.
"""

from __future__ import annotations

import os
import threading
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

from rpic_can.codec import Codec
from rpic_can.config import ServiceConfig
from rpic_can.cruise import TickResult
from rpic_can.journal import TickEntry, read_journal
from rpic_can.keys import KeySlots, load_key_file, write_key_file
from rpic_can.replay import replay_journal
from rpic_can.safety import GateState
from rpic_can.sdnotify import Notifier
from rpic_can.secoc import SecuredLayout, SecurityConfig
from rpic_can.secure_bus import SecureLink, fd_message
from rpic_can.service import CruiseService
from sim.ecu import DriverEvent, DriverScript, VehicleEcu, realtime_in_background
from sim.spoofer import Spoofer

SET_SPEED = 15.0
SCRIPT = DriverScript(
    initial_speed_mps=SET_SPEED,
    events=(
        DriverEvent(0.3, driver_speed_mps=SET_SPEED),
        DriverEvent(1.0, engage=True, set_speed_mps=SET_SPEED),
    ),
)
DRIVE_S = 12.0
SPOOF_FROM_S = 4.0
LIE_MPS = -3.0  # the spoofer says the car is 3 m/s slower than it is ...
LIE_RAMP_S = 3.0  # ... after a ramp (a 3 m/s step of every sensor faults the estimator)


def run_beside_car(
    service: CruiseService, ecu: VehicleEcu, ecu_bus: can.BusABC, then: threading.Timer
) -> None:
    """Run ``service`` for DRIVE_S with the car beside it, the car started only once the loop
    ticks: started first, on a busy machine, the car pressed ENGAGE (at 1 s) while the daemon
    was still warming up, and the drive never engaged. ``then`` starts with the car."""
    ticking = threading.Event()
    inner = service.on_tick

    def on_tick(result: TickResult) -> None:
        ticking.set()
        if inner is not None:
            inner(result)

    service.on_tick = on_tick
    failure: list[BaseException] = []

    def run() -> None:
        try:
            service.run(DRIVE_S)
        except BaseException as error:  # re-raised in the test's thread
            failure.append(error)

    loop = threading.Thread(target=run, name="service", daemon=True)
    loop.start()
    try:
        assert ticking.wait(60.0), "the service's loop never ticked"
        with realtime_in_background(ecu, ecu_bus, DRIVE_S + 2.0):
            then.start()
            loop.join(DRIVE_S + 60.0)
    finally:
        then.cancel()
        service.stop()
        loop.join(10.0)
    assert not loop.is_alive(), "the service did not stop"
    if failure:
        raise failure[0]


def drive(tmp_path: Path, mode: str, copies: int = 3) -> dict[str, object]:
    """Drive SCRIPT with the spoofer (``copies`` frames behind each genuine one) switched on at
    SPOOF_FROM_S; return what happened."""
    channel = f"secured-{mode}-{os.getpid()}"
    key_path = tmp_path / "secoc.key"
    if not key_path.exists():
        write_key_file(key_path)
    journal = tmp_path / f"{mode}.jsonl"
    config = ServiceConfig.model_validate(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "security": {
                "mode": mode,
                "key_file": str(key_path),
                "state_path": str(tmp_path / "freshness.json"),
            },
            "journal": {"path": str(journal)},
        }
    )
    codec = Codec()
    layout = SecuredLayout.of(config.security) if mode == "secoc" else None
    ecu_link = (
        SecureLink(
            config.security,
            codec,
            load_key_file(key_path),
            receives=("TORQUE_REQUEST",),
            sends=VehicleEcu.OUTPUTS,
        )
        if mode == "secoc"
        else None
    )
    ecu = VehicleEcu(SCRIPT, link=ecu_link)
    truth: list[tuple[float, float, bool]] = []  # (car time s, true speed, engaged)
    states: list[GateState] = []

    def on_tick(result: object) -> None:
        states.append(result.state)  # type: ignore[attr-defined]
        truth.append((ecu.time_s, ecu.vehicle.speed_mps, states[-1] is GateState.ENGAGED))

    ecu_bus = can.Bus(interface="virtual", channel=channel)
    spoofers: list[tuple[Spoofer, can.Notifier]] = []

    def start_spoofing() -> None:
        # Its bus is opened now: opened at the start, it would first work off the backlog of
        # every frame sent before, in one burst.
        bus = can.Bus(interface="virtual", channel=channel)
        spoofer = Spoofer(bus, LIE_MPS, copies=copies, layout=layout, ramp_s=LIE_RAMP_S)
        spoofers.append((spoofer, can.Notifier(bus, [spoofer], timeout=0.05)))

    service = CruiseService(config, notifier=Notifier({}), on_tick=on_tick)
    try:
        run_beside_car(service, ecu, ecu_bus, threading.Timer(SPOOF_FROM_S, start_spoofing))
    finally:
        for spoofer, notifier in spoofers:
            notifier.stop()
            spoofer.bus.shutdown()
        ecu_bus.shutdown()
    assert spoofers, "the spoofer never started"
    return {
        "service": service,
        "truth": truth,
        "spoofed": spoofers[0][0].sent,
        "totals": dict(service.receiver.counters().totals),
        "rejected_requests": dict(ecu.rejected_requests),
        "journal": journal,
        "state_file": tmp_path / "freshness.json",
    }


def tail_errors(truth: list[tuple[float, float, bool]], after_s: float) -> np.ndarray:
    return np.array([v - SET_SPEED for t, v, engaged in truth if t >= after_s and engaged])


def test_without_authentication_the_spoofer_takes_the_car_over(tmp_path: Path) -> None:
    """The threat is real: on the classic profile the lie becomes the car's speed.

    One frame right behind each genuine one is enough: its counter is the genuine one's
    successor, so the receiver takes it, and the genuine frame after it is one repeated counter
    between good frames (never the three in a row that invalidate). At three times the rate
    the spoofer's bursts break the counters instead, and the car faults out of cruise (a denial
    of service, not a takeover: measured, not asserted here)."""
    run = drive(tmp_path, "none", copies=1)
    assert run["spoofed"] > 300 * (DRIVE_S - SPOOF_FROM_S) * 0.5  # it did send
    truth = run["truth"]
    assert isinstance(truth, list)
    errors = tail_errors(truth, SPOOF_FROM_S + LIE_RAMP_S + 3.0)
    # fooled into believing it is 3 m/s slow, the controller speeds the real car up
    assert errors.size > 100 and errors.mean() > 1.5, errors.mean()


def test_with_authentication_every_spoofed_frame_is_dropped_and_the_car_holds_its_speed(
    tmp_path: Path,
) -> None:
    run = drive(tmp_path, "secoc")
    spoofed = run["spoofed"]
    totals = run["totals"]
    assert isinstance(spoofed, int) and isinstance(totals, dict)
    assert spoofed > 3 * 300 * (DRIVE_S - SPOOF_FROM_S) * 0.5
    # every forged frame the daemon received was dropped, and as a forgery
    assert totals["mac"] >= 0.95 * spoofed, (totals, spoofed)
    assert totals["freshness"] == totals["lockout"] == totals["budget"] == 0, totals
    assert totals["length"] == 0 and totals["counter"] == 0 and totals["crc"] == 0, totals
    service = run["service"]
    assert isinstance(service, CruiseService)
    assert service.loop.counters.auth_dropped == totals["mac"]  # what telemetry is given
    truth = run["truth"]
    assert isinstance(truth, list)
    errors = tail_errors(truth, SPOOF_FROM_S)
    assert errors.size > 500 and np.abs(errors).max() < 0.5, (errors.min(), errors.max())
    assert truth[-1][2], "the service did not stay engaged"
    assert run["rejected_requests"] == {}  # the car took every genuine (secured) request
    # the journal holds PDUs and what was dropped: it replays exactly, without the key
    replay = replay_journal(read_journal(run["journal"]))  # type: ignore[arg-type]
    rows = replay.run()
    assert replay.summary.exact and replay.summary.first_difference is None
    assert len(rows) > 1000
    ticks = [e for e in read_journal(run["journal"]) if isinstance(e, TickEntry)]  # type: ignore[arg-type]
    assert sum(len(e.dropped) for e in ticks) == totals["mac"]
    # the status frame says so: AUTH_ALERT on every status frame once the spoof runs, never before
    first_drop = next(e.k for e in ticks if e.dropped)
    alerts = [(e.k, e.status.signals["AUTH_ALERT"]) for e in ticks if e.status is not None]
    assert all(a == 0 for k, a in alerts if k < first_drop)
    late = [a for k, a in alerts if k > first_drop + 50]
    assert late and all(a == 1 for a in late), late[:20]
    # the freshness state was kept for the next start: the daemon's send counters went on
    state_file = run["state_file"]
    assert isinstance(state_file, Path) and state_file.is_file()


def test_a_secured_daemon_refuses_a_key_file_others_can_read(tmp_path: Path) -> None:
    key_path = tmp_path / "secoc.key"
    write_key_file(key_path)
    key_path.chmod(0o644)
    config = ServiceConfig.model_validate(
        {
            "bus": {"interface": "virtual", "channel": f"refuse-{os.getpid()}"},
            "security": {"mode": "secoc", "key_file": str(key_path)},
        }
    )
    with pytest.raises(ValueError, match="lets group or others at the key"):
        CruiseService(config, notifier=Notifier({}))
    assert SecurityConfig().mode == "none"  # the classic profile stays the default


def test_the_simulated_powertrain_ignores_a_torque_request_it_cannot_authenticate() -> None:
    """A request in the daemon's name from a node without the key is dropped and counted; the
    genuine one (signed by the daemon's link) is applied."""
    security = SecurityConfig(mode="secoc")
    codec = Codec()
    slots = KeySlots(bytes(range(16)))
    daemon = SecureLink(security, codec, slots, receives=(), sends=("TORQUE_REQUEST",))
    ecu_link = SecureLink(security, codec, slots, receives=("TORQUE_REQUEST",), sends=())
    ecu = VehicleEcu(SCRIPT, link=ecu_link)
    torque_id = codec.spec("TORQUE_REQUEST").frame_id
    for sync_frame_id, data in daemon.syncs_due(0.0):
        ecu.on_frame(sync_frame_id, data, 0.0)
    pdu = codec.encode("TORQUE_REQUEST", {"TORQUE_REQUEST": 800.0, "REQUEST_ACTIVE": 1}, 0)
    forged = bytearray(daemon.secure(torque_id, pdu))
    forged[12] ^= 0xFF  # its authenticator, wrong: what a node without the key sends
    ecu.on_frame(torque_id, bytes(forged), 0.01)
    assert ecu.rejected_requests == {"mac": 1} and ecu._request[0] is False
    genuine = daemon.secure(torque_id, pdu)
    ecu.on_frame(torque_id, genuine, 0.02)
    assert ecu._request[:2] == (True, 800.0)
    ecu.on_frame(torque_id, genuine, 0.03)  # the same frame again: a replay
    assert ecu.rejected_requests == {"mac": 1, "freshness": 1}


@pytest.mark.parametrize("secured", [False, True])
def test_the_spoofer_answers_each_genuine_frame_with_well_formed_lies(secured: bool) -> None:
    """What ``sim attack --kind spoof`` sends: behind one genuine front-wheel frame, ``copies``
    frames with the next counters and the speeds moved; secured, on CAN FD with a freshness a
    few frames ahead of the genuine one and an authenticator that does not verify."""
    import argparse
    import time

    from sim.cmd_attack import _run_spoof

    codec = Codec()
    security = SecurityConfig(mode="secoc")
    slots = KeySlots(bytes(range(16)))
    front = codec.spec("WHEEL_SPEEDS_FRONT")
    sender = SecureLink(security, codec, slots, receives=(), sends=("WHEEL_SPEEDS_FRONT",))
    receiver = SecureLink(security, codec, slots, receives=("WHEEL_SPEEDS_FRONT",), sends=())
    for sync_frame_id, data in sender.syncs_due(0.0):
        assert receiver.receive(sync_frame_id, data, 0.0) is None
    channel = f"spoof-{time.monotonic_ns()}"
    with (
        can.Bus(interface="virtual", channel=channel) as genuine_bus,
        can.Bus(interface="virtual", channel=channel) as attacker_bus,
        can.Bus(interface="virtual", channel=channel) as listener,
    ):
        # A frame the attacker's socket queued before it started: old, so not answered.
        stale_pdu = codec.encode("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 20.0, "SPEED_FR": 20.5}, 2)
        stale = sender.secure(front.frame_id, stale_pdu) if secured else stale_pdu
        genuine_bus.send(
            can.Message(
                arbitration_id=front.frame_id, data=stale, is_fd=secured, is_extended_id=False
            )
        )
        assert listener.recv(1.0) is not None
        args = argparse.Namespace(
            offset=-3.0,
            copies=3,
            ramp_s=0.0,
            secured=secured,
            duration=1.0,
            torque_offset=0.0,
            targets=None,
        )
        stop = threading.Event()
        result: list[tuple[int, int]] = []
        attacker = threading.Thread(
            target=lambda: result.append(_run_spoof(args, attacker_bus, stop))
        )
        attacker.start()
        time.sleep(0.2)  # its notifier is listening
        pdu = codec.encode("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 20.0, "SPEED_FR": 20.5}, 7)
        data = sender.secure(front.frame_id, pdu) if secured else pdu
        genuine_bus.send(
            can.Message(
                arbitration_id=front.frame_id, data=data, is_fd=secured, is_extended_id=False
            )
        )
        got = [listener.recv(1.0) for _ in range(4)]
        stop.set()
        attacker.join(5.0)
    assert result == [(3, 0)]
    forged = [m for m in got if m is not None][1:]  # the first one heard is the genuine frame
    assert len(forged) == 3
    for k, msg in enumerate(forged):
        assert msg.is_fd is secured and len(msg.data) == (16 if secured else 8)
        frame = codec.decode(msg.arbitration_id, bytes(msg.data[:8]))
        assert frame.counter == 8 + k  # the genuine counter's successors: classic checks pass
        assert frame.signals["SPEED_FL"] == pytest.approx(17.0)
        assert frame.signals["SPEED_FR"] == pytest.approx(17.5)
        if secured:
            low = int.from_bytes(bytes(msg.data[8:10]), "big")
            assert low == (int.from_bytes(data[8:10], "big") + 100 + k) % 2**16  # fresh
    if secured:
        assert receiver.receive(front.frame_id, data, 0.1) == pdu
        for msg in forged:
            assert receiver.receive(front.frame_id, bytes(msg.data), 0.1) == "mac"


def test_the_spoofer_forges_the_powertrains_frames_and_the_daemons_requests() -> None:
    """``--targets POWERTRAIN_STATUS,TORQUE_REQUEST``: behind a genuine applied-torque frame a
    report moved by ``torque_offset_nm``; behind the daemon's inactive request an *active* one
    asking for the genuine torque plus the offset; its counts by message; a frame heard too long
    ago left unanswered; and the messages it cannot impersonate are refused by name."""
    import time

    codec = Codec()
    with (
        can.Bus(interface="virtual", channel=f"forge-{os.getpid()}") as attacker_bus,
        can.Bus(interface="virtual", channel=f"forge-{os.getpid()}") as listener,
    ):
        spoofer = Spoofer(
            attacker_bus,
            -3.0,
            copies=2,
            messages=("POWERTRAIN_STATUS", "TORQUE_REQUEST"),
            torque_offset_nm=1500.0,
        )
        applied = codec.encode_message("POWERTRAIN_STATUS", {"APPLIED_TORQUE": 200.0}, 3)
        request = codec.encode_message(
            "TORQUE_REQUEST", {"TORQUE_REQUEST": 0.0, "REQUEST_ACTIVE": 0}, 9
        )
        spoofer.on_message_received(applied)
        spoofer.on_message_received(request)
        got = [listener.recv(1.0) for _ in range(4)]
        # a frame heard 2 s ago is not answered (its answer would be stale), but counted
        old = codec.encode_message("POWERTRAIN_STATUS", {"APPLIED_TORQUE": 200.0}, 4)
        old.timestamp = time.time() - 2.0
        spoofer.on_message_received(old)
        assert spoofer.stale == 1 and listener.recv(0.2) is None
    assert spoofer.sent == 4 and spoofer.sent_by_message == {
        "POWERTRAIN_STATUS": 2,
        "TORQUE_REQUEST": 2,
    }
    frames = [codec.decode(m.arbitration_id, bytes(m.data)) for m in got if m is not None]
    assert [f.counter for f in frames] == [4, 5, 10, 11]  # the genuine counters' successors
    assert [f.signals["APPLIED_TORQUE"] for f in frames[:2]] == [1700.0, 1700.0]
    for forged in frames[2:]:
        assert forged.signals["TORQUE_REQUEST"] == 1500.0 and forged.signals["REQUEST_ACTIVE"]
    with (
        can.Bus(interface="virtual", channel="forge-refused") as bus,
        pytest.raises(ValueError, match=r"messages: expected some of .*\('RPIC_STATUS',\)"),
    ):
        Spoofer(bus, 0.0, messages=("RPIC_STATUS",))


def test_the_replay_tool_sends_its_recording_again_once_and_counts_it_by_message() -> None:
    """``sim attack --kind replay``: it records ``--record-s`` of the targets and their sync
    frames (CAN FD as CAN FD, byte for byte), ignores what its socket queued before it
    started and what comes after the recording, sends the recording again once, in the
    spacing it came in, and prints what it sent by message."""
    import argparse
    import contextlib
    import io
    import time

    from sim.cmd_attack import _run_replay

    codec = Codec()
    security = SecurityConfig(mode="secoc")
    names = ("WHEEL_SPEEDS_FRONT", "TORQUE_REQUEST")
    link = SecureLink(security, codec, KeySlots(bytes(16)), receives=(), sends=names)
    front = codec.spec("WHEEL_SPEEDS_FRONT").frame_id
    request = codec.spec("TORQUE_REQUEST").frame_id
    channel = f"replay-tool-{time.monotonic_ns()}"
    with (
        can.Bus(interface="virtual", channel=channel) as genuine_bus,
        can.Bus(interface="virtual", channel=channel) as attacker_bus,
        can.Bus(interface="virtual", channel=channel) as listener,
    ):

        def send(arbitration_id: int, pdu: bytes) -> bytes:
            data = link.secure(arbitration_id, pdu)
            genuine_bus.send(fd_message(arbitration_id, data))
            return data

        pdu = codec.encode("WHEEL_SPEEDS_FRONT", {"SPEED_FL": 9.0, "SPEED_FR": 9.0}, 0)
        before = send(front, pdu)  # queued before the attack starts: not part of the recording
        args = argparse.Namespace(record_s=1.5, targets=names)
        out = io.StringIO()
        result: list[tuple[int, int]] = []

        def attack() -> None:
            with contextlib.redirect_stdout(out):
                result.append(_run_replay(args, attacker_bus, threading.Event()))

        attacker = threading.Thread(target=attack)
        attacker.start()
        time.sleep(0.3)  # it has dropped its backlog and records
        recorded = [send(front, pdu), send(request, pdu)]
        for sync_frame_id, data in link.syncs_due(0.0):
            genuine_bus.send(fd_message(sync_frame_id, data))
            recorded.append(data)
        time.sleep(0.2)
        recorded.append(send(front, pdu))
        time.sleep(2.0)  # the recording (1.5 s from its start) has ended
        after = send(front, pdu)  # heard after the recording: not replayed
        attacker.join(10.0)
        heard: Counter[bytes] = Counter()
        fd = True
        while (msg := listener.recv(0.2)) is not None:
            heard[bytes(msg.data)] += 1
            fd = fd and msg.is_fd
    assert not attacker.is_alive() and result == [(5, 0)]
    # each recorded frame twice (sent, then again), byte for byte, on CAN FD; the others once
    assert heard == Counter({**dict.fromkeys(recorded, 2), before: 1, after: 1}) and fd
    line = out.getvalue()
    assert (
        "attack: replayed by message: WHEEL_SPEEDS_FRONT=2, TORQUE_REQUEST=1, "
        "sync WHEEL_SPEEDS_FRONT=1, sync TORQUE_REQUEST=1"
    ) in line, line


def test_the_bus_tools_refuse_a_bad_key_or_offset_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sim.cli import main as sim_main

    loose = tmp_path / "loose.key"
    write_key_file(loose)
    loose.chmod(0o644)
    vehicle = ["vehicle", "--interface", "virtual", "--channel", "k", "--duration", "0.05"]
    assert sim_main([*vehicle, "--secoc-key", str(loose)]) == 2
    assert sim_main([*vehicle, "--secoc-key", str(tmp_path / "none.key")]) == 2
    attack = ["attack", "--interface", "virtual", "--channel", "k", "--kind", "spoof"]
    assert sim_main([*attack, "--offset", "nan"]) == 2
    assert sim_main([*attack, "--torque-offset", "inf"]) == 2
    assert sim_main([*attack, "--targets", "GNSS_SPEED,RPIC_STATUS"]) == 2
    err = capsys.readouterr().err
    assert "--secoc-key:" in err and "lets group or others" in err and "no such key file" in err
    assert "--offset: expected a finite speed" in err and "Traceback" not in err
    assert "--torque-offset: expected a finite torque" in err
    assert "--targets: spoof impersonates" in err and "not RPIC_STATUS" in err
    with pytest.raises(SystemExit):
        sim_main([*attack, "--targets", "GNSS_SPEED,NOPE"])
    assert "expected comma-separated message names" in capsys.readouterr().err
    good = tmp_path / "good.key"
    write_key_file(good)
    assert sim_main([*vehicle, "--secoc-key", str(good)]) == 0
    assert "torque requests rejected: none" in capsys.readouterr().out


def test_run_moves_an_unusable_freshness_state_aside_and_waits_for_syncs(tmp_path: Path) -> None:
    key_path = tmp_path / "secoc.key"
    write_key_file(key_path)
    state = tmp_path / "freshness.json"
    state.write_text('{"version": 1, "received": {"0x7ff": 3}, "sent": {}}')  # an unknown id
    config = ServiceConfig.model_validate(
        {
            "bus": {"interface": "virtual", "channel": f"bad-state-{os.getpid()}"},
            "security": {"mode": "secoc", "key_file": str(key_path), "state_path": str(state)},
        }
    )
    service = CruiseService(config, notifier=Notifier({}))
    try:
        assert service.link is not None
        assert service.link.verifier.state() == {}  # starts like a new vehicle
        assert not state.exists() and (tmp_path / "freshness.json.bad").is_file()
    finally:
        service.bus.shutdown()
        service.telemetry.close()


def test_replayed_genuine_frames_are_dropped_as_freshness_and_the_car_holds(
    tmp_path: Path,
) -> None:
    """A man in the middle records the genuine secured wheel and GNSS frames and sends each again
    3 s later (``sim attack --kind delay --secured``): their authenticators verify, their
    freshness is old, so every one is dropped as ``freshness``; none counts toward a lockout,
    and the car holds its set speed."""
    import time

    from sim.cmd_attack import DelayLine

    channel = f"replay-{os.getpid()}"
    key_path = tmp_path / "secoc.key"
    write_key_file(key_path)
    config = ServiceConfig.model_validate(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "security": {"mode": "secoc", "key_file": str(key_path)},
        }
    )
    codec = Codec()
    ecu_link = SecureLink(
        config.security,
        codec,
        load_key_file(key_path),
        receives=("TORQUE_REQUEST",),
        sends=VehicleEcu.OUTPUTS,
    )
    ecu = VehicleEcu(SCRIPT, link=ecu_link)
    truth: list[tuple[float, float, bool]] = []

    def on_tick(result: object) -> None:
        engaged = result.state is GateState.ENGAGED  # type: ignore[attr-defined]
        truth.append((ecu.time_s, ecu.vehicle.speed_mps, engaged))

    lines = [
        DelayLine(codec.spec(name).frame_id, 3.0)
        for name in ("WHEEL_SPEEDS_FRONT", "WHEEL_SPEEDS_REAR", "GNSS_SPEED")
    ]
    replayed = [0]
    stop = threading.Event()
    buses: list[can.BusABC] = []

    def man_in_the_middle() -> None:
        # Its bus is opened now: opened at the start, it would replay the backlog in a burst.
        recorder = can.Bus(interface="virtual", channel=channel)
        buses.append(recorder)
        started = time.monotonic()
        while not stop.is_set():
            msg = recorder.recv(timeout=0.005)
            now = time.monotonic()
            if msg is not None and now - started < 6.0:  # records 2..6 s (from when it starts)
                for line in lines:
                    line.observe(msg, now)
            for line in lines:
                for frame in line.due(now):
                    recorder.send(frame)
                    replayed[0] += 1

    ecu_bus = can.Bus(interface="virtual", channel=channel)
    service = CruiseService(config, notifier=Notifier({}), on_tick=on_tick)
    mitm = threading.Timer(2.0, man_in_the_middle)
    try:
        run_beside_car(service, ecu, ecu_bus, mitm)
    finally:
        stop.set()
        mitm.join(5.0)
        for bus in buses:
            bus.shutdown()
        ecu_bus.shutdown()
    totals = service.receiver.counters().totals
    assert replayed[0] > 800, replayed[0]  # 4 s of two 100 Hz wheel messages and the GNSS
    assert totals["freshness"] == replayed[0], (totals, replayed[0])
    assert totals["mac"] == totals["lockout"] == totals["budget"] == 0, totals
    errors = tail_errors(truth, 2.0)
    assert errors.size > 500 and np.abs(errors).max() < 0.5, (errors.min(), errors.max())
    assert truth[-1][2], "the service did not stay engaged"
