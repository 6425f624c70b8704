"""The default law: eq. 5 with damping, one band-pass on both sides, nuisance-free start, weighted RLS.

Model (eq. 5 with the shaft damping, the gearbox mesh loss and the gear-set inertia)::

    C T'_e_net = κ T_o / i_t - T_m + dL/dt,   L = J_e1 ω_e + (J_c + J_m + J_g/i_t²) ω_t
    dT_o/dt    = k_o θ' + c_o θ'',            θ' = ω_t/i_t - i_f ω_w

with κ = 1 + (1 - η) sign(T_o) the mesh loss at the gearbox output; the sign of T_o is that of the
input torque Ĉ T' + T_m less the inertia torque dL/dt (a backward difference), with hysteresis.
Both sides go through the same band-pass H(s) = sᵖ F(s), F(s) = aⁿ/(s+a)ⁿ. Integrating by parts
moves every derivative onto the filter's kernel, so nothing measured is differentiated or
integrated::

    C sᵖF[T'] = (k_o sᵖ⁻¹F[κθ'] + c_o sᵖF[κθ']) / i_t - sᵖF[T_m] + sᵖ⁺¹F[L]  (+ δ ζ)

Each filtered value is the integral of a signal against a sampled kernel ψ⁽ᵠ⁾(τ), a combination of
bₘ(τ) = (aτ)ᵐ/m! e^(-aτ): the trapezoid rule applied to smooth kernels that vanish with several
derivatives at τ = 0, so no differentiation lag and no integration drift. The sums Σⱼ bₘ(t - tⱼ) uⱼ
are computed exactly by a cascade of n identical first-order sections per signal (a bank), whose
outputs the kernels weight. The coefficients, the kernels' energies and the transient shapes come
from `firmware_py.laws.filter_design` (`design_bank`), once per sampling period; this module holds
the law's per-step code.

δ ζ is the error a relative delay δ between the motor ECU's frame and the wheel speeds (different
ECUs, different sampling instants) puts into the equation: ζ = (k_o/i_t²) sᵖF[ω_t] through the
twist rate, and (`timing_covers_motor_frame`) - sᵖ⁺¹F[T_m] + J sᵖ⁺²F[ω_t] through the motor torque
and momentum of the same frame. δ is estimated with C. Its prior is centred on the relative
receive time of the two speeds' frames when the codec supplies the frames' times
(`Measurement.motor_speed_t_s`, `wheel_speed_t_s`), and on 0 otherwise; the prior does not decay.

Every enabled stretch starts its filters from zero on the signals' changes since its first sample.
What the filters cannot know about the time before (the initial acceleration and twist rate, the
first sample's noise) enters as two known transient shapes (the filters' step responses, the
same for every stretch and therefore tabulated) with unknown amplitudes; they are estimated over
the stretch and eliminated (Schur complement), so no warm-up time is thrown away.

[C, δ] is the weighted least-squares solution over all stretches; Ĉ is projected onto
[c_min, c_max]. Samples are weighted by the inverse of the predicted noise variance of the
regression in the current gear (sensor noise through the kernels); a sample counts only while the
excitation figure reaches the threshold. The memory is a Kalman time update for a random walk of
C (`drift_per_sqrt_s`), applied to the history between updates so that Ĉ never moves without
data, and bounded (`drift_max_uncertainty`): no covariance wind-up. docs/laws.md derives all of it
and reports the results.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence

from ..measurement import Measurement
from ..vehicle import VehicleParams
from .base import Law, WheelSelection, check_dt
from .filter_design import design_bank
from .params import DEFAULT_LAW, EstimatorParams, FilteredRlsParams

#: While held, C's random walk is booked in lumps of this much time (s); at an update, all of it.
_DRIFT_LUMP_S = 1.0

#: Banks of filter states, one per filtered signal.
_BANK_X = 0  # ΔT'_e_net
_BANK_TM = 1  # ΔT_m
_BANK_TH = 2  # κ θ' (twist rate, not differenced)
_BANK_L = 3  # ΔL (angular momentum of the input side)
_BANK_WT = 4  # Δω_t (gearbox input speed)
_BANKS = 5
# (The unit step since the stretch's first sample, whose filtered values are the two transient
# shapes, needs no bank: it is the same for every stretch, so its values are tabulated.)
#: Shaft torque referred to the input (Ĉ T' + T_m - dL/dt) beyond which its sign counts, N·m.
_SIGN_HYSTERESIS_NM = 5.0
#: Time constant of the measured relative sample time of motor and wheel speeds, s.
_TIMING_TIME_S = 2.0
#: A relative sample time beyond this is not a timing offset (stale frame), s.
_MAX_TIMING_S = 0.05


class FilteredRlsLaw(Law):
    """See the module docstring.

    State for persistence (`STATE_SIZE` = 7): [Ĉ, δ (s), the information matrix of (C, δ) as
    three normalised entries (CC, Cδ, δδ), residual power, adapt_periods].

    Attributes beyond `Law`'s:
        delay_s: the estimated relative delay δ of the motor speed against the wheel speeds, s.
        uncertainty: estimated standard uncertainty of Ĉ (1σ), dimensionless.
        information: information behind Ĉ, in seconds of data at the reference excitation.
        residual: normalised residual power (1.0 = the predicted sensor noise alone).
        stretch_residual: (property) the open stretch's mean normalised residual so far, which
            `stretch_residual_limit` tests against the history's residual power.
    """

    __slots__ = (
        "_cl",
        "_converged_once",
        "_cth",
        "_cxm",
        "_cxt",
        "_czm",
        "_czw",
        "_d_meas",
        "_design",
        "_dl_prev",
        "_drift_pending_s",
        "_dt",
        "_dt_checked",
        "_exc_alpha",
        "_exc_power",
        "_forget_rate",
        "_gain",
        "_gear",
        "_guard_k2",
        "_hold_steps",
        "_i_f",
        "_j_engine",
        "_j_input",
        "_k_neg",
        "_k_pos",
        "_kappa",
        "_l0",
        "_m_pp",
        "_m_pq",
        "_m_qq",
        "_min_steps",
        "_n",
        "_n_corr",
        "_phi_ref",
        "_pole",
        "_prior_d",
        "_prior_q",
        "_q_drift",
        "_q_p",
        "_q_q",
        "_r_pp",
        "_r_pq",
        "_r_qq",
        "_r_ref",
        "_r_ref_q",
        "_r_ref_q_meas",
        "_refused",
        "_res0",
        "_res_alpha",
        "_res_limit",
        "_res_min_steps",
        "_rhs_p",
        "_rhs_q",
        "_running",
        "_s",
        "_s_1z",
        "_s_2z",
        "_s_11",
        "_s_12",
        "_s_22",
        "_s_ee",
        "_s_ne",
        "_s_p1",
        "_s_p2",
        "_s_pp",
        "_s_pq",
        "_s_pz",
        "_s_q1",
        "_s_q2",
        "_s_qq",
        "_s_qz",
        "_settle_steps",
        "_shape1",
        "_shape2",
        "_steps",
        "_stretch_valid",
        "_suspect_left",
        "_timing",
        "_timing_alpha",
        "_tm0",
        "_w",
        "_w_ref",
        "_wait",
        "_wt0",
        "_x0",
        "delay_s",
        "information",
        "params",
        "residual",
        "uncertainty",
        "wheels",
    )

    name = DEFAULT_LAW
    STATE_SIZE = 7
    GUARDED = True

    def __init__(
        self,
        vehicle: VehicleParams,
        params: FilteredRlsParams | None = None,
        estimator: EstimatorParams | None = None,
    ) -> None:
        super().__init__(vehicle, params, estimator)
        p = params if params is not None else FilteredRlsParams()
        self.params = p
        if p.clutch_side_engine_inertia_kg_m2 > vehicle.engine_side_inertia_kg_m2:
            raise ValueError("clutch_side_engine_inertia_kg_m2: must not exceed the engine inertia J_e")
        if p.mesh_efficiencies and len(p.mesh_efficiencies) != len(vehicle.gear_ratios):
            raise ValueError("mesh_efficiencies: needs one value per gear (or none)")
        self.wheels = WheelSelection(("fl", "fr", "rl", "rr") if p.use_all_wheels else vehicle.driven_wheels)
        n = p.filter_order
        self._n = n
        self._s = array("d", bytes(8 * n * _BANKS))
        # per-stretch output coefficients (the gear's stiffness and inertia in them)
        self._cth = array("d", bytes(8 * n))
        self._czw = array("d", bytes(8 * n))
        self._czm = array("d", bytes(8 * n))
        self._timing = p.timing_term
        self._q_drift = p.drift_per_sqrt_s * p.drift_per_sqrt_s
        self._drift_pending_s = 0.0
        self._i_f = vehicle.final_drive_ratio
        self._j_engine = vehicle.engine_side_inertia_kg_m2 - p.clutch_side_engine_inertia_kg_m2
        self._running = False
        self._stretch_valid = False
        self._gear = 0
        self._dt = 0.0
        self._dt_checked = math.nan  # the last period that passed `check_dt` (NaN: none yet)
        self._dl_prev = 0.0
        self.delay_s = 0.0
        self.uncertainty = math.inf
        self.information = 0.0
        self.residual = 1.0
        self._m_pp = self._m_pq = self._m_qq = self._rhs_p = self._rhs_q = 0.0
        self._d_meas = math.nan
        self._prior_q = 0.0
        self._prior_d = 0.0
        self._guard_k2 = p.outlier_sigma * p.outlier_sigma
        self._res_limit = p.stretch_residual_limit
        self._res0 = 1.0
        self._converged_once = False
        self._suspect_left = 0
        self._refused = 0
        self._setup_period(0.01)
        self._clear_stretch()
        self._reset_learning()

    # --- set-up (not on the per-step path) -------------------------------------------------------

    def _setup_period(self, dt_s: float) -> None:
        """The bank's design for period `dt_s` (`design_bank`), what the step reads of it in slots of
        its own, the reference levels and the period's rates."""
        p = self.params
        d = design_bank(
            p.bandwidth_hz, self._n, p.derivative_order, dt_s, p.torque_lead_s, p.motor_torque_lead_s
        )
        self._design = d
        self._pole = d.pole
        self._gain = d.gain
        self._cxt = d.coef_p_torque
        self._cxm = d.coef_p_motor
        self._cl = d.coef_pp1
        self._shape1 = d.step_p
        self._shape2 = d.step_pp1
        self._n_corr = d.correlation_length
        # reference excitation: a sine of excitation_ref_nm at the band's centre
        self._phi_ref = d.centre_gain * p.excitation_ref_nm / math.sqrt(2.0)
        self._exc_alpha = dt_s / (p.excitation_time_s + dt_s)
        self._res_alpha = dt_s / (p.residual_time_s + dt_s)
        self._min_steps = int(p.min_stretch_s / dt_s + 0.5)
        self._settle_steps = int(p.settle_s / dt_s + 0.5)
        self._hold_steps = max(1, int(p.outlier_hold_s / dt_s + 0.5))
        self._res_min_steps = max(1, int(p.stretch_residual_min_s / dt_s + 0.5))
        self._wait = self._settle_steps
        ratios = self.vehicle.gear_ratios
        self._w_ref = 1.0 / self._noise_variance(ratios[(len(ratios) - 1) // 2])
        self._r_ref = self._w_ref * self._phi_ref * self._phi_ref / dt_s
        self._forget_rate = dt_s / p.forgetting_time_s
        self._r_ref_q = self._n_corr / (p.timing_prior_s * p.timing_prior_s)
        self._r_ref_q_meas = self._n_corr / (p.measured_timing_prior_s * p.measured_timing_prior_s)
        self._timing_alpha = dt_s / (_TIMING_TIME_S + dt_s)
        self._dt = dt_s

    def _noise_variance(self, it: float) -> float:
        """Predicted variance of the regression's right side from sensor noise alone at ratio `it`."""
        p = self.params
        v = self.vehicle
        sig_t2 = p.speed_noise_rad_s**2 / (2.0 if p.use_input_shaft_speed else 1.0)
        sig_w2 = p.wheel_noise_rad_s**2 * self.wheels.inv_count
        sig_th2 = sig_t2 / (it * it) + self._i_f**2 * sig_w2
        ko = v.output_shaft_stiffness_nm_per_rad / it
        co = v.output_shaft_damping_nm_s_per_rad / it
        j_in = self._input_inertia(it)
        sig_l2 = (self._j_engine * p.speed_noise_rad_s) ** 2 + j_in * j_in * sig_t2
        d = self._design
        e_x = d.energy_p
        sig_th_out = sig_th2 * (ko * ko * d.energy_pm1 + 2.0 * ko * co * d.energy_pm1_p + co * co * e_x)
        return sig_th_out + p.torque_noise_nm**2 * e_x + sig_l2 * d.energy_pp1

    def _input_inertia(self, it: float) -> float:
        """Inertia turning at ω_t when locked: disc side of J_e, J_m and the gear set referred in, kg·m²."""
        p = self.params
        jg = p.gearset_inertia_kg_m2 / (it * it)
        return p.clutch_side_engine_inertia_kg_m2 + self.vehicle.input_side_inertia_kg_m2 + jg

    def _start_stretch(self, m: Measurement, gear: int, it: float) -> None:
        """Zero the filters and the stretch's sums; gear-dependent coefficients and weight."""
        p = self.params
        v = self.vehicle
        # the prior on δ for this stretch: the measured relative sample time, if there is one
        self._observe_timing(m)
        if self._d_meas == self._d_meas:
            self._prior_q = self._r_ref_q_meas
            self._prior_d = self._d_meas
        else:
            self._prior_q = self._r_ref_q
            self._prior_d = 0.0
        n = self._n
        s = self._s
        for i in range(n * _BANKS):
            s[i] = 0.0
        ko = v.output_shaft_stiffness_nm_per_rad / it
        co = v.output_shaft_damping_nm_s_per_rad / it
        d = self._design
        cx = d.coef_p
        cpm1 = d.coef_pm1
        for i in range(n):
            self._cth[i] = ko * cpm1[i] + co * cx[i]
        eta = p.mesh_efficiencies[gear - 1] if p.mesh_efficiencies else 1.0
        self._k_pos = 2.0 - eta
        self._k_neg = eta
        self._gear = gear
        self._j_input = self._input_inertia(it)
        # the timing regressor ζ as kernels on the ω_t and T_m banks: the twist-rate term, and
        # (motor frame) the momentum and motor-torque terms
        kz = v.output_shaft_stiffness_nm_per_rad / (it * it) if self._timing else 0.0
        km = 1.0 if self._timing and p.timing_covers_motor_frame else 0.0
        cl2 = d.coef_pp2
        cl = d.coef_pp1
        for i in range(n):
            self._czw[i] = kz * cx[i] + km * self._j_input * cl2[i]
            self._czm[i] = -km * cl[i]
        self._w = 1.0 / self._noise_variance(it)
        self._x0 = m.engine_torque_nominal_nm
        self._tm0 = m.motor_torque_nm
        self._wt0 = self._ta(m)
        self._l0 = self._momentum(m)
        self._dl_prev = 0.0
        t_in = self.c_hat * m.engine_torque_nominal_nm + m.motor_torque_nm
        self._kappa = self._k_pos if t_in >= 0.0 else self._k_neg
        self._clear_stretch()
        self._running = True
        # first sample: trapezoid half weight (the differenced signals are zero there)
        u_th = 0.5 * self._kappa * self._twist_rate(m, it)
        gk = 1.0
        for j in range(n):
            gk *= self._gain
            s[_BANK_TH * n + j] = u_th * gk

    def _clear_stretch(self) -> None:
        self._s_pp = self._s_pq = self._s_p1 = self._s_p2 = 0.0
        self._s_qq = self._s_q1 = self._s_q2 = 0.0
        self._s_11 = self._s_12 = self._s_22 = 0.0
        self._s_pz = self._s_qz = self._s_1z = self._s_2z = 0.0
        self._steps = 0
        self._stretch_valid = False
        self._exc_power = 0.0
        self._refused = 0
        self._res0 = self.residual
        self._s_ee = 0.0
        self._s_ne = 0

    def _ta(self, m: Measurement) -> float:
        if self.params.use_input_shaft_speed:
            return 0.5 * (m.motor_speed_rad_s + m.input_shaft_speed_rad_s)
        return m.motor_speed_rad_s

    def _twist_rate(self, m: Measurement, it: float) -> float:
        return self._ta(m) / it - self._i_f * self.wheels.mean(m)

    def _momentum(self, m: Measurement) -> float:
        return self._j_engine * m.engine_speed_rad_s + self._j_input * self._ta(m)

    # --- Law interface ----------------------------------------------------------------------------

    def _reset_learning(self) -> None:
        r0 = self.params.prior_time_s * self._r_ref
        self._r_pp = r0
        self._r_pq = 0.0
        self._r_qq = 0.0
        self._q_p = r0 * self.c_hat
        self._q_q = 0.0
        self._d_meas = math.nan
        self._prior_q = self._r_ref_q
        self._prior_d = 0.0
        self._drift_pending_s = 0.0
        self.delay_s = 0.0
        self.residual = 1.0
        self._res0 = 1.0
        self._converged_once = False
        self._suspect_left = 0
        self.suspect = False
        self._total_from_history()
        self._update_figures()

    def _total_from_history(self) -> None:
        """`_m_*`, `_rhs_*` = the history plus the (persistent) prior on δ, no open stretch."""
        self._m_pp = self._r_pp
        self._m_pq = self._r_pq
        self._m_qq = self._r_qq + self._prior_q
        self._rhs_p = self._q_p
        self._rhs_q = self._q_q + self._prior_q * self._prior_d

    def _observe_timing(self, m: Measurement) -> None:
        """Follow the relative sample time of the motor and wheel speeds (their frames' times)."""
        d = m.motor_speed_t_s - m.wheel_speed_t_s
        if -_MAX_TIMING_S < d < _MAX_TIMING_S:  # False for NaN: sample times unknown
            dm = self._d_meas
            self._d_meas = d if dm != dm else dm + (d - dm) * self._timing_alpha

    def _restart(self) -> None:
        """Close the current stretch: fold its information into the history."""
        if self._running and self._stretch_valid and self._solve_stretch():
            self._r_pp = self._m_pp
            self._r_pq = self._m_pq
            self._r_qq = self._m_qq - self._prior_q
            self._q_p = self._rhs_p
            self._q_q = self._rhs_q - self._prior_q * self._prior_d
        self._running = False
        self._gear = 0
        self._clear_stretch()

    def _drift(self) -> None:
        """Kalman time update of the history for C's random walk over the pending time.

        P_CC grows by q·t (q = drift², in true variance: the information matrix is scaled by the
        noise correlation length and the residual power): with M the history's information and
        c its C column, M' = M - k c cᵀ and y' = y - k c y_C, k = q_M t / (1 + q_M t M_CC)
        (Woodbury), which leaves the history's solution (Ĉ, δ) exactly where it was. Only the
        history drifts, and only between updates, so Ĉ never moves without data."""
        t = self._drift_pending_s
        self._drift_pending_s = 0.0
        if not self.uncertainty < self.params.drift_max_uncertainty:  # also inf/NaN
            return
        res = self.residual if self.residual > 1.0 else 1.0
        qt = self._q_drift * t / (self._n_corr * res)
        rpp = self._r_pp
        rpq = self._r_pq
        k = qt / (1.0 + qt * rpp)
        yc = self._q_p
        self._r_pp = rpp - k * rpp * rpp
        self._r_pq = rpq - k * rpp * rpq
        self._r_qq -= k * rpq * rpq
        self._q_p = yc - k * rpp * yc
        self._q_q -= k * rpq * yc

    def _drift_held(self) -> None:
        """No stretch open: the history drifts once a second (updates compose exactly, so the
        lumping changes nothing but the cost), and the figures show it."""
        if self._q_drift > 0.0 and self._drift_pending_s >= _DRIFT_LUMP_S:
            self._drift()
            self._total_from_history()
            self._update_figures()

    def step(self, m: Measurement, dt_s: float, enabled: bool) -> None:
        if dt_s != self._dt_checked:  # a NaN is never equal: always checked
            check_dt(dt_s)
            self._dt_checked = dt_s
        self._drift_pending_s += dt_s
        if self._suspect_left:
            self._suspect_left -= 1
            self.suspect = self._suspect_left > 0
        if not enabled:
            if self._running:
                self._restart()
            if self._drift_pending_s >= _DRIFT_LUMP_S:  # (its own test, ahead of the call)
                self._drift_held()
            self._wait = self._settle_steps
            self.settling = False
            self._hold()
            return
        if not self._running and self._wait > 0:
            # newly enabled: let the lock jolt ring out before a stretch starts
            self._wait -= 1
            self._drift_held()
            self.settling = True
            self.excitation = 0.0
            self._mark(False)
            return
        self.settling = False
        if self.suspect:
            self.excitation = 0.0
            self._mark(False)
            return
        gear = m.gear
        it = self.vehicle.gear_ratio(gear)
        if dt_s != self._dt:
            self._restart()
            self._setup_period(dt_s)
        if not self._running or gear != self._gear:
            if self._running:
                self._restart()
            self.excitation = 0.0
            self._mark(False)
            if it != 0.0:
                self._start_stretch(m, gear, it)
            return
        n = self._n
        s = self._s
        self._observe_timing(m)
        x = m.engine_torque_nominal_nm
        tm = m.motor_torque_nm
        wt = self._ta(m)
        dl = self._j_engine * m.engine_speed_rad_s + self._j_input * wt - self._l0
        # the mesh loss follows the sign of the shaft torque: input torque minus the inertia
        # torque dL/dt (backward difference), referred to the gearbox input
        t_shaft = self.c_hat * x + tm - (dl - self._dl_prev) / dt_s
        self._dl_prev = dl
        if t_shaft > _SIGN_HYSTERESIS_NM:
            self._kappa = self._k_pos
        elif t_shaft < -_SIGN_HYSTERESIS_NM:
            self._kappa = self._k_neg
        # five banks, each a cascade of n sections y <- r y + (1-r) y_prev (exact sampled kernels)
        r = self._pole
        g = self._gain
        n1 = _BANK_TM * n
        n2 = _BANK_TH * n
        n3 = _BANK_L * n
        n4 = _BANK_WT * n
        u0 = x - self._x0
        u1 = tm - self._tm0
        u2 = self._kappa * (wt / it - self._i_f * self.wheels.mean(m))
        u3 = dl
        u4 = wt - self._wt0
        for j in range(n):
            u0 = r * s[j] + g * u0  # _BANK_X = 0
            s[j] = u0
            u1 = r * s[n1 + j] + g * u1
            s[n1 + j] = u1
            u2 = r * s[n2 + j] + g * u2
            s[n2 + j] = u2
            u3 = r * s[n3 + j] + g * u3
            s[n3 + j] = u3
            u4 = r * s[n4 + j] + g * u4
            s[n4 + j] = u4
        # filtered regressor φ, right side z, timing regressor ζ, the two transient shapes
        cxt = self._cxt
        cxm = self._cxm
        cl = self._cl
        cth = self._cth
        czw = self._czw
        czm = self._czm
        phi = z = zeta = 0.0
        for i in range(n):
            phi += cxt[i] * s[i]
            z += cth[i] * s[n2 + i] + cl[i] * s[n3 + i] - cxm[i] * s[n1 + i]
            zeta += czw[i] * s[n4 + i] + czm[i] * s[n1 + i]
        k = self._steps
        if k < len(self._shape1):
            g1 = self._shape1[k]
            g2 = self._shape2[k]
        else:
            g1 = g2 = 0.0
        self._steps = k + 1
        # excitation figure from the regressor's power
        self._exc_power += (phi * phi - self._exc_power) * self._exc_alpha
        ex = math.sqrt(self._exc_power) / self._phi_ref
        self.excitation = ex if ex < 1.0 else 1.0
        if self.excitation < self.excitation_threshold:
            self._mark(False)
            return
        if self._stretch_valid and self._guard_k2 > 0.0 and self._outlier(phi, z, zeta, g1, g2):
            return
        # weighted sums of the stretch's normal equations (C, δ, β1, β2), optional exponential memory
        lam = 1.0 - self._forget_rate
        w = self._w
        wp = w * phi
        wq = w * zeta
        w1 = w * g1
        self._s_pp = lam * self._s_pp + wp * phi
        self._s_pq = lam * self._s_pq + wp * zeta
        self._s_p1 = lam * self._s_p1 + wp * g1
        self._s_p2 = lam * self._s_p2 + wp * g2
        self._s_qq = lam * self._s_qq + wq * zeta
        self._s_q1 = lam * self._s_q1 + wq * g1
        self._s_q2 = lam * self._s_q2 + wq * g2
        self._s_11 = lam * self._s_11 + w1 * g1
        self._s_12 = lam * self._s_12 + w1 * g2
        self._s_22 = lam * self._s_22 + w * g2 * g2
        self._s_pz = lam * self._s_pz + wp * z
        self._s_qz = lam * self._s_qz + wq * z
        self._s_1z = lam * self._s_1z + w1 * z
        self._s_2z = lam * self._s_2z + w * g2 * z
        if self._q_drift > 0.0:
            self._drift()
        self._r_pp *= lam
        self._r_pq *= lam
        self._r_qq *= lam
        self._q_p *= lam
        self._q_q *= lam
        if self._steps < self._min_steps or not self._solve_stretch():
            self._mark(False)
            return
        self._stretch_valid = True
        mpp = self._m_pp
        mpq = self._m_pq
        mqq = self._m_qq
        det = mpp * mqq - mpq * mpq
        c_new = (self._rhs_p * mqq - self._rhs_q * mpq) / det
        d_new = (self._rhs_q * mpp - self._rhs_p * mpq) / det
        # residual with the current estimates, transients included (for the uncertainty figure)
        g11 = self._s_11
        g12 = self._s_12
        g22 = self._s_22
        det_g = g11 * g22 - g12 * g12
        v1 = self._s_1z - self._s_p1 * c_new - self._s_q1 * d_new
        v2 = self._s_2z - self._s_p2 * c_new - self._s_q2 * d_new
        e = z - c_new * phi - d_new * zeta - ((g22 * v1 - g12 * v2) * g1 + (g11 * v2 - g12 * v1) * g2) / det_g
        we2 = w * e * e
        self.residual += (we2 - self.residual) * self._res_alpha
        # the stretch's own fit: its mean normalised residual against the history's level
        self._s_ee += we2
        n_e = self._s_ne + 1
        self._s_ne = n_e
        if (
            self._res_limit > 0.0
            and n_e >= self._res_min_steps
            and self._s_ee > self._res_limit * (self._res0 if self._res0 > 1.0 else 1.0) * n_e
        ):
            self._drop_stretch()
            self._mark(False)
            return
        self.delay_s = d_new
        self.c_hat = self._project(c_new)
        self._update_figures()
        if self.converged:
            self._converged_once = True
        self._mark(True)

    def _outlier(self, phi: float, z: float, zeta: float, g1: float, g2: float) -> bool:
        """Test this sample against its prediction (the current Ĉ and δ, the stretch's transients
        at their least-squares values): True if refused. The residual's predicted variance is the
        residual power's (res/w, at least the sensor noise's) plus Ĉ's uncertainty through φ.
        Refusals reaching `outlier_limit` in one stretch drop the stretch whole, return Ĉ to the
        history's solution and make the law suspect for `outlier_hold_s`."""
        c = self.c_hat
        d = self.delay_s
        g11 = self._s_11
        g12 = self._s_12
        g22 = self._s_22
        det_g = g11 * g22 - g12 * g12
        if not det_g > 0.0:
            return False
        v1 = self._s_1z - self._s_p1 * c - self._s_q1 * d
        v2 = self._s_2z - self._s_p2 * c - self._s_q2 * d
        e = z - c * phi - d * zeta - ((g22 * v1 - g12 * v2) * g1 + (g11 * v2 - g12 * v1) * g2) / det_g
        res = self._res0 if self._res0 > 1.0 else 1.0  # the history's level, not the stretch's
        u = self.uncertainty
        if not e * e > self._guard_k2 * (res / self._w + phi * phi * u * u):
            return False
        self.outlier_counts[0] += 1
        self._refused += 1
        self._mark(False)
        if self._refused >= self.params.outlier_limit:
            self._drop_stretch()
        return True

    @property
    def stretch_residual(self) -> float:
        """The open stretch's mean normalised residual so far (0 before its first update)."""
        return self._s_ee / self._s_ne if self._s_ne else 0.0

    def _drop_stretch(self) -> None:
        """The stretch goes, none of it folded in (its residual power neither): Ĉ back where the
        history puts it, the law suspect for `outlier_hold_s`, an outlier event counted."""
        self.residual = self._res0
        self._running = False
        self._gear = 0
        self._clear_stretch()
        self._total_from_history()
        mpp = self._m_pp
        mpq = self._m_pq
        mqq = self._m_qq
        det = mpp * mqq - mpq * mpq
        if det > 0.0:
            self.c_hat = self._project((self._rhs_p * mqq - self._rhs_q * mpq) / det)
            self.delay_s = (self._rhs_q * mpp - self._rhs_p * mpq) / det
        self._update_figures()
        self.suspect = True
        self._suspect_left = self._hold_steps
        self.outlier_counts[1] += 1

    def _solve_stretch(self) -> bool:
        """History plus the stretch with its two transients eliminated (Schur complement of their
        2x2 block): the information matrix `_m_*` and right side `_rhs_*` of (C, δ).

        False while the transients' block is singular (at the very start of a stretch).
        """
        g11 = self._s_11
        g12 = self._s_12
        g22 = self._s_22
        det = g11 * g22 - g12 * g12
        if not det > 1e-9 * g11 * g22:
            return False
        p1 = self._s_p1
        p2 = self._s_p2
        q1 = self._s_q1
        q2 = self._s_q2
        z1 = self._s_1z
        z2 = self._s_2z
        a_pp = self._s_pp - (p1 * p1 * g22 - 2.0 * p1 * p2 * g12 + p2 * p2 * g11) / det
        a_pq = self._s_pq - (p1 * q1 * g22 - (p1 * q2 + p2 * q1) * g12 + p2 * q2 * g11) / det
        a_qq = self._s_qq - (q1 * q1 * g22 - 2.0 * q1 * q2 * g12 + q2 * q2 * g11) / det
        if not (a_pp >= 0.0 and a_qq >= 0.0):
            return False
        self._m_pp = self._r_pp + a_pp
        self._m_pq = self._r_pq + a_pq
        self._m_qq = self._r_qq + a_qq + self._prior_q
        if not self._m_pp * self._m_qq - self._m_pq * self._m_pq > 0.0:
            return False
        self._rhs_p = (
            self._q_p + self._s_pz - (p1 * z1 * g22 - (p1 * z2 + p2 * z1) * g12 + p2 * z2 * g11) / det
        )
        self._rhs_q = (
            self._q_q
            + self._prior_q * self._prior_d
            + self._s_qz
            - (q1 * z1 * g22 - (q1 * z2 + q2 * z1) * g12 + q2 * z2 * g11) / det
        )
        return True

    def _update_figures(self) -> None:
        mpp = self._m_pp
        mqq = self._m_qq
        det = mpp * mqq - self._m_pq * self._m_pq
        self.information = mpp / self._r_ref
        res = self.residual if self.residual > 1.0 else 1.0
        self.uncertainty = math.sqrt(self._n_corr * res * mqq / det) if det > 0.0 else math.inf
        self.converged = self.uncertainty < self.converged_uncertainty

    def export_state(self) -> list[float]:
        if not (self._running and self._stretch_valid and self._solve_stretch()):
            self._total_from_history()
        rq = self._r_ref_q
        rp = self._r_ref
        return [
            self.c_hat,
            self.delay_s,
            self._m_pp / rp,
            self._m_pq / math.sqrt(rp * rq),
            self._m_qq / rq,
            self.residual,
            float(self.adapt_periods),
        ]

    def state_bounds(self) -> dict[str, float]:
        """The largest value each field of a restored state may have (`import_state`):

        - information about C (normalised: seconds of data at the reference excitation): with the
          random walk of C, the information at continuous excitation settles where the drift takes
          away what the data bring, I = √(n_corr / (q r_ref)) at the reference excitation; 1000
          times that (the excitation a million times the reference's power); without drift, a
          year of data at a hundred times the reference's power;
        - information about δ (normalised by the prior's): 10¹²;
        - residual power (1 = the predicted sensor noise): 10⁶;
        - relative delay δ: 0.1 s; adaptation periods: 2⁵³ (exact in a float)."""
        if self._q_drift > 0.0:
            info_c = 1000.0 * math.sqrt(self._n_corr / (self._q_drift * self._r_ref))
        else:
            info_c = 100.0 * 365.25 * 86400.0
        return {
            "information_c": info_c,
            "information_delay": 1e12,
            "residual": 1e6,
            "delay_s": 0.1,
            "adapt_periods": float(2**53),
        }

    def import_state(self, values: Sequence[float]) -> None:
        c, delay, ipp, ipq, iqq, residual, periods = self._checked_values(values)
        bounds = self.state_bounds()
        if not (ipp > 0.0 and iqq > 0.0 and ipp * iqq - ipq * ipq > 0.0):
            raise ValueError("filtered_rls state: the information matrix must be positive definite")
        if not ipp <= bounds["information_c"]:
            raise ValueError(
                f"filtered_rls state: information about C {ipp:g} beyond the law's bound "
                f"{bounds['information_c']:g} (the drift's steady state at a million times the "
                "reference power)"
            )
        if not iqq <= bounds["information_delay"]:
            raise ValueError(f"filtered_rls state: information about the delay {iqq:g} beyond 1e12")
        if not abs(delay) <= bounds["delay_s"]:
            raise ValueError("filtered_rls state: delay must lie within ±0.1 s")
        if not 0.0 < residual <= bounds["residual"]:
            raise ValueError(f"filtered_rls state: residual power {residual:g} must lie in (0, 1e6]")
        if not (0.0 <= periods <= bounds["adapt_periods"] and periods == int(periods)):
            raise ValueError("filtered_rls state: adapt_periods must be a whole number in [0, 2**53]")
        self._running = False
        self._gear = 0
        self._clear_stretch()
        self._drift_pending_s = 0.0
        rq = self._r_ref_q
        rp = self._r_ref
        self._r_pp = ipp * rp
        self._r_pq = ipq * math.sqrt(rp * rq)
        self._d_meas = math.nan
        self._prior_q = self._r_ref_q
        self._prior_d = 0.0
        self._r_qq = max(0.0, iqq * rq - self._prior_q)  # the saved matrix includes the prior
        # right sides such that the saved (C, δ) solve the restored equations, prior included
        self._q_p = self._r_pp * c + self._r_pq * delay
        self._q_q = self._r_pq * c + (self._r_qq + self._prior_q) * delay - self._prior_q * self._prior_d
        self.c_hat = c
        self.delay_s = delay
        self.adapt_periods = int(periods)
        self.residual = residual
        self._res0 = residual
        self.converged = False
        self._suspect_left = 0
        self.suspect = False
        self._total_from_history()
        self._update_figures()
        self._converged_once = self.converged
