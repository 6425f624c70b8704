"""`torquecomp bench hil`: the simulator and the daemon as they run for real, over a bus in real time.

- virtual bus: one process, two threads (the simulator's `LiveRunner` and the `Daemon`), each
  with its own python-can `virtual` bus on one channel;
- socketcan: two processes, `vcan-sim` on the interface and the daemon in this process.

Measured, with the daemon's monotonic clock:
- latency: for each period in which ECU frames arrived, from the receipt of the last of them
  (its receive time as the loop uses it: the interface's own stamp, on the virtual bus the
  send; `firmware_py.config.BusConfig.frame_timestamps`) to the end of the step that sent the Ĉ frame (TQC_1);
- jitter: how late each step woke up against its absolute 10 ms grid;
- overruns: periods the loop missed; dropped mapped frames: ECU frames the simulator sent on
  mapped identifiers minus the frames that reached the codec;
- the machine's own stalls (`torquecomp_tools.bench.stalls`, a real-time probe process per CPU) and how many
  of the late steps (woken more than `LATE_STEP_S` after their deadline) and overruns fell into
  one, against how many would by chance.
"""

from __future__ import annotations

import csv
import json
import statistics
import subprocess
import sys
import threading
import time
from array import array
from collections import Counter
from pathlib import Path
from typing import Any

import can

from firmware_py.codec import REJECTION_REASONS
from firmware_py.config import Config, replace_bus
from firmware_py.daemon import Daemon
from firmware_py.errors import TorquecompError
from firmware_py.replay import TRAJECTORY_COLUMNS, RecordingLoop
from firmware_py.states import EstState
from firmware_py.wiring import Compensator
from vcan_sim.frames import build_packers, load_database
from vcan_sim.live import LiveRunner
from vcan_sim.profiles import CProfile
from vcan_sim.scenarios import ScenarioConfig, build_simulation, default_duration_s
from vcan_sim.stream import EcuBehaviour

from . import stalls
from .machine import CpuSteal, machine_info, save_result, share_text

FLOOD_FULL_BUS = 0.98  # `flood:LOAD` as a fraction of 1 Mbit/s; 0.98 is about 7,800 frames/s in all
#: A step that wakes this much after its deadline is late (the jitter target), s.
LATE_STEP_S = 0.001
#: How long the bench waits for the daemon to start, and for the frames in flight after the run, s.
START_TIMEOUT_S = 60.0
DRAIN_TIMEOUT_S = 10.0


class CountingBus:
    """A bus wrapper that counts the frames sent per identifier (the simulator's side)."""

    def __init__(self, bus: Any) -> None:
        self.bus = bus
        self.sent: Counter[int] = Counter()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self.sent[msg.arbitration_id] += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg: can.Message | None = self.bus.recv(timeout)
        return msg

    def shutdown(self) -> None:
        self.bus.shutdown()


class Probe:
    """The daemon's step hook: latency, late steps and overruns (monotonic s); prints Ĉ once a second."""

    def __init__(self, daemon_ref: list[Daemon], c_true: float, verbose: bool) -> None:
        self.daemon_ref = daemon_ref
        self.c_true = c_true
        self.verbose = verbose
        self.latency_s = array("d")
        #: (deadline, wake-up) of each step that woke more than LATE_STEP_S late
        self.late_steps: list[tuple[float, float]] = []
        #: (previous deadline, wake-up, periods missed) of each step that came after missed periods
        self.overruns: list[tuple[float, float, int]] = []
        self._last_seen = -1.0
        self._next_print = 0.0
        self._prev_t_s = -1.0
        self.t_start = -1.0

    def __call__(self, comp: Compensator, t_s: float) -> None:
        daemon = self.daemon_ref[0]
        now = time.monotonic()
        if self.t_start < 0:
            self.t_start = t_s
        timing = daemon.timing
        woke = t_s + timing.samples[(timing.index - 1) % len(timing.samples)]
        if woke - t_s > LATE_STEP_S:
            self.late_steps.append((t_s, woke))
        period = daemon.config.loop.period_s
        if self._prev_t_s >= 0 and t_s - self._prev_t_s > 1.5 * period:
            self.overruns.append((self._prev_t_s, woke, round((t_s - self._prev_t_s) / period) - 1))
        self._prev_t_s = t_s
        if daemon.last_rx_s > self._last_seen:
            self.latency_s.append(now - daemon.last_rx_s)
            self._last_seen = daemon.last_rx_s
        if self.verbose and now >= self._next_print:
            self._next_print = now + 1.0
            est = comp.estimator
            print(
                f"t = {t_s - self.t_start:5.1f} s   C^ = {est.c_hat:.4f}   true C = {self.c_true:.4f}   "
                f"|C^ - C| = {abs(est.c_hat - self.c_true):.4f}   {EstState(est.state).name:<9} "
                f"{est.reason.name}",
                flush=True,
            )


