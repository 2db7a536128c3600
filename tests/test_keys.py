"""Key files for authenticated frames (rpic_can.keys): format, permissions, rotation, lookup."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from rpic_can.keys import (
    CREDENTIAL_NAME,
    KeyFileError,
    KeySlots,
    key_check_value,
    key_file_path,
    load_key_file,
    write_key_file,
)

KEY = bytes(range(16))


def key_file(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    path = tmp_path / "secoc.key"
    path.write_text(text, encoding="ascii")
    path.chmod(mode)
    return path


def test_a_written_key_file_is_private_and_reads_back(tmp_path: Path) -> None:
    path = tmp_path / "secoc.key"
    written = write_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key_file(path) == written and written.previous is None
    with pytest.raises(KeyFileError, match="exists; not overwritten"):
        write_key_file(path)
    assert load_key_file(path) == written  # untouched


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o606])
def test_a_key_file_others_may_read_or_write_is_refused(tmp_path: Path, mode: int) -> None:
    path = key_file(tmp_path, KEY.hex(), mode)
    with pytest.raises(KeyFileError, match=f"mode {mode:04o} lets group or others"):
        load_key_file(path)


@pytest.mark.parametrize("mode", [0o600, 0o400])
def test_a_key_file_only_its_owner_may_read_is_taken(tmp_path: Path, mode: int) -> None:
    assert load_key_file(key_file(tmp_path, f"# the fleet key\n{KEY.hex()}\n", mode)).current == KEY


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "0 keys"),
        ("zz" * 16, "line 1: not hex digits"),
        ("00" * 15, "line 1: 15 bytes, expected 16"),
        ("\n".join(["00" * 16, "11" * 16, "22" * 16]), "3 keys"),
        ("\n".join(["00" * 16, "00" * 16]), "the same key"),
    ],
)
def test_a_key_file_that_is_not_one_or_two_keys_is_refused(
    tmp_path: Path, text: str, match: str
) -> None:
    with pytest.raises(KeyFileError, match=match):
        load_key_file(key_file(tmp_path, text))


def test_a_missing_key_file_or_a_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="no such key file"):
        load_key_file(tmp_path / "absent.key")
    with pytest.raises(KeyFileError, match="not a regular file"):
        load_key_file(tmp_path)


def test_rotation_puts_a_new_current_key_before_the_old_one(tmp_path: Path) -> None:
    path = tmp_path / "secoc.key"
    first = write_key_file(path)
    second = write_key_file(path, rotate=True)
    assert second.previous == first.current and second.current != first.current
    assert load_key_file(path) == second
    third = write_key_file(path, rotate=True)
    assert load_key_file(path) == KeySlots(third.current, second.current)  # the oldest is gone
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with pytest.raises(KeyFileError, match="no such key file"):
        write_key_file(tmp_path / "absent.key", rotate=True)


def test_the_key_is_found_as_the_systemd_credential(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    with pytest.raises(KeyFileError, match="LoadCredential=rpic-can.key"):
        key_file_path(None)
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    assert key_file_path(None) == tmp_path / CREDENTIAL_NAME
    assert key_file_path(tmp_path / "other.key") == tmp_path / "other.key"


def test_the_key_never_shows_in_a_repr_only_its_check_value() -> None:
    slots = KeySlots(KEY, bytes(16))
    text = repr(slots)
    assert KEY.hex() not in text and "2 slots" in text and key_check_value(KEY) in text
    assert len(key_check_value(KEY)) == 6 and key_check_value(KEY) != key_check_value(bytes(16))


def test_a_rotation_interrupted_before_its_rename_leaves_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "secoc.key"
    first = write_key_file(path)
    (tmp_path / "secoc.key.tmp").write_text("junk")  # what a crash mid-rotation leaves
    os.chmod(tmp_path / "secoc.key.tmp", 0o644)
    assert load_key_file(path) == first
    rotated = write_key_file(path, rotate=True)  # the leftover does not block the next one
    assert rotated.previous == first.current and not (tmp_path / "secoc.key.tmp").exists()


def test_keygen_makes_rotates_and_derives_without_ever_printing_a_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rpic_can import cli

    path = tmp_path / "fleet.key"
    assert cli.main(["keygen", str(path)]) == 0
    first = load_key_file(path)
    assert cli.main(["keygen", str(path)]) == 2  # never over an existing key
    assert load_key_file(path) == first
    assert cli.main(["keygen", str(path), "--rotate"]) == 0
    rotated = load_key_file(path)
    assert rotated.previous == first.current
    out = tmp_path / "front.key"
    assert cli.main(["keygen", str(path), "--derive", "WHEEL_SPEEDS_FRONT", "--out", str(out)]) == 0
    assert load_key_file(out).current == rotated.derived("WHEEL_SPEEDS_FRONT")[0]
    assert cli.main(["keygen", str(path), "--derive", "WHEEL_SPEED", "--out", str(out)]) == 2
    assert cli.main(["keygen", str(path), "--derive", "GNSS_SPEED"]) == 2
    assert cli.main(["keygen", str(tmp_path / "other.key"), "--out", str(out)]) == 2
    assert not (tmp_path / "other.key").exists()
    printed = capsys.readouterr()
    text = printed.out + printed.err
    for key in (first.current, rotated.current, load_key_file(out).current):
        assert key.hex() not in text
    assert key_check_value(rotated.current) in text
    assert "not a message of the DBC" in printed.err and "needs --out" in printed.err
    assert "--out is for --derive" in printed.err
    assert "Traceback" not in text


def test_check_config_checks_the_key_without_printing_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rpic_can import cli

    key = tmp_path / "secoc.key"
    slots = write_key_file(key)
    config = tmp_path / "rpic-can.toml"
    config.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "x"\n\n'
        f'[security]\nmode = "secoc"\nkey_file = "{key}"\n'
    )
    assert cli.main(["check-config", str(config)]) == 0
    out = capsys.readouterr().out
    assert f"key kcv {key_check_value(slots.current)}" in out and slots.current.hex() not in out
    key.chmod(0o644)
    assert cli.main(["check-config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "run would not start" in err and "lets group or others at the key" in err
    key.unlink()
    assert cli.main(["check-config", str(config)]) == 2
    assert "no such key file" in capsys.readouterr().err


def test_check_config_leaves_an_unusable_freshness_state_where_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """check-config warns about a bad state file; only run moves it aside."""
    from rpic_can import cli

    key = tmp_path / "secoc.key"
    write_key_file(key)
    state = tmp_path / "freshness.json"
    state.write_text('{"version": 99}')
    config = tmp_path / "rpic-can.toml"
    config.write_text(
        f'[bus]\ninterface = "virtual"\nchannel = "x"\n\n[security]\nmode = "secoc"\n'
        f'key_file = "{key}"\nstate_path = "{state}"\n'
    )
    assert cli.main(["check-config", str(config)]) == 0
    err = capsys.readouterr().err
    assert "security.state_path: version: expected 1, got 99" in err and "move it aside" in err
    assert state.read_text() == '{"version": 99}' and not (tmp_path / "freshness.json.bad").exists()
