"""What every adaptive law offers the estimator: the `Law` base class.

A law owns Ĉ. `step(m, dt_s, enabled)` runs once per loop period, always: with ``enabled`` False
(the enable logic holds) Ĉ stays bit-for-bit unchanged and the law drops its current window, so the
next enabled stretch starts afresh. With ``enabled`` True the law updates its filters and excitation
figure and moves Ĉ only while the figure reaches `excitation_threshold`; `updated` tells the
estimator whether it did (the estimator reports LOW_EXCITATION otherwise). Ĉ never leaves
[c_min, c_max].

State is fixed-size scalar attributes (slots): a step allocates nothing that outlives it.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from typing import Any

from ..measurement import Measurement
from ..vehicle import VehicleParams
from .params import EstimatorParams

_WHEEL_FIELDS = {
    "fl": "wheel_speed_fl_rad_s",
    "fr": "wheel_speed_fr_rad_s",
    "rl": "wheel_speed_rl_rad_s",
    "rr": "wheel_speed_rr_rad_s",
}


class WheelSelection:
    """Which wheel speeds make ω_w: flags for the four wheels and their count (no per-step lookups)."""

    __slots__ = ("fl", "fr", "inv_count", "rl", "rr")

    def __init__(self, wheels: Sequence[str]) -> None:
        chosen = set(wheels)
        unknown = chosen - set(_WHEEL_FIELDS)
        if unknown or not chosen:
            raise ValueError(f"wheels: must be a non-empty subset of {', '.join(_WHEEL_FIELDS)}")
        self.fl = "fl" in chosen
        self.fr = "fr" in chosen
        self.rl = "rl" in chosen
        self.rr = "rr" in chosen
        self.inv_count = 1.0 / len(chosen)

    def mean(self, m: Measurement) -> float:
        """Mean speed of the selected wheels, rad/s."""
        s = 0.0
        if self.fl:
            s += m.wheel_speed_fl_rad_s
        if self.fr:
            s += m.wheel_speed_fr_rad_s
        if self.rl:
            s += m.wheel_speed_rl_rad_s
        if self.rr:
            s += m.wheel_speed_rr_rad_s
        return s * self.inv_count


class Law:
    """Base class of the adaptive laws (see the module docstring).

    Attributes:
        name: the law's registry name.
        c_hat: the estimate Ĉ, dimensionless, always in [c_min, c_max].
        excitation: quality figure of the current window in [0, 1] (0 while disabled).
        converged: True once the law judges Ĉ settled (its own criterion, see each law).
        adapt_periods: number of enabled stretches (adaptation periods) in which Ĉ was updated.
        updated: True when the latest `step` was allowed to move Ĉ.
        settling: True while the law, though enabled, waits for a transient to ring out (the
            estimator reports CLUTCH_SETTLING then, not LOW_EXCITATION).
        suspect: True while the law refuses to update after repeated outliers (the estimator
            reports DEGRADED, OUTLIER); outlier_refusals: samples refused as outliers;
            outlier_events: times it became suspect (laws without an outlier test keep 0).
        c0, c_min, c_max, excitation_threshold: from `EstimatorParams`.
    """

    __slots__ = (
        "_counted",
        "adapt_periods",
        "c0",
        "c_hat",
        "c_max",
        "c_min",
        "converged",
        "converged_uncertainty",
        "excitation",
        "excitation_threshold",
        "outlier_counts",
        "settling",
        "suspect",
        "updated",
        "vehicle",
    )

    name = "base"
    #: Length of `export_state()`.
    STATE_SIZE = 2
    #: Whether the estimator limits the transmitted Ĉ's slew rate once this law has converged: for
    #: a law whose `converged` means "the uncertainty is small" (the paper's law only means "Ĉ
    #: moved little over a period", which a slew limit would turn into a crawl before C is reached).
    GUARDED = False

    def __init__(
        self, vehicle: VehicleParams, params: Any = None, estimator: EstimatorParams | None = None
    ) -> None:
        """`params`: the law's own parameter dataclass (used by subclasses); `estimator`: shared settings."""
        if estimator is None:
            estimator = EstimatorParams(law=self.name)
        self.vehicle = vehicle
        self.c0 = estimator.c0
        self.c_min = estimator.c_min
        self.c_max = estimator.c_max
        self.excitation_threshold = estimator.excitation_threshold
        self.converged_uncertainty = estimator.converged_uncertainty
        self.c_hat = self.c0
        self.excitation = 0.0
        self.converged = False
        self.adapt_periods = 0
        self.updated = False
        self.settling = False
        self.suspect = False
        #: [samples refused as outliers, times the law became suspect]: an array, so that counting
        #: past the small integers keeps no new object alive (a step allocates nothing)
        self.outlier_counts = array("q", (0, 0))
        self._counted = False

    @property
    def outlier_refusals(self) -> int:
        """Samples refused as outliers so far."""
        return self.outlier_counts[0]

    @property
    def outlier_events(self) -> int:
        """Times the law became suspect (held after repeated outliers) so far."""
        return self.outlier_counts[1]

    # --- interface ------------------------------------------------------------------------------

    def reset(self, c0: float) -> None:
        """Forget everything learned and start again from Ĉ = `c0` (ValueError outside the bounds)."""
        if not (math.isfinite(c0) and self.c_min <= c0 <= self.c_max):
            raise ValueError(f"c0: must lie in [{self.c_min}, {self.c_max}]")
        self.c0 = c0
        self.c_hat = c0
        self.excitation = 0.0
        self.converged = False
        self.adapt_periods = 0
        self.updated = False
        self._counted = False
        self._reset_learning()
        self._restart()

    def step(self, m: Measurement, dt_s: float, enabled: bool) -> None:
        """One loop period of `dt_s` seconds (ValueError unless positive and finite)."""
        raise NotImplementedError

    def interrupt(self) -> None:
        """End the current enabled stretch now, as a disabled step would (Ĉ untouched): what was
        learned before is kept, the next update opens a new stretch (after receive times jumped)."""
        self._restart()
        self._hold()

    def export_state(self) -> list[float]:
        """The learned state, `STATE_SIZE` floats, Ĉ first (for persistence)."""
        raise NotImplementedError

    def import_state(self, values: Sequence[float]) -> None:
        """Restore a state from `export_state()`; ValueError for a wrong length or value."""
        raise NotImplementedError

    # --- helpers for subclasses -----------------------------------------------------------------

    def _reset_learning(self) -> None:
        """Forget what was learned beyond Ĉ (subclasses)."""

    def _restart(self) -> None:
        """Drop the current window and filters (subclasses)."""

    def _mark(self, updating: bool) -> None:
        """Record whether this step updated Ĉ; the first update of an enabled stretch counts a period."""
        if updating and not self._counted:
            self.adapt_periods += 1
            self._counted = True
        self.updated = updating

    def _hold(self) -> None:
        """A disabled step: Ĉ untouched, no excitation, the next update opens a new period."""
        self.excitation = 0.0
        self.updated = False
        self._counted = False

    def _project(self, c: float) -> float:
        """`c` projected onto [c_min, c_max] (a non-finite value keeps the current Ĉ)."""
        if c < self.c_min:
            return self.c_min
        if c > self.c_max:
            return self.c_max
        if c != c:  # NaN
            return self.c_hat
        return c

    def _checked_values(self, values: Sequence[float]) -> list[float]:
        """`values` as floats after the common checks: length, finiteness, Ĉ within its bounds."""
        if len(values) != self.STATE_SIZE:
            raise ValueError(f"{self.name} state: expected {self.STATE_SIZE} values, got {len(values)}")
        out = [float(v) for v in values]
        if not all(math.isfinite(v) for v in out):
            raise ValueError(f"{self.name} state: values must be finite")
        if not self.c_min <= out[0] <= self.c_max:
            raise ValueError(f"{self.name} state: C^ {out[0]!r} outside [{self.c_min}, {self.c_max}]")
        return out


def check_dt(dt_s: float) -> None:
    """ValueError unless `dt_s` is a positive finite period."""
    if not (dt_s > 0.0 and dt_s < math.inf):
        raise ValueError(f"dt_s: must be a positive finite period, got {dt_s!r}")
