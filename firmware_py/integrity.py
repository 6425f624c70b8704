"""Checksum and alive-counter rules ("integrity profiles"), pluggable per vehicle.

A profile computes a message's checksum from its identifier and payload, with the
checksum field itself masked out, and says how the alive counter advances. The
codec calls it once per frame, so the functions work on the frame's own buffer and
allocate nothing.

Profiles shipped (select with `[contract] profile = NAME`, or per message):

- ``torquecomp-crc8`` (the project's own): CRC-8 SAE J1850 (poly 0x1D, init 0xFF,
  final XOR 0xFF) over the identifier, 2 bytes big-endian for an 11-bit ID or
  4 bytes for a 29-bit ID, then the payload with the checksum field's bits zeroed.
  The alive counter increments by 1 modulo 2**bits per transmission.
- ``nibble-sum``: a maker-style 4-bit checksum, (16 - sum of the payload's nibbles) mod 16
  with the checksum field zeroed (Hyundai uses this family on several frames).
- ``id-sum``: a maker-style 8-bit sum, (DLC + both ID bytes + payload bytes) mod 256,
  with the checksum field zeroed (Toyota's rule).
- ``none``: no checksum and no counter check (for buses that have neither).

The maker families opendbc checks on powertrain messages, each as opendbc publishes it (the
classes' docstrings name the functions; tests/test_integrity_makers.py has the vectors):
``toyota``, ``hyundai-nibble``, ``hyundai-crc8``, ``honda``, ``vw-mqb`` (AUTOSAR E2E profile 2-style
CRC-8H2F with per-message data IDs) and ``subaru``.

A vehicle-specific rule is added by subclassing `IntegrityProfile` and calling
`register_profile`.
"""

from __future__ import annotations

from collections.abc import Callable

from .errors import TorquecompError


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_J1850_TABLE = _crc8_table(0x1D)
#: Two bytes at a time: _J1850_PAIRS[(a << 8) | b] = table[table[a] ^ b].
_J1850_PAIRS = tuple(_J1850_TABLE[_J1850_TABLE[x >> 8] ^ (x & 0xFF)] for x in range(65536))


class IntegrityProfile:
    """Base class: a checksum rule and a counter rule.

    Subclasses override `checksum`. `checks_checksum` / `checks_counter` False
    makes the codec skip that check for messages using this profile.
    """

    name = "base"
    checks_checksum = True
    checks_counter = True
    #: Increment of the alive counter between consecutive frames.
    counter_step = 1

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        """Checksum of `data` with each byte ANDed with `keep` (0 bits mask out the checksum field)."""
        raise NotImplementedError

    def next_counter(self, counter: int, modulus: int) -> int:
        """The counter value that follows `counter` on a counter of `modulus` values."""
        return (counter + self.counter_step) % modulus

    def checker(
        self, arbitration_id: int, is_extended: bool, keep: bytes
    ) -> Callable[[bytes | bytearray], int]:
        """A function of the payload alone for one message, with whatever can be precomputed done.

        The codec builds one per message at start-up; the default binds `checksum`.
        """
        checksum = self.checksum

        def check(data: bytes | bytearray) -> int:
            return checksum(arbitration_id, is_extended, data, keep)

        return check

    def linear_form(self, arbitration_id: int, is_extended: bool, keep: bytes) -> LinearChecksum | None:
        """Optionally, the checksum as a linear code over the payload read as a little-endian integer.

        The generated decoders and encoders hold that integer already and inline the table
        lookups of a `LinearChecksum`; None (the default) makes them call `checker`'s function.
        """
        return None


