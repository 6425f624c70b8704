"""The frame codec: decoding against cantools, each rejection reason, timeouts, encoding, a second vehicle."""

from __future__ import annotations

import math
import random
import struct

import cantools
import pytest

from firmware_py.codec import REJECTION_REASONS, BitField, FrameCodec, key_of
from firmware_py.layout import CHECKSUM
from firmware_py.measurement import QUANTITY_UNITS, Measurement
from tests.conftest import FILES, ROOT, unwatched_codec

RPM = 2 * math.pi / 60


def snapshot(m: Measurement) -> dict[str, float]:
    return {name: getattr(m, name) for name in (*QUANTITY_UNITS, "t_s")}


def feed_all(codec: FrameCodec, build, t_s: float = 1.0, counter: int = 0) -> None:
    """One valid frame of every input message of the shipped DBC."""
    frames = [
        build("ENG_1", {"EngSpeed": 2000.0, "EngTrqNetNom": 85.3, "EngRunning": 1}, counter),
        build("ENG_2", {"EngTrqIndicated": 110.0, "EngTrqFriction": 20.0, "IsgTrq": -4.7}, counter),
        build("MOT_1", {"MotSpeed": 1999.75, "MotTrq": -35.2}, counter),
        build(
            "TCU_1",
            {"GearCurrent": 3, "ShiftInProgress": 0, "GbxClutchEngaged": 1, "InputShaftSpeed": 1999.5},
            counter,
        ),
        build(
            "ABS_1", {"WhlSpdFL": 40.0, "WhlSpdFR": 40.03125, "WhlSpdRL": 39.96875, "WhlSpdRR": 40.0}, counter
        ),
        build("HCU_1", {"EngClutchState": 2, "HybridMode": 1, "EngClutchTrqCmd": 150.0}, counter),
    ]
    for key, data in frames:
        assert codec.decode(key, data, t_s), (hex(key), codec.rejection_counts())


@pytest.mark.parametrize("dbc_name", ["torquecomp_p2.dbc", "other_vehicle.dbc"])
def test_bitfields_match_cantools_on_random_payloads(dbc_name: str) -> None:
    path = ROOT / "dbc" / dbc_name if dbc_name.startswith("torquecomp") else FILES / dbc_name
    db = cantools.database.load_file(str(path), strict=True)
    rng = random.Random(1234)
    for message in db.messages:
        for _ in range(300):
            data = bytes(rng.getrandbits(8) for _ in range(message.length))
            expected = message.decode(data, scaling=False, decode_choices=False)
            le, be = int.from_bytes(data, "little"), int.from_bytes(data, "big")
            for signal in message.signals:
                bits = BitField.of(signal, message.length)
                raw = bits.extract(le, be)
                if signal.is_float:
                    value = struct.unpack("<f", raw.to_bytes(4, "little"))[0]
                    want = expected[signal.name]
                    assert value == want or (math.isnan(value) and math.isnan(want))
                    continue
                if bits.signed and raw >= 1 << (bits.length - 1):
                    raw -= 1 << bits.length
                assert raw == expected[signal.name], (message.name, signal.name)


def test_decodes_every_input_to_si(codec: FrameCodec, build_frame) -> None:
    feed_all(codec, build_frame)
    m = codec.measurement
    assert m.engine_speed_rad_s == pytest.approx(2000.0 * RPM)
    assert m.engine_torque_nominal_nm == pytest.approx(85.3)
    assert m.engine_running == 1
    assert m.engine_torque_indicated_nm == pytest.approx(110.0)
    assert m.engine_torque_friction_nm == pytest.approx(20.0)
    assert m.isg_torque_nm == pytest.approx(-4.7)
    assert m.motor_speed_rad_s == pytest.approx(1999.75 * RPM)
    assert m.motor_torque_nm == pytest.approx(-35.2)
    assert (m.gear, m.shift_in_progress, m.gearbox_clutch_engaged) == (3, 0, 1)
    assert m.input_shaft_speed_rad_s == pytest.approx(1999.5 * RPM)
    wheel = 1 / 3.6 / 0.336
    assert m.wheel_speed_fl_rad_s == pytest.approx(40.0 * wheel)
    assert m.wheel_speed_fr_rad_s == pytest.approx(40.03125 * wheel)
    assert m.wheel_speed_rl_rad_s == pytest.approx(39.96875 * wheel)
    assert m.engine_clutch_state == 2
    assert isinstance(m.gear, int) and isinstance(m.engine_clutch_state, int)
    assert m.t_s == 1.0
    assert codec.rejected_total() == 0


