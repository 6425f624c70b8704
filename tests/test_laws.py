"""The adaptive laws and their parameters: registry, validation, the paper's equations, the default law's
per-step behaviour (its filter design: tests/test_filter_design.py)."""

from __future__ import annotations

import math

import pytest

from firmware_py.laws import (
    DEFAULT_LAW,
    LAW_PARAMS,
    LAWS,
    PAPER_LAW,
    EstimatorParams,
    FilteredRlsLaw,
    FilteredRlsParams,
    Law,
    PaperLaw,
    PaperParams,
    make_law,
)
from firmware_py.measurement import CLUTCH_LOCKED, Measurement
from firmware_py.vehicle import VehicleParams

VEHICLE = VehicleParams()


def test_registry() -> None:
    assert set(LAWS) == set(LAW_PARAMS) == {PAPER_LAW, DEFAULT_LAW}
    assert EstimatorParams().law == DEFAULT_LAW
    for name in LAWS:
        law = make_law(name, VEHICLE)
        assert isinstance(law, Law) and law.name == name
        assert law.c_hat == EstimatorParams().c0
        assert len(law.export_state()) == law.STATE_SIZE
    assert isinstance(make_law(PAPER_LAW, VEHICLE, PaperParams(period_s=2.0)), PaperLaw)
    with pytest.raises(KeyError):
        make_law("nope", VEHICLE)
    with pytest.raises(TypeError, match="PaperParams"):
        make_law(PAPER_LAW, VEHICLE, FilteredRlsParams())


def test_params_are_flat_and_frozen() -> None:
    allowed = (float, int, bool, str, tuple)
    for cls in (EstimatorParams, *LAW_PARAMS.values()):
        obj = cls()
        for name in cls.__dataclass_fields__:
            assert isinstance(getattr(obj, name), allowed), (cls.__name__, name)
        with pytest.raises(AttributeError):
            obj.__setattr__(next(iter(cls.__dataclass_fields__)), 0)


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (EstimatorParams, {"c0": 2.0}, "c0"),
        (EstimatorParams, {"c_min": 1.2, "c_max": 1.1, "c0": 1.15}, "c_min"),
        (EstimatorParams, {"c_min": -0.1}, "c_min"),
        (EstimatorParams, {"lock_detection": "maybe"}, "lock_detection"),
        (EstimatorParams, {"excitation_threshold": 1.5}, "excitation_threshold"),
        (EstimatorParams, {"min_lock_time_s": -1.0}, "min_lock_time_s"),
        (EstimatorParams, {"sync_tolerance_rad_s": 0.0}, "sync_tolerance_rad_s"),
        (EstimatorParams, {"converged_uncertainty": 0.0}, "converged_uncertainty"),
        (EstimatorParams, {"law": ""}, "law"),
        (PaperParams, {"gamma_per_nm2_s": 0.0}, "gamma_per_nm2_s"),
        (PaperParams, {"period_s": -1.0}, "period_s"),
        (FilteredRlsParams, {"bandwidth_hz": 50.0}, "bandwidth_hz"),
        (FilteredRlsParams, {"derivative_order": 3}, "derivative_order"),
        (FilteredRlsParams, {"filter_order": 5}, "filter_order"),
        (FilteredRlsParams, {"forgetting_time_s": 0.0}, "forgetting_time_s"),
        (FilteredRlsParams, {"mesh_efficiencies": (0.98, 1.2)}, "mesh_efficiencies"),
        (FilteredRlsParams, {"wheel_noise_rad_s": -1.0}, "wheel_noise_rad_s"),
        (FilteredRlsParams, {"gearset_inertia_kg_m2": math.nan}, "gearset_inertia_kg_m2"),
    ],
)
def test_params_reject_nonsense_naming_the_field(cls: type, kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}:"):
        cls(**kwargs)


def test_law_checks_against_the_vehicle() -> None:
    with pytest.raises(ValueError, match="clutch_side_engine_inertia_kg_m2"):
        FilteredRlsLaw(VEHICLE, FilteredRlsParams(clutch_side_engine_inertia_kg_m2=1.0))
    with pytest.raises(ValueError, match="mesh_efficiencies"):
        FilteredRlsLaw(VEHICLE, FilteredRlsParams(mesh_efficiencies=(0.98, 0.98)))


def locked_measurement(x: float, tm: float, wm: float, ww: float) -> Measurement:
    m = Measurement()
    m.engine_speed_rad_s = wm
    m.motor_speed_rad_s = wm
    m.input_shaft_speed_rad_s = wm
    m.engine_torque_nominal_nm = x
    m.motor_torque_nm = tm
    m.engine_running = 1
    m.gear = 3
    m.gearbox_clutch_engaged = 1
    m.engine_clutch_state = CLUTCH_LOCKED
    m.wheel_speed_fl_rad_s = m.wheel_speed_fr_rad_s = m.wheel_speed_rl_rad_s = m.wheel_speed_rr_rad_s = ww
    return m


