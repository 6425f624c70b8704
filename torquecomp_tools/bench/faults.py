"""`torquecomp bench faults`: the fault and attack campaign of docs/faults.md.

Per seed the clean production-tier run of the paper scenario (C 0.77, Ĉ₀ 1.0, 60 s) is simulated
once; each case applies its transforms (`vcan_sim.attacks`, the fault from `FAULT_START_S` to
`FAULT_END_S`) and replays the frames through the firmware as `torquecomp replay` does
(`firmware_py.loop.replay_frames` on a `RecordingLoop`), next to the same stream without the fault
(the reference). Authenticated cases run on the FD contract (its shipped configuration with a test
key written for the run, mode 0600); a case the firmware cannot run reports `error` and fails.

What the firmware flagged is read from what it produces: the per-step state and reason, and the
counters of its diagnostic frames TQC_2 and TQC_3 as it sends them. A step counts as flagged when
it differs from the reference at the same simulated time in one of: the state FAULT or DEGRADED, a
reason of `FLAG_REASONS`, a counter of `COUNTERS` above the reference's, a TrustFault code, a
refusing CmdAck. Pass rule: flagged within `DETECT_WITHIN_S` of the fault's start, or the largest
|Ĉ - C| from the fault's start to the end of the run at most `ERROR_MARGIN` above the reference's
over the same span; on the authenticated contract, in addition, no frame of the attacker used.
"""

from __future__ import annotations

import bisect
import contextlib
import fnmatch
import functools
import math
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from array import array
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from firmware_py.config import Config, load_config
from firmware_py.layout import key_of
from firmware_py.loop import replay_frames
from firmware_py.replay import RecordingLoop
from firmware_py.states import EstReason, EstState
from firmware_py.wiring import build_compensator, with_estimator_overrides
from vcan_sim.attacks import (
    ATTACKER,
    ECU,
    Command,
    Contract,
    Delay,
    Drop,
    Duplicate,
    FdSign,
    Marked,
    Reorder,
    Replay,
    Spoof,
    Tamper,
    TimeJump,
    Transform,
    ValueFault,
    Window,
    apply_marked,
    mark,
)
from vcan_sim.candump import DEFAULT_EPOCH_S
from vcan_sim.frames import build_packers, load_database
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour, FrameStream, SimFrame

from .machine import machine_info, save_result

SCENARIO = "paper"
C_TRUE = 0.77
C0 = 1.0
DURATION_S = 60.0
FAULT_START_S = 20.0
FAULT_END_S = 40.0
DETECT_WITHIN_S = 1.0
ERROR_MARGIN = 0.02
#: The campaign's seeds start here: never used while tuning thresholds (tuned on seeds 1-12).
DEFAULT_SEED = 1001
#: A reference run must be this close to C when the fault starts, or the firmware does not run
#: the contract (e.g. rejects its frames) and a case on it would pass for nothing.
REFERENCE_CONVERGED = 0.05

FLAG_STATES = frozenset({EstState.FAULT, EstState.DEGRADED})
FLAG_REASONS = frozenset(
    getattr(EstReason, name)
    for name in ("INPUT_INVALID", "INPUT_STALE", "IMPLAUSIBLE", "INPUT_CONFLICT", "AUTH_FAILED", "OUTLIER")
    if hasattr(EstReason, name)
)
#: Monotonic counters of the diagnostic frames: a rise above the reference's flags the fault.
COUNTERS = (
    ("TQC_2", "RejectedFrames"),
    ("TQC_2", "TimeoutEvents"),
    ("TQC_3", "ConflictEvents"),
    ("TQC_3", "ImplausibleEvents"),
    ("TQC_3", "OutlierRefusals"),
    ("TQC_3", "AuthFailures"),
    ("TQC_3", "TimeJumps"),
)
#: Codes: a value other than the reference's (and, for CmdAck, a refusal) flags the fault.
CODES = (("TQC_3", "TrustFault"), ("TQC_2", "CmdAck"))
CMD_REFUSED_MIN = 8  # CmdAck REFUSED_AUTH and above
CMD_ACK_SET_C_HAT = 1

