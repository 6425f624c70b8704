"""Bench cases: one simulated drive, evaluated on both sensor tiers and with each law.

`simulate(case)` runs the plant once and keeps what both tiers need: the ECU frames as
the bus would carry them (production tier: quantised, noisy, with phase offsets and
jitter) and, at every 10 ms control instant, the plant's true signals (no CAN, as in the
paper's simulation) with the true C. `run_ideal` and `run_production` then run a fresh
estimator on either.

The ideal tier takes each control period's **mean** of the plant's continuous signals
(`PeriodMean`), not their value at the control instant. The supervisor commands the motor
torque once per period and the motor follows within milliseconds, so the speeds carry a
ripple at the command rate; one sample per period at a fixed instant aliases it into the
law's band, by an amount that depends on where in the period the sample falls (±0.004 of C
in the paper scenario: `torquecomp bench phases`, docs/laws.md section 6). The mean has no
such error, so the ideal tier shows the law's own. `snapshots` keeps the instantaneous
values (the true torque rate of the bound, the swaps of `bench decompose`).
"""

from __future__ import annotations

import dataclasses
import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_py.config import Config, MessageRule
from firmware_py.estimator import Estimator
from firmware_py.laws import DEFAULT_LAW
from firmware_py.loop import NullSink, replay_frames
from firmware_py.measurement import CLUTCH_LOCKED, INTEGER_QUANTITIES, QUANTITY_UNITS, Measurement
from firmware_py.replay import RecordingLoop
from firmware_py.topology import CONVENTIONAL, P2_HYBRID
from firmware_py.wiring import build_compensator, with_estimator_overrides
from vcan_sim.candump import DEFAULT_EPOCH_S
from vcan_sim.frames import build_packers, load_database
from vcan_sim.ideal import fill_measurement
from vcan_sim.profiles import CProfile, GradeProfile
from vcan_sim.scenarios import CONVENTIONAL_SCENARIOS, ScenarioConfig, build_simulation, default_grade
from vcan_sim.simulation import Simulation
from vcan_sim.stream import EcuBehaviour, FrameStream
from vcan_sim.timing import FIXED, ROAD, ROAD_GAPS_S, longest_gap_s, mean_gap_s, nominal_cycle_s

from .bound import (
    ADAPTING_STATES,
    SensorNoise,
    TrackingBound,
    crb_from_information,
    step_information,
    tracking_bound,
)

_NAMES = tuple(QUANTITY_UNITS)
TICK_S = 0.01
#: The drive cycles' figures after the first this many seconds (`metrics`, `run_tracking_bound`), s.
SETTLE_S = 300.0
#: Indices in `_NAMES` of the continuous quantities (the ones a period mean averages).
_CONTINUOUS = tuple(i for i, n in enumerate(_NAMES) if n not in INTEGER_QUANTITIES)


class PeriodMean:
    """Running sums of the continuous quantities over the plant steps since the last `take`."""

    __slots__ = ("_count", "_m", "_sums")

    def __init__(self) -> None:
        self._m = Measurement()
        self._sums = [0.0] * len(_CONTINUOUS)
        self._count = 0

    def add_row(self, row: tuple[Any, ...]) -> None:
        """Add one step's values (`_NAMES` order)."""
        sums = self._sums
        for i, j in enumerate(_CONTINUOUS):
            sums[i] += row[j]
        self._count += 1

    def add(self, sim: Simulation) -> None:
        """Add the simulation's state after a plant step (`Simulation.on_step`)."""
        m = self._m
        fill_measurement(sim, m)
        self.add_row(tuple(getattr(m, n) for n in _NAMES))

    def take(self, now: tuple[Any, ...]) -> tuple[Any, ...]:
        """`now` (a snapshot, `_NAMES` order) with its continuous quantities replaced by their means
        since the last take (unchanged if no step was added), and the sums restarted."""
        n = self._count
        if n == 0:
            return now
        out = list(now)
        sums = self._sums
        for i, j in enumerate(_CONTINUOUS):
            out[j] = sums[i] / n
            sums[i] = 0.0
        self._count = 0
        return tuple(out)


