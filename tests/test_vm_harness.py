"""The vcan-vm harness (tools/vm): exit-status propagation, the time limit, and real SocketCAN in the guest.

The tests that boot a guest run `vcan-vm.sh setup` first (it installs Debian packages when root with a
registry) and are skipped with its one-line reason when it cannot install. Once set up, any failure of the
harness fails them.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.vm import harness, limits

REPO = Path(__file__).resolve().parents[1]

SCRIPT = str(harness.SCRIPT)


def _script(
    *args: str, env: dict[str, str] | None = None, user: str | None = None
) -> subprocess.CompletedProcess[str]:
    cmd = [SCRIPT, *args]
    if user is not None:
        cmd = ["setpriv", f"--reuid={user}", f"--regid={user}", "--clear-groups", *cmd]
    return subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **(env or {})},
        stdin=subprocess.DEVNULL,
    )


# ---------------------------------------------------------------- without a guest


def test_status_without_a_kernel_is_unavailable_in_one_line() -> None:
    p = _script("status", env={"TORQUECOMP_VM_KERNEL": "0.0.0-no-such-kernel"})
    assert p.returncode == harness.EXIT_UNAVAILABLE, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("vcan-vm: unavailable: ") and "linux-image-amd64" in lines[0]


def test_setup_that_cannot_install_says_why_in_one_line() -> None:
    env = {"TORQUECOMP_VM_KERNEL": "0.0.0-no-such-kernel"}
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("setpriv (util-linux) missing: cannot drop root to test the not-root path")
        probe = subprocess.run(
            ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "test", "-x", str(SCRIPT)],
            capture_output=True,
            timeout=30,
        )
        if probe.returncode != 0:  # e.g. a checkout inside a 0700 directory (mktemp -d)
            pytest.skip(f"{SCRIPT} is not reachable by an unprivileged user: cannot test the not-root path")
        p = _script("setup", env=env, user="65534")
    else:
        p = _script("setup", env=env)
    assert p.returncode == harness.EXIT_UNAVAILABLE, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "not root" in lines[0] and "linux-image-amd64" in lines[0]


def test_host_vcan_reports_a_missing_interface() -> None:
    ok, reason = harness.host_vcan("tqnone0")
    assert not ok
    assert "tqnone0" in reason or "no SocketCAN" in reason


def test_command_output_is_the_text_between_the_guest_markers() -> None:
    console = (
        "[    0.1] boot noise\n"
        f"{harness.BEGIN_MARK} (guest up 5.1 s) ----\n"
        "line 1\nline 2\n"
        f"{harness.END_MARK} (status 0, guest up 6.0 s) ----\n"
        "[    6.1] reboot: Power down\n"
    )
    assert harness.command_output(console) == "line 1\nline 2\n"
    assert harness.command_output("no markers\n") == ""


def test_limits_name_what_was_awaited_and_scale_with_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(harness.ENV_IN_VM, raising=False)
    with pytest.raises(AssertionError, match=r"timed out after 0\.01 s waiting for the moon"):
        limits.wait_for(lambda: False, 0.01, "the moon", poll_s=0.001)
    monkeypatch.setenv(limits.ENV_SCALE, "3")
    with pytest.raises(AssertionError, match=r"after 0\.03 s waiting for"):
        limits.wait_for(lambda: False, 0.01, "the moon", poll_s=0.001)
    assert limits.wait_for(lambda: True, 0.0, "nothing") > 0
    monkeypatch.setenv(limits.ENV_SCALE, "0")
    with pytest.raises(ValueError, match=limits.ENV_SCALE):
        limits.scale()


def test_limited_command_is_killed_at_its_limit_and_its_output_kept() -> None:
    p = limits.run(["sh", "-c", "echo out; echo err >&2; exit 4"], 60)
    assert (p.returncode, p.stdout, p.stderr) == (4, "out\n", "err\n")
    with pytest.raises(AssertionError, match="sleep 600 to end"):
        limits.run(["sleep", "600"], 0.2)


# ---------------------------------------------------------------- in a guest


@pytest.fixture(scope="module")
def vm() -> None:
    ok, reason = harness.vm_available(install=True)
    if not ok:
        pytest.skip(reason)


def _qemu_processes_for(path: Path) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmdline = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "qemu-system" in cmdline and str(path) in cmdline:
            pids.append(int(d.name))
    return pids


@pytest.mark.usefixtures("vm")
def test_trivial_command_runs_in_the_guest_kernel_with_host_cwd_path_and_vcan0(tmp_path: Path) -> None:
    out = tmp_path / "out"
    t_before = time.time()
    r = harness.run_in_vm(
        'echo "cwd=$(pwd)"; echo "path=$PATH"; echo "vcan=$TORQUECOMP_VCAN vm=$TORQUECOMP_VM";'
        ' echo "kernel=$(uname -r)"; echo "type=$(cat /sys/class/net/vcan0/type)";'
        ' ip -o link show vcan0; ip -o link show lo; echo result >"$TORQUECOMP_VM_OUT/file.txt";'
        f" {sys.executable} -c 'from tools.vm import limits; print(\"limit_clock=%.6f\" % limits.clock())'",
        timeout_s=90,
        cwd=REPO,
        out_dir=out,
    )
    t_after = time.time()
    assert r.completed and r.returncode == 0, r.console + r.stderr
    lines = r.stdout.splitlines()
    assert f"cwd={REPO}" in lines
    assert f"path={os.environ['PATH']}" in lines
    assert "vcan=vcan0 vm=1" in lines
    kernel = next(ln for ln in lines if ln.startswith("kernel="))
    assert kernel != f"kernel={platform.release()}"  # the guest's kernel, not this one
    assert "type=280" in lines  # ARPHRD_CAN
    assert any(": vcan0: " in ln and ",UP" in ln for ln in lines), r.stdout
    assert any(": lo: " in ln and ",UP" in ln for ln in lines), r.stdout
    assert (out / "file.txt").read_text() == "result\n"
    # the guest's limits are on the host's clock: read in the guest, it lies within the host's run
    limit_clock = float(next(ln for ln in lines if ln.startswith("limit_clock=")).split("=")[1])
    assert t_before <= limit_clock <= t_after, (t_before, limit_clock, t_after)
    print(f"vcan-vm trivial command: boot+run+poweroff {r.elapsed_s:.1f} s")


@pytest.mark.usefixtures("vm")
def test_guest_limits_keep_the_host_clock_while_the_guest_clock_races(tmp_path: Path) -> None:
    """On the virtual clock (`--icount 0`) an idle guest skips ahead: `sleep 600` passes at once.
    `limits.clock()` read after it must still lie within the host's run, the guest's own wall clock
    far beyond it: a limit taken on the guest's clock would have expired."""
    t_before = time.time()
    r = harness.run_in_vm(
        f"sleep 600; {sys.executable} -c 'import time; from tools.vm import limits;"
        ' print("clocks=%.6f %.6f" % (time.time(), limits.clock()))\'',
        timeout_s=120 * limits.scale(),
        cwd=REPO,
        out_dir=tmp_path / "out",
        icount=0,
    )
    t_after = time.time()
    assert r.completed and r.returncode == 0, r.console + r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("clocks="))
    guest_wall, limit_clock = (float(x) for x in line.split("=")[1].split())
    assert guest_wall > t_after + 300, (t_after, guest_wall)  # the guest's clock raced through the sleep
    assert t_before <= limit_clock <= t_after, (t_before, limit_clock, t_after)


@pytest.mark.usefixtures("vm")
def test_failing_command_status_comes_back() -> None:
    r = harness.run_in_vm("echo before; exit 3", timeout_s=90)
    assert r.completed and not r.timed_out
    assert r.returncode == 3
    assert r.stdout == "before\n"
    with pytest.raises(subprocess.CalledProcessError):
        r.check_returncode()


@pytest.mark.usefixtures("vm")
def test_time_limit_stops_the_guest(tmp_path: Path) -> None:
    r = harness.run_in_vm("echo started; sleep 600", timeout_s=15, out_dir=tmp_path)
    assert r.timed_out and not r.completed
    assert r.returncode == harness.EXIT_TIMEOUT
    assert "time limit of 15 s hit" in r.stderr  # the script's own limit, not the harness's fallback kill
    assert _qemu_processes_for(tmp_path) == []


# tests/test_vm_socketcan.py runs inside the guest with the other real-SocketCAN tests, in one boot:
# tests/test_vm_vcan_suite.py.
