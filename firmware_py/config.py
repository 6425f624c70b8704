"""The typed configuration: one TOML file loaded into frozen dataclasses.

`load_config(path)` reads the file, checks every key against the dataclass that
holds it (unknown keys, missing keys, wrong types, physically meaningless values)
and raises `ConfigError` naming the file, the key, what was found and what was
expected. Nothing here reads the DBC; `firmware_py.codec.FrameCodec.from_contract`
checks the mapping against it. The shipped, commented example is `dbc/torquecomp.toml`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import stat
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from .errors import ConfigError
from .laws import LAWS
from .laws.params import LAW_PARAMS, EstimatorParams, LawParams
from .measurement import QUANTITY_UNITS
from .plausibility import PlausibilityParams
from .topology import CONVENTIONAL, EXTRA_INPUT_UNITS, P2_HYBRID
from .vehicle import VehicleParams

#: Units a mapped signal may carry in the DBC, with their conversion to SI.
#: "km/h" and "m/s" are tyre speeds, converted to wheel angular speed with the
#: configured wheel radius. "1" is dimensionless (flags, enumerations, counts).
SIGNAL_UNITS = ("rpm", "rad/s", "km/h", "m/s", "Nm", "1", "%")

#: Quantities the compensator transmits, with the SI unit of each.
OUTPUT_QUANTITIES: dict[str, str] = {
    "c_hat": "1",
    "compensated_torque_nm": "Nm",
    "state": "1",
    "reason": "1",
    "excitation": "1",
    "rejected_frames": "1",
    "timeout_events": "1",
    "overruns": "1",
    "adapt_periods": "1",
    "frozen": "1",
    "cmd_ack": "1",
    "conflict_events": "1",
    "implausible_events": "1",
    "outlier_refusals": "1",
    "auth_failures": "1",
    "time_jumps": "1",
    "trust_fault": "1",
}


#: The receive queue's largest bound, frames (two minutes of a full 1 Mbit/s bus): more is no bound.
MAX_RX_QUEUE_FRAMES = 1 << 20
#: The shortest save interval, s (one loop period: a shorter one would not save more often).
MIN_SAVE_INTERVAL_S = 0.01


@dataclass(frozen=True, slots=True)
class BusConfig:
    """python-can bus settings (passed explicitly; no can.conf, no environment)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 500_000
    #: Bound of the receive queue between the reader thread and the loop, frames.
    rx_queue_frames: int = 4096
    #: Time each received frame by the interface's own stamp (SocketCAN: the kernel's receive
    #: time; python-can's virtual bus: the send), converted to the monotonic clock, instead of the
    #: reader thread's dequeue time, which lags whenever the reader waits for the CPU. Only for
    #: socketcan and virtual, whose stamps are wall-clock; an implausible stamp falls back to the
    #: dequeue time and is counted.
    frame_timestamps: bool = True

    def __post_init__(self) -> None:
        if self.bitrate <= 0:
            raise ValueError("bitrate: must be positive (bit/s)")
        if not 16 <= self.rx_queue_frames <= MAX_RX_QUEUE_FRAMES:
            raise ValueError(f"rx_queue_frames: must lie in [16, {MAX_RX_QUEUE_FRAMES}] (frames)")


@dataclass(frozen=True, slots=True)
class SignalRef:
    """Where one quantity comes from (or goes to): a DBC message and signal, and its unit.

    SI value = (DBC physical value in `unit`, converted to SI) * scale + offset, or
    lookup[raw value] when a lookup table is given.
    `minimum`/`maximum` are optional plausibility limits in SI, on top of the DBC range.
    """

    message: str
    signal: str
    unit: str = "1"
    scale: float = 1.0
    offset: float = 0.0
    minimum: float = -math.inf
    maximum: float = math.inf
    #: For enumerations whose coding differs from ours: SI value = lookup[raw DBC value].
    lookup: tuple[float, ...] = ()
    #: A quantity computed from two signals: this signal's SI value times (`times`) or plus
    #: (`plus`) the SI value of another mapped input quantity, e.g. a torque sent as a percentage
    #: (unit "%") of a reference torque (`engine_torque_reference_nm`). "": none.
    times: str = ""
    plus: str = ""
    #: A state from a continuous signal: the quantity is 1 while the signal's SI value (after
    #: `unit`, `scale`, `offset`) is above this, else 0; e.g. the engine running from its speed,
    #: rad/s, for a car that sends no flag. None: the value itself.
    above: float | None = None

    def __post_init__(self) -> None:
        if self.unit not in SIGNAL_UNITS:
            raise ValueError(f"unit: must be one of {', '.join(SIGNAL_UNITS)}")
        if self.above is not None and not math.isfinite(self.above):
            raise ValueError("above: must be finite")
        if self.above is not None and (self.lookup or self.times or self.plus):
            raise ValueError("above: not together with lookup, times or plus")
        if self.scale == 0.0 or not math.isfinite(self.scale):
            raise ValueError("scale: must be finite and non-zero")
        if not self.minimum < self.maximum:
            raise ValueError("minimum: must be below maximum")
        if self.times and self.plus:
            raise ValueError("times: not together with plus (one combination per quantity)")