@dataclass(frozen=True, slots=True)
class Case:
    """One simulated drive. `c_end` differs from `c_true` for an ageing (drifting) case."""

    scenario: str
    c_true: float
    c0: float
    seed: int
    c_end: float | None = None
    duration_s: float | None = None
    #: (t s, grade %) points (`GradeProfile`); None: the scenario's own road (`default_grade`).
    grade: tuple[tuple[float, float], ...] | None = None
    payload_kg: float = 0.0
    label: str = ""
    timing_seed: int | None = None  # the ECU timing's draw, if not `seed`'s (EcuBehaviour)
    noise_seed: int | None = None  # the sensor noise's draw, if not `seed`'s
    noise_per_message: bool = False  # a noise stream per message (EcuBehaviour)
    clock_skew_ppm: float = 0.0  # each ECU's clock skew bound (EcuBehaviour): 0, fixed phases
    timing: str = FIXED  # the ECUs' transmission timing (EcuBehaviour, `vcan_sim.timing`)
    powertrain: str | None = None  # the car that drives it (ScenarioConfig.powertrain): its own

    @property
    def name(self) -> str:
        return self.label or self.scenario

    def road(self) -> GradeProfile:
        """The road's grade against time: `grade`, or the scenario's own."""
        return default_grade(self.scenario) if self.grade is None else GradeProfile(self.grade)

    @property
    def topology(self) -> str:
        """The powertrain that drives the scenario (`firmware_py.topology`)."""
        if self.powertrain is not None:
            return self.powertrain
        return CONVENTIONAL if self.scenario in CONVENTIONAL_SCENARIOS else P2_HYBRID


@dataclass(slots=True)
class SimRun:
    """What one simulation leaves for the tiers."""

    case: Case
    frames: list[tuple[float, int, bytes]]
    snapshots: list[tuple[Any, ...]]  # the plant's values at each control instant
    c_true: array[float] = field(default_factory=lambda: array("d"))
    wall_s: float = 0.0
    #: The ideal tier's input: each control period's means (`PeriodMean`); empty: `snapshots`.
    ideal_snapshots: list[tuple[Any, ...]] = field(default_factory=list)


def build_case(case: Case) -> tuple[Simulation, CProfile, float]:
    """The simulation of `case` (scenario, grade, payload, C's profile), the profile and the run's
    length, s."""
    scenario = ScenarioConfig(
        case.scenario, case.duration_s, None, case.road(), case.payload_kg, powertrain=case.powertrain
    )
    total = scenario.run_duration_s()
    c_end = case.c_true if case.c_end is None else case.c_end
    c_profile = CProfile(case.c_true, c_end, total)
    sim = build_simulation(dataclasses.replace(scenario, duration_s=total, c_true=c_profile))
    return sim, c_profile, total


def simulate(case: Case, ideal: bool = True) -> SimRun:
    """Run the plant for `case`, recording the frames and the snapshots; the ideal tier's period
    means too unless `ideal` is False (they take the plant step by step, which is slower)."""
    import time

    start = time.perf_counter()
    sim, c_profile, total = build_case(case)
    behaviour = EcuBehaviour(
        seed=case.seed,
        timing_seed=case.timing_seed,
        noise_seed=case.noise_seed,
        noise_per_message=case.noise_per_message,
        clock_skew_ppm=case.clock_skew_ppm,
        timing=case.timing,
    )
    db = load_database(topology=case.topology)
    stream = FrameStream(sim, build_packers(db, topology=case.topology), behaviour)
    m = Measurement()
    run = SimRun(case, [], [])
    means = PeriodMean()
    if ideal:
        sim.on_step = means.add

    def on_tick(s: Any) -> None:
        fill_measurement(s, m)
        now = tuple(getattr(m, n) for n in _NAMES)
        run.snapshots.append(now)
        if ideal:
            run.ideal_snapshots.append(means.take(now))
        run.c_true.append(c_profile.at(s.t_s))

    epoch = float(DEFAULT_EPOCH_S)
    run.frames = [(epoch + t_us * 1e-6, can_id, data) for t_us, can_id, data in stream.frames(total, on_tick)]
    run.wall_s = time.perf_counter() - start
    return run


@dataclass(slots=True)
class Trajectory:
    """Ĉ against simulation time, and what the estimator did."""

    t_s: array[float]
    c_hat: array[float]
    c_true: array[float]
    adapt_periods: int
    adapting_steps: int
    state_final: int
    state: array[float] = field(default_factory=lambda: array("d"))  # EstState per step (production)


def _c_at(run: SimRun, t_s: float) -> float:
    i = min(max(round(t_s / TICK_S), 0), len(run.c_true) - 1)
    return float(run.c_true[i])


