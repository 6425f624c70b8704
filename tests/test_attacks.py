"""vcan_sim.attacks: each transform does what it says, frames stay valid where they should, and the
same arguments give the same frames. Values are read back with cantools and checksums and MACs
recomputed here from the contract's definitions, not with the module's own helpers."""

from __future__ import annotations

import argparse
import itertools
import statistics
from collections import defaultdict
from pathlib import Path

import can
import cantools
import pytest
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from firmware_py.integrity import get_profile
from tests.fakeclock import FakeClock
from vcan_sim.attack import LiveAttacker, ReplayPlan, SpoofPlan, add_parser, run_args
from vcan_sim.attack import main as attack_main
from vcan_sim.attacks import (
    ATTACKER,
    ECU,
    Command,
    Contract,
    Delay,
    Drop,
    Duplicate,
    FdSign,
    Forger,
    Reorder,
    Replay,
    Spoof,
    Tamper,
    TimeJump,
    ValueFault,
    Window,
    apply,
    apply_marked,
    mark,
)
from vcan_sim.frames import build_packers, load_database
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour, FrameStream, SimFrame

DBC_DIR = Path(__file__).resolve().parents[1] / "dbc"
CLASSIC = cantools.database.load_file(str(DBC_DIR / "torquecomp_p2.dbc"))
FD = cantools.database.load_file(str(DBC_DIR / "torquecomp_p2_fd.dbc"))
CONTRACT = Contract(CLASSIC)
FD_CONTRACT = Contract(FD)
CRC = get_profile("torquecomp-crc8")
KEY = bytes(range(16))
WINDOW = Window(3.0, 4.0)  # the engine runs and the clutch locks from 2 s
DURATION_S = 5.0


def _stream(seed: int = 3) -> list[SimFrame]:
    sim = build_simulation(ScenarioConfig("paper", DURATION_S, CProfile(0.77, 0.77, DURATION_S)))
    return list(FrameStream(sim, build_packers(load_database()), EcuBehaviour(seed=seed)).frames(DURATION_S))


CLEAN = _stream()


def _keep(db: cantools.database.Database, frame_id: int) -> bytes:
    """The checksum's keep mask per the DBC comment: the Checksum byte and bytes 8-23 (FD) zeroed."""
    m = db.get_message_by_frame_id(frame_id)
    keep = bytearray(b"\xff" * m.length)
    keep[7] = 0
    keep[8:] = bytes(len(keep) - 8)
    return bytes(keep)


def _crc_ok(db: cantools.database.Database, frame_id: int, data: bytes) -> bool:
    return data[7] == CRC.checksum(frame_id, False, data, _keep(db, frame_id))


def _value(db: cantools.database.Database, frame_id: int, data: bytes, signal: str) -> float:
    return float(db.decode_message(frame_id, data, decode_choices=False)[signal])


def _mac(key: bytes, frame_id: int, data: bytes) -> int:
    """The contract's MAC: AES-128-CMAC over DataID (2 bytes BE) || bytes 0-7 || freshness (8 BE), 64 MSBs."""
    c = CMAC(algorithms.AES(key))
    c.update(frame_id.to_bytes(2, "big") + data[:8] + data[8:16])
    return int.from_bytes(c.finalize()[:8], "big")


def _of(frames: list[SimFrame], frame_id: int) -> list[SimFrame]:
    return [f for f in frames if f[1] == frame_id]


def _in(frames: list[SimFrame], window: Window = WINDOW) -> list[SimFrame]:
    return [f for f in frames if window.start_s * 1e6 <= f[0] < window.end_s * 1e6]


ABS = CONTRACT["ABS_1"]
ENG = CONTRACT["ENG_1"]


def test_the_clean_stream_is_valid_and_decodes_like_cantools() -> None:
    assert all(_crc_ok(CLASSIC, cid, data) for _, cid, data in CLEAN)
    for _, cid, data in CLEAN[:500]:
        coder = CONTRACT.by_id[cid]
        for s in coder.signal_names:
            assert coder.value(data, s) == pytest.approx(_value(CLASSIC, cid, data, s), abs=1e-9)