class Crc8J1850Profile(IntegrityProfile):
    """The project's own profile, ``torquecomp-crc8`` (see the module docstring)."""

    name = "torquecomp-crc8"

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        table = _J1850_TABLE
        crc = 0xFF
        if is_extended:
            crc = table[crc ^ ((arbitration_id >> 24) & 0xFF)]
            crc = table[crc ^ ((arbitration_id >> 16) & 0xFF)]
        crc = table[crc ^ ((arbitration_id >> 8) & 0xFF)]
        crc = table[crc ^ (arbitration_id & 0xFF)]
        for i in range(len(data)):
            crc = table[crc ^ (data[i] & keep[i])]
        return crc ^ 0xFF

    def checker(
        self, arbitration_id: int, is_extended: bool, keep: bytes
    ) -> Callable[[bytes | bytearray], int]:
        """The CRC after the identifier is a per-message constant; payload bytes go two at a time."""
        table = _J1850_TABLE
        pairs = _J1850_PAIRS
        crc0 = 0xFF
        ident = arbitration_id.to_bytes(4 if is_extended else 2, "big")
        for b in ident:
            crc0 = table[crc0 ^ b]
        n = len(keep)
        even = n - n % 2
        k = keep

        def check(data: bytes | bytearray) -> int:
            if len(data) != n:
                return -1
            crc = crc0
            for i in range(0, even, 2):
                crc = pairs[((crc ^ (data[i] & k[i])) << 8) | (data[i + 1] & k[i + 1])]
            if even != n:
                crc = table[crc ^ (data[n - 1] & k[n - 1])]
            return crc ^ 0xFF

        return check

    def linear_form(self, arbitration_id: int, is_extended: bool, keep: bytes) -> LinearChecksum | None:
        """The CRC as a sum of per-position tables, two payload bytes per lookup.

        A CRC register is linear over GF(2) in (initial value, data), so for a payload of fixed
        length n the CRC is K ⊕ T₀[x₀] ⊕ T₁[x₁] ⊕ …, K the CRC of n zero bytes after the identifier
        (final XOR included) and Tⱼ the contribution of byte pair j from a zero register; the
        lookups are independent, not chained. The tables depend only on n (shared by all
        messages of that length); `checker`'s byte-wise function is the reference it is tested
        against.
        """
        n = len(keep)
        constant = self.checker(arbitration_id, is_extended, keep)(bytes(n))
        return LinearChecksum(constant, int.from_bytes(keep, "little"), _j1850_pair_tables(n))


class LinearChecksum:
    """A checksum c(x) = constant ⊕ T₀[x₀] ⊕ T₁[x₁] ⊕ …, xⱼ = bits 16j..16j+15 of x = payload & keep.

    x is the payload as a little-endian integer with the checksum field masked out (`keep`).
    """

    __slots__ = ("constant", "keep", "tables")

    def __init__(self, constant: int, keep: int, tables: tuple[tuple[int, ...], ...]) -> None:
        self.constant = constant
        self.keep = keep
        self.tables = tables

    def __call__(self, le: int) -> int:
        x = le & self.keep
        crc = self.constant
        for table in self.tables:
            crc ^= table[x & 0xFFFF]
            x >>= 16
        return crc

    def expression(self, le: str, table_names: list[str]) -> str:
        """Python source of the checksum of the integer named `le`, the tables named `table_names`."""
        terms = [str(self.constant)]
        for j, name in enumerate(table_names):
            shifted = f"({le} >> {16 * j})" if j else le
            terms.append(f"{name}[{shifted} & {(self.keep >> (16 * j)) & 0xFFFF}]")
        return " ^ ".join(terms)


_PAIR_TABLES: dict[int, tuple[tuple[int, ...], ...]] = {}


