"""The daemon on python-can's virtual bus and on a failing bus: frames out, faults survived, signals."""

from __future__ import annotations

import dataclasses
import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from firmware_py.config import load_config
from firmware_py.daemon import Daemon
from firmware_py.notify import Notifier
from firmware_py.persistence import load_state, save_state
from firmware_py.states import EstState
from tests.conftest import ROOT, SHIPPED_TOML

DBC = ROOT / "dbc" / "torquecomp_p2.dbc"


def daemon_config(tmp_path: Path, channel: str, extra: str = "") -> Path:
    text = SHIPPED_TOML.read_text(encoding="utf-8")
    text = text.replace('dbc = "torquecomp_p2.dbc"', f'dbc = "{DBC}"')
    text = text.replace('interface = "socketcan"', 'interface = "virtual"')
    text = text.replace('channel = "can0"', f'channel = "{channel}"')
    text = text.replace('path = "/var/lib/torquecomp/state.bin"', f'path = "{tmp_path / "state.bin"}"')
    path = tmp_path / "torquecomp.toml"
    path.write_text(text + extra, encoding="utf-8")
    return path


def run_in_thread(daemon: Daemon, duration_s: float) -> threading.Thread:
    thread = threading.Thread(target=daemon.run, kwargs={"duration_s": duration_s}, daemon=True)
    thread.start()
    return thread


