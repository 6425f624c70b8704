"""Faults on a real SocketCAN vcan0 while the daemon runs: a frame flood, the link going down and up, the
simulator killed.

Runs where the kernel has a usable vcan interface: inside the vcan-vm guest (tests/test_vm_vcan_suite.py)
or on a host with vcan (TORQUECOMP_VCAN=vcan0, or a vcan0 found up); elsewhere skipped with the reason.

One daemon for the whole timeline (its start-up is the dear part in the guest), recorded by candump with
kernel filters for the contract's IDs (a candump of the flood itself would cost more than the flood):
1. vcan-sim plays the paper scenario with `--fault flood:0.9@2-5`: random 8-byte frames on standard IDs
   outside the DBC, up to 90 % of a 1 Mbit/s bus, while the first engagement starts;
2. at 7 s `ip link set vcan0 down`, 1 s later `up` (candump ends with the link: a new one is started);
3. once the daemon adapts again, the simulator gets SIGKILL; the daemon is watched 3 s longer.

Asserted is what the daemon guarantees, with tolerances a loaded, emulated machine meets
(`rig.PRESENT_SHARE`, `rig.PERIOD_REL`): its outputs at their cycle times through the flood, no frame
dropped by its receive queue, the state transitions. Overruns are recorded, not asserted.
"""

from __future__ import annotations

import contextlib
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.vm import rig

CHANNEL, USABLE, REASON, REQUIRED = rig.channel_status()
if not USABLE and not REQUIRED:
    pytest.skip(rig.skip_reason(CHANNEL, REASON), allow_module_level=True)

FLOOD_LOAD = 0.9
FLOOD_WINDOW = (2.0, 5.0)  # s of the simulator's run
LINK_DOWN_AT = 7.0
LINK_DOWN_S = 1.0
ADAPT_BEFORE_KILL_S = 1.5
AFTER_KILL_S = 3.0
#: One 8-byte standard frame is 125 bits on the wire in vcan-sim's load model (1 Mbit/s bus).
FLOOD_FPS = FLOOD_LOAD * 1_000_000 / 125
RECORDED_IDS = (*rig.MAPPED_INPUT_IDS, rig.TQC_1, rig.TQC_2)


@pytest.fixture(autouse=True)
def _require_channel() -> None:
    if not USABLE:
        pytest.fail(f"TORQUECOMP_VCAN={CHANNEL} is set but unusable: {REASON}")