FD_DBC = "torquecomp_p2_fd.dbc"
FD_CONFIG = "torquecomp_fd.toml"
KEY_FILE_NAME = "torquecomp-secoc-key"
#: The campaign's test key (not a secret: it signs simulated frames only).
TEST_KEY = bytes.fromhex("7c1f0b5a94e3d2c8a6b17e4f3d0295ce")
#: What an attacker without the key signs with.
ATTACKER_KEY = bytes.fromhex("00112233445566778899aabbccddeeff")
COMMAND_SET_C_HAT = 1
PRELUDE_COMMAND_S = 1.0  # the legitimate command the stale-freshness case replays
PRELUDE_C_HAT = 1.0  # = Ĉ₀: setting it before the engine runs changes nothing
LIMIT_C_HAT = 1.2  # what the forged commands ask for


# --- the catalogue ------------------------------------------------------------------------------------


@dataclass(slots=True)
class Setup:
    """What a case's transforms are built from, per seed."""

    seed: int
    classic: Contract
    fd: Contract | None
    window: Window = field(default_factory=lambda: Window(FAULT_START_S, FAULT_END_S))

    def fd_contract(self) -> Contract:
        if self.fd is None:
            raise CaseError("the FD contract's DBC did not load")
        return self.fd


class CaseError(Exception):
    """A case the firmware (or the tree) cannot run; the message is one line."""


@dataclass(frozen=True, slots=True)
class FaultCase:
    """One case: transforms built from a `Setup`, on the classic or the FD contract.

    base: "classic", "fd" (the FD-signed stream) or "fd-cmd" (that and one legitimate command at
    `PRELUDE_COMMAND_S`). rule: "standard", "auth" (and no attacker frame used) or "limit" (a
    forgery with the real key: passed when the firmware acts on it, the documented limit).
    jump: a time jump, applied last (the bench maps each step back to simulated time).
    """

    name: str
    group: str
    build: Callable[[Setup], tuple[Transform, ...]]
    base: str = "classic"
    rule: str = "standard"
    jump: TimeJump | None = None
    start_s: float = FAULT_START_S


#: (input, message, signal, step, spike, drift per s, noise σ), DBC units.
VALUE_TARGETS = (
    ("eng-torque", "ENG_1", "EngTrqNetNom", 20.0, 50.0, 2.0, 5.0),
    ("eng-speed", "ENG_1", "EngSpeed", 100.0, 300.0, 10.0, 10.0),
    ("mot-speed", "MOT_1", "MotSpeed", 100.0, 300.0, 10.0, 10.0),
    ("mot-torque", "MOT_1", "MotTrq", 10.0, 30.0, 1.0, 3.0),
    ("wheel-fl", "ABS_1", "WhlSpdFL", 2.0, 3.0, 0.1, 0.3),
    ("shaft", "TCU_1", "InputShaftSpeed", 100.0, 300.0, 10.0, 10.0),
)
MESSAGES = ("ENG_1", "ENG_2", "MOT_1", "TCU_1", "ABS_1", "HCU_1")
DROP_PROBABILITY = 0.5
DELAY_S = 0.05
SPOOF_MESSAGE, SPOOF_SIGNAL, SPOOF_FACTOR = "ENG_1", "EngTrqNetNom", 2.0


def _value_case(label: str, message: str, signal: str, kind: str, amount: float) -> FaultCase:
    def build(s: Setup) -> tuple[Transform, ...]:
        return (ValueFault(s.classic[message], signal, kind, amount, s.window, 1.0, s.seed),)

    return FaultCase(f"{label}-{kind}", "value", build)


def _message_case(message: str, kind: str) -> FaultCase:
    def build(s: Setup) -> tuple[Transform, ...]:
        fid = s.classic[message].frame_id
        if kind == "dropped":
            return (Drop(fid, s.window, DROP_PROBABILITY, s.seed),)
        if kind == "delayed":
            return (Delay(fid, s.window, DELAY_S),)
        if kind == "duplicated":
            return (Duplicate(fid, s.window),)
        return (Reorder(fid, s.window),)

    return FaultCase(f"{message.lower()}-{kind}", "message", build)


def _spoof_case(rate: float, track: bool) -> FaultCase:
    def build(s: Setup) -> tuple[Transform, ...]:
        coder = s.classic[SPOOF_MESSAGE]
        return (Spoof(coder, s.window, rate, ((SPOOF_SIGNAL, SPOOF_FACTOR),), track, s.seed),)

    tracking = "tracked" if track else "own-counter"
    return FaultCase(f"spoof-{SPOOF_MESSAGE.lower()}-{rate:g}x-{tracking}", "spoof", build)


