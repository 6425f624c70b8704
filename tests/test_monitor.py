"""Input monitoring per message (firmware_py.monitor): a second sender is found by the frame rate
and by the counter patterns it makes with the real one; the message is then distrusted for a
quiet time; a real sender with jitter and bursts is never distrusted."""

from __future__ import annotations

import random

import pytest

from firmware_py.codec import FrameCodec
from firmware_py.layout import CONFLICT, COUNTER
from firmware_py.monitor import COUNTER_INTERLEAVED, COUNTER_TWO_SENDERS, RATE
from firmware_py.states import EstReason

CYCLE_S = 0.01


def _frames(build_frame, n: int, t0: float = 1.0, counter0: int = 0, jitter_s: float = 0.0, seed: int = 1):
    """`n` ENG_1 frames of one sender every cycle, counter from `counter0`, uniform jitter."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        key, data = build_frame("ENG_1", {"EngSpeed": 1500.0, "EngTrqNetNom": 80.0}, (counter0 + i) % 16)
        out.append((t0 + i * CYCLE_S + rng.uniform(-jitter_s, jitter_s), key, data))
    return out


def _feed(codec: FrameCodec, frames) -> list[bool]:
    return [codec.decode(key, data, t) for t, key, data in sorted(frames, key=lambda f: f[0])]


def _rx(codec: FrameCodec):
    return next(rx for rx in codec.rx.values() if rx.name == "ENG_1")


def test_a_real_sender_with_jitter_and_bursts_is_never_distrusted(codec: FrameCodec, build_frame) -> None:
    frames = _frames(build_frame, 3000, jitter_s=0.002)
    # and every 100th frame the reader was late by 4 cycles: 5 frames handed over at one time
    bursty = [(t if i % 100 >= 5 else frames[i - i % 100 + 4][0], k, d) for i, (t, k, d) in enumerate(frames)]
    assert all(_feed(codec, bursty))
    rx = _rx(codec)
    assert rx.evidence[RATE] == rx.evidence[COUNTER_TWO_SENDERS] == rx.evidence[COUNTER_INTERLEAVED] == 0
    assert codec.monitor.episodes == 0 and rx.rejected[CONFLICT] == 0


def test_a_second_sender_with_the_counter_plus_one_is_found_and_distrusted(
    codec: FrameCodec, build_frame
) -> None:
    """The issue's attack: the real frames become counter repeats, the forged ones would be used."""
    real = _frames(build_frame, 400)  # 1.0 .. 4.99 s
    forged = []
    for i, (t, _k, _d) in enumerate(real[100:200]):  # 2.0 .. 2.99 s
        key, data = build_frame("ENG_1", {"EngSpeed": 1500.0, "EngTrqNetNom": 160.0}, (101 + i) % 16)
        forged.append((t + 0.002, key, data))
    accepted = _feed(codec, real + forged)
    rx = _rx(codec)
    assert rx.evidence[COUNTER_TWO_SENDERS] >= 3
    assert codec.monitor.conflict_events == 1 and rx.distrust_episodes == 1
    assert codec.monitor.last_message == "ENG_1"
    # found within a few frames of the attack's start (frame 100 at 2.0 s)
    first_reject = next(i for i, ok in enumerate(accepted) if i > 100 and not ok)
    assert first_reject - 100 < 2 * 10  # (real and forged frames interleave: 10 cycles)
    codec.check_timeouts(4.0)
    assert codec.distrust == EstReason.INPUT_CONFLICT and not codec.all_valid
    # the latest evidence at 3.0 s, a quiet time of 2 s: the real frames up to 5.0 s are refused,
    # those after it used again; the episode is counted once
    assert not any(accepted[-190:-5]) and accepted[-1] is False  # 3.1 .. 4.99 s
    later = _frames(build_frame, 20, t0=5.01, counter0=400 % 16)
    assert all(_feed(codec, later))
    codec.check_timeouts(5.2)
    assert codec.distrust == 0 and codec.all_valid is False  # (the other messages never arrived)
    assert codec.monitor.conflict_events == 1


def test_ten_times_the_rate_with_a_tracked_counter_is_found_by_the_rate(
    codec: FrameCodec, build_frame
) -> None:
    """45,990 frames accepted in 60 s without a single rejection, before the monitor."""
    frames = []
    counter = 0
    for i in range(1000):  # 1 s at ten times the rate, every frame the successor of the last
        key, data = build_frame("ENG_1", {"EngSpeed": 1500.0, "EngTrqNetNom": 160.0}, counter)
        frames.append((1.0 + i * CYCLE_S / 10, key, data))
        counter = (counter + 1) % 16
    _feed(codec, frames)
    rx = _rx(codec)
    assert rx.evidence[RATE] > 0 and rx.evidence[COUNTER_TWO_SENDERS] == rx.evidence[COUNTER_INTERLEAVED] == 0
    assert codec.monitor.conflict_events == 1
    assert rx.accepted < 20  # the bucket's burst and the evidence threshold, not 1,000


def test_two_interleaved_counter_sequences_at_the_nominal_rate_are_found(
    codec: FrameCodec, build_frame
) -> None:
    """Each sender at half the rate: the rate is right, only the counters give them away."""
    frames = []
    for i in range(200):
        own = i // 2 if i % 2 == 0 else 8 + i // 2  # two independent sequences
        key, data = build_frame("ENG_1", {"EngSpeed": 1500.0, "EngTrqNetNom": 80.0}, own % 16)
        frames.append((1.0 + i * CYCLE_S, key, data))
    _feed(codec, frames)
    rx = _rx(codec)
    assert rx.evidence[RATE] == 0 and rx.evidence[COUNTER_INTERLEAVED] >= 3
    assert codec.monitor.conflict_events == 1 and rx.rejected[CONFLICT] > 0


@pytest.mark.parametrize("fault", ["stuck-counter", "one-duplicate", "one-swap"])
def test_faults_of_one_sender_are_not_a_conflict(codec: FrameCodec, build_frame, fault: str) -> None:
    frames = _frames(build_frame, 300)
    if fault == "stuck-counter":
        frames = [(t, *build_frame("ENG_1", {"EngSpeed": 1500.0}, 5)) for t, _k, _d in frames[:50]] + frames[
            50:
        ]
    elif fault == "one-duplicate":
        frames.insert(100, (frames[99][0] + 0.0005, frames[99][1], frames[99][2]))
    else:
        frames[100], frames[101] = (frames[100][0], *frames[101][1:]), (frames[101][0], *frames[100][1:])
    _feed(codec, frames)
    assert codec.monitor.episodes == 0 and _rx(codec).rejected[CONFLICT] == 0
    if fault == "stuck-counter":
        assert _rx(codec).rejected[COUNTER] > 0  # the counter rule's job, not the monitor's


def test_the_monitor_can_be_turned_off(shipped_config, build_frame) -> None:
    from tests.conftest import unwatched_codec

    codec = unwatched_codec(shipped_config)
    frames = [(1.0, *build_frame("ENG_1", {"EngSpeed": 1500.0}, i % 16)) for i in range(100)]
    assert all(_feed(codec, frames))
    assert "tat" not in _rx(codec).source
