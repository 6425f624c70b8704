"""firmware_py.plausibility: no fault on clean runs, each check finds the fault made for it.

The faults are made the way a faulty sensor makes them: the simulator's frames (paper scenario,
production tier, seed 1 of the tuning set) decoded, one signal altered, re-encoded with the
message's own counter and a valid checksum, and played through the codec and the loop with the
monitor after every step. Each detection test asserts the code of the check made for the fault
(the first code reported) and its count, so it fails when that check is removed.
"""

from __future__ import annotations

import gc
import math
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import pytest

from firmware_py.config import default_config_path, load_config
from firmware_py.loop import CompensatorLoop, NullSink, replay_frames
from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_OPEN, QUANTITY_UNITS, Measurement
from firmware_py.plausibility import CHECKS, PlausibilityMonitor, PlausibilityParams
from firmware_py.states import TrustFault
from firmware_py.vehicle import VehicleParams
from firmware_py.wiring import build_compensator
from tests.isolated import in_own_process
from torquecomp_tools.bench.cases import Case, simulate
from vcan_sim.candump import DEFAULT_EPOCH_S
from vcan_sim.frames import build_packers, load_database

EPOCH = float(DEFAULT_EPOCH_S)
VEHICLE = VehicleParams()
KMH = 1.0 / 3.6 / VEHICLE.wheel_radius_m  # rad/s of wheel speed per km/h
RPM = math.pi / 30.0  # rad/s per rpm
DURATION_S = 15.0
FAULT_S = 8.0  # the faults start at 50 km/h, inside the first locked period (3.2-15.5 s)
LOCKED_S = FAULT_S

Frame = tuple[float, int, bytes]


def index(code: TrustFault) -> int:
    return CHECKS.index(code)


# ---- the harness: frames -> codec -> loop -> monitor ------------------------------------------


class MonitoredLoop(CompensatorLoop):
    """The compensator loop with the plausibility monitor after each step, as the lead wires it."""

    monitor: PlausibilityMonitor
    trace: list[tuple[float, int]]

    def step(self, t_s: float) -> None:
        super().step(t_s)
        self.trace.append((t_s - EPOCH, self.monitor.check(self.codec.measurement, t_s)))


@dataclass
class Result:
    monitor: PlausibilityMonitor
    trace: list[tuple[float, int]]
    rejected: int

    def first(self, after_s: float = 0.0) -> tuple[float, int]:
        """(time, code) of the first nonzero code at or after `after_s` (s from the start)."""
        return next(((t, c) for t, c in self.trace if t >= after_s and c), (math.inf, 0))

    def count(self, code: TrustFault) -> int:
        return self.monitor.counts[index(code)]


def play(frames: list[Frame], params: PlausibilityParams | None = None) -> Result:
    config = load_config(default_config_path())
    comp = build_compensator(config, NullSink(), loop_class=MonitoredLoop)
    loop = comp.loop
    assert isinstance(loop, MonitoredLoop)
    supplied = {f.quantity for rx in comp.codec.rx.values() for f in rx.fields}
    loop.monitor = PlausibilityMonitor(config.vehicle, params, supplied=supplied)
    loop.trace = []
    replay_frames(loop, frames)
    return Result(loop.monitor, loop.trace, comp.codec.rejected_total())


@pytest.fixture(scope="module")
def clean() -> list[Frame]:
    """15 s of the paper scenario's frames (C 0.77), seed 1: the engine starts, locks at 3.2 s."""
    return simulate(Case("paper", 0.77, 1.0, 1, duration_s=DURATION_S)).frames


def alter(
    frames: list[Frame],
    message: str,
    signal: str,
    fn: Callable[[float, float, dict[str, Any]], float],
    start_s: float,
    end_s: float = math.inf,
) -> list[Frame]:
    """`frames` with `signal` (DBC units) of `message` replaced by fn(t, value, state) from `start_s`
    to `end_s` (s from the start), re-encoded with the frame's own counter and a valid checksum."""
    db = load_database()
    msg = db.get_message_by_name(message)
    packer = build_packers(db)[message]
    state: dict[str, Any] = {}
    out = []
    for t, can_id, data in frames:
        if can_id == msg.frame_id and start_s <= t - EPOCH < end_s:
            values = msg.decode(data, decode_choices=False)
            values[signal] = fn(t - EPOCH, values[signal], state)
            data = bytes(packer.pack([values[n] for n in packer.signal_names], values["AliveCounter"]))
        out.append((t, can_id, data))
    return out