@dataclass(frozen=True, slots=True)
class MessageRule:
    """Per-message integrity overrides (`[contract.messages.NAME]`); empty strings mean the default."""

    profile: str = ""
    counter_signal: str = ""
    checksum_signal: str = ""
    #: Timeout as a multiple of the cycle time; 0 means the contract's default.
    timeout_multiple: float = 0.0
    #: Cycle time, s, for a message whose DBC has no GenMsgCycleTime; 0 means from the DBC.
    cycle_time_s: float = 0.0
    #: SecOC data ID of an authenticated message (0-65535); -1: its arbitration ID's low 16 bits.
    data_id: int = -1
    #: The bus the message is read on, as a multi-bus log names its channel (candump's can0,
    #: python-can's channel); "": any. A frame of its ID logged on another channel is not read.
    #: The daemon reads one bus: a channel other than [bus] channel is refused there.
    channel: str = ""

    def __post_init__(self) -> None:
        if not -1 <= self.data_id <= 0xFFFF:
            raise ValueError("data_id: must lie in [0, 65535] (or -1: from the arbitration ID)")
        if not (self.timeout_multiple == 0.0 or 1.0 <= self.timeout_multiple < math.inf):
            raise ValueError(
                "timeout_multiple: must be 0 (the contract's) or finite and at least 1 (cycle times)"
            )
        if not 0.0 <= self.cycle_time_s < math.inf:
            raise ValueError("cycle_time_s: must be 0 (from the DBC) or positive and finite (s)")


@dataclass(frozen=True, slots=True)
class AuthConfig:
    """`[contract.auth]`: authenticate every message that has the freshness and MAC signals
    (firmware_py.secoc, docs/security.md). The key is never in the configuration, only its file."""

    #: The key file (32 hex digits or 16 bytes, readable by the service's user only); "": the
    #: systemd credential $CREDENTIALS_DIRECTORY/torquecomp-secoc-key (LoadCredential=).
    key_file: str = ""
    freshness_signal: str = "SecOcFreshness"
    mac_signal: str = "SecOcMac"
    #: Sign the transmitted messages that have both signals, so that a consumer can verify C^.
    sign_outputs: bool = True

    def __post_init__(self) -> None:
        if "\0" in self.key_file:
            raise ValueError("key_file: must be a path without NUL characters")
        if not self.freshness_signal or not self.mac_signal:
            raise ValueError("freshness_signal: and mac_signal must name signals")


@dataclass(frozen=True, slots=True)
class CommandConfig:
    """`[contract.commands]`: the authenticated command frame (set C^, freeze, unfreeze)."""

    message: str
    command_signal: str = "Command"
    value_signal: str = "CHatCmd"
    #: Shortest interval between command frames, s: a faster sender is a conflict.
    min_interval_s: float = 0.1

    def __post_init__(self) -> None:
        if not self.message:
            raise ValueError("message: must name the command message")
        if not 0.001 <= self.min_interval_s <= 60.0:
            raise ValueError("min_interval_s: must lie in [0.001, 60] s")


