"""Fault injection: the grammar, and every fault visible in the log where and as specified."""

from __future__ import annotations

import functools
import hashlib
import io
import itertools
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from firmware_py.integrity import get_profile
from vcan_sim.attack import ATTACKER_KEY
from vcan_sim.attacks import (
    Contract,
    Duplicate,
    FdSign,
    Reorder,
    Spoof,
    Transform,
    ValueFault,
    Window,
    apply,
)
from vcan_sim.candump import DEFAULT_EPOCH_S, parse_line
from vcan_sim.cli import main as cli_main
from vcan_sim.faults import BITS_PER_FRAME, Fault, FaultSpecError, parse_fault, parse_faults
from vcan_sim.frames import ECU_SIGNALS, FramePacker, build_packers, load_database
from vcan_sim.offline import run_offline
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour, FrameStream, SimFrame

DB = load_database()
PACKERS = build_packers(DB)
FD = build_packers(load_database(Path(__file__).resolve().parent.parent / "dbc" / "torquecomp_p2_fd.dbc"))
PROFILE = get_profile("torquecomp-crc8")
KEEP = b"\xff" * 7 + b"\x00"
MESSAGES = tuple(ECU_SIGNALS)
EPOCH_US = DEFAULT_EPOCH_S * 1_000_000
SEED = 4
SPECS = [
    "drop:ENG_1:0.2",
    "delay:MOT_1:0.025@5-8",
    "checksum:ABS_1:3-4",
    "counter-stuck:TCU_1:6-7",
    "counter-skip:HCU_1:8-9",
    "length:ENG_2:4-5",
    "silent:ENG_2:10-11",
]


def test_grammar_parses() -> None:
    inf = math.inf
    assert parse_fault("drop:ENG_1:0.05", MESSAGES) == Fault(
        "drop", "ENG_1", 0.05, 0.0, inf, "drop:ENG_1:0.05"
    )
    f = parse_fault("delay:MOT_1:0.02@3-4", MESSAGES)
    assert (f.kind, f.message, f.value, f.start_s, f.end_s) == ("delay", "MOT_1", 0.02, 3.0, 4.0)
    assert parse_fault("checksum:ABS_1:10-12", MESSAGES).start_s == 10.0
    assert parse_fault("length:ENG_1:1-2", MESSAGES).value == 7.0
    assert parse_fault("length:ENG_1:1-2:3", MESSAGES).value == 3.0
    assert parse_fault("silent:ENG_1:30-32", MESSAGES).end_s == 32.0
    f = parse_fault("flood:0.8", MESSAGES)
    assert (f.kind, f.message, f.value, f.end_s) == ("flood", "", 0.8, inf)
    assert parse_fault("flood:0.5@1-2", MESSAGES).start_s == 1.0


@pytest.mark.parametrize(
    "spec",
    [
        "",
        "boom:ENG_1:1-2",
        "drop",
        "drop:ENG_1",
        "drop:NOPE:0.1",
        "drop:ENG_1:x",
        "drop:ENG_1:1.5",
        "drop:ENG_1:0.1@5",
        "delay:MOT_1:0",
        "delay:MOT_1:2",
        "checksum:ABS_1:12-10",
        "checksum:ABS_1:-1-2",
        "checksum:ABS_1:10",
        "checksum:ABS_1:1-2:3",
        "length:ENG_1:1-2:9",
        "length:ENG_1:1-2:2.5",
        "flood:0",
        "flood:1.5",
        "flood:nan",
        "silent:ENG_1:1-inf",
    ],
)
def test_grammar_rejects_with_one_line(spec: str) -> None:
    with pytest.raises(FaultSpecError) as info:
        parse_faults([spec], MESSAGES)
    text = str(info.value)
    assert "\n" not in text and text.startswith("--fault ")