def frozen(t: float, value: float, state: dict[str, Any]) -> float:
    return float(state.setdefault("value", value))


def offset(delta: float) -> Callable[[float, float, dict[str, Any]], float]:
    return lambda t, value, state: value + delta


def spikes_every(period_s: float, delta: float) -> Callable[[float, float, dict[str, Any]], float]:
    """`delta` added to one frame every `period_s`: the first frame at or after each multiple."""

    def fn(t: float, value: float, state: dict[str, Any]) -> float:
        k = math.floor(t / period_s)
        if state.get("k") != k:
            state["k"] = k
            state.setdefault("times", []).append(t)
            return value + delta
        return value

    return fn


# ---- no false positives -------------------------------------------------------------------------


def test_clean_production_run_is_plausible(clean: list[Frame]) -> None:
    r = play(clean)
    assert r.monitor.events == 0, r.monitor.counts_by_name()
    assert sum(r.monitor.counts) == 0
    assert all(c == 0 for _, c in r.trace)
    # every check except the one that is off by default was evaluated and left room
    peaks = r.monitor.peaks_by_name()
    for name in ("RATE_WHEEL_SPEED", "RATE_ENGINE_SPEED", "XCHECK_WHEELS", "XCHECK_SHAFT_MOTOR",
                 "XCHECK_SHAFT_WHEELS", "XCHECK_ENGINE_MOTOR"):  # fmt: skip
        assert 0.0 < peaks[name] < 1.0, (name, peaks[name])


def test_clean_ideal_run_is_plausible() -> None:
    """The ideal tier: no noise, no quantisation, no sample times (NaN): nothing is stuck either."""
    from vcan_sim.ideal import fill_measurement
    from vcan_sim.profiles import CProfile
    from vcan_sim.scenarios import ScenarioConfig, build_simulation

    sim = build_simulation(ScenarioConfig("paper", DURATION_S, CProfile(0.77, 0.77, DURATION_S)))
    m = Measurement()
    mon = PlausibilityMonitor(VEHICLE)
    codes = 0
    while sim.t_s < DURATION_S - 1e-9:
        sim.advance(10)
        fill_measurement(sim, m)
        codes |= mon.check(m, sim.t_s)
    assert codes == 0 and mon.events == 0, mon.counts_by_name()
    assert mon.peaks[index(TrustFault.XCHECK_ENGINE_MOTOR)] > 0.0  # the locked periods were checked


# ---- detection, one test per check ---------------------------------------------------------------


def test_frozen_driven_wheel_is_stuck(clean: list[Frame]) -> None:
    r = play(alter(clean, "ABS_1", "WhlSpdFL", frozen, FAULT_S))
    assert r.rejected == 0  # every altered frame passed the codec's checks
    t, code = r.first()
    # found once the others moved 0.1 rad/s (0.12 km/h) away from it: the speed is held near 50 km/h
    assert code == TrustFault.STUCK_WHEEL_SPEED and FAULT_S + 0.5 < t < FAULT_S + 3.0
    assert r.count(TrustFault.STUCK_WHEEL_SPEED) > 10
    assert r.trace[-1][1] != 0  # still frozen at the end: the fault holds


