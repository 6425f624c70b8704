"""The conventional car on the bus: the `lockup` scenario, its frames, and the estimator on them."""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from firmware_py.config import load_config
from firmware_py.estimator import Estimator
from firmware_py.measurement import CLUTCH_LOCKED, Measurement
from firmware_py.replay import run_replay
from tests.conftest import ROOT
from torquecomp_tools.bench.cases import _NAMES, PeriodMean
from vcan_sim.cli import main as sim_main
from vcan_sim.ideal import fill_measurement
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation

CONV_TOML = ROOT / "dbc" / "torquecomp_conv.toml"
CONV_DBC = ROOT / "dbc" / "torquecomp_conv.dbc"


def test_the_lockup_scenario_locks_three_times_and_drives_through_the_converter_between() -> None:
    sim = build_simulation(ScenarioConfig("lockup"))
    assert sim.topology == "conventional"
    locked: list[float] = []
    slipping_faster = 0
    engine_torques = []
    speeds = []
    for k in range(1, 6001):
        sim.advance_to(k * 0.01)
        p = sim.plant
        speeds.append(p.vehicle_speed_m_s() * 3.6)
        assert p.motor_torque_nm == 0.0  # no motor
        if p.engine_clutch_locked:
            locked.append(sim.t_s)
            engine_torques.append(p.engine_torque_nominal_nm())
        elif sim.t_s > 1.0:
            slipping_faster += p.engine_speed_rad_s > p.motor_speed_rad_s  # the pump drives the turbine
    starts = [t for i, t in enumerate(locked) if i and t - locked[i - 1] > 0.5]
    assert [round(t) for t in starts] == [2, 21, 40]
    assert len(locked) * 0.01 > 3 * 10.5  # about 11 s locked each (and the first half second)
    assert slipping_faster > 1000
    assert min(engine_torques) > 0.0  # uphill: the excitation never takes the torque through zero
    assert min(speeds) > 46.0 and max(speeds) < 54.0


@pytest.mark.parametrize("c_true", [0.8, 1.2])
def test_the_ideal_tier_of_the_lockup_scenario_is_within_0_002(c_true: float) -> None:
    """The plant's own signals (each control period's mean, as `bench accuracy`'s ideal tier takes
    them) through the conventional configuration's estimator."""
    config = load_config(CONV_TOML)
    sim = build_simulation(ScenarioConfig("lockup", c_true=CProfile(c_true, c_true, 60.0)))
    means = PeriodMean()
    sim.on_step = means.add
    est = Estimator(config.vehicle, config.estimator, config.law_params[config.estimator.law])
    m, now = Measurement(), Measurement()
    for k in range(1, 6001):
        sim.advance_to(k * 0.01)
        fill_measurement(sim, now)
        for name, value in zip(_NAMES, means.take(tuple(getattr(now, n) for n in _NAMES)), strict=True):
            setattr(m, name, value)
        est.step(m, 0.01, True, True, True)
    assert est.adapt_periods == 3
    assert abs(est.c_hat - c_true) <= 0.002


def test_the_simulator_writes_the_conventional_contract_and_a_replay_reads_it(tmp_path: Path) -> None:
    log = tmp_path / "lockup.log"
    assert sim_main(["--scenario", "lockup", "--c-true", "0.9", "--seed", "2", "--log", str(log)]) == 0
    ids = {line.split()[2].split("#")[0] for line in log.read_text().splitlines()}
    assert ids == {"100", "101", "120", "130"}  # ENG_1, ENG_2, TCU_1, ABS_1: no motor, no HCU
    db = cantools.database.load_file(str(CONV_DBC), strict=True)
    states = set()
    for line in log.read_text().splitlines()[:3000]:
        ident, _, payload = line.split()[2].partition("#")
        if ident == "120":
            states.add(
                int(db.decode_message(0x120, bytes.fromhex(payload), decode_choices=False)["LockupState"])
            )
    assert CLUTCH_LOCKED in states and len(states) >= 2
    summary = run_replay(load_config(CONV_TOML), log).summary()
    assert summary["inputs_never_seen"] == {} and summary["rejected"]["checksum"] == 0
    assert summary["adapt_periods"] == 3
    assert abs(summary["c_hat_final"] - 0.9) < 0.02