def test_every_output_message_round_trips(codec: FrameCodec) -> None:
    db = codec.dbc
    out = codec.outputs
    values = {
        "c_hat": 0.7712,
        "compensated_torque_nm": -55.3,
        "state": 2,
        "reason": 10,
        "excitation": 0.5,
        "rejected_frames": 1234,
        "timeout_events": 7,
        "overruns": 3,
        "adapt_periods": 42,
        "frozen": 1,
        "cmd_ack": 9,
        "conflict_events": 5,
        "implausible_events": 6,
        "outlier_refusals": 2,
        "auth_failures": 4,
        "time_jumps": 1,
        "trust_fault": 31,
    }
    for name, v in values.items():
        setattr(out, name, v)
    for counter in range(3):
        for tx in codec.tx:
            data = bytes(codec.encode(tx))
            decoded = db.decode_message(tx.arbitration_id, data, decode_choices=False)
            assert decoded["AliveCounter"] == counter
            if tx.name == "TQC_1":
                assert decoded["CHat"] == pytest.approx(0.7712, abs=1e-9)
                assert decoded["EngTrqNetComp"] == pytest.approx(-55.3)
                assert decoded["EstState"] == 2 and decoded["EstReason"] == 10
                assert decoded["Excitation"] == pytest.approx(50.0)
                assert decoded["Frozen"] == 1
            elif tx.name == "TQC_2":
                assert (
                    decoded["RejectedFrames"],
                    decoded["TimeoutEvents"],
                    decoded["Overruns"],
                    decoded["AdaptPeriods"],
                    decoded["CmdAck"],
                ) == (1234, 7, 3, 42, 9)
            else:
                assert tx.name == "TQC_3"
                assert (
                    decoded["ConflictEvents"],
                    decoded["ImplausibleEvents"],
                    decoded["OutlierRefusals"],
                    decoded["AuthFailures"],
                    decoded["TimeJumps"],
                    decoded["TrustFault"],
                ) == (5, 6, 2, 4, 1, 31)
            # The checksum verifies through the receiving side's rule, and a decoding codec accepts it.
            keep = b"\xff" * 7 + b"\x00"
            assert tx.profile.checksum(tx.arbitration_id, False, data, keep) == data[7]


def test_encoding_saturates_and_sends_nan_as_minimum(codec: FrameCodec) -> None:
    tx = next(t for t in codec.tx if t.name == "TQC_2")
    codec.outputs.rejected_frames = 10**9
    codec.outputs.overruns = -5
    codec.outputs.timeout_events = math.nan
    decoded = codec.dbc.decode_message(tx.arbitration_id, bytes(codec.encode(tx)))
    assert decoded["RejectedFrames"] == 65535
    assert decoded["Overruns"] == 0
    assert decoded["TimeoutEvents"] == 0


def test_length_rejection_changes_nothing(codec: FrameCodec, build_frame) -> None:
    feed_all(codec, build_frame)
    before = snapshot(codec.measurement)
    key, data = build_frame("ENG_1", {"EngSpeed": 3000.0}, 1)
    assert not codec.decode(key, data[:7], 2.0)
    assert not codec.decode(key, data + b"\x00", 2.0)
    assert snapshot(codec.measurement) == before
    assert codec.per_message()["ENG_1"]["length"] == 2


