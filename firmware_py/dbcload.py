"""Loading DBC files: strictly, as the shipped contract needs, or leniently, as production DBCs need.

Strict (the default) is cantools' `strict=True`: overlapping signals, signals beyond the
frame and over-long IDs are refused. Lenient (`[contract] dbc_strict = false`, `--no-strict`)
loads what production DBCs hold and cantools' strict mode refuses:

- signals that overlap (a message multiplexed by convention rather than by DBC mux syntax:
  which of them a frame carries is the mapping's business, not the loader's);
- message IDs with flag bits. A DBC's ID is a 32-bit number whose bit 31 marks a 29-bit
  (extended) identifier; some tools set bits 29-30 as well (for their own frame-format flags).
  Lenient loading keeps the low 29 bits, the identifier, and bit 31; bits 29-30 are dropped,
  and an identifier that is then above 0x7FF without bit 31 is taken as extended, the only
  frame it can be. Every reference to the message (`CM_`, `BA_`, `VAL_`, `SIG_VALTYPE_`,
  `BO_TX_BU_`, `SG_MUL_VAL_`) follows (`mask_flagged_ids` returns what was changed);
- two slips of syntax that break cantools' parser even with `strict=False`, seen in opendbc's
  files: a message comment without its `BO_` (`CM_ 145 "...";`, read as `CM_ BO_ 145 "...";`), and
  a `VAL_` line whose closing `;` is missing (`repair_syntax`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from .errors import ConfigError

#: The DBC's extended-frame bit of a message ID, and the 29 bits of the identifier.
DBC_EXTENDED_BIT = 0x8000_0000
_ID_BITS = 0x1FFF_FFFF
_MAX_STANDARD_ID = 0x7FF
#: Keywords that are followed by a message ID in a DBC.
_ID_REFERENCE = re.compile(r"\b(BO_|SG_|VAL_|SIG_VALTYPE_|BO_TX_BU_|SG_MUL_VAL_)([ \t]+)(\d+)\b")
_MESSAGE = re.compile(r"^[ \t]*BO_[ \t]+(\d+)\b", re.MULTILINE)


def masked_id(dbc_id: int) -> int:
    """The DBC message ID `dbc_id` with flag bits 29-30 dropped (bit 31 set when the identifier
    needs 29 bits); unchanged when it has none."""
    identifier = dbc_id & _ID_BITS
    if dbc_id & DBC_EXTENDED_BIT or identifier > _MAX_STANDARD_ID:
        return identifier | DBC_EXTENDED_BIT
    return identifier


def mask_flagged_ids(text: str) -> tuple[str, dict[int, int]]:
    """`text` with every message ID that carries flag bits replaced by `masked_id` of it, and
    the IDs replaced (old -> new, DBC numbering)."""
    changed = {}
    for match in _MESSAGE.finditer(text):
        old = int(match.group(1))
        new = masked_id(old)
        if new != old:
            changed[old] = new
    if not changed:
        return text, changed

    def replace(match: re.Match[str]) -> str:
        old = int(match.group(3))
        return f"{match.group(1)}{match.group(2)}{changed.get(old, old)}"

    return _ID_REFERENCE.sub(replace, text), changed


_COMMENT_WITHOUT_BO = re.compile(r"^([ \t]*CM_[ \t]+)(\d+[ \t]+\")", re.MULTILINE)
_VAL_WITHOUT_END = re.compile(r"^([ \t]*VAL_[ \t]+\d+[ \t]+\w+.*\")[ \t]*$", re.MULTILINE)


def repair_syntax(text: str) -> str:
    """`text` with a message comment's missing `BO_` supplied and a `VAL_` line's missing `;` added."""
    text = _COMMENT_WITHOUT_BO.sub(r"\1BO_ \2", text)
    return _VAL_WITHOUT_END.sub(r"\1 ;", text)


def load_dbc(path: Path, strict: bool = True) -> Any:
    """Load the DBC at `path` with cantools, strictly or leniently (the module docstring); any
    failure becomes a `ConfigError`."""
    import cantools

    if path.exists() and not path.is_file():  # a FIFO would block the load, a device never end it
        raise ConfigError(str(path), "", "not a regular file", "a DBC file")
    try:
        if strict:
            return cantools.database.load_file(str(path), database_format="dbc", strict=True)
        text = path.read_text(encoding="cp1252", errors="replace")  # cantools' own default for DBCs
        db = cantools.database.Database(strict=False)
        db.add_dbc_string(mask_flagged_ids(repair_syntax(text))[0])
        return db
    except FileNotFoundError:
        raise ConfigError(str(path), "", "no such file", "a DBC file") from None
    except Exception as exc:  # cantools raises many unrelated types for bad input
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        expected = (
            "a DBC that cantools loads with strict=True (production DBCs: dbc_strict = false, or --no-strict)"
            if strict
            else "a DBC that cantools loads with strict=False"
        )
        raise ConfigError(str(path), "", f"a DBC that does not load ({text})", expected) from None