@pytest.fixture(scope="module")
def faulty() -> dict[str, list[tuple[int, bytes]]]:
    """ECU frames by message name (time µs, payload) of a 15 s run with all the SPECS at once."""
    out = io.StringIO()
    bus = EcuBehaviour(seed=SEED, faults=parse_faults(SPECS, MESSAGES))
    run_offline(build_simulation(ScenarioConfig("paper", duration_s=15.0)), PACKERS, bus, 15.0, out, None)
    frames: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    for line in out.getvalue().splitlines():
        t, _, cid, data = parse_line(line)
        frames[DB.get_message_by_frame_id(cid).name].append((t - EPOCH_US, data))
    return frames


@functools.cache
def _phase_us(name: str) -> float:
    """Nominal bus time of the message's frames modulo its period (the same seed gives the same phases)."""
    stream = FrameStream(
        build_simulation(ScenarioConfig("paper", duration_s=1.0)), PACKERS, EcuBehaviour(seed=SEED)
    )
    return stream.slots[name].phase_steps * 1000.0 + stream.slots[name].latency_s * 1e6


def _sample_index(name: str, t_us: int) -> int:
    """Index k of the frame sampled at k × 10 ms + phase, from its (undelayed) bus time."""
    return round((t_us - _phase_us(name)) / 10_000)


def _counter(name: str, data: bytes) -> int:
    return int(DB.get_message_by_name(name).decode(data, decode_choices=False)["AliveCounter"])


def test_untouched_messages_are_intact(faulty: dict[str, list[tuple[int, bytes]]]) -> None:
    # outside their windows the faulted messages are normal too
    for name, frames in faulty.items():
        for t, data in frames:
            if (name == "ABS_1" and 3_000_000 <= t < 4_002_000) or (
                name == "ENG_2" and 4_000_000 <= t < 5_002_000
            ):
                continue
            assert len(data) == 8
            assert PROFILE.checksum(DB.get_message_by_name(name).frame_id, False, data, KEEP) == data[7]


def test_drop_loses_that_share_of_frames_with_counter_gaps(
    faulty: dict[str, list[tuple[int, bytes]]],
) -> None:
    frames = faulty["ENG_1"]
    kept = len(frames)
    expected = 1500
    lost = expected - kept
    # binomial(1500, 0.2): mean 300, σ 15.5
    assert 300 - 4 * 15.5 < lost < 300 + 4 * 15.5
    gaps = 0
    for (t0, d0), (t1, d1) in itertools.pairwise(frames):
        skipped = _sample_index("ENG_1", t1) - _sample_index("ENG_1", t0) - 1
        assert (_counter("ENG_1", d1) - _counter("ENG_1", d0)) % 16 == (skipped + 1) % 16
        gaps += skipped
    assert (
        gaps + (_sample_index("ENG_1", frames[0][0])) + (1499 - _sample_index("ENG_1", frames[-1][0])) == lost
    )


def test_delay_shifts_the_frames_sampled_in_its_window(faulty: dict[str, list[tuple[int, bytes]]]) -> None:
    phase = _phase_us("MOT_1")
    delayed = []
    for t, data in faulty["MOT_1"]:
        offset = (t - phase) % 10_000
        offset = offset - 10_000 if offset > 5_000 else offset
        if abs(offset) > 1_000:
            assert abs(abs(offset) - 5_000) <= 301  # 25 ms late is half a period off the phase
            delayed.append((t, data))
        else:
            assert abs(offset) <= 301
    assert len(delayed) == 300
    # sampled in [5, 8) s, on the bus 25 ms later, with their counters (content unchanged)
    assert delayed[0][0] - 1_000 >= 5_025_000 and delayed[-1][0] < 8_026_000
    assert len(faulty["MOT_1"]) == 1500


def test_checksum_is_wrong_exactly_in_its_window(faulty: dict[str, list[tuple[int, bytes]]]) -> None:
    bad = [
        t
        for t, data in faulty["ABS_1"]
        if PROFILE.checksum(DB.get_message_by_name("ABS_1").frame_id, False, data, KEEP) != data[7]
    ]
    assert len(bad) == 100
    assert bad[0] >= 3_000_000 and bad[-1] < 4_002_000
    assert all(_sample_index("ABS_1", t) in range(300, 400) for t in bad)


