"""Shared fixtures: the shipped configuration, the second vehicle's, and a frame builder.

Frames in the tests are built with cantools' own encoder plus the profile's checksum,
an oracle independent of the codec's compiled bit fields.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cantools
import pytest

from firmware_py.codec import FrameCodec
from firmware_py.config import Config, default_config_path, load_config
from firmware_py.integrity import get_profile
from tools.vm.pytest_plugin import (  # noqa: F401 (pytest hooks: the in-guest real-SocketCAN suite)
    pytest_collection_finish,
    pytest_terminal_summary,
    pytest_unconfigure,
)

ROOT = Path(__file__).resolve().parent.parent
FILES = Path(__file__).resolve().parent / "files"
SHIPPED_TOML = default_config_path()
OTHER_TOML = FILES / "other_vehicle.toml"


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """`torquecomp ARGS...` in a subprocess from the repository root, output captured."""
    return subprocess.run(
        [sys.executable, "-m", "firmware_py.cli", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=timeout,
    )


@pytest.fixture(scope="session")
def shipped_config() -> Config:
    return load_config(SHIPPED_TOML)


@pytest.fixture(scope="session")
def other_config() -> Config:
    return load_config(OTHER_TOML)


def unwatched(config: Config) -> Config:
    """`config` with the input monitor off (`contract.monitor_inputs`): for tests of the per-frame
    rules that feed frames at times no sender would (all at once, random counters)."""
    return dataclasses.replace(config, contract=dataclasses.replace(config.contract, monitor_inputs=False))


def unwatched_codec(config: Config) -> FrameCodec:
    """A codec of `config` with the input monitor off (see `unwatched`)."""
    return FrameCodec.from_contract(unwatched(config).contract, config.vehicle)


@pytest.fixture
def codec(shipped_config: Config) -> FrameCodec:
    return FrameCodec.from_contract(shipped_config.contract, shipped_config.vehicle)


@pytest.fixture
def other_codec(other_config: Config) -> FrameCodec:
    return FrameCodec.from_contract(other_config.contract, other_config.vehicle)


def make_frame_builder(config: Config) -> Callable[..., tuple[int, bytes]]:
    """A function (message name, physical values, counter) -> (codec key, payload) using cantools."""
    db = cantools.database.load_file(str(config.contract.dbc), strict=True)
    profile = get_profile(config.contract.profile)
    counter_name = config.contract.counter_signal
    checksum_name = config.contract.checksum_signal

    def build(
        name: str, values: dict[str, Any], counter: int = 0, corrupt: bool = False
    ) -> tuple[int, bytes]:
        message = db.get_message_by_name(name)
        full = {s.name: 0 for s in message.signals}
        full.update(values)
        full[counter_name] = counter
        full[checksum_name] = 0
        data = bytearray(message.encode(full, scaling=True, strict=False))
        if profile.checks_checksum:
            cs = message.get_signal_by_name(checksum_name)
            mask = bytearray(
                message.encode({s.name: 0 for s in message.signals} | {checksum_name: (1 << cs.length) - 1})
            )
            keep = bytes(~b & 0xFF for b in mask)
            value = profile.checksum(message.frame_id, message.is_extended_frame, data, keep)
            if corrupt:
                value ^= 1
            full[checksum_name] = value
            data = bytearray(message.encode(full, scaling=True, strict=False))
        key = message.frame_id | (0x8000_0000 if message.is_extended_frame else 0)
        return key, bytes(data)

    build.db = db  # type: ignore[attr-defined]
    return build


@pytest.fixture(scope="session")
def build_frame(shipped_config: Config) -> Callable[..., tuple[int, bytes]]:
    return make_frame_builder(shipped_config)


@pytest.fixture(scope="session")
def build_other_frame(other_config: Config) -> Callable[..., tuple[int, bytes]]:
    return make_frame_builder(other_config)


def spy_block_sizes(monkeypatch: pytest.MonkeyPatch, chunk_bytes: int) -> list[int]:
    """Read candump logs in chunks of `chunk_bytes`; the list fills with each parsed block's size."""
    from firmware_py import logs

    monkeypatch.setattr(logs, "CHUNK_BYTES", chunk_bytes)
    sizes: list[int] = []
    real = logs.parse_block

    def spy(block: bytes, counts: Any, channels: Any = None) -> list[tuple[float, int, bytes]]:
        sizes.append(len(block))
        return real(block, counts, channels)

    monkeypatch.setattr(logs, "parse_block", spy)
    return sizes