@dataclass
class FaultRun:
    daemon_log: str
    daemon_rc: int
    frames_before: list[rig.Frame]  # candump until the link went down
    frames_after: list[rig.Frame]  # candump from after the link came back
    t_play: float  # time.time() of the simulator's first frame
    flood_sample: rig.Sample
    flood_stats: dict[str, int]
    flood_packets: tuple[int, int, float]  # tx_packets of the link at two instants, seconds between
    flood_statuses: list[dict[str, str]]
    t_down: float
    t_up: float
    sim1_alive_after_up: bool
    sim1_text: str
    t_kill: float
    alive_after_kill: bool
    statuses_after_up: list[dict[str, str]]
    statuses_after_kill: list[dict[str, str]]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    if not USABLE:
        pytest.fail(f"TORQUECOMP_VCAN={CHANNEL} is set but unusable: {REASON}")
    d = rig.work_dir("faults", tmp_path_factory.mktemp("vcan"))
    config = rig.write_config(d, CHANNEL, d / "state.bin")
    t0 = time.monotonic()
    with rig.Rig(d, CHANNEL, keep_as="faults") as r:
        notify = r.notify_listener()
        dump1 = r.candump(d / "candump-1.log", RECORDED_IDS, name="candump-1")
        daemon = r.daemon(config, notify=notify, watchdog_s=5.0)
        t_ready = time.monotonic()
        lo, hi = FLOOD_WINDOW
        sim1 = r.sim(
            ["--scenario", "paper", "--duration", 40, "--fault", f"flood:{FLOOD_LOAD}@{lo:g}-{hi:g}"]
        )
        t_play = rig.first_input_time(d / "candump-1.log", 240)
        mono_play = time.monotonic() - (time.time() - t_play)

        # 1. the flood: measured in its middle
        time.sleep(max(0.0, mono_play + lo + 1.0 - time.monotonic()))
        p0, m0 = rig.link_packets(CHANNEL), time.monotonic()
        flood_sample = rig.sample_with_daemon_filters(config, 1.0)
        p1, m1 = rig.link_packets(CHANNEL), time.monotonic()
        flood_stats = rig.can_stats()

        # 2. the link down and up again
        time.sleep(max(0.0, mono_play + LINK_DOWN_AT - time.monotonic()))
        assert sim1.alive(), f"vcan-sim ended before the link went down:\n{sim1.text()}"
        flood_statuses = notify.statuses(mono_play + lo + 0.5, mono_play + hi)
        t_down = time.time()
        rig.ip_link(CHANNEL, "down")
        time.sleep(LINK_DOWN_S)
        rig.ip_link(CHANNEL, "up")
        t_up, mono_up = time.time(), time.monotonic()
        with contextlib.suppress(AssertionError):  # candump ends when its link goes down ("Network is down")
            dump1.wait(10)
        if dump1.alive():
            dump1.stop(signal.SIGTERM, 30)
        dump2 = r.candump(d / "candump-2.log", RECORDED_IDS, name="candump-2")
        time.sleep(1.0)
        sim1_alive = sim1.alive()
        victim = sim1
        if not sim1_alive:  # vcan-sim does not survive a link going down (see the test below): a new one
            victim = r.sim(["--scenario", "paper", "--duration", 40], name="sim-2")

        # 3. the simulator killed while the daemon adapts
        def adapting() -> bool:
            st = notify.statuses(mono_up + 1.0)
            return bool(st) and st[-1]["state"] in ("ADAPTING", "CONVERGED")

        rig.wait_for(adapting, 240, "the daemon to adapt again after the link came back", poll_s=0.05)
        time.sleep(ADAPT_BEFORE_KILL_S)
        assert victim.alive(), victim.text()
        t_kill, mono_kill = time.time(), time.monotonic()
        victim.kill()
        time.sleep(AFTER_KILL_S)
        alive = daemon.alive()
        daemon_rc = daemon.stop(signal.SIGTERM, 60)
        dump2.stop(signal.SIGTERM, 30)
        t_end = time.monotonic()
        statuses_after_up = notify.statuses(mono_up, mono_kill)
        statuses_after_kill = notify.statuses(mono_kill + 1.0)
        daemon_log = daemon.text()
        sim1_text = sim1.text()
    rig.record(
        "fault_run",
        {
            "daemon_start_s": t_ready - t0,
            "run_s": t_end - t_ready,
            "flood_fps": (p1 - p0) / (m1 - m0),
            "flood_ctxr": flood_stats.get("CTXR"),
            "sim_survived_link_down": sim1_alive,
            "daemon_drop_lines_for_one_outage": daemon_log.count(" dropped ("),
            "overruns": int(rig.stopped_line(daemon_log)["overruns"]),
            "flood_overruns": [s["overruns"] for s in flood_statuses],
        },
    )
    return FaultRun(
        daemon_log=daemon_log,
        daemon_rc=daemon_rc,
        frames_before=rig.read_candump(d / "candump-1.log"),
        frames_after=rig.read_candump(d / "candump-2.log"),
        t_play=t_play,
        flood_sample=flood_sample,
        flood_stats=flood_stats,
        flood_packets=(p0, p1, m1 - m0),
        flood_statuses=flood_statuses,
        t_down=t_down,
        t_up=t_up,
        sim1_alive_after_up=sim1_alive,
        sim1_text=sim1_text,
        t_kill=t_kill,
        alive_after_kill=alive,
        statuses_after_up=statuses_after_up,
        statuses_after_kill=statuses_after_kill,
    )


# ---------------------------------------------------------------- the flood


def test_flood_filled_the_bus_and_the_kernel_kept_it_from_the_daemon(run: FaultRun) -> None:
    p0, p1, dt = run.flood_packets
    fps = (p1 - p0) / dt
    # the load counts the ECU frames in (vcan-sim), the daemon's ~110 frames/s come on top
    assert fps >= 0.9 * FLOOD_FPS, f"only {fps:.0f} frames/s on the link during the flood"
    assert run.flood_stats["CTXR"] >= 0.8 * FLOOD_FPS, run.flood_stats
    # a bus opened as the daemon's own: only the mapped IDs came through, every one of them
    run.flood_sample.check_only_mapped(run.frames_before)


def test_flood_drops_no_frame_and_keeps_the_output_cycle(run: FaultRun) -> None:
    lo, hi = run.t_play + FLOOD_WINDOW[0], run.t_play + FLOOD_WINDOW[1]
    out = rig.Outputs(run.frames_before)
    for can_id, frames in ((rig.TQC_1, out.tqc1), (rig.TQC_2, out.tqc2)):
        cycle = out.cycle_s[can_id]
        times = [t for t, _ in frames if lo <= t <= hi]
        periods = round((hi - lo) / cycle)
        assert rig.PRESENT_SHARE * periods - 1 <= len(times) <= periods + 1, (can_id, len(times), periods)
        assert rig.median_period(times) == pytest.approx(cycle, rel=rig.PERIOD_REL), can_id
    assert len(run.flood_statuses) >= 2  # once a second
    # the kernel filters kept the flood out: every input fresh, none dropped by the receive queue
    assert all(s["rx_dropped"] == "0" for s in run.flood_statuses), run.flood_statuses
    assert all(s["fresh"] == "6/6" for s in run.flood_statuses), run.flood_statuses


