"""Offline run: simulate as fast as possible, write a candump -L log and the truth CSV.

CAN FD frames are written as candump does, ``ID##<flags><data>`` (flags one hex digit:
`frames.FD_FLAGS`), classic frames as ``ID#<data>`` (`candump.log_formatter`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TextIO

from vcan_sim.attacks import Contract

# format_fd_line is re-exported: vcan_sim.live takes it from here
from vcan_sim.candump import DEFAULT_EPOCH_S, log_formatter
from vcan_sim.candump import format_fd_line as format_fd_line
from vcan_sim.frames import FD_FLAGS, FramePacker
from vcan_sim.ideal import TRUTH_COLUMNS, truth_row
from vcan_sim.recode import Recoder
from vcan_sim.simulation import Simulation
from vcan_sim.stream import EcuBehaviour, FrameStream


@dataclass(frozen=True, slots=True)
class RunStats:
    """What a run did: simulated time (s), wall time (s), frames written."""

    simulated_s: float
    wall_s: float
    frames: int

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.simulated_s / self.wall_s if self.wall_s > 0.0 else float("inf")


def run_offline(
    sim: Simulation,
    packers: dict[str, FramePacker],
    bus: EcuBehaviour,
    duration_s: float,
    log: TextIO | None,
    truth: TextIO | None,
    channel: str = "vcan0",
    epoch_s: int = DEFAULT_EPOCH_S,
    contract: Contract | None = None,
    recoder: Recoder | None = None,
) -> RunStats:
    """Simulate `duration_s` (s), writing log lines to `log` and truth rows to `truth` (each optional).

    `contract`: the coders of the DBC the packers were built from, for the campaign's faults
    (`FrameStream`; default the installed contract). `recoder`: the frames written in another
    contract (`vcan_sim.recode`); the count is of the frames written.
    """
    t0 = time.perf_counter()
    stream = FrameStream(sim, packers, bus, contract)
    epoch_us = epoch_s * 1_000_000
    on_tick = None
    if truth is not None:
        truth.write(",".join(TRUTH_COLUMNS) + "\n")
        rows: list[str] = []

        def on_tick(s: Simulation) -> None:
            rows.append(truth_row(s))
            if len(rows) >= 1000:
                truth.write("".join(rows))
                rows.clear()

    lines: list[str] = []
    append = lines.append
    fd_ids = [] if recoder is not None else [p.frame_id for p in packers.values() if p.is_fd]
    fmt = log_formatter(epoch_us, channel, fd_ids, FD_FLAGS)
    count = 0
    frames = stream.frames(duration_s, on_tick)
    if recoder is not None:
        frames = recoder.recode(frames)
    for t_us, can_id, data in frames:
        count += 1
        if log is not None:
            append(fmt(t_us, can_id, data))
            if len(lines) >= 8192:
                log.write("".join(lines))
                lines.clear()
    if log is not None:
        log.write("".join(lines))
        log.flush()
    if truth is not None:
        truth.write("".join(rows))
        truth.flush()
    return RunStats(duration_s, time.perf_counter() - t0, count)
