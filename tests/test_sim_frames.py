"""The ECUs on the bus: encoding against cantools, log format, determinism, timing, noise."""

from __future__ import annotations

import io
import itertools
import random
import re
import statistics
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from firmware_py.integrity import get_profile
from vcan_sim.candump import DEFAULT_EPOCH_S, format_line, parse_line
from vcan_sim.frames import ECU_SIGNALS, build_packers, load_database
from vcan_sim.offline import run_offline
from vcan_sim.params import RPM_PER_RAD_S
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import SECOND_FRAME_GAP_S, EcuBehaviour, FrameStream

DB = load_database()
PACKERS = build_packers(DB)
PROFILE = get_profile("torquecomp-crc8")
KEEP = b"\xff" * 7 + b"\x00"
EPOCH_US = DEFAULT_EPOCH_S * 1_000_000


def _log(config: ScenarioConfig, bus: EcuBehaviour) -> str:
    out = io.StringIO()
    sim = build_simulation(config)
    run_offline(sim, PACKERS, bus, config.run_duration_s(), out, None)
    return out.getvalue()


def _frames(text: str) -> list[tuple[int, int, bytes]]:
    return [(t - EPOCH_US, cid, data) for t, _, cid, data in map(parse_line, text.splitlines())]


@pytest.fixture(scope="module")
def paper_log() -> str:
    return _log(ScenarioConfig("paper", duration_s=20.0), EcuBehaviour(seed=7))


def test_packing_matches_cantools() -> None:
    rng = random.Random(3)
    for name, signals in ECU_SIGNALS.items():
        msg = DB.get_message_by_name(name)
        packer = PACKERS[name]
        for _ in range(300):
            values = {}
            for s in (msg.get_signal_by_name(n) for n in signals):
                x = rng.uniform(s.minimum, s.maximum)
                values[s.name] = round(x) if s.scale == 1 else x
            counter = rng.randrange(16)
            data = packer.pack([values[n] for n in signals], counter)
            ref = bytearray(msg.encode({**values, "AliveCounter": counter, "Checksum": 0}, strict=True))
            ref[7] = PROFILE.checksum(msg.frame_id, False, ref, KEEP)
            assert data == ref, name


def test_packing_saturates_at_the_dbc_range() -> None:
    packer = PACKERS["MOT_1"]
    msg = DB.get_message_by_name("MOT_1")
    decoded = msg.decode(bytes(packer.pack([9000.0, -1500.0], 0)), decode_choices=False)
    assert decoded["MotSpeed"] == 8000.0 and decoded["MotTrq"] == -1000.0
    eng = DB.get_message_by_name("ENG_1")
    raw = PACKERS["ENG_1"].raw_values([1e9, 0.0, 1.0])
    assert raw[0] == 0xFFFE  # 0xFFFF means invalid and is never sent
    assert eng.decode(bytes(PACKERS["ENG_1"].pack([-5.0, 0.0, 0.0], 0)))["EngSpeed"] == 0.0


def test_log_is_candump_format_and_python_can_reads_it(paper_log: str, tmp_path: Path) -> None:
    pattern = re.compile(r"^\(\d{10}\.\d{6}\) vcan0 [0-9A-F]{3}#(?:[0-9A-F]{2}){8}$")
    lines = paper_log.splitlines()
    assert len(lines) == 6 * 2000
    assert all(pattern.match(line) for line in lines)
    path = tmp_path / "run.log"
    path.write_text(paper_log)
    msgs = list(can.LogReader(str(path)))
    frames = _frames(paper_log)
    assert len(msgs) == len(frames)
    for m, (t_us, cid, data) in zip(msgs, frames, strict=True):
        assert m.arbitration_id == cid and bytes(m.data) == data and m.channel == "vcan0"
        assert m.timestamp == pytest.approx((EPOCH_US + t_us) / 1e6, abs=1e-6)
    times = [t for t, _, _ in frames]
    assert times == sorted(times)


def test_format_line_is_can_utils_style() -> None:
    assert format_line(EPOCH_US, 1_234_567, "can1", 0x100, b"\xde\xad\xbe\xef") == (
        "(1700000001.234567) can1 100#DEADBEEF\n"
    )
    assert format_line(0, 5, "vcan0", 0x18FEF100, b"", extended=True) == "(0.000005) vcan0 18FEF100#\n"


