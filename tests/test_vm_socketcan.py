"""Real SocketCAN on vcan0: python-can's socketcan interface, can-utils and kernel CAN_RAW filters.

Runs where the kernel has a usable vcan interface: inside the vcan-vm guest (tools/vm, which sets
TORQUECOMP_VCAN=vcan0) or on a host that has one (a laptop or gateway: `ip link add dev vcan0 type vcan;
ip link set up vcan0`). Elsewhere the module is skipped with the reason. When TORQUECOMP_VCAN is set but the
interface is unusable the tests fail instead: the environment promised a CAN bus.
"""

from __future__ import annotations

import os
import re
import selectors
import shutil
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.vm import harness, limits

CHANNEL = os.environ.get(harness.ENV_VCAN) or "vcan0"
_OK, _REASON = harness.host_vcan(CHANNEL)
if not _OK and harness.ENV_VCAN not in os.environ:
    pytest.skip(f"no usable {CHANNEL}: {_REASON}", allow_module_level=True)

can = pytest.importorskip("can")

# The project's DBC (dbc/torquecomp_p2.dbc): inputs the daemon reads, outputs it sends.
MAPPED_INPUT_IDS = (0x100, 0x101, 0x110, 0x120, 0x130, 0x140)
MAPPED_OUTPUT_IDS = (0x300, 0x301)
MAPPED_IDS = MAPPED_INPUT_IDS + MAPPED_OUTPUT_IDS

RECV_TIMEOUT_S = 5.0  # generous: inside the TCG guest everything runs ~20x slower than on the host
#: Limit for a can-utils command (`tools.vm.limits`: on the host's clock in the guest).
COMMAND_LIMIT_S = 30.0


@pytest.fixture(autouse=True)
def _require_channel() -> None:
    if not _OK:
        pytest.fail(f"{harness.ENV_VCAN}={CHANNEL} is set but unusable: {_REASON}")


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        if harness.in_vm():
            pytest.fail(f"{name} (can-utils) missing inside the VM guest; run tools/vm/vcan-vm.sh setup")
        pytest.skip(f"{name} not installed (Debian package can-utils)")
    return path


def _run(*args: str) -> None:
    p = limits.run(args, COMMAND_LIMIT_S)
    assert p.returncode == 0, f"{' '.join(args)}: status {p.returncode}\n{p.stderr}"


def _bus(**kwargs: object) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, **kwargs)


def _recv_until(bus: can.BusABC, last_id: int, last_data: bytes) -> list[can.Message]:
    """Frames from ``bus`` up to and including the end marker (``last_id`` with ``last_data``)."""
    got: list[can.Message] = []
    while True:
        msg = bus.recv(timeout=RECV_TIMEOUT_S)
        assert msg is not None, (
            f"end marker {last_id:#x} not received; got {[hex(m.arbitration_id) for m in got]}"
        )
        got.append(msg)
        if msg.arbitration_id == last_id and bytes(msg.data) == last_data:
            return got


# cansend syntax -> (arbitration_id, is_extended_id, is_remote_frame, dlc, data)
CANSEND_FRAMES = [
    ("123#DEADBEEF", 0x123, False, False, 4, b"\xde\xad\xbe\xef"),
    ("1ABCDEF0#0102030405060708", 0x1ABCDEF0, True, False, 8, bytes(range(1, 9))),
    ("7FF#", 0x7FF, False, False, 0, b""),
    ("456#R", 0x456, False, True, 0, b""),
    ("00000100#11", 0x100, True, False, 1, b"\x11"),
]


def test_cansend_frames_reach_python_can_socketcan() -> None:
    cansend = _tool("cansend")
    with _bus() as bus:
        assert bus.channel_info.endswith(CHANNEL) or CHANNEL in bus.channel_info
        for text, *_ in CANSEND_FRAMES:
            _run(cansend, CHANNEL, text)
        for text, can_id, ext, rtr, dlc, data in CANSEND_FRAMES:
            msg = bus.recv(timeout=RECV_TIMEOUT_S)
            assert msg is not None, f"frame {text} sent with cansend was not received"
            got = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data))
            assert got == (can_id, ext, rtr, dlc, data), text
            assert msg.channel == CHANNEL
            assert not msg.is_error_frame
        assert bus.recv(timeout=0.2) is None


CANDUMP_LINE = re.compile(r"^\((\d+)\.(\d{6})\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})#(R\d?|(?:[0-9A-F]{2})*)$")
SYNC_ID = 0x7FE