@pytest.mark.parametrize("kind", ["stuck", "step", "spike", "drift", "noise"])
def test_a_value_fault_keeps_the_frame_valid_and_the_counter_running(kind: str) -> None:
    out = apply(CLEAN, ValueFault(ABS, "WhlSpdFL", kind, 2.0, WINDOW, 0.25, seed=1))
    assert len(out) == len(CLEAN)
    assert all(_crc_ok(CLASSIC, cid, data) for _, cid, data in out)
    for (t0, c0, d0), (t1, c1, d1) in zip(CLEAN, out, strict=True):
        assert (t0, c0) == (t1, c1)
        if c0 != ABS.frame_id or not WINDOW.contains(t0):
            assert d0 == d1
            continue
        for s in ("WhlSpdFR", "WhlSpdRL", "WhlSpdRR", "AliveCounter"):
            assert _value(CLASSIC, c0, d0, s) == _value(CLASSIC, c1, d1, s)


def _fl(frames: list[SimFrame]) -> list[tuple[int, float]]:
    return [(t, _value(CLASSIC, cid, d, "WhlSpdFL")) for t, cid, d in _in(_of(frames, ABS.frame_id))]


def test_step_adds_the_amount_in_the_window_only() -> None:
    out = apply(CLEAN, ValueFault(ABS, "WhlSpdFL", "step", 2.0, WINDOW))
    before, after = _fl(CLEAN), _fl(out)
    assert len(before) == 100
    assert all(b == a - 2.0 for (_, a), (_, b) in zip(after, before, strict=True))


def test_stuck_holds_the_value_of_the_windows_first_frame() -> None:
    out = apply(CLEAN, ValueFault(ABS, "WhlSpdFL", "stuck", 0.0, WINDOW))
    before, after = _fl(CLEAN), _fl(out)
    assert {v for _, v in after} == {before[0][1]}
    assert len({v for _, v in before}) > 1  # the real one moved meanwhile


def test_spike_changes_one_frame_every_period() -> None:
    out = apply(CLEAN, ValueFault(ABS, "WhlSpdFL", "spike", 3.0, WINDOW, period_s=0.25))
    changed = [t for (t, a), (_, b) in zip(_fl(out), _fl(CLEAN), strict=True) if a != b]
    assert len(changed) == 4
    for k, t in enumerate(changed):
        due = (WINDOW.start_s + 0.25 * k) * 1e6
        assert due <= t < due + 10_000  # the first frame at or after each period's start
    assert all(a - b in (0.0, 3.0) for (_, a), (_, b) in zip(_fl(out), _fl(CLEAN), strict=True))


def test_drift_grows_at_the_rate_from_the_windows_start() -> None:
    out = apply(CLEAN, ValueFault(ABS, "WhlSpdFL", "drift", 2.0, WINDOW))
    lsb = 0.03125
    for (t, a), (_, b) in zip(_fl(out), _fl(CLEAN), strict=True):
        assert a - b == pytest.approx(2.0 * (t * 1e-6 - WINDOW.start_s), abs=lsb / 2 + 1e-9)


def test_noise_is_seeded_and_has_the_given_sigma() -> None:
    fault = ValueFault(ABS, "WhlSpdFL", "noise", 0.5, WINDOW, seed=7)
    out = apply(CLEAN, fault)
    assert apply(CLEAN, fault) == out
    assert apply(CLEAN, ValueFault(ABS, "WhlSpdFL", "noise", 0.5, WINDOW, seed=8)) != out
    diffs = [a - b for (_, a), (_, b) in zip(_fl(out), _fl(CLEAN), strict=True)]
    assert abs(statistics.fmean(diffs)) < 0.15
    assert 0.4 < statistics.pstdev(diffs) < 0.6


