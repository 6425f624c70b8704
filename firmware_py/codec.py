"""The one place where CAN frames become measurements, and outputs become frames.

`FrameCodec` is built once at start-up from a DBC and the configuration's signal
mapping. Building compiles every mapped signal to a shift, a mask and an affine
conversion straight to SI, so the hot path does integer arithmetic on the frame's
own bytes: no cantools call, no per-frame dict or list. Another vehicle's DBC
plugs in through the mapping alone, whatever its byte order, scaling or layout.

Validity, per received frame, is checked in the order of `REJECTION_REASONS` (length,
checksum, counter, nan, range; defined with the frame-layout types in `firmware_py.layout`):
the first failure rejects the frame whole and changes no value.

Timeouts are per message: `check_timeouts(now_s)` marks a message stale when no
frame was accepted for `timeout_multiple` cycle times, counts the event and
re-synchronises its counter; after `late_multiple` cycle times it is only late (`all_current`
False: the estimator holds, the message still counts as fresh). Each rejection is counted by
reason and message.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from . import topology
from .candump import ChannelFilter
from .codegen import compile_decoder, compile_encoder, compile_timeout_check
from .config import ContractConfig, MessageRule, SignalRef
from .dbcload import load_dbc as load_dbc  # re-exported: where the codec loads its DBC
from .errors import ConfigError
from .integrity import IntegrityProfile, get_profile, profile_names
from .layout import EXTENDED_FLAG as EXTENDED_FLAG  # re-exported: the layout names the codec's users import
from .layout import REJECTION_REASONS as REJECTION_REASONS
from .layout import BitField as BitField
from .layout import Combination, RxField, TimeoutCheck, TxField, key_of
from .layout import Decoder as Decoder
from .layout import OutputRecord as OutputRecord
from .layout import RxMessage as RxMessage
from .layout import TxMessage as TxMessage
from .layout import find_signal as _find_signal
from .layout import unit_to_si as unit_to_si
from .measurement import INTEGER_QUANTITIES, SAMPLE_TIMES, Measurement
from .monitor import AUTH_FRESHNESS, AUTH_MAC, COUNTER_INTERLEAVED, COUNTER_TWO_SENDERS, RATE, InputMonitor
from .secoc import AuthLayout, KeyFileError, Signer, Verifier, default_data_id, default_key_path, load_key
from .vehicle import VehicleParams

#: Quantities the shipped topology's (P2 hybrid's) mapping must supply; the nominal net torque may
#: instead come from its parts. Per topology: `firmware_py.topology.REQUIRED_INPUTS`.
REQUIRED_INPUTS = topology.REQUIRED_INPUTS[topology.P2_HYBRID]


class CommandRecord:
    """The latest accepted command frame (`contract.commands`): its code (firmware_py.states
    CmdAck's SET_C_HAT, FREEZE, UNFREEZE), its value (Ĉ for SET_C_HAT) and receive time, s."""

    __slots__ = ("command", "t_s", "value")

    def __init__(self) -> None:
        self.command = 0.0
        self.value = 0.0
        self.t_s = 0.0


def load_contract_key(contract: ContractConfig) -> bytes | None:
    """The SecOC key of `contract.auth` (None without it), from `key_file` or the systemd
    credential; any problem is a `ConfigError` naming `contract.auth.key_file`."""
    auth = contract.auth
    if auth is None:
        return None
    path = auth.key_file or default_key_path()
    if not path:
        raise ConfigError(
            str(contract.dbc),
            "contract.auth.key_file",
            "no key file (and no $CREDENTIALS_DIRECTORY)",
            "a key file, or the systemd credential torquecomp-secoc-key (LoadCredential=)",
        )
    try:
        return load_key(path)
    except KeyFileError as exc:
        raise ConfigError(
            str(path), "contract.auth.key_file", str(exc), "a key file only the service can read"
        ) from None


class FrameCodec:
    """Decodes received frames into `measurement` and encodes the output frames.

    Attributes:
        measurement: the record the decoded values land in (preallocated).
        outputs: the record the encoder reads (preallocated).
        rx: received messages by frame key (`key_of`); tx: transmitted messages.
        unknown_frames: frames whose identifier is not mapped (ignored, counted).
        all_fresh: every mapped message has had an accepted frame within its timeout.
        all_valid: every mapped message is fresh and below its counter hysteresis limit.
        all_current: every mapped message has had an accepted frame within `late_multiple` cycle
            times (so the measurement holds no sample that a step has already used twice).
    """

    def __init__(
        self,
        dbc: Any,
        contract: ContractConfig,
        vehicle: VehicleParams,
        dbc_file: str = "",
        key: bytes | None = None,
        freshness_start: int = 1,
        rate_limits: Mapping[str, tuple[float, float, int]] | None = None,
        rate_sink: Callable[[int, float], None] | None = None,
    ) -> None:
        """`key`: the SecOC key for `contract.auth` (`load_contract_key`); `freshness_start`: the
        first freshness value of the signed output messages (a gateway: its wall clock in µs, so
        that a restart never reuses one); `rate_limits`, `rate_sink`: the plausibility checks'
        rates of change, checked on every sample by the decoders (`codegen.compile_decoder`)."""
        self.dbc = dbc
        self._key = key
        self._freshness_start = freshness_start
        self.measurement = Measurement()
        self.outputs = OutputRecord()
        self.unknown_frames = 0
        self.all_fresh = False
        self.all_current = False
        self.all_valid = False
        self.timeout_events = 0
        #: The gravest distrust at the latest timeout check (an `EstReason` value, 0: none).
        self.distrust = 0
        #: Two-sender evidence and failed authentication (`firmware_py.monitor`).
        self.monitor = InputMonitor(contract)
        cfg = str(dbc_file or contract.dbc)
        self.rx: dict[int, RxMessage] = {}
        self.tx: tuple[TxMessage, ...] = ()
        self._combine_net = "engine_torque_nominal_nm" not in contract.inputs
        if contract.auth is not None and key is None:
            raise ConfigError(cfg, "contract.auth", "no key given", "the key of contract.auth.key_file")
        #: The command message (`contract.commands`), outside the inputs' timeouts; its record.
        self.command_rx: RxMessage | None = None
        self.command = CommandRecord()
        self._build_rx(dbc, contract, vehicle, cfg)
        if vehicle.topology == topology.CONVENTIONAL and "gearbox_clutch_engaged" not in contract.inputs:
            # an automatic gearbox in a gear transmits torque but while it shifts (`shift_in_progress`)
            self.measurement.gearbox_clutch_engaged = 1
        self._build_tx(dbc, contract, cfg)
        self._build_commands(dbc, contract, vehicle, cfg)
        self._rx_list = tuple(self.rx.values())
        #: Whether any mapped message is a CAN FD frame (the bus must be opened for FD).
        self.has_fd = any(
            bool(getattr(dbc.get_message_by_name(m.name), "is_fd", False)) or m.length > 8
            for m in (*self.rx.values(), *self.tx, *((self.command_rx,) if self.command_rx else ()))
        )
        #: Every received message, the command message too (for the counts).
        self._reported = self._rx_list + ((self.command_rx,) if self.command_rx is not None else ())
        #: Frame key -> the message's generated decoder (what `decode` dispatches to; a replay
        #: loop may call it directly and fall back on `unknown_frame` for a missing key).
        self.decoders: dict[int, Decoder] = {}
        targets: list[tuple[RxMessage, Any, bool]] = [
            (rx, self.measurement, self._combine_net) for rx in self._rx_list
        ]
        if self.command_rx is not None:
            targets.append((self.command_rx, self.command, False))
        for rx, target, combine in targets:
            decoder = compile_decoder(
                rx,
                target,
                combine,
                self.monitor,
                (1.0 + contract.rate_tolerance) / rx.cycle_s,
                contract.rate_burst_frames + 1.0,  # a burst of that many, and one cycle's jitter
                rx.verifier.verify if rx.verifier is not None else None,
                watch=contract.monitor_inputs,
                rate_limits=rate_limits if target is self.measurement else None,
                rate_sink=rate_sink,
            )
            rx.decode = decoder
            self.decoders[rx.key] = decoder
        #: `check_timeouts` without its call layer (the loop calls it every step).
        self.timeout_check: TimeoutCheck = compile_timeout_check(self._rx_list, self, self.monitor)

    @classmethod
    def from_contract(
        cls,
        contract: ContractConfig,
        vehicle: VehicleParams,
        freshness_start: int = 1,
        rate_limits: Mapping[str, tuple[float, float, int]] | None = None,
        rate_sink: Callable[[int, float], None] | None = None,
    ) -> FrameCodec:
        """Load the contract's DBC (and key, `load_contract_key`) and compile the mapping."""
        key = load_contract_key(contract)
        dbc = load_dbc(contract.dbc, strict=contract.dbc_strict)
        return cls(dbc, contract, vehicle, str(contract.dbc), key, freshness_start, rate_limits, rate_sink)

    # -- building ---------------------------------------------------------------------------------------

    @staticmethod
    def _message(dbc: Any, name: str, cfg: str, key: str) -> Any:
        try:
            return dbc.get_message_by_name(name)
        except KeyError:
            raise ConfigError(
                cfg, key, f"message {name!r}, which the DBC lacks", "a message defined in the DBC"
            ) from None

    @staticmethod
    def _signal(message: Any, name: str, cfg: str, key: str, multiplexed: bool = False) -> Any:
        """The signal `name` of `message`; a multiplexed one only where `multiplexed` allows it."""
        signal = _find_signal(message, name)
        if signal is None:
            raise ConfigError(
                cfg,
                key,
                f"signal {name!r}, which message {message.name} lacks",
                f"one of: {', '.join(s.name for s in message.signals)}",
            )
        if signal.multiplexer_ids and not multiplexed:
            raise ConfigError(cfg, key, f"multiplexed signal {name!r}", "a signal outside any multiplexer")
        return signal

    @staticmethod
    def _mux(
        message: Any, signal: Any, quantity: str, cfg: str, key: str
    ) -> tuple[BitField, tuple[int, ...]]:
        """The selector's bit field and values of the multiplexed input `signal`. Refused for a
        quantity the loop aligns by its sample time (a frame without it is no sample of it), and
        for a selector that is multiplexed itself."""
        if any(quantity.startswith(prefix) for prefix in SAMPLE_TIMES.values()):
            raise ConfigError(
                cfg,
                key,
                f"multiplexed signal {signal.name!r} for {quantity}, which is sampled every frame",
                "a multiplexed signal only for a quantity without a sample time (engine_torque_reference_nm, "
                "gear, states)",
            )
        selector = _find_signal(message, signal.multiplexer_signal)
        if selector is None or selector.multiplexer_ids:
            raise ConfigError(
                cfg, key, f"signal {signal.name!r} under a nested multiplexer", "one level of multiplexing"
            )
        return BitField.of(selector, message.length), tuple(int(i) for i in signal.multiplexer_ids)

    @staticmethod
    def _combine(fields: dict[str, RxField], inputs: Mapping[str, SignalRef], cfg: str) -> None:
        """Link each quantity computed from two signals (`SignalRef.times`/`plus`) to its operands."""
        for quantity, ref in inputs.items():
            other = ref.times or ref.plus
            if not other:
                continue
            key = f"contract.inputs.{quantity}.{'times' if ref.times else 'plus'}"
            if other == quantity or other not in inputs:
                raise ConfigError(cfg, key, repr(other), "another mapped input quantity")
            if inputs[other].times or inputs[other].plus:
                raise ConfigError(cfg, key, f"{other}, itself combined", "a quantity read from one signal")
            if fields[quantity].quantity in INTEGER_QUANTITIES:
                raise ConfigError(
                    cfg, key, f"a combination for {quantity}", "a combination for a measured value"
                )
            cell = Combination(fields[quantity].quantity, fields[other].quantity, times=bool(ref.times))
            fields[quantity].own_cell = cell
            fields[other].other_cells += (cell,)

    @staticmethod
    def _claim(
        owners: dict[tuple[str, str], str],
        message: Any,
        signal: Any,
        quantity: str,
        cfg: str,
        key: str,
        verb: str,
        expected: str,
    ) -> None:
        """Record `quantity` as the one quantity of `message`.`signal` in `owners`; a second one is
        a `ConfigError` ("which already <verb> <the first>")."""
        other = owners.setdefault((message.name, signal.name), quantity)
        if other != quantity:
            raise ConfigError(
                cfg, key, f"{message.name}.{signal.name}, which already {verb} {other}", expected
            )

    @staticmethod
    def _profile(name: str, cfg: str, key: str) -> IntegrityProfile:
        try:
            return get_profile(name)
        except KeyError:
            raise ConfigError(cfg, key, repr(name), f"one of: {', '.join(profile_names())}") from None

    @staticmethod
    def _cycle_s(message: Any, rule: MessageRule, cfg: str, key: str) -> float:
        if rule.cycle_time_s > 0:
            return rule.cycle_time_s
        if not message.cycle_time:
            raise ConfigError(
                cfg,
                key,
                f"message {message.name} without GenMsgCycleTime",
                "a cycle time in the DBC or contract.messages.NAME.cycle_time_s",
            )
        return float(message.cycle_time) / 1000.0

    def _auth_layout(self, message: Any, contract: ContractConfig, cfg: str, key: str) -> AuthLayout | None:
        """The message's authentication layout, or None when it is not authenticated."""
        auth = contract.auth
        if auth is None:
            return None
        names = {s.name for s in message.signals}
        if auth.freshness_signal not in names and auth.mac_signal not in names:
            return None
        try:
            return AuthLayout.of(message, auth.freshness_signal, auth.mac_signal)
        except ValueError as exc:
            raise ConfigError(cfg, key, f"message {message.name}: {exc}", "an authenticated layout") from None

    def _data_id(self, message: Any, contract: ContractConfig) -> int:
        rule = contract.messages.get(message.name, MessageRule())
        return rule.data_id if rule.data_id >= 0 else default_data_id(message.frame_id)

    def _build_rx(self, dbc: Any, contract: ContractConfig, vehicle: VehicleParams, cfg: str) -> None:
        inputs = contract.inputs
        kind = vehicle.topology
        absent = [q for q in inputs if q in topology.ABSENT_INPUTS[kind]]
        if absent:
            raise ConfigError(
                cfg,
                f"contract.inputs.{absent[0]}",
                f"an input a {kind} powertrain does not have",
                f"the inputs of [vehicle] topology = {kind!r} (firmware_py/topology.py)",
            )
        missing = [q for q in topology.REQUIRED_INPUTS[kind] if q not in inputs]
        if "engine_torque_nominal_nm" not in inputs:
            missing += [q for q in topology.NET_TORQUE_PARTS[kind] if q not in inputs]
        missing += [
            f"wheel_speed_{w}_rad_s" for w in vehicle.driven_wheels if f"wheel_speed_{w}_rad_s" not in inputs
        ]
        if missing:
            raise ConfigError(
                cfg,
                f"contract.inputs.{missing[0]}",
                "nothing (quantity not mapped)",
                "a mapping {message, signal, unit} (the nominal net torque may instead "
                "come from its three parts)",
            )
        by_message: dict[str, list[RxField]] = {}
        sources: dict[tuple[str, str], str] = {}  # (message, signal) -> the input it feeds
        by_quantity: dict[str, RxField] = {}
        for quantity, ref in inputs.items():
            key = f"contract.inputs.{quantity}"
            message = self._message(dbc, ref.message, cfg, key)
            signal = self._signal(message, ref.signal, cfg, key, multiplexed=True)
            if ref.above is None:  # a threshold (`above`) may read a signal another input reads
                self._claim(sources, message, signal, quantity, cfg, key, "feeds", "one input per signal")
            rule = contract.messages.get(message.name, MessageRule())
            if signal.name in (
                rule.checksum_signal or contract.checksum_signal,
                rule.counter_signal or contract.counter_signal,
            ):
                raise ConfigError(cfg, key, f"the integrity signal {signal.name!r}", "a data signal")
            if ref.lookup and (signal.scale != 1 or signal.offset != 0 or signal.is_float):
                raise ConfigError(
                    cfg,
                    f"{key}.lookup",
                    "a lookup on a scaled signal",
                    "a lookup only on an integer signal with scale 1, offset 0",
                )
            field = RxField(topology.slot(kind, quantity), signal, ref, message.length, vehicle)
            field.label = quantity
            if signal.multiplexer_ids:
                field.mux = self._mux(message, signal, field.quantity, cfg, key)
            by_quantity[quantity] = field
            by_message.setdefault(message.name, []).append(field)
        self._combine(by_quantity, inputs, cfg)
        for name, rule_key in ((n, f"contract.messages.{n}") for n in contract.messages):
            self._message(dbc, name, cfg, rule_key)
        for name, fields in by_message.items():
            message = dbc.get_message_by_name(name)
            rule = contract.messages.get(name, MessageRule())
            profile_name = rule.profile or contract.profile
            key = f"contract.messages.{name}.profile" if rule.profile else "contract.profile"
            profile = self._profile(profile_name, cfg, key)
            layout = self._auth_layout(message, contract, cfg, "contract.auth")
            if contract.auth is not None and layout is None:
                raise ConfigError(
                    cfg,
                    "contract.auth",
                    f"input message {name} without {contract.auth.freshness_signal} and "
                    f"{contract.auth.mac_signal}",
                    "every input message authenticated (or no [contract.auth])",
                )
            verifier = None
            if layout is not None:
                assert self._key is not None
                verifier = Verifier(self._key, self._data_id(message, contract), layout)
            rx = RxMessage(
                message,
                rule,
                contract,
                profile,
                fields,
                self._cycle_s(message, rule, cfg, f"contract.messages.{name}"),
                verifier,
            )
            self.rx[rx.key] = rx

    def _build_tx(self, dbc: Any, contract: ContractConfig, cfg: str) -> None:
        by_message: dict[str, list[TxField]] = {}
        targets: dict[tuple[str, str], str] = {}  # (message, signal) -> the output it carries
        for quantity, ref in contract.outputs.items():
            key = f"contract.outputs.{quantity}"
            message = self._message(dbc, ref.message, cfg, key)
            signal = self._signal(message, ref.signal, cfg, key)
            frame_key = key_of(message.frame_id, message.is_extended_frame)
            if frame_key in self.rx:
                # sending on an input's identifier would feed the compensator its own frames and
                # forge that input for every other node on the bus
                raise ConfigError(
                    cfg,
                    key,
                    f"message {message.name} (ID 0x{message.frame_id:X}), the ID of input message "
                    f"{self.rx[frame_key].name}",
                    "a message on an ID no input is read from",
                )
            self._claim(targets, message, signal, quantity, cfg, key, "carries", "one output per signal")
            if signal.is_float:
                raise ConfigError(cfg, key, f"floating-point signal {signal.name!r}", "an integer signal")
            for option, given in (
                ("lookup", bool(ref.lookup)),
                ("times", bool(ref.times)),
                ("plus", bool(ref.plus)),
                ("above", ref.above is not None),
            ):
                if given:  # an input's options: an output has no use for them
                    raise ConfigError(
                        cfg, f"{key}.{option}", "an input's option", "unit, scale and offset only"
                    )
            unit = {"%": 0.01, "1": 1.0, "Nm": 1.0}.get(ref.unit)
            if unit is None:
                raise ConfigError(cfg, f"{key}.unit", repr(ref.unit), 'one of "1", "%", "Nm" for an output')
            # raw = (SI - ref.offset) / (ref.scale * unit * dbc_scale) - dbc_offset / dbc_scale
            per_si = 1.0 / (ref.scale * unit * signal.scale)
            raw_offset = -ref.offset * per_si - signal.offset / signal.scale
            bits = BitField.of(signal, message.length)
            lo = 0.0 if not bits.signed else -float(1 << (bits.length - 1))
            hi = float(bits.mask) if not bits.signed else float((1 << (bits.length - 1)) - 1)
            if signal.minimum is not None and signal.maximum is not None and signal.minimum < signal.maximum:
                a = (signal.minimum - signal.offset) / signal.scale
                b = (signal.maximum - signal.offset) / signal.scale
                lo, hi = max(lo, math.ceil(min(a, b) - 1e-9)), min(hi, math.floor(max(a, b) + 1e-9))
            by_message.setdefault(message.name, []).append((quantity, bits, per_si, raw_offset, lo, hi))
        tx = []
        for name, fields in by_message.items():
            message = dbc.get_message_by_name(name)
            rule = contract.messages.get(name, MessageRule())
            profile = self._profile(rule.profile or contract.profile, cfg, "contract.profile")
            checksum = _find_signal(message, rule.checksum_signal or contract.checksum_signal)
            counter = _find_signal(message, rule.counter_signal or contract.counter_signal)
            if not profile.checks_checksum:
                checksum = None
            if not profile.checks_counter:
                counter = None
            layout = self._auth_layout(message, contract, cfg, "contract.auth")
            signer = None
            if layout is not None and contract.auth is not None and contract.auth.sign_outputs:
                assert self._key is not None
                signer = Signer(self._key, self._data_id(message, contract), layout, self._freshness_start)
            tx.append(
                TxMessage(
                    message,
                    profile,
                    fields,
                    checksum,
                    counter,
                    self._cycle_s(message, rule, cfg, f"contract.messages.{name}"),
                    signer,
                )
            )
        self.tx = tuple(tx)
        for message in self.tx:
            message.encode = compile_encoder(message, self.outputs)

    def _build_commands(self, dbc: Any, contract: ContractConfig, vehicle: VehicleParams, cfg: str) -> None:
        commands = contract.commands
        if commands is None:
            return
        message = self._message(dbc, commands.message, cfg, "contract.commands.message")
        frame_key = key_of(message.frame_id, message.is_extended_frame)
        if frame_key in self.rx or any(tx.arbitration_id == message.frame_id for tx in self.tx):
            raise ConfigError(
                cfg,
                "contract.commands.message",
                f"message {message.name}, an input's or output's ID",
                "a message of its own",
            )
        layout = self._auth_layout(message, contract, cfg, "contract.commands.message")
        if layout is None:
            raise ConfigError(
                cfg,
                "contract.commands",
                f"command message {message.name} without authentication",
                "[contract.auth] and the message's freshness and MAC signals (commands are accepted "
                "only when authenticated and fresh)",
            )
        fields = []
        for quantity, signal_name, key in (
            ("command", commands.command_signal, "contract.commands.command_signal"),
            ("value", commands.value_signal, "contract.commands.value_signal"),
        ):
            signal = self._signal(message, signal_name, cfg, key)
            fields.append(
                RxField(quantity, signal, SignalRef(message.name, signal.name), message.length, vehicle)
            )
        rule = contract.messages.get(message.name, MessageRule())
        profile = self._profile(rule.profile or contract.profile, cfg, "contract.profile")
        assert self._key is not None
        verifier = Verifier(self._key, self._data_id(message, contract), layout)
        self.command_rx = RxMessage(
            message, rule, contract, profile, fields, commands.min_interval_s, verifier
        )

    # -- hot path: decoding ---------------------------------------------------------------------------

    def decode(self, key: int, data: bytes | bytearray, t_s: float) -> bool:
        """Validate one frame and, if it passes, update the measurement record. True if accepted.

        `key` is `key_of(arbitration_id, is_extended)`; `t_s` the receive time, s. The work is
        done by the message's generated decoder (`firmware_py.codegen`). Allocates nothing that
        outlives the call.
        """
        decoder = self.decoders.get(key)
        if decoder is None:
            self.unknown_frames += 1
            return False
        return decoder(data, t_s)

    def unknown_frame(self, data: bytes | bytearray, t_s: float) -> bool:
        """The decoder of every unmapped identifier: counts the frame, ignores it, returns False."""
        self.unknown_frames += 1
        return False

    def check_timeouts(self, now_s: float) -> None:
        """Update each message's freshness at time `now_s`, s; count fresh-to-stale events; set
        `all_fresh`, `all_valid` and `all_current`. The work is done by `timeout_check`,
        generated straight-line code (`firmware_py.codegen.compile_timeout_check`)."""
        self.timeout_check(now_s)

    # -- hot path: encoding ---------------------------------------------------------------------------

    def encode(self, tx: TxMessage) -> bytearray:
        """Encode `outputs` into `tx.buffer` with the next counter and the checksum; return the buffer.

        SI values are rounded to the DBC resolution and saturated at the signal's range
        (diagnostic counters saturate rather than wrap); a NaN is sent as the range minimum. The
        work is done by the message's generated encoder (`firmware_py.codegen.compile_encoder`).
        """
        encoder = tx.encode
        assert encoder is not None
        return encoder()

    # -- reporting (not on the hot path) --------------------------------------------------------------

    def rejection_counts(self) -> dict[str, int]:
        """Total rejections by reason, plus ``unknown_id`` frames and ``timeout`` events."""
        totals = {reason: 0 for reason in REJECTION_REASONS}
        for rx in self._reported:
            for i, reason in enumerate(REJECTION_REASONS):
                totals[reason] += rx.rejected[i]
        totals["unknown_id"] = self.unknown_frames
        totals["timeout"] = self.timeout_events
        return totals

    def rejected_total(self) -> int:
        """Frames rejected for any reason (unknown identifiers and timeouts excluded)."""
        total = 0
        for rx in self._reported:
            for count in rx.rejected:
                total += count
        return total

    def per_message(self) -> Mapping[str, dict[str, int]]:
        """Accepted and rejected counts per received message."""
        table: dict[str, dict[str, int]] = {}
        for rx in self._reported:
            row = {"frames": self.received(rx), "accepted": rx.accepted}
            row.update({reason: rx.rejected[i] for i, reason in enumerate(REJECTION_REASONS)})
            row["counter_skips"] = rx.counter_skips
            row["timeouts"] = rx.timeouts
            row["conflict_episodes"] = rx.distrust_episodes
            row["evidence_rate"] = rx.evidence[RATE]
            row["evidence_interleaved"] = rx.evidence[COUNTER_INTERLEAVED]
            row["evidence_two_senders"] = rx.evidence[COUNTER_TWO_SENDERS]
            row["auth_mac_failed"] = rx.evidence[AUTH_MAC]
            row["auth_stale"] = rx.evidence[AUTH_FRESHNESS]
            table[rx.name] = row
        return table

    def received(self, rx: RxMessage) -> int:
        """Frames of `rx` received, accepted or rejected for any reason."""
        return rx.accepted + sum(rx.rejected)

    def messages_never_seen(self) -> list[str]:
        """The received messages of which no frame at all arrived (accepted or rejected)."""
        return [rx.name for rx in self._rx_list if self.received(rx) == 0]

    def inputs_never_seen(self) -> dict[str, str]:
        """Input quantity -> its message, for every mapped input of which no frame was accepted
        (none arrived, or every one was rejected): the estimator never had a value of it. In the
        order of the mapping."""
        return {field.label: rx.name for rx in self._rx_list if rx.accepted == 0 for field in rx.fields}

    def channel_filter(self, default: str = "") -> ChannelFilter | None:
        """The channel filter for a multi-bus log: each input message on the channel its rule names
        (`MessageRule.channel`), every other frame on `default` ("": any); None when neither says
        anything, so that a log is read without one."""
        by_key = {rx.key: rx.channel for rx in self._reported if rx.channel}
        if not by_key and not default:
            return None
        return ChannelFilter(default, by_key)

    def restart_inputs(self) -> None:
        """Forget every message's timing, as after receive times that jumped back: each is stale
        until its next frame, its counter re-synchronises, its rate and evidence start afresh."""
        for rx in self._rx_list:
            rx.fresh = False
            rx.last_rx_s = -math.inf
            self.monitor.restart(rx)
        self.all_fresh = self.all_valid = self.all_current = False
        self.distrust = 0

    def mapped_keys(self) -> tuple[int, ...]:
        """Frame keys of every received message (for kernel filters)."""
        return tuple(self.rx)
