"""The ideal tier's period means and `bench phases`' sampling: what each series holds."""

from __future__ import annotations

import math

import pytest

from firmware_py.measurement import QUANTITY_UNITS, Measurement
from torquecomp_tools.bench.cases import PeriodMean
from torquecomp_tools.bench.phases import mean_snapshots, phase_snapshots
from vcan_sim.ideal import fill_measurement
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation

NAMES = tuple(QUANTITY_UNITS)
SPEED = NAMES.index("motor_speed_rad_s")  # (any continuous quantity)
GEAR = NAMES.index("gear")


def _state(sim) -> tuple:
    m = Measurement()
    fill_measurement(sim, m)
    return tuple(getattr(m, n) for n in NAMES)


def test_an_observer_sees_every_step_and_changes_nothing() -> None:
    """Stepping one at a time for `on_step` integrates exactly what whole control periods do."""
    config = ScenarioConfig("paper", 6.0, CProfile(0.9, 0.9, 6.0))
    plain = build_simulation(config)
    observed = build_simulation(config)
    seen: list[int] = []
    observed.on_step = lambda sim: seen.append(sim.step_index)
    for n in (1, 9, 10, 23, 1000, 3000):
        plain.advance(n)
        observed.advance(n)
        assert _state(observed) == _state(plain)  # bit for bit
    assert seen == list(range(1, plain.step_index + 1))


def test_period_means_average_the_continuous_signals_and_keep_the_discrete_ones() -> None:
    rows = []
    for k in range(30):
        row = [0.0] * len(NAMES)
        row[SPEED] = float(k)  # a ramp: each period's mean is its middle
        row[GEAR] = 1 + k // 10
        rows.append(tuple(row))
    snaps = mean_snapshots(rows, 10)
    assert [s[SPEED] for s in snaps] == [4.5, 14.5, 24.5]
    assert [s[GEAR] for s in snaps] == [1, 2, 3]  # the period's last, not a mean
    means = PeriodMean()
    now = rows[0]
    assert means.take(now) == now  # nothing added: the value as it is


def test_phase_snapshots_take_the_state_s_steps_after_each_control_instant() -> None:
    rows = [tuple(float(k) for _ in NAMES) for k in range(35)]
    assert [r[0] for r in phase_snapshots(rows, 10, 0)] == [9.0, 19.0, 29.0]
    assert [r[0] for r in phase_snapshots(rows, 10, 3)] == [12.0, 22.0, 32.0]
    with pytest.raises(ValueError, match="phase"):
        phase_snapshots(rows, 10, 10)


def test_the_ideal_tier_takes_period_means_and_keeps_the_instants_for_the_bound() -> None:
    from torquecomp_tools.bench.cases import Case, simulate

    run = simulate(Case("paper", 0.9, 1.0, 1, duration_s=4.0))
    assert len(run.ideal_snapshots) == len(run.snapshots)
    j = NAMES.index("engine_speed_rad_s")  # the engine is cranked and run up from 2 s
    inside = differs = 0
    for k in range(200, 400):
        before, now, mean = run.snapshots[k - 1][j], run.snapshots[k][j], run.ideal_snapshots[k][j]
        assert math.isfinite(mean)
        if min(before, now) - 1e-9 <= mean <= max(before, now) + 1e-9:
            inside += 1
        differs += mean != now
    assert differs > 150  # not the instantaneous value...
    assert inside > 150  # ...but, mostly, one between the period's two ends


def test_bench_phases_shows_the_aliasing_and_the_period_means_without_it(tmp_path) -> None:
    import json

    from tests.conftest import run_cli

    path = tmp_path / "phases.json"
    result = run_cli("bench", "phases", "--json", str(path))
    assert result.returncode == 0, result.stderr
    r = json.loads(path.read_text())
    assert r["bench"] == "phases" and len(r["cases"]) == 3
    means = r["mean_error"]
    assert list(means) == [*map(str, range(10)), "mean"]
    assert r["phase_spread"] > 0.002  # the command ripple, aliased: C moves with the sampling phase
    assert max(means.values()) - min(means.values()) > 0.006
    for case in r["cases"]:  # the period means carry none of it: the ideal tier's target holds
        assert abs(case["errors"]["mean"]) <= 0.002
