"""Persistence: atomic, versioned, checksummed; every kind of bad file falls back with a reason."""

from __future__ import annotations

import os
import struct
import zlib

import pytest

from firmware_py.persistence import MAGIC, decode_state, encode_state, load_state, save_state

VALUES = [0.7712, 1.5e-5, -3.25, 42.0]


def test_round_trip(tmp_path) -> None:
    path = tmp_path / "sub" / "state.bin"
    save_state(path, "filtered_rls", VALUES)
    state, why = load_state(path, "filtered_rls", 0.5, 1.5)
    assert why == "" and state is not None
    assert state.law == "filtered_rls" and list(state.values) == VALUES
    assert not [p for p in path.parent.iterdir() if p.name != "state.bin"]  # no temporary left behind


def test_save_replaces_atomically(tmp_path, monkeypatch) -> None:
    """A kill between writing the temporary file and the rename leaves the old file intact."""
    path = tmp_path / "state.bin"
    save_state(path, "paper", [0.9])

    def killed(src, dst):  # the process dies right before the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        save_state(path, "paper", [1.1])
    monkeypatch.undo()
    state, _ = load_state(path, "paper", 0.5, 1.5)
    assert state is not None and state.values == (0.9,)


def test_missing_file(tmp_path) -> None:
    state, why = load_state(tmp_path / "none.bin", "paper", 0.5, 1.5)
    assert state is None and "no saved state" in why


@pytest.mark.parametrize("cut", [0, 1, 5, 12, 20, 30])
def test_truncated_file_at_any_length(tmp_path, cut: int) -> None:
    blob = encode_state("paper", VALUES)
    path = tmp_path / "state.bin"
    path.write_bytes(blob[:cut])
    state, why = load_state(path, "paper", -100, 100)
    assert state is None and ("truncated" in why or "checksum" in why)


def test_every_single_bit_flip_is_detected() -> None:
    blob = encode_state("paper", VALUES)
    for i in range(len(blob) * 8):
        damaged = bytearray(blob)
        damaged[i // 8] ^= 1 << (i % 8)
        with pytest.raises(ValueError):
            decode_state(bytes(damaged))


def test_wrong_version_magic_nan_law_and_range(tmp_path) -> None:
    def with_crc(body: bytes) -> bytes:
        return body + struct.pack("<I", zlib.crc32(body))

    body = encode_state("paper", [0.9])[:-4]
    with pytest.raises(ValueError, match="version"):
        decode_state(with_crc(body[:4] + struct.pack("<H", 99) + body[6:]))
    with pytest.raises(ValueError, match="not a torquecomp"):
        decode_state(with_crc(b"XXXX" + body[4:]))
    nan_body = body[:-8] + struct.pack("<d", float("nan"))
    with pytest.raises(ValueError, match="non-finite"):
        decode_state(with_crc(nan_body))
    assert body.startswith(MAGIC)
    path = tmp_path / "state.bin"
    save_state(path, "paper", [0.9])
    state, why = load_state(path, "filtered_rls", 0.5, 1.5)
    assert state is None and "saved by law 'paper'" in why
    save_state(path, "paper", [7.0])
    state, why = load_state(path, "paper", 0.5, 1.5)
    assert state is None and "outside" in why


@pytest.mark.parametrize(
    ("index", "value", "why"),
    [
        (2, 1e300, "information about C"),  # the issue's: C^ frozen at 0.5 for 55 s, CONVERGED
        (2, 1e12, "information about C"),  # ... and this one survived every later save
        (4, 1e13, "information about the delay"),
        (5, 1e7, "residual power"),
        (1, 0.2, "delay"),
        (6, 2.0**60, "adapt_periods"),
    ],
)
def test_a_state_with_a_valid_checksum_but_absurd_internals_is_refused_and_kept(
    tmp_path, caplog, shipped_config, index: int, value: float, why: str
) -> None:
    """Every field of a restored state is checked against the law's own bounds
    (`FilteredRlsLaw.state_bounds`); a refused file is kept as NAME.rejected, C^0 is used."""
    from firmware_py.estimator import Estimator
    from firmware_py.statesaver import REJECTED_SUFFIX, restore_state

    cfg = shipped_config
    est = Estimator(cfg.vehicle, cfg.estimator, cfg.law_params["filtered_rls"])
    values = [0.5, 0.0005, 32.5, 3.7, 42.7, 0.99, 3.0]  # a state after a paper run, C^ at c_min
    est.import_state(values)  # as it is: accepted
    values[index] = value
    path = tmp_path / "state.bin"
    save_state(path, "filtered_rls", values)
    fresh = Estimator(cfg.vehicle, cfg.estimator, cfg.law_params["filtered_rls"])
    caplog.set_level("WARNING", logger="torquecomp")
    restore_state(fresh, path)
    assert fresh.c_hat == cfg.estimator.c0 and fresh.state.name == "INIT"
    assert not path.exists() and (tmp_path / ("state.bin" + REJECTED_SUFFIX)).exists()
    assert why in caplog.text


def test_replay_starts_from_a_saved_state_and_saves_the_next(tmp_path, capsys) -> None:
    """`replay --state FILE --save-state FILE`: one ignition cycle of the daemon's persistence."""
    import json

    from firmware_py import cli

    log = tmp_path / "paper.log"
    from vcan_sim.cli import main as sim

    assert sim(["--scenario", "paper", "--c-true", "0.8", "--duration", "30", "--log", str(log)]) == 0
    first, second = tmp_path / "1.state", tmp_path / "2.state"
    capsys.readouterr()
    assert cli.main(["replay", str(log), "--save-state", str(first), "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    saved = decode_state(first.read_bytes())
    assert saved.law == one["law"] and saved.values[0] == one["c_hat_final"] != one["c_hat_start"]
    assert cli.main(["replay", str(log), "--state", str(first), "--save-state", str(second), "--json"]) == 0
    two = json.loads(capsys.readouterr().out)
    assert two["c_hat_start"] == one["c_hat_final"]
    assert two["adapt_periods"] > one["adapt_periods"]  # the law's count carried on
    # a state the law cannot use is an error, not a silent c0
    (tmp_path / "bad.state").write_bytes(b"TQCS")
    other = tmp_path / "other.state"
    save_state(other, "paper", [1.0, 0.0])
    for bad, says in (
        (tmp_path / "bad.state", "truncated"),
        (other, "saved by law 'paper'"),
        (tmp_path / "no", "no saved"),
    ):
        assert cli.main(["replay", str(log), "--state", str(bad)]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1
