"""Plausibility of the decoded measurement: wrong values in frames that pass every frame check. Pure numerics.

A frame with a valid checksum and counter can still carry a wrong value: a sensor frozen while its
ECU keeps sending, a spike, an offset. `PlausibilityMonitor.check(m, t_s)` runs once per loop
period on the codec's latest `Measurement` and returns 0 when everything is plausible, else the
`TrustFault` code (10-39) of the first check (in `CHECKS` order) that failed. The checks:

- RATE_*: a new sample's change from the previous one beyond what physics allows over the time
  between the two samples (their own *_t_s, not the loop period): `a_max·Δt + step tolerance`.
  Wheels: what the tyres can transmit (μ·g at the wheel radius); engine, motor, input shaft: the
  largest torque that can act on the inertia over that inertia.
- XCHECK_*: redundant signals against each other, at one instant (the newer sample interpolated
  back to the older one's time): the four wheel speeds (the left-right difference of the front
  axle against the rear's, where yaw rate and a common slip cancel); input shaft against motor
  (one shaft in a P2); input shaft against the driven wheels through the gear ratio and final
  drive (low-passed: the output shaft twists); engine against motor speed while the engine clutch
  has been reported LOCKED for a while (low-passed: the torsional damper twists).
- STUCK_*: a value unchanged bit for bit for longer than `stuck_time_s` while its message keeps
  arriving (new samples) and a physically tied signal moved by more than a threshold over that
  time. A clean zero (a standstill) never counts as stuck.

A fault holds for `recovery_s` after its last violation. Times are arguments (no clock); a call
allocates no container. `docs/plausibility.md` derives every default from the vehicle.

On the ideal sensor tier the *_t_s are NaN: every call then counts as a new sample of every
quantity at `t_s`.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Collection
from dataclasses import dataclass, fields

from .measurement import CLUTCH_LOCKED, QUANTITY_UNITS, Measurement
from .states import TrustFault
from .vehicle import VehicleParams

GRAVITY_M_S2 = 9.81

#: The checks, in evaluation order; a check's index is its position here (`counts`, `peaks`).
CHECKS: tuple[TrustFault, ...] = (
    TrustFault.RATE_WHEEL_SPEED,
    TrustFault.RATE_ENGINE_SPEED,
    TrustFault.RATE_MOTOR_SPEED,
    TrustFault.RATE_INPUT_SHAFT_SPEED,
    TrustFault.XCHECK_WHEELS,
    TrustFault.XCHECK_SHAFT_MOTOR,
    TrustFault.XCHECK_SHAFT_WHEELS,
    TrustFault.XCHECK_ENGINE_MOTOR,
    TrustFault.STUCK_WHEEL_SPEED,
    TrustFault.STUCK_ENGINE_SPEED,
    TrustFault.STUCK_MOTOR_SPEED,
    TrustFault.STUCK_INPUT_SHAFT_SPEED,
    TrustFault.STUCK_ENGINE_TORQUE,
    TrustFault.STUCK_MOTOR_TORQUE,
)
(
    _RATE_WHEEL,
    _RATE_ENGINE,
    _RATE_MOTOR,
    _RATE_SHAFT,
    _X_WHEELS,
    _X_SHAFT_MOTOR,
    _X_SHAFT_WHEELS,
    _X_ENGINE_MOTOR,
    _STUCK_WHEEL,
    _STUCK_ENGINE,
    _STUCK_MOTOR,
    _STUCK_SHAFT,
    _STUCK_ENGINE_TORQUE,
    _STUCK_MOTOR_TORQUE,
) = range(len(CHECKS))
_CODES = tuple(int(c) for c in CHECKS)

#: Margin on the physical limits of the rate checks (dimensionless).
RATE_MARGIN = 1.5

_WHEELS = ("fl", "fr", "rl", "rr")


@dataclass(frozen=True, slots=True)
class PlausibilityParams:
    """Thresholds of the plausibility checks, SI units; a check whose threshold is 0 is off.

    The defaults are those of `for_vehicle(VehicleParams())` rounded (docs/plausibility.md).

    Attributes:
        recovery_s: a fault holds this long after its last violation, s (0: no hold).
        wheel_accel_max_rad_s2: largest wheel acceleration, rad/s² at the wheel (RATE_WHEEL_SPEED).
        wheel_step_tolerance_rad_s: allowance on one wheel sample's change for quantisation and
            noise, rad/s.
        engine_accel_max_rad_s2: largest engine-speed gradient, rad/s² (RATE_ENGINE_SPEED).
        motor_accel_max_rad_s2: largest motor and input-shaft speed gradient, rad/s²
            (RATE_MOTOR_SPEED, RATE_INPUT_SHAFT_SPEED).
        speed_step_tolerance_rad_s: allowance on one engine, motor or input-shaft sample's change
            for quantisation and noise, rad/s.
        wheel_mismatch_tolerance_rad_s: XCHECK_WHEELS: allowance on the residual
            (ω_fl − ω_fr) − (ω_rl − ω_rr) for quantisation and noise, rad/s.
        wheel_radius_spread_fraction: the residual's allowance per rad/s of mean wheel speed
            (left-right tyre radius differences, an asymmetric slip), dimensionless.
        wheel_cornering_peak_rad_s: the residual's largest cornering part (steering geometry:
            the front wheels run on larger radii than the rear ones), rad/s.
        wheel_cornering_peak_speed_rad_s: the mean wheel speed where that part peaks, rad/s; the
            part grows in proportion below it and falls as its fifth power above.
        shaft_motor_tolerance_rad_s: largest low-passed input-shaft minus motor speed, rad/s
            (XCHECK_SHAFT_MOTOR).
        shaft_motor_filter_s: time constant of that low-pass, s.
        shaft_wheels_tolerance_rad_s: XCHECK_SHAFT_WHEELS: allowance on the low-passed
            ω_in − i_t·i_f·ω_w for quantisation and timing, rad/s.
        shaft_wheels_fraction: its allowance per rad/s of input speed (the driven tyres' radius
            against the nominal), dimensionless.
        shaft_wheels_twist_rad_s: its allowance for the output shaft's twist in a gear of ratio
            1, rad/s; a gear of ratio i_t has i_t² times this.
        shaft_wheels_filter_s: time constant of the low-pass on that difference, s.
        engine_motor_tolerance_rad_s: largest low-passed engine minus motor speed while the
            engine clutch is reported LOCKED, rad/s (XCHECK_ENGINE_MOTOR, STUCK_ENGINE_SPEED).
        engine_motor_filter_s: time constant of that low-pass, s.
        engine_motor_settle_s: the clutch must have been reported LOCKED this long first, s.
        stuck_time_s: a value unchanged bit for bit for longer than this may be stuck, s.
        stuck_wheel_reference_rad_s: STUCK_WHEEL_SPEED: the median of the other three wheel
            speeds (one faulty wheel does not move it; the mean of the others without all four)
            moved by more than this over that time, rad/s.
        stuck_engine_reference_rad_s: STUCK_ENGINE_SPEED: the motor speed moved by more than
            this, the engine clutch reported LOCKED and settled throughout, rad/s.
        stuck_shaft_reference_rad_s: STUCK_MOTOR_SPEED / STUCK_INPUT_SHAFT_SPEED: the other
            speed of the shaft moved by more than this, rad/s.
        stuck_engine_torque_reference_rad_s: STUCK_ENGINE_TORQUE: the engine speed moved by more
            than this with the engine running (the ECU's torque model depends on speed), rad/s.
        stuck_motor_torque_reference_rad_s: STUCK_MOTOR_TORQUE: the motor speed moved by more
            than this, rad/s (off by default: a motor in torque control may hold a torque).
    """

    recovery_s: float = 1.0
    wheel_accel_max_rad_s2: float = 52.5
    wheel_step_tolerance_rad_s: float = 0.1
    engine_accel_max_rad_s2: float = 6350.0
    motor_accel_max_rad_s2: float = 36150.0
    speed_step_tolerance_rad_s: float = 2.0
    wheel_mismatch_tolerance_rad_s: float = 0.2
    wheel_radius_spread_fraction: float = 0.02
    wheel_cornering_peak_rad_s: float = 1.15
    wheel_cornering_peak_speed_rad_s: float = 22.8
    shaft_motor_tolerance_rad_s: float = 4.0
    shaft_motor_filter_s: float = 0.05
    shaft_wheels_tolerance_rad_s: float = 1.0
    shaft_wheels_fraction: float = 0.03
    shaft_wheels_twist_rad_s: float = 1.05
    shaft_wheels_filter_s: float = 0.5
    engine_motor_tolerance_rad_s: float = 4.4
    engine_motor_filter_s: float = 0.2
    engine_motor_settle_s: float = 0.3
    stuck_time_s: float = 0.5
    stuck_wheel_reference_rad_s: float = 0.1
    stuck_engine_reference_rad_s: float = 0.5
    stuck_shaft_reference_rad_s: float = 0.1
    stuck_engine_torque_reference_rad_s: float = 20.0
    stuck_motor_torque_reference_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{f.name}: must be a finite number >= 0, got {value!r}")
        for name in (
            "stuck_time_s",
            "shaft_motor_filter_s",
            "shaft_wheels_filter_s",
            "engine_motor_filter_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("wheel_radius_spread_fraction", "shaft_wheels_fraction"):
            if not getattr(self, name) < 1.0:
                raise ValueError(f"{name}: must be a fraction below 1, got {getattr(self, name)!r}")
        if self.wheel_cornering_peak_rad_s > 0.0 and not self.wheel_cornering_peak_speed_rad_s > 0.0:
            raise ValueError("wheel_cornering_peak_speed_rad_s: must be > 0 with a cornering peak")

    @classmethod
    def for_vehicle(
        cls,
        vehicle: VehicleParams,
        *,
        tyre_friction: float = 1.2,
        engine_torque_max_nm: float = 190.0,
        isg_torque_max_nm: float = 45.0,
        motor_torque_max_nm: float = 205.0,
        engine_clutch_capacity_nm: float = 400.0,
        gearbox_clutch_capacity_nm: float = 600.0,
        damper_stiffness_nm_per_rad: float = 600.0,
        track_m: float = 1.6,
        wheelbase_m: float = 2.8,
        turn_radius_min_m: float = 5.0,
        **overrides: float,
    ) -> PlausibilityParams:
        """Thresholds derived from `vehicle` and the keyword assumptions (docs/plausibility.md).

        Keywords: the tyres' peak friction coefficient μ (dimensionless); the largest engine net
        torque, ISG torque and motor torque, N·m; the clutch capacities (engine clutch, gearbox
        clutch at the gearbox input), N·m; the torsional damper's stiffness between crank and
        clutch disc, N·m/rad; track, wheelbase and the smallest turning radius of the rear
        axle's centre, m. `overrides` set fields by name (a filter time constant given here also
        scales its twist allowance).
        """
        r = vehicle.wheel_radius_m
        je = vehicle.engine_inertia_kg_m2
        jm = vehicle.motor_inertia_kg_m2
        mu_g = tyre_friction * GRAVITY_M_S2
        # cornering: residual <= v·t·L²/(2 R³) at the tightest radius the speed allows,
        # R = max(R_min, v²/(μ g)); it peaks where the two meet, v_c = sqrt(μ g R_min)
        v_c = math.sqrt(mu_g * turn_radius_min_m)
        peak_m_s = v_c * track_m * wheelbase_m**2 / (2.0 * turn_radius_min_m**3)
        input_torque_max = engine_torque_max_nm + motor_torque_max_nm
        # the twist allowances follow the filters' time constants, also when those are overridden
        shaft_filter_s = overrides.get("shaft_wheels_filter_s", 0.5)
        engine_filter_s = overrides.get("engine_motor_filter_s", 0.2)
        values: dict[str, float] = {
            "wheel_accel_max_rad_s2": RATE_MARGIN * mu_g / r,
            "engine_accel_max_rad_s2": RATE_MARGIN
            * (engine_torque_max_nm + isg_torque_max_nm + engine_clutch_capacity_nm)
            / je,
            "motor_accel_max_rad_s2": RATE_MARGIN
            * (motor_torque_max_nm + engine_clutch_capacity_nm + gearbox_clutch_capacity_nm)
            / jm,
            "wheel_cornering_peak_rad_s": peak_m_s / r,
            "wheel_cornering_peak_speed_rad_s": v_c / r,
            "shaft_wheels_filter_s": shaft_filter_s,
            "shaft_wheels_twist_rad_s": 2.0
            * input_torque_max
            / (vehicle.output_shaft_stiffness_nm_per_rad * shaft_filter_s),
            "engine_motor_filter_s": engine_filter_s,
            "engine_motor_tolerance_rad_s": 2.0
            * (engine_torque_max_nm + isg_torque_max_nm)
            / (damper_stiffness_nm_per_rad * engine_filter_s)
            + 0.5,
        }
        values.update(overrides)
        return cls(**values)


class _Track:
    """One quantity's latest two samples: value (SI) and sample time (s)."""

    __slots__ = ("primed", "t", "t_prev", "v", "v_prev")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.v = 0.0
        self.v_prev = 0.0
        self.t = -math.inf
        self.t_prev = -math.inf
        self.primed = False


