"""Plausibility of the decoded measurement: wrong values in frames that pass every frame check. Pure numerics.

A frame with a valid checksum and counter can still carry a wrong value: a sensor frozen while its
ECU keeps sending, a spike, an offset. `PlausibilityMonitor.check(m, t_s)` runs once per loop
period on the codec's latest `Measurement` and returns 0 when everything is plausible, else the
`TrustFault` code (10-39) that holds. The checks:

- RATE_*: a new sample's change from the previous one beyond what physics allows over the time
  between the two samples (their receive times, not the loop period): `a_max·Δt + step
  tolerance`. Wheels: what the tyres can transmit (μ·g at the wheel radius); engine, motor, input
  shaft: the largest torque that can act on the inertia over that inertia. The frame decoders
  run them on every sample (`rate_limits` gives the limits) and `report` their violations.
- XCHECK_*: redundant signals against each other, at one instant: the four wheel speeds (the
  left-right difference of the front axle against the rear's, where yaw rate and a common slip
  cancel); input shaft against motor (one shaft in a P2); input shaft against the driven wheels
  through the gear ratio and final drive (low-passed: the output shaft twists); engine against
  motor speed while the engine clutch has been reported LOCKED for a while (low-passed: the
  torsional damper twists).
- STUCK_*: a value unchanged bit for bit for longer than `stuck_time_s` while its message keeps
  arriving (new samples) and a physically tied signal moved by more than a threshold over that
  time. A clean zero (a standstill) never counts as stuck.

Decimation: `check` runs the cross-checks and stuck checks on every `every_steps`-th call (a full
call); the calls between add the wheel, engine, motor and input-shaft speeds and the last three's
sample times to sums and expire a held fault. At a full call the sums give each speed's mean over
the calls since the previous full call (the window), which stands for the speed at its samples'
mean time: the low-passed cross-checks take the difference of two means brought to one instant
(the later mean moved back by the time between the two mean times times its signal's slope over
the window), which is the mean of the full-rate residuals over the window, and step their filters
over the time since the previous full call; a stuck value must also equal its window mean (a
change between two full calls ends the stretch). The engine and motor torques are not summed:
their stuck checks see the full calls' samples. docs/plausibility.md derives it and gives the
limits (frames that reach the loop alternately just before and just after its step while the
driveline rings).

A fault holds for `recovery_s` after its last violation; its code is that of the first check, in
`CHECKS` order, that failed in the call or was reported since the previous full call. Times are
arguments (no clock); a call allocates no container. `docs/plausibility.md` derives every default
from the vehicle.

On the ideal sensor tier the *_t_s are NaN: every full call then counts as a new sample of every
quantity at `t_s`, the calls' mean time as the window's.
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
_NONE = len(CHECKS)  # no check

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
        every_steps: `check` runs the cross-checks and stuck checks on every this-many-th call
            (5: every 50 ms at the 10 ms loop period; 1: every call), an integer >= 1 (an
            integral float, as a configuration file gives it, is taken).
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
    every_steps: int = 5

    def __post_init__(self) -> None:
        object.__setattr__(self, "every_steps", _steps(self.every_steps))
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
        je = vehicle.engine_side_inertia_kg_m2
        jm = vehicle.input_side_inertia_kg_m2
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
        every_steps = _steps(values.pop("every_steps", 5))
        return cls(**values, every_steps=every_steps)


def _steps(value: object) -> int:
    """`value` as `every_steps`: an int or an integral float, >= 1; else ValueError naming the field."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 1:
        raise ValueError(f"every_steps: must be an integer >= 1, got {value!r}")
    if isinstance(value, float) and not value.is_integer():
        raise ValueError(f"every_steps: must be an integer >= 1, got {value!r}")
    return int(value)


class _Track:
    """One speed's samples at the latest two full calls: value (rad/s) and sample time (s); before
    the first, time -inf (a slope of 0 from there). Time going back gives a slope of 0 and skips
    the cross-checks of the quantity until the next sample."""

    __slots__ = ("t", "t_prev", "v", "v_prev")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.v = 0.0
        self.v_prev = 0.0
        self.t = -math.inf
        self.t_prev = -math.inf


