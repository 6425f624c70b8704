"""`torquecomp bench accuracy`: the paper's law and the default law side by side, on both sensor tiers.

Cases (`cases_for`): the paper's scenario with true C 1.0 (from Ĉ₀ 0.77), 0.77 and 1.2 (from
Ĉ₀ 1.0), several seeds; the four drive cycles with shifts, mode changes, grade and payload;
ageing, C drifting from 1.00 to 0.85 over a WLTC drive; and the conventional car's `lockup`
scenario with the paper's three (C, Ĉ₀), run with the conventional configuration. Each simulation
runs once and serves both tiers and both laws; simulations run in parallel, one per core.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from firmware_py.config import Config, default_config_path, load_config
from firmware_py.laws import DEFAULT_LAW, PAPER_LAW
from firmware_py.progress import Progress
from firmware_py.topology import CONVENTIONAL, TOPOLOGIES
from vcan_sim.cycles import CYCLE_FILES
from vcan_sim.scenarios import LOCKUP
from vcan_sim.timing import FIXED

from .bound import TrackingBound, crb_from_information
from .cases import Case, metrics, run_ideal, run_information, run_production, run_tracking_bound, simulate
from .machine import machine_info, save_result

LAWS = (PAPER_LAW, DEFAULT_LAW)
TIERS = ("ideal", "production")

#: Accuracy targets for the default law (README, Results). `production_paper_efficiency` is the
#: paper runs' spread over their Cramér-Rao bound, `production_paper_bias_sigma` their mean error
#: in units of that spread (absolute value); `ageing_after_300s_max` is met within its value plus
#: the drift-while-held floor (`_limit`).
TARGETS = {
    "ideal_paper_max": 0.002,
    "production_paper_median": 0.005,
    "ideal_lockup_max": 0.002,
    "production_lockup_median": 0.005,
    "production_paper_max": 0.01,
    "production_paper_efficiency": 1.1,
    "production_paper_bias_sigma": 0.3,
    "drive_cycle_max": 0.01,
    "ageing_after_300s_max": 0.01,
}

#: The tuning set: every parameter of the laws was chosen looking at these runs (and at seeds
#: below 1000 in diagnostics); docs/laws.md.
TUNING_PAPER_SEEDS = tuple(range(1, 13))
TUNING_CYCLE_SEEDS = (1,)
#: The validation set: seeds from 200001 on, never looked at while designing (docs/laws.md):
#: 72 seeds x the three paper cases = 216 runs; three seeds per drive cycle and for ageing.
VALIDATION_FIRST_SEED = 200_001
VALIDATION_PAPER_SEEDS = tuple(range(VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + 72))
VALIDATION_CYCLE_SEEDS = tuple(range(VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + 3))
#: The conventional car's `lockup` cases, the paper's (C, Ĉ₀), on 12 tuning seeds and 24
#: validation seeds (72 runs) of the same ranges.
TUNING_LOCKUP_SEEDS = tuple(range(1, 13))
VALIDATION_LOCKUP_SEEDS = tuple(range(VALIDATION_FIRST_SEED, VALIDATION_FIRST_SEED + 24))
#: The paper cases: (true C, Ĉ₀).
PAPER_CASES = ((1.0, 0.77), (0.77, 1.0), (1.2, 1.0))
#: The scenarios whose runs count as drive cycles in the verdict (ageing aside).
CYCLE_SCENARIOS = frozenset(CYCLE_FILES)


def _cycle_cases(seed: int) -> list[Case]:
    """The four drive cycles with their grade and payload, and ageing, on one seed: driven by the
    P2 hybrid, and by the conventional car (labels "conv-…")."""
    us06_grade = ((0.0, 0.0), (150.0, 3.0), (350.0, -2.0), (500.0, 0.0))
    p2 = [
        Case("wltc", 0.9, 1.0, seed, label="wltc"),
        Case("udds", 0.9, 1.0, seed, payload_kg=300.0, label="udds+300kg"),
        Case("us06", 1.1, 1.0, seed, grade=us06_grade, label="us06+grade"),
        Case("hwfet", 0.8, 1.0, seed, grade=((0.0, 2.0),), label="hwfet+2%"),
        Case("wltc", 1.0, 1.0, seed, c_end=0.85, label="wltc-ageing"),
    ]
    conventional = [dataclasses.replace(c, powertrain=CONVENTIONAL, label=f"conv-{c.label}") for c in p2]
    return p2 + conventional


def cases_for(
    quick: bool, validation: bool = False, clock_skew_ppm: float = 0.0, timing: str = FIXED
) -> list[Case]:
    """The case list: the tuning set, or with `validation` the validation set; `quick` keeps one
    seed of the paper cases and one `lockup` case (for tests); the ECUs' clocks skewed by up to
    `clock_skew_ppm`, sending with `timing` (`vcan_sim.timing`: fixed, or road).

    Twelve tuning seeds per paper case: the production tier's spread (σ ≈ 0.007) makes the median
    of nine runs move by ±0.003 between builds whose 36-run statistics agree."""
    paper_seeds = VALIDATION_PAPER_SEEDS if validation else TUNING_PAPER_SEEDS
    cycle_seeds = VALIDATION_CYCLE_SEEDS if validation else TUNING_CYCLE_SEEDS
    if quick:
        paper_seeds = paper_seeds[:1]
    lockup_seeds = VALIDATION_LOCKUP_SEEDS if validation else TUNING_LOCKUP_SEEDS
    cases = [Case("paper", c, c0, seed) for c, c0 in PAPER_CASES for seed in paper_seeds]
    if quick:
        cases.append(Case(LOCKUP, *PAPER_CASES[0], lockup_seeds[0]))
    else:
        cases += [Case(LOCKUP, c, c0, seed) for c, c0 in PAPER_CASES for seed in lockup_seeds]
        for seed in cycle_seeds:
            cases += _cycle_cases(seed)
    return [dataclasses.replace(c, clock_skew_ppm=clock_skew_ppm, timing=timing) for c in cases]


def configs_for(config: Config, conventional_config: Config | None = None) -> dict[str, Config]:
    """The configuration of each topology's cases: `config` for its own topology, the other's
    `conventional_config` (a conventional car's) or the shipped one (`default_config_path`)."""
    out = {config.vehicle.topology: config}
    if conventional_config is not None:
        found = conventional_config.vehicle.topology
        if found != CONVENTIONAL:
            raise ValueError(
                f"{conventional_config.source}: [vehicle] topology is {found!r}, not {CONVENTIONAL!r}"
            )
        out[CONVENTIONAL] = conventional_config
    for topology in TOPOLOGIES:
        if topology not in out:
            out[topology] = load_config(default_config_path(topology))
    return out


def evaluate(configs: Config | dict[str, Config], case: Case) -> list[dict[str, Any]]:
    """Simulate `case` once; run every law on every tier with the configuration of the case's
    topology (`configs_for`; a single Config serves its own topology); one result row each."""
    config = configs if isinstance(configs, Config) else configs[case.topology]
    run = simulate(case)
    rows = []
    for tier in TIERS:
        for law in LAWS:
            start = time.perf_counter()
            traj = run_ideal(config, run, law) if tier == "ideal" else run_production(config, run, law)
            row: dict[str, Any] = {
                "scenario": case.scenario,
                "topology": case.topology,
                "case": case.name,
                "tier": tier,
                "law": law,
                "c_true": case.c_true if case.c_end is None else case.c_end,
                "c_start": case.c_true,
                "c0": case.c0,
                "seed": case.seed,
                "grade": [list(p) for p in case.road().points],
                "payload_kg": case.payload_kg,
                "adapt_periods": traj.adapt_periods,
                "adapting_steps": traj.adapting_steps,
                "simulated_s": traj.t_s[-1] if len(traj.t_s) else 0.0,
                "estimator_wall_s": time.perf_counter() - start,
            }
            row.update(metrics(traj))
            row["error"] = row["c_final"] - row["c_true"]
            row["crb_sigma"] = None
            if tier == "production":
                info = run_information(config, run, traj)
                row["crb_sigma"] = crb_from_information(info)
                row["crb_sigma_locked"] = crb_from_information(
                    run_information(config, run, traj, locked=True)
                )
                if case.scenario in CYCLE_SCENARIOS:
                    row.update(_tracking_figures(run_tracking_bound(config, traj, info)))
            rows.append(row)
    return rows


def _tracking_figures(bound: TrackingBound) -> dict[str, float | None]:
    """A run's `TrackingBound` as JSON figures (None for an infinite σ: no information)."""

    def finite(x: float) -> float | None:
        return x if math.isfinite(x) else None

    return {
        "drift_bound_sigma_max": finite(bound.drift_sigma_max),
        "drift_bound_sigma_final": finite(bound.drift_sigma_final),
        "walk_bound_lag_final": finite(bound.walk_lag_final),
        "walk_bound_sigma_final": finite(bound.walk_sigma_final),
        "walk_bound_rms_after_300s": finite(bound.walk_rms_after_settle),
    }


def chance_within(limit: float, sigma: float | None) -> float | None:
    """P(|e| ≤ `limit`) for a Gaussian error e of standard deviation `sigma` (None: unknown)."""
    if sigma is None or not sigma > 0.0:
        return None
    return math.erf(limit / (sigma * math.sqrt(2.0)))


def _worker(args: tuple[dict[str, Config], Case]) -> list[dict[str, Any]]:
    return evaluate(*args)


def run_accuracy(
    config: Config,
    quick: bool = False,
    jobs: int | None = None,
    validation: bool = False,
    clock_skew_ppm: float = 0.0,
    conventional_config: Config | None = None,
    timing: str = FIXED,
) -> dict[str, Any]:
    """Every case of the tuning (or validation) set, in parallel; the JSON object of the bench.
    The P2 cases run with `config`, the conventional ones with `conventional_config` (default:
    the shipped torquecomp_conv.toml); on the road timing tier each as `road_timing_config` makes
    it."""
    configs = configs_for(config, conventional_config)
    cases = cases_for(quick, validation, clock_skew_ppm, timing)
    jobs = jobs or min(len(cases), os.cpu_count() or 1)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    progress = Progress(len(cases), "accuracy")
    if jobs == 1:
        for case in cases:
            rows += evaluate(configs, case)
            progress.advance()
    else:
        with multiprocessing.get_context("fork").Pool(jobs) as pool:
            for result in pool.imap_unordered(_worker, [(configs, c) for c in cases]):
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
        "set": "validation" if validation else "tuning",
        "clock_skew_ppm": clock_skew_ppm,
        "timing": timing,
        "seeds": sorted({c.seed for c in cases}),
        "cases": rows,
        "targets": TARGETS,
        "families": families(rows),
        "verdict": verdict(rows),
        "wall_s": time.perf_counter() - start,
        "machine": machine_info(),
        "config": str(config.source),
        "conventional_config": str(configs[CONVENTIONAL].source),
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
                    else (cycles and r["scenario"] in CYCLE_SCENARIOS and not r["case"].endswith("ageing"))
                )
            ]

        ideal = errs("ideal", "paper")
        prod = errs("production", "paper")
        lockup_ideal = errs("ideal", LOCKUP)
        lockup_prod = errs("production", LOCKUP)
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
        paper = family_figures(
            [r for r in rows if r["law"] == law and r["tier"] == "production" and r["scenario"] == "paper"]
        )
        lockup = family_figures(
            [r for r in rows if r["law"] == law and r["tier"] == "production" and r["scenario"] == LOCKUP]
        )
        figures: dict[str, Any] = {
            "ideal_paper_max": max(ideal) if ideal else None,
            "production_paper_median": statistics.median(prod) if prod else None,
            "production_paper_max": max(prod) if prod else None,
            "production_paper_efficiency": paper["efficiency"],
            "production_paper_bias_sigma": None if paper["bias_sigma"] is None else abs(paper["bias_sigma"]),
            "production_paper_bias": paper["bias"],
            "production_paper_sigma": paper["sigma"],
            "production_paper_crb_sigma": paper["crb_sigma"],
            "ideal_lockup_max": max(lockup_ideal) if lockup_ideal else None,
            "production_lockup_median": statistics.median(lockup_prod) if lockup_prod else None,
            "production_lockup_max": max(lockup_prod) if lockup_prod else None,
            "production_lockup_efficiency": lockup["efficiency"],
            "production_lockup_bias": lockup["bias"],
            "production_lockup_sigma": lockup["sigma"],
            "production_lockup_crb_sigma": lockup["crb_sigma"],
            "drive_cycle_max": max(cyc) if cyc else None,
            "ageing_after_300s_max": max(ageing) if ageing else None,
            # beside the targets (which the bench reads on the production tier): the ideal tier,
            # and how far C drifted while Ĉ was held for want of data (a floor for the ageing figure)
            "drive_cycle_max_ideal": max(cyc_ideal) if cyc_ideal else None,
            "ageing_after_300s_max_ideal": max(ageing_ideal) if ageing_ideal else None,
            "ageing_drift_while_held_max": max(held) if held else None,
        }
        if law == DEFAULT_LAW:
            figures.update(_bound_figures(rows, figures["ageing_drift_while_held_max"]))
            limits = {k: _limit(k, figures) for k in TARGETS}
            figures["met"] = {
                k: (v is not None and v <= limits[k]) for k, v in figures.items() if k in TARGETS
            }
        out[law] = figures
    return out


