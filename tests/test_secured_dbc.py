"""The secured profile's DBC (dbc/rpic_can_secoc.dbc) says what goes on the bus: generated from
the classic DBC, every message CAN FD with the PDU, freshness and authenticator where the
secured frames have them, and the sync messages."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import cantools

from rpic_can.codec import Codec
from rpic_can.keys import KeySlots
from rpic_can.secoc import SecuredLayout, SecurityConfig
from rpic_can.secure_bus import SecureLink, sync_id

ROOT = Path(__file__).resolve().parents[1]
SECURED_DBC = ROOT / "dbc" / "rpic_can_secoc.dbc"


def generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location("secured_dbc", ROOT / "tools" / "secured_dbc.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_committed_secured_dbc_is_what_the_generator_makes() -> None:
    layout = SecuredLayout.of(SecurityConfig(mode="secoc"))
    assert SECURED_DBC.read_text(encoding="utf-8") == generator().secured_dbc(layout), (
        "dbc/rpic_can_secoc.dbc is stale: run .venv/bin/python tools/secured_dbc.py"
    )


def test_every_secured_frame_decodes_by_the_secured_dbc_as_it_was_sent() -> None:
    codec = Codec()
    security = SecurityConfig(mode="secoc")
    layout = SecuredLayout.of(security)
    db = cantools.database.load_file(str(SECURED_DBC), database_format="dbc", strict=True)
    names = [spec.name for spec in codec.specs]
    link = SecureLink(security, codec, KeySlots(bytes(range(16))), receives=(), sends=names)
    for spec in codec.specs:
        message = db.get_message_by_frame_id(spec.frame_id)
        assert (message.name, message.is_fd, message.length) == (spec.name, True, layout.length)
        sync = db.get_message_by_frame_id(sync_id(spec.frame_id))
        assert (sync.name, sync.is_fd) == (f"{spec.name}_SYNC", True)
        low, high, _ = codec.signal_range(spec.name, spec.signals[0])
        signals = {name: codec.signal_range(spec.name, name)[0] for name in spec.signals}
        signals[spec.signals[0]] = (low + high) / 2
        pdu = codec.encode(spec.name, signals, 5)
        frame = link.secure(spec.frame_id, pdu)
        decoded = message.decode(frame, decode_choices=False)
        for name, value in codec.decode(spec.frame_id, pdu).signals.items():
            assert decoded[name] == value, (spec.name, name)
        assert decoded["SECOC_FRESHNESS"] == int.from_bytes(frame[8:10], "big")
        assert decoded["SECOC_AUTHENTICATOR"] == int.from_bytes(frame[10:14], "big")
        assert len(frame) == message.length
    for frame_id, data in link.syncs_due(0.0):
        fields = db.get_message_by_frame_id(frame_id).decode(data)
        assert fields["SYNC_FRESHNESS"] == int.from_bytes(data[:8], "big")
        assert fields["SECOC_FRESHNESS"] == fields["SYNC_FRESHNESS"] % 2**16
