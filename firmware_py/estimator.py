"""The estimator: an adaptive law, the enable logic and the state machine (DBC TQC_1.EstState). Pure.

`Estimator.step` runs once per loop period. Its state, as the DBC enumerates it:

=========  =========================================================================  ============
state      when                                                                       reason
=========  =========================================================================  ============
INIT       no valid and fresh inputs seen yet since start-up (or `reset`)             STARTUP
FAULT      a needed input is stale or invalid                                         INPUT_STALE,
                                                                                      INPUT_INVALID
DEGRADED   the bus refuses frames (`bus_ok` False); Ĉ held and still sent             BUS_ERROR
HOLD       an enable condition fails (`firmware_py.enable`) or the law's excitation   the condition
           figure is below the threshold                                              or LOW_EXCITATION
ADAPTING   the law updates Ĉ                                                          NONE
CONVERGED  the law updates Ĉ and judges it settled (uncertainty below the threshold)  NONE
=========  =========================================================================  ============

Outside ADAPTING and CONVERGED, Ĉ is held bit for bit. Nothing here allocates per step.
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
_R_STARTUP = EstReason.STARTUP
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
        law: the adaptive law; enable: the `EnableLogic`; vehicle, params: the settings.
    """

    __slots__ = (
        "_started",
        "adapt_periods",
        "adapting_steps",
        "c_hat",
        "enable",
        "excitation",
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
    ) -> None:
        """One loop period of `dt_s` seconds on the latest measurement `m`.

        `inputs_current` False (a message late but not yet timed out) holds Ĉ with reason
        INPUT_STALE in state HOLD: the law would otherwise take a sample it has already used for
        a new one.
        """
        law = self.law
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
        elif reason is not _R_NONE:
            law.step(m, dt_s, False)
            self.state = _S_HOLD
        else:
            law.step(m, dt_s, True)
            if law.updated:
                self.state = _S_CONVERGED if law.converged else _S_ADAPTING
                self.adapting_steps += 1
            else:
                self.state = _S_HOLD
                reason = _R_CLUTCH_SETTLING if law.settling else _R_LOW_EXCITATION
        self.reason = reason
        self._publish()

    def _publish(self) -> None:
        law = self.law
        self.c_hat = law.c_hat
        self.excitation = law.excitation
        self.adapt_periods = law.adapt_periods

    def export_state(self) -> list[float]:
        """The law's learned state (Ĉ first), for persistence."""
        return self.law.export_state()

    def import_state(self, values: Sequence[float]) -> None:
        """Restore the law's state; ValueError for a wrong length or value (nothing changed then)."""
        self.law.import_state(values)
        self.c_hat = self.law.c_hat
        self.adapt_periods = self.law.adapt_periods
