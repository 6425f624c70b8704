"""torquecomp@vcan0.service under a real systemd (PID 1 of the vcan-vm guest): start on the interface,
readiness, STATUS=, reload, a watchdog restart after the daemon hangs, stop when the interface goes.

Runs only where systemd is PID 1 and the machine may be changed freely: inside the guest booted with
`vcan-vm.sh run --init systemd` (tests/test_vm_vcan_suite.py does that), whose root is an overlay whose
writes vanish at power-off; or on a host with TORQUECOMP_SYSTEMD_TEST=1 (it installs into /opt/torquecomp,
/etc/torquecomp and /etc/systemd/system, and deletes and re-creates the vcan interface). Elsewhere skipped.

The installation follows docs/deployment.md, with one difference: the venv at /opt/torquecomp/venv is made
from Debian's /usr/bin/python3 and reaches the project's packages through a .pth file naming the
development venv's site-packages (the guest has no network for `pip install`). Before the unit is enabled
the installed daemon runs once for a second, outside systemd: it reads the files the unit's start will
read, so that in the guest (whose clock races while a process waits for the host's 9p export,
`tools.vm.limits`) the unit's TimeoutStartSec= and WatchdogSec= time the daemon, not the host's disk.
The test's own waits are limits on the host's clock.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.vm import harness, limits, rig

REPO = Path(__file__).resolve().parents[1]
UNIT = "torquecomp@{}.service"


def _why_not() -> str | None:
    try:
        pid1 = Path("/proc/1/comm").read_text().strip()
    except OSError as e:
        return f"cannot read /proc/1/comm: {e}"
    if pid1 != "systemd":
        return f"PID 1 is {pid1!r}, not systemd (tests/test_vm_vcan_suite.py boots a guest with systemd)"
    if not (harness.in_vm() or os.environ.get("TORQUECOMP_SYSTEMD_TEST") == "1"):
        return (
            "installs units and re-creates the vcan interface: only in the guest or TORQUECOMP_SYSTEMD_TEST=1"
        )
    return None


_WHY = _why_not()
if _WHY:
    pytest.skip(_WHY, allow_module_level=True)

CHANNEL = os.environ.get(harness.ENV_VCAN) or "vcan0"
UNIT = UNIT.format(CHANNEL)
VENV = Path("/opt/torquecomp/venv")
CONFDIR = Path("/etc/torquecomp")
STATE = Path("/var/lib/private/torquecomp/state.bin")  # StateDirectory= with DynamicUser=yes


def sh(*args: str, check: bool = True, timeout: float = 120) -> str:
    """A command's stdout; AssertionError on a failure (`check`) or after `timeout` s (a limit)."""
    p = limits.run(args, timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(args)}: status {p.returncode}\n{p.stdout}{p.stderr}")
    return p.stdout


def show(*props: str) -> dict[str, str]:
    out = sh("systemctl", "show", UNIT, *(f"--property={p}" for p in props))
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def journal(unit: str | None = None) -> list[dict[str, str]]:
    args = ["journalctl", "--no-pager", "-o", "json", "-b"]
    if unit:
        args += ["-u", unit]
    return [json.loads(ln) for ln in sh(*args).splitlines() if ln.strip()]


def _message(entry: dict[str, str]) -> str:
    msg = entry.get("MESSAGE", "")
    return msg if isinstance(msg, str) else bytes(msg).decode("utf-8", "replace")


def install() -> None:
    """The layout of docs/deployment.md: venv, configuration and DBC, the unit template."""
    if not (VENV / "bin" / "python").exists():
        sh("/usr/bin/python3", "-m", "venv", "--without-pip", str(VENV))
    dev_site = next(Path(sys.prefix).glob("lib/python3*/site-packages"))  # the development venv's
    (next(VENV.glob("lib/python3*/site-packages")) / "torquecomp-dev.pth").write_text(
        f"import site; site.addsitedir({str(dev_site)!r})\n"
    )
    script = VENV / "bin" / "torquecomp"
    script.write_text(
        f"#!{VENV}/bin/python\nimport sys\nfrom firmware_py.cli import main\nsys.exit(main())\n"
    )
    script.chmod(0o755)
    CONFDIR.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO / "dbc" / "torquecomp.toml", CONFDIR / "torquecomp.toml")  # as make install does
    shutil.copy(REPO / "dbc" / "torquecomp_p2.dbc", CONFDIR / "torquecomp_p2.dbc")
    shutil.copy(REPO / "systemd" / "torquecomp@.service", "/etc/systemd/system/torquecomp@.service")
    if str(REPO).startswith("/tmp/") or str(dev_site).startswith("/tmp/"):
        # A checkout under /tmp (CI may clone there) is hidden by the unit's PrivateTmp=yes; the .pth
        # above needs it, so this test's install binds it in read-only. The unit itself is unchanged.
        dropin = Path("/etc/systemd/system/torquecomp@.service.d")
        dropin.mkdir(parents=True, exist_ok=True)
        (dropin / "dev-tree.conf").write_text(f"[Service]\nBindReadOnlyPaths={REPO}\n")
    sh("systemctl", "daemon-reload")


