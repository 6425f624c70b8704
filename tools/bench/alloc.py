"""Steady-state allocation check: tracemalloc's current and peak memory, and garbage collections.

Shared by tests/test_loop.py (which asserts) and `torquecomp bench perf` (which reports).
"""

from __future__ import annotations

import gc
import tracemalloc
from array import array
from collections.abc import Callable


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
