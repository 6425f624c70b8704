"""Replaying a log through the compensator: the trajectory recorder, the candump sink, the summary."""

from __future__ import annotations

import itertools
import time
from array import array
from collections.abc import Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from .candump import Frame
from .config import Config
from .errors import LogFormatError, TorquecompError
from .logs import LogStats, read_frame_blocks
from .loop import CompensatorLoop, replay_frames
from .progress import Progress
from .states import EstReason, EstState, TrustFault
from .wiring import Compensator, build_compensator


class StateRefused(TorquecompError):
    """The initial state given to `run_replay` is one the law refuses (its bounds, its length)."""


#: Columns of trajectory.csv, in order (SI units; state and reason as DBC codes).
TRAJECTORY_COLUMNS = (
    "t_s", "c_hat", "compensated_torque_nm", "nominal_torque_nm", "state", "reason", "excitation",
    "engine_speed_rad_s", "motor_speed_rad_s", "wheel_speed_rad_s", "motor_torque_nm", "engine_clutch_state",
)  # fmt: skip


class CandumpSink:
    """Output frames as candump -L lines, kept in memory or written to a stream."""

    def __init__(self, channel: str = "vcan0", stream: IO[str] | None = None) -> None:
        self.channel = channel
        self.stream = stream
        self.frames = 0

    def send(self, arbitration_id: int, is_extended: bool, data: bytearray, t_s: float) -> bool:
        self.frames += 1
        if self.stream is not None:
            ident = f"{arbitration_id:08X}" if is_extended else f"{arbitration_id:03X}"
            self.stream.write(f"({t_s:.6f}) {self.channel} {ident}#{data.hex().upper()}\n")
        return True


class RecordingLoop(CompensatorLoop):
    """A loop that also records the trajectory after every step (replay and bench only)."""

    def attach_recorder(self) -> None:
        self.columns = {name: array("d") for name in TRAJECTORY_COLUMNS}
        self._wheels = tuple(f"wheel_speed_{w}_rad_s" for w in self.estimator.vehicle.driven_wheels)

    def step(self, t_s: float) -> None:
        super().step(t_s)
        c = self.columns
        est = self.estimator
        m = self.codec.measurement
        c["t_s"].append(t_s)
        c["c_hat"].append(est.c_hat)
        c["compensated_torque_nm"].append(self.codec.outputs.compensated_torque_nm)
        c["nominal_torque_nm"].append(m.engine_torque_nominal_nm)
        c["state"].append(float(est.state))
        c["reason"].append(float(est.reason))
        c["excitation"].append(est.excitation)
        c["engine_speed_rad_s"].append(m.engine_speed_rad_s)
        c["motor_speed_rad_s"].append(m.motor_speed_rad_s)
        c["wheel_speed_rad_s"].append(sum(getattr(m, w) for w in self._wheels) / len(self._wheels))
        c["motor_torque_nm"].append(m.motor_torque_nm)
        c["engine_clutch_state"].append(float(m.engine_clutch_state))


@dataclass(slots=True)
class ReplayResult:
    """What a replay did; `summary()` is the `--json` object."""

    log: str
    compensator: Compensator
    stats: LogStats
    elapsed_s: float
    schedule_jumps: int
    #: Ĉ before the first step: the configuration's c0, or the restored state's.
    c_hat_start: float

    def summary(self) -> dict[str, Any]:
        est = self.compensator.estimator
        codec = self.compensator.codec
        return {
            "log": self.log,
            "law": est.law.name,
            "c0": self.compensator.config.estimator.c0,
            "c_hat_start": self.c_hat_start,
            "frames": self.stats.frames,
            "steps": self.compensator.loop.steps,
            "c_hat_final": est.c_hat,
            "state_final": EstState(est.state).name,
            "reason_final": EstReason(est.reason).name,
            "adapting_steps": est.adapting_steps,
            "adapt_periods": est.adapt_periods,
            "rejected": codec.rejection_counts(),
            "trust": self.trust(),
            "inputs_never_seen": self.compensator.codec.inputs_never_seen(),
            "messages_never_seen": self.compensator.codec.messages_never_seen(),
            "mapped_frames": self.mapped_frames(),
            "malformed_lines": self.stats.malformed,
            "skipped_frames": self.stats.skipped,
            "other_channel_frames": self.stats.other_channel,
            "read_error": self.stats.error or None,
            "schedule_jumps": self.schedule_jumps,
            "elapsed_s": self.elapsed_s,
        }

    def mapped_frames(self) -> int:
        """Frames whose identifier the mapping reads (accepted or rejected)."""
        codec = self.compensator.codec
        return sum(codec.received(rx) for rx in codec.rx.values())

    def missing_data(self) -> list[str]:
        """What the log never delivered, one sentence each (empty when every input arrived):
        no mapped frame at all, or the required inputs of which no frame was accepted."""
        codec = self.compensator.codec
        if self.stats.frames and not self.mapped_frames():
            ids = ", ".join(f"0x{rx.arbitration_id:X}" for rx in codec.rx.values())
            dbc = self.compensator.config.contract.dbc.name
            return [
                f"{self.log}: none of its {self.stats.frames} frames has an identifier the mapping "
                f"reads ({ids}, from {dbc}): another vehicle's log, or another bus's?"
            ]
        never = codec.inputs_never_seen()
        if not never:
            return []
        listed = ", ".join(f"{quantity} ({message})" for quantity, message in never.items())
        return [f"{self.log}: inputs never arrived (no frame accepted): {listed}"]

    def trust(self) -> dict[str, Any]:
        """The trust boundary's episode counters (TQC_3) and the latest fault's check."""
        comp = self.compensator
        loop = comp.loop
        monitor = comp.codec.monitor
        law = comp.estimator.law
        plausibility = loop.plausibility
        return {
            "conflict_events": monitor.conflict_events,
            "auth_failures": monitor.auth_failures,
            "implausible_events": plausibility.events if plausibility is not None else 0,
            "outlier_events": law.outlier_events,
            "outlier_refusals": law.outlier_refusals,
            "time_jumps": loop.time_jumps,
            "trust_fault": TrustFault(loop.trust_fault).name,
            "trust_source": loop.trust_source,
        }