def test_a_value_saturates_at_the_dbc_range() -> None:
    out = apply(CLEAN, ValueFault(ABS, "WhlSpdFL", "step", 1000.0, WINDOW))
    assert {v for _, v in _fl(out)} == {255.9375}


def test_drop_loses_frames_of_one_message_in_the_window() -> None:
    out = apply(CLEAN, Drop(ENG.frame_id, WINDOW))
    assert _in(_of(out, ENG.frame_id)) == []
    assert [f for f in out if f[1] != ENG.frame_id] == [f for f in CLEAN if f[1] != ENG.frame_id]
    half = apply(CLEAN, Drop(ENG.frame_id, WINDOW, 0.5, seed=2))
    assert half == apply(CLEAN, Drop(ENG.frame_id, WINDOW, 0.5, seed=2))
    assert 30 < len(_in(_of(half, ENG.frame_id))) < 70


def test_delay_moves_the_frames_late_and_keeps_the_stream_in_order() -> None:
    out = apply(CLEAN, Delay(ENG.frame_id, WINDOW, 0.05))
    late = [(t + 50_000 if c == ENG.frame_id and WINDOW.contains(t) else t, c, d) for t, c, d in CLEAN]
    assert sorted(out) == sorted(late)
    assert [f[0] for f in out] == sorted(f[0] for f in out)


def test_duplicate_sends_each_frame_twice() -> None:
    out = apply(CLEAN, Duplicate(ENG.frame_id, WINDOW, 0.0002))
    originals = _in(_of(CLEAN, ENG.frame_id))
    copies = [f for f in _of(out, ENG.frame_id) if f not in CLEAN]
    assert copies == [(t + 200, c, d) for t, c, d in originals]
    assert len(out) == len(CLEAN) + len(originals)
    assert [f[0] for f in out] == sorted(f[0] for f in out)


def test_reorder_swaps_adjacent_frames() -> None:
    out = apply(CLEAN, Reorder(ENG.frame_id, WINDOW))
    a, b = _in(_of(CLEAN, ENG.frame_id)), _in(_of(out, ENG.frame_id))
    assert [f[0] for f in a] == [f[0] for f in b]
    for k in range(0, len(a) - 1, 2):
        assert (b[k][2], b[k + 1][2]) == (a[k + 1][2], a[k][2])
    c = [ENG.counter(d) for _, _, d in b]
    assert c[:4] == [(c[1] + 1) % 16, c[1], (c[1] + 3) % 16, (c[1] + 2) % 16]
    assert [f for f in out if f[1] != ENG.frame_id] == [f for f in CLEAN if f[1] != ENG.frame_id]


@pytest.mark.parametrize("jump_s", [-1.0, 2.0])
def test_time_jump_shifts_the_later_timestamps_in_log_order(jump_s: float) -> None:
    out = apply(CLEAN, TimeJump(3.0, jump_s))
    assert [(c, d) for _, c, d in out] == [(c, d) for _, c, d in CLEAN]
    for (t0, _, _), (t1, _, _) in zip(CLEAN, out, strict=True):
        assert t1 == (t0 + round(jump_s * 1e6) if t0 >= 3_000_000 else t0)


def _counters_by_origin(frames: list[tuple[int, int, bytes, int]], frame_id: int) -> dict[int, list[int]]:
    out: dict[int, list[int]] = defaultdict(list)
    for _, cid, data, origin in frames:
        if cid == frame_id:
            out[origin].append(int(_value(CLASSIC, cid, data, "AliveCounter")))
    return out