def test_every_frame_has_a_valid_checksum_and_counter(paper_log: str) -> None:
    last: dict[int, int] = {}
    for _, cid, data in _frames(paper_log):
        msg = DB.get_message_by_frame_id(cid)
        assert len(data) == msg.length
        assert PROFILE.checksum(cid, False, data, KEEP) == data[7]
        counter = msg.decode(data, decode_choices=False)["AliveCounter"]
        if cid in last:
            assert counter == PROFILE.next_counter(last[cid], 16)
        else:
            assert counter == 0
        last[cid] = counter
    assert len(last) == 6


def test_same_seed_same_bytes_other_seed_other_bytes() -> None:
    config = ScenarioConfig("paper", duration_s=6.0)
    a = _log(config, EcuBehaviour(seed=11))
    b = _log(config, EcuBehaviour(seed=11))
    c = _log(config, EcuBehaviour(seed=12))
    assert a == b
    assert a != c
    # the seed moves the timing and the noise, not the physics: same frames, other stamps and LSBs
    assert len(a.splitlines()) == len(c.splitlines())


def test_frame_timing_matches_the_dbc_cycle_times(paper_log: str) -> None:
    stream = FrameStream(
        build_simulation(ScenarioConfig("paper", duration_s=1.0)), PACKERS, EcuBehaviour(seed=7)
    )
    by_id: dict[int, list[int]] = defaultdict(list)
    for t_us, cid, _ in _frames(paper_log):
        by_id[cid].append(t_us)
    jitter_us = 300
    phases = {}
    for name, packer in PACKERS.items():
        times = by_id[packer.frame_id]
        cycle_us = round(DB.get_message_by_name(name).cycle_time * 1000)
        periods = [b - a for a, b in itertools.pairwise(times)]
        assert statistics.median(periods) == pytest.approx(cycle_us, abs=20)
        assert all(abs(p - cycle_us) <= 2 * jitter_us + 1 for p in periods)
        ecu = packer.senders[0]
        nominal_us = stream.ecu_phase_s[ecu] * 1e6
        if name == "ENG_2":
            nominal_us += SECOND_FRAME_GAP_S * 1e6
        offsets = [(t - nominal_us) - round((t - nominal_us) / cycle_us) * cycle_us for t in times]
        assert max(abs(o) for o in offsets) <= jitter_us + 1
        assert statistics.pstdev(offsets) > 100  # there is jitter, about 300/sqrt(3) µs
        phases[ecu] = nominal_us % cycle_us
    assert len({round(p) for p in phases.values()}) >= 3  # the ECUs are not in phase


def test_zero_jitter_is_exactly_periodic() -> None:
    text = _log(ScenarioConfig("paper", duration_s=2.0), EcuBehaviour(seed=1, jitter_s=0.0))
    by_id: dict[int, list[int]] = defaultdict(list)
    for t_us, cid, _ in _frames(text):
        by_id[cid].append(t_us)
    for times in by_id.values():
        assert {b - a for a, b in itertools.pairwise(times)} == {10_000}


def _wheel_speeds(text: str) -> list[tuple[float, ...]]:
    abs_1 = DB.get_message_by_name("ABS_1")
    out: list[tuple[float, ...]] = []
    for _, cid, data in _frames(text):
        if cid == abs_1.frame_id:
            d = abs_1.decode(data)
            out.append((d["WhlSpdFL"], d["WhlSpdFR"], d["WhlSpdRL"], d["WhlSpdRR"]))
    return out


def test_sensor_noise_is_about_half_an_lsb_and_can_be_disabled() -> None:
    config = ScenarioConfig("ev-only", duration_s=10.0)
    lsb = 0.03125
    noisy = _wheel_speeds(_log(config, EcuBehaviour(seed=5)))
    diffs = [(fl - fr) / lsb for fl, fr, _, _ in noisy]
    # each wheel: N(0, (LSB/2)²) then rounding (LSB²/12): difference of two has σ ≈ 0.82 LSB
    assert 0.65 < statistics.pstdev(diffs) < 1.0
    clean = _wheel_speeds(_log(config, EcuBehaviour(seed=5, noise=0.0)))
    assert all(len(set(w)) == 1 for w in clean)


