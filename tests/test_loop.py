"""The fixed-step loop: absolute schedule, replay ordering and determinism, no steady-state allocation."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from firmware_py.logs import LogStats, read_frames
from firmware_py.loop import CompensatorLoop, NullSink, Schedule, replay_frames
from firmware_py.replay import RecordingLoop, run_replay
from firmware_py.wiring import build_compensator
from tests.conftest import ROOT
from tests.isolated import in_own_process
from torquecomp_tools.bench.alloc import AllocationProbe, decode_and_step


@pytest.fixture(scope="module")
def paper_log(tmp_path_factory) -> str:
    """60 s of the paper scenario, true C 0.77, as vcan-sim writes it."""
    path = tmp_path_factory.mktemp("logs") / "paper.log"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "vcan_sim.cli",
            "--scenario",
            "paper",
            "--c-true",
            "0.77",
            "--seed",
            "3",
            "--log",
            str(path),
        ],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return str(path)


def test_schedule_keeps_the_grid_and_counts_overruns() -> None:
    s = Schedule(100.0, 0.01)
    assert s.next_s == pytest.approx(100.01)
    s.advance(100.0105)  # on time
    assert s.next_s == pytest.approx(100.02) and s.overruns == 0
    s.advance(100.0451)  # the step due at 100.02 ended at 100.0451: 100.03 and 100.04 are missed
    assert s.overruns == 2
    assert s.next_s == pytest.approx(100.05)
    s.advance(100.0501)
    assert s.next_s == pytest.approx(100.06)  # no drift after an overrun
    for _ in range(10_000):
        s.advance(s.next_s + 0.001)
    assert s.next_s == pytest.approx(100.06 + 100.0, abs=1e-9)


class CountingEstimatorLoop(CompensatorLoop):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.times: list[float] = []
        self.frames_before: list[int] = []

    def step(self, t_s: float) -> None:
        self.times.append(t_s)
        self.frames_before.append(sum(rx.accepted for rx in self.codec.rx.values()))
        super().step(t_s)


def test_replay_steps_on_the_log_grid(shipped_config, build_frame) -> None:
    comp = build_compensator(shipped_config, NullSink(), loop_class=CountingEstimatorLoop)
    loop = comp.loop
    assert isinstance(loop, CountingEstimatorLoop)
    frames = []
    for i in range(5):
        key, data = build_frame("ENG_1", {"EngSpeed": 1000.0}, i)
        frames.append((10.0 + 0.01 * i + 0.004, key, data))
    jumps = replay_frames(loop, frames)
    assert jumps == 0
    assert loop.times == pytest.approx([10.014, 10.024, 10.034, 10.044, 10.054])
    assert loop.frames_before == [1, 2, 3, 4, 5]  # each step saw exactly the frames before its time


def test_replay_jumps_over_long_gaps(shipped_config, build_frame) -> None:
    comp = build_compensator(shipped_config, NullSink(), loop_class=CountingEstimatorLoop)
    key, data = build_frame("ENG_1", {"EngSpeed": 1000.0}, 0)
    key2, data2 = build_frame("ENG_1", {"EngSpeed": 1000.0}, 1)
    jumps = replay_frames(comp.loop, [(0.0, key, data), (3600.0, key2, data2)])
    assert jumps == 1
    assert len(comp.loop.times) == 3  # not 360,000
    assert comp.codec.per_message()["ENG_1"]["timeouts"] == 1


def test_replay_is_deterministic(shipped_config, paper_log) -> None:
    a = run_replay(shipped_config, paper_log, record=True)
    b = run_replay(shipped_config, paper_log, record=True)
    assert isinstance(a.compensator.loop, RecordingLoop) and isinstance(b.compensator.loop, RecordingLoop)
    assert a.compensator.loop.columns["c_hat"] == b.compensator.loop.columns["c_hat"]
    assert a.compensator.estimator.c_hat == b.compensator.estimator.c_hat
    assert a.summary()["steps"] == 6000


def test_replay_cli_writes_out_dir(tmp_path, paper_log) -> None:
    import json

    out = tmp_path / "out"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "firmware_py.cli",
            "replay",
            paper_log,
            "--out",
            str(out),
            "--json",
            "--c0",
            "1.0",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    for key in ("frames", "steps", "c_hat_final", "state_final", "adapting_steps", "rejected", "elapsed_s"):
        assert key in summary
    assert summary["frames"] == 36000 and summary["steps"] == 6000
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,c_hat,compensated_torque_nm") and len(rows) == 6001
    frames = list(read_frames(out / "output.log", LogStats()))
    assert len(frames) == 6000 + 600 + 600  # TQC_1 every 10 ms, TQC_2 and TQC_3 every 100 ms
    assert abs(float(rows[-1].split(",")[1]) - summary["c_hat_final"]) < 1e-6


def test_replay_cli_rejects_bad_options(paper_log) -> None:
    for args, text in ((["--law", "nope"], "--law"), (["--c0", "9"], "--c0")):
        result = subprocess.run(
            [sys.executable, "-m", "firmware_py.cli", "replay", paper_log, *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
        assert result.returncode == 2 and text in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1


def _periods(paper_log: str) -> list[list[tuple[float, int, bytes]]]:
    frames = list(read_frames(paper_log, LogStats()))
    periods = [frames[i : i + 6] for i in range(0, len(frames), 6)]
    assert len(periods) == 6000 and 6000 % 16 == 0  # alive counters continue across the wrap-around
    return periods


@in_own_process
def test_steady_state_step_allocates_nothing(shipped_config, paper_log) -> None:
    """100,000 `CompensatorLoop.step` calls (estimator, timeouts, output encoding; decoding excluded).

    The measurement record is driven period by period with the values the codec decoded from a
    real log and their receive times (the floats those create are freed at once), and the
    messages are kept fresh and current by a timeout and a lateness that never expire, so the
    step exercises adaptation, not only holding.
    """
    import dataclasses

    from firmware_py.measurement import QUANTITY_UNITS, SAMPLE_TIMES

    contract = dataclasses.replace(shipped_config.contract, timeout_multiple=1e9, late_multiple=1e9)
    config = dataclasses.replace(shipped_config, contract=contract)
    comp = build_compensator(config, NullSink())
    names = tuple(QUANTITY_UNITS)
    times = tuple(SAMPLE_TIMES)
    m = comp.codec.measurement
    snapshots = []
    for period in _periods(paper_log):
        for t_s, key, data in period:
            comp.codec.decode(key, data, t_s)
        # the receive times as ages within the period (the aligner places each sample by them)
        start = period[0][0]
        snapshots.append(
            (tuple(getattr(m, name) for name in names), tuple(getattr(m, name) - start for name in times))
        )
    step = comp.loop.step
    position = [0]
    base = 1_700_000_000.0

    def run(count: int) -> None:
        k = position[0]
        for _ in range(count):
            values, ages = snapshots[k % 6000]
            for i in range(len(names)):
                setattr(m, names[i], values[i])
            t_s = base + 0.01 * (k + 1)
            for i in range(len(times)):
                setattr(m, times[i], t_s - 0.01 + ages[i])
            k += 1
            step(t_s)
        position[0] = k

    probe = AllocationProbe()
    current0, peak0, current1, peak1 = probe.measure(run, 96_000)
    assert position[0] - 12_000 >= 100_000
    assert comp.estimator.adapting_steps > 3 * 3000  # adapted in every pass over the log
    assert probe.collections == []
    assert current1 <= current0, (current0, current1)
    assert peak1 <= peak0, (peak0, peak1)


@in_own_process
def test_decoding_and_stepping_allocate_nothing(shipped_config, paper_log) -> None:
    """18,000 periods of the whole loop: six frames decoded, one step, output frames encoded."""
    periods = _periods(paper_log)
    comp = build_compensator(shipped_config, NullSink())
    probe = AllocationProbe()
    current0, peak0, current1, peak1 = probe.measure(decode_and_step(comp, periods), 12_000)
    assert comp.estimator.adapting_steps > 0
    assert comp.codec.rejected_total() == 0
    assert probe.collections == []
    assert current1 <= current0, (current0, current1)
    assert peak1 <= peak0, (peak0, peak1)


class ListSink:
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes, float]] = []

    def send(self, arbitration_id: int, is_extended: bool, data: bytearray, t_s: float) -> bool:
        self.frames.append((arbitration_id, bytes(data), t_s))
        return True


def test_diagnostic_frame_carries_current_counts(shipped_config, build_frame) -> None:
    sink = ListSink()
    comp = build_compensator(shipped_config, sink)
    key, data = build_frame("MOT_1", {"MotSpeed": 100.0}, 0, corrupt=True)
    for k in range(25):
        if k in (3, 12, 13):
            comp.codec.decode(key, data, 0.01 * k)  # three checksum rejections
        comp.loop.step(0.01 * (k + 1))
    db = comp.codec.dbc
    diag = [(t, db.decode_message(i, d)["RejectedFrames"]) for i, d, t in sink.frames if i == 0x301]
    assert [round(t, 2) for t, _ in diag] == [0.01, 0.11, 0.21]
    assert [n for _, n in diag] == [0, 1, 3]
    assert sum(1 for i, _, _ in sink.frames if i == 0x300) == 25


@pytest.mark.parametrize("t_s", [1e30, math.inf, math.nan])
def test_replay_refuses_a_grid_that_cannot_advance(t_s: float) -> None:
    """Past about 1e14 s adding 10 ms no longer changes a double: the grid would stop (it hung).
    Run in a child process, so that a regression fails on its time limit instead of hanging."""
    code = (
        "import sys\n"
        "from firmware_py.config import default_config_path, load_config\n"
        "from firmware_py.loop import NullSink, replay_frames\n"
        "from firmware_py.wiring import build_compensator\n"
        "comp = build_compensator(load_config(default_config_path()), NullSink())\n"
        f"frames = [(float({str(t_s)!r}), 0x7FF, bytes(8))] * 3\n"
        "try:\n"
        "    replay_frames(comp.loop, frames)\n"
        "except ValueError as exc:\n"
        "    print(exc)\n"
        "    sys.exit(3)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    assert "replay grid" in result.stdout
