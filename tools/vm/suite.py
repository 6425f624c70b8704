"""The real-SocketCAN test files run inside vcan-vm guests, for a host whose kernel has no vcan.

`tests/test_vm_vcan_suite.py` reports each in-guest test as a test of its own. Two guests per pytest
session, one after the other:

- "bus": tests/test_vm_socketcan.py, test_vcan_daemon.py, test_vcan_faults.py with a virtual clock
  (``--icount 0``). TCG runs Python about 20 times slower than the host; in real time the simulator and
  the daemon could not keep their 10 ms schedules, in the guest's own time they do (as on a slow gateway),
  whatever the host's load;
- "systemd": tests/test_vcan_systemd.py with the host's systemd as PID 1 of the guest (``--init systemd``),
  on a virtual clock too: the watchdog's 5 s must not depend on how busy the host is.

Each guest's hard limit (host wall clock: boot, every test, power-off) is its ``TORQUECOMP_VM_*_TIMEOUT``
times ``$TORQUECOMP_VM_LIMIT_SCALE``; the limits inside are on the host's clock too (`tools.vm.limits`).
Their files go to ``build/vm/suite/NAME`` (``$TORQUECOMP_VM_SUITE_OUT/NAME``: a second checkout's run
beside this one's).

`tools.vm.pytest_plugin` (hooked in tests/conftest.py) starts them in a background thread as soon as
collection shows the suite is wanted, so that they run on the second core while the host's own tests run
(TORQUECOMP_VM_BACKGROUND=0: only when the suite's first test needs them).
"""

from __future__ import annotations

import os
import re
import shlex
import sys
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from tools.vm import harness, limits

REPO = harness.REPO
OUT_ROOT = Path(os.environ.get("TORQUECOMP_VM_SUITE_OUT") or REPO / "build" / "vm" / "suite")


@dataclass(frozen=True)
class Job:
    name: str
    files: tuple[str, ...]  # run in this order: each module's processes are gone before the next starts
    timeout_s: float  # hard limit for the guest (host wall clock): boot, every test in it, power-off
    icount: int | None = None
    init: str = "stage2"

    @property
    def out_dir(self) -> Path:
        return OUT_ROOT / self.name

    def test_ids(self) -> list[str]:
        """``file::test_name`` of every top-level test function of the files (read, not imported)."""
        ids = []
        for f in self.files:
            for name in re.findall(r"^def (test_\w+)", (REPO / f).read_text(encoding="utf-8"), re.M):
                ids.append(f"{f}::{name}")
        return ids

    def command(self) -> str:
        args = [
            sys.executable, "-m", "pytest", "-o", "addopts=", "-v", "-rfEsx", "-p", "no:cacheprovider",
            "-p", "no:hypothesispytest", f"--junitxml={self.out_dir / 'junit.xml'}", *self.files,
        ]  # fmt: skip
        return " ".join(shlex.quote(a) for a in args)


JOBS = (
    Job(
        "bus",
        ("tests/test_vm_socketcan.py", "tests/test_vcan_daemon.py", "tests/test_vcan_faults.py"),
        float(os.environ.get("TORQUECOMP_VM_SUITE_TIMEOUT", "720")) * limits.scale(),
        icount=0,
    ),
    Job(
        "systemd",
        ("tests/test_vcan_systemd.py",),
        float(os.environ.get("TORQUECOMP_VM_SYSTEMD_TIMEOUT", "360")) * limits.scale(),
        icount=0,
        init="systemd",
    ),
)
#: The paper run's files (candump.log, daemon.out, torquecomp.toml) from the "bus" guest.
PAPER_ARTIFACTS = JOBS[0].out_dir / "artifacts" / "paper"


def host_runs_them_directly() -> tuple[bool, str]:
    """True when this kernel has the interface (or TORQUECOMP_VCAN says so): no guest needed."""
    files = ", ".join(f for job in JOBS[:1] for f in job.files)
    if harness.in_vm():
        return True, "already inside the vcan-vm guest"
    channel = os.environ.get(harness.ENV_VCAN) or "vcan0"
    if harness.ENV_VCAN in os.environ:
        return True, f"{harness.ENV_VCAN}={channel} is set: {files} run directly on it"
    ok, reason = harness.host_vcan(channel)
    if ok:
        return True, f"{reason}: {files} run directly on it"
    return False, reason


