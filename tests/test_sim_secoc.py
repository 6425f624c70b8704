"""The simulator on the CAN FD contract: 24-byte FD frames, signed with --key, the classic output unchanged.

Frames are checked with the firmware's own readers (`firmware_py.candump`, `firmware_py.secoc.Verifier`)
and python-can's candump reader; the checksum with the integrity profile over the keep mask the
contract gives (checksum field, freshness and MAC bytes zeroed).
"""

from __future__ import annotations

import hashlib
import io
import threading
from collections import defaultdict
from pathlib import Path
from typing import Any

import can
import pytest

from firmware_py.candump import parse_line as firmware_parse_line
from firmware_py.integrity import get_profile
from firmware_py.secoc import ACCEPTED, MAC_FAILED, AuthLayout, Verifier
from vcan_sim.cli import main
from vcan_sim.faults import parse_faults
from vcan_sim.frames import FD_FLAGS, FramePacker, build_packers, load_database
from vcan_sim.live import LiveRunner
from vcan_sim.offline import run_offline
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour, FrameStream

ROOT = Path(__file__).resolve().parent.parent
FD_DBC = ROOT / "dbc" / "torquecomp_p2_fd.dbc"
KEY = bytes.fromhex("8d2e60365f17c7df1040d7501b4a7b5a")
LAYOUT = AuthLayout(8, 8, 8, 16, 8)
CRC8 = get_profile("torquecomp-crc8")
FD_KEEP = b"\xff" * 7 + bytes(17)  # the checksum byte 7, then freshness and MAC

CLASSIC = build_packers(load_database())
FD = build_packers(load_database(FD_DBC))

#: sha256 of `vcan-sim --scenario paper --duration 5 --seed 3 --log FILE` at commit 94f8a8f, before
#: the simulator could play other contracts or sign: the classic contract's output must stay byte for
#: byte what it was. Re-record it only for a deliberate change of the plant, the ECUs or the log format.
CLASSIC_PAPER_5S_SEED3_SHA256 = "dd31052e5fd653c8f9dbf6bb283852ec15d3963810a92fe36dcbe846a0693141"


def _key_file(tmp_path: Path, mode: int = 0o600) -> Path:
    path = tmp_path / "secoc.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(mode)
    return path


def _stream(
    packers: dict[str, FramePacker], duration_s: float = 2.0, **bus: Any
) -> list[tuple[int, int, bytes]]:
    sim = build_simulation(ScenarioConfig("paper", duration_s=duration_s))
    return list(FrameStream(sim, packers, EcuBehaviour(seed=3, **bus)).frames(duration_s))


def _fd_frames(log: Path) -> list[tuple[int, bytes]]:
    frames = []
    for line in log.read_text().splitlines():
        assert f"##{FD_FLAGS:X}" in line, line
        parsed = firmware_parse_line(line)
        assert parsed is not None and parsed[0] != 0.0, line
        frames.append((parsed[1], parsed[2]))
    return frames


def test_the_classic_output_is_byte_identical_to_before(tmp_path: Path) -> None:
    default, explicit = tmp_path / "default.log", tmp_path / "explicit.log"
    args = ["--scenario", "paper", "--duration", "5", "--seed", "3", "--log"]
    assert main([*args, str(default)]) == 0
    assert main([*args, str(explicit), "--dbc", str(ROOT / "dbc" / "torquecomp_p2.dbc")]) == 0
    assert hashlib.sha256(default.read_bytes()).hexdigest() == CLASSIC_PAPER_5S_SEED3_SHA256
    assert explicit.read_bytes() == default.read_bytes()
    assert all(p.auth is None and not p.is_fd for p in CLASSIC.values())


def test_a_signed_fd_log_verifies_fresh_and_increasing(tmp_path: Path) -> None:
    log = tmp_path / "fd.log"
    key = _key_file(tmp_path)
    assert (
        main(["--duration", "2", "--seed", "3", "--dbc", str(FD_DBC), "--key", str(key), "--log", str(log)])
        == 0
    )
    frames = _fd_frames(log)
    assert len(frames) == 1200
    verifiers: dict[int, Verifier] = {}
    freshness: dict[int, list[int]] = defaultdict(list)
    for can_id, data in frames:
        assert len(data) == 24
        verifier = verifiers.setdefault(can_id, Verifier(KEY, can_id & 0xFFFF, LAYOUT))
        assert verifier.verify(data) == ACCEPTED, (hex(can_id), data.hex())
        freshness[can_id].append(verifier.freshness)
        assert CRC8.checksum(can_id, False, data, FD_KEEP) == data[7]
    assert sorted(freshness) == sorted(p.frame_id for p in FD.values())
    for values in freshness.values():
        assert values == list(range(1, 201))  # +1 per frame from the default start
    # python-can reads the lines as 24-byte FD frames with bit rate switching
    read = list(can.CanutilsLogReader(str(log)))
    assert len(read) == 1200 and all(m.is_fd and m.bitrate_switch and len(m.data) == 24 for m in read)


