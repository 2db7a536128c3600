"""The key material of authenticated frames (:mod:`rpic_can.secoc`): never in the TOML.

A **key file** holds one AES-128 master key, or two during a rotation: one hex line each (32 hex
digits), the current key first, then the previous one; ``#`` starts a comment. It must be a
regular file that neither its group nor others may read or write (mode ``0600`` or ``0400``):
any other is refused with the reason, before a byte of it is used.

Under systemd the unit passes it with ``LoadCredential=rpic-can.key:/etc/rpic-can/secoc.key``:
systemd copies it to ``$CREDENTIALS_DIRECTORY/rpic-can.key``, readable by the service only, and
:func:`key_file_path` finds it there (``security.key_file`` names another path for tests and
tools).

**Per-message keys** are derived from the master key (NIST SP 800-108 in counter mode with
AES-CMAC as the PRF; label ``rpic-can secoc``, context the message name), so the ECU that sends
one message can be given that message's key alone (:func:`derive_key`; ``rpic-can keygen
--derive MESSAGE``). During a rotation frames signed with either slot's key verify; a sender
signs with the current one.

``rpic-can keygen PATH`` writes a new key file (``0600``, created exclusively); ``--rotate`` puts
a new current key in front of the file's current one.
"""

from __future__ import annotations

import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from rpic_can.secoc import aes_cmac

__all__ = [
    "CREDENTIAL_NAME",
    "KeyFileError",
    "KeySlots",
    "derive_key",
    "key_check_value",
    "key_file_path",
    "load_key_file",
    "write_key_file",
]

CREDENTIAL_NAME = "rpic-can.key"
"""The credential's name in ``LoadCredential=`` and in ``$CREDENTIALS_DIRECTORY``."""

KDF_LABEL = b"rpic-can secoc"


class KeyFileError(ValueError):
    """A key file that cannot be used; the message names the path and the reason."""


@dataclass(frozen=True)
class KeySlots:
    """A master key and, during a rotation, the previous one."""

    current: bytes
    previous: bytes | None = None

    @property
    def all(self) -> tuple[bytes, ...]:
        """The keys frames may be signed with, current first."""
        return (self.current,) if self.previous is None else (self.current, self.previous)

    def derived(self, message: str) -> tuple[bytes, ...]:
        """:attr:`all`, each derived for ``message`` (:func:`derive_key`)."""
        return tuple(derive_key(k, message) for k in self.all)

    def __repr__(self) -> str:  # never the key itself, not even in a traceback
        slots = 1 if self.previous is None else 2
        return (
            f"KeySlots({slots} slot{'s' if slots > 1 else ''}, kcv {key_check_value(self.current)})"
        )


def derive_key(master: bytes, message: str) -> bytes:
    """The 128-bit key of ``message`` (NIST SP 800-108 counter mode, AES-CMAC PRF):
    ``CMAC(master, [1]₈ || label || 0x00 || message || [128]₁₆)``."""
    context = message.encode("utf-8")
    block = b"\x01" + KDF_LABEL + b"\x00" + context + (128).to_bytes(2, "big")
    return aes_cmac(master, block)


def key_check_value(key: bytes) -> str:
    """A key's check value: the first 3 bytes of its CMAC over an empty message, hex. It tells
    two copies of a key apart from two different keys, and says nothing of the key."""
    return aes_cmac(key, b"")[:3].hex()


def key_file_path(configured: Path | None) -> Path:
    """Where the key file is: ``configured`` when set, else the systemd credential.

    Raises:
        KeyFileError: neither is given (no ``security.key_file``, no
            ``$CREDENTIALS_DIRECTORY``).
    """
    if configured is not None:
        return configured
    directory = os.environ.get("CREDENTIALS_DIRECTORY")
    if not directory:
        raise KeyFileError(
            "mode 'secoc' needs a key: set security.key_file, or run under systemd "
            f"with LoadCredential={CREDENTIAL_NAME}:/path/to/key (see docs/security.md)"
        )
    return Path(directory) / CREDENTIAL_NAME


def load_key_file(path: Path) -> KeySlots:
    """The key slots in ``path`` (the module docstring gives the format and the rules).

    Raises:
        KeyFileError: naming the path: missing, not a regular file, readable or writable by
            group or others, or not one or two lines of 32 hex digits.
    """
    try:
        info = path.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: no such key file") from None
    except OSError as error:
        raise KeyFileError(f"{path}: cannot be read ({error.strerror or error})") from None
    if not stat.S_ISREG(info.st_mode):
        raise KeyFileError(f"{path}: not a regular file")
    loose = stat.S_IMODE(info.st_mode) & 0o077
    if loose:
        raise KeyFileError(
            f"{path}: mode {stat.S_IMODE(info.st_mode):04o} lets group or others at the key; "
            f"chmod 600 it (a key anyone may read authenticates nothing)"
        )
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as error:
        raise KeyFileError(f"{path}: cannot be read as text ({error})") from None
    keys: list[bytes] = []
    for number, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        try:
            key = bytes.fromhex(content)
        except ValueError:
            raise KeyFileError(f"{path} line {number}: not hex digits") from None
        if len(key) != 16:
            raise KeyFileError(
                f"{path} line {number}: {len(key)} bytes, expected 16 (32 hex digits, AES-128)"
            )
        keys.append(key)
    if not 1 <= len(keys) <= 2:
        raise KeyFileError(
            f"{path}: {len(keys)} keys; expected the current key, and during a rotation the "
            "previous one on a second line"
        )
    if len(keys) == 2 and keys[0] == keys[1]:
        raise KeyFileError(f"{path}: the two slots hold the same key")
    return KeySlots(keys[0], keys[1] if len(keys) == 2 else None)


def write_key_file(path: Path, *, rotate: bool = False, key: bytes | None = None) -> KeySlots:
    """Write a new key file at ``path`` (mode 0600). ``rotate``: the file exists, its current
    key becomes the previous slot and a new one the current (its previous slot is dropped).

    Raises:
        KeyFileError: ``path`` exists (without ``rotate``), or does not (with it), or the
            existing file is not usable.
    """
    new = secrets.token_bytes(16) if key is None else key
    if len(new) != 16:
        raise KeyFileError(f"key: expected 16 bytes, got {len(new)}")
    if rotate:
        slots = KeySlots(new, load_key_file(path).current)
        temporary = path.with_name(path.name + ".tmp")
        temporary.unlink(missing_ok=True)  # left by a rotation that was interrupted
        _write_new(temporary, slots)
        os.replace(temporary, path)
        return slots
    slots = KeySlots(new)
    _write_new(path, slots)
    return slots


def _write_new(path: Path, slots: KeySlots) -> None:
    lines = [f"{slots.current.hex()}  # current, kcv {key_check_value(slots.current)}"]
    if slots.previous is not None:
        lines.append(f"{slots.previous.hex()}  # previous, kcv {key_check_value(slots.previous)}")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path}: exists; not overwritten (use --rotate)") from None
    except OSError as error:
        raise KeyFileError(f"{path}: cannot be created ({error.strerror or error})") from None
    with os.fdopen(fd, "w", encoding="ascii") as handle:
        handle.write("\n".join(lines) + "\n")
        handle.flush()
        os.fsync(handle.fileno())
