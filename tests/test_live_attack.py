"""An attacker as its own component on a bus against the daemon (issue 16, item 6).

On one channel of python-can's virtual bus, each on a bus of its own and in a thread of its own:
the simulator's ECUs playing the paper scenario live (`vcan_sim.live.LiveRunner`), the daemon on
the real clock (`firmware_py.daemon.Daemon`, the shipped configuration on the virtual bus), a
listener reading the daemon's outputs, and, once the daemon holds on valid inputs with no
conflict counted, the attacker of

    vcan-sim attack --interface virtual --channel X --message ENG_1 --rate 1 --track-counter \\
        --scale EngTrqNetNom=2 --duration 60

(its `LiveAttacker` and plan built from that command line by `vcan_sim.attack`'s own parser). The
daemon must distrust ENG_1: TQC_1 shows FAULT with reason INPUT_CONFLICT, TQC_3.ConflictEvents
counts the episode, the daemon logs "trust: ... (ENG_1)".

python-can's virtual bus connects only the buses of one process (`can.interfaces.virtual`: a
channel is a dict of queues in the module), so the attacker cannot be a subprocess here; on a
SocketCAN vcan it is one (`vcan-sim attack --interface socketcan`, docs/vcan_sim.md); python-can's
`udp_multicast` bus, which would join processes, sends on the default interface, not the loopback.
What the attacker shares with the other components is the channel and nothing else.

Robust on a busy machine: no timing is asserted, every wait has a generous deadline, the checks
are on states and counters.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from firmware_py.config import load_config
from firmware_py.daemon import Daemon
from firmware_py.states import EstReason, EstState
from tests.fakeclock import THREAD_DEADLINE_S
from tests.test_daemon import daemon_config
from vcan_sim import attack
from vcan_sim.frames import build_packers, load_database
from vcan_sim.live import LiveRunner
from vcan_sim.scenarios import ScenarioConfig, build_simulation
from vcan_sim.stream import EcuBehaviour

DB = load_database()
TQC_1 = DB.get_message_by_name("TQC_1")
TQC_3 = DB.get_message_by_name("TQC_3")
ENG_1_ID = DB.get_message_by_name("ENG_1").frame_id
#: Longest wait for one stage (the daemon up, holding, distrusting ENG_1), s: a deadline, not a measure.
STAGE_DEADLINE_S = 20.0
#: What the ECUs may play at most, s (they are stopped once the daemon has reacted).
SIM_S = 60.0


class Outputs:
    """The daemon's outputs as a listener on the bus sees them: every TQC_1 (state, reason) and the
    latest TQC_3.ConflictEvents."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.states: list[tuple[int, int]] = []
        self.conflict_events = -1

    def read_until(self, done: Callable[[], bool], deadline_s: float) -> bool:
        """Read the bus until `done()` holds (True) or `deadline_s` (s) has passed (False)."""
        end = time.monotonic() + deadline_s
        while not done():
            if time.monotonic() > end:
                return False
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            if msg.arbitration_id == TQC_1.frame_id:
                s = TQC_1.decode(msg.data, decode_choices=False)
                self.states.append((int(s["EstState"]), int(s["EstReason"])))
            elif msg.arbitration_id == TQC_3.frame_id:
                self.conflict_events = int(TQC_3.decode(msg.data, decode_choices=False)["ConflictEvents"])
        return True

    def seen(self, state: int, reason: int) -> bool:
        return (state, reason) in self.states


def test_a_second_sender_on_eng_1_is_a_conflict_for_the_daemon(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    channel = f"tc-{os.getpid()}-live-attack"
    caplog.set_level(logging.INFO, logger="torquecomp")
    daemon = Daemon(load_config(daemon_config(tmp_path, channel)), persist=False)
    listener = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    ecu_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    args = attack.build_parser().parse_args(
        [
            "--interface",
            "virtual",
            "--channel",
            channel,
            "--message",
            "ENG_1",
            "--rate",
            "1",
            "--track-counter",
            "--scale",
            "EngTrqNetNom=2",
            "--duration",
            str(SIM_S),
        ]
    )
    coder, plan = attack.plan_from_args(args)
    attacker_bus = can.Bus(interface=args.interface, channel=args.channel, receive_own_messages=False)
    attacker = attack.LiveAttacker(attacker_bus, coder, plan, args.duration, args.max_frames)
    out = Outputs(listener)
    stop_ecus, stop_attack = threading.Event(), threading.Event()
    sim = build_simulation(ScenarioConfig("paper", duration_s=SIM_S))
    runner = LiveRunner(ecu_bus, sim, build_packers(DB), EcuBehaviour(seed=1), SIM_S, stop_ecus)
    threads = {
        "daemon": threading.Thread(target=daemon.run, name="daemon", daemon=True),
        "ecus": threading.Thread(target=runner.run, name="ecus", daemon=True),
        "attacker": threading.Thread(target=attacker.run, args=(stop_attack,), name="attacker", daemon=True),
    }
    try:
        threads["daemon"].start()
        assert daemon.running.wait(THREAD_DEADLINE_S), "the daemon did not start"
        threads["ecus"].start()
        # 1. the ECUs alone: the daemon holds on valid inputs (the engine is off), no conflict counted
        holding = out.read_until(
            lambda: out.seen(EstState.HOLD, EstReason.ENGINE_OFF) and out.conflict_events == 0,
            STAGE_DEADLINE_S,
        )
        assert holding, f"the daemon never held on the ECUs' frames: {sorted(set(out.states))}"
        assert not any(r == EstReason.INPUT_CONFLICT for _, r in out.states)
        # 2. the second sender: the real counter + 1, the torque doubled, at ENG_1's rate
        threads["attacker"].start()
        reacted = out.read_until(
            lambda: out.seen(EstState.FAULT, EstReason.INPUT_CONFLICT) and out.conflict_events >= 1,
            STAGE_DEADLINE_S,
        )
    finally:
        stop_attack.set()
        stop_ecus.set()
        daemon.stop_event.set()
        for thread in threads.values():
            if thread.ident is not None:
                thread.join(THREAD_DEADLINE_S)
        for bus in (attacker_bus, ecu_bus, listener):
            bus.shutdown()
    assert not any(t.is_alive() for t in threads.values())
    states = sorted(set(out.states))
    assert reacted, f"no FAULT/INPUT_CONFLICT with a conflict counted: {states}, {out.conflict_events}"
    assert attacker.stats.heard > 0 and attacker.stats.sent > 0 and attacker.stats.send_errors == 0
    assert runner.stats.sent > 0 and runner.stats.send_errors == 0
    monitor = daemon.comp.codec.monitor
    assert monitor.conflict_events >= 1 and monitor.last_message == "ENG_1"
    trust = [r.getMessage() for r in caplog.records if r.getMessage().startswith("trust: ")]
    assert trust and "(ENG_1), state FAULT (INPUT_CONFLICT)" in trust[0], trust
