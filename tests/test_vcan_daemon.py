"""The daemon against vcan-sim on a real SocketCAN vcan0, recorded by candump -L: the paper scenario.

Runs where the kernel has a usable vcan interface: inside the vcan-vm guest (tests/test_vm_vcan_suite.py
boots it and runs this module there) or on a host with vcan (TORQUECOMP_VCAN=vcan0, or a vcan0 found up).
Elsewhere the module is skipped with the reason.

One run, three separate processes: `torquecomp run` (kernel filters, its own $NOTIFY_SOCKET listener
here), `vcan-sim --scenario paper --c-true 0.77` for its full 60 s (three engagements), and
`candump -L vcan0`. After the simulator ends the daemon is left running 2 s (inputs time out: FAULT, Ĉ
held), then stopped with SIGTERM.

The recording replayed through `torquecomp replay` must give the daemon's final Ĉ: on a host with vcan
this module checks it itself; in the guest, where a replay costs a minute of emulation, the host does it
on the guest's files (tests/test_vm_vcan_suite.py), with the same check (`rig.check_recording_replay`).

What is asserted is what the daemon guarantees, with tolerances a loaded, emulated machine meets: every
output message at its DBC cycle time, no frame dropped by its receive queue, the state transitions. Its
timing figures (overruns, the simulator's lag) are recorded (vcan-measurements.json), not asserted: they
are measured by `torquecomp bench hil`.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.vm import harness, rig

CHANNEL, USABLE, REASON, REQUIRED = rig.channel_status()
if not USABLE and not REQUIRED:
    pytest.skip(rig.skip_reason(CHANNEL, REASON), allow_module_level=True)

C_TRUE = 0.77
SIM_S = 60.0
#: The daemon runs on this long after the simulator stopped.
AFTER_S = 2.0


@pytest.fixture(autouse=True)
def _require_channel() -> None:
    if not USABLE:
        pytest.fail(f"TORQUECOMP_VCAN={CHANNEL} is set but unusable: {REASON}")


@dataclass
class PaperRun:
    dir: Path
    config: Path
    daemon_log: str
    daemon_rc: int
    daemon_alive_after_sim: bool
    sim_rc: int
    sim_text: str
    t_sim_end: float  # time.time() when vcan-sim had exited
    frames: list[rig.Frame]
    filters_mid_run: list[dict[str, Any]]
    sample: rig.Sample
    statuses: list[dict[str, str]]
    ready_count: int
    watchdog_count: int
    wall: dict[str, float]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> PaperRun:
    if not USABLE:
        pytest.fail(f"TORQUECOMP_VCAN={CHANNEL} is set but unusable: {REASON}")
    d = rig.work_dir("paper", tmp_path_factory.mktemp("vcan"))
    config = rig.write_config(d, CHANNEL, d / "state.bin")
    t0 = time.monotonic()
    with rig.Rig(d, CHANNEL, keep_as="paper") as r:
        notify = r.notify_listener()
        dump = r.candump(d / "candump.log")
        daemon = r.daemon(config, notify=notify, watchdog_s=5.0)
        t_ready = time.monotonic()
        sim = r.sim(["--scenario", "paper", "--c-true", C_TRUE, "--duration", SIM_S])
        # mid-run, while the simulator plays: the kernel's filter list, and a bus opened as the daemon's
        rig.first_input_time(d / "candump.log", 240)
        time.sleep(15.0)
        assert sim.alive(), f"vcan-sim ended early:\n{sim.text()}"
        filters = rig.rx_filters()
        sample = rig.sample_with_daemon_filters(config, 2.0)
        sim_rc = sim.wait(SIM_S * 10)  # host seconds: about 3 per guest second while all three run
        t_sim_end = time.time()
        time.sleep(AFTER_S)
        alive = daemon.alive()
        daemon_rc = daemon.stop(signal.SIGTERM, 60)
        dump.stop(signal.SIGTERM, 30)
        t_end = time.monotonic()
        statuses = notify.statuses()
        ready = notify.count("READY=1")
        watchdog = notify.count("WATCHDOG=1")
        daemon_log = daemon.text()
        sim_text = sim.text()
    wall = {"daemon_start_s": t_ready - t0, "run_s": t_end - t_ready}
    stopped = rig.stopped_line(daemon_log)
    rig.record("paper_run", {**wall, **rig.sim_report(sim_text), "overruns": int(stopped["overruns"])})
    return PaperRun(
        dir=d,
        config=config,
        daemon_log=daemon_log,
        daemon_rc=daemon_rc,
        daemon_alive_after_sim=alive,
        sim_rc=sim_rc,
        sim_text=sim_text,
        t_sim_end=t_sim_end,
        frames=rig.read_candump(d / "candump.log"),
        filters_mid_run=filters,
        sample=sample,
        statuses=statuses,
        ready_count=ready,
        watchdog_count=watchdog,
        wall=wall,
    )


def _daemon_c_hat(run: PaperRun) -> float:
    return float(rig.stopped_line(run.daemon_log)["C^"])


def test_simulator_played_the_whole_scenario(run: PaperRun) -> None:
    assert run.sim_rc == 0, run.sim_text
    rep = rig.sim_report(run.sim_text)
    assert rep["simulated_s"] == pytest.approx(SIM_S)
    assert rep["sent"] == 6 * 100 * SIM_S  # six ECU frames every 10 ms
    # the daemon's output frames reached it through the kernel: 110 per second
    assert rep["received"] >= rig.PRESENT_SHARE * 110 * SIM_S, rep


def test_daemon_converges_to_the_true_c(run: PaperRun) -> None:
    assert run.daemon_rc == 0, run.daemon_log[-3000:]
    c_daemon = _daemon_c_hat(run)
    rig.record("paper_convergence", {"c_daemon": c_daemon, "c_true": C_TRUE})
    assert abs(c_daemon - C_TRUE) <= 0.01, c_daemon
    adapt_periods = rig.Outputs(run.frames).tqc2[-1][1]["AdaptPeriods"]
    assert adapt_periods == 3, adapt_periods  # the three engagements


if not harness.in_vm():  # in the guest: tests/test_vm_vcan_suite.py replays the recording on the host

    def test_candump_recording_replays_to_the_daemons_final_c_hat(run: PaperRun) -> None:
        rig.record("paper_candump_replay", rig.check_recording_replay(run.dir, C_TRUE))


def test_output_frames_keep_their_dbc_cycle_times(run: PaperRun) -> None:
    out = rig.Outputs(run.frames)
    for can_id, frames in ((rig.TQC_1, out.tqc1), (rig.TQC_2, out.tqc2)):
        cycle = out.cycle_s[can_id]
        times = [t for t, _ in frames]
        span = times[-1] - times[0]
        assert span > SIM_S, f"{can_id:#x}: recorded over {span:.1f} s only"
        assert rig.median_period(times) == pytest.approx(cycle, rel=rig.PERIOD_REL), can_id
        # present in (nearly) every period of the grid, and never more often than it
        periods = round(span / cycle)
        assert rig.PRESENT_SHARE * periods <= len(times) - 1 <= periods, (can_id, len(times), span)


def test_daemon_holds_c_hat_in_fault_after_the_simulator_stopped(run: PaperRun) -> None:
    assert run.daemon_alive_after_sim, "the daemon exited when its inputs stopped"
    last_input = max(f.t for f in run.frames if f.can_id in rig.MAPPED_INPUT_IDS)
    assert last_input <= run.t_sim_end
    out = rig.Outputs(run.frames)
    # 10 cycle times without a frame is a timeout (dbc/torquecomp.toml timeout_multiple): FAULT from then on
    after = [(t, s) for t, s in out.tqc1 if t > last_input + 0.2]
    assert len(after) >= 0.9 * 100 * (AFTER_S - 0.5), f"only {len(after)} TQC_1 after the inputs stopped"
    assert {s["EstState"] for _, s in after} == {5}  # FAULT, and the daemon still sends
    held = {s["CHat"] for _, s in after}
    assert len(held) == 1, f"C^ moved in FAULT: {sorted(held)}"
    before = [s["CHat"] for t, s in out.tqc1 if t <= last_input]
    assert abs(held.pop() - before[-1]) <= 0.0001
    stopped = rig.stopped_line(run.daemon_log)
    assert (stopped["state"], stopped["reason"]) == ("FAULT", "INPUT_STALE"), stopped


def test_kernel_filters_deliver_only_the_mapped_ids(run: PaperRun) -> None:
    # the daemon's own socket, as the kernel holds it: one filter per mapped input, standard frames only
    sockets: dict[str, set[tuple[int, int]]] = {}
    for row in run.filters_mid_run:
        if row["device"] == CHANNEL:
            sockets.setdefault(row["socket"], set()).add((row["can_id"], row["can_mask"]))
    expected = {(i, rig.CAN_SFF_MASK | rig.CAN_EFF_FLAG) for i in rig.MAPPED_INPUT_IDS}
    assert expected in sockets.values(), sockets
    assert all(row["matches"] > 0 for row in run.filters_mid_run if row["can_id"] in rig.MAPPED_INPUT_IDS)

    # python-can's socketcan bus opened as the daemon opens it: filters in the kernel, mapped IDs only,
    # while the daemon's TQC_1/TQC_2 were on the bus too
    run.sample.check_only_mapped(run.frames)
    on_bus = {f.can_id for f in run.frames if run.sample.t_open <= f.t <= run.sample.t_close}
    assert {rig.TQC_1, rig.TQC_2} <= on_bus


def test_daemon_speaks_the_notify_protocol_with_counters(run: PaperRun) -> None:
    assert run.ready_count == 1
    # WATCHDOG_USEC=5 s: a ping every 2.5 s
    run_s = SIM_S + AFTER_S
    assert run.watchdog_count >= run_s / 2.5 - 2, run.watchdog_count
    assert len(run.statuses) >= run_s - 5  # once a second
    assert all({"C^", "state", "rx_dropped", "overruns"} <= s.keys() for s in run.statuses)
    assert all(s["overruns"].isdigit() for s in run.statuses), run.statuses[-1]
    states = {s["state"] for s in run.statuses}
    assert "FAULT" in states and states & {"ADAPTING", "CONVERGED"}, states
    # no frame dropped by the daemon's own receive queue
    assert all(s["rx_dropped"] == "0" for s in run.statuses), run.statuses[-1]
    assert rig.stopped_line(run.daemon_log)["rx_dropped"] == "0"
