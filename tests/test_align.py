"""The sample aligner: every continuous input at one instant, from its frames' receive times."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest

from firmware_py.align import ALIGNED, GROUPS, SampleAligner, StateDelay
from firmware_py.measurement import SAMPLE_TIMES, Measurement


def test_every_aligned_quantity_has_a_sample_time() -> None:
    for quantity, attribute in ALIGNED:
        assert attribute in SAMPLE_TIMES and quantity.startswith(SAMPLE_TIMES[attribute])


def test_interpolates_between_the_last_two_samples() -> None:
    # three "ECUs" at different phases; each value is the time it was received, so the aligned
    # value must be the aligned instant itself, whatever the phase
    aligner = SampleAligner(0.01)
    src, dst = Measurement(), Measurement()
    phases = {"engine": 0.0093, "motor": 0.0021, "wheel": 0.0057}
    for k in range(1, 30):
        t_step = 0.01 * k
        for name, phase in phases.items():
            t_rx = 0.01 * (k - 1) + phase  # the latest frame before this step
            if name == "engine":
                src.engine_speed_rad_s = src.engine_torque_nominal_nm = t_rx
                src.engine_speed_t_s = src.engine_torque_t_s = t_rx
            elif name == "motor":
                src.motor_speed_rad_s = src.motor_torque_nm = t_rx
                src.motor_speed_t_s = src.motor_torque_t_s = t_rx
            else:
                src.wheel_speed_fl_rad_s = src.wheel_speed_fr_rad_s = t_rx
                src.wheel_speed_rl_rad_s = src.wheel_speed_rr_rad_s = t_rx
                src.wheel_speed_t_s = t_rx
        aligner.align(src, t_step, dst)
        if k >= 3:  # two samples of each
            t = t_step - 0.01
            for value in (
                dst.engine_speed_rad_s,
                dst.engine_torque_nominal_nm,
                dst.motor_speed_rad_s,
                dst.motor_torque_nm,
                dst.wheel_speed_fl_rad_s,
                dst.wheel_speed_rr_rad_s,
            ):
                assert value == pytest.approx(t, abs=1e-12)
            assert dst.motor_speed_t_s == dst.wheel_speed_t_s == pytest.approx(t)
    # a quantity without receive times (input shaft here) passes through
    assert math.isnan(dst.input_shaft_speed_t_s)


def test_never_extrapolates_and_holds_across_gaps() -> None:
    aligner = SampleAligner(0.01, max_span_s=0.05)
    src, dst = Measurement(), Measurement()

    def sample(value: float, t_rx: float) -> None:
        src.motor_speed_rad_s = value
        src.motor_speed_t_s = t_rx

    sample(1.0, 0.000)
    aligner.align(src, 0.005, dst)
    assert dst.motor_speed_rad_s == 1.0  # one sample: held
    sample(2.0, 0.010)
    aligner.align(src, 0.0125, dst)  # instant 0.0025: a quarter of the way
    assert dst.motor_speed_rad_s == pytest.approx(1.25)
    aligner.align(src, 0.0300, dst)  # instant 0.0200, after the latest sample: held, not 3.0
    assert dst.motor_speed_rad_s == 2.0
    aligner.align(src, 0.0050, dst)  # instant before both (clock went back): the older one
    assert dst.motor_speed_rad_s == 1.0
    sample(5.0, 0.200)  # after a gap longer than max_span_s: no interpolation across it
    aligner.align(src, 0.205, dst)
    assert dst.motor_speed_rad_s == 5.0
    # the value seen between frames is the aligner's own copy, not what the source holds now
    src.motor_speed_rad_s = 99.0  # same receive time: not a new sample
    aligner.align(src, 0.206, dst)
    assert dst.motor_speed_rad_s == 5.0


def test_discrete_states_are_copied_as_received() -> None:
    aligner = SampleAligner(0.01)
    src, dst = Measurement(), Measurement()
    src.gear, src.engine_clutch_state, src.engine_running = 4, 2, 1
    src.shift_in_progress, src.gearbox_clutch_engaged = 1, 1
    src.engine_torque_indicated_nm, src.engine_torque_friction_nm, src.isg_torque_nm = 80.0, 12.0, 3.0
    src.motor_torque_nm = 7.0  # NaN time: passes through
    aligner.align(src, 1.0, dst)
    assert (dst.gear, dst.engine_clutch_state, dst.engine_running) == (4, 2, 1)
    assert (dst.shift_in_progress, dst.gearbox_clutch_engaged) == (1, 1)
    parts = (dst.engine_torque_indicated_nm, dst.engine_torque_friction_nm, dst.isg_torque_nm)
    assert parts == (80.0, 12.0, 3.0)
    assert dst.motor_torque_nm == 7.0 and math.isnan(dst.motor_torque_t_s)


def test_delay_must_be_below_the_span() -> None:
    with pytest.raises(ValueError, match="delay_s"):
        SampleAligner(0.2, max_span_s=0.1)
    with pytest.raises(ValueError, match="delay_s"):
        SampleAligner(-0.01)


def test_loop_takes_the_delay_from_the_slowest_aligned_message(shipped_config) -> None:
    from firmware_py.loop import NullSink
    from firmware_py.wiring import build_compensator

    comp = build_compensator(shipped_config, NullSink())
    assert comp.loop.aligner.delay_s == pytest.approx(0.01)  # every input message at 10 ms
    # a slow message (100 ms) carrying an aligned quantity: the delay follows, the span with it
    rxs = comp.codec.rx.values()
    slow = next(rx for rx in rxs if any(f.quantity == "motor_speed_rad_s" for f in rx.fields))
    slow.cycle_s = 0.1
    loop = type(comp.loop)(comp.codec, comp.estimator, 0.01, NullSink())
    assert loop.aligner.delay_s == pytest.approx(0.1) and loop.aligner.max_span_s >= 0.3


def _feed(
    aligner: SampleAligner,
    times: list[float],
    f: Callable[[float], float] = float,
    start_s: float = 0.2,
    group: str = "wheel_speed_t_s",
) -> list[tuple[float, float]]:
    """Frames of one aligner group (its sample-time attribute) at `times`, every quantity of it
    `f` of the receive time, the loop stepping every 10 ms to the last: (instant, aligned value of
    its first quantity) of every step after `start_s`, once the history reaches back past it."""
    quantities = dict(GROUPS)[group]
    src, dst = Measurement(), Measurement()
    out, i = [], 0
    for k in range(1, round(times[-1] / 0.01)):
        t_step = 0.01 * k
        while i < len(times) and times[i] <= t_step:
            for q in quantities:
                setattr(src, q, f(times[i]))
            setattr(src, group, times[i])
            i += 1
        aligner.align(src, t_step, dst)
        if t_step > start_s:
            out.append((t_step - aligner.delay_s, getattr(dst, quantities[0])))
    return out


def test_a_delay_longer_than_the_gaps_reaches_back_through_a_deep_history() -> None:
    # a road car's wheel speeds: frames 3-23 ms apart, the inputs aligned 42 ms behind the step
    rng = random.Random(7)
    times, t = [], 0.0
    while t < 2.0:
        t += rng.uniform(0.003, 0.023)
        times.append(round(t, 6))
    depth = SampleAligner.depth_for(0.042, 0.01)
    assert depth >= 2 + 0.042 / 0.003
    for instant, value in _feed(SampleAligner(0.042, max_span_s=0.126, depth=depth), times):
        assert value == pytest.approx(instant, abs=1e-9)  # the value at the instant itself
    # the last two samples alone cannot reach back: the older one is held, several ms off
    shallow = _feed(SampleAligner(0.042, max_span_s=0.126), times)
    assert max(value - instant for instant, value in shallow) > 0.01


def test_the_deep_history_holds_outside_it_and_across_gaps() -> None:
    aligner = SampleAligner(0.05, max_span_s=0.15, depth=6)
    src, dst = Measurement(), Measurement()

    def sample(value: float, t_rx: float, t_step: float) -> float:
        src.motor_speed_rad_s = value
        src.motor_speed_t_s = t_rx
        aligner.align(src, t_step, dst)
        return dst.motor_speed_rad_s

    assert sample(1.0, 0.000, 0.01) == 1.0  # one sample: itself
    assert sample(2.0, 0.010, 0.02) == 1.0  # instant before the oldest: the oldest, held
    assert sample(3.0, 0.020, 0.065) == pytest.approx(2.5)  # instant 0.015: between the 2nd and 3rd
    assert sample(4.0, 0.400, 0.41) == 4.0  # instant 0.36 in a 380 ms gap: the later sample...
    assert sample(4.0, 0.400, 0.50) == 4.0  # ... and after the newest: the newest, held
    with pytest.raises(ValueError, match="depth"):
        SampleAligner(0.01, depth=1)


def test_the_default_delay_keeps_the_last_two_samples() -> None:
    assert SampleAligner.depth_for(0.01, 0.01) == 2
    assert SampleAligner.depth_for(0.02, 0.01) > 2


def test_state_delay_holds_the_states_back_by_whole_steps() -> None:
    assert StateDelay.steps_for(0.01, 0.01) == 0  # the default delay: as received
    assert StateDelay.steps_for(0.042, 0.01) == 3  # the delay less one period
    delay = StateDelay(3)
    m = Measurement()
    seen = []
    for k in range(1, 8):
        m.gear = k
        m.engine_clutch_state = 10 + k
        delay.apply(m)
        seen.append((m.gear, m.engine_clutch_state))
    assert seen == [(0, 0), (0, 0), (0, 0), (1, 11), (2, 12), (3, 13), (4, 14)]
    untouched = Measurement()
    untouched.gear = 5
    StateDelay(0).apply(untouched)
    assert untouched.gear == 5


def test_the_loop_takes_a_configured_alignment_delay(shipped_config) -> None:
    import dataclasses

    from firmware_py.loop import NullSink
    from firmware_py.wiring import build_compensator

    loop_config = dataclasses.replace(shipped_config.loop, align_delay_s=0.042, align_interpolation="cubic")
    loop = build_compensator(dataclasses.replace(shipped_config, loop=loop_config), NullSink()).loop
    assert loop.aligner.delay_s == pytest.approx(0.042) and loop.aligner.depth > 2 and loop.aligner.cubic
    assert not build_compensator(shipped_config, NullSink()).loop.aligner.cubic  # linear unless asked
    assert loop.state_delay.steps == 3
    with pytest.raises(ValueError, match="align_delay_s"):
        dataclasses.replace(shipped_config.loop, align_delay_s=0.6)
    with pytest.raises(ValueError, match="align_interpolation"):
        dataclasses.replace(shipped_config.loop, align_interpolation="spline")


TORQUE = "engine_torque_t_s"


def test_cubic_interpolation_is_exact_for_a_cubic_between_irregular_samples() -> None:
    rng = random.Random(5)
    times, t = [], 0.0
    while t < 2.0:
        t += rng.uniform(0.022, 0.040)  # a road car's torque and turbine-speed frames
        times.append(round(t, 6))

    def cubic(x: float) -> float:
        return 3.0 - 40.0 * x + 25.0 * x * x - 9.0 * x**3

    # behind two gaps: four samples around every instant, the cubic itself
    deep = SampleAligner(0.085, max_span_s=0.3, depth=SampleAligner.depth_for(0.085, 0.01), cubic=True)
    for instant, value in _feed(deep, times, cubic, 0.3, TORQUE):
        assert value == pytest.approx(cubic(instant), abs=1e-9)

    # behind one gap the instant is often in the newest: the quadratic through three, exact for a
    # quadratic; linear interpolation is off by the curvature term
    def quadratic(x: float) -> float:
        return 1.0 + 2.0 * x - 30.0 * x * x

    near = SampleAligner(0.042, max_span_s=0.126, depth=SampleAligner.depth_for(0.042, 0.01), cubic=True)
    for instant, value in _feed(near, times, quadratic, 0.3, TORQUE):
        assert value == pytest.approx(quadratic(instant), abs=1e-9)
    linear = SampleAligner(0.042, max_span_s=0.126, depth=SampleAligner.depth_for(0.042, 0.01))
    off = [value - quadratic(instant) for instant, value in _feed(linear, times, quadratic, 0.3, TORQUE)]
    assert max(off) < 0.0 and min(off) < -1e-3  # the chord of a concave signal lies below it
    # the speeds stay linear under cubic: off by the curvature term as with linear
    speeds = _feed(near, times, quadratic, 0.3)
    assert speeds == _feed(linear, times, quadratic, 0.3)
    with pytest.raises(ValueError, match="at least 4"):
        SampleAligner(0.042, max_span_s=0.126, depth=2, cubic=True)
