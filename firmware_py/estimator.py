"""The estimator: an adaptive law, the enable logic and the state machine (DBC TQC_1.EstState). Pure.

`Estimator.step` runs once per loop period. Its state, as the DBC enumerates it:

=========  =========================================================================  ============
state      when                                                                       reason
=========  =========================================================================  ============
INIT       no valid and fresh inputs seen yet since start-up (or `reset`)             STARTUP
FAULT      a needed input is stale or invalid, or distrusted: a message looks sent    INPUT_STALE,
           by two nodes, failed authentication, or a value failed a plausibility      INPUT_INVALID,
           check (`distrust`, from the codec and `firmware_py.plausibility`)          INPUT_CONFLICT,
                                                                                      AUTH_FAILED,
                                                                                      IMPLAUSIBLE
DEGRADED   the bus refuses frames (`bus_ok` False); Ĉ held and still sent             BUS_ERROR
DEGRADED   the law refuses updates after repeated outliers (`Law.suspect`)            OUTLIER
HOLD       an enable condition fails (`firmware_py.enable`) or the law's excitation   the condition
           figure is below the threshold                                              or LOW_EXCITATION
ADAPTING   the law updates Ĉ                                                          NONE
CONVERGED  the law updates Ĉ and judges it settled (uncertainty below the threshold)  NONE
=========  =========================================================================  ============

Outside ADAPTING and CONVERGED, Ĉ is held bit for bit. An authenticated command may freeze
adaptation (state HOLD, reason NONE, `frozen`), unfreeze it, or set Ĉ.

The transmitted Ĉ (`c_hat`) is the law's estimate, except that once a guarded law (`Law.GUARDED`:
the default law, whose convergence is a statistical judgement) has converged
(since start-up, `reset`, or a restored state that was converged) it moves no faster than
`EstimatorParams.slew_rate_per_s`: the first convergence from Ĉ₀ keeps the law's speed, a
converged estimate cannot be dragged away in seconds by data that passes every check
(docs/trust.md derives the default). Nothing here allocates per step.
"""

from __future__ import annotations

from collections.abc import Sequence

from .enable import EnableLogic
from .laws import make_law
from .laws.base import Law
from .laws.params import EstimatorParams, LawParams
from .measurement import Measurement
from .states import EstReason, EstState
from .vehicle import VehicleParams

# Members bound once: attribute access on an Enum class costs about 0.2 µs, a large part of a step.
_R_BUS_ERROR = EstReason.BUS_ERROR
_R_CLUTCH_SETTLING = EstReason.CLUTCH_SETTLING
_R_INPUT_INVALID = EstReason.INPUT_INVALID
_R_INPUT_STALE = EstReason.INPUT_STALE
_R_LOW_EXCITATION = EstReason.LOW_EXCITATION
_R_NONE = EstReason.NONE
_R_OUTLIER = EstReason.OUTLIER
_R_STARTUP = EstReason.STARTUP
#: Reason members by value (the `distrust` argument is an `EstReason` value).
_REASONS = tuple(sorted(EstReason, key=int))
_S_ADAPTING = EstState.ADAPTING
_S_CONVERGED = EstState.CONVERGED
_S_DEGRADED = EstState.DEGRADED
_S_FAULT = EstState.FAULT
_S_HOLD = EstState.HOLD
_S_INIT = EstState.INIT


