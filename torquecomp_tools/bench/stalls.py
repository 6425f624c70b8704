"""Stalls of the machine itself, seen from outside the bench's process.

A real-time bench on a shared virtual machine is late for one of two reasons: its own process
(the GIL, the flood, the collector) or the machine (the hypervisor giving the vCPU to another
guest, the kernel busy with interrupts). `StallProbe` tells them apart. One small process per CPU,
pinned to it at the highest SCHED_FIFO priority where the kernel allows it, sleeps 1 ms at a time
and records every wake-up that comes more than `STALL_THRESHOLD_S` after the previous one. Nothing
in the guest but the kernel keeps such a process from running that long, so what it records is the
machine's; the CPU's steal counter (/proc/stat, in ticks of 1/USER_HZ) read around each stall
says whether the hypervisor took the time. Without real-time priority (not root, no
CAP_SYS_NICE) the probe still runs, and says so: its stalls then include the guest's scheduling.

Times are CLOCK_MONOTONIC (`time.monotonic`), shared by all processes, so the bench matches the
probe's stalls against its own late steps (`count_overlapping`).

Run alone: ``python -m torquecomp_tools.bench.stalls --cpu N [--parent PID]`` prints ``probing``
once it probes, probes until SIGTERM or SIGINT, then prints one JSON object (`ProbeReport`
fields) on standard output; it exits by itself, status 1, within 0.1 s of its parent's end (a
killed bench leaves no real-time process behind).
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

#: The probe's sleep, s.
PROBE_SLEEP_S = 0.001
#: A wake-up this long after the previous one is a stall, s (a 1 ms sleep returns in about 1.06 ms).
STALL_THRESHOLD_S = 0.002
#: The steal counter is read every this many wake-ups (10 ms), so each stall has a reading before it.
STEAL_READ_EVERY = 10
#: At most this many stalls are kept per CPU; more are counted in `stalls_dropped`.
MAX_STALLS = 100_000
#: What a probe process prints once it probes (its report, one JSON line, follows at the end).
READY_LINE = "probing\n"
#: How long `StallProbe.wait_ready` waits by default, s (an interpreter's start on a loaded machine).
READY_TIMEOUT_S = 60.0
#: The probe process checks every this many wake-ups (0.1 s) that its parent still runs.
PARENT_CHECK_EVERY = 100


class Stall(NamedTuple):
    """A time the probe on `cpu` did not run: from its last wake-up to the next, monotonic s."""

    cpu: int
    start_s: float
    end_s: float
    #: steal ticks of the CPU from the last reading before the stall to its end (None: unknown).
    steal_ticks: int | None


@dataclass(frozen=True, slots=True)
class ProbeReport:
    """What one probe process saw."""

    cpu: int
    realtime: bool
    wakeups: int
    start_s: float
    end_s: float
    stalls: list[Stall]
    stalls_dropped: int
    #: CPU time the probe itself used, its start-up included, s
    cpu_s: float


def _steal_reader(cpu: int) -> Callable[[], int | None]:
    """A function returning the steal ticks of `cpu` from /proc/stat, or None where unknown."""
    try:
        f = open("/proc/stat", "rb", buffering=0)  # noqa: SIM115 (held open for the probe's life)
    except OSError:
        return lambda: None
    tag = f"cpu{cpu} ".encode()

    def read() -> int | None:
        f.seek(0)
        for line in f.read().splitlines():
            if line.startswith(tag):
                fields = line.split()
                return int(fields[8]) if len(fields) > 8 else None
        return None

    return read


def probe(
    cpu: int,
    stop: Callable[[], bool],
    clock: Callable[[], float] = time.monotonic,
    on_start: Callable[[], None] | None = None,
) -> ProbeReport:
    """Probe `cpu` until `stop()` is true; the calling process is pinned and made real-time.

    `on_start` is called once the probing has begun (the probe process says "probing" then)."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(os.sched_get_priority_max(os.SCHED_FIFO)))
        realtime = True
    except (OSError, AttributeError):
        realtime = False
    steal = _steal_reader(cpu)
    sleep = time.sleep
    stalls: list[Stall] = []
    dropped = 0
    wakeups = 0
    steal_before = steal()
    start = prev = clock()
    if on_start is not None:
        on_start()
    while not stop():
        sleep(PROBE_SLEEP_S)
        now = clock()
        wakeups += 1
        if now - prev > STALL_THRESHOLD_S:
            steal_after = steal()
            ticks = None if steal_after is None or steal_before is None else steal_after - steal_before
            if len(stalls) < MAX_STALLS:
                stalls.append(Stall(cpu, prev, now, ticks))
            else:
                dropped += 1
            steal_before = steal_after
        elif wakeups % STEAL_READ_EVERY == 0:
            steal_before = steal()
        prev = now
    return ProbeReport(cpu, realtime, wakeups, start, prev, stalls, dropped, time.process_time())