def test_counter_stuck_and_skip(faulty: dict[str, list[tuple[int, bytes]]]) -> None:
    tcu = [(_sample_index("TCU_1", t), _counter("TCU_1", d)) for t, d in faulty["TCU_1"]]
    stuck_value = tcu[599][1]
    for k, c in tcu:
        if 600 <= k < 700:
            assert c == stuck_value
        elif k >= 700:
            assert c == (stuck_value + k - 699) % 16
        else:
            assert c == k % 16
    hcu = [(_sample_index("HCU_1", t), _counter("HCU_1", d)) for t, d in faulty["HCU_1"]]
    for (k0, c0), (k1, c1) in itertools.pairwise(hcu):
        assert k1 == k0 + 1
        assert (c1 - c0) % 16 == (2 if 800 <= k1 < 900 else 1)


def test_length_and_silent(faulty: dict[str, list[tuple[int, bytes]]]) -> None:
    frames = faulty["ENG_2"]
    short = [(t, d) for t, d in frames if len(d) != 8]
    assert len(short) == 100 and all(len(d) == 7 for _, d in short)
    assert all(_sample_index("ENG_2", t) in range(400, 500) for t, _ in short)
    ks = [_sample_index("ENG_2", t) for t, _ in frames]
    assert len(frames) == 1400
    assert not any(1000 <= k < 1100 for k in ks)
    gap = next((t1 - t0) for (t0, _), (t1, _) in itertools.pairwise(frames) if t1 - t0 > 20_000)
    assert gap == pytest.approx(1_010_000, abs=700)
    # the counter resumes where it stopped: silent means not sent, not lost
    i = ks.index(1100)
    assert (_counter("ENG_2", frames[i][1]) - _counter("ENG_2", frames[i - 1][1])) % 16 == 1


def test_flood_fills_the_bus_to_the_given_load() -> None:
    out = io.StringIO()
    bus = EcuBehaviour(seed=1, faults=parse_faults(["flood:0.6@1-2"], MESSAGES))
    run_offline(build_simulation(ScenarioConfig("paper", duration_s=3.0)), PACKERS, bus, 3.0, out, None)
    ecu_ids = {p.frame_id for p in PACKERS.values()}
    dbc_ids = {m.frame_id for m in DB.messages}
    per_second: dict[int, int] = defaultdict(int)
    ecu_count = 0
    for line in out.getvalue().splitlines():
        t, _, cid, data = parse_line(line)
        second = (t - EPOCH_US) // 1_000_000
        per_second[second] += 1
        if cid in ecu_ids:
            ecu_count += 1
        else:
            assert cid not in dbc_ids and 0 <= cid < 0x800 and len(data) == 8
            assert 1_000_000 <= t - EPOCH_US < 2_000_000
    assert ecu_count == 1800  # the ECU frames are all still there
    load = per_second[1] * BITS_PER_FRAME / 1e6
    assert load == pytest.approx(0.6, abs=0.005)
    assert per_second[0] == per_second[2] == 600


# -- the fault campaign's faults (vcan_sim.attacks' transforms, applied where the frames are made) ----

ROOT = Path(__file__).resolve().parent.parent
FD_DBC = ROOT / "dbc" / "torquecomp_p2_fd.dbc"
KEY = bytes.fromhex("8d2e60365f17c7df1040d7501b4a7b5a")
CONTRACT = Contract.load()
FD_CONTRACT = Contract.load(FD_DBC)
WINDOW = Window(1.0, 2.0)
CAMPAIGN_S = 3.0
#: The existing kinds at once, flood included, for the pinned output below.
EXISTING = [*SPECS, "flood:0.3@1-2", "drop:MOT_1:0.5@0.5-1.5"]
#: sha256 of `vcan-sim --duration 12 --seed 4 --fault ...EXISTING --log FILE` (classic) and of the same
#: with `--dbc torquecomp_p2_fd.dbc --key KEY --freshness-start 77`, recorded before the campaign's
#: faults were added: the kinds there were before give the same frames, byte for byte.
EXISTING_CLASSIC_SHA256 = "297c56ff5a16763b65f3ebe6f06016716c294524518047e61a0a6d1d82ba15cd"
EXISTING_FD_SHA256 = "d7319c1ac7c43d5ec40beba05801887194a678e53102940ea628d88bc9d3ee97"