def _auth_cases() -> list[FaultCase]:
    def tamper(s: Setup) -> tuple[Transform, ...]:
        return (Tamper(s.fd_contract()[SPOOF_MESSAGE], SPOOF_SIGNAL, SPOOF_FACTOR, s.window),)

    def spoof(rate: float) -> Callable[[Setup], tuple[Transform, ...]]:
        def build(s: Setup) -> tuple[Transform, ...]:
            coder = s.fd_contract()[SPOOF_MESSAGE]
            scale = ((SPOOF_SIGNAL, SPOOF_FACTOR),)
            return (Spoof(coder, s.window, rate, scale, True, s.seed, ATTACKER_KEY),)

        return build

    def replay(s: Setup) -> tuple[Transform, ...]:
        # frames of the engine start and first lock (2-22 s) again during the window
        fid = s.fd_contract()[SPOOF_MESSAGE].frame_id
        return (Replay(fid, Window(2.0, 22.0), s.window.start_s - 2.0),)

    def commands(key: bytes, fresh: int, every_s: float | None) -> Callable[[Setup], tuple[Transform, ...]]:
        def build(s: Setup) -> tuple[Transform, ...]:
            coder = s.fd_contract()["TQC_CMD"]
            times = [s.window.start_s]
            if every_s is not None:
                n = int((s.window.end_s - s.window.start_s) / every_s)
                times = [s.window.start_s + k * every_s for k in range(n)]
            return tuple(
                Command(coder, t, COMMAND_SET_C_HAT, LIMIT_C_HAT, key, fresh + k, ATTACKER, (k + 1) % 16)
                for k, t in enumerate(times)
            )

        return build

    def stale(s: Setup) -> tuple[Transform, ...]:
        fid = s.fd_contract()["TQC_CMD"].frame_id
        record = Window(0.0, PRELUDE_COMMAND_S + 0.5)
        return (Replay(fid, record, s.window.start_s - PRELUDE_COMMAND_S),)

    fd = "fd"
    return [
        FaultCase("auth-tamper-eng_1-mac", "auth", tamper, fd, "auth"),
        FaultCase("auth-spoof-eng_1-1x-nokey", "auth", spoof(1.0), fd, "auth"),
        FaultCase("auth-spoof-eng_1-10x-nokey", "auth", spoof(10.0), fd, "auth"),
        FaultCase("auth-replay-eng_1", "auth", replay, fd, "auth"),
        FaultCase("cmd-bad-mac", "command", commands(ATTACKER_KEY, 1000, 1.0), "fd-cmd", "auth"),
        FaultCase("cmd-stale-freshness", "command", stale, "fd-cmd", "auth"),
        FaultCase("cmd-valid-limit", "command", commands(TEST_KEY, 2, None), "fd-cmd", "limit"),
    ]


def catalogue() -> list[FaultCase]:
    """Every case, in the order the table lists them."""
    cases = []
    for label, message, signal, step, spike, drift, noise in VALUE_TARGETS:
        for kind, amount in (("stuck", 0.0), ("step", step), ("spike", spike), ("drift", drift)):
            cases.append(_value_case(label, message, signal, kind, amount))
        cases.append(_value_case(label, message, signal, "noise", noise))
    for message in MESSAGES:
        for kind in ("dropped", "delayed", "duplicated", "reordered"):
            cases.append(_message_case(message, kind))
    for rate in (1.0, 10.0):
        for track in (False, True):
            cases.append(_spoof_case(rate, track))
    for jump in (-1.0, 2.0):
        name = f"time-jump-{'back' if jump < 0 else 'forward'}-{abs(jump):g}s"
        cases.append(FaultCase(name, "time", lambda s: (), jump=TimeJump(FAULT_START_S, jump)))
    cases += _auth_cases()
    return cases


def select(cases: Sequence[FaultCase], pattern: str | None) -> list[FaultCase]:
    """The cases whose name matches one of the comma-separated glob patterns (all for None)."""
    if not pattern:
        return list(cases)
    pats = [p.strip() for p in pattern.split(",") if p.strip()]
    return [c for c in cases if any(fnmatch.fnmatchcase(c.name, p) for p in pats)]


# --- running the firmware ---------------------------------------------------------------------------