@pytest.mark.parametrize("rate", [1.0, 10.0])
@pytest.mark.parametrize("track", [False, True])
def test_spoof_is_a_second_sender_with_a_valid_crc_and_the_scaled_signal(rate: float, track: bool) -> None:
    spoof = Spoof(ENG, WINDOW, rate, (("EngTrqNetNom", 2.0),), track, seed=5)
    out = list(apply_marked(mark(CLEAN), spoof))
    assert out == list(apply_marked(mark(CLEAN), spoof))
    forged = [f for f in out if f[3] == ATTACKER]
    assert len(forged) == round(rate * 100)
    assert all(WINDOW.contains(t) and cid == ENG.frame_id for t, cid, _, _ in forged)
    assert all(_crc_ok(CLASSIC, cid, data) for _, cid, data, _ in forged)
    assert [f[:3] for f in out if f[3] == ECU] == CLEAN
    assert [f[0] for f in out] == sorted(f[0] for f in out)
    latest: tuple[int, bytes] | None = None  # (counter on the bus, latest real payload)
    last_counter = -1
    own = []
    for _, cid, data, origin in out:
        if cid != ENG.frame_id:
            continue
        counter = int(_value(CLASSIC, cid, data, "AliveCounter"))
        if origin == ECU:
            latest = (counter, data)
        else:
            assert latest is not None
            real = latest[1]
            assert _value(CLASSIC, cid, data, "EngTrqNetNom") == pytest.approx(
                2.0 * _value(CLASSIC, cid, real, "EngTrqNetNom"), abs=0.051
            )
            assert _value(CLASSIC, cid, data, "EngSpeed") == _value(CLASSIC, cid, real, "EngSpeed")
            if track:
                assert counter == (last_counter + 1) % 16
            own.append(counter)
        last_counter = counter
    if not track:
        assert all(b == (a + 1) % 16 for a, b in itertools.pairwise(own))


def test_spoof_changes_with_its_seed() -> None:
    a = apply(CLEAN, Spoof(ENG, WINDOW, 1.0, seed=1))
    b = apply(CLEAN, Spoof(ENG, WINDOW, 1.0, seed=2))
    assert a != b


def test_forger_waits_for_a_real_frame() -> None:
    forger = Forger(ENG, (("EngTrqNetNom", 2.0),), track_counter=True)
    assert forger.forge() is None
    data = next(d for _, c, d in CLEAN if c == ENG.frame_id and ENG.value(d, "EngTrqNetNom") > 10)
    forger.observe(data)
    forged = forger.forge()
    assert forged is not None and _crc_ok(CLASSIC, ENG.frame_id, forged)
    assert ENG.counter(forged) == (ENG.counter(data) + 1) % 16


# --- the FD contract ----------------------------------------------------------------------------------

SIGNED = list(apply_marked(mark(CLEAN), FdSign(FD_CONTRACT, KEY)))
FD_ENG = FD_CONTRACT["ENG_1"]


def test_fd_sign_gives_the_fd_layout_with_a_valid_crc_and_mac() -> None:
    fresh: dict[int, int] = {}
    for (t0, c0, d0), (t1, c1, d1, _) in zip(CLEAN, SIGNED, strict=True):
        assert (t0, c0, len(d1)) == (t1, c1, 24)
        assert d1[:7] == d0[:7]
        assert _crc_ok(FD, c1, d1)
        assert int.from_bytes(d1[16:24], "big") == _mac(KEY, c1, d1)
        freshness = int.from_bytes(d1[8:16], "big")
        assert freshness == fresh.get(c1, 0) + 1
        fresh[c1] = freshness
        for s in CLASSIC.get_message_by_frame_id(c0).signal_tree:
            if s != "Checksum":
                assert _value(FD, c1, d1, s) == _value(CLASSIC, c0, d0, s)


def test_tamper_keeps_the_crc_and_breaks_the_mac() -> None:
    out = list(Tamper(FD_ENG, "EngTrqNetNom", 2.0, WINDOW)(SIGNED))
    for before, after in zip(SIGNED, out, strict=True):
        if before[1] == FD_ENG.frame_id and WINDOW.contains(before[0]):
            assert after[3] == ATTACKER
            assert _crc_ok(FD, after[1], after[2])
            assert after[2][8:] == before[2][8:]
            if _value(FD, after[1], before[2], "EngTrqNetNom") != 0:
                assert int.from_bytes(after[2][16:24], "big") != _mac(KEY, after[1], after[2])
        else:
            assert after == before


