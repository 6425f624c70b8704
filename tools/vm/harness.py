"""Python side of the vcan-vm harness (``tools/vm/vcan-vm.sh``): real SocketCAN in a QEMU guest.

For pytest::

    from tools.vm import harness

    ok, reason = harness.vm_available()          # installs with apt when root; (False, why) when it cannot
    if not ok:
        pytest.skip(reason)
    r = harness.run_in_vm(".venv/bin/torquecomp --help", timeout_s=120, cwd=REPO)
    assert r.returncode == 0, r.console

    ok, reason = harness.host_vcan("vcan0")      # does THIS kernel have a usable vcan0? (no VM needed)

The command runs in the guest chrooted into the host's root (shared read-only over 9p, made writable by a
tmpfs overlay whose writes vanish at power-off), in the same working directory and with the same PATH, with
``TORQUECOMP_VCAN=vcan0``, ``TORQUECOMP_VM=1`` and ``TORQUECOMP_VM_OUT=<dir>`` set; ``<dir>`` is the one
directory whose writes reach the host (``out_dir`` here, same path on both sides).

Also a command line: ``python3 tools/vm/harness.py check-host [IFACE] [--create]``.
"""

from __future__ import annotations

import contextlib
import os
import platform
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "vcan-vm.sh"
REPO = HERE.parent.parent

EXIT_UNAVAILABLE = 77
EXIT_TIMEOUT = 124
EXIT_HARNESS = 125

ENV_VCAN = "TORQUECOMP_VCAN"
ENV_IN_VM = "TORQUECOMP_VM"
ENV_VM_OUT = "TORQUECOMP_VM_OUT"

BEGIN_MARK = "vcan-vm[guest]: ---- begin"
END_MARK = "vcan-vm[guest]: ---- end"

ARPHRD_CAN = 280
IFF_UP = 0x1


class VMError(RuntimeError):
    """The harness itself failed (as opposed to the command in the guest)."""


@dataclass(frozen=True)
class VMResult:
    """Outcome of :func:`run_in_vm`, shaped like ``subprocess.CompletedProcess``."""

    args: str
    returncode: int  # the command's exit status; EXIT_TIMEOUT / EXIT_HARNESS when not ``completed``
    stdout: str  # the command's output (stdout and stderr, interleaved as on the guest console)
    console: str  # the whole guest console (boot messages, markers, output)
    stderr: str  # the harness's own messages (timing, errors)
    elapsed_s: float  # wall time of boot + command + power-off (+ harness overhead)
    completed: bool  # the guest reported the command's exit status
    timed_out: bool  # the hard time limit stopped the guest
    out_dir: Path | None  # the writable export, when the caller asked to keep it

    def check_returncode(self) -> VMResult:
        if not self.completed:
            raise VMError(f"vcan-vm run did not complete: {self.stderr.strip()}\n{self.console[-3000:]}")
        if self.returncode != 0:
            raise subprocess.CalledProcessError(self.returncode, self.args, self.stdout, self.stderr)
        return self


def _script(*args: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(SCRIPT), *args],
        capture_output=True,
        text=True,
        errors="replace",
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
    )


def setup(timeout_s: float = 1200.0) -> tuple[bool, str]:
    """Run ``vcan-vm.sh setup``: (True, "ready ...") or (False, the one-line reason it cannot)."""
    return _status_of(_script("setup", timeout_s=timeout_s))


def _status_of(proc: subprocess.CompletedProcess[str]) -> tuple[bool, str]:
    lines = (proc.stderr + proc.stdout).strip().splitlines()
    last = lines[-1] if lines else ""
    if proc.returncode == 0:
        return True, last
    if proc.returncode == EXIT_UNAVAILABLE:
        return False, last
    raise VMError(f"vcan-vm.sh failed with status {proc.returncode}: {(proc.stderr + proc.stdout).strip()}")


_available: dict[bool, tuple[bool, str]] = {}


def vm_available(install: bool = True) -> tuple[bool, str]:
    """Can :func:`run_in_vm` work here? With ``install`` (default) run ``setup`` once per process first.

    Returns (False, reason) only when the host cannot be set up (not root, no apt, no registry); a harness
    that is set up but broken raises :class:`VMError` rather than reporting "unavailable".
    """
    if install not in _available:
        _available[install] = setup() if install else _status_of(_script("status", timeout_s=60))
    return _available[install]