def _frames_reached(codec: Any) -> int:
    """Frames that reached the codec (accepted or rejected for a reason), over all its messages."""
    return sum(
        row["accepted"] + sum(row[r] for r in REJECTION_REASONS) for row in codec.per_message().values()
    )


def _pct(values: Any, q: float) -> float:
    ordered = sorted(values)
    return ordered[int(q * (len(ordered) - 1))] if ordered else float("nan")


def run_hil(
    config: Config,
    interface: str,
    channel: str,
    scenario: str,
    c_true: float,
    c0: float,
    seed: int,
    duration_s: float | None,
    flood: float,
    out_dir: Path | None,
    verbose: bool,
    stall_probe: bool = True,
) -> dict[str, Any]:
    """Run the bench; the result's keys are those of the module docstring."""
    from firmware_py.wiring import with_estimator_overrides

    duration = duration_s if duration_s is not None else default_duration_s(scenario)
    config = with_estimator_overrides(replace_bus(config, interface=interface, channel=channel), c0=c0)
    daemon_ref: list[Daemon] = []
    probe = Probe(daemon_ref, c_true, verbose)
    daemon = Daemon(config, persist=False, on_step=probe, loop_class=RecordingLoop)
    assert isinstance(daemon.comp.loop, RecordingLoop)
    daemon.comp.loop.attach_recorder()
    daemon_ref.append(daemon)
    faults = [f"flood:{flood}"] if flood > 0 else []
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    sim_stats: dict[str, Any] = {}
    sent: Counter[int] = Counter()
    probe_machine = stalls.StallProbe() if stall_probe else None
    if probe_machine is not None:
        probe_machine.start()
        if not probe_machine.wait_ready():
            print("bench hil: a stall probe did not start; its CPU is not probed", file=sys.stderr)
    daemon_thread = threading.Thread(target=daemon.run, name="daemon", daemon=True)
    daemon_thread.start()
    if not daemon.running.wait(START_TIMEOUT_S):  # up and listening before the first ECU frame
        raise TorquecompError(f"bench hil: the daemon did not start within {START_TIMEOUT_S:.0f} s")
    steal = CpuSteal()
    start = time.monotonic()
    if interface == "virtual":
        from vcan_sim.faults import parse_faults
        from vcan_sim.frames import ECU_SIGNALS

        sim = build_simulation(ScenarioConfig(scenario, duration, CProfile(c_true, c_true, duration)))
        bus = CountingBus(can.Bus(interface="virtual", channel=channel, receive_own_messages=False))
        stop = threading.Event()
        truth = (out_dir / "truth.csv").open("w", encoding="ascii") if out_dir else None
        try:
            runner = LiveRunner(
                bus,
                sim,
                build_packers(load_database()),
                EcuBehaviour(seed=seed, faults=tuple(parse_faults(faults, tuple(ECU_SIGNALS)))),
                duration,
                stop,
                truth=truth,
            )
            stats = runner.run()
        finally:
            bus.shutdown()
            if truth is not None:
                truth.close()
        sent = bus.sent
        sim_stats = {
            "max_lag_ms": 1000 * stats.max_lag_s,
            "late_frames": stats.late_frames,
            "send_errors": stats.send_errors,
        }
    else:
        log = out_dir / "sim.log" if out_dir else Path("/tmp") / f"torquecomp-hil-{channel}.log"
        cmd = [
            sys.executable,
            "-m",
            "vcan_sim.cli",
            "--interface",
            "socketcan",
            "--channel",
            channel,
            "--scenario",
            scenario,
            "--c-true",
            str(c_true),
            "--seed",
            str(seed),
            "--duration",
            str(duration),
            "--log",
            str(log),
        ] + [a for f in faults for a in ("--fault", f)]
        if out_dir:
            cmd += ["--truth", str(out_dir / "truth.csv")]
        subprocess.run(cmd, check=True)
        mapped = {rx.arbitration_id for rx in daemon.comp.codec.rx.values()}
        with log.open(encoding="ascii") as f:
            for line in f:
                ident = line.split()[2].split("#")[0]
                if int(ident, 16) in mapped:
                    sent[int(ident, 16)] += 1
    elapsed = time.monotonic() - start
    # let the daemon drain what is still on its way (reader thread, queue, one step): on a busy
    # machine that takes longer than a period; a frame really lost never arrives
    codec = daemon.comp.codec
    mapped_ids = {rx.arbitration_id for rx in codec.rx.values()}
    drain_end = time.monotonic() + DRAIN_TIMEOUT_S
    while time.monotonic() < drain_end and _frames_reached(codec) < sum(
        n for ident, n in sent.items() if ident in mapped_ids
    ):
        time.sleep(0.01)
    time.sleep(2 * daemon.config.loop.period_s)  # the step after the last frame
    daemon.stop_event.set()
    daemon_thread.join(timeout=5.0)
    machine_stalls = None
    if probe_machine is not None:
        reports = probe_machine.stop()
        if reports:  # over the daemon's whole run, so that its overruns are all in
            first_step = probe.t_start if probe.t_start >= 0 else start
            machine_stalls = stalls.summary(
                reports, first_step, time.monotonic(), probe.late_steps, probe.overruns
            )
    comp = daemon.comp
    codec = comp.codec
    mapped_sent = sum(
        n for ident, n in sent.items() if any(rx.arbitration_id == ident for rx in codec.rx.values())
    )
    reached = _frames_reached(codec)
    timing = daemon.timing
    samples = timing.samples[: min(timing.count, len(timing.samples))]
    latencies = probe.latency_s
    result = {
        "bench": "hil",
        "interface": interface,
        "channel": channel,
        "scenario": scenario,
        "seed": seed,
        "duration_s": duration,
        "elapsed_s": elapsed,
        "flood_load": flood,
        "flood_frames": sum(
            n for ident, n in sent.items() if ident not in {rx.arbitration_id for rx in codec.rx.values()}
        ),
        "c_true": c_true,
        "c0": c0,
        "c_hat_final": comp.estimator.c_hat,
        "abs_error": abs(comp.estimator.c_hat - c_true),
        "state_final": EstState(comp.estimator.state).name,
        "latency_ms_p50": 1000 * statistics.median(latencies) if latencies else None,
        "latency_ms_p99": 1000 * _pct(latencies, 0.99) if latencies else None,
        "jitter_ms_p50": 1000 * statistics.median(samples),
        "jitter_ms_p99": 1000 * _pct(samples, 0.99),
        "steps": comp.loop.steps,
        "overruns": comp.loop.overruns,
        "mapped_frames_sent": mapped_sent,
        "mapped_frames_received": reached,
        "dropped_mapped_frames": mapped_sent - reached,
        "rx_queue_dropped": daemon.link.rx_dropped,
        "rx_stamp_fallbacks": daemon.link.stamp_fallbacks,
        "rejected": codec.rejection_counts(),
        "simulator": sim_stats,
        "targets": {"jitter_ms_p99_max": 1.0, "overruns": 0, "dropped_mapped_frames": 0},
        "machine": machine_info(),
        "cpu_steal_share": steal.share(),
        "machine_stalls": machine_stalls,
    }
    if out_dir is not None:
        _write_trajectory(out_dir / "trajectory.csv", comp, probe.t_start)
        (out_dir / "bench.json").write_text(
            json.dumps(result, indent=1, allow_nan=False) + "\n", encoding="utf-8"
        )
    return result