def test_frames_carry_the_quantised_plant_values() -> None:
    """Without noise a frame holds the plant's value at its sample step, rounded to the DBC's LSB."""
    sim = build_simulation(ScenarioConfig("paper", duration_s=12.0))
    stream = FrameStream(sim, PACKERS, EcuBehaviour(seed=2, noise=0.0))
    plant = sim.plant
    seen: dict[str, list[tuple[float, ...]]] = defaultdict(list)
    for name, truth in (
        ("ENG_1", lambda: (plant.engine_speed_rad_s * RPM_PER_RAD_S, plant.engine_torque_nominal_nm())),
        ("MOT_1", lambda: (plant.motor_speed_rad_s * RPM_PER_RAD_S, plant.motor_torque_nm)),
        ("ABS_1", lambda: (plant.wheel_speed_rad_s * plant.params.wheel_radius_m * 3.6,)),
    ):
        slot = stream.slots[name]
        inner = slot.builder

        def spy(
            inner: Callable[[], tuple[float, ...]] = inner,
            truth: Callable[[], tuple[float, ...]] = truth,
            name: str = name,
        ) -> tuple[float, ...]:
            seen[name].append(truth())
            return inner()

        slot.builder = spy
    decoded: dict[str, list[dict[str, float]]] = defaultdict(list)
    for _, cid, data in stream.frames(12.0):
        msg = DB.get_message_by_frame_id(cid)
        if msg.name in seen:
            decoded[msg.name].append(msg.decode(data, decode_choices=False))

    def q(x: float, lsb: float) -> float:
        return round(x / lsb) * lsb

    assert len(decoded["ENG_1"]) == len(seen["ENG_1"]) == 1200
    for (rpm, trq), d in zip(seen["ENG_1"], decoded["ENG_1"], strict=True):
        assert d["EngSpeed"] == pytest.approx(q(rpm, 0.25), abs=1e-9)
        assert d["EngTrqNetNom"] == pytest.approx(q(trq, 0.1), abs=1e-9)
    for (rpm, trq), d in zip(seen["MOT_1"], decoded["MOT_1"], strict=True):
        assert d["MotSpeed"] == pytest.approx(q(rpm, 0.25), abs=1e-9)
        assert d["MotTrq"] == pytest.approx(q(trq, 0.1), abs=1e-9)
    for (kmh,), d in zip(seen["ABS_1"], decoded["ABS_1"], strict=True):
        assert d["WhlSpdFL"] == d["WhlSpdRR"] == pytest.approx(q(kmh, 0.03125), abs=1e-9)
    assert any(d["EngRunning"] == 1 for d in decoded["ENG_1"])


def test_the_timing_and_the_noise_of_a_seed_can_be_drawn_apart() -> None:
    """`timing_seed` and `noise_seed` take over one draw each from `seed` (bench draws): with both
    set to another seed's the frames are that seed's, bit for bit; with one set, that draw follows
    it and the other stays the own seed's."""

    def frames(behaviour: EcuBehaviour) -> tuple[dict[str, float], list[tuple[int, int, bytes]]]:
        stream = FrameStream(build_simulation(ScenarioConfig("paper", duration_s=2.0)), PACKERS, behaviour)
        return stream.ecu_phase_s, list(stream.frames(2.0))

    phase5, five = frames(EcuBehaviour(seed=5))
    phase7, seven = frames(EcuBehaviour(seed=7))
    assert frames(EcuBehaviour(seed=7, timing_seed=5, noise_seed=5)) == (phase5, five)
    timing5, t5 = frames(EcuBehaviour(seed=7, timing_seed=5))
    noise5, n5 = frames(EcuBehaviour(seed=7, noise_seed=5))
    assert timing5 == phase5 and noise5 == phase7
    assert [f[0] for f in t5] == [f[0] for f in five]  # the stamps are seed 5's ...
    assert [f[2] for f in t5] != [f[2] for f in five]  # ... the payloads' noise is not
    assert [f[0] for f in n5] == [f[0] for f in seven]
    assert [f[2] for f in n5] != [f[2] for f in seven]


