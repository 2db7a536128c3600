"""Authenticated frames (rpic_can.secoc): the CMAC, the layout, freshness, the receive rules."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from rpic_can.keys import KeySlots, derive_key
from rpic_can.secoc import (
    FreshnessCounter,
    SecuredLayout,
    SecurityConfig,
    Signer,
    Verifier,
    aes_cmac,
    authenticator,
    reconstruct,
    secure,
    secure_sync,
    sync_data_id,
)

RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710"
)
WHEELS_ID, WHEELS_DATA_ID = 0x0A0, 0x21
KEY = bytes(range(16))
OTHER_KEY = bytes(range(16, 32))


@pytest.mark.parametrize(
    ("length", "tag"),
    [
        (0, "bb1d6929e95937287fa37d129b756746"),
        (16, "070a16b46b4d4144f79bdd9dd04a287c"),
        (40, "dfa66747de9ae63030ca32611497c827"),
        (64, "51f0bebf7e3b9d92fc49741779363cfe"),
    ],
)
def test_aes_cmac_gives_rfc_4493s_answers(length: int, tag: str) -> None:
    assert aes_cmac(RFC_KEY, RFC_MESSAGE[:length]).hex() == tag


def test_a_key_that_is_not_aes_128_is_refused() -> None:
    with pytest.raises(ValueError, match="key: expected 16 bytes"):
        aes_cmac(b"short", b"")


def test_the_authenticator_is_the_cmacs_leading_bytes_over_id_pdu_and_full_freshness() -> None:
    pdu = bytes(range(8))
    full = aes_cmac(KEY, (0x21).to_bytes(2, "big") + pdu + (70_000).to_bytes(8, "big"))
    for bits in (24, 32, 48, 64):
        assert authenticator(KEY, 0x21, pdu, 70_000, bits) == full[: bits // 8]
    # every input is covered: another data id, payload bit or freshness value changes it
    base = authenticator(KEY, 0x21, pdu, 70_000, 32)
    assert authenticator(KEY, 0x22, pdu, 70_000, 32) != base
    assert authenticator(KEY, 0x21, bytes([1]) + pdu[1:], 70_000, 32) != base
    assert authenticator(KEY, 0x21, pdu, 70_001, 32) != base
    assert authenticator(KEY, 0x21, pdu, 70_000 + 2**16, 32) != base  # not only the low bits


@pytest.mark.parametrize(
    ("mac_bits", "fv_bits", "used", "length"),
    [(32, 16, 14, 16), (24, 8, 12, 12), (64, 32, 20, 20), (64, 24, 19, 20), (48, 16, 16, 16)],
)
def test_a_secured_frame_is_padded_to_a_can_fd_length(
    mac_bits: int, fv_bits: int, used: int, length: int
) -> None:
    layout = SecuredLayout(mac_bits, fv_bits)
    assert (layout.used, layout.length) == (used, length)
    frame = secure(KEY, 0x21, bytes(8), 5, layout)
    assert len(frame) == length and frame[used:] == bytes(length - used)


def test_freshness_is_reconstructed_as_the_next_value_with_those_low_bits() -> None:
    assert reconstruct(0x1234, 0x35, 8) == 0x1235
    assert reconstruct(0x1234, 0x34, 8) == 0x1334  # the same low bits: one wrap on
    assert reconstruct(0x12FF, 0x00, 8) == 0x1300  # across the wrap
    assert reconstruct(0x1FFFF, 0xFFFF, 16) == 0x2FFFF
    assert reconstruct(0, 0, 16) == 2**16
    with pytest.raises(ValueError, match="does not fit in 8 bits"):
        reconstruct(5, 256, 8)


def make(
    config: SecurityConfig | None = None,
    keys: tuple[bytes, ...] = (KEY,),
    rate_hz: float | None = None,
) -> Verifier:
    return Verifier(
        config or SecurityConfig(mode="secoc"),
        {WHEELS_ID: keys},
        {WHEELS_ID: 0x21},
        None if rate_hz is None else {WHEELS_ID: rate_hz},
    )


def frame(fv: int, layout: SecuredLayout, key: bytes = KEY, pdu: bytes = bytes(8)) -> bytes:
    return secure(key, WHEELS_DATA_ID, pdu, fv, layout)


def synced(verifier: Verifier, fv: int, key: bytes = KEY) -> None:
    verdict = verifier.verify_sync(
        WHEELS_ID, secure_sync(key, WHEELS_DATA_ID, fv, verifier.layout), 0.0
    )
    assert verdict.ok, verdict


def test_a_receiver_waits_for_a_sync_then_accepts_each_newer_frame() -> None:
    v = make()
    first = v.verify(WHEELS_ID, frame(1, v.layout), 0.0)
    assert first.reason == "freshness" and "waiting for a sync" in first.detail
    synced(v, 1000)
    for fv in range(1001, 1200):
        pdu = fv.to_bytes(8, "little")
        verdict = v.verify(WHEELS_ID, frame(fv, v.layout, pdu=pdu), 0.01 * fv)
        assert verdict.ok and verdict.pdu == pdu and verdict.freshness == fv
    assert v.last_accepted(WHEELS_ID) == 1199
    assert v.counts(WHEELS_ID) == {"freshness": 1}


def test_frames_lost_up_to_the_acceptance_window_are_skipped_beyond_it_refused() -> None:
    config = SecurityConfig(mode="secoc", acceptance_window=100)
    v = make(config)
    synced(v, 5000)
    assert v.verify(WHEELS_ID, frame(5100, v.layout), 0.0).ok  # exactly the window ahead
    refused = v.verify(WHEELS_ID, frame(5201, v.layout), 0.0)  # one beyond
    assert refused.reason == "freshness" and "acceptance window" in refused.detail
    synced(v, 5300)  # the sender's next sync brings the receiver there
    assert v.verify(WHEELS_ID, frame(5301, v.layout), 0.0).ok


def test_replayed_genuine_frames_are_dropped_as_freshness_not_as_forgeries() -> None:
    layout_config = SecurityConfig(mode="secoc", freshness_bits=8, acceptance_window=200)
    v = make(layout_config)
    synced(v, 100)
    recorded = [frame(fv, v.layout) for fv in range(101, 400)]  # across wraps of 8 bits
    for data in recorded:
        assert v.verify(WHEELS_ID, data, 0.0).ok
    replays = [v.verify(WHEELS_ID, data, 1.0) for data in recorded[-200:]]
    assert {r.reason for r in replays} == {"freshness"}
    assert all("genuine but old" in r.detail for r in replays)
    assert v.last_accepted(WHEELS_ID) == 399  # nothing moved the receiver back
    assert v.verify(WHEELS_ID, frame(400, v.layout), 2.0).ok


def test_a_frame_without_the_key_is_dropped_as_mac_and_repeated_failures_lock_the_id_out() -> None:
    config = SecurityConfig(mode="secoc", lockout_failures=5, lockout_s=2.0)
    v = make(config)
    synced(v, 10)
    for i in range(4):  # the genuine sender silent since its sync at 0 s
        forged = v.verify(WHEELS_ID, frame(11 + i, v.layout, key=OTHER_KEY), 1.0)
        assert forged.reason == "mac", forged
    locking = v.verify(WHEELS_ID, frame(20, v.layout, key=OTHER_KEY), 1.0)
    assert locking.reason == "mac" and "locked out" in locking.detail and v.lockouts(WHEELS_ID) == 1
    # while locked out even a genuine frame is not looked at: the guessing rate is bounded
    assert v.verify(WHEELS_ID, frame(11, v.layout), 2.5).reason == "lockout"
    # the lockout ends by itself; the genuine frame then verifies and clears the count
    assert v.verify(WHEELS_ID, frame(12, v.layout), 3.0).ok
    for i in range(4):
        assert v.verify(WHEELS_ID, frame(13 + i, v.layout, key=OTHER_KEY), 3.1).reason == "mac"
    assert v.verify(WHEELS_ID, frame(13, v.layout), 3.2).ok  # four failures, then a success
    assert v.lockouts(WHEELS_ID) == 1
    assert v.counts(WHEELS_ID) == {"mac": 9, "lockout": 1}


def test_a_spoofer_at_three_times_the_rate_loses_every_frame_and_the_sender_none() -> None:
    """The issue's spoof, on one id: 100 genuine frames/s, 300 forged ones between them, for
    10 s. Every forged frame is dropped as ``mac``, every genuine one accepted; the lockout never
    trips (each genuine frame clears the count) and the budget (8x the rate) is never short."""
    v = make(rate_hz=100.0)
    synced(v, 7)
    genuine_ok = forged = 0
    fv = 7
    for tick in range(1000):
        t = tick * 0.01
        fv += 1
        for k in range(3):  # the spoofer claims the next values, with the lie in its payload
            lie = frame(fv + k, v.layout, key=OTHER_KEY, pdu=b"\xff" * 8)
            verdict = v.verify(WHEELS_ID, lie, t + 0.002 * (k + 1))
            assert verdict.reason == "mac", verdict
            forged += 1
        assert v.verify(WHEELS_ID, frame(fv, v.layout), t + 0.009).ok
        genuine_ok += 1
    assert (genuine_ok, forged) == (1000, 3000)
    assert v.lockouts(WHEELS_ID) == 0
    assert v.counts(WHEELS_ID) == {"mac": 3000}


def test_a_flood_of_forgeries_is_verified_at_most_at_the_budgets_rate() -> None:
    """A guesser sending 50x the message's rate gets at most 8x of it verified: the rest is
    dropped unverified (as a flood would drown the bus anyway); alone on the id it is locked
    out as well."""
    config = SecurityConfig(mode="secoc", lockout_failures=10_000)
    v = make(config, rate_hz=100.0)
    synced(v, 7)
    seconds, rate = 2.0, 5000
    for i in range(int(seconds * rate)):
        v.verify(WHEELS_ID, frame(8 + i % 500, v.layout, key=OTHER_KEY), 0.1 + i / rate)
    verified = v.verified(WHEELS_ID) - 1  # the sync
    budget = config.verify_budget_factor * 100
    assert config.verify_budget_factor == 8.0  # the default
    assert budget * seconds <= verified <= budget * seconds + 0.1 * budget + 1
    assert v.counts(WHEELS_ID)["budget"] == seconds * rate - verified
    alone = make(SecurityConfig(mode="secoc"), rate_hz=100.0)
    synced(alone, 7)
    for i in range(20):  # the genuine sender silent since its sync at 0 s
        alone.verify(WHEELS_ID, frame(8 + i, v.layout, key=OTHER_KEY), 1.0 + i * 0.01)
    assert alone.lockouts(WHEELS_ID) == 1 and alone.counts(WHEELS_ID)["lockout"] == 4


def test_bursts_of_forgeries_never_lock_out_a_sender_that_is_heard() -> None:
    """A spoofer that answers late sends its frames in bursts (40 in a row here, between two
    genuine frames 0.1 s apart): while the genuine frames keep verifying the id is not locked
    out, which would drop them too and hand the spoofer a denial of service."""
    v = make(SecurityConfig(mode="secoc", lockout_failures=16), rate_hz=100.0)
    synced(v, 7)
    fv = 7
    for burst in range(20):
        t = 0.1 * burst
        fv += 1
        assert v.verify(WHEELS_ID, frame(fv, v.layout), t).ok
        for k in range(40):
            lie = frame(fv + 1 + k, v.layout, key=OTHER_KEY)
            assert v.verify(WHEELS_ID, lie, t + 0.001 * (k + 1)).reason == "mac"
    assert v.lockouts(WHEELS_ID) == 0 and v.counts(WHEELS_ID) == {"mac": 800}


def test_a_tampered_payload_padding_or_length_never_verifies() -> None:
    v = make()
    synced(v, 10)
    good = bytearray(frame(11, v.layout, pdu=bytes(range(8))))
    for index in range(v.layout.used):  # every bit that carries something is covered
        for bit in range(8):
            tampered = bytearray(good)
            tampered[index] ^= 1 << bit
            assert not v.verify(WHEELS_ID, bytes(tampered), 0.0).ok, (index, bit)
            v = make()
            synced(v, 10)
    padded = bytearray(good)
    padded[-1] = 1
    assert v.verify(WHEELS_ID, bytes(padded), 0.0).reason == "length"
    assert v.verify(WHEELS_ID, bytes(good[:14]), 0.0).reason == "length"
    assert v.verify(WHEELS_ID, bytes(good), 0.0).ok


def test_syncs_only_move_a_receiver_forward_and_the_restored_floor_holds_after_a_restart() -> None:
    v = make()
    synced(v, 50_000)
    assert v.verify(WHEELS_ID, frame(50_001, v.layout), 0.0).ok
    old_sync = secure_sync(KEY, WHEELS_DATA_ID, 40_000, v.layout)
    assert v.verify_sync(WHEELS_ID, old_sync, 0.0).reason == "freshness"
    forged_sync = secure_sync(OTHER_KEY, WHEELS_DATA_ID, 90_000, v.layout)
    assert v.verify_sync(WHEELS_ID, forged_sync, 0.0).reason == "mac"
    # a sync is not a data frame, nor the other way round (another data id)
    as_data = v.verify(WHEELS_ID, secure_sync(KEY, WHEELS_DATA_ID, 50_002, v.layout), 0.0)
    assert not as_data.ok
    assert sync_data_id(WHEELS_DATA_ID) != WHEELS_DATA_ID
    # a restarted receiver restores its floor: a sync recorded before it is a replay
    state = v.state()
    assert state == {"0x0a0": 50_001}
    restarted = make()
    restarted.restore(state)
    assert restarted.verify_sync(WHEELS_ID, old_sync, 0.0).reason == "freshness"
    assert restarted.verify(WHEELS_ID, frame(50_002, v.layout), 0.0).ok
    with pytest.raises(ValueError, match="not a secured id"):
        restarted.restore({"0x0a1": 5})
    with pytest.raises(ValueError, match="64-bit freshness value"):
        restarted.restore({"0x0a0": -1})


def test_during_a_rotation_either_slot_verifies_and_after_it_only_the_new_key() -> None:
    v = make(keys=(OTHER_KEY, KEY))  # current, previous
    synced(v, 10, key=KEY)
    assert v.verify(WHEELS_ID, frame(11, v.layout, key=KEY), 0.0).ok
    assert v.verify(WHEELS_ID, frame(12, v.layout, key=OTHER_KEY), 0.0).ok
    after = make(keys=(OTHER_KEY,))
    synced(after, 20, key=OTHER_KEY)
    assert after.verify(WHEELS_ID, frame(21, v.layout, key=KEY), 0.0).reason == "mac"


def test_a_senders_counter_never_reuses_a_value_across_restarts() -> None:
    counter = FreshnessCounter(saved=None, reserve=100)
    used = [counter.next() for _ in range(60)]
    assert used == list(range(1, 61)) and counter.save_due
    saved = counter.to_save
    counter.saved()
    assert not counter.save_due
    used += [counter.next() for _ in range(30)]  # sent, but not saved, before a power cut
    restarted = FreshnessCounter(saved=saved, reserve=100)
    assert restarted.next() > max(used)


def test_a_message_key_signs_that_message_only() -> None:
    master = KeySlots(KEY)
    wheels, gnss = master.derived("WHEEL_SPEEDS_FRONT")[0], master.derived("GNSS_SPEED")[0]
    assert wheels != gnss != KEY and derive_key(KEY, "WHEEL_SPEEDS_FRONT") == wheels
    v = make(keys=(wheels,))
    synced(v, 10, key=wheels)
    assert v.verify(WHEELS_ID, frame(11, v.layout, key=wheels), 0.0).ok
    assert v.verify(WHEELS_ID, frame(12, v.layout, key=gnss), 0.0).reason == "mac"


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"mac_bits": 20}, "multiple of 8"),
        ({"mac_bits": 16}, "greater than or equal to 24"),
        ({"freshness_bits": 40}, "less than or equal to 32"),
        ({"freshness_bits": 8, "acceptance_window": 256}, "below 2\\*\\*freshness_bits"),
        ({"lockout_s": 0}, "greater than 0"),
        ({"mode": "hmac"}, "'none' or 'secoc'"),
    ],
)
def test_security_settings_that_cannot_work_are_refused(
    settings: dict[str, object], match: str
) -> None:
    with pytest.raises(ValidationError, match=match):
        SecurityConfig.model_validate(settings)


def test_a_verifier_needs_a_key_for_every_secured_id() -> None:
    with pytest.raises(ValueError, match="no key for ids"):
        Verifier(SecurityConfig(mode="secoc"), {}, {WHEELS_ID: 0x21})
    with pytest.raises(ValueError, match="expected 1 or 2"):
        Verifier(SecurityConfig(mode="secoc"), {WHEELS_ID: (KEY, KEY, KEY)}, {WHEELS_ID: 0x21})


def test_a_signer_makes_the_same_frames_as_secure() -> None:
    layout = SecuredLayout(48, 24)
    signer = Signer(KEY, layout)
    for fv in (0, 1, 255, 256, 2**24 + 7, 2**63):
        pdu = fv.to_bytes(8, "little")
        assert signer.secure(0x21, pdu, fv) == secure(KEY, 0x21, pdu, fv, layout)
        assert signer.secure_sync(0x21, fv) == secure_sync(KEY, 0x21, fv, layout)
    with pytest.raises(ValueError, match="pdu: expected 8 bytes"):
        signer.secure(0x21, bytes(7), 1)
    with pytest.raises(ValueError, match="outside 0 .. 2\\*\\*64"):
        signer.secure(0x21, bytes(8), 2**64)