def _limit(key: str, figures: dict[str, Any]) -> float:
    """The value figure `key` must not exceed: its target, for ageing plus the drift-while-held
    floor (what C drifted while no law could see it)."""
    if key == "ageing_after_300s_max":
        return float(figures.get("ageing_after_300s_target") or TARGETS[key])
    return TARGETS[key]


def _bound_figures(rows: list[dict[str, Any]], held_floor: float | None) -> dict[str, Any]:
    """The bounds behind the targets, from the default law's production runs: the tracking bounds
    (`bound.TrackingBound`) of the drive cycles and ageing (how large the best causal estimator's
    σ gets, and the chance that even it meets the target there), and the constant-C bound on
    every locked step, the lock transients included (docs/laws.md section 7)."""
    mine = [
        r
        for r in rows
        if r["law"] == DEFAULT_LAW and r["tier"] == "production" and r["scenario"] in CYCLE_SCENARIOS
    ]
    ageing = [r for r in mine if r["case"].endswith("ageing")]
    cycles = [r for r in mine if not r["case"].endswith("ageing")]

    def worst(group: list[dict[str, Any]], key: str) -> float | None:
        values = [r[key] for r in group if r.get(key) is not None]
        return max(values) if values else None

    def rms(group: list[dict[str, Any]], key: str) -> float | None:
        values = [r[key] for r in group if r.get(key) is not None]
        return math.sqrt(statistics.fmean(x * x for x in values)) if values else None

    paper = [
        r for r in rows if r["law"] == DEFAULT_LAW and r["tier"] == "production" and r["scenario"] == "paper"
    ]
    target = TARGETS["ageing_after_300s_max"] + (held_floor or 0.0)
    drift = worst(ageing, "drift_bound_sigma_max")
    walk = worst(cycles, "walk_bound_sigma_final")
    return {
        "ageing_after_300s_target": target,
        "ageing_bound_drift_sigma_max": drift,
        "ageing_bound_chance": chance_within(target, drift),
        "ageing_bound_walk_rms": worst(ageing, "walk_bound_rms_after_300s"),
        "drive_cycle_bound_crb_sigma": worst(cycles, "crb_sigma"),
        "drive_cycle_bound_walk_sigma": walk,
        "drive_cycle_bound_chance": chance_within(TARGETS["drive_cycle_max"], walk),
        "drive_cycle_bound_crb_sigma_locked": worst(cycles, "crb_sigma_locked"),
        "production_paper_crb_sigma_locked": rms(paper, "crb_sigma_locked"),
    }