@dataclass
class Outcome:
    outcome: str  # passed, failed, error, skipped, xfailed
    message: str


@dataclass
class JobResult:
    job: Job
    vm: harness.VMResult | None = None
    outcomes: dict[str, Outcome] | None = None
    measurements: str = ""
    error: str = ""  # the harness failed (it was set up, yet no guest ran)


@dataclass
class SuiteResult:
    available: bool
    reason: str  # why not available
    jobs: dict[str, JobResult] = field(default_factory=dict)


def parse_junit(path: Path) -> dict[str, Outcome]:
    out = {}
    for case in ET.parse(path).getroot().iter("testcase"):
        file = case.get("classname", "").replace(".", "/") + ".py"
        node = f"{file}::{case.get('name')}"
        outcome, message = "passed", ""
        for child in case:
            if child.tag in ("failure", "error"):
                outcome = "failed" if child.tag == "failure" else "error"
                message = (child.get("message") or "") + "\n" + (child.text or "")
            elif child.tag == "skipped":
                outcome = "xfailed" if child.get("type") == "pytest.xfail" else "skipped"
                message = child.get("message") or ""
        out[node] = Outcome(outcome, message.strip())
    return out


class _Suite:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._run: harness.VMRun | None = None
        self._result: SuiteResult | None = None
        self._stopped = False

    def start(self) -> None:
        """Set up (apt when needed) and run the guests in a background thread; idempotent."""
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._work, name="vcan-vm-suite", daemon=True)
                self._thread.start()

    def _work(self) -> None:
        try:
            ok, reason = harness.vm_available(install=True)
        except harness.VMError as exc:
            self._result = SuiteResult(True, "", {j.name: JobResult(j, error=str(exc)) for j in JOBS})
            return
        if not ok:
            self._result = SuiteResult(False, reason)
            return
        result = SuiteResult(True, "")
        for job in JOBS:
            result.jobs[job.name] = self._run_job(job)
        self._result = result

    def _run_job(self, job: Job) -> JobResult:
        job.out_dir.mkdir(parents=True, exist_ok=True)
        for stale in ("junit.xml", "vcan-measurements.json", "status"):
            (job.out_dir / stale).unlink(missing_ok=True)
        with self._lock:
            if self._stopped:
                return JobResult(job, error="stopped before it began")
            self._run = harness.start_in_vm(
                job.command(), job.timeout_s, cwd=REPO, out_dir=job.out_dir, icount=job.icount, init=job.init
            )
        try:
            vm = self._run.result()
        except harness.VMError as exc:
            return JobResult(job, error=str(exc))
        (job.out_dir / "console.log").write_text(vm.console + "\n--- harness ---\n" + vm.stderr)
        junit = job.out_dir / "junit.xml"
        meas = job.out_dir / "vcan-measurements.json"
        return JobResult(
            job,
            vm,
            parse_junit(junit) if junit.is_file() else None,
            meas.read_text() if meas.is_file() else "",
        )

    def result(self) -> SuiteResult:
        self.start()
        assert self._thread is not None
        self._thread.join()
        assert self._result is not None
        return self._result

    def stop(self) -> None:
        """Stop a guest still running (pytest interrupted, or the suite deselected after all)."""
        with self._lock:
            self._stopped = True
            if self._run is not None and self._run.running():
                self._run.stop()

    @property
    def outcome_line(self) -> str | None:
        r = self._result
        if r is None:
            return None
        if not r.available:
            files = ", ".join(f for job in JOBS for f in job.files)
            reason = r.reason if r.reason.startswith("vcan-vm:") else f"vcan-vm: {r.reason}"
            return f"{reason} (the real-SocketCAN tests skipped: {files})"
        parts = []
        for name, jr in r.jobs.items():
            if jr.vm is not None:
                parts.append(f"{name} guest status {jr.vm.returncode} in {jr.vm.elapsed_s:.0f} s")
            else:
                parts.append(f"{name} guest failed: {jr.error}")
        return "vcan-vm: " + "; ".join(parts)


SUITE = _Suite()