@dataclass(frozen=True, slots=True)
class ContractConfig:
    """The bus contract: DBC, integrity rules, and the signal mapping."""

    dbc: Path
    inputs: Mapping[str, SignalRef]
    outputs: Mapping[str, SignalRef]
    profile: str = "torquecomp-crc8"
    #: Load the DBC strictly (cantools' strict mode); false for production DBCs that have
    #: overlapping signals or IDs with flag bits (firmware_py.dbcload).
    dbc_strict: bool = True
    counter_signal: str = "AliveCounter"
    checksum_signal: str = "Checksum"
    #: A message times out after this many cycle times without an accepted frame.
    timeout_multiple: float = 10.0
    #: A message is late after this many cycle times without an accepted frame: the estimator
    #: holds Ĉ (its last sample would otherwise be used again as if new) until it is current.
    late_multiple: float = 2.5
    #: Counter hysteresis: +1 per bad counter, -1 per good one, message invalid at this count.
    counter_fail_limit: int = 5
    #: Watch every message for a second sender (`firmware_py.monitor`); off only for logs whose
    #: receive times are not the bus's (resampled or merged), where the rate cannot be judged.
    monitor_inputs: bool = True
    #: Input monitoring: a message's frames may arrive this fraction
    #: faster than its cycle time allows, sustained ...
    rate_tolerance: float = 0.25
    #: ... and in bursts of up to this many frames (a reader thread or gateway delayed by this many
    #: cycles hands them over at once).
    rate_burst_frames: float = 5.0
    #: A message is distrusted at this much two-sender evidence (rate excess, interleaved counters,
    #: a counter repeated after its successor), each event decaying with `conflict_memory_s`.
    conflict_evidence: float = 3.0
    #: Time constant of the evidence's decay, s.
    conflict_memory_s: float = 1.0
    #: A distrusted message (conflict, failed authentication) stays invalid until this long after
    #: its latest evidence, s.
    distrust_quiet_s: float = 2.0
    messages: Mapping[str, MessageRule] = field(default_factory=dict)
    #: Authentication (`[contract.auth]`); None: no message is authenticated.
    auth: AuthConfig | None = None
    #: The command frame (`[contract.commands]`); None: no commands.
    commands: CommandConfig | None = None

    def __post_init__(self) -> None:
        if not 1.0 <= self.timeout_multiple < math.inf:
            raise ValueError("timeout_multiple: must be finite and at least 1 (cycle times)")
        if not 1.0 <= self.late_multiple <= self.timeout_multiple:
            raise ValueError("late_multiple: must lie in [1, timeout_multiple] (cycle times)")
        if self.counter_fail_limit < 1:
            raise ValueError("counter_fail_limit: must be at least 1")
        if not 0.0 <= self.rate_tolerance <= 10.0:
            raise ValueError("rate_tolerance: must lie in [0, 10] (a fraction of the nominal rate)")
        if not 1.0 <= self.rate_burst_frames <= 1000.0:
            raise ValueError("rate_burst_frames: must lie in [1, 1000] (frames)")
        if not 1.0 <= self.conflict_evidence <= 1000.0:
            raise ValueError("conflict_evidence: must lie in [1, 1000] (events)")
        for name in ("conflict_memory_s", "distrust_quiet_s"):
            if not 0.0 < getattr(self, name) <= 3600.0:
                raise ValueError(f"{name}: must lie in (0, 3600] s")


#: `LoopConfig.align_interpolation`'s choices.
ALIGN_INTERPOLATIONS = ("linear", "cubic")


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """The fixed-step loop."""

    #: Estimator step period, s.
    period_s: float = 0.01
    #: SCHED_FIFO priority of the loop's thread (1-99), 0 for normal scheduling. The reader and
    #: saver threads keep normal scheduling. Refused (no permission): a warning, normal scheduling.
    realtime_priority: int = 10
    #: How far behind the step the inputs are taken, all at one instant (`firmware_py.align`), s;
    #: 0: the longest cycle time of the messages carrying them. A car whose frames come at
    #: irregular gaps needs the longest gap (the instant must lie between a quantity's last two
    #: samples).
    align_delay_s: float = 0.0
    #: How the inputs are evaluated between their samples: "linear" (between the two around the
    #: instant) or "cubic" (the torques by the polynomial through the four around it, three in the
    #: newest gap, the speeds linear: for frames 20-40 ms apart, where linear interpolation
    #: attenuates a 2 Hz torque by 0.5 %; `firmware_py.align.CUBIC_GROUPS`).
    align_interpolation: str = "linear"

    def __post_init__(self) -> None:
        if self.align_interpolation not in ALIGN_INTERPOLATIONS:
            raise ValueError(f"align_interpolation: must be one of {', '.join(ALIGN_INTERPOLATIONS)}")
        if not 0.0005 <= self.period_s <= 1.0:
            raise ValueError("period_s: must be between 0.0005 and 1 s")
        if not 0.0 <= self.align_delay_s <= 0.5:
            raise ValueError("align_delay_s: must be 0 (the longest cycle time) or up to 0.5 s")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError("realtime_priority: must be 0 (off) or a SCHED_FIFO priority 1-99")


