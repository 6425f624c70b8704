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
    IMPLAUSIBLE = 12  #: a plausibility check failed (`firmware_py.plausibility`): state FAULT
    INPUT_CONFLICT = 13  #: a message looks sent by two nodes (rate, counter pattern): state FAULT
    AUTH_FAILED = 14  #: an authenticated message failed its MAC or freshness check: state FAULT
    OUTLIER = 15  #: the law refused repeated updates as outliers: state DEGRADED


class TrustFault(IntEnum):
    """The latest trust-boundary fault, by check, DBC signal TQC_3.TrustFault (docs/trust.md).

    The estimator's reason says what class of fault holds the estimate (INPUT_CONFLICT,
    IMPLAUSIBLE, AUTH_FAILED, OUTLIER); this code names the check that found it. Codes 10-39
    belong to `firmware_py.plausibility`.
    """

    NONE = 0
    RATE = 1  #: a message's frame rate above its cycle time allows
    COUNTER_INTERLEAVED = 2  #: two interleaved alive-counter sequences on one message
    COUNTER_TWO_SENDERS = 3  #: a counter repeated just after its successor (a second sender)
    TIME_BACKWARDS = 4  #: receive times went backwards (a log's clock, a reordered merge)
    AUTH_MAC = 5  #: an authenticated frame's MAC did not verify
    AUTH_FRESHNESS = 6  #: an authenticated frame's freshness value was not newer (a replay)
    STUCK_WHEEL_SPEED = 10  #: a wheel speed unchanged while the others move
    STUCK_ENGINE_SPEED = 11
    STUCK_MOTOR_SPEED = 12
    STUCK_INPUT_SHAFT_SPEED = 13
    STUCK_ENGINE_TORQUE = 14
    STUCK_MOTOR_TORQUE = 15
    RATE_WHEEL_SPEED = 20  #: a wheel's acceleration beyond what the tyres can transmit
    RATE_ENGINE_SPEED = 21  #: an engine-speed gradient beyond the engine's torque and inertia
    RATE_MOTOR_SPEED = 22
    RATE_INPUT_SHAFT_SPEED = 23
    XCHECK_WHEELS = 30  #: the four wheel speeds disagree beyond cornering and slip
    XCHECK_SHAFT_MOTOR = 31  #: input-shaft speed against motor speed (one shaft in a P2)
    XCHECK_SHAFT_WHEELS = 32  #: input-shaft speed against the wheels through the gear ratios
    XCHECK_ENGINE_MOTOR = 33  #: engine against motor speed with the engine clutch reported locked
    OUTLIER = 40  #: the default law refused an update as an outlier


class CmdAck(IntEnum):
    """The latest command's outcome, DBC signal TQC_2.CmdAck (docs/trust.md)."""

    NONE = 0
    SET_C_HAT = 1  #: Ĉ set to the commanded value
    FREEZE = 2  #: adaptation frozen
    UNFREEZE = 3  #: adaptation resumed
    REFUSED_AUTH = 8  #: refused: the MAC did not verify
    REFUSED_STALE = 9  #: refused: the freshness value was not newer
    REFUSED_VALUE = 10  #: refused: a value outside [c_min, c_max], an unknown command, a bad frame
