"""Input monitoring per message: frames that look sent by two nodes, and distrust after it.

A forged frame with a valid checksum and a plausible counter is invisible to the per-frame
checks; what gives a second sender away is the pattern its frames make with the real ones. The
generated decoders (`firmware_py.codegen`) watch every frame that passed its checksum and report
evidence here:

- ``RATE``: the generic cell rate algorithm per message (GCRA, the virtual scheduling of ITU-T
  I.371; a token bucket in another form): frames may come every cycle / (1 + `rate_tolerance`)
  and up to `rate_burst_frames` + 1 at once; an earlier frame is evidence. A sender at the
  nominal rate with jitter, or frames handed over together after a stall of up to
  `rate_burst_frames` cycles, never trips it; a second sender at the same rate does within
  about ten cycles, one at ten times the rate at once.
- ``COUNTER_TWO_SENDERS``: a counter that repeats the previous one right after that one was the
  successor of its own predecessor (c, c+1, c+1): what a second sender that sends "the real
  counter + 1" makes of every real frame. A stuck counter repeats too, but makes this pattern
  once, not on every frame.
- ``COUNTER_INTERLEAVED``: a counter that is not the successor of the previous one but is the
  successor of the one before (a, x, a+1): two independent sequences on one identifier. One
  swapped pair of frames makes it once.

Each event adds 1 to the message's evidence score, which decays with time constant
`conflict_memory_s`; at `conflict_evidence` the message is distrusted: its frames are rejected
(reason ``conflict``), its inputs are invalid (the estimator goes to FAULT with reason
INPUT_CONFLICT), until `distrust_quiet_s` has passed without evidence. A frame that fails
authentication (`firmware_py.secoc`) distrusts its message at once, with reason AUTH_FAILED.

Each distrust episode is counted once (`episodes`, and by kind in `conflict_events` and
`auth_failures`, TQC_3) and remembered in `last_message`/`last_code` for the daemon's log line.
Nothing here runs per frame on the common path: the decoders call in only with evidence.
"""

from __future__ import annotations

import math

from .config import ContractConfig
from .layout import RxMessage
from .states import EstReason, TrustFault

_INPUT_CONFLICT = int(EstReason.INPUT_CONFLICT)
_AUTH_FAILED = int(EstReason.AUTH_FAILED)

#: Evidence kinds the decoders report (index into `RxMessage.evidence`).
RATE = int(TrustFault.RATE)
COUNTER_INTERLEAVED = int(TrustFault.COUNTER_INTERLEAVED)
COUNTER_TWO_SENDERS = int(TrustFault.COUNTER_TWO_SENDERS)
AUTH_MAC = int(TrustFault.AUTH_MAC)
AUTH_FRESHNESS = int(TrustFault.AUTH_FRESHNESS)


class InputMonitor:
    """The evidence sink of one codec's decoders (see the module docstring).

    Attributes:
        episodes: distrust episodes of any kind so far.
        conflict_events: episodes with reason INPUT_CONFLICT.
        auth_failures: episodes with reason AUTH_FAILED.
        last_message: name of the message of the latest episode ("" before any).
        last_code: the `TrustFault` code that started the latest episode.
    """

    __slots__ = (
        "_distrusted",
        "auth_failures",
        "conflict_events",
        "episodes",
        "evidence_limit",
        "last_code",
        "last_message",
        "memory_s",
        "quiet_s",
        "until_s",
    )

    def __init__(self, contract: ContractConfig) -> None:
        self.evidence_limit = contract.conflict_evidence
        self.memory_s = contract.conflict_memory_s
        self.quiet_s = contract.distrust_quiet_s
        self.episodes = 0
        self.conflict_events = 0
        self.auth_failures = 0
        self.last_message = ""
        self.last_code = 0
        #: The latest end of any message's distrust, s (the timeout check's one test per step).
        self.until_s = -math.inf
        self._distrusted: list[RxMessage] = []  # every message ever distrusted (a few at most)

    def distrust_at(self, now_s: float) -> int:
        """The gravest `EstReason` value of the messages distrusted at `now_s` (0: none)."""
        gravest = 0
        for rx in self._distrusted:
            if now_s < rx.distrust_until_s and rx.distrust_reason > gravest:
                gravest = rx.distrust_reason
        return gravest

    def evidence(self, rx: RxMessage, t_s: float, code: int) -> None:
        """One event of two-sender evidence `code` on `rx` at receive time `t_s` (s)."""
        rx.evidence[code] += 1
        age = t_s - rx.evidence_t_s
        score = rx.evidence_score * math.exp(-age / self.memory_s) if age > 0.0 else rx.evidence_score
        score += 1.0
        rx.evidence_score = score
        if age > 0.0:
            rx.evidence_t_s = t_s
        if score >= self.evidence_limit:
            self._distrust(rx, t_s, _INPUT_CONFLICT, code)

    def auth_failed(self, rx: RxMessage, t_s: float, code: int) -> None:
        """A frame of `rx` failed authentication (`code`: AUTH_MAC or AUTH_FRESHNESS) at `t_s` (s)."""
        rx.evidence[code] += 1
        self._distrust(rx, t_s, _AUTH_FAILED, code)

    def _distrust(self, rx: RxMessage, t_s: float, reason: int, code: int) -> None:
        if not t_s < rx.distrust_until_s or reason > rx.distrust_reason:
            # a new episode (or a graver one within it): counted once
            rx.distrust_episodes += 1
            rx.distrust_reason = reason
            rx.distrust_code = code
            self.episodes += 1
            if reason == _AUTH_FAILED:
                self.auth_failures += 1
            else:
                self.conflict_events += 1
            self.last_message = rx.name
            self.last_code = code
        until = t_s + self.quiet_s
        if until > rx.distrust_until_s:
            rx.distrust_until_s = until
        if until > self.until_s:
            self.until_s = until
        if rx not in self._distrusted:
            self._distrusted.append(rx)

    def restart(self, rx: RxMessage) -> None:
        """Forget `rx`'s timing (after the receive times jumped back): bucket, evidence, distrust."""
        rx.tat = -math.inf
        rx.evidence_score = 0.0
        rx.evidence_t_s = -math.inf
        rx.distrust_until_s = -math.inf
        rx.distrust_reason = 0
        self.until_s = max((r.distrust_until_s for r in self._distrusted), default=-math.inf)
        rx.prev_counter = -1
        rx.last_counter = -1
