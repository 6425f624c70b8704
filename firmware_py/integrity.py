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

A vehicle-specific rule is added by subclassing `IntegrityProfile` and calling
`register_profile`.
"""

from __future__ import annotations

from collections.abc import Callable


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


_PROFILES: dict[str, Callable[[], IntegrityProfile]] = {
    Crc8J1850Profile.name: Crc8J1850Profile,
    NibbleSumProfile.name: NibbleSumProfile,
    IdSumProfile.name: IdSumProfile,
    NoIntegrityProfile.name: NoIntegrityProfile,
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
