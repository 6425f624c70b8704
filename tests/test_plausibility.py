"""firmware_py.plausibility: no fault on clean runs, each check finds the fault made for it.

The faults are made the way a faulty sensor makes them: the simulator's frames (paper scenario,
production tier, seed 1 of the tuning set) decoded, one signal altered, re-encoded with the
message's own counter and a valid checksum, and played through the codec and the loop, the
monitor after every step at its default decimation (`every_steps` 5). The monitor is the one the
wiring builds, so the frame decoders check the rates of change on every sample and `report` to it.
Each detection test asserts the code of the check made for the fault (the first code reported)
and its count, so it fails when that check is removed. The monitor's logic (decimation, hold,
filters, stuck stretches) is also tested on measurements made here, at every call and decimated.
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
EVERY = PlausibilityParams().every_steps
EVERY_1 = replace(PlausibilityParams(), every_steps=1)

Frame = tuple[float, int, bytes]


def index(code: TrustFault) -> int:
    return CHECKS.index(code)


# ---- the harness: frames -> codec (rate checks) -> loop -> monitor ----------------------------


class MonitoredLoop(CompensatorLoop):
    """The compensator loop with the plausibility monitor after every step (not only while the
    estimator could adapt, as the loop itself calls it: every check sees the whole run)."""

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
    """`frames` through the shipped configuration's codec and loop, with `params` (None: the
    configuration's, derived from the vehicle)."""
    config = load_config(default_config_path())
    if params is not None:
        config = replace(config, plausibility=params)
    comp = build_compensator(config, NullSink(), loop_class=MonitoredLoop)
    loop = comp.loop
    assert isinstance(loop, MonitoredLoop)
    monitor = loop.plausibility  # the decoders report to it
    assert isinstance(monitor, PlausibilityMonitor)
    loop.plausibility = None  # the harness calls it
    loop.monitor = monitor
    loop.trace = []
    replay_frames(loop, frames)
    return Result(monitor, loop.trace, comp.codec.rejected_total())


@pytest.fixture(scope="module")
def clean() -> list[Frame]:
    """15 s of the paper scenario's frames (C 0.77), seed 1: the engine starts, locks at 3.2 s."""
    return simulate(Case("paper", 0.77, 1.0, 1, duration_s=DURATION_S), ideal=False).frames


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


@pytest.mark.parametrize("every", [1, EVERY])
def test_clean_production_run_is_plausible(clean: list[Frame], every: int) -> None:
    r = play(clean, replace(PlausibilityParams(), every_steps=every))
    assert r.monitor.events == 0, r.monitor.counts_by_name()
    assert sum(r.monitor.counts) == 0  # the decoders reported no rate either
    assert all(c == 0 for _, c in r.trace)
    # every cross-check was evaluated and left room
    peaks = r.monitor.peaks_by_name()
    for name in ("XCHECK_WHEELS", "XCHECK_SHAFT_MOTOR", "XCHECK_SHAFT_WHEELS", "XCHECK_ENGINE_MOTOR"):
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


# ---- detection, one test per check (frames, the default decimation) ------------------------------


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
    # the decoder found the step at its frame; the next step reports it
    assert code == TrustFault.RATE_WHEEL_SPEED and FAULT_S <= t < FAULT_S + 0.03
    assert r.count(TrustFault.RATE_WHEEL_SPEED) == 1  # the step itself
    # the offset stays: the four wheels disagree at every later full call, the fault never clears
    assert r.count(TrustFault.XCHECK_WHEELS) > 0.9 * (DURATION_S - FAULT_S) * 100 / EVERY
    assert all(c for tt, c in r.trace if tt >= t)
    assert r.monitor.events == 1


@pytest.mark.parametrize("every", [1, EVERY])
def test_wheel_mismatch_without_a_step(every: int) -> None:
    """A +2 km/h offset that grows slowly (no rate fault) on one wheel at 50 km/h."""
    mon = PlausibilityMonitor(VEHICLE, replace(PlausibilityParams(), every_steps=every))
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