def test_candump_l_records_frames_in_log_format(tmp_path: Path) -> None:
    candump = _tool("candump")
    cansend = _tool("cansend")
    proc = subprocess.Popen([candump, "-L", CHANNEL], stdout=subprocess.PIPE)
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    pending = bytearray()

    def read_line(deadline: float) -> str | None:
        """One line of candump's output (unbuffered: select() must see what is not read yet)."""
        while b"\n" not in pending:
            if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                return None
            chunk = os.read(fd, 4096)
            if not chunk:
                return None
            pending.extend(chunk)
        line, _, rest = bytes(pending).partition(b"\n")
        pending[:] = rest
        return line.decode()

    lines: list[str] = []
    try:
        with _bus() as bus:
            # candump is listening once a sync frame shows up in its output
            limit = limits.Limit(COMMAND_LIMIT_S)
            while True:
                assert not limit.expired(), limit.message("candump to print a frame")
                bus.send(can.Message(arbitration_id=SYNC_ID, data=b"\x01", is_extended_id=False))
                line = read_line(time.monotonic() + 0.5)
                if line:
                    break
            t_start = time.time()
            for text, *_ in CANSEND_FRAMES:
                _run(cansend, CHANNEL, text)
            bus.send(can.Message(arbitration_id=SYNC_ID, data=b"\x02", is_extended_id=False))
            t_end = time.time()
            limit = limits.Limit(COMMAND_LIMIT_S)
            while True:
                line = read_line(time.monotonic() + 0.5)
                if line is None:
                    assert proc.poll() is None, f"candump output ended early: {lines}"
                    assert not limit.expired(), limit.message(f"candump to print the frames; got {lines}")
                    continue
                if line.endswith(f" {SYNC_ID:03X}#01"):
                    continue  # further sync frames sent before the first was printed
                if line.endswith(f" {SYNC_ID:03X}#02"):
                    break
                lines.append(line)
    finally:
        proc.terminate()
        limits.wait(proc, COMMAND_LIMIT_S, "candump to end")

    assert len(lines) == len(CANSEND_FRAMES), lines
    stamps = []
    for line, (text, *_) in zip(lines, CANSEND_FRAMES, strict=True):
        m = CANDUMP_LINE.match(line)
        assert m, f"not a candump -L line: {line!r}"
        assert m.group(3) == CHANNEL
        assert f"{m.group(4)}#{m.group(5)}" == text
        stamps.append(float(f"{m.group(1)}.{m.group(2)}"))
    assert stamps == sorted(stamps)
    assert t_start - 1.0 <= stamps[0] and stamps[-1] <= t_end + 1.0

    # python-can reads the candump -L format (.log) back to the same frames
    log = tmp_path / "dump.log"
    log.write_text("\n".join(lines) + "\n")
    read_back = list(can.LogReader(str(log)))
    assert [
        (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data), m.channel)
        for m in read_back
    ] == [(i, e, r, d, data, CHANNEL) for _, i, e, r, d, data in CANSEND_FRAMES]
    assert [m.timestamp for m in read_back] == pytest.approx(stamps, abs=1e-6)


CAN_EFF_FLAG = 0x80000000
CAN_SFF_MASK = 0x7FF
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame


def _traffic() -> list[can.Message]:
    """Every mapped ID, interleaved with unmapped standard IDs and with extended IDs equal to mapped ones."""
    unmapped_std = [0x000, 0x0FF, 0x102, 0x111, 0x200, 0x302, 0x400, 0x7FF]
    extended_lookalikes = [0x100, 0x301, 0x18FF0100]
    frames: list[can.Message] = []
    for k, can_id in enumerate(MAPPED_IDS):
        frames.append(can.Message(arbitration_id=can_id, data=bytes([k, 0xAA]), is_extended_id=False))
        frames.append(can.Message(arbitration_id=unmapped_std[k], data=bytes([k]), is_extended_id=False))
        if k < len(extended_lookalikes):
            frames.append(
                can.Message(arbitration_id=extended_lookalikes[k], data=b"\xee", is_extended_id=True)
            )
    return frames


def test_kernel_can_filters_deliver_only_mapped_ids() -> None:
    filters = [{"can_id": i, "can_mask": CAN_SFF_MASK, "extended": False} for i in MAPPED_IDS]
    end = can.Message(arbitration_id=0x301, data=b"END", is_extended_id=False)
    traffic = [*_traffic(), end]
    expected = [
        (m.arbitration_id, bytes(m.data))
        for m in traffic
        if not m.is_extended_id and m.arbitration_id in MAPPED_IDS
    ]
    assert len({i for i, _ in expected}) == len(MAPPED_IDS)

    # a bare kernel socket with the same filters: no python-can code between the kernel and the test
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    sol_can_raw = socket.SOL_CAN_BASE + socket.CAN_RAW
    packed = b"".join(struct.pack("=II", i, CAN_SFF_MASK | CAN_EFF_FLAG) for i in MAPPED_IDS)
    raw.setsockopt(sol_can_raw, socket.CAN_RAW_FILTER, packed)
    raw.bind((CHANNEL,))
    raw.settimeout(RECV_TIMEOUT_S)
    with raw, _bus(can_filters=filters) as filtered, _bus() as unfiltered, _bus() as sender:
        # python-can put the filters into the kernel (CAN_RAW_FILTER), not into a user-space check
        assert sorted(harness.can_raw_filters(filtered.socket)) == sorted(
            (i, CAN_SFF_MASK | CAN_EFF_FLAG) for i in MAPPED_IDS
        )
        for msg in traffic:
            sender.send(msg, timeout=1.0)

        everything = _recv_until(unfiltered, end.arbitration_id, b"END")
        assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in everything] == [
            (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in traffic
        ], "the unmapped frames were not all on the bus"

        got = _recv_until(filtered, end.arbitration_id, b"END")
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == expected
        assert all(not m.is_extended_id for m in got)
        assert filtered.recv(timeout=0.3) is None

        raw_got = []
        while True:
            can_id, dlc, data = CAN_FRAME.unpack(raw.recv(CAN_FRAME.size))
            raw_got.append((can_id, data[:dlc]))
            if (can_id, data[:dlc]) == (end.arbitration_id, b"END"):
                break
        assert raw_got == expected  # can_id without CAN_EFF_FLAG: standard frames only
        raw.settimeout(0.3)
        with pytest.raises(TimeoutError):
            raw.recv(CAN_FRAME.size)
