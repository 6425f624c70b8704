"""Convergence on plant data: vcan_sim's paper scenario, ideal tier and production tier (DBC frames).

Skipped when vcan_sim is not importable; `test_estimator_driveline` and `test_estimator` cover the
same behaviour on the self-contained synthetic driveline. docs/laws.md reports the full tables.
"""

from __future__ import annotations

import math

import pytest

pytest.importorskip("vcan_sim.scenarios")

from firmware_py.config import default_config_path, load_config
from firmware_py.estimator import Estimator
from firmware_py.laws import DEFAULT_LAW, PAPER_LAW
from firmware_py.laws.params import EstimatorParams
from firmware_py.loop import NullSink, replay_frames
from firmware_py.measurement import QUANTITY_UNITS, Measurement
from firmware_py.states import EstState
from firmware_py.vehicle import VehicleParams
from firmware_py.wiring import build_compensator, with_estimator_overrides
from torquecomp_tools.bench.cases import PeriodMean
from vcan_sim.candump import DEFAULT_EPOCH_S
from vcan_sim.frames import build_packers, load_database
from vcan_sim.ideal import fill_measurement
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour, FrameStream

PAPER_CASES = ((0.77, 1.0), (1.0, 0.77), (1.2, 1.0))
QUANTITIES = tuple(QUANTITY_UNITS)


def ideal_run(scenario: str, c_true: float, c0: float) -> dict[str, Estimator]:
    """Both laws side by side on each 10 ms period's mean of the plant's true signals (the ideal
    tier of `bench accuracy`: a sample at one instant of the motor-torque command period aliases
    the commands' ripple, by -0.004 to +0.006 in these cases; docs/laws.md section 6)."""
    sim = build_simulation(ScenarioConfig(scenario, c_true=CProfile(c_true, c_true, 60.0)))
    laws = (DEFAULT_LAW, PAPER_LAW)
    ests = {law: Estimator(VehicleParams(), EstimatorParams(law=law, c0=c0)) for law in laws}
    means = PeriodMean()
    sim.on_step = means.add
    m = Measurement()
    for k in range(6000):
        sim.advance_to((k + 1) * 0.01)
        fill_measurement(sim, m)
        for name, value in zip(QUANTITIES, means.take(tuple(getattr(m, n) for n in QUANTITIES)), strict=True):
            setattr(m, name, value)
        for est in ests.values():
            c_before = est.c_hat
            est.step(m, 0.01, True, True, True)
            assert est.params.c_min <= est.c_hat <= est.params.c_max
            if est.state not in (EstState.ADAPTING, EstState.CONVERGED):
                assert est.c_hat == c_before
    return ests


@pytest.mark.parametrize(("c_true", "c0"), PAPER_CASES)
def test_ideal_tier_paper_scenario(c_true: float, c0: float) -> None:
    ests = ideal_run("paper", c_true, c0)
    default = ests[DEFAULT_LAW]
    paper = ests[PAPER_LAW]
    print(
        f"C {c_true}: default |err| {abs(default.c_hat - c_true):.4f}, paper {abs(paper.c_hat - c_true):.4f}"
    )
    assert abs(default.c_hat - c_true) <= 0.002
    assert default.adapt_periods == 3
    assert abs(paper.c_hat - c_true) <= 0.01  # the paper's own figure is "about 0.01"


@pytest.mark.parametrize("scenario", ["ev-only", "slip-only"])
def test_engine_never_locked_c_hat_stays_at_c0(scenario: str) -> None:
    for est in ideal_run(scenario, 0.77, 1.0).values():
        assert est.c_hat == 1.0
        assert est.adapting_steps == 0 and est.adapt_periods == 0


def production_run(
    c_true: float, c0: float, seed: int, law: str, bus: EcuBehaviour | None = None, epoch_s: float = 0.0
) -> tuple[float, float]:
    """vcan_sim's frames (default noise, ECU phases, jitter) through the codec and the real loop,
    timestamped from `epoch_s` (a log's wall-clock start: float resolution 0.2 µs at today's).

    Returns the final Ĉ and the law's own standard uncertainty of it (inf for the paper's law).
    """
    sim = build_simulation(ScenarioConfig("paper", c_true=CProfile(c_true, c_true, 60.0)))
    stream = FrameStream(sim, build_packers(load_database()), bus or EcuBehaviour(seed=seed))
    config = with_estimator_overrides(load_config(default_config_path()), law, c0)
    comp = build_compensator(config, NullSink())
    replay_frames(comp.loop, ((epoch_s + t_us * 1e-6, cid, data) for t_us, cid, data in stream.frames(60.0)))
    return comp.estimator.c_hat, getattr(comp.estimator.law, "uncertainty", math.inf)


@pytest.mark.parametrize(("c_true", "c0", "seed"), [(0.77, 1.0, 1), (1.0, 0.77, 10)])
def test_production_tier_paper_scenario(c_true: float, c0: float, seed: int) -> None:
    """Two fixed, deterministic end-to-end points on the production tier.

    One run's error is a draw from a spread of about 0.007 (σ, docs/laws.md), so a single run is
    held to the production worst-case target (0.01) and to three times the uncertainty the law
    itself reports, and must beat the paper's law; the median over many seeds is the accuracy
    bench's business (`torquecomp bench accuracy`).
    """
    default, sigma = production_run(c_true, c0, seed, DEFAULT_LAW)
    paper, _ = production_run(c_true, c0, seed, PAPER_LAW)
    error = abs(default - c_true)
    paper_error = abs(paper - c_true)
    print(f"C {c_true} seed {seed}: default |err| {error:.4f} (σ {sigma:.4f}), paper {paper_error:.4f}")
    assert error <= 0.01
    assert error <= 3.0 * sigma
    assert paper_error > error


def test_production_tier_with_every_ecu_in_one_burst() -> None:
    """All ECUs sample at one phase and transmit in one burst, no jitter: each step of the loop
    falls next to the burst (the log's timestamps decide, to their float resolution, which frames
    come before it), so without aligning the samples by their receive times a step mixes fresh
    and 10 ms old values at random (this run ends 0.018 off without it)."""
    bus = EcuBehaviour(seed=1, jitter_s=0.0, burst_phase_s=0.005)
    default, sigma = production_run(1.0, 0.77, 1, DEFAULT_LAW, bus, float(DEFAULT_EPOCH_S))
    error = abs(default - 1.0)
    assert error <= 0.01
    assert error <= 3.0 * sigma