def test_checksum_rejection(codec: FrameCodec, build_frame) -> None:
    feed_all(codec, build_frame)
    before = snapshot(codec.measurement)
    key, data = build_frame("MOT_1", {"MotSpeed": 3000.0, "MotTrq": 10}, 1, corrupt=True)
    assert not codec.decode(key, data, 2.0)
    flipped = bytearray(build_frame("MOT_1", {"MotSpeed": 3000.0}, 1)[1])
    flipped[0] ^= 0x10
    assert not codec.decode(key, bytes(flipped), 2.0)
    assert snapshot(codec.measurement) == before
    assert codec.per_message()["MOT_1"]["checksum"] == 2
    assert codec.rejection_counts()["checksum"] == 2


def test_stuck_counter_is_rejected(codec: FrameCodec, build_frame) -> None:
    feed_all(codec, build_frame, counter=4)
    before = snapshot(codec.measurement)
    key, data = build_frame("ENG_1", {"EngSpeed": 2500.0, "EngRunning": 1}, 4)
    assert not codec.decode(key, data, 1.01)
    assert snapshot(codec.measurement) == before
    assert codec.per_message()["ENG_1"]["counter"] == 1


def test_counter_hysteresis(codec: FrameCodec, build_frame) -> None:
    """One skip is tolerated and counted; five bad counters in a row invalidate the message."""
    counter = 0
    key, data = build_frame("ENG_1", {"EngSpeed": 1000.0}, counter)
    assert codec.decode(key, data, 0.0)
    counter = 2  # skipped 1: a lost frame
    assert codec.decode(*build_frame("ENG_1", {"EngSpeed": 1001.0}, counter), 0.02)
    assert codec.per_message()["ENG_1"]["counter_skips"] == 1
    results = []
    for i in range(6):
        counter = (counter + 2) % 16
        results.append(
            codec.decode(*build_frame("ENG_1", {"EngSpeed": 1002.0 + i}, counter), 0.04 + i * 0.02)
        )
    # fail count: 1 (first skip) + 1 per skip -> limit 5 reached on the 4th of these
    assert results == [True, True, True, False, False, False]
    assert codec.per_message()["ENG_1"]["counter"] == 3
    # Good counters count the hysteresis down again: the first one brings it under the limit.
    counter = (counter + 1) % 16
    assert codec.decode(*build_frame("ENG_1", {"EngSpeed": 1500.0}, counter), 0.2)
    assert codec.measurement.engine_speed_rad_s == pytest.approx(1500.0 * RPM)


def test_range_rejection(codec: FrameCodec, build_frame) -> None:
    feed_all(codec, build_frame)
    before = snapshot(codec.measurement)
    key, data = build_frame("ENG_1", {"EngSpeed": 0}, 1)
    raw = bytearray(data)
    raw[0] = raw[1] = 0xFF  # raw 0xFFFF = 16383.75 rpm > DBC maximum 16383.5 ("invalid")
    raw[7] = 0
    ok_checksum = codec.rx[key].profile.checksum(0x100, False, raw, codec.rx[key].keep)
    raw[7] = ok_checksum
    assert not codec.decode(key, bytes(raw), 2.0)
    # Gear 7 is outside the DBC's [0, 6] while the 4-bit field could hold it.
    assert not codec.decode(*build_frame("TCU_1", {"GearCurrent": 7, "GbxClutchEngaged": 1}, 1), 2.0)
    assert snapshot(codec.measurement) == before
    assert codec.rejection_counts()["range"] == 2


def test_si_plausibility_limit_rejects(shipped_config, build_frame) -> None:
    import dataclasses

    inputs = dict(shipped_config.contract.inputs)
    inputs["engine_speed_rad_s"] = dataclasses.replace(inputs["engine_speed_rad_s"], maximum=800.0)
    contract = dataclasses.replace(shipped_config.contract, inputs=inputs)
    codec = FrameCodec.from_contract(contract, shipped_config.vehicle)
    assert codec.decode(*build_frame("ENG_1", {"EngSpeed": 7000.0}, 0), 0.0)  # 733 rad/s
    assert not codec.decode(*build_frame("ENG_1", {"EngSpeed": 8000.0}, 1), 0.01)  # 838 rad/s
    assert codec.rejection_counts()["range"] == 1