def _j1850_pair_tables(n: int) -> tuple[tuple[int, ...], ...]:
    """For an n-byte payload: table j maps bytes 2j (low) and 2j+1 (high) to their CRC share."""
    cached = _PAIR_TABLES.get(n)
    if cached is not None:
        return cached
    table = _J1850_TABLE

    def share(position: int, byte: int) -> int:
        crc = table[byte]  # zero register: the byte enters as is
        for _ in range(n - 1 - position):
            crc = table[crc]
        return crc

    single = [[share(i, b) for b in range(256)] for i in range(n)]
    pairs = []
    for j in range((n + 1) // 2):
        lo = single[2 * j]
        hi = single[2 * j + 1] if 2 * j + 1 < n else [0] * 256
        pairs.append(tuple(lo[v & 0xFF] ^ hi[v >> 8] for v in range(65536)))
    result = tuple(pairs)
    _PAIR_TABLES[n] = result
    return result


class NibbleSumProfile(IntegrityProfile):
    """``nibble-sum``: (16 - sum of payload nibbles) mod 16, checksum field zeroed."""

    name = "nibble-sum"

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        total = 0
        for i in range(len(data)):
            b = data[i] & keep[i]
            total += (b & 0x0F) + (b >> 4)
        return (16 - (total & 0x0F)) & 0x0F


class IdSumProfile(IntegrityProfile):
    """``id-sum``: (DLC + ID high byte + ID low byte + payload bytes) mod 256, field zeroed."""

    name = "id-sum"

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        total = len(data) + ((arbitration_id >> 8) & 0xFF) + (arbitration_id & 0xFF)
        if is_extended:
            total += ((arbitration_id >> 24) & 0xFF) + ((arbitration_id >> 16) & 0xFF)
        for i in range(len(data)):
            total += data[i] & keep[i]
        return total & 0xFF


class NoIntegrityProfile(IntegrityProfile):
    """``none``: neither checksum nor counter is checked or written."""

    name = "none"
    checks_checksum = False
    checks_counter = False

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        return 0


# -- the maker families opendbc supports on powertrain messages ----------------------------------------
#
# The algorithms as opendbc publishes them (commaai/opendbc: opendbc/can/car_specific.cc and
# opendbc/can/_checksums.py, the functions named in each class; the test vectors and their sources
# are in tests/test_integrity_makers.py). One difference throughout: opendbc finds the checksum by
# its fixed place per maker, this codec by the message's checksum signal, whose bits `keep` zeroes.


class ProfileError(TorquecompError):
    """A profile that cannot check a message (a VW message without a data ID)."""


def _address_bytes_sum(arbitration_id: int) -> int:
    """Sum of the bytes of the identifier as an integer, low byte first (opendbc's Toyota and
    Subaru rules: `while (address) { s += address & 0xFF; address >>= 8; }`)."""
    total = 0
    while arbitration_id:
        total += arbitration_id & 0xFF
        arbitration_id >>= 8
    return total


class ToyotaProfile(IdSumProfile):
    """``toyota``: opendbc's `toyota_checksum`, (length + the identifier's bytes + the payload
    bytes but the checksum) mod 256; the checksum is the last byte. The same sum as ``id-sum``."""

    name = "toyota"


class HyundaiNibbleProfile(NibbleSumProfile):
    """``hyundai-nibble``: Hyundai/Kia's 4-bit checksum (opendbc's safety `hyundai_compute_checksum`;
    EMS16, TCS13, SCC12): (16 - sum of the payload's nibbles, checksum nibble zeroed) mod 16. The
    same sum as ``nibble-sum``."""

    name = "hyundai-nibble"


def _crc8_msb(poly: int, init: int, xor_out: int, data: bytes | bytearray, keep: bytes) -> int:
    """CRC-8, MSB first, over the bytes of `data` that `keep` does not zero whole (a checksum byte
    is skipped, not fed in as zero, as the CRC rules below define it)."""
    table = _crc8_table(poly)
    crc = init
    for i in range(len(data)):
        if keep[i]:
            crc = table[crc ^ (data[i] & keep[i])]
    return crc ^ xor_out


class HyundaiCrc8Profile(IntegrityProfile):
    """``hyundai-crc8``: Hyundai/Kia's CRC-8 (opendbc's `hyundai_checksum` in
    opendbc/car/hyundai/hyundaican.py: crcmod `mkCrcFun(0x11D, initCrc=0xFD, xorOut=0xDF)`, whose
    initCrc is the CRC of no data, so the register starts at 0xFD ^ 0xDF = 0x22): polynomial 0x1D,
    register 0x22, final XOR 0xDF, over the payload bytes but the checksum byte, no identifier."""

    name = "hyundai-crc8"

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        return _crc8_msb(0x1D, 0x22, 0xDF, data, keep)


class HondaProfile(IntegrityProfile):
    """``honda``: opendbc's `honda_checksum`, (8 - the sum of the identifier's nibbles and of the
    payload's nibbles but the checksum nibble, + 3 for a 29-bit identifier) mod 16. opendbc tells a
    29-bit identifier by its value (above 0x7FF), this profile by the frame's format. Counter: 2
    bits in opendbc's DBCs, +1 per frame."""

    name = "honda"

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        total = 0
        address = arbitration_id
        while address:
            total += address & 0x0F
            address >>= 4
        for i in range(len(data)):
            b = data[i] & keep[i]
            total += (b & 0x0F) + (b >> 4)
        total = 8 - total
        if is_extended:
            total += 3
        return total & 0x0F


class SubaruProfile(IntegrityProfile):
    """``subaru``: opendbc's `subaru_checksum` (global platform), (the identifier's bytes + the
    payload bytes but the checksum) mod 256; the checksum is byte 0, the counter the low nibble of
    byte 1. opendbc skips byte 0 whatever the DBC says; this profile the checksum signal's bits."""

    name = "subaru"

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        total = _address_bytes_sum(arbitration_id)
        for i in range(len(data)):
            total += data[i] & keep[i]
        return total & 0xFF


#: Volkswagen MQB's E2E data IDs ("magic" pad bytes), per identifier, for alive counter 0-15:
#: facts from commaai/opendbc opendbc/can/car_specific.cc (`volkswagen_mqb_meb_checksum`), the
#: table its tests/test_checksums.py frames confirm. One value stands for all 16 counters.
VW_MQB_DATA_IDS: dict[int, tuple[int, ...]] = {
    0x040: (0x40,), 0x086: (0x86,), 0x09F: (0xF5,),
    0x0AD: (0x3F, 0x69, 0x39, 0xDC, 0x94, 0xF9, 0x14, 0x64, 0xD8, 0x6A, 0x34, 0xCE, 0xA2, 0x55, 0xB5, 0x2C),
    0x0DB: (0x09, 0xFA, 0xCA, 0x8E, 0x62, 0xD5, 0xD1, 0xF0, 0x31, 0xA0, 0xAF, 0xDA, 0x4D, 0x1A, 0x0A, 0x97),
    0x0FC: (0x77, 0x5C, 0xA0, 0x89, 0x4B, 0x7C, 0xBB, 0xD6, 0x1F, 0x6C, 0x4F, 0xF6, 0x20, 0x2B, 0x43, 0xDD),
    0x0FD: (0xB4, 0xEF, 0xF8, 0x49, 0x1E, 0xE5, 0xC2, 0xC0, 0x97, 0x19, 0x3C, 0xC9, 0xF1, 0x98, 0xD6, 0x61),
    0x101: (0xAA,),
    0x102: (0xD7, 0x12, 0x85, 0x7E, 0x0B, 0x34, 0xFA, 0x16, 0x7A, 0x25, 0x2D, 0x8F, 0x04, 0x8E, 0x5D, 0x35),
    0x106: (0x07,),
    0x10B: (0x77, 0x5C, 0xA0, 0x89, 0x4B, 0x7C, 0xBB, 0xD6, 0x1F, 0x6C, 0x4F, 0xF6, 0x20, 0x2B, 0x43, 0xDD),
    0x116: (0xAC,), 0x117: (0x16,),
    0x120: (0xC4, 0xE2, 0x4F, 0xE4, 0xF8, 0x2F, 0x56, 0x81, 0x9F, 0xE5, 0x83, 0x44, 0x05, 0x3F, 0x97, 0xDF),
    0x121: (0xE9, 0x65, 0xAE, 0x6B, 0x7B, 0x35, 0xE5, 0x5F, 0x4E, 0xC7, 0x86, 0xA2, 0xBB, 0xDD, 0xEB, 0xB4),
    0x122: (0x37, 0x7D, 0xF3, 0xA9, 0x18, 0x46, 0x6D, 0x4D, 0x3D, 0x71, 0x92, 0x9C, 0xE5, 0x32, 0x10, 0xB9),
    0x126: (0xDA,),
    0x12B: (0x6A, 0x38, 0xB4, 0x27, 0x22, 0xEF, 0xE1, 0xBB, 0xF8, 0x80, 0x84, 0x49, 0xC7, 0x9E, 0x1E, 0x2B),
    0x12E: (0xF8, 0xE5, 0x97, 0xC9, 0xD6, 0x07, 0x47, 0x21, 0x66, 0xDD, 0xCF, 0x6F, 0xA1, 0x94, 0x74, 0x63),
    0x139: (0xED, 0x03, 0x1C, 0x13, 0xC6, 0x23, 0x78, 0x7A, 0x8B, 0x40, 0x14, 0x51, 0xBF, 0x68, 0x32, 0xBA),
    0x13D: (0x20, 0xCA, 0x68, 0xD5, 0x1B, 0x31, 0xE2, 0xDA, 0x08, 0x0A, 0xD4, 0xDE, 0x9C, 0xE4, 0x35, 0x5B),
    0x14C: (0x16, 0x35, 0x59, 0x15, 0x9A, 0x2A, 0x97, 0xB8, 0x0E, 0x4E, 0x30, 0xCC, 0xB3, 0x07, 0x01, 0xAD),
    0x14D: (0x1A, 0x65, 0x81, 0x96, 0xC0, 0xDF, 0x11, 0x92, 0xD3, 0x61, 0xC6, 0x95, 0x8C, 0x29, 0x21, 0xB5),
    0x187: (0x7F, 0xED, 0x17, 0xC2, 0x7C, 0xEB, 0x44, 0x21, 0x01, 0xFA, 0xDB, 0x15, 0x4A, 0x6B, 0x23, 0x05),
    0x1A4: (0x69, 0xBB, 0x54, 0xE6, 0x4E, 0x46, 0x8D, 0x7B, 0xEA, 0x87, 0xE9, 0xB3, 0x63, 0xCE, 0xF8, 0xBF),
    0x1AB: (0x13, 0x21, 0x9B, 0x6A, 0x9A, 0x62, 0xD4, 0x65, 0x18, 0xF1, 0xAB, 0x16, 0x32, 0x89, 0xE7, 0x26),
    0x1F0: (0x2F, 0x3C, 0x22, 0x60, 0x18, 0xEB, 0x63, 0x76, 0xC5, 0x91, 0x0F, 0x27, 0x34, 0x04, 0x7F, 0x02),
    0x20A: (0x9D, 0xE8, 0x36, 0xA1, 0xCA, 0x3B, 0x1D, 0x33, 0xE0, 0xD5, 0xBB, 0x5F, 0xAE, 0x3C, 0x31, 0x9F),
    0x26B: (0xCE, 0xCC, 0xBD, 0x69, 0xA1, 0x3C, 0x18, 0x76, 0x0F, 0x04, 0xF2, 0x3A, 0x93, 0x24, 0x19, 0x51),
    0x30C: (0x0F,), 0x30F: (0x0C,), 0x324: (0x27,),
    0x3BE: (0x1F, 0x28, 0xC6, 0x85, 0xE6, 0xF8, 0xB0, 0x19, 0x5B, 0x64, 0x35, 0x21, 0xE4, 0xF7, 0x9C, 0x24),
    0x3C0: (0xC3,),
    0x3D5: (0xC5, 0x39, 0xC7, 0xF9, 0x92, 0xD8, 0x24, 0xCE, 0xF1, 0xB5, 0x7A, 0xC4, 0xBC, 0x60, 0xE3, 0xD1),
    0x65D: (0xAC, 0xB3, 0xAB, 0xEB, 0x7A, 0xE1, 0x3B, 0xF7, 0x73, 0xBA, 0x7C, 0x9E, 0x06, 0x5F, 0x02, 0xD9),
}  # fmt: skip

_CRC8H2F_TABLE = _crc8_table(0x2F)


class VwMqbProfile(IntegrityProfile):
    """``vw-mqb``: Volkswagen MQB's AUTOSAR E2E profile 2-style CRC (opendbc's
    `volkswagen_mqb_meb_checksum`): CRC-8H2F (polynomial 0x2F, initial 0xFF, final XOR 0xFF) over
    the payload bytes but the checksum (byte 0), then the message's data ID for the alive counter
    (the low nibble of byte 1, 4 bits, +1 per frame), `data_ids` (default `VW_MQB_DATA_IDS`). A
    message whose identifier has no data ID is refused when the codec is built."""

    name = "vw-mqb"

    def __init__(self, data_ids: dict[int, tuple[int, ...]] | None = None) -> None:
        self.data_ids = dict(VW_MQB_DATA_IDS if data_ids is None else data_ids)

    def _pads(self, arbitration_id: int) -> tuple[int, ...]:
        pads = self.data_ids.get(arbitration_id)
        if pads is None:
            known = ", ".join(f"0x{i:X}" for i in sorted(self.data_ids))
            raise ProfileError(
                f"vw-mqb: no E2E data ID for message 0x{arbitration_id:X} (known: {known}); "
                "register a profile with its data IDs"
            )
        return pads * 16 if len(pads) == 1 else pads

    def checksum(self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, keep: bytes) -> int:
        pads = self._pads(arbitration_id)
        table = _CRC8H2F_TABLE
        crc = 0xFF
        for i in range(len(data)):
            if keep[i]:
                crc = table[crc ^ (data[i] & keep[i])]
        counter = data[1] & 0x0F if len(data) > 1 else 0
        return table[crc ^ pads[counter]] ^ 0xFF

    def checker(
        self, arbitration_id: int, is_extended: bool, keep: bytes
    ) -> Callable[[bytes | bytearray], int]:
        self._pads(arbitration_id)  # refused now, not at the first frame
        return super().checker(arbitration_id, is_extended, keep)


_PROFILES: dict[str, Callable[[], IntegrityProfile]] = {
    Crc8J1850Profile.name: Crc8J1850Profile,
    NibbleSumProfile.name: NibbleSumProfile,
    IdSumProfile.name: IdSumProfile,
    NoIntegrityProfile.name: NoIntegrityProfile,
    ToyotaProfile.name: ToyotaProfile,
    HyundaiNibbleProfile.name: HyundaiNibbleProfile,
    HyundaiCrc8Profile.name: HyundaiCrc8Profile,
    HondaProfile.name: HondaProfile,
    SubaruProfile.name: SubaruProfile,
    VwMqbProfile.name: VwMqbProfile,
}


def register_profile(name: str, factory: Callable[[], IntegrityProfile]) -> None:
    """Make a vehicle-specific profile selectable by `name` in the configuration."""
    _PROFILES[name] = factory


def profile_names() -> tuple[str, ...]:
    """Names of the registered profiles, sorted."""
    return tuple(sorted(_PROFILES))


def get_profile(name: str) -> IntegrityProfile:
    """A new instance of the profile registered as `name`; KeyError if none is."""
    return _PROFILES[name]()
