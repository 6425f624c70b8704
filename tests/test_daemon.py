"""The daemon on python-can's virtual bus and on a failing bus: frames out, faults survived, signals.

The loop runs on a `FakeClock`: steps, sends, notifications and saves are counted exactly, and no
test depends on how fast this machine is. Only the command-line tests run the real clock.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from firmware_py import realtime
from firmware_py.buslink import BusLink
from firmware_py.config import load_config, replace_bus, replace_dbc
from firmware_py.daemon import Daemon
from firmware_py.notify import Notifier
from firmware_py.persistence import load_state, save_state
from firmware_py.states import EstReason, EstState
from firmware_py.statesaver import StateSaver
from tests.conftest import ROOT, SHIPPED_TOML
from tests.fakeclock import THREAD_DEADLINE_S, FakeClock, wait_until

DBC = ROOT / "dbc" / "torquecomp_p2.dbc"
#: The shipped loop period, s.
PERIOD_S = 0.01


def daemon_config(tmp_path: Path, channel: str, extra: str = "") -> Path:
    text = SHIPPED_TOML.read_text(encoding="utf-8")
    text = text.replace('dbc = "torquecomp_p2.dbc"', f'dbc = "{DBC}"')
    text = text.replace('interface = "socketcan"', 'interface = "virtual"')
    text = text.replace('channel = "can0"', f'channel = "{channel}"')
    text = text.replace('path = "/var/lib/torquecomp/state.bin"', f'path = "{tmp_path / "state.bin"}"')
    path = tmp_path / "torquecomp.toml"
    path.write_text(text + extra, encoding="utf-8")
    return path


def steps_s(steps: int) -> float:
    """A `duration_s` that runs exactly `steps` steps (half a period of margin against rounding)."""
    return (steps + 0.5) * PERIOD_S


def fake_daemon(config, clock: FakeClock | None = None, **kwargs) -> tuple[Daemon, FakeClock]:
    """A daemon on a fake clock (a new one unless given)."""
    clock = clock or FakeClock()
    return Daemon(config, clock=clock.now, sleep=clock.sleep, **kwargs), clock


def run(daemon: Daemon, duration_s: float) -> int:
    """`daemon.run(duration_s)` on a scratch thread (its real-time priority ends with it); the status."""
    status: list[int] = []
    thread = threading.Thread(target=lambda: status.append(daemon.run(duration_s)), daemon=True)
    thread.start()
    thread.join(timeout=THREAD_DEADLINE_S)
    assert status, "the daemon did not finish"
    return status[0]


def run_lengths(states: list[int]) -> list[tuple[str, int]]:
    """[(state name, consecutive steps), ...] of a per-step state sequence."""
    return [(EstState(s).name, len(list(g))) for s, g in itertools.groupby(states)]


class FlakyBus:
    """A bus whose sends fail while `failing` is set (a full queue, bus-off).

    Given `frames` (codec key, payload), its `deliver` (a `FakeClock.on_sleep` hook) hands the
    reader the next six of them, round and round, at each sleep of the daemon, and returns once
    the reader has queued them: one period's frames before each step. Without, it receives nothing.
    """

    def __init__(self, frames: list[tuple[int, bytes]] | None = None, per_period: int = 6) -> None:
        self.failing = threading.Event()
        self.per_period = per_period
        self.sent = 0
        self.refused = 0
        self.frames = frames or []
        self.index = 0
        self._inbox: collections.deque[can.Message] = collections.deque()
        self._cond = threading.Condition()
        self._reader_idle = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        with self._cond:
            if not self._inbox:
                self._reader_idle = True  # it has handled every frame it was given
                self._cond.notify_all()
                self._cond.wait(timeout)
            if not self._inbox:
                return None
            return self._inbox.popleft()

    def deliver(self, _now_s: float) -> None:
        if not self.frames:
            return
        with self._cond:
            for _ in range(self.per_period):
                key, data = self.frames[self.index % len(self.frames)]
                self.index += 1
                self._inbox.append(can.Message(arbitration_id=key, data=data, is_extended_id=False))
            self._reader_idle = False
            self._cond.notify_all()
            taken = self._cond.wait_for(lambda: self._reader_idle, timeout=THREAD_DEADLINE_S)
        assert taken, "the reader thread did not take the frames"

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
            # 1700 rpm through 3rd gear (1.80) and the final drive (3.20) at 0.336 m: 37.38 km/h
            build_frame("ABS_1", {f"WhlSpd{w}": 37.375 for w in ("FL", "FR", "RL", "RR")}, counter),
            build_frame("HCU_1", {"EngClutchState": 1}, counter),
        ]
    return frames


# -- the loop on the daemon's clock -------------------------------------------------------------------


def test_sends_output_frames_at_their_cycle_times(tmp_path) -> None:
    channel = f"tc-{os.getpid()}-cycle"
    config = load_config(daemon_config(tmp_path, channel))
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        daemon, clock = fake_daemon(config, persist=False)
        assert run(daemon, steps_s(100)) == 0
        received: list[can.Message] = []
        while (msg := peer.recv(timeout=0.0)) is not None:
            received.append(msg)
    finally:
        peer.shutdown()
    assert daemon.comp.loop.steps == 100 and clock.sleeps == 101  # the last sleep ends the run
    assert clock.now() == pytest.approx(clock.start_s + 1.01)
    # TQC_1 every 10 ms step, TQC_2 and TQC_3 every 100 ms, from the first step on
    ids = [m.arbitration_id for m in received]
    assert ids == ([0x300, 0x301, 0x302] + [0x300] * 9) * 10
    # With no ECU frames at all the estimator never leaves INIT and holds C^ = c0.
    decoded = daemon.comp.codec.dbc.decode_message(0x300, bytes(received[-1].data))
    assert decoded["EstState"] == "INIT" and decoded["CHat"] == 1.0


def test_a_long_step_skips_the_missed_deadlines_and_keeps_the_grid(tmp_path) -> None:
    config = load_config(daemon_config(tmp_path, "unused"))
    daemon, clock = fake_daemon(config, bus=FlakyBus(), persist=False)
    steps_at: list[float] = []

    def on_step(_comp: object, t_s: float) -> None:
        steps_at.append(round((t_s - clock.start_s) / PERIOD_S, 6))
        if len(steps_at) == 10:
            clock.advance(0.035)  # this step took 35 ms of the daemon's clock

    daemon.on_step = on_step
    run(daemon, steps_s(20))
    assert steps_at == [*range(1, 11), *range(14, 21)]  # deadlines 11, 12, 13 skipped
    assert daemon.comp.loop.overruns == 3 and "overruns=3" in daemon.status_line()


def test_survives_a_full_transmit_queue_and_recovers(tmp_path, caplog, build_frame) -> None:
    config = load_config(daemon_config(tmp_path, "unused"))
    bus = FlakyBus(valid_frames(build_frame))
    states: list[int] = []
    refused: list[int] = []  # the bus's count of refused frames after each step

    def on_step(comp, _t_s: float) -> None:
        states.append(comp.estimator.state)
        refused.append(bus.refused)
        if len(states) == 40:
            bus.failing.set()  # the transmit queue is full from step 41 ...
        elif len(states) == 100:
            bus.failing.clear()  # ... to step 100

    daemon, clock = fake_daemon(config, bus=bus, persist=False, on_step=on_step)
    clock.on_sleep.append(bus.deliver)
    caplog.set_level("INFO", logger="torquecomp")
    run(daemon, steps_s(200))
    assert len(states) == 200 and bus.index == 6 * 201  # one period's frames at each sleep
    # Back-off, doubling from 10 ms: each retry at the first step at least 10, 20, 40, 80, 160 and
    # 320 ms after the attempt before (a step later where clock + back-off lands a rounding error
    # past a deadline); 6 frames refused where about 66 were due.
    refused_at = [k for k, (a, b) in enumerate(itertools.pairwise([0, *refused]), 1) if b > a]
    assert refused_at == [41, 42, 44, 48, 57, 73] and bus.refused == 6
    # Sent again from step 106: 200 TQC_1, 20 TQC_2 and 20 TQC_3 due, none of steps 41..105
    # (65 + 7 + 7) sent.
    assert bus.sent == 240 - 65 - 7 - 7
    # Valid inputs, engine clutch slipping: HOLD. DEGRADED from the step after the first refusal
    # to the step of the first frame sent again (the send comes after the estimator's step).
    assert run_lengths(states) == [("HOLD", 41), ("DEGRADED", 65), ("HOLD", 94)]
    assert "bus send failed" in caplog.text and "works again" in caplog.text


def test_notify_ready_status_watchdog(tmp_path) -> None:
    sock_path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(sock_path)
    server.setblocking(False)
    clock = FakeClock()
    sent: list[tuple[float, str]] = []

    class Recording(Notifier):
        def notify(self, message: str) -> bool:
            sent.append((round((clock.now() - clock.start_s) / PERIOD_S, 6), message))
            return super().notify(message)

    try:
        notifier = Recording({"NOTIFY_SOCKET": sock_path, "WATCHDOG_USEC": "200000"})
        config = load_config(daemon_config(tmp_path, "unused"))
        daemon, _ = fake_daemon(config, clock, bus=FlakyBus(), notifier=notifier, persist=False)
        run(daemon, steps_s(50))
        messages = []
        while True:
            try:
                messages.append(server.recv(4096).decode())
            except BlockingIOError:
                break
    finally:
        server.close()
    assert messages == [m for _, m in sent]  # every one delivered, in order
    assert messages[0].startswith("READY=1\nSTATUS=C^=1.0000 state=")
    # WATCHDOG=1 every 0.1 s (half of WatchdogSec) from the first step: 10 periods apart, 11 where
    # the clock + the interval lands a rounding error past a deadline; STATUS= once a second;
    # STOPPING=1 at the end of the sleep after the last step.
    assert [(k, m.split("=")[0]) for k, m in sent] == [
        (0, "READY"),
        (1, "WATCHDOG"),
        (1, "STATUS"),
        (11, "WATCHDOG"),
        (21, "WATCHDOG"),
        (32, "WATCHDOG"),
        (43, "WATCHDOG"),
        (51, "STOPPING"),
    ]
    assert "frames fresh=0/6" in sent[2][1]
    assert messages[-1] == "STOPPING=1"


# -- state --------------------------------------------------------------------------------------------


def test_state_saved_on_stop_and_restored(tmp_path) -> None:
    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-persist"))
    save_state(config.persistence.path, "filtered_rls", _exported_state_with_c(config, 0.8123))
    daemon, _ = fake_daemon(config)
    assert daemon.comp.estimator.c_hat == 1.0
    run(daemon, steps_s(30))
    assert daemon.comp.estimator.c_hat == pytest.approx(0.8123)
    state, why = load_state(config.persistence.path, "filtered_rls", 0.5, 1.5)
    assert state is not None and state.values[0] == pytest.approx(0.8123), why


def test_state_saved_every_interval_of_the_daemons_clock(tmp_path, monkeypatch) -> None:
    path = daemon_config(tmp_path, "unused")
    path.write_text(path.read_text(encoding="utf-8").replace("interval_s = 10.0", "interval_s = 0.25"))
    daemon, _ = fake_daemon(load_config(path), bus=FlakyBus())
    submitted: list[int] = []
    submit = StateSaver.submit

    def spy(saver: StateSaver, law: str, values: list[float]) -> None:
        submitted.append(daemon.comp.loop.steps)
        submit(saver, law, values)

    monkeypatch.setattr(StateSaver, "submit", spy)
    run(daemon, steps_s(100))
    assert submitted == [25, 50, 75, 100]  # the snapshot after every 25th step, 0.25 s apart
    assert daemon.saver is not None and daemon.saver.failures == 0
    state, why = load_state(path.with_name("state.bin"), "filtered_rls", 0.5, 1.5)
    assert state is not None, why  # and the final one at the stop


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


# -- signals ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_ends_the_loop_after_the_step_it_came_in(tmp_path, caplog, signum) -> None:
    """On the test's own thread (signal handlers are the main thread's): normal scheduling."""
    path = daemon_config(tmp_path, "unused")
    path.write_text(
        path.read_text(encoding="utf-8").replace("realtime_priority = 10", "realtime_priority = 0")
    )
    config = load_config(path)
    steps: list[int] = []

    def on_step(comp, _t_s: float) -> None:
        steps.append(comp.loop.steps)
        if len(steps) == 7:
            signal.raise_signal(signum)

    daemon, clock = fake_daemon(config, bus=FlakyBus(), on_step=on_step)
    caplog.set_level("INFO", logger="torquecomp")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}
    try:
        daemon.install_signal_handlers()
        assert daemon.run() == 0
    finally:
        for s, handler in handlers.items():
            signal.signal(s, handler)
    assert steps == list(range(1, 8)) and clock.sleeps == 7  # no step, no sleep after it
    assert (tmp_path / "state.bin").exists() and "state saved to" in caplog.text


def _start_cli(config_path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "firmware_py.cli", "run", "--config", str(config_path)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
    )


#: Bytes read from each daemon's stderr past the last whole line, by pid (see `_wait_for`).
_pending: dict[int, bytes] = {}


def _wait_for(proc: subprocess.Popen[str], text: str, lines: list[str], timeout_s: float = 60.0) -> None:
    """Read the daemon's stderr line by line until a line holds `text`, within `timeout_s`.

    Reads the pipe's descriptor with os.read and splits the lines itself: select() on a buffered
    file says nothing about lines already in its buffer, so a readline() that took two lines in one
    read would leave the awaited one unseen while the daemon falls silent (a SIGHUP reload flaked
    that way)."""
    assert proc.stderr is not None
    fd = proc.stderr.fileno()
    deadline = time.monotonic() + timeout_s
    buf = _pending.pop(proc.pid, b"")
    while True:
        while b"\n" in buf:
            raw, buf = buf.split(b"\n", 1)
            line = raw.decode("utf-8", "replace") + "\n"
            lines.append(line)
            if text in line:
                _pending[proc.pid] = buf
                return
        remaining = deadline - time.monotonic()
        # the deadline holds for a daemon that falls silent too, not only between lines
        if remaining <= 0.0 or not select.select([fd], [], [], remaining)[0]:
            break
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        buf += chunk
    _pending[proc.pid] = buf
    raise AssertionError(f"{text!r} not logged; got {''.join(lines)}{buf.decode('utf-8', 'replace')}")


def _rest(proc: subprocess.Popen[str]) -> str:
    """Everything the daemon wrote to stderr after what `_wait_for` consumed (it has exited)."""
    assert proc.stderr is not None
    return _pending.pop(proc.pid, b"").decode("utf-8", "replace") + proc.stderr.read()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_command_with_status_0_and_saves(tmp_path, signum) -> None:
    path = daemon_config(tmp_path, "tc-sig")
    proc = _start_cli(path)
    lines: list[str] = []
    try:
        _wait_for(proc, "running:", lines)
        proc.send_signal(signum)
        status = proc.wait(timeout=THREAD_DEADLINE_S)
    finally:
        proc.kill()
    assert status == 0
    assert (tmp_path / "state.bin").exists()
    rest = _rest(proc)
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
        assert proc.wait(timeout=THREAD_DEADLINE_S) == 0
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


# -- real-time priority -------------------------------------------------------------------------------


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

    daemon, _ = fake_daemon(config, persist=False, on_step=on_step)
    run(daemon, steps_s(30))
    assert daemon.comp.loop.steps == 30
    assert daemon.realtime
    assert seen["loop"] == (os.SCHED_FIFO, 10)
    assert seen["reader"] == (os.SCHED_OTHER, 0)  # started before: it keeps normal scheduling


def test_refused_real_time_priority_is_a_warning_and_the_loop_runs_on(tmp_path, caplog, monkeypatch) -> None:
    def refuse(*_args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-nort"))
    daemon, _ = fake_daemon(config, persist=False)
    with caplog.at_level("WARNING", logger="torquecomp"):
        run(daemon, steps_s(30))
    assert not daemon.realtime and daemon.comp.loop.steps == 30
    assert any("real-time priority 10 refused" in r.getMessage() for r in caplog.records)


def test_realtime_priority_zero_leaves_scheduling_alone(monkeypatch) -> None:
    calls: list[object] = []
    monkeypatch.setattr(realtime.os, "sched_setscheduler", lambda *a: calls.append(a))
    assert realtime.enter_realtime(0) is False and calls == []
    assert realtime.enter_realtime(7) is True
    assert calls[0][:2] == (0, os.SCHED_FIFO) and calls[0][2].sched_priority == 7


def test_reload_changes_the_loop_threads_priority(tmp_path, monkeypatch) -> None:
    calls: list[tuple[int, int]] = []
    refuse = {"above": 99}

    def setscheduler(pid: int, policy: int, param: os.sched_param) -> None:
        if param.sched_priority > refuse["above"]:
            raise PermissionError(1, "Operation not permitted")
        calls.append((policy, param.sched_priority))

    monkeypatch.setattr(realtime.os, "sched_setscheduler", setscheduler)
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


# -- receive times ------------------------------------------------------------------------------------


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
    config = load_config(daemon_config(tmp_path, f"tc-{os.getpid()}-stamp"))
    bus = dataclasses.replace(replace_bus(config, interface=interface).bus, frame_timestamps=enabled)
    config = dataclasses.replace(config, bus=bus)
    link = BusLink(config, (), bus=FlakyBus(), clock=lambda: 500.0, wall_clock=lambda: 1.8e9)
    stamp = 0.0 if stamp_ago_s is None else 1.8e9 - stamp_ago_s
    assert link._receive_time(stamp) == pytest.approx(500.0 - want_ago_s, abs=1e-6)
    assert link.stamp_fallbacks == fallback


def test_a_link_on_another_clock_times_frames_at_dequeue(tmp_path) -> None:
    config = load_config(daemon_config(tmp_path, "unused"))
    clock = FakeClock(500.0)
    daemon, _ = fake_daemon(config, clock, bus=FlakyBus())
    assert daemon.link.clock == clock.now and daemon.link.wall_clock is None
    assert daemon.link._receive_time(time.time()) == 500.0 and daemon.link.stamp_fallbacks == 0
    assert BusLink(config, (), bus=FlakyBus()).wall_clock is time.time  # the monotonic clock's


def test_reader_queues_frames_at_their_own_stamps(tmp_path) -> None:
    """End to end on python-can's virtual bus: the sender's stamps, not the reader's wake-ups,
    and only the mapped IDs."""
    channel = f"tc-{os.getpid()}-stamps"
    config = load_config(daemon_config(tmp_path, channel))
    clock = FakeClock(500.0)
    offset_s = 1.8e9 - 500.0  # wall clock minus monotonic clock
    ecu = can.Bus(interface="virtual", channel=channel, receive_own_messages=False, preserve_timestamps=True)
    link = BusLink(config, (256,), clock=clock.now, wall_clock=lambda: clock.now() + offset_s)
    try:
        link.ensure_open()
        ecu.send(
            can.Message(timestamp=offset_s + 499.9, arbitration_id=0x101, data=bytes(8), is_extended_id=False)
        )  # unmapped
        sent_s = [499.99 + 0.002 * i for i in range(5)]  # monotonic, s
        for t_s in sent_s:
            ecu.send(
                can.Message(timestamp=offset_s + t_s, arbitration_id=256, data=bytes(8), is_extended_id=False)
            )
        stop = threading.Event()
        reader = threading.Thread(target=link.reader, args=(stop,), daemon=True)
        reader.start()  # at 500.0 s: all five have waited up to 10 ms
        queued = wait_until(lambda: link.rx_frames == 5)
        stop.set()
        reader.join(timeout=THREAD_DEADLINE_S)
        assert queued and not reader.is_alive()
        assert [key for _t, key, _data in link.rx_queue] == [256] * 5
        stamps = [t for t, _key, _data in link.rx_queue]
        assert stamps == pytest.approx(sent_s, abs=1e-6) and link.stamp_fallbacks == 0
    finally:
        link.close()
        ecu.shutdown()


def test_a_trust_episode_is_logged_once(tmp_path, caplog, build_frame) -> None:
    """A second sender on ENG_1 from the first period on (the real counter + 1, every period):
    the message is distrusted within a few periods, the state is FAULT (INPUT_CONFLICT), and the
    daemon logs the episode once, not once per frame or step."""
    config = load_config(daemon_config(tmp_path, "unused"))
    frames = []
    for i, (key, data) in enumerate(valid_frames(build_frame)):
        frames.append((key, data))
        if i % 6 == 0:  # ENG_1: a forged copy with the next counter
            counter = (i // 6 + 1) % 16
            frames.append(
                build_frame("ENG_1", {"EngSpeed": 1500.0, "EngTrqNetNom": 80.0, "EngRunning": 1}, counter)
            )
    bus = FlakyBus(frames, per_period=7)
    daemon, clock = fake_daemon(config, bus=bus, persist=False)
    clock.on_sleep.append(bus.deliver)
    caplog.set_level("INFO", logger="torquecomp")
    run(daemon, steps_s(100))
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("trust: ")]
    assert len(lines) == 1 and lines[0].startswith("trust: COUNTER_TWO_SENDERS (ENG_1)"), lines
    assert daemon.comp.estimator.reason == EstReason.INPUT_CONFLICT
    assert daemon.comp.codec.monitor.conflict_events == 1


def test_dbc_given_on_the_command_line_survives_a_reload(tmp_path, caplog) -> None:
    """`run --dbc FILE --no-strict`: the file's contract.dbc is read neither at start nor on SIGHUP."""
    path = daemon_config(tmp_path, f"tc-{os.getpid()}-dbcreload")
    own = tmp_path / "own.dbc"
    own.write_bytes(DBC.read_bytes())
    daemon = Daemon(replace_dbc(load_config(path), own, False), persist=False, config_path=path,
                    dbc_override=(own, False))  # fmt: skip
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace(f'dbc = "{DBC}"', 'dbc = "gone.dbc"'), encoding="utf-8")
    with caplog.at_level("INFO", logger="torquecomp"):
        daemon.reload()
    assert not any("reload refused" in r.getMessage() for r in caplog.records)
    assert daemon.config.contract.dbc == own and daemon.config.contract.dbc_strict is False
    plain = Daemon(daemon.config, persist=False, config_path=path)
    with caplog.at_level("INFO", logger="torquecomp"):
        plain.reload()  # without the override the file's (missing) DBC is read, and refused
    assert any("reload refused" in r.getMessage() and "gone.dbc" in r.getMessage() for r in caplog.records)