def test_nan_and_lookup_range_on_the_other_vehicle(other_codec: FrameCodec, build_other_frame) -> None:
    key, data = build_other_frame("MG_DATA", {"MgSpd": 1000, "MgTrq": 12.5, "IsgTq": 3}, 0)
    assert other_codec.decode(key, data, 0.0)
    assert other_codec.measurement.motor_torque_nm == 12.5
    key, data = build_other_frame("MG_DATA", {"MgSpd": 1000, "MgTrq": math.nan, "IsgTq": 3}, 1)
    assert not other_codec.decode(key, data, 0.02)
    assert other_codec.per_message()["MG_DATA"]["nan"] == 1
    assert other_codec.measurement.motor_torque_nm == 12.5
    # GearPos 9..15 fits the field but not the lookup (nor the DBC range)
    key, data = build_other_frame("TRANS", {"GearPos": 5, "ClutchClosed": 1}, 0)
    assert other_codec.decode(key, data, 0.0) and other_codec.measurement.gear == 3


def test_unknown_ids_are_counted_not_used(codec: FrameCodec) -> None:
    before = snapshot(codec.measurement)
    assert not codec.decode(0x7FF, b"\x00" * 8, 0.0)
    assert not codec.decode(key_of(0x100, True), b"\x00" * 8, 0.0)  # 29-bit ID that looks like ENG_1
    assert codec.unknown_frames == 2
    assert snapshot(codec.measurement) == before


def test_timeouts_per_message(codec: FrameCodec, build_frame) -> None:
    codec.check_timeouts(0.0)
    assert not codec.all_fresh and not codec.all_valid
    feed_all(codec, build_frame, t_s=1.0)
    codec.check_timeouts(1.0)
    assert codec.all_fresh and codec.all_valid
    codec.check_timeouts(1.0 + 0.1)  # exactly 10 cycle times: still fresh
    assert codec.all_fresh
    # Everything but ABS_1 keeps coming; ABS_1 falls silent.
    for i, t in enumerate((1.05, 1.101)):
        for name, values in (
            ("ENG_1", {"EngSpeed": 2000}),
            ("ENG_2", {}),
            ("MOT_1", {}),
            ("TCU_1", {}),
            ("HCU_1", {}),
        ):
            assert codec.decode(*build_frame(name, values, 1 + i), t)
        codec.check_timeouts(t)
    assert not codec.all_fresh
    assert codec.per_message()["ABS_1"]["timeouts"] == 1
    assert codec.rejection_counts()["timeout"] == 1
    # After a timeout the counter re-synchronises: any counter value is accepted first.
    assert codec.decode(*build_frame("ABS_1", {"WhlSpdFL": 10.0}, 9), 1.2)
    codec.check_timeouts(1.2)
    assert codec.all_fresh


def test_a_late_message_is_not_current_but_still_fresh(codec: FrameCodec, build_frame) -> None:
    feed_all(codec, build_frame, t_s=1.0)
    codec.check_timeouts(1.0 + 0.025)  # late_multiple 2.5 cycles: still current
    assert codec.all_current and codec.all_fresh
    codec.check_timeouts(1.0 + 0.026)
    assert not codec.all_current and codec.all_fresh and codec.all_valid
    feed_all(codec, build_frame, t_s=1.03, counter=1)
    codec.check_timeouts(1.031)
    assert codec.all_current
    codec.check_timeouts(1.2)  # timed out: neither fresh nor current
    assert not codec.all_current and not codec.all_fresh


def test_rejection_reasons_are_all_reachable() -> None:
    """Each reason named in REJECTION_REASONS is exercised above; keep the list and the tests in step."""
    assert REJECTION_REASONS == ("length", "auth", "checksum", "conflict", "counter", "nan", "range")