def run_ideal(config: Config, run: SimRun, law: str) -> Trajectory:
    """The plant's signals straight into the estimator, one step per control instant: each
    period's means (`run.ideal_snapshots`), or the instantaneous `run.snapshots` if it has none."""
    cfg = with_estimator_overrides(config, law, run.case.c0)
    est = Estimator(cfg.vehicle, cfg.estimator, cfg.law_params[law])
    m = Measurement()
    t_hist, c_hist, truth = array("d"), array("d"), array("d")
    for k, snapshot in enumerate(run.ideal_snapshots or run.snapshots):
        for name, value in zip(_NAMES, snapshot, strict=True):
            setattr(m, name, value)
        est.step(m, TICK_S, True, True, True)
        t = (k + 1) * TICK_S
        t_hist.append(t)
        c_hist.append(est.c_hat)
        truth.append(run.c_true[k])
    return Trajectory(t_hist, c_hist, truth, est.adapt_periods, est.adapting_steps, int(est.state))


#: The road tier's alignment margin over its longest gap: the ECUs' latency and jitter
#: (`vcan_sim.stream`: up to 0.5 ms + 2 × 0.3 ms) and a step's rounding, s.
ROAD_ALIGN_MARGIN_S = 0.002


def road_timing_config(config: Config) -> Config:
    """`config` as an engineer writes it for a car that sends as the road tier does
    (`vcan_sim.timing`): each played message's cycle time its median gap
    (`[contract.messages.NAME] cycle_time_s`), so that lateness and timeouts count in its own
    periods, and the inputs aligned behind the longest gap (`[loop] align_delay_s`) by cubic
    interpolation (`[loop] align_interpolation`), which linear interpolation's attenuation of
    the 33 ms torque samples would bias by about +0.005 (docs/laws.md)."""
    rules = dict(config.contract.messages)
    mapped = {ref.message for ref in config.contract.inputs.values()}
    played = [name for name in ROAD_GAPS_S if name in mapped]
    for name in played:
        rules[name] = dataclasses.replace(rules.get(name, MessageRule()), cycle_time_s=nominal_cycle_s(name))
    contract = dataclasses.replace(config.contract, messages=rules)
    loop = dataclasses.replace(
        config.loop, align_delay_s=longest_gap_s(played) + ROAD_ALIGN_MARGIN_S, align_interpolation="cubic"
    )
    return dataclasses.replace(config, contract=contract, loop=loop)


def run_production(config: Config, run: SimRun, law: str) -> Trajectory:
    """The frames through the codec and the loop, as `torquecomp replay` runs them (for a road-tier
    run with `road_timing_config`)."""
    if run.case.timing == ROAD:
        config = road_timing_config(config)
    cfg = with_estimator_overrides(config, law, run.case.c0)
    comp = build_compensator(cfg, NullSink(), loop_class=RecordingLoop)
    loop = comp.loop
    assert isinstance(loop, RecordingLoop)
    loop.attach_recorder()
    replay_frames(loop, run.frames)
    epoch = float(DEFAULT_EPOCH_S)
    t_hist = array("d", (t - epoch for t in loop.columns["t_s"]))
    truth = array("d", (_c_at(run, t) for t in t_hist))
    est = comp.estimator
    return Trajectory(
        t_hist,
        loop.columns["c_hat"],
        truth,
        est.adapt_periods,
        est.adapting_steps,
        int(est.state),
        loop.columns["state"],
    )


def _lsb(db: Any, message: str, signal: str) -> float:
    """A signal's scale in the contract `db` (the DBC's LSB, in its unit)."""
    return float(db.get_message_by_name(message).get_signal_by_name(signal).scale)


#: Per topology, the shipped contract's signal of the gearbox input speed ω_t (the motor's, the
#: turbine's; `firmware_py.topology`).
_INPUT_SPEED_SIGNAL = {P2_HYBRID: ("MOT_1", "MotSpeed"), CONVENTIONAL: ("TCU_1", "TurbineSpeed")}


