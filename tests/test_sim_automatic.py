"""The conventional car on the drive cycles (vcan_sim.automatic): engine, lock-up clutch, shifts."""

from __future__ import annotations

import statistics

import pytest

from vcan_sim.cycles import load_cycle
from vcan_sim.params import RPM_PER_RAD_S
from vcan_sim.scenarios import ScenarioConfig, build_simulation


def _drive(name: str, seconds: float) -> dict[str, float]:
    sim = build_simulation(ScenarioConfig(name, seconds, powertrain="conventional"))
    cycle = load_cycle(name)
    plant, tcu = sim.plant, sim.tcu
    errors, locked, slowest, steps = [], 0, float("inf"), 0
    locked_in_shift = motor = 0
    gears = set()
    while sim.t_s < seconds:
        sim.advance(sim.steps_per_control)
        errors.append(abs(plant.vehicle_speed_m_s() - cycle.reference(sim.t_s)[0]))
        steps += 1
        locked += plant.engine_clutch_locked
        locked_in_shift += plant.engine_clutch_locked and tcu.shift_in_progress
        motor += plant.motor_torque_nm != 0.0
        slowest = min(slowest, plant.engine_speed_rad_s)
        gears.add(tcu.gear)
    return {
        "mean_error_m_s": statistics.fmean(errors),
        "locked_fraction": locked / steps,
        "locked_in_shift": locked_in_shift,
        "motor_steps": motor,
        "slowest_rpm": slowest * RPM_PER_RAD_S,
        "top_gear": max(gears),
    }


def test_the_conventional_car_follows_a_drive_cycle_with_its_automatic_gearbox() -> None:
    r = _drive("wltc", 600.0)
    assert r["mean_error_m_s"] < 0.5  # the driver follows the cycle
    assert r["top_gear"] >= 4  # it shifts up through the gears (76 km/h at most in the first 600 s)
    assert 0.1 < r["locked_fraction"] < 0.9  # locked in gear above 1300 rpm, open to launch and crawl
    assert r["locked_in_shift"] == 0  # every shift with the lock-up clutch open
    assert r["motor_steps"] == 0  # no motor
    assert r["slowest_rpm"] > 500.0  # the engine idles at standstill, never stalls


def test_each_powertrain_drives_only_its_own_scenarios() -> None:
    with pytest.raises(ValueError, match="P2 hybrid's scenario"):
        build_simulation(ScenarioConfig("paper", 5.0, powertrain="conventional"))
    with pytest.raises(ValueError, match="conventional car's scenario"):
        build_simulation(ScenarioConfig("lockup", 5.0, powertrain="p2_hybrid"))
    with pytest.raises(ValueError, match="unknown powertrain"):
        build_simulation(ScenarioConfig("wltc", 5.0, powertrain="steam"))
    assert build_simulation(ScenarioConfig("wltc", 5.0)).topology == "p2_hybrid"
    assert build_simulation(ScenarioConfig("wltc", 5.0, powertrain="conventional")).topology == "conventional"


def test_vcan_sim_drives_a_cycle_with_the_conventional_car_in_its_contract(tmp_path, capsys) -> None:
    import json

    from firmware_py.cli import main as torquecomp
    from tests.conftest import ROOT
    from vcan_sim.cli import main as vcan_sim

    log = tmp_path / "hwfet.log"
    argv = ["--scenario", "hwfet", "--powertrain", "conventional", "--duration", "200", "--c-true", "0.9"]
    assert vcan_sim([*argv, "--seed", "2", "--log", str(log)]) == 0
    capsys.readouterr()
    config = ROOT / "dbc" / "torquecomp_conv.toml"
    assert torquecomp(["replay", str(log), "--config", str(config), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert sum(result["rejected"].values()) == 0 and result["adapt_periods"] >= 1
    assert abs(result["c_hat_final"] - 0.9) < 0.03
