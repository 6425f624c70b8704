"""The estimator's state machine values, as the DBC enumerates them (TQC_1.EstState/EstReason)."""

from __future__ import annotations

from enum import IntEnum


class EstState(IntEnum):
    """Estimator state, DBC signal TQC_1.EstState."""

    INIT = 0  #: no valid input seen yet since start-up
    HOLD = 1  #: inputs valid, an enable condition is not met: Ĉ held
    ADAPTING = 2  #: all enable conditions met: Ĉ is being updated
    CONVERGED = 3  #: adapting, and Ĉ has settled (uncertainty below threshold)
    DEGRADED = 4  #: bus trouble (errors, full queue); Ĉ held and still sent
    FAULT = 5  #: inputs timed out or invalid; Ĉ held


class EstReason(IntEnum):
    """Why the estimator is not adapting, DBC signal TQC_1.EstReason (NONE while adapting)."""

    NONE = 0
    STARTUP = 1
    INPUT_INVALID = 2
    INPUT_STALE = 3
    ENGINE_OFF = 4
    CLUTCH_NOT_LOCKED = 5
    CLUTCH_SETTLING = 6
    GBX_CLUTCH_OPEN = 7
    SHIFT = 8
    NO_GEAR = 9
    LOW_EXCITATION = 10
    BUS_ERROR = 11
    IMPLAUSIBLE = 12
