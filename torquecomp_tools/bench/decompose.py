"""`torquecomp bench decompose`: where a production run's error comes from.

One simulated drive is replayed through the codec and the loop, as the production tier runs it,
and every estimator step's input is recorded: the loop's aligned `Measurement`, the period and
the enable flags. The estimator is then run again on those recorded inputs, once as they were
(which must reproduce the replay exactly) and once per swap set, in which the chosen quantities
are replaced by the plant's own values at the instant the loop aligned to (the step time less
the aligner's delay; the ECUs' few tenths of a millisecond of latency aside). What a swap
removes from the final error is that quantity's share: its noise, quantisation and sampling.
The swapped values are the plant's instantaneous ones, so the ideal tier the swaps are compared
with is the one on the instantaneous values at the control instants too (`ideal_error`), not
`bench accuracy`'s ideal tier on period means (`cases.PeriodMean`): swapping every quantity
leaves the aliasing of the 10 ms command ripple that both carry (`torquecomp bench phases`).

Swap groups (any of them, comma-separated, or `all`): engine_speed, engine_torque, motor_speed,
motor_torque, input_shaft, wheels. docs/laws.md section 5 reports a decomposition made this way.
"""

from __future__ import annotations

import json
import math
import sys
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_py.align import GROUPS
from firmware_py.config import Config
from firmware_py.estimator import Estimator
from firmware_py.loop import NullSink, replay_frames
from firmware_py.measurement import Measurement
from firmware_py.wiring import build_compensator, with_estimator_overrides
from vcan_sim.candump import DEFAULT_EPOCH_S
from vcan_sim.timing import ROAD

from .cases import _NAMES, TICK_S, Case, SimRun, road_timing_config, run_ideal, simulate

#: Swap group -> the quantities it replaces (the aligner's groups, named by quantity).
SWAP_GROUPS: dict[str, tuple[str, ...]] = {
    "engine_speed": ("engine_speed_rad_s",),
    "engine_torque": ("engine_torque_nominal_nm",),
    "motor_speed": ("motor_speed_rad_s",),
    "motor_torque": ("motor_torque_nm",),
    "input_shaft": ("input_shaft_speed_rad_s",),
    "wheels": next(qs for a, qs in GROUPS if a == "wheel_speed_t_s"),
}
SWAP_GROUPS["all"] = tuple(q for qs in SWAP_GROUPS.values() for q in qs)

_SLOTS: tuple[str, ...] = Measurement.__slots__


@dataclass(slots=True)
class Recording:
    """Every estimator step of one production replay."""

    inputs: list[tuple[Any, ...]] = field(default_factory=list)  # Measurement slot values
    steps: list[tuple[float, tuple[bool, ...]]] = field(default_factory=list)  # period (s), flags
    aligned_t_s: array[float] = field(default_factory=lambda: array("d"))  # simulation time aligned to, s
    c_hat: float = math.nan  # the replay's final Ĉ


class _Tap:
    """Stands in for the loop's estimator: records each step's input, then steps the real one."""

    def __init__(self, est: Estimator, rec: Recording) -> None:
        self._est = est
        self._rec = rec

    def step(self, m: Measurement, dt_s: float, *flags: bool) -> None:
        self._rec.inputs.append(tuple(getattr(m, n) for n in _SLOTS))
        self._rec.steps.append((dt_s, flags))
        self._est.step(m, dt_s, *flags)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)


def record(config: Config, run: SimRun, law: str) -> Recording:
    """Replay `run`'s frames as the production tier does (on the road tier with
    `road_timing_config`), recording every estimator step."""
    if run.case.timing == ROAD:
        config = road_timing_config(config)
    cfg = with_estimator_overrides(config, law, run.case.c0)
    comp = build_compensator(cfg, NullSink())
    loop = comp.loop
    rec = Recording()
    loop.estimator = _Tap(comp.estimator, rec)  # type: ignore[assignment]
    delay_s = loop.aligner.delay_s
    epoch = float(DEFAULT_EPOCH_S)
    step = loop.step

    def timed_step(t_s: float) -> None:
        rec.aligned_t_s.append(t_s - epoch - delay_s)
        step(t_s)

    loop.step = timed_step  # type: ignore[method-assign]
    replay_frames(loop, run.frames)
    rec.c_hat = comp.estimator.c_hat
    return rec