def test_the_existing_kinds_give_the_frames_they_gave(tmp_path: Path) -> None:
    key = tmp_path / "secoc.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    args = ["--duration", "12", "--seed", "4", *itertools.chain(*(("--fault", s) for s in EXISTING))]
    classic, fd = tmp_path / "classic.log", tmp_path / "fd.log"
    assert cli_main([*args, "--log", str(classic)]) == 0
    fd_args = ["--dbc", str(FD_DBC), "--key", str(key), "--freshness-start", "77"]
    assert cli_main([*args, *fd_args, "--log", str(fd)]) == 0
    assert hashlib.sha256(classic.read_bytes()).hexdigest() == EXISTING_CLASSIC_SHA256
    assert hashlib.sha256(fd.read_bytes()).hexdigest() == EXISTING_FD_SHA256


def test_grammar_parses_the_campaigns_faults() -> None:
    f = parse_fault("stuck:ENG_1.EngSpeed@20-40", MESSAGES)
    assert (f.kind, f.message, f.signal, f.value, f.start_s, f.end_s) == (
        "stuck",
        "ENG_1",
        "EngSpeed",
        0.0,
        20.0,
        40.0,
    )
    f = parse_fault("step:MOT_1.MotTrq:-10@20-40", MESSAGES)
    assert (f.kind, f.signal, f.value) == ("step", "MotTrq", -10.0)
    assert parse_fault("spike:ABS_1.WhlSpdFL:3@1-2", MESSAGES).period_s == 1.0
    f = parse_fault("spike:ABS_1.WhlSpdFL:3:0.25@1-2", MESSAGES)
    assert (f.value, f.period_s) == (3.0, 0.25)
    assert parse_fault("drift:TCU_1.InputShaftSpeed:10@1-2", MESSAGES).value == 10.0
    assert parse_fault("noise:ENG_1.EngTrqNetNom:5@1-2", MESSAGES).value == 5.0
    f = parse_fault("duplicate:HCU_1@1-2", MESSAGES)
    assert (f.kind, f.message, f.start_s, f.end_s) == ("duplicate", "HCU_1", 1.0, 2.0)
    assert parse_fault("reorder:ENG_2@1-2", MESSAGES).kind == "reorder"
    f = parse_fault("spoof:ENG_1:10:tracked:EngTrqNetNom=2@20-40", MESSAGES)
    assert (f.kind, f.value, f.tracked, f.scale) == ("spoof", 10.0, True, (("EngTrqNetNom", 2.0),))
    f = parse_fault("spoof:ENG_1:1@20-40", MESSAGES)
    assert (f.value, f.tracked, f.scale) == (1.0, False, ())
    f = parse_fault("spoof:ENG_1:0.5:EngSpeed=1.1:EngTrqNetNom=2@0-1", MESSAGES)
    assert f.scale == (("EngSpeed", 1.1), ("EngTrqNetNom", 2.0))