# ---------------------------------------------------------------- the link down and up


def _log_after(run: FaultRun, pattern: str) -> list[str]:
    return [ln for ln in run.daemon_log.splitlines() if re.search(pattern, ln)]


def test_link_down_and_up_the_daemon_recovers_by_itself(run: FaultRun) -> None:
    drops = _log_after(run, r"warning .*(Network is down|receive failed|dropped|cannot be opened)")
    assert drops, f"the daemon did not log the link going down:\n{run.daemon_log}"
    # output frames flow again, the new inputs are decoded, the state leaves DEGRADED/FAULT
    out = rig.Outputs(run.frames_after)
    assert len(out.tqc1) >= 100, f"only {len(out.tqc1)} TQC_1 after the link came back"
    cycle = out.cycle_s[rig.TQC_1]
    assert rig.median_period([t for t, _ in out.tqc1]) == pytest.approx(cycle, rel=rig.PERIOD_REL)
    assert any(s["EstState"] in (1, 2, 3) for _, s in out.tqc1), "never HOLD/ADAPTING again"
    assert any(s.get("fresh") == "6/6" for s in run.statuses_after_up), run.statuses_after_up
    assert run.alive_after_kill and run.daemon_rc == 0


def test_link_recovery_is_logged_by_the_side_that_saw_the_outage(run: FaultRun) -> None:
    """The kernel reports a CAN link going down once per socket: ENETDOWN as the socket's pending
    error (raw_notifier, NETDEV_DOWN), which the next receive or send on it takes and clears. The
    reader usually takes it, waiting in its receive; under load the loop's send sometimes comes
    first, and then the reader sees no error at all. Whichever side saw the outage logs it, and
    after it that its own direction works again."""
    receive = _log_after(run, r"warning .*(receive failed|dropped|cannot be opened)")
    send = _log_after(run, r"warning .*send failed")
    assert receive or send, run.daemon_log
    for seen, again in ((receive, r"(receiv|frames).{0,40}again|recover"), (send, r"send works again")):
        if seen:
            after = run.daemon_log[run.daemon_log.rindex(seen[-1]) :].splitlines()[1:]
            assert any(re.search(again, ln, re.I) for ln in after), after


def test_simulator_survives_the_link_going_down(run: FaultRun) -> None:
    assert run.sim1_alive_after_up, run.sim1_text[-3000:]


# ---------------------------------------------------------------- the simulator killed


def test_killed_simulator_daemon_faults_holds_c_hat_and_keeps_running(run: FaultRun) -> None:
    out = rig.Outputs(run.frames_after)
    before = [(t, s) for t, s in out.tqc1 if t <= run.t_kill]
    assert before and before[-1][1]["EstState"] in (2, 3), "the daemon was not adapting when the sim died"
    last_input = max(f.t for f in run.frames_after if f.can_id in rig.MAPPED_INPUT_IDS)
    after = [(t, s) for t, s in out.tqc1 if t > last_input + 0.2]
    assert len(after) >= 0.9 * 100 * (AFTER_KILL_S - 0.5), f"only {len(after)} TQC_1 after the kill"
    assert {s["EstState"] for _, s in after} == {5}  # FAULT
    held = {s["CHat"] for _, s in after}
    assert len(held) == 1, f"C^ moved in FAULT: {sorted(held)}"
    # until the timeout (10 cycles) the last inputs still count and the estimator steps on them
    c_fault = held.pop()
    c_last = [s["CHat"] for t, s in out.tqc1 if t <= last_input][-1]
    rig.record("kill_c_hat", {"at_last_input": c_last, "held_in_fault": c_fault})
    assert abs(c_fault - c_last) <= 0.01, (c_last, c_fault)
    assert run.alive_after_kill, "the daemon exited when the simulator was killed"
    assert run.statuses_after_kill and {s["state"] for s in run.statuses_after_kill} == {"FAULT"}
    stopped = rig.stopped_line(run.daemon_log)
    assert (stopped["state"], stopped["reason"]) == ("FAULT", "INPUT_STALE"), stopped
    assert float(stopped["C^"]) == pytest.approx(c_fault, abs=0.00011)
    assert stopped["rx_dropped"] == "0", stopped  # no frame dropped by the daemon's receive queue
