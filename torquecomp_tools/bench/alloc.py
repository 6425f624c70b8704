"""Steady-state allocation check: tracemalloc's current and peak memory, and garbage collections.

Shared by tests/test_loop.py (which asserts) and `torquecomp bench perf` (which reports).
"""

from __future__ import annotations

import gc
import tracemalloc
from array import array
from collections.abc import Callable
from typing import Any


class AllocationProbe:
    """Runs a callable under tracemalloc and gc.callbacks: memory growth and collections."""

    def __init__(self) -> None:
        self.collections: list[dict[str, int]] = []

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self.collections.append(info)

    def measure(self, run: Callable[[int], None], steady_periods: int) -> tuple[int, int, int, int]:
        """Warm up two passes over the input (6,000 periods each), take the baseline over a third,
        then run `steady_periods` more. Both readings fall on the same phase of the input, so a
        counter that is a cached small int at one moment and an allocated int at another cannot
        masquerade as growth, and the baseline peak covers every phase."""
        assert steady_periods % 6000 == 0
        # The probe must not count as growth: its callback is registered before tracing starts,
        # and readings go into a preallocated array (an int above 256 held in a local would be a
        # 32-byte object alive across the second reading).
        readings = array("q", [0, 0, 0, 0])
        gc.callbacks.append(self._on_gc)
        tracemalloc.start()
        try:
            run(12_000)
            self.collections.clear()  # warm-up collections are allowed; steady ones are not
            tracemalloc.reset_peak()
            run(6000)
            readings[0], readings[1] = tracemalloc.get_traced_memory()
            run(steady_periods)
            readings[2], readings[3] = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
            gc.callbacks.remove(self._on_gc)
        return readings[0], readings[1], readings[2], readings[3]


def decode_and_step(comp: Any, periods: list[list[tuple[float, int, bytes]]]) -> Callable[[int], None]:
    """`run(count)` for `AllocationProbe.measure`: `count` periods of a compensator's whole loop.

    Each period decodes its frames and runs one step; the 6,000 periods of `periods` (60 s at
    10 ms; a multiple of 16 so that alive counters continue) repeat with time shifted by 60 s.
    """
    assert len(periods) == 6000
    decode = comp.codec.decode
    step = comp.loop.step
    t0 = periods[0][0][0]
    position = [0]

    def run(count: int) -> None:
        k = position[0]
        for _ in range(count):
            offset = (k // 6000) * 60.0
            for t_s, key, data in periods[k % 6000]:
                decode(key, data, t_s + offset)
            k += 1
            step(t0 + offset + 0.01 * (k % 6000 or 6000))
        position[0] = k

    return run