@pytest.mark.parametrize(
    ("message", "signal", "delta", "code"),
    [
        ("ENG_1", "EngSpeed", 1000.0, TrustFault.RATE_ENGINE_SPEED),
        ("MOT_1", "MotSpeed", 4000.0, TrustFault.RATE_MOTOR_SPEED),
        ("TCU_1", "InputShaftSpeed", 4000.0, TrustFault.RATE_INPUT_SHAFT_SPEED),
    ],
)
def test_speed_spike_is_a_rate_fault(
    clean: list[Frame], message: str, signal: str, delta: float, code: TrustFault
) -> None:
    """One frame off by `delta` rpm (above the limit of 10 ms, 630 rpm for the engine, 3470 rpm
    for motor and input shaft): the decoder reports the step up and the step back."""
    r = play(alter(clean, message, signal, spikes_every(5.0, delta), LOCKED_S, LOCKED_S + 1.0))
    assert r.rejected == 0
    t, first = r.first()
    assert first == code and LOCKED_S <= t < LOCKED_S + 0.03
    assert r.count(code) == 2
    assert r.monitor.events == 1
    # recovered recovery_s after the last violation (for motor and shaft, the shaft-motor check
    # sees the spike in its window mean for about 0.2 s)
    assert r.first(t + 1.3) == (math.inf, 0)


