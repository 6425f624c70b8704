"""Saving and restoring the learned state (Ĉ and the law's state), safe against a kill at any moment.

File format, version 1, little-endian:

    magic    4 bytes  b"TQCS"
    version  u16      1
    name_len u8       length of the law's name
    name     bytes    the law's name, ASCII
    count    u16      number of state values
    values   f64 * count   the law's `export_state()` (Ĉ first)
    crc32    u32      zlib.crc32 of every byte above

`save_state` writes a temporary file in the same directory, fsyncs it, renames it
over the old file (atomic on POSIX) and fsyncs the directory: a reader sees either
the old complete file or the new complete file, never a mix (a symlink in the file's
place is replaced, never written through). `load_state` returns
None with a reason for a missing, truncated, corrupt, foreign or implausible file,
or one that is not a regular file (a FIFO or device is not read);
the caller then starts from the configured initial value and logs the reason.
`remove_stale_temporaries` clears what killed saves left, at the daemon's start.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

MAGIC = b"TQCS"
VERSION = 1
_HEADER = struct.Struct("<4sHB")
_COUNT = struct.Struct("<H")
_CRC = struct.Struct("<I")
MAX_VALUES = 256
#: The largest file `encode_state` writes (255-byte name, MAX_VALUES values), bytes.
MAX_FILE_SIZE = _HEADER.size + 255 + _COUNT.size + 8 * MAX_VALUES + _CRC.size
#: Name of the temporary file a save writes beside the state file `{}`, before the process ID.
_TMP_PREFIX = ".{}.tmp"


@dataclass(frozen=True, slots=True)
class SavedState:
    """A state read back from disk: the law it belongs to and its exported values (Ĉ first)."""

    law: str
    values: tuple[float, ...]


def encode_state(law: str, values: Sequence[float]) -> bytes:
    """The file's bytes for `law` and its state `values`."""
    name = law.encode("ascii")
    if not 0 < len(name) < 256 or not 0 < len(values) <= MAX_VALUES:
        raise ValueError("law name must be 1-255 ASCII bytes and 1-256 values")
    body = _HEADER.pack(MAGIC, VERSION, len(name)) + name + _COUNT.pack(len(values))
    body += struct.pack(f"<{len(values)}d", *values)
    return body + _CRC.pack(zlib.crc32(body))


def decode_state(blob: bytes) -> SavedState:
    """Parse file bytes; ValueError with the reason if they are not a complete, intact state."""
    if len(blob) < _HEADER.size + _COUNT.size + _CRC.size:
        raise ValueError(f"truncated ({len(blob)} bytes)")
    body, (crc,) = blob[: -_CRC.size], _CRC.unpack(blob[-_CRC.size :])
    if zlib.crc32(body) != crc:
        raise ValueError("checksum mismatch (corrupt or truncated)")
    magic, version, name_len = _HEADER.unpack_from(body)
    if magic != MAGIC:
        raise ValueError("not a torquecomp state file")
    if version != VERSION:
        raise ValueError(f"version {version}, expected {VERSION}")
    offset = _HEADER.size
    name = body[offset : offset + name_len]
    offset += name_len
    (count,) = _COUNT.unpack_from(body, offset)
    offset += _COUNT.size
    if len(body) != offset + 8 * count or count == 0:
        raise ValueError("length does not match the value count")
    values = struct.unpack_from(f"<{count}d", body, offset)
    if not all(math.isfinite(v) for v in values):
        raise ValueError("non-finite value")
    return SavedState(name.decode("ascii", errors="replace"), tuple(values))


def save_state(path: Path, law: str, values: Sequence[float]) -> None:
    """Write the state atomically (temporary file, fsync, rename, fsync of the directory)."""
    write_atomically(path, encode_state(law, values))


def write_atomically(path: Path, blob: bytes, mode: int = 0o600) -> None:
    """Write `blob` to `path` so that a reader, and a kill at any moment, sees the old file or the new
    one, never part of one: a temporary file beside it (`.NAME.tmpPID`, created with `mode`, never
    through a symlink), fsync, rename over `path`, fsync of the directory. OSError as raised; the
    temporary file is removed then."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{_TMP_PREFIX.format(path.name)}{os.getpid()}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, mode)
        try:
            view = memoryview(blob)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def load_state(path: Path, law: str, c_min: float, c_max: float) -> tuple[SavedState | None, str]:
    """Read the state saved for `law`; (None, reason) when it is missing or unusable.

    Ĉ (the first value) must lie in [c_min, c_max]; a state saved by another law is refused.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO must not block the start
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return None, f"{path}: not a regular file"
            blob = os.read(fd, MAX_FILE_SIZE + 1)
        finally:
            os.close(fd)
    except FileNotFoundError:
        return None, f"{path}: no saved state"
    except OSError as exc:
        return None, f"{path}: unreadable ({exc.strerror})"
    if len(blob) > MAX_FILE_SIZE:
        return None, f"{path}: unusable saved state: longer than {MAX_FILE_SIZE} bytes"
    try:
        state = decode_state(blob)
    except ValueError as exc:
        return None, f"{path}: unusable saved state: {exc}"
    why = refusal(state, law, c_min, c_max)
    if why:
        return None, f"{path}: {why}"
    return state, ""


def refusal(state: SavedState, law: str, c_min: float, c_max: float) -> str:
    """Why a decoded state cannot start `law` with Ĉ bounds [c_min, c_max] ("" if it can): saved
    by another law, or its Ĉ outside the bounds."""
    if state.law != law:
        return f"saved by law {state.law!r}, running {law!r}"
    if not c_min <= state.values[0] <= c_max:
        return f"saved C^ {state.values[0]!r} outside [{c_min}, {c_max}]"
    return ""


def remove_stale_temporaries(path: Path) -> None:
    """Remove the temporary files that killed saves of the state file at `path` left behind.

    For the daemon's start, before its first save: one daemon per state file (the state file is
    not locked; see docs/deployment.md).
    """
    prefix = _TMP_PREFIX.format(path.name)
    with contextlib.suppress(OSError):
        for stale in path.parent.iterdir():
            if stale.name.startswith(prefix):
                with contextlib.suppress(OSError):
                    stale.unlink()