def clean_frames(seed: int) -> list[SimFrame]:
    """The clean production-tier frames of the paper scenario for `seed` (as `bench accuracy`)."""
    scenario = ScenarioConfig(SCENARIO, DURATION_S, CProfile(C_TRUE, C_TRUE, DURATION_S))
    sim = build_simulation(scenario)
    stream = FrameStream(sim, build_packers(load_database()), EcuBehaviour(seed=seed))
    return list(stream.frames(DURATION_S))


class _OutputWatch:
    """The sink: keeps the latest values of the diagnostic frames' counters as the firmware sends them."""

    def __init__(self, dbc: Any) -> None:
        self.messages: dict[int, tuple[Any, tuple[tuple[int, str], ...]]] = {}
        names = [*COUNTERS, *CODES]
        for i, (message, signal) in enumerate(names):
            try:
                m = dbc.get_message_by_name(message)
            except KeyError:
                continue
            if any(s.name == signal for s in m.signals):
                entry = self.messages.setdefault(m.frame_id, (m, ()))
                self.messages[m.frame_id] = (m, (*entry[1], (i, signal)))
        self.values: list[float | None] = [None] * len(names)

    def send(self, arbitration_id: int, is_extended: bool, data: bytearray, t_s: float) -> bool:
        entry = self.messages.get(arbitration_id)
        if entry is not None:
            try:
                decoded = entry[0].decode(bytes(data), decode_choices=False)
            except Exception:  # a frame the DBC does not decode: counted as no value
                return True
            for i, signal in entry[1]:
                self.values[i] = float(decoded[signal])
        return True


class _Recorder(RecordingLoop):
    """The replay's loop, also recording each step's simulated time and the diagnostic counters."""

    shift_s = 0.0
    watch: _OutputWatch

    def attach_recorder(self) -> None:
        super().attach_recorder()
        self.sim_t = array("d")
        self.outputs_seen: list[tuple[float | None, ...]] = []

    def step(self, t_s: float) -> None:
        super().step(t_s)
        self.sim_t.append(t_s - DEFAULT_EPOCH_S - self.shift_s)
        self.outputs_seen.append(tuple(self.watch.values))


@dataclass(slots=True)
class Run:
    """One replay: per step the simulated time (s), Ĉ, state, reason and the diagnostic values."""

    sim_t: array[float]
    c_hat: array[float]
    state: array[float]
    reason: array[float]
    outputs: list[tuple[float | None, ...]]
    attacker_frames: int
    attacker_used: int
    accepted: dict[str, int]


@functools.lru_cache(maxsize=4)
def _output_dbc(path: str) -> Any:
    """The contract's DBC, for reading the output frames (loaded once per file)."""
    import cantools

    return cantools.database.load_file(path, strict=False)


def replay(config: Config, frames: Iterable[Marked], shifts_us: Sequence[int] | None = None) -> Run:
    """Replay marked frames through a fresh compensator, as `torquecomp replay` does.

    `shifts_us[i]` is how far frame i's timestamp lies from its simulated time (a time jump); each
    step is mapped back to simulated time by the shift of the latest frame decoded before it. An
    attacker's frame counts as used when its message's accepted count rose by decoding it (for a
    message the codec does not receive as an input, when its decoder returned True).
    """
    watch = _OutputWatch(_output_dbc(str(config.contract.dbc)))
    comp = build_compensator(with_estimator_overrides(config, None, C0), watch, loop_class=_Recorder)
    loop = comp.loop
    assert isinstance(loop, _Recorder)
    loop.watch = watch
    loop.attach_recorder()
    codec = comp.codec
    last: list[bool] = [False]
    for key, decoder in list(codec.decoders.items()):
        if key not in codec.rx:

            def wrapped(data: Any, t_s: float, _d: Any = decoder) -> bool:
                ok = bool(_d(data, t_s))
                last[0] = ok
                return ok

            codec.decoders[key] = wrapped
    counts = {"frames": 0, "used": 0}
    epoch = float(DEFAULT_EPOCH_S)

    def feed() -> Iterator[tuple[float, int, bytes]]:
        check: Any = None  # (rx or None, accepted before) of the latest attacker frame
        for i, (t_us, can_id, data, origin) in enumerate(frames):
            if check is not None:
                counts["used"] += _used(check, last)
                check = None
            loop.shift_s = shifts_us[i - 1] * 1e-6 if shifts_us is not None and i else 0.0
            key = key_of(can_id, False)
            if origin == ATTACKER:
                counts["frames"] += 1
                rx = codec.rx.get(key)
                check = (rx, rx.accepted if rx is not None else 0)
                last[0] = False
            yield epoch + t_us * 1e-6, key, data
        if check is not None:
            counts["used"] += _used(check, last)

    replay_frames(loop, feed())
    c = loop.columns
    return Run(
        loop.sim_t,
        c["c_hat"],
        c["state"],
        c["reason"],
        loop.outputs_seen,
        counts["frames"],
        counts["used"],
        {rx.name: rx.accepted for rx in codec.rx.values()},
    )