def run_replay(
    config: Config,
    log: str | Path,
    out_dir: Path | None = None,
    record: bool = False,
    fmt: str | None = None,
    channel: str = "",
    initial_state: Sequence[float] | None = None,
    loop_class: type[CompensatorLoop] | None = None,
    progress: bool = True,
) -> ReplayResult:
    """Replay `log` through a fresh compensator built from `config`.

    With `out_dir`, writes `trajectory.csv` and `output.log` (the output frames, candump -L)
    there; `record` keeps the trajectory in memory without writing it. `initial_state`: the law's
    state to start from (`Estimator.export_state()`, as the daemon restores a saved one at its
    start; `StateRefused` if the law refuses it), instead of the configured c0. `loop_class`: the
    loop to run, when neither `out_dir` nor `record` asks for the recording one. `progress`: False
    keeps a long log's progress bar off the terminal (a worker's). `fmt`: the log's format
    (`logs.LOG_FORMATS`) when its suffix does not say it, or for standard input (`log` "-").
    `channel`: of a multi-bus log, the channel read for every message whose rule names none
    (`MessageRule.channel`; "": any).
    Raises `LogFormatError` for a log that could not be read up to a single frame, or of which
    over half the lines are malformed.
    """
    stream: IO[str] | None = None
    if out_dir is not None:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            stream = (out_dir / "output.log").open("w", encoding="ascii")
        except OSError as exc:
            raise TorquecompError(f"{out_dir}: cannot write: {exc.strerror or exc}") from None
    try:
        sink = CandumpSink(config.bus.channel, stream)
        comp = build_compensator(
            config, sink, loop_class=RecordingLoop if (record or out_dir) else loop_class
        )
        if isinstance(comp.loop, RecordingLoop):
            comp.loop.attach_recorder()
        if initial_state is not None:
            try:
                comp.estimator.import_state(initial_state)
            except ValueError as exc:
                raise StateRefused(
                    f"the initial state is refused by law {comp.estimator.law.name}: {exc}"
                ) from None
        c_hat_start = comp.estimator.c_hat
        stats = LogStats()
        start = time.perf_counter()
        channels = comp.codec.channel_filter(channel)
        blocks = _with_progress(read_frame_blocks(log, stats, fmt, channels), stats, progress)
        try:
            jumps = replay_frames(comp.loop, itertools.chain.from_iterable(blocks))
        finally:
            blocks.close()  # the progress bar's line ended, also when interrupted
        elapsed = time.perf_counter() - start
    finally:
        if stream is not None:
            stream.close()
    if stats.error and not stats.frames:
        raise LogFormatError(stats.error)
    stats.check_not_mostly_malformed(log)
    result = ReplayResult(str(log), comp, stats, elapsed, jumps, c_hat_start)
    if out_dir is not None and isinstance(comp.loop, RecordingLoop):
        path = out_dir / "trajectory.csv"
        try:
            write_trajectory(path, comp.loop)
        except OSError as exc:
            raise TorquecompError(f"{path}: cannot write: {exc.strerror or exc}") from None
    return result


#: A log shows a progress bar (on a terminal) once it has yielded more frames than this.
PROGRESS_AFTER_FRAMES = 50_000


def _with_progress(
    blocks: Iterator[list[Frame]], stats: LogStats, enabled: bool = True
) -> Generator[list[Frame], None, None]:
    """The blocks of frames, with a progress bar on a terminal once the log has shown itself long
    enough to need one (more than `PROGRESS_AFTER_FRAMES`; never if not `enabled`); updated once
    per block."""
    progress: Progress | None = None
    seen = 0
    try:
        for block in blocks:
            yield block
            seen += len(block)
            if enabled and progress is None and seen > PROGRESS_AFTER_FRAMES and stats.size_bytes:
                progress = Progress(stats.size_bytes, "replay")
            if progress is not None:
                progress.update(stats.read_bytes)
        if progress is not None:
            progress.update(stats.size_bytes)
    finally:
        if progress is not None:
            progress.close()


def write_trajectory(path: Path, loop: RecordingLoop) -> None:
    """The recorded trajectory as CSV, one row per step, header `TRAJECTORY_COLUMNS`."""
    columns = [loop.columns[name] for name in TRAJECTORY_COLUMNS]
    with path.open("w", encoding="ascii") as f:
        f.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        for row in zip(*columns, strict=True):
            f.write(",".join(f"{v:.6f}" if i == 0 else f"{v:.9g}" for i, v in enumerate(row)) + "\n")
