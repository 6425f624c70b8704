"""The estimator's state machine, holding, projection, wind-up protection, persistence, determinism."""

from __future__ import annotations

import dataclasses
import math

import pytest
from test_estimator_driveline import SYNTHETIC_LAW, VEHICLE, SyntheticDriveline

from firmware_py.estimator import Estimator
from firmware_py.laws import DEFAULT_LAW, PAPER_LAW
from firmware_py.laws.params import EstimatorParams, FilteredRlsParams
from firmware_py.measurement import CLUTCH_OPEN, Measurement
from firmware_py.states import EstReason, EstState

DT = 0.01


def make(law: str = DEFAULT_LAW, **kw: object) -> Estimator:
    params = EstimatorParams(law=law, **kw)  # type: ignore[arg-type]
    return Estimator(VEHICLE, params, SYNTHETIC_LAW if law == DEFAULT_LAW else None)


def run(est: Estimator, plant: SyntheticDriveline, **flags: object) -> list[tuple[float, float, int, int]]:
    """Step `est` over the plant; returns (t, Ĉ, state, reason) per step."""
    out = []
    for t, m in plant.run():
        est.step(m, DT, True, True, True)
        out.append((t, est.c_hat, int(est.state), int(est.reason)))
    return out


def test_init_until_first_valid_fresh_inputs() -> None:
    est = make()
    m = Measurement()
    for valid, fresh in ((False, False), (True, False), (False, True)):
        est.step(m, DT, valid, fresh, True)
        assert est.state is EstState.INIT and est.reason is EstReason.STARTUP
    est.step(m, DT, True, True, True)
    assert est.state is EstState.HOLD and est.reason is EstReason.ENGINE_OFF
    # once started, stale inputs are a FAULT, not INIT
    est.step(m, DT, True, False, True)
    assert est.state is EstState.FAULT and est.reason is EstReason.INPUT_STALE
    est.step(m, DT, False, True, True)
    assert est.state is EstState.FAULT and est.reason is EstReason.INPUT_INVALID


def test_late_inputs_hold_c_hat_without_a_fault() -> None:
    # adapting, then a message is late (not yet timed out): HOLD / INPUT_STALE, Ĉ bit-for-bit held,
    # and adapting resumes once the inputs are current again
    est = make()
    plant = SyntheticDriveline(0.85, duration_s=10.0)
    held = None
    seen = set()
    for t, m in plant.run():
        current = not (7.0 <= t < 7.5)
        est.step(m, DT, True, True, True, current)
        if not current:
            assert (est.state, est.reason) == (EstState.HOLD, EstReason.INPUT_STALE)
            held = est.c_hat if held is None else held
            assert est.c_hat == held
        seen.add(est.state)
        if t >= 7.0 and current:
            assert held is not None
    assert est.state in (EstState.ADAPTING, EstState.CONVERGED)
    assert est.c_hat != held


def test_state_transitions_over_a_drive() -> None:
    est = make(converged_uncertainty=0.05)
    seen: list[tuple[int, int]] = []
    plant = SyntheticDriveline(0.9, duration_s=14.0)
    for k, (t, m) in enumerate(plant.run()):
        valid = not (5.0 <= t < 5.3)
        fresh = not (6.0 <= t < 6.3)
        bus_ok = not (7.0 <= t < 7.3)
        est.step(m, DT, valid, fresh, bus_ok)
        pair = (int(est.state), int(est.reason))
        if not seen or seen[-1] != pair:
            seen.append(pair)
        if k == 0:
            assert est.state is EstState.HOLD
    states = [s for s, _ in seen]
    assert states[0] == EstState.HOLD
    assert (EstState.HOLD, EstReason.CLUTCH_NOT_LOCKED) in seen
    assert (EstState.HOLD, EstReason.CLUTCH_SETTLING) in seen
    assert (EstState.ADAPTING, EstReason.NONE) in seen
    assert (EstState.CONVERGED, EstReason.NONE) in seen
    assert (EstState.FAULT, EstReason.INPUT_INVALID) in seen
    assert (EstState.FAULT, EstReason.INPUT_STALE) in seen
    assert (EstState.DEGRADED, EstReason.BUS_ERROR) in seen
    # the clutch opens at 12 s: HOLD again
    assert seen[-1] == (EstState.HOLD, EstReason.CLUTCH_NOT_LOCKED)
    # after each fault the lock has to settle again before adapting
    i = seen.index((EstState.FAULT, EstReason.INPUT_INVALID))
    assert seen[i + 1][0] == EstState.HOLD


def test_low_excitation_holds_with_its_reason() -> None:
    est = make()
    plant = SyntheticDriveline(0.9, duration_s=8.0, torque=lambda t: 60.0)
    states = run(est, plant)
    assert states[-1][2:] == (EstState.HOLD, EstReason.LOW_EXCITATION)
    assert all(c == 1.0 for _, c, _, _ in states)