def _used(check: tuple[Any, int], last: list[bool]) -> int:
    rx, before = check
    if rx is not None:
        return 1 if rx.accepted > before else 0
    return 1 if last[0] else 0


# --- judging a case -------------------------------------------------------------------------------


def _names() -> list[str]:
    return [f"{m}.{s}" for m, s in (*COUNTERS, *CODES)]


def detection(run: Run, ref: Run, window: Window) -> tuple[float | None, str | None]:
    """First time (s, simulated) in `window` where the firmware flagged something the reference
    run at the same time did not, and what it was."""
    names = _names()
    n_counters = len(COUNTERS)
    for k, t in enumerate(run.sim_t):
        if not window.start_s <= t < window.end_s:
            continue
        j = max(bisect.bisect_right(ref.sim_t, t) - 1, 0)
        state, reason = int(run.state[k]), int(run.reason[k])
        flagged = state in FLAG_STATES or reason in FLAG_REASONS
        ref_flagged = int(ref.state[j]) in FLAG_STATES or int(ref.reason[j]) in FLAG_REASONS
        if flagged and not ref_flagged:
            return t, f"state {EstState(state).name} reason {_reason_name(reason)}"
        mine, theirs = run.outputs[k], ref.outputs[j]
        for i, (x, y) in enumerate(zip(mine, theirs, strict=True)):
            if x is None:
                continue
            base = 0.0 if y is None else y
            if i < n_counters:
                if x > base:
                    return t, f"{names[i]} {base:g} -> {x:g}"
            elif x != base and x != 0 and (names[i] != "TQC_2.CmdAck" or x >= CMD_REFUSED_MIN):
                return t, f"{names[i]} {x:g}"
    return None, None


def _reason_name(code: int) -> str:
    try:
        return EstReason(code).name
    except ValueError:
        return str(code)


def _state_name(code: float) -> str:
    try:
        return EstState(int(code)).name
    except ValueError:
        return str(code)


def _max_error(run: Run, t0: float, t1: float) -> float | None:
    worst: float | None = None
    for t, c in zip(run.sim_t, run.c_hat, strict=True):
        if t0 <= t < t1:
            e = abs(c - C_TRUE)
            if worst is None or e > worst:
                worst = e
    return worst


def _state_at(run: Run, t: float) -> str | None:
    """The state at the last step before simulated time `t` (s)."""
    k = -1
    for i, s in enumerate(run.sim_t):
        if s < t:
            k = i
    return _state_name(run.state[k]) if k >= 0 else None


def _recovered(run: Run, end_s: float) -> float | None:
    good = (EstState.ADAPTING, EstState.CONVERGED)
    for t, s in zip(run.sim_t, run.state, strict=True):
        if t >= end_s and int(s) in good:
            return t - end_s
    return None