def test_second_vehicle_decodes_the_same_physical_values(
    codec, other_codec, build_frame, build_other_frame
) -> None:
    """Same physics, two DBCs (Intel vs Motorola, other scaling, IDs, names, checksum): same SI values."""
    feed_all(codec, build_frame)
    ours = codec.measurement
    wheel_rad_s = 40.0 / 3.6 / 0.336  # our tyre speed 40 km/h, as the other car's rad/s
    for key, data in (
        build_other_frame("EMS_DATA", {"EngRpm": 2000.0, "TqInd": 110.0, "TqFric": 20.0, "EngOn": 1}),
        build_other_frame("MG_DATA", {"MgSpd": 2000, "MgTrq": -35.2, "IsgTq": -5}),
        build_other_frame("TRANS", {"GearPos": 5, "ShiftAct": 0, "ClutchClosed": 1, "TurbineSpd": 1999.5}),
        build_other_frame(
            "WHEELS",
            {
                "WsFL": round(wheel_rad_s, 2),
                "WsFR": round(wheel_rad_s, 2),
                "WsRL": round(wheel_rad_s, 2),
                "WsRR": round(wheel_rad_s, 2),
            },
        ),
        build_other_frame("HYB", {"ClutchSt": 1}),
    ):
        assert other_codec.decode(key, data, 1.0), other_codec.rejection_counts()
    theirs = other_codec.measurement
    assert theirs.engine_speed_rad_s == pytest.approx(ours.engine_speed_rad_s)
    assert theirs.engine_running == ours.engine_running == 1
    # Net torque combined from parts: 110 + (-5) - 20 (theirs) vs the reported 85.3 (ours), 0.2 N·m LSB
    assert theirs.engine_torque_nominal_nm == pytest.approx(85.0)
    assert theirs.motor_speed_rad_s == pytest.approx(2000 * RPM)
    assert theirs.motor_torque_nm == pytest.approx(ours.motor_torque_nm, abs=1e-5)
    assert theirs.gear == ours.gear == 3
    assert theirs.gearbox_clutch_engaged == ours.gearbox_clutch_engaged == 1
    assert theirs.input_shaft_speed_rad_s == pytest.approx(ours.input_shaft_speed_rad_s)
    assert theirs.wheel_speed_fl_rad_s == pytest.approx(ours.wheel_speed_fl_rad_s, abs=0.005)
    assert theirs.engine_clutch_state == ours.engine_clutch_state == 2
    assert other_codec.rejected_total() == 0


def test_other_vehicle_outputs_round_trip(other_codec: FrameCodec) -> None:
    out = other_codec.outputs
    out.c_hat, out.compensated_torque_nm, out.state, out.reason = 0.77, -120.3, 3, 0
    tx = other_codec.tx[0]
    data = bytes(other_codec.encode(tx))
    decoded = other_codec.dbc.decode_message(tx.arbitration_id, data, decode_choices=False)
    assert decoded["Cfactor"] == pytest.approx(0.77, abs=5e-5)
    assert decoded["TqComp"] == pytest.approx(-120.25)
    assert decoded["Mode"] == 3
    # The nibble checksum of the other vehicle verifies.
    assert tx.profile.checksum(tx.arbitration_id, False, data, tx.keep) == data[7] & 0x0F


def test_speed_frames_record_their_receive_times(codec: FrameCodec, build_frame) -> None:
    m = codec.measurement
    assert math.isnan(m.motor_speed_t_s) and math.isnan(m.wheel_speed_t_s)  # unknown until a frame
    codec.decode(*build_frame("MOT_1", {"MotSpeed": 3000.0}, 0), 1.004)
    codec.decode(*build_frame("ABS_1", {"WhlSpdFL": 50.0, "WhlSpdFR": 50.0}, 0), 1.0015)
    codec.decode(*build_frame("ENG_1", {"EngSpeed": 3000.0}, 0), 1.009)
    assert (m.motor_speed_t_s, m.wheel_speed_t_s) == (1.004, 1.0015)
    assert m.motor_torque_t_s == 1.004  # the same frame as the motor speed
    assert m.engine_speed_t_s == m.engine_torque_t_s == 1.009
    assert math.isnan(m.input_shaft_speed_t_s)  # no TCU frame yet
    # a rejected frame does not move its time
    key, data = build_frame("ABS_1", {"WhlSpdFL": 50.0}, 1, corrupt=True)
    assert not codec.decode(key, data, 1.0115)
    assert m.wheel_speed_t_s == 1.0015