def test_paper_law_is_eq_10_on_the_variations_of_eq_6() -> None:
    """Three samples by hand: reference at the 2nd, one gradient step at the 3rd."""
    p = PaperParams(gamma_per_nm2_s=1e-3, gain_guard=False)
    law = PaperLaw(VEHICLE, p, EstimatorParams(law=PAPER_LAW, excitation_threshold=0.0))
    it, i_f, ko = 1.8, VEHICLE.final_drive_ratio, VEHICLE.output_shaft_stiffness_nm_per_rad
    je, jm = VEHICLE.engine_inertia_kg_m2, VEHICLE.motor_inertia_kg_m2
    dt = 0.01
    samples = [(50.0, 5.0, 200.0, 34.7), (52.0, 4.0, 200.4, 34.76), (60.0, 1.0, 200.9, 34.83)]
    for x, tm, wm, ww in samples:
        law.step(locked_measurement(x, tm, wm, ww), dt, True)
    (_, _, w1, _), (x2, tm2, w2, ww2), (x3, tm3, w3, ww3) = samples
    acc2 = (w2 - w1) / dt
    acc3 = (w3 - w2) / dt
    thd2 = w2 / it - i_f * ww2
    thd3 = w3 / it - i_f * ww3
    d_to = ko * 0.5 * (thd2 + thd3) * dt
    d_net = d_to / it - (tm3 - tm2) + (je + jm) * (acc3 - acc2)
    dx = x3 - x2
    expected = 1.0 + 1e-3 * dt * (d_net - 1.0 * dx) * dx
    assert law.c_hat == pytest.approx(min(max(expected, 0.5), 1.5), rel=1e-12)
    assert law.updated and law.adapt_periods == 1


def test_paper_law_gain_guard_keeps_the_discrete_law_stable() -> None:
    """γ·T_s·(ΔT')² far above 2 would make Ĉ oscillate and diverge; the guard caps it at 1."""
    p = PaperParams(gamma_per_nm2_s=1.0, gain_guard=True)
    law = PaperLaw(VEHICLE, p, EstimatorParams(law=PAPER_LAW))
    ww = 34.7
    wm = ww * 3.2 * 1.8
    law.step(locked_measurement(50.0, 0.0, wm, ww), 0.01, True)
    law.step(locked_measurement(50.0, 0.0, wm, ww), 0.01, True)
    law.step(locked_measurement(150.0, 0.0, wm, ww), 0.01, True)
    # ΔT_net = 0 (no motion): the guarded step lands exactly on ε = 0, i.e. Ĉ = 0 -> projected to c_min
    assert law.c_hat == 0.5


def test_paper_law_renews_its_reference_every_period() -> None:
    p = PaperParams(period_s=0.5)
    law = PaperLaw(VEHICLE, p, EstimatorParams(law=PAPER_LAW, converged_uncertainty=0.01))
    ww = 34.7
    wm = ww * 3.2 * 1.8
    for k in range(200):
        law.step(locked_measurement(50.0 + 10.0 * math.sin(k * 0.1), 0.0, wm, ww), 0.01, True)
    assert law.adapt_periods == 1  # one enabled stretch, several reference periods
    law.step(locked_measurement(50.0, 0.0, wm, ww), 0.01, False)
    assert not law.updated and law.excitation == 0.0
    for k in range(5):
        law.step(locked_measurement(50.0 + k, 0.0, wm, ww), 0.01, True)
    assert law.adapt_periods == 2


@pytest.mark.parametrize("name", [PAPER_LAW, DEFAULT_LAW])
def test_disabled_step_holds_exactly(name: str) -> None:
    law = make_law(name, VEHICLE)
    law.c_hat = 0.8765432101234567
    m = locked_measurement(80.0, 3.0, 200.0, 34.7)
    for _ in range(50):
        law.step(m, 0.01, False)
        assert law.c_hat == 0.8765432101234567 and not law.updated


@pytest.mark.parametrize("name", [PAPER_LAW, DEFAULT_LAW])
def test_reset_validates_c0(name: str) -> None:
    law = make_law(name, VEHICLE)
    law.reset(1.2)
    assert law.c_hat == 1.2 and law.adapt_periods == 0
    for bad in (0.1, 3.0, math.nan):
        with pytest.raises(ValueError, match="c0"):
            law.reset(bad)