class StallProbe:
    """One probe process per CPU of this process's affinity, from `start()` to `stop()`."""

    def __init__(self, cpus: Iterable[int] | None = None) -> None:
        self.cpus = sorted(cpus if cpus is not None else os.sched_getaffinity(0))
        self._procs: list[subprocess.Popen[str]] = []
        self._ready: set[subprocess.Popen[str]] = set()

    @property
    def pids(self) -> list[int]:
        """The probe processes' ids (for tests that stop one)."""
        return [p.pid for p in self._procs]

    def start(self) -> None:
        """Start the probes; they run until `stop()`."""
        for cpu in self.cpus:
            self._procs.append(
                subprocess.Popen(
                    [
                        *(sys.executable, "-m", "torquecomp_tools.bench.stalls"),
                        *("--cpu", str(cpu), "--parent", str(os.getpid())),
                    ],
                    stdout=subprocess.PIPE,
                    text=True,
                )
            )

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> bool:
        """Wait until every probe has begun probing (or `timeout_s` passed); True if all have."""
        deadline = time.monotonic() + timeout_s
        ready = True
        for proc in self._procs:
            if proc.stdout is None or proc in self._ready:
                continue
            remaining = max(0.0, deadline - time.monotonic())
            if select.select([proc.stdout], [], [], remaining)[0] and proc.stdout.readline() == READY_LINE:
                self._ready.add(proc)
            else:
                ready = False
        return ready

    def stop(self) -> list[ProbeReport]:
        """Stop the probes and collect what they saw (a probe that failed gives no report)."""
        reports = []
        for proc in self._procs:
            proc.send_signal(signal.SIGTERM)
        for proc in self._procs:
            try:
                out, _ = proc.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
                continue
            report = out.strip().rpartition(READY_LINE)[2].strip()  # the JSON follows "probing"
            if proc.returncode == 0 and report:
                reports.append(parse_report(json.loads(report)))
        self._procs = []
        self._ready = set()
        return reports


def parse_report(doc: dict[str, Any]) -> ProbeReport:
    """A probe's JSON output back into a `ProbeReport`."""
    cpu = int(doc["cpu"])
    return ProbeReport(
        cpu=cpu,
        realtime=bool(doc["realtime"]),
        wakeups=int(doc["wakeups"]),
        start_s=float(doc["start_s"]),
        end_s=float(doc["end_s"]),
        stalls=[Stall(cpu, float(a), float(b), None if t is None else int(t)) for a, b, t in doc["stalls"]],
        stalls_dropped=int(doc["stalls_dropped"]),
        cpu_s=float(doc["cpu_s"]),
    )


def merged(stalls: Iterable[Stall]) -> list[tuple[float, float]]:
    """The union of the stalls (any CPU) as sorted, disjoint (start, end) spans, monotonic s."""
    spans: list[tuple[float, float]] = []
    for a, b in sorted((s.start_s, s.end_s) for s in stalls):
        if spans and a <= spans[-1][1]:
            if b > spans[-1][1]:
                spans[-1] = (spans[-1][0], b)
        else:
            spans.append((a, b))
    return spans


def count_overlapping(
    intervals: Sequence[tuple[float, float]], stalls: Iterable[Stall], weights: Sequence[int] | None = None
) -> int:
    """How many of the (start, end) intervals share time with at least one stall (any CPU); with
    `weights`, the sum of the weights of those that do."""
    spans = merged(stalls)
    ends = [b for _, b in spans]
    n = 0
    for k, (a, b) in enumerate(intervals):
        i = bisect.bisect_right(ends, a)  # the first span that ends after the interval starts
        if i < len(spans) and spans[i][0] < b:
            n += 1 if weights is None else weights[k]
    return n


def covered_share(stalls: Iterable[Stall], t0_s: float, t1_s: float) -> float:
    """The share of [t0_s, t1_s] during which at least one CPU was stalled, 0..1."""
    if t1_s <= t0_s:
        return 0.0
    covered = sum(max(0.0, min(b, t1_s) - max(a, t0_s)) for a, b in merged(stalls))
    return covered / (t1_s - t0_s)


def expected_by_chance(
    intervals: Sequence[tuple[float, float]],
    stalls: Iterable[Stall],
    t0_s: float,
    t1_s: float,
    weights: Sequence[int] | None = None,
) -> float:
    """What `count_overlapping` would give if each interval lay at a random time in [t0_s, t1_s].

    An interval of length L meets the union of the stalls if it starts within one of its spans or
    less than L before one: probability (covered time + spans x L) / duration, at most 1.
    """
    if t1_s <= t0_s:
        return 0.0
    spans = [(max(a, t0_s), min(b, t1_s)) for a, b in merged(stalls) if b > t0_s and a < t1_s]
    covered = sum(b - a for a, b in spans)
    return sum(
        min(1.0, (covered + len(spans) * (b - a)) / (t1_s - t0_s)) * (1 if weights is None else weights[k])
        for k, (a, b) in enumerate(intervals)
    )