def test_wheel_step_is_a_rate_fault_then_a_wheel_mismatch(clean: list[Frame]) -> None:
    r = play(alter(clean, "ABS_1", "WhlSpdFL", offset(2.0), FAULT_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.RATE_WHEEL_SPEED and FAULT_S <= t < FAULT_S + 0.03
    assert r.count(TrustFault.RATE_WHEEL_SPEED) == 1  # the step itself
    # the offset stays: the four wheels disagree on every later sample, the fault never clears
    assert r.count(TrustFault.XCHECK_WHEELS) > 0.9 * (DURATION_S - FAULT_S) * 100
    assert all(c for tt, c in r.trace if tt >= t)
    assert r.monitor.events == 1


def test_wheel_mismatch_without_a_step() -> None:
    """A +2 km/h offset that grows slowly (no rate fault) on one wheel at 50 km/h."""
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    w = 50.0 * KMH
    first = None
    for k in range(400):
        t = k * 0.01
        m.wheel_speed_fl_rad_s = w + min(t / 2.0, 1.0) * 2.0 * KMH
        m.wheel_speed_fr_rad_s = m.wheel_speed_rl_rad_s = m.wheel_speed_rr_rad_s = w
        code = mon.check(m, t)
        if code and first is None:
            first = (t, code)
    assert first is not None and first[1] == TrustFault.XCHECK_WHEELS
    assert 1.0 < first[0] < 2.0  # at about 1.3 km/h of offset at 50 km/h
    assert mon.counts[index(TrustFault.RATE_WHEEL_SPEED)] == 0
    # the three good wheels, bit for bit constant, are not stuck: the drifting one is no reference
    assert mon.counts[index(TrustFault.STUCK_WHEEL_SPEED)] == 0
    assert mon.last_fault == TrustFault.XCHECK_WHEELS


def test_one_frame_wheel_spikes_are_caught_and_hold_the_fault(clean: list[Frame]) -> None:
    fn = spikes_every(1.0, 3.0)
    r = play(alter(clean, "ABS_1", "WhlSpdFL", fn, FAULT_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.RATE_WHEEL_SPEED and FAULT_S <= t < FAULT_S + 0.03
    spikes = round(DURATION_S - FAULT_S)  # one per second
    assert r.count(TrustFault.RATE_WHEEL_SPEED) == 2 * spikes  # up and back down
    # a spike each second and a 1 s hold: one episode, held from the first spike on
    assert r.monitor.events == 1
    assert all(c for tt, c in r.trace if t <= tt)


def test_engine_speed_spike_is_a_rate_fault(clean: list[Frame]) -> None:
    r = play(alter(clean, "ENG_1", "EngSpeed", spikes_every(5.0, 1000.0), LOCKED_S, LOCKED_S + 1.0))
    t, code = r.first()
    assert code == TrustFault.RATE_ENGINE_SPEED and LOCKED_S <= t < LOCKED_S + 0.03
    assert r.count(TrustFault.RATE_ENGINE_SPEED) == 2
    assert r.monitor.events == 1
    assert r.first(t + 1.1) == (math.inf, 0)  # recovered after recovery_s


def test_motor_and_shaft_speed_spikes_are_rate_faults() -> None:
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    for quantity, code in (
        ("motor_speed_rad_s", TrustFault.RATE_MOTOR_SPEED),
        ("input_shaft_speed_rad_s", TrustFault.RATE_INPUT_SHAFT_SPEED),
    ):
        mon.reset()
        codes = []
        for k in range(100):
            t = k * 0.01
            m.motor_speed_rad_s = m.input_shaft_speed_rad_s = 250.0
            if k == 50:
                setattr(m, quantity, 250.0 + 4000.0 * RPM)
            codes.append(mon.check(m, t))
        assert codes[:50] == [0] * 50 and codes[50] == code  # then the shaft-motor check holds it
        assert mon.counts[index(code)] == 2


def test_shaft_disagreeing_with_motor(clean: list[Frame]) -> None:
    r = play(alter(clean, "TCU_1", "InputShaftSpeed", offset(60.0), FAULT_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.XCHECK_SHAFT_MOTOR and FAULT_S < t < FAULT_S + 0.3
    assert r.count(TrustFault.XCHECK_SHAFT_MOTOR) > 0.9 * (DURATION_S - FAULT_S) * 100


def test_wrong_gear_is_a_shaft_wheels_mismatch(clean: list[Frame]) -> None:
    r = play(alter(clean, "TCU_1", "GearCurrent", lambda t, v, s: 4.0, FAULT_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.XCHECK_SHAFT_WHEELS and FAULT_S < t < FAULT_S + 0.3
    assert r.count(TrustFault.XCHECK_SHAFT_WHEELS) > 0.9 * (DURATION_S - FAULT_S) * 100


def test_engine_off_the_motor_while_locked(clean: list[Frame]) -> None:
    r = play(alter(clean, "ENG_1", "EngSpeed", offset(100.0), LOCKED_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.XCHECK_ENGINE_MOTOR and LOCKED_S < t < LOCKED_S + 0.3
    assert r.count(TrustFault.XCHECK_ENGINE_MOTOR) > 100
    assert r.count(TrustFault.RATE_ENGINE_SPEED) == 0


@pytest.mark.parametrize(
    ("message", "signal", "start_s", "code"),
    [
        ("MOT_1", "MotSpeed", FAULT_S, TrustFault.STUCK_MOTOR_SPEED),
        ("TCU_1", "InputShaftSpeed", FAULT_S, TrustFault.STUCK_INPUT_SHAFT_SPEED),
        ("ENG_1", "EngSpeed", LOCKED_S, TrustFault.STUCK_ENGINE_SPEED),
        ("ENG_1", "EngTrqNetNom", 2.8, TrustFault.STUCK_ENGINE_TORQUE),  # while it runs up
    ],
)
def test_frozen_signal_is_stuck(
    clean: list[Frame], message: str, signal: str, start_s: float, code: TrustFault
) -> None:
    r = play(alter(clean, message, signal, frozen, start_s))
    assert r.rejected == 0
    t, first = r.first()
    assert first == code and start_s + 0.3 < t < start_s + 3.0, (t, first)
    assert r.count(code) > 0


def test_frozen_motor_torque_when_switched_on() -> None:
    """STUCK_MOTOR_TORQUE is off by default (a motor may hold a torque); switched on, it finds one."""
    m = Measurement()
    for ref, expected in ((0.0, 0), (5.0, TrustFault.STUCK_MOTOR_TORQUE)):
        mon = PlausibilityMonitor(
            VEHICLE, replace(PlausibilityParams(), stuck_motor_torque_reference_rad_s=ref)
        )
        for k in range(200):
            t = k * 0.01
            m.motor_speed_rad_s = m.input_shaft_speed_rad_s = 200.0 + 10.0 * t
            m.motor_torque_nm = 55.5
            mon.check(m, t)
        assert mon.last_fault == expected
        assert (mon.counts[index(TrustFault.STUCK_MOTOR_TORQUE)] > 100) == (expected != 0)


# ---- the monitor's behaviour ---------------------------------------------------------------------


def steady(m: Measurement, t: float, w: float = 20.0) -> None:
    """A plausible measurement: all four wheels at `w` (rad/s), 4th gear engaged, clutch open."""
    m.wheel_speed_fl_rad_s = m.wheel_speed_fr_rad_s = m.wheel_speed_rl_rad_s = m.wheel_speed_rr_rad_s = w
    m.gear = 4
    m.gearbox_clutch_engaged = 1
    m.motor_speed_rad_s = m.input_shaft_speed_rad_s = w * 1.39 * 3.2
    m.engine_clutch_state = CLUTCH_OPEN


def test_fault_holds_for_recovery_after_its_last_violation() -> None:
    params = PlausibilityParams(recovery_s=0.495)
    mon = PlausibilityMonitor(VEHICLE, params)
    m = Measurement()
    codes = []
    for k in range(300):
        t = k * 0.01
        steady(m, t)
        if k in (100, 130):  # two spikes 0.3 s apart: one episode
            m.wheel_speed_rr_rad_s += 3.0 * KMH
        codes.append(mon.check(m, t))
    assert codes[:100] == [0] * 100
    held = [k for k, c in enumerate(codes) if c]
    assert held == list(range(100, 181))  # until 0.495 s after the last violation (k = 131)
    assert mon.events == 1
    assert mon.fault == 0 and mon.last_fault == TrustFault.RATE_WHEEL_SPEED
    assert mon.counts[index(TrustFault.RATE_WHEEL_SPEED)] == 4
    mon.reset()
    assert mon.events == 0 and mon.last_fault == 0 and sum(mon.counts) == 0 and max(mon.peaks) == 0.0


def test_rate_uses_the_samples_own_times() -> None:
    """A change over a long gap between two samples is judged over that gap, not the loop period."""
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    steady(m, 0.0)
    for k in range(10):
        m.wheel_speed_t_s = k * 0.01
        assert mon.check(m, k * 0.01) == 0
    # the ABS frame lost for 0.5 s; meanwhile the car gained 3 km/h (1.7 m/s², plausible)
    for k in range(10, 60):
        assert mon.check(m, k * 0.01) == 0
    steady(m, 0.6, 20.0 + 3.0 * KMH)
    m.wheel_speed_t_s = 0.6
    assert mon.check(m, 0.6) == 0
    # the same change between two consecutive frames is not
    steady(m, 0.61, 20.0 + 6.0 * KMH)
    m.wheel_speed_t_s = 0.61
    assert mon.check(m, 0.61) == TrustFault.RATE_WHEEL_SPEED


def test_stuck_needs_the_message_to_keep_arriving() -> None:
    """A wheel speed that does not change because its frame stopped is a timeout, not stuck."""
    mon = PlausibilityMonitor(VEHICLE, replace(PlausibilityParams(), wheel_mismatch_tolerance_rad_s=0.0))
    m = Measurement()
    steady(m, 0.0)
    m.wheel_speed_t_s = 0.0
    for k in range(300):
        mon.check(m, k * 0.01)  # no new ABS sample: the last one stays
    assert mon.counts[index(TrustFault.STUCK_WHEEL_SPEED)] == 0


def test_standstill_zero_is_not_stuck() -> None:
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    for k in range(300):
        t = k * 0.01
        steady(m, t, max(0.0, 5.0 - 10.0 * t))  # braking to a stop, then standing
        m.wheel_speed_fl_rad_s = 0.0 if t > 0.45 else m.wheel_speed_fl_rad_s  # one wheel first
        mon.check(m, t)
    assert mon.counts[index(TrustFault.STUCK_WHEEL_SPEED)] == 0


def test_unsupplied_quantities_are_not_checked() -> None:
    """Without an input-shaft signal (it is optional in the mapping) its checks are off."""
    have = set(QUANTITY_UNITS) - {"input_shaft_speed_rad_s"}
    mon = PlausibilityMonitor(VEHICLE, supplied=have)
    m = Measurement()
    for k in range(200):
        steady(m, k * 0.01)
        m.input_shaft_speed_rad_s = 0.0  # never written by a codec that does not map it
        assert mon.check(m, k * 0.01) == 0
    with pytest.raises(ValueError, match="supplied: unknown quantities wheel_speed"):
        PlausibilityMonitor(VEHICLE, supplied={"wheel_speed"})


def test_engine_motor_check_waits_for_the_lock_to_settle() -> None:
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    codes = []
    for k in range(100):
        t = k * 0.01
        steady(m, t)
        m.engine_running = 1
        m.engine_clutch_state = CLUTCH_LOCKED
        m.engine_speed_rad_s = m.motor_speed_rad_s + 10.0  # still slipping when reported
        codes.append(mon.check(m, t))
    settle = round(PlausibilityParams().engine_motor_settle_s / 0.01)
    assert codes[: settle - 1] == [0] * (settle - 1)
    assert codes[settle + 1] == TrustFault.XCHECK_ENGINE_MOTOR


def test_counts_by_name_and_codes() -> None:
    mon = PlausibilityMonitor(VEHICLE)
    assert list(mon.counts_by_name()) == [c.name for c in CHECKS]
    assert all(10 <= c <= 39 for c in CHECKS) and len(set(CHECKS)) == len(CHECKS)
    assert mon.counts.typecode == "l" and len(mon.counts) == len(CHECKS)


# ---- parameters ---------------------------------------------------------------------------------


def test_defaults_are_the_reference_vehicles_derivation() -> None:
    derived = PlausibilityParams.for_vehicle(VEHICLE)
    default = PlausibilityParams()
    for f in ("wheel_accel_max_rad_s2", "engine_accel_max_rad_s2", "motor_accel_max_rad_s2",
              "wheel_cornering_peak_rad_s", "wheel_cornering_peak_speed_rad_s",
              "shaft_wheels_twist_rad_s", "engine_motor_tolerance_rad_s"):  # fmt: skip
        assert getattr(default, f) == pytest.approx(getattr(derived, f), rel=0.01), f
    assert derived.wheel_accel_max_rad_s2 == pytest.approx(1.5 * 1.2 * 9.81 / 0.336)
    assert derived.engine_accel_max_rad_s2 == pytest.approx(1.5 * (190 + 45 + 400) / 0.15)


def test_derivation_follows_the_vehicle() -> None:
    big = replace(VEHICLE, wheel_radius_m=0.42, engine_inertia_kg_m2=0.3,
                  output_shaft_stiffness_nm_per_rad=3000.0)  # fmt: skip
    a = PlausibilityParams.for_vehicle(VEHICLE)
    b = PlausibilityParams.for_vehicle(big)
    assert b.wheel_accel_max_rad_s2 == pytest.approx(a.wheel_accel_max_rad_s2 * 0.336 / 0.42)
    assert b.engine_accel_max_rad_s2 == pytest.approx(a.engine_accel_max_rad_s2 / 2.0)
    assert b.shaft_wheels_twist_rad_s == pytest.approx(a.shaft_wheels_twist_rad_s / 2.0)
    assert PlausibilityParams.for_vehicle(VEHICLE, tyre_friction=0.6).wheel_accel_max_rad_s2 == (
        pytest.approx(a.wheel_accel_max_rad_s2 / 2.0)
    )
    assert PlausibilityParams.for_vehicle(VEHICLE, recovery_s=3.0).recovery_s == 3.0
    slow = PlausibilityParams.for_vehicle(VEHICLE, shaft_wheels_filter_s=1.0, engine_motor_filter_s=0.4)
    assert slow.shaft_wheels_twist_rad_s == pytest.approx(a.shaft_wheels_twist_rad_s / 2.0)
    damper = a.engine_motor_tolerance_rad_s - 0.5
    assert slow.engine_motor_tolerance_rad_s - 0.5 == pytest.approx(damper / 2.0)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("recovery_s", -1.0, "recovery_s: must be a finite number >= 0"),
        ("wheel_accel_max_rad_s2", math.inf, "wheel_accel_max_rad_s2: must be a finite number"),
        ("shaft_motor_tolerance_rad_s", math.nan, "shaft_motor_tolerance_rad_s: must be a finite"),
        ("stuck_time_s", 0.0, "stuck_time_s: must be > 0"),
        ("engine_motor_filter_s", 0.0, "engine_motor_filter_s: must be > 0"),
        ("wheel_radius_spread_fraction", 1.5, "wheel_radius_spread_fraction: must be a fraction"),
    ],
)
def test_invalid_params_name_the_field(field: str, value: float, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        PlausibilityParams(**{field: value})
    assert "\n" not in str(info.value)


def test_zero_switches_a_check_off(clean: list[Frame]) -> None:
    frames = alter(clean, "ABS_1", "WhlSpdFL", offset(2.0), FAULT_S)
    off = replace(PlausibilityParams(), wheel_accel_max_rad_s2=0.0, wheel_mismatch_tolerance_rad_s=0.0)
    r = play(frames, off)
    assert r.count(TrustFault.RATE_WHEEL_SPEED) == 0 and r.count(TrustFault.XCHECK_WHEELS) == 0
    assert r.monitor.peaks[index(TrustFault.RATE_WHEEL_SPEED)] == 0.0


# ---- allocation-free ------------------------------------------------------------------------------


@in_own_process
def test_check_does_not_allocate() -> None:
    """A call creates no container (the collector, set to run at two new ones, never runs) and
    leaves no memory behind, on plausible samples and on violations alike."""
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    check = mon.check

    def run(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            t = k * 0.01
            w = 20.0 + 0.5 * math.sin(t)
            m.wheel_speed_fl_rad_s = w + (3.0 * KMH if k % 97 == 0 else 0.0)  # spikes: violations
            m.wheel_speed_fr_rad_s = m.wheel_speed_rl_rad_s = m.wheel_speed_rr_rad_s = w
            m.gear = 4
            m.gearbox_clutch_engaged = 1
            m.engine_running = 1
            m.engine_clutch_state = CLUTCH_LOCKED if k % 500 < 400 else CLUTCH_OPEN
            m.motor_speed_rad_s = m.input_shaft_speed_rad_s = m.engine_speed_rad_s = w * 1.39 * 3.2
            m.engine_torque_nominal_nm = 50.0 + (k % 7)
            m.motor_torque_nm = 20.0
            m.wheel_speed_t_s = t - 0.004
            m.motor_speed_t_s = m.motor_torque_t_s = t - 0.002
            m.engine_speed_t_s = m.engine_torque_t_s = t - 0.007
            m.input_shaft_speed_t_s = t - 0.005
            check(m, t)

    run(0, 2000)
    assert mon.events > 0  # the violation paths ran
    thresholds = gc.get_threshold()
    tracemalloc.start()
    try:
        run(2000, 1000)
        gc.collect(0)
        collections0 = [g["collections"] for g in gc.get_stats()]
        gc.set_threshold(1)
        start = tracemalloc.get_traced_memory()[0]
        run(3000, 5000)
        current = tracemalloc.get_traced_memory()[0]
        gc.set_threshold(*thresholds)
        collections1 = [g["collections"] for g in gc.get_stats()]
    finally:
        gc.set_threshold(*thresholds)
        tracemalloc.stop()
    assert current <= start + 64
    assert collections1 == collections0