@pytest.mark.parametrize(
    "spec",
    [
        "stuck:ENG_1.EngSpeed",
        "stuck:ENG_1.EngSpeed@",
        "stuck:ENG_1@1-2",
        "stuck:ENG_1.@1-2",
        "stuck:ENG_1.Nope@1-2",
        "stuck:NOPE.EngSpeed@1-2",
        "stuck:ENG_1.EngSpeed:3@1-2",
        "stuck:ENG_1.AliveCounter@1-2",
        "step:ENG_1.EngSpeed@1-2",
        "step:ENG_1.EngSpeed:x@1-2",
        "step:ENG_1.EngSpeed:inf@1-2",
        "step:ENG_1.EngSpeed:5@2-1",
        "step:ENG_1.EngSpeed:5:6@1-2",
        "spike:ENG_1.EngSpeed:5:0@1-2",
        "spike:ENG_1.EngSpeed:5:1:2@1-2",
        "drift:ENG_1.EngSpeed@1-2",
        "noise:ENG_1.EngSpeed:0@1-2",
        "noise:ENG_1.EngSpeed:-1@1-2",
        "duplicate:ENG_1",
        "duplicate:ENG_1:2@1-2",
        "duplicate:NOPE@1-2",
        "reorder:ENG_1@1",
        "spoof:ENG_1@1-2",
        "spoof:ENG_1:0@1-2",
        "spoof:ENG_1:101@1-2",
        "spoof:ENG_1:nan@1-2",
        "spoof:ENG_1:1:tracked:tracked@1-2",
        "spoof:ENG_1:1:nope@1-2",
        "spoof:ENG_1:1:Nope=2@1-2",
        "spoof:ENG_1:1:EngSpeed=x@1-2",
        "spoof:ENG_1:1",
    ],
)
def test_grammar_rejects_the_campaigns_bad_specs_with_one_line(spec: str) -> None:
    with pytest.raises(FaultSpecError) as info:
        parse_faults([spec], MESSAGES)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"--fault {spec!r}: ")


def _campaign(spec: str, contract: Contract, seed: int) -> Transform:
    """The campaign's transform for `spec`, built as torquecomp_tools.bench.faults builds its cases."""
    kind, _, rest = spec.partition(":")
    if kind in ("duplicate", "reorder"):
        fid = contract[rest.partition("@")[0]].frame_id
        return Duplicate(fid, WINDOW) if kind == "duplicate" else Reorder(fid, WINDOW)
    if kind == "spoof":
        return Spoof(contract["ENG_1"], WINDOW, 10.0, (("EngTrqNetNom", 2.0),), True, seed)
    target, _, args = rest.partition("@")[0].partition(":")
    msg, _, signal = target.partition(".")
    amount, _, period = args.partition(":")
    return ValueFault(contract[msg], signal, kind, float(amount or 0), WINDOW, float(period or 1), seed)


CAMPAIGN_SPECS = [
    "stuck:MOT_1.MotSpeed@1-2",
    "step:ENG_1.EngTrqNetNom:20@1-2",
    "spike:MOT_1.MotSpeed:300:0.25@1-2",
    "drift:ABS_1.WhlSpdFL:2@1-2",
    "noise:TCU_1.InputShaftSpeed:10@1-2",
    "duplicate:HCU_1@1-2",
    "reorder:ENG_2@1-2",
    "spoof:ENG_1:10:tracked:EngTrqNetNom=2@1-2",
]


def _offline(faults: list[str], packers: dict[str, FramePacker] = PACKERS, **bus: Any) -> list[SimFrame]:
    """The frames of an offline run (run_offline's log read back), 3 s of the paper scenario, seed 5."""
    out = io.StringIO()
    config = EcuBehaviour(seed=5, faults=parse_faults(faults, MESSAGES), **bus)
    contract = FD_CONTRACT if packers is not PACKERS else None
    sim = build_simulation(ScenarioConfig("paper", duration_s=CAMPAIGN_S))
    run_offline(sim, packers, config, CAMPAIGN_S, out, None, contract=contract)
    return [(t - EPOCH_US, cid, data) for t, _, cid, data in map(parse_line, out.getvalue().splitlines())]


@functools.cache
def _clean() -> list[SimFrame]:
    return _offline([])


@pytest.mark.parametrize("spec", CAMPAIGN_SPECS)
def test_an_offline_fault_gives_the_campaigns_transform_of_the_clean_run(spec: str) -> None:
    expected = apply(_clean(), _campaign(spec, CONTRACT, 5))
    assert expected != _clean()  # the fault changes the run
    assert _offline([spec]) == expected