@dataclass(frozen=True, slots=True)
class PersistenceConfig:
    """Where and how often the learned state is saved."""

    path: Path = Path("torquecomp-state.bin")
    #: Save interval, s (also saved on shutdown).
    interval_s: float = 10.0
    enabled: bool = True

    def __post_init__(self) -> None:
        if not MIN_SAVE_INTERVAL_S <= self.interval_s < math.inf:
            raise ValueError(f"interval_s: must be finite and at least {MIN_SAVE_INTERVAL_S} (s)")


@dataclass(frozen=True, slots=True)
class Config:
    """Everything the program receives; built only by `load_config`."""

    source: Path
    bus: BusConfig
    contract: ContractConfig
    vehicle: VehicleParams
    estimator: EstimatorParams
    law_params: Mapping[str, LawParams]  # law name -> its params dataclass
    loop: LoopConfig
    persistence: PersistenceConfig
    #: The plausibility checks' thresholds (`[plausibility]`: derived from the vehicle, any field
    #: overridden by name); None when `[plausibility] enabled = false`.
    plausibility: PlausibilityParams | None = None


T = TypeVar("T")


def _describe(value: object) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, str):
        return repr(value)
    return f"{value!r} ({type(value).__name__})"


def _coerce(file: str, key: str, value: object, hint: object) -> object:
    """Check `value` against the annotation `hint`; return it in the field's type."""
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(file, key, _describe(value), "a number")
        result = float(value)
        if math.isnan(result):
            raise ConfigError(file, key, "nan", "a number")
        return result
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, key, _describe(value), "an integer")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, _describe(value), "true or false")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, _describe(value), "a string")
        return value
    if hint is Path:
        if not isinstance(value, str) or not value or "\0" in value:
            raise ConfigError(file, key, _describe(value), "a path (string without NUL characters)")
        path = Path(value)
        path = path if path.is_absolute() else (Path(file).resolve().parent / path)
        if not path.name:
            raise ConfigError(file, key, _describe(value), "a path that names a file")
        return path
    origin = typing.get_origin(hint)
    if origin is types.UnionType and type(None) in typing.get_args(hint):
        # an optional value: TOML has no null, so a given value is of the other type
        (other,) = (a for a in typing.get_args(hint) if a is not type(None))
        return _coerce(file, key, value, other)
    if origin is tuple:
        (item, _ellipsis) = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(file, key, _describe(value), "an array")
        return tuple(_coerce(file, f"{key}[{i}]", v, item) for i, v in enumerate(value))
    if origin in (Mapping, dict) or hint is types.MappingProxyType:
        raise TypeError(f"mapping field {key} needs its own loader")
    raise TypeError(f"unsupported field type {hint!r} for {key}")