class _Stuck:
    """A stuck-value detector: the value and the reference when the value last changed."""

    __slots__ = ("ref0", "t0", "value")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.value = math.nan  # never equal: the first sample starts a stretch
        self.t0 = 0.0
        self.ref0 = 0.0


def _at(tr: _Track, t: float) -> float:
    """`tr`'s value at `t` (s), linear between its two latest samples; its latest at or after them."""
    tp = tr.t_prev
    tn = tr.t
    if t >= tn or not tn > tp:
        return tr.v
    if t <= tp:
        return tr.v_prev
    return tr.v_prev + (tr.v - tr.v_prev) * (t - tp) / (tn - tp)


class PlausibilityMonitor:
    """The plausibility checks over the measurement stream (see the module docstring).

    Attributes:
        fault: the latest `check` result: 0, or the code (int of a `TrustFault`) that holds.
        last_fault: the latest nonzero code, kept after recovery (0 before any fault).
        counts: violations found, per check, indexed like `CHECKS` (array('l')).
        peaks: the largest ratio of each check's statistic to its threshold seen (>= 1 is a
            violation; 0 for a check that is off or never evaluated), indexed like `CHECKS`.
        events: fault episodes (transitions from plausible to a fault).
    """

    __slots__ = (
        "_driven",
        "_eng_lock_since",
        "_eng_motor_lp",
        "_engine",
        "_engine_torque",
        "_gbx_on",
        "_last_call",
        "_last_violation",
        "_motor",
        "_motor_torque",
        "_ratios",
        "_shaft",
        "_shaft_motor_lp",
        "_shaft_wheels_lp",
        "_st_engine",
        "_st_engine_torque",
        "_st_motor",
        "_st_motor_torque",
        "_st_shaft",
        "_st_wheels",
        "_twist_tolerance",
        "_wheel",
        "counts",
        "events",
        "fault",
        "has_engine_torque",
        "has_four_wheels",
        "has_shaft",
        "has_wheel",
        "i_f",
        "inv_driven",
        "last_fault",
        "params",
        "peaks",
        "vehicle",
    )

    def __init__(
        self,
        vehicle: VehicleParams,
        params: PlausibilityParams | None = None,
        supplied: Collection[str] | None = None,
    ) -> None:
        """`supplied`: the `Measurement` quantities the inputs provide (None: all); checks that
        need a quantity not supplied are off."""
        self.vehicle = vehicle
        self.params = params if params is not None else PlausibilityParams.for_vehicle(vehicle)
        have = set(QUANTITY_UNITS) if supplied is None else set(supplied)
        unknown = have - set(QUANTITY_UNITS)
        if unknown:
            raise ValueError(f"supplied: unknown quantities {', '.join(sorted(unknown))}")
        self.has_wheel = tuple(f"wheel_speed_{w}_rad_s" in have for w in _WHEELS)
        self.has_four_wheels = all(self.has_wheel)
        self.has_shaft = "input_shaft_speed_rad_s" in have
        self.has_engine_torque = "engine_torque_nominal_nm" in have
        self._driven = tuple(w in vehicle.driven_wheels for w in _WHEELS)
        self.inv_driven = 1.0 / len(vehicle.driven_wheels)
        self.i_f = vehicle.final_drive_ratio
        self._ratios = (0.0, *vehicle.gear_ratios)
        self._twist_tolerance = tuple(self.params.shaft_wheels_twist_rad_s * i * i for i in self._ratios)
        self._wheel = (_Track(), _Track(), _Track(), _Track())
        self._st_wheels = (_Stuck(), _Stuck(), _Stuck(), _Stuck())
        self._engine = _Track()
        self._motor = _Track()
        self._shaft = _Track()
        self._engine_torque = _Track()
        self._motor_torque = _Track()
        self._st_engine = _Stuck()
        self._st_motor = _Stuck()
        self._st_shaft = _Stuck()
        self._st_engine_torque = _Stuck()
        self._st_motor_torque = _Stuck()
        self.counts = array("l", [0] * len(CHECKS))
        self.peaks = array("d", [0.0] * len(CHECKS))
        self.reset()

    def reset(self) -> None:
        """Back to the state after construction: no history, no fault, counters and peaks zero."""
        for i in range(len(CHECKS)):
            self.counts[i] = 0
            self.peaks[i] = 0.0
        self.events = 0
        self.last_fault = 0
        self.restart()

    def restart(self) -> None:
        """Forget the history and any fault held, keep the counters, peaks and episodes: after a
        time in which `check` was not called (the loop calls it only while the estimator could
        adapt), so that no check compares across the gap."""
        for tr in (*self._wheel, self._engine, self._motor, self._shaft):
            tr.reset()
        self._engine_torque.reset()
        self._motor_torque.reset()
        for st in (*self._st_wheels, self._st_engine, self._st_motor, self._st_shaft):
            st.reset()
        self._st_engine_torque.reset()
        self._st_motor_torque.reset()
        self.fault = 0
        self._last_violation = -math.inf
        self._last_call = math.nan
        self._eng_lock_since = math.nan
        self._eng_motor_lp = 0.0
        self._gbx_on = False
        self._shaft_wheels_lp = 0.0
        self._shaft_motor_lp = 0.0

    def counts_by_name(self) -> dict[str, int]:
        """The violation counts by check name (for reports; allocates)."""
        return {c.name: self.counts[i] for i, c in enumerate(CHECKS)}

    def peaks_by_name(self) -> dict[str, float]:
        """The peak statistic-to-threshold ratios by check name (for reports; allocates)."""
        return {c.name: self.peaks[i] for i, c in enumerate(CHECKS)}

    # -- the checks -----------------------------------------------------------------------------

    def _peak(self, i: int, ratio: float) -> bool:
        """Record `ratio` (statistic / threshold) of check `i`; above 1 it is a violation: counted, True."""
        if ratio > self.peaks[i]:
            self.peaks[i] = ratio
        if ratio > 1.0:
            self.counts[i] += 1
            return True
        return False

    def check(self, m: Measurement, t_s: float) -> int:
        """Run every check on `m` at loop time `t_s` (s); 0 when plausible, else a `TrustFault` code."""
        p = self.params
        first = -1
        # ---- new samples ------------------------------------------------------------------------
        ts = m.wheel_speed_t_s
        if ts != ts:
            ts = t_s
        w0, w1, w2, w3 = self._wheel
        new_wheels = ts != w0.t
        if new_wheels:
            _push(w0, m.wheel_speed_fl_rad_s, ts)
            _push(w1, m.wheel_speed_fr_rad_s, ts)
            _push(w2, m.wheel_speed_rl_rad_s, ts)
            _push(w3, m.wheel_speed_rr_rad_s, ts)
        te = m.engine_speed_t_s
        if te != te:
            te = t_s
        eng = self._engine
        new_engine = te != eng.t
        if new_engine:
            _push(eng, m.engine_speed_rad_s, te)
        tm = m.motor_speed_t_s
        if tm != tm:
            tm = t_s
        mot = self._motor
        new_motor = tm != mot.t
        if new_motor:
            _push(mot, m.motor_speed_rad_s, tm)
        sh = self._shaft
        new_shaft = False
        if self.has_shaft:
            tsh = m.input_shaft_speed_t_s
            if tsh != tsh:
                tsh = t_s
            new_shaft = tsh != sh.t
            if new_shaft:
                _push(sh, m.input_shaft_speed_rad_s, tsh)
        tet = m.engine_torque_t_s
        if tet != tet:
            tet = t_s
        etq = self._engine_torque
        new_engine_torque = self.has_engine_torque and tet != etq.t
        if new_engine_torque:
            _push(etq, m.engine_torque_nominal_nm, tet)
        tmt = m.motor_torque_t_s
        if tmt != tmt:
            tmt = t_s
        mtq = self._motor_torque
        new_motor_torque = tmt != mtq.t
        if new_motor_torque:
            _push(mtq, m.motor_torque_nm, tmt)
        dt_call = t_s - self._last_call
        if not dt_call > 0.0:  # the first call, or the loop's time went back: no filter step
            dt_call = 0.0
        self._last_call = t_s

        # ---- rate of change ---------------------------------------------------------------------
        a = p.wheel_accel_max_rad_s2
        if new_wheels and a > 0.0 and w0.primed and w0.t > w0.t_prev:
            limit = a * (w0.t - w0.t_prev) + p.wheel_step_tolerance_rad_s
            hw = self.has_wheel
            d = 0.0
            if hw[0]:
                d = abs(w0.v - w0.v_prev)
            if hw[1]:
                d = max(d, abs(w1.v - w1.v_prev))
            if hw[2]:
                d = max(d, abs(w2.v - w2.v_prev))
            if hw[3]:
                d = max(d, abs(w3.v - w3.v_prev))
            if self._peak(_RATE_WHEEL, d / limit) and first < 0:
                first = _RATE_WHEEL
        tol = p.speed_step_tolerance_rad_s
        a = p.engine_accel_max_rad_s2
        if new_engine and a > 0.0 and eng.primed and eng.t > eng.t_prev:
            limit = a * (eng.t - eng.t_prev) + tol
            if self._peak(_RATE_ENGINE, abs(eng.v - eng.v_prev) / limit) and first < 0:
                first = _RATE_ENGINE
        a = p.motor_accel_max_rad_s2
        if a > 0.0:
            if new_motor and mot.primed and mot.t > mot.t_prev:
                limit = a * (mot.t - mot.t_prev) + tol
                if self._peak(_RATE_MOTOR, abs(mot.v - mot.v_prev) / limit) and first < 0:
                    first = _RATE_MOTOR
            if new_shaft and sh.primed and sh.t > sh.t_prev:
                limit = a * (sh.t - sh.t_prev) + tol
                if self._peak(_RATE_SHAFT, abs(sh.v - sh.v_prev) / limit) and first < 0:
                    first = _RATE_SHAFT

        # ---- cross-checks -----------------------------------------------------------------------
        wheel_sum = w0.v + w1.v + w2.v + w3.v
        if self.has_four_wheels and p.wheel_mismatch_tolerance_rad_s > 0.0 and w0.primed:
            mean = 0.25 * wheel_sum
            if mean < 0.0:
                mean = -mean
            tolerance = p.wheel_mismatch_tolerance_rad_s + p.wheel_radius_spread_fraction * mean
            peak = p.wheel_cornering_peak_rad_s
            if peak > 0.0:
                x = mean / p.wheel_cornering_peak_speed_rad_s
                if x <= 1.0:
                    tolerance += peak * x
                else:
                    x2 = x * x
                    tolerance += peak / (x2 * x2 * x)
            residual = (w0.v - w1.v) - (w2.v - w3.v)
            if self._peak(_X_WHEELS, abs(residual) / tolerance) and first < 0:
                first = _X_WHEELS
        tol = p.shaft_motor_tolerance_rad_s
        if self.has_shaft and tol > 0.0 and sh.primed and mot.primed:
            t_ref = sh.t if sh.t < mot.t else mot.t
            if t_ref >= sh.t_prev and t_ref >= mot.t_prev:
                w_sh = _at(sh, t_ref)
                residual = w_sh - _unsigned(_at(mot, t_ref), w_sh)
                lp = self._shaft_motor_lp
                lp += (residual - lp) * (dt_call / (p.shaft_motor_filter_s + dt_call))
                self._shaft_motor_lp = lp
                if self._peak(_X_SHAFT_MOTOR, abs(lp) / tol) and first < 0:
                    first = _X_SHAFT_MOTOR
        # input shaft (or the motor, the same shaft) against the driven wheels
        gear = m.gear
        ratio = self._ratios[gear] if 0 < gear < len(self._ratios) else 0.0
        engaged = ratio > 0.0 and m.gearbox_clutch_engaged != 0 and m.shift_in_progress == 0
        if engaged and p.shaft_wheels_tolerance_rad_s > 0.0 and w0.primed:
            src = sh if self.has_shaft else mot
            if src.primed:
                t_ref = w0.t if w0.t < src.t else src.t
                if t_ref >= w0.t_prev and t_ref >= src.t_prev:
                    dr = self._driven
                    ww = 0.0
                    if dr[0]:
                        ww += _at(w0, t_ref)
                    if dr[1]:
                        ww += _at(w1, t_ref)
                    if dr[2]:
                        ww += _at(w2, t_ref)
                    if dr[3]:
                        ww += _at(w3, t_ref)
                    w_out = ratio * self.i_f * ww * self.inv_driven
                    w_in = _unsigned(_at(src, t_ref), w_out)
                    residual = w_in - w_out
                    if not self._gbx_on:
                        self._gbx_on = True
                        self._shaft_wheels_lp = 0.0
                    lp = self._shaft_wheels_lp
                    lp += (residual - lp) * (dt_call / (p.shaft_wheels_filter_s + dt_call))
                    self._shaft_wheels_lp = lp
                    tolerance = (
                        p.shaft_wheels_tolerance_rad_s
                        + p.shaft_wheels_fraction * abs(w_in)
                        + self._twist_tolerance[gear]
                    )
                    if self._peak(_X_SHAFT_WHEELS, abs(lp) / tolerance) and first < 0:
                        first = _X_SHAFT_WHEELS
        else:
            self._gbx_on = False
        # engine against motor, the engine clutch reported locked and settled
        locked_settled = False
        if m.engine_clutch_state == CLUTCH_LOCKED:
            if self._eng_lock_since != self._eng_lock_since:  # NaN: the lock report starts
                self._eng_lock_since = t_s
                self._eng_motor_lp = 0.0
            t_ref = eng.t if eng.t < mot.t else mot.t
            if eng.primed and mot.primed and t_ref >= eng.t_prev and t_ref >= mot.t_prev:
                residual = _at(eng, t_ref) - _at(mot, t_ref)
                lp = self._eng_motor_lp
                lp += (residual - lp) * (dt_call / (p.engine_motor_filter_s + dt_call))
                self._eng_motor_lp = lp
                locked_settled = t_s - self._eng_lock_since >= p.engine_motor_settle_s
                tol = p.engine_motor_tolerance_rad_s
                if locked_settled and tol > 0.0 and self._peak(_X_ENGINE_MOTOR, abs(lp) / tol) and first < 0:
                    first = _X_ENGINE_MOTOR
        else:
            self._eng_lock_since = math.nan

        # ---- stuck values -----------------------------------------------------------------------
        thr = p.stuck_wheel_reference_rad_s
        if new_wheels and thr > 0.0:
            sw = self._st_wheels
            stuck = self._stuck
            hit = False
            if self.has_four_wheels:  # the reference: the median of the other three
                a0, a1, a2, a3 = w0.v, w1.v, w2.v, w3.v
                hit = stuck(_STUCK_WHEEL, sw[0], a0, ts, _median3(a1, a2, a3), thr, True)
                hit = stuck(_STUCK_WHEEL, sw[1], a1, ts, _median3(a0, a2, a3), thr, True) or hit
                hit = stuck(_STUCK_WHEEL, sw[2], a2, ts, _median3(a0, a1, a3), thr, True) or hit
                hit = stuck(_STUCK_WHEEL, sw[3], a3, ts, _median3(a0, a1, a2), thr, True) or hit
            else:  # the reference: the mean of the other wheels there are
                hw = self.has_wheel
                n_other = (hw[0] + hw[1] + hw[2] + hw[3]) - 1
                if n_other > 0:
                    inv = 1.0 / n_other
                    s = (w0.v if hw[0] else 0.0) + (w1.v if hw[1] else 0.0)
                    s += (w2.v if hw[2] else 0.0) + (w3.v if hw[3] else 0.0)
                    if hw[0]:
                        hit = stuck(_STUCK_WHEEL, sw[0], w0.v, ts, (s - w0.v) * inv, thr, True)
                    if hw[1]:
                        hit = stuck(_STUCK_WHEEL, sw[1], w1.v, ts, (s - w1.v) * inv, thr, True) or hit
                    if hw[2]:
                        hit = stuck(_STUCK_WHEEL, sw[2], w2.v, ts, (s - w2.v) * inv, thr, True) or hit
                    if hw[3]:
                        hit = stuck(_STUCK_WHEEL, sw[3], w3.v, ts, (s - w3.v) * inv, thr, True) or hit
            if hit and first < 0:
                first = _STUCK_WHEEL
        thr = p.stuck_engine_reference_rad_s
        if new_engine and thr > 0.0:
            armed = locked_settled and m.engine_running != 0
            if self._stuck(_STUCK_ENGINE, self._st_engine, eng.v, te, mot.v, thr, armed) and first < 0:
                first = _STUCK_ENGINE
        thr = p.stuck_shaft_reference_rad_s
        if self.has_shaft and thr > 0.0:
            if (
                new_motor
                and self._stuck(_STUCK_MOTOR, self._st_motor, mot.v, tm, sh.v, thr, True)
                and first < 0
            ):
                first = _STUCK_MOTOR
            if (
                new_shaft
                and self._stuck(_STUCK_SHAFT, self._st_shaft, sh.v, sh.t, mot.v, thr, True)
                and first < 0
            ):
                first = _STUCK_SHAFT
        thr = p.stuck_engine_torque_reference_rad_s
        if new_engine_torque and thr > 0.0:
            armed = m.engine_running != 0
            hit = self._stuck(_STUCK_ENGINE_TORQUE, self._st_engine_torque, etq.v, tet, eng.v, thr, armed)
            if hit and first < 0:
                first = _STUCK_ENGINE_TORQUE
        thr = p.stuck_motor_torque_reference_rad_s
        if new_motor_torque and thr > 0.0:
            hit = self._stuck(_STUCK_MOTOR_TORQUE, self._st_motor_torque, mtq.v, tmt, mot.v, thr, True)
            if hit and first < 0:
                first = _STUCK_MOTOR_TORQUE

        # ---- the fault and its hold -------------------------------------------------------------
        if first >= 0:
            code = _CODES[first]
            if self.fault == 0:
                self.events += 1
            self.fault = code
            self.last_fault = code
            self._last_violation = t_s
        elif self.fault and not t_s - self._last_violation < p.recovery_s:
            self.fault = 0
        return self.fault

    def _stuck(
        self, i: int, st: _Stuck, value: float, t: float, ref: float, threshold: float, armed: bool
    ) -> bool:
        """One stuck-value detector at a new sample (`value` at time `t`, s); True on a violation.

        A stretch starts at every change of `value`, at a zero and whenever `armed` is false; it is
        stuck once it lasted longer than `stuck_time_s` while `ref` moved by more than `threshold`.
        """
        if value != st.value or value == 0.0 or not armed:
            st.value = value
            st.t0 = t
            st.ref0 = ref
            return False
        if t - st.t0 <= self.params.stuck_time_s:
            return False
        return self._peak(i, abs(ref - st.ref0) / threshold)


def _median3(a: float, b: float, c: float) -> float:
    """The median of three values."""
    if a > b:
        a, b = b, a
    if b > c:
        b = c
    return a if a > b else b


def _unsigned(w: float, reference: float) -> float:
    """Speed `w` (rad/s) as a sensor without a direction would report it next to `reference`
    (rad/s, >= 0): a negative speed reads 0 (a saturated unsigned signal) or -w (a magnitude),
    whichever lies nearer; `w` itself when it is not negative or `reference` is."""
    if w >= 0.0 or reference < 0.0:
        return w
    return -w if abs(reference + w) < reference else 0.0


def _push(tr: _Track, value: float, t: float) -> None:
    """A new sample of `tr`: `value` at time `t` (s)."""
    if tr.primed and t > tr.t:
        tr.v_prev = tr.v
        tr.t_prev = tr.t
    else:  # the first sample, or time went back: no previous sample to compare with
        tr.v_prev = value
        tr.t_prev = t
        tr.primed = True
    tr.v = value
    tr.t = t