def test_one_altered_bit_fails_the_mac(tmp_path: Path) -> None:
    frames = _stream(FD, 0.2, key=KEY)
    for can_id, data in {cid: data for _, cid, data in frames}.items():
        for bit in range(0, 192, 7):
            verifier = Verifier(KEY, can_id, LAYOUT)
            bad = bytearray(data)
            bad[bit // 8] ^= 1 << (bit % 8)
            assert verifier.verify(bad) == MAC_FAILED, (hex(can_id), bit)
            assert verifier.freshness == 0
            assert verifier.verify(data) == ACCEPTED


def test_freshness_start_and_a_key_of_another_data_id(tmp_path: Path) -> None:
    frames = _stream(FD, 0.1, key=KEY, freshness_start=10**15)
    first: dict[int, bytes] = {}
    for _, can_id, data in frames:
        first.setdefault(can_id, data)
    for can_id, data in first.items():
        assert int.from_bytes(data[8:16], "big") == 10**15
        assert Verifier(KEY, can_id, LAYOUT).verify(data) == ACCEPTED
        assert Verifier(KEY, can_id ^ 1, LAYOUT).verify(data) == MAC_FAILED


def test_fd_frames_carry_the_classic_layout_and_signing_touches_only_freshness_and_mac() -> None:
    classic = _stream(CLASSIC)
    plain = _stream(FD)
    signed = _stream(FD, key=KEY)
    assert [(t, i) for t, i, _ in plain] == [(t, i) for t, i, _ in classic] == [(t, i) for t, i, _ in signed]
    for (_, can_id, c), (_, _, p), (_, _, s) in zip(classic, plain, signed, strict=True):
        assert len(c) == 8 and len(p) == len(s) == 24
        assert p[:7] == c[:7]  # values and counter as in the classic frame
        assert p[8:] == bytes(16)  # unsigned: zero freshness and MAC
        assert CRC8.checksum(can_id, False, p, FD_KEEP) == p[7]
        assert s[:8] == p[:8]  # the checksum does not cover what signing writes


def test_faults_on_signed_frames() -> None:
    faults = "drop:ENG_1:0.5", "checksum:ABS_1:0.5-1", "length:MOT_1:0.5-1:6"
    frames = _stream(FD, 2.0, key=KEY, faults=parse_faults(list(faults), tuple(FD)))
    by_id: dict[int, list[bytes]] = defaultdict(list)
    for _, can_id, data in frames:
        by_id[can_id].append(data)
    # a dropped frame used its freshness: gaps, every frame that arrives still fresh and authentic
    eng = Verifier(KEY, 0x100, LAYOUT)
    assert all(eng.verify(d) == ACCEPTED for d in by_id[0x100])
    values = [int.from_bytes(d[8:16], "big") for d in by_id[0x100]]
    assert values == sorted(set(values)) and set(values) < set(range(1, 201)) and len(values) < 150
    # a wrong checksum is signed as sent: authentic, but the checksum fails
    abs_ = Verifier(KEY, 0x130, LAYOUT)
    bad_crc = [d for d in by_id[0x130] if CRC8.checksum(0x130, False, d, FD_KEEP) != d[7]]
    assert len(bad_crc) == 50 and all(abs_.verify(d) == ACCEPTED for d in by_id[0x130])
    # a truncated frame has lost its freshness and MAC
    mot = Verifier(KEY, 0x110, LAYOUT)
    short = [d for d in by_id[0x110] if len(d) == 6]
    assert len(short) == 50 and all(mot.verify(d) == MAC_FAILED for d in short)


def test_the_key_is_not_in_the_behaviour_repr() -> None:
    assert KEY.hex() not in repr(EcuBehaviour(key=KEY)) and str(KEY) not in repr(EcuBehaviour(key=KEY))


def test_run_offline_writes_fd_lines_only_for_fd_messages() -> None:
    out = io.StringIO()
    sim = build_simulation(ScenarioConfig("paper", duration_s=0.1))
    run_offline(sim, FD, EcuBehaviour(seed=1, key=KEY), 0.1, out, None)
    lines = out.getvalue().splitlines()
    assert lines and all(" 1" in line and "##1" in line for line in lines)
    assert lines[0].startswith("(1700000000.") and len(lines[0].split("##1")[1]) == 48


class _FdClockBus:
    """A bus on a fake clock that records what is sent and answers each ENG_1 with an FD TQC_1."""

    def __init__(self) -> None:
        self.now_s = 50.0
        self.sent: list[can.Message] = []
        self.replies: list[can.Message] = []

    def clock(self) -> float:
        return self.now_s

    def recv(self, timeout: float) -> can.Message | None:
        if self.replies:
            return self.replies.pop(0)
        self.now_s += timeout
        return None

    def send(self, msg: can.Message) -> None:
        self.sent.append(msg)
        if msg.arbitration_id == 0x100:
            reply = can.Message(arbitration_id=0x300, data=bytes(24), is_extended_id=False, is_fd=True)
            self.replies.append(reply)


def test_live_runner_sends_signed_fd_frames_and_logs_fd_traffic() -> None:
    bus = _FdClockBus()
    log = io.StringIO()
    sim = build_simulation(ScenarioConfig("paper", duration_s=0.5))
    runner = LiveRunner(
        bus, sim, FD, EcuBehaviour(seed=3, key=KEY), 0.5, threading.Event(), log, clock=bus.clock
    )
    stats = runner.run()
    assert stats.sent == len(bus.sent) == 300
    verifiers: dict[int, Verifier] = {}
    for msg in bus.sent:
        assert msg.is_fd and msg.bitrate_switch and not msg.is_extended_id and len(msg.data) == 24
        verifier = verifiers.setdefault(msg.arbitration_id, Verifier(KEY, msg.arbitration_id, LAYOUT))
        assert verifier.verify(bytes(msg.data)) == ACCEPTED
    lines = log.getvalue().splitlines()
    assert len(lines) == 300 + stats.received[0x300] and stats.received[0x300] == 50
    received = [line for line in lines if " 300##" in line]
    assert len(received) == 50 and all(line.endswith(" 300##0" + "00" * 24) for line in received)
    assert all(firmware_parse_line(line) is not None for line in lines)


def test_live_runner_sends_classic_frames_as_before() -> None:
    bus = _FdClockBus()
    sim = build_simulation(ScenarioConfig("paper", duration_s=0.1))
    LiveRunner(bus, sim, CLASSIC, EcuBehaviour(seed=3), 0.1, threading.Event(), clock=bus.clock).run()
    assert bus.sent and all(not m.is_fd and not m.bitrate_switch and len(m.data) == 8 for m in bus.sent)


def test_fd_frames_reach_a_virtual_bus_peer_as_fd() -> None:
    channel = "vcan-sim-test-fd"
    sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False, fd=True)
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False, fd=True)
    try:
        sim = build_simulation(ScenarioConfig("paper", duration_s=0.05))
        runner = LiveRunner(sim_bus, sim, FD, EcuBehaviour(seed=3, key=KEY), 0.05, threading.Event())
        stats = runner.run()
        got: list[can.Message] = []
        while (msg := peer.recv(timeout=5.0 if len(got) < stats.sent else 0.0)) is not None:
            got.append(msg)
            if len(got) == stats.sent:
                break
    finally:
        sim_bus.shutdown()
        peer.shutdown()
    assert stats.sent == len(got) > 0
    for msg in got:
        assert msg.is_fd and len(msg.data) == 24
        assert Verifier(KEY, msg.arbitration_id, LAYOUT).verify(bytes(msg.data)) == ACCEPTED


