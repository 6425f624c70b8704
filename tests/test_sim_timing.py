"""The road timing tier (vcan_sim.timing): each message's gaps as a road car's were logged."""

from __future__ import annotations

import random
import statistics

import pytest

from vcan_sim.frames import build_packers, load_database
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour, FrameStream
from vcan_sim.timing import ROAD_GAPS_S, gap_quantile, gap_sampler, longest_gap_s, mean_gap_s

IDS = {"ENG_1": 0x100, "ENG_2": 0x101, "MOT_1": 0x110, "TCU_1": 0x120, "ABS_1": 0x130, "HCU_1": 0x140}


def test_the_gap_distribution_has_the_logged_quantiles() -> None:
    for gaps in ROAD_GAPS_S.values():
        assert [gap_quantile(gaps, u) for u in (0.01, 0.5, 0.99)] == pytest.approx(list(gaps))
    draw = gap_sampler((0.022, 0.033, 0.040), 0.001, random.Random(3))
    steps = sorted(draw() for _ in range(20_000))
    assert statistics.mean(steps) * 0.001 == pytest.approx(mean_gap_s("ENG_1"), abs=2e-4)
    with pytest.raises(ValueError, match="in order"):
        gap_sampler((0.04, 0.033, 0.022), 0.001, random.Random(3))


def _gaps_ms(timing: str, seed: int, seconds: float = 20.0) -> dict[str, list[float]]:
    sim = build_simulation(ScenarioConfig("paper", seconds))
    stream = FrameStream(sim, build_packers(load_database()), EcuBehaviour(seed=seed, timing=timing))
    times: dict[int, list[int]] = {}
    for t_us, can_id, _ in stream.frames(seconds):
        times.setdefault(can_id, []).append(t_us)
    return {
        name: sorted((b - a) / 1000.0 for a, b in zip(times[i], times[i][1:], strict=False))
        for name, i in IDS.items()
    }


def test_every_message_is_sent_with_its_road_figures() -> None:
    gaps = _gaps_ms("road", seed=11)
    assert statistics.median(gaps["MOT_1"]) == pytest.approx(10.0, abs=0.1)  # no figures: its cycle
    for name, (low, median, high) in ROAD_GAPS_S.items():
        g = gaps[name]
        n = len(g)
        assert statistics.median(g) == pytest.approx(median * 1e3, abs=1.0), name
        assert g[n // 100] == pytest.approx(low * 1e3, abs=1.0), name  # within a plant step and jitter
        assert g[99 * n // 100] == pytest.approx(high * 1e3, abs=1.0), name
        assert g[-1] <= longest_gap_s([name]) * 1e3 + 1.5
    # the fixed tier: every message at the contract's 10 ms
    for g in _gaps_ms("fixed", seed=11, seconds=5.0).values():
        assert statistics.median(g) == pytest.approx(10.0, abs=0.1) and g[-1] < 11.0


def test_the_road_tier_is_reproducible_and_drawn_from_the_seed() -> None:
    assert _gaps_ms("road", seed=5, seconds=3.0) == _gaps_ms("road", seed=5, seconds=3.0)
    assert _gaps_ms("road", seed=5, seconds=3.0) != _gaps_ms("road", seed=6, seconds=3.0)


def test_an_unknown_timing_is_refused() -> None:
    with pytest.raises(ValueError, match="choose from fixed, road"):
        EcuBehaviour(timing="sometimes")


def test_the_bench_configures_a_car_that_sends_so() -> None:
    from firmware_py.config import default_config_path, load_config
    from torquecomp_tools.bench.cases import ROAD_ALIGN_MARGIN_S, road_timing_config

    config = road_timing_config(load_config(default_config_path()))
    rules = config.contract.messages
    assert rules["ENG_1"].cycle_time_s == 0.033 and rules["ABS_1"].cycle_time_s == 0.011
    assert config.loop.align_delay_s == pytest.approx(longest_gap_s(list(ROAD_GAPS_S)) + ROAD_ALIGN_MARGIN_S)