@pytest.mark.parametrize("law", [DEFAULT_LAW, PAPER_LAW])
def test_c_hat_held_bit_for_bit_while_not_adapting(law: str) -> None:
    est = make(law)
    plant = SyntheticDriveline(0.8, duration_s=30.0)
    prev = est.c_hat
    moved = 0
    for t, m in plant.run():
        bus_ok = not (13.0 <= t < 14.0)
        est.step(m, DT, True, True, bus_ok)
        if est.state not in (EstState.ADAPTING, EstState.CONVERGED):
            assert est.c_hat == prev, (t, est.state, est.reason)
        else:
            moved += est.c_hat != prev
        prev = est.c_hat
    assert moved > 100


@pytest.mark.parametrize("law", [DEFAULT_LAW, PAPER_LAW])
def test_engine_never_locked_keeps_c0_exactly(law: str) -> None:
    est = make(law, c0=0.93)
    plant = SyntheticDriveline(0.77, duration_s=20.0, lock_windows=())
    for _, c, state, reason in run(est, plant):
        assert c == 0.93
        assert state == EstState.HOLD and reason == EstReason.CLUTCH_NOT_LOCKED
    assert est.adapting_steps == 0 and est.adapt_periods == 0


@pytest.mark.parametrize("law", [DEFAULT_LAW, PAPER_LAW])
@pytest.mark.parametrize(("c_true", "bound"), [(1.7, "c_max"), (0.4, "c_min")])
def test_projection_onto_the_bounds(law: str, c_true: float, bound: str) -> None:
    est = make(law, c_min=0.6, c_max=1.4)
    trajectory = run(est, SyntheticDriveline(c_true, duration_s=26.0))
    values = [c for _, c, _, _ in trajectory]
    assert all(0.6 <= c <= 1.4 for c in values)
    assert values[-1] == (1.4 if bound == "c_max" else 0.6)


@pytest.mark.parametrize("drift", [0.0, 0.001])
def test_long_unexcited_stretch_does_not_wind_up(drift: float) -> None:
    """Locked for 48 s at constant torque, then excitation: nothing decays meanwhile (C's random
    walk is booked when data arrive), and no jump beyond the data's own scatter."""

    def torque(t: float) -> float:
        return 60.0 if t < 62.0 else 60.0 + 20.0 * math.sin(2.0 * math.pi * 0.7 * t)

    plant = SyntheticDriveline(0.85, duration_s=80.0, torque=torque, lock_windows=((2.0, 12.0), (14.0, 80.0)))
    est = Estimator(VEHICLE, EstimatorParams(), dataclasses.replace(SYNTHETIC_LAW, drift_per_sqrt_s=drift))
    law = est.law
    # learn first (the synthetic excitation of the first window), then a long quiet lock
    learn = SyntheticDriveline(0.85, duration_s=12.0)
    for _, m in learn.run():
        est.step(m, DT, True, True, True)
    c_learned = est.c_hat
    m_quiet = Measurement()
    step_changes = []
    info_quiet = []
    for t, m in plant.run(m_quiet):
        if t < 14.0:
            continue
        before = est.c_hat
        est.step(m, DT, True, True, True)
        if t < 62.0:
            assert est.c_hat == c_learned
            if t > 20.0:  # locked, the stretch open, no excitation
                info_quiet.append(law.information)  # type: ignore[attr-defined]
        else:
            step_changes.append(abs(est.c_hat - before))
    assert min(info_quiet) == max(info_quiet) > 0.0
    assert max(step_changes) < 0.01
    assert abs(est.c_hat - 0.85) < 0.01


def test_drift_while_held_is_a_random_walk_and_bounded() -> None:
    """Held (disabled) after learning: σ(Ĉ)² grows by drift² per second held, exactly (the Kalman
    time update, booked in 1 s lumps), Ĉ stays, and the growth stops at `drift_max_uncertainty`:
    no wind-up."""
    law_params = dataclasses.replace(SYNTHETIC_LAW, drift_per_sqrt_s=0.002, drift_max_uncertainty=0.04)
    est = Estimator(VEHICLE, EstimatorParams(), law_params)
    for _, m in SyntheticDriveline(0.85, duration_s=12.0).run():
        est.step(m, DT, True, True, True)
    c_learned = est.c_hat
    m = Measurement()
    est.step(m, DT, False, True, True)  # closes the stretch into the history
    law = est.law
    u0 = law.uncertainty  # type: ignore[attr-defined]
    pending0 = law._drift_pending_s  # type: ignore[attr-defined]
    assert u0 < 0.04
    steps = 1000
    for _ in range(steps):
        est.step(m, DT, False, True, True)
    u1 = law.uncertainty  # type: ignore[attr-defined]
    booked = pending0 + DT * steps - law._drift_pending_s  # type: ignore[attr-defined]  # 1 s lumps
    assert steps * DT - 1.0 < booked <= steps * DT
    assert u1**2 == pytest.approx(u0**2 + 0.002**2 * booked, rel=1e-9)
    assert est.c_hat == c_learned
    for _ in range(60_000):  # ten more minutes
        est.step(m, DT, False, True, True)
    u2 = law.uncertainty  # type: ignore[attr-defined]
    assert 0.04 <= u2 < math.sqrt(0.04**2 + 0.002**2 * 1.0)
    assert est.c_hat == c_learned