# --- command line -------------------------------------------------------------------------------


def _fails(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("vcan-sim: error: "), err
    return err


def test_key_file_readable_by_others_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    key = _key_file(tmp_path, 0o644)
    log = tmp_path / "x.log"
    err = _fails(["--dbc", str(FD_DBC), "--key", str(key), "--log", str(log)], capsys)
    assert f"{key}: the key file is readable by group or others (mode 0644): chmod 600 {key}" in err
    assert not log.exists()


def test_key_on_a_contract_without_authenticated_messages(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _fails(["--key", str(_key_file(tmp_path)), "--log", str(tmp_path / "x.log")], capsys)
    assert "no message of the DBC has both SecOcFreshness and SecOcMac" in err


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--freshness-start", "5"], "--freshness-start needs --key"),
        (["--key", "KEY", "--freshness-start", "0"], "--freshness-start must lie in [1, 2**64 - 1]"),
        (["--key", "KEY", "--freshness-start", str(2**64)], "--freshness-start must lie in [1, 2**64 - 1]"),
        (["--key", "ABSENT"], "cannot open the key file: No such file or directory"),
        (["--dbc", "ABSENT"], "cannot read --dbc"),
        (["--dbc", "DIR"], "not a regular file"),
        (["--dbc", "GARBAGE"], "not a DBC that cantools loads with strict=True"),
        (["--dbc", "NOENG"], "the DBC has no message ENG_1"),
    ],
)
def test_bad_contract_options_are_one_line_and_exit_2(
    extra: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    garbage = tmp_path / "garbage.dbc"
    garbage.write_text('VERSION ""\nBO_ nonsense\n')
    no_eng = tmp_path / "noeng.dbc"
    no_eng.write_text(FD_DBC.read_text().replace("ENG_1", "ENG_X"))
    names = {
        "KEY": str(_key_file(tmp_path)),
        "ABSENT": str(tmp_path / "absent"),
        "DIR": str(tmp_path),
        "GARBAGE": str(garbage),
        "NOENG": str(no_eng),
    }
    args = [names.get(a, a) for a in extra]
    if "--dbc" not in args:
        args += ["--dbc", str(FD_DBC)]
    err = _fails([*args, "--log", str(tmp_path / "x.log")], capsys)
    assert expected in err, err
