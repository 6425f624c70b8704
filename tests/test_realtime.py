"""Real-time scheduling stays on the loop's thread: a state saver the loop's thread starts leaves it."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from firmware_py.statesaver import StateSaver


def _policy(native_id: int) -> int:
    """The scheduling policy of a thread of this process (/proc stat field 41)."""
    stat = Path(f"/proc/self/task/{native_id}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[38])


def test_a_saver_started_from_a_real_time_thread_runs_at_normal_scheduling(tmp_path: Path) -> None:
    result: dict[str, int] = {}

    def loop_thread() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError:
            result["refused"] = 1
            return
        result["loop"] = _policy(threading.get_native_id())
        saver = StateSaver(tmp_path / "state.bin")  # as a reload does, on the loop's thread
        saver.submit("paper", [0.8])
        deadline = time.monotonic() + 60.0
        while saver.saves == 0 and time.monotonic() < deadline:  # its thread has begun its work
            time.sleep(0.01)
        native_id = saver._thread.native_id
        assert native_id is not None
        result["saver"] = _policy(native_id)
        saver.close("paper", [0.8])

    thread = threading.Thread(target=loop_thread)
    thread.start()
    thread.join(timeout=60.0)
    if "refused" in result:
        pytest.skip("SCHED_FIFO not permitted here")
    assert result == {"loop": os.SCHED_FIFO, "saver": os.SCHED_OTHER}