def run_in_vm(
    cmd: str,
    timeout_s: float = 180.0,
    *,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    ifaces: Sequence[str] = ("vcan0",),
    mem_mb: int | None = None,
    cpus: int | None = None,
    overlay: bool = True,
    icount: int | None = None,
    init: str | None = None,
) -> VMResult:
    """Boot the guest, create ``ifaces`` (vcan, up), run ``cmd`` (a shell command line), power off.

    ``timeout_s`` is the hard limit for the whole guest (boot, command, power-off); the guest is stopped
    when it is hit (``timed_out``). ``env`` adds variables to the host's PATH, HOME, LANG, VIRTUAL_ENV,
    TORQUECOMP_* ... that the guest gets anyway. ``out_dir`` (kept) is writable from the guest at the same
    path; without it a temporary one is used and removed. ``icount`` (a shift, 0 = 1 ns per instruction)
    gives the guest a virtual clock driven by the instructions it executes (``vcan-vm.sh --icount``);
    ``init="systemd"`` boots the host's systemd as the guest's PID 1 and runs ``cmd`` as a unit under it.
    """
    return start_in_vm(
        cmd,
        timeout_s,
        cwd=cwd,
        env=env,
        out_dir=out_dir,
        ifaces=ifaces,
        mem_mb=mem_mb,
        cpus=cpus,
        overlay=overlay,
        icount=icount,
        init=init,
    ).result()