def test_replay_resends_recorded_frames_unchanged_later() -> None:
    record = Window(1.0, 2.0)
    out = list(Replay(FD_ENG.frame_id, record, 2.5)(SIGNED))
    replayed = [f for f in out if f[3] == ATTACKER]
    recorded = [f for f in SIGNED if f[1] == FD_ENG.frame_id and record.contains(f[0])]
    assert [(t, c, d) for t, c, d, _ in replayed] == [(t + 2_500_000, c, d) for t, c, d, _ in recorded]
    assert [f[0] for f in out] == sorted(f[0] for f in out)


def test_spoof_without_the_key_tracks_the_freshness_and_fails_the_mac() -> None:
    attacker_key = bytes(16)
    out = list(Spoof(FD_ENG, WINDOW, 1.0, (("EngTrqNetNom", 2.0),), True, 1, attacker_key)(SIGNED))
    greatest = 0
    forged = 0
    for _, cid, data, origin in out:
        if cid != FD_ENG.frame_id:
            continue
        freshness = int.from_bytes(data[8:16], "big")
        if origin == ATTACKER:
            forged += 1
            assert freshness == greatest + 1
            assert _crc_ok(FD, cid, data)
            assert int.from_bytes(data[16:24], "big") != _mac(KEY, cid, data)
            assert int.from_bytes(data[16:24], "big") == _mac(attacker_key, cid, data)
        greatest = max(greatest, freshness)
    assert forged == 100


def test_a_command_frame_carries_the_command_and_its_mac() -> None:
    coder = FD_CONTRACT["TQC_CMD"]
    out = list(Command(coder, 2.0, 1, 1.2, KEY, 77, ATTACKER, 3)(SIGNED))
    (cmd,) = [f for f in out if f[1] == 0x310]
    t, cid, data, origin = cmd
    assert (t, origin, len(data)) == (2_000_000, ATTACKER, 24)
    decoded = FD.decode_message(cid, data, decode_choices=False)
    assert (decoded["Command"], decoded["CHatCmd"], decoded["AliveCounter"]) == (1, 1.2, 3)
    assert decoded["SecOcFreshness"] == 77
    assert _crc_ok(FD, cid, data)
    assert decoded["SecOcMac"] == _mac(KEY, cid, data)
    assert [f for f in out if f[1] != 0x310] == SIGNED


def test_window_must_not_be_empty() -> None:
    with pytest.raises(ValueError):
        Window(2.0, 2.0)


# --- the live attacker on python-can's virtual bus ----------------------------------------------------

P = 2.0**-10  # s: the attacker's period; real frames every 10 P (about 10 ms), times exact in binary


def _buses(channel: str) -> tuple[can.BusABC, can.BusABC, can.BusABC]:
    """The real sender's, a watcher's and the attacker's bus on one virtual channel (each hears
    the others, not itself: receive_own_messages=False)."""
    return tuple(can.Bus(interface="virtual", channel=channel) for _ in range(3))  # type: ignore[return-value]


def _real_eng_frames(n: int) -> list[bytes]:
    frames = [d for t, c, d in CLEAN if c == ENG.frame_id and t >= 3_000_000]
    assert all(ENG.value(d, "EngTrqNetNom") > 10.0 for d in frames[:n])
    return frames[:n]


def _play(real: can.BusABC, attacker: LiveAttacker, clock: FakeClock, payloads: list[bytes]) -> None:
    """The real sender's frames every 10 P on the fake clock, the attacker polled every P/8."""
    for k, data in enumerate(payloads):
        while clock.now_s < 10 * P * k:
            clock.advance(P / 8)
            attacker.poll(0.0)
        real.send(can.Message(arbitration_id=ENG.frame_id, data=data, is_extended_id=False))
        attacker.poll(0.0)


def _drain(bus: can.BusABC) -> list[bytes]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(bytes(msg.data))
    return out