def _write_trajectory(path: Path, comp: Compensator, t0: float) -> None:
    """The recorded trajectory, with time from the start of the run (as the truth's)."""
    loop = comp.loop
    assert isinstance(loop, RecordingLoop)
    columns = [loop.columns[name] for name in TRAJECTORY_COLUMNS]
    with path.open("w", encoding="ascii", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(TRAJECTORY_COLUMNS)
        for row in zip(*columns, strict=True):
            writer.writerow([f"{row[0] - t0:.6f}", *(f"{v:.9g}" for v in row[1:])])


def report(r: dict[str, Any]) -> str:
    flood = (
        f", flood to {r['flood_load']:.0%} of 1 Mbit/s ({r['flood_frames']:,} frames)"
        if r["flood_load"]
        else ""
    )
    return "\n".join(
        [
            f"HIL on {r['interface']}/{r['channel']}, scenario {r['scenario']}, "
            f"{r['duration_s']:.0f} s{flood}",
            "| measure | value | target |",
            "|---|---|---|",
            f"| Ĉ final (true C {r['c_true']:.2f}, Ĉ₀ {r['c0']:.2f}) | {r['c_hat_final']:.4f} "
            f"(error {r['abs_error']:.4f}) | |",
            f"| latency last ECU frame → Ĉ frame, p50 / p99 | {r['latency_ms_p50']:.2f} / "
            f"{r['latency_ms_p99']:.2f} ms | |",
            f"| step jitter, p50 / p99 | {r['jitter_ms_p50']:.3f} / {r['jitter_ms_p99']:.3f} ms "
            "| p99 < 1 ms |",
            f"| overruns | {r['overruns']} in {r['steps']} steps | 0 |",
            f"| dropped mapped frames | {r['dropped_mapped_frames']} of {r['mapped_frames_sent']:,} | 0 |",
            f"| CPU stolen by the hypervisor during the run | {share_text(r.get('cpu_steal_share'))} | |",
            *_stall_rows(r.get("machine_stalls")),
        ]
    )


def _stall_rows(m: dict[str, Any] | None) -> list[str]:
    """The table rows of the machine-stall probe (none if it did not run)."""
    if not m:
        return []
    kind = "real-time" if m["realtime"] else "normal-priority"
    return [
        f"| machine stalls ≥ {m['threshold_ms']:g} ms seen by a {kind} probe per CPU "
        f"| {m['count']} ({m['with_steal']} with stolen time), longest {m['max_ms']:.1f} ms, "
        f"{m['over_10ms']} over 10 ms ({m['over_10ms_with_steal']} with stolen time), "
        f"{m['time_share']:.1%} of the time (the probe used {m['probe_cpu_share']:.1%} of a CPU) | |",
        f"| late steps (> {1000 * LATE_STEP_S:g} ms) during a machine stall | {m['late_steps_in_stall']} of "
        f"{m['late_steps']} (by chance {m['late_steps_in_stall_by_chance']:.1f}) | |",
        f"| overruns during a machine stall | {m['overruns_in_stall']} of {m['overruns']} "
        f"(by chance {m['overruns_in_stall_by_chance']:.1f}); {m['overruns_in_stall_over_10ms']} during "
        f"one over 10 ms (by chance {m['overruns_in_stall_over_10ms_by_chance']:.2f}) | |",
    ]


def main(config: Config, args: Any) -> int:
    result = run_hil(
        config,
        args.interface,
        args.channel,
        args.scenario,
        args.c_true,
        args.c0,
        args.seed,
        args.duration,
        args.flood,
        args.out,
        verbose=not args.quiet,
        stall_probe=not args.no_stall_probe,
    )
    print(report(result))
    save_result(args.json, result)
    return 0