def test_sends_output_frames_at_their_cycle_times(tmp_path, build_frame) -> None:
    channel = f"tc-{os.getpid()}-cycle"
    config = load_config(daemon_config(tmp_path, channel))
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        daemon = Daemon(config, persist=False)
        thread = run_in_thread(daemon, 1.2)
        received: list[can.Message] = []
        deadline = time.monotonic() + 3.0
        while thread.is_alive() and time.monotonic() < deadline:
            msg = peer.recv(timeout=0.1)
            if msg is not None:
                received.append(msg)
        thread.join(timeout=2.0)
    finally:
        peer.shutdown()
    tqc1 = [m.timestamp for m in received if m.arbitration_id == 0x300]
    tqc2 = [m.timestamp for m in received if m.arbitration_id == 0x301]
    assert len(tqc1) >= 90, len(tqc1)
    periods = sorted(b - a for a, b in itertools.pairwise(tqc1))
    assert 0.009 <= periods[len(periods) // 2] <= 0.011
    assert 9 <= len(tqc2) <= 13
    # With no ECU frames at all the estimator never leaves INIT and holds C^ = c0.
    decoded = daemon.comp.codec.dbc.decode_message(0x300, bytes(received[-1].data))
    assert decoded["EstState"] == "INIT" and decoded["CHat"] == 1.0


class FlakyBus:
    """A bus whose sends fail while `failing` is set (a full queue, bus-off).

    It receives `frames` (codec key, payload) in a loop, six per 10 ms, or nothing if none are given.
    """

    def __init__(self, frames: list[tuple[int, bytes]] | None = None) -> None:
        self.failing = threading.Event()
        self.sent = 0
        self.refused = 0
        self.frames = frames or []
        self.index = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.frames:
            time.sleep(timeout or 0.0)
            return None
        time.sleep(0.01 / 6)
        key, data = self.frames[self.index % len(self.frames)]
        self.index += 1
        return can.Message(arbitration_id=key, data=data, is_extended_id=False)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing.is_set():
            self.refused += 1
            raise can.CanOperationError("Transmit buffer full [Error Code 105]")
        self.sent += 1

    def shutdown(self) -> None:
        pass


def valid_frames(build_frame) -> list[tuple[int, bytes]]:
    """16 periods of the six ECU frames, counters 0..15: a steady, valid bus (engine clutch open)."""
    frames = []
    for counter in range(16):
        frames += [
            build_frame("ENG_1", {"EngSpeed": 1500.0, "EngTrqNetNom": 40.0, "EngRunning": 1}, counter),
            build_frame("ENG_2", {"EngTrqIndicated": 60.0, "EngTrqFriction": 20.0}, counter),
            build_frame("MOT_1", {"MotSpeed": 1700.0, "MotTrq": 20.0}, counter),
            build_frame(
                "TCU_1", {"GearCurrent": 3, "GbxClutchEngaged": 1, "InputShaftSpeed": 1700.0}, counter
            ),
            build_frame("ABS_1", {f"WhlSpd{w}": 33.4 for w in ("FL", "FR", "RL", "RR")}, counter),
            build_frame("HCU_1", {"EngClutchState": 1}, counter),
        ]
    return frames


def test_survives_a_full_transmit_queue_and_recovers(tmp_path, caplog, build_frame) -> None:
    config = load_config(daemon_config(tmp_path, "unused"))
    bus = FlakyBus(valid_frames(build_frame))
    states: list[int] = []
    daemon = Daemon(
        config, bus=bus, persist=False, on_step=lambda comp, t: states.append(comp.estimator.state)
    )
    caplog.set_level("INFO", logger="torquecomp")
    thread = run_in_thread(daemon, 2.0)
    time.sleep(0.4)
    bus.failing.set()
    time.sleep(0.6)
    bus.failing.clear()
    thread.join(timeout=3.0)
    assert not thread.is_alive()
    assert bus.refused >= 1
    # Back-off: far fewer attempts than the ~60 frames due while failing.
    assert bus.refused < 20
    assert states[10] == EstState.HOLD  # valid inputs, engine clutch slipping
    assert EstState.DEGRADED in states
    assert states[-1] == EstState.HOLD  # recovered
    assert "bus send failed" in caplog.text and "works again" in caplog.text


def test_state_saved_on_stop_and_restored(tmp_path) -> None:
    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-persist"))
    save_state(config.persistence.path, "filtered_rls", _exported_state_with_c(config, 0.8123))
    daemon = Daemon(config)
    assert daemon.comp.estimator.c_hat == 1.0
    run_in_thread(daemon, 0.3).join(timeout=3.0)
    assert daemon.comp.estimator.c_hat == pytest.approx(0.8123)
    state, why = load_state(config.persistence.path, "filtered_rls", 0.5, 1.5)
    assert state is not None and state.values[0] == pytest.approx(0.8123), why


def _exported_state_with_c(config, c_hat: float) -> list[float]:
    from firmware_py.loop import NullSink
    from firmware_py.wiring import build_compensator

    comp = build_compensator(
        dataclasses.replace(config, estimator=dataclasses.replace(config.estimator, c0=c_hat)), NullSink()
    )
    return comp.estimator.export_state()


def test_corrupt_state_file_falls_back_with_a_warning(tmp_path, caplog) -> None:
    config = load_config(daemon_config(tmp_path, "unused"))
    config.persistence.path.write_bytes(b"TQCS\x01\x00garbage")
    caplog.set_level("INFO", logger="torquecomp")
    daemon = Daemon(config, bus=FlakyBus())
    daemon.restore()
    assert daemon.comp.estimator.c_hat == config.estimator.c0
    assert "unusable saved state" in caplog.text


def test_notify_ready_status_watchdog(tmp_path) -> None:
    sock_path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(sock_path)
    server.settimeout(0.5)
    try:
        notifier = Notifier({"NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "200000"})
        config = load_config(daemon_config(tmp_path, "unused"))
        daemon = Daemon(config, bus=FlakyBus(), notifier=notifier, persist=False)
        run_in_thread(daemon, 0.5).join(timeout=3.0)
        messages = []
        while True:
            try:
                messages.append(server.recv(4096).decode())
            except TimeoutError:
                break
    finally:
        server.close()
    assert messages[0].startswith("READY=1\nSTATUS=C^=1.0000 state=")
    assert sum(m == "WATCHDOG=1" for m in messages) >= 3  # every 0.1 s over 0.5 s
    assert any(m.startswith("STATUS=") and "frames fresh=0/6" in m for m in messages)
    assert messages[-1] == "STOPPING=1"


def _start_cli(config_path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "firmware_py.cli", "run", "--config", str(config_path)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
    )


def _wait_for(proc: subprocess.Popen[str], text: str, lines: list[str], timeout_s: float = 20.0) -> None:
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return
    raise AssertionError(f"{text!r} not logged; got {''.join(lines)}")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_within_one_second_and_saves(tmp_path, signum) -> None:
    path = daemon_config(tmp_path, "tc-sig")
    proc = _start_cli(path)
    lines: list[str] = []
    try:
        _wait_for(proc, "running:", lines)
        start = time.monotonic()
        proc.send_signal(signum)
        status = proc.wait(timeout=5.0)
        elapsed = time.monotonic() - start
    finally:
        proc.kill()
    assert status == 0
    assert elapsed < 1.0, elapsed
    assert (tmp_path / "state.bin").exists()
    rest = proc.stderr.read() if proc.stderr else ""
    assert "state saved" in rest and "Traceback" not in rest


def test_sighup_reload_refuses_a_bad_file_and_takes_a_good_one(tmp_path) -> None:
    path = daemon_config(tmp_path, "tc-hup")
    good = path.read_text(encoding="utf-8")
    proc = _start_cli(path)
    lines: list[str] = []
    try:
        _wait_for(proc, "running:", lines)
        path.write_text(
            good.replace("engine_inertia_kg_m2 = 0.15", "engine_inertia_kg_m2 = -1"), encoding="utf-8"
        )
        proc.send_signal(signal.SIGHUP)
        _wait_for(proc, "reload refused", lines)
        assert proc.poll() is None
        path.write_text(good.replace('law = "filtered_rls"', 'law = "paper"'), encoding="utf-8")
        proc.send_signal(signal.SIGHUP)
        _wait_for(proc, "configuration reloaded", lines)
        assert "law paper" in lines[-1]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5.0) == 0
    finally:
        proc.kill()


def test_run_with_a_bad_config_is_one_line_exit_2(tmp_path) -> None:
    path = daemon_config(tmp_path, "x").with_name("missing.toml")
    result = subprocess.run(
        [sys.executable, "-m", "firmware_py.cli", "run", "--config", str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "no such file" in result.stderr


def _thread_policy(native_id: int) -> tuple[int, int]:
    """(policy, rt_priority) of one of this process's threads, from /proc (fields 41 and 40)."""
    stat = Path(f"/proc/self/task/{native_id}/stat").read_text()
    fields = stat[stat.rindex(")") + 2 :].split()
    return int(fields[38]), int(fields[37])


def _realtime_permitted() -> bool:
    result: list[bool] = []

    def probe() -> None:  # in a scratch thread, so the test process itself stays as it is
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except (AttributeError, OSError):
            result.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return result[0]


@pytest.mark.skipif(not _realtime_permitted(), reason="SCHED_FIFO not permitted here")
def test_only_the_loop_thread_runs_at_the_real_time_priority(tmp_path) -> None:
    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-rt"))
    assert config.loop.realtime_priority == 10
    seen: dict[str, tuple[int, int]] = {}

    def on_step(_comp: object, _t_s: float) -> None:
        if not seen:
            seen["loop"] = _thread_policy(threading.get_native_id())
            for t in threading.enumerate():
                if t.name == "torquecomp-rx" and t.native_id is not None:
                    seen["reader"] = _thread_policy(t.native_id)

    daemon = Daemon(config, persist=False, on_step=on_step)
    run_in_thread(daemon, 0.3).join(timeout=3.0)
    assert daemon.realtime
    assert seen["loop"] == (os.SCHED_FIFO, 10)
    assert seen["reader"] == (os.SCHED_OTHER, 0)  # started before: it keeps normal scheduling


def test_refused_real_time_priority_is_a_warning_and_the_loop_runs_on(tmp_path, caplog, monkeypatch) -> None:
    from firmware_py import realtime as daemon_module

    def refuse(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(daemon_module.os, "sched_setscheduler", refuse)
    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-nort"))
    daemon = Daemon(config, persist=False)
    with caplog.at_level("WARNING", logger="torquecomp"):
        run_in_thread(daemon, 0.3).join(timeout=3.0)
    assert not daemon.realtime and daemon.comp.loop.steps >= 5
    assert any("real-time priority 10 refused" in r.getMessage() for r in caplog.records)


def test_realtime_priority_zero_leaves_scheduling_alone(monkeypatch) -> None:
    from firmware_py import realtime as daemon_module

    calls: list[object] = []
    monkeypatch.setattr(daemon_module.os, "sched_setscheduler", lambda *a: calls.append(a))
    assert daemon_module.enter_realtime(0) is False and calls == []
    assert daemon_module.enter_realtime(7) is True
    assert calls[0][:2] == (0, os.SCHED_FIFO) and calls[0][2].sched_priority == 7


def test_reload_changes_the_loop_threads_priority(tmp_path, monkeypatch) -> None:
    from firmware_py import realtime as daemon_module

    calls: list[tuple[int, int]] = []
    refuse = {"above": 99}

    def setscheduler(pid: int, policy: int, param: os.sched_param) -> None:
        if param.sched_priority > refuse["above"]:
            raise PermissionError(1, "Operation not permitted")
        calls.append((policy, param.sched_priority))

    monkeypatch.setattr(daemon_module.os, "sched_setscheduler", setscheduler)
    path = daemon_config(tmp_path, f"tc-{os.getpid()}-rtreload")
    daemon = Daemon(load_config(path), persist=False, config_path=path)
    daemon._set_priority(daemon.config.loop.realtime_priority)  # as `run` does on the loop thread
    assert calls == [(os.SCHED_FIFO, 10)] and daemon.realtime and daemon.realtime_priority == 10
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace("realtime_priority = 10", "realtime_priority = 0"), encoding="utf-8")
    daemon.reload()
    assert calls[-1] == (os.SCHED_OTHER, 0) and not daemon.realtime
    refuse["above"] = 10
    path.write_text(text.replace("realtime_priority = 10", "realtime_priority = 20"), encoding="utf-8")
    daemon.reload()  # refused: normal scheduling, as before
    assert calls[-1] == (os.SCHED_OTHER, 0) and not daemon.realtime
    assert daemon.config.loop.realtime_priority == 20 and daemon.realtime_priority == 0
    path.write_text(text, encoding="utf-8")
    daemon.reload()
    assert calls[-1] == (os.SCHED_FIFO, 10) and daemon.realtime and daemon.realtime_priority == 10
    path.write_text(text.replace("realtime_priority = 10", "realtime_priority = 20"), encoding="utf-8")
    daemon.reload()  # refused again: the thread keeps FIFO 10, and says so
    assert calls[-1] == (os.SCHED_FIFO, 10) and daemon.realtime_priority == 10 and daemon.realtime


@pytest.mark.parametrize(
    ("interface", "enabled", "stamp_ago_s", "want_ago_s", "fallback"),
    [
        ("virtual", True, 0.004, 0.004, 0),  # the frame's own time, 4 ms before the reader saw it
        ("socketcan", True, 1.5, 1.5, 0),  # queued in the socket for a while: still its own time
        ("virtual", True, None, 0.0, 1),  # no stamp (0.0): the dequeue time, counted
        ("virtual", True, -0.0005, 0.0, 0),  # a hair ahead (the clocks read µs apart): now
        ("virtual", True, -0.5, 0.0, 1),  # from the future (the wall clock stepped back): counted
        ("virtual", True, 3.0, 0.0, 1),  # older than MAX_STAMP_AGE_S: another clock, counted
        ("virtual", False, 0.004, 0.0, 0),  # switched off
        ("pcan", True, 0.004, 0.0, 0),  # a device clock, not wall-clock: not used
    ],
)
def test_receive_time_is_the_frames_own_stamp_on_the_monotonic_clock(
    tmp_path, interface, enabled, stamp_ago_s, want_ago_s, fallback
) -> None:
    from firmware_py.buslink import BusLink
    from firmware_py.config import replace_bus

    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-stamp"))
    bus = dataclasses.replace(replace_bus(config, interface=interface).bus, frame_timestamps=enabled)
    config = dataclasses.replace(config, bus=bus)
    link = BusLink(config, (), bus=FlakyBus(), clock=lambda: 500.0, wall_clock=lambda: 1.8e9)
    stamp = 0.0 if stamp_ago_s is None else 1.8e9 - stamp_ago_s
    assert link._receive_time(stamp) == pytest.approx(500.0 - want_ago_s, abs=1e-6)
    assert link.stamp_fallbacks == fallback


def test_reader_queues_frames_at_their_own_stamps(tmp_path) -> None:
    """End to end on python-can's virtual bus: the sender's stamps, not the reader's wake-ups."""
    channel = f"tc-{os.getpid()}-stamps"
    config = load_config(daemon_config(tmp_path, channel))
    from firmware_py.buslink import BusLink

    ecu = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    link = BusLink(config, (256,))
    try:
        link.ensure_open()
        sent = []  # (before, after) each send: the virtual bus stamps inside it
        for _ in range(5):
            before = time.monotonic()
            ecu.send(can.Message(arbitration_id=256, data=bytes(8), is_extended_id=False))
            sent.append((before, time.monotonic()))
            time.sleep(0.002)
        time.sleep(0.05)  # the reader starts late: all five are waiting by now
        stop = threading.Event()
        reader = threading.Thread(target=link.reader, args=(stop,), daemon=True)
        reader.start()
        deadline = time.monotonic() + 2.0
        while len(link.rx_queue) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        stop.set()
        reader.join(timeout=1.0)
        stamps = [t for t, _key, _data in link.rx_queue]
        assert len(stamps) == 5 and link.stamp_fallbacks == 0
        for t_rx, (before, after) in zip(stamps, sent, strict=True):
            assert before - 2e-4 <= t_rx <= after + 2e-4  # dequeued ≥ 50 ms later, timed at the send
    finally:
        link.close()
        ecu.shutdown()
