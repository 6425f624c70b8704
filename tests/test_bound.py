"""The per-run Cramér-Rao bound of C (torquecomp_tools.bench.bound) and the accuracy bench's
family statistics and validation set."""

from __future__ import annotations

import math

import pytest

from firmware_py.vehicle import VehicleParams
from torquecomp_tools.bench.accuracy import (
    TUNING_CYCLE_SEEDS,
    TUNING_LOCKUP_SEEDS,
    TUNING_PAPER_SEEDS,
    VALIDATION_FIRST_SEED,
    cases_for,
    chance_within,
    families,
    families_table,
    family_figures,
    verdict,
)
from torquecomp_tools.bench.bound import SensorNoise, crb_from_information, step_information, tracking_bound

DT_S = 0.01


def crb_sigma(
    vehicle: VehicleParams,
    noise: SensorNoise,
    torque: list[float],
    gear: list[float],
    adapting: list[bool],
    dt_s: float,
) -> float | None:
    return crb_from_information(step_information(vehicle, noise, torque, gear, adapting, dt_s))


def _sine(amplitude_nm: float, freq_hz: float, seconds: float) -> list[float]:
    return [amplitude_nm * math.sin(2.0 * math.pi * freq_hz * k * DT_S) for k in range(int(seconds / DT_S))]


def test_the_bound_of_a_sine_is_the_closed_form() -> None:
    """T' = A sin(2πft) for T seconds in one gear: ∫(dT'/dt)² dt = (2πfA)² T / 2, so
    σ = sqrt(S / ((2πfA)² T / 2)) with S the gear's noise intensity."""
    vehicle = VehicleParams()
    noise = SensorNoise(0.015, 0.015, 0.01, 0.01, 2)
    torque = _sine(10.0, 2.0, 20.0)
    n = len(torque)
    sigma = crb_sigma(vehicle, noise, torque, [3.0] * n, [True] * n, DT_S)
    rate_power = (2.0 * math.pi * 2.0 * 10.0) ** 2 * 20.0 / 2.0
    expected = math.sqrt(noise.intensity(vehicle, vehicle.gear_ratio(3)) / rate_power)
    assert sigma == pytest.approx(expected, rel=0.01)  # central differences at 50 samples a period


