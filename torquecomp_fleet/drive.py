"""One drive replayed from the state the vehicle's previous drive left: what a worker runs (no Dask here).

The state is carried as the daemon's persistence carries it across ignition cycles: the bytes of
the state file (`firmware_py.persistence.encode_state` of `Estimator.export_state()` at the end of
a drive), checked and imported into a fresh compensator at the start of the next one, exactly as
`torquecomp replay --state FILE --save-state FILE` does. So a drive's row equals what `replay`
gives for that drive with the carried state.

A drive fails, with its reason in the row, when its log cannot be read (missing, unreadable, not
its format, over half its lines malformed), is corrupt (a read error part-way: a truncated gzip, a
bad block), or holds no frame the mapping reads (another vehicle's or bus's log). A failed drive
changes nothing: the next one starts from the state the last good drive left. A carried state the
law refuses (another law after a configuration change, values out of its bounds) is dropped as
the daemon drops a refused state file: the drive starts from c0, and its row says why in
`state_restart`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_py.config import Config
from firmware_py.errors import TorquecompError
from firmware_py.loop import CompensatorLoop
from firmware_py.persistence import decode_state, encode_state, refusal
from firmware_py.replay import ReplayResult, StateRefused, run_replay

from .sources import CALENDAR_FROM_S

#: Status of a drive replayed to its end, and of one that failed (its reason in `failure`).
OK = "ok"
FAILED = "failed"


@dataclass(frozen=True, slots=True)
class DriveTask:
    """A drive to replay: which vehicle's, which in its chain, its log, what is known of its start.

    `config` is loaded and checked where the run starts; the worker builds its compensator from it
    (its DBC read at the path the configuration names: a cluster's workers see the same files)."""

    vehicle_id: str
    index: int
    path: str
    start_s: float | None
    engine_hours: float | None
    config: Config


@dataclass(frozen=True, slots=True)
class Carried:
    """What a drive hands to the vehicle's next one.

    Attributes:
        state: the learned state as the state file's bytes (None: none yet, start from c0).
        engine_hours: the engine hours at the end of the drive, h (the start's from the manifest, or
            the hours of the vehicle's drives so far, plus the drive's own).
    """

    state: bytes | None = None
    engine_hours: float = 0.0


@dataclass(frozen=True, slots=True)
class PeriodEnd:
    """The end of one adaptation period: its number in the vehicle's life (the law's count), the
    loop times of its first and last update, s, the loop's steps run by its last update (the
    running time the engine hours count), and Ĉ, its standard uncertainty (NaN: the law has none)
    and the law's convergence at the last update."""

    period: int
    t_first_s: float
    t_last_s: float
    steps: int
    c_hat: float
    c_sigma: float
    converged: bool


@dataclass(frozen=True, slots=True)
class DriveOutcome:
    """A drive's result: its row of the drives table, its adaptation periods' ends (rows of the
    periods table), and what the vehicle's next drive starts from."""

    row: dict[str, Any]
    periods: list[dict[str, Any]] = field(default_factory=list)
    carried: Carried = Carried()


class PeriodLoop(CompensatorLoop):
    """The compensator loop that also notes each adaptation period's end and its first and last step
    (a period: the steps that updated Ĉ from the law's count going up to its next rise)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.ends: list[PeriodEnd] = []
        self.first_step_s = math.nan
        self.last_step_s = math.nan
        self._open = -1
        self._open_first_s = 0.0
        self._last: tuple[float, int, float, float, bool] = (0.0, 0, 0.0, 0.0, False)

    def step(self, t_s: float) -> None:
        super().step(t_s)
        if self.first_step_s != self.first_step_s:  # NaN: the first step
            self.first_step_s = t_s
        self.last_step_s = t_s
        est = self.estimator
        law = est.law
        if law.updated:
            if est.adapt_periods != self._open:
                self.close_period()
                self._open = est.adapt_periods
                self._open_first_s = t_s
            sigma = getattr(law, "uncertainty", math.nan)
            finite = sigma if math.isfinite(sigma) else math.nan
            self._last = (t_s, self.steps, est.c_hat, finite, law.converged)

    @property
    def first_frame_s(self) -> float:
        """The log time the drive starts at: one period before the first step, s."""
        return self.first_step_s - self.period_s

    def close_period(self) -> None:
        """Note the open period's end (at the replay's end, or when the next opens)."""
        if self._open < 0:
            return
        t_last, steps, c_hat, sigma, converged = self._last
        self.ends.append(PeriodEnd(self._open, self._open_first_s, t_last, steps, c_hat, sigma, converged))
        self._open = -1


def _state_values(task: DriveTask, state: bytes | None) -> tuple[Sequence[float] | None, str]:
    """The carried state's values for the configured law, or (None, why it cannot be used): the
    drive then starts from c0. (None, "") without a state."""
    if state is None:
        return None, ""
    est = task.config.estimator
    try:
        saved = decode_state(state)
    except ValueError as exc:
        return None, f"carried state unusable: {exc}"
    why = refusal(saved, est.law, est.c_min, est.c_max)
    return (None, f"carried state refused: {why}") if why else (saved.values, "")


def replay_drive(task: DriveTask, previous: Carried | DriveOutcome | None) -> DriveOutcome:
    """Replay `task`'s drive from what the vehicle's previous drive left (None: the first drive, from
    c0). Never raises for the drive's data: a failure is a row with status "failed"."""
    carried = previous.carried if isinstance(previous, DriveOutcome) else previous or Carried()
    hours = task.engine_hours if task.engine_hours is not None else carried.engine_hours
    values, restart = _state_values(task, carried.state)
    try:
        try:
            result = run_replay(
                task.config, task.path, initial_state=values, loop_class=PeriodLoop, progress=False
            )
        except StateRefused as exc:  # the law's own checks, beyond the file's: from c0, as the daemon
            restart = str(exc)
            result = run_replay(task.config, task.path, loop_class=PeriodLoop, progress=False)
    except TorquecompError as exc:
        return _failed(task, carried, hours, f"unreadable: {exc}")
    except Exception as exc:  # a fleet's run outlives one drive's surprise; the row names it
        return _failed(task, carried, hours, f"internal error: {type(exc).__name__}: {exc}")
    if result.stats.error:
        return _failed(task, carried, hours, f"corrupt: {result.stats.error}", result)
    if not result.mapped_frames():
        why = "; ".join(result.missing_data())
        return _failed(task, carried, hours, f"no frame the mapping reads: {why}", result)
    outcome = _outcome(task, hours, result)
    outcome.row["state_restart"] = restart or None
    return outcome


