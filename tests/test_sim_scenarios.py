"""Scenarios: the paper's three engagements, the negative variants, drive cycles, C drift."""

from __future__ import annotations

import itertools
import math
import statistics
from dataclasses import dataclass, field

import pytest

from firmware_py.measurement import CLUTCH_LOCKED as LOCKED
from firmware_py.measurement import CLUTCH_SLIPPING as SLIPPING
from vcan_sim.params import RPM_PER_RAD_S
from vcan_sim.profiles import CProfile, parse_c_true, parse_grade
from vcan_sim.scenarios import SCENARIOS, ScenarioConfig, build_simulation


@dataclass
class Trace:
    """Samples every 10 ms."""

    t: list[float] = field(default_factory=list)
    v_kmh: list[float] = field(default_factory=list)
    ref_kmh: list[float] = field(default_factory=list)
    ec: list[int] = field(default_factory=list)
    we_rpm: list[float] = field(default_factory=list)
    wm_rpm: list[float] = field(default_factory=list)
    nominal: list[float] = field(default_factory=list)
    true_net: list[float] = field(default_factory=list)
    c: list[float] = field(default_factory=list)
    gear: list[int] = field(default_factory=list)
    gbx_locked: list[bool] = field(default_factory=list)
    shift: list[bool] = field(default_factory=list)
    running: list[bool] = field(default_factory=list)


def _run(config: ScenarioConfig) -> Trace:
    sim = build_simulation(config)
    tr = Trace()
    p = sim.plant
    n = round(config.run_duration_s() / 0.01)
    for _ in range(n):
        sim.advance(10)
        tr.t.append(sim.t_s)
        tr.v_kmh.append(p.vehicle_speed_m_s() * 3.6)
        tr.ref_kmh.append(sim.supervisor.reference(sim.t_s)[0] * 3.6)
        tr.ec.append(p.engine_clutch_state())
        tr.we_rpm.append(p.engine_speed_rad_s * RPM_PER_RAD_S)
        tr.wm_rpm.append(p.motor_speed_rad_s * RPM_PER_RAD_S)
        tr.nominal.append(p.engine_torque_nominal_nm())
        tr.true_net.append(p.engine_torque_net_true_nm())
        tr.c.append(p.c_true)
        tr.gear.append(p.gear)
        tr.gbx_locked.append(p.gearbox_clutch_locked)
        tr.shift.append(sim.tcu.shift_in_progress)
        tr.running.append(sim.ems.running)
    return tr


def _periods(flags: list[bool]) -> list[tuple[int, int]]:
    """[start, end) index ranges where flags is True."""
    out = []
    start = None
    for i, f in enumerate(flags):
        if f and start is None:
            start = i
        elif not f and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(flags)))
    return out


@pytest.fixture(scope="module")
def paper() -> Trace:
    return _run(ScenarioConfig("paper", c_true=CProfile(0.77, 0.77, 60.0)))


def test_scenario_names() -> None:
    assert SCENARIOS == ("paper", "ev-only", "slip-only", "wltc", "udds", "us06", "hwfet", "lockup")
    with pytest.raises(ValueError, match="unknown scenario"):
        build_simulation(ScenarioConfig("nope"))


def test_paper_locks_three_times_for_about_eleven_seconds(paper: Trace) -> None:
    locked = _periods([s == LOCKED for s in paper.ec])
    assert len(locked) == 3
    for a, b in locked:
        assert 10.0 <= (b - a) * 0.01 <= 13.0
        # engine started and synchronised by a slipping clutch just before
        slipping = sum(1 for s in paper.ec[max(0, a - 150) : a] if s == SLIPPING)
        assert slipping * 0.01 >= 0.2
        assert all(paper.running[a:b])
        assert all(1200.0 <= w <= 3000.0 for w in paper.we_rpm[a:b])
        assert (
            max(abs(e - m) for e, m in zip(paper.we_rpm[a + 10 : b], paper.wm_rpm[a + 10 : b], strict=True))
            < 25
        )
    assert paper.t[-1] == pytest.approx(60.0)