def _plant_column(run: SimRun, name: str, t_s: array[float]) -> list[float]:
    """The plant's `name` at simulation times `t_s`, linear between its 10 ms snapshots."""
    j = _NAMES.index(name)
    snaps = run.snapshots
    last = len(snaps) - 1
    out = []
    for t in t_s:
        x = t / TICK_S  # snapshot k holds the state at k ticks (`cases.simulate`)
        k = min(max(math.floor(x), 0), last - 1)
        w = min(max(x - k, 0.0), 1.0)
        out.append(snaps[k][j] + w * (snaps[k + 1][j] - snaps[k][j]))
    return out


def rerun(config: Config, run: SimRun, law: str, rec: Recording, swap: tuple[str, ...] = ()) -> float:
    """A fresh estimator on the recorded inputs, `swap`'s quantities from the plant; final Ĉ."""
    cfg = with_estimator_overrides(config, law, run.case.c0)
    est = Estimator(cfg.vehicle, cfg.estimator, cfg.law_params[law])
    m = Measurement()
    columns = [(q, _plant_column(run, q, rec.aligned_t_s)) for q in swap]
    for k, (values, (dt_s, flags)) in enumerate(zip(rec.inputs, rec.steps, strict=True)):
        for name, value in zip(_SLOTS, values, strict=True):
            setattr(m, name, value)
        for name, column in columns:
            setattr(m, name, column[k])
        est.step(m, dt_s, *flags)
    return est.c_hat


def parse_swap(text: str) -> tuple[str, ...]:
    """'wheels,motor_torque' -> their quantities; ValueError naming an unknown group."""
    quantities: list[str] = []
    for group in filter(None, (g.strip() for g in text.split(","))):
        if group not in SWAP_GROUPS:
            raise ValueError(f"unknown swap group {group!r}: one of {', '.join(SWAP_GROUPS)}")
        quantities += [q for q in SWAP_GROUPS[group] if q not in quantities]
    return tuple(quantities)


def decompose(config: Config, case: Case, law: str, swaps: list[str]) -> dict[str, Any]:
    """Final Ĉ - C of the ideal tier, the production replay, its re-run, and each swap set."""
    run = simulate(case, ideal=False)  # no period means: the ideal tier on the instants, as the swaps
    c_end = run.c_true[-1]
    rec = record(config, run, law)
    ideal = run_ideal(config, run, law).c_hat[-1]
    rows = [{"swap": text, "error": rerun(config, run, law, rec, parse_swap(text)) - c_end} for text in swaps]
    return {
        "bench": "decompose",
        "case": {
            "scenario": case.scenario,
            "c_true": case.c_true,
            "c_end": c_end,
            "c0": case.c0,
            "seed": case.seed,
        },
        "law": law,
        "ideal_error": ideal - c_end,
        "production_error": rec.c_hat - c_end,
        "rerun_error": rerun(config, run, law, rec) - c_end,
        "swaps": rows,
    }


def main(config: Config, args: Any) -> int:
    from firmware_py.laws import DEFAULT_LAW

    try:
        for text in args.swap:
            parse_swap(text)
    except ValueError as exc:
        print(f"torquecomp bench decompose: {exc}", file=sys.stderr)
        return 2
    case = Case(args.scenario, args.c_true, args.c0, args.seed, c_end=args.c_end, duration_s=args.duration)
    r = decompose(config, case, args.law or DEFAULT_LAW, list(args.swap))
    print(f"{case.scenario}, C {case.c_true:g}" + (f" -> {args.c_end:g}" if args.c_end is not None else "")
          + f", C^0 {case.c0:g}, seed {case.seed}, law {r['law']}: final C^ - C")  # fmt: skip
    print(f"  {'ideal tier (instantaneous values, as the swaps)':<53s} {r['ideal_error']:+.4f}")
    print(f"  {'production replay':<53s} {r['production_error']:+.4f}")
    print(f"  {'its recorded inputs, re-run':<53s} {r['rerun_error']:+.4f}")
    for row in r["swaps"]:
        print(f"  swapped for the plant's: {row['swap']:<28s} {row['error']:+.4f}")
    if args.json is not None:
        Path(args.json).write_text(json.dumps(r, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0
