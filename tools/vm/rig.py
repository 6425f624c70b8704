"""The bench on a real CAN interface for tests/test_vcan_*.py: daemon, vcan-sim and candump as processes.

These tests need a kernel with SocketCAN and a vcan interface: inside the vcan-vm guest (``tools/vm``,
which sets ``TORQUECOMP_VCAN=vcan0``) or on a host whose own kernel has one. `channel_status()` says which;
a module skips with its reason when there is none and ``TORQUECOMP_VCAN`` is unset, and fails when it is
set but the interface is unusable (the environment promised a bus).

The scenarios are timed on the clock of the machine the tests run on. Inside the guest that clock is
virtual (``vcan-vm.sh --icount``: instructions advance it, idle time is skipped), so the daemon's 10 ms
schedule and the simulator's real-time play run in the guest's own time, as on a slow gateway. The
processes' live files (configuration, state, logs, candump) are on the guest's own tmpfs, copied to the
export only once they stopped: a process writing to the export waits for the host, and the guest's clock
races on meanwhile. Time limits (how long to wait for a start, a stop, a command) are measured on the
host's clock (`tools.vm.limits`). What the tests assert is what the product guarantees (messages at their
cycle times, no frame dropped by its queue, the state transitions), never a timing figure of the loop
(overruns, lag, jitter): those are measured by ``torquecomp bench hil`` and only recorded here.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.vm import harness, limits

REPO = Path(__file__).resolve().parents[2]
#: The shipped configuration the test copies are made from, and the project's DBC.
SHIPPED_CONFIG = REPO / "dbc" / "torquecomp.toml"
DBC = REPO / "dbc" / "torquecomp_p2.dbc"
#: The venv's console scripts sit beside its interpreter (call them by path: no shims on PATH).
BIN = Path(sys.executable).parent

#: Input IDs of the bus contract (dbc/torquecomp.toml, [contract.inputs]) and the daemon's outputs.
MAPPED_INPUT_IDS = (0x100, 0x101, 0x110, 0x120, 0x130, 0x140)
TQC_1, TQC_2 = 0x300, 0x301
CAN_EFF_FLAG = 0x8000_0000
CAN_SFF_MASK = 0x7FF

#: What the tests assert of the daemon's outputs: the share of an output message's periods in a run
#: that must carry it. The loop skips the periods it missed (an overrun) and keeps its grid; on an
#: emulated machine whose host is loaded, a daemon waiting for the host (a first read of a file over
#: 9p) may miss a few periods (the paper run: 0 to 2 of 6200 with two busy loops on the host's 2 cores).
#: 95 % is far from that, and far above what a missing message, a wrong cycle time or a stalled loop
#: gives.
PRESENT_SHARE = 0.95
#: The median period of an output message may differ from its DBC cycle time by this share: on an
#: absolute grid the median gap is the period whatever the lateness of single steps, so 10 % fails a
#: wrong cycle time and nothing else.
PERIOD_REL = 0.10


# ---------------------------------------------------------------- where


def channel_status() -> tuple[str, bool, str, bool]:
    """(channel, usable, one-line reason, required): required when $TORQUECOMP_VCAN names the channel."""
    channel = os.environ.get(harness.ENV_VCAN) or "vcan0"
    ok, reason = harness.host_vcan(channel)
    return channel, ok, reason, harness.ENV_VCAN in os.environ


def skip_reason(channel: str, reason: str) -> str:
    return (
        f"no usable {channel}: {reason}; these tests run inside the vcan-vm guest "
        f"(tests/test_vm_vcan_suite.py) or with {harness.ENV_VCAN}={channel} on a host that has it"
    )


def work_dir(name: str, parent: Path) -> Path:
    """A fresh directory `parent`/`name` for a scenario's live files, on the machine's own disk.

    Never on the guest's 9p export: a process writing there (the daemon's log, its state, candump) waits
    for the host, and meanwhile the guest's clock jumps over the periods of everyone else; the daemon
    misses its own. `Rig(keep_as=...)` copies the files to the export once the processes stopped.
    """
    d = parent / name
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    return d


def keep_artifacts(directory: Path, name: str) -> Path | None:
    """Copy a scenario's files to $TORQUECOMP_VM_OUT/artifacts/`name` (for the host); None outside a guest."""
    out = os.environ.get(harness.ENV_VM_OUT)
    if not out:
        return None
    dest = Path(out) / "artifacts" / name
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(directory, dest, ignore=shutil.ignore_patterns("*.sock"))
    return dest


