"""`torquecomp bench draws`: which of a seed's draws moves the default law's error.

A seed draws the ECUs' timing (phases, latencies, jitter) and the sensor noise (`EcuBehaviour`).
The bench runs the paper scenario's three cases on the production tier three ways over tuning
seeds 1..N: the timing drawn per seed with the noise held at seed `--fixed`'s draw, the noise drawn
per seed with the timing held, and both drawn per seed. Each message draws its noise from a
stream of its own here (`EcuBehaviour.noise_per_message`), unlike `bench accuracy`: with one stream
in emission order, another timing would hand the frames other noise too. Per set it reports
the mean error, the spread σ, the runs' Cramér-Rao bound and the per-seed mean over the three
cases (a draw that is bad for the law shows in all three). Only tuning seeds: a seed from the
validation set's range is refused.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path
from typing import Any

from firmware_py.config import Config
from firmware_py.laws import DEFAULT_LAW

from .accuracy import PAPER_CASES, VALIDATION_FIRST_SEED, family_figures, num
from .cases import Case, run_crb_sigma, run_production, simulate
from .machine import machine_info, map_on_cores, save_result

#: The three ways of drawing (name, which draw follows the seed).
SETS = ("timing", "noise", "both")


def _case(kind: str, c_true: float, c0: float, seed: int, fixed: int) -> Case:
    """One run of a set; every set draws its noise per message, so that a timing drawn apart
    leaves the noise realisation alone (`EcuBehaviour.noise_per_message`)."""
    if kind == "timing":
        return Case("paper", c_true, c0, seed, timing_seed=seed, noise_seed=fixed, noise_per_message=True)
    if kind == "noise":
        return Case("paper", c_true, c0, seed, timing_seed=fixed, noise_seed=seed, noise_per_message=True)
    return Case("paper", c_true, c0, seed, noise_per_message=True)


def _worker(args: tuple[Config, str, Case]) -> dict[str, Any]:
    config, kind, case = args
    run = simulate(case, ideal=False)
    traj = run_production(config, run, DEFAULT_LAW)
    return {
        "set": kind,
        "seed": case.seed,
        "c_true": case.c_true,
        "c0": case.c0,
        "error": traj.c_hat[-1] - case.c_true,
        "crb_sigma": run_crb_sigma(config, run, traj),
    }


def run_draws(config: Config, seeds: int, fixed: int, jobs: int | None = None) -> dict[str, Any]:
    """The bench's JSON object: every run, and per set its figures and per-seed means."""
    if not 1 <= fixed < VALIDATION_FIRST_SEED or not 1 <= seeds < VALIDATION_FIRST_SEED - 1:
        raise ValueError(f"bench draws: tuning seeds only (below {VALIDATION_FIRST_SEED})")
    work = [
        (config, kind, _case(kind, c, c0, s, fixed))
        for kind in SETS
        for s in range(1, seeds + 1)
        for c, c0 in PAPER_CASES
    ]
    start = time.perf_counter()
    runs = map_on_cores(_worker, work, jobs)
    sets: dict[str, Any] = {}
    for kind in SETS:
        mine = [r for r in runs if r["set"] == kind]
        per_seed: dict[int, list[float]] = {}
        for r in mine:
            per_seed.setdefault(r["seed"], []).append(r["error"])
        means = {s: statistics.fmean(v) for s, v in sorted(per_seed.items())}
        sets[kind] = {
            **family_figures(mine),
            "per_seed_mean_error": means,
            "per_seed_mean_sigma": statistics.stdev(means.values()) if len(means) > 1 else None,
        }
    return {
        "bench": "draws",
        "seeds": list(range(1, seeds + 1)),
        "fixed_seed": fixed,
        "runs": runs,
        "sets": sets,
        "wall_s": time.perf_counter() - start,
        "machine": machine_info(),
    }


def table(result: dict[str, Any]) -> str:
    """The three sets as a Markdown table."""
    lines = [
        "| drawn per seed | held at seed | runs | mean Ĉ−C | σ | CRB σ | σ/CRB | σ of the per-seed means |",
        "|---|---|---|---|---|---|---|---|",
    ]
    held = {"timing": "noise", "noise": "timing", "both": "-"}
    for kind, f in result["sets"].items():
        lines.append(
            f"| {kind} | {held[kind]} {result['fixed_seed'] if kind != 'both' else ''} | {f['runs']} "
            f"| {num(f['bias'], '+.4f')} | {num(f['sigma'], '.4f')} | {num(f['crb_sigma'], '.4f')} "
            f"| {num(f['efficiency'], '.2f')} | {num(f['per_seed_mean_sigma'], '.4f')} |"
        )
    return "\n".join(lines)


def main(config: Config, json_path: Path | None, seeds: int, fixed: int, jobs: int | None) -> int:
    try:
        result = run_draws(config, seeds, fixed, jobs)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(table(result))
    print(f"\n{len(result['runs'])} runs in {result['wall_s']:.1f} s on {result['machine']['summary']}")
    save_result(json_path, result)
    return 0
