"""`torquecomp bench perf`: what the compensator costs, measured in one run on the same frames.

Method (printed with the results):
- the long log: one hour of a WLTC drive (the cycle repeated), 100 Hz per ECU message, written
  by the simulator once and cached in `build/bench/`; it is parsed once into memory (the parse
  rate is reported on its own);
- floor: a bare cantools decode loop over the same in-memory frames, `Message.decode(data,
  decode_choices=False)` after a dict lookup by identifier;
- replay: the compensator loop (`replay_frames`: codec with validity checks, one estimator
  step per 10 ms, output frames encoded) over the same frames, a fresh compensator each time;
- floor and replay run back to back in `ROUNDS` rounds; each figure is the median over the
  rounds (every round's time is in the JSON), and replay/floor is the median of the rounds' own
  ratios, so a load change between rounds does not skew it. On this shared machine one round
  varied by ±20 % (8.1 s and 10.2 s for the same hour, minutes apart);
- step time: `CompensatorLoop.step` (estimator, timeouts, encoding; decoding excluded), timed one
  by one with `perf_counter_ns` over the long log's first 60,000 periods, and `Estimator.step`
  alone over the paper's scenario (where it adapts most of the time);
- allocation: `torquecomp_tools.bench.alloc.AllocationProbe` over 30,000 steady periods of decode + step.
Everything runs in one process on one core; the machine's load average is recorded.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from firmware_py.config import Config
from firmware_py.logs import LogStats, read_frames
from firmware_py.loop import CompensatorLoop, NullSink, replay_frames
from firmware_py.wiring import build_compensator

from .alloc import AllocationProbe, decode_and_step
from .cases import Case, simulate
from .machine import CpuSteal, machine_info, save_result, share_text

LONG_LOG_S = 3600.0
#: Rounds of floor + replay; the figures are their medians.
ROUNDS = 3
CACHE = Path("build") / "bench"


def long_log(duration_s: float = LONG_LOG_S) -> Path:
    """The cached long log (written by vcan-sim on first use)."""
    path = CACHE / f"wltc-{int(duration_s)}s-seed1.log"
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        print(f"writing {path} ({duration_s:.0f} s of driving; cached for later runs)", file=sys.stderr)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "vcan_sim.cli",
                "--scenario",
                "wltc",
                "--duration",
                str(duration_s),
                "--c-true",
                "0.9",
                "--seed",
                "1",
                "--log",
                str(tmp),
            ],
            check=True,
        )
        tmp.rename(path)
    return path


class TimedLoop(CompensatorLoop):
    """A loop that times each step (bench only)."""

    def attach_timer(self, limit: int) -> None:
        self.limit = limit
        self.step_ns: list[int] = []

    def step(self, t_s: float) -> None:
        if len(self.step_ns) < self.limit:
            start = time.perf_counter_ns()
            super().step(t_s)
            self.step_ns.append(time.perf_counter_ns() - start)
        else:
            super().step(t_s)


def _percentiles(values_ns: list[int]) -> tuple[float, float]:
    ordered = sorted(values_ns)
    return statistics.median(ordered) / 1000.0, ordered[int(0.99 * (len(ordered) - 1))] / 1000.0


def run_perf(config: Config, duration_s: float = LONG_LOG_S) -> dict[str, Any]:
    path = long_log(duration_s)
    steal = CpuSteal()
    stats = LogStats()
    start = time.perf_counter()
    frames = list(read_frames(path, stats))
    parse_s = time.perf_counter() - start
    n = len(frames)

    floor_runs: list[float] = []
    replay_runs: list[float] = []
    steps = 0
    for _ in range(ROUNDS):
        comp = build_compensator(config, NullSink())
        by_id = {m.frame_id: m for m in comp.codec.dbc.messages}
        start = time.perf_counter()
        for _t, key, data in frames:
            by_id[key].decode(data, decode_choices=False)
        floor_runs.append(time.perf_counter() - start)
        start = time.perf_counter()
        replay_frames(comp.loop, frames)
        replay_runs.append(time.perf_counter() - start)
        steps = comp.loop.steps
    floor_s = statistics.median(floor_runs)
    replay_s = statistics.median(replay_runs)
    ratio = statistics.median(f / r for f, r in zip(floor_runs, replay_runs, strict=True))

    # Step times: a fresh loop, each step timed.
    timed = build_compensator(config, NullSink(), loop_class=TimedLoop)
    assert isinstance(timed.loop, TimedLoop)
    timed.loop.attach_timer(60_000)
    replay_frames(timed.loop, frames[: 60_000 * 6 + 6])
    step_median, step_p99 = _percentiles(timed.loop.step_ns)
    # The estimator alone, on the paper's scenario (mostly adapting, unlike a drive cycle's EV
    # stretches): frames decoded and timeouts checked untimed, then `Estimator.step` timed.
    paper = simulate(Case("paper", 0.77, 1.0, 1), ideal=False)
    est_comp = build_compensator(config, NullSink())
    codec, est = est_comp.codec, est_comp.estimator
    est_ns: list[int] = []
    periods_paper = [paper.frames[i : i + 6] for i in range(0, len(paper.frames), 6)]
    for period in periods_paper:
        for t_s, key, data in period:
            codec.decode(key, data, t_s)
        t_step = period[-1][0] + 0.001
        codec.check_timeouts(t_step)
        t0 = time.perf_counter_ns()
        est.step(codec.measurement, 0.01, codec.all_valid, codec.all_fresh, True, codec.all_current)
        est_ns.append(time.perf_counter_ns() - t0)
    est_adapting = est.adapting_steps / max(1, len(periods_paper))
    est_median, est_p99 = _percentiles(est_ns)

    # Allocation over decode + step, phase-aligned on 6,000 periods of the log.
    alloc = build_compensator(config, NullSink())
    periods = [frames[i : i + 6] for i in range(0, 36_000, 6)]
    probe = AllocationProbe()
    current0, peak0, current1, peak1 = probe.measure(decode_and_step(alloc, periods), 30_000)

    replay_rate = n / replay_s
    floor_rate = n / floor_s
    return {
        "bench": "perf",
        "log": str(path),
        "frames": n,
        "simulated_s": duration_s,
        "steps": steps,
        "log_parse_frames_per_s": n / parse_s,
        "cantools_decode_frames_per_s": floor_rate,
        "replay_frames_per_s": replay_rate,
        "replay_to_decode_ratio": ratio,
        "replay_cost_vs_decode": 1.0 / ratio,
        "replay_1h_s": 3600.0 / duration_s * replay_s,
        "rounds": ROUNDS,
        "replay_1h_s_runs": [3600.0 / duration_s * r for r in replay_runs],
        "cantools_decode_1h_s_runs": [3600.0 / duration_s * f for f in floor_runs],
        "replay_1h_with_parse_s": 3600.0 / duration_s * (replay_s + parse_s),
        "step_us_median": step_median,
        "step_us_p99": step_p99,
        "estimator_step_us_median": est_median,
        "estimator_step_us_p99": est_p99,
        "estimator_step_adapting_share": est_adapting,
        "alloc_growth_bytes": max(0, current1 - current0),
        "alloc_peak_growth_bytes": max(0, peak1 - peak0),
        "gc_collections": len(probe.collections),
        "targets": {
            "replay_to_decode_ratio_min": 0.4,
            "replay_to_decode_ratio_better": 0.67,
            "replay_1h_s_max": 10.0,
        },
        "machine": machine_info(),
        "cpu_steal_share": steal.share(),
    }


def _spread(runs: list[float] | None) -> str:
    return f"{min(runs):.1f}-{max(runs):.1f} s" if runs else "one round"


def report(r: dict[str, Any]) -> str:
    return "\n".join(
        [
            "| measure | value |",
            "|---|---|",
            f"| frames (1 h of driving, 6 ECU messages at 100 Hz) | {r['frames']:,} |",
            f"| bare cantools decode | {r['cantools_decode_frames_per_s']:,.0f} frames/s |",
            f"| replay (codec + validity + estimator + encoding) | "
            f"{r['replay_frames_per_s']:,.0f} frames/s |",
            f"| replay / bare decode | {r['replay_to_decode_ratio']:.2f} (target ≥ 0.40; 0.67 better) |",
            f"| one hour replayed, median of {r.get('rounds', 1)} rounds (fastest-slowest) | "
            f"{r['replay_1h_s']:.1f} s ({_spread(r.get('replay_1h_s_runs'))}; target < 10 s); "
            f"with log parsing {r['replay_1h_with_parse_s']:.1f} s |",
            f"| candump parsing | {r['log_parse_frames_per_s']:,.0f} frames/s |",
            f"| loop step (decode excluded), median / p99 | {r['step_us_median']:.1f} / "
            f"{r['step_us_p99']:.1f} µs |",
            f"| estimator step alone (paper scenario, {100 * r['estimator_step_adapting_share']:.0f} % "
            f"of steps adapting), median / p99 | {r['estimator_step_us_median']:.1f} / "
            f"{r['estimator_step_us_p99']:.1f} µs |",
            f"| steady-state allocation (30,000 periods) | {r['alloc_growth_bytes']} B current, "
            f"{r['alloc_peak_growth_bytes']} B peak growth, {r['gc_collections']} collections |",
            f"| CPU stolen by the hypervisor during the run | {share_text(r.get('cpu_steal_share'))} |",
        ]
    )


def main(config: Config, json_path: Path | None, duration_s: float) -> int:
    result = run_perf(config, duration_s)
    print(report(result))
    print(f"\nmeasured on {result['machine']['summary']}")
    save_result(json_path, result)
    return 0
