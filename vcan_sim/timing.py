"""Transmission timing tiers: when each ECU frame is sampled. Pure (the draws come from a given RNG).

- ``fixed`` (the default: the production tier's timing): every message at its DBC cycle time
  (10 ms in the shipped contracts), at a phase drawn once per ECU (`vcan_sim.stream`).
- ``road``: as a conventional car's powertrain frames were logged on the road (the figures of
  `ROAD_GAPS_S`, consecutive frames' time apart: 1st percentile, median, 99th percentile): each
  message's gaps drawn independently, frame after frame, from a distribution with those three
  quantiles. A renewal process: the frames keep no fixed phase to one another or to the plant, and
  a message's next gap does not make up for its last, as on a bus where a gateway or a busy task
  delays frames by varying amounts.

The gap distribution's quantile function is linear between the three figures and continues with
the same slopes to the 0th and 100th percentiles; a gap is at least one plant step.

The shipped contracts carry the engine speed and its torque in one message (ENG_1), where the
logged car sent them apart (speed every 23 ms, torque every 33 ms): ENG_1 takes the torque's
slower figures, which the estimator depends on; ENG_2 (the torque's parts) and the conventional
car's TCU_1 (turbine speed, gear, lock-up state) the same. The figures come from a conventional
car: the P2 hybrid's own messages (MOT_1, the motor controller's speed and torque; HCU_1) have
none, and keep the fixed tier's timing.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Mapping

FIXED = "fixed"
ROAD = "road"
TIMINGS = (FIXED, ROAD)

#: Gaps between consecutive frames, s: (1st percentile, median, 99th percentile), logged on the
#: road on a conventional car: engine speed 23 ms (16-34 ms),
#: engine torque and turbine speed 33 ms (22-40 ms), wheel speeds 11 ms (3-23 ms).
ENGINE_SPEED_GAPS_S = (0.016, 0.023, 0.034)
TORQUE_GAPS_S = (0.022, 0.033, 0.040)
WHEEL_SPEED_GAPS_S = (0.003, 0.011, 0.023)

#: The road tier's gaps per message of the shipped contracts (module docstring); the others keep
#: their cycle time.
ROAD_GAPS_S: Mapping[str, tuple[float, float, float]] = {
    "ENG_1": TORQUE_GAPS_S,
    "ENG_2": TORQUE_GAPS_S,
    "TCU_1": TORQUE_GAPS_S,
    "ABS_1": WHEEL_SPEED_GAPS_S,
}

_P_LOW = 0.01
_P_HIGH = 0.99


def gap_quantile(gaps_s: tuple[float, float, float], u: float) -> float:
    """The gap (s) at cumulative probability `u` in [0, 1] of a distribution whose 1st percentile,
    median and 99th percentile are `gaps_s`, linear between them and beyond."""
    low, median, high = gaps_s
    if u <= 0.5:
        return median - (0.5 - u) * (median - low) / (0.5 - _P_LOW)
    return median + (u - 0.5) * (high - median) / (_P_HIGH - 0.5)


def gap_sampler(gaps_s: tuple[float, float, float], dt_s: float, rng: random.Random) -> Callable[[], int]:
    """Draws of the gap to the next frame in whole plant steps of `dt_s` (s), at least one."""
    if not 0.0 < gaps_s[0] <= gaps_s[1] <= gaps_s[2]:
        raise ValueError(f"gaps {gaps_s}: must be positive and in order (1st percentile, median, 99th)")
    draw = rng.random

    def next_gap() -> int:
        steps = round(gap_quantile(gaps_s, draw()) / dt_s)
        return steps if steps > 1 else 1

    return next_gap


def nominal_cycle_s(message: str) -> float:
    """The road tier's nominal cycle time of `message`, s: its median gap (KeyError: not played)."""
    return ROAD_GAPS_S[message][1]


def mean_gap_s(message: str) -> float:
    """The road tier's mean gap of `message`, s: the quantile function's integral over [0, 1]
    (KeyError: not played)."""
    low, median, high = ROAD_GAPS_S[message]
    # ∫₀^½ (½ − u) du = ⅛ on either side of the median
    return median + 0.125 * ((high - median) / (_P_HIGH - 0.5) - (median - low) / (0.5 - _P_LOW))


def longest_gap_s(messages: tuple[str, ...] | list[str]) -> float:
    """The longest gap the road tier gives any of `messages` (its distribution's upper end), s."""
    return max(gap_quantile(ROAD_GAPS_S[m], 1.0) for m in messages)
