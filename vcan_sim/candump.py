"""candump `-L` log lines, as can-utils writes them: ``(1700000000.012345) vcan0 100#0011223344556677``.

Timestamps are kept as integer microseconds so the 6-digit fraction is exact and a log is
deterministic; the run starts at a fixed epoch.
"""

from __future__ import annotations

from collections.abc import Callable

#: Absolute time of the run's t = 0 in the logs, s since 1970 (fixed so logs are reproducible).
DEFAULT_EPOCH_S = 1_700_000_000


def format_line(
    epoch_us: int, t_us: int, channel: str, can_id: int, data: bytes, extended: bool = False
) -> str:
    """One candump -L line (with its newline) for a frame at `t_us` µs after `epoch_us` µs."""
    us = epoch_us + t_us
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"({us // 1_000_000}.{us % 1_000_000:06d}) {channel} {ident}#{data.hex().upper()}\n"


def line_formatter(epoch_us: int, channel: str) -> Callable[[int, int, bytes], str]:
    """A fast `format_line` for standard-ID frames on one channel: f(t_us, can_id, data) -> line."""
    heads: dict[int, str] = {}

    def fmt(t_us: int, can_id: int, data: bytes) -> str:
        sec, us = divmod(epoch_us + t_us, 1_000_000)
        head = heads.get(can_id)
        if head is None:
            head = heads[can_id] = f" {channel} {can_id:03X}#"
        return f"({sec}.{us:06d}){head}{data.hex().upper()}\n"

    return fmt


def parse_line(line: str) -> tuple[int, str, int, bytes]:
    """(time µs since 1970, channel, id, payload) of one candump -L line; ValueError if malformed."""
    stamp, channel, frame = line.split()
    if not (stamp.startswith("(") and stamp.endswith(")")):
        raise ValueError(f"not a candump -L line: {line!r}")
    sec, _, frac = stamp[1:-1].partition(".")
    if len(frac) != 6:
        raise ValueError(f"timestamp needs a 6-digit fraction: {line!r}")
    ident, _, hexdata = frame.partition("#")
    return int(sec) * 1_000_000 + int(frac), channel, int(ident, 16), bytes.fromhex(hexdata)