class Estimator:
    """Law + enable logic + state machine (see the module docstring).

    Attributes (updated by every `step`):
        c_hat: the estimate Ĉ.
        state: an `EstState`.
        reason: an `EstReason` (NONE while adapting).
        excitation: the law's excitation figure in [0, 1].
        adapting_steps: steps in ADAPTING or CONVERGED since start-up or `reset`.
        adapt_periods: the law's count of adaptation periods.
        frozen: adaptation frozen by command (`freeze`).
        law: the adaptive law; enable: the `EnableLogic`; vehicle, params: the settings.
    """

    __slots__ = (
        "_dt_s",
        "_slewing",
        "_started",
        "adapt_periods",
        "adapting_steps",
        "c_hat",
        "enable",
        "excitation",
        "frozen",
        "law",
        "params",
        "reason",
        "state",
        "vehicle",
    )

    def __init__(
        self,
        vehicle: VehicleParams,
        params: EstimatorParams | None = None,
        law_params: LawParams | None = None,
    ) -> None:
        """`params` None: defaults; `law_params`: the chosen law's parameter dataclass (None: defaults)."""
        self.vehicle = vehicle
        self.params = params if params is not None else EstimatorParams()
        self.law: Law = make_law(self.params.law, vehicle, law_params, self.params)
        self.enable = EnableLogic(vehicle, self.params)
        self._init_outputs()

    def _init_outputs(self) -> None:
        self._started = False
        self._slewing = self.law.converged and self.law.GUARDED and self.params.slew_rate_per_s > 0.0
        self._dt_s = 0.0
        self.frozen = False
        self.state = _S_INIT
        self.reason = _R_STARTUP
        self.c_hat = self.law.c_hat
        self.excitation = 0.0
        self.adapting_steps = 0
        self.adapt_periods = self.law.adapt_periods

    def reset(self, c0: float | None = None) -> None:
        """Start again from Ĉ = `c0` (None: the configured c0), state INIT; ValueError outside the bounds."""
        self.law.reset(self.params.c0 if c0 is None else c0)
        self.enable.reset()
        self._init_outputs()

    def step(
        self,
        m: Measurement,
        dt_s: float,
        inputs_valid: bool,
        inputs_fresh: bool,
        bus_ok: bool,
        inputs_current: bool = True,
        distrust: int = 0,
    ) -> None:
        """One loop period of `dt_s` seconds on the latest measurement `m`.

        `inputs_current` False (a message late but not yet timed out) holds Ĉ with reason
        INPUT_STALE in state HOLD: the law would otherwise take a sample it has already used for
        a new one. `distrust` (an `EstReason` value, 0: none) puts the state in FAULT with that
        reason and resets the enable logic's timers, as invalid inputs do.
        """
        law = self.law
        self._dt_s = dt_s
        if distrust:
            self.enable.update(m, dt_s, False, True)  # resets the timers
            law.step(m, dt_s, False)
            self.state = _S_FAULT
            self.reason = _REASONS[distrust]
            self._publish()
            return
        if not self._started:
            if inputs_valid and inputs_fresh:
                self._started = True
            else:
                law.step(m, dt_s, False)
                self.state = _S_INIT
                self.reason = _R_STARTUP
                self._publish()
                return
        reason = self.enable.update(m, dt_s, inputs_valid, inputs_fresh)
        if reason is _R_INPUT_STALE or reason is _R_INPUT_INVALID:
            law.step(m, dt_s, False)
            self.state = _S_FAULT
        elif not bus_ok:
            law.step(m, dt_s, False)
            self.state = _S_DEGRADED
            reason = _R_BUS_ERROR
        elif not inputs_current:
            law.step(m, dt_s, False)
            self.state = _S_HOLD
            reason = _R_INPUT_STALE
        elif reason is not _R_NONE or self.frozen:
            law.step(m, dt_s, False)
            self.state = _S_HOLD
        else:
            law.step(m, dt_s, True)
            if law.suspect:
                self.state = _S_DEGRADED
                reason = _R_OUTLIER
            elif law.updated:
                self.state = _S_CONVERGED if law.converged else _S_ADAPTING
                self.adapting_steps += 1
            else:
                self.state = _S_HOLD
                reason = _R_CLUTCH_SETTLING if law.settling else _R_LOW_EXCITATION
        self.reason = reason
        self._publish()

    def _publish(self) -> None:
        law = self.law
        c = law.c_hat
        if self._slewing and not law.updated:
            c = self.c_hat  # held: the transmitted Ĉ moves only in steps that update
        elif self._slewing:
            limit = self.params.slew_rate_per_s * self._dt_s
            if c > self.c_hat + limit:
                c = self.c_hat + limit
            elif c < self.c_hat - limit:
                c = self.c_hat - limit
        elif law.converged and law.GUARDED and self.params.slew_rate_per_s > 0.0:
            self._slewing = True
        self.c_hat = c + 0.0  # always a float of its own: what the estimator holds is the same on every path
        self.excitation = law.excitation
        self.adapt_periods = law.adapt_periods

    # --- commands and events (not per step) ------------------------------------------------------

    def freeze(self, frozen: bool) -> None:
        """Freeze (True) or resume (False) adaptation; Ĉ is held while frozen."""
        self.frozen = frozen

    def set_c_hat(self, c: float) -> None:
        """Start again from Ĉ = `c` (a command): what was learned is forgotten, the state is kept
        running; ValueError outside [c_min, c_max]."""
        self.law.reset(c)
        self.enable.reset()
        self.c_hat = self.law.c_hat
        self._slewing = False
        self.adapt_periods = self.law.adapt_periods

    def interrupt(self) -> None:
        """End the current adaptation stretch (the receive times jumped): Ĉ and what was learned
        are kept; the enable conditions start again."""
        self.law.interrupt()
        self.enable.reset()

    def export_state(self) -> list[float]:
        """The law's learned state, for persistence, with the transmitted Ĉ first (what survives a
        restart is what the bus was told)."""
        values = self.law.export_state()
        values[0] = self.c_hat
        return values

    def import_state(self, values: Sequence[float]) -> None:
        """Restore the law's state; ValueError for a wrong length or value (nothing changed then)."""
        self.law.import_state(values)
        self.c_hat = self.law.c_hat
        self.adapt_periods = self.law.adapt_periods
        self._slewing = self.law.converged and self.law.GUARDED and self.params.slew_rate_per_s > 0.0