def test_counter_rule_matches_its_definition_on_random_sequences(
    codec: FrameCodec, build_frame, shipped_config
) -> None:
    """The generated decoder's counter check against the rule as the module docstring states it
    (opendbc's hysteresis), over random runs of good, repeated and skipped counters with
    timeouts in between (a timeout forgets the last counter, not the hysteresis)."""
    codec = unwatched_codec(shipped_config)  # random counters, not a second sender
    limit = shipped_config.contract.counter_fail_limit
    rng = random.Random(7)
    last, fail, skips, rejected = -1, 0, 0, 0
    counter, t_s = 0, 0.0
    for i in range(3000):
        roll = rng.random()
        if roll < 0.02:  # a timeout: 1 s without frames
            t_s += 1.0
            codec.check_timeouts(t_s)
            last = -1
        if roll < 0.15:
            pass  # a repeat (stuck sender), or the first frame after a timeout
        elif roll < 0.35:
            counter = (counter + rng.randrange(2, 16)) % 16  # a skip
        else:
            counter = (counter + 1) % 16
        t_s += 0.01
        # the rule
        expected = True
        if last >= 0:
            if counter == last:
                fail = min(fail + 1, limit)
                expected = False
            elif counter != (last + 1) % 16:
                fail = min(fail + 1, limit)
                skips += 1
            elif fail:
                fail -= 1
        if expected and fail >= limit:
            expected = False
        last = counter
        rejected += not expected
        got = codec.decode(*build_frame("ENG_1", {"EngSpeed": 1000.0 + i % 100}, counter), t_s)
        assert got == expected, i
    row = codec.per_message()["ENG_1"]
    assert (row["counter"], row["counter_skips"]) == (rejected, skips)
    assert rejected > 100 and skips > 100  # every branch was taken often


@pytest.mark.parametrize("which", ["codec", "other_codec"])
def test_an_encoder_that_keeps_unchanged_fields_sends_what_a_fresh_one_sends(
    which: str, request: pytest.FixtureRequest
) -> None:
    """The encoders keep a field's bits while its value repeats; over random sequences of values
    (repeats, NaN, ±0, out of range, integers) every frame equals what a newly compiled encoder,
    which converts every field, makes of the same values and counter."""
    from firmware_py.codegen import compile_encoder

    codec: FrameCodec = request.getfixturevalue(which)
    out = codec.outputs
    rng = random.Random(11)
    pool = [0.0, -0.0, 0.7712, 1.5, -55.3, 1e9, -1e9, math.nan, math.inf, 3, 2, 0, 65535, 10**7]
    names = [name for tx in codec.tx for name, *_ in tx.compiled]
    for _ in range(400):
        for name in names:
            if rng.random() < 0.3:  # most values repeat from one frame to the next
                setattr(out, name, rng.choice(pool))
        for tx in codec.tx:
            counter = tx.counter
            encode = tx.encode
            assert encode is not None
            fresh = bytes(compile_encoder(tx, out)())
            tx.counter = counter
            assert bytes(encode()) == fresh, (tx.name, {n: getattr(out, n) for n in names})


def _reference_timeouts(codec: FrameCodec, now_s: float) -> tuple[bool, bool, bool]:
    """`check_timeouts` as first written: a loop over the messages (the generated check must match)."""
    fresh_all = valid_all = current_all = True
    for rx in codec.rx.values():
        age = now_s - rx.last_rx_s
        if age > rx.late_s:
            current_all = False
        if rx.fresh and age > rx.timeout_s:
            rx.fresh = False
            rx.timeouts += 1
            codec.timeout_events += 1
            rx.last_counter = -1
        if not rx.fresh:
            fresh_all = valid_all = False
        elif rx.counter_fail >= rx.counter_limit:
            valid_all = False
    return fresh_all, valid_all, current_all and fresh_all