def test_a_noise_stream_per_message_keeps_the_noise_when_the_timing_changes() -> None:
    """The paper scenario cruises at a constant speed before the engine starts, so ABS_1 carries
    the same speed plus noise whenever it is sampled. With `noise_per_message`, another timing
    draw leaves its frames bit for bit; with the one shared stream (the default), the other
    messages' frames take other places in it and ABS_1's noise changes."""

    def abs_1(behaviour: EcuBehaviour) -> list[bytes]:
        stream = FrameStream(build_simulation(ScenarioConfig("paper", duration_s=1.5)), PACKERS, behaviour)
        fid = PACKERS["ABS_1"].frame_id
        return [data for _, cid, data in stream.frames(1.5) if cid == fid][:100]

    own = abs_1(EcuBehaviour(seed=5, noise_per_message=True))
    assert own == abs_1(EcuBehaviour(seed=5, timing_seed=9, noise_per_message=True))
    assert abs_1(EcuBehaviour(seed=5)) != abs_1(EcuBehaviour(seed=5, timing_seed=9))
    assert own != abs_1(EcuBehaviour(seed=5, noise_seed=9, noise_per_message=True))


def _skewed(seed: int, ppm: float, seconds: float) -> tuple[FrameStream, list[tuple[int, int, bytes]]]:
    sim = build_simulation(ScenarioConfig("paper", duration_s=seconds))
    stream = FrameStream(sim, PACKERS, EcuBehaviour(seed=seed, jitter_s=0.0, clock_skew_ppm=ppm))
    return stream, list(stream.frames(seconds))


def test_a_skewed_clock_slips_its_ecus_phase_and_the_hcu_keeps_the_plants_time() -> None:
    """Every ECU but the HCU draws a skew within ±ppm; its frames' mean period is its cycle
    × (1 + skew), each gap a whole number of plant steps (9, 10 or 11 ms here), while the HCU's
    frames stay exactly on the plant's 10 ms."""
    seconds, ppm = 30.0, 2000.0
    stream, frames = _skewed(4, ppm, seconds)
    skews = stream.ecu_skew
    assert skews["HCU"] == 0.0
    assert all(0.0 < abs(v) <= ppm * 1e-6 for e, v in skews.items() if e != "HCU")
    assert len(set(skews.values())) == len(skews)  # one draw per ECU
    times: dict[int, list[int]] = defaultdict(list)
    for t_us, cid, _ in frames:
        times[cid].append(t_us)
    for name, packer in PACKERS.items():
        skew = skews[packer.senders[0]]
        ts = times[packer.frame_id]
        gaps = {b - a for a, b in itertools.pairwise(ts)}
        cycle_us = round(packer.cycle_time_s * 1e6)
        mean = (ts[-1] - ts[0]) / (len(ts) - 1)
        assert mean == pytest.approx(cycle_us * (1.0 + skew), abs=0.5e3 / (len(ts) - 1) + 1e-9), name
        if skew == 0.0:
            assert gaps == {cycle_us}, name
        else:
            assert gaps <= {cycle_us - 1000, cycle_us, cycle_us + 1000} and len(gaps) > 1, name
    assert _skewed(4, ppm, 2.0)[1] == _skewed(4, ppm, 2.0)[1]  # deterministic


def test_no_skew_is_the_default_and_a_bad_skew_is_refused() -> None:
    assert _skewed(4, 0.0, 2.0)[1] == _log_frames(4, 2.0)
    sim = build_simulation(ScenarioConfig("paper", duration_s=1.0))
    for bad in (-1.0, float("nan"), 1e5):
        with pytest.raises(ValueError, match="clock_skew_ppm"):
            FrameStream(sim, PACKERS, EcuBehaviour(seed=1, clock_skew_ppm=bad))


def _log_frames(seed: int, seconds: float) -> list[tuple[int, int, bytes]]:
    sim = build_simulation(ScenarioConfig("paper", duration_s=seconds))
    return list(FrameStream(sim, PACKERS, EcuBehaviour(seed=seed, jitter_s=0.0)).frames(seconds))