class _Stuck:
    """A stuck-value detector: the value and the reference when the value last changed (for a
    wheel with three others, the others' values then, whose median the reference is)."""

    __slots__ = ("o0", "o1", "o2", "ref0", "t0", "value")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.value = math.nan  # never equal: the first sample starts a stretch
        self.t0 = 0.0
        self.ref0 = self.o0 = self.o1 = self.o2 = 0.0


#: Relative difference below which a window's mean and its last value count as equal (rounding).
_SAME = 1e-12


class PlausibilityMonitor:
    """The plausibility checks over the measurement stream (see the module docstring).

    Attributes:
        fault: the latest `check` result, or the code `report` set: 0, or the code (int of a
            `TrustFault`) that holds.
        last_fault: the latest nonzero code, kept after recovery (0 before any fault).
        counts: violations found, per check, indexed like `CHECKS` (array('l')); the RATE_*
            entries count the violations the decoders `report`.
        peaks: the largest ratio of each check's statistic to its threshold seen (>= 1 is a
            violation; 0 for a check that is off or never evaluated), indexed like `CHECKS`; the
            RATE_* entries stay 0 (the decoders evaluate those).
        events: fault episodes (transitions from plausible to a fault).
    """

    __slots__ = (
        "_countdown",
        "_driven",
        "_driven_prev",
        "_driven_prev_t",
        "_eng_lock_since",
        "_eng_motor_lp",
        "_engine",
        "_engine_torque_t",
        "_every",
        "_fault_until",
        "_gbx_on",
        "_index_of_code",
        "_inv_every",
        "_inv_n",
        "_k",
        "_last_call",
        "_motor",
        "_motor_torque_t",
        "_ratios",
        "_reported",
        "_shaft",
        "_shaft_motor_lp",
        "_shaft_wheels_lp",
        "_st_engine",
        "_st_engine_torque",
        "_st_motor",
        "_st_motor_torque",
        "_st_shaft",
        "_st_wheels",
        "_sum_engine",
        "_sum_fl",
        "_sum_fr",
        "_sum_motor",
        "_sum_motor_unsigned",
        "_sum_rl",
        "_sum_rr",
        "_sum_shaft",
        "_sum_t_engine",
        "_sum_t_motor",
        "_sum_t_shaft",
        "_supplied",
        "_twist_tolerance",
        "_wheel_t",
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
        self._supplied = frozenset(have)
        self.has_wheel = tuple(f"wheel_speed_{w}_rad_s" in have for w in _WHEELS)
        self.has_four_wheels = all(self.has_wheel)
        self.has_shaft = "input_shaft_speed_rad_s" in have
        self.has_engine_torque = "engine_torque_nominal_nm" in have
        self._driven = tuple(w in vehicle.driven_wheels for w in _WHEELS)
        self.inv_driven = 1.0 / len(vehicle.driven_wheels)
        self.i_f = vehicle.final_drive_ratio
        self._ratios = (0.0, *vehicle.gear_ratios)
        self._twist_tolerance = tuple(self.params.shaft_wheels_twist_rad_s * i * i for i in self._ratios)
        p = self.params
        #: the thresholds, in the order `_check_all` unpacks them
        self._k = (
            p.wheel_mismatch_tolerance_rad_s,
            p.wheel_radius_spread_fraction,
            p.wheel_cornering_peak_rad_s,
            p.wheel_cornering_peak_speed_rad_s,
            p.shaft_motor_tolerance_rad_s,
            p.shaft_motor_filter_s,
            p.shaft_wheels_tolerance_rad_s,
            p.shaft_wheels_fraction,
            p.shaft_wheels_filter_s,
            p.engine_motor_tolerance_rad_s,
            p.engine_motor_filter_s,
            p.engine_motor_settle_s,
            p.stuck_time_s,
            p.stuck_wheel_reference_rad_s,
            p.stuck_engine_reference_rad_s,
            p.stuck_shaft_reference_rad_s,
            p.stuck_engine_torque_reference_rad_s,
            p.stuck_motor_torque_reference_rad_s,
            p.recovery_s,
        )
        self._every = p.every_steps
        self._inv_every = 1.0 / self._every
        self._index_of_code = {code: i for i, code in enumerate(_CODES)}
        self._st_wheels = (_Stuck(), _Stuck(), _Stuck(), _Stuck())
        self._engine = _Track()
        self._motor = _Track()
        self._shaft = _Track()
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
        adapt), so that no check compares across the gap. The next call is a full one."""
        for tr in (self._engine, self._motor, self._shaft):
            tr.reset()
        for st in (*self._st_wheels, self._st_engine, self._st_motor, self._st_shaft):
            st.reset()
        self._st_engine_torque.reset()
        self._st_motor_torque.reset()
        self._wheel_t = self._engine_torque_t = self._motor_torque_t = -math.inf
        self._driven_prev = 0.0
        self._driven_prev_t = -math.inf
        self.fault = 0
        self._fault_until = -math.inf
        self._reported = _NONE
        self._last_call = math.nan
        self._countdown = 0
        self._inv_n = 1.0
        self._sum_shaft = self._sum_t_shaft = 0.0
        self._sum_motor = self._sum_t_motor = self._sum_motor_unsigned = 0.0
        self._sum_engine = self._sum_t_engine = 0.0
        self._sum_fl = self._sum_fr = self._sum_rl = self._sum_rr = 0.0
        self._eng_lock_since = math.nan
        self._eng_motor_lp = 0.0
        self._gbx_on = False
        self._shaft_wheels_lp = 0.0
        self._shaft_motor_lp = 0.0

    def rate_limits(self) -> dict[str, tuple[float, float, int]]:
        """The rate checks, for the frame decoders, which run them on every sample: `Measurement`
        quantity -> (largest rate of change, SI per s; step tolerance, SI; `TrustFault` code as
        int), for each supplied quantity whose check is on. A sample whose change from the
        previous one exceeds rate·Δt + tolerance (Δt the time between the two samples, s) is a
        violation, to `report` (allocates; for start-up)."""
        p = self.params
        limits: dict[str, tuple[float, float, int]] = {}
        a = p.wheel_accel_max_rad_s2
        if a > 0.0:
            for w, has in zip(_WHEELS, self.has_wheel, strict=True):
                if has:
                    limits[f"wheel_speed_{w}_rad_s"] = (a, p.wheel_step_tolerance_rad_s, _CODES[_RATE_WHEEL])
        tol = p.speed_step_tolerance_rad_s
        for quantity, a, i in (
            ("engine_speed_rad_s", p.engine_accel_max_rad_s2, _RATE_ENGINE),
            ("motor_speed_rad_s", p.motor_accel_max_rad_s2, _RATE_MOTOR),
            ("input_shaft_speed_rad_s", p.motor_accel_max_rad_s2, _RATE_SHAFT),
        ):
            if a > 0.0 and quantity in self._supplied:
                limits[quantity] = (a, tol, _CODES[i])
        return limits

    def report(self, code: int, t_s: float) -> None:
        """A violation of check `code` (a `TrustFault` of `CHECKS`) found outside `check`, by a
        frame decoder, at receive time `t_s` (s): counted, the fault set and held for `recovery_s`
        from `t_s`, a new episode when none held. Allocation-free; ValueError for another code."""
        i = self._index_of_code.get(code, -1)
        if i < 0:
            raise ValueError(f"report: {code!r} is not the code of a plausibility check")
        self.counts[i] += 1
        if i < self._reported:
            self._reported = i
        if self.fault == 0 or not t_s < self._fault_until:
            self.events += 1
        code = _CODES[i]
        self.fault = code
        self.last_fault = code
        until = t_s + self.params.recovery_s
        if until > self._fault_until:
            self._fault_until = until

    def counts_by_name(self) -> dict[str, int]:
        """The violation counts by check name (for reports; allocates)."""
        return {c.name: self.counts[i] for i, c in enumerate(CHECKS)}

    def peaks_by_name(self) -> dict[str, float]:
        """The peak statistic-to-threshold ratios by check name (for reports; allocates)."""
        return {c.name: self.peaks[i] for i, c in enumerate(CHECKS)}

    # -- the checks -----------------------------------------------------------------------------

    def check(self, m: Measurement, t_s: float) -> int:
        """Once per loop period, `m` the latest measurement at loop time `t_s` (s): 0 when plausible,
        else the `TrustFault` code that holds. Every `every_steps`-th call (the first after
        construction or `restart` included) runs the checks; the others add the speeds and the
        engine, motor and input-shaft sample times to the window's sums and expire a held fault."""
        n = self._countdown
        if n:
            self._countdown = n - 1
            self._sum_shaft += m.input_shaft_speed_rad_s
            self._sum_t_shaft += m.input_shaft_speed_t_s
            w = m.motor_speed_rad_s
            self._sum_motor += w
            self._sum_t_motor += m.motor_speed_t_s
            if w < 0.0:  # as the input shaft's sensor, which has no direction, would read it
                self._sum_motor_unsigned += _unsigned(w, m.input_shaft_speed_rad_s) - w
            self._sum_engine += m.engine_speed_rad_s
            self._sum_t_engine += m.engine_speed_t_s
            self._sum_fl += m.wheel_speed_fl_rad_s
            self._sum_fr += m.wheel_speed_fr_rad_s
            self._sum_rl += m.wheel_speed_rl_rad_s
            self._sum_rr += m.wheel_speed_rr_rad_s
            if self.fault and not t_s < self._fault_until:
                self.fault = 0
            return self.fault
        self._countdown = self._every - 1
        return self._check_all(m, t_s)

    def _check_all(self, m: Measurement, t_s: float) -> int:
        """A full call of `check`: every check, on the samples and sums since the previous one."""
        (
            wheel_tol,
            spread,
            corner_peak,
            corner_speed,
            shaft_motor_tol,
            shaft_motor_tau,
            shaft_wheels_tol,
            shaft_wheels_frac,
            shaft_wheels_tau,
            engine_motor_tol,
            engine_motor_tau,
            engine_motor_settle,
            stuck_time,
            stuck_wheel,
            stuck_engine,
            stuck_shaft,
            stuck_engine_torque,
            stuck_motor_torque,
            recovery,
        ) = self._k
        peaks = self.peaks
        counts = self.counts
        first = -1
        dt = t_s - self._last_call  # since the previous full call, s
        if not dt > 0.0:  # the first call, or the loop's time went back: no filter step
            dt = 0.0
        self._last_call = t_s
        # the window: the calls since the previous full call, this one included; a speed's mean
        # over it stands for the speed at its samples' mean time (s; a NaN time: the calls' mean)
        inv_n = self._inv_n
        self._inv_n = self._inv_every
        lag = 0.5 * (1.0 - inv_n) * dt  # the calls' mean time lies this far before t_s
        h = dt * inv_n  # the calls' mean period, s: a filter's gain per window is N times its gain
        # per call at the full rate, dt / (tau + h) (1 at most)
        x = m.input_shaft_speed_rad_s
        tx = m.input_shaft_speed_t_s
        shaft_mean = (self._sum_shaft + x) * inv_n
        t_shaft = (self._sum_t_shaft + tx) * inv_n
        w = m.motor_speed_rad_s
        tw = m.motor_speed_t_s
        if w < 0.0:
            self._sum_motor_unsigned += _unsigned(w, x) - w
        motor_mean = (self._sum_motor + w) * inv_n
        motor_unsigned_mean = motor_mean + self._sum_motor_unsigned * inv_n
        t_motor = (self._sum_t_motor + tw) * inv_n
        e = m.engine_speed_rad_s
        te = m.engine_speed_t_s
        engine_mean = (self._sum_engine + e) * inv_n
        t_engine = (self._sum_t_engine + te) * inv_n
        a0 = m.wheel_speed_fl_rad_s
        a1 = m.wheel_speed_fr_rad_s
        a2 = m.wheel_speed_rl_rad_s
        a3 = m.wheel_speed_rr_rad_s
        mean0 = (self._sum_fl + a0) * inv_n
        mean1 = (self._sum_fr + a1) * inv_n
        mean2 = (self._sum_rl + a2) * inv_n
        mean3 = (self._sum_rr + a3) * inv_n
        self._sum_shaft = self._sum_t_shaft = 0.0
        self._sum_motor = self._sum_t_motor = self._sum_motor_unsigned = 0.0
        self._sum_engine = self._sum_t_engine = 0.0
        self._sum_fl = self._sum_fr = self._sum_rl = self._sum_rr = 0.0
        skip_first = self._every > 1  # a window that began before a condition is not filtered

        # ---- new samples since the previous full call (a NaN time: a new sample at t_s) ---------
        if te != te:
            te = t_s
            t_engine = t_s - lag
        eng = self._engine
        new_engine = te != eng.t
        if new_engine:
            eng.v_prev = eng.v
            eng.t_prev = eng.t
            eng.v = e
            eng.t = te
        if tw != tw:
            tw = t_s
            t_motor = t_s - lag
        mot = self._motor
        new_motor = tw != mot.t
        if new_motor:
            mot.v_prev = mot.v
            mot.t_prev = mot.t
            mot.v = w
            mot.t = tw
        sh = self._shaft
        new_shaft = False
        has_shaft = self.has_shaft
        if has_shaft:
            if tx != tx:
                tx = t_s
                t_shaft = t_s - lag
            new_shaft = tx != sh.t
            if new_shaft:
                sh.v_prev = sh.v
                sh.t_prev = sh.t
                sh.v = x
                sh.t = tx
        ts = m.wheel_speed_t_s
        if ts != ts:
            ts = t_s
        new_wheels = ts != self._wheel_t
        self._wheel_t = ts

        # ---- cross-checks -----------------------------------------------------------------------
        if wheel_tol > 0.0 and self.has_four_wheels:
            mean = 0.25 * (a0 + a1 + a2 + a3)
            if mean < 0.0:
                mean = -mean
            tol = wheel_tol + spread * mean
            if corner_peak > 0.0:
                r = mean / corner_speed
                if r <= 1.0:
                    tol += corner_peak * r
                else:
                    r2 = r * r
                    tol += corner_peak / (r2 * r2 * r)
            ratio = (a0 - a1) - (a2 - a3)
            ratio = (ratio if ratio >= 0.0 else -ratio) / tol
            if ratio > peaks[_X_WHEELS]:
                peaks[_X_WHEELS] = ratio
            if ratio > 1.0:
                counts[_X_WHEELS] += 1
                first = _X_WHEELS
        # two speeds' means from different ECUs at one instant, the earlier mean time: the later
        # one brought back by the difference times its signal's slope over the window
        if shaft_motor_tol > 0.0 and has_shaft:
            phase = t_shaft - t_motor
            t_ref = t_motor if phase > 0.0 else t_shaft
            if t_ref >= sh.t_prev and t_ref >= mot.t_prev:
                if phase > 0.0:
                    slope = sh.t - sh.t_prev
                    slope = (sh.v - sh.v_prev) / slope if slope > 0.0 else 0.0
                elif mot.v < 0.0 or mot.v_prev < 0.0:  # as the input shaft's sensor reads it
                    slope = mot.t - mot.t_prev
                    if slope > 0.0:
                        slope = (_unsigned(mot.v, sh.v) - _unsigned(mot.v_prev, sh.v_prev)) / slope
                else:
                    slope = mot.t - mot.t_prev
                    slope = (mot.v - mot.v_prev) / slope if slope > 0.0 else 0.0
                lp = self._shaft_motor_lp
                g = dt / (shaft_motor_tau + h)
                lp += (shaft_mean - motor_unsigned_mean - phase * slope - lp) * (g if g < 1.0 else 1.0)
                self._shaft_motor_lp = lp
                ratio = (lp if lp >= 0.0 else -lp) / shaft_motor_tol
                if ratio > peaks[_X_SHAFT_MOTOR]:
                    peaks[_X_SHAFT_MOTOR] = ratio
                if ratio > 1.0:
                    counts[_X_SHAFT_MOTOR] += 1
                    if first < 0:
                        first = _X_SHAFT_MOTOR
        # input shaft (or the motor, the same shaft) against the driven wheels' mean, which does
        # not ring: at its samples' mean time (one sample per call), brought back by its slope
        # between the previous window and this one
        d0, d1, d2, d3 = self._driven
        ww = (mean0 if d0 else 0.0) + (mean1 if d1 else 0.0) + (mean2 if d2 else 0.0) + (mean3 if d3 else 0.0)
        ww *= self.inv_driven
        t_w = ts - lag
        ww_prev = self._driven_prev
        tw_prev = self._driven_prev_t
        if new_wheels:
            self._driven_prev = ww
            self._driven_prev_t = t_w
        gear = m.gear
        ratio = self._ratios[gear] if 0 < gear < len(self._ratios) else 0.0
        if (
            ratio > 0.0
            and m.gearbox_clutch_engaged != 0
            and m.shift_in_progress == 0
            and shaft_wheels_tol > 0.0
        ):
            if has_shaft:
                src = sh
                w_src = shaft_mean
                t_src = t_shaft
            else:
                src = mot
                w_src = motor_mean
                t_src = t_motor
            t_ref = t_w if t_w < t_src else t_src
            if t_ref >= src.t_prev and t_ref >= tw_prev:
                if t_ref < t_src:
                    slope = src.t - src.t_prev
                    if slope > 0.0:
                        w_src -= (t_src - t_ref) * (src.v - src.v_prev) / slope
                elif t_ref < t_w and t_w > tw_prev:
                    ww -= (t_w - t_ref) * (ww - ww_prev) / (t_w - tw_prev)
                w_out = ratio * self.i_f * ww
                w_in = w_src if w_src >= 0.0 else _unsigned(w_src, w_out)
                lp = self._shaft_wheels_lp
                g = dt / (shaft_wheels_tau + h)
                if g > 1.0:
                    g = 1.0
                if self._gbx_on:
                    lp += (w_in - w_out - lp) * g
                else:  # the condition starts
                    self._gbx_on = True
                    lp = 0.0 if skip_first else (w_in - w_out) * g
                self._shaft_wheels_lp = lp
                tol = shaft_wheels_tol + shaft_wheels_frac * (w_in if w_in >= 0.0 else -w_in)
                ratio = (lp if lp >= 0.0 else -lp) / (tol + self._twist_tolerance[gear])
                if ratio > peaks[_X_SHAFT_WHEELS]:
                    peaks[_X_SHAFT_WHEELS] = ratio
                if ratio > 1.0:
                    counts[_X_SHAFT_WHEELS] += 1
                    if first < 0:
                        first = _X_SHAFT_WHEELS
        else:
            self._gbx_on = False
        # engine against motor, the engine clutch reported locked and settled
        locked_settled = False
        if m.engine_clutch_state == CLUTCH_LOCKED:
            started = self._eng_lock_since != self._eng_lock_since  # NaN: the lock report starts
            if started:
                self._eng_lock_since = t_s
                self._eng_motor_lp = 0.0
            phase = t_engine - t_motor
            t_ref = t_motor if phase > 0.0 else t_engine
            if t_ref >= eng.t_prev and t_ref >= mot.t_prev:
                lp = self._eng_motor_lp
                if not (started and skip_first):
                    tr = eng if phase > 0.0 else mot
                    slope = tr.t - tr.t_prev
                    slope = (tr.v - tr.v_prev) / slope if slope > 0.0 else 0.0
                    g = dt / (engine_motor_tau + h)
                    lp += (engine_mean - motor_mean - phase * slope - lp) * (g if g < 1.0 else 1.0)
                    self._eng_motor_lp = lp
                locked_settled = t_s - self._eng_lock_since >= engine_motor_settle
                if locked_settled and engine_motor_tol > 0.0:
                    ratio = (lp if lp >= 0.0 else -lp) / engine_motor_tol
                    if ratio > peaks[_X_ENGINE_MOTOR]:
                        peaks[_X_ENGINE_MOTOR] = ratio
                    if ratio > 1.0:
                        counts[_X_ENGINE_MOTOR] += 1
                        if first < 0:
                            first = _X_ENGINE_MOTOR
        else:
            self._eng_lock_since = math.nan

        # ---- stuck values: unchanged at this full call and throughout the window ----------------
        # (a stretch restarts at every change, at a zero and while not armed; `_stuck` the rest)
        if new_wheels and stuck_wheel > 0.0:
            sw0, sw1, sw2, sw3 = self._st_wheels
            hit = False
            if self.has_four_wheels:  # the reference: the median of the other three
                hit = self._stuck_wheel(sw0, a0, mean0, a1, a2, a3, ts, stuck_time, stuck_wheel)
                hit = self._stuck_wheel(sw1, a1, mean1, a0, a2, a3, ts, stuck_time, stuck_wheel) or hit
                hit = self._stuck_wheel(sw2, a2, mean2, a0, a1, a3, ts, stuck_time, stuck_wheel) or hit
                hit = self._stuck_wheel(sw3, a3, mean3, a0, a1, a2, ts, stuck_time, stuck_wheel) or hit
            else:  # the reference: the mean of the other wheels there are
                h0, h1, h2, h3 = self.has_wheel
                n_other = (h0 + h1 + h2 + h3) - 1
                if n_other > 0:
                    inv = 1.0 / n_other
                    s = (a0 if h0 else 0.0) + (a1 if h1 else 0.0) + (a2 if h2 else 0.0) + (a3 if h3 else 0.0)
                    wheel = self._wheel_stuck
                    if h0:
                        hit = wheel(sw0, a0, mean0, ts, (s - a0) * inv)
                    if h1:
                        hit = wheel(sw1, a1, mean1, ts, (s - a1) * inv) or hit
                    if h2:
                        hit = wheel(sw2, a2, mean2, ts, (s - a2) * inv) or hit
                    if h3:
                        hit = wheel(sw3, a3, mean3, ts, (s - a3) * inv) or hit
            if hit and first < 0:
                first = _STUCK_WHEEL
        if new_engine and stuck_engine > 0.0:
            st = self._st_engine
            if (
                e != st.value
                or e == 0.0
                or abs(engine_mean - e) > _SAME * abs(e)
                or not locked_settled
                or m.engine_running == 0
            ):
                st.value = e
                st.t0 = te
                st.ref0 = w
            elif te - st.t0 > stuck_time and self._stuck(_STUCK_ENGINE, st, w, stuck_engine) and first < 0:
                first = _STUCK_ENGINE
        if has_shaft and stuck_shaft > 0.0:
            if new_motor:
                st = self._st_motor
                if w != st.value or w == 0.0 or abs(motor_mean - w) > _SAME * abs(w):
                    st.value = w
                    st.t0 = tw
                    st.ref0 = x
                elif tw - st.t0 > stuck_time and self._stuck(_STUCK_MOTOR, st, x, stuck_shaft) and first < 0:
                    first = _STUCK_MOTOR
            if new_shaft:
                st = self._st_shaft
                if x != st.value or x == 0.0 or abs(shaft_mean - x) > _SAME * abs(x):
                    st.value = x
                    st.t0 = tx
                    st.ref0 = w
                elif tx - st.t0 > stuck_time and self._stuck(_STUCK_SHAFT, st, w, stuck_shaft) and first < 0:
                    first = _STUCK_SHAFT
        # the torques are not summed: unchanged at the full calls
        t = m.engine_torque_t_s
        if t != t:
            t = t_s
        if t != self._engine_torque_t:
            self._engine_torque_t = t
            if stuck_engine_torque > 0.0 and self.has_engine_torque:
                st = self._st_engine_torque
                v = m.engine_torque_nominal_nm
                if v != st.value or v == 0.0 or m.engine_running == 0:
                    st.value = v
                    st.t0 = t
                    st.ref0 = e
                elif (
                    t - st.t0 > stuck_time
                    and self._stuck(_STUCK_ENGINE_TORQUE, st, e, stuck_engine_torque)
                    and first < 0
                ):
                    first = _STUCK_ENGINE_TORQUE
        t = m.motor_torque_t_s
        if t != t:
            t = t_s
        if t != self._motor_torque_t:
            self._motor_torque_t = t
            if stuck_motor_torque > 0.0:
                st = self._st_motor_torque
                v = m.motor_torque_nm
                if v != st.value or v == 0.0:
                    st.value = v
                    st.t0 = t
                    st.ref0 = w
                elif (
                    t - st.t0 > stuck_time
                    and self._stuck(_STUCK_MOTOR_TORQUE, st, w, stuck_motor_torque)
                    and first < 0
                ):
                    first = _STUCK_MOTOR_TORQUE

        # ---- the fault and its hold: the code of the first check, in `CHECKS` order, that failed
        # in this call or was reported since the previous full call
        reported = self._reported
        self._reported = _NONE
        if first >= 0:
            code = _CODES[reported if reported < first else first]
            if self.fault == 0 or not t_s < self._fault_until:
                self.events += 1
            self.fault = code
            self.last_fault = code
            until = t_s + recovery
            if until > self._fault_until:
                self._fault_until = until
        elif self.fault and not t_s < self._fault_until:
            self.fault = 0
        return self.fault

    def _wheel_stuck(self, st: _Stuck, value: float, mean: float, t: float, ref: float) -> bool:
        """STUCK_WHEEL_SPEED of one wheel without all four (`value` and the window's `mean`, rad/s,
        at sample time `t`, s; `ref` the mean of the other wheels, rad/s); True on a violation."""
        if value != st.value or value == 0.0 or abs(mean - value) > _SAME * abs(value):
            st.value = value
            st.t0 = t
            st.ref0 = ref
            return False
        p = self.params
        return t - st.t0 > p.stuck_time_s and self._stuck(
            _STUCK_WHEEL, st, ref, p.stuck_wheel_reference_rad_s
        )

    def _stuck_wheel(
        self,
        sw: _Stuck,
        a: float,
        mean: float,
        o0: float,
        o1: float,
        o2: float,
        ts: float,
        stuck_time: float,
        threshold: float,
    ) -> bool:
        """The stuck check of one wheel of four, whose speed is `a` (its window mean `mean`) and
        the others' `o0`-`o2`, rad/s, at `ts`, s: the reference is the median of the other three.
        A new stretch starts when the value changed, is a clean zero or differs from its mean."""
        if a != sw.value or a == 0.0 or abs(mean - a) > _SAME * abs(a):
            sw.value = a
            sw.t0 = ts
            sw.o0 = o0
            sw.o1 = o1
            sw.o2 = o2
            return False
        if ts - sw.t0 > stuck_time:
            sw.ref0 = _median3(sw.o0, sw.o1, sw.o2)
            return self._stuck(_STUCK_WHEEL, sw, _median3(o0, o1, o2), threshold)
        return False

    def _stuck(self, i: int, st: _Stuck, ref: float, threshold: float) -> bool:
        """Check `i` on a stretch that lasted longer than `stuck_time_s` (`st`): stuck when its
        reference, now `ref`, moved by more than `threshold`; True on a violation (counted)."""
        ratio = abs(ref - st.ref0) / threshold
        if ratio > self.peaks[i]:
            self.peaks[i] = ratio
        if ratio > 1.0:
            self.counts[i] += 1
            return True
        return False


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