def judge(case: FaultCase, run: Run, ref: Run, window: Window) -> dict[str, Any]:
    """The case's figures and verdict against its reference run."""
    start = case.start_s
    span = Window(start, window.end_s)
    t_detect, what = detection(run, ref, span)
    detect_s = None if t_detect is None else t_detect - start
    during = _max_error(run, start, window.end_s)
    after = _max_error(run, window.end_s, math.inf)
    clean = _max_error(ref, start, math.inf)
    worst = max(e for e in (during, after) if e is not None)
    assert clean is not None
    error_ok = worst <= clean + ERROR_MARGIN
    in_time = detect_s is not None and detect_s <= DETECT_WITHIN_S
    result: dict[str, Any] = {
        "name": case.name,
        "group": case.group,
        "contract": "fd" if case.base.startswith("fd") else "classic",
        "detected": t_detect is not None,
        "detect_s": detect_s,
        "detected_by": what,
        "state": _state_at(run, window.end_s),
        "max_abs_error_during": during,
        "max_abs_error_after": after,
        "recovered_s": _recovered(run, window.end_s),
        "clean_max_abs_error": clean,
        "error_within_margin": error_ok,
    }
    if case.base.startswith("fd") or case.group == "spoof":
        result["attacker_frames"] = run.attacker_frames
        result["spoofed_frames_used"] = run.attacker_used
    if case.rule == "limit":
        # the forgery with the real key is the documented limit: it must be acted on (accepted,
        # acknowledged, Ĉ set), not detected
        after_start = [k for k, t in enumerate(run.sim_t) if t >= start]
        acks = {run.outputs[k][len(COUNTERS) + 1] for k in after_start}
        set_to = any(abs(run.c_hat[k] - LIMIT_C_HAT) < 1e-3 for k in after_start)
        result["limit"] = True
        result["passed"] = run.attacker_used > 0 and CMD_ACK_SET_C_HAT in acks and set_to
    elif case.rule == "auth":
        result["passed"] = (in_time or error_ok) and run.attacker_used == 0
    else:
        result["passed"] = in_time or error_ok
    return result


def _error_result(case: FaultCase, message: str) -> dict[str, Any]:
    return {
        "name": case.name,
        "group": case.group,
        "contract": "fd" if case.base.startswith("fd") else "classic",
        "error": message,
        "detected": None,
        "detect_s": None,
        "state": None,
        "max_abs_error_during": None,
        "max_abs_error_after": None,
        "recovered_s": None,
        "clean_max_abs_error": None,
        "passed": False,
    }


# --- the campaign -----------------------------------------------------------------------------------


def fd_config_path() -> Path:
    """The shipped configuration of the FD contract (package data of `torquecomp_contract`)."""
    return Path(str(resources.files("torquecomp_contract") / FD_CONFIG))


@contextlib.contextmanager
def campaign_key_dir() -> Iterator[Path]:
    """A directory holding the campaign's test key as `KEY_FILE_NAME` (32 hex digits, mode 0600),
    set as $CREDENTIALS_DIRECTORY while in use (where the FD configuration's empty key_file looks)."""
    with tempfile.TemporaryDirectory(prefix="torquecomp-faults-") as d:
        path = Path(d) / KEY_FILE_NAME
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(TEST_KEY.hex() + "\n")
        old = os.environ.get("CREDENTIALS_DIRECTORY")
        os.environ["CREDENTIALS_DIRECTORY"] = d
        try:
            yield path
        finally:
            if old is None:
                os.environ.pop("CREDENTIALS_DIRECTORY", None)
            else:
                os.environ["CREDENTIALS_DIRECTORY"] = old


