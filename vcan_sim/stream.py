"""The ECUs on the bus: each frame sampled from the simulation on its schedule, in timestamp order.

Timing. Every ECU (the DBC's sender node) samples its frames every cycle time (GenMsgCycleTime) at
a fixed phase, a whole number of plant steps drawn once from the seed, so a frame's values are the
plant's state at that step. With `clock_skew_ppm`, every ECU but the HCU (whose clock runs the
supervisor, and so is the plant's time) runs on a clock of its own, skewed by a fraction drawn
once per seed: its k-th sample is at the plant step nearest phase + k × cycle × (1 + skew), so
its phase against the supervisor's commands slips through a whole cycle every cycle/|skew|
(200 s at 50 ppm and 10 ms), as real ECUs' crystals make it do. A frame reaches the bus a fixed
latency later (drawn once per ECU from [jitter, jitter + 0.5 ms]), its second and further frames
0.13 ms after the previous one, and each timestamp carries a uniform jitter of ±`jitter_s`.
Timestamps are integer microseconds from the start of the run, never earlier than the sample they
carry.

Values. Physical values (DBC units) with optional Gaussian sensor noise of `noise` × half an LSB
(σ) on speeds and torques, quantised by the DBC encoding. Speeds at standstill and the engine's
torques while it does not turn are sent noise-free (an ECU reports a clean zero). Counters advance
by the integrity profile's rule per transmission; checksums by the profile.

Authentication. With a key, every secured frame (a packer with an `auth` layout: the CAN FD
contract) is signed by a `firmware_py.secoc.Signer` of its own, data ID = its arbitration ID &
0xFFFF, freshness from `freshness_start` up by one per frame: after values, counter and checksum
(a checksum fault included), before a length fault truncates it; a dropped frame has used its
freshness, a silent ECU none. Without a key secured frames carry zero freshness and MAC.

The fault campaign's faults are `vcan_sim.attacks`' transforms, applied where the frames are made,
so that an offline log and a live run carry the same frames: a value fault (`ValueFault`) rewrites
its message's payload as the ECU packs it, before a checksum or length fault and before signing (a
signing ECU signs the faulty value), its window on the frame's bus time before any delay; the
stream faults (`Duplicate`, `Reorder`, `Spoof`) transform the stream of frames on the bus, in the
order given. Either gives what the transform gives applied to the clean frames. Their coders come
from the contract the packers were built from (`FrameStream(..., contract=)`; default the
installed one), their seed is the stream's.

Everything random comes from `random.Random` streams seeded from the seed and a purpose name, so a
seed and the same arguments give the same frames, byte for byte.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from firmware_py.secoc import Signer, default_data_id
from firmware_py.topology import CONVENTIONAL
from vcan_sim.attacks import (
    ECU,
    VALUE_KINDS,
    Contract,
    Duplicate,
    Marked,
    MessageCoder,
    Reorder,
    Spoof,
    Transform,
    ValueFault,
    Window,
    apply_marked,
    mark,
    unmark,
)
from vcan_sim.attacks import SimFrame as SimFrame
from vcan_sim.faults import BITS_PER_FRAME, BUS_BITRATE_BIT_S, STREAM_KINDS, Fault
from vcan_sim.frames import FramePacker
from vcan_sim.params import RPM_PER_RAD_S
from vcan_sim.simulation import Simulation
from vcan_sim.timing import FIXED, ROAD, ROAD_GAPS_S, TIMINGS, gap_sampler

#: The compensator's own frames and its command frame (TQC_1/2/3, TQC_CMD): a flood never uses them.
COMPENSATOR_IDS = (0x300, 0x301, 0x302, 0x310)

SECOND_FRAME_GAP_S = 0.00013
LATENCY_SPREAD_S = 0.0005
MS_TO_KMH = 3.6


@dataclass(frozen=True, slots=True)
class EcuBehaviour:
    """How the ECUs behave on the bus.

    Attributes:
        seed: seeds phases, latencies, jitter, noise, drops and flood.
        noise: sensor-noise scale; 1.0 is σ of half an LSB, 0 disables it.
        jitter_s: bound of the uniform timestamp jitter, s.
        faults: faults to inject.
        burst_phase_s: when set, every ECU samples at this phase (rounded to a plant step) with
            one latency: all frames leave in one burst, s (None: a phase and latency per ECU).
        key: the 16-byte SecOC key signing the secured frames (None: they are not signed).
        freshness_start: the first freshness value of every secured message.
        timing_seed: seeds the phases, latencies and jitter instead of `seed` (None: `seed`), so
            that the timing and the noise of a run can be drawn apart (`torquecomp bench draws`).
        noise_seed: seeds the sensor noise instead of `seed` (None: `seed`).
        noise_per_message: each message draws its noise from a stream of its own. With one stream
            (the default, what every result so far used) the noise goes to the frames in emission
            order, so another timing also reorders the noise: with a stream per message, a timing
            drawn apart leaves the noise realisation as it was.
        clock_skew_ppm: bound of each ECU's clock skew against the HCU's, ppm: each ECU other than
            `REFERENCE_ECU` draws its skew uniformly from ±this, once (from a stream of its own,
            so the other draws stay as they were). 0 (the default): every ECU on the plant's
            clock, its phase fixed for the whole run.
        timing: "fixed" (every message at its cycle time) or "road" (the messages a road car's
            figures cover sent at gaps drawn frame by frame as that car's were logged, the others
            at their cycle time: `vcan_sim.timing`; the first sample at the ECU's phase, the draws
            from a stream per message).
    """

    seed: int = 0
    noise: float = 1.0
    jitter_s: float = 0.0003
    faults: tuple[Fault, ...] = ()
    burst_phase_s: float | None = None
    key: bytes | None = field(default=None, repr=False)
    freshness_start: int = 1
    timing_seed: int | None = None
    noise_seed: int | None = None
    noise_per_message: bool = False
    clock_skew_ppm: float = 0.0
    timing: str = FIXED

    def __post_init__(self) -> None:
        if self.timing not in TIMINGS:
            raise ValueError(f"timing {self.timing!r}: choose from {', '.join(TIMINGS)}")


#: The ECU whose clock is the plant's time: the HCU runs the supervisor that commands the torques.
REFERENCE_ECU = "HCU"


def _rng(seed: int, purpose: str) -> random.Random:
    return random.Random(f"vcan-sim/{seed}/{purpose}")


class _Slot:
    """One message's schedule and fault state."""

    __slots__ = (
        "builder",
        "checksum",
        "counter",
        "delay",
        "drop",
        "faulty",
        "gap",
        "latency_s",
        "length",
        "next_step",
        "packer",
        "period_steps",
        "phase_steps",
        "sample_k",
        "sign",
        "silent",
        "skew",
        "skip",
        "stuck",
        "values",
    )

    def __init__(self, packer: FramePacker, builder: Callable[[], tuple[float, ...]]) -> None:
        self.packer = packer
        self.builder = builder
        self.period_steps = 0
        self.phase_steps = 0
        self.skew = 0.0  # the sender's clock skew (fraction, + runs slow: longer periods)
        self.sample_k = 0  # the next sample's index on the sender's clock
        #: The road tier's draw of the gap to the next sample, plant steps (None: every cycle).
        self.gap: Callable[[], int] | None = None
        self.next_step = 0  # with `gap`: the plant step of the next sample
        self.latency_s = 0.0
        self.counter = -1
        self.drop: list[Fault] = []
        self.delay: list[Fault] = []
        self.checksum: list[Fault] = []
        self.stuck: list[Fault] = []
        self.skip: list[Fault] = []
        self.length: list[Fault] = []
        self.silent: list[Fault] = []
        self.values: list[_OneByOne] = []
        self.faulty = False
        self.sign: Callable[[bytearray], None] | None = None


