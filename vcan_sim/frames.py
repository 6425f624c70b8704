"""Frame encoding at the bus boundary: precompiled bit packing from the DBC, counters, checksums.

`FramePacker` is built once per message from the cantools database and then packs physical values
(DBC units) into the 8-byte payload without cantools' per-frame dictionaries: raw = round((value -
offset) / scale) exactly as cantools computes it, saturated to the signal's DBC range (an ECU
saturates rather than wraps), two's complement for signed signals. The alive counter goes in its
field and the checksum of the integrity profile (its per-message `checker`) is computed over the frame
with the checksum field zeroed and written in. A test checks the packing against `cantools` `Message.encode`.

A message with the freshness and MAC signals (`FRESHNESS_SIGNAL`, `MAC_SIGNAL`; the CAN FD contract
`torquecomp_p2_fd.dbc`) is a secured frame (`firmware_py.secoc.AuthLayout`): the checksum covers the
authentic part only (freshness and MAC bytes zeroed too), and the packer leaves those bytes zero for
a `firmware_py.secoc.Signer` to fill (docs/security.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import cantools

from firmware_py.generated import compile_source
from firmware_py.integrity import IntegrityProfile, get_profile
from firmware_py.secoc import AuthLayout
from firmware_py.topology import CONVENTIONAL, P2_HYBRID

COUNTER_SIGNAL = "AliveCounter"
CHECKSUM_SIGNAL = "Checksum"
FRESHNESS_SIGNAL = "SecOcFreshness"
MAC_SIGNAL = "SecOcMac"
DEFAULT_PROFILE = "torquecomp-crc8"
#: CAN FD frames are sent with bit rate switching (the data phase at the higher bit rate, the DBC's
#: CANFD_BRS 1); their flags as candump writes them after ``##`` (CANFD_BRS = 0x1).
FD_BITRATE_SWITCH = True
FD_FLAGS = 0x1 if FD_BITRATE_SWITCH else 0x0


#: The installed contract of each topology (package data of `torquecomp_contract`).
_CONTRACTS = {P2_HYBRID: "torquecomp_p2.dbc", CONVENTIONAL: "torquecomp_conv.dbc"}


def default_dbc_path(topology: str = P2_HYBRID) -> Path:
    """The installed bus contract of `topology`: `torquecomp_contract/torquecomp_p2.dbc` for the
    P2 hybrid, `torquecomp_conv.dbc` for the conventional car."""
    return Path(str(resources.files("torquecomp_contract") / _CONTRACTS[topology]))


def load_database(path: Path | None = None, topology: str = P2_HYBRID) -> Any:
    """The cantools database of `path` (default: the installed contract of `topology`), loaded strictly."""
    return cantools.database.load_file(str(path or default_dbc_path(topology)), strict=True)


class FramePacker:
    """Packs one message's signals, given in `signal_names` order, into its payload.

    `auth_signals` (freshness, MAC signal names) makes it a secured frame: `auth` is its layout and
    the two fields are left zero (and out of the checksum) for a `Signer`.

    Attributes:
        name, frame_id, is_extended, is_fd, length (bytes), cycle_time_s (from GenMsgCycleTime), senders.
        counter_modulus: number of alive-counter values.
        keep: bytes mask with 0 bits over the checksum field and any freshness and MAC bytes (for the
            integrity profile).
        auth: the secured frame's layout, None for a plain frame.
    """

    def __init__(
        self,
        message: Any,
        signal_names: Sequence[str],
        profile: IntegrityProfile,
        auth_signals: tuple[str, str] | None = None,
    ) -> None:
        self.auth: AuthLayout | None = None
        if auth_signals is not None:
            self.auth = AuthLayout.of(message, *auth_signals)
        plain = [s for s in message.signals if auth_signals is None or s.name not in auth_signals]
        if any(s.byte_order != "little_endian" for s in plain):
            raise ValueError(f"{message.name}: only little-endian (Intel) signals are supported")
        by_name = {s.name: s for s in message.signals}
        missing = [n for n in (*signal_names, COUNTER_SIGNAL, CHECKSUM_SIGNAL) if n not in by_name]
        if missing:
            raise ValueError(f"{message.name}: DBC lacks signal(s) {', '.join(missing)}")
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.is_extended: bool = message.is_extended_frame
        self.is_fd: bool = bool(message.is_fd)
        self.length: int = message.length
        if message.cycle_time is None or message.cycle_time <= 0:
            raise ValueError(f"{message.name}: no GenMsgCycleTime")
        self.cycle_time_s: float = message.cycle_time / 1000.0
        self.senders: tuple[str, ...] = tuple(message.senders)
        self.signal_names = tuple(signal_names)
        self.profile = profile
        fields: list[tuple[int, int, float, float, int, int, bool]] = []
        for name in signal_names:
            s = by_name[name]
            fields.append((s.start, (1 << s.length) - 1, *_limits(s), s.is_signed))
        self._fields = tuple(fields)
        counter = by_name[COUNTER_SIGNAL]
        self._counter_shift = counter.start
        self._counter_mask = (1 << counter.length) - 1
        self.counter_modulus = 1 << counter.length
        checksum = by_name[CHECKSUM_SIGNAL]
        if checksum.start % 8 or checksum.length != 8:
            raise ValueError(f"{message.name}: the checksum must be one whole byte")
        self.checksum_byte = checksum.start // 8
        keep = bytearray(b"\xff" * self.length if self.auth is None else self.auth.keep_mask())
        keep[self.checksum_byte] = 0
        self.keep = bytes(keep)
        self._pack = self._compile()

    def raw_values(self, values: Sequence[float]) -> list[int]:
        """The saturated raw integers of `values` (DBC units, `signal_names` order)."""
        out = []
        for (_, _, scale, offset, lo, hi, _), x in zip(self._fields, values, strict=True):
            raw = round((x - offset) / scale)
            out.append(lo if raw < lo else hi if raw > hi else raw)
        return out

    def pack(self, values: Sequence[float], counter: int) -> bytearray:
        """Payload with `values` (DBC units, `signal_names` order), `counter` and the profile's checksum."""
        return self._pack(values, counter)

    def _compile(self) -> Callable[[Sequence[float], int], bytearray]:
        """Generate the packing function with this message's constants written in as literals."""
        args = ", ".join(f"x{i}" for i in range(len(self._fields)))
        lines = ["def pack(values, counter):", f"    {args}{',' if len(self._fields) == 1 else ''} = values"]
        terms = []
        for i, (start, mask, scale, offset, lo, hi, _) in enumerate(self._fields):
            num = f"x{i} - {offset!r}" if offset != 0 else f"x{i}"
            expr = f"({num}) / {scale!r}" if scale != 1 else num
            lines += [
                f"    r{i} = round({expr})",
                f"    if r{i} < {lo}:",
                f"        r{i} = {lo}",
                f"    elif r{i} > {hi}:",
                f"        r{i} = {hi}",
            ]
            terms.append(f"((r{i} & {mask}) << {start})")
        terms.append(f"((counter & {self._counter_mask}) << {self._counter_shift})")
        lines += [
            f"    data = bytearray(({' | '.join(terms)}).to_bytes({self.length}, 'little'))",
            f"    data[{self.checksum_byte}] = check(data)",
            "    return data",
        ]
        check = self.profile.checker(self.frame_id, self.is_extended, self.keep)
        namespace: dict[str, Any] = {"check": check, "round": round}
        compile_source("\n".join(lines) + "\n", "pack", self.name, namespace)  # from the DBC's numbers only
        fn: Callable[[Sequence[float], int], bytearray] = namespace["pack"]
        return fn