def record(key: str, value: object) -> None:
    """Keep a measurement for the report (vcan-measurements.json beside the artifacts)."""
    out = os.environ.get(harness.ENV_VM_OUT)
    path = (
        Path(out) / "vcan-measurements.json"
        if out
        else Path(tempfile.gettempdir()) / "vcan-measurements.json"
    )
    data: dict[str, object] = {}
    with contextlib.suppress(OSError, ValueError):
        data = json.loads(path.read_text())
    data[key] = value
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.1) -> float:
    """Poll `pred` until true; returns when (monotonic). AssertionError naming `what` after `timeout_s`
    (a limit on the host's clock in a guest, `tools.vm.limits`)."""
    return limits.wait_for(pred, timeout_s, what, poll_s)


def write_config(directory: Path, channel: str, state_path: Path) -> Path:
    """The shipped configuration on `channel`, the DBC named absolutely, the state in `state_path`."""
    text = SHIPPED_CONFIG.read_text(encoding="utf-8")
    text, n_channel = re.subn(r'(?m)^channel = "[^"]*"', f'channel = "{channel}"', text)
    text, n_dbc = re.subn(r'(?m)^dbc = "[^"]*"', f'dbc = "{DBC}"', text)
    text, n_path = re.subn(r'(?m)^path = "[^"]*state\.bin"', f'path = "{state_path}"', text)
    assert (n_channel, n_dbc, n_path) == (1, 1, 1), "the shipped configuration changed: channel, dbc, path?"
    path = directory / "torquecomp.toml"
    path.write_text(text, encoding="utf-8")
    return path


# ---------------------------------------------------------------- processes


class Proc:
    """One child process with its output in a file; never outlives the `Rig` that started it."""

    def __init__(self, name: str, argv: Sequence[object], log: Path, env: dict[str, str]):
        self.name = name
        self.argv = [str(a) for a in argv]
        self.log = log
        self._out = log.open("wb")
        self.popen = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        self.pid = self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def text(self) -> str:
        if not self._out.closed:  # closed once the process was killed
            self._out.flush()
        return self.log.read_text(encoding="utf-8", errors="replace")

    def send_signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.pid, sig)

    def wait(self, timeout_s: float) -> int:
        """The exit status; AssertionError if it still runs after `timeout_s` (a `tools.vm.limits` limit)."""
        return limits.wait(self.popen, timeout_s, f"{self.name} to end")

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 60.0) -> int:
        """Send `sig` and wait; SIGKILL (and AssertionError) if it does not end within `timeout_s`."""
        self.send_signal(sig)
        try:
            return self.wait(timeout_s)
        except AssertionError:
            self.kill()
            raise

    def kill(self) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pid, signal.SIGKILL)
            self.popen.wait()
        self._out.close()


