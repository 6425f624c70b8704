"""The machine-stall probe of `bench hil`: the interval arithmetic, the probe process, the bench's
bookkeeping of late steps and overruns."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from torquecomp_tools.bench import stalls
from torquecomp_tools.bench.hil import LATE_STEP_S, Probe
from torquecomp_tools.bench.stalls import Stall, StallProbe


def _stalls(*spans: tuple[float, float]) -> list[Stall]:
    return [Stall(cpu, a, b, None) for cpu, (a, b) in enumerate(spans)]


def test_merged_joins_overlapping_stalls_of_different_cpus() -> None:
    s = _stalls((5.0, 6.0), (1.0, 2.0), (1.5, 3.0), (3.0, 3.5), (1.2, 1.4))
    assert stalls.merged(s) == [(1.0, 3.5), (5.0, 6.0)]


def test_count_overlapping_needs_shared_time() -> None:
    s = _stalls((1.0, 2.0), (5.0, 6.0))
    intervals = [
        (0.0, 0.9),  # before: no
        (0.5, 1.1),  # into the first: yes
        (1.2, 1.3),  # inside: yes
        (1.9, 4.0),  # out of the first: yes
        (2.0, 5.0),  # between, touching both ends only: no
        (4.0, 7.0),  # around the second: yes
        (6.5, 7.0),  # after: no
    ]
    assert stalls.count_overlapping(intervals, s) == 4
    assert stalls.count_overlapping(intervals, s, weights=[1, 2, 3, 4, 5, 6, 7]) == 2 + 3 + 4 + 6
    assert stalls.count_overlapping(intervals, []) == 0


def test_covered_share_counts_the_union_within_the_window() -> None:
    s = _stalls((1.0, 2.0), (1.5, 2.5), (9.0, 12.0))
    assert stalls.covered_share(s, 0.0, 10.0) == pytest.approx((1.5 + 1.0) / 10.0)
    assert stalls.covered_share([], 0.0, 10.0) == 0.0


def test_expected_by_chance_is_the_probability_of_meeting_a_stall() -> None:
    # two spans covering 0.2 s of 10 s; an interval of 0.1 s meets them with probability
    # (0.2 + 2 x 0.1) / 10 = 0.04
    s = _stalls((1.0, 1.1), (5.0, 5.1))
    assert stalls.expected_by_chance([(0.0, 0.1)] * 5, s, 0.0, 10.0) == pytest.approx(5 * 0.04)
    assert stalls.expected_by_chance([(0.0, 0.1)], s, 0.0, 10.0, weights=[3]) == pytest.approx(0.12)
    # checked by placing the interval at every position of a fine grid over 9.9 s of start times
    grid = [(k * 0.001, k * 0.001 + 0.1) for k in range(9900)]
    chance = stalls.expected_by_chance([(0.0, 0.1)], s, 0.0, 9.9)
    assert stalls.count_overlapping(grid, s) / len(grid) == pytest.approx(chance, rel=0.01)


def test_summary_windows_and_counts() -> None:
    reports = [
        stalls.ProbeReport(
            0, True, 100, 0.0, 10.0, [Stall(0, 1.0, 1.02, 2), Stall(0, 20.0, 20.1, 0)], 0, 0.1
        ),
        stalls.ProbeReport(1, True, 100, 0.0, 10.0, [Stall(1, 3.0, 3.003, 0)], 0, 0.3),
    ]
    late = [(1.01, 1.015), (4.0, 4.002), (11.0, 11.01)]  # the last is outside the window
    overruns = [(0.99, 1.03, 2), (2.99, 3.01, 4), (6.0, 6.02, 1)]
    m = stalls.summary(reports, 0.0, 10.0, late, overruns)
    assert m["count"] == 2 and m["with_steal"] == 1 and m["over_10ms"] == m["over_10ms_with_steal"] == 1
    assert m["max_ms"] == pytest.approx(20.0)
    assert m["time_share"] == pytest.approx(0.023 / 10.0)
    assert (m["late_steps"], m["late_steps_in_stall"]) == (2, 1)
    assert (m["overruns"], m["overruns_in_stall"], m["overruns_in_stall_over_10ms"]) == (7, 6, 2)
    # one stall over 10 ms (20 ms) in 10 s: a span of L s meets it with p = (0.02 + L) / 10, times its weight
    assert m["overruns_in_stall_over_10ms_by_chance"] == pytest.approx(2 * 0.006 + 4 * 0.004 + 1 * 0.004)
    assert m["realtime"] is True and m["cpus"] == [0, 1]
    assert m["probe_cpu_share"] == pytest.approx(0.02)


def test_the_probe_process_records_a_stall_it_is_put_through() -> None:
    """The probe is stopped (SIGSTOP) for 80 ms: it reports a stall covering that time."""
    cpu = min(os.sched_getaffinity(0))
    probe = StallProbe([cpu])
    probe.start()
    try:
        assert probe.wait_ready()
        time.sleep(0.1)  # some wake-ups before the stop
        (pid,) = probe.pids
        t_stop = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        t_stopped = time.monotonic()  # the probe is stopped from here on (SIGSTOP cannot be caught)
        time.sleep(0.08)
        t_cont = time.monotonic()
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.1)
    finally:
        (report,) = probe.stop()
    assert report.cpu == cpu and report.wakeups > 0
    assert report.cpu_s > 0  # its CPU share is the bench's figure to print, not a test's
    assert report.start_s < t_stop and report.end_s > t_cont
    # the stall: from the last wake-up before the stop to the first after it; however loaded the
    # machine, it starts before the probe was stopped and ends after it was let go
    covering = [s for s in report.stalls if s.start_s <= t_stopped and s.end_s >= t_cont]
    assert len(covering) == 1


def test_the_step_hook_books_late_steps_and_missed_periods() -> None:
    period = 0.01
    timing = SimpleNamespace(samples=[0.0] * 8, index=0)
    daemon = SimpleNamespace(timing=timing, config=SimpleNamespace(loop=SimpleNamespace(period_s=period)))
    daemon.last_rx_s = -1.0
    hook = Probe([daemon], c_true=0.77, verbose=False)
    comp = SimpleNamespace(estimator=None)

    def step(t_s: float, late_s: float) -> None:
        timing.samples[timing.index] = late_s
        timing.index = (timing.index + 1) % len(timing.samples)
        hook(comp, t_s)

    step(100.00, 0.0002)
    step(100.01, 0.0015)  # late
    step(100.04, 0.0001)  # 100.02 and 100.03 missed
    step(100.05, LATE_STEP_S / 2)
    assert hook.late_steps == [(100.01, pytest.approx(100.0115))]
    assert hook.overruns == [(100.01, pytest.approx(100.0401), 2)]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False


def test_a_probe_ends_when_the_bench_that_started_it_is_killed() -> None:
    cpu = min(os.sched_getaffinity(0))
    bench = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from torquecomp_tools.bench.stalls import StallProbe\n"
            f"p = StallProbe([{cpu}]); p.start(); print(p.pids[0], flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        pid = int(bench.stdout.readline())
        time.sleep(0.5)
        assert _alive(pid)
    finally:
        bench.kill()
        bench.wait()
    # it ends within 0.1 s of its own check; the deadline only bounds a loaded machine's start-up
    deadline = time.monotonic() + 60.0
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)


def test_a_probe_whose_bench_died_before_it_started_ends_too() -> None:
    """The bench names itself as the parent: a probe orphaned while it was still starting (its
    parent already init or a subreaper when it first looks) ends as well."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a process id that is no one's parent now
    probe = subprocess.Popen(
        [
            *(sys.executable, "-m", "torquecomp_tools.bench.stalls"),
            *("--cpu", str(min(os.sched_getaffinity(0))), "--parent", str(gone.pid)),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        probe.wait(timeout=60.0)
    finally:
        probe.kill()
    assert probe.returncode == 1  # orphaned: no report
    assert probe.stdout is not None and probe.stdout.read() in ("", "probing\n")  # and no report