def family_figures(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Signed-error statistics of a set of runs: `bias` (mean Ĉ − C), its standard error, `sigma`
    (the spread, sample standard deviation), `crb_sigma` (the rms of the runs' Cramér-Rao bounds:
    the spread an efficient unbiased estimator would show), `efficiency` (sigma over crb_sigma),
    `bias_sigma` (bias over sigma), the median and worst |Ĉ − C| and how many exceed 0.01;
    `walk_sigma`, for runs that have it (the drive cycles), the rms of their random-walk bound's
    final σ (`bound.TrackingBound`): the spread a law with the default law's memory cannot beat."""
    errors = [r["error"] for r in rows if r.get("error") is not None and math.isfinite(r["error"])]
    bounds = [r["crb_sigma"] for r in rows if r.get("crb_sigma") is not None]
    walks = [r["walk_bound_sigma_final"] for r in rows if r.get("walk_bound_sigma_final") is not None]
    n = len(errors)
    bias = statistics.fmean(errors) if errors else None
    sigma = statistics.stdev(errors) if n >= 2 else None
    crb = math.sqrt(statistics.fmean(b * b for b in bounds)) if bounds else None
    return {
        "runs": n,
        "bias": bias,
        "bias_stderr": sigma / math.sqrt(n) if sigma is not None else None,
        "sigma": sigma,
        "crb_sigma": crb,
        "efficiency": sigma / crb if sigma is not None and crb else None,
        "walk_sigma": math.sqrt(statistics.fmean(w * w for w in walks)) if walks else None,
        "bias_sigma": bias / sigma if bias is not None and sigma else None,
        "median_abs_error": statistics.median(abs(e) for e in errors) if errors else None,
        "max_abs_error": max(abs(e) for e in errors) if errors else None,
        "above_0_01": sum(1 for e in errors if abs(e) > 0.01),
    }


def _family(row: dict[str, Any]) -> str:
    if row["scenario"] in _PAPER_LIKE_FAMILIES:
        return f"{row['scenario']} C {row['c_true']:.2f} from {row['c0']:.2f}"
    return str(row["case"])


#: The scenarios whose runs form a family per (C, Ĉ₀) and one of all three: the P2 car's `paper`
#: and the conventional car's `lockup`.
_PAPER_LIKE_FAMILIES = ("paper", LOCKUP)


def families(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """`family_figures` per law, tier and case family (each paper case, the three together, each
    drive cycle, ageing)."""
    out = []
    for law in LAWS:
        for tier in TIERS:
            mine = [r for r in rows if r["law"] == law and r["tier"] == tier]
            groups: dict[str, list[dict[str, Any]]] = {}
            for r in mine:
                groups.setdefault(_family(r), []).append(r)
                if r["scenario"] in _PAPER_LIKE_FAMILIES:
                    groups.setdefault(f"{r['scenario']} (all)", []).append(r)
            for name, group in groups.items():
                out.append({"family": name, "law": law, "tier": tier, **family_figures(group)})
    return out


def families_table(result: dict[str, Any], tier: str = "production") -> str:
    """The families of one tier as a Markdown table, both laws."""
    lines = [
        "| family | law | runs | bias (mean Ĉ−C) | σ | CRB σ | σ/CRB | walk σ | bias/σ | median \\|Ĉ−C\\| "
        "| worst | > 0.01 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def rank(f: dict[str, Any]) -> int:  # the paper cases, all of them, the lockup cases, all, the cycles
        name = str(f["family"])
        for i, scenario in enumerate(_PAPER_LIKE_FAMILIES):
            if name.startswith(f"{scenario} C"):
                return 2 * i
            if name == f"{scenario} (all)":
                return 2 * i + 1
        return 2 * len(_PAPER_LIKE_FAMILIES)

    # from the runs themselves, so that a figure added to `family_figures` needs no new run
    chosen = [f for f in families(result.get("cases", [])) if f["tier"] == tier]
    for f in sorted(chosen, key=lambda f: (LAWS.index(f["law"]), rank(f))):
        lines.append(
            f"| {f['family']} | {f['law']} | {f['runs']} | {num(f['bias'], '+.4f')} | {num(f['sigma'])} "
            f"| {num(f['crb_sigma'])} | {num(f['efficiency'], '.2f')} | {num(f['walk_sigma'])} "
            f"| {num(f['bias_sigma'], '+.2f')} | {num(f['median_abs_error'])} | {num(f['max_abs_error'])} "
            f"| {f['above_0_01']} |"
        )
    return "\n".join(lines)


#: The verdict's bound figures as table rows: (what, figure, chance figure or "").
_BOUND_ROWS = (
    (
        "ageing: largest σ after 300 s, C a line of unknown offset and slope",
        "ageing_bound_drift_sigma_max",
        "ageing_bound_chance",
    ),
    ("ageing: rms error after 300 s, C a random walk (the default law's)", "ageing_bound_walk_rms", ""),
    (
        "drive cycles: final σ, C a random walk (the default law's)",
        "drive_cycle_bound_walk_sigma",
        "drive_cycle_bound_chance",
    ),
    ("drive cycles: final σ, C constant for ever (no ageing followed)", "drive_cycle_bound_crb_sigma", ""),
    (
        "drive cycles: the same on every locked step (lock transients in)",
        "drive_cycle_bound_crb_sigma_locked",
        "",
    ),
    ("paper cases: CRB σ (rms), adapting steps", "production_paper_crb_sigma", ""),
    (
        "paper cases: the same on every locked step (lock transients in)",
        "production_paper_crb_sigma_locked",
        "",
    ),
)


def verdict_table(result: dict[str, Any]) -> str:
    """The default law's figures against the targets, the paper's law beside them."""
    v = result["verdict"]
    lines = ["| figure | target | default law | paper's law | met |", "|---|---|---|---|---|"]
    mine = v[DEFAULT_LAW]
    for key, target in TARGETS.items():
        d, p = mine.get(key), v[PAPER_LAW].get(key)
        met = mine["met"].get(key)
        limit = f"≤ {target}"
        if key == "ageing_after_300s_max" and mine.get("ageing_after_300s_target") is not None:
            limit = f"≤ {target} + floor = {mine['ageing_after_300s_target']:.4f}"
        lines.append(
            f"| {key.replace('_', ' ')} | {limit} | {num(d)} | {num(p)} | "
            f"{'yes' if met else ('no' if d is not None else '-')} |"
        )
    for key in ("drive_cycle_max_ideal", "ageing_after_300s_max_ideal", "ageing_drift_while_held_max"):
        if key in mine:
            d, p = mine[key], v[PAPER_LAW][key]
            lines.append(f"| {key.replace('_', ' ')} | - | {num(d)} | {num(p)} | - |")
    if (
        mine.get("ageing_bound_drift_sigma_max") is not None
        or mine.get("drive_cycle_bound_walk_sigma") is not None
    ):
        lines += [
            "",
            "The bounds behind the targets: the best estimator on the information of the steps the"
            " default law adapted on, or of every locked step (production tier; docs/laws.md section 7):",
            "",
        ]
        lines += ["| bound | value | its best chance of the target there |", "|---|---|---|"]
        for label, value, chance in _BOUND_ROWS:
            odds = num(mine.get(chance), ".2f") if chance else "-"
            lines.append(f"| {label} | {num(mine.get(value))} | {odds} |")
    return "\n".join(lines)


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
    return "\n".join([*lines, "", verdict_table(result)]) + "\n"


def num(value: float | None, spec: str = ".4f") -> str:
    """A figure for a table: `value` in format `spec`, or a dash where there is none."""
    return "-" if value is None else format(value, spec)


def main(
    config: Config,
    json_path: Path | None,
    quick: bool,
    jobs: int | None,
    validation: bool = False,
    clock_skew_ppm: float = 0.0,
    conventional_config: Config | None = None,
    timing: str = FIXED,
) -> int:
    try:
        configs = configs_for(config, conventional_config)
    except ValueError as exc:
        print(f"torquecomp bench accuracy: {exc}", file=sys.stderr)
        return 2
    result = run_accuracy(
        config,
        quick=quick,
        jobs=jobs,
        validation=validation,
        clock_skew_ppm=clock_skew_ppm,
        conventional_config=configs[CONVENTIONAL],
        timing=timing,
    )
    print(families_table(result) if validation else table(result))
    if validation:
        print("\n" + verdict_table(result))
    print(f"\n{len(result['cases'])} runs in {result['wall_s']:.1f} s on {result['machine']['summary']}")
    save_result(json_path, result)
    return 0