class NotifyListener:
    """A $NOTIFY_SOCKET of our own: the daemon's READY=1, STATUS=..., WATCHDOG=1 datagrams, timestamped."""

    def __init__(self) -> None:
        self._dir = tempfile.mkdtemp(prefix="tq-notify-")
        self.path = os.path.join(self._dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="notify-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode("utf-8", "replace")))

    def statuses(self, since: float = 0.0, until: float = float("inf")) -> list[dict[str, str]]:
        """The STATUS= lines sent in [since, until] (monotonic), each parsed into its key=value pairs."""
        out = []
        for t, msg in list(self.messages):
            if since <= t <= until:
                for line in msg.splitlines():
                    if line.startswith("STATUS="):
                        out.append(parse_status(line[len("STATUS=") :]))
        return out

    def count(self, text: str) -> int:
        return sum(1 for _, msg in list(self.messages) for line in msg.splitlines() if line == text)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()
        shutil.rmtree(self._dir, ignore_errors=True)


def parse_status(text: str) -> dict[str, str]:
    """``C^=0.7690 state=FAULT reason=INPUT_STALE frames fresh=0/6 ... overruns=0`` -> {key: value}."""
    return dict(re.findall(r"(\S+?)=(\S+)", text))


class Rig:
    """Starts the processes of a scenario; on exit stops every one still running (SIGTERM, then SIGKILL)
    and, with `keep_as`, copies `directory` to the guest's export (`keep_artifacts`)."""

    def __init__(self, directory: Path, channel: str, keep_as: str | None = None) -> None:
        self.dir = directory
        self.channel = channel
        self.keep_as = keep_as
        self.procs: list[Proc] = []
        self.listeners: list[NotifyListener] = []
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        for var in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM"):
            self.env.pop(var, None)

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        for p in reversed(self.procs):
            if p.alive():
                p.send_signal(signal.SIGTERM)
        with contextlib.suppress(AssertionError):
            limits.wait_for(lambda: not any(p.alive() for p in self.procs), 20.0, "the processes to end")
        for p in reversed(self.procs):
            p.kill()
        for n in self.listeners:
            n.close()
        if self.keep_as is not None:
            keep_artifacts(self.dir, self.keep_as)

    def start(self, name: str, argv: Sequence[object], env: dict[str, str] | None = None) -> Proc:
        p = Proc(name, argv, self.dir / f"{name}.out", {**self.env, **(env or {})})
        self.procs.append(p)
        return p

    def notify_listener(self) -> NotifyListener:
        n = NotifyListener()
        self.listeners.append(n)
        return n

    def daemon(
        self,
        config: Path,
        notify: NotifyListener | None = None,
        watchdog_s: float = 0.0,
        name: str = "daemon",
    ) -> Proc:
        """`torquecomp run` on the channel; returns once it logged "running:" (its imports take a while)."""
        env = {}
        if notify is not None:
            env["NOTIFY_SOCKET"] = notify.path
            if watchdog_s:
                env["WATCHDOG_USEC"] = str(round(watchdog_s * 1e6))
        argv = [BIN / "torquecomp", "run", "--config", config, "--interface", "socketcan"]
        p = self.start(name, [*argv, "--channel", self.channel], env)
        wait_for(lambda: "running:" in p.text() or not p.alive(), 240, "the daemon to log 'running:'")
        assert p.alive(), f"the daemon exited with status {p.returncode}:\n{p.text()}"
        return p

    def sim(self, args: Sequence[object], name: str = "sim", nice: int = 0) -> Proc:
        """vcan-sim live on the channel (it runs as soon as its imports are done)."""
        argv: list[object] = [BIN / "vcan-sim", "--interface", "socketcan"]
        argv += ["--channel", self.channel, *args]
        if nice:
            argv = ["nice", "-n", str(nice), *argv]
        return self.start(name, argv)

    def candump(self, log: Path, ids: Iterable[int] = (), name: str = "candump") -> Proc:
        """candump -L on the channel into `log`; with `ids`, kernel filters for those standard IDs only."""
        spec = self.channel + "".join(f",{i:03X}:{CAN_SFF_MASK | CAN_EFF_FLAG:X}" for i in ids)
        exe = shutil.which("candump")
        assert exe, "candump missing (Debian package can-utils; tools/vm/vcan-vm.sh setup installs it)"
        return self.start(name, ["sh", "-c", f'exec {exe} -L {spec} > "$0"', log])


def first_input_time(path: Path, timeout_s: float) -> float:
    """time.time() of the first ECU frame in a candump file (waits for it; candump's output is buffered)."""
    found: list[float] = []

    def seen() -> bool:
        for f in read_candump(path) if path.exists() else ():
            if f.can_id in MAPPED_INPUT_IDS:
                found.append(f.t)
                return True
        return False

    wait_for(seen, timeout_s, f"ECU frames in {path.name}", poll_s=0.25)
    return found[0]


def ip_link(channel: str, state: str) -> None:
    p = limits.run(["ip", "link", "set", channel, state], 30)
    assert p.returncode == 0, f"ip link set {channel} {state}: status {p.returncode}\n{p.stderr}"


# ---------------------------------------------------------------- what the bus carried


@dataclass(frozen=True, slots=True)
class Frame:
    t: float  # s since 1970 (candump: the kernel's receive time)
    can_id: int
    data: bytes


def read_candump(path: Path) -> list[Frame]:
    """The frames of a candump -L file (a last line cut short by a kill is dropped)."""
    from vcan_sim.candump import parse_line

    frames = []
    for line in path.read_text(encoding="ascii", errors="replace").splitlines():
        try:
            t_us, _channel, can_id, data = parse_line(line)
        except ValueError:
            continue
        frames.append(Frame(t_us * 1e-6, can_id, data))
    return frames


class Outputs:
    """The daemon's TQC_1/TQC_2 frames decoded with cantools (numbers, no choice names)."""

    def __init__(self, frames: Iterable[Frame]) -> None:
        from vcan_sim.frames import load_database

        db = load_database(DBC)
        self.cycle_s = {m.frame_id: m.cycle_time / 1000.0 for m in db.messages if m.cycle_time}
        self.tqc1: list[tuple[float, dict[str, Any]]] = []
        self.tqc2: list[tuple[float, dict[str, Any]]] = []
        for f in frames:
            if f.can_id == TQC_1:
                self.tqc1.append((f.t, db.decode_message(f.can_id, f.data, decode_choices=False)))
            elif f.can_id == TQC_2:
                self.tqc2.append((f.t, db.decode_message(f.can_id, f.data, decode_choices=False)))


def median_period(times: Sequence[float]) -> float:
    diffs = sorted(b - a for a, b in itertools.pairwise(times))
    assert diffs, "fewer than two frames"
    n = len(diffs)
    return diffs[n // 2] if n % 2 else 0.5 * (diffs[n // 2 - 1] + diffs[n // 2])


def stopped_line(daemon_log: str) -> dict[str, str]:
    """The daemon's last "stopped: C^=... rx_dropped=... overruns=..." line, parsed."""
    lines = [ln for ln in daemon_log.splitlines() if " stopped: " in ln]
    assert lines, f"no 'stopped:' line in the daemon's log:\n{daemon_log[-3000:]}"
    return parse_status(lines[-1].split(" stopped: ", 1)[1])


def rx_filters() -> list[dict[str, Any]]:
    """The kernel's CAN receive filter list (/proc/net/can/rcvlist_fil): one dict per socket filter."""
    rows = []
    for line in Path("/proc/net/can/rcvlist_fil").read_text().splitlines():
        parts = line.split()
        if len(parts) == 7 and parts[0] != "device":
            with contextlib.suppress(ValueError):
                rows.append(
                    {
                        "device": parts[0],
                        "can_id": int(parts[1], 16),
                        "can_mask": int(parts[2], 16),
                        "socket": parts[4],
                        "matches": int(parts[5]),
                    }
                )
    return rows


def can_stats() -> dict[str, int]:
    """/proc/net/can/stats as {"TXF": n, "CTXR": frames/s, ...} (the abbreviations in parentheses)."""
    out = {}
    for line in Path("/proc/net/can/stats").read_text().splitlines():
        m = re.match(r"\s*(\d+) .*\((\w+)\)\s*$", line)
        if m:
            out[m.group(2)] = int(m.group(1))
    return out


def link_packets(channel: str) -> int:
    """Frames the interface carried (vcan: each sent frame counts once in tx_packets)."""
    return int(Path(f"/sys/class/net/{channel}/statistics/tx_packets").read_text())


def sample_with_daemon_filters(config_path: Path, duration_s: float) -> Sample:
    """Receive for `duration_s` on a bus opened exactly as the daemon opens its own (`open_bus`)."""
    from firmware_py.buslink import open_bus
    from firmware_py.config import load_config
    from firmware_py.loop import NullSink
    from firmware_py.wiring import build_compensator

    config = load_config(config_path)
    keys = build_compensator(config, NullSink()).codec.mapped_keys()
    ids = []
    bus = open_bus(config, keys)
    try:
        kernel = harness.can_raw_filters(bus.socket)
        # python-can binds the socket before it sets the filters: what a flood queued in between
        # went through no filter, so it is read away before the sample starts
        while bus.recv(timeout=0) is not None:
            pass
        t_open = time.time()
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(timeout=left)
            if msg is not None:
                ids.append(msg.arbitration_id | (CAN_EFF_FLAG if msg.is_extended_id else 0))
        t_close = time.time()
    finally:
        bus.shutdown()
    return Sample(ids, kernel, t_open, t_close)


@dataclass(frozen=True, slots=True)
class Sample:
    """What a bus with the daemon's filters received: IDs (extended ones with CAN_EFF_FLAG), its kernel
    CAN_RAW_FILTER list, and the window it listened in (time.time())."""

    ids: list[int]
    kernel_filters: list[tuple[int, int]]
    t_open: float
    t_close: float

    def check_only_mapped(self, frames: Sequence[Frame]) -> None:
        """Only the mapped input IDs, all of them, every one that was on the bus meanwhile."""
        expected = {(i, CAN_SFF_MASK | CAN_EFF_FLAG) for i in MAPPED_INPUT_IDS}
        assert sorted(self.kernel_filters) == sorted(expected), self.kernel_filters
        assert set(self.ids) == set(MAPPED_INPUT_IDS), sorted(set(self.ids))
        window = [f for f in frames if self.t_open <= f.t <= self.t_close]
        inputs = sum(1 for f in window if f.can_id in MAPPED_INPUT_IDS)
        # one cycle of six frames of slack at either end of the window
        assert abs(len(self.ids) - inputs) <= 12, (len(self.ids), inputs)
        return None


def sim_report(text: str) -> dict[str, float]:
    """vcan-sim's closing line: ``live 60.0 s, 36000 frames sent, 6600 received, max lag 2.06 ms``."""
    m = re.search(r"live ([\d.]+) s, (\d+) frames sent, (\d+) received, max lag ([\d.]+) ms", text)
    assert m, f"no closing line from vcan-sim:\n{text[-2000:]}"
    return {
        "simulated_s": float(m.group(1)),
        "sent": int(m.group(2)),
        "received": int(m.group(3)),
        "max_lag_ms": float(m.group(4)),
    }


def replay(config_path: Path, log: Path) -> dict[str, Any]:
    """`torquecomp replay LOG --json` (the command line, as on any host), its summary."""
    p = subprocess.run(
        [str(BIN / "torquecomp"), "replay", str(log), "--config", str(config_path), "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, f"torquecomp replay {log}: status {p.returncode}\n{p.stderr}"
    summary: dict[str, Any] = json.loads(p.stdout)
    return summary


#: Rejections that mean a frame was damaged (not: an ID outside the contract, an input timed out).
INTEGRITY_REJECTIONS = ("length", "checksum", "counter", "nan", "range")


def check_recording_replay(directory: Path, c_true: float) -> dict[str, float]:
    """The paper run's candump recording replayed: the daemon's own final Ĉ within 0.001, and as close to
    the true C as the replay. `directory` holds torquecomp.toml, candump.log and daemon.out of the run."""
    c_daemon = float(stopped_line((directory / "daemon.out").read_text())["C^"])
    out = Outputs(read_candump(directory / "candump.log"))
    assert out.tqc1, "candump recorded no TQC_1"
    c_last_frame = out.tqc1[-1][1]["CHat"]
    assert abs(c_last_frame - c_daemon) <= 0.00011, (c_last_frame, c_daemon)  # resolution 0.0001
    summary = replay(directory / "torquecomp.toml", directory / "candump.log")
    c_replay = float(summary["c_hat_final"])
    assert not any(summary["rejected"][k] for k in INTEGRITY_REJECTIONS), summary["rejected"]
    assert summary["adapt_periods"] == 3, summary  # the three engagements
    assert abs(c_replay - c_daemon) <= 0.001, (c_replay, c_daemon)
    assert abs(c_daemon - c_true) <= abs(c_replay - c_true) + 0.001, (c_daemon, c_replay, c_true)
    return {"c_daemon": c_daemon, "c_replay": c_replay, "c_last_tqc1": c_last_frame}