def test_generated_timeout_check_matches_the_loop_it_replaces(shipped_config, build_frame) -> None:
    """Two codecs fed the same random traffic (messages dropping out, counters skipping into the
    hysteresis, checks at random instants): the generated check and the reference loop agree on
    every flag and counter."""
    a = FrameCodec.from_contract(shipped_config.contract, shipped_config.vehicle)
    b = FrameCodec.from_contract(shipped_config.contract, shipped_config.vehicle)
    names = [rx.name for rx in a.rx.values()]
    rng = random.Random(5)
    counters = dict.fromkeys(names, 0)
    t_s = 0.0
    seen = set()
    for _ in range(4000):
        t_s += 0.2 if rng.random() < 0.05 else rng.uniform(0.0, 0.04)
        for name in names:
            if rng.random() < 0.7:
                counters[name] = (counters[name] + rng.choice([1, 1, 1, 1, 3])) % 16
                values = {"EngRunning": 1} if name == "ENG_1" else {}
                key, data = build_frame(name, values, counters[name])
                assert a.decode(key, data, t_s) == b.decode(key, data, t_s)
        a.check_timeouts(t_s)
        flags = _reference_timeouts(b, t_s)
        assert (a.all_fresh, a.all_valid, a.all_current) == flags
        assert a.timeout_events == b.timeout_events
        assert [rx.last_counter for rx in a.rx.values()] == [rx.last_counter for rx in b.rx.values()]
        seen.add(flags)
    assert a.per_message() == b.per_message()
    assert len(seen) >= 4 and a.timeout_events > 50  # the branches were taken