def test_shaft_disagreeing_with_motor(clean: list[Frame]) -> None:
    r = play(alter(clean, "TCU_1", "InputShaftSpeed", offset(60.0), FAULT_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.XCHECK_SHAFT_MOTOR and FAULT_S < t < FAULT_S + 0.3
    assert r.count(TrustFault.XCHECK_SHAFT_MOTOR) > 0.9 * (DURATION_S - FAULT_S) * 100 / EVERY
    assert r.count(TrustFault.RATE_INPUT_SHAFT_SPEED) == 0  # 6.3 rad/s: no rate fault


def test_wrong_gear_is_a_shaft_wheels_mismatch(clean: list[Frame]) -> None:
    r = play(alter(clean, "TCU_1", "GearCurrent", lambda t, v, s: 4.0, FAULT_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.XCHECK_SHAFT_WHEELS and FAULT_S < t < FAULT_S + 0.3
    assert r.count(TrustFault.XCHECK_SHAFT_WHEELS) > 0.9 * (DURATION_S - FAULT_S) * 100 / EVERY


def test_engine_off_the_motor_while_locked(clean: list[Frame]) -> None:
    r = play(alter(clean, "ENG_1", "EngSpeed", offset(100.0), LOCKED_S))
    assert r.rejected == 0
    t, code = r.first()
    assert code == TrustFault.XCHECK_ENGINE_MOTOR and LOCKED_S < t < LOCKED_S + 0.3
    assert r.count(TrustFault.XCHECK_ENGINE_MOTOR) > 100 / EVERY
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
        assert (mon.counts[index(TrustFault.STUCK_MOTOR_TORQUE)] > 100 / EVERY) == (expected != 0)


# ---- the rate checks: limits for the decoders, their reports --------------------------------------


def test_rate_limits_are_the_checks_thresholds() -> None:
    mon = PlausibilityMonitor(VEHICLE)
    p = mon.params
    wheel = (p.wheel_accel_max_rad_s2, p.wheel_step_tolerance_rad_s, int(TrustFault.RATE_WHEEL_SPEED))
    assert mon.rate_limits() == {
        "wheel_speed_fl_rad_s": wheel,
        "wheel_speed_fr_rad_s": wheel,
        "wheel_speed_rl_rad_s": wheel,
        "wheel_speed_rr_rad_s": wheel,
        "engine_speed_rad_s": (6350.0, 2.0, 21),
        "motor_speed_rad_s": (36150.0, 2.0, 22),
        "input_shaft_speed_rad_s": (36150.0, 2.0, 23),
    }
    assert all(type(code) is int for _, _, code in mon.rate_limits().values())
    # only what is supplied, only the checks that are on
    have = set(QUANTITY_UNITS) - {"input_shaft_speed_rad_s", "wheel_speed_rl_rad_s"}
    off = replace(PlausibilityParams(), engine_accel_max_rad_s2=0.0)
    assert set(PlausibilityMonitor(VEHICLE, off, supplied=have).rate_limits()) == {
        "wheel_speed_fl_rad_s",
        "wheel_speed_fr_rad_s",
        "wheel_speed_rr_rad_s",
        "motor_speed_rad_s",
    }


def test_rate_is_judged_over_the_time_between_samples(clean: list[Frame]) -> None:
    """A change over a gap in a message is judged over that gap: the ABS frames lost for 0.5 s
    while FL gained 2 km/h (plausible over 0.5 s, not over 10 ms) is no rate fault."""
    db = load_database()
    abs_id = db.get_message_by_name("ABS_1").frame_id
    gap = [f for f in clean if not (f[1] == abs_id and FAULT_S - 0.5 <= f[0] - EPOCH < FAULT_S)]
    r = play(alter(gap, "ABS_1", "WhlSpdFL", offset(2.0), FAULT_S))
    assert r.count(TrustFault.RATE_WHEEL_SPEED) == 0
    assert r.first(FAULT_S)[1] == TrustFault.XCHECK_WHEELS  # the offset itself is found


def test_report_counts_holds_and_starts_an_episode() -> None:
    params = replace(PlausibilityParams(), recovery_s=0.5)
    mon = PlausibilityMonitor(VEHICLE, params)
    m = Measurement()
    steady(m, 0.0)
    code = int(TrustFault.RATE_ENGINE_SPEED)
    codes = []
    for k in range(200):
        t = k * 0.01
        steady(m, t)
        if k in (20, 21, 50):  # a decoder's reports at receive times between the steps
            mon.report(code, t - 0.004)
        codes.append(mon.check(m, t))
    assert codes[:20] == [0] * 20
    # held for recovery_s from the last report's time (0.496 s): until 0.996 s
    assert [k for k, c in enumerate(codes) if c] == list(range(20, 100))
    assert mon.counts[index(TrustFault.RATE_ENGINE_SPEED)] == 3
    assert mon.events == 1 and mon.fault == 0 and mon.last_fault == code
    mon.report(code, 2.5)  # after the hold: a new episode, the fault set at once
    assert mon.events == 2 and mon.fault == code
    assert type(mon.fault) is int
    for bad in (0, int(TrustFault.OUTLIER), int(TrustFault.RATE)):
        with pytest.raises(ValueError, match="not the code of a plausibility check"):
            mon.report(bad, 3.0)


# ---- decimation -------------------------------------------------------------------------------------


def steady(m: Measurement, t: float, w: float = 20.0) -> None:
    """A plausible measurement: all four wheels at `w` (rad/s), 4th gear engaged, clutch open."""
    m.wheel_speed_fl_rad_s = m.wheel_speed_fr_rad_s = m.wheel_speed_rl_rad_s = m.wheel_speed_rr_rad_s = w
    m.gear = 4
    m.gearbox_clutch_engaged = 1
    m.motor_speed_rad_s = m.input_shaft_speed_rad_s = w * 1.39 * 3.2
    m.engine_clutch_state = CLUTCH_OPEN


def test_checks_run_on_every_nth_call_and_the_others_only_expire_the_hold() -> None:
    params = replace(PlausibilityParams(), every_steps=4, recovery_s=0.025)
    mon = PlausibilityMonitor(VEHICLE, params)
    m = Measurement()
    codes = []
    for k in range(16):
        t = k * 0.01
        steady(m, t)
        if k in (2, 9):  # one wheel off by 3 km/h at one call: seen only by a full call
            m.wheel_speed_fl_rad_s += 3.0 * KMH
        if k == 8:
            m.wheel_speed_fl_rad_s += 3.0 * KMH
        codes.append(mon.check(m, t))
    # full calls at 0, 4, 8, 12: the mismatch at 2 and 9 unseen; at 8 held for 25 ms from 0.08 s
    assert codes == [0] * 8 + [int(TrustFault.XCHECK_WHEELS)] * 3 + [0] * 5
    assert mon.counts[index(TrustFault.XCHECK_WHEELS)] == 1
    # restart: the next call is a full one
    mon.restart()
    steady(m, 0.2)
    m.wheel_speed_fl_rad_s += 3.0 * KMH
    assert mon.check(m, 0.2) == TrustFault.XCHECK_WHEELS
    assert mon.check(m, 0.21) == TrustFault.XCHECK_WHEELS  # held, not evaluated
    assert mon.counts[index(TrustFault.XCHECK_WHEELS)] == 2


def shaft_motor_peak(
    every: int, offset_rad_s: float, ring_rad_s: float = 0.0, calls: int = 40, late: bool = False
) -> float:
    """XCHECK_SHAFT_MOTOR's peak with the input shaft `offset_rad_s` above the motor, both sampled
    from one shaft speeding up at 100 rad/s² and ringing by `ring_rad_s` at 25 Hz, the motor 8 ms
    and the shaft 4 ms before each call (`late`: the motor's frame one period older at every third
    call)."""
    mon = PlausibilityMonitor(VEHICLE, replace(PlausibilityParams(), every_steps=every))
    m = Measurement()

    def speed(t: float) -> float:
        return 200.0 + 100.0 * t + ring_rad_s * math.sin(2.0 * math.pi * 25.0 * t)

    for k in range(calls):
        t = 10.0 + k * 0.01
        steady(m, t)
        tm = t - (0.018 if late and k % 3 == 0 else 0.008)
        m.motor_speed_rad_s, m.motor_speed_t_s = speed(tm), tm
        m.input_shaft_speed_rad_s, m.input_shaft_speed_t_s = speed(t - 0.004) + offset_rad_s, t - 0.004
        m.gearbox_clutch_engaged = 0  # the shaft-wheels check off
        mon.check(m, t)
    return mon.peaks[index(TrustFault.XCHECK_SHAFT_MOTOR)]


def test_filters_step_over_the_time_since_the_previous_full_call() -> None:
    """A constant disagreement rises through the decimated low-pass no later than through the
    full-rate one (stepped over the 10 ms of a call instead, it would lag about five times)."""
    full = shaft_motor_peak(1, 2.0, calls=21, late=True)
    decimated = shaft_motor_peak(EVERY, 2.0, calls=21, late=True)
    assert 0.4 < full < 0.5  # 2 rad/s of 4, after 0.2 s = 4 time constants
    assert full <= decimated < 0.5


@pytest.mark.parametrize("every", [1, EVERY])
def test_one_call_moves_the_decimated_filter_as_far_as_the_full_rate_one(every: int) -> None:
    """The input shaft 30 rad/s off for one call (between two full calls): 6 rad/s in the window's
    mean, which the decimated filter takes with five times the full-rate gain per call."""
    mon = PlausibilityMonitor(VEHICLE, replace(PlausibilityParams(), every_steps=every))
    m = Measurement()
    for k in range(20):
        steady(m, k * 0.01)
        if k == 12:
            m.input_shaft_speed_rad_s += 30.0
        mon.check(m, k * 0.01)
    g = 0.01 / (PlausibilityParams().shaft_motor_filter_s + 0.01)  # the full-rate gain per call
    peak = mon.peaks[index(TrustFault.XCHECK_SHAFT_MOTOR)]
    assert peak == pytest.approx(30.0 * g / PlausibilityParams().shaft_motor_tolerance_rad_s)
    assert mon.last_fault == TrustFault.XCHECK_SHAFT_MOTOR


def test_the_window_mean_keeps_the_ringing_out_of_the_decimated_filter() -> None:
    """The shaft ringing by 20 rad/s at 25 Hz (up to 3 rad/s per ms, the two ECUs 4 ms apart): the
    low-pass of the window means stays near the full-rate one; a disagreement of 6 rad/s is found."""
    full = shaft_motor_peak(1, 0.0, 20.0)
    decimated = shaft_motor_peak(EVERY, 0.0, 20.0)
    assert full < 0.35 and decimated < 0.35  # sampled at the full calls alone, it would pass 1
    assert shaft_motor_peak(EVERY, 6.0, 20.0) > 1.0


def test_a_change_between_full_calls_ends_a_stuck_stretch() -> None:
    """A live wheel that reads its old value at every full call but changes between them is not
    stuck: the window's sums see the change (sampling the full calls alone would report it)."""
    mon = PlausibilityMonitor(VEHICLE)
    m = Measurement()
    for k in range(200):
        t = k * 0.01
        steady(m, t, 20.0 + 0.5 * t)  # the car speeds up: the others move 1 rad/s in 2 s
        m.wheel_speed_fl_rad_s = 20.0 + (0.03 if k % EVERY == 2 else 0.0)
        mon.check(m, t)
    assert mon.counts[index(TrustFault.STUCK_WHEEL_SPEED)] == 0
    # the same wheel frozen is stuck
    for k in range(200, 400):
        t = k * 0.01
        steady(m, t, 20.0 + 0.5 * t)
        m.wheel_speed_fl_rad_s = 20.0
        mon.check(m, t)
    assert mon.counts[index(TrustFault.STUCK_WHEEL_SPEED)] > 0


# ---- the monitor's behaviour ---------------------------------------------------------------------


def test_fault_holds_for_recovery_after_its_last_violation() -> None:
    params = replace(PlausibilityParams(), recovery_s=0.495, every_steps=1)
    mon = PlausibilityMonitor(VEHICLE, params)
    m = Measurement()
    codes = []
    for k in range(300):
        t = k * 0.01
        steady(m, t)
        if k in (100, 130):  # two mismatches 0.3 s apart: one episode
            m.wheel_speed_rr_rad_s += 3.0 * KMH
        codes.append(mon.check(m, t))
    assert codes[:100] == [0] * 100
    held = [k for k, c in enumerate(codes) if c]
    assert held == list(range(100, 180))  # until 0.495 s after the last violation (k = 130)
    assert mon.events == 1
    assert mon.fault == 0 and mon.last_fault == TrustFault.XCHECK_WHEELS
    assert mon.counts[index(TrustFault.XCHECK_WHEELS)] == 2
    mon.reset()
    assert mon.events == 0 and mon.last_fault == 0 and sum(mon.counts) == 0 and max(mon.peaks) == 0.0


def test_restart_forgets_the_history_and_keeps_the_counters() -> None:
    mon = PlausibilityMonitor(VEHICLE, EVERY_1)
    m = Measurement()
    for k in range(31):  # the input shaft 10 rad/s off the motor
        steady(m, k * 0.01)
        m.input_shaft_speed_rad_s += 10.0
        mon.check(m, k * 0.01)
    i = index(TrustFault.XCHECK_SHAFT_MOTOR)
    counted = mon.counts[i]
    assert mon.fault == TrustFault.XCHECK_SHAFT_MOTOR and counted > 10
    mon.restart()
    assert mon.fault == 0 and mon.events == 1 and mon.last_fault == TrustFault.XCHECK_SHAFT_MOTOR
    assert mon.counts[i] == counted and mon.peaks[i] > 1.0
    # no hold and no filter across the gap: the low-passed offset from before does not carry over
    steady(m, 0.31)
    assert mon.check(m, 0.31) == 0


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
    assert "input_shaft_speed_rad_s" not in mon.rate_limits()
    with pytest.raises(ValueError, match="supplied: unknown quantities wheel_speed"):
        PlausibilityMonitor(VEHICLE, supplied={"wheel_speed"})


@pytest.mark.parametrize("every", [1, EVERY])
def test_engine_motor_check_waits_for_the_lock_to_settle(every: int) -> None:
    mon = PlausibilityMonitor(VEHICLE, replace(PlausibilityParams(), every_steps=every))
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
    assert codes[settle + every] == TrustFault.XCHECK_ENGINE_MOTOR  # at the first full call after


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
    assert derived.every_steps == default.every_steps == 5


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
    # a configuration file gives every number as a float
    every = PlausibilityParams.for_vehicle(VEHICLE, every_steps=2.0).every_steps
    assert every == 2 and type(every) is int


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("recovery_s", -1.0, "recovery_s: must be a finite number >= 0"),
        ("wheel_accel_max_rad_s2", math.inf, "wheel_accel_max_rad_s2: must be a finite number"),
        ("shaft_motor_tolerance_rad_s", math.nan, "shaft_motor_tolerance_rad_s: must be a finite"),
        ("stuck_time_s", 0.0, "stuck_time_s: must be > 0"),
        ("engine_motor_filter_s", 0.0, "engine_motor_filter_s: must be > 0"),
        ("wheel_radius_spread_fraction", 1.5, "wheel_radius_spread_fraction: must be a fraction"),
        ("every_steps", 0, "every_steps: must be an integer >= 1"),
        ("every_steps", 2.5, "every_steps: must be an integer >= 1"),
        ("every_steps", math.nan, "every_steps: must be an integer >= 1"),
        ("every_steps", True, "every_steps: must be an integer >= 1"),
    ],
)
def test_invalid_params_name_the_field(field: str, value: float, message: str) -> None:
    values: dict[str, Any] = {field: value}
    with pytest.raises(ValueError, match=message) as info:
        PlausibilityParams(**values)
    assert "\n" not in str(info.value)


def test_zero_switches_a_check_off(clean: list[Frame]) -> None:
    frames = alter(clean, "ABS_1", "WhlSpdFL", offset(2.0), FAULT_S)
    off = replace(PlausibilityParams(), wheel_accel_max_rad_s2=0.0, wheel_mismatch_tolerance_rad_s=0.0)
    r = play(frames, off)
    assert r.count(TrustFault.RATE_WHEEL_SPEED) == 0 and r.count(TrustFault.XCHECK_WHEELS) == 0
    assert r.monitor.peaks[index(TrustFault.XCHECK_WHEELS)] == 0.0
    assert not any(q.startswith("wheel_speed") for q in r.monitor.rate_limits())


# ---- allocation-free ------------------------------------------------------------------------------


@in_own_process
def test_check_and_report_do_not_allocate() -> None:
    """A call of `check` (full and skipped, every call and decimated) or `report` creates no
    container (the collector, set to run at two new ones, never runs) and leaves no memory
    behind, on plausible samples and on violations alike."""
    mons = (PlausibilityMonitor(VEHICLE), PlausibilityMonitor(VEHICLE, EVERY_1))
    m = Measurement()
    rate = int(TrustFault.RATE_WHEEL_SPEED)

    def run(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            t = k * 0.01
            w = 20.0 + 0.5 * math.sin(t)
            m.wheel_speed_fl_rad_s = w + (3.0 * KMH if k % 97 < 6 else 0.0)  # violations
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
            for mon in mons:
                if k % 131 == 0:
                    mon.report(rate, t - 0.003)
                mon.check(m, t)

    run(0, 2000)
    assert all(mon.events > 0 for mon in mons)  # the violation paths ran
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
