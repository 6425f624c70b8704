"""Steady state allocates nothing that outlives a step: 100,000 steps after warm-up, each the loop's
`SampleAligner.align` (inputs with receive times of their own) and `Estimator.step`.

tracemalloc's current and peak traced memory must not grow, and the cyclic garbage collector,
set to run as soon as two new container objects are alive at once, must not run (it would, had the
step created tuples, lists, dicts or other containers).
"""

from __future__ import annotations

import gc
import tracemalloc

import pytest
from test_estimator_driveline import SYNTHETIC_LAW, VEHICLE, SyntheticDriveline

from firmware_py.align import SampleAligner, StateDelay
from firmware_py.estimator import Estimator
from firmware_py.laws import DEFAULT_LAW, PAPER_LAW
from firmware_py.laws.params import EstimatorParams
from firmware_py.measurement import QUANTITY_UNITS, Measurement
from firmware_py.states import EstState
from tests.isolated import in_own_process

FIELDS = (*QUANTITY_UNITS, "t_s")
#: each frame's receive time before the step, s (different ECUs, different phases)
SAMPLE_AGES = (
    ("engine_speed_t_s", 0.0071),
    ("engine_torque_t_s", 0.0071),
    ("motor_speed_t_s", 0.0032),
    ("motor_torque_t_s", 0.0032),
    ("input_shaft_speed_t_s", 0.0055),
    ("wheel_speed_t_s", 0.0004),
)


def recorded_frames() -> list[list[object]]:
    """10 s of a locked, excited drive and 1 s with the clutch open, played forth and back."""
    plant = SyntheticDriveline(0.9, duration_s=14.0, lock_windows=((0.0, 12.5),))
    rows = [[getattr(m, f) for f in FIELDS] for t, m in plant.run() if t >= 2.0]
    return rows + rows[::-1]


@pytest.mark.parametrize(("law", "deep"), [(DEFAULT_LAW, False), (PAPER_LAW, False), (DEFAULT_LAW, True)])
@in_own_process
def test_steady_state_step_does_not_allocate(law: str, deep: bool) -> None:
    """`deep`: the road tier's alignment (a delay of 42 ms, a deep history, cubic interpolation,
    the states held back)."""
    gc.collect()  # before the warm-up: a collection empties the free lists the steps then refill
    est = Estimator(
        VEHICLE, EstimatorParams(law=law, min_lock_time_s=0.2), SYNTHETIC_LAW if law == DEFAULT_LAW else None
    )
    rows = recorded_frames()
    m = Measurement()
    aligned = Measurement()
    if deep:
        depth = SampleAligner.depth_for(0.042, 0.01)
        aligner = SampleAligner(0.042, max_span_s=0.126, depth=depth, cubic=True)
        assert aligner.depth > 2
    else:
        aligner = SampleAligner(0.01)
    align = aligner.align
    hold_states = StateDelay(StateDelay.steps_for(aligner.delay_s, 0.01)).apply
    age_names = tuple(name for name, _ in SAMPLE_AGES)
    age_values = tuple(age for _, age in SAMPLE_AGES)
    n_ages = len(SAMPLE_AGES)
    n_rows = len(rows)
    fields = FIELDS
    n_fields = len(fields)
    step = est.step
    setter = Measurement.__setattr__

    def play(k0: int, count: int) -> None:
        for k in range(k0, k0 + count):
            row = rows[k % n_rows]
            for i in range(n_fields):
                setter(m, fields[i], row[i])
            t = k * 0.01
            for i in range(n_ages):  # range, not a tuple iterator: that is a container
                setter(m, age_names[i], t - age_values[i])
            align(m, t, aligned)
            hold_states(aligned)
            step(aligned, 0.01, True, True, True)

    play(0, 3 * n_rows)  # warm-up: every path taken (stretch starts, folds, holds)
    states = set()
    for k in range(n_rows):
        play(k, 1)
        states.add(est.state)
    assert EstState.ADAPTING in states or EstState.CONVERGED in states
    long_run = -(-100_000 // n_rows) * n_rows  # whole cycles, at least 100,000 steps
    ours = (tracemalloc.Filter(True, "*firmware_py*"),)
    thresholds = gc.get_threshold()
    tracemalloc.start()
    try:
        play(0, n_rows)  # every long-lived attribute replaced once under tracing
        before = tracemalloc.take_snapshot().filter_traces(ours)
        tracemalloc.reset_peak()
        play(0, n_rows)
        current0, peak0 = tracemalloc.get_traced_memory()
        collections0 = [g["collections"] for g in gc.get_stats()]
        collections0[0] += 1
        gc.collect(0)  # young generation only (leaves the free lists alone): its count starts at 0
        # from here a collection runs as soon as two new containers are alive at once
        gc.set_threshold(1)
        start = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        play(0, long_run)
        current1, peak1 = tracemalloc.get_traced_memory()
        gc.set_threshold(*thresholds)
        collections1 = [g["collections"] for g in gc.get_stats()]
        after = tracemalloc.take_snapshot().filter_traces(ours)
    finally:
        gc.set_threshold(*thresholds)
        tracemalloc.stop()
    held_before = sum(s.size for s in before.statistics("filename"))
    held_after = sum(s.size for s in after.statistics("filename"))
    # what the estimator holds does not grow; nor does the peak above the current level
    assert held_after <= held_before, (held_before, held_after)
    assert current1 <= start + 32  # `start` itself (one int) is alive at the second reading
    assert peak1 - current1 <= peak0 - current0, (current0, peak0, current1, peak1)
    assert collections1 == collections0