def first_run() -> str:
    """The installed daemon for a second on the interface (its own state file): its log."""
    with tempfile.TemporaryDirectory(prefix="tq-first-run-") as d:
        config = rig.write_config(Path(d), CHANNEL, Path(d) / "state.bin")
        argv = [str(VENV / "bin" / "torquecomp"), "run", "--config", str(config), "--duration", "1"]
        p = limits.run([*argv, "--interface", "socketcan", "--channel", CHANNEL], 240)
    assert p.returncode == 0, f"{' '.join(argv)}: status {p.returncode}\n{p.stdout}{p.stderr}"
    return p.stderr


def wait_show(pred: str, timeout_s: float, **want: str) -> dict[str, str]:
    got: dict[str, str] = {}

    def ok() -> bool:
        got.update(show(*want))
        return all(got.get(k) == v for k, v in want.items())

    try:
        rig.wait_for(ok, timeout_s, pred, poll_s=0.25)
    except AssertionError as e:
        raise AssertionError(f"{e}: {got}\n{sh('systemctl', 'status', UNIT, check=False)}") from None
    return got


@dataclass
class UnitRun:
    started_by_device: dict[str, str]
    status_texts: list[str]
    pid_before_reload: str
    after_reload: dict[str, str]
    t_stop: float  # monotonic µs of the SIGSTOP
    after_restart: dict[str, str]
    after_link_gone: dict[str, str]
    journal: list[dict[str, str]]
    state_saved: bool
    thread_policies: dict[int, tuple[int, int]]  # thread id -> (policy, rt priority) while running


@pytest.fixture(scope="module")
def unit() -> UnitRun:
    install()
    assert "running: law " in first_run()
    # the interface appears after the unit is enabled: [Install] WantedBy= its device unit starts it
    sh("ip", "link", "del", "dev", CHANNEL, check=False)
    sh("systemctl", "enable", UNIT)
    sh("ip", "link", "add", "dev", CHANNEL, "type", "vcan")
    sh("ip", "link", "set", "up", CHANNEL)
    started = wait_show("the unit to start with the interface", 180, ActiveState="active", SubState="running")
    started.update(show("MainPID", "NRestarts", "WatchdogUSec", "Type", "StatusText", "User"))
    uid_line = next(ln for ln in Path(f"/proc/{started['MainPID']}/status").read_text().splitlines()
                    if ln.startswith("Uid:"))  # fmt: skip
    started["uid"] = uid_line.split()[1]
    policies = _thread_policies(started["MainPID"])  # set before READY=1, so in force by now
    texts = [show("StatusText")["StatusText"]]
    time.sleep(2.5)
    texts.append(show("StatusText")["StatusText"])

    pid = started["MainPID"]
    sh("systemctl", "reload", UNIT)
    time.sleep(3.0)
    after_reload = show("ActiveState", "SubState", "MainPID", "NRestarts")

    # the daemon hangs: frozen by SIGSTOP, its loop sends no WATCHDOG=1 any more
    # from this process, and the time taken after it: a kill(1) binary read over the 9p export
    # would let the guest's clock race on while the daemon still feeds the watchdog
    os.kill(int(after_reload["MainPID"]), signal.SIGSTOP)
    t_stop = time.clock_gettime(time.CLOCK_MONOTONIC) * 1e6
    rig.wait_for(lambda: show("NRestarts")["NRestarts"] == "1", 60, "systemd to restart the hung daemon")
    after = wait_show("the restarted daemon to be ready", 180, ActiveState="active", SubState="running")
    after.update(show("MainPID", "NRestarts", "StatusText"))

    # the interface goes away: BindsTo= its device unit stops the daemon (state saved)
    sh("ip", "link", "del", "dev", CHANNEL)
    gone = wait_show("the unit to stop with the interface", 90, ActiveState="inactive")
    entries = journal()
    (Path(os.environ.get(harness.ENV_VM_OUT, "/tmp")) / "systemd-journal.txt").write_text(
        sh("journalctl", "--no-pager", "-b", "-o", "short-monotonic", check=False)
    )
    sh("ip", "link", "add", "dev", CHANNEL, "type", "vcan", check=False)
    sh("ip", "link", "set", "up", CHANNEL, check=False)
    return UnitRun(started, texts, pid, after_reload, t_stop, after, gone, entries, STATE.is_file(), policies)