def test_the_bound_counts_only_adapting_steps_in_gear() -> None:
    vehicle = VehicleParams()
    noise = SensorNoise(0.015, 0.015)
    torque = _sine(10.0, 1.0, 20.0)
    n = len(torque)
    full = crb_sigma(vehicle, noise, torque, [3.0] * n, [True] * n, DT_S)
    half = crb_sigma(vehicle, noise, torque, [3.0] * n, [k < n // 2 for k in range(n)], DT_S)
    neutral = crb_sigma(vehicle, noise, torque, [0.0] * n, [True] * n, DT_S)
    assert full is not None and half is not None
    assert half == pytest.approx(full * math.sqrt(2.0), rel=0.01)
    assert neutral is None  # no gear, no information
    assert crb_sigma(vehicle, noise, [5.0] * n, [3.0] * n, [True] * n, DT_S) is None  # no excitation
    with pytest.raises(ValueError, match="one value per step"):
        crb_sigma(vehicle, noise, torque, [3.0], [True] * n, DT_S)


def test_the_wheel_noise_scales_with_the_gear_and_the_number_of_wheels() -> None:
    """The wheels' noise reaches the left side through (k_o/i_t)·i_f: its intensity scales with
    1/i_t², and averaging four wheels instead of two halves it."""
    vehicle = VehicleParams()
    wheels_only = SensorNoise(0.015, 0.0, wheels=2)
    s3 = wheels_only.intensity(vehicle, vehicle.gear_ratio(3))
    s5 = wheels_only.intensity(vehicle, vehicle.gear_ratio(5))
    assert s3 / s5 == pytest.approx((vehicle.gear_ratio(5) / vehicle.gear_ratio(3)) ** 2)
    four = SensorNoise(0.015, 0.0, wheels=4)
    assert four.intensity(vehicle, 2.0) == pytest.approx(wheels_only.intensity(vehicle, 2.0) / 2.0)


def test_the_quantised_sensor_noise_is_dither_and_quantisation() -> None:
    """½ LSB of Gaussian dither and the LSB's uniform error: 1/32 km/h at 0.336 m is 0.0149 rad/s."""
    noise = SensorNoise.quantised(1.0, 1.0 / 32.0, 0.25, 0.336)
    lsb = 1.0 / 32.0 / 3.6 / 0.336
    assert noise.wheel_sigma_rad_s == pytest.approx(lsb * math.sqrt(0.25 + 1.0 / 12.0))
    assert noise.wheel_sigma_rad_s == pytest.approx(0.0149, abs=0.0001)
    assert SensorNoise.quantised(0.0, 1.0 / 32.0, 0.25, 0.336).wheel_sigma_rad_s == pytest.approx(
        lsb / math.sqrt(12.0)
    )


def _row(error: float, crb: float | None, scenario: str = "paper", c_true: float = 0.77) -> dict:
    return {
        "error": error,
        "crb_sigma": crb,
        "scenario": scenario,
        "case": scenario,
        "c_true": c_true,
        "c0": 1.0,
        "law": "filtered_rls",
        "tier": "production",
    }


def test_family_figures_are_the_sample_statistics() -> None:
    rows = [_row(e, 0.01) for e in (-0.02, 0.0, 0.01, 0.03)]
    f = family_figures(rows)
    mean = 0.005
    sd = math.sqrt(sum((e - mean) ** 2 for e in (-0.02, 0.0, 0.01, 0.03)) / 3)
    assert f["runs"] == 4 and f["bias"] == pytest.approx(mean) and f["sigma"] == pytest.approx(sd)
    assert f["bias_stderr"] == pytest.approx(sd / 2.0)
    assert f["crb_sigma"] == pytest.approx(0.01) and f["efficiency"] == pytest.approx(sd / 0.01)
    assert f["bias_sigma"] == pytest.approx(mean / sd)
    assert f["median_abs_error"] == pytest.approx(0.015) and f["max_abs_error"] == 0.03
    assert f["above_0_01"] == 2
    # the bound is the rms of the runs' bounds: what an efficient estimator's spread would be
    g = family_figures([_row(0.0, 0.01), _row(0.01, 0.02)])
    assert g["crb_sigma"] == pytest.approx(math.sqrt((0.01**2 + 0.02**2) / 2))
    assert g["walk_sigma"] is None  # no run has a tracking bound (the paper cases)
    walks = [{**_row(0.0, 0.01, "wltc"), "walk_bound_sigma_final": w} for w in (0.01, 0.02)]
    assert family_figures(walks)["walk_sigma"] == pytest.approx(math.sqrt((0.01**2 + 0.02**2) / 2))


def test_the_families_table_is_made_from_the_runs() -> None:
    """The table recomputes the families from the runs, so a result written before a figure was
    added still shows it."""
    rows = [{**_row(0.02, 0.003, scenario="wltc", c_true=0.9), "walk_bound_sigma_final": 0.0184}]
    text = families_table({"cases": rows, "families": []})
    assert "| wltc | filtered_rls | 1 | +0.0200 | - | 0.0030 | - | 0.0184 |" in text


def test_families_group_each_paper_case_and_all_of_them() -> None:
    rows = [_row(0.001 * k, 0.006, c_true=c) for k, c in enumerate((0.77, 0.77, 1.2, 1.2))]
    rows.append(_row(0.02, 0.003, scenario="wltc", c_true=0.9))
    names = {f["family"]: f["runs"] for f in families(rows)}
    assert names == {"paper C 0.77 from 1.00": 2, "paper C 1.20 from 1.00": 2, "paper (all)": 4, "wltc": 1}


def test_the_validation_set_is_large_and_disjoint_from_the_tuning_set() -> None:
    tuning = cases_for(quick=False)
    validation = cases_for(quick=False, validation=True)
    paper = [c for c in validation if c.scenario == "paper"]
    assert len(paper) >= 216
    assert len([c for c in validation if c.scenario == "lockup"]) >= 72
    assert {c.topology for c in validation if c.scenario == "lockup"} == {"conventional"}
    assert {c.seed for c in tuning} == set(TUNING_PAPER_SEEDS) | set(TUNING_CYCLE_SEEDS) | set(
        TUNING_LOCKUP_SEEDS
    )
    assert min(c.seed for c in validation) >= VALIDATION_FIRST_SEED > max(c.seed for c in tuning)
    for label in ("wltc", "udds+300kg", "us06+grade", "hwfet+2%", "wltc-ageing"):
        assert len({c.seed for c in validation if c.name == label}) >= 3
    assert {c.clock_skew_ppm for c in tuning + validation} == {0.0}  # one clock unless asked
    assert {c.clock_skew_ppm for c in cases_for(quick=True, clock_skew_ppm=80.0)} == {80.0}
    assert {c.timing for c in tuning + validation} == {"fixed"}  # the road tier only when asked
    assert {c.timing for c in cases_for(quick=False, validation=True, timing="road")} == {"road"}
    conventional = [c for c in validation if c.name.startswith("conv-")]
    assert {c.topology for c in conventional} == {"conventional"} and len(conventional) == 15


def test_bench_accuracy_refuses_a_bad_clock_skew(capsys: pytest.CaptureFixture[str]) -> None:
    from firmware_py.cli import main

    with pytest.raises(SystemExit) as info:
        main(["bench", "accuracy", "--clock-skew-ppm", "-3"])
    assert info.value.code == 2 and "must lie in [0, 10000]" in capsys.readouterr().err


def test_bench_accuracy_refuses_a_conventional_config_of_another_topology(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from firmware_py.cli import main
    from firmware_py.config import default_config_path

    code = main(["bench", "accuracy", "--quick", "--conventional-config", str(default_config_path())])
    assert code == 2 and "topology is 'p2_hybrid', not 'conventional'" in capsys.readouterr().err


def test_bench_draws_holds_one_draw_and_stays_on_tuning_seeds(shipped_config) -> None:
    from torquecomp_tools.bench.draws import _case, run_draws

    timing = _case("timing", 0.77, 1.0, 4, 1)
    noise = _case("noise", 0.77, 1.0, 4, 1)
    assert (timing.timing_seed, timing.noise_seed) == (4, 1)
    assert (noise.timing_seed, noise.noise_seed) == (1, 4)
    both = _case("both", 0.77, 1.0, 4, 1)
    assert (both.seed, both.timing_seed, both.noise_seed) == (4, None, None)
    assert timing.noise_per_message and noise.noise_per_message and both.noise_per_message
    with pytest.raises(ValueError, match="tuning seeds only"):
        run_draws(shipped_config, 12, VALIDATION_FIRST_SEED)
    with pytest.raises(ValueError, match="tuning seeds only"):
        run_draws(shipped_config, VALIDATION_FIRST_SEED, 1)


def test_bench_draws_table_shows_a_missing_figure_as_a_dash() -> None:
    from torquecomp_tools.bench.draws import table

    f = {"runs": 3, "bias": -0.001, "sigma": 0.005, "crb_sigma": None, "efficiency": None}
    result = {"fixed_seed": 1, "sets": {"noise": {**f, "per_seed_mean_sigma": None}}}
    assert table(result).splitlines()[-1] == "| noise | timing 1 | 3 | -0.0010 | 0.0050 | - | - | - |"


def test_the_tracking_bound_of_a_steady_information_rate_is_the_closed_form() -> None:
    """Information at a steady rate I (1/s) for T seconds. A line fitted to it (offset and slope
    unknown) has σ²(T) = 4/(I T) at its end. A random walk of intensity q reaches the
    steady state of the continuous Kalman filter, P = √(q/I), and lags a ramp of rate r by
    r/√(q I) (Ĉ below a rising C)."""
    rate_per_s, seconds, q, ramp = 400.0, 600.0, 1e-6, 1e-4
    n = int(seconds / DT_S)
    t = [(k + 1) * DT_S for k in range(n)]
    info = [rate_per_s * DT_S] * n
    flat = tracking_bound(info, t, [0.9] * n, q, 1.0, 100.0)
    assert flat.drift_sigma_final == pytest.approx(math.sqrt(4.0 / (rate_per_s * seconds)), rel=0.01)
    assert flat.drift_sigma_max > flat.drift_sigma_final  # less data at 100 s than at the end
    assert flat.walk_sigma_final == pytest.approx(math.sqrt(math.sqrt(q / rate_per_s)), rel=0.01)
    assert flat.walk_lag_final == 0.0  # a constant C: nothing to lag behind
    rising = tracking_bound(info, t, [0.8 + ramp * x for x in t], q, 1.0, 100.0)
    assert rising.walk_lag_final == pytest.approx(-ramp / math.sqrt(q * rate_per_s), rel=0.01)
    assert rising.walk_sigma_final == flat.walk_sigma_final  # the lag leaves the variance alone
    assert rising.drift_sigma_final == flat.drift_sigma_final  # a line follows a ramp exactly
    assert rising.walk_rms_after_settle > flat.walk_rms_after_settle


def test_the_tracking_bound_without_information_holds_the_prior() -> None:
    n = 1000
    t = [(k + 1) * DT_S for k in range(n)]
    none = tracking_bound([0.0] * n, t, [1.0] * n, 1e-6, 0.05, 0.0)
    assert none.walk_sigma_final == 0.05  # the ceiling: no wind-up
    assert math.isinf(none.drift_sigma_max) and math.isinf(none.drift_sigma_final)
    with pytest.raises(ValueError, match="one value per step"):
        tracking_bound([0.0], t, [1.0] * n, 1e-6, 0.05, 0.0)


def _verdict_row(law: str, tier: str, case: str, error: float, **extra: float | None) -> dict[str, object]:
    scenario = "paper" if case == "paper" else "wltc"
    return {
        "law": law,
        "tier": tier,
        "scenario": scenario,
        "case": case,
        "error": error,
        "abs_error": abs(error),
        "crb_sigma": 0.005,
        **extra,
    }


def _verdict(ageing_error: float) -> dict[str, object]:
    rows = []
    for law in ("paper", "filtered_rls"):
        rows += [
            _verdict_row(law, "ideal", "paper", 0.001),
            _verdict_row(law, "production", "paper", 0.004, crb_sigma_locked=0.003),
            _verdict_row(law, "production", "paper", -0.003, crb_sigma_locked=0.004),
            _verdict_row(
                law,
                "ideal",
                "wltc-ageing",
                0.01,
                max_error_after_settle=0.01,
                max_drift_while_held_after_settle=0.013,
            ),
            _verdict_row(
                law,
                "production",
                "wltc-ageing",
                ageing_error,
                max_error_after_settle=ageing_error,
                drift_bound_sigma_max=0.02,
                walk_bound_rms_after_300s=0.025,
            ),
            _verdict_row(
                law,
                "production",
                "wltc",
                0.008,
                walk_bound_sigma_final=0.01,
                crb_sigma=0.0045,
                crb_sigma_locked=0.002,
            ),
        ]
    return verdict(rows)["filtered_rls"]


def test_the_ageing_target_counts_the_drift_while_held_and_the_bounds_say_their_odds() -> None:
    """Ageing within 0.01 plus the drift-while-held floor; beside it the tracking bound's
    largest σ and the chance that a Gaussian error of that σ stays within the target."""
    within = _verdict(0.022)
    assert within["ageing_after_300s_target"] == pytest.approx(0.023)
    assert within["met"]["ageing_after_300s_max"] is True
    assert _verdict(0.024)["met"]["ageing_after_300s_max"] is False
    assert within["ageing_bound_drift_sigma_max"] == 0.02
    assert within["ageing_bound_chance"] == pytest.approx(math.erf(0.023 / (0.02 * math.sqrt(2.0))))
    assert within["drive_cycle_bound_walk_sigma"] == 0.01
    assert within["drive_cycle_bound_chance"] == pytest.approx(0.6827, abs=1e-4)  # ±1σ
    assert within["drive_cycle_bound_crb_sigma"] == 0.0045
    assert within["drive_cycle_bound_crb_sigma_locked"] == 0.002
    assert within["production_paper_crb_sigma_locked"] == pytest.approx(math.sqrt((0.003**2 + 0.004**2) / 2))
    assert chance_within(0.01, None) is None
