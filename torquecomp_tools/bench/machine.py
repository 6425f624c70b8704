"""What machine a benchmark ran on (for the Results tables), running a bench's work on its cores,
and writing a bench's JSON result."""

from __future__ import annotations

import json
import multiprocessing
import os
import platform
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_info() -> dict[str, Any]:
    """CPU model, core count, Python and library versions, and the load average at the time."""
    import can
    import cantools
    import numpy

    load = os.getloadavg() if hasattr(os, "getloadavg") else (0.0, 0.0, 0.0)
    cpus = os.cpu_count() or 1
    info = {
        "cpu": _cpu_model(),
        "cores": cpus,
        "python": platform.python_version(),
        "python_can": can.__version__,
        "cantools": cantools.__version__,
        "numpy": numpy.__version__,
        "kernel": platform.release(),
        "load_average_1min": round(load[0], 2),
    }
    info["summary"] = (
        f"{info['cpu']}, {cpus} cores, Python {info['python']}, python-can {info['python_can']}, "
        f"cantools {info['cantools']}, load {info['load_average_1min']}"
    )
    return info


class CpuSteal:
    """Share of CPU time the hypervisor gave to other guests over an interval (Linux /proc/stat).

    A real-time bench on a shared virtual machine is only as good as the CPU it got: `share()`
    after the run says how much of it was stolen (None where /proc/stat has no steal column).
    """

    def __init__(self) -> None:
        self._start = self._read()

    @staticmethod
    def _read() -> tuple[int, int] | None:
        try:
            with open("/proc/stat", encoding="ascii") as f:
                fields = f.readline().split()
        except OSError:
            return None
        if len(fields) < 9 or fields[0] != "cpu":
            return None
        ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
        return sum(ticks), ticks[7]

    def share(self) -> float | None:
        """Stolen ticks over all ticks since construction, 0..1."""
        end = self._read()
        if self._start is None or end is None or end[0] <= self._start[0]:
            return None
        return (end[1] - self._start[1]) / (end[0] - self._start[0])


def map_on_cores(worker: Callable[[T], R], work: Sequence[T], jobs: int | None = None) -> list[R]:
    """`worker` over `work` in order, on `jobs` forked processes (default: one per core, at most
    one per item; 1: in this process)."""
    jobs = jobs or min(len(work), os.cpu_count() or 1)
    if jobs == 1:
        return [worker(w) for w in work]
    with multiprocessing.get_context("fork").Pool(jobs) as pool:
        return pool.map(worker, work)


def share_text(value: float | None) -> str:
    """A share (0..1) as a percentage for the tables; "unknown" for None."""
    return "unknown" if value is None else f"{value:.1%}"


def save_result(path: Path | None, result: dict[str, Any]) -> None:
    """Write a bench's result as one JSON object (no NaN), if a path was given."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    print(f"wrote {path}", file=sys.stderr)