class VMRun:
    """A guest running in the background (:func:`start_in_vm`); :meth:`result` waits for it."""

    def __init__(self, cmd: str, args: list[str], out: Path, keep: bool, timeout_s: float) -> None:
        self.cmd = cmd
        self.out = out
        self.keep = keep
        self.timeout_s = timeout_s
        self.t0 = time.monotonic()
        self._result: VMResult | None = None
        # Output goes to files, not pipes: a background wait then allocates nothing in this process
        # (the host's allocation tests trace every thread's memory while the guest runs).
        self._stdout = tempfile.TemporaryFile()  # noqa: SIM115 (closed by result())
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (closed by result())
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=self._stdout,
            stderr=self._stderr,
            start_new_session=True,
        )

    @staticmethod
    def _read(f: IO[bytes]) -> bytes:
        f.seek(0)
        data: bytes = f.read()
        f.close()
        return data

    def running(self) -> bool:
        return self._result is None and self.proc.poll() is None

    def stop(self) -> None:
        """Stop the guest now (the script's trap stops qemu); :meth:`result` then reports no completion."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)

    def result(self) -> VMResult:
        """Wait for the guest (at most its time limit + 60 s) and return what it did."""
        if self._result is not None:
            return self._result
        proc = self.proc
        try:
            remaining = self.timeout_s + 60 - (time.monotonic() - self.t0)
            proc.wait(timeout=max(1.0, remaining))
        except subprocess.TimeoutExpired:  # the script's own limit failed: stop it (its trap stops qemu)
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        elapsed = time.monotonic() - self.t0
        raw_out, raw_err = self._read(self._stdout), self._read(self._stderr)

        console = raw_out.decode("utf-8", "replace").replace("\r\n", "\n")
        stderr = raw_err.decode("utf-8", "replace")
        status_file = self.out / "status"
        completed = status_file.is_file()
        if completed:
            returncode = int(status_file.read_text().strip())
        elif proc.returncode == EXIT_UNAVAILABLE:
            raise VMError(f"vcan-vm is not set up: {stderr.strip()}")
        else:
            returncode = proc.returncode if proc.returncode in (EXIT_TIMEOUT, EXIT_HARNESS) else EXIT_HARNESS
        if not self.keep:
            shutil.rmtree(self.out, ignore_errors=True)
        self._result = VMResult(
            args=self.cmd,
            returncode=returncode,
            stdout=command_output(console),
            console=console,
            stderr=stderr,
            elapsed_s=elapsed,
            completed=completed,
            timed_out=not completed and proc.returncode == EXIT_TIMEOUT,
            out_dir=self.out if self.keep else None,
        )
        return self._result


def start_in_vm(
    cmd: str,
    timeout_s: float = 180.0,
    *,
    cwd: str | os.PathLike[str] | None = None,
    env: Mapping[str, str] | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    ifaces: Sequence[str] = ("vcan0",),
    mem_mb: int | None = None,
    cpus: int | None = None,
    overlay: bool = True,
    icount: int | None = None,
    init: str | None = None,
) -> VMRun:
    """:func:`run_in_vm` without waiting: the guest boots in the background; ``.result()`` waits."""
    keep = out_dir is not None
    out = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="vcan-vm-"))
    out.mkdir(parents=True, exist_ok=True)
    args = [str(SCRIPT), "run", "--timeout", f"{timeout_s:g}", "--out", str(out)]
    if cwd is not None:
        args += ["--cwd", str(cwd)]
    for k, v in (env or {}).items():
        args += ["--env", f"{k}={v}"]
    for i in ifaces:
        args += ["--iface", i]
    if mem_mb is not None:
        args += ["--mem", str(mem_mb)]
    if cpus is not None:
        args += ["--cpus", str(cpus)]
    if not overlay:
        args.append("--no-overlay")
    if icount is not None:
        args += ["--icount", str(icount)]
    if init is not None:
        args += ["--init", init]
    args += ["--", cmd]
    return VMRun(cmd, args, out, keep, timeout_s)


def command_output(console: str) -> str:
    """The part of the console between the guest's begin and end markers (the command's own output)."""
    lines = console.splitlines(keepends=True)
    begin = next((i for i, ln in enumerate(lines) if ln.startswith(BEGIN_MARK)), None)
    if begin is None:
        return ""
    end = next((i for i in range(begin + 1, len(lines)) if lines[i].startswith(END_MARK)), len(lines))
    return "".join(lines[begin + 1 : end])


def in_vm() -> bool:
    """True inside a vcan-vm guest."""
    return os.environ.get(ENV_IN_VM) == "1"


def host_vcan(channel: str | None = None) -> tuple[bool, str]:
    """Does the running kernel have a usable CAN interface ``channel`` (default $TORQUECOMP_VCAN or vcan0)?

    Usable: AF_CAN sockets exist, the interface exists, is of CAN type and up, and a CAN_RAW socket binds
    to it. Returns (ok, one-line reason).
    """
    ch = channel or os.environ.get(ENV_VCAN) or "vcan0"
    where = f"kernel {platform.release()}"
    if not hasattr(socket, "AF_CAN"):
        return False, "this Python has no socket.AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return False, f"no SocketCAN in this {where}: socket(AF_CAN, SOCK_RAW, CAN_RAW): {e.strerror}"
    with sock:
        sys_dir = Path("/sys/class/net") / ch
        if not sys_dir.is_dir():
            return False, f"no network interface {ch} ({where})"
        try:
            kind = int((sys_dir / "type").read_text())
            flags = int((sys_dir / "flags").read_text(), 16)
        except (OSError, ValueError) as e:
            return False, f"cannot read {sys_dir}: {e}"
        if kind != ARPHRD_CAN:
            return False, f"{ch} is not a CAN interface (link type {kind})"
        if not flags & IFF_UP:
            return False, f"{ch} exists but is down (ip link set up {ch})"
        try:
            sock.bind((ch,))
        except OSError as e:
            return False, f"cannot bind a CAN_RAW socket to {ch}: {e.strerror}"
    return True, f"{ch} is a usable CAN interface ({where})"


def create_host_vcan(channel: str = "vcan0") -> tuple[bool, str]:
    """Create and bring up vcan ``channel`` on this kernel when missing (needs root and the vcan module)."""
    if not (Path("/sys/class/net") / channel).exists():
        for ip_args in (["link", "add", "dev", channel, "type", "vcan"], ["link", "set", "up", channel]):
            p = subprocess.run(["ip", *ip_args], capture_output=True, text=True)
            if p.returncode != 0:
                return False, f"ip {' '.join(ip_args)}: {p.stderr.strip()}"
    return host_vcan(channel)


def can_raw_filters(sock: socket.socket, max_filters: int = 64) -> list[tuple[int, int]]:
    """The kernel's CAN_RAW_FILTER list of a CAN_RAW socket as (can_id, can_mask) pairs."""
    sol_can_raw = socket.SOL_CAN_BASE + socket.CAN_RAW
    raw = sock.getsockopt(sol_can_raw, socket.CAN_RAW_FILTER, 8 * max_filters)
    return [struct.unpack_from("=II", raw, i) for i in range(0, len(raw), 8)]


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] != "check-host":
        print("usage: harness.py check-host [IFACE] [--create]", file=sys.stderr)
        return 2
    create = "--create" in args
    rest = [a for a in args[1:] if a != "--create"]
    channel = rest[0] if rest else None
    ok, reason = create_host_vcan(channel or "vcan0") if create else host_vcan(channel)
    print(f"vcan-vm: {'yes' if ok else 'no'}: {reason}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