def _times(task: DriveTask, loop: PeriodLoop) -> tuple[float | None, float | None, float]:
    """The drive's start and end, s since 1970 (None: unknown), and the loop's running time, s."""
    period = loop.period_s
    running = loop.steps * period
    if loop.steps == 0:
        return task.start_s, task.start_s, 0.0
    first_frame_s = loop.first_frame_s
    start = task.start_s if task.start_s is not None else first_frame_s
    from_calendar = task.start_s is not None or first_frame_s >= CALENDAR_FROM_S
    if not from_calendar:
        return None, None, running
    return start, start + (loop.last_step_s - first_frame_s), running


def _outcome(task: DriveTask, hours: float, result: ReplayResult) -> DriveOutcome:
    comp = result.compensator
    est = comp.estimator
    loop = comp.loop
    assert isinstance(loop, PeriodLoop)
    loop.close_period()
    start, end, running = _times(task, loop)
    first_frame_s = loop.first_frame_s
    periods = [
        {
            "vehicle_id": task.vehicle_id,
            "drive": task.index,
            "period": p.period,
            "start": None if start is None else start + (p.t_first_s - first_frame_s),
            "end": None if start is None else start + (p.t_last_s - first_frame_s),
            "engine_hours": hours + p.steps * loop.period_s / 3600.0,
            "c_hat": p.c_hat,
            "c_sigma": None if math.isnan(p.c_sigma) else p.c_sigma,
            "converged": p.converged,
        }
        for p in loop.ends
    ]
    summary = result.summary()
    sigma = getattr(est.law, "uncertainty", math.nan)
    state = encode_state(est.law.name, est.export_state())
    row = _row(task, hours, OK, "")
    row.update(
        start=start,
        end=end,
        duration_s=running,
        frames=summary["frames"],
        c_hat_start=result.c_hat_start,
        c_hat_end=est.c_hat,
        c_sigma_end=sigma if math.isfinite(sigma) else None,
        adapt_periods=len(loop.ends),
        adapt_periods_total=est.adapt_periods,
        adapting_steps=summary["adapting_steps"],
        state_final=summary["state_final"],
        reason_final=summary["reason_final"],
        malformed_lines=summary["malformed_lines"],
        schedule_jumps=summary["schedule_jumps"],
        inputs_never_seen=sorted(summary["inputs_never_seen"]),
        elapsed_s=result.elapsed_s,
        state=state,
    )
    row.update({f"rejected_{k}": v for k, v in summary["rejected"].items()})
    row.update({k: summary["trust"][k] for k in FAULT_COUNTERS})
    row["trust_fault"] = summary["trust"]["trust_fault"]
    return DriveOutcome(row, periods, Carried(state, hours + running / 3600.0))


#: The trust boundary's counters a row carries (`ReplayResult.trust`), one column each.
FAULT_COUNTERS = (
    "conflict_events", "auth_failures", "implausible_events", "outlier_events", "outlier_refusals",
    "time_jumps",
)  # fmt: skip


def _row(task: DriveTask, hours: float, status: str, failure: str) -> dict[str, Any]:
    return {
        "vehicle_id": task.vehicle_id,
        "drive": task.index,
        "path": task.path,
        "status": status,
        "failure": failure or None,
        "law": task.config.estimator.law,
        "engine_hours_start": hours,
    }


def _failed(
    task: DriveTask, carried: Carried, hours: float, why: str, result: ReplayResult | None = None
) -> DriveOutcome:
    """A failed drive's row: the state it was given passes on unchanged (Ĉ at its start and end the
    carried one); what the replay read, when it ran, is counted."""
    row = _row(task, hours, FAILED, why)
    values, _ = _state_values(task, carried.state)
    c_hat = values[0] if values is not None else task.config.estimator.c0
    row.update(
        start=task.start_s,
        end=task.start_s,
        duration_s=0.0,
        frames=result.stats.frames if result is not None else 0,
        c_hat_start=c_hat,
        c_hat_end=c_hat,
        malformed_lines=result.stats.malformed if result is not None else 0,
        elapsed_s=result.elapsed_s if result is not None else 0.0,
        state=carried.state,
    )
    return DriveOutcome(row, [], Carried(carried.state, hours))