def test_timing_prior_follows_the_frames_receive_times() -> None:
    # The synthetic plant has no sampling offset (the data say δ = 0); frame times that say the
    # wheel speeds were sampled 4 ms before the motor speed pull δ towards +4 ms, and -4 ms the
    # other way; without frame times (NaN) the prior stays at 0.
    from test_estimator_driveline import SYNTHETIC_LAW, SyntheticDriveline

    from firmware_py.estimator import Estimator

    delays = {}
    for d in (None, 0.004, -0.004):
        est = Estimator(VEHICLE, EstimatorParams(c0=1.0), SYNTHETIC_LAW)
        for t, m in SyntheticDriveline(0.85).run():
            if d is not None:
                m.motor_speed_t_s = t
                m.wheel_speed_t_s = t - d
            est.step(m, 0.01, True, True, True)
        law = est.law
        assert isinstance(law, FilteredRlsLaw)
        delays[d] = law.delay_s
        assert est.c_hat == pytest.approx(0.85, abs=0.002)
    assert abs(delays[None]) < 0.0005
    assert 0.0015 < delays[0.004] < 0.004
    assert -0.004 < delays[-0.004] < -0.0015


def test_mesh_loss_follows_the_shaft_torque_not_the_input_torque() -> None:
    # +20 N·m in, but the speeds rise by 2 rad/s per 10 ms: the inertia takes about 41 N·m,
    # so the shaft carries torque back into the gearbox and the loss is η, not 2 - η.
    law = FilteredRlsLaw(VEHICLE, FilteredRlsParams(mesh_efficiencies=(0.9,) * 6, settle_s=0.0))
    m = Measurement()
    m.gear = 3
    m.engine_torque_nominal_nm = 10.0
    m.motor_torque_nm = 10.0
    speed = 200.0
    for k in range(5):
        m.engine_speed_rad_s = m.motor_speed_rad_s = speed + 2.0 * k
        it = VEHICLE.gear_ratio(3)
        m.wheel_speed_fl_rad_s = m.wheel_speed_fr_rad_s = m.motor_speed_rad_s / (
            it * VEHICLE.final_drive_ratio
        )
        law.step(m, 0.01, True)
    assert law._kappa == pytest.approx(0.9)
    for _ in range(3):  # steady speed: the shaft takes the input torque, loss 2 - η
        law.step(m, 0.01, True)
    assert law._kappa == pytest.approx(1.1)


def test_default_law_waits_settle_s_after_each_enable() -> None:
    law = FilteredRlsLaw(VEHICLE, FilteredRlsParams(settle_s=0.1))
    m = Measurement()
    m.gear = 3
    for _round in range(2):
        for _ in range(10):  # 0.1 s at 10 ms: settling, nothing learned, Ĉ untouched
            law.step(m, 0.01, True)
            assert law.settling and not law.updated and law.c_hat == law.c0
        law.step(m, 0.01, True)
        assert not law.settling
        law.step(m, 0.01, False)  # disabled: the next enable waits again
        assert not law.settling


def test_timing_term_covers_the_whole_motor_frame() -> None:
    # The motor ECU's frame (motor speed and motor torque) 10 ms late against the other frames,
    # and its frame times say so. The synthetic motor torque follows -0.5 T', so its timing
    # enters C to first order: the delay must shift the motor torque too, not only the speed.
    import dataclasses
    from collections import deque

    from test_estimator_driveline import SYNTHETIC_LAW, SyntheticDriveline

    from firmware_py.estimator import Estimator

    errors = {}
    for covers in (False, True):
        params = dataclasses.replace(SYNTHETIC_LAW, timing_covers_motor_frame=covers)
        est = Estimator(VEHICLE, EstimatorParams(c0=1.0), params)
        late: deque[tuple[float, float]] = deque(maxlen=2)
        for t, m in SyntheticDriveline(0.85).run():
            late.append((m.motor_speed_rad_s, m.motor_torque_nm))
            m.motor_speed_rad_s, m.motor_torque_nm = late[0]
            m.motor_speed_t_s = t - 0.01 * (len(late) - 1)
            m.wheel_speed_t_s = t
            est.step(m, 0.01, True, True, True)
        errors[covers] = abs(est.c_hat - 0.85)
    assert errors[True] < 0.001  # 0.0008
    assert errors[False] > 0.002  # 0.0026


@pytest.mark.parametrize("name", sorted(LAWS))
@pytest.mark.parametrize("enabled", [True, False])
def test_a_bad_period_is_refused_before_and_after_good_ones(name: str, enabled: bool) -> None:
    """`step` refuses a period that is not positive and finite, also after a run of good steps
    (a law may remember the last good period rather than re-check it) and without moving Ĉ."""
    law = make_law(name, VEHICLE)
    m = locked_measurement(50.0, 0.0, 200.0, 200.0 / (3 * 3.5))
    for bad in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt_s"):
            law.step(m, bad, enabled)
    for k in range(20):
        law.step(locked_measurement(50.0 + k, 0.0, 200.0, 200.0 / (3 * 3.5)), 0.01, enabled)
    state = law.export_state()
    for bad in (0.0, -0.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt_s"):
            law.step(m, bad, enabled)
    assert law.export_state() == state