def summary(
    reports: Sequence[ProbeReport],
    t0_s: float,
    t1_s: float,
    late_steps: Sequence[tuple[float, float]],
    overruns: Sequence[tuple[float, float, int]],
) -> dict[str, Any]:
    """The bench's `machine_stalls` object.

    Args:
        reports: the probes' reports.
        t0_s, t1_s: the run, monotonic s; stalls, steps and overruns outside it are left out.
        late_steps: (deadline, wake-up) of each late step, monotonic s.
        overruns: (deadline served, wake-up after it, periods missed) of each overrun, monotonic s.

    Returns the stalls' count, length and share of the time, and how many late steps and missed
    periods shared time with a stall, against how many would by chance.
    """
    late_steps = [x for x in late_steps if t0_s <= x[0] < t1_s]
    overruns = [x for x in overruns if t0_s <= x[0] < t1_s]
    overrun_spans = [(a, b) for a, b, _ in overruns]
    missed = [n for _, _, n in overruns]
    stalls = [s for r in reports for s in r.stalls if s.end_s > t0_s and s.start_s < t1_s]
    durations = sorted(s.end_s - s.start_s for s in stalls)
    long_stalls = [s for s in stalls if s.end_s - s.start_s > 0.010]
    realtime = bool(reports) and all(r.realtime for r in reports)
    return {
        "realtime": realtime,
        # not real-time, the probe's stalls include the guest's own scheduling
        "priority": "SCHED_FIFO, highest" if realtime else "normal",
        "cpus": [r.cpu for r in reports],
        "sleep_ms": 1000 * PROBE_SLEEP_S,
        "threshold_ms": 1000 * STALL_THRESHOLD_S,
        # what the probe costs: its CPU time over its run, mean of the CPUs
        "probe_cpu_share": sum(r.cpu_s / max(r.end_s - r.start_s, 1e-9) for r in reports)
        / max(len(reports), 1),
        "count": len(stalls),
        "dropped": sum(r.stalls_dropped for r in reports),
        "max_ms": 1000 * durations[-1] if durations else 0.0,
        "over_10ms": sum(d > 0.010 for d in durations),
        "over_10ms_with_steal": sum(s.end_s - s.start_s > 0.010 and bool(s.steal_ticks) for s in stalls),
        "with_steal": sum(bool(s.steal_ticks) for s in stalls),
        "time_share": covered_share(stalls, t0_s, t1_s),
        "late_steps": len(late_steps),
        "late_steps_in_stall": count_overlapping(late_steps, stalls),
        "late_steps_in_stall_by_chance": expected_by_chance(late_steps, stalls, t0_s, t1_s),
        "overruns": sum(missed),
        "overruns_in_stall": count_overlapping(overrun_spans, stalls, missed),
        "overruns_in_stall_by_chance": expected_by_chance(overrun_spans, stalls, t0_s, t1_s, missed),
        "overruns_in_stall_over_10ms": count_overlapping(overrun_spans, long_stalls, missed),
        "overruns_in_stall_over_10ms_by_chance": expected_by_chance(
            overrun_spans, long_stalls, t0_s, t1_s, missed
        ),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torquecomp_tools.bench.stalls", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--cpu", type=int, required=True, help="the CPU to probe")
    parser.add_argument(
        "--parent",
        type=int,
        metavar="PID",
        help="end when this process is no longer the parent (default: the parent at start; a bench "
        "passes its own id, so that one killed while the probe was still starting is seen too)",
    )
    args = parser.parse_args(argv)
    stopped = False

    def stop_handler(signum: int, _frame: object) -> None:
        nonlocal stopped
        stopped = True

    signal.signal(signal.SIGTERM, stop_handler)
    signal.signal(signal.SIGINT, stop_handler)
    parent = args.parent if args.parent is not None else os.getppid()
    calls = 0

    def stop() -> bool:
        # a real-time process must not outlive a bench that was killed: every PARENT_CHECK_EVERY
        # wake-ups it looks whether it has been handed to another parent
        nonlocal calls
        calls += 1
        return stopped or (calls % PARENT_CHECK_EVERY == 0 and os.getppid() != parent)

    def started() -> None:
        sys.stdout.write(READY_LINE)
        sys.stdout.flush()

    r = probe(args.cpu, stop, on_start=started)
    if not stopped:
        return 1  # orphaned: nobody reads the report
    doc = {
        "cpu": r.cpu,
        "realtime": r.realtime,
        "wakeups": r.wakeups,
        "start_s": r.start_s,
        "end_s": r.end_s,
        "stalls": [[s.start_s, s.end_s, s.steal_ticks] for s in r.stalls],
        "stalls_dropped": r.stalls_dropped,
        "cpu_s": r.cpu_s,
    }
    json.dump(doc, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
