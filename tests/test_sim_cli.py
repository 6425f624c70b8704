"""`vcan-sim` command line: bad input, offline run with its speed figure, live runner on a virtual bus.

The live runner's schedule is checked on a bus with a clock of its own (time passes only in its receive
timeout), so that the checks hold on a busy machine: no wall-clock time, lag or duration is asserted.
"""

from __future__ import annotations

import io
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from vcan_sim.candump import DEFAULT_EPOCH_S, parse_line
from vcan_sim.cli import main
from vcan_sim.faults import parse_faults
from vcan_sim.frames import ECU_SIGNALS, build_packers, load_database
from vcan_sim.ideal import TRUTH_COLUMNS
from vcan_sim.live import LiveRunner
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour

DB = load_database()


@pytest.mark.parametrize(
    "args",
    [
        ["--scenario", "nope", "--log", "x.log"],
        ["--duration", "-5", "--log", "x.log"],
        ["--duration", "0", "--log", "x.log"],
        ["--duration", "nan", "--log", "x.log"],
        ["--duration", "abc", "--log", "x.log"],
        ["--fault", "drop:ENG_1", "--log", "x.log"],
        ["--fault", "drop:XYZ:0.1", "--log", "x.log"],
        ["--fault", "checksum:ABS_1:12-10", "--log", "x.log"],
        ["--fault", "step:ENG_1.EngSpeed:100", "--log", "x.log"],
        ["--fault", "stuck:ENG_1.Nope@1-2", "--log", "x.log"],
        ["--fault", "noise:MOT_1.MotSpeed:0@1-2", "--log", "x.log"],
        ["--fault", "spoof:ENG_1:1000@1-2", "--log", "x.log"],
        ["--fault", "spoof:ENG_1:1:EngTrqNetNom@1-2", "--log", "x.log"],
        ["--fault", "reorder:XYZ@1-2", "--log", "x.log"],
        ["--c-true", "abc", "--log", "x.log"],
        ["--c-true", "1:2:3", "--log", "x.log"],
        ["--c-true", "-1", "--log", "x.log"],
        ["--seed", "-1", "--log", "x.log"],
        ["--seed", "1.5", "--log", "x.log"],
        ["--noise", "-1", "--log", "x.log"],
        ["--grade-percent", "abc", "--log", "x.log"],
        ["--grade-percent", "5:1,2:3", "--log", "x.log"],
        ["--payload-kg", "-10", "--log", "x.log"],
        ["--gearbox-efficiency", "1.2", "--log", "x.log"],
        ["--clock-skew-ppm", "-5", "--log", "x.log"],
        ["--clock-skew-ppm", "nan", "--log", "x.log"],
        ["--interface", "pcan"],
        ["--bogus"],
        [],
        ["--log", "/nonexistent-dir/x.log"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    args: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("vcan-sim: error: "), err
    assert not (tmp_path / "x.log").exists()


def test_console_script_bad_input_no_traceback() -> None:
    exe = Path(sys.executable).with_name("vcan-sim")
    proc = subprocess.run(
        [str(exe), "--scenario", "nope", "--log", os.devnull], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("vcan-sim: error: unknown scenario 'nope'")
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_offline_run_writes_log_and_truth_and_prints_speed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, truth = tmp_path / "run.log", tmp_path / "truth.csv"
    assert main(["--duration", "3", "--seed", "2", "--log", str(log), "--truth", str(truth)]) == 0
    err = capsys.readouterr().err
    assert "x real time" in err and "1800 frames" in err
    lines = log.read_text().splitlines()
    assert len(lines) == 1800
    rows = truth.read_text().splitlines()
    assert rows[0].split(",") == list(TRUTH_COLUMNS)
    assert len(rows) == 1 + 300
    assert [float(r.split(",")[0]) for r in rows[1:4]] == [0.0, 0.01, 0.02]


def test_clock_skew_option_plays_a_skewed_log(tmp_path: Path) -> None:
    """`--clock-skew-ppm` reaches the ECUs: the same seed gives another log, the frame count stays."""
    logs = []
    for ppm in ("0", "3000"):
        log = tmp_path / f"skew{ppm}.log"
        assert main(["--duration", "3", "--seed", "2", "--clock-skew-ppm", ppm, "--log", str(log)]) == 0
        logs.append(log.read_text().splitlines())
    assert logs[0] != logs[1]
    assert abs(len(logs[0]) - len(logs[1])) <= 6  # a skew of 0.3 % moves a frame or so per message


def test_channel_and_epoch_options(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    assert main(["--duration", "1", "--log", str(log), "--channel", "can7", "--epoch", "1436509052"]) == 0
    t_us, channel, _, _ = parse_line(log.read_text().splitlines()[0])
    assert channel == "can7" and 1436509052_000_000 <= t_us < 1436509053_000_000


def test_paper_offline_speed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The 60 s paper scenario offline: the figure is printed (the wall clock is not asserted)."""
    assert main(["--scenario", "paper", "--log", str(tmp_path / "paper.log")]) == 0
    err = capsys.readouterr().err
    with capsys.disabled():
        sys.stderr.write("\n" + err)
    factor = float(err.split("(")[1].split("x real time")[0])
    assert factor > 0.0


def _compensator(bus: can.BusABC, stop: threading.Event, seen: list[int]) -> None:
    """A stand-in for the daemon: answers each ENG_1 with a TQC_1."""
    tqc = DB.get_message_by_name("TQC_1")
    while not stop.is_set():
        msg = bus.recv(timeout=0.01)
        if msg is None:
            continue
        seen.append(msg.arbitration_id)
        if msg.arbitration_id == 0x100:
            data = tqc.encode(
                {
                    "CHat": 1.0,
                    "EngTrqNetComp": 0.0,
                    "EstState": 1,
                    "EstReason": 4,
                    "Excitation": 0,
                    "Frozen": 0,
                    "AliveCounter": 0,
                    "Checksum": 0,
                }
            )
            bus.send(can.Message(arbitration_id=tqc.frame_id, data=data, is_extended_id=False))


class ClockBus:
    """A bus on a fake clock, s: `recv(timeout)` lets the time pass up to the next reply due (or all of
    `timeout`); each ENG_1 sent is answered by a TQC_1 `reply_after_s` later."""

    def __init__(self, reply_after_s: float = 0.001) -> None:
        self.now_s = 1000.0
        self.reply_after_s = reply_after_s
        self.sent: list[tuple[float, int]] = []
        self.payloads: list[bytes] = []
        self.replies: list[tuple[float, can.Message]] = []
        self.on_send: list[Callable[[float], None]] = []
        self.tqc1 = can.Message(arbitration_id=0x300, data=bytes(8), is_extended_id=False)

    def clock(self) -> float:
        return self.now_s

    def recv(self, timeout: float) -> can.Message | None:
        if self.replies and self.replies[0][0] <= self.now_s + timeout:
            t_s, msg = self.replies.pop(0)
            self.now_s = max(self.now_s, t_s)
            return msg
        self.now_s += timeout
        return None

    def send(self, msg: can.Message) -> None:
        self.sent.append((self.now_s, msg.arbitration_id))
        self.payloads.append(bytes(msg.data))
        if msg.arbitration_id == 0x100:
            self.replies.append((self.now_s + self.reply_after_s, self.tqc1))
        for hook in self.on_send:
            hook(self.now_s)


def _paper_frames(duration_s: float) -> list[tuple[int, int, bytes]]:
    """The frames (µs, id, data) a live run of the paper scenario sends, with seed 3."""
    from vcan_sim.stream import FrameStream

    sim = build_simulation(ScenarioConfig("paper", duration_s=duration_s))
    return list(FrameStream(sim, build_packers(DB), EcuBehaviour(seed=3)).frames(duration_s))


def test_live_runner_sends_each_frame_at_its_due_time_on_its_clock() -> None:
    bus = ClockBus()
    log = io.StringIO()
    sim = build_simulation(ScenarioConfig("paper", duration_s=1.0))
    runner = LiveRunner(
        bus, sim, build_packers(DB), EcuBehaviour(seed=3), 1.0, threading.Event(), log, clock=bus.clock
    )
    stats = runner.run()
    expected = _paper_frames(1.0)
    assert [(round((t - 1000.0) * 1e6), i) for t, i in bus.sent] == [(t, i) for t, i, _ in expected]
    assert stats.sent == 600 and stats.send_errors == 0 and not stats.stopped
    assert stats.late_frames == 0 and stats.max_lag_s < 1e-9  # the clock moved only while it waited
    assert bus.now_s == pytest.approx(1001.0)  # and it played for its duration, no longer
    # every reply logged as received, at its time on the clock
    assert stats.received == {0x300: 100}
    lines = [parse_line(line) for line in log.getvalue().splitlines()]
    assert len(lines) == 700 and [t for t, *_ in lines] == sorted(t for t, *_ in lines)
    assert [i for _, _, i, _ in lines].count(0x300) == 100


def test_live_runner_plays_the_campaigns_faults_as_an_offline_run(tmp_path: Path) -> None:
    """The faults apply where the frames are made: live, the same frames as offline, at their times."""
    faults = [
        "step:ENG_1.EngTrqNetNom:20@0.2-0.6",
        "spike:MOT_1.MotSpeed:300:0.1@0.2-0.8",
        "duplicate:HCU_1@0.3-0.5",
        "reorder:ABS_1@0.4-0.7",
        "spoof:ENG_1:10:tracked:EngTrqNetNom=2@0.5-0.9",
        "drop:ENG_2:0.3",
    ]
    config = EcuBehaviour(seed=3, faults=parse_faults(faults, tuple(ECU_SIGNALS)))
    log = tmp_path / "offline.log"
    args = ["--duration", "1", "--seed", "3", "--log", str(log)]
    assert main([*args, *itertools.chain(*(("--fault", f) for f in faults))]) == 0
    offline = [
        (t - DEFAULT_EPOCH_S * 1_000_000, i, d)
        for t, _, i, d in map(parse_line, log.read_text().splitlines())
    ]
    bus = ClockBus()
    sim = build_simulation(ScenarioConfig("paper", duration_s=1.0))
    runner = LiveRunner(bus, sim, build_packers(DB), config, 1.0, threading.Event(), clock=bus.clock)
    stats = runner.run()
    live = [(round((t - 1000.0) * 1e6), i, d) for (t, i), d in zip(bus.sent, bus.payloads, strict=True)]
    assert live == offline
    kept = sum(1 for _, i, _ in offline if i == 0x101)  # ENG_2, 30 % dropped
    assert 50 < kept < 95
    # 600 ECU frames, 20 HCU_1 copies, the spoofer's 400 (one per ms for 0.4 s), the ENG_2 dropped
    assert stats.sent == len(offline) == 600 + 20 + 400 - (100 - kept)
    assert sum(1 for _, i, _ in offline if i == 0x100) == 100 + 400


def test_live_runner_stops_on_the_event() -> None:
    bus = ClockBus()
    stop = threading.Event()
    bus.on_send.append(lambda t_s: stop.set() if t_s >= 1000.3 else None)
    sim = build_simulation(ScenarioConfig("paper"))
    runner = LiveRunner(bus, sim, build_packers(DB), EcuBehaviour(), 60.0, stop, clock=bus.clock)
    stats = runner.run()
    assert stats.stopped
    # the frame that set the event was the last: the runner looks at the event before each wait
    assert stats.sent == len(bus.sent) and bus.sent[-1][0] >= 1000.3 > bus.sent[-2][0]
    assert bus.now_s < 1000.3 + 0.011


def test_live_runner_logs_all_traffic_on_a_virtual_bus() -> None:
    channel = "vcan-sim-test-live"
    sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    stop = threading.Event()
    seen: list[int] = []
    peer_thread = threading.Thread(target=_compensator, args=(peer, stop, seen))
    peer_thread.start()
    log = io.StringIO()
    try:
        sim = build_simulation(ScenarioConfig("paper", duration_s=1.0))
        runner = LiveRunner(
            sim_bus, sim, build_packers(DB), EcuBehaviour(seed=3), 1.0, threading.Event(), log
        )
        stats = runner.run()
        # the peer is a thread of a possibly busy machine: let it take every frame before it stops
        deadline = time.monotonic() + 60.0
        while seen.count(0x100) < 100 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        peer_thread.join(60.0)
        sim_bus.shutdown()
        peer.shutdown()
    assert stats.sent == 600 and stats.send_errors == 0 and not stats.stopped
    assert seen.count(0x100) == 100
    # how many answers came back while the runner ran depends on the machine; each one is logged
    assert stats.received.get(0x300, 0) > 0
    ids = [parse_line(line)[2] for line in log.getvalue().splitlines()]
    assert ids.count(0x300) == stats.received[0x300]
    assert len(ids) == 600 + stats.received[0x300]
    times = [parse_line(line)[0] for line in log.getvalue().splitlines()]
    assert times == sorted(times)


def test_live_runner_in_a_thread_stops_on_the_event() -> None:
    bus = can.Bus(interface="virtual", channel="vcan-sim-test-stop", receive_own_messages=False)
    stop = threading.Event()
    try:
        sim = build_simulation(ScenarioConfig("paper"))
        runner = LiveRunner(bus, sim, build_packers(DB), EcuBehaviour(), 60.0, stop)
        thread = threading.Thread(target=runner.run)
        thread.start()
        deadline = time.monotonic() + 30.0  # a deadline, not a measure
        while runner.stats.sent == 0 and time.monotonic() < deadline:
            time.sleep(0.001)
        stop.set()
        thread.join(30.0)  # a deadline: it ends within MAX_WAIT_S of the event when the machine is idle
        assert not thread.is_alive()
    finally:
        bus.shutdown()
    assert runner.stats.stopped and 0 < runner.stats.sent < 6000  # not the 60 s it was given


def test_live_command_line_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    log = tmp_path / "live.log"
    exe = Path(sys.executable).with_name("vcan-sim")
    proc = subprocess.Popen(
        [str(exe), "--interface", "virtual", "--channel", "vcan-sim-test-cli", "--log", str(log)],
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and not (log.exists() and log.read_bytes().count(b"\n") > 50):
        time.sleep(0.05)  # the log fills once the runner plays (signal handlers are in place by then)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "(stopped)" in err and "Traceback" not in err
    lines = log.read_text().splitlines()
    assert len(lines) > 50
    parse_line(lines[-1])  # the log is complete up to its last line


# -- vcan-sim attack: the live attacker as a first-word subcommand ------------------------------------


def test_attack_help_is_the_attackers(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["attack", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: vcan-sim attack ") and "--track-counter" in out and "--mode" in out


def test_simulator_help_names_the_attacker(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: vcan-sim [-h] [--scenario NAME]") and "vcan-sim attack" in out


@pytest.mark.parametrize(
    ("args", "error"),
    [
        (["attack"], "the following arguments are required: -i/--interface"),
        (["attack", "--interface", "virtual", "--message", "NOPE"], "--message 'NOPE': not in"),
        (["attack", "--interface", "virtual", "--rate", "0"], "--rate must lie in (0, 100]"),
        (["attack", "--interface", "virtual", "--scenario", "paper"], "unrecognized arguments: --scenario"),
    ],
)
def test_attack_bad_input_is_one_line_of_the_attacker_and_exit_2(
    args: list[str], error: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("vcan-sim attack: error: ") and error in err, err


@pytest.mark.parametrize("args", [["--duration", "1", "attack"], ["--scenario", "attack", "--log", "x.log"]])
def test_attack_elsewhere_than_first_is_the_simulators_input(
    args: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Only the first word selects the attacker: the simulator's command lines keep their meaning."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("vcan-sim: error: ") and err.count("\n") == 1, err


def test_console_script_runs_the_attacker() -> None:
    exe = Path(sys.executable).with_name("vcan-sim")
    proc = subprocess.run([str(exe), "attack", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("usage: vcan-sim attack "), proc.stderr
    proc = subprocess.run(
        [str(exe), "attack", "--interface", "virtual", "--duration", "-1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr == (
        "vcan-sim attack: error: --duration must be a positive number of seconds\n"
    )


def test_without_argv_the_command_line_is_read_from_sys_argv(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "run.log"
    monkeypatch.setattr(sys, "argv", ["vcan-sim", "--duration", "1", "--log", str(log)])
    assert main() == 0 and len(log.read_text().splitlines()) == 600
    monkeypatch.setattr(sys, "argv", ["vcan-sim", "attack", "--help"])
    with pytest.raises(SystemExit) as info:
        main()
    assert info.value.code == 0 and capsys.readouterr().out.startswith("usage: vcan-sim attack ")
