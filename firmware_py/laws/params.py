"""Parameters of the estimator and of each adaptive law: frozen, flat dataclasses with SI units.

The configuration loader fills `EstimatorParams` from the ``[estimator]`` table and each law's
dataclass from ``[estimator.<law name>]`` (see `LAW_PARAMS`), field by field. Every field is a
float, int, bool, str or tuple of floats; `__post_init__` rejects physically meaningless values with
a ``ValueError("<field>: <why>")`` naming the field. `docs/laws.md` explains each choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Name of the project's default law (`firmware_py.laws.filtered_rls.FilteredRlsLaw`).
DEFAULT_LAW = "filtered_rls"
#: Name of the paper's law as published (`firmware_py.laws.paper.PaperLaw`).
PAPER_LAW = "paper"

#: Ways of deciding that the engine clutch is locked (`EstimatorParams.lock_detection`).
LOCK_DETECTIONS = ("state", "sync", "both", "either")


#: The range Ĉ's projection bounds may span: C below 0.2 or above 5 is no engine map's error but a
#: wrong signal or scale, and bounds beyond them would let such a fault steer Ĉ anywhere.
C_BOUND_RANGE = (0.2, 5.0)


def _positive(name: str, value: float) -> None:
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"{name}: must be a positive finite number")


def _not_negative(name: str, value: float) -> None:
    if not (value >= 0.0 and math.isfinite(value)):
        raise ValueError(f"{name}: must be a finite number, not negative")


def _fraction(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: must lie in [0, 1]")


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """What every law shares: Ĉ's start and bounds, the enable logic, the convergence criterion.

    Attributes:
        law: name of the adaptive law (a key of `firmware_py.laws.LAWS`).
        c0: Ĉ at start-up and after `reset`, dimensionless.
        c_min: lower bound of Ĉ (projection), dimensionless.
        c_max: upper bound of Ĉ (projection), dimensionless.
        lock_detection: how the engine clutch counts as locked: "state" (the HCU reports LOCKED),
            "sync" (engine and motor speeds synchronised), "both" (the two together) or "either".
        min_lock_time_s: the lock must have lasted this long before adaptation starts, s.
        sync_tolerance_rad_s: engine and motor speeds count as synchronised while their filtered
            difference stays within this, rad/s.
        sync_filter_time_s: time constant of the first-order filter on the speed difference, s
            (it averages out the torsional damper's oscillation), s.
        min_engine_speed_rad_s: below this engine speed the engine counts as not running, rad/s.
        shift_settle_time_s: after a shift, a gear change or the gearbox clutch re-engaging,
            adaptation waits this long, s.
        ratio_tolerance_rad_s: largest plausible twist rate of the output shaft,
            |ω_m/i_t - i_f ω_w|, rad/s at the gearbox output (a larger value means slip, a wrong
            gear or a bad wheel speed: IMPLAUSIBLE).
        excitation_threshold: the law adapts only while its excitation figure (0..1) is at least
            this; below it Ĉ is held (reason LOW_EXCITATION).
        converged_uncertainty: the state is CONVERGED while the law's estimated standard
            uncertainty of Ĉ is below this, dimensionless.
        slew_rate_per_s: once the law has converged, the transmitted Ĉ moves at most this much
            per second, 1/s (0: no limit). The default, 0.001/s, is about three times the fastest
            change of C a road can cause (air density on a 10 % climb at 108 km/h, docs/trust.md)
            and bounds what data that passes every check can do to a converged Ĉ to 0.01 in 10 s.
    """

    law: str = DEFAULT_LAW
    c0: float = 1.0
    c_min: float = 0.5
    c_max: float = 1.5
    lock_detection: str = "both"
    min_lock_time_s: float = 0.5
    sync_tolerance_rad_s: float = 3.0
    sync_filter_time_s: float = 0.05
    min_engine_speed_rad_s: float = 50.0
    shift_settle_time_s: float = 0.3
    ratio_tolerance_rad_s: float = 5.0
    excitation_threshold: float = 0.1
    converged_uncertainty: float = 0.003
    slew_rate_per_s: float = 0.001

    def __post_init__(self) -> None:
        if not self.law:
            raise ValueError("law: must name an adaptive law")
        for name in ("c0", "c_min", "c_max"):
            _positive(name, getattr(self, name))
        lo, hi = C_BOUND_RANGE
        if not lo <= self.c_min < 1.0:
            raise ValueError(f"c_min: must lie in [{lo:g}, 1) (a nominal map has C = 1)")
        if not 1.0 < self.c_max <= hi:
            raise ValueError(f"c_max: must lie in (1, {hi:g}] (a nominal map has C = 1)")
        if not self.c_min <= self.c0 <= self.c_max:
            raise ValueError(f"c0: must lie in [c_min, c_max] = [{self.c_min}, {self.c_max}]")
        if self.lock_detection not in LOCK_DETECTIONS:
            raise ValueError(f"lock_detection: must be one of {', '.join(LOCK_DETECTIONS)}")
        for name in ("min_lock_time_s", "shift_settle_time_s", "min_engine_speed_rad_s"):
            _not_negative(name, getattr(self, name))
        for name in ("sync_tolerance_rad_s", "sync_filter_time_s", "ratio_tolerance_rad_s"):
            _positive(name, getattr(self, name))
        _fraction("excitation_threshold", self.excitation_threshold)
        _positive("converged_uncertainty", self.converged_uncertainty)
        if not 0.0 <= self.slew_rate_per_s <= 1.0:
            raise ValueError("slew_rate_per_s: must lie in [0, 1] (1/s; 0: no limit)")


@dataclass(frozen=True, slots=True)
class PaperParams:
    """The paper's gradient law (eqs. 6, 9, 10) and the choices it leaves open.

    Attributes:
        gamma_per_nm2_s: adaptation gain γ of eq. 10, 1/(N·m²·s).
        period_s: length of one variation period [t1, t]; the reference (t1) is renewed when it
            ends, s.
        excitation_ref_nm: |ΔT'_e_net| that counts as full excitation (figure 1.0), N·m.
        gain_guard: limit the effective gain so that γ·T_s·(ΔT')² never exceeds 1 (the discrete
            law is stable only below 2; see docs/laws.md).
        converged_change: the law counts as converged when Ĉ moved less than this over the last
            complete period, dimensionless.
    """

    gamma_per_nm2_s: float = 1.5e-3
    period_s: float = 1.0
    excitation_ref_nm: float = 20.0
    gain_guard: bool = True
    converged_change: float = 0.002

    def __post_init__(self) -> None:
        _positive("gamma_per_nm2_s", self.gamma_per_nm2_s)
        _positive("period_s", self.period_s)
        _positive("excitation_ref_nm", self.excitation_ref_nm)
        _positive("converged_change", self.converged_change)


@dataclass(frozen=True, slots=True)
class FilteredRlsParams:
    """The default law: eq. 5 with damping through one band-pass on both sides, weighted RLS.

    Attributes:
        bandwidth_hz: corner a/2π of the low-pass F(s) = aⁿ/(s+a)ⁿ, Hz.
        filter_order: n, order of F (at least `derivative_order` + 4).
        derivative_order: p, zeros at s = 0 of the band-pass H(s) = sᵖ F(s) (1 or 2): the
            absolute shaft torque drops out with 1, a slowly varying twist-rate offset also with 2.
        drift_per_sqrt_s: how fast C may wander, as a random walk of this standard deviation per
            square root of a second of running (the Kalman time update of C): every step the
            information behind Ĉ shrinks by σ²/(σ² + q·dt), q = drift², so the memory is long
            where data are scarce and short where they are rich; 0 disables it, 1/√s.
        drift_max_uncertainty: the drift stops once σ(Ĉ) reaches this (no wind-up: a long hold
            leaves at most this uncertainty, never an empty information matrix).
        forgetting_time_s: an optional exponential memory on top, counted in adapting time
            (runs only while the law updates); inf (the default) disables it, s.
        prior_time_s: weight of Ĉ₀ (and of a restored state), as seconds of data at the
            reference excitation, s.
        min_stretch_s: an enabled stretch must last this long before Ĉ moves (the start
            transient's nuisance parameters need data), s.
        settle_s: once the enable conditions hold (after `EstimatorParams.min_lock_time_s`), wait
            this much longer before a stretch starts, s. The lock jolt rings the damper and the
            shaft for about a second: with no wait an engine restart in 6th gear followed by a
            73 N·m motor-torque step moved Ĉ by -0.16 for 0.2 s (HWFET, ideal tier).
        excitation_ref_nm: amplitude of a torque sine at the band's centre that counts as full
            excitation (figure 1.0), N·m.
        excitation_time_s: time constant of the excitation figure's filter, s.
        residual_time_s: time constant of the residual-power estimate behind the uncertainty, s.
        torque_lead_s: the engine torque T'_e_net is taken this much later than its samples say,
            relative to the speeds (a calibration of the torque report's timing), s.
        motor_torque_lead_s: the same for the motor torque T_m. A torque commanded every T = 10 ms
            that follows its command with a lag τ is, sampled s after a command instant, late
            against its own smooth part (the staircase's ripple removed) by
            L(s) = s + T e^(-s/τ)/(1 - β) - T/2 - τ (β = e^(-T/τ)): 1.57 ms at s = 0, -0.75 ms at
            s = 5 ms (T 10 ms, τ 5 ms). Where the motor ECU samples in the command period is not
            on the bus, and over the period L averages to exactly 0, the default (docs/laws.md
            section 6), s.
        timing_term: estimate the relative delay δ between the motor-speed and the wheel-speed
            samples with C (they come from different ECUs sampling at different instants).
        timing_covers_motor_frame: δ shifts every signal of the motor's frame (the motor torque
            and the motor speed in the momentum too), not only the motor speed in the twist rate.
        timing_prior_s: prior standard deviation of that delay around 0 when the frames' times
            are unknown, s.
        measured_timing_prior_s: prior standard deviation of δ around the relative receive time
            of the motor-speed and wheel-speed frames (followed over 2 s), when known, s.
        speed_noise_rad_s: standard noise of one engine/motor/input-shaft speed sample (used for
            the noise-aware weighting across gears), rad/s.
        wheel_noise_rad_s: standard noise of one wheel-speed sample, rad/s.
        torque_noise_nm: standard noise of one torque sample, N·m.
        use_input_shaft_speed: average the gearbox input-shaft speed with the motor speed for ω_t.
        use_all_wheels: average all four wheel speeds for ω_w (only right when the driven wheels
            do not slip against the others); False uses `VehicleParams.driven_wheels`.
        mesh_efficiencies: gearbox mesh efficiency per gear, as a loss (1-η)|T_o| at the gearbox
            output; empty means lossless.
        gearset_inertia_kg_m2: gear-train inertia at the gearbox output, J_g, kg·m² (adds
            J_g/i_t² to the motor side).
        clutch_side_engine_inertia_kg_m2: part of J_e that turns at motor speed when locked (disc
            and damper secondary; 0.03 of the reference vehicle's 0.15), kg·m². 0 books all of
            J_e on the engine speed, as the paper does: that biases the paper cases by -0.003
            (docs/laws.md section 6).
        outlier_sigma: once converged, a sample whose residual (with the current Ĉ, δ and the
            stretch's transients) exceeds this many of its predicted standard deviations (the
            residual power's and Ĉ's uncertainty through the regressor) is refused; 0: no test.
        outlier_limit: this many refusals in one stretch make the law suspect: the stretch is
            dropped whole (none of its data reaches Ĉ) and the law holds (DEGRADED, OUTLIER) ...
        outlier_hold_s: ... for this long, s.
        stretch_residual_limit: a stretch whose mean normalised residual (the predicted sensor
            noise = 1), from `stretch_residual_min_s` of updates on, exceeds this many times the
            history's residual power (at least 1) does not fit the model: it is dropped as at
            `outlier_limit` refusals; 0: no test.
        stretch_residual_min_s: updates in a stretch before that test starts, s.
    """

    bandwidth_hz: float = 2.5
    filter_order: int = 7
    derivative_order: int = 2
    drift_per_sqrt_s: float = 0.001
    drift_max_uncertainty: float = 0.05
    forgetting_time_s: float = math.inf
    prior_time_s: float = 0.02
    min_stretch_s: float = 0.5
    settle_s: float = 0.5
    excitation_ref_nm: float = 10.0
    excitation_time_s: float = 1.0
    residual_time_s: float = 10.0
    torque_lead_s: float = 0.0
    motor_torque_lead_s: float = 0.0
    timing_term: bool = True
    timing_covers_motor_frame: bool = True
    timing_prior_s: float = 0.005
    measured_timing_prior_s: float = 0.001
    speed_noise_rad_s: float = 0.015
    wheel_noise_rad_s: float = 0.015
    torque_noise_nm: float = 0.05
    use_input_shaft_speed: bool = False
    use_all_wheels: bool = False
    mesh_efficiencies: tuple[float, ...] = (0.98, 0.98, 0.98, 0.98, 0.99, 0.98)
    gearset_inertia_kg_m2: float = 0.02
    clutch_side_engine_inertia_kg_m2: float = 0.03
    outlier_sigma: float = 5.0
    outlier_limit: int = 10
    outlier_hold_s: float = 2.0
    stretch_residual_limit: float = 8.0
    stretch_residual_min_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0.05 <= self.bandwidth_hz <= 10.0:
            raise ValueError("bandwidth_hz: must lie in [0.05, 10] Hz")
        if self.derivative_order not in (1, 2):
            raise ValueError("derivative_order: must be 1 or 2")
        if not self.derivative_order + 4 <= self.filter_order <= 12:
            raise ValueError("filter_order: must lie in [derivative_order + 4, 12]")
        if not self.forgetting_time_s > 0.0:  # inf allowed: no exponential forgetting
            raise ValueError("forgetting_time_s: must be a positive number of seconds (or inf)")
        for name in (
            "drift_max_uncertainty",
            "excitation_ref_nm",
            "excitation_time_s",
            "residual_time_s",
            "timing_prior_s",
            "measured_timing_prior_s",
        ):
            _positive(name, getattr(self, name))
        for name in (
            "prior_time_s",
            "drift_per_sqrt_s",
            "min_stretch_s",
            "settle_s",
            "gearset_inertia_kg_m2",
            "clutch_side_engine_inertia_kg_m2",
        ):
            _not_negative(name, getattr(self, name))
        for name in ("speed_noise_rad_s", "wheel_noise_rad_s", "torque_noise_nm"):
            _positive(name, getattr(self, name))
        if not all(0.5 <= eta <= 1.0 for eta in self.mesh_efficiencies):
            raise ValueError("mesh_efficiencies: each must lie in [0.5, 1]")
        if not (self.outlier_sigma == 0.0 or 2.0 <= self.outlier_sigma <= 100.0):
            raise ValueError("outlier_sigma: must be 0 (no test) or lie in [2, 100] (standard deviations)")
        if not 1 <= self.outlier_limit <= 100_000:
            raise ValueError("outlier_limit: must lie in [1, 100000] (samples)")
        if not 0.0 <= self.outlier_hold_s <= 3600.0:
            raise ValueError("outlier_hold_s: must lie in [0, 3600] s")
        if not (self.stretch_residual_limit == 0.0 or 1.5 <= self.stretch_residual_limit <= 1000.0):
            raise ValueError("stretch_residual_limit: must be 0 (no test) or lie in [1.5, 1000]")
        if not 0.01 <= self.stretch_residual_min_s <= 60.0:
            raise ValueError("stretch_residual_min_s: must lie in [0.01, 60] s")


#: A law's own parameters: one of the dataclasses of `LAW_PARAMS`.
LawParams = PaperParams | FilteredRlsParams
#: Law name -> its parameter dataclass (the loader's ``[estimator.<name>]`` tables).
LAW_PARAMS: dict[str, type[LawParams]] = {PAPER_LAW: PaperParams, DEFAULT_LAW: FilteredRlsParams}