def test_reset_restarts_from_c0() -> None:
    est = make()
    run(est, SyntheticDriveline(0.8, duration_s=14.0))
    assert est.c_hat != 1.0
    est.reset(1.1)
    assert est.c_hat == 1.1 and est.state is EstState.INIT and est.adapting_steps == 0
    est.reset()
    assert est.c_hat == 1.0
    with pytest.raises(ValueError, match="c0"):
        est.reset(5.0)


@pytest.mark.parametrize("law", [DEFAULT_LAW, PAPER_LAW])
def test_deterministic(law: str) -> None:
    a = run(make(law), SyntheticDriveline(0.9, duration_s=16.0))
    b = run(make(law), SyntheticDriveline(0.9, duration_s=16.0))
    assert a == b


@pytest.mark.parametrize("law", [DEFAULT_LAW, PAPER_LAW])
def test_export_import_round_trip(law: str) -> None:
    est = make(law)
    plant = SyntheticDriveline(0.85, duration_s=26.0)
    frames = list((t, _copy(m)) for t, m in plant.run())
    split = next(k for k, (t, _) in enumerate(frames) if t >= 14.0)  # clutch open: nothing running
    for _, m in frames[:split]:
        est.step(m, DT, True, True, True)
    state = est.export_state()
    assert len(state) == est.law.STATE_SIZE and state[0] == est.c_hat
    twin = make(law)
    twin.import_state(state)
    assert twin.c_hat == est.c_hat and twin.adapt_periods == est.adapt_periods
    assert twin.export_state()[:1] == state[:1]
    for _, m in frames[split:]:
        est.step(m, DT, True, True, True)
        twin.step(m, DT, True, True, True)
        assert twin.c_hat == pytest.approx(est.c_hat, abs=1e-9)


def _copy(m: Measurement) -> Measurement:
    c = Measurement()
    for name in Measurement.__slots__:
        setattr(c, name, getattr(m, name))
    return c


@pytest.mark.parametrize("law", [DEFAULT_LAW, PAPER_LAW])
def test_import_rejects_bad_state_vectors(law: str) -> None:
    est = make(law)
    good = est.export_state()
    bad_vectors = [
        [],
        good[:-1],
        [*good, 0.0],
        [math.nan, *good[1:]],
        [*good[:-1], math.inf],
        [9.0, *good[1:]],
        [*good[:-1], -1.0],
        [*good[:-1], 2.5],
    ]
    if law == DEFAULT_LAW:
        bad_vectors += [
            [good[0], good[1], -1.0, *good[3:]],  # information not positive
            [good[0], good[1], 1.0, 5.0, 1.0, *good[5:]],  # not positive definite
            [good[0], 0.5, *good[2:]],  # implausible delay
            [*good[:5], 0.0, good[6]],  # residual power
        ]
    before = est.export_state()
    for vector in bad_vectors:
        with pytest.raises(ValueError):
            est.import_state(vector)
        assert est.export_state() == before


def test_excitation_figure_in_range_and_zero_while_disabled() -> None:
    est = make()
    for _, m in SyntheticDriveline(0.9, duration_s=14.0).run():
        est.step(m, DT, True, True, True)
        assert 0.0 <= est.excitation <= 1.0
        if m.engine_clutch_state == CLUTCH_OPEN:
            assert est.excitation == 0.0


def test_law_parameters_are_used() -> None:
    est = Estimator(VEHICLE, EstimatorParams(), FilteredRlsParams(bandwidth_hz=1.0, mesh_efficiencies=()))
    assert est.law.params.bandwidth_hz == 1.0  # type: ignore[attr-defined]
    with pytest.raises(TypeError):
        Estimator(VEHICLE, EstimatorParams(law=PAPER_LAW), FilteredRlsParams())


def test_step_rejects_a_bad_period() -> None:
    est = make()
    m = Measurement()
    est.step(m, DT, True, True, True)
    for dt in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt_s"):
            est.step(m, dt, True, True, True)