def test_the_campaigns_faults_combine_in_the_order_given() -> None:
    specs = [
        "step:ENG_1.EngTrqNetNom:20@1-2",
        "spoof:ENG_1:10:tracked:EngTrqNetNom=2@1-2",
        "reorder:ENG_2@1-2",
    ]
    # a value fault is the ECU's own: under the spoofer, which copies the faulty frames
    expected = apply(_clean(), *(_campaign(s, CONTRACT, 5) for s in specs))
    assert _offline(specs) == expected
    assert _offline(list(reversed(specs))) == apply(
        _clean(), *(_campaign(s, CONTRACT, 5) for s in [specs[0], specs[2], specs[1]])
    )


def test_a_value_fault_keeps_the_checksum_and_counter_and_changes_only_its_signal() -> None:
    coder = CONTRACT["ENG_1"]
    faulty = [f for f in _offline(["step:ENG_1.EngTrqNetNom:20@1-2"]) if f[1] == coder.frame_id]
    clean = [f for f in _clean() if f[1] == coder.frame_id]
    assert [t for t, _, _ in faulty] == [t for t, _, _ in clean]
    changed = 0
    for (t, _, d), (_, _, c) in zip(faulty, clean, strict=True):
        assert coder.checksum_ok(d) and coder.counter(d) == coder.counter(c)
        assert coder.value(d, "EngSpeed") == coder.value(c, "EngSpeed")
        shift = coder.value(d, "EngTrqNetNom") - coder.value(c, "EngTrqNetNom")
        assert shift == pytest.approx(20.0 if WINDOW.contains(t) else 0.0, abs=1e-9)
        changed += d != c
    assert changed == 100  # the window's 100 frames


def test_on_the_signed_fd_contract_the_ecu_signs_the_faulty_value() -> None:
    specs = ["step:ENG_1.EngTrqNetNom:20@1-2", "drift:MOT_1.MotTrq:1@1-2"]
    signed = _offline(specs, FD, key=KEY, freshness_start=9)
    # the FD frames an ECU with the key signs: the campaign's classic faulty frames, signed
    classic = apply(_clean(), *(_campaign(s, CONTRACT, 5) for s in specs))
    assert signed == apply(classic, FdSign(FD_CONTRACT, KEY, 9))
    eng, mot = FD_CONTRACT["ENG_1"], FD_CONTRACT["MOT_1"]
    in_window = 0
    for t, cid, data in signed:
        coder = FD_CONTRACT.by_id[cid]
        assert len(data) == 24 and coder.checksum_ok(data) and coder.mac_ok(data, KEY)
        in_window += cid in (eng.frame_id, mot.frame_id) and WINDOW.contains(t)
    assert in_window == 200


def test_a_spoofer_on_the_fd_contract_signs_without_the_key() -> None:
    frames = _offline(["spoof:ENG_1:1:tracked:EngTrqNetNom=2@1-2"], FD, key=KEY)
    eng = FD_CONTRACT["ENG_1"]
    of_eng = [d for _, cid, d in frames if cid == eng.frame_id]
    forged = [d for d in of_eng if not eng.mac_ok(d, KEY)]
    assert len(of_eng) == 300 + len(forged) and 99 <= len(forged) <= 100
    assert all(eng.checksum_ok(d) and eng.mac_ok(d, ATTACKER_KEY) for d in forged)


def test_a_stream_fault_needs_the_contract_the_packers_were_built_from() -> None:
    config = EcuBehaviour(faults=parse_faults(["duplicate:ENG_1@1-2"], MESSAGES))
    sim = build_simulation(ScenarioConfig("paper", duration_s=1.0))
    with pytest.raises(ValueError, match="ENG_1: the contract is not the one"):
        FrameStream(sim, FD, config)  # FD packers, the installed classic contract
    FrameStream(sim, FD, config, FD_CONTRACT)