def test_the_live_attacker_spoofs_at_ten_times_the_rate_tracking_the_counter() -> None:
    real, watch, own = _buses("vcan-sim-attack-spoof")
    try:
        clock = FakeClock(0.0)
        forger = Forger(ENG, (("EngTrqNetNom", 2.0),), track_counter=True)
        attacker = LiveAttacker(own, ENG, SpoofPlan(forger, P), duration_s=10.0, clock=clock.now)
        payloads = _real_eng_frames(20)
        _play(real, attacker, clock, payloads)
        seen = _drain(watch)
    finally:
        for bus in (real, watch, own):
            bus.shutdown()
    assert attacker.stats.heard == 20
    assert attacker.stats.sent == 190  # due at P/2 + j P up to the last real frame at 190 P
    assert len(seen) == 210
    latest: bytes | None = None
    counter = -1
    between = 0
    for data in seen:
        assert _crc_ok(CLASSIC, ENG.frame_id, data)
        c = int(_value(CLASSIC, ENG.frame_id, data, "AliveCounter"))
        if data in payloads:
            assert latest is None or between == 10
            latest, between = data, 0
        else:
            assert latest is not None
            between += 1
            assert c == (counter + 1) % 16
            assert _value(CLASSIC, ENG.frame_id, data, "EngTrqNetNom") == pytest.approx(
                2.0 * _value(CLASSIC, ENG.frame_id, latest, "EngTrqNetNom"), abs=0.051
            )
        counter = c


def test_the_live_attacker_stops_at_its_frame_budget() -> None:
    real, watch, own = _buses("vcan-sim-attack-budget")
    try:
        clock = FakeClock(0.0)
        plan = SpoofPlan(Forger(ENG), P)
        attacker = LiveAttacker(own, ENG, plan, duration_s=10.0, max_frames=7, clock=clock.now)
        _play(real, attacker, clock, _real_eng_frames(5))
        assert attacker.done()
        assert len(_drain(watch)) == 5 + 7
    finally:
        for bus in (real, watch, own):
            bus.shutdown()


def test_the_live_attacker_replays_recorded_frames_at_their_spacing() -> None:
    real, watch, own = _buses("vcan-sim-attack-replay")
    try:
        clock = FakeClock(0.0)
        plan = ReplayPlan(record_s=40 * P, cycle_s=10 * P)  # frames 0-3 recorded
        attacker = LiveAttacker(own, ENG, plan, duration_s=10.0, clock=clock.now)
        payloads = _real_eng_frames(12)
        _play(real, attacker, clock, payloads)
        seen = _drain(watch)
    finally:
        for bus in (real, watch, own):
            bus.shutdown()
    # from frame 4's arrival (40 P) on, the recorded frames 0-3 one per 10 P, again after a cycle
    # (each due as a real frame is: the attacker's poll at that time comes before the real send)
    r = payloads
    replayed = [r[0], r[1], r[2], r[3], r[0], r[1], r[2], r[3]]
    assert seen == [*r[:5], replayed[0], *itertools.chain(*zip(replayed[1:], r[5:], strict=True))]
    assert attacker.stats.sent == 8


def test_the_attack_command_mounts_and_checks_its_options(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="vcan-sim")
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["attack", "--interface", "virtual", "--scale", "EngTrqNetNom=2", "--rate", "10"]
    )
    assert args.func is run_args and args.scale == ["EngTrqNetNom=2"] and args.rate == 10.0
    with pytest.raises(SystemExit) as exc:
        attack_main(["--interface", "virtual", "--scale", "NoSuchSignal=2"])
    assert exc.value.code == 2
    assert "ENG_1 has no signal 'NoSuchSignal'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        attack_main(["--interface", "virtual", "--message", "TQC_9"])
    assert exc.value.code == 2


def test_the_attack_command_runs_on_a_virtual_bus(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--interface", "virtual", "--channel", "vcan-sim-attack-cli", "--duration", "0.05", "--fd"]
    assert attack_main(argv) == 0  # no real sender on the channel: nothing heard, nothing forged
    assert "heard 0, sent 0" in capsys.readouterr().err