def _limits(signal: Any) -> tuple[float, float, int, int]:
    """(scale, offset, raw min, raw max) of a signal: its DBC range within what its bits can hold."""
    scale = signal.scale
    offset = signal.offset
    if signal.is_signed:
        lo_bits, hi_bits = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        lo_bits, hi_bits = 0, (1 << signal.length) - 1
    lo, hi = lo_bits, hi_bits
    if signal.minimum is not None:
        lo = max(lo, round((signal.minimum - offset) / scale))
    if signal.maximum is not None:
        hi = min(hi, round((signal.maximum - offset) / scale))
    return scale, offset, lo, hi


#: Signals each ECU frame of the P2 contract carries, in the order the frame builders supply them.
ECU_SIGNALS: dict[str, tuple[str, ...]] = {
    "ENG_1": ("EngSpeed", "EngTrqNetNom", "EngRunning"),
    "ENG_2": ("EngTrqIndicated", "EngTrqFriction", "IsgTrq"),
    "MOT_1": ("MotSpeed", "MotTrq"),
    "TCU_1": ("GearCurrent", "ShiftInProgress", "GbxClutchEngaged", "InputShaftSpeed"),
    "ABS_1": ("WhlSpdFL", "WhlSpdFR", "WhlSpdRL", "WhlSpdRR"),
    "HCU_1": ("EngClutchState", "HybridMode", "EngClutchTrqCmd"),
}
#: The same for the conventional contract (torquecomp_conv.dbc): no motor, ISG or HCU.
CONVENTIONAL_ECU_SIGNALS: dict[str, tuple[str, ...]] = {
    "ENG_1": ("EngSpeed", "EngTrqNetNom", "EngRunning"),
    "ENG_2": ("EngTrqIndicated", "EngTrqFriction"),
    "TCU_1": ("GearCurrent", "ShiftInProgress", "LockupState", "TurbineSpeed"),
    "ABS_1": ("WhlSpdFL", "WhlSpdFR", "WhlSpdRL", "WhlSpdRR"),
}
_ECU_SIGNALS = {P2_HYBRID: ECU_SIGNALS, CONVENTIONAL: CONVENTIONAL_ECU_SIGNALS}


def ecu_signals(topology: str = P2_HYBRID) -> dict[str, tuple[str, ...]]:
    """The ECU frames (and their signals) the simulator plays for a car of `topology`."""
    return _ECU_SIGNALS[topology]


def build_packers(
    db: Any, profile_name: str = DEFAULT_PROFILE, topology: str = P2_HYBRID
) -> dict[str, FramePacker]:
    """A packer for every ECU frame the simulator plays for a car of `topology`, keyed by message name.

    A message with both `FRESHNESS_SIGNAL` and `MAC_SIGNAL` gets a secured frame's packer.
    ValueError (one line) for a DBC that lacks a message or signal or has an unusable layout.
    """
    profile = get_profile(profile_name)
    packers = {}
    for name, signals in _ECU_SIGNALS[topology].items():
        try:
            message = db.get_message_by_name(name)
        except KeyError:
            raise ValueError(f"the DBC has no message {name}") from None
        names = {s.name for s in message.signals}
        auth = (FRESHNESS_SIGNAL, MAC_SIGNAL) if {FRESHNESS_SIGNAL, MAC_SIGNAL} <= names else None
        packers[name] = FramePacker(message, signals, profile, auth)
    return packers
