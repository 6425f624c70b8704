"""Lenient DBC loading: production DBCs with overlapping signals and IDs with flag bits."""

from __future__ import annotations

from pathlib import Path

import pytest

from firmware_py.config import replace_dbc
from firmware_py.dbcload import DBC_EXTENDED_BIT, load_dbc, mask_flagged_ids, masked_id, repair_syntax
from firmware_py.errors import ConfigError

#: A message ID with bit 30 set, as a tool writes a frame-format flag into it (the 29-bit
#: identifier 0x140639); the error cantools gives for it names it 0x40140639.
FLAGGED_DBC_ID = 0x4014_0639

PRODUCTION_DBC = f"""VERSION ""

NS_ :

BS_:

BU_: EMS

BO_ {FLAGGED_DBC_ID} FLAGGED: 8 EMS
 SG_ SIG_A : 0|8@1+ (1,0) [0|255] "" EMS

BO_ 291 MUXED_BY_CONVENTION: 8 EMS
 SG_ CAN_VERS : 0|6@1+ (1,0) [0|63] "" EMS
 SG_ TQ_STND : 0|6@1+ (1,0) [0|63] "" EMS

CM_ BO_ {FLAGGED_DBC_ID} "a flagged message";
CM_ SG_ {FLAGGED_DBC_ID} SIG_A "its signal";
BA_DEF_ BO_  "GenMsgCycleTime" INT 0 10000;
BA_ "GenMsgCycleTime" BO_ {FLAGGED_DBC_ID} 20;
VAL_ {FLAGGED_DBC_ID} SIG_A 0 "ZERO" 1 "ONE" ;
"""


@pytest.fixture
def production_dbc(tmp_path: Path) -> Path:
    path = tmp_path / "production.dbc"
    path.write_text(PRODUCTION_DBC)
    return path


def test_masked_id_keeps_the_identifier_and_the_extended_bit() -> None:
    assert masked_id(0x123) == 0x123
    assert masked_id(0x123 | DBC_EXTENDED_BIT) == 0x123 | DBC_EXTENDED_BIT
    assert masked_id(FLAGGED_DBC_ID) == 0x0014_0639 | DBC_EXTENDED_BIT  # above 0x7FF: extended
    assert masked_id(0x4000_0123) == 0x123  # a flag on an 11-bit identifier
    assert masked_id(0x6000_0123 | DBC_EXTENDED_BIT) == 0x123 | DBC_EXTENDED_BIT


def test_every_reference_to_a_flagged_message_follows_it() -> None:
    text, changed = mask_flagged_ids(PRODUCTION_DBC)
    new = 0x0014_0639 | DBC_EXTENDED_BIT
    assert changed == {FLAGGED_DBC_ID: new}
    assert str(FLAGGED_DBC_ID) not in text
    for reference in (
        f"BO_ {new} FLAGGED",
        f"CM_ BO_ {new}",
        f"CM_ SG_ {new} SIG_A",
        f"BO_ {new} 20",
        f"VAL_ {new}",
    ):
        assert reference in text
    assert "BO_ 291 MUXED_BY_CONVENTION" in text  # no flag: untouched
    assert mask_flagged_ids("BO_ 291 X: 8 EMS\n") == ("BO_ 291 X: 8 EMS\n", {})


def test_strict_loading_refuses_a_production_dbc_and_says_how_to_load_it(production_dbc: Path) -> None:
    with pytest.raises(ConfigError, match="--no-strict"):
        load_dbc(production_dbc)


def test_lenient_loading_takes_it_whole(production_dbc: Path) -> None:
    db = load_dbc(production_dbc, strict=False)
    flagged = db.get_message_by_name("FLAGGED")
    assert flagged.frame_id == 0x0014_0639 and flagged.is_extended_frame
    assert flagged.cycle_time == 20 and flagged.comment == "a flagged message"
    assert flagged.get_signal_by_name("SIG_A").choices[1] == "ONE"
    muxed = db.get_message_by_name("MUXED_BY_CONVENTION")
    assert {s.name for s in muxed.signals} == {"CAN_VERS", "TQ_STND"}


def test_lenient_loading_repairs_the_slips_of_syntax_of_opendbcs_files(tmp_path: Path) -> None:
    """A message comment without `BO_` (as hyundai_kia_generic.dbc's `CM_ 145 "...";`) and a `VAL_`
    without its `;` (as _toyota_2017.dbc's `VAL_ 865 CLUTCH_RELEASED ...`): cantools refuses both
    even with strict=False; the lenient loader reads them as meant."""
    slips = (
        PRODUCTION_DBC
        + 'CM_ 291 "a comment without its BO_";\n'
        + 'VAL_ 291 CAN_VERS 0 "zero" 1 "one"\n'  # the next statement makes cantools trip over it
        + 'VAL_ 291 TQ_STND 0 "none" ;\n'
    )
    path = tmp_path / "slips.dbc"
    for line in slips.splitlines(True)[-3:-1]:  # each slip alone breaks cantools' parser
        alone = PRODUCTION_DBC + line + ('VAL_ 291 TQ_STND 0 "none" ;\n' if line.startswith("VAL_") else "")
        path.write_text(alone)
        with pytest.raises(ConfigError, match="does not load"):
            _cantools_lenient(path)
    path.write_text(slips)
    db = load_dbc(path, strict=False)
    muxed = db.get_message_by_name("MUXED_BY_CONVENTION")
    assert muxed.comment == "a comment without its BO_"
    assert muxed.get_signal_by_name("CAN_VERS").choices[1] == "one"
    assert repair_syntax('VAL_ 1 X 0 "a" ;\n') == 'VAL_ 1 X 0 "a" ;\n'  # a whole line stays as it is
    assert repair_syntax('CM_ BO_ 1 "x";\n') == 'CM_ BO_ 1 "x";\n'


def _cantools_lenient(path: Path) -> None:
    """cantools' own strict=False load of `path`, its failure as a ConfigError (as `load_dbc`'s)."""
    import cantools

    try:
        cantools.database.load_file(str(path), strict=False)
    except Exception as exc:
        raise ConfigError(str(path), "", f"a DBC that does not load ({exc})", "a DBC") from None


def test_lenient_loading_still_refuses_what_is_no_dbc(tmp_path: Path) -> None:
    path = tmp_path / "broken.dbc"
    path.write_text("BO_ x y z\n")
    with pytest.raises(ConfigError, match="strict=False"):
        load_dbc(path, strict=False)


def test_the_configuration_key_and_the_override(shipped_config) -> None:
    assert shipped_config.contract.dbc_strict is True
    lenient = replace_dbc(shipped_config, strict=False)
    assert lenient.contract.dbc_strict is False and lenient.contract.dbc == shipped_config.contract.dbc
    assert replace_dbc(shipped_config) is shipped_config
    other = replace_dbc(shipped_config, Path("other.dbc"))
    assert other.contract.dbc == Path("other.dbc") and other.contract.dbc_strict is True


def test_dbc_list_shows_any_dbc_without_a_mapping(production_dbc: Path, capsys) -> None:
    from firmware_py.cli import main

    assert main(["dbc", "list", "--dbc", str(production_dbc)]) == 2
    assert "--no-strict" in capsys.readouterr().err
    assert main(["dbc", "list", "--dbc", str(production_dbc), "--no-strict"]) == 0
    out = capsys.readouterr().out
    assert "no mapping" in out and "0x00140639 FLAGGED" in out and "TQ_STND" in out