def run_information(config: Config, run: SimRun, traj: Trajectory, locked: bool = False) -> array[float]:
    """The Fisher information about C of each step of `traj` (a production trajectory;
    `bound.step_information`): the run's true map torque and gear at the steps it adapted on (with
    `locked`: at every step the plant's engine clutch was locked in gear, no shift, the engine
    running, the lock transients included), the production tier's sensor noise (the contract's
    wheel- and gearbox-input-speed LSBs, vcan-sim's default dither)."""
    vehicle = config.vehicle
    params = config.law_params.get(DEFAULT_LAW)
    all_wheels = bool(getattr(params, "use_all_wheels", False))
    topology = run.case.topology
    db = load_database(topology=topology)
    speed_message, speed_signal = _INPUT_SPEED_SIGNAL[topology]
    road = run.case.timing == ROAD  # the samples' mean gaps where the road tier has figures

    def period_s(message: str) -> float:
        return mean_gap_s(message) if road and message in ROAD_GAPS_S else 0.01

    noise = SensorNoise.quantised(
        EcuBehaviour(seed=run.case.seed).noise,  # the production tier's ECUs: the default dither
        _lsb(db, "ABS_1", "WhlSpdFL"),
        _lsb(db, speed_message, speed_signal),
        vehicle.wheel_radius_m,
        wheel_period_s=period_s("ABS_1"),
        motor_period_s=period_s(speed_message),
        wheels=4 if all_wheels else len(vehicle.driven_wheels),
    )
    i_torque = _NAMES.index("engine_torque_nominal_nm")
    i_gear = _NAMES.index("gear")
    i_clutch = _NAMES.index("engine_clutch_state")
    i_engaged = _NAMES.index("gearbox_clutch_engaged")
    i_shift = _NAMES.index("shift_in_progress")
    i_running = _NAMES.index("engine_running")
    last = len(run.snapshots) - 1
    torque, gear, taken = array("d"), array("d"), []
    for t, state in zip(traj.t_s, traj.state, strict=True):
        snap = run.snapshots[min(max(round(t / TICK_S) - 1, 0), last)]
        torque.append(snap[i_torque])
        gear.append(snap[i_gear])
        if locked:
            taken.append(
                snap[i_clutch] == CLUTCH_LOCKED
                and bool(snap[i_engaged])
                and not snap[i_shift]
                and bool(snap[i_running])
            )
        else:
            taken.append(state in ADAPTING_STATES)
    return step_information(vehicle, noise, torque, gear, taken, TICK_S)


def run_crb_sigma(config: Config, run: SimRun, traj: Trajectory) -> float | None:
    """The Cramér-Rao bound of a constant C for this run (`run_information`)."""
    return crb_from_information(run_information(config, run, traj))


def run_tracking_bound(
    config: Config, traj: Trajectory, info: Sequence[float], settle_s: float = SETTLE_S
) -> TrackingBound:
    """`bound.tracking_bound` of a production trajectory with its steps' information `info`
    (`run_information`) and its true C, the random walk's intensity and ceiling the default law's
    (`drift_per_sqrt_s`², `drift_max_uncertainty`)."""
    p = config.law_params[DEFAULT_LAW]
    drift = float(getattr(p, "drift_per_sqrt_s", 0.0))
    ceiling = float(getattr(p, "drift_max_uncertainty", math.inf))
    return tracking_bound(info, traj.t_s, traj.c_true, drift * drift, ceiling, settle_s)


def metrics(traj: Trajectory, settle_s: float = SETTLE_S) -> dict[str, float | None]:
    """Final error, time to within 1 %, worst error after that, worst error after `settle_s`, and
    the largest change of the true C while Ĉ was held after `settle_s`."""
    n = len(traj.c_hat)
    if n == 0:
        return {
            "c_final": math.nan,
            "abs_error": math.nan,
            "time_to_1pct_s": None,
            "max_error_after_1pct": None,
            "max_error_after_settle": None,
            "max_drift_while_held_after_settle": None,
        }
    t1 = None
    worst_after = 0.0
    worst_settle = 0.0
    hold_drift = 0.0
    held_c_true = traj.c_true[0]  # the true C when Ĉ last moved
    for i in range(n):
        err = abs(traj.c_hat[i] - traj.c_true[i])
        if t1 is None and err <= 0.01 * traj.c_true[i]:
            t1 = traj.t_s[i]
        if t1 is not None and err > worst_after:
            worst_after = err
        if traj.t_s[i] >= settle_s and err > worst_settle:
            worst_settle = err
        if i and traj.c_hat[i] != traj.c_hat[i - 1]:
            held_c_true = traj.c_true[i]
        elif traj.t_s[i] >= settle_s:
            drift = abs(traj.c_true[i] - held_c_true)
            if drift > hold_drift:
                hold_drift = drift
    settled = traj.t_s[-1] >= settle_s
    return {
        "c_final": traj.c_hat[-1],
        "abs_error": abs(traj.c_hat[-1] - traj.c_true[-1]),
        "time_to_1pct_s": t1,
        "max_error_after_1pct": worst_after if t1 is not None else None,
        "max_error_after_settle": worst_settle if settled else None,
        # how far the true C moved while Ĉ was held (no data): a floor for any estimator that
        # holds without information (0 for a constant C)
        "max_drift_while_held_after_settle": hold_drift if settled else None,
    }