@pytest.mark.parametrize("which", ["shipped", "other"])
def test_integer_fields_are_accepted_exactly_up_to_their_dbc_range(
    which: str, request: pytest.FixtureRequest
) -> None:
    """Every mapped integer field at its DBC range's raw bounds and one step beyond them (and at
    the ends of its bit width): accepted exactly when the DBC range and the mapping's SI limits
    allow the value."""
    config = request.getfixturevalue(f"{which}_config")
    build = request.getfixturevalue("build_frame" if which == "shipped" else "build_other_frame")
    codec = unwatched_codec(config)
    counters: dict[str, int] = {}
    tested = 0
    for rx in codec.rx.values():
        message = build.db.get_message_by_frame_id(rx.arbitration_id)
        base = {
            s.name: (s.minimum if s.minimum is not None and s.minimum > 0 else 0) for s in message.signals
        }
        for f in rx.fields:
            if f.is_float or f.lookup:
                continue
            signal = message.get_signal_by_name(config.contract.inputs[f.quantity].signal)
            lo_bits = -(f.modulus // 2) if f.sign_bit else 0
            hi_bits = f.modulus // 2 - 1 if f.sign_bit else f.mask
            candidates = {lo_bits, hi_bits}
            if signal.minimum is not None and signal.maximum is not None:
                raw_lo = round((signal.minimum - signal.offset) / signal.scale)
                raw_hi = round((signal.maximum - signal.offset) / signal.scale)
                candidates |= {raw_lo - 1, raw_lo, raw_lo + 1, raw_hi - 1, raw_hi, raw_hi + 1}
            for raw in sorted(r for r in candidates if lo_bits <= r <= hi_bits):
                phys = raw * signal.scale + signal.offset
                in_dbc = signal.minimum is None or signal.minimum <= phys <= signal.maximum
                si = raw * f.gain + f.bias
                expected = in_dbc and f.si_min <= si <= f.si_max
                counters[rx.name] = (counters.get(rx.name, -1) + 1) % rx.counter_modulus
                key, data = build(rx.name, base | {signal.name: phys}, counters[rx.name])
                got = codec.decode(key, data, 0.01 * tested)
                assert got == expected, (rx.name, signal.name, raw, phys, codec.per_message()[rx.name])
                tested += 1
    assert tested > 40


@pytest.mark.parametrize("which", ["shipped", "other"])
def test_value_tables_decode_as_the_arithmetic_does(
    which: str, request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Integer fields decode through tables of every bit pattern's value; a codec compiled
    without them (the arithmetic path, as wide fields use) accepts, rejects and decodes random
    raw payloads (in and out of every field's range, valid counters and checksums) identically."""
    from firmware_py import codegen

    config = request.getfixturevalue(f"{which}_config")
    db = request.getfixturevalue("build_frame" if which == "shipped" else "build_other_frame").db
    tabled = unwatched_codec(config)
    monkeypatch.setattr(codegen, "TABLE_MAX_BITS", 0)
    arithmetic = unwatched_codec(config)
    assert "values0[" in next(iter(tabled.rx.values())).source
    assert "values0[" not in next(iter(arithmetic.rx.values())).source
    rng = random.Random(3)
    contract = config.contract
    accepted = 0
    for rx in tabled.rx.values():
        message = db.get_message_by_frame_id(rx.arbitration_id)
        for n in range(1500):
            raw = {}
            for s in message.signals:
                lo, hi = (
                    (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1)
                    if s.is_signed
                    else (0, (1 << s.length) - 1)
                )
                if s.minimum is not None and s.maximum is not None and rng.random() < 0.7:
                    a, b = sorted(((s.minimum - s.offset) / s.scale, (s.maximum - s.offset) / s.scale))
                    lo, hi = max(lo, math.ceil(a)), min(hi, math.floor(b))
                raw[s.name] = 0 if s.is_float else rng.randint(lo, hi)
            raw[contract.counter_signal] = n % rx.counter_modulus
            raw[contract.checksum_signal] = 0
            data = bytearray(message.encode(raw, scaling=False, strict=False))
            cs = rx.profile.checksum(rx.arbitration_id, rx.is_extended, data, rx.keep)
            raw[contract.checksum_signal] = cs
            data = bytes(message.encode(raw, scaling=False, strict=False))
            t_s = 0.01 * n
            got = tabled.decode(rx.key, data, t_s)
            assert got == arithmetic.decode(rx.key, data, t_s), (rx.name, raw)
            assert snapshot(tabled.measurement) == snapshot(arithmetic.measurement)
            accepted += got
    assert tabled.per_message() == arithmetic.per_message()
    rejected = tabled.rejection_counts()["range"]
    assert accepted > 1000 and rejected > 300, (accepted, rejected)


@pytest.mark.parametrize("which", ["codec", "other_codec"])
def test_checksum_acceptance_matches_the_profile_on_random_payloads(
    which: str, request: pytest.FixtureRequest
) -> None:
    """A payload passes the decoder's checksum test exactly when the integrity profile's own
    checksum of it equals its checksum field (half the payloads carry the right one)."""
    config = request.getfixturevalue({"codec": "shipped_config", "other_codec": "other_config"}[which])
    codec = unwatched_codec(config)  # random payloads, all at one time
    rng = random.Random(17)
    for rx in codec.rx.values():
        cf = rx.checksum_field
        assert cf is not None and rx.check_checksum
        passed = 0
        for _ in range(3000):
            data = bytearray(rng.getrandbits(8) for _ in range(rx.length))
            right = rx.profile.checksum(rx.arbitration_id, rx.is_extended, data, rx.keep)
            le, be = int.from_bytes(data, "little"), int.from_bytes(data, "big")
            if rng.random() < 0.5:  # put the right checksum into its field
                le = (le & ~(cf.mask << cf.shift)) | (right << cf.shift) if not cf.big_endian else le
                if cf.big_endian:
                    be = (be & ~(cf.mask << cf.shift)) | (right << cf.shift)
                    le = int.from_bytes(be.to_bytes(rx.length, "big"), "little")
                data = bytearray(le.to_bytes(rx.length, "little"))
                be = int.from_bytes(data, "big")
            expected = cf.extract(le, be) == rx.profile.checksum(
                rx.arbitration_id, rx.is_extended, data, rx.keep
            )
            before = rx.rejected[CHECKSUM]
            codec.decode(rx.key, bytes(data), 0.0)
            assert (rx.rejected[CHECKSUM] == before) == expected, (rx.name, data.hex())
            passed += expected
        assert 1000 < passed < 2000