def _thread_policies(pid: str) -> dict[int, tuple[int, int]]:
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        stat = (task / "stat").read_text()
        fields = stat[stat.rindex(")") + 2 :].split()
        out[int(task.name)] = (int(fields[38]), int(fields[37]))  # policy (41), rt_priority (40)
    return out


def _unit_messages(run: UnitRun, pattern: str) -> list[tuple[int, str]]:
    out = []
    for e in run.journal:
        if e.get("_SYSTEMD_UNIT") == UNIT or e.get("UNIT") == UNIT or e.get("USER_UNIT") == UNIT:
            msg = _message(e)
            if re.search(pattern, msg):
                out.append((int(e["__MONOTONIC_TIMESTAMP"]), msg))
    return out


def test_unit_starts_when_the_interface_appears_and_is_ready_after_the_daemon(unit: UnitRun) -> None:
    s = unit.started_by_device
    assert (s["Type"], s["WatchdogUSec"]) == ("notify", "5s"), s
    assert s["NRestarts"] == "0"
    # DynamicUser=yes: a transient user named after the unit, its UID from systemd's dynamic range
    assert s["User"] == "torquecomp" and 61184 <= int(s["uid"]) <= 65519, s
    running = _unit_messages(unit, r"^running: law ")
    started = _unit_messages(unit, r"^Started torquecomp")
    assert running and started, [m for _, m in _unit_messages(unit, ".")][:20]
    # Type=notify: "Started" only after the daemon said READY=1, which it does after logging "running:"
    assert running[0][0] < started[0][0]


def test_the_unit_lets_the_loop_thread_run_at_its_real_time_priority(unit: UnitRun) -> None:
    # LimitRTPRIO=10 grants the unprivileged daemon SCHED_FIFO 10 for its loop (its main thread)
    main = int(unit.started_by_device["MainPID"])
    assert unit.thread_policies[main] == (1, 10), unit.thread_policies  # SCHED_FIFO = 1
    assert all(p == (0, 0) for tid, p in unit.thread_policies.items() if tid != main), unit.thread_policies
    assert _unit_messages(unit, r"^loop thread at real-time priority 10 \(SCHED_FIFO\)")


def test_status_line_is_the_daemons_status(unit: UnitRun) -> None:
    for text in unit.status_texts:
        status = rig.parse_status(text)
        assert text.startswith("C^=") and {"state", "reason", "fresh", "rx_dropped", "overruns"} <= set(
            status
        )
        assert status["fresh"] == f"0/{len(rig.MAPPED_INPUT_IDS)}"  # no simulator here: nothing fresh
        assert (status["state"], status["reason"]) == ("INIT", "STARTUP"), text


def test_reload_keeps_the_process(unit: UnitRun) -> None:
    a = unit.after_reload
    assert (a["ActiveState"], a["MainPID"], a["NRestarts"]) == ("active", unit.pid_before_reload, "0"), a
    assert _unit_messages(unit, r"^configuration reloaded from /etc/torquecomp/torquecomp\.toml")


def test_hung_daemon_is_killed_by_the_watchdog_and_restarted(unit: UnitRun) -> None:
    timeouts = _unit_messages(unit, r"[Ww]atchdog timeout")
    assert timeouts, [m for _, m in _unit_messages(unit, ".")]
    # after the SIGSTOP (the running daemon kept the watchdog fed), at most WatchdogSec=5s after the
    # last WATCHDOG=1, which came before it; 2 s for the journal's time stamp, taken on receipt (guest
    # clock). How early the last ping came is the loop's timing, not asserted.
    delay_s = (timeouts[0][0] - unit.t_stop) / 1e6
    assert 0.0 < delay_s <= 5.0 + 2.0, delay_s
    assert _unit_messages(unit, r"ABRT|signal 6|code=dumped")
    assert _unit_messages(unit, r"Scheduled restart job, restart counter is at 1")
    a = unit.after_restart
    assert a["NRestarts"] == "1" and a["MainPID"] not in ("0", unit.after_reload["MainPID"]), a
    assert a["StatusText"].startswith("C^="), a


def test_unit_stops_with_its_interface_and_saves_state(unit: UnitRun) -> None:
    assert unit.after_link_gone["ActiveState"] == "inactive"
    assert _unit_messages(unit, r"^stopped: C\^=")
    assert unit.state_saved, f"no {STATE}"