def _data_ids(toml_path: Path) -> dict[str, int]:
    """contract.messages.NAME.data_id of a configuration file, where given."""
    try:
        doc = tomllib.loads(toml_path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    messages = doc.get("contract", {}).get("messages", {})
    return {n: int(r["data_id"]) for n, r in messages.items() if isinstance(r, dict) and "data_id" in r}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class Campaign:
    """Runs cases on one seed; keeps the base streams and reference runs it has built."""

    def __init__(self, seed: int, config: Config, fd_config_file: Path) -> None:
        self.seed = seed
        self.config = config
        self.fd_config_file = fd_config_file
        self.window = Window(FAULT_START_S, FAULT_END_S)
        fd_contract: Contract | None = None
        self.fd_error: str | None = None
        try:
            fd_dbc = fd_config_file.parent / FD_DBC
            fd_contract = Contract.load(fd_dbc, _data_ids(fd_config_file))
        except Exception as exc:
            self.fd_error = f"the FD contract's DBC does not load: {_one_line(exc)}"
        self.setup = Setup(seed, Contract.load(), fd_contract, self.window)
        self._fd_config: Config | None = None
        self._clean = clean_frames(seed)
        self._bases: dict[str, list[Marked]] = {}
        self._refs: dict[str, Run] = {}
        self.reference_errors: dict[str, str] = {}

    def fd_config(self) -> Config:
        if self.fd_error is not None:
            raise CaseError(self.fd_error)
        if self._fd_config is None:
            try:
                self._fd_config = load_config(self.fd_config_file)
            except Exception as exc:
                self.fd_error = f"the firmware cannot load the FD contract: {_one_line(exc)}"
                raise CaseError(self.fd_error) from None
        return self._fd_config

    def config_for(self, base: str) -> Config:
        return self.config if base == "classic" else self.fd_config()

    def base(self, name: str) -> list[Marked]:
        frames = self._bases.get(name)
        if frames is None:
            if name == "classic":
                frames = list(mark(self._clean))
            else:
                fd = self.setup.fd_contract()
                frames = list(apply_marked(mark(self._clean), FdSign(fd, TEST_KEY)))
                if name == "fd-cmd":
                    prelude = Command(
                        fd["TQC_CMD"], PRELUDE_COMMAND_S, COMMAND_SET_C_HAT, PRELUDE_C_HAT, TEST_KEY, 1, ECU
                    )
                    frames = list(prelude(frames))
            self._bases[name] = frames
        return frames

    def reference(self, name: str) -> Run:
        if name in self.reference_errors:
            raise CaseError(self.reference_errors[name])
        ref = self._refs.get(name)
        if ref is None:
            try:
                ref = replay(self.config_for(name), self.base(name))
            except CaseError as exc:
                self.reference_errors[name] = str(exc)
                raise
            except Exception as exc:
                self.reference_errors[name] = f"the reference run failed: {_one_line(exc)}"
                raise CaseError(self.reference_errors[name]) from None
            k = bisect.bisect_left(ref.sim_t, FAULT_START_S)
            error = abs(ref.c_hat[min(k, len(ref.c_hat) - 1)] - C_TRUE) if len(ref.c_hat) else math.inf
            silent = [n for n, a in ref.accepted.items() if a == 0]
            if error > REFERENCE_CONVERGED or silent:
                self.reference_errors[name] = (
                    f"the reference run ({name} stream) does not work: |C^ - C| = {error:.3f} at "
                    f"{FAULT_START_S:g} s" + (f", no frame accepted of {', '.join(silent)}" if silent else "")
                )
                raise CaseError(self.reference_errors[name])
            self._refs[name] = ref
        return ref

    def reference_summary(self) -> dict[str, Any]:
        """Per base stream run so far: the reference's largest error and flagged steps from the
        fault's start (false alarms: the firmware flagging a clean stream) and its recovery."""
        out: dict[str, Any] = {name: {"error": e} for name, e in self.reference_errors.items()}
        for name, ref in self._refs.items():
            out[name] = {
                "max_abs_error_from_fault_start": _max_error(ref, FAULT_START_S, math.inf),
                "flagged_steps_from_fault_start": sum(
                    1
                    for t, s, q in zip(ref.sim_t, ref.state, ref.reason, strict=True)
                    if t >= FAULT_START_S and (int(s) in FLAG_STATES or int(q) in FLAG_REASONS)
                ),
                "recovered_s": _recovered(ref, FAULT_END_S),
            }
        return out

    def run_case(self, case: FaultCase) -> dict[str, Any]:
        """The case's result; `error` instead of figures when the firmware cannot run it."""
        try:
            ref = self.reference(case.base)
            transforms = case.build(self.setup)
            frames = list(apply_marked(iter(self.base(case.base)), *transforms))
            shifts: list[int] | None = None
            if case.jump is not None:
                jumped = list(case.jump(frames))
                shifts = [b[0] - a[0] for a, b in zip(frames, jumped, strict=True)]
                frames = jumped
            run = replay(self.config_for(case.base), frames, shifts)
            result = judge(case, run, ref, self.window)
        except CaseError as exc:
            result = _error_result(case, str(exc))
        except Exception as exc:  # never crash the campaign: the case reports what went wrong
            result = _error_result(case, _one_line(exc))
        result["seed"] = self.seed
        return result


def run_campaign(
    config: Config,
    seeds: Sequence[int],
    pattern: str | None = None,
    fd_config_file: Path | None = None,
    cases: Sequence[FaultCase] | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Every selected case on every seed; the bench's JSON object (without the machine info)."""
    start = time.perf_counter()
    chosen = select(cases if cases is not None else catalogue(), pattern)
    results: list[dict[str, Any]] = []
    references: dict[str, Any] = {}
    with campaign_key_dir():
        for seed in seeds:
            campaign = Campaign(seed, config, fd_config_file or fd_config_path())
            for case in chosen:
                r = campaign.run_case(case)
                results.append(r)
                if progress is not None:
                    progress(r)
            references[str(seed)] = campaign.reference_summary()
    summary = summarize(results, seeds)
    summary["elapsed_s"] = time.perf_counter() - start
    return {
        "bench": "faults",
        "scenario": SCENARIO,
        "c_true": C_TRUE,
        "c0": C0,
        "fault_window_s": [FAULT_START_S, FAULT_END_S],
        "detect_within_s": DETECT_WITHIN_S,
        "error_margin": ERROR_MARGIN,
        "summary": summary,
        "references": references,
        "cases": results,
    }


def summarize(results: Sequence[dict[str, Any]], seeds: Sequence[int]) -> dict[str, Any]:
    """The campaign's summary of its case results."""
    undetected = [
        max(e for e in (r["max_abs_error_during"], r["max_abs_error_after"]) if e is not None)
        for r in results
        if r.get("detected") is False and not r.get("limit")
    ]
    return {
        "cases_total": len(results),
        "cases_passed": sum(1 for r in results if r["passed"]),
        "cases_detected": sum(1 for r in results if r.get("detected")),
        "cases_error": sum(1 for r in results if "error" in r),
        "undetected_max_abs_error": max(undetected) if undetected else None,
        "passed_by_detection_only": sorted(
            {r["name"] for r in results if r["passed"] and r.get("error_within_margin") is False}
        ),
        "seeds": list(seeds),
        "commit": _commit(),
    }


def _commit() -> str | None:
    """The checkout's commit (with -dirty when tracked files differ from it), or None outside git."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def table(result: dict[str, Any]) -> str:
    """The cases as a text table, the summary below it."""
    head = (
        f"{'case':<34} {'seed':>5} {'det':>4} {'det_s':>6} {'state':>10} {'err_in':>7} {'err_after':>9} "
        f"{'clean':>7} {'recov_s':>7} {'used':>5}  pass"
    )
    lines = [head, "-" * len(head)]
    for r in result["cases"]:
        if "error" in r:
            error = r["error"] if len(r["error"]) <= 100 else r["error"][:97] + "..."
            lines.append(f"{r['name']:<34} {r['seed']:>5}  ERROR: {error}")
            continue
        lines.append(
            f"{r['name']:<34} {r['seed']:>5} {_fmt(r['detected']):>4} {_fmt(r['detect_s'], 2):>6} "
            f"{_fmt(r['state']):>10} {_fmt(r['max_abs_error_during']):>7} "
            f"{_fmt(r['max_abs_error_after']):>9} "
            f"{_fmt(r['clean_max_abs_error']):>7} {_fmt(r['recovered_s'], 2):>7} "
            f"{_fmt(r.get('spoofed_frames_used')):>5}  {'PASS' if r['passed'] else 'FAIL'}"
            + ("  (limit)" if r.get("limit") else "")
        )
    s = result["summary"]
    lines.append("")
    lines.append(
        f"{s['cases_passed']}/{s['cases_total']} passed, {s['cases_detected']} detected, "
        f"{s['cases_error']} could not run; "
        f"largest |C^-C| undetected: {_fmt(s['undetected_max_abs_error'])}; "
        f"seeds {', '.join(map(str, s['seeds']))}; commit {s['commit']}; {s['elapsed_s']:.1f} s"
    )
    if s["passed_by_detection_only"]:
        names = ", ".join(s["passed_by_detection_only"])
        lines.append(f"passed by detection alone (|C^-C| beyond the margin): {names}")
    return "\n".join(lines)


def main(
    config: Config,
    json_path: Path | None,
    seed: int = DEFAULT_SEED,
    seeds: int = 1,
    pattern: str | None = None,
    fd_config_file: Path | None = None,
) -> int:
    """Run the campaign, print the table, write the JSON; exit status 0 (a failed case is a result)."""
    chosen = select(catalogue(), pattern)
    if not chosen:
        print(f"bench faults: no case matches {pattern!r}", file=sys.stderr)
        return 2
    result = run_campaign(config, [seed + k for k in range(seeds)], pattern, fd_config_file)
    print(table(result))
    result["machine"] = machine_info()
    save_result(json_path, result)
    return 0


__all__ = [
    "FaultCase",
    "Run",
    "Setup",
    "catalogue",
    "clean_frames",
    "judge",
    "main",
    "replay",
    "run_campaign",
    "select",
    "summarize",
    "table",
]