class _OneByOne:
    """A transform that maps each frame to one (`ValueFault`), driven a frame at a time: calling
    it with a frame gives what the transform makes of it, its state kept from frame to frame."""

    __slots__ = ("_box", "_out")

    def __init__(self, transform: Transform) -> None:
        self._box: list[Marked] = []
        self._out = transform(self._source())

    def _source(self) -> Iterator[Marked]:
        box = self._box
        while True:
            yield box.pop()

    def __call__(self, frame: Marked) -> Marked:
        self._box.append(frame)
        return next(self._out)


class FrameStream:
    """Generates the ECU frames of a Simulation, in timestamp order, with faults applied."""

    def __init__(
        self,
        sim: Simulation,
        packers: dict[str, FramePacker],
        config: EcuBehaviour,
        contract: Contract | None = None,
    ) -> None:
        self.sim = sim
        self.config = config
        self.packers = packers
        dt = sim.dt_s
        builders = self._builders()
        self.slots: dict[str, _Slot] = {}
        for name, packer in packers.items():
            slot = _Slot(packer, builders[name])
            steps = round(packer.cycle_time_s / dt)
            if steps < 1 or abs(steps * dt - packer.cycle_time_s) > 1e-9:
                raise ValueError(f"{name}: cycle time is not a whole number of plant steps")
            slot.period_steps = steps
            self.slots[name] = slot
        #: The signer of each secured message, by name (none without a key).
        self.signers: dict[str, Signer] = {}
        if config.key is not None:
            for name, slot in self.slots.items():
                auth = slot.packer.auth
                if auth is not None:
                    signer = Signer(
                        config.key, default_data_id(slot.packer.frame_id), auth, config.freshness_start
                    )
                    self.signers[name] = signer
                    slot.sign = signer.sign
        # phases and latencies per ECU, drawn in a fixed order
        timing = _rng(config.seed if config.timing_seed is None else config.timing_seed, "timing")
        by_ecu: dict[str, list[_Slot]] = {}
        for name in sorted(self.slots):
            slot = self.slots[name]
            by_ecu.setdefault(slot.packer.senders[0] if slot.packer.senders else name, []).append(slot)
        self.ecu_phase_s: dict[str, float] = {}
        for ecu in sorted(by_ecu):
            slots = by_ecu[ecu]
            phase = timing.randrange(min(s.period_steps for s in slots))
            latency = config.jitter_s + timing.uniform(0.0, LATENCY_SPREAD_S)
            if config.burst_phase_s is not None:
                phase = round(config.burst_phase_s / dt) % min(s.period_steps for s in slots)
                latency = config.jitter_s
            for k, slot in enumerate(slots):
                slot.phase_steps = phase
                slot.latency_s = latency + k * SECOND_FRAME_GAP_S
            self.ecu_phase_s[ecu] = phase * dt + latency
        #: Each ECU's clock skew against the HCU's (fraction; `EcuBehaviour.clock_skew_ppm`).
        self.ecu_skew: dict[str, float] = {}
        if config.clock_skew_ppm:
            if not (math.isfinite(config.clock_skew_ppm) and 0.0 < config.clock_skew_ppm <= 1e4):
                raise ValueError("clock_skew_ppm: must lie in [0, 10000]")
            clocks = _rng(config.seed if config.timing_seed is None else config.timing_seed, "clock")
            for ecu in sorted(by_ecu):
                skew = clocks.uniform(-1.0, 1.0) * config.clock_skew_ppm * 1e-6
                skew = 0.0 if ecu == REFERENCE_ECU else skew
                self.ecu_skew[ecu] = skew
                for slot in by_ecu[ecu]:
                    slot.skew = skew
        if config.timing == ROAD:
            seed = config.seed if config.timing_seed is None else config.timing_seed
            for name, slot in self.slots.items():
                if name in ROAD_GAPS_S:  # the others keep their cycle time (`vcan_sim.timing`)
                    slot.gap = gap_sampler(ROAD_GAPS_S[name], dt, _rng(seed, f"road/{name}"))
        self._jitter = timing
        self._drop_rng = _rng(config.seed, "drop")
        self._flood_rng = _rng(config.seed, "flood")
        self.floods: list[Fault] = []
        #: The stream faults' transforms, in the order of the faults.
        self.transforms: list[Transform] = []
        coders = self._coders(config.faults, contract)
        for f in config.faults:
            if f.kind == "flood":
                self.floods.append(f)
                continue
            slot = self.slots[f.message]
            if f.kind in VALUE_KINDS or f.kind in STREAM_KINDS:
                transform = self._transform(f, coders[f.message])
                if f.kind in VALUE_KINDS:
                    slot.values.append(_OneByOne(transform))
                    slot.faulty = True
                else:
                    self.transforms.append(transform)
                continue
            {
                "drop": slot.drop,
                "delay": slot.delay,
                "checksum": slot.checksum,
                "counter-stuck": slot.stuck,
                "counter-skip": slot.skip,
                "length": slot.length,
                "silent": slot.silent,
            }[f.kind].append(f)
            slot.faulty = True
        self._ecu_bits_per_s = sum(BITS_PER_FRAME / p.cycle_time_s for p in packers.values())
        used = {p.frame_id for p in packers.values()} | set(COMPENSATOR_IDS)
        self._flood_ids = [i for i in range(0x010, 0x800) if i not in used]
        self._flood_credit = 0.0
        self._heap: list[tuple[int, int, int, bytes]] = []
        self._seq = 0
        self.frames_sent = 0

    def _coders(self, faults: tuple[Fault, ...], contract: Contract | None) -> dict[str, MessageCoder]:
        """The coders of the messages the campaign's faults change, checked against the packers."""
        names = {f.message for f in faults if f.kind in VALUE_KINDS or f.kind in STREAM_KINDS}
        if not names:
            return {}
        if contract is None:
            contract = Contract.load()
        coders = {}
        for name in sorted(names):
            coder = contract.by_name.get(name)
            packer = self.packers[name]
            if coder is None or (coder.frame_id, coder.length) != (packer.frame_id, packer.length):
                raise ValueError(f"{name}: the contract is not the one the packers were built from")
            coders[name] = coder
        return coders

    def _transform(self, f: Fault, coder: MessageCoder) -> Transform:
        """The campaign's transform of a value or stream fault."""
        window = Window(f.start_s, f.end_s)
        seed = self.config.seed
        if f.kind in VALUE_KINDS:
            period = f.period_s if f.kind == "spike" else 1.0
            return ValueFault(coder, f.signal, f.kind, f.value, window, period, seed)
        if f.kind == "duplicate":
            return Duplicate(coder.frame_id, window)
        if f.kind == "reorder":
            return Reorder(coder.frame_id, window)
        key = None
        if coder.authenticated:
            from vcan_sim.attack import ATTACKER_KEY  # the key `vcan-sim attack` signs with

            key = ATTACKER_KEY
        return Spoof(coder, window, f.value, f.scale, f.tracked, seed, key)

    # --- frame contents ------------------------------------------------------------------------

    def _builders(self) -> dict[str, Callable[[], tuple[float, ...]]]:
        sim = self.sim
        plant = sim.plant
        ems = sim.ems
        tcu = sim.tcu
        hcu = sim.supervisor
        noise_seed = self.config.seed if self.config.noise_seed is None else self.config.noise_seed
        shared = _rng(noise_seed, "noise").gauss

        def stream(name: str) -> Callable[[float, float], float]:
            return _rng(noise_seed, f"noise/{name}").gauss if self.config.noise_per_message else shared

        noise_eng_1 = stream("ENG_1")
        noise_eng_2 = stream("ENG_2")
        noise_mot_1 = stream("MOT_1")
        noise_tcu_1 = stream("TCU_1")
        noise_abs_1 = stream("ABS_1")
        k = 0.5 * self.config.noise
        s_rpm = 0.25 * k
        s_nm = 0.1 * k
        s_kmh = 0.03125 * k
        r_kmh = plant.params.wheel_radius_m * MS_TO_KMH

        def eng_1() -> tuple[float, ...]:
            w = plant.engine_speed_rad_s
            t = plant.engine_torque_nominal_nm()
            if w > 0.0:
                return (
                    w * RPM_PER_RAD_S + noise_eng_1(0.0, s_rpm),
                    t + noise_eng_1(0.0, s_nm),
                    float(ems.running),
                )
            return (0.0, t, float(ems.running))

        def eng_2() -> tuple[float, ...]:
            ind = plant.engine_torque_indicated_nm()
            fr = plant.engine_torque_friction_nm()
            isg = plant.isg_torque_nm
            if plant.engine_speed_rad_s > 0.0:
                return (
                    ind + noise_eng_2(0.0, s_nm),
                    fr + noise_eng_2(0.0, s_nm),
                    isg + noise_eng_2(0.0, s_nm),
                )
            return (ind, fr, isg)

        def mot_1() -> tuple[float, ...]:
            w = plant.motor_speed_rad_s * RPM_PER_RAD_S
            if w != 0.0:
                w += noise_mot_1(0.0, s_rpm)
            return (w, plant.motor_torque_nm + noise_mot_1(0.0, s_nm))

        def tcu_1() -> tuple[float, ...]:
            w = plant.motor_speed_rad_s * RPM_PER_RAD_S
            if w != 0.0:
                w += noise_tcu_1(0.0, s_rpm)
            return (
                float(tcu.gear),
                float(tcu.shift_in_progress),
                float(plant.gearbox_clutch_locked and not tcu.shift_in_progress),
                w,
            )

        def abs_1() -> tuple[float, ...]:
            v = plant.wheel_speed_rad_s * r_kmh
            if v == 0.0:
                return (0.0, 0.0, 0.0, 0.0)
            return (
                v + noise_abs_1(0.0, s_kmh),
                v + noise_abs_1(0.0, s_kmh),
                v + noise_abs_1(0.0, s_kmh),
                v + noise_abs_1(0.0, s_kmh),
            )

        def hcu_1() -> tuple[float, ...]:
            return (float(hcu.clutch_state_reported), float(hcu.hybrid_mode), hcu.clutch_capacity_cmd_nm)

        if sim.topology == CONVENTIONAL:

            def eng_2_conventional() -> tuple[float, ...]:
                ind = plant.engine_torque_indicated_nm()
                fr = plant.engine_torque_friction_nm()
                if plant.engine_speed_rad_s > 0.0:
                    return (ind + noise_eng_2(0.0, s_nm), fr + noise_eng_2(0.0, s_nm))
                return (ind, fr)

            def tcu_1_conventional() -> tuple[float, ...]:
                w = plant.motor_speed_rad_s * RPM_PER_RAD_S  # the turbine: the plant's motor node
                if w != 0.0:
                    w += noise_tcu_1(0.0, s_rpm)
                return (float(tcu.gear), float(tcu.shift_in_progress), float(hcu.clutch_state_reported), w)

            return {"ENG_1": eng_1, "ENG_2": eng_2_conventional, "TCU_1": tcu_1_conventional, "ABS_1": abs_1}
        return {
            "ENG_1": eng_1,
            "ENG_2": eng_2,
            "MOT_1": mot_1,
            "TCU_1": tcu_1,
            "ABS_1": abs_1,
            "HCU_1": hcu_1,
        }

    # --- emission --------------------------------------------------------------------------------

    def _push(self, t_us: int, can_id: int, data: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (t_us, self._seq, can_id, data))

    def _emit(self, slot: _Slot, t_s: float) -> None:
        packer = slot.packer
        if slot.silent and any(f.active(t_s) for f in slot.silent):
            return
        mod = packer.counter_modulus
        if slot.counter < 0:
            counter = 0
        elif slot.stuck and any(f.active(t_s) for f in slot.stuck):
            counter = slot.counter
        elif slot.skip and any(f.active(t_s) for f in slot.skip):
            counter = packer.profile.next_counter(packer.profile.next_counter(slot.counter, mod), mod)
        else:
            counter = packer.profile.next_counter(slot.counter, mod)
        slot.counter = counter
        jitter = self.config.jitter_s
        ts = t_s + slot.latency_s + jitter * (2.0 * self._jitter.random() - 1.0)
        data: bytearray = packer.pack(slot.builder(), counter)
        if slot.values:
            frame: Marked = (round(ts * 1e6), packer.frame_id, bytes(data), ECU)
            for fault in slot.values:
                frame = fault(frame)
            data = bytearray(frame[2])
        if slot.checksum and any(f.active(t_s) for f in slot.checksum):
            data[packer.checksum_byte] ^= 0xFF
        if slot.sign is not None:
            slot.sign(data)
        if slot.length:
            for f in slot.length:
                if f.active(t_s):
                    data = data[: int(f.value)]
                    break
        if slot.drop:
            for f in slot.drop:
                if f.active(t_s) and self._drop_rng.random() < f.value:
                    return
        for f in slot.delay:
            if f.active(t_s):
                ts += f.value
        self._push(round(ts * 1e6), packer.frame_id, bytes(data))

    def _flood(self, start_s: float, span_s: float) -> None:
        for f in self.floods:
            if not (f.start_s < start_s + span_s and start_s < f.end_s):
                continue
            rate = (f.value * BUS_BITRATE_BIT_S - self._ecu_bits_per_s) / BITS_PER_FRAME
            if rate <= 0.0:
                continue
            self._flood_credit += rate * span_s
            n = int(self._flood_credit)
            self._flood_credit -= n
            rng = self._flood_rng
            ids = self._flood_ids
            for i in range(n):
                ts = start_s + (i + rng.random()) * span_s / n
                cid = ids[rng.randrange(len(ids))]
                data = rng.getrandbits(64).to_bytes(8, "little")
                if f.active(ts):
                    self._push(round(ts * 1e6), cid, data)

    def frames(
        self, duration_s: float, on_tick: Callable[[Simulation], None] | None = None
    ) -> Iterator[SimFrame]:
        """Run the simulation to `duration_s` (s), yielding every frame in timestamp order, the
        stream faults applied.

        `on_tick` is called at every control instant (t = k × control period) with the state there.
        """
        frames = self._ecu_frames(duration_s, on_tick)
        if not self.transforms:
            return frames
        return unmark(apply_marked(mark(frames), *self.transforms))

    def _ecu_frames(
        self, duration_s: float, on_tick: Callable[[Simulation], None] | None
    ) -> Iterator[SimFrame]:
        """The ECUs' frames (their own faults and the flood included) in timestamp order."""
        sim = self.sim
        dt = sim.dt_s
        total = round(duration_s / dt)
        slots = list(self.slots.values())
        hyper = 1
        for s in slots:
            hyper = hyper * s.period_steps // math.gcd(hyper, s.period_steps)
        ctrl = sim.steps_per_control
        if on_tick is not None:
            hyper = hyper * ctrl // math.gcd(hyper, ctrl)
        for s in slots:
            s.sample_k = 0
            s.next_step = s.phase_steps % s.period_steps
        irregular = any(s.skew or s.gap is not None for s in slots)
        fixed = None if irregular else _block_schedule(slots, 0, hyper, ctrl, on_tick is not None)
        heap = self._heap
        heappush = heapq.heappush
        rand = self._jitter.random
        jitter = self.config.jitter_s
        profile = slots[0].packer.profile
        if any(s.packer.profile is not profile for s in slots):
            raise ValueError("all played messages must share one integrity profile")
        next_counter = profile.next_counter
        base = 0
        while base < total:
            if self.floods:
                self._flood(base * dt, hyper * dt)
            schedule = (
                fixed if fixed is not None else _block_schedule(slots, base, hyper, ctrl, on_tick is not None)
            )
            for off, due in schedule:
                step = base + off
                if step >= total:
                    break
                sim.advance(step - sim.step_index)
                now_us = round(step * dt * 1e6)
                while heap and heap[0][0] <= now_us:
                    t_us, _, cid, data = heapq.heappop(heap)
                    self.frames_sent += 1
                    yield t_us, cid, data
                if on_tick is not None and off % ctrl == 0:
                    on_tick(sim)
                t_s = step * dt
                for slot in due:
                    if slot.faulty or slot.counter < 0:
                        self._emit(slot, t_s)
                        continue
                    # fast path of _emit for a message without faults
                    packer = slot.packer
                    counter = next_counter(slot.counter, packer.counter_modulus)
                    slot.counter = counter
                    payload = packer.pack(slot.builder(), counter)
                    if slot.sign is not None:
                        slot.sign(payload)
                    ts = t_s + slot.latency_s + jitter * (2.0 * rand() - 1.0)
                    self._seq += 1
                    heappush(heap, (round(ts * 1e6), self._seq, packer.frame_id, bytes(payload)))
            base += hyper
        sim.advance(total - sim.step_index)
        while heap:
            t_us, _, cid, data = heapq.heappop(heap)
            self.frames_sent += 1
            yield t_us, cid, data


def _block_schedule(
    slots: list[_Slot], base: int, hyper: int, ctrl: int, ticks: bool
) -> list[tuple[int, list[_Slot]]]:
    """The plant steps of `base` … `base + hyper` at which something happens, as offsets from
    `base` in order, each with the slots that sample there (and, with `ticks`, every control
    instant, with or without a sample). A slot's k-th sample is at its phase plus k cycles of its
    own clock, rounded to a step; on an unskewed clock that is the same offsets in every block. A
    slot with a `gap` draw (the road tier) samples at its `next_step`, then the gap later."""
    end = base + hyper
    events: dict[int, list[_Slot]] = {}
    for s in slots:
        if s.gap is not None:
            while s.next_step < end:
                events.setdefault(s.next_step - base, []).append(s)
                s.next_step += s.gap()
            continue
        first = s.phase_steps % s.period_steps
        period = s.period_steps * (1.0 + s.skew)
        while True:
            step = first + round(s.sample_k * period) if s.skew else first + s.sample_k * s.period_steps
            if step >= end:
                break
            if step >= base:
                events.setdefault(step - base, []).append(s)
            s.sample_k += 1
    if ticks:
        for off in range(0, hyper, ctrl):
            events.setdefault(off, [])
    return sorted(events.items())