def test_paper_one_gear_clutch_engaged_speed_in_band(paper: Trace) -> None:
    assert set(paper.gear) == {3}
    assert all(paper.gbx_locked)
    assert not any(paper.shift)
    assert min(paper.v_kmh) >= 47.0 and max(paper.v_kmh) <= 53.0


def test_paper_engine_torque_varies_in_each_locked_period(paper: Trace) -> None:
    for a, b in _periods([s == LOCKED for s in paper.ec]):
        seg = paper.nominal[a:b]
        assert max(seg) - min(seg) > 35.0
        assert statistics.pstdev(seg) > 8.0
        steps = sum(1 for x, y in itertools.pairwise(seg) if abs(y - x) > 1.0)
        assert steps >= 5  # fast changes (steps, chirp), not only slow drift


def test_true_engine_torque_is_c_times_the_map(paper: Trace) -> None:
    for nominal, true, c in zip(paper.nominal, paper.true_net, paper.c, strict=True):
        assert true == pytest.approx(c * nominal, rel=1e-12, abs=1e-12)
    assert set(paper.c) == {0.77}


@pytest.mark.parametrize("name", ["ev-only", "slip-only"])
def test_negative_scenarios_never_lock(name: str) -> None:
    tr = _run(ScenarioConfig(name))
    assert LOCKED not in tr.ec
    assert min(tr.v_kmh) >= 47.0 and max(tr.v_kmh) <= 53.0
    if name == "ev-only":
        assert not any(tr.running)
        assert set(tr.ec) == {0}
    else:
        slipping_s = sum(1 for s in tr.ec if s == SLIPPING) * 0.01
        assert slipping_s > 30.0
        running = [n for n, r, s in zip(tr.nominal, tr.running, tr.ec, strict=True) if r and s == SLIPPING]
        assert max(running) - min(running) > 5.0  # the engine torque varies while slipping


def test_c_drift_is_linear_over_the_run() -> None:
    profile = parse_c_true("1.0:0.85", 20.0)
    tr = _run(ScenarioConfig("paper", duration_s=20.0, c_true=profile))
    for t, c in zip(tr.t, tr.c, strict=True):
        expected = 1.0 - 0.15 * min(t - 0.01, 20.0) / 20.0  # C is updated at each control instant
        assert c == pytest.approx(expected, abs=1e-9)
    assert tr.c[-1] == pytest.approx(0.85, abs=1e-3)


def test_drive_cycle_is_followed_with_shifts_and_engagements() -> None:
    tr = _run(ScenarioConfig("udds", duration_s=140.0))
    err = [v - r for v, r in zip(tr.v_kmh, tr.ref_kmh, strict=True)]
    rms = math.sqrt(sum(e * e for e in err) / len(err))
    assert rms < 1.0
    assert max(abs(e) for e in err) < 5.0
    assert len(set(tr.gear)) >= 3
    assert any(tr.shift)
    assert len(_periods([s == LOCKED for s in tr.ec])) >= 2
    assert max(tr.wm_rpm) < 4000.0
    assert min(w for w, s in zip(tr.we_rpm, tr.ec, strict=True) if s == LOCKED) > 1000.0


@pytest.mark.parametrize("name", ["wltc", "us06", "hwfet"])
def test_other_cycles_start_and_drive(name: str) -> None:
    tr = _run(ScenarioConfig(name, duration_s=40.0))
    err = [abs(v - r) for v, r in zip(tr.v_kmh, tr.ref_kmh, strict=True)]
    assert max(err) < 8.0
    assert max(tr.v_kmh) > 20.0


def test_grade_and_payload_need_more_torque() -> None:
    def motor_torque(grade: str, payload: float) -> float:
        sim = build_simulation(
            ScenarioConfig("ev-only", duration_s=15.0, grade=parse_grade(grade), payload_kg=payload)
        )
        sim.advance(15_000)
        return sim.plant.motor_torque_nm

    flat = motor_torque("0", 0.0)
    assert motor_torque("2", 0.0) > flat + 20.0
    assert motor_torque("0", 400.0) > flat + 1.0
    assert motor_torque("0:0,5:2,10:0", 0.0) == pytest.approx(flat, abs=1.0)  # back to flat at 10 s