def build_dataclass(cls: type[T], table: object, file: str, prefix: str, **given: object) -> T:
    """Fill dataclass `cls` from a TOML table, field by field, with errors naming `prefix.key`.

    Fields listed in `given` are supplied by the caller (already built) and are not read.
    """
    if not isinstance(table, dict):
        raise ConfigError(file, prefix, _describe(table), "a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(table) - set(fields) - set(given))
    if unknown:
        allowed = ", ".join(sorted(set(fields) - set(given)))
        raise ConfigError(file, f"{prefix}.{unknown[0]}", "an unknown key", f"one of: {allowed}")
    values: dict[str, object] = dict(given)
    for name, f in fields.items():
        if name in given:
            continue
        key = f"{prefix}.{name}" if prefix else name
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(
                    file, key, "nothing (missing key)", f"a value of type {_type_name(hints[name])}"
                )
            continue
        values[name] = _coerce(file, key, table[name], hints[name])
    try:
        return cls(**values)
    except ValueError as exc:
        message = str(exc)
        field_name, _, why = message.partition(":")
        if field_name.strip() in fields:
            shown = values.get(field_name.strip(), "its default")
            raise ConfigError(file, f"{prefix}.{field_name.strip()}", _describe(shown), why.strip()) from None
        raise ConfigError(file, prefix, "inconsistent values", message) from None


def _type_name(hint: object) -> str:
    return getattr(hint, "__name__", str(hint))


def _build_refs(file: str, table: object, prefix: str, allowed: Mapping[str, str]) -> dict[str, SignalRef]:
    if not isinstance(table, dict):
        raise ConfigError(file, prefix, _describe(table), "a table of signal references")
    refs: dict[str, SignalRef] = {}
    for name, ref in table.items():
        if name not in allowed:
            raise ConfigError(
                file, f"{prefix}.{name}", "an unknown quantity", f"one of: {', '.join(allowed)}"
            )
        refs[name] = build_dataclass(SignalRef, ref, file, f"{prefix}.{name}")
    return refs


def _build_contract(file: str, table: object) -> ContractConfig:
    if not isinstance(table, dict):
        raise ConfigError(file, "contract", _describe(table), "a table")
    inputs = _build_refs(
        file, table.get("inputs", {}), "contract.inputs", {**QUANTITY_UNITS, **EXTRA_INPUT_UNITS}
    )
    outputs = _build_refs(file, table.get("outputs", {}), "contract.outputs", OUTPUT_QUANTITIES)
    rules_table = table.get("messages", {})
    if not isinstance(rules_table, dict):
        raise ConfigError(file, "contract.messages", _describe(rules_table), "a table of message rules")
    rules = {
        name: build_dataclass(MessageRule, rule, file, f"contract.messages.{name}")
        for name, rule in rules_table.items()
    }
    auth = None
    if "auth" in table:
        auth = build_dataclass(AuthConfig, table["auth"], file, "contract.auth")
        if auth.key_file and not Path(auth.key_file).is_absolute():
            auth = dataclasses.replace(auth, key_file=str(Path(file).resolve().parent / auth.key_file))
    commands = None
    if "commands" in table:
        commands = build_dataclass(CommandConfig, table["commands"], file, "contract.commands")
    tables = ("inputs", "outputs", "messages", "auth", "commands")
    rest = {k: v for k, v in table.items() if k not in tables}
    return build_dataclass(
        ContractConfig,
        rest,
        file,
        "contract",
        inputs=inputs,
        outputs=outputs,
        messages=rules,
        auth=auth,
        commands=commands,
    )


def _build_estimator(file: str, table: object) -> tuple[EstimatorParams, dict[str, LawParams]]:
    if not isinstance(table, dict):
        raise ConfigError(file, "estimator", _describe(table), "a table")
    law_tables = {k: v for k, v in table.items() if k in LAW_PARAMS}
    rest = {k: v for k, v in table.items() if k not in LAW_PARAMS}
    estimator = build_dataclass(EstimatorParams, rest, file, "estimator")
    if estimator.law not in LAWS:
        raise ConfigError(file, "estimator.law", repr(estimator.law), f"one of: {', '.join(sorted(LAWS))}")
    law_params: dict[str, LawParams] = {
        name: build_dataclass(cls, law_tables.get(name, {}), file, f"estimator.{name}")
        for name, cls in LAW_PARAMS.items()
    }
    return estimator, law_params


_TOP_LEVEL = ("bus", "contract", "vehicle", "estimator", "loop", "persistence", "plausibility")


def _build_plausibility(file: str, table: object, vehicle: VehicleParams) -> PlausibilityParams | None:
    """`[plausibility]`: `enabled` (default true) and overrides of `PlausibilityParams`' fields,
    the rest derived from `vehicle` (`PlausibilityParams.for_vehicle`)."""
    if not isinstance(table, dict):
        raise ConfigError(file, "plausibility", _describe(table), "a table")
    names = [f.name for f in dataclasses.fields(PlausibilityParams)]
    overrides: dict[str, float] = {}
    enabled = True
    for key, value in table.items():
        if key == "enabled":
            enabled = bool(_coerce(file, "plausibility.enabled", value, bool))
        elif key in names:
            overrides[key] = float(_coerce(file, f"plausibility.{key}", value, float))  # type: ignore[arg-type]
        else:
            raise ConfigError(
                file, f"plausibility.{key}", "an unknown key", f"one of: enabled, {', '.join(names)}"
            )
    try:
        params = PlausibilityParams.for_vehicle(vehicle, **overrides)
    except ValueError as exc:
        text = str(exc)
        name = text.split(":", 1)[0]
        raise ConfigError(
            file, f"plausibility.{name}", text.split(":", 1)[-1].strip(), "a valid threshold"
        ) from None
    return params if enabled else None


def parse_config(text: str, file: str) -> Config:
    """Build a `Config` from TOML `text`; `file` names it in errors and anchors relative paths."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(file, "", f"invalid TOML ({exc})", "a TOML document") from None
    for key in doc:
        if key not in _TOP_LEVEL:
            raise ConfigError(file, key, "an unknown table", f"one of: {', '.join(_TOP_LEVEL)}")
    if "contract" not in doc:
        raise ConfigError(file, "contract", "nothing (missing table)", "the [contract] table")
    estimator, law_params = _build_estimator(file, doc.get("estimator", {}))
    vehicle = build_dataclass(VehicleParams, doc.get("vehicle", {}), file, "vehicle")
    config = Config(
        source=Path(file),
        bus=build_dataclass(BusConfig, doc.get("bus", {}), file, "bus"),
        contract=_build_contract(file, doc["contract"]),
        vehicle=vehicle,
        estimator=estimator,
        law_params=law_params,
        loop=build_dataclass(LoopConfig, doc.get("loop", {}), file, "loop"),
        persistence=build_dataclass(PersistenceConfig, doc.get("persistence", {}), file, "persistence"),
        plausibility=_build_plausibility(file, doc.get("plausibility", {}), vehicle),
    )
    if (
        vehicle.topology == CONVENTIONAL
        and "lockup_clutch_state" not in config.contract.inputs
        and estimator.lock_detection in ("state", "both")
    ):
        raise ConfigError(
            file,
            "estimator.lock_detection",
            f"{estimator.lock_detection!r} without a lockup_clutch_state input",
            '"sync" (engine speed = turbine speed) or "either", or a lockup_clutch_state mapping',
        )
    return config


def load_config(path: str | Path) -> Config:
    """Read and validate the configuration file at `path`."""
    file = str(path)
    try:
        # O_NONBLOCK: a FIFO does not block the open; a FIFO or device is refused before any read
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        try:
            mode = os.fstat(fd).st_mode
            if not stat.S_ISREG(mode):
                raise ConfigError(file, "", f"{_file_kind(mode)}, not a regular file", "a readable TOML file")
            chunks = []
            while chunk := os.read(fd, 1 << 16):
                chunks.append(chunk)
        finally:
            os.close(fd)
        text = b"".join(chunks).decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(file, "", "no such file", "a readable TOML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(file, "", f"an unreadable file ({exc})", "a readable UTF-8 TOML file") from None
    return parse_config(text, file)


def _file_kind(mode: int) -> str:
    """What a non-regular file is, for an error message."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a special file"


#: The shipped configuration of each topology (package data of `torquecomp_contract`).
_SHIPPED_CONFIGS = {P2_HYBRID: "torquecomp.toml", CONVENTIONAL: "torquecomp_conv.toml"}


def default_config_path(topology: str = P2_HYBRID) -> Path:
    """The shipped configuration for the project's own DBC of `topology` (package data of
    `torquecomp_contract`): torquecomp.toml for the P2 hybrid, torquecomp_conv.toml for the
    conventional car; ValueError for an unknown topology."""
    import importlib.resources

    if topology not in _SHIPPED_CONFIGS:
        raise ValueError(f"unknown topology {topology!r} (choose from {', '.join(_SHIPPED_CONFIGS)})")
    return Path(str(importlib.resources.files("torquecomp_contract") / _SHIPPED_CONFIGS[topology]))


def replace_bus(config: Config, **changes: object) -> Config:
    """A copy of `config` with bus settings overridden (command-line options win over the file)."""
    values = {k: v for k, v in changes.items() if v is not None}
    if not values:
        return config
    return dataclasses.replace(config, bus=dataclasses.replace(config.bus, **values))  # type: ignore[arg-type]


def replace_dbc(config: Config, dbc: Path | None = None, strict: bool | None = None) -> Config:
    """A copy of `config` reading `dbc` in place of its `contract.dbc` (`--dbc`), and/or loading
    it strictly or not (`--no-strict`); the mapping is checked against it when the codec is built."""
    changes: dict[str, object] = {}
    if dbc is not None:
        changes["dbc"] = dbc
    if strict is not None:
        changes["dbc_strict"] = strict
    if not changes:
        return config
    return dataclasses.replace(config, contract=dataclasses.replace(config.contract, **changes))  # type: ignore[arg-type]
