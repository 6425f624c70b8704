"""`torquecomp bench accuracy`: the paper's law and the default law side by side, on both sensor tiers.

Cases (`cases_for`): the paper's scenario with true C 1.0 (from Ĉ₀ 0.77), 0.77 and 1.2 (from
Ĉ₀ 1.0), several seeds; the four drive cycles with shifts, mode changes, grade and payload;
and ageing, C drifting from 1.00 to 0.85 over a WLTC drive. Each simulation runs once and
serves both tiers and both laws; simulations run in parallel, one per core.
"""

from __future__ import annotations

import multiprocessing
import os
import statistics
import time
from pathlib import Path
from typing import Any

from firmware_py.config import Config
from firmware_py.laws import DEFAULT_LAW, PAPER_LAW
from firmware_py.progress import Progress

from .cases import Case, metrics, run_ideal, run_production, simulate
from .machine import machine_info, save_result

LAWS = (PAPER_LAW, DEFAULT_LAW)
TIERS = ("ideal", "production")

#: Accuracy targets for the default law (README, Results).
TARGETS = {
    "ideal_paper_max": 0.002,
    "production_paper_median": 0.005,
    "production_paper_max": 0.01,
    "drive_cycle_max": 0.01,
    "ageing_after_300s_max": 0.01,
}


def cases_for(quick: bool) -> list[Case]:
    """The case list; `quick` keeps one seed of the paper cases and a short cycle (for tests).

    Twelve seeds per paper case: the production tier's spread (σ ≈ 0.007) makes the median of
    nine runs move by ±0.003 between builds whose 36-run statistics agree."""
    seeds = (1,) if quick else tuple(range(1, 13))
    cases = [Case("paper", c, c0, seed) for c, c0 in ((1.0, 0.77), (0.77, 1.0), (1.2, 1.0)) for seed in seeds]
    if quick:
        return cases
    cases += [
        Case("wltc", 0.9, 1.0, 1, label="wltc"),
        Case("udds", 0.9, 1.0, 1, payload_kg=300.0, label="udds+300kg"),
        Case(
            "us06",
            1.1,
            1.0,
            1,
            grade=((0.0, 0.0), (150.0, 3.0), (350.0, -2.0), (500.0, 0.0)),
            label="us06+grade",
        ),
        Case("hwfet", 0.8, 1.0, 1, grade=((0.0, 2.0),), label="hwfet+2%"),
        Case("wltc", 1.0, 1.0, 1, c_end=0.85, label="wltc-ageing"),
    ]
    return cases


def evaluate(config: Config, case: Case) -> list[dict[str, Any]]:
    """Simulate `case` once; run every law on every tier; one result row each."""
    run = simulate(case)
    rows = []
    for tier in TIERS:
        for law in LAWS:
            start = time.perf_counter()
            traj = run_ideal(config, run, law) if tier == "ideal" else run_production(config, run, law)
            row: dict[str, Any] = {
                "scenario": case.scenario,
                "case": case.name,
                "tier": tier,
                "law": law,
                "c_true": case.c_true if case.c_end is None else case.c_end,
                "c_start": case.c_true,
                "c0": case.c0,
                "seed": case.seed,
                "grade": [list(p) for p in case.grade],
                "payload_kg": case.payload_kg,
                "adapt_periods": traj.adapt_periods,
                "adapting_steps": traj.adapting_steps,
                "simulated_s": traj.t_s[-1] if len(traj.t_s) else 0.0,
                "estimator_wall_s": time.perf_counter() - start,
            }
            row.update(metrics(traj))
            rows.append(row)
    return rows


def _worker(args: tuple[Config, Case]) -> list[dict[str, Any]]:
    return evaluate(*args)


def run_accuracy(config: Config, quick: bool = False, jobs: int | None = None) -> dict[str, Any]:
    """Every case, in parallel; the JSON object of the bench."""
    cases = cases_for(quick)
    jobs = jobs or min(len(cases), os.cpu_count() or 1)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    progress = Progress(len(cases), "accuracy")
    if jobs == 1:
        for case in cases:
            rows += evaluate(config, case)
            progress.advance()
    else:
        with multiprocessing.get_context("fork").Pool(jobs) as pool:
            for result in pool.imap_unordered(_worker, [(config, c) for c in cases]):
                rows += result
                progress.advance()
    progress.close()
    order = {c.name + str(c.seed) + str(c.c_true): i for i, c in enumerate(cases)}
    rows.sort(
        key=lambda r: (
            order[r["case"] + str(r["seed"]) + str(r["c_start"])],
            TIERS.index(r["tier"]),
            LAWS.index(r["law"]),
        )
    )
    return {
        "bench": "accuracy",
        "cases": rows,
        "targets": TARGETS,
        "verdict": verdict(rows),
        "wall_s": time.perf_counter() - start,
        "machine": machine_info(),
        "config": str(config.source),
    }


def verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The default law's figures against the targets, and the paper law's beside them."""
    out: dict[str, Any] = {}
    for law in LAWS:

        def errs(tier: str, scenario: str | None = None, cycles: bool = False, law: str = law) -> list[float]:
            return [
                r["abs_error"]
                for r in rows
                if r["law"] == law
                and r["tier"] == tier
                and (
                    r["scenario"] == scenario
                    if scenario
                    else (cycles and r["scenario"] != "paper" and not r["case"].endswith("ageing"))
                )
            ]

        ideal = errs("ideal", "paper")
        prod = errs("production", "paper")
        cyc = errs("production", cycles=True)

        def ageing_figure(tier: str, key: str, law: str = law) -> list[float]:
            return [
                r[key]
                for r in rows
                if r["law"] == law
                and r["tier"] == tier
                and r["case"].endswith("ageing")
                and r.get(key) is not None
            ]

        ageing = ageing_figure("production", "max_error_after_settle")
        cyc_ideal = errs("ideal", cycles=True)
        held = ageing_figure("ideal", "max_drift_while_held_after_settle")
        ageing_ideal = ageing_figure("ideal", "max_error_after_settle")
        figures: dict[str, Any] = {
            "ideal_paper_max": max(ideal) if ideal else None,
            "production_paper_median": statistics.median(prod) if prod else None,
            "production_paper_max": max(prod) if prod else None,
            "drive_cycle_max": max(cyc) if cyc else None,
            "ageing_after_300s_max": max(ageing) if ageing else None,
            # beside the targets (which the bench reads on the production tier): the ideal tier,
            # and how far C drifted while Ĉ was held for want of data (a floor for the ageing figure)
            "drive_cycle_max_ideal": max(cyc_ideal) if cyc_ideal else None,
            "ageing_after_300s_max_ideal": max(ageing_ideal) if ageing_ideal else None,
            "ageing_drift_while_held_max": max(held) if held else None,
        }
        if law == DEFAULT_LAW:
            figures["met"] = {
                k: (v is not None and v <= TARGETS[k]) for k, v in figures.items() if k in TARGETS
            }
        out[law] = figures
    return out


def table(result: dict[str, Any]) -> str:
    """The cases as a Markdown table, the two laws side by side."""
    lines = [
        "| case | tier | C | Ĉ₀ | seed | paper: final \\|Ĉ−C\\| | default: final \\|Ĉ−C\\| "
        "| default: t to 1 % (s) | default: max after 1 % | default: periods |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = result["cases"]
    for r in rows:
        if r["law"] != DEFAULT_LAW:
            continue
        paper = next(
            p
            for p in rows
            if p["law"] == PAPER_LAW
            and p["case"] == r["case"]
            and p["tier"] == r["tier"]
            and p["seed"] == r["seed"]
            and p["c_start"] == r["c_start"]
        )
        c = f"{r['c_start']:.2f}→{r['c_true']:.2f}" if r["c_start"] != r["c_true"] else f"{r['c_true']:.2f}"
        t1 = "-" if r["time_to_1pct_s"] is None else f"{r['time_to_1pct_s']:.1f}"
        worst = "-" if r["max_error_after_1pct"] is None else f"{r['max_error_after_1pct']:.4f}"
        lines.append(
            f"| {r['case']} | {r['tier']} | {c} | {r['c0']:.2f} | {r['seed']} | {paper['abs_error']:.4f} "
            f"| {r['abs_error']:.4f} | {t1} | {worst} | {r['adapt_periods']} |"
        )
    v = result["verdict"]
    lines.append("")
    lines.append("| figure | target | default law | paper's law | met |")
    lines.append("|---|---|---|---|---|")
    for key, target in TARGETS.items():
        d, p = v[DEFAULT_LAW][key], v[PAPER_LAW][key]
        met = v[DEFAULT_LAW]["met"].get(key)
        lines.append(
            f"| {key.replace('_', ' ')} | ≤ {target} | {_fmt(d)} | {_fmt(p)} | "
            f"{'yes' if met else ('no' if d is not None else '-')} |"
        )
    for key in ("drive_cycle_max_ideal", "ageing_after_300s_max_ideal", "ageing_drift_while_held_max"):
        if key in v[DEFAULT_LAW]:
            d, p = v[DEFAULT_LAW][key], v[PAPER_LAW][key]
            lines.append(f"| {key.replace('_', ' ')} | - | {_fmt(d)} | {_fmt(p)} | - |")
    return "\n".join(lines)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"


def main(config: Config, json_path: Path | None, quick: bool, jobs: int | None) -> int:
    result = run_accuracy(config, quick=quick, jobs=jobs)
    print(table(result))
    print(f"\n{len(result['cases'])} runs in {result['wall_s']:.1f} s on {result['machine']['summary']}")
    save_result(json_path, result)
    return 0
