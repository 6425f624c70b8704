"""Logs from several buses: each message read on its own channel, copies from other buses left out."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from firmware_py.candump import ChannelFilter, parse_block
from firmware_py.cli import main
from firmware_py.config import load_config
from firmware_py.daemon import Daemon
from firmware_py.errors import ConfigError
from firmware_py.logs import LogStats, read_frames
from firmware_py.replay import run_replay
from tests.conftest import ROOT, SHIPPED_TOML

SAMPLE = ROOT / "dbc" / "samples" / "paper_faults.log"


def _two_buses(tmp_path: Path) -> Path:
    """The sample on can0, and after each frame a copy on can1 0.5 ms later with its payload's
    first byte changed: a gateway's copy of another bus, which read as this one's would be a
    second sender with other values."""
    lines = []
    for line in SAMPLE.read_text().splitlines():
        lines.append(line.replace(" vcan0 ", " can0 "))
        stamp, _, rest = line.partition(") vcan0 ")
        ident, sep, payload = rest.partition("#")
        if sep and len(payload) >= 2 and all(c in "0123456789ABCDEF" for c in payload):
            copy = f"{int(payload[:2], 16) ^ 0x5A:02X}{payload[2:]}"
            lines.append(f"({float(stamp[1:]) + 0.0005:.6f}) can1 {ident}#{copy}")
    path = tmp_path / "two_buses.log"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_filter_keeps_each_frame_of_its_channel() -> None:
    block = b"(1.0) can0 100#00\n(1.1) can1 100#01\n(1.2) can1 130#02\n(1.3) can2 7FF#03\n"
    stats = LogStats()
    frames = parse_block(block, stats, ChannelFilter("can0", {0x130: "can1"}))
    assert [(t, k, d) for t, k, d in frames] == [(1.0, 0x100, b"\x00"), (1.2, 0x130, b"\x02")]
    assert stats.other_channel == 2 and stats.lines == 4 and stats.malformed == 0
    stats = LogStats()  # only ABS_1 (0x130) bound to can1; the rest from any channel
    assert [k for _, k, _ in parse_block(block, stats, ChannelFilter("", {0x130: "can1"}))] == [
        0x100,
        0x100,
        0x130,
        0x7FF,
    ]
    assert stats.other_channel == 0
    assert ChannelFilter().wants(0x100, "anything")


def test_a_replay_of_one_channel_equals_the_single_bus_log(tmp_path: Path, shipped_config) -> None:
    log = _two_buses(tmp_path)
    alone = run_replay(shipped_config, SAMPLE).summary()
    mixed = run_replay(shipped_config, log).summary()
    # read as one bus, the copies count as this bus's frames: thousands rejected
    assert mixed["frames"] == 2 * alone["frames"]
    assert mixed["rejected"]["checksum"] > alone["rejected"]["checksum"] + 5000
    one = run_replay(shipped_config, log, channel="can0").summary()
    assert one["other_channel_frames"] == sum(1 for line in log.read_text().splitlines() if " can1 " in line)
    for key in ("frames", "steps", "c_hat_final", "rejected", "trust", "adapting_steps"):
        assert one[key] == alone[key], key


def test_a_message_read_on_its_own_channel(tmp_path: Path, shipped_config) -> None:
    """ABS_1 read from can1 only (its copies there are corrupt): every ABS_1 frame fails, the
    rest of can0 and can1 is read as usual."""
    log = _two_buses(tmp_path)
    text = SHIPPED_TOML.read_text().replace(
        'dbc = "torquecomp_p2.dbc"', f'dbc = "{ROOT / "dbc" / "torquecomp_p2.dbc"}"'
    )
    config_path = tmp_path / "abs_on_can1.toml"
    config_path.write_text(text + '\n[contract.messages.ABS_1]\nchannel = "can1"\n')
    config = load_config(config_path)
    summary = run_replay(config, log, channel="can0").summary()
    assert summary["inputs_never_seen"] == {
        q: "ABS_1" for q, ref in config.contract.inputs.items() if ref.message == "ABS_1"
    }
    assert summary["messages_never_seen"] == [] and summary["rejected"]["checksum"] > 0


def test_replay_and_decode_take_channel_on_the_command_line(tmp_path: Path, capsys) -> None:
    log = _two_buses(tmp_path)
    assert main(["replay", str(log), "--channel", "can0", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["other_channel_frames"] > 0
    assert main(["dbc", "decode", str(log), "--channel", "can1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["other_channel_frames"] > 0 and report["rejected"]["checksum"] > 0
    assert main(["dbc", "decode", str(log), "--channel", "can0", "--signals", "EngSpeed"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(":: ENG_1(" in line for line in lines)


def test_python_can_formats_filter_by_their_channel(tmp_path: Path) -> None:
    path = tmp_path / "two.asc"
    with can.ASCWriter(str(path)) as writer:
        for i in range(6):
            writer.on_message_received(
                can.Message(timestamp=i * 0.01, arbitration_id=0x100, data=bytes([i]), channel=i % 2)
            )
    channels = {str(m.channel) for m in can.ASCReader(str(path))}
    wanted = sorted(channels)[0]
    stats = LogStats()
    frames = list(read_frames(path, stats, channels=ChannelFilter(wanted)))
    assert len(frames) == 3 and stats.other_channel == 3 and stats.frames == 3


def test_the_daemon_refuses_a_message_on_another_bus(tmp_path: Path) -> None:
    text = SHIPPED_TOML.read_text().replace(
        'dbc = "torquecomp_p2.dbc"', f'dbc = "{ROOT / "dbc" / "torquecomp_p2.dbc"}"'
    )
    text = text.replace('interface = "socketcan"', 'interface = "virtual"')
    path = tmp_path / "t.toml"
    path.write_text(text + '\n[contract.messages.ABS_1]\nchannel = "can7"\n')
    with pytest.raises(ConfigError, match=r"contract\.messages\.ABS_1\.channel"):
        Daemon(load_config(path), persist=False)
