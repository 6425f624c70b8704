"""`torquecomp bench phases`: the ideal tier sampled at each instant of the 10 ms control period.

The supervisor commands the motor torque once per control period (10 ms) and the motor follows
within milliseconds, so the driveline's speeds carry a ripple at the command rate whose size
follows the commanded torque's rate. An ECU that samples a speed once per period at a fixed phase
s aliases that ripple into the band the law works in: the sampled speed is off by r(s) times the
motor torque's rate, with r periodic in s, and through the twist rate's integral that becomes an
error proportional to the motor torque itself, which in the paper scenario balances the engine
torque. No noise and no bus are needed to see it, so the bench uses the ideal tier: the plant is
run once per case at its own step (1 ms), every step's true signals are kept, and the ideal tier
is run on

- the signals sampled at each phase s = 0, 1, …, 9 ms after the command instants (s = 0 is what
  `bench accuracy`'s ideal tier sees), and
- their means over each control period (`mean`): the ripple averages out exactly, which shows the
  law's own bias with no aliasing (the ideal tier of `bench accuracy`, `cases.PeriodMean`).

docs/laws.md section 6 reports the result. Deterministic: the plant draws nothing from the seed.
"""

from __future__ import annotations

import statistics
import time
from array import array
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from firmware_py.config import Config
from firmware_py.laws import DEFAULT_LAW
from firmware_py.measurement import QUANTITY_UNITS, Measurement
from vcan_sim.ideal import fill_measurement

from .accuracy import PAPER_CASES, num
from .cases import Case, PeriodMean, SimRun, build_case, run_ideal
from .machine import machine_info, map_on_cores, save_result

_NAMES = tuple(QUANTITY_UNITS)
#: The series the bench runs besides the phases.
MEAN = "mean"

Row = tuple[Any, ...]


def plant_rows(case: Case) -> tuple[list[Row], int]:
    """Run the plant for `case` and keep every plant step's true signals (`fill_measurement`, in
    `QUANTITY_UNITS` order): row k holds the state after step k + 1. Also returns the control
    period in plant steps."""
    sim, _, total = build_case(case)
    m = Measurement()
    rows: list[Row] = []
    for _ in range(round(total / sim.dt_s)):
        sim.advance(1)
        fill_measurement(sim, m)
        rows.append(tuple(getattr(m, n) for n in _NAMES))
    return rows, sim.steps_per_control


def phase_snapshots(rows: Sequence[Row], period: int, phase: int) -> list[Row]:
    """The state `phase` plant steps after each control instant (row k·period - 1 + phase)."""
    if not 0 <= phase < period:
        raise ValueError(f"phase must lie in [0, {period})")
    return [rows[k - 1 + phase] for k in range(period, len(rows) - phase + 1, period)]


def mean_snapshots(rows: Sequence[Row], period: int) -> list[Row]:
    """Each control period's mean of the continuous signals, the discrete ones at its end (what
    `bench accuracy`'s ideal tier sees, `cases.PeriodMean`)."""
    means = PeriodMean()
    out = []
    for k, row in enumerate(rows, 1):
        means.add_row(row)
        if k % period == 0:
            out.append(means.take(row))
    return out


def _errors(config: Config, case: Case, law: str) -> dict[str, float]:
    """Final Ĉ − C of the ideal tier on each phase's samples and on the period means."""
    rows, period = plant_rows(case)
    series = {str(s): phase_snapshots(rows, period, s) for s in range(period)}
    series[MEAN] = mean_snapshots(rows, period)
    out = {}
    for name, snaps in series.items():
        run = SimRun(case, [], snaps, array("d", [case.c_true] * len(snaps)))
        out[name] = run_ideal(config, run, law).c_hat[-1] - case.c_true
    return out


def _worker(args: tuple[Config, Case, str]) -> dict[str, Any]:
    config, case, law = args
    return {"c_true": case.c_true, "c0": case.c0, "errors": _errors(config, case, law)}


def run_phases(config: Config, law: str = DEFAULT_LAW, jobs: int | None = None) -> dict[str, Any]:
    """The bench's JSON object: per paper case the errors by series, and per series the mean."""
    work = [(config, Case("paper", c, c0, 1), law) for c, c0 in PAPER_CASES]
    start = time.perf_counter()
    cases = map_on_cores(_worker, work, jobs)
    names = list(cases[0]["errors"])
    means = {n: statistics.fmean(c["errors"][n] for c in cases) for n in names}
    phases = [means[n] for n in names if n != MEAN]
    return {
        "bench": "phases",
        "law": law,
        "cases": cases,
        "mean_error": means,
        "phase_average": statistics.fmean(phases),
        "phase_spread": statistics.pstdev(phases),
        "wall_s": time.perf_counter() - start,
        "machine": machine_info(),
    }


def table(result: dict[str, Any]) -> str:
    """Per series, the three cases' final errors and their mean, as a Markdown table."""
    labels = [f"C {c['c_true']:g}, Ĉ₀ {c['c0']:g}" for c in result["cases"]]
    lines = [
        "| sampled at | " + " | ".join(labels) + " | mean |",
        "|---|" + "---|" * (len(labels) + 1),
    ]
    for name, mean in result["mean_error"].items():
        what = "period mean" if name == MEAN else f"{name} ms"
        cells = " | ".join(num(c["errors"][name], "+.4f") for c in result["cases"])
        lines.append(f"| {what} | {cells} | {num(mean, '+.4f')} |")
    return "\n".join(lines)


def main(config: Config, json_path: Path | None, jobs: int | None) -> int:
    result = run_phases(config, jobs=jobs)
    print(table(result))
    print(
        f"\nover the phases: mean {result['phase_average']:+.4f}, spread (σ) {result['phase_spread']:.4f}; "
        f"{len(result['cases'])} cases in {result['wall_s']:.1f} s on {result['machine']['summary']}"
    )
    save_result(json_path, result)
    return 0
